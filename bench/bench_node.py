"""Live-node benchmark: real DDS on localhost, separate processes.

    .venv/bin/python bench/bench_node.py [--duration 60] [--executor both|events|single]
                                         [--publish-rate 0] [--domain 86] [--json FILE]
                                         [--mode node|profile|echo] [--repeat N]
                                         [--publisher-spin]

A publisher process streams a simulated flight (flight_state_estimator.sim,
seed 1) at 1 kHz IMU + 100 Hz air data + 100 Hz attitude + 50 Hz altitude in real
time, as raw CDR bytes on the contract's input topics (reliable writers, as a
driver would; it sleeps between messages, or busy-waits with --publisher-spin).
The node runs in its own process (``python -m flight_state_estimator.ros.node
--executor E``). A subscriber process records the arrival time of every
``state`` message and the node's ``/diagnostics``.

Modes: ``node`` (the node as shipped), ``profile`` (the same node, instrumented:
time stamps inside each callback, to split the latency of the published states:
``profile_ms`` in the results) and ``echo`` (a minimal node with the same QoS,
executor and message types that publishes a precomputed state of the node's
size with the IMU's stamp: the transport floor).

Reported per run:

- lost input messages: published minus received by the node (its diagnostics),
  and messages the node rejected (late, ...);
- node CPU in % of one core over the streaming window (user + system time of
  the node process, psutil), its peak RSS, and the CPU of the publisher and the
  subscriber;
- latency from the IMU publish to the arrival of the ``state`` with that stamp,
  p50 / p99 / max (publish and receive times are CLOCK_MONOTONIC, shared by the
  processes; states are matched to the IMU sample within 1 us, as the node's
  stamps go through float seconds). With ``--publish-rate 0`` every IMU sample
  gives a state; with a rate-limited node the latency of the states that are
  published is measured. It includes the delivery of the state to the
  subscriber, so it is an upper bound of "IMU publish -> state publish".
- the 1-minute load average during the run.

The first 2 s (the estimator initializes, numba warms up) are not measured.

About 700 lines: the publisher, the node and the recorder are separate processes of
one script (each a mode of it), so that one file starts and measures them all.
"""

from __future__ import annotations

import argparse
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

RATES = {"imu": 1000.0, "air_data": 100.0, "attitude": 100.0, "altitude": 50.0}
TOPICS = {"imu": "/imu/data", "air_data": "/air_data", "altitude": "/altitude",
          "attitude": "/attitude"}
WARMUP_S = 2.0
T0 = 1_700_000_000.0


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    return env


# --------------------------------------------------------------------- roles
def make_stream(duration: float, path: Path) -> None:
    """Simulate the flight and save the merged message stream (npz)."""
    from flight_state_estimator.sim import output as sim_output
    from flight_state_estimator.sim import sensors as sim

    cfg = sim.SimConfig(duration=duration, seed=1, t0=T0, rates=dict(RATES))
    res = sim.simulate_flight(cfg)
    kinds, stamps, datas = [], [], []
    order = {"air_data": 0, "altitude": 1, "attitude": 2, "imu": 3}
    kind_of = {v: k for k, v in TOPICS.items()}
    for td in sim_output.serialize_messages(res):
        k = kind_of[td.topic]
        for ts, d in zip(td.timestamps_ns, td.data, strict=True):
            kinds.append(order[k])
            stamps.append(int(ts))
            datas.append(bytes(d))
    idx = np.lexsort((np.array(kinds), np.array(stamps)))
    names = list(order)
    np.savez(path, kind=np.array([names[kinds[i]] for i in idx]),
             stamp=np.array([stamps[i] for i in idx], dtype=np.int64),
             data=np.array([datas[i] for i in idx], dtype=object), allow_pickle=True)


