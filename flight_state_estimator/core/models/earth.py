"""The Earth's rotation in the IMU (parameter ``latitude``).

The model of eq. 19 integrates the velocity over a flat, non-rotating Earth: its rates are
the body's rates against the local level frame and its specific force is the kinematic
one. Strapdown gyros measure the rates against inertial space, so they carry the Earth
rate; and the velocity over a rotating Earth gains the Coriolis acceleration:

    omega_ib = omega_nb + C_bn omega_ie,        omega_ie = Omega (cos lat, 0, -sin lat) NED
    dv/dt = f + g - (omega_nb + 2 C_bn omega_ie) x v    (v: body velocity over the Earth)

With ``latitude`` given, the estimator takes both out of every IMU sample before the model
sees it (:func:`imu_without_earth`: rates - C_bn omega_ie, specific force - 2 (C_bn
omega_ie) x v, with the attitude and velocity of the estimate and the heading of the
attitude input), so the instrument errors are the sensors' own; the simulator puts them in
(:func:`imu_with_earth`). The transport rate (the local level frame turning as the
aircraft moves over the round Earth, about v / 6.4e6 m rad/s: 2e-5 at 130 m/s) is not
modelled. Sensor errors in scale multiply the Earth rate as well (a 1 % scale: 7e-7 rad/s):
the filters and the output-error fit take that out too (``scale`` of
:func:`imu_without_earth`, at the current estimate of the scale errors): far below the
filters' sigmas, but a third of a batch sigma of bias_p.
"""

from __future__ import annotations

import math

import numpy as np

OMEGA_EARTH = 7.292115e-5
"""The Earth's rotation rate (rad/s, WGS-84)."""


def earth_rate_body(lat_deg: float, psi: np.ndarray | float, theta: np.ndarray | float,
                    phi: np.ndarray | float) -> np.ndarray:
    """C_bn omega_ie (..., 3): the Earth rate in body FRD axes (rad/s) at geodetic latitude
    ``lat_deg`` (deg) and attitude psi, theta, phi (rad, ZYX Euler of FRD in NED)."""
    lat = math.radians(lat_deg)
    n, d = OMEGA_EARTH * math.cos(lat), -OMEGA_EARTH * math.sin(lat)  # (north, 0, down)
    psi, theta, phi = (np.asarray(a, float) for a in (psi, theta, phi))
    cps, sps = np.cos(psi), np.sin(psi)
    cth, sth = np.cos(theta), np.sin(theta)
    cph, sph = np.cos(phi), np.sin(phi)
    # rows of C_bn = R_x(phi) R_y(theta) R_z(psi) applied to (n, 0, d)
    x = cth * cps * n - sth * d
    y = (sph * sth * cps - cph * sps) * n + sph * cth * d
    z = (cph * sth * cps + sph * sps) * n + cph * cth * d
    return np.stack([x, y, z], axis=-1)


def imu_without_earth(imu_frd: np.ndarray, omega_ie_b: np.ndarray,
                      velocity: np.ndarray, scale: np.ndarray | None = None) -> np.ndarray:
    """An IMU sample (ax, ay, az, p, q, r; FRD) with the Earth's rotation taken out: rates
    minus omega_ie_b, specific force minus 2 omega_ie_b x velocity (body FRD, m/s); with
    ``scale`` (6,; the sensors' scale errors) both as the sensors measure them, times
    (1 + scale)."""
    out = np.array(imu_frd, dtype=float)
    k = np.ones(6) if scale is None else 1.0 + np.asarray(scale, float)
    out[..., 3:6] -= k[3:6] * omega_ie_b
    out[..., 0:3] -= k[0:3] * 2.0 * np.cross(omega_ie_b, velocity)
    return out


def imu_with_earth(imu_frd: np.ndarray, omega_ie_b: np.ndarray,
                   velocity: np.ndarray) -> np.ndarray:
    """The inverse of :func:`imu_without_earth`: what a strapdown IMU measures."""
    out = np.array(imu_frd, dtype=float)
    out[..., 3:6] += omega_ie_b
    out[..., 0:3] += 2.0 * np.cross(omega_ie_b, velocity)
    return out
