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
from typing import Any, NamedTuple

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
_AIRSPEED = LIMITS["airspeed"]
_ANGLE = LIMITS["angle"]


class Sample(NamedTuple):
    """A converted input: kind in KINDS, stamp (s), values (FRD / aerospace, SI).

    imu: (ax, ay, az, p, q, r); air_data: (V, alpha, beta); altitude: (h,);
    attitude: (theta, phi, psi). Immutable (a named tuple: cheap to make, one per message).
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
        lim_a, lim_w = _IMU_ACCEL, _IMU_RATE
        # one chain of comparisons on the hot path: a NaN fails every comparison
        if not (abs(ax) <= lim_a and abs(ay) <= lim_a and abs(az) <= lim_a
                and abs(p) <= lim_w and abs(q) <= lim_w and abs(r) <= lim_w):
            if not all(math.isfinite(x) for x in v):
                raise InvalidSample("non_finite")
            raise InvalidSample("out_of_range")
    elif sample.kind == "air_data":
        V, al, be = v
        if math.isinf(V) or math.isinf(al) or math.isinf(be):
            raise InvalidSample("non_finite")
        lo, hi = _AIRSPEED
        lim = _ANGLE
        if ((math.isfinite(V) and not lo <= V <= hi) or (math.isfinite(al) and abs(al) > lim)
                or (math.isfinite(be) and abs(be) > lim)):
            raise InvalidSample("out_of_range")
        if math.isnan(V) and math.isnan(al) and math.isnan(be):
            raise InvalidSample("empty")
    elif sample.kind == "altitude":
        if not math.isfinite(v[0]):
            raise InvalidSample("non_finite")
        lo, hi = LIMITS["altitude"]
        if not lo <= v[0] <= hi:
            raise InvalidSample("out_of_range")
    elif sample.kind == "attitude":
        if not (math.isfinite(v[0]) and math.isfinite(v[1])):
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
        # checkpoints every half window bound the cost of checkpointing and of going back
        self._cp_spacing = 0.5 * self.window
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
        kind, stamp, _ = sample
        st = self.stats
        st.received[kind] = st.received.get(kind, 0) + 1
        try:
            validate(sample)
        except InvalidSample as exc:
            st.reject(kind, exc.reason)
            return
        if stamp == self._last_stamp.get(kind):
            st.reject(kind, "duplicate")
            return
        # Equal stamps are in order: the estimator applies a measurement stamped at
        # the current estimate time before the next propagation.
        if stamp >= self._imu_mark:
            self._holding = False
            self._last_stamp[kind] = stamp
            self._process(sample, emit=True)
            return
        if self._holding:
            st.reject(kind, "time_jump_hold")
            return
        behind = self._imu_mark - stamp
        if kind == "imu" and behind > self.window:
            self._time_jump(sample, behind)
            return
        if behind > self.window:
            st.reject(kind, "late")
            return
        if any(s.kind == kind and s.stamp == stamp for _, s in self._recent):
            st.reject(kind, "duplicate")
            return
        self._resequence(sample, (stamp, _ORDER[kind]))

    def flush(self) -> None:
        """Nothing is buffered ahead of processing; kept for symmetry with a stream end."""

    # --------------------------------------------------------------- internals
    def _process(self, sample: Sample, emit: bool) -> None:
        kind, stamp, _ = sample
        if kind == "imu" and stamp > self._imu_mark:
            self._imu_mark = stamp
        if self.window > 0.0:
            self._remember(sample)
        if stamp > self.watermark:
            self.watermark = stamp
        self.stats.processed[kind] += 1
        self._dispatch(sample, emit)

    def _remember(self, sample: Sample) -> None:
        """Checkpoint before an IMU step (every half window), keep the sample for a redo.

        What is older than the window is dropped when a checkpoint is added."""
        kind, stamp, _ = sample
        hist = self._history
        if not hist:  # the very first sample: a checkpoint before everything
            hist.append(((-math.inf, 0), self._n_done, self.estimator.checkpoint()))
        elif kind == "imu" and stamp - hist[-1][0][0] >= self._cp_spacing:
            hist.append(((stamp, _ORDER[kind]), self._n_done, self.estimator.checkpoint()))
            self._trim(stamp)
        self._recent.append((self._n_done, sample))
        self._n_done += 1

    def _dispatch(self, sample: Sample, emit: bool) -> None:
        kind, stamp, v = sample
        est = self.estimator
        if kind == "imu":
            e = est.on_imu(stamp, np.array(v, float))
            if emit and e is not None and self.on_estimate is not None:
                self.on_estimate(e)
        elif kind == "air_data":
            est.on_air_data(stamp, *v)
        elif kind == "altitude":
            est.on_altitude(stamp, v[0])
        else:
            est.on_attitude(stamp, *v)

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
            self._remember(s)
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
            self._process(sample, emit=True)
        else:
            self._holding = True
            st.reject(sample.kind, "time_jump_hold")
            if self.on_event:
                self.on_event("time_jump", f"stamps jumped back {behind:.3f} s: holding")
