"""Optional numba acceleration of the model's hot path.

numba is optional: without it (or with FSE_NO_NUMBA=1) the pure-numpy code in
aircraft.py runs, and the tests check that both give the same numbers.
"""

from __future__ import annotations

import math
import os

import numpy as np

try:  # pragma: no cover - depends on the environment
    if os.environ.get("FSE_NO_NUMBA", "") not in ("", "0"):
        raise ImportError("disabled by FSE_NO_NUMBA")
    import numba

    HAVE_NUMBA = True
    njit = numba.njit(cache=True, nogil=True)
except ImportError:  # pragma: no cover
    HAVE_NUMBA = False

    def njit(f):  # type: ignore[no-redef]
        return f


COS_THETA_MIN = 1e-3


@njit
def _safe_cos(c):
    if abs(c) >= COS_THETA_MIN:
        return c
    return COS_THETA_MIN if c >= 0.0 else -COS_THETA_MIN


@njit
def _deriv(x, a, g, out):
    u, v, w, th, ph = x[0], x[1], x[2], x[3], x[4]
    ax, ay, az, p, q, r = a[0], a[1], a[2], a[3], a[4], a[5]
    sth, cth = math.sin(th), math.cos(th)
    sph, cph = math.sin(ph), math.cos(ph)
    tth = sth / _safe_cos(cth)
    out[0] = r * v - q * w - g * sth + ax
    out[1] = -r * u + p * w + g * cth * sph + ay
    out[2] = q * u - p * v + g * cth * cph + az
    out[3] = q * cph - r * sph
    out[4] = p + (q * sph + r * cph) * tth
    out[5] = u * sth - v * sph * cth - w * cph * cth


@njit
def propagate_kernel(z, u_meas, dt, g, input_var, pn_idx, pn_var, rw_idx, rw_var):
    """Same arithmetic as AircraftModel.propagate (numpy path), compiled."""
    n = z.shape[0]
    a = np.empty(6)
    inv1s = np.empty(6)
    for i in range(6):
        inv1s[i] = 1.0 / (1.0 + z[12 + i])
        a[i] = (u_meas[i] - z[6 + i]) * inv1s[i]
    x = z[:6].copy()
    k1 = np.empty(6)
    k2 = np.empty(6)
    k3 = np.empty(6)
    k4 = np.empty(6)
    xt = np.empty(6)
    _deriv(x, a, g, k1)
    xm = np.empty(6)
    for i in range(6):
        xm[i] = x[i] + 0.5 * dt * k1[i]
    _deriv(xm, a, g, k2)
    for i in range(6):
        xt[i] = x[i] + 0.5 * dt * k2[i]
    _deriv(xt, a, g, k3)
    for i in range(6):
        xt[i] = x[i] + dt * k3[i]
    _deriv(xt, a, g, k4)
    z_next = z.copy()
    for i in range(6):
        z_next[i] = x[i] + (dt / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])

    # Jacobians at the midpoint
    u, v, w, th, ph = xm[0], xm[1], xm[2], xm[3], xm[4]
    p, q, r = a[3], a[4], a[5]
    sth, cth = math.sin(th), math.cos(th)
    sph, cph = math.sin(ph), math.cos(ph)
    cs = _safe_cos(cth)
    tth = sth / cs
    F = np.zeros((6, 6))
    F[0, 1] = r
    F[0, 2] = -q
    F[0, 3] = -g * cth
    F[1, 0] = -r
    F[1, 2] = p
    F[1, 3] = -g * sth * sph
    F[1, 4] = g * cth * cph
    F[2, 0] = q
    F[2, 1] = -p
    F[2, 3] = -g * sth * cph
    F[2, 4] = -g * cth * sph
    F[3, 4] = -q * sph - r * cph
    F[4, 3] = (q * sph + r * cph) / (cs * cs)
    F[4, 4] = (q * cph - r * sph) * tth
    F[5, 0] = sth
    F[5, 1] = -sph * cth
    F[5, 2] = -cph * cth
    F[5, 3] = u * cth + v * sph * sth + w * cph * sth
    F[5, 4] = -v * cph * cth + w * sph * cth
    Fa = np.zeros((6, 6))
    Fa[0, 0] = 1.0
    Fa[0, 4] = -w
    Fa[0, 5] = v
    Fa[1, 1] = 1.0
    Fa[1, 3] = w
    Fa[1, 5] = -u
    Fa[2, 2] = 1.0
    Fa[2, 3] = -v
    Fa[2, 4] = u
    Fa[3, 4] = cph
    Fa[3, 5] = -sph
    Fa[4, 3] = 1.0
    Fa[4, 4] = sph * tth
    Fa[4, 5] = cph * tth

    Fdt = F * dt
    A = np.eye(n)
    FF = Fdt @ Fdt
    phi_int = Fdt * (0.5 * dt)
    for i in range(6):
        phi_int[i, i] += dt
        for j in range(6):
            A[i, j] += Fdt[i, j] + 0.5 * FF[i, j]
    Ba = phi_int @ Fa
    n_pn = pn_idx.shape[0]
    n_rw = rw_idx.shape[0]
    nw = 6 + n_pn + n_rw
    Gamma = np.zeros((n, nw))
    qv = np.empty(nw)
    for i in range(6):
        for j in range(6):
            bn = -Ba[i, j] * inv1s[j]
            A[i, 6 + j] = bn
            A[i, 12 + j] = -Ba[i, j] * a[j] * inv1s[j]
            Gamma[i, j] = bn
        qv[i] = input_var[i]
    for k in range(n_pn):
        col = pn_idx[k]
        for i in range(6):
            Gamma[i, 6 + k] = 0.5 * Fdt[i, col]
        Gamma[col, 6 + k] += 1.0
        qv[6 + k] = pn_var[k] * dt
    for k in range(n_rw):
        Gamma[rw_idx[k], 6 + n_pn + k] = 1.0
        qv[6 + n_pn + k] = rw_var[k] * dt
    return z_next, A, Gamma, qv


V_MIN = 0.5


@njit
def outputs_kernel(z, channels, n_state, bias0):
    """y_pred and H of the six outputs (same arithmetic as AircraftOutputs.predict)."""
    u, v, w = z[0], z[1], z[2]
    V2 = max(u * u + v * v + w * w, V_MIN * V_MIN)
    V = math.sqrt(V2)
    uw2 = max(u * u + w * w, V_MIN * V_MIN * 1e-4)
    uw = math.sqrt(uw2)
    m = channels.shape[0]
    n = z.shape[0]
    y = np.empty(m)
    H = np.zeros((m, n))
    for k in range(m):
        ch = channels[k]
        if ch == 0:
            y[k] = z[5]
            H[k, 5] = 1.0
        elif ch == 1:
            y[k] = max(math.sqrt(u * u + v * v + w * w), V_MIN)
            H[k, 0] = u / V
            H[k, 1] = v / V
            H[k, 2] = w / V
        elif ch == 2:
            y[k] = math.atan2(w, u)
            H[k, 0] = -w / uw2
            H[k, 2] = u / uw2
        elif ch == 3:
            y[k] = math.asin(max(-1.0, min(1.0, v / V)))
            H[k, 0] = -u * v / (V2 * uw)
            H[k, 1] = uw / V2
            H[k, 2] = -w * v / (V2 * uw)
        elif ch == 4:
            y[k] = z[3]
            H[k, 3] = 1.0
        else:
            y[k] = z[4]
            H[k, 4] = 1.0
        y[k] += z[bias0 + ch]
        H[k, bias0 + ch] = 1.0
    return y, H
