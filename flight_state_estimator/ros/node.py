"""The live ROS 2 node: joint flight-state and instrument-error estimation on topic streams.

Inputs (relative names, remappable; sensor-data QoS): ``imu/data``, ``air_data``,
``altitude``, ``attitude``. Outputs (reliable QoS): ``state`` (nav_msgs/Odometry),
``imu/corrected`` (sensor_msgs/Imu), ``instrument_errors`` (DiagnosticArray),
``air_velocity`` (geometry_msgs/TwistWithCovarianceStamped: the state's twist, relative to
the air) and ``/diagnostics``. A ``~/reset`` service (std_srvs/Trigger) re-initializes the filter.

Every message is taken as bytes, decoded (cdr.decode_input), converted once
(convert.push_message) and pushed into the one Sequencer shared with the
offline replay, so the node and the replay give the same estimate for the same
messages. Bytes without the layout of the topic's type are dropped (``wrong_type`` when
they have another input type's layout, else ``malformed``; logged once), and a publisher
of another type on an input topic is logged once (DDS does not deliver its messages).
Every message is accounted for in /diagnostics as in the replay's summary.json (used, or
dropped with its reason; messages missing from a stream are estimated from the gaps in its
stamps). Overload is measured (the inputs' lag, receive time minus stamp, above its
floor; the share of the time spent in the callbacks) and handled: the background
relinearization is shed first, and /diagnostics says so. Outputs are stamped with the
estimate time (the stamp of the last IMU sample processed), never the wall clock, and
published as CDR bytes. The state is published first, straight from the estimate: its 85
numbers come from one compiled call (cdr.OutputWriter, numba), as do imu/corrected's;
instrument_errors is cdr.CdrEncoder's. See docs/node.md (Benchmark: where the latency goes).

Run: ``estimator_node [--executor events|single] --ros-args --params-file FILE``
(or ``flight-state-estimator node ...``, or ``ros2 run flight_state_estimator
estimator_node``).

About 800 lines, one rclpy Node class and its main: its parameters, input callbacks,
outputs and /diagnostics share the node's state (serialization is :mod:`.cdr`'s,
the conversions :mod:`.convert`'s).
"""

from __future__ import annotations

import argparse
import gc
import math
import re
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import (
    PointStamped,
    QuaternionStamped,
    TwistWithCovarianceStamped,
    Vector3Stamped,
)
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu
from std_srvs.srv import Trigger

from ..core.estimator import Estimate, FlightEstimator
from ..core.estimator import warm_up as warm_up_estimator
from ..core.sequencer import KINDS, Sequencer
from ..core.stats import chi2_bounds_approx
from ..core.verdict import build_accounting, judge
from ..params import schema as P  # noqa: N812
from ..text import one_line
from . import cdr
from . import messages as rosmsgs
from .convert import DEFAULT_TOPICS, push_message

NODE_NAME = P.DEFAULT_NODE_NAME

DEFAULT_EXECUTOR = "events"
"""Executor used by main(): ``events`` (rclpy.experimental.EventsExecutor) or ``single``
(SingleThreadedExecutor); see docs/node.md for the benchmark that chose it."""

INPUT_QOS_DEPTH = 1000
"""Queue depth of the input subscriptions (1 s of a 1 kHz IMU: a node that falls behind
for a moment catches up without losing or reordering messages)."""

OUTPUT_QOS_DEPTH = 50

MSG_TYPES = {"imu": Imu, "air_data": Vector3Stamped, "altitude": PointStamped,
             "attitude": QuaternionStamped}

NIS_PERSISTENT_TICKS = 3
"""NIS above its 99 % chi-square bounds for this many diagnostics periods -> WARN (below
them the sigmas are conservative: the verdict's note, no warning)."""

N_FLOATS = {"imu": 37, "air_data": 3, "altitude": 3, "attitude": 4}
"""Float64 fields after the header of each input type (their CDR layout)."""
TYPE_NAMES = {"imu": "sensor_msgs/msg/Imu", "air_data": "geometry_msgs/msg/Vector3Stamped",
              "altitude": "geometry_msgs/msg/PointStamped",
              "attitude": "geometry_msgs/msg/QuaternionStamped"}
LAG_FLOOR_TICKS = 30
"""The lag's floor: the smallest lag of the last this many diagnostics periods (the
clocks' offset and the transport's own latency; what is above it is backlog)."""
OVERLOAD_LOAD = 0.6
"""Callbacks busy for more than this share of a diagnostics period, and messages lost or
the inputs behind (overload_lag) in it: overloaded (busy alone is not falling behind; lost
or late inputs alone are upstream's)."""
STALL_FLUSH_S = 0.2
"""No input for this long (wall clock): the sequencer's held samples are processed."""


