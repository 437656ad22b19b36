"""One sequencing path for the live node and the offline replay.

Samples are pushed in arrival order.  A sample whose stamp is not older than
everything processed so far is processed at once (no added latency).  A sample
that arrives late, but no more than `reorder_window` seconds behind the newest
processed stamp, is re-sequenced exactly: the estimator returns to the
checkpoint taken before that stamp and the samples since are processed again
in stamp order, so the estimate does not depend on the arrival order within
the window.  An older sample is dropped and counted ("late").  An IMU stamp
that goes back by more than the window is a time jump (a looping bag, a
restarted source): the estimate is reset or the samples are ignored until time
passes the old stamps again, as `time_jump_policy` says.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .estimator import KIND_ORDER, Estimate, FlightEstimator

KINDS = ("imu", "air_data", "altitude", "attitude")

# Ties on equal stamps: measurements before the IMU sample, so the IMU step's
# estimate already contains the measurements taken at its own stamp.
_ORDER = KIND_ORDER

LIMITS = {
    "imu_accel": 500.0,  # m/s^2, |specific force| component
    "imu_rate": 50.0,  # rad/s
    "airspeed": (0.0, 1500.0),  # m/s
    "angle": math.pi,  # rad, |alpha| and |beta|
    "altitude": (-2000.0, 100000.0),  # m
}


_IMU_ACCEL = LIMITS["imu_accel"]
_IMU_RATE = LIMITS["imu_rate"]


@dataclass(frozen=True)
class Sample:
    """A converted input: kind in KINDS, stamp (s), values (FRD / aerospace, SI).

    imu: (ax, ay, az, p, q, r); air_data: (V, alpha, beta); altitude: (h,);
    attitude: (theta, phi, psi).
    """

    kind: str
    stamp: float
    values: tuple[float, ...]


class InvalidSample(ValueError):
    """A message that cannot be used; `reason` is a short counter key."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(detail or reason)
        self.reason = reason


def validate(sample: Sample) -> None:
    """Raise InvalidSample for non-finite or absurd values (NaN allowed in air_data channels)."""
    v = sample.values
    if not math.isfinite(sample.stamp):
        raise InvalidSample("bad_stamp")
    if sample.kind == "imu":
        ax, ay, az, p, q, r = v
        # a sum is finite only if every term is (and no overflow): one check on the hot path
        if not math.isfinite(ax + ay + az + p + q + r):
            if not all(math.isfinite(x) for x in v):
                raise InvalidSample("non_finite")
            raise InvalidSample("out_of_range")  # finite terms whose sum overflows
        lim_a, lim_w = _IMU_ACCEL, _IMU_RATE
        if (abs(ax) > lim_a or abs(ay) > lim_a or abs(az) > lim_a or abs(p) > lim_w
                or abs(q) > lim_w or abs(r) > lim_w):
            raise InvalidSample("out_of_range")
    elif sample.kind == "air_data":
        if any(math.isinf(x) for x in v):
            raise InvalidSample("non_finite")
        V, al, be = v
        lo, hi = LIMITS["airspeed"]
        if (math.isfinite(V) and not lo <= V <= hi) or any(
            math.isfinite(a) and abs(a) > LIMITS["angle"] for a in (al, be)
        ):
            raise InvalidSample("out_of_range")
        if all(math.isnan(x) for x in v):
            raise InvalidSample("empty")
    elif sample.kind == "altitude":
        if not math.isfinite(v[0]):
            raise InvalidSample("non_finite")
        lo, hi = LIMITS["altitude"]
        if not lo <= v[0] <= hi:
            raise InvalidSample("out_of_range")
    elif sample.kind == "attitude":
        if not all(math.isfinite(x) for x in v[:2]):
            raise InvalidSample("non_finite")
    else:
        raise InvalidSample("unknown_kind")


@dataclass
class SequencerStats:
    """Counts per input kind (messages, processed, rejected by reason) and events."""

    received: dict[str, int] = field(default_factory=lambda: dict.fromkeys(KINDS, 0))
    processed: dict[str, int] = field(default_factory=lambda: dict.fromkeys(KINDS, 0))
    rejected: dict[str, dict[str, int]] = field(default_factory=lambda: {k: {} for k in KINDS})
    reordered: int = 0
    time_jumps: int = 0
    resets: int = 0

    def reject(self, kind: str, reason: str) -> None:
        table = self.rejected.setdefault(kind, {})
        table[reason] = table.get(reason, 0) + 1

    def rejected_total(self, kind: str) -> int:
        return sum(self.rejected.get(kind, {}).values())


