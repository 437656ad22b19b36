"""Speed and memory of the fixed-interval smoother against the filter replay, in the same run.

    .venv/bin/python bench/bench_smoother.py              # 180 s flight, seed 3, best of 3
    .venv/bin/python bench/bench_smoother.py --repeat 5 --json /tmp/smoother_bench.json

Simulates ``flight-state-estimator simulate --out B --seed 3`` (180 s; IMU 200 Hz, air
data and attitude 50 Hz, altitude 25 Hz) into a temporary directory, warms the compiled
kernels up (numba's cache), then per repeat, each without report and output bag:

- filter: ``replay B --method filter``: the replay's wall time;
- smoother: ``replay B --method smoother``: the whole replay (the recording filter pass,
  the backward pass, estimates.csv from the smoothed rows), the backward pass alone
  (summary.json smoother.backward_s) and the kernel storage (smoother.memory_mb).

The ratios (smoother replay / filter replay) are what to compare between machines or
loaded runs: the fastest of each over the repeats, and the median of the repeats' ratios.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", "90")
os.environ.setdefault("MPLBACKEND", "Agg")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_oem import arguments, paired_runs, write_json  # noqa: E402  (as bench_oem times)


def main(argv: list[str] | None = None) -> int:
    args = arguments(__doc__.splitlines()[0], argv)
    rows = []
    for k, tf, sf, ts, ss in paired_runs("smoother", args.seed, args.repeat):
        sm = ss["smoother"]
        duration = sf["duration_s"]
        rows.append({"filter_replay_s": tf, "smoother_replay_s": ts,
                     "backward_s": sm["backward_s"], "outputs_s": sm["outputs_s"],
                     "memory_mb": sm["memory_mb"], "rows": sm["rows"],
                     "smoother_over_filter": ts / tf})
        print(f"repeat {k + 1}: filter replay {tf:.2f} s, smoother replay {ts:.2f} s "
              f"(backward {sm['backward_s']:.2f} s, outputs {sm['outputs_s']:.2f} s), "
              f"smoother / filter {ts / tf:.2f}, kernels {sm['memory_mb']:.0f} MB for "
              f"{sm['rows']} rows")
    tf_best = min(r["filter_replay_s"] for r in rows)
    ts_best = min(r["smoother_replay_s"] for r in rows)
    ratios = sorted(r["smoother_over_filter"] for r in rows)
    best = {"filter_replay_s": tf_best, "smoother_replay_s": ts_best,
            "fastest_over_fastest": ts_best / tf_best,
            "median_ratio": ratios[len(ratios) // 2],
            "backward_s": min(r["backward_s"] for r in rows),
            "memory_mb": rows[0]["memory_mb"], "rows": rows[0]["rows"]}
    print(f"\nfastest: filter replay {tf_best:.2f} s, smoother replay {ts_best:.2f} s "
          f"(backward {best['backward_s']:.2f} s): {best['fastest_over_fastest']:.2f}x; "
          f"median of the repeats' ratios {best['median_ratio']:.2f}; {duration:.0f} s flight "
          f"at 200 Hz; kernel storage {best['memory_mb']:.0f} MB (float32) for {best['rows']} "
          f"rows; load average {os.getloadavg()[0]:.1f}")
    write_json(args.json, duration, args.seed, rows, best)
    return 0


if __name__ == "__main__":
    sys.exit(main())
