"""Measurement noise levels estimated from the data (the configured ``noise.*`` as prior).

Users rarely know their sensors' noise: on real flight-test data the configured levels
were off by factors of 3 to 10, and a filter whose R is wrong reports wrong sigmas. The
noise variance of each output channel is estimated by matching the innovations: with
prior innovation nu, innovation variance S = M + R (M = H P- H^T, the state's part),

    E[nu^2] = M_true + R_true,  so  R_hat = mean(nu^2 - M)

makes the filter's S equal the innovations' actual variance (NIS 1 per channel), also
when M is not quite right (Mehra's covariance matching). The mean is weighted by 1 / S^2
(the maximum-likelihood weights, which also make the large-S samples right after a start
count little), forgets exponentially over ``window`` samples (to follow a slow change:
turbulence, another sensor mode) and is kept at least FLOOR times the configured variance:
where the state's own uncertainty explains the innovations (the model-error allowance is
larger than these data need) R stays at or near it and the filter stays conservative,
not overconfident.

The configured variance R0 is a prior worth ``prior_samples`` (n0) updates. An update
tells about R in proportion to the share of its innovation variance that is noise: the
Fisher information of nu^2 about R is 1 / (2 S^2), that of an update with S = R (the state
known exactly) 1 / (2 R^2), so an update counts as n_k = (R_k / S_k)^2 of an update (R_k
the noise used in it), and with n = sum n_k (forgotten like the rest) behind the weighted
mean R_ml,

    R_hat = (n0 R0 + n R_ml) / (n0 + n).

Updates right after a start, whose S is mostly the state's uncertainty, count little, and
the prior keeps its weight of n0 updates however far the estimate falls. Counting the prior
in the weights instead (as n0 samples of S = 2 R0) let it vanish as soon as the estimate
fell: the updates' weight 1 / S^2 grows as R_hat shrinks, so a few updates with small
innovations outweighed it. On real pressure altitude (0.5 ft steps, errors correlated
over seconds) that took R of h from 1 m to its floor within the first second, and the
filter then read sub-metre altitude wiggles as information on the static source's error
and the vane and attitude biases.
"""

from __future__ import annotations

import numpy as np

FLOOR = 1e-2
"""The smallest estimate, relative to the configured variance (one tenth of its sigma)."""


class NoiseEstimator:
    """Per-channel measurement noise variances (n channels), estimated online."""

    def __init__(self, prior_var: np.ndarray, prior_samples: float, window: float) -> None:
        self.prior_samples = float(prior_samples)
        self.forget = 1.0 - 1.0 / float(window) if window > 0.0 else 1.0
        self.set_prior(prior_var)
        n = self.prior_var.size
        self._sum = np.zeros(n)  # sum of w (nu^2 - M)
        self._weight = np.zeros(n)  # sum of w
        self._count = np.zeros(n)  # (forgotten) sum of (r / S)^2: updates' worth in updates

    def set_prior(self, prior_var: np.ndarray) -> None:
        """New configured variances (a live parameter change); the samples are kept."""
        self.prior_var = np.array(prior_var, dtype=float)

    def variance(self) -> np.ndarray:
        """The current estimate of every channel's noise variance (a new array)."""
        seen = self._weight > 0.0
        ml = np.divide(self._sum, self._weight, out=self.prior_var.copy(), where=seen)
        n0, n = self.prior_samples, self._count
        r = (n0 * self.prior_var + n * ml) / (n0 + n)
        return np.maximum(r, FLOOR * self.prior_var)

    def add(self, channels: np.ndarray, nu: np.ndarray, s_diag: np.ndarray,
            r_var: np.ndarray) -> None:
        """Take one update: channels (m,) with prior innovations nu (m,), the diagonal of
        their innovation covariance s_diag (m,) and the noise variances r_var (m,) used."""
        w = 1.0 / (s_diag * s_diag)
        lam = self.forget
        if lam < 1.0:
            self._sum[channels] *= lam
            self._weight[channels] *= lam
            self._count[channels] *= lam
        self._sum[channels] += w * (nu * nu - (s_diag - r_var))
        self._weight[channels] += w
        self._count[channels] += w * r_var * r_var

    def samples(self) -> np.ndarray:
        """The (forgotten) worth of the updates behind each channel's estimate, in updates
        with S = R (module text)."""
        return self._count.copy()

    def state(self) -> tuple[np.ndarray, ...]:
        """A copy of what evolves (for checkpoints)."""
        return self._sum.copy(), self._weight.copy(), self._count.copy()

    def set_state(self, state: tuple[np.ndarray, ...]) -> None:
        """Return to a :meth:`state`."""
        self._sum, self._weight, self._count = (a.copy() for a in state)
