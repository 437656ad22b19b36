"""Outputs that fit ROS (REP-103/105): ``state``'s numbers, the ``air_velocity`` topic, and the
replay's estimates.csv at ``csv_rate``.

- ``state`` keeps the contract: position (0, 0, h) with x and y "unknown" (variance 1e6), the
  orientation, the air-relative body velocity and the corrected rates;
- ``air_velocity`` (geometry_msgs/TwistWithCovarianceStamped) is the state's twist and its
  covariance, stamped alike, in ``base_frame``: from the encoders, the node's compiled path
  and the output bag;
- ``csv_rate`` keeps the first estimate of each 1/csv_rate s, the very rows (bytes) of the
  full CSV, and nothing else changes;
- the output bag lands in DIR when DIR is a relative path (its writer process runs in
  another working directory).
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from geometry_msgs.msg import TwistWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message
from test_node_rosmsgs import _estimate

from flight_state_estimator.core.names import AUG_INDEX, N_INPUT
from flight_state_estimator.replay import pipeline as replay
from flight_state_estimator.replay import sinks
from flight_state_estimator.ros import bagio, cdr
from flight_state_estimator.ros import messages as rosmsgs


def _twist(msg):
    tw = msg.twist.twist
    return (np.array([tw.linear.x, tw.linear.y, tw.linear.z, tw.angular.x, tw.angular.y,
                      tw.angular.z]), np.array(msg.twist.covariance))


@pytest.mark.parametrize("psi", [0.7, math.nan])
def test_state_position_is_z_only_and_air_velocity_is_its_twist(psi):
    est = _estimate(3, psi)
    z = est.z
    enc = cdr.CdrEncoder("map", "base_link", "flu")
    state = deserialize_message(enc.state(est), Odometry)
    p = state.pose.pose.position
    assert (p.x, p.y, p.z) == (0.0, 0.0, pytest.approx(z[AUG_INDEX["h"]]))
    cov = np.array(state.pose.covariance).reshape(6, 6)
    # x, y and yaw: unknown (the contract's 1e6), uncorrelated with anything
    for i in (0, 1, 5):
        assert cov[i, i] == rosmsgs.UNKNOWN_VARIANCE == 1e6
        assert np.count_nonzero(cov[i]) == 1 and np.count_nonzero(cov[:, i]) == 1
    assert state.header.frame_id == "map" and state.child_frame_id == "base_link"

    raw = enc.air_velocity(est)
    air = deserialize_message(raw, TwistWithCovarianceStamped)
    assert air.header.frame_id == "base_link"
    assert (air.header.stamp.sec, air.header.stamp.nanosec) == (
        state.header.stamp.sec, state.header.stamp.nanosec)
    v, c = _twist(air)
    vs, cs = _twist(state)
    assert np.array_equal(v, vs) and np.array_equal(c, cs)
    # the body velocity in FLU (u, -v, -w) of the estimate, relative to the air
    assert v[:3].tolist() == [z[AUG_INDEX["u"]], -z[AUG_INDEX["v"]], -z[AUG_INDEX["w"]]]
    # the rclpy builder gives the same message
    ref = rosmsgs.air_velocity_msg(est, "base_link")
    vr, cr = _twist(ref)
    assert np.array_equal(vr, v) and np.array_equal(cr, c)
    assert ref.header.frame_id == "base_link"


def test_air_velocity_from_the_nodes_compiled_state():
    est = _estimate(5, 0.2)
    input_var = np.full(N_INPUT, 1e-4)
    writer = cdr.OutputWriter("map", "base_link", "flu")
    enc = cdr.CdrEncoder("map", "base_link", "flu")
    state = writer.state(est, input_var)
    air = deserialize_message(enc.air_velocity_from_state(state), TwistWithCovarianceStamped)
    v, c = _twist(air)
    vs, cs = _twist(deserialize_message(state, Odometry))
    assert np.array_equal(v, vs) and np.array_equal(c, cs)
    assert struct.unpack_from("<iI", state, 4) == (air.header.stamp.sec, air.header.stamp.nanosec)


def test_output_bag_air_velocity_is_the_state_twist(tiny_bag, tmp_path):
    replay.replay_bag(tiny_bag, tmp_path / "o", report=False)
    by_topic: dict[str, dict[int, object]] = {}
    for topic, _typ, ts, msg in bagio.iter_messages(tmp_path / "o" / "estimates",
                                                    ["state", "air_velocity"]):
        by_topic.setdefault(topic, {})[ts] = msg
    states, airs = by_topic["/state"], by_topic["/air_velocity"]
    assert states and list(states) == list(airs)
    for ts, st in states.items():
        air = airs[ts]
        assert air.header.frame_id == "base_link"
        tw, ta = st.twist.twist, air.twist.twist
        assert (ta.linear.x, ta.linear.y, ta.linear.z) == (tw.linear.x, tw.linear.y, tw.linear.z)
        assert (ta.angular.x, ta.angular.y, ta.angular.z) == (
            tw.angular.x, tw.angular.y, tw.angular.z)
        assert np.array_equal(air.twist.covariance, st.twist.covariance)


# ------------------------------------------------------------------------ csv_rate
def test_csv_rate_keeps_the_first_row_of_each_period(sim_bag, tmp_path):
    full = replay.replay_bag(sim_bag, tmp_path / "full", report=False, write_bag=False)
    s = replay.replay_bag(sim_bag, tmp_path / "dec", {"csv_rate": 10.0}, report=True,
                          write_bag=False)
    lines = (tmp_path / "full" / "estimates.csv").read_bytes().splitlines()
    dec = (tmp_path / "dec" / "estimates.csv").read_bytes().splitlines()
    assert dec[0] == lines[0]
    t = np.array([float(r.split(b",", 1)[0]) for r in lines[1:]])
    bucket = np.floor(t * 10.0 + 1e-6)
    first = np.r_[True, bucket[1:] != bucket[:-1]]
    want = [lines[1 + i] for i in np.flatnonzero(first)]
    assert dec[1:] == want  # the very rows of the full CSV, byte for byte
    assert s["estimates"] == len(want) < full["estimates"] / 15
    assert abs(len(want) - full["duration_s"] * 10.0) <= 2
    # nothing else depends on it
    assert s["final"] == full["final"] and s["sigma"] == full["sigma"]
    assert s["verdict"] == full["verdict"] and s["accounting"] == full["accounting"]
    assert (tmp_path / "dec" / "report.html").is_file()


def test_relative_out_dir_holds_the_output_bag(sim_bag, tmp_path, monkeypatch):
    """With more ticks than BAG_PROCESS_MIN_TICKS the output bag is written by a child
    process in another working directory: a relative DIR still receives it."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sinks, "BAG_PROCESS_MIN_TICKS", 100)
    s = replay.replay_bag(sim_bag, "rel_out", report=False)
    assert s["timing"]["bag_writer_process_s"] > 0.0  # the writer process wrote it
    assert (tmp_path / "rel_out" / "estimates" / "metadata.yaml").is_file()
    info = bagio.bag_info(tmp_path / "rel_out" / "estimates")
    assert info["topics"]["/state"]["count"] == s["output_bag"]["messages_per_topic"]
    assert not list(tmp_path.glob(".rel_out.*"))
