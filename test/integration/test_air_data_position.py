"""The air-data sensor's position (air_data_position.*): geometry, simulator, estimator.

The model's u, v, w are the velocity of the IMU's location; air data measured elsewhere
carry omega x r. Seeded; the flights are simulated in memory (no bag).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from flight_state_estimator.core.models.aircraft import (
    air_data_from_air_velocity,
    air_data_moved,
    air_velocity_from_air_data,
)
from flight_state_estimator.core.names import ERROR_NAMES, N_STATE
from flight_state_estimator.params import schema as params
from flight_state_estimator.sim import analysis
from flight_state_estimator.sim import flight as sim_flight
from flight_state_estimator.sim import sensors as sim

BOOM_FLU = (5.0, 0.5, 0.3)  # a nose boom 5 m ahead of the IMU, a little left and up


def test_velocity_and_air_data_are_inverse() -> None:
    rng = np.random.default_rng(3)
    vel = np.column_stack([rng.uniform(20, 90, 50), rng.uniform(-8, 8, 50),
                           rng.uniform(-10, 10, 50)])
    back = air_velocity_from_air_data(air_data_from_air_velocity(vel))
    np.testing.assert_allclose(back, vel, rtol=0, atol=1e-12)


def test_moving_there_and_back_is_exact() -> None:
    rng = np.random.default_rng(4)
    air = np.column_stack([rng.uniform(30, 80, 40), rng.uniform(-0.2, 0.3, 40),
                           rng.uniform(-0.1, 0.1, 40)])
    omega = rng.uniform(-0.6, 0.6, (40, 3))
    r = np.array([4.0, -1.0, 0.5])
    at_sensor = air_data_moved(air, omega, r)
    assert np.abs(at_sensor - air).max() > 1e-3  # the move does something
    np.testing.assert_allclose(air_data_moved(at_sensor, omega, -r), air, rtol=0, atol=1e-12)


def test_small_rate_limit_is_the_textbook_correction() -> None:
    """alpha_vane = alpha - q x / V + p y / V, beta_vane = beta + r x / V - p z / V
    (FRD vane position x, y, z; first order in omega r / V)."""
    V, alpha, beta = 60.0, 0.05, 0.0
    x, y, z = 5.0, 0.5, -0.3
    p, q, r = 1e-4, 2e-4, -1.5e-4
    got = air_data_moved(np.array([V, alpha, beta]), np.array([p, q, r]), np.array([x, y, z]))
    # the small-angle formulae, evaluated about alpha with cos/sin terms kept
    ca, sa = math.cos(alpha), math.sin(alpha)
    d_alpha = (ca * (p * y - q * x) - sa * (q * z - r * y)) / V
    d_beta = (r * x - p * z) / V
    assert got[1] - alpha == pytest.approx(d_alpha, rel=1e-3)
    assert got[2] - beta == pytest.approx(d_beta, rel=1e-3)
    assert abs(got[0] - V) < 1e-3


def test_parameters_declared_with_range_and_live() -> None:
    for c in "xyz":
        spec = params.PARAMETERS[f"air_data_position.{c}"]
        assert spec.default == 0.0 and spec.unit == "m" and spec.live
        with pytest.raises(params.ParameterError):
            params.validate(f"air_data_position.{c}", 150.0)
        assert params.validate(f"air_data_position.{c}", -2.5) == -2.5


def test_simulator_puts_the_air_data_at_the_sensor() -> None:
    base = dict(duration=8.0, seed=5, noise={k: 0.0 for k in sim.NOISE_NAMES})
    plain = sim.simulate_flight(sim.SimConfig(**base))
    boom = sim.simulate_flight(sim.SimConfig(**base, air_data_position=BOOM_FLU))
    a0, a1 = plain.samples["air_data"], boom.samples["air_data"]
    # the 3-2-1-1 in the first seconds pitches: the boom's alpha differs from the IMU's
    assert np.abs(a1["true"][:, 1] - a0["true"][:, 1]).max() > 1e-3
    # and moving it back with the true rates gives the IMU's air data exactly
    tk, t_imu = a1["t"], boom.t_imu
    omega = np.stack([np.interp(tk, t_imu, boom.inputs[:, j]) for j in (3, 4, 5)], axis=1)
    r_frd = np.array([BOOM_FLU[0], -BOOM_FLU[1], -BOOM_FLU[2]])
    np.testing.assert_allclose(air_data_moved(a1["true"], omega, -r_frd), a0["true"],
                               rtol=0, atol=1e-9)
    # everything else is unchanged
    np.testing.assert_array_equal(boom.samples["imu"]["meas"], plain.samples["imu"]["meas"])
    with pytest.raises(sim_flight.SimError):
        sim.SimConfig(air_data_position=(0.0, 200.0, 0.0)).validate()


@pytest.fixture(scope="module")
def boom_flight():
    cfg = sim.SimConfig(duration=60.0, seed=11, air_data_position=BOOM_FLU)
    return sim.simulate_flight(cfg)


def _worst_error_sigma(result, p) -> tuple[float, str]:
    run = analysis.run_filter(result, p)
    err, sig = run.err[-1, N_STATE:], run.sigma[-1, N_STATE:]
    z = np.abs(err / sig)
    i = int(np.argmax(z))
    return float(z[i]), ERROR_NAMES[i]


def test_estimator_with_the_position_recovers_the_errors(boom_flight) -> None:
    """With the sensor's position set, every error is inside 3 sigma; without it (the
    negative control) the uncorrected omega x r shows up as instrument errors."""
    p = params.defaults()
    worst_off, name_off = _worst_error_sigma(boom_flight, p)
    for c, v in zip("xyz", BOOM_FLU, strict=True):
        p[f"air_data_position.{c}"] = v
    worst_on, name_on = _worst_error_sigma(boom_flight, p)
    assert worst_on < 3.0, (name_on, worst_on)
    assert worst_off > 4.0, (name_off, worst_off)


def test_live_change_is_applied(boom_flight) -> None:
    """Setting the position after start (as a live parameter change does) changes the
    updates from then on."""
    from flight_state_estimator.core.estimator import FlightEstimator
    from flight_state_estimator.core.sequencer import Sequencer

    samples = analysis.samples_from_simulation(boom_flight)
    half = len(samples) // 3
    finals = []
    for live in (False, True):
        est = FlightEstimator(params.defaults())
        seq = Sequencer(est, 0.05)
        for i, s in enumerate(samples):
            if live and i == half:
                est.set_param("air_data_position.x", BOOM_FLU[0])
            seq.push(s)
        finals.append(est.filter.z.copy())
    assert np.abs(finals[1] - finals[0]).max() > 1e-4
