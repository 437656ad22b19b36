"""WGS-84 normal gravity, to set the ``gravity`` parameter for where you fly.

The estimator takes one constant local gravity (parameter ``gravity``, default
9.80665 m/s^2, the conventional standard value, close to sea level at about
45 deg latitude). Normal gravity varies from 9.7803 m/s^2 at the equator to
9.8322 m/s^2 at the poles and drops by about 3.09e-6 m/s^2 per metre of height.
Flying far from 45 deg latitude with the default leaves a gravity error of up to
0.026 m/s^2, which the filter will absorb into ``bias_az`` (and the scale
factors); set ``gravity`` from this function to avoid that, e.g.::

    python -c "from math import radians; \\
from flight_state_estimator.models.gravity import wgs84_normal_gravity as g; \\
print(g(radians(60.2), 500.0))"

and pass the result as ``-p gravity:=9.81779``. (Local anomalies of the real
field are up to a few 1e-3 m/s^2; this is the ellipsoid's normal gravity.)
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

# WGS-84 defining and derived constants (NIMA TR8350.2, 3rd ed., tables 3.1-3.4).
WGS84_A = 6378137.0  # semi-major axis, m
WGS84_F = 1.0 / 298.257223563  # flattening
WGS84_GE = 9.7803253359  # normal gravity at the equator, m/s^2
WGS84_GP = 9.8321849378  # normal gravity at the poles, m/s^2
WGS84_K = 0.00193185265241  # Somigliana constant k = (b gp) / (a ge) - 1
WGS84_E2 = 0.00669437999013  # first eccentricity squared
WGS84_M = 0.00344978650684  # m = omega^2 a^2 b / GM


def wgs84_normal_gravity(lat_rad: ArrayLike, alt_m: ArrayLike = 0.0) -> float | np.ndarray:
    """Normal gravity magnitude (m/s^2) at geodetic latitude ``lat_rad`` (rad) and height.

    Somigliana's closed formula on the WGS-84 ellipsoid, with the standard
    second-order free-air correction for the height ``alt_m`` (m above the
    ellipsoid; mean sea level is within ~100 m of it, which is < 3.1e-4 m/s^2):

        g0 = ge (1 + k sin^2 lat) / sqrt(1 - e^2 sin^2 lat)
        g  = g0 (1 - 2/a (1 + f + m - 2 f sin^2 lat) h + 3 h^2 / a^2)

    Valid for heights up to a few tens of km. Scalars give a float; arrays
    broadcast. Raises ValueError for a non-finite input or |lat| > pi/2 (a
    latitude in degrees passed by mistake).
    """
    lat = np.asarray(lat_rad, dtype=float)
    h = np.asarray(alt_m, dtype=float)
    if not (np.all(np.isfinite(lat)) and np.all(np.isfinite(h))):
        raise ValueError("wgs84_normal_gravity: latitude and altitude must be finite")
    if np.any(np.abs(lat) > math.pi / 2 + 1e-12):
        raise ValueError(
            "wgs84_normal_gravity: latitude must be in radians within [-pi/2, pi/2] "
            f"(got {lat_rad!r}; degrees?)"
        )
    s2 = np.sin(lat) ** 2
    g0 = WGS84_GE * (1.0 + WGS84_K * s2) / np.sqrt(1.0 - WGS84_E2 * s2)
    g = g0 * (
        1.0
        - 2.0 / WGS84_A * (1.0 + WGS84_F + WGS84_M - 2.0 * WGS84_F * s2) * h
        + 3.0 * h**2 / WGS84_A**2
    )
    return float(g) if g.ndim == 0 else g
