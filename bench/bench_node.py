"""Live-node benchmark: real DDS on localhost, separate processes.

    .venv/bin/python bench/bench_node.py [--duration 60] [--executor both|events|single]
                                         [--publish-rate 0] [--domain 86] [--json FILE]

A publisher process streams a simulated flight (flight_state_estimator.simulate,
seed 1) at 1 kHz IMU + 100 Hz air data + 100 Hz attitude + 50 Hz altitude in real
time, as raw CDR bytes on the contract's input topics (reliable writers, as a
driver would). The node runs in its own process (``python -m
flight_state_estimator.node --executor E``). A subscriber process records the
arrival time of every ``state`` message and the node's ``/diagnostics``.

Reported per executor:

- lost input messages: published minus received by the node (its diagnostics),
  and messages the node rejected (late, ...);
- node CPU in % of one core over the streaming window (user + system time of
  the node process, psutil), and its peak RSS;
- latency from the IMU publish to the arrival of the ``state`` with that stamp,
  p50 / p99 / max (publish and receive times are CLOCK_MONOTONIC, shared by the
  processes). With ``--publish-rate 0`` every IMU sample gives a state; with a
  rate-limited node the latency of the states that are published is measured.
  It includes the delivery of the state to the subscriber, so it is an upper
  bound of "IMU publish -> state publish".

The first 2 s (the estimator initializes, numba warms up) are not measured.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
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
    from flight_state_estimator import simulate

    cfg = simulate.SimConfig(duration=duration, seed=1, t0=T0, rates=dict(RATES))
    res = simulate.simulate_flight(cfg)
    kinds, stamps, datas = [], [], []
    order = {"air_data": 0, "altitude": 1, "attitude": 2, "imu": 3}
    kind_of = {v: k for k, v in TOPICS.items()}
    for td in simulate.serialize_messages(res):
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


def role_publisher(stream: Path, out: Path) -> None:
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
    time.sleep(1.0)
    pub_ns = np.zeros(len(kinds), dtype=np.int64)
    w0 = time.monotonic_ns() + 100_000_000
    s0 = int(stamps[0])
    mono = time.monotonic_ns
    for i in range(len(kinds)):
        due = w0 + (int(stamps[i]) - s0)
        while True:
            d = due - mono()
            if d <= 0:
                break
            if d > 1_500_000:
                time.sleep((d - 1_000_000) * 1e-9)
        pub_ns[i] = mono()
        pubs[str(kinds[i])].publish(datas[i])
    time.sleep(0.5)
    np.savez(out, pub_ns=pub_ns, kind=kinds, stamp=stamps)
    node.destroy_node()
    rclpy.try_shutdown()


def role_subscriber(duration: float, out: Path) -> None:
    import struct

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


# -------------------------------------------------------------- orchestrator
def run_one(executor: str, duration: float, publish_rate: float, domain: int, tmp: Path,
            stream: Path) -> dict:
    import psutil

    env = _env(domain)
    py = sys.executable
    node = subprocess.Popen(
        [py, "-m", "flight_state_estimator.node", "--executor", executor, "--ros-args",
         "-p", f"publish_rate:={publish_rate}"], env=env,
        stdout=subprocess.DEVNULL, stderr=open(tmp / f"node_{executor}.log", "wb"))
    sub_out = tmp / f"sub_{executor}.npz"
    pub_out = tmp / f"pub_{executor}.npz"
    sub = subprocess.Popen([py, __file__, "--role", "subscriber", "--duration",
                            str(duration + 12.0), "--out", str(sub_out)], env=env)
    time.sleep(3.0)
    proc = psutil.Process(node.pid)
    c_idle = proc.cpu_times()  # the node is up and idle: CPU from here on is the stream's
    pub = subprocess.Popen([py, __file__, "--role", "publisher", "--stream", str(stream),
                            "--out", str(pub_out)], env=env)
    # measure CPU over the streaming window after the warm-up
    time.sleep(1.1 + 1.0 + WARMUP_S + 0.5)  # discovery + publisher's own start + warm-up
    c0 = c1 = proc.cpu_times()
    w0 = w1 = time.monotonic()
    peak_rss = 0
    while pub.poll() is None:
        time.sleep(0.5)
        try:
            peak_rss = max(peak_rss, proc.memory_info().rss)
            c1 = proc.cpu_times()
            w1 = time.monotonic()
        except psutil.NoSuchProcess:
            break
    cpu = (c1.user + c1.system - c0.user - c0.system) / max(w1 - w0, 1e-9)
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
    pub_by_stamp = dict(zip(p["stamp"][imu].tolist(), p["pub_ns"][imu].tolist(), strict=True))
    t_start = int(p["stamp"][0]) + int(WARMUP_S * 1e9)
    lat = np.array([r - pub_by_stamp[st] for st, r in zip(s["stamp"].tolist(),
                                                           s["recv_ns"].tolist(), strict=True)
                    if st >= t_start and st in pub_by_stamp], dtype=float) * 1e-6
    n_imu_meas = int(np.count_nonzero(p["stamp"][imu] >= t_start))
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
        "node_exit_code": node_rc,
    }
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--executor", choices=("both", "events", "single"), default="both")
    ap.add_argument("--publish-rate", type=float, default=0.0,
                    help="node publish_rate (0 = a state for every IMU sample)")
    ap.add_argument("--domain", type=int, default=86)
    ap.add_argument("--json", help="also write the results here")
    ap.add_argument("--role", choices=("publisher", "subscriber"), help=argparse.SUPPRESS)
    ap.add_argument("--stream", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.role == "publisher":
        role_publisher(Path(a.stream), Path(a.out))
        return 0
    if a.role == "subscriber":
        role_subscriber(a.duration, Path(a.out))
        return 0
    tmp = Path(tempfile.mkdtemp(prefix="bench_node_"))
    stream = tmp / "stream.npz"
    t = time.monotonic()
    make_stream(a.duration, stream)
    print(f"simulated {a.duration:g} s of flight in {time.monotonic() - t:.1f} s", flush=True)
    results = []
    for ex in (("events", "single") if a.executor == "both" else (a.executor,)):
        r = run_one(ex, a.duration, a.publish_rate, a.domain, tmp, stream)
        results.append(r)
        print(json.dumps(r), flush=True)
    load = os.getloadavg()
    print(f"\nmachine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load average at the end {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print("| executor | publish_rate | lost inputs | rejected | node CPU | CPU per IMU sample "
          "| latency p50 | p99 | max |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in results:
        lost = sum(r["lost"].values())
        rej = sum(sum(v.values()) for v in r["rejected_by_node"].values())
        lt = r["latency_ms"]
        print(f"| {r['executor']} | {r['publish_rate']:g} | {lost} | {rej} | "
              f"{r['node_cpu_percent']} % | {r['node_cpu_ms_per_imu']} ms | {lt['p50']} ms | "
              f"{lt['p99']} ms | {lt['max']} ms |")
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