def role_publisher(stream: Path, out: Path, spin: bool = False, start_out: Path | None = None,
                   burst_at: float | None = None, burst_n: int = 0, loops: int = 1,
                   settle: float = 1.0) -> None:
    """Publish the stream in real time (raw CDR, reliable writers).

    start_out: write {"w0_ns", "s0_ns"} there when streaming starts (the monotonic time
    at which the first stamp is due), for a second publisher to stamp its messages on
    the stream's clock. burst_at, burst_n: the burst_n IMU messages from burst_at s of
    the stream on are held back and published back to back, as fast as possible, when
    the last of them is due (a driver that stalls, then flushes its backlog). loops: the
    stream played this many times end to end, each copy stamped one stream length
    later (the header stamps rewritten; the flight program starts and ends in trim);
    only the counts and the last copy's publish times are kept (long runs). settle: s
    to wait after every input has a subscriber (the reader side of the match may take
    longer on a loaded host: messages sent before it are lost unseen).
    """
    import rclpy
    from geometry_msgs.msg import PointStamped, QuaternionStamped, Vector3Stamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu

    z = np.load(stream, allow_pickle=True)
    kinds, stamps, datas = z["kind"], z["stamp"], z["data"]
    rclpy.init()
    node = rclpy.create_node("bench_publisher")
    types = {"imu": Imu, "air_data": Vector3Stamped, "altitude": PointStamped,
             "attitude": QuaternionStamped}
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {k: node.create_publisher(types[k], TOPICS[k], qos) for k in types}
    end = time.monotonic() + 30
    while any(p.get_subscription_count() == 0 for p in pubs.values()):
        if time.monotonic() > end:
            raise SystemExit("publisher: the node did not subscribe")
        time.sleep(0.05)
    time.sleep(settle)
    pub_ns = np.zeros(len(kinds), dtype=np.int64)
    w0 = time.monotonic_ns() + 100_000_000
    s0 = int(stamps[0])
    mono = time.monotonic_ns
    if start_out is not None:
        start_out.write_text(json.dumps({"w0_ns": w0, "s0_ns": s0}))
    deferred = np.zeros(len(kinds), dtype=bool)
    if burst_at is not None and burst_n > 0:
        cand = np.flatnonzero((kinds == "imu") & (stamps >= s0 + int(burst_at * 1e9)))
        deferred[cand[:burst_n]] = True
    burst_idx = np.flatnonzero(deferred)
    last_burst = int(burst_idx[-1]) if burst_idx.size else -1
    length = int(stamps[-1]) - s0 + int(np.median(np.diff(stamps[kinds == "imu"])))
    pack = struct.Struct("<iI").pack_into
    sent = dict.fromkeys(TOPICS, 0)
    for c in range(loops):
        shift = c * length
        for i in range(len(kinds)):
            if deferred[i] and i != last_burst:
                continue
            due = w0 + (int(stamps[i]) - s0) + shift
            while True:
                d = due - mono()
                if d <= 0:
                    break
                if spin:  # busy-wait the last ms (exact schedule, but a core is kept busy)
                    if d > 1_500_000:
                        time.sleep((d - 1_000_000) * 1e-9)
                else:  # sleep like a driver (wakes up to ~0.1 ms late; pub_ns is the truth)
                    time.sleep(d * 1e-9)
            todo = burst_idx if i == last_burst else (i,)
            for j in todo:
                data = datas[j]
                if shift:
                    st = int(stamps[j]) + shift
                    data = bytearray(data)
                    pack(data, 4, st // 1_000_000_000, st % 1_000_000_000)
                    data = bytes(data)
                pub_ns[j] = mono()
                pubs[str(kinds[j])].publish(data)
                sent[str(kinds[j])] += 1
    time.sleep(0.5)
    shift = (loops - 1) * length
    np.savez(out, pub_ns=pub_ns, kind=kinds, stamp=stamps + shift,
             late_ns=pub_ns - (w0 + (stamps.astype(np.int64) - s0) + shift),
             deferred=deferred, sent=json.dumps(sent))
    node.destroy_node()
    rclpy.try_shutdown()


def role_subscriber(duration: float, out: Path) -> None:

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    rclpy.init()
    node = rclpy.create_node("bench_subscriber")
    stamps: list[int] = []
    recv: list[int] = []
    mono = time.monotonic_ns
    unpack = struct.Struct("<iI").unpack_from

    def on_state(data: bytes) -> None:
        t = mono()
        sec, ns = unpack(data, 4)
        stamps.append(sec * 1_000_000_000 + ns)
        recv.append(t)

    diags: list[dict] = []

    def on_diag(msg) -> None:
        diags.append({s.name: {v.key: v.value for v in s.values} for s in msg.status})

    node.create_subscription(Odometry, "state", on_state,
                             QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE),
                             raw=True)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    ex = EventsExecutor()
    ex.add_node(node)
    end = time.monotonic() + duration
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.1)
    np.savez(out, stamp=np.array(stamps, dtype=np.int64), recv_ns=np.array(recv, dtype=np.int64))
    (out.with_suffix(".diag.json")).write_text(json.dumps(diags[-1] if diags else {}))
    node.destroy_node()
    rclpy.try_shutdown()


