"""Speed and memory benchmark of the offline replay (results in docs/replay.md).

    .venv/bin/python bench/bench_replay.py            # 180 s flight, ~58,500 messages
    .venv/bin/python bench/bench_replay.py --long     # also a 2-hour flight (memory)
    .venv/bin/python bench/bench_replay.py --memory-only --duration 1800 --long  # RSS only

Simulates a flight (IMU 200 Hz, air data 50 Hz, attitude 50 Hz, altitude 25 Hz)
into a temporary directory, then measures side by side in one run:

- decode alone: rosbags reading and deserializing every input message (AnyReader);
- replay: ``replay_bag`` wall time with the output bag (runtime_s; the report
  is rendered and timed separately), and without the output bag;
- where the time goes: a cProfile run of the replay (its main thread, without the output
  bag), summed by stage, and one of the output-bag writer's work (the batches of a
  replay written again in this process) and its start-up time;
- memory: peak RSS of a replay in a fresh process (and of its output-bag writer
  process) for the 3-minute flight and, with --long, a 2-hour flight.

Targets (issue 4): replay (with the output bag) >= 50x real time and <= 4x decode
alone; memory flat. The machine's load average is printed: on a shared machine compare
the ratios of one run, or the CPU times, and use --repeat to keep the fastest run.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import math
import os
import pstats
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", "90")
os.environ.setdefault("MPLBACKEND", "Agg")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flight_state_estimator.replay import pipeline as replay  # noqa: E402
from flight_state_estimator.replay import sinks  # noqa: E402
from flight_state_estimator.ros import bagio  # noqa: E402
from flight_state_estimator.sim import output as sim_output  # noqa: E402
from flight_state_estimator.sim import sensors as sim  # noqa: E402


def simulate(path: Path, duration: float, seed: int = 1) -> float:
    t0 = time.perf_counter()
    result = sim.simulate_flight(sim.SimConfig(duration=duration, seed=seed))
    sim_output.write_simulation(result, path, force=True)
    return time.perf_counter() - t0


def simulate_long(path: Path, duration: float, seed: int = 1) -> float:
    """A long flight: the simulator's longest flight (1 h) flown repeatedly, end to end.

    The simulator accepts at most MAX_SIM_S per flight, so a 2-hour bag is the
    same hour twice, the second copy stamped one hour later (same instrument
    errors; the program starts and ends in trim, so the join is nearly smooth).
    """
    t0 = time.perf_counter()
    import numpy as np

    hour = min(duration, MAX_SIM_S)
    copies = max(1, round(duration / hour))
    result = sim.simulate_flight(sim.SimConfig(duration=hour, seed=seed))
    vals = sim_output.message_values(result)
    topics = []
    for kind in ("air_data", "altitude", "attitude", "imu"):
        st = result.samples[kind]["stamp_ns"]
        stamps, data = [], []
        for c in range(copies):
            shifted = st + round(c * hour * 1e9)
            stamps.append(shifted)
            data += bagio.encode_stamped_batch(shifted, bagio.FRAME_IDS[kind], vals[kind])
        topics.append(bagio.TopicData(bagio.BAG_TOPICS[kind], bagio.INPUT_TYPES[kind],
                                      np.concatenate(stamps), data))
    errors = {k: float(v) for k, v in result.errors.items()}
    del result, vals
    bagio.write_bag(path, topics)
    truth = {"generator": "bench_replay.simulate_long", "seed": seed, "errors": errors,
             "duration": hour * copies, "note": f"{copies} copies of a {hour:g} s flight"}
    (path / bagio.TRUTH_JSON).write_text(json.dumps(truth, indent=1) + "\n")
    return time.perf_counter() - t0


MAX_SIM_S = 3600.0


def decode_alone(bag: Path) -> tuple[float, float, int]:
    """rosbags alone: open, read and deserialize every input message."""
    from rosbags.highlevel import AnyReader

    t0, c0 = time.perf_counter(), time.process_time()
    n = 0
    with AnyReader([bag], default_typestore=bagio.get_typestore()) as reader:
        conns = [c for c in reader.connections if bagio.topic_kind(c.topic)]
        for conn, _ts, data in reader.messages(connections=conns):
            reader.deserialize(data, conn.msgtype)
            n += 1
    return time.perf_counter() - t0, time.process_time() - c0, n


STAGES = (
    ("read (rosbags) + decode (bagio.py)", ("rosbags/", "bagio.py", "apsw")),
    ("convert (convert.py, stamps.py, frames.py)", ("convert.py", "stamps.py", "frames.py")),
    ("sequencer", ("sequencer.py",)),
    ("estimator glue (estimator.py)", ("estimator.py",)),
    ("filter (filters/, incl. compiled kernels)", ("filters/",)),
    ("aircraft model (models/, incl. compiled kernels)", ("models/",)),
    ("replay outputs (replay/: feeding, CSV, history, NIS)",
     ("pipeline.py", "feed.py", "sinks.py", "recorder.py", "csvformat.py")),
    ("numpy internals (called by all of the above)", ("numpy/",)),
)
TARGET_REALTIME_X = 50.0
TARGET_VS_DECODE = 4.0


def profile(bag: Path, out: Path, filter_name: str) -> tuple[dict[str, float], float, str]:
    """cProfile of a replay without output bag and report: tottime summed per stage."""
    prof = cProfile.Profile()
    prof.enable()
    replay.replay_bag(bag, out, filter_name=filter_name, report=False, write_bag=False,
                      force=True)
    prof.disable()
    by_stage, total = _by_stage(pstats.Stats(prof), STAGES, "other (Python builtins, etc.)")
    import io

    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(15)
    return by_stage, total, buf.getvalue()


WRITER_STAGES = (
    ("message encoding (cdr.py, messages.py: numpy, KeyValue assembly)", ("cdr.py", "messages.py")),
    ("mcap writing (rosbags)", ("rosbags/",)),
    ("bagwriter.py", ("bagwriter.py",)),
)


def profile_writer(bag: Path, out: Path, filter_name: str) -> tuple[dict[str, float], float,
                                                                    float, str]:
    """cProfile of the output-bag writer's work: the batches a replay sends its writer
    process, written again here (BagWriter.write; repr() of the instrument_errors values
    shows as a builtin), and the writer process's start-up (imports) in a fresh process."""
    import pickle

    batches: list = []
    orig = sinks.BagSink._put

    def capture(self, obj):  # type: ignore[no-untyped-def]
        if isinstance(obj, dict) and "ns" in obj:
            batches.append(pickle.loads(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)))
        return orig(self, obj)

    sinks.BagSink._put = capture  # type: ignore[method-assign]
    try:
        replay.replay_bag(bag, out, filter_name=filter_name, report=False, force=True)
    finally:
        sinks.BagSink._put = orig  # type: ignore[method-assign]
    from flight_state_estimator.replay.bagwriter import BagWriter, message_definitions

    shutil.rmtree(out / "wbag", ignore_errors=True)
    writer = BagWriter(out / "wbag", {"world_frame": "map", "base_frame": "base_link",
                                      "imu_frame": "flu"}, {}, message_definitions())
    prof = cProfile.Profile()
    prof.enable()
    for b in batches:
        writer.write(b)
    writer.close()
    prof.disable()
    stages, total = _by_stage(pstats.Stats(prof), WRITER_STAGES, "other (builtins: repr, ...)")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "from flight_state_estimator.replay.bagwriter import "
                    "BagWriter, bag_writer_child; from flight_state_estimator.ros import cdr; "
                    "cdr.CdrEncoder()"], cwd=ROOT, check=True,
                   env={**os.environ, "PYTHONPATH": str(ROOT)})
    startup = time.perf_counter() - t0
    import io

    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(8)
    return stages, total, startup, buf.getvalue()


