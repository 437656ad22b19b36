"""The estimator's bookkeeping of one measurement update in one compiled call (numba).

After every update the estimator adds the innovations to its health statistics
(:meth:`.health.InnovationHealth.add`) and, with ``adapt_noise``, the clipped innovations
to its noise estimate (:meth:`.noise.NoiseEstimator.add`), whose new variances
(:meth:`.noise.NoiseEstimator.variance`) the next updates use. In numpy that is about
twenty small array operations per update (tens of microseconds, more than the compiled
filter update itself); here it is one call. The numpy methods are the reference: the
kernel does the same IEEE operations in the same order (element by element, no sums
reordered, no fused multiply-adds), so both give the same numbers bit for bit
(test/unit/test_stats_jit.py). Used only while core/jit.py enables numba.
"""

from __future__ import annotations

import numpy as np

from . import jit
from .health import (
    _ACCEPTED,
    _BIN_N,
    _BIN_SUM,
    _BIN_T0,
    _OUTSIDE,
    _REJECTED,
    _SUM_E2,
    _SUM_NR,
    _SUM_RR,
    _TAU_BINS,
    _TAU_SUM,
    _UPDATES,
    BIN_S,
    CHI2_95_1DOF,
    InnovationHealth,
)
from .noise import FLOOR, NoiseEstimator

__all__ = ["HEALTH_ADDED", "NOISE_ADDED", "add_update", "update_stats"]

HEALTH_ADDED = 1
"""Bit of update_stats' result: the update went into the health statistics."""
NOISE_ADDED = 2
"""Bit of update_stats' result: the update went into the noise estimate (r_out is set)."""


@jit.njit
def update_stats(t: float, channels: np.ndarray, nu: np.ndarray, S: np.ndarray,
                 accepted: np.ndarray, rates: np.ndarray, has_rates: bool, table: np.ndarray,
                 do_noise: bool, gate: float, r: np.ndarray, n_sum: np.ndarray,
                 n_weight: np.ndarray, n_count: np.ndarray, forget: float, n0: float,
                 prior_var: np.ndarray, r_out: np.ndarray) -> int:  # pragma: no cover - compiled
    """One update's bookkeeping, in place: channels (m,), prior innovations nu (m,), their
    covariance S (m, m), accepted (m,) (passed the gate), the output rates (n,) if
    has_rates; ``table``: InnovationHealth.table; with do_noise, the NoiseEstimator's
    arrays and prior (_sum, _weight, _count, forget, prior_samples, prior_var), the gate
    (sigmas) the innovations are clipped at and the noise variances r (m,) the update used;
    r_out (n,) receives the new variances. Returns HEALTH_ADDED | NOISE_ADDED as done.

    The conditions and steps of FlightEstimator._apply: the health takes the update when
    every S_kk > 0 and every innovation is finite; the noise estimate when every clipped
    innovation is finite and every S_kk > 0."""
    m = nu.shape[0]
    if m == 0:
        return 0
    pos = True
    finite = True
    for k in range(m):
        if not S[k, k] > 0.0:
            pos = False
        if not np.isfinite(nu[k]):
            finite = False
    done = 0
    if pos and finite:  # InnovationHealth.add
        for k in range(m):
            sk = S[k, k]
            ek = nu[k] / np.sqrt(sk)
            row = channels[k]
            table[row, _UPDATES] += 1.0
            e2 = ek * ek
            if e2 > CHI2_95_1DOF:
                table[row, _OUTSIDE] += 1.0
            if not accepted[k]:
                table[row, _REJECTED] += 1.0
                continue
            table[row, _SUM_E2] += e2
            table[row, _ACCEPTED] += 1.0
            if has_rates:
                rr = rates[row]
                w = rr / sk
                table[row, _SUM_NR] += nu[k] * w
                table[row, _SUM_RR] += rr * w
            t0 = table[row, _BIN_T0]
            if not t - t0 < BIN_S:  # a new bin (or the first: t0 is nan)
                if table[row, _BIN_N] > 0.0:
                    table[row, _TAU_SUM] += table[row, _BIN_SUM] ** 2 / table[row, _BIN_N]
                    table[row, _TAU_BINS] += 1.0
                table[row, _BIN_T0] = t
                table[row, _BIN_SUM] = 0.0
                table[row, _BIN_N] = 0.0
            table[row, _BIN_SUM] += ek
            table[row, _BIN_N] += 1.0
        done |= HEALTH_ADDED
    if not do_noise or not pos:
        return done
    clipped = np.empty(m)
    for k in range(m):  # np.clip(nu, -gate sqrt(S_kk), gate sqrt(S_kk)), NaN kept
        sq = np.sqrt(S[k, k])
        lo = -gate * sq
        hi = gate * sq
        v = nu[k]
        if not np.isnan(v):
            v = v if v > lo else lo
        if not np.isnan(v):
            v = v if v < hi else hi
        if not np.isfinite(v):
            return done
        clipped[k] = v
    for k in range(m):  # NoiseEstimator.add
        sk = S[k, k]
        w = 1.0 / (sk * sk)
        ch = channels[k]
        if forget < 1.0:
            n_sum[ch] *= forget
            n_weight[ch] *= forget
            n_count[ch] *= forget
        v = clipped[k]
        n_sum[ch] += w * (v * v - (sk - r[k]))
        n_weight[ch] += w
        n_count[ch] += w * r[k] * r[k]
    for i in range(r_out.shape[0]):  # NoiseEstimator.variance
        ml = n_sum[i] / n_weight[i] if n_weight[i] > 0.0 else prior_var[i]
        v = (n0 * prior_var[i] + n_count[i] * ml) / (n0 + n_count[i])
        lo = FLOOR * prior_var[i]
        r_out[i] = v if (v != v or v > lo) else lo  # np.maximum: NaN kept
    return done | NOISE_ADDED


_NONE = np.zeros(0)


def add_update(health: InnovationHealth, noise: NoiseEstimator | None, t: float,
               channels: np.ndarray, nu: np.ndarray, S: np.ndarray, accepted: np.ndarray,
               rates: np.ndarray | None, gate: float, r: np.ndarray) -> np.ndarray | None:
    """:func:`update_stats` on ``health`` and ``noise`` (None: adapt_noise off): the
    noise estimate's new variances (n,) if it took the update, else None."""
    has_rates = rates is not None
    rates_ = rates if has_rates else _NONE
    if noise is None:
        update_stats(float(t), channels, nu, S, accepted, rates_, has_rates, health.table,
                     False, 0.0, _NONE, _NONE, _NONE, _NONE, 1.0, 0.0, _NONE, _NONE)
        return None
    r_out = np.empty(noise.prior_var.size)
    done = update_stats(float(t), channels, nu, S, accepted, rates_, has_rates, health.table,
                        True, float(gate), r, noise._sum, noise._weight, noise._count,
                        noise.forget, noise.prior_samples, noise.prior_var, r_out)
    return r_out if done & NOISE_ADDED else None
