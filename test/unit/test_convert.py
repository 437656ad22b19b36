"""Message conversion at the edge: FLU/ENU messages -> FRD/NED samples."""

import math
from types import SimpleNamespace as Ns

import numpy as np
import pytest

from flight_state_estimator.core.frames import euler_from_quat_enu_flu, quat_enu_flu_from_euler
from flight_state_estimator.core.sequencer import InvalidSample
from flight_state_estimator.ros.convert import imu_orientation_sample, sample_from_msg


def _hdr(t=12.5):
    return Ns(stamp=Ns(sec=int(t), nanosec=round((t - int(t)) * 1e9)))


def _quat_msg(q, t=12.5):
    return Ns(header=_hdr(t), quaternion=Ns(x=q[0], y=q[1], z=q[2], w=q[3]))


def test_attitude_matches_frames_module():
    rng = np.random.default_rng(1)
    for _ in range(200):
        psi, th, ph = rng.uniform(-math.pi, math.pi), rng.uniform(-1.4, 1.4), rng.uniform(-3, 3)
        q = quat_enu_flu_from_euler(psi, th, ph)
        s = sample_from_msg("attitude", _quat_msg(q))
        want = euler_from_quat_enu_flu(q)
        assert s.values[0] == pytest.approx(want[1], abs=1e-12)
        assert s.values[1] == pytest.approx(want[2], abs=1e-12)
        assert math.cos(s.values[2] - want[0]) == pytest.approx(1.0, abs=1e-12)
        assert (s.values[0], s.values[1]) == pytest.approx((th, ph), abs=1e-9)


def test_attitude_known_cases_and_normalization():
    s = sample_from_msg("attitude", _quat_msg((0.0, 0.0, 0.0, 1.0)))
    assert s.values == pytest.approx((0.0, 0.0, math.pi / 2))  # identity = level, facing east
    q = 1.05 * np.asarray(quat_enu_flu_from_euler(0.3, 0.1, -0.2))  # slightly off unit norm
    assert sample_from_msg("attitude", _quat_msg(q)).values == pytest.approx((0.1, -0.2, 0.3))
    with pytest.raises(InvalidSample) as exc:
        sample_from_msg("attitude", _quat_msg((0.0, 0.0, 0.0, 0.0)))
    assert exc.value.reason == "bad_quaternion"
    with pytest.raises(InvalidSample):
        sample_from_msg("attitude", _quat_msg((math.nan, 0.0, 0.0, 1.0)))


def test_imu_flu_to_frd_and_stamp():
    msg = Ns(header=_hdr(100.25), linear_acceleration=Ns(x=1.0, y=2.0, z=9.81),
             angular_velocity=Ns(x=0.1, y=0.2, z=0.3), orientation_covariance=[-1.0] + [0.0] * 8)
    s = sample_from_msg("imu", msg)
    assert s.stamp == pytest.approx(100.25) and s.kind == "imu"
    assert s.values == pytest.approx((1.0, -2.0, -9.81, 0.1, -0.2, -0.3))
    assert sample_from_msg("imu", msg, imu_frame="frd").values == pytest.approx(
        (1.0, 2.0, 9.81, 0.1, 0.2, 0.3))
    assert imu_orientation_sample(msg) is None