def overloaded(load: float, lost: int, behind: float, overload_lag: float) -> bool:
    """The node is overloaded: busy (``load``, the share of a diagnostics period in the
    input callbacks, above OVERLOAD_LOAD) and falling behind (``lost``: IMU messages
    missing or late in the period, or ``behind``: its smallest lag above the floor by
    more than ``overload_lag`` s). Busy alone keeps up; late or lost inputs while idle are
    upstream's."""
    return load > OVERLOAD_LOAD and (lost > 0 or behind > overload_lag)


def payload_floats(data: bytes) -> int | None:
    """The number of float64 fields after a std_msgs/Header in CDR ``data`` (None: not
    a header followed by float64s): what tells the input types apart on the wire."""
    if len(data) < 20 or data[0] != 0 or data[1] not in (0, 1):
        return None
    slen = int.from_bytes(data[12:16], "little" if data[1] == 1 else "big")
    start = (12 + slen + 7) & ~7
    rest = len(data) - 4 - start
    if slen < 1 or rest < 0 or rest % 8:
        return None
    return rest // 8

_BUILTIN = P.ROS_BUILTIN_PARAMETERS
_BUILTIN_PREFIXES = P.ROS_BUILTIN_PREFIXES

INPUT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=INPUT_QOS_DEPTH,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
OUTPUT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=OUTPUT_QOS_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


class StartupError(RuntimeError):
    """The node cannot start (bad parameters); the message is one line, already logged."""


@dataclass
class InputState:
    """What the node knows about one input topic (times on the node clock, seconds)."""

    kind: str
    topic: str
    count: int = 0
    last_rx: float | None = None
    last_stamp: float | None = None
    tick_count: int = 0
    tick_time: float | None = None
    rate_hz: float = 0.0
    tick_rejected: dict[str, int] = field(default_factory=dict)
    lag_sum: float = 0.0
    """Sum of the lags (receive time minus stamp, s) in this diagnostics period."""
    lag_n: int = 0
    lag_max: float = -math.inf
    lag_min: float = math.inf
    lag_mean: float = math.nan
    """The last period's mean lag."""
    lag_floors: deque[float] = field(default_factory=lambda: deque(maxlen=LAG_FLOOR_TICKS))
    """The smallest lag of each of the last periods."""

    def add_lag(self, lag: float) -> None:
        self.lag_sum += lag
        self.lag_n += 1
        if lag > self.lag_max:
            self.lag_max = lag
        if lag < self.lag_min:
            self.lag_min = lag

    def reset_lag(self) -> None:
        """Forget the lag statistics (the stamps jumped: another time base)."""
        self.lag_floors.clear()
        self.lag_sum, self.lag_n, self.lag_max, self.lag_min = 0.0, 0, -math.inf, math.inf

    def tick_lag(self) -> tuple[float, float, float]:
        """End of a diagnostics period: (mean lag, largest lag, how far the smallest lag of
        the period is above the floor of the periods before), NaN without messages. The
        smallest lag (not the mean) against the earlier floor: a backlog raises even the
        smallest; stamps running faster or slower than the receive clock (a bag played
        at another rate without /clock) move the lag steadily, and only faster ones can
        look like one (the load tells them apart: :meth:`EstimatorNode._check_overload`)."""
        if not self.lag_n:
            self.lag_mean = math.nan
            return math.nan, math.nan, math.nan
        mean = self.lag_sum / self.lag_n
        floor = min(self.lag_floors) if self.lag_floors else self.lag_min
        out = (mean, self.lag_max, max(self.lag_min - floor, 0.0))
        self.lag_floors.append(self.lag_min)
        self.lag_mean = mean
        self.lag_sum, self.lag_n, self.lag_max, self.lag_min = 0.0, 0, -math.inf, math.inf
        return out


@dataclass
class NisState:
    """Out-of-bounds streak per measurement kind."""

    streak: dict[str, int] = field(default_factory=dict)


def _descriptor(spec: P.ParamSpec) -> ParameterDescriptor:
    f = P.descriptor_fields(spec)
    d = ParameterDescriptor()
    d.name = spec.name
    d.description = f["description"]
    d.additional_constraints = f["additional_constraints"]
    d.read_only = bool(f["read_only"])
    d.floating_point_range = [
        FloatingPointRange(from_value=float(lo), to_value=float(hi), step=float(st))
        for lo, hi, st in f["floating_point_range"]
    ]
    d.integer_range = [
        IntegerRange(from_value=int(lo), to_value=int(hi), step=int(st))
        for lo, hi, st in f["integer_range"]
    ]
    return d


