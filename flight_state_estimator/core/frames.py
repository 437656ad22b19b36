"""Frame and attitude conventions: the one place where ROS and aerospace axes meet.

ROS side (REP-103): body FLU (x forward, y left, z up), world ENU, quaternions in
ROS order ``(x, y, z, w)``; an orientation quaternion is the rotation of body FLU
expressed in world ENU (it maps FLU vectors to ENU).

Estimator side (aerospace): body FRD (x forward, y right, z down), world NED,
ZYX Euler angles ``(psi, theta, phi)`` = (yaw, pitch, roll) with
``C_nb = Rz(psi) Ry(theta) Rx(phi)`` mapping FRD vectors to NED. ``psi`` is
measured from north, clockwise seen from above (so ROS yaw = pi/2 - psi).
Positive theta is nose up, positive phi is right wing down.

Everything is pure numpy. Functions accept single vectors/matrices and, where
noted, stacks of them (leading dimensions ``...``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatOrArray = float | NDArray[np.float64]

# NED -> ENU (also ENU -> NED: it is its own inverse).
T_EN: NDArray[np.float64] = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# FLU -> FRD (also FRD -> FLU).
T_FB: NDArray[np.float64] = np.diag([1.0, -1.0, -1.0])

_FLIP3 = np.array([1.0, -1.0, -1.0])
_FLIP6 = np.concatenate([_FLIP3, _FLIP3])


def _as_float(a: NDArray[np.float64]) -> FloatOrArray:
    """Return a Python float for 0-d results, the array otherwise."""
    return float(a) if np.ndim(a) == 0 else a


# ---------------------------------------------------------------------------
# Vector axis conversions
# ---------------------------------------------------------------------------


def flu_to_frd(v: ArrayLike) -> NDArray[np.float64]:
    """Body FLU -> FRD for vectors of shape (..., 3): (x, y, z) -> (x, -y, -z)."""
    return np.asarray(v, dtype=float) * _FLIP3


def frd_to_flu(v: ArrayLike) -> NDArray[np.float64]:
    """Body FRD -> FLU for vectors of shape (..., 3): (x, y, z) -> (x, -y, -z)."""
    return np.asarray(v, dtype=float) * _FLIP3


def enu_to_ned(v: ArrayLike) -> NDArray[np.float64]:
    """World ENU -> NED for vectors of shape (..., 3): (x, y, z) -> (y, x, -z)."""
    a = np.asarray(v, dtype=float)
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], axis=-1)


def ned_to_enu(v: ArrayLike) -> NDArray[np.float64]:
    """World NED -> ENU for vectors of shape (..., 3): (x, y, z) -> (y, x, -z)."""
    return enu_to_ned(v)


# ---------------------------------------------------------------------------
# Euler angles, DCMs and quaternions (aerospace, FRD in NED)
# ---------------------------------------------------------------------------


def dcm_from_euler(psi: ArrayLike, theta: ArrayLike, phi: ArrayLike) -> NDArray[np.float64]:
    """C_nb (FRD body -> NED) from ZYX Euler angles (rad); shape (3, 3) or (..., 3, 3)."""
    psi, theta, phi = np.broadcast_arrays(
        np.asarray(psi, dtype=float), np.asarray(theta, dtype=float), np.asarray(phi, dtype=float)
    )
    cps, sps = np.cos(psi), np.sin(psi)
    cth, sth = np.cos(theta), np.sin(theta)
    cph, sph = np.cos(phi), np.sin(phi)
    c = np.empty((*psi.shape, 3, 3))
    c[..., 0, 0] = cth * cps
    c[..., 0, 1] = sph * sth * cps - cph * sps
    c[..., 0, 2] = cph * sth * cps + sph * sps
    c[..., 1, 0] = cth * sps
    c[..., 1, 1] = sph * sth * sps + cph * cps
    c[..., 1, 2] = cph * sth * sps - sph * cps
    c[..., 2, 0] = -sth
    c[..., 2, 1] = sph * cth
    c[..., 2, 2] = cph * cth
    return c


def euler_from_dcm(C: ArrayLike) -> tuple[FloatOrArray, FloatOrArray, FloatOrArray]:
    """ZYX Euler angles (psi, theta, phi) in rad from C_nb, shape (3, 3) or (..., 3, 3).

    psi and phi are in (-pi, pi], theta in [-pi/2, pi/2]. At theta = +-90 deg
    (gimbal lock) psi and phi are not separable; the split returned there is
    arbitrary but still reproduces C.
    """
    c = np.asarray(C, dtype=float)
    theta = -np.arcsin(np.clip(c[..., 2, 0], -1.0, 1.0))
    # atan2 on the rows/columns stays well conditioned away from gimbal lock.
    psi = np.arctan2(c[..., 1, 0], c[..., 0, 0])
    phi = np.arctan2(c[..., 2, 1], c[..., 2, 2])
    lock = np.hypot(c[..., 0, 0], c[..., 1, 0]) < 1e-12
    if np.any(lock):
        # Put all of the rotation about the vertical into psi, phi = 0.
        psi_lock = np.arctan2(-c[..., 0, 1], c[..., 1, 1])
        psi = np.where(lock, psi_lock, psi)
        phi = np.where(lock, 0.0, phi)
    return _as_float(wrap_angle(psi)), _as_float(theta), _as_float(wrap_angle(phi))


def quat_from_dcm(C: ArrayLike) -> NDArray[np.float64]:
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method).

    Shape (3, 3) -> (4,) or (..., 3, 3) -> (..., 4). The sign is chosen with w >= 0.
    """
    c = np.asarray(C, dtype=float)
    if c.shape[-2:] != (3, 3):
        raise ValueError(f"quat_from_dcm: expected (..., 3, 3), got shape {c.shape}")
    m = c.reshape(-1, 3, 3)
    q = np.empty((m.shape[0], 4))
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    # Pick the largest of (w, x, y, z) magnitudes to divide by.
    choice = np.argmax(np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1), axis=1)
    for k in range(4):
        sel = choice == k
        if not np.any(sel):
            continue
        r = m[sel]
        if k == 0:
            s = 2.0 * np.sqrt(np.maximum(1.0 + tr[sel], 0.0))  # s = 4 w
            q[sel, 3] = 0.25 * s
            q[sel, 0] = (r[:, 2, 1] - r[:, 1, 2]) / s
            q[sel, 1] = (r[:, 0, 2] - r[:, 2, 0]) / s
            q[sel, 2] = (r[:, 1, 0] - r[:, 0, 1]) / s
        elif k == 1:
            s = 2.0 * np.sqrt(np.maximum(1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2], 0.0))
            q[sel, 0] = 0.25 * s
            q[sel, 3] = (r[:, 2, 1] - r[:, 1, 2]) / s
            q[sel, 1] = (r[:, 0, 1] + r[:, 1, 0]) / s
            q[sel, 2] = (r[:, 0, 2] + r[:, 2, 0]) / s
        elif k == 2:
            s = 2.0 * np.sqrt(np.maximum(1.0 - r[:, 0, 0] + r[:, 1, 1] - r[:, 2, 2], 0.0))
            q[sel, 1] = 0.25 * s
            q[sel, 3] = (r[:, 0, 2] - r[:, 2, 0]) / s
            q[sel, 0] = (r[:, 0, 1] + r[:, 1, 0]) / s
            q[sel, 2] = (r[:, 1, 2] + r[:, 2, 1]) / s
        else:
            s = 2.0 * np.sqrt(np.maximum(1.0 - r[:, 0, 0] - r[:, 1, 1] + r[:, 2, 2], 0.0))
            q[sel, 2] = 0.25 * s
            q[sel, 3] = (r[:, 1, 0] - r[:, 0, 1]) / s
            q[sel, 0] = (r[:, 0, 2] + r[:, 2, 0]) / s
            q[sel, 1] = (r[:, 1, 2] + r[:, 2, 1]) / s
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0.0] *= -1.0
    return q.reshape((*c.shape[:-2], 4))


