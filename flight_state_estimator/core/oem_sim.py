"""The output-error fit's simulation: states, outputs and their sensitivities in one pass.

One segment (maneuver) is integrated from its initial state x0 with the instrument errors
fixed, exactly as the filter propagates (:meth:`AircraftModel.propagate`): RK4 of eq. 19
between IMU samples with the input held at the mean of the two samples that bound the
step; a measurement stamped between two samples is reached by a partial step from the
earlier one with the input interpolated at the middle of that partial step (the filter's
rule). The sensitivities follow from the variational equations with the discrete
transition the model already computes, A = [[Phi, G], [0, I]]:

    S_{k+1} = Phi_k S_k + [0 | G_k],     S_0 = [I | 0],

S = d x / d (x0, input biases, input scales) (6 x 18); the output errors do not move the
states. Output sensitivities: H (AircraftOutputs.predict, 27 columns) as
dy/d(x0, errors) = H_x S + H_errors.

With ``latitude`` given, the Earth's rotation is taken out of every IMU sample inside the
simulation as the filter takes it out (models/earth.py): sample k+1 at the simulated
attitude and velocity of sample k (the filter's state before the step) and the heading
held from the attitude input; as the sensors measure it, times (1 + their scale errors),
as the filter does too (leaving scale * Earth rate in the rates, 1.5e-6 rad/s at a 2 %
scale error, is a third of a batch sigma of bias_p on a 60 s flight; the Monte Carlo's
ANEES showed it, eval/oem_study.py). The sensitivities leave the
correction's own dependence on the state and the scales out (a change of 1 rad in
attitude moves it by the Earth rate, 7.3e-5 rad/s: a relative 1e-4 of the input's
sensitivities); the cost is evaluated with it exactly.

The IMU's own noise is process noise to this model: :func:`input_noise` propagates it to
the estimate with the adjoint of the same transitions (lambda_k = lambda_{k+1} Phi_k +
A_k, backwards), so that its share of the estimate's covariance can be reported;
:func:`process_noise` does the same for white noise on the state derivatives
(unmodelled dynamics, turbulence: the filters' ``process_noise.*``), and
:func:`state_covariances`, :func:`process_cross` and :func:`pair_products` give the
moments that predict the residuals' lag-1 autocovariance under it (core/oem_level.py).

:func:`simulate` and :func:`residual_rows` use the compiled kernels
(models/_oem_jit.py) when numba is there, :func:`simulate_numpy` and
:func:`residual_rows_numpy` otherwise; the tests keep them equal.
"""

from __future__ import annotations

import math

import numpy as np

from . import jit
from .models.aircraft import AircraftModel, AircraftOutputs
from .models.earth import earth_rate_body, imu_without_earth
from .names import N_ERROR, N_INPUT, N_STATE, OUTPUT_BIAS0, STATIC_ALPHA0, VANE_SCALE0

N_SENS = N_STATE + 2 * N_INPUT
"""Columns of the state sensitivities: x0, then the 6 input biases and the 6 input scales."""
N_ROW = N_STATE + N_ERROR
"""Columns of a residual's Jacobian row: x0 (6), then all 21 errors in ERROR_NAMES order."""

if jit.HAVE_NUMBA:
    from .models import _oem_jit