def _by_stage(st: pstats.Stats, table: tuple, other: str) -> tuple[dict[str, float], float]:
    total = 0.0
    by_stage = {name: 0.0 for name, _ in table}
    by_stage[other] = 0.0
    for (file, _line, _fn), (_cc, _nc, tt, _ct, _callers) in st.stats.items():  # type: ignore[attr-defined]
        total += tt
        for name, keys in table:
            if any(k in file for k in keys):
                by_stage[name] += tt
                break
        else:
            by_stage[other] += tt
    return by_stage, total


# The replay's peak RSS is VmHWM (of this process image only: ru_maxrss would include the
# memory of the bench process it was forked from, e.g. after simulating a long flight).
_MEM_CODE = r"""
import json, os, resource, sys, time
sys.path.insert(0, sys.argv[3])
from flight_state_estimator.replay import pipeline as replay
t0 = time.perf_counter()
s = replay.replay_bag(sys.argv[1], sys.argv[2], force=True, report=sys.argv[4] == "1")
with open("/proc/self/status") as f:
    self_kb = next(int(line.split()[1]) for line in f if line.startswith("VmHWM:"))
child_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
print(json.dumps({"self_mb": self_kb / 1024, "writer_mb": child_kb / 1024,
                  "wall_s": time.perf_counter() - t0, "runtime_s": s["runtime_s"],
                  "duration_s": s["duration_s"], "timing": s["timing"]}))
"""


