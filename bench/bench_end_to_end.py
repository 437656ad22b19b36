"""End-to-end time of the ``replay`` command against rosbags reading the same bag.

    .venv/bin/python bench/bench_end_to_end.py                # simulate --seed 3 (180 s, 200 Hz)
    .venv/bin/python bench/bench_end_to_end.py --bag B --repeat 3
    .venv/bin/python bench/bench_end_to_end.py --bag B --root ../other_checkout  # another tree
    .venv/bin/python bench/bench_end_to_end.py --baseline ../old_checkout  # before/after

Measures, side by side in one run (alternating, ``--repeat`` times, the fastest of each
kept: the host's speed drifts):

- the command: ``flight-state-estimator replay BAG --out DIR --force --quiet`` in a fresh
  process (``python -m flight_state_estimator.cli``), start to exit, report and output
  bag included: what a user waits for;
- rosbags alone reading and deserializing every input message (AnyReader), the baseline
  of bench/bench_replay.py, twice: in this process (the bench_replay figure: no start-up,
  rosbags already imported) and in a fresh process (start-up, importing rosbags, loading
  its type store: the same footing as the command);
- where the command's time goes: the start-up (interpreter and imports, measured by
  importing the command's modules in a fresh process), then the replay's own stages from
  its summary.json ``timing`` (estimation, the report);
- the CPU time of the command (with its output-bag writer process) and of the fresh
  rosbags process: on a busy shared host the wall times swing by 2x, the CPU times less.

Targets: the command at least 50x real time, and within 4x rosbags' read and decode of
the same bag. Both ratios are printed (against the fresh-process baseline and against
the in-process one).

``--baseline DIR``: the command of another checkout too (the code before a change),
taking turns with this one in every repeat, against the same decode baselines: the
before/after ratios of one run (the host's speed drifts between runs).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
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
TARGET_REALTIME_X = 50.0
TARGET_VS_DECODE = 4.0

_DECODE = r"""
import sys, time
t0 = time.perf_counter()
from pathlib import Path
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
store = get_typestore(Stores.ROS2_JAZZY)
n = 0
with AnyReader([Path(sys.argv[1])], default_typestore=store) as reader:
    conns = [c for c in reader.connections
             if c.topic in ("/imu/data", "/air_data", "/altitude", "/attitude")]
    for conn, _ts, data in reader.messages(connections=conns):
        reader.deserialize(data, conn.msgtype)
        n += 1
print(n, time.perf_counter() - t0)
"""

_IMPORTS = ("import flight_state_estimator.cli, flight_state_estimator.replay.cli, "
            "flight_state_estimator.replay.pipeline, flight_state_estimator.replay.report")


def _env(root: Path | None = None) -> dict[str, str]:
    env = dict(os.environ)
    first = str(ROOT if root is None else root)
    env["PYTHONPATH"] = os.pathsep.join([first, *filter(None, [env.get("PYTHONPATH")])])
    return env


def _use_root(root: Path) -> None:
    """Time the command of another checkout (before/after comparisons)."""
    global ROOT
    ROOT = root.resolve()


def decode_in_process(bag: Path) -> tuple[float, int]:
    """rosbags alone in this process (as bench_replay.decode_alone): wall s, messages."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    t0 = time.perf_counter()
    n = 0
    with AnyReader([bag], default_typestore=store) as reader:
        conns = [c for c in reader.connections
                 if c.topic in ("/imu/data", "/air_data", "/altitude", "/attitude")]
        for conn, _ts, data in reader.messages(connections=conns):
            reader.deserialize(data, conn.msgtype)
            n += 1
    return time.perf_counter() - t0, n


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def decode_process(bag: Path) -> tuple[float, float]:
    """rosbags alone in a fresh process, start to exit: (wall s, CPU s)."""
    c0, t0 = _children_cpu(), time.perf_counter()
    subprocess.run([sys.executable, "-c", _DECODE, str(bag)], check=True, env=_env(),
                   capture_output=True)
    return time.perf_counter() - t0, _children_cpu() - c0