def simulate(x0: np.ndarray, errors: np.ndarray, t_imu: np.ndarray, imu: np.ndarray, g: float,
             t_stamps: np.ndarray, sens: bool = True, all_sens: bool = False,
             latitude: float = math.nan, psi: np.ndarray | None = None,
             use_jit: bool | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Simulate one segment: (X (N, 6) at the IMU stamps t_imu (N,), Xm (M, 6) at the sorted
    measurement stamps t_stamps (M,) within [t_imu[0], t_imu[-1]], Sm (M, 6, 18) their
    sensitivities if ``sens``, Sa (N, 6, 18) at the IMU stamps if ``all_sens`` (empty
    arrays otherwise), U (N, 6) the inputs as used). ``imu``: measured FRD samples (N, 6);
    ``errors``: the 21 errors. With a finite ``latitude`` (deg) the Earth's rotation is
    taken out of every sample (models/earth.py, times 1 + the input scale errors): sample
    k+1 at the simulated state of sample k (sample 0 at x0) and the heading psi[k+1]
    (rad, (N,))."""
    n = np.asarray(t_imu).size
    earth = math.isfinite(latitude)
    if earth and (psi is None or np.asarray(psi).size != n):
        raise ValueError("simulate: a latitude needs a heading per IMU sample")
    args = (np.ascontiguousarray(x0, float), np.ascontiguousarray(errors, float),
            np.ascontiguousarray(t_imu, float), np.ascontiguousarray(imu, float), float(g),
            np.ascontiguousarray(t_stamps, float), bool(sens), bool(all_sens),
            float(latitude), np.ascontiguousarray(psi if earth else np.zeros(0), float))
    if jit.enabled() if use_jit is None else use_jit:
        return _oem_jit.simulate_kernel(*args)
    return simulate_numpy(*args)


def simulate_numpy(x0: np.ndarray, errors: np.ndarray, t_imu: np.ndarray, imu: np.ndarray,
                   g: float, t_stamps: np.ndarray, sens: bool, all_sens: bool,
                   latitude: float, psi: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The numpy reference of :func:`simulate` (AircraftModel.propagate_numpy per step,
    earth.imu_without_earth per sample)."""
    model = AircraftModel(g, np.zeros(N_INPUT))
    n, m = t_imu.size, t_stamps.size
    X, Xm = np.empty((n, N_STATE)), np.empty((m, N_STATE))
    Sm = np.zeros((m if sens else 0, N_STATE, N_SENS))
    Sa = np.zeros((n if all_sens else 0, N_STATE, N_SENS))
    z = np.concatenate([x0, errors])
    S = np.zeros((N_STATE, N_SENS))
    S[:, :N_STATE] = np.eye(N_STATE)
    earth = math.isfinite(latitude)

    def used(j: int, x: np.ndarray) -> np.ndarray:
        """Sample j as the model takes it, the Earth's rotation out at the state x."""
        if not earth:
            return imu[j]
        return imu_without_earth(imu[j], earth_rate_body(latitude, psi[j], x[3], x[4]),
                                 x[0:3], x[N_STATE + N_INPUT : N_STATE + 2 * N_INPUT])

    def step(z: np.ndarray, S: np.ndarray, u: np.ndarray, dt: float) -> tuple[np.ndarray, ...]:
        z1, A, _, _ = model.propagate_numpy(z, u, dt)
        S1 = A[:N_STATE, :N_STATE] @ S
        S1[:, N_STATE:] += A[:N_STATE, N_STATE:N_SENS]
        return z1, S1

    U = np.empty((n, N_INPUT))
    if n:
        U[0] = used(0, z)
    j = 0
    for k in range(n):
        X[k] = z[:N_STATE]
        if all_sens:
            Sa[k] = S
        tk = t_imu[k]
        nxt = k + 1 < n
        if nxt:  # sample k+1 corrected at the state at sample k (the filter's rule)
            U[k + 1] = used(k + 1, z)
        while j < m and (t_stamps[j] == tk or (nxt and t_stamps[j] < t_imu[k + 1])):
            tm = t_stamps[j]
            if tm == tk:
                Xm[j] = z[:N_STATE]
                if sens:
                    Sm[j] = S
            else:
                w = (0.5 * (tk + tm) - tk) / (t_imu[k + 1] - tk)
                zp, Sp = step(z, S, U[k] + w * (U[k + 1] - U[k]), tm - tk)
                Xm[j] = zp[:N_STATE]
                if sens:
                    Sm[j] = Sp
            j += 1
        if nxt:
            z, S = step(z, S, 0.5 * (U[k] + U[k + 1]), t_imu[k + 1] - tk)
    return X, Xm, Sm, Sa, U


def transitions(x0: np.ndarray, errors: np.ndarray, t_imu: np.ndarray, imu: np.ndarray,
                g: float, use_jit: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Phi (N-1, 6, 6) and Bn (N-1, 6, 6), d x_{k+1} / d (x_k, input noise), of every IMU
    step of the simulation from x0 with the errors (AircraftModel.propagate's A)."""
    args = (np.ascontiguousarray(x0, float), np.ascontiguousarray(errors, float),
            np.ascontiguousarray(t_imu, float), np.ascontiguousarray(imu, float), float(g))
    if jit.enabled() if use_jit is None else use_jit:
        return _oem_jit.transitions_kernel(*args)
    model = AircraftModel(g, np.zeros(N_INPUT))
    n = t_imu.size
    Phis, Bns = np.empty((max(n - 1, 0), 6, 6)), np.empty((max(n - 1, 0), 6, 6))
    z = np.concatenate([x0, errors])
    for k in range(n - 1):
        z, A, _, _ = model.propagate_numpy(z, 0.5 * (imu[k] + imu[k + 1]), t_imu[k + 1] - t_imu[k])
        Phis[k], Bns[k] = A[:N_STATE, :N_STATE], A[:N_STATE, N_STATE : N_STATE + N_INPUT]
    return Phis, Bns


def input_noise(A: np.ndarray, Phis: np.ndarray, Bns: np.ndarray, q: np.ndarray,
                use_jit: bool | None = None) -> np.ndarray:
    """Cov(sum_k A_k dx_k) (P, P) when the IMU samples carry white noise of variances q (6,):
    A (N, P, 6) weights the state deviations dx_k at the IMU samples; step k's input is
    the mean of samples k and k+1, so sample j's noise enters steps j-1 and j."""
    args = (np.ascontiguousarray(A, float), np.ascontiguousarray(Phis, float),
            np.ascontiguousarray(Bns, float), np.ascontiguousarray(q, float))
    if jit.enabled() if use_jit is None else use_jit:
        return _oem_jit.input_noise_kernel(*args)
    return input_noise_numpy(*args)


def input_noise_numpy(A: np.ndarray, Phis: np.ndarray, Bns: np.ndarray, q: np.ndarray
                      ) -> np.ndarray:
    """The numpy reference of :func:`input_noise`: G_k = lambda_{k+1} Bn_k, the sample
    weights K_j = (G_{j-1} + G_j) / 2, sum_j K_j diag(q) K_j'."""
    n = A.shape[0]
    lam = A[n - 1].copy()
    G = np.zeros((n + 1, A.shape[1], N_INPUT))  # G[k + 1] = G_k; G[0] = G[n] = 0
    for k in range(n - 2, -1, -1):
        G[k + 1] = lam @ Bns[k]
        lam = A[k] + lam @ Phis[k]
    K = 0.5 * (G[:-1] + G[1:])
    return np.einsum("jai,i,jbi->ab", K, q, K)


def process_noise(A: np.ndarray, Phis: np.ndarray, qd: np.ndarray,
                  use_jit: bool | None = None) -> np.ndarray:
    """Cov(sum_k A_k dx_k) (P, P) when the states carry white process noise:
    dx_{k+1} = Phi_k dx_k + w_k, dx_0 = 0, Cov w_k = diag(qd[k]) (qd (N-1, 6): the
    variances of step k, density^2 * dt). A (N, P, 6) weights the state deviations at the
    IMU samples; by the adjoint, sum_k A_k dx_k = sum_k Lambda_{k+1} w_k with
    Lambda_k = A_k + Lambda_{k+1} Phi_k, Lambda_{N-1} = A_{N-1}."""
    args = (np.ascontiguousarray(A, float), np.ascontiguousarray(Phis, float),
            np.ascontiguousarray(qd, float))
    if jit.enabled() if use_jit is None else use_jit:
        return _oem_jit.process_noise_kernel(*args)
    return process_noise_numpy(*args)


def process_noise_numpy(A: np.ndarray, Phis: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """The numpy reference of :func:`process_noise`: sum_k Lambda_{k+1} diag(qd_k)
    Lambda_{k+1}'."""
    n = A.shape[0]
    out = np.zeros((A.shape[1], A.shape[1]))
    if n == 0:
        return out
    lam = A[n - 1].copy()
    for k in range(n - 2, -1, -1):
        out += (lam * qd[k]) @ lam.T
        lam = A[k] + lam @ Phis[k]
    return 0.5 * (out + out.T)


def state_covariances(Phis: np.ndarray, qd: np.ndarray, use_jit: bool | None = None
                      ) -> np.ndarray:
    """Sigma_k = Cov(dx_k) (N, 6, 6) of the process noise's deviations (see
    :func:`process_noise`): Sigma_0 = 0, Sigma_{k+1} = Phi_k Sigma_k Phi_k' + diag(qd_k)."""
    args = (np.ascontiguousarray(Phis, float), np.ascontiguousarray(qd, float))
    if jit.enabled() if use_jit is None else use_jit:
        return _oem_jit.state_covariances_kernel(*args)
    out = np.zeros((qd.shape[0] + 1, N_STATE, N_STATE))
    for k in range(qd.shape[0]):
        out[k + 1] = Phis[k] @ out[k] @ Phis[k].T + np.diag(qd[k])
    return out


def process_cross(A: np.ndarray, Phis: np.ndarray, Sig: np.ndarray, h: np.ndarray,
                  row_sample: np.ndarray, use_jit: bool | None = None) -> np.ndarray:
    """Xi (R, P): per row i, E[s dx_{k_i}'] h_i' with s = sum_m A_m dx_m (the process
    noise's deviations; row i read at IMU sample k_i = row_sample[i] with output
    sensitivities h (R, 6)). E[s dx_k'] = Lambda_k Sigma_k + Y_k: the later samples by
    the adjoint (Lambda_k = A_k + Lambda_{k+1} Phi_k), the earlier ones forwards
    (Y_0 = 0, Y_{k+1} = (Y_k + A_k Sigma_k) Phi_k')."""
    order = np.argsort(row_sample, kind="stable")
    ptr = np.searchsorted(row_sample[order], np.arange(A.shape[0] + 1))
    args = (np.ascontiguousarray(A, float), np.ascontiguousarray(Phis, float),
            np.ascontiguousarray(Sig, float), np.ascontiguousarray(h, float),
            np.ascontiguousarray(ptr, np.int64), np.ascontiguousarray(order, np.int64))
    if jit.enabled() if use_jit is None else use_jit:
        return _oem_jit.process_cross_kernel(*args)
    return process_cross_numpy(*args)


def process_cross_numpy(A: np.ndarray, Phis: np.ndarray, Sig: np.ndarray, h: np.ndarray,
                        ptr: np.ndarray, order: np.ndarray) -> np.ndarray:
    """The numpy reference of :func:`process_cross` (rows order[ptr[k]:ptr[k+1]] at
    sample k)."""
    n, p = A.shape[0], A.shape[1]
    Xi = np.zeros((h.shape[0], p))
    Y = np.zeros((p, N_STATE))
    for k in range(n):
        rows = order[ptr[k] : ptr[k + 1]]
        Xi[rows] += h[rows] @ Y.T
        if k + 1 < n:
            Y = (Y + A[k] @ Sig[k]) @ Phis[k].T
    if n == 0:
        return Xi
    lam = A[n - 1].copy()
    for k in range(n - 1, -1, -1):
        rows = order[ptr[k] : ptr[k + 1]]
        Xi[rows] += h[rows] @ (lam @ Sig[k]).T
        if k:
            lam = A[k - 1] + lam @ Phis[k - 1]
    return Xi


def pair_products(Phis: np.ndarray, Sig: np.ndarray, h: np.ndarray, ia: np.ndarray,
                  ib: np.ndarray, row_sample: np.ndarray, use_jit: bool | None = None
                  ) -> np.ndarray:
    """E[(h_a dx_{k_a}) (h_b dx_{k_b})] (pairs,) for row pairs (ia, ib) with
    k_a <= k_b: h_b Phi(k_b, k_a) Sigma_{k_a} h_a'."""
    args = (np.ascontiguousarray(Phis, float), np.ascontiguousarray(Sig, float),
            np.ascontiguousarray(h, float), np.ascontiguousarray(ia, np.int64),
            np.ascontiguousarray(ib, np.int64), np.ascontiguousarray(row_sample, np.int64))
    if jit.enabled() if use_jit is None else use_jit:
        return _oem_jit.pair_products_kernel(*args)
    out = np.empty(ia.size)
    for n, (a, b) in enumerate(zip(ia.tolist(), ib.tolist(), strict=True)):
        v = Sig[row_sample[a]] @ h[a]
        for j in range(row_sample[a], row_sample[b]):
            v = Phis[j] @ v
        out[n] = h[b] @ v
    return out


def residual_rows(Xm: np.ndarray, Sm: np.ndarray, errors: np.ndarray, stamp: np.ndarray,
                  channel: np.ndarray, y: np.ndarray, jac: bool = True,
                  use_jit: bool | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Residuals y - y_model (R,) of scalar measurements at stamp indices ``stamp`` into
    Xm, output channels ``channel``, angles wrapped; with ``jac`` their Jacobian rows
    (R, 27) over (x0, the 21 errors) and d y_model / d x at the stamp (R, 6), else empty
    arrays."""
    args = (np.ascontiguousarray(Xm, float), np.ascontiguousarray(Sm, float),
            np.ascontiguousarray(errors, float), np.ascontiguousarray(stamp, np.int64),
            np.ascontiguousarray(channel, np.int64), np.ascontiguousarray(y, float), bool(jac))
    if jit.enabled() if use_jit is None else use_jit:
        return _oem_jit.rows_kernel(*args, OUTPUT_BIAS0, VANE_SCALE0, STATIC_ALPHA0)
    return residual_rows_numpy(*args)


def residual_rows_numpy(Xm: np.ndarray, Sm: np.ndarray, errors: np.ndarray, stamp: np.ndarray,
                        channel: np.ndarray, y: np.ndarray, jac: bool
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The numpy reference of :func:`residual_rows` (AircraftOutputs.predict_numpy)."""
    out = AircraftOutputs()
    res = np.empty(stamp.size)
    J = np.zeros((stamp.size if jac else 0, N_ROW))
    Hx = np.zeros((stamp.size if jac else 0, N_STATE))
    for k, (s, c) in enumerate(zip(stamp.tolist(), channel.tolist(), strict=True)):
        ch = np.array([c])
        yp, H = out.predict_numpy(np.concatenate([Xm[s], errors]), ch)
        res[k] = out.residual(y[k : k + 1], yp, ch)[0]
        if jac:
            Hx[k] = H[0, :N_STATE]
            J[k, :N_SENS] = H[0, :N_STATE] @ Sm[s]
            J[k, N_STATE:] += H[0, N_STATE:]
    return res, J, Hx