class EstimatorNode(Node):
    """rclpy node around one FlightEstimator and one Sequencer."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.p = self._declare_parameters()
        p = self.p
        self.estimator = FlightEstimator(p)
        self.sequencer = self._make_sequencer()
        self._publish_rate = float(p["publish_rate"])
        self._last_bucket: int | None = None
        self._published = 0
        self._imu_frame_id = "imu_link"
        self._events: list[tuple[float, str, str]] = []  # (node time, kind, text)
        self._events_since_tick: list[str] = []
        self._gaps_seen = 0
        self._internal_errors = 0
        self._busy = 0.0  # s in the input callbacks this diagnostics period
        self._busy_since = time.perf_counter()
        self._load = 0.0
        self._overloaded = False
        self._behind = 0.0  # the IMU's lag above its floor in the last period (s)
        self._overload_lag = float(p["overload_lag"])
        self._wrong_publishers = 0
        self._imu_lost = 0  # IMU messages missing or late so far (overload)
        self._wrong_logged: set[tuple[Any, ...]] = set()
        self._nis = NisState()
        self._sim_time = bool(self.get_clock().ros_time_is_active)
        self._encoder = cdr.CdrEncoder(p["world_frame"], p["base_frame"], p["imu_frame"],
                                           message=str(p["filter"]))
        self._writer = cdr.OutputWriter(p["world_frame"], p["base_frame"], p["imu_frame"])
        self._writer.warm_up()
        # the estimator's kernels too (the background relinearization's first call would
        # otherwise compile in the middle of the flight on a fresh install)
        warm_up_estimator(p)

        self.pub_state = self.create_publisher(Odometry, "state", OUTPUT_QOS)
        self.pub_imu = self.create_publisher(Imu, "imu/corrected", OUTPUT_QOS)
        self.pub_errors = self.create_publisher(DiagnosticArray, "instrument_errors", OUTPUT_QOS)
        self.pub_air = self.create_publisher(TwistWithCovarianceStamped, "air_velocity",
                                             OUTPUT_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", OUTPUT_QOS)

        self.inputs: dict[str, InputState] = {}
        self._subs = []
        for kind in KINDS:
            sub = self.create_subscription(
                MSG_TYPES[kind], DEFAULT_TOPICS[kind], self._callback(kind), INPUT_QOS,
                raw=True,  # decoded by cdr.decode_input: several times cheaper
            )
            self._subs.append(sub)
            self.inputs[kind] = InputState(kind, sub.topic_name)

        self.srv_reset = self.create_service(Trigger, "~/reset", self._on_reset)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.timer_diag = self.create_timer(1.0 / float(p["diagnostics_rate"]), self._on_diag_timer)
        self.get_logger().info(
            f"started: filter={p['filter']} imu_frame={p['imu_frame']} "
            f"publish_rate={p['publish_rate']:g} Hz reorder_window={p['reorder_window']:g} s; "
            "inputs " + ", ".join(s.topic for s in self.inputs.values())
        )
        if p["relinearize"]:
            self.get_logger().warning(
                "relinearize is true: it needs the whole flight (offline replay only); "
                "the live node runs the filter in a single pass"
            )

    # ------------------------------------------------------------- parameters
    def _declare_parameters(self) -> dict[str, Any]:
        overrides = dict(getattr(self, "_parameter_overrides", {}))
        errors: list[str] = []
        values: dict[str, Any] = {}
        for name, spec in P.PARAMETERS.items():
            value = spec.default
            if name in overrides:
                try:
                    value = P.validate(name, overrides[name].value)
                except P.ParameterError as exc:
                    errors.append(str(exc))
            values[name] = value
            self.declare_parameter(name, value, _descriptor(spec), ignore_override=True)
        for name in overrides:
            if name in P.PARAMETERS or name in _BUILTIN or name.startswith(_BUILTIN_PREFIXES):
                continue
            if self.has_parameter(name):
                continue
            try:
                P.validate(name, overrides[name].value)
            except P.ParameterError as exc:
                errors.append(str(exc))
        if errors:
            for e in errors:
                self.get_logger().error(f"invalid parameter: {e}")
            raise StartupError(errors[0])
        return values

    def _on_set_parameters(self, parameters: list[Any]) -> SetParametersResult:
        accepted: list[tuple[str, Any]] = []
        for prm in parameters:
            name = prm.name
            if name not in P.PARAMETERS:
                continue  # use_sim_time and other ROS built-ins
            try:
                v = P.check_live_change(name, prm.value, self.p.get(name))
            except P.ParameterError as exc:
                reason = exc.reason
                if "read-only while running" in reason:
                    reason = f"cannot change while running: {name} ({reason})"
                else:
                    reason = str(exc)
                self.get_logger().warning(f"rejected parameter change: {reason}")
                return SetParametersResult(successful=False, reason=reason)
            accepted.append((name, v))
        for name, v in accepted:
            if v == self.p.get(name):
                continue
            self.p[name] = v
            self.estimator.set_param(name, v)
            if name == "publish_rate":
                self._publish_rate = float(v)
                self._last_bucket = None
            elif name == "overload_lag":
                self._overload_lag = float(v)
            self.get_logger().info(f"parameter {name} = {v!r} (applied)")
        return SetParametersResult(successful=True, reason="")

    # ------------------------------------------------------------------ input
    def _make_sequencer(self) -> Sequencer:
        return Sequencer(
            self.estimator, float(self.p["reorder_window"]),
            on_estimate=self._on_estimate, on_event=self._on_event,
        )

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _rx_time(self) -> float:
        """Arrival time of a message on the node clock (s), cheaply.

        The node clock is the system clock unless sim time is active (then /clock):
        time.time() is the same clock and costs 0.2 us instead of 4 us (much more
        after the CPU has been idle) for Clock.now(), on every input message.
        """
        return self._now() if self._sim_time else time.time()

    def _check_clock(self) -> None:
        """Follow use_sim_time switching on or off: re-base the arrival times."""
        sim = self.get_clock().ros_time_is_active
        if sim == self._sim_time:
            return
        old_now = self._rx_time()
        self._sim_time = sim
        shift = self._rx_time() - old_now
        for inp in self.inputs.values():
            if inp.last_rx is not None:
                inp.last_rx += shift

    def _callback(self, kind: str) -> Callable[[Any], None]:
        inp_ref: list[InputState] = []

        def cb(msg: Any) -> None:
            t_busy = time.perf_counter()
            if not inp_ref:
                inp_ref.append(self.inputs[kind])
            inp = inp_ref[0]
            inp.count += 1
            inp.last_rx = self._rx_time()
            st = self.sequencer.stats
            n_before = st.received.get(kind, 0)
            try:
                self._take(kind, msg, inp)
            except Exception as exc:  # keep running; report
                self._internal_errors += 1
                st = self.sequencer.stats
                if st.received.get(kind, 0) == n_before:  # not counted yet: account for it
                    st.received[kind] = n_before + 1
                    st.reject(kind, "internal_error")
                self.get_logger().error(
                    f"internal error on {inp.topic}: {type(exc).__name__}: {exc}",
                    throttle_duration_sec=5.0,
                )
            self._busy += time.perf_counter() - t_busy

        return cb

    def _take(self, kind: str, data: bytes, inp: InputState) -> None:
        seq = self.sequencer
        n = payload_floats(data)
        if n != N_FLOATS[kind]:  # not this type's layout: another input type's, or garbage
            like = [k for k, m in N_FLOATS.items() if m == n and k != kind]
            reason = "wrong_type" if like else "malformed"
            seq.stats.received[kind] = seq.stats.received.get(kind, 0) + 1
            seq.stats.reject(kind, reason)
            key = (kind, reason, n)
            if key not in self._wrong_logged:
                self._wrong_logged.add(key)
                what = (f"has the layout of {TYPE_NAMES[like[0]]}, not {TYPE_NAMES[kind]}"
                        if like else f"does not have the layout of {TYPE_NAMES[kind]}")
                self.get_logger().warning(
                    f"{inp.topic}: a message of {len(data)} bytes {what}: dropped, counted "
                    f"as {reason} (logged once)")
            return
        try:
            msg = cdr.decode_input(kind, data)
        except cdr.MalformedMessage:
            seq.stats.received[kind] = seq.stats.received.get(kind, 0) + 1
            seq.stats.reject(kind, "malformed")
            return
        frame_id = self._imu_frame_id
        if kind == "imu":  # before the push: the estimate it produces is published with it
            self._imu_frame_id = msg.header.frame_id or frame_id
        sample = push_message(seq, kind, msg, self.p["imu_frame"], self.p["use_imu_orientation"],
                              self.p["use_message_covariance"], inp.last_rx)
        if sample is None:  # rejected: counted by push_message; keep the last good frame id
            self._imu_frame_id = frame_id
            return
        inp.last_stamp = sample.stamp
        inp.add_lag(inp.last_rx - sample.stamp)
        if kind == "imu":
            c = self.estimator.counters
            if c.imu_gaps != self._gaps_seen:
                self._gaps_seen = c.imu_gaps
                self._on_event("imu_gap", f"IMU gap before t={sample.stamp:.3f} s: motion "
                               "states restarted, instrument errors carried on (longest gap "
                               f"so far {c.longest_imu_gap_s:.3f} s)")

    def _on_event(self, kind: str, text: str) -> None:
        if kind in ("time_jump", "reset"):  # the stamps' time base moved: so does the lag
            for inp in self.inputs.values():
                inp.reset_lag()
            self._behind = 0.0
        self._events.append((self._now(), kind, text))
        del self._events[:-20]
        self._events_since_tick.append(f"{kind}: {text}")
        if kind == "time_jump":
            self._last_bucket = None
        self.get_logger().warning(text)

    # ----------------------------------------------------------------- output
    def _on_estimate(self, est: Estimate) -> None:
        # est's covariances are computed on first use, here, before the estimator moves on
        rate = self._publish_rate
        if rate > 0.0:
            bucket = math.floor(est.t * rate + 1e-6)
            if bucket == self._last_bucket:
                return
            self._last_bucket = bucket
        self.publish_estimate(est)

    def publish_estimate(self, est: Estimate) -> None:
        """Publish state, imu/corrected, instrument_errors and air_velocity of one estimate.

        The state first, built by one compiled call (cdr.OutputWriter), before anything
        else is done: it is the latency-critical output.
        """
        out = self._writer
        if not out.finite(est):  # z or P not finite: publish nothing
            self.sequencer.stats.reject("imu", "non_finite_estimate")
            return
        input_var = self.estimator.model.input_var
        state = out.state(est, input_var)
        self.pub_state.publish(state)
        self.pub_imu.publish(out.imu_corrected(est, input_var, self._imu_frame_id))
        self.pub_errors.publish(self._encoder.instrument_errors(est))
        self.pub_air.publish(self._encoder.air_velocity_from_state(state))
        self._published += 1

    def _on_reset(self, request: Any, response: Any) -> Any:
        self.sequencer.flush()  # what it holds is accounted for before the reset
        stats = self.sequencer.stats
        self.estimator.reset()
        self.sequencer = self._make_sequencer()
        self.sequencer.stats = stats
        stats.resets += 1
        self._last_bucket = None
        self._on_event("reset", "reset by service call: the estimate re-initializes "
                       "from the next samples")
        response.success = True
        response.message = "estimator reset; it re-initializes from the next samples"
        return response

    # ------------------------------------------------------------ diagnostics
    def _on_diag_timer(self) -> None:
        try:
            self._check_stall()
            self._check_publishers()
            self.pub_diag.publish(self.diagnostics())
        except Exception as exc:
            self._internal_errors += 1
            self.get_logger().error(f"diagnostics failed: {type(exc).__name__}: {exc}",
                                    throttle_duration_sec=5.0)

    def _check_stall(self) -> None:
        """Inputs silent for STALL_FLUSH_S: process what the sequencer holds (it waits for
        later stamps to release samples, which a stream that stopped does not send)."""
        seq = self.sequencer
        if not seq.held:
            return
        last = max((i.last_rx for i in self.inputs.values() if i.last_rx is not None),
                   default=None)
        if last is not None and self._rx_time() - last > STALL_FLUSH_S:
            seq.flush()

    def _check_publishers(self) -> None:
        """A publisher of another type on an input topic: logged once (DDS matches
        publishers and subscriptions by type, so its messages never reach the node)."""
        for kind, inp in self.inputs.items():
            try:
                infos = self.get_publishers_info_by_topic(inp.topic)
            except Exception:  # the graph is not available: nothing to say
                return
            for info in infos:
                typ = str(info.topic_type)
                if typ == TYPE_NAMES[kind]:
                    continue
                key = ("publisher", inp.topic, tuple(info.endpoint_gid), typ)
                if key in self._wrong_logged:
                    continue
                self._wrong_logged.add(key)
                self._wrong_publishers += 1
                who = f"{info.node_namespace.rstrip('/')}/{info.node_name}"
                self.get_logger().warning(
                    f"{inp.topic}: publisher {who} has type {typ}, not {TYPE_NAMES[kind]}: "
                    "its messages are refused (they do not reach this node; logged once)")

    def _check_overload(self, lost: int) -> tuple[float, float]:
        """The load (share of the last period in the input callbacks) and how far the IMU
        is behind its lag floor; overloaded when busy (OVERLOAD_LOAD) and falling behind
        (``lost``: IMU messages missing or late in the period, or behind > overload_lag):
        the background relinearization is shed (logged once)."""
        now = time.perf_counter()
        span = now - self._busy_since
        self._load = self._busy / span if span > 0 else 0.0
        self._busy, self._busy_since = 0.0, now
        behind = self._behind
        over = overloaded(self._load, lost, behind, self._overload_lag)
        if over and not self._overloaded:
            text = (f"overloaded: callbacks busy {100 * self._load:.0f} % of the time, "
                    f"{lost} IMU messages lost or late, inputs {behind:.3f} s behind their "
                    "stamps (above the lag floor)")
            if self.estimator.shed_background():
                text += ("; the background relinearization is shed (the estimates from "
                         "here on differ from an offline replay's)")
            self._on_event("overload", text)
        elif not over and self._overloaded:
            self._on_event("overload", "caught up: inputs no longer behind their stamps")
        self._overloaded = over
        return self._load, behind

    def diagnostics(self) -> DiagnosticArray:
        """The /diagnostics message: one status per input and one for the filter."""
        self._check_clock()
        now = self._now()
        stale = float(self.p["stale_timeout"])
        st = self.sequencer.stats
        c = self.estimator.counters
        acc = build_accounting(st.received, st.rejected, c.used, c.dropped,
                               self.estimator.pending(), st.missing)
        lags = {kind: inp.tick_lag() for kind, inp in self.inputs.items()}
        behind = lags["imu"][2]
        self._behind = behind if math.isfinite(behind) else 0.0
        imu_lost = int(acc["imu"].get("missing_estimated", 0)) + int(
            acc["imu"]["dropped"].get("late", 0))
        self._check_overload(imu_lost - self._imu_lost)
        self._imu_lost = imu_lost
        statuses = []
        for kind, inp in self.inputs.items():
            if inp.tick_time is not None and now > inp.tick_time:
                inp.rate_hz = (inp.count - inp.tick_count) / (now - inp.tick_time)
            inp.tick_time, inp.tick_count = now, inp.count
            age = math.inf if inp.last_rx is None else max(now - inp.last_rx, 0.0)
            vals: list[tuple[str, Any]] = [
                ("topic", inp.topic),
                ("rate_hz", round(inp.rate_hz, 3)),
                ("age_s", round(age, 4) if math.isfinite(age) else "never"),
                ("received", inp.count),
                ("processed", st.processed.get(kind, 0)),
                ("rejected", st.rejected_total(kind)),
            ]
            vals += [(f"rejected_{r}", n) for r, n in sorted(st.rejected.get(kind, {}).items())]
            a = acc[kind]  # as summary.json's accounting: messages == used + dropped
            vals += [("messages", a["messages"]), ("used", a["used"])]
            vals += [(f"dropped_{r}", n) for r, n in sorted(a["dropped"].items())]
            if a.get("missing_estimated"):
                vals.append(("missing_estimated", a["missing_estimated"]))
            mean, worst, above = lags[kind]
            if math.isfinite(mean):
                vals += [("lag_s", round(mean, 4)), ("lag_max_s", round(worst, 4)),
                         ("lag_above_floor_s", round(above, 4))]
            if kind != "imu":
                vals.append(("updates", c.updates.get(kind, 0)))
                vals.append(("rejected_gate", c.rejected_gate.get(kind, 0)))
            vals += [(f"skipped_{r}", n) for r, n in sorted(c.skipped.items())
                     if r.startswith(kind)]
            if inp.last_stamp is not None:
                vals.append(("last_stamp", inp.last_stamp))
            if kind == "imu":
                vals += [("imu_gaps", c.imu_gaps), ("longest_gap_s", c.longest_imu_gap_s)]
            if inp.last_rx is None:
                level = rosmsgs.ERROR if kind == "imu" else rosmsgs.WARN
                text = "no messages yet" + (": no state output" if kind == "imu" else "")
            elif age > stale:
                level = rosmsgs.ERROR if kind == "imu" else rosmsgs.WARN
                text = f"stale: no message for {age:.2f} s" + (
                    " (IMU missing: state output stopped)" if kind == "imu"
                    else " (estimate coasting on the IMU)")
            else:
                level, text = rosmsgs.OK, f"{inp.rate_hz:.1f} Hz"
            rej = dict(st.rejected.get(kind, {}))
            new = {r: n - inp.tick_rejected.get(r, 0) for r, n in rej.items()
                   if n > inp.tick_rejected.get(r, 0)}
            inp.tick_rejected = rej
            if new and level == rosmsgs.OK:
                level = rosmsgs.WARN
                text += "; rejected since last report: " + ", ".join(
                    f"{n} {r}" for r, n in sorted(new.items()))
                if "late" in new:
                    text += " (older than reorder_window: node overloaded or input delayed)"
            if (level == rosmsgs.OK and math.isfinite(above) and above > self._overload_lag
                    and not self._overloaded):
                level = rosmsgs.WARN
                text += f"; arriving {above:.2f} s later behind their stamps than before"
            if level == rosmsgs.OK and a["dropped"].get("unaccounted"):
                level = rosmsgs.WARN
                text += f"; {a['dropped']['unaccounted']} messages unaccounted"
            statuses.append(rosmsgs.status(f"{self.get_name()}: input {inp.topic}", level, text,
                                           vals, hardware_id=kind))
        statuses.append(self._filter_status(now))
        stamp = est_t if (est_t := self.estimator.t) is not None else now
        return rosmsgs.diagnostics_msg(stamp if math.isfinite(stamp) else now, statuses)

    def _nis_summary(self) -> dict[str, tuple[int, float, float, float, float]]:
        """kind -> (n updates, sum NIS, dof, lo, hi) over the last nis_window updates."""
        window = int(self.p["nis_window"])
        hist = self.estimator.nis_history
        acc: dict[str, list[float]] = {}
        for i in range(len(hist) - 1, max(len(hist) - 20 * window, 0) - 1, -1):
            _, kind, nis, m = hist[i]
            a = acc.setdefault(kind, [0, 0.0, 0])
            if a[0] >= window:
                if all(v[0] >= window for v in acc.values()) and len(acc) >= 3:
                    break
                continue
            a[0] += 1
            a[1] += nis
            a[2] += m
        out = {}
        for kind, (n, s, dof) in acc.items():
            lo, hi = chi2_bounds_approx(int(dof))
            out[kind] = (int(n), float(s), int(dof), lo, hi)
        return out

    def _filter_status(self, now: float) -> Any:
        est = self.estimator
        st = self.sequencer.stats
        c = est.counters
        vals: list[tuple[str, Any]] = [
            ("filter", self.p["filter"]),
            ("initialized", est.initialized),
            ("estimate_time", est.t if est.t is not None else "none"),
            ("imu_steps", c.imu_steps),
            ("published", self._published),
            ("reordered", st.reordered),
            ("unreported_estimates", st.unreported),
            ("time_jumps", st.time_jumps),
            ("time_jumps_forward", c.time_jumps_forward),
            ("resets", st.resets),
            ("hold_s", round(st.hold_s, 4)),
            ("held", self.sequencer.held),
            ("load", round(self._load, 3)),
            ("behind_s", round(self._behind, 4)),
            ("overloaded", self._overloaded),
            ("wrong_type_publishers", self._wrong_publishers),
            ("refused_nonfinite", c.refused_nonfinite),
            ("internal_errors", self._internal_errors),
            ("background_relinearization", est.relinearization_status()),
        ]
        vals += [(f"skipped_{k}", n) for k, n in sorted(c.skipped.items())]
        level, msgs = rosmsgs.OK, []
        nis = self._nis_summary()
        for kind, (n, s, dof, lo, hi) in sorted(nis.items()):
            mean = s / dof if dof else math.nan
            vals += [(f"nis_{kind}_mean_per_dof", round(mean, 4)),
                     (f"nis_{kind}_bounds_per_dof",
                      f"[{lo / max(dof, 1):.3f}, {hi / max(dof, 1):.3f}]"),
                     (f"nis_{kind}_updates", n)]
            high = n >= min(20, int(self.p["nis_window"])) and s > hi
            streak = self._nis.streak.get(kind, 0) + 1 if high else 0
            self._nis.streak[kind] = streak
            if streak >= NIS_PERSISTENT_TICKS:
                level = max(level, rosmsgs.WARN)
                msgs.append(f"NIS of {kind} above its bounds ({mean:.2f} per dof: sigmas too "
                            "small for the innovations)")
        if est.initialized:
            e = est.estimate()
            ok = e is not None and np.all(np.isfinite(e.z)) and np.all(np.isfinite(e.P))
            if ok:
                sig = e.sigma()
                vals.append(("min_variance", float(np.min(np.diag(e.P)))))
                vals.append(("max_sigma", float(np.max(sig))))
            else:
                level = rosmsgs.ERROR
                msgs.append("estimate not finite")
        else:
            level = max(level, rosmsgs.WARN)
            msgs.append("not initialized (waiting for IMU, air data, altitude and attitude)")
        if self._overloaded:
            level = max(level, rosmsgs.WARN)
            msgs.append(f"overloaded: inputs {self._behind:.2f} s behind, load "
                        f"{100 * self._load:.0f} %; background relinearization "
                        f"{est.relinearization_status()}")
        if st.hold_s:
            msgs.append(f"IMU arriving out of order: inputs held {1000 * st.hold_s:.0f} ms")
        facts = est.facts()
        facts.with_accounting(build_accounting(
            st.received, st.rejected, c.used, c.dropped, est.pending(), st.missing))
        verdict = judge(facts)
        vals.append(("verdict", verdict.status))
        vals += [(f"verdict_{level_}_{i}", text)
                 for i, (level_, text) in enumerate(verdict.findings) if level_ != "note"]
        if verdict.status != "ok" and facts.initialized:  # never started: "not initialized"
            level = max(level, rosmsgs.ERROR if verdict.status == "failed" else rosmsgs.WARN)
            msgs.append(f"verdict {verdict.status}: {verdict.reasons[0]}")
        for kind in self.inputs:
            vals.append((f"used_{kind}", c.used.get(kind, 0)))
            vals += [(f"dropped_{kind}_{r}", n) for r, n in sorted(c.dropped.get(kind, {}).items())]
        if self._events_since_tick:
            level = max(level, rosmsgs.WARN)
            msgs.append("; ".join(self._events_since_tick[-3:]))
            self._events_since_tick.clear()
        if self._events:
            t_ev, kind, text = self._events[-1]
            vals.append(("last_event", f"{kind}: {text}"))
            vals.append(("last_event_age_s", round(now - t_ev, 3)))
        text = "; ".join(msgs) if msgs else "ok"
        return rosmsgs.status(f"{self.get_name()}: filter", level, text, vals,
                              hardware_id=str(self.p["filter"]))


# ---------------------------------------------------------------------- main
def make_executor(kind: str, context: Any = None) -> Any:
    """``events`` -> rclpy.experimental.EventsExecutor, ``single`` -> SingleThreadedExecutor."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    if kind == "single":
        return SingleThreadedExecutor(context=context)
    raise ValueError(f"unknown executor {kind!r} (expected events or single)")