KIND_CODE = {"imu": 0, "air_data": 1, "altitude": 2, "attitude": 3}
PROFILE_COLS = ("kind", "stamp", "entry", "decoded", "converted", "filtered", "built",
                "state_published", "exit")
"""Per input callback of the profiled node (CLOCK_MONOTONIC ns; 0 = did not happen):
entry/exit of the subscription callback, after decoding (cdr.decode_input), after
conversion (convert.sample_from_msg), when the sequencer hands the estimate over
(on_estimate: sequencer + filter done), after the state bytes are built, after the
state's publish() returned."""


def role_node(executor: str, ros_args: list[str], out: Path) -> None:
    """The estimator node, instrumented: one row of PROFILE_COLS per input callback."""
    import rclpy

    from flight_state_estimator.ros import cdr, convert
    from flight_state_estimator.ros import node as N  # noqa: N812

    rows = np.zeros((400_000, len(PROFILE_COLS)), dtype=np.int64)
    cur = [0]
    mono = time.monotonic_ns
    col = {c: i for i, c in enumerate(PROFILE_COLS)}

    def mark(name: str) -> None:
        i = cur[0]
        if i < len(rows):
            rows[i, col[name]] = mono()

    orig_decode, orig_convert = cdr.decode_input, convert.sample_from_msg

    def decode(kind, data):
        m = orig_decode(kind, data)
        mark("decoded")
        return m

    def sample_from_msg(*a, **k):
        s = orig_convert(*a, **k)
        mark("converted")
        return s

    cdr.decode_input, convert.sample_from_msg = decode, sample_from_msg
    orig_cb, orig_est = N.EstimatorNode._callback, N.EstimatorNode._on_estimate
    # the class that builds the state bytes
    state_cls = cdr.OutputWriter
    orig_state = state_cls.state

    def _callback(self, kind):
        inner = orig_cb(self, kind)
        code = KIND_CODE[kind]
        unpack = struct.Struct("<iI").unpack_from

        def cb(data):
            i = cur[0]
            t = mono()
            inner(data)
            if i < len(rows):
                r = rows[i]
                r[col["entry"]], r[col["exit"]], r[col["kind"]] = t, mono(), code
                sec, ns = unpack(data, 4)
                r[col["stamp"]] = sec * 1_000_000_000 + ns
            cur[0] = i + 1

        return cb

    def _on_estimate(self, est):
        mark("filtered")
        return orig_est(self, est)

    def state(self, est, *args):
        b = orig_state(self, est, *args)
        mark("built")
        return b

    N.EstimatorNode._callback, N.EstimatorNode._on_estimate = _callback, _on_estimate
    state_cls.state = state
    rclpy.init(args=["estimator_node", "--ros-args", *ros_args])
    node = N.EstimatorNode()
    getattr(N, "freeze_startup_objects", lambda: None)()  # as N.main
    pub = node.pub_state.publish

    def publish_state(msg):
        pub(msg)
        mark("state_published")

    node.pub_state.publish = publish_state
    ex = N.make_executor(executor)
    ex.add_node(node)
    try:
        N.spin(ex, node.context)
    except (KeyboardInterrupt, N.ExternalShutdownException):
        pass
    np.save(out, rows[: min(cur[0], len(rows))])
    node.destroy_node()
    rclpy.try_shutdown()


