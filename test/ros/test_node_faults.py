"""The live node on faulty inputs, over DDS (domain: ROS_DOMAIN_ID, else 74): the same
handling and accounting as the replay, and overload made visible.

- bytes of another input type's layout on a topic (Imu bytes on /altitude) are counted
  wrong_type and logged once; garbage bytes are malformed; a publisher of another type on
  an input topic is logged once; every message is accounted for in /diagnostics
  (messages == used + dropped);
- a burst of 10,000 IMU messages: what is lost before the node is estimated from the
  gaps in the stamps (missing_estimated);
- a burst that overloads it (busy, messages lost): it says so and sheds the background
  relinearization (overloaded() and the shedding are also tested without DDS); inputs
  arriving late while it is idle are reported as late upstream;
- a flood of junk on /imu/data (5,000 messages/s of NaN Imu, random bytes, another type's
  layout): each counted by its reason, the states keep their rate;
- an IMU arriving out of order (jittered): the inputs are held and every IMU sample gives
  its state, in stamp order.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from node_harness import (
    Driver,
    NodeProcess,
    diag_status,
    kv,
    module_domain,
    no_traceback,
    ros_env,
    sim_events,
    stamp_s,
)

DOMAIN = module_domain(74)
OTHER_PUBLISHER = """
import time, rclpy
from geometry_msgs.msg import PointStamped
rclpy.init()
node = rclpy.create_node("fse_other_type")
pub = node.create_publisher(PointStamped, "air_data", 10)
end = time.monotonic() + 30
try:
    while time.monotonic() < end:
        pub.publish(PointStamped())
        time.sleep(0.1)
except (KeyboardInterrupt, Exception):
    pass
