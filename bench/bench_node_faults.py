"""The live node under faulty input: a junk flood, an IMU burst, and its memory over a long run.

    .venv/bin/python bench/bench_node_faults.py [--duration 60] [--cases clean,flood_nan,...]
                                                [--flood-rate 5000] [--flood-from 15]
                                                [--flood-seconds 30] [--burst-at 25]
                                                [--burst-n 10000] [--domain 70] [--json FILE]
    .venv/bin/python bench/bench_node_faults.py --memory 3600 [--rss-every 30] [--json FILE]
    .venv/bin/python bench/bench_node_faults.py --markdown OUT.md --faults F.json
                                                [--memory-json M.json] [--replay-json R.json]

Reuses bench_node.py's processes: its publisher streams the simulated flight (seed 1;
1 kHz IMU, 100 Hz air data and attitude, 50 Hz altitude) in real time as raw CDR on the
contract's inputs, the node runs as shipped (``python -m flight_state_estimator.ros.node``,
events executor) in its own process, and its subscriber records the arrival of every
``state`` and the node's last ``/diagnostics``. Every case is one run of the same stream
in the same invocation, one after the other:

- ``clean``: the stream alone (the baseline of the ratios);
- ``flood_nan``: a second publisher (its own process and participant) sends
  ``--flood-rate`` Imu messages per second on /imu/data for ``--flood-seconds`` from
  ``--flood-from`` s of the stream: the stream's first Imu with NaN rates and
  accelerations, stamped on the stream's clock (the node must drop them as non_finite);
- ``flood_bytes``: the same rate of random bytes published raw on /imu/data (seeded;
  half of them with a valid CDR encapsulation header; dropped as malformed);
- ``flood_wrong_type``: the same rate of Vector3Stamped bytes (another input type's
  layout: the stream's air data) published raw on /imu/data (dropped as wrong_type);
- ``burst``: the ``--burst-n`` IMU messages from ``--burst-at`` s on are held back by
  the stream's publisher and published back to back, as fast as it can, when the last
  of them is due (a driver that stalls, then flushes its backlog); the other inputs keep
  their real-time schedule.

Per case: the states' rate (states per second of stamps, in the fault window and after
it) and the latency from the IMU publish to the state's arrival (p50, p99, max; the
subscriber's clock and the publisher's are CLOCK_MONOTONIC), the node's CPU (% of a core,
over the fault window and over the stream) and RSS, each against the clean run's same
window (ratios); and the accounting from the node's last /diagnostics per input:
``messages == used + dropped_*`` (balanced), what the publishers sent against what the
node counted (lost before the node) and ``missing_estimated`` (the node's estimate of the
stream's messages lost, from the holes in their stamps). The junk is told apart from the
stream's messages by its drop reason (non_finite, malformed, wrong_type: the stream has
none). The 1-minute load average is sampled during every run.

``--memory D``: one live run of D s (the 180 s flight flown end to end ceil(D/180)
times, each copy stamped 180 s later), the node's RSS sampled every ``--rss-every`` s:
peak, and the slope (MB/h, least squares) after the first 5 minutes and over the last
half. The JSON is rewritten after every sample, so a run cut short keeps its record.

``--markdown``: the results page from the JSON files (faults, memory, and
bench_replay.py's --json for the replay's memory).

About 800 lines: the fault cases, the memory runs and the page they generate share
bench_node.py's processes and one record format, kept in one script.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "bench"), str(ROOT)]
# the processes it starts import this tree's package, wherever it is installed from
os.environ["PYTHONPATH"] = os.pathsep.join(
    [str(ROOT), *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))])
import bench_node as B  # noqa: E402, N812

CASES = ("clean", "flood_nan", "flood_bytes", "flood_wrong_type", "burst")
JUNK_REASON = {"flood_nan": "non_finite", "flood_bytes": "malformed",
               "flood_wrong_type": "wrong_type"}
MEMORY_BASE_S = 180.0
SETTLE_S = 3.0
"""The publisher waits this long after every input has a subscriber (on a loaded host
the node's side of the match can take longer, and what is sent before is lost unseen)."""


# ------------------------------------------------------------------ junk publisher
def junk_payloads(case: str, stream: Path, seed: int) -> tuple[list[bytes], bool]:
    """Templates of the junk (bytes) and whether their stamp is spliced in (bytes 4:12)."""
    z = np.load(stream, allow_pickle=True)
    kinds, datas = z["kind"], z["data"]
    if case == "flood_nan":
        from rclpy.serialization import deserialize_message, serialize_message
        from sensor_msgs.msg import Imu

        m = deserialize_message(bytes(datas[np.flatnonzero(kinds == "imu")[0]]), Imu)
        nan = float("nan")
        m.angular_velocity.x = m.angular_velocity.y = m.angular_velocity.z = nan
        m.linear_acceleration.x = m.linear_acceleration.y = m.linear_acceleration.z = nan
        return [bytes(serialize_message(m))], True
    if case == "flood_wrong_type":
        return [bytes(datas[np.flatnonzero(kinds == "air_data")[0]])], True
    rng = np.random.default_rng(seed)
    out = []
    for i in range(1024):
        b = bytearray(rng.integers(0, 256, int(rng.integers(8, 400)), dtype=np.uint8).tobytes())
        if i % 2 and len(b) >= 4:
            b[:4] = b"\x00\x01\x00\x00"  # a CDR header, then garbage
        out.append(bytes(b))
    return out, False


def role_junk(case: str, stream: Path, start: Path, out: Path, rate: float, t_from: float,
              seconds: float, seed: int) -> None:
    """A second publisher: ``rate`` junk messages per second on /imu/data, raw, from
    ``t_from`` s of the stream (its clock from ``start``, written by the publisher)."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu

    payloads, stamped = junk_payloads(case, stream, seed)
    rclpy.init()
    node = rclpy.create_node("bench_junk")
    pub = node.create_publisher(Imu, B.TOPICS["imu"],
                                QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    end = time.monotonic() + 60
    while pub.get_subscription_count() == 0 or not start.exists():
        if time.monotonic() > end:
            raise SystemExit("junk: no subscriber or no stream start")
        time.sleep(0.05)
    time.sleep(0.05)
    st = json.loads(start.read_text())
    w0, s0 = int(st["w0_ns"]), int(st["s0_ns"])
    mono = time.monotonic_ns
    a = w0 + int(t_from * 1e9)
    n_total = round(rate * seconds)
    period = 1e9 / rate
    pack = struct.Struct("<iI").pack_into
    bufs = [bytearray(p) for p in payloads]
    d = a - mono()
    if d > 0:
        time.sleep(d * 1e-9)
    first = mono()
    n = 0
    while n < n_total:
        now = mono()
        due = min(n_total, int((now - a) / period) + 1)
        while n < due:
            b = bufs[n % len(bufs)]
            if stamped:
                s = s0 + (mono() - w0)
                pack(b, 4, s // 1_000_000_000, s % 1_000_000_000)
            pub.publish(bytes(b))
            n += 1
        time.sleep(0.001)
    last = mono()
    out.write_text(json.dumps({"sent": n, "first_ns": first, "last_ns": last,
                               "achieved_rate": n / max((last - first) * 1e-9, 1e-9)}))
    time.sleep(0.5)
    node.destroy_node()
    rclpy.try_shutdown()


# ------------------------------------------------------------------ one run
def _sample(proc, rows: list, t0: float) -> None:
    ct = proc.cpu_times()
    rows.append((time.monotonic() - t0, ct.user + ct.system, proc.memory_info().rss,
                 os.getloadavg()[0]))


def run_case(case: str, a: argparse.Namespace, tmp: Path, stream: Path) -> dict:
    """One run of the stream with this case's fault; the raw records for the analysis."""
    import psutil

    env = B._env(a.domain)
    py = sys.executable
    d = tmp / case
    d.mkdir()
    cmd = [py, "-m", "flight_state_estimator.ros.node", "--executor", "events", "--ros-args",
           "-p", f"publish_rate:={a.publish_rate}"]
    node = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                            stderr=open(d / "node.log", "wb"))
    sub_out, pub_out, start = d / "sub.npz", d / "pub.npz", d / "start.json"
    sub = subprocess.Popen([py, B.__file__, "--role", "subscriber", "--duration",
                            str(a.duration + 14.0 + SETTLE_S), "--out", str(sub_out)], env=env)
    time.sleep(3.0)
    proc = psutil.Process(node.pid)
    pcmd = [py, B.__file__, "--role", "publisher", "--stream", str(stream), "--out",
            str(pub_out), "--start-out", str(start), "--settle", str(SETTLE_S)]
    if case == "burst":
        pcmd += ["--burst-at", str(a.burst_at), "--burst-n", str(a.burst_n)]
    t0 = time.monotonic()
    pub = subprocess.Popen(pcmd, env=env)
    junk = None
    if case in JUNK_REASON:
        junk = subprocess.Popen([py, __file__, "--role", "junk", "--case", case, "--stream",
                                 str(stream), "--start", str(start), "--out",
                                 str(d / "junk.json"), "--flood-rate", str(a.flood_rate),
                                 "--flood-from", str(a.flood_from), "--flood-seconds",
                                 str(a.flood_seconds), "--seed", str(a.seed)], env=env)
    rows: list = []
    while pub.poll() is None:
        try:
            _sample(proc, rows, t0)
        except psutil.NoSuchProcess:
            break
        time.sleep(0.5)
    _sample(proc, rows, t0)
    if junk is not None:
        junk.wait(60)
    sub.wait(a.duration + 60)
    node.send_signal(signal.SIGINT)
    rc = node.wait(20)
    st = json.loads(start.read_text())
    return {"case": case, "pub": dict(np.load(pub_out, allow_pickle=True)),
            "sub": dict(np.load(sub_out)), "diag": json.loads(sub_out.with_suffix(".diag.json")
                                                          .read_text()),
            "junk": json.loads((d / "junk.json").read_text()) if junk is not None else None,
            "rows": np.array(rows), "t0": t0, "w0_ns": int(st["w0_ns"]),
            "s0_ns": int(st["s0_ns"]), "node_exit_code": rc,
            "node_log_tail": (d / "node.log").read_text(errors="replace")[-2000:]}


