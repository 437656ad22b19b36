"""``use_message_covariance``: the IMU noise from the Imu messages' covariances (REP-145).

- the variances an Imu message carries: each vector's diagonal where element 0 >= 0 and the
  diagonal is positive and finite; -1 (not provided) or zeros (unknown): none;
- a replay whose messages carry the simulator's noise gives, with the parameter, the very
  estimates of noise.ax ... noise.r set to those values (also through the background
  relinearization, which repeats the change);
- messages without covariances leave noise.* in force; the node's decoded messages and
  rclpy's give the same.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from replay_util import rewrite
from sensor_msgs.msg import Imu

from flight_state_estimator.core.estimator import FlightEstimator
from flight_state_estimator.core.names import INPUT_NAMES
from flight_state_estimator.core.sequencer import Sequencer
from flight_state_estimator.params import schema
from flight_state_estimator.replay import pipeline as replay
from flight_state_estimator.ros import cdr
from flight_state_estimator.ros.convert import imu_message_variance, push_message

NAN = math.nan


def _cov(d: tuple[float, float, float], first: float | None = None) -> list[float]:
    c = [0.0] * 9
    c[0], c[4], c[8] = d
    if first is not None:
        c[0] = first
    return c


def test_variances_a_message_carries():
    got = imu_message_variance(_cov((1e-6, 2e-6, 3e-6)), _cov((1e-3, 2e-3, 3e-3)))
    assert got.tolist() == [1e-3, 2e-3, 3e-3, 1e-6, 2e-6, 3e-6]  # FRD order: ax.. then p..
    assert np.isnan(imu_message_variance(_cov((1e-6,) * 3, first=-1.0),
                                         _cov((1e-3,) * 3))[3:]).all()
    none = imu_message_variance([0.0] * 9, [0.0] * 9)  # all zeros: unknown
    assert np.isnan(none).all()
    part = imu_message_variance(_cov((1e-6, 0.0, 1e-6)), _cov((1e-3, NAN, 1e-3)))
    assert np.isnan(part).all()
    assert schema.PARAMETERS["use_message_covariance"].default is False


def _noise_params(bag):
    noise = json.loads((bag / "truth.json").read_text())["noise"]
    return {f"noise.{k}": float(noise[k]) for k in INPUT_NAMES}


def test_message_covariance_equals_the_same_noise_configured(sim_bag, tmp_path):
    """The simulator writes its IMU noise variances into the messages' covariances."""
    a = replay.replay_bag(sim_bag, tmp_path / "a", {"use_message_covariance": True,
                                                    "relinearize_after": 2.0},
                          report=False, write_bag=False)
    b = replay.replay_bag(sim_bag, tmp_path / "b", {**_noise_params(sim_bag),
                                                    "relinearize_after": 2.0},
                          report=False, write_bag=False)
    replay.replay_bag(sim_bag, tmp_path / "c", {"relinearize_after": 2.0}, report=False,
                      write_bag=False)
    assert a["background_relinearized"] == b["background_relinearized"] >= 1
    csv_a = (tmp_path / "a" / "estimates.csv").read_bytes()
    assert csv_a == (tmp_path / "b" / "estimates.csv").read_bytes()
    assert csv_a != (tmp_path / "c" / "estimates.csv").read_bytes()  # noise.* differ
    assert a["final"] == b["final"]


def test_messages_without_covariance_keep_noise(sim_bag, tmp_path):
    def not_provided(arrays):
        v = arrays["imu"]["values"]
        v[:, 16] = -1.0  # angular_velocity_covariance[0]
        v[:, 28:37] = 0.0  # linear_acceleration_covariance: unknown

    bag = rewrite(sim_bag, tmp_path / "nocov", not_provided)
    a = replay.replay_bag(bag, tmp_path / "a", {"use_message_covariance": True},
                          report=False, write_bag=False)
    b = replay.replay_bag(bag, tmp_path / "b", report=False, write_bag=False)
    assert (tmp_path / "a" / "estimates.csv").read_bytes() == (
        tmp_path / "b" / "estimates.csv").read_bytes()
    assert a["final"] == b["final"]


def _imu_msg(acc_var: float | None, gyro_var: float | None, sec: int = 100) -> Imu:
    m = Imu()
    m.header.stamp.sec = sec
    m.header.frame_id = "imu_link"
    m.linear_acceleration.z = 9.8
    m.orientation_covariance[0] = -1.0
    m.linear_acceleration_covariance = _cov((acc_var,) * 3) if acc_var else [0.0] * 9
    m.angular_velocity_covariance = _cov((gyro_var,) * 3) if gyro_var else _cov(
        (0.0,) * 3, first=-1.0)
    return m


@pytest.mark.parametrize("decoded", [False, True])
def test_node_path_sets_and_restores_the_imu_noise(decoded):
    p = dict(schema.defaults(), relinearize_after=0.0)
    est = FlightEstimator(p)
    seq = Sequencer(est, 0.05)
    configured = np.array([p[f"noise.{k}"] for k in INPUT_NAMES]) ** 2

    def push(msg, use=True):
        if decoded:  # as the node takes it: raw bytes, decoded by cdr.decode_input
            msg = cdr.decode_input("imu", serialize_message(msg))
        push_message(seq, "imu", msg, "flu", False, use)

    push(_imu_msg(4e-4, 1e-6, 100))
    assert est.model.input_var.tolist() == pytest.approx([4e-4] * 3 + [1e-6] * 3, rel=1e-12)
    push(_imu_msg(None, 1e-6, 101))  # no accelerometer covariance: noise.ax.. again
    assert est.model.input_var[:3] == pytest.approx(configured[:3], rel=1e-12)
    assert est.model.input_var[3:] == pytest.approx([1e-6] * 3, rel=1e-12)
    est.set_param("noise.ax", 0.5)  # a live noise.* change keeps the messages' gyro noise
    assert est.model.input_var[0] == pytest.approx(0.25)
    assert est.model.input_var[3:] == pytest.approx([1e-6] * 3, rel=1e-12)
    push(_imu_msg(None, None, 102))
    assert est.model.input_var[3:] == pytest.approx(configured[3:], rel=1e-12)
    push(_imu_msg(4e-4, 1e-6, 103), use=False)  # parameter off: ignored
    assert est.model.input_var[3:] == pytest.approx(configured[3:], rel=1e-12)
