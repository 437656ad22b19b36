"""The batch output-error method: a maximum-likelihood fit of the instrument errors and of
each maneuver's initial state to the whole record (several segments jointly).

Parameters: the initial motion state x0 = (u, v, w, theta, phi, h) of every segment at its
first IMU sample, and every error with ``estimate.<name>`` true (the others stay at
``initial.<name>``). Model: the filter's, simulated without measurement updates
(:mod:`.oem_sim`), the measurements corrected for the installation as the filter does it
(:mod:`.oem_data`). Cost (R the diagonal measurement noise covariance, per output channel)::

    J = 1/2 sum_i r_i^2 / R_ch(i) + 1/2 sum_e ((e - initial.e) / prior_sigma.e)^2

minimized by relaxation Gauss-Newton (Maine and Iliff): R from the residuals, then a
Gauss-Newton step with R held, with a backtracking line search and Levenberg-Marquardt
damping when that fails; until every step is below ``oem.tolerance`` of its Cramer-Rao
sigma or ``oem.max_iterations``. The prior keeps an error the data cannot see at its prior
sigma. The start matters: from the filter's result it converges in 4-13 iterations; from
the prior mean with prior-size gyro biases (the attitude off by tenths of a radian after
30 s) it can creep along a curved valley and stop short.

Sigmas: the Cramer-Rao bound M^-1, M = sum J' R^-1 J + P^-1, and the Morelli-Klein
coloured-residual bound (SIDPAC ``m_colores``) M^-1 (B + P^-1) M^-1 with
B = sum_ij J_i' R^-1 Rvv(i - j) R^-1 J_j over all lags, Rvv the residuals' sample
auto- and cross-correlations within a segment (channels of kinds with the same stamps
correlated with each other, other pairs taken as uncorrelated); computed by FFT as
B = 1/n sum_m w(m) w(m)', w(m) = sum_i J_i' R^-1 v(i + m). It covers residuals coloured
by model error, which the Cramer-Rao bound does not; on white residuals the all-lag
estimate comes out below the Cramer-Rao bound (about 15 % on the diagonal, far more in the
directions where the sensitivities vary slowly; the scatter is the Cramer-Rao bound's,
eval/oem_study.py), so it is floored there (:func:`floored_covariance`).

Neither bound sees process noise in full: the model takes the IMU samples as exact and
the dynamics as perfect, so the IMU's noise and unmodelled dynamics (turbulence) move the
true states away from the simulated ones, and the part of that motion the estimates take
up is projected out of the residuals. With the states' response dx to the noise, the
estimate moves by M^-1 sum_m a_m dx_m (a_m = sum J' R^-1 h over the rows at stamp m), and
the share of the covariance is M^-1 Cov(sum_m a_m dx_m) M^-1, by the adjoint of the
transitions (oem_sim.input_noise, oem_sim.process_noise):

- the IMU noise's at the configured ``noise.ax`` ... ``noise.r`` (``cov_imu``): in the
  product's covariance in full (for a linearized fit the estimate's error is
  M^-1 J'W (v + S_u n), so its covariance is Cramer-Rao + this share); 0 when the
  noise.* of the IMU are 0; the verdict notes when it dominates;
- white noise on the state derivatives at ``process_noise.*`` (``cov_process``; the
  filters' Q: variance density^2 dt per IMU step, their Gamma = I + F dt / 2 taken as I).
  That setting is an allowance, not a measurement: the share enters scaled by the
  model-error level k >= 0 measured from the residuals' lag-1 autocovariance
  (core/oem_level.py; 0 unless significant).

The product's covariance is the smallest above both the coloured bound and
Cramer-Rao + cov_imu + k cov_process (:func:`floored_covariance`); with k = 0 and the
IMU's noise.* 0 it is the coloured bound floored at the Cramer-Rao one, to the bit.
cov_cr stays the plain bound.

:func:`information` / :func:`posterior_crb` give the fit's information and its posterior
Cramer-Rao bound at given (true) parameters, for the Monte Carlo (sim/oem_study.py).

One module of about 600 lines: the cost, the normal equations, the line search, the
coloured bound and the noise shares all work on the same parameter bookkeeping
(``_Problem``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import oem_level
from .names import (
    ERROR_NAMES,
    INPUT_NAMES,
    N_AUG,
    N_ERROR,
    N_INPUT,
    N_OUTPUT,
    N_STATE,
    STATE_NAMES,
)
from .oem_data import MEAS_KINDS, Installation, Prepared, Segment
from .oem_level import ModelError
from .oem_sim import N_SENS, input_noise, process_noise, residual_rows, simulate, transitions

LINE_SEARCH_STEPS = 8
"""Step halvings tried before Levenberg-Marquardt damping."""
LM_LAMBDAS = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0)
"""Damping (relative to the scaled information's unit diagonal) tried in turn."""
MIN_PREDICTED_DECREASE = 1e-3
"""When no step lowers the cost: converged if Gauss-Newton predicted less than this."""


@dataclass
class OemOptions:
    """The fit's settings (``oem.*`` parameters)."""

    max_iterations: int = 30
    tolerance: float = 0.01
    """Converged when every step is below this fraction of its Cramer-Rao sigma."""


@dataclass
class OemFit:
    """The result of :func:`fit`. Vectors over ``names`` (segment initial states, then the
    estimated errors) unless said otherwise; ``errors``/``sigma_errors`` over all 21
    ERROR_NAMES (a fixed error has sigma 0)."""

    names: list[str]
    theta: np.ndarray
    cov: np.ndarray
    """The product's covariance: the smallest above both the coloured-residual one and
    cov_cr + cov_imu + k cov_process (k = model_error.level; :func:`floored_covariance`)."""
    cov_cr: np.ndarray
    """The Cramer-Rao covariance (the plain bound)."""
    cov_coloured: np.ndarray
    """The coloured-residual (Morelli-Klein) covariance as computed."""
    cov_imu: np.ndarray
    """The share of the IMU noise (configured noise.ax..r), which the model takes as
    exact: not in the bounds above; cov holds it in full."""
    cov_process: np.ndarray
    """The share of white noise on the state derivatives at process_noise.* as
    configured (k = 1, unscaled); cov holds k times it."""
    model_error: ModelError
    """The model-error level k measured from the residuals (core/oem_level.py)."""
    errors: np.ndarray
    free: np.ndarray
    """Indices (into ERROR_NAMES) of the estimated errors."""
    segments: list[Prepared]
    x0: np.ndarray
    """(S, 6) initial states."""
    R: np.ndarray
    """(6,) noise variance per output channel from the residuals (nan: no data)."""
    n_channel: np.ndarray
    rms: np.ndarray
    lag1: np.ndarray
    """(6,) residual lag-1 autocorrelation per channel (within segments)."""
    iterations: int
    converged: bool
    step_ratio: float
    """The last step's largest |step| / Cramer-Rao sigma."""
    cost: list[float]
    """The ML cost (R at its estimate, constants dropped) after each iteration."""
    residuals: list[np.ndarray] = field(default_factory=list)
    """Per segment: the residual of every row (Prepared.stamp/channel order)."""
    measured: list[np.ndarray] = field(default_factory=list)
    """Per segment: the corrected measurement of every row."""
    states: list[np.ndarray] = field(default_factory=list)
    """Per segment: the simulated states (N, 6) at the IMU samples."""
    seconds: float = 0.0
    g: float = 9.80665

    @property
    def sigma(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.cov), 0.0))

    @property
    def sigma_cr(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.cov_cr), 0.0))

    @property
    def sigma_coloured(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.cov_coloured), 0.0))

    def error_sigmas(self, which: str = "product") -> np.ndarray:
        """(21,) sigma of each error (0 for a fixed one): ``product`` (the fit's),
        ``coloured`` (Morelli-Klein as computed), ``cramer_rao``, ``imu_noise`` (the
        IMU noise's share, in the product's) or ``process_noise`` (the process-noise
        share in the product's, at k * process_noise.*)."""
        if which == "process_noise":
            k = self.model_error.level
            sig = np.sqrt(np.maximum(k * np.diag(self.cov_process), 0.0))
        else:
            sig = {"product": self.sigma, "coloured": self.sigma_coloured,
                   "cramer_rao": self.sigma_cr,
                   "imu_noise": np.sqrt(np.maximum(np.diag(self.cov_imu), 0.0))}[which]
        out = np.zeros(N_ERROR)
        out[self.free] = sig[N_STATE * len(self.segments) :]
        return out

    def jacobian_to_z(self, s: int, S: np.ndarray) -> np.ndarray:
        """d z / d theta (K, 27, P) of segment s from state sensitivities S (K, 6, 18)."""
        n0, P = N_STATE * len(self.segments), self.theta.size
        D = np.zeros((S.shape[0], N_AUG, P))
        D[:, :N_STATE, N_STATE * s : N_STATE * (s + 1)] = S[:, :, :N_STATE]
        for j, e in enumerate(self.free.tolist()):
            if e < 2 * N_INPUT:
                D[:, :N_STATE, n0 + j] = S[:, :, N_STATE + e]
            D[:, N_STATE + e, n0 + j] = 1.0
        return D

    def history(self, s: int, chunk: int = 4096
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Segment s at its IMU samples: z (N, 27), its variance (N, 27) from the
        sensitivities and the coloured covariance, and the sensitivities Sa (N, 6, 18)
        (one more simulation)."""
        prep = self.segments[s]
        _, _, _, Sa, _ = simulate(self.x0[s], self.errors, prep.t_imu, prep.imu, self.g,
                                  prep.stamps[:0], sens=False, all_sens=True,
                                  latitude=prep.latitude, psi=prep.psi)
        n = Sa.shape[0]
        z = np.empty((n, N_AUG))
        z[:, :N_STATE] = self.states[s]
        z[:, N_STATE:] = self.errors
        var = np.empty((n, N_AUG))
        for a in range(0, n, chunk):
            D = self.jacobian_to_z(s, Sa[a : a + chunk])
            var[a : a + chunk] = np.sum((D @ self.cov) * D, axis=2)
        return z, var, Sa

    def covariance_at(self, s: int, S: np.ndarray, cr: bool = False) -> np.ndarray:
        """Covariance (K, 27, 27) of z at states of segment s with sensitivities S
        (K, 6, 18): coloured, or Cramer-Rao."""
        D = self.jacobian_to_z(s, S)
        return (D @ (self.cov_cr if cr else self.cov)) @ np.swapaxes(D, 1, 2)


def parameter_names(segments: list[Segment], free: np.ndarray) -> list[str]:
    """``<segment>.<state>0`` for every segment, then the estimated errors."""
    names = []
    for i, seg in enumerate(segments):
        tag = seg.name or f"segment{i + 1}"
        names += [f"{tag}.{s}0" for s in STATE_NAMES]
    return names + [ERROR_NAMES[e] for e in free.tolist()]


def fit(segments: list[Segment], params: dict[str, Any], errors0: np.ndarray,
        options: OemOptions | None = None) -> OemFit:
    """Fit the errors with ``estimate.<name>`` true and every segment's x0 (from seg.x0)
    to all segments jointly, starting from the errors ``errors0`` (21,; a fixed error is
    held at ``initial.<name>``). ValueError if no segment has measurements."""
    started = time.perf_counter()
    opt = options or OemOptions()
    inst = Installation.from_params(params)
    preps = [Prepared(s, inst) for s in segments]
    if not any(p.n_rows for p in preps):
        raise ValueError("output-error fit: no measurements inside the IMU spans")
    est = np.array([bool(params["estimate." + n]) for n in ERROR_NAMES])
    mu = np.array([float(params["initial." + n]) for n in ERROR_NAMES])
    prior_sd = np.array([float(params["prior_sigma." + n]) for n in ERROR_NAMES])
    free = np.flatnonzero(est)
    base = np.where(est, np.asarray(errors0, float), mu)
    prob = _Problem(preps, free, base, mu[free], 1.0 / prior_sd[free] ** 2, inst.g)
    theta = np.concatenate([np.asarray(s.x0, float) for s in segments] + [base[free]])
    ev = prob.evaluate(theta, jac=True)
    costs: list[float] = []
    converged, ratio, it = False, math.inf, 0
    while it < opt.max_iterations:
        it += 1
        R = prob.noise(ev)
        M, grad = prob.normal(theta, ev, R)
        step, gain, full = prob.search(theta, ev, R, M, grad)
        sig = np.sqrt(np.maximum(np.diag(_inverse(M)), 1e-300))
        if step is None:  # no decrease found: at the minimum if none was predicted either
            ratio = float(np.max(np.abs(full) / sig))  # the step it could not take
            converged = gain < MIN_PREDICTED_DECREASE
            costs.append(prob.ml_cost(theta, ev))
            break
        ratio = float(np.max(np.abs(step) / sig))
        theta = theta + step
        ev = prob.evaluate(theta, jac=True)
        costs.append(prob.ml_cost(theta, ev))
        if ratio < opt.tolerance:
            converged = True
            break
    R = prob.noise(ev)
    M, _ = prob.normal(theta, ev, R)
    cov_cr = _inverse(M)
    B = prob.coloured_middle(ev, R) + np.diag(prob.prior_info_full())
    cov_mk = cov_cr @ B @ cov_cr
    cov_mk = 0.5 * (cov_mk + cov_mk.T)
    q = np.array([float(params["noise." + n]) for n in INPUT_NAMES]) ** 2
    qp = np.array([float(params["process_noise." + n]) for n in STATE_NAMES]) ** 2
    cov_imu, cov_proc, level = prob.noise_shares(theta, ev, R, cov_cr, q, qp)
    k = level.level
    floor = cov_cr + cov_imu  # + 0 exactly when noise.* are all 0
    cov = floored_covariance(cov_mk, floor if k == 0.0 else floor + k * cov_proc)
    n_seg = len(segments)
    errors = base.copy()
    errors[free] = theta[N_STATE * n_seg :]
    n_ch, rms, lag1 = prob.residual_stats(ev)
    return OemFit(
        names=parameter_names(segments, free), theta=theta, cov=cov, cov_cr=cov_cr,
        cov_coloured=cov_mk, cov_imu=cov_imu, cov_process=cov_proc,
        model_error=level,
        errors=errors, free=free, segments=preps,
        x0=theta[: N_STATE * n_seg].reshape(n_seg, N_STATE), R=R, n_channel=n_ch, rms=rms,
        lag1=lag1, iterations=it, converged=converged, step_ratio=ratio, cost=costs,
        residuals=[e.res for e in ev], measured=[e.y for e in ev],
        states=[e.X for e in ev], seconds=time.perf_counter() - started, g=inst.g,
    )


def information(fit_: OemFit, params: dict[str, Any], theta: np.ndarray, R: np.ndarray
                ) -> np.ndarray:
    """The information of the fit's parameters (``fit_.names``) at ``theta`` with the
    measurement noise variances R (6,; OUTPUT_NAMES order): the Fisher information
    sum J' R^-1 J of the fit's segments, simulated at theta, plus the priors' (P^-1 of
    the estimated errors). At the true parameters and noise its inverse is the posterior
    Cramer-Rao bound of the fit (:func:`posterior_crb`)."""
    prior_sd = np.array([float(params["prior_sigma." + n]) for n in ERROR_NAMES])
    mu = np.array([float(params["initial." + n]) for n in ERROR_NAMES])
    free = fit_.free
    prob = _Problem(fit_.segments, free, fit_.errors.copy(), mu[free],
                    1.0 / prior_sd[free] ** 2, fit_.g)
    ev = prob.evaluate(np.asarray(theta, float), jac=True)
    return prob.normal(np.asarray(theta, float), ev, np.asarray(R, float))[0]


def posterior_crb(fit_: OemFit, params: dict[str, Any], theta: np.ndarray, R: np.ndarray
                  ) -> np.ndarray:
    """The posterior Cramer-Rao bound (P, P) over ``fit_.names``: the inverse of
    :func:`information` at theta (the true parameters) and R (the true noise)."""
    return _inverse(information(fit_, params, theta, R))


@dataclass
class _Eval:
    """One segment evaluated at theta: states, corrected measurements, residuals, J."""

    X: np.ndarray
    y: np.ndarray
    res: np.ndarray
    J: np.ndarray | None
    U: np.ndarray
    """The inputs (N, 6) as the simulation used them (less the Earth's rotation)."""
    h: np.ndarray | None = None
    """d y_model / d x at each row's stamp minus the corrections' own (R, 6)."""


def floored_covariance(cov_coloured: np.ndarray, cov_cr: np.ndarray) -> np.ndarray:
    """The coloured-residual covariance floored at the Cramer-Rao one in every direction:
    the smallest C >= both (Loewner order) of the form Cr^1/2 V max(L, 1) V' Cr^1/2, with
    V L V' the eigendecomposition of Cr^-1/2 C_col Cr^-1/2 (unit-diagonal scaled). The
    all-lag sum can cancel where the sensitivities vary slowly, leaving directions far
    below the Cramer-Rao bound (eigenvalues down to 0.01 of it on white residuals, a
    covariance whose NEES is 4.7 per dof although each sigma is right: eval/oem_study.py);
    flooring only the diagonal kept them."""
    d = np.sqrt(np.maximum(np.diag(cov_cr), 1e-300))
    dd = np.outer(d, d)
    s, U = np.linalg.eigh(0.5 * (cov_cr + cov_cr.T) / dd)
    keep = s > 1e-12 * max(float(s.max()), 1e-300)
    half = (U[:, keep] * np.sqrt(s[keep])) @ U[:, keep].T  # Cr^1/2 (scaled)
    half_pinv = (U[:, keep] / np.sqrt(s[keep])) @ U[:, keep].T
    lam, V = np.linalg.eigh(half_pinv @ (cov_coloured / dd) @ half_pinv)
    W = half @ V
    out = (W * np.maximum(lam, 1.0)) @ W.T * dd
    return 0.5 * (out + out.T)


def _inverse(M: np.ndarray) -> np.ndarray:
    """Inverse of a symmetric positive (semi)definite matrix, scaled to a unit diagonal."""
    d = np.sqrt(np.maximum(np.diag(M), 1e-300))
    inv = np.linalg.pinv(M / np.outer(d, d), hermitian=True) / np.outer(d, d)
    return 0.5 * (inv + inv.T)


class _Problem:
    """Parameter bookkeeping and the cost's pieces over all segments."""

    def __init__(self, preps: list[Prepared], free: np.ndarray, base: np.ndarray,
                 mu: np.ndarray, prior_info: np.ndarray, g: float) -> None:
        self.preps, self.free, self.base = preps, free, base
        self.mu, self.prior_info, self.g = mu, prior_info, g
        self.n0 = N_STATE * len(preps)
        self.P = self.n0 + free.size

    def errors(self, theta: np.ndarray) -> np.ndarray:
        e = self.base.copy()
        e[self.free] = theta[self.n0 :]
        return e

    def prior_info_full(self) -> np.ndarray:
        out = np.zeros(self.P)
        out[self.n0 :] = self.prior_info
        return out

    def evaluate(self, theta: np.ndarray, jac: bool) -> list[_Eval]:
        """Simulate every segment at theta: residuals and (with ``jac``) J (R, P)."""
        e = self.errors(theta)
        cols = np.r_[np.arange(N_STATE), N_STATE + self.free]
        out = []
        for s, prep in enumerate(self.preps):
            x0 = theta[N_STATE * s : N_STATE * (s + 1)]
            X, Xm, Sm, _, U = simulate(x0, e, prep.t_imu, prep.imu, self.g, prep.stamps,
                                       sens=jac, latitude=prep.latitude, psi=prep.psi)
            imu_at = prep.inputs_at(U)
            y = prep.measurements(Xm, e, imu_at)
            res, rows, h = residual_rows(Xm, Sm, e, prep.stamp, prep.channel, y, jac)
            J = None
            if jac and prep.state_dependent:  # the corrections move with theta too
                Dx, De = prep.correction_jacobian(Xm, e, y, imu_at)
                rows[:, :N_SENS] -= np.einsum("ri,ric->rc", Dx, Sm[prep.stamp])
                rows[:, N_STATE:] -= De
                h = h - Dx
            if jac:
                J = np.zeros((res.size, self.P))
                sub = rows[:, cols]
                J[:, N_STATE * s : N_STATE * (s + 1)] = sub[:, :N_STATE]
                J[:, self.n0 :] = sub[:, N_STATE:]
            out.append(_Eval(X, y, res, J, U, h if jac else None))
        return out

    def noise_shares(self, theta: np.ndarray, ev: list[_Eval], R: np.ndarray,
                     cov_cr: np.ndarray, q: np.ndarray, qp: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, ModelError]:
        """The IMU noise's share of the covariance (variances q per sample, (6,)), the
        process noise's (densities^2 qp on the state derivatives, (6,); variance
        qp dt per IMU step), both C Cov(sum_m a_m dx_m) C with a_m = sum J' R^-1 h over
        the rows at stamp m (taken at the IMU sample at or before it) by the adjoint of
        the same transitions, C = cov_cr; and the model-error level from the residuals
        (core/oem_level.py). One pass per segment."""
        mid_imu, mid_proc = np.zeros((self.P, self.P)), np.zeros((self.P, self.P))
        e = self.errors(theta)
        observed, predicted, n_pairs, ss, rows = (np.zeros(N_OUTPUT) for _ in range(5))
        gram = np.zeros((N_OUTPUT, self.P, self.P))
        for s, (prep, ev_s) in enumerate(zip(self.preps, ev, strict=True)):
            if ev_s.J is None or ev_s.h is None or prep.t_imu.size < 2 or not prep.n_rows:
                continue
            pairs = oem_level.lag_pairs(prep)
            observed += oem_level.lag1_sums(ev_s.res, pairs)
            gram += oem_level.pair_gram(ev_s.J, pairs)
            n_pairs += np.bincount(pairs[2], minlength=N_OUTPUT)
            ss += np.bincount(prep.channel, ev_s.res * ev_s.res, minlength=N_OUTPUT)
            rows += np.bincount(prep.channel, minlength=N_OUTPUT)
            if not (np.any(q > 0.0) or np.any(qp > 0.0)):
                continue
            x0 = theta[N_STATE * s : N_STATE * (s + 1)]
            Phis, Bns = transitions(x0, e, prep.t_imu, ev_s.U, self.g)
            k = oem_level.row_samples(prep)
            Jw = ev_s.J / R[prep.channel][:, None]
            order = np.argsort(k, kind="stable")
            kr = k[order]
            starts = np.flatnonzero(np.r_[True, kr[1:] != kr[:-1]])
            A = np.zeros((prep.t_imu.size, self.P, N_STATE))
            for i in range(N_STATE):
                A[kr[starts], :, i] = np.add.reduceat(Jw[order] * ev_s.h[order, i:i + 1],
                                                      starts, axis=0)
            if np.any(q > 0.0):
                mid_imu += input_noise(A, Phis, Bns, q)
            if np.any(qp > 0.0):
                qd = np.outer(np.diff(prep.t_imu), qp)
                mid_proc += process_noise(A, Phis, qd)
                predicted += oem_level.process_lag1(A, Phis, qd, ev_s.h, k, ev_s.J @ cov_cr,
                                                    pairs)
        cov_imu = cov_cr @ (0.5 * (mid_imu + mid_imu.T)) @ cov_cr
        cov_proc = cov_cr @ (0.5 * (mid_proc + mid_proc.T)) @ cov_cr
        cov_proc = 0.5 * (cov_proc + cov_proc.T)
        G = cov_cr + (cov_cr * self.prior_info_full()) @ cov_cr
        white = -np.einsum("cij,ij->c", gram, G)
        predicted += np.einsum("cij,ij->c", gram, cov_proc)
        level = oem_level.estimate_level(observed, predicted, white, ss, rows, n_pairs)
        return 0.5 * (cov_imu + cov_imu.T), cov_proc, level

    def noise(self, ev: list[_Eval]) -> np.ndarray:
        """R per output channel: the mean squared residual (nan: no data)."""
        ss, n = np.zeros(N_OUTPUT), np.zeros(N_OUTPUT)
        for prep, e in zip(self.preps, ev, strict=True):
            ss += np.bincount(prep.channel, e.res * e.res, minlength=N_OUTPUT)
            n += np.bincount(prep.channel, minlength=N_OUTPUT)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 0, np.maximum(ss / np.maximum(n, 1), 1e-30), math.nan)

    def cost(self, theta: np.ndarray, ev: list[_Eval], R: np.ndarray) -> float:
        """The cost with R held (inf when the simulation diverged)."""
        c = 0.0
        for prep, e in zip(self.preps, ev, strict=True):
            c += 0.5 * float(np.sum(e.res * e.res / R[prep.channel]))
        d = theta[self.n0 :] - self.mu
        c += 0.5 * float(np.sum(self.prior_info * d * d))
        return c if math.isfinite(c) else math.inf

    def ml_cost(self, theta: np.ndarray, ev: list[_Eval]) -> float:
        """1/2 sum_c n_c log R_c + the prior term (R at its ML value)."""
        R = self.noise(ev)
        n = np.zeros(N_OUTPUT)
        for prep in self.preps:
            n += np.bincount(prep.channel, minlength=N_OUTPUT)
        ok = n > 0
        d = theta[self.n0 :] - self.mu
        return float(0.5 * np.sum(n[ok] * np.log(R[ok])) + 0.5 * np.sum(self.prior_info * d * d))

    def normal(self, theta: np.ndarray, ev: list[_Eval], R: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        """Information M = sum J' W J + P^-1 and the descent direction's right side."""
        M = np.diag(self.prior_info_full())
        grad = np.zeros(self.P)
        grad[self.n0 :] = -self.prior_info * (theta[self.n0 :] - self.mu)
        for prep, e in zip(self.preps, ev, strict=True):
            assert e.J is not None
            w = 1.0 / R[prep.channel]
            Jw = e.J * w[:, None]
            M += Jw.T @ e.J
            grad += Jw.T @ e.res
        return 0.5 * (M + M.T), grad

    def search(self, theta: np.ndarray, ev: list[_Eval], R: np.ndarray, M: np.ndarray,
               grad: np.ndarray) -> tuple[np.ndarray | None, float, np.ndarray]:
        """A step that lowers the cost with R held: the Gauss-Newton step halved up to
        LINE_SEARCH_STEPS times, then damped steps; (step or None, the decrease the full
        Gauss-Newton step predicts, that step)."""
        c0 = self.cost(theta, ev, R)
        d = np.sqrt(np.maximum(np.diag(M), 1e-300))
        Ms = M / np.outer(d, d)
        gs = grad / d
        eye = np.eye(self.P)
        full = np.linalg.lstsq(Ms, gs, rcond=None)[0] / d
        predicted = 0.5 * float(grad @ full)
        for k in range(LINE_SEARCH_STEPS):
            step = full * 0.5**k
            if self.cost(theta + step, self.evaluate(theta + step, jac=False), R) < c0:
                return step, predicted, full
        for lam in LM_LAMBDAS:
            step = np.linalg.solve(Ms + lam * eye, gs) / d
            if self.cost(theta + step, self.evaluate(theta + step, jac=False), R) < c0:
                return step, predicted, full
        return None, predicted, full

    def coloured_middle(self, ev: list[_Eval], R: np.ndarray) -> np.ndarray:
        """B = sum_ij J_i' R^-1 Rvv(i - j) R^-1 J_j per segment and stamp group (FFT)."""
        B = np.zeros((self.P, self.P))
        for prep, e in zip(self.preps, ev, strict=True):
            assert e.J is not None
            Z = e.J / R[prep.channel][:, None]
            for grp in prep.groups():
                n = prep.kinds[grp[0]].stamp.size
                if n == 0:
                    continue
                L = _fast_len(2 * n - 1)
                W = np.zeros((L // 2 + 1, self.P), complex)
                for kind in grp:
                    kd = prep.kinds[kind]
                    for c in np.unique(kd.col).tolist():
                        sel = np.arange(kd.rows.start, kd.rows.stop)[kd.col == c]
                        pos = kd.msg[kd.col == c]
                        v = np.zeros(n)
                        v[pos] = e.res[sel]
                        Zc = np.zeros((n, self.P))
                        Zc[pos] = Z[sel]
                        W += np.conj(np.fft.rfft(Zc, L, axis=0)) * np.fft.rfft(v, L)[:, None]
                wt = np.full(W.shape[0], 2.0)
                wt[0] = 1.0
                if L % 2 == 0:
                    wt[-1] = 1.0
                B += np.real((W * wt[:, None]).T @ np.conj(W)) / (L * n)
        return 0.5 * (B + B.T)

    def residual_stats(self, ev: list[_Eval]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per channel: rows, RMS and the lag-1 autocorrelation (within segments)."""
        n, ss, lag = np.zeros(N_OUTPUT), np.zeros(N_OUTPUT), np.zeros(N_OUTPUT)
        for prep, e in zip(self.preps, ev, strict=True):
            for kd in prep.kinds.values():
                for c in np.unique(kd.col).tolist():
                    sel = np.arange(kd.rows.start, kd.rows.stop)[kd.col == c]
                    ch = int(prep.channel[sel[0]])
                    v = e.res[sel]
                    n[ch] += v.size
                    ss[ch] += float(v @ v)
                    lag[ch] += float(v[1:] @ v[:-1])
        with np.errstate(invalid="ignore", divide="ignore"):
            return n, np.sqrt(ss / n), lag / ss


def _fast_len(n: int) -> int:
    """A length >= n with small prime factors (2, 3, 5) for the FFT."""
    best = 1 << (n - 1).bit_length()
    for p5 in (1, 5, 25):
        for p3 in (1, 3, 9, 27):
            m = p5 * p3
            while m < n:
                m *= 2
            best = min(best, m)
    return best


def residual_series(fit_: OemFit, s: int) -> dict[int, tuple[np.ndarray, np.ndarray,
                                                           np.ndarray]]:
    """Segment s's residuals per output channel: {channel: (t, measured, residual)}."""
    prep = fit_.segments[s]
    out = {}
    for kind in MEAS_KINDS:
        kd = prep.kinds.get(kind)
        if kd is None:
            continue
        for c in np.unique(kd.col).tolist():
            sel = np.arange(kd.rows.start, kd.rows.stop)[kd.col == c]
            ch = int(prep.channel[sel[0]])
            out[ch] = (prep.stamps[prep.stamp[sel]], fit_.measured[s][sel], fit_.residuals[s][sel])
    return out


def autocorrelation(v: np.ndarray, max_lag: int) -> np.ndarray:
    """Biased sample autocorrelation rho(0..max_lag) of v (rho(0) = 1)."""
    v = np.asarray(v, float)
    n = v.size
    if n == 0:
        return np.full(max_lag + 1, math.nan)
    L = _fast_len(2 * n - 1)
    f = np.fft.rfft(v, L)
    r = np.fft.irfft(f * np.conj(f), L)[: max_lag + 1]
    return r / r[0] if r[0] > 0 else np.full(max_lag + 1, math.nan)

