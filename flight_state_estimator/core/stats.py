"""Chi-square bounds, NIS bands and NEES: the consistency statistics, in one place.

Used by the replay (NIS outside its 95 % bounds, the report's NIS plots), the node
(/diagnostics: NIS out of its 99 % bounds, without scipy) and the Monte-Carlo analysis
(sim/analysis.py, eval/: ANEES and mean-NIS bands).

Each function keeps the formula its caller always had, so that every number stays what
it was: :func:`chi2_bounds` uses scipy.special.chdtri, :func:`anees_band` and
:func:`nis_band` scipy.stats.chi2.ppf (the two differ in the last bits for some dof),
:func:`chi2_bounds_approx` the Wilson-Hilferty approximation (no scipy: the node does
not need it). scipy is imported only when one of its functions is called.
"""

from __future__ import annotations

import math

import numpy as np


def chi2_bounds(dof: int, p: float = 0.95) -> tuple[float, float]:
    """Two-sided ``p`` bounds of a chi-square variable with ``dof`` degrees of freedom."""
    from scipy.special import chdtri

    a = 0.5 * (1.0 - p)
    return float(chdtri(dof, 1.0 - a)), float(chdtri(dof, a))


def chi2_bounds_approx(dof: int, p: float = 0.99) -> tuple[float, float]:
    """Two-sided p bounds (p = 0.95 or 0.99) of a chi-square variable with dof degrees of
    freedom.

    Wilson-Hilferty approximation (relative error < 1 % for dof >= 3), no scipy needed.
    """
    z = {0.95: 1.959964, 0.99: 2.575829}[p]
    k = float(max(dof, 1))
    c = 2.0 / (9.0 * k)
    lo = k * max(1.0 - c - z * math.sqrt(c), 0.0) ** 3
    hi = k * (1.0 - c + z * math.sqrt(c)) ** 3
    return lo, hi


def nees(err: np.ndarray, P: np.ndarray) -> np.ndarray | float:
    """e^T P^-1 e for err (..., n) and P (..., n, n); nan where P is not positive definite.

    Solved with a Cholesky factor (never an explicit inverse). A batch gives an
    array of shape err.shape[:-1]; a single (n,) error gives a float.
    """
    e = np.asarray(err, dtype=float)
    C = np.asarray(P, dtype=float)
    single = e.ndim == 1
    e2 = e.reshape(-1, e.shape[-1])
    C2 = C.reshape(-1, C.shape[-2], C.shape[-1])
    out = np.full(e2.shape[0], math.nan)
    for i in range(e2.shape[0]):
        if not (np.isfinite(e2[i]).all() and np.isfinite(C2[i]).all()):
            continue
        try:
            L = np.linalg.cholesky(0.5 * (C2[i] + C2[i].T))
        except np.linalg.LinAlgError:
            continue
        y = np.linalg.solve(L, e2[i])
        out[i] = float(y @ y)
    if single:
        return float(out[0])
    return out.reshape(e.shape[:-1])


def anees(nees_values: np.ndarray, dof: int) -> np.ndarray | float:
    """Average NEES over runs (axis 0), normalized by dof: about 1 for a consistent filter."""
    v = np.asarray(nees_values, dtype=float)
    return np.mean(v, axis=0) / dof


def anees_band(dof: int, n_runs: int, p: float = 0.95) -> tuple[float, float]:
    """Two-sided acceptance band of the normalized ANEES of ``n_runs`` independent runs.

    If the filter is consistent, n_runs * dof * ANEES ~ chi2(n_runs * dof), so the
    band is chi2.ppf((1 -+ p) / 2, N dof) / (N dof). This holds at one epoch.
    A time average over K epochs of the same runs is NOT chi2(N K dof): the
    errors of constant instrument errors are strongly correlated in time, so the
    K epochs are far from independent. Averaging correlated chi-square variables
    of equal mean only lowers the variance, so the one-epoch band is the
    (conservative) band to use for a time-averaged ANEES too.
    """
    from scipy import stats

    k = int(dof) * int(n_runs)
    if k <= 0:
        raise ValueError("dof and n_runs must be positive")
    a = 0.5 * (1.0 - p)
    return float(stats.chi2.ppf(a, k) / k), float(stats.chi2.ppf(1.0 - a, k) / k)


def nis_band(total_dof: int, count: int, p: float = 0.95) -> tuple[float, float]:
    """Band of the mean NIS per update (sum of ``count`` NIS with ``total_dof`` dof in all).

    The innovations of an optimal filter are white, so (unlike the NEES of a
    bias) the NIS values of one run are independent: sum ~ chi2(total_dof).
    Returns the band of sum / count (to compare with mean NIS / mean dof use
    ``band / (total_dof / count)``).
    """
    from scipy import stats

    if total_dof <= 0 or count <= 0:
        raise ValueError("total_dof and count must be positive")
    a = 0.5 * (1.0 - p)
    lo, hi = stats.chi2.ppf(a, total_dof), stats.chi2.ppf(1.0 - a, total_dof)
    return float(lo / count), float(hi / count)