# ------------------------------------------------------------------ analysis
def _latencies(raw: dict) -> tuple[np.ndarray, np.ndarray]:
    """(IMU stamp ns, latency ms) of every state received, matched to its IMU sample."""
    p, s = raw["pub"], raw["sub"]
    imu = p["kind"] == "imu"
    st, pub_ns = p["stamp"][imu].astype(np.int64), p["pub_ns"][imu].astype(np.int64)
    order = np.argsort(st)
    st, pub_ns = st[order], pub_ns[order]
    m = B.nearest_stamps(s["stamp"], st)
    ok = m > 0
    m, recv = m[ok], s["recv_ns"][ok].astype(np.int64)
    m, first = np.unique(m, return_index=True)  # a stamp once (published stamps increase)
    recv = recv[first]
    lat = (recv - pub_ns[np.searchsorted(st, m)]) * 1e-6
    return m, lat


def window_metrics(raw: dict, a_s: float, b_s: float, publish_rate: float) -> dict:
    """States stamped in [a_s, b_s) s of the stream: rate, latency; the node's CPU over
    the wall time those stamps were due."""
    m, lat = _latencies(raw)
    s0 = raw["s0_ns"]
    sel = (m >= s0 + int(a_s * 1e9)) & (m < s0 + int(b_s * 1e9))
    x = lat[sel]
    rows = raw["rows"]
    # wall (s since t0) of the window: the publisher's w0 + stream offset
    wa = (raw["w0_ns"] * 1e-9 - raw["t0"]) + a_s
    wb = (raw["w0_ns"] * 1e-9 - raw["t0"]) + b_s
    cpu = rss = load = None
    if rows.size:
        i = np.searchsorted(rows[:, 0], [wa, wb])
        i0, i1 = int(min(i[0], len(rows) - 1)), int(min(i[1], len(rows) - 1))
        if i1 > i0:
            cpu = round(100.0 * (rows[i1, 1] - rows[i0, 1]) / (rows[i1, 0] - rows[i0, 0]), 1)
            rss = round(float(rows[i0:i1 + 1, 2].max()) / 2**20, 1)
            load = round(float(rows[i0:i1 + 1, 3].mean()), 2)
    expected = (b_s - a_s) * (publish_rate if publish_rate > 0 else B.RATES["imu"])
    return {"from_s": a_s, "to_s": b_s, "states": int(x.size),
            "state_rate_hz": round(x.size / (b_s - a_s), 2),
            "states_of_expected": round(x.size / expected, 4) if expected else None,
            "latency_ms": {"p50": _r(np.percentile(x, 50)) if x.size else None,
                           "p99": _r(np.percentile(x, 99)) if x.size else None,
                           "max": _r(x.max()) if x.size else None},
            "node_cpu_percent": cpu, "node_peak_rss_mb": rss, "load_avg_1min": load}


