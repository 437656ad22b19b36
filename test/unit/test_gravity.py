"""Tests of the WGS-84 normal gravity helper."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flight_state_estimator.core.models.gravity import wgs84_normal_gravity


def test_equator_and_pole_sea_level():
    assert wgs84_normal_gravity(0.0, 0.0) == pytest.approx(9.7803253359, abs=1e-9)
    assert wgs84_normal_gravity(math.pi / 2, 0.0) == pytest.approx(9.8321849378, abs=1e-9)
    assert wgs84_normal_gravity(-math.pi / 2, 0.0) == pytest.approx(9.8321849378, abs=1e-9)


def test_45_degrees_near_standard_gravity():
    g45 = wgs84_normal_gravity(math.radians(45.0), 0.0)
    assert isinstance(g45, float)
    assert g45 == pytest.approx(9.80620, abs=2e-5)


def test_free_air_gradient():
    lat = math.radians(45.0)
    g0 = wgs84_normal_gravity(lat, 0.0)
    g1 = wgs84_normal_gravity(lat, 1000.0)
    assert (g1 - g0) / 1000.0 == pytest.approx(-3.086e-6, abs=0.005e-6)
    # Monotonic in height and in |latitude|.
    gen = np.random.default_rng(7)
    lats = np.sort(gen.uniform(0.0, math.pi / 2, 50))
    assert np.all(np.diff(wgs84_normal_gravity(lats, 0.0)) > 0)
    hs = np.sort(gen.uniform(-400.0, 20000.0, 50))
    assert np.all(np.diff(wgs84_normal_gravity(0.3, hs)) < 0)


def test_second_order_height_term():
    # The standard WGS-84 height correction has curvature 6 g0 / a^2.
    lat = math.radians(30.0)
    g = [wgs84_normal_gravity(lat, h) for h in (0.0, 10000.0, 20000.0)]
    curvature = (g[2] - 2.0 * g[1] + g[0]) / 10000.0**2
    assert curvature == pytest.approx(6.0 * g[0] / 6378137.0**2, rel=1e-6)


def test_rejects_degrees_and_non_finite():
    with pytest.raises(ValueError, match="radians"):
        wgs84_normal_gravity(45.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        wgs84_normal_gravity(0.1, float("nan"))
