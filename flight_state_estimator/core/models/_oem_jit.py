"""Compiled kernels of the output-error fit (core/oem_sim.py holds their numpy references).

They reuse the filter's compiled model (:mod:`._jit`): ``_discretize`` for the RK4 step and
its discrete transition (Phi, Bn, Bs), ``outputs_kernel`` for the outputs and H, so the fit
simulates exactly the filter's equations. Without numba these names are not used.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import _discretize, njit, outputs_kernel

OMEGA_EARTH = 7.292115e-5
"""The Earth's rotation rate (rad/s; models/earth.py's, repeated for the kernel)."""
N_SENS = 18
"""Columns of the state sensitivities: d x / d (x0 (6), input biases (6), input scales (6))."""


@njit
def _sens_step(S, Phi, Bn, Bs, out):
    """out <- Phi S + [0 | Bn | Bs] (the variational equation over one step)."""
    for i in range(6):
        for c in range(N_SENS):
            s = 0.0
            for m in range(6):
                s += Phi[i, m] * S[m, c]
            if c >= 12:
                s += Bs[i, c - 12]
            elif c >= 6:
                s += Bn[i, c - 6]
            out[i, c] = s


@njit
def transitions_kernel(x0, errors, t_imu, imu, g):
    """Phi (N-1, 6, 6) and Bn = d x_next / d input noise (N-1, 6, 6) of every IMU step."""
    n = t_imu.shape[0]
    Phis = np.empty((max(n - 1, 0), 6, 6))
    Bns = np.empty((max(n - 1, 0), 6, 6))
    z = np.empty(6 + errors.shape[0])
    for i in range(6):
        z[i] = x0[i]
    for i in range(errors.shape[0]):
        z[6 + i] = errors[i]
    u = np.empty(6)
    for k in range(n - 1):
        for i in range(6):
            u[i] = 0.5 * (imu[k, i] + imu[k + 1, i])
        x_next, Phi, Bn, _, _ = _discretize(z, u, t_imu[k + 1] - t_imu[k], g)
        Phis[k] = Phi
        Bns[k] = Bn
        for i in range(6):
            z[i] = x_next[i]
    return Phis, Bns


@njit
def _adjoint_step(lam_new, lam, A_k, Phi_k):
    """lam_new = A_k + lam Phi_k (the backward adjoint's step; (p, 6))."""
    for a in range(lam.shape[0]):
        for j in range(6):
            s = A_k[a, j]
            for i in range(6):
                s += lam[a, i] * Phi_k[i, j]
            lam_new[a, j] = s


@njit
def input_noise_kernel(A, Phis, Bns, q):
    """sum_j K_j diag(q) K_j' for the adjoint lambda_k = lambda_{k+1} Phi_k + A_k and
    K_j = (lambda_j Bn_{j-1} + lambda_{j+1} Bn_j) / 2 (see oem_sim.input_noise_numpy)."""
    n, p = A.shape[0], A.shape[1]
    lam = np.zeros((p, 6))
    lam_new = np.zeros((p, 6))
    G_next = np.zeros((p, 6))  # G_k = lambda_{k+1} Bn_k of the step after
    G = np.zeros((p, 6))
    K = np.zeros((p, 6))
    out = np.zeros((p, p))
    for a in range(p):
        for i in range(6):
            lam[a, i] = A[n - 1, a, i]
    for k in range(n - 2, -1, -1):
        # G_k = lambda_{k+1} Bn_k; the sample k+1's noise enters steps k and k+1
        for a in range(p):
            for j in range(6):
                s = 0.0
                for i in range(6):
                    s += lam[a, i] * Bns[k, i, j]
                G[a, j] = s
        for a in range(p):
            for j in range(6):
                K[a, j] = 0.5 * (G[a, j] + G_next[a, j])
        _accumulate(out, K, q)
        _adjoint_step(lam_new, lam, A[k], Phis[k])
        lam, lam_new = lam_new, lam
        G, G_next = G_next, G
    for a in range(p):  # sample 0 enters step 0 only
        for j in range(6):
            K[a, j] = 0.5 * G_next[a, j]
    _accumulate(out, K, q)
    return out


@njit
def process_noise_kernel(A, Phis, qd):
    """sum_k Lambda_{k+1} diag(qd_k) Lambda_{k+1}' for Lambda_k = A_k + Lambda_{k+1} Phi_k
    (see oem_sim.process_noise_numpy)."""
    n, p = A.shape[0], A.shape[1]
    out = np.zeros((p, p))
    if n == 0:
        return out
    lam = np.zeros((p, 6))
    lam_new = np.zeros((p, 6))
    for a in range(p):
        for i in range(6):
            lam[a, i] = A[n - 1, a, i]
    for k in range(n - 2, -1, -1):
        _accumulate(out, lam, qd[k])
        _adjoint_step(lam_new, lam, A[k], Phis[k])
        lam, lam_new = lam_new, lam
    return out


@njit
def state_covariances_kernel(Phis, qd):
    """Sigma (N, 6, 6): Sigma_0 = 0, Sigma_{k+1} = Phi_k Sigma_k Phi_k' + diag(qd_k)."""
    n = qd.shape[0]
    out = np.zeros((n + 1, 6, 6))
    T = np.zeros((6, 6))
    for k in range(n):
        for i in range(6):
            for j in range(6):
                s = 0.0
                for m in range(6):
                    s += Phis[k, i, m] * out[k, m, j]
                T[i, j] = s
        for i in range(6):
            for j in range(i, 6):
                s = 0.0
                for m in range(6):
                    s += T[i, m] * Phis[k, j, m]
                if i == j:
                    s += qd[k, i]
                out[k + 1, i, j] = s
                out[k + 1, j, i] = s
    return out


@njit
def _add_rows(Xi, F, h, order, a, b):
    """Xi[r] += F h[r] for the rows order[a:b] (F (P, 6))."""
    p = F.shape[0]
    for t in range(a, b):
        r = order[t]
        for c in range(p):
            s = 0.0
            for i in range(6):
                s += F[c, i] * h[r, i]
            Xi[r, c] += s


@njit
def process_cross_kernel(A, Phis, Sig, h, ptr, order):
    """Xi (R, P) = E[s dx_k'] h' per row (see oem_sim.process_cross_numpy)."""
    n, p = A.shape[0], A.shape[1]
    Xi = np.zeros((h.shape[0], p))
    Y = np.zeros((p, 6))
    T = np.zeros((p, 6))
    for k in range(n):
        _add_rows(Xi, Y, h, order, ptr[k], ptr[k + 1])
        if k + 1 < n:
            for c in range(p):  # T = Y + A_k Sigma_k
                for j in range(6):
                    s = Y[c, j]
                    for i in range(6):
                        s += A[k, c, i] * Sig[k, i, j]
                    T[c, j] = s
            for c in range(p):  # Y = T Phi_k'
                for j in range(6):
                    s = 0.0
                    for i in range(6):
                        s += T[c, i] * Phis[k, j, i]
                    Y[c, j] = s
    lam = np.zeros((p, 6))
    lam_new = np.zeros((p, 6))
    if n:
        for c in range(p):
            for i in range(6):
                lam[c, i] = A[n - 1, c, i]
    for k in range(n - 1, -1, -1):
        for c in range(p):  # T = Lambda_k Sigma_k
            for j in range(6):
                s = 0.0
                for i in range(6):
                    s += lam[c, i] * Sig[k, i, j]
                T[c, j] = s
        _add_rows(Xi, T, h, order, ptr[k], ptr[k + 1])
        if k:
            for c in range(p):
                for j in range(6):
                    s = A[k - 1, c, j]
                    for i in range(6):
                        s += lam[c, i] * Phis[k - 1, i, j]
                    lam_new[c, j] = s
            lam, lam_new = lam_new, lam
    return Xi


@njit
def pair_products_kernel(Phis, Sig, h, ia, ib, row_sample):
    """h_b Phi(k_b, k_a) Sigma_{k_a} h_a' per row pair (see oem_sim.pair_products)."""
    out = np.empty(ia.shape[0])
    v = np.empty(6)
    w = np.empty(6)
    for n in range(ia.shape[0]):
        a, b = ia[n], ib[n]
        ka, kb = row_sample[a], row_sample[b]
        for i in range(6):
            s = 0.0
            for j in range(6):
                s += Sig[ka, i, j] * h[a, j]
            v[i] = s
        for k in range(ka, kb):
            for i in range(6):
                s = 0.0
                for j in range(6):
                    s += Phis[k, i, j] * v[j]
                w[i] = s
            for i in range(6):
                v[i] = w[i]
        s = 0.0
        for i in range(6):
            s += h[b, i] * v[i]
        out[n] = s
    return out


@njit
def _accumulate(out, K, q):
    p = K.shape[0]
    for a in range(p):
        for b in range(a, p):
            s = 0.0
            for j in range(6):
                s += K[a, j] * q[j] * K[b, j]
            out[a, b] += s
            if b != a:
                out[b, a] += s


@njit
def _without_earth(raw, z, psi, n, d, out):
    """out <- the IMU sample raw with the Earth's rotation taken out at the state z and
    heading psi, times 1 + the input scale errors of z (models/earth.py: imu_without_earth
    of earth_rate_body with the scale); n, d: the Earth rate's north and down components
    (rad/s)."""
    cps, sps = math.cos(psi), math.sin(psi)
    cth, sth = math.cos(z[3]), math.sin(z[3])
    cph, sph = math.cos(z[4]), math.sin(z[4])
    wx = cth * cps * n - sth * d
    wy = (sph * sth * cps - cph * sps) * n + sph * cth * d
    wz = (cph * sth * cps + sph * sps) * n + cph * cth * d
    # as the sensor measures them: times (1 + its scale error), z[12:18]
    out[0] = raw[0] - (1.0 + z[12]) * 2.0 * (wy * z[2] - wz * z[1])
    out[1] = raw[1] - (1.0 + z[13]) * 2.0 * (wz * z[0] - wx * z[2])
    out[2] = raw[2] - (1.0 + z[14]) * 2.0 * (wx * z[1] - wy * z[0])
    out[3] = raw[3] - (1.0 + z[15]) * wx
    out[4] = raw[4] - (1.0 + z[16]) * wy
    out[5] = raw[5] - (1.0 + z[17]) * wz


@njit
def simulate_kernel(x0, errors, t_imu, imu, g, t_stamps, sens, all_sens, latitude, psi):
    """One segment's simulation (see oem_sim.simulate_numpy): X (N, 6) at the IMU samples,
    Xm (M, 6) at the measurement stamps, Sm (M, 6, 18) and Sa (N, 6, 18) sensitivities
    (empty unless asked), U (N, 6) the inputs as used (the samples less the Earth's
    rotation when ``latitude`` (deg) is finite, with the headings psi (N,) rad)."""
    n = t_imu.shape[0]
    m = t_stamps.shape[0]
    X = np.empty((n, 6))
    Xm = np.empty((m, 6))
    Sm = np.zeros((m if sens else 0, 6, N_SENS))
    Sa = np.zeros((n if all_sens else 0, 6, N_SENS))
    z = np.empty(6 + errors.shape[0])
    for i in range(6):
        z[i] = x0[i]
    for i in range(errors.shape[0]):
        z[6 + i] = errors[i]
    S = np.zeros((6, N_SENS))
    Sn = np.zeros((6, N_SENS))
    for i in range(6):
        S[i, i] = 1.0
    need = sens or all_sens
    u = np.empty(6)
    U = np.empty((n, 6))
    earth = math.isfinite(latitude)
    lat = math.radians(latitude) if earth else 0.0
    en, ed = OMEGA_EARTH * math.cos(lat), -OMEGA_EARTH * math.sin(lat)
    if n > 0:
        if earth:
            _without_earth(imu[0], z, psi[0], en, ed, U[0])
        else:
            U[0] = imu[0]
    j = 0
    for k in range(n):
        for i in range(6):
            X[k, i] = z[i]
        if k + 1 < n:  # sample k+1 corrected at the state at sample k (the filter's rule)
            if earth:
                _without_earth(imu[k + 1], z, psi[k + 1], en, ed, U[k + 1])
            else:
                U[k + 1] = imu[k + 1]
        if all_sens:
            Sa[k] = S
        tk = t_imu[k]
        nxt = k + 1 < n
        while j < m and (t_stamps[j] == tk or (nxt and t_stamps[j] < t_imu[k + 1])):
            tm = t_stamps[j]
            if tm == tk:
                for i in range(6):
                    Xm[j, i] = z[i]
                if sens:
                    Sm[j] = S
            else:  # a partial step to the stamp, the input interpolated at its middle
                w = (0.5 * (tk + tm) - tk) / (t_imu[k + 1] - tk)
                for i in range(6):
                    u[i] = U[k, i] + w * (U[k + 1, i] - U[k, i])
                xp, Phi, Bn, Bs, _ = _discretize(z, u, tm - tk, g)
                for i in range(6):
                    Xm[j, i] = xp[i]
                if sens:
                    _sens_step(S, Phi, Bn, Bs, Sn)
                    Sm[j] = Sn
            j += 1
        if nxt:
            for i in range(6):
                u[i] = 0.5 * (U[k, i] + U[k + 1, i])
            x_next, Phi, Bn, Bs, _ = _discretize(z, u, t_imu[k + 1] - tk, g)
            if need:
                _sens_step(S, Phi, Bn, Bs, Sn)
                S, Sn = Sn, S
            for i in range(6):
                z[i] = x_next[i]
    return X, Xm, Sm, Sa, U


@njit
def rows_kernel(Xm, Sm, errors, stamp, channel, y, jac, bias0, vane0, static0):
    """Residuals y - y_model (angles wrapped) of scalar measurements (stamp index, output
    channel), their Jacobian rows (R, 27) over (x0, all 21 errors) and d y_model / d x
    at the stamp (R, 6) when ``jac``."""
    r = stamp.shape[0]
    ne = errors.shape[0]
    res = np.empty(r)
    J = np.zeros((r if jac else 0, 6 + ne))
    Hx = np.zeros((r if jac else 0, 6))
    z = np.empty(6 + ne)
    for i in range(ne):
        z[6 + i] = errors[i]
    ch = np.empty(1, np.int64)
    for k in range(r):
        s = stamp[k]
        for i in range(6):
            z[i] = Xm[s, i]
        ch[0] = channel[k]
        yp, H = outputs_kernel(z, ch, bias0, vane0, static0)
        e = y[k] - yp[0]
        if ch[0] >= 2 and (e > math.pi or e <= -math.pi):
            e = e - 2.0 * math.pi * math.ceil((e - math.pi) / (2.0 * math.pi))
        res[k] = e
        if jac:
            for i in range(6):
                Hx[k, i] = H[0, i]
            for c in range(N_SENS):
                acc = 0.0
                for i in range(6):
                    acc += H[0, i] * Sm[s, i, c]
                J[k, c] = acc + (H[0, c] if c >= 6 else 0.0)
            for c in range(N_SENS, 6 + ne):
                J[k, c] = H[0, c]
    return res, J, Hx