def role_echo(executor: str, publish_rate: float, outputs: int, out: Path | None = None) -> None:
    """The transport floor: the node's QoS, executor and message types, no processing.

    Raw subscriptions to the four inputs (the others are only counted); on an IMU
    message (every one, or the first of each 1/publish_rate bucket of stamps) it
    publishes a state (Odometry of the node's size, precomputed CDR bytes with the
    IMU's stamp spliced in) and, with outputs=3, imu/corrected and instrument_errors
    the same way. /diagnostics at 1 Hz with the received counts.
    """
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import Imu

    from flight_state_estimator.ros import cdr
    from flight_state_estimator.ros import messages as rosmsgs
    from flight_state_estimator.ros import node as N  # noqa: N812

    rclpy.init()
    node = rclpy.create_node("flight_state_estimator")
    enc = cdr.CdrEncoder()
    dummy = cdr._dummy_estimate()
    templates = [enc.state(dummy), enc.imu_corrected(dummy), enc.instrument_errors(dummy)]
    pubs = [node.create_publisher(Odometry, "state", N.OUTPUT_QOS),
            node.create_publisher(Imu, "imu/corrected", N.OUTPUT_QOS),
            node.create_publisher(DiagnosticArray, "instrument_errors", N.OUTPUT_QOS)]
    pubs = pubs[:outputs]
    templates = [bytearray(t) for t in templates[:outputs]]
    diag_pub = node.create_publisher(DiagnosticArray, "/diagnostics", N.OUTPUT_QOS)
    counts = dict.fromkeys(TOPICS, 0)
    last_bucket = [None]
    unpack = struct.Struct("<iI").unpack_from
    mono = time.monotonic_ns
    rows = np.zeros((400_000, len(PROFILE_COLS)), dtype=np.int64)
    cur = [0]
    c_pub, c_exit = PROFILE_COLS.index("state_published"), PROFILE_COLS.index("exit")

    def on_imu(data: bytes) -> None:
        t = mono()
        counts["imu"] += 1
        stamp = data[4:12]
        sec, ns = unpack(data, 4)
        i = cur[0]
        cur[0] = i + 1
        row = rows[i] if i < len(rows) else np.zeros(len(PROFILE_COLS), dtype=np.int64)
        row[:3] = (0, sec * 1_000_000_000 + ns, t)
        if publish_rate > 0.0:
            b = math.floor((sec + ns * 1e-9) * publish_rate + 1e-6)
            if b == last_bucket[0]:
                row[c_exit] = mono()
                return
            last_bucket[0] = b
        for j, (p, tpl) in enumerate(zip(pubs, templates, strict=True)):
            tpl[4:12] = stamp
            p.publish(bytes(tpl))
            if j == 0:
                row[c_pub] = mono()
        row[c_exit] = mono()

    def counter(kind: str):
        code = KIND_CODE[kind]

        def cb(data: bytes) -> None:
            t = mono()
            counts[kind] += 1
            i = cur[0]
            cur[0] = i + 1
            if i < len(rows):
                rows[i, :3] = (code, 0, t)
                rows[i, c_exit] = mono()
        return cb

    for kind, typ in N.MSG_TYPES.items():
        node.create_subscription(typ, TOPICS[kind].lstrip("/"),
                                 on_imu if kind == "imu" else counter(kind), N.INPUT_QOS,
                                 raw=True)

    def on_timer() -> None:
        sts = [rosmsgs.status(f"echo: input {TOPICS[k]}", rosmsgs.OK, "",
                              [("received", n)]) for k, n in counts.items()]
        diag_pub.publish(rosmsgs.diagnostics_msg(0.0, sts))

    node.create_timer(1.0, on_timer)
    ex = N.make_executor(executor)
    ex.add_node(node)
    try:
        N.spin(ex, node.context)
    except (KeyboardInterrupt, N.ExternalShutdownException):
        pass
    if out is not None:
        np.save(out, rows[: min(cur[0], len(rows))])
    node.destroy_node()
    rclpy.try_shutdown()


