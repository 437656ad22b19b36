"""The node's compiled output kernels (numba): the numbers of ``state`` and ``imu/corrected``
of one estimate, straight from its z and P.

The compiled twins of :func:`.messages.state_values` and :func:`.messages.imu_values`,
written elementwise (loops) so that numba makes one call of each; tested equal to
round-off. Only :class:`.cdr.OutputWriter` imports this module (when it is compiled), so
that the replay's bag writer process, which needs :mod:`.cdr` but not these, never
imports numba.
"""

from __future__ import annotations

import math

from ..core.jit import njit
from ..core.names import AUG_INDEX, N_INPUT, N_STATE
from .messages import IMU_DOUBLES, STATE_DOUBLES, UNKNOWN_VARIANCE, quat_enu_flu

_I = AUG_INDEX
_IH, _ITH, _IPH = _I["h"], _I["theta"], _I["phi"]
_IU, _IV, _IW = _I["u"], _I["v"], _I["w"]
_IB = N_STATE  # biases of the 6 IMU channels, then their scale factors
_IS = N_STATE + N_INPUT
_N_STATE_DOUBLES = STATE_DOUBLES
_N_IMU_DOUBLES = IMU_DOUBLES
_UNKNOWN_VARIANCE = UNKNOWN_VARIANCE


@njit
def finite(P, z):  # pragma: no cover - compiled
    n = z.shape[0]
    for i in range(n):
        if not math.isfinite(z[i]):
            return False
        for j in range(n):
            if not math.isfinite(P[i, j]):
                return False
    return True


@njit
def _corrected_cov(P, z, corrected, input_var, ki, kj):  # pragma: no cover - compiled
    """cov(a_ki, a_kj) of the corrected IMU a_k = (m_k - b_k) / (1 + s_k), symmetrized:
    FlightEstimator.corrected_imu_cov elementwise (bias and scale-factor uncertainty
    plus the input noise on the diagonal)."""
    inv_i = 1.0 / (1.0 + z[_IS + ki])
    inv_j = 1.0 / (1.0 + z[_IS + kj])
    ai, aj = corrected[ki], corrected[kj]
    bi, si, bj, sj = _IB + ki, _IS + ki, _IB + kj, _IS + kj
    c = (P[bi, bj] + aj * P[bi, sj] + ai * P[si, bj] + ai * aj * P[si, sj]) * inv_i * inv_j
    ct = (P[bj, bi] + ai * P[bj, si] + aj * P[sj, bi] + aj * ai * P[sj, si]) * inv_j * inv_i
    v = 0.5 * (c + ct)
    if ki == kj:
        v += input_var[ki] * inv_i * inv_i
    return v


_quat_enu_flu = njit(quat_enu_flu)
"""messages.quat_enu_flu compiled for the kernels (the same function)."""


@njit
def state_values(P, z, corrected, input_var, psi, out):  # pragma: no cover - compiled
    """The 85 float64 of the state (Odometry) after its frame ids.

    Those of messages.state_values, elementwise (tested equal to round-off): pose
    covariance from P[h, phi, theta] (rot Y = -theta), twist covariance from P[u, v, w]
    and the covariance of the corrected rates, FLU signs.
    """
    for i in range(_N_STATE_DOUBLES):
        out[i] = 0.0
    th, ph = z[_ITH], z[_IPH]
    if not math.isfinite(psi):
        psi = 0.0
    qx, qy, qz, qw = _quat_enu_flu(psi, th, ph)  # quaternion of FLU in ENU
    out[2] = z[_IH]
    out[3], out[4], out[5], out[6] = qx, qy, qz, qw
    # pose covariance (x, y, z, rot X, rot Y, rot Z) at out[7:43]
    pidx = (_IH, _IPH, _ITH)
    psgn = (1.0, 1.0, -1.0)
    for i in range(3):
        for j in range(3):
            a, b = pidx[i], pidx[j]
            out[7 + 6 * (2 + i) + 2 + j] = 0.5 * (P[a, b] + P[b, a]) * (psgn[i] * psgn[j])
    out[7] = out[7 + 7] = out[7 + 35] = _UNKNOWN_VARIANCE  # x, y, yaw
    # twist: FLU body velocity and corrected rates, covariance at out[49:85]
    out[43], out[44], out[45] = z[_IU], -z[_IV], -z[_IW]
    out[46], out[47], out[48] = corrected[3], -corrected[4], -corrected[5]
    vidx = (_IU, _IV, _IW)
    sgn = (1.0, -1.0, -1.0)
    o = 49
    for i in range(3):
        for j in range(3):
            a, b = vidx[i], vidx[j]
            out[o + 6 * i + j] = 0.5 * (P[a, b] + P[b, a]) * (sgn[i] * sgn[j])
    for j in range(3):
        k = 3 + j
        inv = 1.0 / (1.0 + z[_IS + k])
        rate = corrected[k]
        for i in range(3):
            c = -(P[vidx[i], _IB + k] + P[vidx[i], _IS + k] * rate) * inv * (sgn[i] * sgn[j])
            out[o + 6 * i + 3 + j] = c
            out[o + 6 * (3 + j) + i] = c
    for i in range(3):
        for j in range(3):
            v = _corrected_cov(P, z, corrected, input_var, 3 + i, 3 + j)
            out[o + 6 * (3 + i) + 3 + j] = v * (sgn[i] * sgn[j])


@njit
def imu_values(P, z, corrected, input_var, flu, out):  # pragma: no cover - compiled
    """The 37 float64 of imu/corrected after its header (messages.imu_values')."""
    for i in range(_N_IMU_DOUBLES):
        out[i] = 0.0
    out[3] = 1.0  # orientation (0, 0, 0, 1): not provided
    out[4] = -1.0  # orientation_covariance[0]
    sgn = (1.0, -1.0, -1.0) if flu else (1.0, 1.0, 1.0)
    for blk in range(2):  # rates at out[13:25], then accelerations at out[25:37]
        k0 = 3 if blk == 0 else 0
        o = 13 + 12 * blk
        for i in range(3):
            out[o + i] = corrected[k0 + i] * sgn[i]
            for j in range(3):
                v = _corrected_cov(P, z, corrected, input_var, k0 + i, k0 + j)
                out[o + 3 + 3 * i + j] = v * (sgn[i] * sgn[j])
