"""The model-error level of an output-error fit, measured from its residuals.

The output-error model has no process noise: unmodelled dynamics (turbulence, gusts, a
model that is not quite the aircraft's) move the true states away from the simulated
ones. Part of that motion is taken up by the estimates and so projected out of the
residuals: no residual-based correction (the coloured-residual bound) sees it. Its share
of the covariance is computed by the adjoint (oem_sim.process_noise) at the configured
``process_noise.*``. That setting is an allowance, not a measurement, so the share is
scaled by a level k >= 0 measured from the residuals: the model error's variance as a
multiple of ``process_noise.*``'s (k = 1: white noise on the state derivatives at
exactly those densities).

The measurement: white measurement noise leaves the residuals' lag-1 autocovariance near
0; process noise leaves it near the low-frequency variance it adds. Per output channel
c, over consecutive rows a, b of the channel within a segment (:func:`lag_pairs`):

- observed: l_c = sum r_a r_b;
- its mean under white noise: w_c = -sum J_a G J_b' (the fit's projection; G = C +
  C P^-1 C, C the Cramer-Rao covariance, P^-1 the priors' information), its standard
  error W_c sqrt(n_c) (n_c pairs), with W_c the white noise's variance taken as
  (sum r^2 - l_c) / rows_c: the coloured part has about equal variance and lag-1
  autocovariance, so it drops out. (The fit's R, the mean square, grows with the coloured
  part: weighted by it, k leaned to the channels where the realisation happened to be
  small; on 50 turbulent flights of the Monte Carlo its median was 0.91 that way and
  0.97 this way, the ANEES 1.16 against 1.07.)
- its mean at k = 1, exactly for the linearised fit (no draws): with y_a = h_a dx_a the
  rows' output deviations and dtheta = C s, s = sum_m A_m dx_m the refit,
  E[r_a r_b] = E[y_a y_b] - J_a C E[s y_b] - J_b C E[s y_a] + J_a C_p J_b', C_p the
  process-noise share (oem_sim.state_covariances, process_cross, pair_products).

With g_c = (l_c - w_c) / (W_c sqrt(n_c)) and p_c the k = 1 mean over the same standard
error, k is the weighted least-squares slope sum p g / sum p^2 and z = sum p g /
sqrt(sum p^2) its significance against white residuals; k = 0 unless z > Z_MIN and
k > 0. The IMU noise (its own share, in sigma too) colours the residuals too little to
count on the simulated flights (lag-1 autocorrelation within 0.002 of the exact model's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .names import N_OUTPUT
from .oem_data import Prepared
from .oem_sim import pair_products, process_cross, state_covariances

Z_MIN = 4.0
"""The level is 0 unless the residuals' lag-1 autocovariance exceeds white noise's by this
many standard errors along the predicted pattern (one-sided: 3e-5 of white flights)."""

Pairs = tuple[np.ndarray, np.ndarray, np.ndarray]
"""(first rows, second rows, their channel) of the lag-1 pairs of a segment."""


@dataclass
class ModelError:
    """The model-error level and what it was measured from (per channel: OUTPUT_NAMES)."""

    level: float
    """k >= 0: the process-noise share in the fit's sigma is at k * process_noise.*
    (variances); 0 when not significant."""
    estimate: float
    """The least-squares k before clipping at 0 and the significance test."""
    significance: float
    """z: standard errors of the lag-1 autocovariance above white noise's."""
    observed: np.ndarray
    """(6,) sum of the residuals' lag-1 products (the channel's unit squared)."""
    predicted: np.ndarray
    """(6,) its mean from the process noise at k = 1 (after the refit)."""
    white: np.ndarray
    """(6,) its mean under white measurement noise (the projection's bias)."""
    pairs: np.ndarray
    """(6,) the number of lag-1 pairs."""

    def lag1_at_level(self, sum_squares: np.ndarray) -> np.ndarray:
        """(6,) the lag-1 autocorrelation the level predicts: (white + k predicted) over
        sum_squares, the residuals' sums of squares per channel."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return (self.white + self.level * self.predicted) / sum_squares


def lag_pairs(prep: Prepared) -> Pairs:
    """Consecutive rows of one output channel in a prepared segment (the pairs of
    ``oem._Problem.residual_stats``'s lag-1 autocorrelation)."""
    a, b, c = [], [], []
    for kd in prep.kinds.values():
        rows = np.arange(kd.rows.start, kd.rows.stop)
        for col in np.unique(kd.col).tolist():
            sel = rows[kd.col == col]
            if sel.size < 2:
                continue
            a.append(sel[:-1])
            b.append(sel[1:])
            c.append(np.full(sel.size - 1, int(prep.channel[sel[0]])))
    if not a:
        z = np.zeros(0, np.int64)
        return z, z, z
    return np.concatenate(a), np.concatenate(b), np.concatenate(c)


def lag1_sums(v: np.ndarray, pairs: Pairs) -> np.ndarray:
    """(6,) sum of v_a v_b over the pairs, per channel."""
    i, j, c = pairs
    return np.bincount(c, v[i] * v[j], minlength=N_OUTPUT)


def pair_gram(J: np.ndarray, pairs: Pairs) -> np.ndarray:
    """(6, P, P) per channel sum over the pairs of (J_a' J_b + J_b' J_a) / 2: then
    sum J_a X J_b' = sum(X * gram) for a symmetric X."""
    i, j, c = pairs
    out = np.zeros((N_OUTPUT, J.shape[1], J.shape[1]))
    for ch in np.unique(c).tolist():
        sel = c == ch
        m = J[i[sel]].T @ J[j[sel]]
        out[ch] = 0.5 * (m + m.T)
    return out


def process_lag1(A: np.ndarray, Phis: np.ndarray, qd: np.ndarray, h: np.ndarray,
                 row_sample: np.ndarray, U: np.ndarray, pairs: Pairs) -> np.ndarray:
    """(6,) one segment's E[y_a y_b] - J_a C E[s y_b] - J_b C E[s y_a] summed over the
    pairs per channel (the k = 1 mean less the C_p term, which needs every segment):
    A (N, P, 6) the adjoint weights, Phis (N-1, 6, 6), qd (N-1, 6) the steps' noise
    variances, h (R, 6) the rows' output sensitivities read at IMU sample row_sample,
    U = J C (R, P)."""
    i, j, c = pairs
    Sig = state_covariances(Phis, qd)
    Xi = process_cross(A, Phis, Sig, h, row_sample)
    yy = pair_products(Phis, Sig, h, i, j, row_sample)
    cross = np.einsum("rp,rp->r", U[i], Xi[j]) + np.einsum("rp,rp->r", U[j], Xi[i])
    return np.bincount(c, yy - cross, minlength=N_OUTPUT)


def row_samples(prep: Prepared) -> np.ndarray:
    """(rows,) the IMU sample at or before each row's stamp."""
    k = np.clip(np.searchsorted(prep.t_imu, prep.stamps, side="right") - 1, 0,
                prep.t_imu.size - 1)
    return k[prep.stamp]


def estimate_level(observed: np.ndarray, predicted: np.ndarray, white: np.ndarray,
                   sum_squares: np.ndarray, rows: np.ndarray, n_pairs: np.ndarray,
                   z_min: float = Z_MIN) -> ModelError:
    """The level k from the per-channel lag-1 sums and the residuals' sums of squares
    over their rows (see the module); channels without pairs are left out."""
    with np.errstate(invalid="ignore", divide="ignore"):
        W = np.maximum(sum_squares - observed, 1e-3 * sum_squares) / rows
    ok = ((n_pairs > 0) & np.isfinite(W) & (W > 0) & np.isfinite(predicted)
          & np.isfinite(observed))
    se = np.where(ok, np.where(ok, W, 1.0) * np.sqrt(np.maximum(n_pairs, 1)), 1.0)
    g = np.where(ok, (observed - white) / se, 0.0)
    p = np.where(ok, predicted / se, 0.0)
    pp = float(p @ p)
    est, z = (float(p @ g) / pp, float(p @ g) / math.sqrt(pp)) if pp > 0 else (0.0, 0.0)
    level = est if z > z_min and est > 0.0 else 0.0
    return ModelError(level, est, z, observed, predicted, white, n_pairs)
