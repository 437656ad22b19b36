"""Helpers for the live-node tests: real rclpy processes on a private DDS domain.

Each test module picks its DDS domain with :func:`module_domain` (the caller's
ROS_DOMAIN_ID, else its own default, so that modules run in parallel do not see each
other). The
node under test runs in a subprocess (:class:`NodeProcess`); the test drives it
from an in-process rclpy node (:class:`Driver`) that publishes inputs and
records every output.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
PYTHON = sys.executable


def module_domain(default: int) -> int:
    """The DDS domain of a test module: the caller's ROS_DOMAIN_ID when it is set
    (``ROS_DOMAIN_ID=81 bash scripts/test.sh``: every module on that one domain, one
    after the other), else the module's own default. Read at import, before a Driver
    sets ROS_DOMAIN_ID in this process."""
    value = os.environ.get("ROS_DOMAIN_ID", "")
    return int(value) if value.strip() else default


def ros_env(domain: int, extra: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for a ROS process on `domain`, localhost only."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    env.pop("ROS_LOCALHOST_ONLY", None)
    if extra:
        env.update(extra)
    return env


class NodeProcess:
    """The estimator node in a subprocess; output captured in files."""

    def __init__(self, domain: int, ros_args: Iterable[str] = (), own_args: Iterable[str] = (),
                 cmd: list[str] | None = None, env: dict[str, str] | None = None,
                 cwd: str | Path | None = None) -> None:
        self.dir = tempfile.mkdtemp(prefix="fse_node_")
        self.out_path = Path(self.dir) / "stdout.txt"
        self.err_path = Path(self.dir) / "stderr.txt"
        if cmd is None:
            cmd = [PYTHON, "-m", "flight_state_estimator.ros.node", *own_args, "--ros-args",
                   *ros_args]
        self.cmd = cmd
        self._out = open(self.out_path, "wb")
        self._err = open(self.err_path, "wb")
        self.proc = subprocess.Popen(
            cmd, stdout=self._out, stderr=self._err, env=env or ros_env(domain),
            cwd=str(cwd or REPO),
        )
        self.pid = self.proc.pid
        self.returncode: int | None = None

    def output(self) -> str:
        """stdout + stderr so far (rclpy logs go to stderr)."""
        return self.out_path.read_text(errors="replace") + self.err_path.read_text(
            errors="replace")

    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace")

    def wait_for_log(self, text: str, timeout: float = 20.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if text in self.output():
                return True
            if self.proc.poll() is not None:
                return text in self.output()
            time.sleep(0.05)
        return False

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        """Send `sig`, wait; return the exit code (kills after timeout and fails)."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
                self._close()
                raise AssertionError(f"node did not exit {timeout} s after signal {sig}:\n"
                                     + self.output()[-3000:]) from None
        self._close()
        self.returncode = self.proc.returncode
        return self.returncode

    def _close(self) -> None:
        for f in (self._out, self._err):
            if not f.closed:
                f.close()

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        self._close()


# ---------------------------------------------------------------------------
# In-process driver node
# ---------------------------------------------------------------------------


@dataclass
class Received:
    wall: float
    msg: Any


