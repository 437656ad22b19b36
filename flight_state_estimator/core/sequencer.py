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
from .names import INPUT_KINDS
from .stamps import stamp_ns

KINDS = INPUT_KINDS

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
_ALTITUDE = LIMITS["altitude"]


class Sample(NamedTuple):
    """A converted input: kind in KINDS, stamp (s), values (FRD / aerospace, SI).

    imu: (ax, ay, az, p, q, r); air_data: (V, alpha, beta); altitude: (h,);
    attitude: (theta, phi, psi). Immutable (a named tuple: cheap to make, one per message).
    ``stamp`` is a :class:`~flight_state_estimator.stamps.Stamp` when it comes from a
    message (``convert``, the replay's decoder): float seconds carrying the header's
    exact integer nanoseconds, which the estimates and the output stamps keep; a plain
    float works too (its nanoseconds are then rounded from the seconds).
    """

    kind: str
    stamp: float
    values: tuple[float, ...]

    @property
    def stamp_ns(self) -> int:
        """The stamp in integer nanoseconds (exact for a Stamp)."""
        return stamp_ns(self.stamp)


class InvalidSample(ValueError):
    """A message that cannot be used; `reason` is a short counter key."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(detail or reason)
        self.reason = reason


def validate(sample: Sample) -> None:
    """Raise InvalidSample for non-finite or absurd values (NaN allowed in air_data channels)."""
    reason = check(sample.kind, sample.stamp, sample.values)
    if reason is not None:
        raise InvalidSample(reason)


_isfinite = math.isfinite
_isinf = math.isinf
_isnan = math.isnan


def check(kind: str, stamp: float, v: tuple[float, ...]) -> str | None:
    """The reason a sample is unusable (:func:`validate`'s InvalidSample reason), or None."""
    if not _isfinite(stamp):
        return "bad_stamp"
    if kind == "imu":
        ax, ay, az, p, q, r = v
        lim_a, lim_w = _IMU_ACCEL, _IMU_RATE
        # one chain of comparisons on the hot path: a NaN fails every comparison
        if not (abs(ax) <= lim_a and abs(ay) <= lim_a and abs(az) <= lim_a
                and abs(p) <= lim_w and abs(q) <= lim_w and abs(r) <= lim_w):
            if not all(_isfinite(x) for x in v):
                return "non_finite"
            return "out_of_range"
    elif kind == "air_data":
        V, al, be = v
        if _isinf(V) or _isinf(al) or _isinf(be):
            return "non_finite"
        lo, hi = _AIRSPEED
        lim = _ANGLE
        if ((_isfinite(V) and not lo <= V <= hi) or (_isfinite(al) and abs(al) > lim)
                or (_isfinite(be) and abs(be) > lim)):
            return "out_of_range"
        if _isnan(V) and _isnan(al) and _isnan(be):
            return "empty"
    elif kind == "altitude":
        if not _isfinite(v[0]):
            return "non_finite"
        lo, hi = _ALTITUDE
        if not lo <= v[0] <= hi:
            return "out_of_range"
    elif kind == "attitude":
        if not (_isfinite(v[0]) and _isfinite(v[1])):
            return "non_finite"
    else:
        return "unknown_kind"
    return None


@dataclass
class SequencerStats:
    """Counts per input kind (messages, processed, rejected by reason) and events."""

    received: dict[str, int] = field(default_factory=lambda: dict.fromkeys(KINDS, 0))
    processed: dict[str, int] = field(default_factory=lambda: dict.fromkeys(KINDS, 0))
    rejected: dict[str, dict[str, int]] = field(default_factory=lambda: {k: {} for k in KINDS})
    reordered: int = 0
    time_jumps: int = 0
    resets: int = 0
    segments: int = 1
    """Segments (maneuvers) fed: 1 plus the calls of Sequencer.new_segment."""
    unreported: int = 0
    """Estimates not reported because one at the same or a later time already was (a late
    sample re-sequenced across the initialization can move it back): the reported times
    only increase."""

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
        self._reported_t = -math.inf  # time of the newest estimate passed to on_estimate
        self._reported_ns = -1  # and its stamp in ns

    # ------------------------------------------------------------------ public
    def push(self, sample: Sample) -> None:
        """Take one sample in arrival order."""
        kind, stamp, v = sample
        st = self.stats
        received = st.received
        received[kind] = received.get(kind, 0) + 1
        if kind == "imu":  # check(), inlined for the most frequent message: a good one
            ax, ay, az, p, q, r = v
            lim_a, lim_w = _IMU_ACCEL, _IMU_RATE
            good = (abs(ax) <= lim_a and abs(ay) <= lim_a and abs(az) <= lim_a
                    and abs(p) <= lim_w and abs(q) <= lim_w and abs(r) <= lim_w
                    and _isfinite(stamp))
        else:
            good = False
        if not good:
            reason = check(kind, stamp, v)
            if reason is not None:
                st.reject(kind, reason)
                return
        last = self._last_stamp
        if stamp == last.get(kind):
            st.reject(kind, "duplicate")
            return
        # Equal stamps are in order: the estimator applies a measurement stamped at
        # the current estimate time before the next propagation.
        mark = self._imu_mark
        if stamp >= mark:
            self._holding = False
            last[kind] = stamp
            # _process(sample, emit=True), inlined: the path of (nearly) every message
            is_imu = kind == "imu"
            if is_imu and stamp > mark:
                self._imu_mark = stamp
            if self.window > 0.0:
                hist = self._history
                if hist and (not is_imu or stamp - hist[-1][0][0] < self._cp_spacing):
                    self._recent.append((self._n_done, sample))  # _remember, no checkpoint
                    self._n_done += 1
                else:
                    self._remember(sample)
            if stamp > self.watermark:
                self.watermark = stamp
            st.processed[kind] += 1
            est = self.estimator
            if is_imu:
                e = est.on_imu(stamp, np.array(v, float))
                if e is not None and self.on_estimate is not None:
                    self._report(e)
            elif kind == "air_data":
                est.on_air_data(stamp, *v)
            elif kind == "altitude":
                est.on_altitude(stamp, v[0])
            else:
                est.on_attitude(stamp, *v)
            return
        if self._holding:
            st.reject(kind, "time_jump_hold")
            return
        behind = mark - stamp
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

    def new_segment(self, reason: str = "maneuver") -> None:
        """The samples that follow are another segment of the same aircraft's flight (the
        next maneuver, the next bag): the estimator restarts its motion states from them
        and keeps its instrument errors; stamp order starts again (the new segment's stamps
        may be earlier than the last one's)."""
        self.estimator.restart(reason)
        self._history.clear()
        self._recent.clear()
        self.watermark = -math.inf
        self._imu_mark = -math.inf
        self._reported_t, self._reported_ns = -math.inf, -1
        self._last_stamp.clear()
        self._holding = False
        self.stats.segments += 1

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
                self._report(e)
        elif kind == "air_data":
            est.on_air_data(stamp, *v)
        elif kind == "altitude":
            est.on_altitude(stamp, v[0])
        else:
            est.on_attitude(stamp, *v)

    def _report(self, e: Estimate) -> None:
        """Pass e on if its stamp is after every one passed on so far (to the ns: stamps
        1 ns apart are the same time in float seconds)."""
        t = e.t
        if t > self._reported_t or (t == self._reported_t and e.stamp_ns > self._reported_ns):
            self._reported_t, self._reported_ns = t, e.stamp_ns
            assert self.on_estimate is not None
            self.on_estimate(e)
        else:
            self.stats.unreported += 1

    def _trim(self, now: float) -> None:
        horizon = now - self.window - 1e-9
        hist, recent = self._history, self._recent
        # keep at least one checkpoint at or before the horizon
        while len(hist) > 1 and hist[1][0][0] < horizon:
            hist.popleft()
        if hist:
            first = hist[0][1]
            pop = recent.popleft
            while recent and recent[0][0] < first:
                pop()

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
        policy = str(self.estimator.params["time_jump_policy"])
        if policy == "reset":
            st.resets += 1
            self.estimator.reset()
            self._history.clear()
            self._recent.clear()
            self.watermark = -math.inf
            self._imu_mark = -math.inf
            self._reported_t, self._reported_ns = -math.inf, -1
            self._last_stamp.clear()
            if self.on_event:
                self.on_event("time_jump", f"stamps jumped back {behind:.3f} s: estimate reset")
            self._process(sample, emit=True)
        else:
            self._holding = True
            st.reject(sample.kind, "time_jump_hold")
            if self.on_event:
                self.on_event("time_jump", f"stamps jumped back {behind:.3f} s: holding")