# -------------------------------------------------------------- orchestrator
def run_one(executor: str, duration: float, publish_rate: float, domain: int, tmp: Path,
            stream: Path, mode: str = "node", echo_outputs: int = 1,
            publisher_spin: bool = False) -> dict:
    """One benchmark run. mode: ``node`` (the estimator node as shipped), ``profile``
    (the same, instrumented: where the time of each callback goes) or ``echo`` (the
    transport floor, role_echo)."""
    import psutil

    env = _env(domain)
    py = sys.executable
    prof_out = tmp / f"profile_{executor}.npy"
    if mode == "node":
        cmd = [py, "-m", "flight_state_estimator.ros.node", "--executor", executor, "--ros-args",
               "-p", f"publish_rate:={publish_rate}"]
        for kv in EXTRA_PARAMS:
            cmd += ["-p", kv]
    elif mode == "profile":
        cmd = [py, __file__, "--role", "node", "--executor", executor, "--out", str(prof_out),
               "--publish-rate", str(publish_rate)]
    else:
        cmd = [py, __file__, "--role", "echo", "--executor", executor, "--out", str(prof_out),
               "--publish-rate", str(publish_rate), "--echo-outputs", str(echo_outputs)]
    node = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                            stderr=open(tmp / f"node_{executor}.log", "wb"))
    sub_out = tmp / f"sub_{executor}.npz"
    pub_out = tmp / f"pub_{executor}.npz"
    sub = subprocess.Popen([py, __file__, "--role", "subscriber", "--duration",
                            str(duration + 12.0), "--out", str(sub_out)], env=env)
    time.sleep(3.0)
    proc = psutil.Process(node.pid)
    c_idle = proc.cpu_times()  # the node is up and idle: CPU from here on is the stream's
    pub = subprocess.Popen([py, __file__, "--role", "publisher", "--stream", str(stream),
                            "--out", str(pub_out)] + (["--publisher-spin"] if publisher_spin
                                                      else []), env=env)
    # measure CPU over the streaming window after the warm-up
    time.sleep(1.1 + 1.0 + WARMUP_S + 0.5)  # discovery + publisher's own start + warm-up
    others = {"publisher": psutil.Process(pub.pid), "subscriber": psutil.Process(sub.pid)}
    c0 = c1 = proc.cpu_times()
    o0 = {k: p_.cpu_times() for k, p_ in others.items()}
    o1 = dict(o0)
    w0 = w1 = time.monotonic()
    peak_rss = 0
    load = []
    while pub.poll() is None:
        time.sleep(0.5)
        try:
            peak_rss = max(peak_rss, proc.memory_info().rss)
            c1 = proc.cpu_times()
            o1 = {k: p_.cpu_times() for k, p_ in others.items()}
            w1 = time.monotonic()
            load.append(os.getloadavg()[0])
        except psutil.NoSuchProcess:
            break
    cpu = (c1.user + c1.system - c0.user - c0.system) / max(w1 - w0, 1e-9)
    other_cpu = {k: round(100.0 * (o1[k].user + o1[k].system - o0[k].user - o0[k].system)
                          / max(w1 - w0, 1e-9), 1) for k in others}
    cpu_stream = c1.user + c1.system - c_idle.user - c_idle.system
    sub.wait(duration + 60)
    node.send_signal(signal.SIGINT)
    node_rc = node.wait(20)
    p = np.load(pub_out, allow_pickle=True)
    s = np.load(sub_out)
    diag = json.loads(sub_out.with_suffix(".diag.json").read_text())
    kinds = p["kind"]
    sent = {k: int(np.count_nonzero(kinds == k)) for k in TOPICS}
    received, rejected = {}, {}
    for k, topic in TOPICS.items():
        d = next((v for name, v in diag.items() if name.endswith(f"input {topic}")), {})
        received[k] = int(d.get("received", -1))
        rejected[k] = {r: int(n) for r, n in d.items() if r.startswith("rejected_")
                       and r != "rejected_gate" and int(n)}
    imu = kinds == "imu"
    imu_stamps = p["stamp"][imu]
    pub_by_stamp = dict(zip(imu_stamps.tolist(), p["pub_ns"][imu].tolist(), strict=True))
    t_start = int(p["stamp"][0]) + int(WARMUP_S * 1e9)
    # the node's output stamps are the IMU stamps through float seconds (about 0.24 us
    # resolution at 1.7e9 s): match each state to the IMU sample within 1 us
    state_imu = nearest_stamps(s["stamp"], imu_stamps)
    ok = (state_imu >= t_start) & (state_imu > 0)
    recv_by_stamp = dict(zip(state_imu[ok].tolist(), s["recv_ns"][ok].tolist(), strict=True))
    lat = np.array([r - pub_by_stamp[st] for st, r in recv_by_stamp.items()],
                   dtype=float) * 1e-6
    n_imu_meas = int(np.count_nonzero(p["stamp"][imu] >= t_start))
    in_window = None
    if WINDOW is not None:  # the latency of the states stamped in this window of the flight
        a, b = (int(p["stamp"][0]) + int(x * 1e9) for x in WINDOW)
        w = np.array([r - pub_by_stamp[st] for st, r in recv_by_stamp.items() if a <= st <= b],
                     dtype=float) * 1e-6
        in_window = {"from_s": WINDOW[0], "to_s": WINDOW[1], "states": int(w.size),
                     "p50": round(float(np.percentile(w, 50)), 3) if w.size else None,
                     "p99": round(float(np.percentile(w, 99)), 3) if w.size else None,
                     "max": round(float(w.max()), 3) if w.size else None}
    filt = next((v for name, v in diag.items() if name.endswith(": filter")), {})
    res = {
        "executor": executor,
        "publish_rate": publish_rate,
        "duration_s": duration,
        "sent": sent,
        "received_by_node": received,
        "lost": {k: sent[k] - received[k] for k in TOPICS},
        "rejected_by_node": rejected,
        "node_cpu_percent": round(100.0 * cpu, 1),
        # CPU time the node spent per IMU sample it received (all its work: the other
        # inputs, outputs, DDS): its demand, which a loaded machine may not meet
        "node_cpu_ms_per_imu": round(1e3 * cpu_stream / max(received["imu"], 1), 3),
        "node_peak_rss_mb": round(peak_rss / 2**20, 1),
        "states_received": int(lat.size),
        "imu_after_warmup": n_imu_meas,
        "latency_ms": {
            "p50": round(float(np.percentile(lat, 50)), 3) if lat.size else None,
            "p99": round(float(np.percentile(lat, 99)), 3) if lat.size else None,
            "max": round(float(lat.max()), 3) if lat.size else None,
        },
        "latency_ms_in_window": in_window,
        "background_relinearization": filt.get("background_relinearization"),
        "params": list(EXTRA_PARAMS),
        "node_exit_code": node_rc,
        "mode": mode,
        "publisher_spin": publisher_spin,
        "publisher_late_ms": _pct(p["late_ns"] * 1e-6),
        "other_cpu_percent": other_cpu,
        "load_avg_1min_during": round(float(np.mean(load)), 2) if load else None,
    }
    if mode in ("profile", "echo"):
        res["profile_ms"] = profile_breakdown(np.load(prof_out), pub_by_stamp, t_start,
                                              recv_by_stamp)
    return res


