"""Screening of the inputs before the filter: stuck and spiking IMU samples, and the
whole flight's plausibility.

:class:`ImuScreen` looks at every IMU sample in stamp order (FlightEstimator.on_imu),
before it is propagated with:

- **stuck**: a sample equal in all six channels to the one before it (a frozen driver
  repeating its last sample under new stamps; with sensor noise two samples are never
  equal), after ALIVE_SAMPLES samples that all differed from their predecessors, is
  dropped; a run of them is an IMU gap (the motion states restart when the IMU comes back,
  if it lasted longer than imu_gap_max). A source whose samples repeat from the start (a
  noiseless simulation) is taken as it is.
- **spike**: a sample whose increment from the last accepted one exceeds, in any channel,
  SPIKE_K times that channel's running scale of the increments (a mean absolute
  increment over about SCALE_SAMPLES samples, so the maneuvers' own increments raise it)
  and an absolute floor (SPIKE_FLOOR: increments no airframe makes between two samples),
  or a specific force beyond MAX_LOAD_FACTOR g, is dropped. SPIKE_RUN such samples in a
  row are a change of level, not spikes: the next one is accepted (and the scale widened).

:class:`Plausibility` keeps what the verdict judges over the whole flight (core/verdict.py):
the mean specific force along body z (FRD: about -g in level flight; of the other sign,
the IMU is upside down or its axes are wrong), the share of air data with the airspeed
below min_airspeed, and the shares with alpha or beta beyond a vane's range.

Both are part of the estimator's checkpoints (:meth:`state` / :meth:`set_state`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

ALIVE_SAMPLES = 20
"""Samples in a row that differed from the one before: the sensor is alive (noisy)."""
SPIKE_K = 8.0
"""An increment beyond this many running scales (and the floor) is a spike."""
SPIKE_FLOOR = (3.0, 3.0, 3.0, 0.3, 0.3, 0.3)
"""m/s^2 and rad/s: an increment between two samples below these is never a spike."""
SCALE_SAMPLES = 200.0
"""The running scale forgets over about this many accepted samples."""
SCALE_EVERY = 16
"""The scale (and the limits from it) is updated every this many accepted samples, with
their mean increment (it changes over SCALE_SAMPLES: the same scale, a fraction of the
cost per sample)."""
SPIKE_RUN = 3
"""This many spikes in a row: a change of level; the next sample is accepted."""
MAX_LOAD_FACTOR = 15.0
"""A specific force beyond this many g is a spike (no airframe flies it)."""
G0 = 9.80665
_MAX_F2 = (MAX_LOAD_FACTOR * G0) ** 2
VANE_RANGE = 0.7
"""rad (40 deg): an alpha or beta beyond it is outside any vane's range."""