class Driver:
    """rclpy node (own context) that publishes the inputs and records the outputs."""

    def __init__(self, domain: int, name: str = "fse_test_driver",
                 outputs: Iterable[str] = ("state", "imu/corrected", "instrument_errors",
                                           "/diagnostics")) -> None:
        os.environ["ROS_DOMAIN_ID"] = str(domain)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import (
            PointStamped,
            QuaternionStamped,
            TwistWithCovarianceStamped,
            Vector3Stamped,
        )
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Imu

        self.rclpy = rclpy
        self.context = rclpy.Context()
        from rclpy.signals import SignalHandlerOptions

        rclpy.init(context=self.context, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        rel = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.types = {"imu": Imu, "air_data": Vector3Stamped, "altitude": PointStamped,
                      "attitude": QuaternionStamped}
        topics = {"imu": "imu/data", "air_data": "air_data", "altitude": "altitude",
                  "attitude": "attitude"}
        self.pubs = {k: self.node.create_publisher(self.types[k], topics[k], rel)
                     for k in self.types}
        self.lock = threading.Lock()
        self.got: dict[str, list[Received]] = {"state": [], "imu/corrected": [],
                                               "instrument_errors": [], "/diagnostics": [],
                                               "air_velocity": []}
        out_types = {"state": Odometry, "imu/corrected": Imu,
                     "instrument_errors": DiagnosticArray, "/diagnostics": DiagnosticArray,
                     "air_velocity": TwistWithCovarianceStamped}
        for topic in outputs:
            typ = out_types[topic]
            self.node.create_subscription(typ, topic, self._recorder(topic),
                                          QoSProfile(depth=5000,
                                                     reliability=ReliabilityPolicy.RELIABLE))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _recorder(self, topic: str) -> Callable[[Any], None]:
        def cb(msg: Any) -> None:
            with self.lock:
                self.got[topic].append(Received(time.monotonic(), msg))
        return cb

    def _spin(self) -> None:
        while not self._stop and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:
                if self._stop or not self.context.ok():
                    return
                raise

    def close(self) -> None:
        self._stop = True
        self.thread.join(5)
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)

    # -------------------------------------------------------------- helpers
    def clear(self) -> None:
        with self.lock:
            for v in self.got.values():
                v.clear()

    def messages(self, topic: str) -> list[Any]:
        with self.lock:
            return [r.msg for r in self.got[topic]]

    def wait_for(self, pred: Callable[[], bool], timeout: float = 10.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred():
                return True
            time.sleep(0.02)
        return pred()

    def wait_for_node(self, node_name: str = "flight_state_estimator",
                      timeout: float = 20.0) -> bool:
        """Wait until the node under test subscribes to every input topic."""
        return self.wait_for(
            lambda: all(p.get_subscription_count() > 0 for p in self.pubs.values())
            and self._has_service(f"/{node_name}/set_parameters"), timeout)

    def _has_service(self, name: str) -> bool:
        return any(n == name for n, _ in self.node.get_service_names_and_types())

    def publish(self, kind: str, payload: Any) -> None:
        self.pubs[kind].publish(payload)

    def play(self, events: list[tuple[float, str, Any]], rate: float = 1.0,
             stop: Callable[[], bool] | None = None) -> float:
        """Publish (t, kind, payload) events paced at `rate` x their relative times."""
        if not events:
            return 0.0
        t0 = events[0][0]
        w0 = time.monotonic()
        for t, kind, payload in events:
            due = w0 + (t - t0) / rate if rate > 0 else 0.0
            d = due - time.monotonic()
            if d > 0:
                time.sleep(d)
            self.pubs[kind].publish(payload)
            if stop is not None and stop():
                break
        return time.monotonic() - w0

    # ---------------------------------------------------------- parameters
    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 10.0) -> Any:
        cli = self.node.create_client(srv_type, name)
        try:
            if not cli.wait_for_service(timeout_sec=timeout):
                raise AssertionError(f"service {name} not available")
            fut = cli.call_async(request)
            end = time.monotonic() + timeout
            while not fut.done() and time.monotonic() < end:
                time.sleep(0.01)
            if not fut.done():
                raise AssertionError(f"service {name} did not answer")
            return fut.result()
        finally:
            self.node.destroy_client(cli)

    def set_params(self, values: dict[str, Any],
                   node_name: str = "flight_state_estimator") -> list[Any]:
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        req = SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        return list(self.call(SetParameters, f"/{node_name}/set_parameters", req).results)

    def get_params(self, names: list[str],
                   node_name: str = "flight_state_estimator") -> dict[str, Any]:
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        req = GetParameters.Request()
        req.names = list(names)
        res = self.call(GetParameters, f"/{node_name}/get_parameters", req)
        return {n: parameter_value_to_python(v) for n, v in zip(names, res.values, strict=True)}


# ---------------------------------------------------------------------------
# Input streams
# ---------------------------------------------------------------------------

_KIND_OF_TOPIC = {"/imu/data": "imu", "/air_data": "air_data", "/altitude": "altitude",
                  "/attitude": "attitude"}


def sim_events(duration: float = 10.0, seed: int = 5, t0: float = 1_700_000_000.0,
               rates: dict[str, float] | None = None) -> tuple[list[tuple[float, str, bytes]],
                                                               Any]:
    """A simulated flight as (stamp s, kind, CDR bytes) in bag order, and its SimResult."""
    from flight_state_estimator.sim import output as sim_output
    from flight_state_estimator.sim import sensors as sim

    cfg = sim.SimConfig(duration=duration, seed=seed, t0=t0)
    if rates:
        cfg.rates.update(rates)
    res = sim.simulate_flight(cfg)
    events = []
    order = {"air_data": 0, "altitude": 1, "attitude": 2, "imu": 3}
    for td in sim_output.serialize_messages(res):
        kind = _KIND_OF_TOPIC[td.topic]
        for ts, data in zip(td.timestamps_ns, td.data, strict=True):
            events.append((int(ts), order[kind], kind, bytes(data)))
    events.sort(key=lambda e: (e[0], e[1]))
    return [(ts * 1e-9, kind, data) for ts, _, kind, data in events], res


def to_msg(kind: str, data: bytes) -> Any:
    """rclpy message from CDR bytes."""
    from geometry_msgs.msg import PointStamped, QuaternionStamped, Vector3Stamped
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Imu

    types = {"imu": Imu, "air_data": Vector3Stamped, "altitude": PointStamped,
             "attitude": QuaternionStamped}
    return deserialize_message(data, types[kind])


def stamp_s(msg: Any) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def diag_status(diag_msgs: list[Any], name_part: str) -> list[Any]:
    """The statuses whose name contains name_part, in arrival order."""
    return [s for m in diag_msgs for s in m.status if name_part in s.name]


def kv(status: Any) -> dict[str, str]:
    return {v.key: v.value for v in status.values}


def level(status: Any) -> int:
    return int.from_bytes(bytes(status.level), "little")


def no_traceback(text: str) -> bool:
    return "Traceback" not in text
