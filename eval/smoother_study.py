"""The fixed-interval smoother against the filter on simulated flights with truth.

Simulated flights where the filter's model holds (the disturbance its ``process_noise.*``
describes, open loop, the altitude walk of ``altitude_scale_sigma``, instrument errors
drawn from the priors, the sensors' noise the configured ``noise.*``), default
parameters (ekf), each through the filter pass with the smoother's recording
(sim/smoothed.py). Per flight, at every 0.5 s of flight: the errors of the filter's and
the smoother's estimates against the truth. Reported: the RMSE of each motion state (all
epochs of all flights), the ANEES of the six motion states (time average over the epochs
and the flights) against the 95 % band for that many flights, the share of epochs whose
ANEES over the flights is inside that band, and the ANEES of the instrument errors
(bias_h excluded: not identifiable) at the first epoch of each flight, where the filter
has its prior and the smoother the whole flight.

    .venv/bin/python eval/smoother_study.py [--flights N] [--duration S] [--jobs J]

writes eval/results/smoother.json and docs/results/smoother.md.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flight_state_estimator.core import stats  # noqa: E402
from flight_state_estimator.core.names import (  # noqa: E402
    ERROR_NAMES,
    N_STATE,
    STATE_NAMES,
    UNITS,
)
from flight_state_estimator.params import schema as pr  # noqa: E402
from flight_state_estimator.sim import analysis as an  # noqa: E402
from flight_state_estimator.sim import sensors as sim  # noqa: E402
from flight_state_estimator.sim.smoothed import run_smoother  # noqa: E402

RESULTS = ROOT / "eval" / "results" / "smoother.json"
DOC = ROOT / "docs" / "results" / "smoother.md"
JUDGED = [N_STATE + i for i, n in enumerate(ERROR_NAMES) if n != "bias_h"]
MOTION = list(range(N_STATE))


def flight_config(prm: dict, seed: int, duration: float) -> sim.SimConfig:
    """Flight ``seed``: the filter's model holds (as eval/noise_study.py, k = 1)."""
    cfg = an.sim_config(prm, seed, duration, noise="matched", errors="prior")
    cfg.disturbance = {s: float(prm[f"process_noise.{s}"]) for s in STATE_NAMES}
    cfg.disturbance_feedback = False
    cfg.altitude_walk = float(prm["altitude_scale_sigma"])
    return cfg


def one_flight(seed: int, duration: float, filter_name: str = "ekf",
               record_every: float = 0.5) -> dict:
    """One flight: per method the errors' squares and NEES at the recorded epochs."""
    prm = dict(pr.defaults(), filter=filter_name)
    res = sim.simulate_flight(flight_config(prm, seed, duration))
    f, s, info = run_smoother(res, prm, record_every)
    out: dict = {"seed": seed, "info": info, "t": f.t.tolist()}
    for name, run in (("filter", f), ("smoother", s)):
        e = run.err
        out[name] = {
            "sq": (e[:, MOTION] ** 2).tolist(),
            "nees_motion": stats.nees(e[:, MOTION], run.P[:, :N_STATE, :N_STATE]).tolist(),
            "nees_errors_first": float(stats.nees(e[0, JUDGED],
                                                  run.P[0][np.ix_(JUDGED, JUDGED)])),
            "wall_s": run.wall_s,
        }
    return out


def _one(job: tuple[int, float, str]) -> dict:
    return one_flight(*job)


def summarize(rows: list[dict]) -> dict:
    """The study's numbers from the flights' rows."""
    n = len(rows)
    k = min(len(r["t"]) for r in rows)  # epochs common to every flight
    lo6, hi6 = stats.anees_band(len(MOTION), n)
    loe, hie = stats.anees_band(len(JUDGED), n)
    out: dict = {"flights": n, "epochs": k, "band_motion": [lo6, hi6],
                 "band_errors": [loe, hie]}
    for name in ("filter", "smoother"):
        sq = np.array([r[name]["sq"][:k] for r in rows])  # (flights, epochs, 6)
        ne = np.array([r[name]["nees_motion"][:k] for r in rows])  # (flights, epochs)
        per_epoch = ne.mean(axis=0) / len(MOTION)
        out[name] = {
            "rmse": dict(zip(STATE_NAMES, np.sqrt(sq.mean(axis=(0, 1))).tolist(), strict=True)),
            "anees_motion": float(ne.mean() / len(MOTION)),
            "epochs_inside": float(np.mean((per_epoch >= lo6) & (per_epoch <= hi6))),
            "epochs_over": float(np.mean(per_epoch > hi6)),
            "anees_errors_first": float(np.mean([r[name]["nees_errors_first"] for r in rows])
                                        / len(JUDGED)),
            "wall_s": float(np.mean([r[name]["wall_s"] for r in rows])),
        }
    out["rmse_ratio"] = {s: out["smoother"]["rmse"][s] / out["filter"]["rmse"][s]
                         for s in STATE_NAMES}
    out["fallbacks"] = int(sum(r["info"]["fallbacks"] for r in rows))
    out["memory_mb_per_flight"] = float(np.mean([r["info"]["memory_mb"] for r in rows]))
    return out


def _inside(v: float, band: list[float]) -> str:
    lo, hi = band
    return "yes" if lo <= v <= hi else ("conservative" if v < lo else "**overconfident**")