class Sequencer:
    """Feeds a FlightEstimator in stamp order; calls on_estimate after every new IMU step."""

    def __init__(
        self,
        estimator: FlightEstimator,
        reorder_window: float,
        on_estimate: Callable[[Estimate], None] | None = None,
        on_event: Callable[[str, str], None] | None = None,
    ) -> None:
        self.estimator = estimator
        self.window = float(reorder_window)
        self.on_estimate = on_estimate
        self.on_event = on_event
        self.stats = SequencerStats()
        # checkpoints every quarter window bound the cost of checkpointing and of going back
        self._cp_spacing = 0.25 * self.window
        self.watermark = -math.inf  # newest processed stamp (s)
        # newest processed IMU stamp: the estimate's time. Measurements stamped after it
        # wait in the estimator's queue, so only it decides what is in order (a
        # measurement source running ahead of the IMU must not make IMU samples look old)
        self._imu_mark = -math.inf
        # history for re-sequencing: checkpoints before each IMU step, samples since
        self._history: deque[tuple[tuple[float, int], int, dict[str, Any]]] = deque()
        self._recent: deque[tuple[int, Sample]] = deque()
        self._n_done = 0  # samples processed so far (positions in _recent)
        self._holding = False
        self._last_stamp: dict[str, float] = {}

    # ------------------------------------------------------------------ public
    def push(self, sample: Sample) -> None:
        """Take one sample in arrival order."""
        st = self.stats
        st.received[sample.kind] = st.received.get(sample.kind, 0) + 1
        try:
            validate(sample)
        except InvalidSample as exc:
            st.reject(sample.kind, exc.reason)
            return
        last = self._last_stamp.get(sample.kind)
        if last is not None and sample.stamp == last:
            st.reject(sample.kind, "duplicate")
            return
        key = (sample.stamp, _ORDER[sample.kind])
        # Equal stamps are in order: the estimator applies a measurement stamped at
        # the current estimate time before the next propagation.
        if sample.stamp >= self._imu_mark:
            self._holding = False
            self._last_stamp[sample.kind] = sample.stamp
            self._process(sample, key, emit=True)
            return
        if self._holding:
            st.reject(sample.kind, "time_jump_hold")
            return
        behind = self._imu_mark - sample.stamp
        if sample.kind == "imu" and behind > self.window:
            self._time_jump(sample, behind)
            return
        if behind > self.window:
            st.reject(sample.kind, "late")
            return
        if any(s.kind == sample.kind and s.stamp == sample.stamp for _, s in self._recent):
            st.reject(sample.kind, "duplicate")
            return
        self._resequence(sample, key)

    def flush(self) -> None:
        """Nothing is buffered ahead of processing; kept for symmetry with a stream end."""

    # --------------------------------------------------------------- internals
    def _process(self, sample: Sample, key: tuple[float, int], emit: bool) -> None:
        if sample.kind == "imu":
            self._imu_mark = max(self._imu_mark, sample.stamp)
        if self.window > 0.0:
            self._remember(sample, key)
            if sample.kind == "imu":
                self._trim(sample.stamp)
        self.watermark = max(self.watermark, sample.stamp)
        self.stats.processed[sample.kind] += 1
        self._dispatch(sample, emit)

    def _remember(self, sample: Sample, key: tuple[float, int]) -> None:
        """Checkpoint before an IMU step (every quarter window), keep the sample for a redo."""
        if not self._history:  # the very first sample: a checkpoint before everything
            self._history.append(((-math.inf, 0), self._n_done, self.estimator.checkpoint()))
        elif sample.kind == "imu" and sample.stamp - self._history[-1][0][0] >= self._cp_spacing:
            self._history.append((key, self._n_done, self.estimator.checkpoint()))
        self._recent.append((self._n_done, sample))
        self._n_done += 1

    def _dispatch(self, sample: Sample, emit: bool) -> None:
        est = self.estimator
        v = sample.values
        if sample.kind == "imu":
            e = est.on_imu(sample.stamp, np.array(v, float))
            if emit and e is not None and self.on_estimate is not None:
                self.on_estimate(e)
        elif sample.kind == "air_data":
            est.on_air_data(sample.stamp, *v)
        elif sample.kind == "altitude":
            est.on_altitude(sample.stamp, v[0])
        else:
            est.on_attitude(sample.stamp, *v)

    def _trim(self, now: float) -> None:
        horizon = now - self.window - 1e-9
        # keep at least one checkpoint at or before the horizon
        while len(self._history) > 1 and self._history[1][0][0] < horizon:
            self._history.popleft()
        if self._history:
            first = self._history[0][1]
            while self._recent and self._recent[0][0] < first:
                self._recent.popleft()

    def _resequence(self, sample: Sample, key: tuple[float, int]) -> None:
        """Go back to the last checkpoint before `key`; process what came since in stamp order."""
        idx = None
        for i in range(len(self._history) - 1, -1, -1):
            if self._history[i][0] <= key:
                idx = i
                break
        if idx is None:
            self.stats.reject(sample.kind, "late")
            return
        _, n_at, cp = self._history[idx]
        redo = sorted(
            [s for n, s in self._recent if n >= n_at] + [sample],
            key=lambda s: (s.stamp, _ORDER[s.kind]),
        )
        while self._recent and self._recent[-1][0] >= n_at:
            self._recent.pop()
        while len(self._history) > idx:
            self._history.pop()
        self._n_done = n_at
        self.estimator.restore(cp)
        self.stats.reordered += 1
        self.stats.processed[sample.kind] += 1
        for s in redo:
            self._remember(s, (s.stamp, _ORDER[s.kind]))
            self._dispatch(s, emit=False)
        # steps already reported are not reported again; the next IMU step carries the correction

    def _time_jump(self, sample: Sample, behind: float) -> None:
        st = self.stats
        st.time_jumps += 1
        policy = str(self.estimator.params.get("time_jump_policy", "reset"))
        if policy == "reset":
            st.resets += 1
            self.estimator.reset()
            self._history.clear()
            self._recent.clear()
            self.watermark = -math.inf
            self._imu_mark = -math.inf
            self._last_stamp.clear()
            if self.on_event:
                self.on_event("time_jump", f"stamps jumped back {behind:.3f} s: estimate reset")
            self._process(sample, (sample.stamp, _ORDER[sample.kind]), emit=True)
        else:
            self._holding = True
            st.reject(sample.kind, "time_jump_hold")
            if self.on_event:
                self.on_event("time_jump", f"stamps jumped back {behind:.3f} s: holding")