"""


@pytest.fixture(scope="module")
def driver():
    d = Driver(DOMAIN, name="fse_faults_driver")
    yield d
    d.close()


@pytest.fixture(scope="module")
def flight():
    events, _ = sim_events(duration=14.0, seed=13)
    return events


def _window(events, t_from, t_to):
    t0 = events[0][0]
    return [e for e in events if t_from <= e[0] - t0 < t_to]


def _start(driver, *ros_args):
    n = NodeProcess(DOMAIN, ros_args=list(ros_args))
    driver.clear()
    assert n.wait_for_log("started", 30), n.output()
    assert driver.wait_for_node(timeout=20), "node not discovered:\n" + n.output()
    return n


def _stop(n):
    if n.alive():
        assert n.stop(signal.SIGINT) == 0, n.output()[-3000:]
    assert no_traceback(n.output()), n.output()[-3000:]


def _diag(driver, part):
    sts = diag_status(driver.messages("/diagnostics"), part)
    return kv(sts[-1]) if sts else {}


def _balanced(vals: dict) -> None:
    dropped = sum(int(v) for k, v in vals.items() if k.startswith("dropped_"))
    assert int(vals["messages"]) == int(vals["used"]) + dropped, vals
    assert "dropped_unaccounted" not in vals, vals


def test_wrong_types_malformed_bursts_and_overload(driver, flight):
    n = _start(driver, "-p", "overload_lag:=0.2", "-p", "publish_rate:=20.0",
               "-p", "diagnostics_rate:=4.0")
    other = None
    try:
        imu_bytes = next(d for _, k, d in flight if k == "imu")
        part = _window(flight, 0.0, 3.0)
        mixed, n_wrong, n_bad = [], 0, 0
        for i, (t, k, d) in enumerate(part):  # Imu bytes on /altitude, garbage on the IMU
            mixed.append((t, k, d))
            if i > 200 and i % 50 == 10:
                mixed.append((t, "altitude", imu_bytes))
                n_wrong += 1
            if i > 200 and i % 100 == 20:
                mixed.append((t, "imu", b"\x00\x01\x00\x00" + bytes(range(40))))
                n_bad += 1
        driver.play(mixed)
        # a publisher of another type on /air_data, in another process (DDS never
        # delivers its messages; one participant cannot hold both types on one topic)
        other = subprocess.Popen([sys.executable, "-c", OTHER_PUBLISHER],
                                 env=ros_env(DOMAIN))
        # a burst of 10,000 IMU messages, stamps 0.1 ms apart, as fast as rclpy publishes
        t_b = part[-1][0] + 0.01
        burst = [(t_b + i * 1e-4, "imu", imu_bytes) for i in range(10_000)]
        from node_harness import to_msg

        from flight_state_estimator.ros import messages as rosmsgs
        m = to_msg("imu", imu_bytes)
        ax = m.linear_acceleration.x
        for i, (t, _, _) in enumerate(burst):  # a live sensor: no two samples equal
            m.header.stamp = rosmsgs.stamp_from_seconds(t)
            m.linear_acceleration.x = ax + 1e-4 * (i % 7)
            driver.publish("imu", m)
        time.sleep(1.5)
        # the flight goes on after the burst; then its inputs arrive 1.5 s behind
        rest = []
        for t, k, d in _window(flight, 4.0, 7.0):
            mm = to_msg(k, d)
            mm.header.stamp = rosmsgs.stamp_from_seconds(t + 1.5)
            rest.append((t, k, mm))
        driver.play(rest[: len(rest) // 3])
        time.sleep(1.5)
        driver.play(rest[len(rest) // 3:])
        time.sleep(2.5)
        assert n.alive()
        out = n.output()
        # logged once each
        assert out.count("has the layout of sensor_msgs/msg/Imu") == 1, out
        assert out.count("does not have the layout of sensor_msgs/msg/Imu") == 1, out
        assert out.count("has type geometry_msgs/msg/PointStamped") == 1, out
        alt = _diag(driver, "input /altitude")
        assert alt["dropped_wrong_type"] == str(n_wrong), alt
        imu = _diag(driver, "input /imu/data")
        assert int(imu["dropped_malformed"]) == n_bad, imu
        for topic in ("/imu/data", "/air_data", "/altitude", "/attitude"):
            _balanced(_diag(driver, f"input {topic}"))
        # the burst: what did not arrive is estimated from the stamps
        published = sum(1 for _, k, _ in part if k == "imu") + 10_000 + sum(
            1 for _, k, _ in rest if k == "imu") + int(imu["dropped_malformed"])
        lost = published - int(imu["messages"])
        missing = int(imu.get("missing_estimated", 0))
        # an estimate: after the burst the stream slows down 50 times, and its first
        # RATE_INCREMENTS (8) increments look like 49 lost each (sequencer.RateWatch)
        assert missing <= lost + 8 * 49 + 20, (lost, missing)
        if lost > 200:
            assert missing > 0.5 * lost, (lost, missing)
        f = _diag(driver, ": filter")
        assert f["wrong_type_publishers"] == "1"
        # when the burst overloaded it (busy and messages lost; on a machine fast enough
        # it keeps up, and a burst lost in the best-effort transport while the callbacks
        # stay under the load threshold is the missing count above): said, and the
        # background relinearization shed
        if "overloaded: callbacks busy" in out:
            assert "background relinearization is shed" in out, out
            assert f["background_relinearization"] == "shed", f
        # the inputs 1.5 s late afterwards, the node idle: late upstream
        late = [st.message for st in diag_status(driver.messages("/diagnostics"),
                                                 "input /imu/data")]
        assert any("later behind their stamps than before" in m for m in late), late
        assert "overloaded" not in f.get("last_event", ""), f
        states = driver.messages("state")
        assert stamp_s(states[-1]) > rest[-1][0] + 1.0  # it went on
    finally:
        if other is not None:
            other.send_signal(signal.SIGINT)
            other.wait(10)
        _stop(n)


def test_a_junk_flood_is_counted_and_the_state_keeps_its_rate(driver, flight):
    """5,000 junk messages/s on /imu/data for 2 s (Imu with NaNs stamped on the stream's
    clock, random bytes, another input type's layout) inside 6 s of a flight: each
    counted by its reason, every input balanced, the states on time throughout (a small
    version of bench/bench_node_faults.py)."""
    from node_harness import to_msg

    from flight_state_estimator.ros import messages as rosmsgs

    n = _start(driver, "-p", "publish_rate:=50.0", "-p", "diagnostics_rate:=4.0")
    try:
        rng = np.random.default_rng(11)
        nan_msg = to_msg("imu", next(d for _, k, d in flight if k == "imu"))
        for f in ("x", "y", "z"):
            setattr(nan_msg.angular_velocity, f, float("nan"))
            setattr(nan_msg.linear_acceleration, f, float("nan"))
        layout = next(d for _, k, d in flight if k == "air_data")  # Vector3Stamped bytes
        part = _window(flight, 0.0, 6.0)
        t0 = part[0][0]
        events, sent = [], {"non_finite": 0, "malformed": 0, "wrong_type": 0}
        for t, k, d in part:
            events.append((t, k, d))
            if k != "imu" or not 2.0 <= t - t0 < 4.0:
                continue
            for j in range(5):  # 5 per IMU sample of 1 kHz: 5,000/s
                if j % 3 == 0:
                    m = to_msg("imu", bytes(_serialize(nan_msg)))
                    m.header.stamp = rosmsgs.stamp_from_seconds(t + 1e-4 * (j + 1))
                    events.append((t, "imu", m))
                    sent["non_finite"] += 1
                elif j % 3 == 1:
                    b = bytearray(rng.integers(0, 256, int(rng.integers(8, 300)),
                                               dtype=np.uint8).tobytes())
                    b[:4] = b"\x00\x01\x00\x00"
                    events.append((t, "imu", bytes(b)))
                    sent["malformed"] += 1
                else:
                    events.append((t, "imu", layout))
                    sent["wrong_type"] += 1
        driver.play(events)
        time.sleep(1.5)
        assert n.alive()
        imu = _diag(driver, "input /imu/data")
        for topic in ("/imu/data", "/air_data", "/altitude", "/attitude"):
            _balanced(_diag(driver, f"input {topic}"))
        n_stream = sum(1 for _, k, _ in part if k == "imu")
        junk = {r: int(imu.get(f"dropped_{r}", 0)) for r in sent}
        for r, k in sent.items():  # each junk message counted by its reason (some may be
            assert 0.8 * k <= junk[r] <= k, (r, junk, sent)  # lost in best-effort transport)
        assert int(imu["messages"]) - sum(junk.values()) <= n_stream, imu
        # the states keep their rate through the flood (50 Hz of stamps)
        stamps = np.array([stamp_s(m) for m in driver.messages("state")]) - t0
        for a, b in ((1.0, 2.0), (2.0, 4.0), (4.0, 5.5)):
            got = np.count_nonzero((stamps >= a) & (stamps < b))
            assert got >= 0.9 * 50 * (b - a), (a, b, got)
    finally:
        _stop(n)


def _serialize(msg):
    from rclpy.serialization import serialize_message

    return serialize_message(msg)


def test_a_jittered_imu_gives_every_state_in_order(driver, flight):
    n = _start(driver, "-p", "publish_rate:=0.0")
    try:
        from node_harness import to_msg  # noqa: F401

        part = _window(flight, 0.0, 6.0)
        rng = np.random.default_rng(7)
        jit = [(t + (rng.uniform(0.0, 0.03) if k == "imu" else 0.0), t, k, d)
               for t, k, d in part]
        jit.sort(key=lambda e: e[0])
        driver.play([(a, k, d) for a, _, k, d in jit])
        time.sleep(1.5)
        f = _diag(driver, ": filter")
        states = driver.messages("state")
        stamps = [stamp_s(m) for m in states]
        n_imu = sum(1 for _, k, _ in part if k == "imu")
        imu = _diag(driver, "input /imu/data")
        _balanced(imu)  # every IMU message received is used or dropped with a reason
        assert stamps == sorted(stamps)
        # a state for every IMU sample the node stepped, but those estimated late before
        # the hold began (a busy machine also loses or drops a few: counted above)
        assert len(stamps) >= int(imu["used"]) - 15, (len(stamps), n_imu, imu, f)
        assert int(imu["used"]) >= 0.9 * n_imu, (n_imu, imu)
        assert float(f["hold_s"]) > 0.0 or int(f["unreported_estimates"]) < 15, f
    finally:
        _stop(n)


def test_overloaded_is_busy_and_falling_behind():
    from flight_state_estimator.ros.node import overloaded

    assert overloaded(0.95, 12, 0.0, 0.25)  # busy, messages lost
    assert overloaded(0.7, 0, 0.6, 0.25)  # busy, its backlog growing
    assert not overloaded(0.95, 0, 0.0, 0.25)  # busy, keeping up
    assert not overloaded(0.1, 500, 1.5, 0.25)  # idle: the loss and the lag are upstream's


def test_shedding_the_background_relinearization_mid_flight():
    """What the overloaded node does (FlightEstimator.shed_background), then a late sample
    re-sequenced across it: no error, the single pass carries on, status shed."""
    from flight_state_estimator.core.estimator import FlightEstimator
    from flight_state_estimator.core.sequencer import Sequencer
    from flight_state_estimator.params import schema as params
    from flight_state_estimator.sim import analysis
    from flight_state_estimator.sim import sensors as sim

    res = sim.simulate_flight(sim.SimConfig(duration=8.0, seed=9))
    samples = analysis.samples_from_simulation(res)
    p = dict(params.defaults(), relinearize_after=2.0)
    est = FlightEstimator(p)
    got = []
    seq = Sequencer(est, 0.05, on_estimate=got.append)
    t0 = samples[0].stamp
    held = None
    for s in samples:
        if held is None and s.kind == "air_data" and s.stamp > t0 + 2.49:
            held = s  # arrives 10 ms late, after the shedding
            continue
        seq.push(s)
        if s.kind == "imu" and abs(s.stamp - (t0 + 2.51)) < 1e-6:
            assert est.relinearization_status() == "running"
            assert est.shed_background()
            seq.push(held)  # re-sequenced across the shedding
    assert est.relinearization_status() == "shed" and seq.stats.reordered >= 1
    assert est.counters.relinearized == 0
    assert np.all(np.isfinite(got[-1].z)) and got[-1].t > t0 + 7.9
