"""The fault-case suite, full version: adversarial inputs through the replay, before and after.

Each case is a simulated flight (flight_state_estimator.sim, seeded) with one fault
injected into its messages (sim/faults.py) or one extreme parameter, replayed through
the command line (``python -m flight_state_estimator.replay.cli``) of a code tree given
with ``--code`` (default: this one), in a subprocess. Recorded per case: the exit code,
a traceback, the one-line refusal, the verdict and its first reasons, the message
accounting (messages == used + dropped; what is left over is "unaccounted"), the rows of
estimates.csv against the IMU messages, the restarts, the instrument errors against the
simulation's truth, the run time; and whether the handling is the expected one (the
right answer, a verdict suspect / failed with its reason, or a clear one-line refusal;
never a traceback, and every message accounted for). The output-folder cases (two
replays to one --out, SIGTERM / SIGHUP, --force beside other files, a failed rename)
run the same way.

    .venv/bin/python eval/fault_cases.py [--code DIR] [--label after] [--duration 60]
        [--cases a,b,...]

merges its results under ``--label`` into eval/results/fault_cases.json and writes the
table of docs/results/fault_cases.md (case, before, after) from the labels ``before``
(the code before the fault handling: ``--code`` a checkout of it) and ``after``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flight_state_estimator.sim import faults as fl  # noqa: E402
from flight_state_estimator.sim import sensors as sim  # noqa: E402

RESULTS = ROOT / "eval" / "results" / "fault_cases.json"
DOC = ROOT / "docs" / "results" / "fault_cases.md"
PYTHON = sys.executable


@dataclass
class Case:
    name: str
    fault: str
    expected: str
    build: Callable[[fl.Streams, float], Any] | None = None
    """Edits the streams (duration given); None: the clean flight."""
    params: tuple[str, ...] = ()
    """-p NAME:=VALUE of the replay."""
    judge: Callable[[dict[str, Any]], bool] | None = None
    """The expected handling, on the outcome (below); None: :func:`answer_ok`."""
    special: str | None = None
    """An output-folder case (run by :func:`run_special`)."""


def _accounted(o: dict[str, Any]) -> bool:
    return o.get("rc") == 0 and o.get("unaccounted") == 0


def answer_ok(o: dict[str, Any]) -> bool:
    """The right answer: rc 0, no traceback, every message accounted for, every row, the
    verdict ok or suspect, errors within 3 sigma of the truth (all but one)."""
    return (_accounted(o) and not o["traceback"] and o["rows_missing"] == 0
            and o["verdict"] in ("ok", "suspect") and o["within_3_sigma"] >= o["errors"] - 1)


def failed_ok(word: str) -> Callable[[dict[str, Any]], bool]:
    def judge(o: dict[str, Any]) -> bool:
        return (_accounted(o) and not o["traceback"] and o["verdict"] == "failed"
                and any(word in r for r in o["reasons"]))
    return judge


def refused_ok(word: str) -> Callable[[dict[str, Any]], bool]:
    def judge(o: dict[str, Any]) -> bool:
        return o["rc"] == 2 and not o["traceback"] and word in (o["refusal"] or "")
    return judge


def dropped_ok(reason: str, min_count: int = 1, answer: bool = True
               ) -> Callable[[dict[str, Any]], bool]:
    def judge(o: dict[str, Any]) -> bool:
        n = sum(d.get(reason, 0) for d in o.get("dropped", {}).values())
        return n >= min_count and (answer_ok(o) if answer else _accounted(o)
                                   and not o["traceback"])
    return judge


def _all(*judges: Callable[[dict[str, Any]], bool]) -> Callable[[dict[str, Any]], bool]:
    return lambda o: all(j(o) for j in judges)


def _restarted(reason: str) -> Callable[[dict[str, Any]], bool]:
    return lambda o: o.get("restarts", {}).get(reason, 0) >= 1


def _no_reason(word: str) -> Callable[[dict[str, Any]], bool]:
    return lambda o: not any(word in r for r in o.get("reasons", []))


def cases() -> list[Case]:
    mid = 0.45  # fraction of the flight where the fault sits
    return [
        Case("clean", "no fault", "the right answer, verdict ok",
             judge=lambda o: answer_ok(o) and o["verdict"] == "ok"),
        Case("stuck_imu_1s", "IMU repeats one sample for 1 s", "repeats dropped as stuck, "
             "treated as a gap (restart), the right answer",
             lambda s, d: fl.stuck_imu(s, mid * d, 1.0),
             judge=_all(dropped_ok("stuck", 150), _no_reason("gated for too long"))),
        Case("stuck_imu_10s", "IMU repeats one sample for 10 s", "as stuck_imu_1s",
             lambda s, d: fl.stuck_imu(s, mid * d, 10.0),
             judge=_all(dropped_ok("stuck", 1500), _no_reason("gated for too long"))),
        Case("jump_forward_60s", "every stamp jumps 60 s ahead", "a counted time_jump_forward "
             "(restart, errors carried on), not a gap; the right answer",
             lambda s, d: fl.time_jump(s, mid * d, 60.0),
             judge=_all(answer_ok, _restarted("time_jump_forward"), _no_reason("gap"))),
        Case("jump_forward_1h", "every stamp jumps 1 h ahead", "as jump_forward_60s",
             lambda s, d: fl.time_jump(s, mid * d, 3600.0),
             judge=_all(answer_ok, _restarted("time_jump_forward"), _no_reason("gap"))),
        Case("zero_stamps_2s", "2 s of zero stamps on every topic", "dropped as bad_stamp, "
             "no gap of 1.7e9 s; the right answer",
             lambda s, d: fl.bad_stamps(s, mid * d, 2.0, 0),
             judge=_all(dropped_ok("bad_stamp", 400), _no_reason("1.7e+09"))),
        Case("negative_stamps_2s", "2 s of negative stamps on every topic",
             "as zero_stamps_2s", lambda s, d: fl.bad_stamps(s, mid * d, 2.0, -5 * 10**9),
             judge=dropped_ok("bad_stamp", 400)),
        Case("aiding_before_imu", "the IMU starts 5 s after the aiding",
             "the aiding before it counted before_init; the right answer",
             lambda s, d: fl.imu_starts_late(s, 5.0),
             judge=dropped_ok("before_init", 600)),
        Case("imu_after_aiding", "the bag holds all aiding first, then the IMU",
             "verdict failed saying most messages were not used",
             lambda s, d: fl.imu_after_aiding(s), judge=failed_ok("not used")),
        Case("imu_gap_30s", "no IMU for 30 s, the aiding continues", "the aiding inside the "
             "gap counted as gap (not queue_overflow), a restart, the right answer",
             lambda s, d: fl.imu_dropout(s, 0.3 * d, 30.0),
             judge=_all(dropped_ok("gap", 3000), _restarted("gap"),
                        lambda o: not any("queue_overflow" in d for d in o["dropped"].values()))),
        Case("imu_jitter_40ms", "IMU receive order jittered by up to 40 ms", "every IMU "
             "sample gives its row (re-sequenced), the right answer",
             lambda s, d: fl.jitter_arrival(s, "imu", 0.04, seed=3), judge=answer_ok),
        Case("wrong_type_connection", "a second, PointStamped connection on /air_data",
             "that connection refused with a warning and counted wrong_type; the right "
             "answer from the Vector3Stamped one",
             lambda s, d: fl.wrong_type_connection(s, "air_data",
                                                   "geometry_msgs/msg/PointStamped", 3),
             judge=dropped_ok("wrong_type", 100)),
        Case("corrupt_100", "100 IMU messages and 100 air data messages corrupt",
             "dropped and counted malformed; the right answer",
             lambda s, d: (fl.corrupt(s, "imu", 100, 1), fl.corrupt(s, "air_data", 100, 2)),
             judge=dropped_ok("malformed", 200)),
        Case("imu_spikes_1pct", "1 % IMU spikes of 50 m/s^2 or 2 rad/s", "dropped and "
             "counted spike; the right answer",
             lambda s, d: fl.imu_spikes(s, 0.01, seed=4), judge=dropped_ok("spike", 100)),
        Case("imu_upside_down", "the IMU mounted upside down", "verdict failed (specific "
             "force along body z of the wrong sign)",
             lambda s, d: fl.imu_upside_down(s), judge=failed_ok("upside down")),
        Case("alpha_3rad", "alpha = 3 rad over the whole flight", "verdict failed (alpha "
             "beyond the vane's range)",
             lambda s, d: fl.constant_channel(s, "air_data", 1, 3.0),
             judge=failed_ok("alpha")),
        Case("V_zero", "V = 0 over the whole flight", "verdict failed (airspeed near zero)",
             lambda s, d: fl.constant_channel(s, "air_data", 0, 0.0),
             judge=failed_ok("airspeed")),
        Case("prior_sigma_1e308", "prior_sigma.bias_ax = 1e308", "a one-line refusal",
             params=("prior_sigma.bias_ax:=1e308",), judge=refused_ok("prior_sigma.bias_ax")),
        Case("initial_sigma_1e308", "initial_sigma.u = 1e308", "a one-line refusal",
             params=("initial_sigma.u:=1e308",), judge=refused_ok("initial_sigma.u")),
        Case("noise_V_1e-300", "noise.V = 1e-300", "a one-line refusal",
             params=("noise.V:=1e-300",), judge=refused_ok("noise.V")),
        Case("process_noise_1e155", "process_noise.u = 1e155", "a one-line refusal",
             params=("process_noise.u:=1e155",), judge=refused_ok("process_noise.u")),
        Case("out_concurrent", "two replays to one --out at once", "the second refused "
             "(one line), the first's result complete", special="concurrent"),
        Case("out_sigterm", "SIGTERM during the replay", "no .out.*.tmp left, exit 143",
             special="sigterm"),
        Case("out_sighup", "SIGHUP during the replay", "no .out.*.tmp left, exit 129",
             special="sighup"),
        Case("out_force_unrelated", "--force on a folder with estimates.csv and other files",
             "only the replay's files replaced, the others kept", special="force"),
        Case("out_force_rename_fails", "--force when the final rename fails",
             "the old folder back in place, no .out.*.old or .tmp left", special="rename"),
    ]


# ------------------------------------------------------------------------------- running
def replay_cmd(code: Path, bag: Path, out: Path, params: tuple[str, ...] = (),
               extra: tuple[str, ...] = ()) -> list[str]:
    cmd = [PYTHON, "-m", "flight_state_estimator.replay.cli", str(bag), "--out", str(out),
           "--no-report", "--no-bag", "--quiet", *extra]
    for p in params:
        cmd += ["-p", p]
    return cmd


def env_for(code: Path) -> dict[str, str]:
    """The replay's environment: ``code`` first on the path (the subprocesses also run
    in it: ``python -m`` and ``-c`` put the working directory first)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(code)
    env.setdefault("MPLBACKEND", "Agg")
    return env


