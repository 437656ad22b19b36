"""Speed of the output-error fit against the filter replay, measured in the same run.

    .venv/bin/python bench/bench_oem.py              # 180 s flight, seed 3, best of 3
    .venv/bin/python bench/bench_oem.py --repeat 5 --json /tmp/oem_bench.json

Simulates ``flight-state-estimator simulate --out B --seed 3`` (180 s; IMU 200 Hz, air
data and attitude 50 Hz, altitude 25 Hz) into a temporary directory, warms the compiled
kernels up (numba's cache), then per repeat:

- filter: ``replay B --method filter`` (no report, no output bag): the replay's wall time;
- oem: ``replay B --method oem`` (no report, no output bag): the fit alone
  (summary.json timing.oem_fit_s: segments, iterations, sigmas) and the whole replay
  (the filter pass, the fit, estimates.csv from the fit).

Target: the fit under 10 s on this 2-core machine. The ratios (fit / filter replay) are
what to compare between machines or loaded runs; the fastest repeat is kept.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", "90")
os.environ.setdefault("MPLBACKEND", "Agg")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flight_state_estimator.replay import pipeline as replay  # noqa: E402
from flight_state_estimator.sim import cli as sim_cli  # noqa: E402

TARGET_FIT_S = 10.0


def run(bag: Path, out: Path, method: str) -> tuple[float, dict]:
    """One replay of ``method`` without report and output bag: (wall time s, summary)."""
    t0 = time.perf_counter()
    s = replay.replay_bag(bag, out, {}, report=False, write_bag=False, force=True,
                          method=method)
    return time.perf_counter() - t0, s


def arguments(description: str, argv: list[str] | None) -> argparse.Namespace:
    """--repeat, --seed, --json: the options of the method benches."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--json", type=Path, help="also write the numbers here")
    return ap.parse_args(argv)


def paired_runs(method: str, seed: int, repeat: int
                ) -> Iterator[tuple[int, float, dict, float, dict]]:
    """Simulate the flight (seed), warm the kernels up with one ``method`` replay, then per
    repeat k: (k, filter replay s, its summary, ``method`` replay s, its summary).
    SystemExit if the simulation fails."""
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "flight"
        t0 = time.perf_counter()
        rc = sim_cli.main(["--out", str(bag), "--seed", str(seed), "--quiet"])
        if rc:
            raise SystemExit(rc)
        print(f"simulated in {time.perf_counter() - t0:.1f} s")
        run(bag, Path(tmp) / "warm", method)  # compile / load every kernel once
        for k in range(repeat):
            tf, sf = run(bag, Path(tmp) / "f", "filter")
            tm, sm = run(bag, Path(tmp) / "m", method)
            yield k, tf, sf, tm, sm


def write_json(path: Path | None, duration: float, seed: int, rows: list[dict],
               best: dict) -> None:
    """The bench's numbers as JSON (when asked for)."""
    if path:
        path.write_text(json.dumps({"duration_s": duration, "seed": seed,
                                    "cpus": os.cpu_count(), "repeats": rows,
                                    "best": best}, indent=1) + "\n")


def main(argv: list[str] | None = None) -> int:
    args = arguments(__doc__.splitlines()[0], argv)
    rows = []
    for k, tf, sf, to, so in paired_runs("oem", args.seed, args.repeat):
        fit = so["timing"]["oem_fit_s"]
        duration = sf["duration_s"]
        rows.append({"filter_replay_s": tf, "oem_replay_s": to, "fit_s": fit,
                     "iterations": so["oem"]["iterations"],
                     "converged": so["oem"]["converged"],
                     "fit_over_filter": fit / tf, "oem_replay_over_filter": to / tf})
        print(f"repeat {k + 1}: filter replay {tf:.2f} s, oem replay {to:.2f} s, fit "
              f"{fit:.2f} s ({so['oem']['iterations']} iterations), fit / filter "
              f"{fit / tf:.2f}, oem replay / filter {to / tf:.2f}")
    best = min(rows, key=lambda r: r["fit_s"])
    print(f"\nbest: fit {best['fit_s']:.2f} s for a {duration:.0f} s flight at 200 Hz "
          f"(target < {TARGET_FIT_S:.0f} s: {'met' if best['fit_s'] < TARGET_FIT_S else 'MISSED'})"
          f"; fit / filter replay {min(r['fit_over_filter'] for r in rows):.2f}; "
          f"load average {os.getloadavg()[0]:.1f}")
    write_json(args.json, duration, args.seed, rows, best)
    return 0 if best["fit_s"] < TARGET_FIT_S else 1


if __name__ == "__main__":
    sys.exit(main())