class ImuScreen:
    """Stuck and spike detection on the IMU samples, in stamp order (module text)."""

    __slots__ = ("_acc", "_alive", "_floor", "_last", "_lim", "_n", "_prev", "_run", "_scale",
                 "_stuck_run", "after_stuck", "counts")

    def __init__(self, noise: np.ndarray) -> None:
        """``noise``: the IMU channels' one-sigma noise (noise.ax ... noise.r): the running
        scale starts at the increments' noise, sqrt(2) sigma."""
        self._floor = [max(math.sqrt(2.0) * float(s), 1e-12) for s in noise]
        self._scale = list(self._floor)
        self._lim = self._limits()
        """Per channel: an increment beyond it is a spike."""
        self._acc = [0.0] * 6
        """The increments accepted since the last update of the scale, summed."""
        self._n = 0
        self._last: list[float] | None = None
        """The last accepted sample."""
        self._prev: list[float] | None = None
        """The last sample seen."""
        self._run = 0
        """Spikes in a row."""
        self._stuck_run = 0
        """Stuck samples in a row."""
        self._alive = 0
        """Samples in a row (up to ALIVE_SAMPLES) that differed from the one before."""
        self.after_stuck = 0
        """Stuck samples dropped just before the last accepted one (0: none)."""
        self.counts = {"stuck": 0, "spike": 0}

    def check(self, imu: np.ndarray, rebase: bool = False) -> str | None:
        """None if the sample (FRD ax, ay, az, p, q, r) may be used, else the reason it is
        dropped: ``stuck`` or ``spike``. ``rebase``: the sample comes after a gap (its
        increment from the last accepted one says nothing); after a stuck run too."""
        v = imu.tolist()
        prev, self._prev = self._prev, v
        if v == prev:
            if self._stuck_run or self._alive >= ALIVE_SAMPLES:
                self.counts["stuck"] += 1
                self._stuck_run += 1
                return "stuck"
            self._alive = 0  # a source that repeats itself anyway (noiseless)
        elif self._alive < ALIVE_SAMPLES:
            self._alive += 1
        ax, ay, az = v[0], v[1], v[2]
        if ax * ax + ay * ay + az * az > _MAX_F2:
            self.counts["spike"] += 1
            return "spike"
        last = self._last
        if last is not None and not rebase and not self._stuck_run:
            # unrolled over the six channels: this runs on every IMU sample
            d0, d1, d2 = abs(ax - last[0]), abs(ay - last[1]), abs(az - last[2])
            d3, d4, d5 = abs(v[3] - last[3]), abs(v[4] - last[4]), abs(v[5] - last[5])
            m = self._lim
            if d0 > m[0] or d1 > m[1] or d2 > m[2] or d3 > m[3] or d4 > m[4] or d5 > m[5]:
                self._run += 1
                if self._run <= SPIKE_RUN:
                    self.counts["spike"] += 1
                    return "spike"
                # a change of level: accepted, the scale widened to it
                scale = self._scale
                for k, dk in enumerate((d0, d1, d2, d3, d4, d5)):
                    scale[k] = max(scale[k], dk / SPIKE_K)
                self._lim = self._limits()
            else:
                acc = self._acc
                acc[0] += d0
                acc[1] += d1
                acc[2] += d2
                acc[3] += d3
                acc[4] += d4
                acc[5] += d5
                self._n += 1
                if self._n == SCALE_EVERY:
                    self._update_scale()
        self._run = 0
        self._last = v
        if self._stuck_run:
            self._alive = 0
        self.after_stuck, self._stuck_run = self._stuck_run, 0
        return None

    def _limits(self) -> list[float]:
        return [max(SPIKE_K * (s if s > f else f), fl)
                for s, f, fl in zip(self._scale, self._floor, SPIKE_FLOOR, strict=True)]

    def _update_scale(self) -> None:
        """The scale moves towards the mean increment of the last SCALE_EVERY samples, as
        an exponential mean over SCALE_SAMPLES would."""
        n, a = self._n, self._n / SCALE_SAMPLES
        scale, acc = self._scale, self._acc
        for k in range(6):
            scale[k] += a * (acc[k] / n - scale[k])
            acc[k] = 0.0
        self._n = 0
        self._lim = self._limits()

    def state(self) -> tuple[Any, ...]:
        return (list(self._scale), list(self._lim), list(self._acc), self._n, self._last,
                self._prev, self._run, self._stuck_run, self._alive, self.after_stuck,
                dict(self.counts))

    def set_state(self, s: tuple[Any, ...]) -> None:
        (scale, lim, acc, self._n, self._last, self._prev, self._run, self._stuck_run,
         self._alive, self.after_stuck, counts) = s
        self._scale, self._lim, self._acc = list(scale), list(lim), list(acc)
        self.counts = dict(counts)


class Plausibility:
    """Whole-flight statistics the verdict judges for plausibility (module text)."""

    __slots__ = ("alpha_n", "alpha_out", "beta_n", "beta_out", "fz_sum", "imu_n", "v_low",
                 "v_n")

    def __init__(self) -> None:
        self.imu_n = 0
        self.fz_sum = 0.0
        self.v_n = self.v_low = 0
        self.alpha_n = self.alpha_out = 0
        self.beta_n = self.beta_out = 0

    def add_imu(self, fz: float) -> None:
        """An accepted IMU sample's specific force along body z (FRD, m/s^2)."""
        self.imu_n += 1
        self.fz_sum += fz

    def add_air(self, V: float, alpha: float, beta: float, min_airspeed: float) -> None:
        """An air data sample as measured (NaN: not measured)."""
        if V == V:
            self.v_n += 1
            if V < min_airspeed:
                self.v_low += 1
        if alpha == alpha:
            self.alpha_n += 1
            if abs(alpha) > VANE_RANGE:
                self.alpha_out += 1
        if beta == beta:
            self.beta_n += 1
            if abs(beta) > VANE_RANGE:
                self.beta_out += 1

    def summary(self) -> dict[str, float]:
        """The verdict's view: counts and shares (NaN where there is nothing)."""
        def share(a: int, n: int) -> float:
            return a / n if n else math.nan
        return {
            "imu_samples": self.imu_n,
            "mean_fz": self.fz_sum / self.imu_n if self.imu_n else math.nan,
            "airspeed_samples": self.v_n,
            "airspeed_low_share": share(self.v_low, self.v_n),
            "alpha_samples": self.alpha_n,
            "alpha_out_share": share(self.alpha_out, self.alpha_n),
            "beta_samples": self.beta_n,
            "beta_out_share": share(self.beta_out, self.beta_n),
        }

    def state(self) -> tuple[Any, ...]:
        return (self.imu_n, self.fz_sum, self.v_n, self.v_low, self.alpha_n, self.alpha_out,
                self.beta_n, self.beta_out)

    def set_state(self, s: tuple[Any, ...]) -> None:
        (self.imu_n, self.fz_sum, self.v_n, self.v_low, self.alpha_n, self.alpha_out,
         self.beta_n, self.beta_out) = s