def nearest_stamps(stamps: np.ndarray, ref: np.ndarray, tol_ns: int = 1000) -> np.ndarray:
    """For every stamp, the element of ref (sorted) within tol_ns of it, or 0."""
    ref = np.sort(np.asarray(ref, dtype=np.int64))
    stamps = np.asarray(stamps, dtype=np.int64)
    if not ref.size or not stamps.size:
        return np.zeros(stamps.shape, dtype=np.int64)
    i = np.clip(np.searchsorted(ref, stamps), 1, len(ref) - 1)
    lo, hi = ref[i - 1], ref[i]
    best = np.where(np.abs(stamps - lo) <= np.abs(hi - stamps), lo, hi)
    return np.where(np.abs(best - stamps) <= tol_ns, best, 0)


def _pct(x: np.ndarray) -> dict:
    if not x.size:
        return {}
    return {"p50": round(float(np.percentile(x, 50)), 4),
            "p99": round(float(np.percentile(x, 99)), 4),
            "mean": round(float(x.mean()), 4)}


def profile_breakdown(rows: np.ndarray, pub_by_stamp: dict, t_start: int,
                      recv_by_stamp: dict) -> dict:
    """Where the latency of the published states goes, and the cost of every callback (ms)."""
    c = {n: i for i, n in enumerate(PROFILE_COLS)}
    rows = rows[rows[:, c["stamp"]] >= t_start]
    out: dict = {}
    pubd = rows[(rows[:, c["kind"]] == 0) & (rows[:, c["state_published"]] > 0)]
    keep = [i for i, st in enumerate(pubd[:, c["stamp"]].tolist())
            if st in pub_by_stamp and st in recv_by_stamp]
    pubd = pubd[keep]
    if pubd.size:
        ms = 1e-6
        t_pub = np.array([pub_by_stamp[st] for st in pubd[:, c["stamp"]].tolist()])
        t_recv = np.array([recv_by_stamp[st] for st in pubd[:, c["stamp"]].tolist()])
        col = {n: pubd[:, c[n]].astype(float) for n in PROFILE_COLS}
        out["published_states"] = {
            "n": len(pubd),
            "imu_publish_to_callback": _pct((col["entry"] - t_pub) * ms),
            "callback_to_decoded": _pct((col["decoded"] - col["entry"]) * ms),
            "decoded_to_converted": _pct((col["converted"] - col["decoded"]) * ms),
            "sequencer_filter": _pct((col["filtered"] - col["converted"]) * ms),
            "state_build": _pct((col["built"] - col["filtered"]) * ms),
            "state_publish": _pct((col["state_published"] - col["built"]) * ms),
            "callback_to_state_published": _pct((col["state_published"] - col["entry"]) * ms),
            "state_published_to_received": _pct((t_recv - col["state_published"]) * ms),
            "after_state_to_callback_exit": _pct((col["exit"] - col["state_published"]) * ms),
            "total": _pct((t_recv - t_pub) * ms),
        }
    for name, code in KIND_CODE.items():
        r = rows[rows[:, c["kind"]] == code]
        if name == "imu":
            r = r[r[:, c["state_published"]] == 0]
            name = "imu_without_state"
        if r.size:
            out[f"callback_{name}"] = _pct((r[:, c["exit"]] - r[:, c["entry"]]) * 1e-6)
    return out


