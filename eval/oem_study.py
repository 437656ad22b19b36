"""Monte Carlo of the output-error fit on simulated flights: are its sigmas right?

    .venv/bin/python eval/oem_study.py               # 30 seeds x 2 cases, 60 s flights
    .venv/bin/python eval/oem_study.py --seeds 10 --duration 30

Each flight: all 21 instrument errors drawn from the estimator's priors, the estimator's
noise on the outputs (sensors.SimConfig via analysis.sim_config, ``matched``), then the
product's path: the filter pass (Sequencer -> RecordingEstimator) and the fit from its
result (core/oem_record.fit_recorded). Two cases:

- ``exact``: no IMU noise and no model error: the output-error model is the truth, the
  Cramer-Rao bound should be the scatter;
- ``imu_noise``: the simulator's IMU noise (0.02 m/s^2, 0.001 rad/s per sample at 200
  Hz): for the output-error model that is process noise it does not have.

In both the estimator's ``noise.ax`` ... ``noise.r`` are the simulator's IMU noise (the
filter is told the truth; the fit's IMU-noise share, core/oem.py ``cov_imu``, uses them).

Per error: RMS of (estimate - truth) / sigma for the Cramer-Rao, the coloured-residual
(as computed) and the product's sigma (the coloured one floored at Cramer-Rao) and for the
filter's own, the fraction within 3 product sigmas, the empirical
spread over the mean CR sigma, and the filter's sigma over the fit's. Only the errors the
data inform (mean CR sigma below half the prior's) are summarized in the "informed"
lines. Writes eval/results/oem_study.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flight_state_estimator.core.names import ERROR_NAMES, N_STATE  # noqa: E402
from flight_state_estimator.core.oem_record import RecordingEstimator, fit_recorded  # noqa: E402
from flight_state_estimator.core.sequencer import Sequencer  # noqa: E402
from flight_state_estimator.params.schema import defaults  # noqa: E402
from flight_state_estimator.sim import analysis  # noqa: E402
from flight_state_estimator.sim import sensors as sim  # noqa: E402

RESULTS = ROOT / "eval" / "results" / "oem_study.json"
QUIET_IMU = {k: 0.0 for k in ("ax", "ay", "az", "p", "q", "r")}


def one(seed: int, duration: float, case: str, p: dict[str, Any]) -> dict[str, np.ndarray]:
    c = analysis.sim_config(p, seed, duration, noise="matched", errors="prior")
    imu = QUIET_IMU if case == "exact" else {k: sim.NOISE_SIGMA[k] for k in QUIET_IMU}
    c.noise.update(imu)
    p = dict(p, **{f"noise.{k}": max(v, 1e-9) for k, v in imu.items()})  # told the truth
    r = sim.simulate_flight(c)
    est = RecordingEstimator(p)
    seq = Sequencer(est, float(p["reorder_window"]))
    t0 = time.perf_counter()
    for s in analysis.samples_from_simulation(r):
        seq.push(s)
    seq.flush()
    t1 = time.perf_counter()
    truth = np.array([r.errors[n] for n in ERROR_NAMES])
    filt = est.final_errors()
    filt_sig = np.sqrt(np.maximum(np.diag(est.filter.covariance()), 0.0))[N_STATE:]
    f, _ = fit_recorded(est, p)
    return {"err": f.errors - truth, "cr": f.error_sigmas("cramer_rao"),
            "mk": f.error_sigmas("coloured"), "sig": f.error_sigmas(),
            "imu": f.error_sigmas("imu_noise"),
            "ferr": filt - truth, "fsig": filt_sig, "converged": np.array(f.converged),
            "iterations": np.array(f.iterations), "filter_s": np.array(t1 - t0),
            "fit_s": np.array(f.seconds), "lag1": f.lag1}


def summarize(runs: list[dict[str, np.ndarray]], p: dict[str, Any]) -> dict[str, Any]:
    a = {k: np.array([r[k] for r in runs]) for k in runs[0]}
    prior = np.array([float(p["prior_sigma." + n]) for n in ERROR_NAMES])
    informed = a["cr"].mean(axis=0) < 0.5 * prior
    rows = {}
    for i, n in enumerate(ERROR_NAMES):
        rows[n] = {
            "informed": bool(informed[i]),
            "rms_z_cramer_rao": float(np.sqrt(np.mean((a["err"][:, i] / a["cr"][:, i]) ** 2))),
            "rms_z_coloured": float(np.sqrt(np.mean((a["err"][:, i] / a["mk"][:, i]) ** 2))),
            "rms_z_product": float(np.sqrt(np.mean((a["err"][:, i] / a["sig"][:, i]) ** 2))),
            "within_3_product": float(np.mean(np.abs(a["err"][:, i]) <= 3 * a["sig"][:, i])),
            "rms_z_with_imu_noise": float(np.sqrt(np.mean(
                (a["err"][:, i] / np.hypot(a["sig"][:, i], a["imu"][:, i])) ** 2))),
            "imu_noise_over_product": float(a["imu"][:, i].mean() / a["sig"][:, i].mean()),
            "within_3_coloured": float(np.mean(np.abs(a["err"][:, i]) <= 3 * a["mk"][:, i])),
            "spread_over_mean_cr": float(np.sqrt(np.mean(a["err"][:, i] ** 2))
                                         / a["cr"][:, i].mean()),
            "coloured_over_cr": float(a["mk"][:, i].mean() / a["cr"][:, i].mean()),
            "rms_z_filter": float(np.sqrt(np.mean((a["ferr"][:, i] / a["fsig"][:, i]) ** 2))),
            "filter_sigma_over_product": float(a["fsig"][:, i].mean() / a["sig"][:, i].mean()),
            "rms_error_oem": float(np.sqrt(np.mean(a["err"][:, i] ** 2))),
            "rms_error_filter": float(np.sqrt(np.mean(a["ferr"][:, i] ** 2))),
        }
    inf = [rows[n] for n in ERROR_NAMES if rows[n]["informed"]]
    return {
        "runs": len(runs), "converged": int(a["converged"].sum()),
        "iterations_mean": float(a["iterations"].mean()),
        "filter_s_mean": float(a["filter_s"].mean()), "fit_s_mean": float(a["fit_s"].mean()),
        "lag1_mean": a["lag1"].mean(axis=0).tolist(),
        "informed": [n for n in ERROR_NAMES if rows[n]["informed"]],
        "informed_median": {k: float(np.median([r[k] for r in inf])) for k in inf[0]
                            if k != "informed"},
        "informed_worst_rms_z_coloured": max(inf, key=lambda r: r["rms_z_coloured"])
        ["rms_z_coloured"],
        "errors": rows,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    p = defaults()  # the product's: the filter pass with its background relinearization
    out: dict[str, Any] = {"command": "eval/oem_study.py " + " ".join(argv or sys.argv[1:]),
                           "seeds": args.seeds, "duration_s": args.duration, "cases": {}}
    for case in ("exact", "imu_noise"):
        runs = [one(1000 + s, args.duration, case, p) for s in range(args.seeds)]
        res = summarize(runs, p)
        out["cases"][case] = res
        print(f"\n{case}: {res['converged']}/{res['runs']} converged, "
              f"{res['iterations_mean']:.1f} iterations, fit {res['fit_s_mean']:.2f} s, "
              f"filter {res['filter_s_mean']:.2f} s")
        print(f"  {'error':13s} {'rmsz CR':>8s} {'rmsz col':>8s} {'rmsz sig':>8s} "
              f"{'in 3sig':>7s} {'spr/CR':>7s} {'col/CR':>7s} {'imu/sig':>7s} "
              f"{'rmsz+imu':>8s} {'rmsz filt':>9s} {'filt/sig':>8s}")
        for n, r in res["errors"].items():
            print(f"  {n:13s} {r['rms_z_cramer_rao']:8.2f} {r['rms_z_coloured']:8.2f} "
                  f"{r['rms_z_product']:8.2f} {r['within_3_product']:7.2f} "
                  f"{r['spread_over_mean_cr']:7.2f} {r['coloured_over_cr']:7.2f} "
                  f"{r['imu_noise_over_product']:7.2f} {r['rms_z_with_imu_noise']:8.2f} "
                  f"{r['rms_z_filter']:9.2f} {r['filter_sigma_over_product']:8.2f}"
                  + ("" if r["informed"] else "  (prior)"))
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