def _normalized_quat(q_xyzw: ArrayLike) -> NDArray[np.float64]:
    q = np.asarray(q_xyzw, dtype=float)
    if q.shape[-1:] != (4,):
        raise ValueError(f"quaternion must have shape (..., 4), (x, y, z, w) order; got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("quaternion has non-finite components")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < 1e-9):
        raise ValueError("quaternion has (near) zero norm")
    return q / n


def dcm_from_quat(q_xyzw: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix of a quaternion (x, y, z, w), normalized first; (4,) or (..., 4).

    Raises ValueError on a zero or non-finite quaternion.
    """
    q = _normalized_quat(q_xyzw)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.empty((*q.shape[:-1], 3, 3))
    r[..., 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    r[..., 0, 1] = 2.0 * (x * y - z * w)
    r[..., 0, 2] = 2.0 * (x * z + y * w)
    r[..., 1, 0] = 2.0 * (x * y + z * w)
    r[..., 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    r[..., 1, 2] = 2.0 * (y * z - x * w)
    r[..., 2, 0] = 2.0 * (x * z - y * w)
    r[..., 2, 1] = 2.0 * (y * z + x * w)
    r[..., 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return r


# ---------------------------------------------------------------------------
# REP-103 orientation <-> aerospace Euler angles
# ---------------------------------------------------------------------------


def dcm_enu_flu_from_nb(C_nb: ArrayLike) -> NDArray[np.float64]:
    """C_enu_flu = T_en @ C_nb @ T_fb (FLU body -> ENU) from C_nb (FRD body -> NED)."""
    return T_EN @ np.asarray(C_nb, dtype=float) @ T_FB


def dcm_nb_from_enu_flu(C_enu_flu: ArrayLike) -> NDArray[np.float64]:
    """Inverse of :func:`dcm_enu_flu_from_nb` (both permutations are self-inverse)."""
    return T_EN @ np.asarray(C_enu_flu, dtype=float) @ T_FB


def quat_enu_flu_from_euler(
    psi: ArrayLike, theta: ArrayLike, phi: ArrayLike
) -> NDArray[np.float64]:
    """REP-103 orientation quaternion (x, y, z, w) of body FLU in ENU from aerospace Euler.

    psi, theta, phi (rad) are the ZYX angles of FRD in NED. Scalars give (4,),
    arrays of shape (N,) give (N, 4). The sign is chosen with w >= 0.
    """
    return quat_from_dcm(dcm_enu_flu_from_nb(dcm_from_euler(psi, theta, phi)))


def euler_from_quat_enu_flu(
    q_xyzw: ArrayLike,
) -> tuple[FloatOrArray, FloatOrArray, FloatOrArray]:
    """Aerospace ZYX Euler (psi, theta, phi) of FRD in NED from a REP-103 quaternion.

    Accepts (4,) or (N, 4); the quaternion is normalized first. Raises ValueError
    on a zero-norm or non-finite quaternion.
    """
    return euler_from_dcm(dcm_nb_from_enu_flu(dcm_from_quat(q_xyzw)))


# ---------------------------------------------------------------------------
# Covariances
# ---------------------------------------------------------------------------


def _symmetric(a: NDArray[np.float64]) -> NDArray[np.float64]:
    return 0.5 * (a + np.swapaxes(a, -1, -2))


def rotate_cov(C: ArrayLike, R: ArrayLike) -> NDArray[np.float64]:
    """Covariance C (3x3, or any n x n) expressed in rotated axes: R C R^T, symmetrized."""
    c = np.asarray(C, dtype=float)
    r = np.asarray(R, dtype=float)
    return _symmetric(r @ c @ np.swapaxes(r, -1, -2))


def cov3_flu_to_frd(C: ArrayLike) -> NDArray[np.float64]:
    """3x3 covariance of a FLU vector -> FRD (flip of y and z); its own inverse."""
    c = _symmetric(np.asarray(C, dtype=float))
    return c * np.multiply.outer(_FLIP3, _FLIP3)


def cov6_flu_to_frd(C: ArrayLike) -> NDArray[np.float64]:
    """6x6 covariance of two stacked FLU 3-vectors (e.g. linear, angular) -> FRD.

    Block-diagonal flip diag(F, F) with F = diag(1, -1, -1); its own inverse.
    """
    c = _symmetric(np.asarray(C, dtype=float))
    return c * np.multiply.outer(_FLIP6, _FLIP6)


cov3_frd_to_flu = cov3_flu_to_frd
cov6_frd_to_flu = cov6_flu_to_frd


# ---------------------------------------------------------------------------
# Angles
# ---------------------------------------------------------------------------


def wrap_angle(a: ArrayLike) -> FloatOrArray:
    """Wrap angle(s) in rad to (-pi, pi]; scalars give a float."""
    x = np.asarray(a, dtype=float)
    w = np.pi - np.mod(np.pi - x, 2.0 * np.pi)
    # Guard the rounding edge where mod returns 2 pi for a tiny negative argument.
    w = np.where(w <= -np.pi, w + 2.0 * np.pi, w)
    return _as_float(w)