def markdown(s: dict, meta: dict, joint: dict | None = None) -> str:
    """docs/results/smoother.md (``joint``: the same summary with the joint_ud filter)."""
    f, m = s["filter"], s["smoother"]
    lines = [
        "# The fixed-interval smoother against the filter (generated)",
        "",
        "Generated by `eval/smoother_study.py`; do not edit. Simulated flights where the "
        "filter's model holds (disturbance of `process_noise.*` open loop, the altitude walk "
        "of `altitude_scale_sigma`, instrument errors drawn from the priors, the configured "
        f"sensor noise), default parameters (filter `ekf`); {s['flights']} flights of "
        f"{meta['duration']:.0f} s, seeds 0-{s['flights'] - 1}; the errors against the truth "
        f"at every 0.5 s of flight ({s['epochs']} epochs per flight). Motion states in FRD "
        "body axes (u, v, w: body velocity; theta, phi: pitch, roll of FRD in NED; h: height "
        "up).",
        "",
        "## Motion states: RMSE over every epoch of every flight",
        "",
        "| state | unit | filter | smoother | smoother / filter |",
        "|---|---|---|---|---|",
    ]
    for st in STATE_NAMES:
        lines.append(f"| {st} | {UNITS[st]} | {f['rmse'][st]:.4g} | {m['rmse'][st]:.4g} | "
                     f"{s['rmse_ratio'][st]:.3f} |")
    lo, hi = s["band_motion"]
    loe, hie = s["band_errors"]
    lines += [
        "",
        "## Consistency (NEES)",
        "",
        "ANEES = the NEES divided by its degrees of freedom, averaged over the flights "
        f"(and the epochs); the 95 % band is that of one epoch of {s['flights']} independent "
        "flights (a time average of correlated epochs has a narrower spread, so the band is "
        "the conservative one to judge it by).",
        "",
        "| quantity | dof | band | filter | smoother |",
        "|---|---|---|---|---|",
        f"| motion states, time average | 6 | [{lo:.2f}, {hi:.2f}] | {f['anees_motion']:.2f} "
        f"({_inside(f['anees_motion'], s['band_motion'])}) | {m['anees_motion']:.2f} "
        f"({_inside(m['anees_motion'], s['band_motion'])}) |",
        f"| motion states, share of epochs inside the band | 6 | [{lo:.2f}, {hi:.2f}] | "
        f"{100 * f['epochs_inside']:.0f} % ({100 * f['epochs_over']:.0f} % over) | "
        f"{100 * m['epochs_inside']:.0f} % ({100 * m['epochs_over']:.0f} % over) |",
        f"| instrument errors (bias_h excluded) at the first epoch | {len(JUDGED)} | "
        f"[{loe:.2f}, {hie:.2f}] | {f['anees_errors_first']:.2f} "
        f"({_inside(f['anees_errors_first'], s['band_errors'])}) | "
        f"{m['anees_errors_first']:.2f} ({_inside(m['anees_errors_first'], s['band_errors'])}) |",
        "",
        f"Non-positive-definite predictions (fallbacks): {s['fallbacks']}. Kernel storage "
        f"(float32): {s['memory_mb_per_flight']:.1f} MB per flight of {meta['duration']:.0f} s "
        f"at 200 Hz. Mean time per flight (the filter pass recording the kernels, without "
        f"reading a bag): {f['wall_s']:.1f} s, with the backward pass {m['wall_s']:.1f} s "
        "(bench/bench_smoother.py compares it with the filter replay).",
        "",
    ]
    if joint is not None:
        jf, jm = joint["filter"], joint["smoother"]
        band = joint["band_motion"]
        lines += [
            "## With the joint filter (`joint_ud`)",
            "",
            "The same flights with `filter: joint_ud`, whose time update also corrects the "
            "errors with the last measurement: the smoother is an approximation there "
            "([design](../design/smoother.md)).",
            "",
            "| | " + " | ".join(STATE_NAMES) + " | motion ANEES |",
            "|---|" + "---|" * (len(STATE_NAMES) + 1),
            "| RMSE, filter | " + " | ".join(f"{jf['rmse'][x]:.4g}" for x in STATE_NAMES)
            + f" | {jf['anees_motion']:.2f} ({_inside(jf['anees_motion'], band)}) |",
            "| RMSE, smoother | " + " | ".join(f"{jm['rmse'][x]:.4g}" for x in STATE_NAMES)
            + f" | {jm['anees_motion']:.2f} ({_inside(jm['anees_motion'], band)}) |",
            "| smoother / filter | " + " | ".join(f"{joint['rmse_ratio'][x]:.3f}"
                                                for x in STATE_NAMES) + " | |",
            "",
            f"Fallbacks: {joint['fallbacks']}.",
            "",
        ]
    lines += [f"Run time {meta['seconds']:.0f} s on {meta['jobs']} processes.", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=10)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--no-doc", action="store_true", help="do not write the docs page")
    ap.add_argument("--no-joint", action="store_true", help="skip the joint_ud flights")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    filters = ["ekf"] if args.no_joint else ["ekf", "joint_ud"]
    jobs = [(seed, args.duration, f) for f in filters for seed in range(args.flights)]
    if args.jobs > 1:
        with mp.get_context("spawn").Pool(args.jobs) as pool:
            rows = pool.map(_one, jobs)
    else:
        rows = [_one(j) for j in jobs]
    n = args.flights
    s = summarize(rows[:n])
    joint = summarize(rows[n:]) if len(filters) > 1 else None
    meta = {"duration": args.duration, "jobs": args.jobs,
            "seconds": time.perf_counter() - t0}
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps({"meta": meta, "summary": s, "joint_ud": joint},
                                  indent=1) + "\n")
    text = markdown(s, meta, joint)
    if not args.no_doc:
        DOC.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