EXTRA_PARAMS: list[str] = []
WINDOW: tuple[float, float] | None = None


def _run_all(a: argparse.Namespace, tmp: Path) -> list[dict]:
    """Simulate the stream into ``tmp`` and run every executor ``a.repeat`` times."""
    stream = tmp / "stream.npz"
    t = time.monotonic()
    make_stream(a.duration, stream)
    print(f"simulated {a.duration:g} s of flight in {time.monotonic() - t:.1f} s", flush=True)
    results = []
    print(f"load average at the start {' '.join(f'{x:.2f}' for x in os.getloadavg())}",
          flush=True)
    for ex in (("events", "single") if a.executor == "both" else (a.executor,)):
        for _ in range(a.repeat):
            r = run_one(ex, a.duration, a.publish_rate, a.domain, tmp, stream, a.mode,
                        a.echo_outputs, a.publisher_spin)
            results.append(r)
            print(json.dumps(r), flush=True)
    return results


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--executor", choices=("both", "events", "single"), default="both")
    ap.add_argument("--publish-rate", type=float, default=0.0,
                    help="node publish_rate (0 = a state for every IMU sample)")
    ap.add_argument("--domain", type=int, default=86)
    ap.add_argument("--json", help="also write the results here")
    ap.add_argument("--mode", choices=("node", "profile", "echo"), default="node",
                    help="node: the estimator node; profile: the node instrumented (where "
                    "the latency goes); echo: a minimal node with the same QoS, executor and "
                    "message types that only forwards stamps (the transport floor)")
    ap.add_argument("--echo-outputs", type=int, choices=(1, 3), default=1,
                    help="echo mode: publish state only (1) or all three outputs (3)")
    ap.add_argument("--repeat", type=int, default=1, help="runs per executor")
    ap.add_argument("--publisher-spin", action="store_true",
                    help="the publisher busy-waits for each message's time (the old "
                    "behaviour: exact schedule, but it keeps one of the CPUs busy)")
    ap.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE",
                    help="an extra ROS parameter for the node (node mode), repeatable")
    ap.add_argument("--window", type=float, nargs=2, metavar=("FROM_S", "TO_S"),
                    help="also the latency of the states stamped in this window (s from the "
                    "stream's start), e.g. while the background relinearization runs")
    ap.add_argument("--keep", action="store_true",
                    help="keep the work directory (stream, per-run logs and records; "
                    "about 30 MB) and print its path; default: removed at the end")
    ap.add_argument("--role", choices=("publisher", "subscriber", "node", "echo"),
                    help=argparse.SUPPRESS)
    ap.add_argument("--stream", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--start-out", help=argparse.SUPPRESS)
    ap.add_argument("--burst-at", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--burst-n", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--loops", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--settle", type=float, default=1.0, help=argparse.SUPPRESS)
    a = ap.parse_args()
    global WINDOW
    EXTRA_PARAMS.extend(a.param)
    WINDOW = tuple(a.window) if a.window else None
    if a.role == "publisher":
        role_publisher(Path(a.stream), Path(a.out), a.publisher_spin,
                       Path(a.start_out) if a.start_out else None, a.burst_at, a.burst_n,
                       a.loops, a.settle)
        return 0
    if a.role == "subscriber":
        role_subscriber(a.duration, Path(a.out))
        return 0
    if a.role == "node":
        role_node(a.executor, ["-p", f"publish_rate:={a.publish_rate}"], Path(a.out))
        return 0
    if a.role == "echo":
        role_echo(a.executor, a.publish_rate, a.echo_outputs, Path(a.out) if a.out else None)
        return 0
    tmp = Path(tempfile.mkdtemp(prefix="bench_node_"))
    try:
        results = _run_all(a, tmp)
    finally:
        if a.keep:
            print(f"work directory kept: {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    load = os.getloadavg()
    print(f"\nmachine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load average at the end {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print("| mode | executor | publish_rate | lost inputs | rejected | node CPU | CPU per IMU sample "
          "| latency p50 | p99 | max | load |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        lost = sum(r["lost"].values())
        rej = sum(sum(v.values()) for v in r["rejected_by_node"].values())
        lt = r["latency_ms"]
        print(f"| {r['mode']} | {r['executor']} | {r['publish_rate']:g} | {lost} | {rej} | "
              f"{r['node_cpu_percent']} % | {r['node_cpu_ms_per_imu']} ms | {lt['p50']} ms | "
              f"{lt['p99']} ms | {lt['max']} ms | {r['load_avg_1min_during']} |")
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
