"""rosmsgs: output messages built from an Estimate (round trips, covariance signs, names)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flight_state_estimator.core import frames
from flight_state_estimator.core.estimator import Estimate
from flight_state_estimator.core.names import AUG_INDEX, ERROR_NAMES, N_AUG, STATE_NAMES
from flight_state_estimator.ros import cdr
from flight_state_estimator.ros import messages as rosmsgs
from flight_state_estimator.ros.convert import sample_from_msg


def _estimate(seed: int = 3, psi: float = 0.7) -> Estimate:
    rng = np.random.default_rng(seed)
    z = rng.normal(0.0, 0.05, N_AUG)
    z[:6] = [55.0, 1.5, 3.0, 0.08, -0.2, 1234.5]
    A = rng.normal(size=(N_AUG, N_AUG))
    P = A @ A.T * 1e-3 + np.eye(N_AUG) * 1e-4
    imu_meas = np.array([0.5, 0.2, -9.7, 0.01, 0.03, -0.02])
    bias, scale = z[6:12], z[12:18]
    corrected = (imu_meas - bias) / (1.0 + scale)
    B = rng.normal(size=(6, 6))
    cov = B @ B.T * 1e-4
    return Estimate(12345.678901234, z, P, psi, imu_meas, corrected, cov)


def test_stamp_round_trip():
    for t in (0.0, 1.5, 12345.678901234, 1.7e9 + 0.25, 0.999999999_6):
        st = rosmsgs.stamp_from_seconds(t)
        assert 0 <= st.nanosec < 1_000_000_000
        assert abs(rosmsgs.seconds_from_stamp(st) - t) <= 0.5e-9 + abs(t) * 1e-16
    st = rosmsgs.stamp_from_seconds(3.0000000004)
    assert (st.sec, st.nanosec) == (3, 0)
    st = rosmsgs.stamp_from_seconds(2.9999999996)
    assert (st.sec, st.nanosec) == (3, 0)
    with pytest.raises(ValueError):
        rosmsgs.stamp_from_seconds(math.nan)


def test_state_msg_values():
    est = _estimate()
    m = rosmsgs.state_msg(est, "odom", "fuselage")
    assert m.header.frame_id == "odom" and m.child_frame_id == "fuselage"
    assert abs(rosmsgs.seconds_from_stamp(m.header.stamp) - est.t) < 1e-9
    assert m.pose.pose.position.z == est.z[AUG_INDEX["h"]]
    q = m.pose.pose.orientation
    psi, theta, phi = frames.euler_from_quat_enu_flu([q.x, q.y, q.z, q.w])
    assert psi == pytest.approx(0.7, abs=1e-12)
    assert theta == pytest.approx(est.z[AUG_INDEX["theta"]], abs=1e-12)
    assert phi == pytest.approx(est.z[AUG_INDEX["phi"]], abs=1e-12)
    tl = m.twist.twist.linear
    assert (tl.x, tl.y, tl.z) == (55.0, -1.5, -3.0)
    ta = m.twist.twist.angular
    c = est.imu_corrected
    assert (ta.x, ta.y, ta.z) == pytest.approx((c[3], -c[4], -c[5]), abs=0)


def test_state_msg_no_heading_is_north():
    est = _estimate(psi=math.nan)
    q = rosmsgs.state_msg(est).pose.pose.orientation
    psi, _, _ = frames.euler_from_quat_enu_flu([q.x, q.y, q.z, q.w])
    assert psi == pytest.approx(0.0, abs=1e-12)


def test_pose_covariance_signs():
    est = _estimate()
    P = est.P
    C = np.asarray(rosmsgs.state_msg(est).pose.covariance).reshape(6, 6)
    assert np.array_equal(C, C.T)
    assert C[0, 0] == C[1, 1] == C[5, 5] == rosmsgs.UNKNOWN_VARIANCE
    ih, ith, iph = AUG_INDEX["h"], AUG_INDEX["theta"], AUG_INDEX["phi"]
    assert C[2, 2] == P[ih, ih]
    assert C[3, 3] == P[iph, iph]
    assert C[4, 4] == P[ith, ith]
    assert C[3, 4] == pytest.approx(-P[iph, ith])
    assert C[2, 3] == pytest.approx(P[ih, iph])
    assert C[2, 4] == pytest.approx(-P[ih, ith])
    assert np.all(C[5, :5] == 0.0) and np.all(C[0, 1:] == 0.0)
    assert np.all(np.linalg.eigvalsh(C) > 0)


def test_orientation_covariance_is_about_flu_axes():
    """A small +theta (nose up) is a negative rotation about FLU y: ROS pitch = -theta."""
    d = 1e-6
    q0 = frames.quat_enu_flu_from_euler(0.3, 0.1, 0.2)
    q1 = frames.quat_enu_flu_from_euler(0.3, 0.1 + d, 0.2)
    q2 = frames.quat_enu_flu_from_euler(0.3, 0.1, 0.2 + d)
    R0 = frames.dcm_from_quat(q0)
    # body-fixed small rotation: R1 = R0 @ exp([w]x) with w the rotation vector (FLU body axes)

    def body_rotvec(q):
        dR = R0.T @ frames.dcm_from_quat(q)
        return np.array([dR[2, 1], dR[0, 2], dR[1, 0]]) / d

    w_theta = body_rotvec(q1)
    w_phi = body_rotvec(q2)
    # ZYX Euler: the pitch increment is about the intermediate y axis, i.e. in body axes
    # (0, cos phi, -sin phi) in FRD -> (0, -cos phi, sin phi) in FLU; the roll increment is
    # about body x. At phi -> 0 pitch maps to -y (FLU).
    assert w_phi == pytest.approx([1.0, 0.0, 0.0], abs=1e-5)
    assert w_theta == pytest.approx([0.0, -math.cos(0.2), math.sin(0.2)], abs=1e-5)


def test_twist_covariance():
    est = _estimate()
    P = est.P
    C = np.asarray(rosmsgs.state_msg(est).twist.covariance).reshape(6, 6)
    assert np.array_equal(C, C.T)
    iu, iv, iw = AUG_INDEX["u"], AUG_INDEX["v"], AUG_INDEX["w"]
    assert C[0, 0] == P[iu, iu] and C[1, 1] == P[iv, iv] and C[2, 2] == P[iw, iw]
    assert C[0, 1] == pytest.approx(-P[iu, iv])
    assert C[1, 2] == pytest.approx(P[iv, iw])
    cc = est.imu_corrected_cov
    assert C[3, 3] == pytest.approx(cc[3, 3]) and C[4, 4] == pytest.approx(cc[4, 4])
    assert C[3, 4] == pytest.approx(-cc[3, 4]) and C[4, 5] == pytest.approx(cc[4, 5])
    # cross term u with p: cov(u, (p_m - b_p)/(1+s_p)) = -(P[u,b_p] + p_c P[u,s_p])/(1+s_p)
    bp, sp = AUG_INDEX["bias_p"], AUG_INDEX["scale_p"]
    pc = est.imu_corrected[3]
    want = -(P[iu, bp] + pc * P[iu, sp]) / (1.0 + est.z[sp])
    assert C[0, 3] == pytest.approx(want)
    # cross term v with q: both flip sign in FLU -> the product keeps its sign
    bq, sq = AUG_INDEX["bias_q"], AUG_INDEX["scale_q"]
    qc = est.imu_corrected[4]
    want = -(P[iv, bq] + qc * P[iv, sq]) / (1.0 + est.z[sq])
    assert C[1, 4] == pytest.approx(want)


@pytest.mark.parametrize("frame", ["flu", "frd"])
def test_imu_corrected_round_trip(frame):
    est = _estimate()
    m = rosmsgs.imu_corrected_msg(est, "imu_link", imu_frame=frame)
    assert m.header.frame_id == "imu_link"
    assert m.orientation_covariance[0] == -1.0
    s = sample_from_msg("imu", m, frame)
    assert s.values == pytest.approx(tuple(est.imu_corrected), abs=1e-15)
    assert abs(s.stamp - est.t) < 1e-9
    la = np.asarray(m.linear_acceleration_covariance).reshape(3, 3)
    av = np.asarray(m.angular_velocity_covariance).reshape(3, 3)
    cc = est.imu_corrected_cov
    sign = -1.0 if frame == "flu" else 1.0
    assert la[0, 0] == pytest.approx(cc[0, 0]) and la[0, 1] == pytest.approx(sign * cc[0, 1])
    assert la[1, 2] == pytest.approx(cc[1, 2])
    assert av[0, 2] == pytest.approx(sign * cc[3, 5])
    assert np.array_equal(la, la.T) and np.array_equal(av, av.T)


def test_imu_corrected_frame_from_header():
    from std_msgs.msg import Header

    m = rosmsgs.imu_corrected_msg(_estimate(), original_header=Header(frame_id="ahrs"))
    assert m.header.frame_id == "ahrs"


def test_instrument_errors_names_and_values():
    est = _estimate()
    m = rosmsgs.instrument_errors_msg(est, include_states=True)
    assert abs(rosmsgs.seconds_from_stamp(m.header.stamp) - est.t) < 1e-9
    assert len(m.status) == 1 and m.status[0].name == "instrument_errors"
    keys = [kv.key for kv in m.status[0].values]
    want = list(ERROR_NAMES) + [f"sigma_{n}" for n in ERROR_NAMES]
    assert keys[: len(want)] == want
    assert keys[len(want) :] == list(STATE_NAMES) + [f"sigma_{n}" for n in STATE_NAMES]
    vals = rosmsgs.values_from_instrument_errors(m)
    sig = est.sigma()
    for n in ERROR_NAMES + STATE_NAMES:
        assert vals[n] == est.z[AUG_INDEX[n]]  # repr(float) round-trips exactly
        assert vals[f"sigma_{n}"] == sig[AUG_INDEX[n]]
    assert all(kv.value == repr(float(kv.value)) for kv in m.status[0].values)
    short = rosmsgs.instrument_errors_msg(est)
    assert [kv.key for kv in short.status[0].values] == want


def test_diagnostics_msg():
    st = rosmsgs.status("x: imu", rosmsgs.WARN, "stale", {"age_s": 1.5, "ok": True, "n": 3})
    m = rosmsgs.diagnostics_msg(10.25, [st])
    assert m.header.stamp.sec == 10 and m.header.stamp.nanosec == 250_000_000
    assert rosmsgs.level_name(m.status[0].level) == "WARN"
    assert [(kv.key, kv.value) for kv in m.status[0].values] == [
        ("age_s", "1.5"),
        ("ok", "true"),
        ("n", "3"),
    ]


def test_fast_quaternion_matches_frames():
    rng = np.random.default_rng(0)
    for _ in range(2000):
        psi, th, ph = rng.uniform(-3.1, 3.1), rng.uniform(-1.5, 1.5), rng.uniform(-3.1, 3.1)
        a = np.array(rosmsgs.quat_enu_flu(psi, th, ph))
        b = frames.quat_enu_flu_from_euler(psi, th, ph)
        assert np.abs(a - b).max() < 1e-12 or np.abs(a + b).max() < 1e-12


def test_reused_messages_equal_fresh_ones():
    e1, e2 = _estimate(1), _estimate(2, psi=math.nan)
    s = rosmsgs.state_msg(e1)
    i = rosmsgs.imu_corrected_msg(e1, "imu")
    d = rosmsgs.instrument_errors_msg(e1)
    assert rosmsgs.state_msg(e2, out=s) == rosmsgs.state_msg(e2)
    assert rosmsgs.imu_corrected_msg(e2, "imu", out=i) == rosmsgs.imu_corrected_msg(e2, "imu")
    assert rosmsgs.instrument_errors_msg(e2, out=d) == rosmsgs.instrument_errors_msg(e2)


@pytest.mark.parametrize("include_states", [False, True])
@pytest.mark.parametrize("frame", ["flu", "frd"])
def test_cdr_encoder_equals_messages(frame, include_states):
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Imu

    for world, base, fid, text in (("map", "base_link", "imu_link", "joint_ud"),
                                   ("odom", "b", "ahrs_imu_x", ""),
                                   ("w", "fuselage_frame", "i", "x" * 7)):
        enc = cdr.CdrEncoder(world, base, frame, message=text, hardware_id="hw" * len(fid),
                                 include_states=include_states)
        for seed, psi in ((1, 0.3), (2, math.nan), (3, -2.0)):
            e = _estimate(seed, psi)
            e.t = 1.7e9 + seed * 0.123456789
            assert deserialize_message(enc.state(e), Odometry) == rosmsgs.state_msg(e, world, base)
            assert deserialize_message(enc.imu_corrected(e, fid), Imu) == \
                rosmsgs.imu_corrected_msg(e, fid, imu_frame=frame)
            got = deserialize_message(enc.instrument_errors(e), DiagnosticArray)
            want = rosmsgs.instrument_errors_msg(e, text, "hw" * len(fid), include_states)
            assert got == want


def test_decode_input_matches_rclpy():
    from geometry_msgs.msg import PointStamped, QuaternionStamped, Vector3Stamped
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Imu

    from flight_state_estimator.ros.convert import imu_orientation_sample, sample_from_msg

    rng = np.random.default_rng(5)
    types = {"imu": Imu, "air_data": Vector3Stamped, "altitude": PointStamped,
             "attitude": QuaternionStamped}
    for kind, typ in types.items():
        for fid in ("", "a", "ab", "abc", "imu_link", "base_link", "x" * 13, "ünï"):
            m = typ()
            m.header.frame_id = fid
            m.header.stamp.sec, m.header.stamp.nanosec = 1_700_000_123, int(rng.integers(1e9))
            if kind == "imu":
                m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w = 0.1, 0.2, 0.3, 0.9
                m.orientation_covariance = rng.normal(size=9)
                m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = rng.normal(size=3)
                m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = (
                    rng.normal(size=3))
                m.linear_acceleration_covariance = rng.normal(size=9)
                m.angular_velocity_covariance = rng.normal(size=9)
            elif kind == "air_data":
                m.vector.x, m.vector.y, m.vector.z = 55.0, 0.05, math.nan
            elif kind == "altitude":
                m.point.x, m.point.y, m.point.z = 1.0, 2.0, 1234.5
            else:
                q = frames.quat_enu_flu_from_euler(0.3, 0.1, -0.2)
                m.quaternion.x, m.quaternion.y, m.quaternion.z, m.quaternion.w = q
            raw = serialize_message(m)
            d = cdr.decode_input(kind, raw)
            ref = deserialize_message(raw, typ)
            assert d.header.frame_id == ref.header.frame_id
            assert (d.header.stamp.sec, d.header.stamp.nanosec) == (ref.header.stamp.sec,
                                                                    ref.header.stamp.nanosec)
            a, b = sample_from_msg(kind, d), sample_from_msg(kind, ref)
            assert a.stamp == b.stamp
            np.testing.assert_array_equal(a.values, b.values)
            if kind == "imu":
                assert list(d.orientation_covariance) == list(ref.orientation_covariance)
                assert list(d.linear_acceleration_covariance) == list(
                    ref.linear_acceleration_covariance)
                m.orientation_covariance[0] = 0.01
                d2 = cdr.decode_input(kind, serialize_message(m))
                assert imu_orientation_sample(d2) == imu_orientation_sample(m)
    with pytest.raises(cdr.MalformedMessage):
        cdr.decode_input("imu", b"\x00\x01\x00\x00" + b"\x00" * 20)
    with pytest.raises(cdr.MalformedMessage):
        cdr.decode_input("imu", b"junk")