def _r(x: float, n: int = 3) -> float:
    return round(float(x), n)


def accounting(raw: dict) -> dict:
    """Per input: the node's accounting, balanced or not, against what was sent."""
    p, diag = raw["pub"], raw["diag"]
    sent = json.loads(str(p["sent"]))
    out = {}
    case = raw["case"]
    junk_sent = raw["junk"]["sent"] if raw["junk"] else 0
    for kind, topic in B.TOPICS.items():
        d = next((v for name, v in diag.items() if name.endswith(f"input {topic}")), {})
        if not d:
            out[kind] = {"error": "no diagnostics"}
            continue
        dropped = {k[len("dropped_"):]: int(v) for k, v in d.items() if k.startswith("dropped_")}
        messages, used = int(d["messages"]), int(d["used"])
        junk_reason = JUNK_REASON.get(case) if kind == "imu" else None
        junk_recv = dropped.get(junk_reason, 0) if junk_reason else 0
        stream_recv = messages - junk_recv
        r = {"sent": sent[kind], "junk_sent": junk_sent if junk_reason else 0,
             "messages": messages, "used": used, "dropped": dropped,
             "balanced": messages == used + sum(dropped.values())
             and "unaccounted" not in dropped,
             "received": int(d.get("received", -1)),
             "stream_received": stream_recv, "stream_lost": sent[kind] - stream_recv,
             "missing_estimated": int(d.get("missing_estimated", 0))}
        if kind == "imu":
            r["imu_gaps"] = int(d.get("imu_gaps", 0))
            r["longest_gap_s"] = round(float(d.get("longest_gap_s", 0.0)), 4)
        if junk_reason:
            r["junk_received"] = junk_recv
            r["junk_lost"] = junk_sent - junk_recv
        out[kind] = r
    return out


