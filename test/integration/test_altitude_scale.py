"""The altitude scale-error allowance (altitude_scale_sigma): model, simulator, estimator.

Pressure altitude changes by (1 + k) times the geometric height change on a day off the
standard atmosphere; the model integrates geometric height. Seeded, in memory.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from flight_state_estimator.core import jit
from flight_state_estimator.core.models.aircraft import (
    ALTITUDE_SCALE_TIME,
    AircraftModel,
    climb_rate,
    state_derivative,
)
from flight_state_estimator.core.names import AUG_INDEX, ERROR_NAMES, N_STATE
from flight_state_estimator.params import schema as params
from flight_state_estimator.sim import analysis
from flight_state_estimator.sim import flight as sim_flight
from flight_state_estimator.sim import sensors as sim

G = 9.80665
IMU_NOISE = np.array([0.02, 0.02, 0.02, 0.001, 0.001, 0.001])


def _z(theta: float = 0.1) -> np.ndarray:
    z = np.zeros(24)
    z[:6] = (60.0, 1.0, 3.0, theta, 0.2, 1000.0)
    return z


def test_climb_rate_is_the_models_dh_dt() -> None:
    z = _z()
    imu = np.array([0.5, 0.0, -9.7, 0.01, 0.02, 0.0])
    assert climb_rate(z) == pytest.approx(state_derivative(z[:6], imu, G)[5], rel=1e-14)


@pytest.mark.parametrize("use_jit", [False, True])
def test_bias_h_walks_with_the_climb(use_jit: bool) -> None:
    if use_jit and not jit.HAVE_NUMBA:
        pytest.skip("numba not installed")
    dt, s = 0.005, 0.05
    m = AircraftModel(G, IMU_NOISE, None, None, altitude_scale_sigma=s)
    m.use_jit = use_jit
    u = np.array([0.0, 0.0, -G, 0.0, 0.0, 0.0])
    k_h = AUG_INDEX["bias_h"]
    for theta in (0.0, 0.1, -0.2):
        z = _z(theta)
        _, _, Gamma, q = m.propagate(z, u, dt)
        col = int(np.flatnonzero(Gamma[k_h])[0])
        assert Gamma[k_h, col] == 1.0
        assert q[col] == pytest.approx((s * climb_rate(z)) ** 2 * ALTITUDE_SCALE_TIME * dt,
                                       rel=1e-12, abs=1e-300)
    off = AircraftModel(G, IMU_NOISE, None, None)
    assert off.n_noise == m.n_noise - 1
    m.set_altitude_scale_sigma(0.0)  # live change
    assert m.n_noise == off.n_noise


def test_simulator_scales_the_altitude_changes() -> None:
    base = dict(duration=68.0, seed=5, noise={k: 0.0 for k in sim.NOISE_NAMES},
                errors={})
    plain = sim.simulate_flight(sim.SimConfig(**base))
    scaled = sim.simulate_flight(sim.SimConfig(**base, altitude_scale=0.04))
    h0, h1 = plain.samples["altitude"]["meas"][:, 0], scaled.samples["altitude"]["meas"][:, 0]
    assert np.ptp(h0) > 50.0  # the pull-up climbs
    np.testing.assert_allclose(h1 - h1[0], 1.04 * (h0 - h0[0]), rtol=0, atol=1e-9)
    with pytest.raises(sim_flight.SimError):
        sim.SimConfig(altitude_scale=0.8).validate()


@pytest.fixture(scope="module")
def flights():
    res = sim.simulate_flight(sim.SimConfig(duration=68.0, seed=3))
    off = copy.deepcopy(res)
    off.samples["altitude"]["meas"] += 0.05 * (off.samples["altitude"]["true"]
                                               - off.samples["altitude"]["true"][0])
    return res, off


def _worst(result, sigma: float) -> tuple[float, str]:
    p = params.defaults()
    p["altitude_scale_sigma"] = sigma
    run = analysis.run_filter(result, p)
    z = np.abs(run.err[-1, N_STATE:] / run.sigma[-1, N_STATE:])
    i = int(np.argmax(z))
    return float(z[i]), ERROR_NAMES[i]


def test_allowance_keeps_the_errors_inside_their_sigmas(flights) -> None:
    """A 5 % altitude scale error: with the default allowance every error stays inside
    3 sigma; without it (the negative control) the filter is wrong and confident."""
    _, scaled = flights
    assert params.defaults()["altitude_scale_sigma"] == 0.05
    on, off = _worst(scaled, 0.05), _worst(scaled, 0.0)
    assert on[0] < 3.0, on
    assert off[0] > 5.0, off


def test_pressure_altitude_and_height_are_inverse() -> None:
    from flight_state_estimator.core.models.atmosphere import (
        height_from_pressure_altitude,
        pressure_altitude_from_height,
    )

    h = np.array([-200.0, 0.0, 1000.0, 10999.0, 11000.0, 13000.0])
    for dT in (-30.0, 0.0, 15.0):
        np.testing.assert_allclose(
            height_from_pressure_altitude(pressure_altitude_from_height(h, dT), dT), h,
            rtol=0, atol=1e-8)
    np.testing.assert_array_equal(height_from_pressure_altitude(h, 0.0), h)
    # near sea level the height climbs (T_ISA + dT) / T_ISA times as fast
    eps = 1.0
    slope = (height_from_pressure_altitude(eps, 15.0) - height_from_pressure_altitude(0.0, 15.0))
    assert slope / eps == pytest.approx((288.15 + 15.0) / 288.15, rel=1e-4)


def test_known_isa_deviation_replaces_the_allowance() -> None:
    """ISA + 15 K: converting with altitude_isa_deviation makes the allowance unneeded
    (errors inside 3 sigma with altitude_scale_sigma 0); with neither, the filter is wrong."""
    flight = sim.simulate_flight(sim.SimConfig(duration=68.0, seed=3, isa_deviation=15.0))
    p = params.defaults()
    p["altitude_scale_sigma"] = 0.0
    run_off = analysis.run_filter(flight, p)
    p["altitude_isa_deviation"] = 15.0
    run_on = analysis.run_filter(flight, p)
    off = np.abs(run_off.err[-1, N_STATE:] / run_off.sigma[-1, N_STATE:]).max()
    on = np.abs(run_on.err[-1, N_STATE:] / run_on.sigma[-1, N_STATE:]).max()
    assert on < 3.0, on
    assert off > 5.0, off


def test_simulator_altitude_walk_is_the_allowance() -> None:
    """SimConfig.altitude_walk: bias_h walks as the estimator's allowance assumes, on its
    own random stream (everything else is the flight without it), and the truth carries it."""
    s = 0.05
    base = dict(duration=68.0, seed=4, noise={k: 0.0 for k in sim.NOISE_NAMES},
                errors={"bias_h": 3.0})
    plain = sim.simulate_flight(sim.SimConfig(**base))
    walked = sim.simulate_flight(sim.SimConfig(**base, altitude_walk=s))
    assert plain.bias_h_walk is None
    for kind in ("imu", "air_data", "attitude"):
        np.testing.assert_array_equal(walked.samples[kind]["meas"], plain.samples[kind]["meas"])
    t, walk = walked.t_imu, walked.bias_h_walk
    assert walk[0] == 0.0
    alt = walked.samples["altitude"]
    np.testing.assert_allclose(alt["meas"][:, 0] - plain.samples["altitude"]["meas"][:, 0],
                               np.interp(alt["t"], t, walk), rtol=0, atol=1e-9)
    # increments normalized by the allowance's sigma: chi-square with n dof, mean 1
    climb = np.array([climb_rate(x) for x in walked.state[:-1]])
    use = np.abs(climb) > 1.0
    norm = np.diff(walk)[use] / (s * np.abs(climb[use]) * np.sqrt(ALTITUDE_SCALE_TIME
                                                                   * np.diff(t)[use]))
    n = norm.size
    assert n > 1000
    assert abs(np.mean(norm**2) - 1.0) < 4.0 * np.sqrt(2.0 / n)
    assert abs(np.mean(norm**2) / 4.0 - 1.0) > 4.0 * np.sqrt(2.0 / n)  # twice the sigma: no
    z = analysis.true_augmented(walked)
    np.testing.assert_allclose(z[:, AUG_INDEX["bias_h"]], 3.0 + walk, rtol=0, atol=1e-12)
    with pytest.raises(sim_flight.SimError):
        sim.SimConfig(altitude_walk=-0.1).validate()