def outcome(rc: int, stderr: str, out: Path, imu_messages: int, wall: float) -> dict[str, Any]:
    """What a replay did, from its exit code, stderr and summary.json."""
    lines = [x for x in stderr.splitlines() if x.strip()]
    o: dict[str, Any] = {
        "rc": rc, "traceback": "Traceback" in stderr, "wall_s": round(wall, 2),
        "refusal": next((x for x in lines if ": error: " in x), None),
        "warnings": [x for x in lines if "warning" in x][:3],
    }
    summary_path = out / "summary.json"
    if rc != 0 or not summary_path.is_file():
        return o
    s = json.loads(summary_path.read_text())
    v = s.get("verdict", {})
    o["verdict"] = v.get("status")
    o["reasons"] = v.get("reasons", [])[:12]
    acc = s.get("accounting", {})
    o["dropped"] = {t: a.get("dropped", {}) for t, a in acc.items()}
    o["unaccounted"] = sum(int(a.get("messages", 0)) - int(a.get("used", 0))
                           - sum(int(n) for r, n in a.get("dropped", {}).items()
                                 if r != "unaccounted")
                           for a in acc.values())
    o["unaccounted"] = abs(o["unaccounted"]) + sum(
        abs(int(a.get("dropped", {}).get("unaccounted", 0))) for a in acc.values())
    imu_acc = acc.get("imu/data", acc.get("/imu/data", {}))
    used_imu = int(imu_acc.get("used", 0))
    rows = int(s.get("estimates", 0))
    o["rows"] = rows
    o["imu_messages"] = imu_messages
    unreported = int(s.get("sequencing", {}).get("unreported_estimates", 0))
    o["rows_missing"] = max(used_imu - rows - unreported, 0)
    o["restarts"] = s.get("restarts", {}).get("count", {})
    es = s.get("error_sigma", {})
    vals = [abs(x) for x in es.values() if x is not None]
    o["errors"] = len(es)
    o["within_3_sigma"] = sum(1 for x in vals if x <= 3.0)
    o["max_error_sigma"] = round(max(vals), 2) if vals else None
    o["runtime_s"] = round(float(s.get("runtime_s", 0.0)), 2)
    o["unreported_estimates"] = s.get("sequencing", {}).get("unreported_estimates")
    return o