def analyse(raws: dict[str, dict], a: argparse.Namespace) -> list[dict]:
    windows = {"flood": (a.flood_from, a.flood_from + a.flood_seconds),
               # the stall, the flush when its last message is due, and 2 s after it
               "burst": (a.burst_at, a.burst_at + a.burst_n / B.RATES["imu"] + 2.0)}
    stream_win = (B.WARMUP_S, a.duration)
    base = raws.get("clean")
    results = []
    for case, raw in raws.items():
        kind = "burst" if case == "burst" else "flood"
        fa, fb = windows[kind]
        after = (min(fb + 1.0, a.duration), a.duration)
        res = {"case": case, "window": kind if case != "clean" else "flood and burst",
               "whole": window_metrics(raw, *stream_win, a.publish_rate)}
        if case == "clean":
            res["flood_window"] = window_metrics(raw, *windows["flood"], a.publish_rate)
            res["burst_window"] = window_metrics(raw, *windows["burst"], a.publish_rate)
        else:
            res["fault_window"] = window_metrics(raw, fa, fb, a.publish_rate)
            res["after_window"] = window_metrics(raw, *after, a.publish_rate)
            if base is not None:
                ref = window_metrics(base, fa, fb, a.publish_rate)
                ref_after = window_metrics(base, *after, a.publish_rate)
                res["ratios_vs_clean"] = {"fault_window": ratios(res["fault_window"], ref),
                                          "after_window": ratios(res["after_window"],
                                                                 ref_after)}
        res["accounting"] = accounting(raw)
        filt = next((v for n, v in raw["diag"].items() if n.endswith(": filter")), {})
        res["filter"] = {k: filt.get(k) for k in ("verdict", "overloaded", "load",
                                                  "background_relinearization", "imu_steps",
                                                  "published", "internal_errors",
                                                  "last_event")}
        res["filter"].update({k: v for k, v in filt.items() if k.startswith("verdict_")})
        res["diagnostics_last"] = raw["diag"]
        res["junk"] = raw["junk"]
        p = raw["pub"]
        late = p["late_ns"][~p["deferred"]] * 1e-6 if "deferred" in p else p["late_ns"] * 1e-6
        res["publisher_late_ms"] = B._pct(late)
        res["node_exit_code"] = raw["node_exit_code"]
        if raw["node_exit_code"] != 0:
            res["node_log_tail"] = raw["node_log_tail"]
        results.append(res)
    return results


def ratios(x: dict, ref: dict) -> dict:
    def q(u, v):
        return round(u / v, 3) if u is not None and v else None
    return {"state_rate": q(x["state_rate_hz"], ref["state_rate_hz"]),
            "latency_p50": q(x["latency_ms"]["p50"], ref["latency_ms"]["p50"]),
            "latency_p99": q(x["latency_ms"]["p99"], ref["latency_ms"]["p99"]),
            "node_cpu": q(x["node_cpu_percent"], ref["node_cpu_percent"])}


