"""Optional numba acceleration of the model's hot path.

numba is optional (the switch is core/jit.py): without it the pure-numpy code in
aircraft.py runs, and the tests check that both give the same numbers.
"""

from __future__ import annotations

import math

import numpy as np

from ..filters._compiled import cov_update_kernel
from ..jit import njit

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
def _rk4(x, a, g, dt, k1, k2, k3, k4, xm, xt, x_next):
    """x_next <- one RK4 step of eq. 19 from x with input a held; xm <- the Euler midpoint
    (the Jacobians' point); k1..k4, xt are work buffers (all (6,))."""
    _deriv(x, a, g, k1)
    for i in range(6):
        xm[i] = x[i] + 0.5 * dt * k1[i]
    _deriv(xm, a, g, k2)
    for i in range(6):
        xt[i] = x[i] + 0.5 * dt * k2[i]
    _deriv(xt, a, g, k3)
    for i in range(6):
        xt[i] = x[i] + dt * k3[i]
    _deriv(xt, a, g, k4)
    for i in range(6):
        x_next[i] = x[i] + (dt / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit
def _discretize(z, u_meas, dt, g):
    """RK4 state and the discrete Jacobians (same arithmetic as AircraftModel.propagate).

    Returns (x_next (6,), Phi (6, 6), Bn (6, 6) = d x_next / d bias (= / d input noise),
    Bs (6, 6) = d x_next / d scale, Fdt = F dt (6, 6)).
    """
    vec = np.empty((10, 6))  # one allocation for the vectors, one for the matrices
    a, inv1s, x, k1, k2, k3, k4, xt, xm, x_next = (vec[0], vec[1], vec[2], vec[3], vec[4],
                                                   vec[5], vec[6], vec[7], vec[8], vec[9])
    mats = np.zeros((6, 6, 6))
    F, Fa, Phi, phi_int, Bn, Bs = mats[0], mats[1], mats[2], mats[3], mats[4], mats[5]
    for i in range(6):
        inv1s[i] = 1.0 / (1.0 + z[12 + i])
        a[i] = (u_meas[i] - z[6 + i]) * inv1s[i]
        x[i] = z[i]
    _rk4(x, a, g, dt, k1, k2, k3, k4, xm, xt, x_next)

    # Jacobians at the midpoint
    u, v, w, th, ph = xm[0], xm[1], xm[2], xm[3], xm[4]
    p, q, r = a[3], a[4], a[5]
    sth, cth = math.sin(th), math.cos(th)
    sph, cph = math.sin(ph), math.cos(ph)
    cs = _safe_cos(cth)
    tth = sth / cs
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

    Fdt = F  # F dt, in place
    for i in range(6):
        for j in range(6):
            Fdt[i, j] = F[i, j] * dt
            phi_int[i, j] = Fdt[i, j] * (0.5 * dt)  # int_0^dt Phi(dt, s) ds to second order
    for i in range(6):
        phi_int[i, i] += dt
        for j in range(6):
            s = 0.0
            for k in range(6):
                s += Fdt[i, k] * Fdt[k, j]
            Phi[i, j] = (1.0 if i == j else 0.0) + Fdt[i, j] + 0.5 * s
    for i in range(6):
        for j in range(6):
            s = 0.0
            for k in range(6):
                s += phi_int[i, k] * Fa[k, j]  # Ba = d x_next / d a
            Bn[i, j] = -s * inv1s[j]
            Bs[i, j] = -s * a[j] * inv1s[j]
    return x_next, Phi, Bn, Bs, Fdt


@njit
def propagate_kernel(z, u_meas, dt, g, input_var, pn_idx, pn_var, rw_idx, rw_var):
    """Same arithmetic as AircraftModel.propagate (numpy path), compiled."""
    n = z.shape[0]
    x_next, Phi, Bn, Bs, Fdt = _discretize(z, u_meas, dt, g)
    z_next = z.copy()
    A = np.eye(n)
    for i in range(6):
        z_next[i] = x_next[i]
        for j in range(6):
            A[i, j] = Phi[i, j]
            A[i, 6 + j] = Bn[i, j]
            A[i, 12 + j] = Bs[i, j]
    n_pn = pn_idx.shape[0]
    n_rw = rw_idx.shape[0]
    nw = 6 + n_pn + n_rw
    Gamma = np.zeros((n, nw))
    qv = np.empty(nw)
    for i in range(6):
        for j in range(6):
            Gamma[i, j] = Bn[i, j]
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


@njit
def propagate_covariance_kernel(z, P, u_meas, dt, g, input_var, pn_idx, pn_var, rw_idx, rw_var,
                                fixed, fixed_value):
    """The EKF time update of the augmented state in place; True, or False (z, P untouched).

    z <- propagate's z_next, P <- A P A^T + Gamma diag(q) Gamma^T (symmetric) with
    A = [[Phi, Bn, Bs, 0], [0, I]], using that structure: only the 6 state rows of A
    are multiplied (W = A[:6] P). Fixed elements: rows and columns of P zero, z at
    fixed_value (as the filters' hold-fixed step). Refused (False) if a noise variance
    is negative or NaN, or the result is not finite or has a negative variance.
    """
    x_next, Phi, Bn, Bs, Fdt = _discretize(z, u_meas, dt, g)
    if not _covariance_step(P, x_next, Phi, Bn, Bs, Fdt, dt, input_var, pn_idx, pn_var,
                            rw_idx, rw_var, fixed):
        return False
    _commit_state(z, x_next, fixed, fixed_value)
    return True


@njit
def lagged_propagate_covariance_kernel(x_ref, z, P, u_meas, dt, g, input_var, pn_idx, pn_var,
                                       rw_idx, rw_var, rw_base_var, alt_slot, alt_sigma,
                                       alt_time, fixed, fixed_value):
    """One IMU step in one call: reference_step_kernel (x_ref from z), then, when
    alt_slot >= 0, altitude_walk_kernel, then propagate_covariance_kernel (its result):
    the three kernels as the estimator called them one after the other."""
    reference_step_kernel(x_ref, z, u_meas, dt, g)
    if alt_slot >= 0:
        altitude_walk_kernel(z, rw_var, rw_base_var, alt_slot, alt_sigma, alt_time)
    return propagate_covariance_kernel(z, P, u_meas, dt, g, input_var, pn_idx, pn_var, rw_idx,
                                       rw_var, fixed, fixed_value)


@njit
def _commit_state(z, x_next, fixed, fixed_value):
    """z[:6] <- x_next; fixed elements at fixed_value."""
    for i in range(6):
        z[i] = x_next[i]
    for i in range(z.shape[0]):
        if fixed[i]:
            z[i] = fixed_value[i]


@njit
def _covariance_step(P, x_next, Phi, Bn, Bs, Fdt, dt, input_var, pn_idx, pn_var, rw_idx,
                     rw_var, fixed):
    """P <- A P A^T + Gamma diag(q) Gamma^T in place from the discretization (Phi, Bn,
    Bs, Fdt); True, or False with P untouched (a negative or NaN noise variance, or a
    non-finite or negative-variance result, or a non-finite x_next). Fixed elements:
    rows and columns of P zero."""
    n = P.shape[0]
    for k in range(6):
        if not input_var[k] >= 0.0:
            return False
    for k in range(pn_idx.shape[0]):
        if not pn_var[k] * dt >= 0.0:
            return False
    for k in range(rw_idx.shape[0]):
        if not rw_var[k] * dt >= 0.0:
            return False
    # W = E P with E = A[:6] = [Phi, Bn, Bs, 0]
    W = np.zeros((6, n))
    for i in range(6):
        for k in range(6):
            e0, e1, e2 = Phi[i, k], Bn[i, k], Bs[i, k]
            for j in range(n):
                W[i, j] += e0 * P[k, j] + e1 * P[6 + k, j] + e2 * P[12 + k, j]
    # xx block: W E^T + Bn diag(input_var) Bn^T + model noise
    M = np.zeros((6, 6))
    for i in range(6):
        for j in range(6):
            s = 0.0
            for k in range(6):
                s += W[i, k] * Phi[j, k] + W[i, 6 + k] * Bn[j, k] + W[i, 12 + k] * Bs[j, k]
                s += Bn[i, k] * input_var[k] * Bn[j, k]
            M[i, j] = s
    gcol = np.empty(6)
    for k in range(pn_idx.shape[0]):  # Gamma column: 0.5 Fdt[:, col] + e_col
        col = pn_idx[k]
        qk = pn_var[k] * dt
        for i in range(6):
            gcol[i] = 0.5 * Fdt[i, col]
        gcol[col] += 1.0
        for i in range(6):
            for j in range(6):
                M[i, j] += gcol[i] * qk * gcol[j]
    for i in range(6):
        if not (M[i, i] >= 0.0 and math.isfinite(x_next[i])):
            return False
        for j in range(n):
            if not math.isfinite(W[i, j]):
                return False
        for j in range(6):
            if not math.isfinite(M[i, j]):
                return False
    for k in range(rw_idx.shape[0]):
        if not math.isfinite(P[rw_idx[k], rw_idx[k]] + rw_var[k] * dt):
            return False
    # commit
    for i in range(6):
        for j in range(6):
            P[i, j] = 0.5 * (M[i, j] + M[j, i])
        for j in range(6, n):
            P[i, j] = W[i, j]
            P[j, i] = W[i, j]
    for k in range(rw_idx.shape[0]):
        r = rw_idx[k]
        P[r, r] += rw_var[k] * dt
    for i in range(n):
        if fixed[i]:
            for j in range(n):
                P[i, j] = 0.0
                P[j, i] = 0.0
    return True


@njit
def linearized_propagate_covariance_kernel(z, z_ref, P, u_meas, dt, g, input_var, pn_idx,
                                           pn_var, rw_idx, rw_var, fixed, fixed_value):
    """The time update of a filter linearized about z_ref (reference.LinearizedProcess)
    in place; True, or False (z, P untouched).

    z <- f(z_ref) + A(z_ref) (z - z_ref) (instrument errors constant), P <- A P A^T +
    Gamma diag(q) Gamma^T with A, Gamma, q at z_ref (propagate_covariance_kernel's
    covariance step, one discretization at z_ref for both)."""
    x_next, Phi, Bn, Bs, Fdt = _discretize(z_ref, u_meas, dt, g)
    xn = np.empty(6)
    for i in range(6):
        s = x_next[i]
        for k in range(6):
            s += (Phi[i, k] * (z[k] - z_ref[k]) + Bn[i, k] * (z[6 + k] - z_ref[6 + k])
                  + Bs[i, k] * (z[12 + k] - z_ref[12 + k]))
        if not math.isfinite(s):
            return False
        xn[i] = s
    if not _covariance_step(P, x_next, Phi, Bn, Bs, Fdt, dt, input_var, pn_idx, pn_var,
                            rw_idx, rw_var, fixed):
        return False
    _commit_state(z, xn, fixed, fixed_value)
    return True


V_MIN = 0.5
G_STATIC = 9.80665  # names.G_STATIC (the kernels import nothing from the package)


@njit
def outputs_kernel(z, channels, bias0, vane0, static0):
    """y_pred and H of the six outputs (same arithmetic as AircraftOutputs.predict): bias of
    channel c at z[bias0 + c], the scale factors of alpha and beta at z[vane0], z[vane0 + 1],
    the static source's alpha coefficient at z[static0]."""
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
        if ch == 0:  # h + c alpha V^2 / (2 g0)
            y[k] = z[5]
            H[k, 5] = 1.0
            c = z[static0]
            al = math.atan2(w, u)
            Vs = max(math.sqrt(u * u + v * v + w * w), V_MIN)
            k2g = 1.0 / (2.0 * G_STATIC)
            y[k] += c * al * Vs * Vs * k2g
            # d/dx: c k2g (V^2 d alpha/dx + 2 alpha V dV/dx)
            H[k, 0] = c * k2g * (Vs * Vs * (-w / uw2) + 2.0 * al * Vs * (u / V))
            H[k, 1] = c * k2g * (2.0 * al * Vs * (v / V))
            H[k, 2] = c * k2g * (Vs * Vs * (u / uw2) + 2.0 * al * Vs * (w / V))
            H[k, static0] = al * Vs * Vs * k2g
        elif ch == 1:
            y[k] = max(math.sqrt(u * u + v * v + w * w), V_MIN)
            H[k, 0] = u / V
            H[k, 1] = v / V
            H[k, 2] = w / V
        elif ch == 2:
            gain = 1.0 + z[vane0]
            yt = math.atan2(w, u)
            y[k] = gain * yt
            H[k, 0] = -w / uw2 * gain
            H[k, 2] = u / uw2 * gain
            H[k, vane0] = yt
        elif ch == 3:
            gain = 1.0 + z[vane0 + 1]
            yt = math.asin(max(-1.0, min(1.0, v / V)))
            y[k] = gain * yt
            H[k, 0] = -u * v / (V2 * uw) * gain
            H[k, 1] = uw / V2 * gain
            H[k, 2] = -w * v / (V2 * uw) * gain
            H[k, vane0 + 1] = yt
        elif ch == 4:
            y[k] = z[3]
            H[k, 3] = 1.0
        else:
            y[k] = z[4]
            H[k, 4] = 1.0
        y[k] += z[bias0 + ch]
        H[k, bias0 + ch] = 1.0
    return y, H


@njit
def innovation_kernel(z, y, channels, bias0, vane0, static0):
    """(y - y_pred with the angle channels (alpha, beta, theta, phi) wrapped to (-pi, pi], H):
    AircraftOutputs.predict and .residual in one call."""
    y_pred, H = outputs_kernel(z, channels, bias0, vane0, static0)
    nu = np.empty(y_pred.shape[0])
    for k in range(nu.shape[0]):
        e = y[k] - y_pred[k]
        if channels[k] >= 2 and (e > math.pi or e <= -math.pi):
            e = e - 2.0 * math.pi * math.ceil((e - math.pi) / (2.0 * math.pi))
        nu[k] = e
    return nu, H


@njit
def reference_step_kernel(x_ref, z, u_meas, dt, g):
    """x_ref (6,) <- one RK4 step of eq. 19 over dt, in place, with the IMU corrected by
    the instrument errors of z (the lagged Jacobian reference, models/lagged.py)."""
    vec = np.empty((8, 6))
    a, k1, k2, k3, k4, xm, xt, x_next = (vec[0], vec[1], vec[2], vec[3], vec[4], vec[5],
                                         vec[6], vec[7])
    for i in range(6):
        a[i] = (u_meas[i] - z[6 + i]) / (1.0 + z[12 + i])
    _rk4(x_ref, a, g, dt, k1, k2, k3, k4, xm, xt, x_next)
    for i in range(6):
        x_ref[i] = x_next[i]


@njit
def lagged_innovation_kernel(z, x_ref, y, channels, bias0, vane0, static0):
    """innovation_kernel's residual at z with the Jacobian's state columns at x_ref (6,)."""
    nu, _ = innovation_kernel(z, y, channels, bias0, vane0, static0)
    zr = z.copy()
    for i in range(x_ref.shape[0]):
        zr[i] = x_ref[i]
    _, H = outputs_kernel(zr, channels, bias0, vane0, static0)
    return nu, H


@njit
def innovation_update_kernel(z, x_ref, y, channels, bias0, vane0, static0, P, R, gate, fixed,
                             fixed_value):
    """innovation_kernel (x_ref empty) or lagged_innovation_kernel (H's state columns at
    x_ref (6,)), then the covariance filters' compiled update (filters/_compiled.py's
    cov_update kernel, z and P in place) in one call: (status, nis, nu, S, accepted)."""
    if x_ref.shape[0] == 0:
        nu, H = innovation_kernel(z, y, channels, bias0, vane0, static0)
    else:
        nu, H = lagged_innovation_kernel(z, x_ref, y, channels, bias0, vane0, static0)
    m = nu.shape[0]
    S = np.empty((m, m))
    accepted = np.zeros(m, dtype=np.bool_)
    status, nis = cov_update_kernel(z, P, H, nu, R, gate, fixed, fixed_value, S, accepted)
    return status, nis, nu, S, accepted


@njit
def measured_output_rates_kernel(z, imu, g, n_input, vane0):
    """d/dt of the six measured outputs at estimate z with the measured IMU sample: the
    IMU corrected by z's biases and scales, output_jacobian(x) @ state_derivative, the
    vane channels times (1 + their scale). The numpy reference is aircraft.output_rates
    with corrected_imu and output_gain (equal to round-off, tested)."""
    a = np.empty(6)
    b0 = 6
    s0 = 6 + n_input
    for k in range(6):
        a[k] = (imu[k] - z[b0 + k]) / (1.0 + z[s0 + k])
    d = np.empty(6)
    _deriv(z, a, g, d)
    u, v, w = z[0], z[1], z[2]
    V2 = max(u * u + v * v + w * w, V_MIN * V_MIN)
    V = math.sqrt(V2)
    uw2 = max(u * u + w * w, V_MIN * V_MIN * 1e-4)
    uw = math.sqrt(uw2)
    out = np.empty(6)
    out[0] = d[5]
    out[1] = (u * d[0] + v * d[1] + w * d[2]) / V
    out[2] = (-w * d[0] + u * d[2]) / uw2 * (1.0 + z[vane0])
    out[3] = (-u * v / (V2 * uw) * d[0] + uw / V2 * d[1] - w * v / (V2 * uw) * d[2]) * (
        1.0 + z[vane0 + 1])
    out[4] = d[3]
    out[5] = d[4]
    return out


@njit
def altitude_walk_kernel(z, rw_var, rw_base_var, k, sigma, scale_time):
    """rw_var[k] <- bias_h's walk variance rate for a step from z: AircraftModel's
    _altitude_walk with aircraft.climb_rate (the reference), the same operations."""
    th = z[3]
    ph = z[4]
    ct = math.cos(th)
    climb = z[0] * math.sin(th) - z[1] * math.sin(ph) * ct - z[2] * math.cos(ph) * ct
    s = sigma * climb
    rw_var[k] = rw_base_var[k] + s * s * scale_time
