"""The Earth's rotation (parameter ``latitude``, core/models/earth.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flight_state_estimator.core.frames import dcm_from_euler
from flight_state_estimator.core.models.earth import (
    OMEGA_EARTH,
    earth_rate_body,
    imu_with_earth,
    imu_without_earth,
)
from flight_state_estimator.core.names import AUG_NAMES
from flight_state_estimator.params import schema as pr
from flight_state_estimator.sim import analysis as an
from flight_state_estimator.sim import sensors as sim


def test_earth_rate_in_body_axes_is_the_dcm_of_the_ned_rate():
    rng = np.random.default_rng(1)
    for _ in range(20):
        lat = rng.uniform(-90, 90)
        psi, th, ph = rng.uniform(-3, 3), rng.uniform(-1.4, 1.4), rng.uniform(-3, 3)
        w_n = OMEGA_EARTH * np.array([math.cos(math.radians(lat)), 0.0,
                                      -math.sin(math.radians(lat))])
        C_nb = dcm_from_euler(psi, th, ph)  # body -> NED
        np.testing.assert_allclose(earth_rate_body(lat, psi, th, ph), C_nb.T @ w_n,
                                   rtol=0, atol=1e-18)
    # level, heading north, at the pole: all about body down (minus: up)
    np.testing.assert_allclose(earth_rate_body(90.0, 0.0, 0.0, 0.0), [0, 0, -OMEGA_EARTH],
                               atol=1e-18)


def test_with_and_without_are_inverse():
    rng = np.random.default_rng(2)
    imu, w, v = rng.normal(size=(5, 6)), 1e-4 * rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    np.testing.assert_allclose(imu_without_earth(imu_with_earth(imu, w, v), w, v), imu,
                               rtol=0, atol=1e-15)
    np.testing.assert_allclose(imu_with_earth(imu, w, v)[:, 3:] - imu[:, 3:], w, atol=1e-18)


def test_latitude_is_optional_and_checked():
    d = pr.defaults()
    assert math.isnan(d["latitude"])
    assert pr.validate("latitude", 52.5) == 52.5
    assert math.isnan(pr.validate("latitude", math.nan))
    with pytest.raises(pr.ParameterError):
        pr.validate("latitude", 91.0)


def test_a_flight_on_the_rotating_earth_needs_its_latitude():
    """The simulator's IMU carries the Earth rate at 70 deg: with ``latitude`` the gyro
    biases come out the sensors' own; without, they take the Earth rate in."""
    cfg = sim.SimConfig(duration=60.0, seed=4, latitude=70.0,
                        noise={k: 0.1 * v for k, v in sim.NOISE_SIGMA.items()})
    res = sim.simulate_flight(cfg)
    err = {}
    for name, lat in (("with", 70.0), ("without", math.nan)):
        run = an.run_filter(res, dict(pr.defaults(), latitude=lat, adapt_noise=False),
                            record_every=60.0)
        err[name] = abs(run.err[-1][AUG_NAMES.index("bias_p")])  # the best-known rate bias
    # the Earth rate at 70 deg is 2.5e-5 rad/s north (along the roll axis when heading north)
    assert err["without"] > 1.5e-5
    assert err["with"] < 0.5 * err["without"]