def fault_table(results: list[dict]) -> str:
    lines = ["| case | window (s of stream) | states/s | x clean | latency p50 ms | x clean "
             "| p99 ms | x clean | node CPU % | x clean | load |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        if r["case"] == "clean":
            for name in ("flood_window", "burst_window"):
                w = r[name]
                lines.append(_row("clean", w, None))
            continue
        for name in ("fault_window", "after_window"):
            w = r[name]
            rat = r.get("ratios_vs_clean", {}).get(name)
            lines.append(_row(r["case"] + (" (after)" if name == "after_window" else ""), w,
                              rat))
    return "\n".join(lines)


def _row(name: str, w: dict, rat: dict | None) -> str:
    def f(v):
        return "-" if v is None else f"{v:g}"
    lt = w["latency_ms"]
    rat = rat or {}
    return (f"| {name} | {w['from_s']:g}-{w['to_s']:g} | {f(w['state_rate_hz'])} | "
            f"{f(rat.get('state_rate'))} | {f(lt['p50'])} | {f(rat.get('latency_p50'))} | "
            f"{f(lt['p99'])} | {f(rat.get('latency_p99'))} | {f(w['node_cpu_percent'])} | "
            f"{f(rat.get('node_cpu'))} | {f(w['load_avg_1min'])} |")


def accounting_table(results: list[dict]) -> str:
    lines = ["| case | input | sent (stream + junk) | messages | used | dropped | balanced "
             "| stream lost | missing_estimated | junk lost |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        for kind, x in r["accounting"].items():
            if "error" in x:
                lines.append(f"| {r['case']} | {kind} | {x['error']} |||||||")
                continue
            if kind != "imu" and not any(x["dropped"].values()) and x["stream_lost"] == 0 \
                    and not x["missing_estimated"] and x["balanced"]:
                continue  # the quiet inputs: one line per case below
            drop = ", ".join(f"{k} {v}" for k, v in sorted(x["dropped"].items()) if v) or "0"
            sent = f"{x['sent']} + {x['junk_sent']}" if x["junk_sent"] else f"{x['sent']}"
            lines.append(f"| {r['case']} | {kind} | {sent} | {x['messages']} | {x['used']} | "
                         f"{drop} | {'yes' if x['balanced'] else '**no**'} | "
                         f"{x['stream_lost']} | {x['missing_estimated']} | "
                         f"{x.get('junk_lost', '-')} |")
        quiet = [k for k, x in r["accounting"].items() if k != "imu" and "error" not in x
                 and not any(x["dropped"].values()) and x["stream_lost"] == 0
                 and not x["missing_estimated"] and x["balanced"]]
        if quiet:
            lines.append(f"| {r['case']} | {', '.join(quiet)} | all received, all used "
                         "||||yes| 0 | 0 | - |")
    return "\n".join(lines)


def run_faults(a: argparse.Namespace) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="bench_node_faults_"))
    try:
        stream = tmp / "stream.npz"
        t = time.monotonic()
        B.make_stream(a.duration, stream)
        print(f"simulated {a.duration:g} s of flight in {time.monotonic() - t:.1f} s; load "
              f"average {' '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)
        raws = {}
        for case in a.cases.split(","):
            t = time.monotonic()
            raws[case] = run_case(case, a, tmp, stream)
            print(f"{case}: {time.monotonic() - t:.0f} s, load {os.getloadavg()[0]:.2f}",
                  flush=True)
        results = analyse(raws, a)
    finally:
        if a.keep:
            print(f"work directory kept: {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    return {"kind": "faults", "date": _now(), "host": _host(),
            "command": "bench/bench_node_faults.py " + " ".join(sys.argv[1:]),
            "settings": {k: getattr(a, k) for k in ("duration", "publish_rate", "flood_rate",
                                                     "flood_from", "flood_seconds",
                                                     "burst_at", "burst_n", "seed")},
            "load_avg_end": [round(x, 2) for x in os.getloadavg()], "results": results}


# ------------------------------------------------------------------ memory
def slope_mb_per_h(t: np.ndarray, rss_mb: np.ndarray) -> float | None:
    if t.size < 3 or t[-1] - t[0] <= 0:
        return None
    return round(float(np.polyfit(t, rss_mb, 1)[0]) * 3600.0, 2)


def memory_summary(samples: list[list[float]], duration: float) -> dict:
    x = np.array(samples, dtype=float) if samples else np.zeros((0, 4))
    out: dict = {"samples": len(samples), "planned_s": duration}
    if not len(x):
        return out
    t, rss = x[:, 0], x[:, 2]
    out["measured_s"] = round(float(t[-1]), 1)
    out["peak_rss_mb"] = round(float(rss.max()), 1)
    marks = sorted({0, len(t) - 1, *(int(np.argmin(np.abs(t - m)))
                                      for m in np.arange(300.0, t[-1], 300.0))})
    out["rss_mb_at"] = {f"{t[i]:.0f}s": round(float(rss[i]), 1) for i in marks}
    after = t >= 300.0
    out["slope_mb_per_h_after_5min"] = slope_mb_per_h(t[after], rss[after])
    after10 = t >= 600.0
    out["slope_mb_per_h_after_10min"] = slope_mb_per_h(t[after10], rss[after10])
    half = t >= t[-1] / 2
    out["slope_mb_per_h_last_half"] = slope_mb_per_h(t[half], rss[half])
    out["rss_mb_5min_to_end"] = ([round(float(rss[after].min()), 1),
                                  round(float(rss[after].max()), 1)] if after.any() else None)
    out["node_cpu_percent_mean"] = (round(100.0 * (x[-1, 1] - x[0, 1]) / (t[-1] - t[0]), 1)
                                    if t[-1] > t[0] else None)
    out["load_avg_1min_mean"] = round(float(x[:, 3].mean()), 2)
    out["load_avg_1min_range"] = [round(float(x[:, 3].min()), 2),
                                  round(float(x[:, 3].max()), 2)]
    return out


def run_memory(a: argparse.Namespace) -> dict:
    import psutil

    tmp = Path(tempfile.mkdtemp(prefix="bench_node_mem_"))
    env = B._env(a.domain)
    py = sys.executable
    loops = max(1, math.ceil(a.memory / MEMORY_BASE_S))
    rec: dict = {"kind": "memory", "date": _now(), "host": _host(),
                 "command": "bench/bench_node_faults.py " + " ".join(sys.argv[1:]),
                 "publish_rate": a.publish_rate, "base_flight_s": MEMORY_BASE_S,
                 "loops": loops, "rss_every_s": a.rss_every, "load_avg_start":
                 [round(x, 2) for x in os.getloadavg()]}
    samples: list[list[float]] = []

    def save(final: bool = False) -> None:
        rec["summary"] = memory_summary(samples, loops * MEMORY_BASE_S)
        rec["finished"] = final
        rec["samples_t_s_cpu_s_rss_mb_load"] = [[round(v, 2) for v in s] for s in samples]
        if a.json:
            Path(a.json).write_text(json.dumps(rec, indent=1) + "\n")

    try:
        stream = tmp / "stream.npz"
        B.make_stream(MEMORY_BASE_S, stream)
        node = subprocess.Popen([py, "-m", "flight_state_estimator.ros.node", "--executor",
                                 "events", "--ros-args", "-p",
                                 f"publish_rate:={a.publish_rate}"], env=env,
                                stdout=subprocess.DEVNULL, stderr=open(tmp / "node.log", "wb"))
        sub = subprocess.Popen([py, B.__file__, "--role", "subscriber", "--duration",
                                str(loops * MEMORY_BASE_S + 16.0 + SETTLE_S), "--out",
                                str(tmp / "sub.npz")], env=env)
        time.sleep(3.0)
        proc = psutil.Process(node.pid)
        start = tmp / "start.json"
        pub = subprocess.Popen([py, B.__file__, "--role", "publisher", "--stream", str(stream),
                                "--out", str(tmp / "pub.npz"), "--start-out", str(start),
                                "--loops", str(loops), "--settle", str(SETTLE_S)], env=env)
        while not start.exists() and pub.poll() is None:
            time.sleep(0.05)
        w0 = json.loads(start.read_text())["w0_ns"] * 1e-9
        next_t = 0.0
        while pub.poll() is None:
            now = time.monotonic() - w0
            if now >= next_t:
                ct = proc.cpu_times()
                samples.append([now, ct.user + ct.system, proc.memory_info().rss / 2**20,
                                os.getloadavg()[0]])
                next_t += a.rss_every
                save()
                s = samples[-1]
                print(f"t={s[0]:.0f} s rss={s[2]:.1f} MB load={s[3]:.2f}", flush=True)
            time.sleep(0.5)
        ct = proc.cpu_times()
        samples.append([time.monotonic() - w0, ct.user + ct.system,
                        proc.memory_info().rss / 2**20, os.getloadavg()[0]])
        sub.wait(120)
        node.send_signal(signal.SIGINT)
        rec["node_exit_code"] = node.wait(20)
        diag = json.loads((tmp / "sub.diag.json").read_text())
        sent = json.loads(str(np.load(tmp / "pub.npz", allow_pickle=True)["sent"]))
        acc = {}
        for kind, topic in B.TOPICS.items():
            d = next((v for n, v in diag.items() if n.endswith(f"input {topic}")), {})
            dropped = {k[8:]: int(v) for k, v in d.items() if k.startswith("dropped_")}
            acc[kind] = {"sent": sent[kind], "messages": int(d.get("messages", -1)),
                         "used": int(d.get("used", -1)), "dropped": dropped,
                         "missing_estimated": int(d.get("missing_estimated", 0)),
                         "balanced": int(d.get("messages", -1)) == int(d.get("used", -1))
                         + sum(dropped.values())}
        rec["accounting"] = acc
        filt = next((v for n, v in diag.items() if n.endswith(": filter")), {})
        rec["filter"] = {k: filt.get(k) for k in ("verdict", "imu_steps", "published",
                                                  "background_relinearization", "time_jumps",
                                                  "internal_errors", "overloaded")}
        rec["diagnostics_last"] = diag
        rec["states_received"] = int(np.load(tmp / "sub.npz")["stamp"].size)
        save(final=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return rec


# ------------------------------------------------------------------ markdown
def _now() -> str:
    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")


def _host() -> str:
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs"


def markdown(faults: dict | None, memory: dict | None, replay: list[dict] | None) -> str:
    out = ["# The live node under faulty input: junk flood, IMU burst, memory", "",
           "Generated by `bench/bench_node_faults.py --markdown OUT --faults "
           "bench/results/node_faults.json --memory-json bench/results/node_memory.json "
           "--replay-json bench/results/replay_memory.json` from the records the benchmark "
           "runs wrote with `--json` (do not edit by hand: rerun them). Separate processes "
           "on real DDS "
           "(localhost): bench_node.py's publisher streams a simulated flight (1 kHz IMU, "
           "100 Hz air data and attitude, 50 Hz altitude) in real time, the node runs as "
           "shipped (events executor), a subscriber records every `state` and the last "
           "`/diagnostics`. The host has 2 CPUs shared with other work: the load average "
           "is given with every number.", ""]
    if faults:
        s = faults["settings"]
        out += ["## Junk flood and IMU burst", "",
                f"`{faults['command']}`, {faults['date']}, {faults['host']}; load average "
                f"at the end {' '.join(str(x) for x in faults['load_avg_end'])}.", "",
                f"A {s['duration']:g} s flight, node `publish_rate` {s['publish_rate']:g} Hz; "
                f"each case is one run, one after the other in the same invocation. The floods "
                f"send {s['flood_rate']:g} messages/s on /imu/data from a second publisher "
                f"(its own process) from {s['flood_from']:g} s for {s['flood_seconds']:g} s of "
                f"the stream: `flood_nan` Imu messages with NaN rates and accelerations "
                f"stamped on the stream's clock, `flood_bytes` random bytes (seed "
                f"{s['seed']}; half with a CDR header), `flood_wrong_type` Vector3Stamped "
                f"bytes (another input's layout). `burst`: the {s['burst_n']} IMU messages "
                f"from {s['burst_at']:g} s on held back by the stream's publisher and "
                f"published back to back when the last is due; the other inputs on time.", "",
                "Real time: states per second of stamps and latency (IMU publish to the "
                "state's arrival) of the states stamped in the window, the node's CPU over "
                "it; `x clean` is the ratio to the clean run's same window; `(after)` is "
                "from 1 s after the window to the end. The clean run's two rows are the "
                "flood and the burst windows.", "",
                fault_table(faults["results"]), "",
                "Accounting, from the node's last `/diagnostics` per input: `messages == "
                "used + dropped` (balanced), the stream's messages sent against those the "
                "node counted (stream lost: lost before the node, in the best-effort "
                "transport or its queue of 1000), and the node's `missing_estimated` (its "
                "estimate of those, from the holes in the stamps). The junk is counted by "
                "its drop reason (`non_finite`, `malformed`, `wrong_type`; the clean stream "
                "has none).", "", accounting_table(faults["results"]), ""]
        out += _fault_findings(faults)
    if memory:
        m = memory["summary"]
        if memory.get("samples_t_s_cpu_s_rss_mb_load"):  # from the samples, as now computed
            m = memory_summary(memory["samples_t_s_cpu_s_rss_mb_load"], m["planned_s"])
        out += ["## Memory over a long live run", "",
                f"`{memory['command']}`, {memory['date']}, {memory['host']}: the 180 s "
                f"flight flown {memory['loops']} times end to end (each copy stamped 180 s "
                f"later), node `publish_rate` {memory['publish_rate']:g} Hz, its RSS sampled "
                f"every {memory['rss_every_s']:g} s. Measured for "
                f"**{m.get('measured_s', 0):g} s** ({m.get('measured_s', 0) / 60:.1f} min) of "
                f"a planned {m['planned_s']:g} s"
                + ("" if memory.get("finished") else " (cut short: the record up to then)")
                + f"; load average {m.get('load_avg_1min_mean')} mean, range "
                f"{m.get('load_avg_1min_range')}.", "",
                "| peak RSS | RSS from 5 min to the end (min, max) | slope after 5 min | "
                "after 10 min | over the last half | node CPU |", "|---|---|---|---|---|---|",
                f"| {m.get('peak_rss_mb')} MB | {m.get('rss_mb_5min_to_end')} MB | "
                f"{m.get('slope_mb_per_h_after_5min')} MB/h | "
                f"{m.get('slope_mb_per_h_after_10min')} MB/h | "
                f"{m.get('slope_mb_per_h_last_half')} MB/h | "
                f"{m.get('node_cpu_percent_mean')} % |", "",
                "RSS at: " + ", ".join(f"{k} {v} MB" for k, v in m.get("rss_mb_at", {}).items())
                + ".", ""]
        if memory.get("note"):
            out += [memory["note"], ""]
        if memory.get("accounting"):
            acc = memory["accounting"]
            out += ["Accounting at the end: " + "; ".join(
                f"{k} sent {x['sent']}, messages {x['messages']}, used {x['used']}, "
                f"dropped {sum(x['dropped'].values())}, missing_estimated "
                f"{x['missing_estimated']}, {'balanced' if x['balanced'] else 'NOT balanced'}"
                for k, x in acc.items()) + f". Filter: {memory.get('filter')}.", ""]
    if replay:
        cmds = ", ".join(f"`{r.get('command', 'bench/bench_replay.py')}`" for r in replay)
        out += ["## Memory of the offline replay against the flight's length", "",
                f"{cmds}: the peak RSS (VmHWM) of a fresh process replaying the simulated "
                "bag with report and output bag, its bag-writer child separately; 200 Hz IMU, "
                "50 Hz air data and attitude, 25 Hz altitude. Flights up to 1 h are one "
                "simulated flight, longer ones the 1 h flight flown end to end.", "",
                "| flight | messages | replay peak RSS | bag writer peak RSS | replay time | "
                "load | measured |", "|---|---|---|---|---|---|---|"]
        for r in replay:
            for name, mm in r["memory"].items():
                out.append(f"| {name} | {mm.get('messages', '-')} | {mm['self_mb']:.0f} MB | "
                           f"{mm['writer_mb']:.0f} MB | {mm['runtime_s']:.0f} s | "
                           f"{r['load_average_end'][0]:.2f} | {r.get('date', '-')} |")
        out.append("")
        rows = sorted(((float(k.rstrip("s")), v) for r in replay
                       for k, v in r["memory"].items()), key=lambda kv: kv[0])
        if len(rows) >= 2:
            (d0, m0), (d1, m1) = rows[0], rows[-1]
            out += [f"From the {d0 / 60:g} min to the {d1 / 60:g} min flight ({d1 / d0:g}x as long, "
                    f"about as many times the messages) the replay's peak RSS goes from {m0['self_mb']:.0f} to "
                    f"{m1['self_mb']:.0f} MB ({m1['self_mb'] - m0['self_mb']:+.0f} MB, "
                    f"x{m1['self_mb'] / m0['self_mb']:.2f}), the bag writer's from "
                    f"{m0['writer_mb']:.0f} to {m1['writer_mb']:.0f} MB.", ""]
    return "\n".join(out) + "\n"


def _fault_findings(faults: dict) -> list[str]:
    lines = ["Summary:", ""]
    for r in faults["results"]:
        acc = r["accounting"]
        bal = all(x.get("balanced") for x in acc.values())
        imu = acc.get("imu", {})
        txt = f"- `{r['case']}`: accounting {'balanced on every input' if bal else 'NOT balanced'}"
        if "ratios_vs_clean" in r:
            q = r["ratios_vs_clean"]["fault_window"]
            txt += (f"; in the window states/s x{q['state_rate']}, latency p50 "
                    f"x{q['latency_p50']}, p99 x{q['latency_p99']}, CPU x{q['node_cpu']}")
        if imu:
            txt += (f"; IMU stream lost {imu.get('stream_lost')}, missing_estimated "
                    f"{imu.get('missing_estimated')}, IMU gaps {imu.get('imu_gaps')} "
                    f"(longest {imu.get('longest_gap_s')} s)")
            if "junk_lost" in imu:
                txt += f", junk lost before the node {imu['junk_lost']} of {imu['junk_sent']}"
        f = r.get("filter", {})
        txt += (f"; filter: verdict {f.get('verdict')}, overloaded {f.get('overloaded')}, "
                f"background relinearization {f.get('background_relinearization')}")
        lines.append(txt + ".")
    lines.append("")
    floods = [r for r in faults["results"] if r["case"] in JUNK_REASON]
    burst = next((r for r in faults["results"] if r["case"] == "burst"), None)
    if floods:
        q = [r["ratios_vs_clean"]["fault_window"] for r in floods if "ratios_vs_clean" in r]
        bad = [r["case"] for r in floods if r.get("filter", {}).get("verdict") == "failed"]
        reasons = sorted({v for r in floods for k, v in r.get("filter", {}).items()
                          if k.startswith("verdict_failed")})
        lines += [
            "**Floods.** " + (
                f"The states keep their rate (x{min(x['state_rate'] for x in q)} to "
                f"x{max(x['state_rate'] for x in q)} of the clean run's in the flood window), "
                f"latency p50 x{min(x['latency_p50'] for x in q)} to "
                f"x{max(x['latency_p50'] for x in q)}, p99 x{min(x['latency_p99'] for x in q)}"
                f" to x{max(x['latency_p99'] for x in q)}, the node's CPU "
                f"x{min(x['node_cpu'] for x in q)} to x{max(x['node_cpu'] for x in q)}. "
                if q else "") +
            "Ratios of single runs on a shared host: the clean run's p99 moves with the load "
            "as much as a flood does (compare the load column). "
            + (f"The verdict turns `failed` under the {', '.join(bad)} flood"
               + (f" ({'; '.join(reasons)})" if reasons else "")
               + ": junk that is this topic's type but not data counts as IMU messages not "
               "used, so a second publisher of garbage fails the flight although every "
               "sample of the stream was used; `wrong_type` junk is only a note. "
               if bad else ""), ""]
    if burst:
        imu = burst["accounting"]["imu"]
        lines += [
            f"**Burst.** Of the {imu['sent']} IMU messages sent, the node counted "
            f"{imu['messages']} (all accounted: used + dropped); {imu['stream_lost']} were "
            "lost before it (the reader's queue keeps the newest 1000 messages, so a flush "
            "loses runs of the stream), and `missing_estimated` shows "
            f"{imu['missing_estimated']}"
            + (f" ({100 * imu['missing_estimated'] / imu['stream_lost']:.1f} % of them)"
               if imu["stream_lost"] else "")
            + ". core/sequencer.py's RateWatch counts a hole in the stamps as lost when it "
            "is short (up to 16 periods or `imu_gap_max`) or when the message after it "
            "arrived back to back (less than half the hole after the one before, on the "
            "node's receive clock), up to `time_jump_forward`: the holes of a flushed "
            "backlog, whatever their length. The estimator counted "
            f"{imu['imu_gaps']} IMU gap(s) (longest {imu['longest_gap_s']} s): the holes "
            "longer than `imu_gap_max` restart the motion states as any IMU gap does.", ""]
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="flight length (s)")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--publish-rate", type=float, default=50.0,
                    help="node publish_rate (the shipped default 50; 0 = every IMU sample)")
    ap.add_argument("--flood-rate", type=float, default=5000.0, help="junk messages/s")
    ap.add_argument("--flood-from", type=float, default=15.0, help="s of the stream")
    ap.add_argument("--flood-seconds", type=float, default=30.0)
    ap.add_argument("--burst-at", type=float, default=25.0, help="s of the stream")
    ap.add_argument("--burst-n", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=1, help="of the random junk bytes")
    ap.add_argument("--domain", type=int, default=70)
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--keep", action="store_true", help="keep the work directory")
    ap.add_argument("--memory", type=float, metavar="SECONDS",
                    help="instead: one live run this long, the node's RSS sampled")
    ap.add_argument("--rss-every", type=float, default=30.0)
    ap.add_argument("--markdown", help="instead: write the results page from the JSON files")
    ap.add_argument("--faults", help="--markdown: the faults JSON")
    ap.add_argument("--memory-json", help="--markdown: the memory JSON")
    ap.add_argument("--replay-json", action="append", default=[],
                    help="--markdown: bench_replay.py --json output (repeatable)")
    ap.add_argument("--role", choices=("junk",), help=argparse.SUPPRESS)
    ap.add_argument("--case", help=argparse.SUPPRESS)
    ap.add_argument("--stream", help=argparse.SUPPRESS)
    ap.add_argument("--start", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.role == "junk":
        role_junk(a.case, Path(a.stream), Path(a.start), Path(a.out), a.flood_rate,
                  a.flood_from, a.flood_seconds, a.seed)
        return 0
    if a.markdown:
        def load(p):
            return json.loads(Path(p).read_text()) if p else None
        Path(a.markdown).write_text(markdown(load(a.faults), load(a.memory_json),
                                             [load(p) for p in a.replay_json] or None))
        return 0
    if a.memory:
        rec = run_memory(a)
        print(json.dumps(rec["summary"], indent=1))
        return 0
    rec = run_faults(a)
    print(f"\n{rec['host']}; load average at the end {rec['load_avg_end']}\n")
    print(fault_table(rec["results"]))
    print()
    print(accounting_table(rec["results"]))
    print()
    print("\n".join(_fault_findings(rec)))
    if a.json:
        Path(a.json).write_text(json.dumps(rec, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