def peak_rss(bag: Path, out: Path, report: bool = True) -> dict[str, float]:
    """Peak RSS of a replay in a fresh process (and of its bag-writer child)."""
    res = subprocess.run([sys.executable, "-c", _MEM_CODE, str(bag), str(out), str(ROOT),
                          "1" if report else "0"], capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise RuntimeError(res.stderr.strip().splitlines()[-1] if res.stderr else "failed")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _fastest_replay(bag: Path, out: Path, overrides: dict, filter_name: str,
                    repeat: int) -> dict:
    """The summary of the fastest of `repeat` replays with these overrides (no report)."""
    best = None
    for _ in range(max(1, repeat)):
        si = replay.replay_bag(bag, out, overrides, filter_name=filter_name, force=True,
                               report=False)
        if best is None or si["runtime_s"] < best["runtime_s"]:
            best = si
    assert best is not None
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=180.0, help="flight length (s)")
    ap.add_argument("--bag", type=Path, help="use this bag instead of simulating one")
    ap.add_argument("--filters", default="ekf", help="comma-separated filters to time")
    ap.add_argument("--repeat", type=int, default=1,
                    help="time each replay this many times and keep the fastest (noisy machines)")
    ap.add_argument("--long", action="store_true", help="also a 2-hour flight (memory)")
    ap.add_argument("--long-duration", type=float, default=7200.0)
    ap.add_argument("--no-profile", action="store_true")
    ap.add_argument("--memory-only", action="store_true",
                    help="only the peak RSS (of the --duration flight and, with --long, the "
                    "long one): no speed measurements, no profile")
    ap.add_argument("--relinearize", action="store_true",
                    help="also time -p relinearize:=true (three passes) against the single pass")
    ap.add_argument("--jacobian-at-estimate", action="store_true",
                    help="also time -p jacobian_reset_interval:=0.0 (H at the running estimate, "
                    "no lagged reference) against the default")
    ap.add_argument("--no-background", action="store_true",
                    help="also time -p relinearize_after:=0.0 (no background relinearization "
                    "of the flight's start) against the default")
    ap.add_argument("--json", type=Path, help="write the results here")
    args = ap.parse_args(argv)

    work = Path(tempfile.mkdtemp(prefix="bench_replay."))
    results: dict = {"load_average": os.getloadavg(), "cpus": os.cpu_count(),
                     "repeat": args.repeat}
    try:
        bag = args.bag
        if bag is None:
            bag = work / "flight"
            print(f"simulating a {args.duration:g} s flight ...", flush=True)
            results["simulate_s"] = simulate(bag, args.duration)
        info = bagio.bag_info(bag)
        n_msgs = sum(t["count"] for t in info["topics"].values())
        print(f"bag: {bag} ({n_msgs} messages)")

        # decode alone is measured again before each repeat of the replays (side by side:
        # the machine's speed drifts on a shared host), the fastest of all is the reference
        decodes = [] if args.memory_only else [decode_alone(bag)]
        if args.memory_only:
            args.no_profile = True

        for f in [] if args.memory_only else args.filters.split(","):
            s = s2 = None
            wall = wall2 = math.inf
            for i in range(max(1, args.repeat)):  # the fastest of the repeats
                if i or f != args.filters.split(",")[0]:
                    decodes.append(decode_alone(bag))
                t0 = time.perf_counter()
                si = replay.replay_bag(bag, work / f"out_{f}", filter_name=f, force=True)
                if s is None or si["runtime_s"] < s["runtime_s"]:
                    s, wall = si, time.perf_counter() - t0
                t1 = time.perf_counter()
                si = replay.replay_bag(bag, work / f"out_{f}_nobag", filter_name=f, force=True,
                                       report=False, write_bag=False)
                if s2 is None or si["runtime_s"] < s2["runtime_s"]:
                    s2, wall2 = si, time.perf_counter() - t1
            assert s is not None and s2 is not None
            dec_s, dec_cpu, n = min(decodes)
            results["decode_alone_s"] = dec_s
            results["decode_alone_cpu_s"] = dec_cpu
            results["decode_alone_all_s"] = [d[0] for d in decodes]
            results["messages"] = n
            print(f"decode alone (rosbags read + deserialize), fastest of {len(decodes)} runs "
                  f"between the replays: {dec_s:.2f} s wall, {dec_cpu:.2f} s CPU for {n} "
                  f"messages ({dec_s / n * 1e6:.1f} us/message)")
            dur = s["duration_s"]
            row = {
                "flight_s": dur, "runtime_s": s["runtime_s"], "report_s": s["timing"]["report_s"],
                "wall_s": wall, "realtime_x": dur / s["runtime_s"],
                "vs_decode": s["runtime_s"] / dec_s, "timing": s["timing"],
                "runtime_nobag_s": s2["runtime_s"], "realtime_nobag_x": dur / s2["runtime_s"],
                "vs_decode_nobag": s2["runtime_s"] / dec_s, "wall_nobag_s": wall2,
                "bag_ticks": s["output_bag"]["messages_per_topic"],
                "cpu_s": s["timing"]["cpu_s"], "cpu_nobag_s": s2["timing"]["cpu_s"],
                "writer_cpu_s": s["timing"]["bag_writer_process_s"],
            }
            if args.relinearize:  # three passes, timed right after the single pass
                s3 = _fastest_replay(bag, work / f"out_{f}_relin", {"relinearize": True}, f,
                                     args.repeat)
                row["relinearized_runtime_s"] = s3["runtime_s"]
                row["relinearized_vs_single"] = s3["runtime_s"] / s["runtime_s"]
                row["relinearized_realtime_x"] = dur / s3["runtime_s"]
            if args.jacobian_at_estimate:  # the cost of the lagged Jacobian reference
                s4 = _fastest_replay(bag, work / f"out_{f}_jac0",
                                     {"jacobian_reset_interval": 0.0}, f, args.repeat)
                row["jacobian_at_estimate_runtime_s"] = s4["runtime_s"]
                row["default_vs_jacobian_at_estimate"] = s["runtime_s"] / s4["runtime_s"]
            if args.no_background:  # the cost of the background relinearization
                s5 = _fastest_replay(bag, work / f"out_{f}_bg0",
                                     {"relinearize_after": 0.0}, f, args.repeat)
                row["no_background_runtime_s"] = s5["runtime_s"]
                row["default_vs_no_background"] = s["runtime_s"] / s5["runtime_s"]
                row["no_background_vs_decode"] = s5["runtime_s"] / row["runtime_s"] * row[
                    "vs_decode"]
            results[f] = row
            print(f"\n[{f}] replay of {dur:.1f} s of flight:")
            if args.no_background:
                print(f"  no background relinearization: {row['no_background_runtime_s']:.2f} s "
                      f"= {row['no_background_vs_decode']:.2f}x decode; the default takes "
                      f"{row['default_vs_no_background']:.3f}x that (with output bag)")
            if args.jacobian_at_estimate:
                print(f"  H at estimate   : {row['jacobian_at_estimate_runtime_s']:.2f} s; the "
                      f"default (lagged reference) takes "
                      f"{row['default_vs_jacobian_at_estimate']:.3f}x that (with output bag)")
            if args.relinearize:
                print(f"  relinearized    : {row['relinearized_runtime_s']:.2f} s = "
                      f"{row['relinearized_realtime_x']:.1f}x real time, "
                      f"{row['relinearized_vs_single']:.2f}x the single pass (with output bag)")
            print(f"  with output bag : {row['runtime_s']:.2f} s = {row['realtime_x']:.1f}x real "
                  f"time, {row['vs_decode']:.2f}x decode alone "
                  f"(report rendered separately: {row['report_s']:.2f} s)")
            print(f"  without bag     : {row['runtime_nobag_s']:.2f} s = "
                  f"{row['realtime_nobag_x']:.1f}x real time, "
                  f"{row['vs_decode_nobag']:.2f}x decode alone")
            print(f"  CPU time        : {row['cpu_s']:.2f} s replay process (+ "
                  f"{row['writer_cpu_s']:.2f} s bag writer process); without bag "
                  f"{row['cpu_nobag_s']:.2f} s = {dur / row['cpu_nobag_s']:.1f}x real time, "
                  f"{row['cpu_nobag_s'] / dec_cpu:.2f}x decode alone (CPU)")
            print("  stages (s): " + ", ".join(f"{k} {v:.2f}" for k, v in s["timing"].items()))
            print(f"  load average after the runs: {os.getloadavg()[0]:.2f}")
            met = (row["realtime_x"] >= TARGET_REALTIME_X
                   and row["vs_decode"] <= TARGET_VS_DECODE)
            row["targets_met"] = met
            print(f"  targets (>= {TARGET_REALTIME_X:g}x real time and <= {TARGET_VS_DECODE:g}x "
                  f"decode alone, with the output bag): {'met' if met else 'NOT met'}")

        if not args.no_profile:
            f = args.filters.split(",")[0]
            stages, total, top = profile(bag, work / "out_prof", f)
            results["profile"] = {"total_s": total, "stages": stages}
            print(f"\ncProfile ({f}, no output bag, no report; {total:.2f} s under the profiler):")
            for k, v in sorted(stages.items(), key=lambda kv: -kv[1]):
                print(f"  {100 * v / total:5.1f}%  {v:6.2f} s  {k}")
            print(top)
            wstages, wtotal, startup, wtop = profile_writer(bag, work / "out_wprof", f)
            results["profile_writer"] = {"total_s": wtotal, "stages": wstages,
                                         "startup_s": startup}
            print(f"bag writer: start-up (imports) {startup:.2f} s; its work under cProfile "
                  f"{wtotal:.2f} s:")
            for k, v in sorted(wstages.items(), key=lambda kv: -kv[1]):
                print(f"  {100 * v / wtotal:5.1f}%  {v:6.2f} s  {k}")
            print(wtop)

        mem = {}
        print("peak RSS (fresh process, with report and output bag):")
        m = peak_rss(bag, work / "out_mem")
        m["messages"] = n_msgs
        mem[f"{args.duration:g}s"] = m
        print(f"  {args.duration:g} s flight: replay {m['self_mb']:.0f} MB, "
              f"bag writer {m['writer_mb']:.0f} MB ({m['runtime_s']:.1f} s)")
        shutil.rmtree(work / "out_mem", ignore_errors=True)
        if args.long:
            long_bag = work / "long"
            print(f"simulating a {args.long_duration:g} s flight ...", flush=True)
            results["simulate_long_s"] = simulate_long(long_bag, args.long_duration)
            m = peak_rss(long_bag, work / "out_long")
            m["messages"] = sum(t["count"] for t in bagio.bag_info(long_bag)["topics"].values())
            mem[f"{args.long_duration:g}s"] = m
            print(f"  {args.long_duration:g} s flight: replay {m['self_mb']:.0f} MB, "
                  f"bag writer {m['writer_mb']:.0f} MB ({m['runtime_s']:.1f} s, "
                  f"{m['duration_s'] / m['runtime_s']:.1f}x real time)")
        results["memory"] = mem
        results["load_average_end"] = os.getloadavg()
        results["date"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        results["command"] = "bench/bench_replay.py " + " ".join(argv if argv is not None
                                                                 else sys.argv[1:])
        print(f"load average: {results['load_average'][0]:.2f} at the start, "
              f"{results['load_average_end'][0]:.2f} at the end ({os.cpu_count()} CPUs)")
        if args.json:
            args.json.write_text(json.dumps(results, indent=1) + "\n")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