def spin(executor: Any, context: Any) -> None:
    """Spin until the context shuts down (SIGINT/SIGTERM).

    A loop of spin_once rather than executor.spin(): in rclpy 7.1 (Jazzy, PyPI
    wheels) EventsExecutor.spin() busy-loops without running timers and does not
    return on SIGINT, while spin_once() works with both executors.
    """
    while context.ok():
        executor.spin_once(timeout_sec=0.5)


def freeze_startup_objects() -> None:
    """Move every object that exists now (modules, numba, rclpy, the node) out of the
    garbage collector's reach (gc.freeze): its full collections then scan only what the
    node made since, 1 ms instead of 25 ms in the middle of a callback."""
    gc.collect()
    gc.freeze()


def _own_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="estimator_node",
        description="Live joint flight-state and instrument-error estimator (ROS 2 node). "
        "ROS arguments follow --ros-args (e.g. --params-file FILE, -p name:=value, -r from:=to).",
    )
    ap.add_argument("--executor", choices=("events", "single"), default=DEFAULT_EXECUTOR,
                    help=f"rclpy executor (default {DEFAULT_EXECUTOR})")
    return ap


def _error_text(exc: BaseException) -> str:
    """One line of an exception's text, without rcl's source locations."""
    return one_line(re.sub(r",? at /\S+:\d+", "", str(exc))) or type(exc).__name__


def main(args: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM. args: command line without the program name."""
    argv = list(sys.argv[1:] if args is None else args)
    from rclpy.utilities import remove_ros_args

    try:
        own = remove_ros_args(["estimator_node", *argv])[1:]
    except Exception as exc:  # e.g. a params file rcl cannot parse
        print(f"estimator_node: error: {_error_text(exc)}", file=sys.stderr)
        return 1
    opts = _own_parser().parse_args(own)
    try:
        rclpy.init(args=["estimator_node", *argv])
    except Exception as exc:
        print(f"estimator_node: error: {_error_text(exc)}", file=sys.stderr)
        return 1
    node = None
    rc = 0
    try:
        node = EstimatorNode()
        freeze_startup_objects()
        executor = make_executor(opts.executor)
        executor.add_node(node)
        spin(executor, node.context)
    except StartupError:
        rc = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # e.g. an rcl error while creating the node
        print(f"estimator_node: error: {_error_text(exc)}", file=sys.stderr)
        rc = 1
    finally:
        if node is not None:
            try:
                node.destroy_node()
            except Exception:
                pass
        rclpy.try_shutdown()
    return rc


if __name__ == "__main__":
    sys.exit(main())
