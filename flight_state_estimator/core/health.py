"""The estimator's statistics of its own innovations, per output channel.

For each of the six outputs (h, V, alpha, beta, theta, phi) it counts the updates, the
gated ones and the normalized innovations e = nu / sqrt(S) outside their 95 % bound, sums
e^2 of the accepted ones (their NIS per dof), and measures how white the innovations are:
over bins of BIN_S seconds, (sum e)^2 / n has mean var(e) for white innovations and
var(e) * tau, tau = 1 + 2 sum_k rho_k (the integrated autocorrelation over the bin), for
correlated ones; tau is the ratio of the two means (so it does not depend on the noise
levels). tau is the factor by which the information such innovations carry is
overstated: a measure of model error (an installation not described, a delay, unmodelled
physics) that does not depend on the noise levels. nis * tau is the innovations' variance
over a bin relative to the predicted one, so sqrt(nis * tau) bounds how much too small the
sigmas they inform may be (a channel whose innovations are far smaller than predicted
covers some colour).

It also tests whether the innovations follow the output's own rate: with the model's
output rate r (d/dt of the predicted output along the model, at the update), a channel
measured d seconds late has innovations nu ~ -d r. The weighted regression over the
accepted updates gives ``shift_ms`` = -1000 sum(nu r / S) / sum(r^2 / S) and its
significance ``rate_z`` = sum(nu r / S) / sqrt(sum(r^2 / S) nis tau) (a t statistic, the
sample count deflated by tau for coloured innovations): a time shift between the sensor
and the IMU that delay.* does not describe, or dynamics the model lacks. On the
simulator's flights without one |rate_z| stays below about 2.5; an 80 ms air-data delay
not configured gives 6-9.
"""

from __future__ import annotations

import math

import numpy as np

BIN_S = 1.0
"""Length of the whiteness bins (s of stamps)."""
CHI2_95_1DOF = 3.841458820694124
"""95 % point of chi-square with one degree of freedom."""

# columns of the per-channel table
(_UPDATES, _REJECTED, _OUTSIDE, _SUM_E2, _ACCEPTED, _BIN_T0, _BIN_SUM, _BIN_N, _TAU_SUM,
 _TAU_BINS, _SUM_NR, _SUM_RR) = range(12)
_N_COLS = 12


class InnovationHealth:
    """Per-channel innovation statistics of n output channels (see the module text)."""

    def __init__(self, n_channels: int) -> None:
        self.table = np.zeros((n_channels, _N_COLS))
        self.table[:, _BIN_T0] = math.nan

    def add(self, t: float, channels: np.ndarray, nu: np.ndarray, s_diag: np.ndarray,
            accepted: np.ndarray, rates: np.ndarray | None = None) -> None:
        """One update at t: channels (m,), prior innovations nu (m,), the diagonal of their
        covariance s_diag (m,), accepted (m,) bool (passed the gate); ``rates``: the model's
        rates of all the outputs at the update (n_channels,; None: not known)."""
        tab = self.table
        e = nu / np.sqrt(s_diag)
        for k, ch in enumerate(channels.tolist()):
            row = tab[ch]
            row[_UPDATES] += 1.0
            ek = float(e[k])
            e2 = ek * ek
            if e2 > CHI2_95_1DOF:
                row[_OUTSIDE] += 1.0
            if not accepted[k]:
                row[_REJECTED] += 1.0
                continue
            row[_SUM_E2] += e2
            row[_ACCEPTED] += 1.0
            if rates is not None:
                r = float(rates[ch])
                w = r / float(s_diag[k])
                row[_SUM_NR] += float(nu[k]) * w
                row[_SUM_RR] += r * w
            t0 = row[_BIN_T0]
            if not t - t0 < BIN_S:  # a new bin (or the first: t0 is nan)
                if row[_BIN_N] > 0.0:
                    row[_TAU_SUM] += row[_BIN_SUM] ** 2 / row[_BIN_N]
                    row[_TAU_BINS] += 1.0
                row[_BIN_T0], row[_BIN_SUM], row[_BIN_N] = t, 0.0, 0.0
            row[_BIN_SUM] += ek
            row[_BIN_N] += 1.0

    def restart(self) -> None:
        """A new segment: the open whiteness bins are closed (no bin spans a restart)."""
        tab = self.table
        for row in tab:
            if row[_BIN_N] > 0.0:
                row[_TAU_SUM] += row[_BIN_SUM] ** 2 / row[_BIN_N]
                row[_TAU_BINS] += 1.0
        tab[:, _BIN_T0] = math.nan
        tab[:, _BIN_SUM] = tab[:, _BIN_N] = 0.0

    def summary(self, names: tuple[str, ...]) -> dict[str, dict[str, float]]:
        """Per channel name: updates, rejected, rejected_fraction, outside_95 (fraction of
        all), nis (mean e^2 of the accepted; nan if none), tau (nan below 3 bins), bins,
        shift_ms and rate_z (the innovations against the output's rate, module text; nan
        without rates)."""
        out: dict[str, dict[str, float]] = {}
        for name, row in zip(names, self.table, strict=True):
            n = row[_UPDATES]
            if n == 0.0:
                continue
            tau_sum, bins = row[_TAU_SUM], row[_TAU_BINS]
            if row[_BIN_N] > 0.0:  # the open bin counts too
                tau_sum += row[_BIN_SUM] ** 2 / row[_BIN_N]
                bins += 1.0
            nis = float(row[_SUM_E2] / row[_ACCEPTED]) if row[_ACCEPTED] else math.nan
            tau = (float(tau_sum / bins * row[_ACCEPTED] / row[_SUM_E2])
                   if bins >= 3 and row[_SUM_E2] > 0.0 else math.nan)
            nr, rr = float(row[_SUM_NR]), float(row[_SUM_RR])
            shift = rate_z = math.nan
            if rr > 0.0 and nis > 0.0:
                shift = -1000.0 * nr / rr
                rate_z = nr / math.sqrt(rr * nis * max(tau if tau == tau else 1.0, 1.0))
            out[name] = {
                "updates": int(n),
                "rejected": int(row[_REJECTED]),
                "rejected_fraction": float(row[_REJECTED] / n),
                "outside_95": float(row[_OUTSIDE] / n),
                "nis": nis,
                "tau": tau,
                "bins": int(bins),
                "shift_ms": shift,
                "rate_z": rate_z,
            }
        return out

    def state(self) -> np.ndarray:
        """A copy of what evolves (for checkpoints)."""
        return self.table.copy()

    def set_state(self, state: np.ndarray) -> None:
        """Return to a :meth:`state`."""
        self.table = state.copy()
