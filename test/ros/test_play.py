"""`flight-state-estimator play` (domain: ROS_DOMAIN_ID, else 73): timing, /clock, raw
bytes, loop, remap, bad bags."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time

import pytest
from node_harness import module_domain, ros_env

from flight_state_estimator.ros import bagio
from flight_state_estimator.sim import output as sim_output
from flight_state_estimator.sim import sensors as sim

DOMAIN = module_domain(73)
PLAY = [sys.executable, "-m", "flight_state_estimator.ros.play"]


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("play") / "flight"
    res = sim.simulate_flight(sim.SimConfig(duration=2.0, seed=4))
    sim_output.write_simulation(res, path)
    return path


class Listener:
    """Records raw messages of the input topics and /clock (reliable, nothing lost)."""

    def __init__(self, topics=("imu/data", "air_data", "altitude", "attitude")) -> None:
        import rclpy
        from geometry_msgs.msg import PointStamped, QuaternionStamped, Vector3Stamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import Imu

        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=DOMAIN,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("fse_play_listener", context=self.ctx)
        types = {"imu/data": Imu, "air_data": Vector3Stamped, "altitude": PointStamped,
                 "attitude": QuaternionStamped, "other/imu": Imu}
        qos = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
        self.got: dict[str, list[tuple[float, bytes]]] = {t: [] for t in topics}
        self.clock: list[tuple[float, int]] = []
        for t in topics:
            self.node.create_subscription(types[t], t, self._rec(t), qos, raw=True)
        self.node.create_subscription(Clock, "/clock", self._clock, qos)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.stop = False
        self.th = threading.Thread(target=self._spin, daemon=True)
        self.th.start()

    def _rec(self, topic):
        def cb(data):
            self.got[topic].append((time.monotonic(), bytes(data)))
        return cb

    def _clock(self, msg):
        self.clock.append((time.monotonic(), msg.clock.sec * 1_000_000_000 + msg.clock.nanosec))

    def _spin(self):
        while not self.stop:
            self.ex.spin_once(timeout_sec=0.05)

    def close(self):
        self.stop = True
        self.th.join(5)
        self.ex.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


def _bag_messages(bag):
    out: dict[str, list[tuple[int, bytes]]] = {}
    for topic, _, ts, data in bagio.iter_messages(bag, raw=True):
        out.setdefault(topic, []).append((ts, bytes(data)))
    return out


def _run(args, timeout=60):
    return subprocess.run(PLAY + [str(a) for a in args], env=ros_env(DOMAIN),
                          capture_output=True, text=True, timeout=timeout)


def test_play_timing_clock_and_bytes(bag):
    want = _bag_messages(bag)
    lis = Listener()
    try:
        t0 = time.monotonic()
        r = _run([bag, "--rate", "2", "--clock"])
        assert r.returncode == 0, r.stderr
        assert "Traceback" not in r.stderr
        time.sleep(0.3)
        # every message, byte for byte, in order
        for topic, msgs in want.items():
            got = lis.got[topic.lstrip("/")]
            assert [d for _, d in got] == [d for _, d in msgs], topic
        # recorded timing at 2x: the 2 s flight takes ~1 s
        imu = lis.got["imu/data"]
        span = imu[-1][0] - imu[0][0]
        bag_span = (want["/imu/data"][-1][0] - want["/imu/data"][0][0]) * 1e-9
        assert span == pytest.approx(bag_span / 2, rel=0.25), span
        assert time.monotonic() - t0 < 15
        # /clock: bag time, non-decreasing, ~100 Hz of bag time, covering the bag
        clk = [c for _, c in lis.clock]
        assert clk == sorted(clk)
        first = min(m[0][0] for m in want.values())
        last = max(m[-1][0] for m in want.values())
        assert clk[0] == first and first <= clk[-1] <= last
        assert len(clk) == pytest.approx((last - first) * 1e-9 * 100, rel=0.1)
        assert "played" in r.stderr
    finally:
        lis.close()


def test_play_fast_remap_and_topics(bag):
    want = _bag_messages(bag)
    lis = Listener(topics=("other/imu", "air_data"))
    try:
        t0 = time.monotonic()
        r = _run([bag, "--fast", "--topics", "imu/data", "--remap", "/imu/data:=/other/imu"])
        assert r.returncode == 0, r.stderr
        time.sleep(0.3)
        assert [d for _, d in lis.got["other/imu"]] == [d for _, d in want["/imu/data"]]
        assert lis.got["air_data"] == []  # not selected
        assert time.monotonic() - t0 < 10
    finally:
        lis.close()


def test_play_loop_until_sigint(bag):
    lis = Listener(topics=("imu/data",))
    try:
        p = subprocess.Popen([*PLAY, str(bag), "--rate", "4", "--loop", "--wait", "1"],
                             env=ros_env(DOMAIN),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        n_bag = len(_bag_messages(bag)["/imu/data"])
        end = time.monotonic() + 20
        while len(lis.got["imu/data"]) < 1.5 * n_bag and time.monotonic() < end:
            time.sleep(0.05)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=10)
        assert p.returncode == 0, err
        assert "Traceback" not in err
        assert len(lis.got["imu/data"]) >= 1.5 * n_bag
    finally:
        lis.close()


def test_play_bad_bags(tmp_path, bag):
    cases = {
        "missing": tmp_path / "nope",
        "not_a_bag": tmp_path,
    }
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "metadata.yaml").write_text("rosbag2_bagfile_information: [\n")
    cases["broken"] = broken
    other = tmp_path / "other"
    bagio.write_bag(other, [bagio.TopicData("/chatter", "std_msgs/msg/String", [1, 2],
                                            [b"\x00\x01\x00\x00\x02\x00\x00\x00a\x00\x00\x00"]
                                            * 2)])
    cases["no_input_topics"] = other
    for name, path in cases.items():
        r = _run([path, "--wait", "0"])
        assert r.returncode == 1, (name, r.stderr)
        assert "Traceback" not in r.stderr, (name, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("flight-state-estimator play: error:"), \
            (name, r.stderr)
    r = _run([bag, "--topics", "/nope", "--wait", "0"])
    assert r.returncode == 1 and "not in bag" in r.stderr
    r = _run([bag, "--remap", "bad", "--wait", "0"])
    assert r.returncode == 1 and "FROM:=TO" in r.stderr


def test_node_with_sim_time_follows_clock(bag):
    """use_sim_time:=true + play --clock: the node's timers run on bag time."""
    from node_harness import Driver, NodeProcess, no_traceback, stamp_s

    node = NodeProcess(DOMAIN, ros_args=["-p", "use_sim_time:=true", "-p", "publish_rate:=10.0"])
    driver = Driver(DOMAIN, outputs=("state", "/diagnostics"))
    try:
        assert node.wait_for_log("started", 30), node.output()
        assert driver.wait_for_node(timeout=20)
        time.sleep(1.5)
        assert driver.messages("/diagnostics") == []  # no /clock yet: sim time stands still
        r = _run([bag, "--rate", "0.5", "--clock"])  # 2 s of bag in 4 s of wall time
        assert r.returncode == 0, r.stderr
        time.sleep(0.5)
        diags = driver.messages("/diagnostics")
        assert 1 <= len(diags) <= 3, len(diags)  # 1 Hz of bag time, not of wall time
        states = driver.messages("state")
        assert len(states) >= 15
        t0 = min(m[0][0] for m in _bag_messages(bag).values()) * 1e-9
        assert all(t0 <= stamp_s(m) <= t0 + 2.0 for m in states)
        assert node.stop() == 0 and no_traceback(node.output())
    finally:
        driver.close()
        node.kill()
