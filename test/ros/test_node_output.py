"""node.OutputWriter, the node's compiled fast path for ``state`` and ``imu/corrected``,
gives the messages of rosmsgs.state_msg / imu_corrected_msg (to round-off) on real
estimates of every filter; and the node's latency helpers behave."""

from __future__ import annotations

import math

import numpy as np
import pytest
from synthetic import flight

from flight_state_estimator.core.estimator import FlightEstimator
from flight_state_estimator.core.jit import HAVE_NUMBA
from flight_state_estimator.core.sequencer import Sequencer
from flight_state_estimator.params import schema as params
from flight_state_estimator.ros import cdr
from flight_state_estimator.ros import messages as rosmsgs
from flight_state_estimator.ros import node as N  # noqa: N812


def _values(msg) -> np.ndarray:
    """Every float of an Odometry or Imu message, in field order."""
    if hasattr(msg, "pose"):
        p, t = msg.pose, msg.twist
        return np.r_[p.pose.position.x, p.pose.position.y, p.pose.position.z,
                     p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z,
                     p.pose.orientation.w, p.covariance,
                     t.twist.linear.x, t.twist.linear.y, t.twist.linear.z,
                     t.twist.angular.x, t.twist.angular.y, t.twist.angular.z, t.covariance]
    o, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
    return np.r_[o.x, o.y, o.z, o.w, msg.orientation_covariance, w.x, w.y, w.z,
                 msg.angular_velocity_covariance, a.x, a.y, a.z,
                 msg.linear_acceleration_covariance]


def _close(got: np.ndarray, want: np.ndarray) -> None:
    # covariances: round-off relative to the largest entry of the same message part
    scale = np.maximum(np.abs(want), 1e-12 * np.max(np.abs(want)))
    assert np.all(np.abs(got - want) <= 1e-12 * scale + 1e-18), np.max(np.abs(got - want) / scale)


@pytest.mark.parametrize("imu_frame", ["flu", "frd"])
@pytest.mark.parametrize("filt", ["ekf", "joint_ud", "joint"])
def test_output_writer_equals_messages(filt, imu_frame):
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Imu

    p = params.defaults()
    p["filter"] = filt
    est = FlightEstimator(p)
    writer = cdr.OutputWriter("odom", "fuselage", imu_frame)
    assert writer.compiled == HAVE_NUMBA
    checked = []

    def on_estimate(e):
        if len(checked) % 7:  # every 7th step (the test is about values, not speed)
            checked.append(None)
            return
        assert writer.finite(e)
        var = est.model.input_var
        s = deserialize_message(writer.state(e, var), Odometry)
        ref = rosmsgs.state_msg(e, "odom", "fuselage")
        assert s.header == ref.header and s.child_frame_id == ref.child_frame_id
        _close(_values(s), _values(ref))
        fid = "imu_link" if len(checked) % 2 else "ahrs"
        i = deserialize_message(writer.imu_corrected(e, var, fid), Imu)
        ref = rosmsgs.imu_corrected_msg(e, fid, imu_frame=imu_frame)
        assert i.header == ref.header
        _close(_values(i), _values(ref))
        checked.append(e.t)

    seq = Sequencer(est, 0.05, on_estimate=on_estimate)
    samples, _ = flight(duration=4.0, seed=1)
    for smp in samples:
        seq.push(smp)
    assert len([t for t in checked if t is not None]) > 50


def test_output_writer_without_numba_is_the_cdr_encoder():
    p = params.defaults()
    est = FlightEstimator(p)
    got = []
    seq = Sequencer(est, 0.05, on_estimate=got.append)
    samples, _ = flight(duration=1.0, seed=2)
    writer = cdr.OutputWriter("map", "base_link", "flu", compiled=False)
    enc = cdr.CdrEncoder("map", "base_link", "flu")
    for smp in samples:
        got.clear()
        seq.push(smp)
        for e in got:
            var = est.model.input_var
            assert writer.state(e, var) == enc.state(e)
            assert writer.imu_corrected(e, var, "x") == enc.imu_corrected(e, "x")


def test_not_finite_estimate_is_detected():
    p = params.defaults()
    est = FlightEstimator(p)
    got = []
    seq = Sequencer(est, 0.05, on_estimate=got.append)
    for smp in flight(duration=0.3, seed=3)[0]:
        seq.push(smp)
    for compiled in (True, False):
        w = cdr.OutputWriter("map", "base_link", "flu", compiled=compiled and HAVE_NUMBA)
        e = est.estimate()
        assert w.finite(e)
        z = e.z.copy()
        e.z[3] = math.nan
        assert not w.finite(e)
        e.z[:] = z
        e = est.estimate()
        P = e.P.copy()
        e.P[5, 20] = math.inf
        assert not w.finite(e)
        e.P[:] = P


def test_rx_time_is_the_node_clock():
    """The cheap arrival time (time.time) is the node clock when sim time is off."""
    import os

    import rclpy
    from node_harness import module_domain

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=module_domain(81))
    try:
        node = N.EstimatorNode(context=ctx)
        try:
            assert not node._sim_time
            assert abs(node._rx_time() - node._now()) < 0.05
            node.inputs["imu"].last_rx = node._rx_time() - 2.0
            node.set_parameters([rclpy.parameter.Parameter("use_sim_time", value=True)])
            node._check_clock()  # sim time on, no /clock yet: node time 0
            assert node._sim_time
            assert node._now() == 0.0
            assert node.inputs["imu"].last_rx == pytest.approx(-2.0, abs=0.05)
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