def run_case(case: Case, code: Path, work: Path, base: fl.Streams, result: Any,
             duration: float) -> dict[str, Any]:
    if case.special:
        return run_special(case.special, code, work, base, result)
    streams = fl.copy_streams(base)
    if case.build is not None:
        case.build(streams, duration)
    bag = fl.write_streams(work / f"{case.name}_bag", streams, result)
    out = work / f"{case.name}_out"
    t0 = time.perf_counter()
    p = subprocess.run(replay_cmd(code, bag, out, case.params), env=env_for(code),
                       cwd=code, capture_output=True, text=True, timeout=1800)
    o = outcome(p.returncode, p.stderr, out, int(streams["imu"].stamp_ns.size),
                time.perf_counter() - t0)
    return o


def _leftovers(parent: Path, name: str) -> list[str]:
    return sorted(p.name for p in parent.iterdir()
                  if p.name.startswith(f".{name}.") and p.name.endswith((".tmp", ".old")))


def run_special(kind: str, code: Path, work: Path, base: fl.Streams,
                result: Any) -> dict[str, Any]:
    bag = work / "clean_bag"
    if not bag.exists():
        fl.write_streams(bag, fl.copy_streams(base), result)
    parent = work / f"special_{kind}"
    parent.mkdir()
    out = parent / "out"
    env = env_for(code)
    o: dict[str, Any] = {"traceback": False}
    if kind == "concurrent":
        a = subprocess.Popen(replay_cmd(code, bag, out, extra=("--force",)), env=env,
                             cwd=code, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60  # the first one is writing: its temporary folder
        while time.monotonic() < deadline and not _leftovers(parent, "out"):
            time.sleep(0.01)
        b = subprocess.run(replay_cmd(code, bag, out, extra=("--force",)), env=env,
                           cwd=code, capture_output=True, text=True)
        _, a_err = a.communicate(timeout=1800)
        o.update(rc_first=a.returncode, rc_second=b.returncode,
                 second=(b.stderr.strip().splitlines() or [""])[-1],
                 traceback="Traceback" in a_err + b.stderr,
                 complete=(out / "summary.json").is_file() and (out / "estimates.csv").is_file(),
                 leftovers=_leftovers(parent, "out"))
        o["ok"] = (o["rc_first"] == 0 and o["rc_second"] == 2 and o["complete"]
                   and not o["traceback"] and not o["leftovers"])
    elif kind in ("sigterm", "sighup"):
        sig = signal.SIGTERM if kind == "sigterm" else signal.SIGHUP
        a = subprocess.Popen(replay_cmd(code, bag, out), env=env, cwd=code,
                             stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not _leftovers(parent, "out"):
            time.sleep(0.05)
        time.sleep(0.5)
        a.send_signal(sig)
        _, err = a.communicate(timeout=120)
        o.update(rc=a.returncode, traceback="Traceback" in err,
                 leftovers=_leftovers(parent, "out"), out_exists=out.exists(),
                 message=(err.strip().splitlines() or [""])[-1])
        o["ok"] = not o["leftovers"] and not o["out_exists"] and not o["traceback"]
    elif kind == "force":
        out.mkdir()
        (out / "estimates.csv").write_text("t\n")
        (out / "notes.txt").write_text("my notes\n")
        (out / "photos").mkdir()
        (out / "photos" / "a.jpg").write_bytes(b"x")
        p = subprocess.run(replay_cmd(code, bag, out, extra=("--force",)), env=env,
                           cwd=code, capture_output=True, text=True)
        o.update(rc=p.returncode, traceback="Traceback" in p.stderr,
                 kept=sorted(x.name for x in out.iterdir()) if out.exists() else [],
                 leftovers=_leftovers(parent, "out"))
        o["ok"] = (p.returncode == 0 and "notes.txt" in o["kept"] and "photos" in o["kept"]
                   and not o["leftovers"])
    elif kind == "rename":
        out.mkdir()
        (out / "summary.json").write_text("{}\n")
        (out / "estimates.csv").write_text("old\n")
        # the final rename fails: os.rename patched in the replay's process
        script = (
            "import os, sys\n"
            "real = os.rename\n"
            "def rename(a, b, *k, **kw):\n"
            "    if str(a).endswith('.tmp') and str(b).endswith('out'):\n"
            "        raise OSError(28, 'No space left on device')\n"
            "    return real(a, b, *k, **kw)\n"
            "os.rename = rename\n"
            "from flight_state_estimator.replay.cli import main\n"
            "sys.exit(main(sys.argv[1:]))\n")
        cmd = [PYTHON, "-c", script, *replay_cmd(code, bag, out, extra=("--force",))[3:]]
        p = subprocess.run(cmd, env=env, cwd=code, capture_output=True, text=True)
        o.update(rc=p.returncode, traceback="Traceback" in p.stderr,
                 message=(p.stderr.strip().splitlines() or [""])[-1],
                 old_back=(out / "estimates.csv").is_file()
                 and (out / "estimates.csv").read_text() == "old\n",
                 leftovers=_leftovers(parent, "out"))
        o["ok"] = (p.returncode != 0 and not o["traceback"] and o["old_back"]
                   and not o["leftovers"])
    return o


def short(o: dict[str, Any], special: bool) -> str:
    """One table cell."""
    if special:
        keep = {k: v for k, v in o.items() if k not in ("ok",)}
        parts = []
        for k, v in keep.items():
            if v in (None, [], False) and k != "leftovers":
                continue
            parts.append(f"{k} {v}")
        return "; ".join(parts)
    if o.get("traceback"):
        return f"rc {o['rc']}, **traceback**"
    if o.get("rc") != 0:
        return f"rc {o['rc']}: {o.get('refusal') or '(no message)'}"
    bits = [f"rc 0, verdict {o.get('verdict')}"]
    if o.get("reasons"):
        bits.append("(" + o["reasons"][0][:110] + ")")
    lost = {}
    for d in o.get("dropped", {}).values():
        for r, n in d.items():
            if r != "gate":
                lost[r] = lost.get(r, 0) + n
    if lost:
        bits.append("dropped " + ", ".join(f"{r} {n}" for r, n in sorted(lost.items())))
    if o.get("unaccounted"):
        bits.append(f"**{o['unaccounted']} unaccounted**")
    if o.get("rows_missing"):
        bits.append(f"**{o['rows_missing']} rows missing** of {o['imu_messages']}")
    if o.get("restarts"):
        bits.append("restarts " + ", ".join(f"{k} {v}" for k, v in o["restarts"].items()))
    if o.get("errors"):
        bits.append(f"{o['within_3_sigma']}/{o['errors']} errors within 3 sigma "
                    f"(max {o['max_error_sigma']})")
    bits.append(f"{o.get('runtime_s')} s")
    return "; ".join(bits)


def write_doc(data: dict[str, Any]) -> None:
    by = {c.name: c for c in cases()}
    lines = [
        "# Fault cases: adversarial inputs, before and after the fault handling",
        "",
        "Generated by `eval/fault_cases.py` (results in `eval/results/fault_cases.json`). "
        "Each case is a seeded simulated flight "
        f"({data.get('meta', {}).get('duration', '?')} s, seed "
        f"{data.get('meta', {}).get('seed', '?')}) with one fault injected into its "
        "messages (`flight_state_estimator/sim/faults.py`) or one extreme parameter, "
        "replayed with `replay --no-report --no-bag`. *before*: the code before the "
        "fault handling; *after*: this tree. **pass** = the expected handling (the right "
        "answer, a verdict with its reason, or a clear one-line refusal; no traceback; "
        "every message accounted for).",
        "",
        "| case | fault | expected | before | after |",
        "|---|---|---|---|---|",
    ]
    res = data.get("results", {})
    for name, c in by.items():
        cells = []
        for label in ("before", "after"):
            o = res.get(label, {}).get(name)
            if o is None:
                cells.append("-")
                continue
            mark = "**pass**" if o.get("pass") else "fail"
            cells.append(f"{mark}: {short(o, bool(c.special))}".replace("|", "/"))
        lines.append(f"| {name} | {c.fault} | {c.expected} | {cells[0]} | {cells[1]} |")
    lines.append("")
    DOC.write_text("\n".join(lines), encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--code", default=str(ROOT), help="the code tree to replay with")
    ap.add_argument("--label", default="after")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--cases", default="", help="comma-separated names (default: all)")
    ap.add_argument("--keep", action="store_true", help="keep the bags and outputs")
    args = ap.parse_args(argv)
    code = Path(args.code).resolve()
    wanted = [c for c in cases() if not args.cases or c.name in args.cases.split(",")]
    result = sim.simulate_flight(sim.SimConfig(duration=args.duration, seed=args.seed))
    base = fl.streams_from_simulation(result)
    data = json.loads(RESULTS.read_text()) if RESULTS.is_file() else {}
    data.setdefault("results", {}).setdefault(args.label, {})
    data["meta"] = {"duration": args.duration, "seed": args.seed}
    work = Path(tempfile.mkdtemp(prefix="fault_cases_"))
    try:
        for c in wanted:
            t0 = time.perf_counter()
            o = run_case(c, code, work, base, result, args.duration)
            o["pass"] = bool(o.get("ok")) if c.special else bool((c.judge or answer_ok)(o))
            o.pop("ok", None) if not c.special else None
            data["results"][args.label][c.name] = o
            print(f"{c.name:24s} {'pass' if o['pass'] else 'FAIL'}  "
                  f"({time.perf_counter() - t0:.1f} s)  {short(o, bool(c.special))}",
                  flush=True)
    finally:
        if args.keep:
            print(f"kept in {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)
    RESULTS.write_text(json.dumps(data, indent=1, default=float) + "\n", encoding="utf-8")
    write_doc(data)
    return 0


if __name__ == "__main__":
    sys.exit(main())
