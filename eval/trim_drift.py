"""Long-trim drift study: instrument errors that a trim cannot observe must not move.

    .venv/bin/python eval/trim_drift.py               # docs/results/linearization.md's table
    .venv/bin/python eval/trim_drift.py --report-only      # regenerate the page from the JSON

Flies the simulator's default program (180 s of maneuvers) followed by a long steady trim
(no wind, no disturbance, the simulator's default noise and instrument errors) and runs
the default filter with the measurement Jacobians at the lagged reference (the default,
``jacobian_reset_interval`` = 5 s) and at the running estimate (0 s). Reports, for the
errors that the trim leaves unobservable, the change of the estimation error from 180 s to
the end (in the error's unit and in its final sigma) and the error in sigmas at the end.
Also the same flights with the simulator's noise scaled (``--noise-scales``), which shows
that the drift at 0 s grows with the square of the noise.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flight_state_estimator.core.names import AUG_NAMES, UNITS  # noqa: E402
from flight_state_estimator.params import schema as pr  # noqa: E402
from flight_state_estimator.sim import analysis as an  # noqa: E402
from flight_state_estimator.sim import sensors as sim  # noqa: E402

RESULTS = ROOT / "eval" / "results" / "trim_drift.json"
DOC = ROOT / "docs" / "results" / "linearization.md"
WATCH = ("bias_V", "scale_q", "scale_r", "bias_az", "bias_alpha")
MANEUVER_END_S = 180.0


def run_case(duration: float, seed: int, noise_scale: float, lags: list[float]) -> list[dict]:
    cfg = sim.SimConfig(duration=duration, seed=seed)
    cfg.noise = {k: v * noise_scale for k, v in sim.NOISE_SIGMA.items()}
    res = sim.simulate_flight(cfg)
    samples = an.samples_from_simulation(res)
    rows = []
    for lag in lags:
        t0 = time.perf_counter()
        r = an.run_filter(res, dict(pr.defaults(), jacobian_reset_interval=lag), samples,
                          record_every=60.0)
        k = int(np.argmin(np.abs(r.t - MANEUVER_END_S)))
        row: dict = {"duration_s": duration, "seed": seed, "noise_scale": noise_scale,
                     "jacobian_reset_interval": lag, "wall_s": time.perf_counter() - t0}
        for n in WATCH:
            i = AUG_NAMES.index(n)
            row[n] = {
                "drift": float(r.err[-1, i] - r.err[k, i]),
                "sigma_end": float(r.sigma[-1, i]),
                "z_180": float(r.err[k, i] / r.sigma[k, i]),
                "z_end": float(r.err[-1, i] / r.sigma[-1, i]),
            }
        rows.append(row)
        print(f"  {duration:g} s seed {seed} noise x{noise_scale:g} reset {lag:g} s: " + ", ".join(
            f"{n} {row[n]['drift']:+.4g} ({row[n]['z_end']:+.2f} sigma at end)" for n in WATCH[:3]),
            flush=True)
    return rows


def _fmt(x: float) -> str:
    return f"{x:+.4f}" if abs(x) >= 1e-4 else f"{x:+.1e}"


def write_doc(data: dict) -> None:
    rows = data["rows"]
    lines = [
        "# Linearization point: measurement Jacobians at a lagged reference",
        "",
        "Generated tables from `eval/trim_drift.py`; the text around them is in that script.",
        "",
        "## What was wrong",
        "",
        "A textbook EKF evaluates the measurement Jacobian H at the running estimate. The",
        "estimate carries the recent measurement noise, and so does the innovation, so the",
        "gain K(z_hat) and the innovation are correlated and E[K nu] is not zero: a bias of",
        "second order in the noise. Here H of alpha = atan(w/u) and of beta depend on the",
        "noisy w_hat, u_hat, v_hat. In maneuvers the data correct the bias; in a long steady",
        "trim the combination of `u` and `bias_V` (with the gyro scale factors at zero rate",
        "and `bias_az`) is not observable, so the bias moves it at a steady rate while the",
        "sigmas stay constant. Measured before the fix (900 s flight, seed 5, 12 min of trim):",
        "",
        "- the drift grows with the square of the noise (`bias_V` 0.000 / -0.22 / -0.84 m/s",
        "  with the simulator's noise x0 / x1 / x2);",
        "- it comes from the alpha and beta noise only (each alone half of it; IMU, V,",
        "  attitude and altitude noise give none);",
        "- per-channel accounting of the updates during the trim, alpha noise only: all of the",
        "  `bias_V` drift (-0.109 of -0.107 m/s) enters through the alpha updates, while the",
        "  mean normalized alpha innovation is 0.0000 (standard error 0.0053): the innovations",
        "  are unbiased, their product with the gain is not;",
        "- ruled out: the Gaussian second-order mean correction of the outputs, the same of the",
        "  process (the covariance terms of the products in eq. 19), an input Jacobian built",
        "  from the previous IMU sample; none changed the drift.",
        "",
        "## The fix (default)",
        "",
        "H is evaluated at a reference state that does not contain the last seconds of",
        "measurement noise: the estimate at the last reset, propagated open loop with the IMU",
        "(corrected with the current instrument-error estimates), reset to the estimate every",
        "`jacobian_reset_interval` seconds (default 5 s; 0 = H at the running estimate, the",
        "textbook EKF). The residual is still taken at the estimate, so only the slope",
        "changes, by at most 5 s of IMU integration. `flight_state_estimator/models/lagged.py`;",
        "the same for all three filters, in the node and the replay. It costs nothing",
        "measurable (`bench/bench_replay.py --jacobian-at-estimate`).",
        "",
        "## Measured",
        "",
        "Change of the estimation error from 180 s (end of the maneuvers) to the end of the",
        "flight, in the error's unit, and the error at the end in its own final sigma. The",
        "simulator's default errors and noise, no wind, no disturbance.",
        "",
        "| flight | noise | reset (s) | " + " | ".join(
            f"`{n}` drift ({UNITS[n]}) | `{n}` at end (sigma)" for n in WATCH[:4]) + " |",
        "|---|---|---|" + "---|---|" * 4,
    ]
    for r in rows:
        lines.append(
            f"| {r['duration_s']:g} s, seed {r['seed']} | x{r['noise_scale']:g} | "
            f"{r['jacobian_reset_interval']:g} | " + " | ".join(
                f"{_fmt(r[n]['drift'])} | {r[n]['z_end']:+.2f}" for n in WATCH[:4]) + " |")
    sens = sorted(data.get("sensitivity", []) + [
        r for r in rows if r["noise_scale"] == 1.0 and any(
            (r["duration_s"], r["seed"]) == (x["duration_s"], x["seed"])
            for x in data.get("sensitivity", []))], key=lambda r: r["jacobian_reset_interval"])
    if sens:
        lines += [
            "",
            f"Reset interval ({sens[0]['duration_s']:g} s flight, seed {sens[0]['seed']}): "
            "`bias_V` drift over the trim (m/s) and at the end (sigma). Longer intervals "
            "decorrelate more but integrate the IMU open loop for longer, which matters "
            "during maneuvers while the errors are of prior size; 5 s is the default.",
            "",
            "| reset (s) | " + " | ".join(f"{r['jacobian_reset_interval']:g}" for r in sens)
            + " |",
            "|---|" + "---|" * len(sens),
            "| drift | " + " | ".join(_fmt(r["bias_V"]["drift"]) for r in sens) + " |",
            "| at end | " + " | ".join(f"{r['bias_V']['z_end']:+.2f}" for r in sens) + " |",
        ]
    lines += [
        "",
        "Noise x2: the simulator's noise doubled while the filter keeps its noise settings",
        "(mis-specified on purpose, to show the scaling): with H at the running estimate",
        "the drift grows 3.8x, the square of the noise; the lagged reference keeps it 20x",
        "smaller.",
        "",
        "On the 180 s maneuver program the lagged reference changes nothing the study can",
        "resolve for the EKF (100 `disturbed_open_fixed_h` flights, code of that time: joint",
        "final ANEES of the 16",
        "identifiable errors 1.104 with it, 1.101 without; `bias_alpha` 1.53 and 1.51). It",
        "changes the paper's joint filters a lot: they use H again in their time update",
        "(eqs. 13-18), and their joint ANEES averaged over the flight falls from 5.4",
        "(overconfident) to 0.92 (docs/results/evaluation.md). Taking the process Jacobian A at",
        "the reference as well is slightly worse there (the same 100 flights, `ekf`:",
        "`bias_alpha` 1.58, joint ANEES time average 1.43, against 1.53 and 1.34 with H",
        "alone), so only H is taken at the reference.",
        "",
        "The offline relinearization (`relinearize: true`) linearizes its third pass about",
        "pass 2's lagged reference states for the same reason. With pass 2's predicted states",
        "it drifted like the textbook EKF (600 s flight, seed 5: `bias_V` -0.127 m/s over the",
        "7 min trim); with the lagged states -0.005 m/s.",
        "",
        "Tests: `test/integration/test_lagged.py::"
        "test_long_trim_no_drift_with_the_lagged_reference`",
        "(600 s, seed 5; the 0 s run is the negative control and must drift) and",
        "`::test_long_trim_no_drift_relinearized`.",
        "",
    ]
    DOC.write_text("\n".join(lines), encoding="utf-8")
    print(f"wrote {DOC}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--flights", default="1800:5,900:1,900:2",
                    help="comma-separated duration:seed (default 1800:5,900:1,900:2)")
    ap.add_argument("--noise-scales", default="2",
                    help="extra noise scales flown on the first flight (default 2)")
    ap.add_argument("--lags", default="5,0", help="jacobian_reset_interval values (s)")
    ap.add_argument("--sensitivity", default="900:1:1,2,10,20",
                    help="duration:seed:lags, extra reset intervals flown on one flight for "
                    "the sensitivity table ('' = none)")
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args(argv)
    if args.report_only:
        write_doc(json.loads(RESULTS.read_text(encoding="utf-8")))
        return 0
    lags = [float(v) for v in args.lags.split(",")]
    rows: list[dict] = []
    flights = [tuple(f.split(":")) for f in args.flights.split(",")]
    for d, s in flights:
        rows += run_case(float(d), int(s), 1.0, lags)
    for k in (float(v) for v in args.noise_scales.split(",") if v):
        rows += run_case(float(flights[0][0]), int(flights[0][1]), k, lags)
    sens: list[dict] = []
    if args.sensitivity:
        d, sd, ls = args.sensitivity.split(":")
        sens = run_case(float(d), int(sd), 1.0, [float(v) for v in ls.split(",")])
    version = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=ROOT,
                             capture_output=True, text=True).stdout.strip()
    data = {"code_version": version, "rows": rows, "sensitivity": sens}
    RESULTS.write_text(json.dumps(data, indent=1), encoding="utf-8")
    write_doc(data)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