def command(bag: Path, out: Path, extra: list[str], root: Path | None = None,
            ) -> tuple[float, float, dict]:
    """The replay command (of the checkout ``root``, default ROOT) in a fresh process,
    start to exit: (wall s, CPU s of it and its child processes: the output-bag writer's
    and the report's), and its summary."""
    root = ROOT if root is None else root
    c0, t0 = _children_cpu(), time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "flight_state_estimator.cli", "replay", str(bag),
                        "--out", str(out), "--force", "--quiet", *extra], env=_env(root),
                       capture_output=True, text=True, cwd=root)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
    if r.returncode != 0:
        raise RuntimeError(f"replay failed ({r.returncode}): {r.stderr[-2000:]}")
    return wall, cpu, json.loads((out / "summary.json").read_text())


def startup(root: Path | None = None) -> float:
    """A fresh process importing the command's modules (wall s)."""
    root = ROOT if root is None else root
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", _IMPORTS], check=True, env=_env(root), cwd=root)
    return time.perf_counter() - t0


def _report(label: str, root: Path, runs: dict[str, list[float]], summaries: list,
            dec: dict[str, float], flight: float) -> dict:
    """Print one checkout's figures (the fastest of its runs); its results."""
    best = {k: min(v) for k, v in runs.items()}
    wall, s = min(summaries, key=lambda ws: ws[0])
    tm = s["timing"]
    print(f"{label}: {root}")
    print(f"  replay command (report and bag)        : {best['command']:.2f} s = "
          f"{flight / best['command']:.1f}x real time")
    r_proc = best["command"] / dec["decode_process"]
    r_in = best["command"] / dec["decode_in_process"]
    print(f"  ratio to rosbags, fresh process        : {r_proc:.2f}x")
    print(f"  ratio to rosbags, in process           : {r_in:.2f}x")
    r_cpu = best["command_cpu"] / dec["decode_process_cpu"]
    print(f"  CPU time (less sensitive to a busy host): command {best['command_cpu']:.2f} s "
          f"(its bag writer and report processes included), rosbags in a fresh process "
          f"{dec['decode_process_cpu']:.2f} s: {r_cpu:.2f}x")
    other = wall - tm["replay_s"] - tm.get("report_s", 0.0)
    print("  where the command's time went (fastest run):")
    print(f"    start-up: interpreter and imports      {best['startup']:.2f} s "
          "(a process importing the command's modules)")
    print(f"    replay: reading, estimating, CSV, bag  {tm['replay_s']:.2f} s "
          f"(reading and decoding {tm['read_s']:.2f} s; the bag writer process "
          f"{tm['bag_writer_process_s']:.2f} s beside it)")
    print(f"    report                                 {tm.get('report_s', 0.0):.2f} s")
    print(f"    the rest (start-up, summary, commit)   {other:.2f} s")
    met = flight / best["command"] >= TARGET_REALTIME_X and r_proc <= TARGET_VS_DECODE
    print(f"  targets (>= {TARGET_REALTIME_X:g}x real time, <= {TARGET_VS_DECODE:g}x rosbags "
          f"in a fresh process): {'met' if met else 'NOT met'}; "
          f"in-process ratio {'<=' if r_in <= TARGET_VS_DECODE else '>'} "
          f"{TARGET_VS_DECODE:g}x")
    return {"root": str(root), "runs": runs, "best": best, "timing": tm,
            "realtime_x": flight / best["command"], "vs_decode_process": r_proc,
            "vs_decode_in_process": r_in, "cpu_vs_decode_process": r_cpu, "targets_met": met}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bag", type=Path, help="this bag instead of simulate --seed 3")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=3, help="keep the fastest of N runs")
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--root", type=Path, help="time the command of this checkout "
                    "(default: the one holding this file)")
    ap.add_argument("--baseline", type=Path, help="also time the command of this checkout "
                    "(the code before a change), taking turns with --root's")
    ap.add_argument("replay_args", nargs="*",
                    help="more replay options after --, e.g. -- -p csv_rate:=10")
    args = ap.parse_args(argv)
    if args.root is not None:
        _use_root(args.root)
    roots = {"new": ROOT}
    if args.baseline is not None:
        roots = {"baseline": args.baseline.resolve(), "new": ROOT}
    work = Path(tempfile.mkdtemp(prefix="bench_e2e."))
    res: dict = {"load_average": os.getloadavg(), "cpus": os.cpu_count()}
    try:
        bag = args.bag.resolve() if args.bag is not None else None
        if bag is None:
            bag = work / "B"
            subprocess.run([sys.executable, "-m", "flight_state_estimator.cli", "simulate",
                            "--out", str(bag), "--seed", str(args.seed), "--quiet"],
                           check=True, env=_env(), cwd=ROOT)
        for root in roots.values():  # once each for the compiled kernels' cache
            command(bag, work / "out", list(args.replay_args), root)
        dec_runs: dict[str, list[float]] = {"decode_process": [], "decode_in_process": [],
                                            "decode_process_cpu": []}
        runs = {k: {"command": [], "startup": [], "command_cpu": []} for k in roots}
        summaries: dict[str, list] = {k: [] for k in roots}
        csv_bytes: dict[str, int] = {}
        n_msgs = 0
        for _ in range(max(1, args.repeat)):
            dec, n_msgs = decode_in_process(bag)
            dec_runs["decode_in_process"].append(dec)
            wall, cpu = decode_process(bag)
            dec_runs["decode_process"].append(wall)
            dec_runs["decode_process_cpu"].append(cpu)
            for key, root in roots.items():
                out = work / f"out_{key}"
                wall, cpu, s = command(bag, out, list(args.replay_args), root)
                runs[key]["command"].append(wall)
                runs[key]["command_cpu"].append(cpu)
                summaries[key].append((wall, s))
                runs[key]["startup"].append(startup(root))
                csv_bytes[key] = (out / "estimates.csv").stat().st_size
        dec_best = {k: min(v) for k, v in dec_runs.items()}
        flight = float(summaries["new"][0][1]["duration_s"])
        print(f"bag: {bag} ({n_msgs} input messages, {flight:.1f} s of flight); "
              f"load average {res['load_average'][0]:.2f} on {res['cpus']} CPUs")
        print(f"rosbags read + decode, in this process : {dec_best['decode_in_process']:.2f} s")
        print(f"rosbags read + decode, fresh process   : {dec_best['decode_process']:.2f} s "
              f"(start-up, import, type store included)")
        res.update(flight_s=flight, messages=n_msgs, decode_runs=dec_runs, decode_best=dec_best,
                   csv_bytes=csv_bytes)
        for key, root in roots.items():
            res[key] = _report("checkout" if key == "new" else "baseline checkout", root,
                               runs[key], summaries[key], dec_best, flight)
        # the fields of the single-checkout results, as before
        res.update({k: res["new"][k] for k in ("runs", "best", "timing", "realtime_x",
                                               "vs_decode_process", "vs_decode_in_process",
                                               "cpu_vs_decode_process", "targets_met")})
        if "baseline" in roots:
            b, n = res["baseline"]["best"], res["new"]["best"]
            res["new_over_baseline"] = {k: n[k] / b[k] for k in ("command", "command_cpu",
                                                                 "startup")}
            r = res["new_over_baseline"]
            print(f"new / baseline (same run): command {r['command']:.2f}, its CPU "
                  f"{r['command_cpu']:.2f}, start-up {r['startup']:.2f}; ratio to rosbags "
                  f"(fresh process) {res['baseline']['vs_decode_process']:.2f}x -> "
                  f"{res['new']['vs_decode_process']:.2f}x, real time "
                  f"{res['baseline']['realtime_x']:.1f}x -> {res['new']['realtime_x']:.1f}x")
        res["load_average_end"] = os.getloadavg()
        print(f"load average at the end {res['load_average_end'][0]:.2f}")
        if args.json:
            args.json.write_text(json.dumps(res, indent=1) + "\n")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
