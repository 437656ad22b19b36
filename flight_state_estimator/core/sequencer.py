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
passes the old stamps again, as `time_jump_policy` says (a jump forward on every
topic is the estimator's: FlightEstimator restarts the motion states on it).

Re-sequencing is exact but costs a return to a checkpoint and a redo, and the late IMU
sample's own estimate comes after a later one was reported. When IMU samples keep
arriving out of order (a jittered transport), the sequencer holds the incoming samples
for as long as they were late (``hold``, at most the window) and processes them in
stamp order: no redo, every IMU sample's estimate in order, at the cost of that much
latency while the jitter lasts (HOLD_QUIET s of stamps without a late IMU sample end
it). A stamp that is not after 1970 (zero or negative: an unset clock) is dropped
("bad_stamp").

A caller that knows its input comes in stamp order (the offline replay, which starts
again with checkpoints when it does not) can turn the checkpoints off (``history``
False): the first sample that would need them (to be re-sequenced) raises
:class:`HistoryNeeded` instead. Checkpoints are never read unless a sample is
re-sequenced, so the estimates are the same either way.

About 650 lines: the ordering, the hold, the time jumps and their accounting share
one queue and one checkpoint list; RateWatch (the missing-message estimate) sits here
because the sequencer is the one place every input passes in arrival order.
"""

from __future__ import annotations

import heapq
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


HOLD_MARGIN = 1.25
"""The hold covers this many times the largest lateness of an IMU sample seen."""
HOLD_QUIET = 10.0
"""s of IMU stamps without a late IMU sample after which the hold ends."""
RATE_INCREMENTS = 8
MISSING_MIN = 1.5
MISSING_MAX = 16.0
"""RateWatch: increments between these many periods are messages missing."""
BACK_TO_BACK = 0.5
"""RateWatch: a stamp increment whose message arrived less than this share of it after
the one before came ahead of its stamps (a backlog flushed): its hole is messages lost in
transit, whatever its length below time_jump_forward."""
REPORTED_KEPT = 8192
"""Stamps of the last reported estimates kept (a late IMU sample's estimate is reported
once, when ``report_late``)."""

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


class HistoryNeeded(RuntimeError):
    """A sample to re-sequence reached a Sequencer without checkpoints (``history``
    False): the caller starts again with them."""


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
_INF = math.inf
_isinf = math.isinf
_isnan = math.isnan


def check(kind: str, stamp: float, v: tuple[float, ...]) -> str | None:
    """The reason a sample is unusable (:func:`validate`'s InvalidSample reason), or None.

    A stamp must be finite and after 1970: zero (an unset header) and negative stamps
    are ``bad_stamp``."""
    if not 0.0 < stamp < math.inf:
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


class RateWatch:
    """Messages missing from one input stream, estimated from its stamps (they were lost
    before the estimator: a recorder, a transport or a queue that overflowed).

    The period is the smallest of the last RATE_INCREMENTS increments. An increment of
    more than MISSING_MIN periods counts round(increment / period) - 1 messages missing
    when it is a short hole (up to MISSING_MAX periods or ``longest``, the IMU gap bound)
    or when the message after it arrived back to back (its arrival gap shorter than
    BACK_TO_BACK times the increment: the data existed and came as a backlog, so the hole
    was dropped in transit), up to ``jump`` (time_jump_forward: a longer one is a clock
    jump). A longer hole whose arrival took as long as its stamps is a silence (a gap, the
    estimator's), not a loss. A late message inside a hole takes one back. A stream that
    slows down looks lost for RATE_INCREMENTS messages, until the period follows it; a
    back-to-back hole is never taken as a new period. Without arrival times (NaN) only
    the short holes count."""

    __slots__ = ("_arrived", "_i", "_incs", "last", "missing")

    def __init__(self) -> None:
        self.last = -math.inf
        self._arrived = math.nan
        self._incs: list[float] = []
        self._i = 0
        self.missing = 0

    def add(self, t: float, longest: float = 0.0, arrived: float = math.nan,
            jump: float = math.inf) -> None:
        """A message stamped t (s) that arrived at ``arrived`` (s, the receiver's clock;
        NaN: unknown); ``longest``: holes up to this long (s) are losses whatever their
        arrival (the IMU gap bound); ``jump``: holes this long or longer are never losses
        (the forward time-jump bound)."""
        last = self.last
        if t > last:
            d = t - last
            self.last = t
            gap = arrived - self._arrived  # NaN when either arrival is unknown
            self._arrived = arrived
            incs = self._incs
            if len(incs) < RATE_INCREMENTS:
                if d < _INF:
                    incs.append(d)
                return
            p = min(incs)
            if MISSING_MIN * p < d:
                ahead = gap < BACK_TO_BACK * d  # came faster than its stamps: a backlog
                if d < MISSING_MAX * p or d <= longest or (ahead and d < jump):
                    self.missing += round(d / p) - 1
                if ahead:  # a hole in a backlog (or a clock jump), not a new rate
                    return
            if d < _INF:  # every increment: a new rate is the period within a few
                incs[self._i] = d
                self._i = (self._i + 1) % RATE_INCREMENTS
        elif self._incs and t > last - MISSING_MAX * min(self._incs):
            if self.missing and t != last:
                self.missing -= 1
        elif t != last:  # a jump back: start again
            self.last = t
            self._arrived = arrived
            self._incs.clear()
            self._i = 0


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
    IMU sample's, re-sequenced; a late sample re-sequenced across the initialization can
    move it back): the reported times only increase, unless ``report_late``."""
    late_reported: int = 0
    """Estimates of late IMU samples reported after a later one (``report_late``)."""
    hold_s: float = 0.0
    """The current hold (s): incoming samples wait this long in stamp time (jitter)."""
    hold_max_s: float = 0.0
    """The largest hold so far."""
    held_episodes: int = 0
    """Times the hold started."""
    rates: dict[str, RateWatch] = field(default_factory=lambda: {k: RateWatch() for k in KINDS})
    """Per kind: the messages missing from its stream, estimated from its stamps."""

    @property
    def missing(self) -> dict[str, int]:
        """Messages missing before the estimator, per kind (RateWatch: an estimate)."""
        return {k: w.missing for k, w in self.rates.items()}

    def reject(self, kind: str, reason: str, n: int = 1) -> None:
        table = self.rejected.setdefault(kind, {})
        table[reason] = table.get(reason, 0) + n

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
        report_late: bool = False,
        hold: bool = True,
        history: bool = True,
    ) -> None:
        """``report_late``: the estimate of a late IMU sample (re-sequenced after a later
        one was reported) is reported too, out of stamp order, once (the replay sorts its
        rows); else it is counted as unreported. ``hold``: hold the inputs while the IMU
        arrives jittered (module text); False: always re-sequence. ``history`` False: no
        checkpoints; a sample to re-sequence raises HistoryNeeded (module text)."""
        self.estimator = estimator
        self.window = float(reorder_window)
        self.on_estimate = on_estimate
        self.on_event = on_event
        self.report_late = bool(report_late)
        self._can_hold = bool(hold) and self.window > 0.0
        self._keep = bool(history) and self.window > 0.0
        """Checkpoints and the samples since (for re-sequencing) are kept."""
        self.stats = SequencerStats()
        estimator.on_event = self._estimator_event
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
        self._reported: deque[int] = deque(maxlen=REPORTED_KEPT)  # with report_late
        self._redoing = False
        self._redo_stamp = math.nan
        # the hold (jittered IMU arrival): samples waiting, in stamp order
        self._hold = 0.0
        self._held: list[tuple[float, int, int, Sample]] = []
        self._n_held = 0  # arrival counter: the heap's tie-break
        self._imu_arrived = -math.inf  # newest IMU stamp that arrived (held or not)
        self._last_late = -math.inf  # _imu_arrived when an IMU sample last came late

    # ------------------------------------------------------------------ public
    def push(self, sample: Sample, arrived: float = math.nan) -> None:
        """Take one sample in arrival order; ``arrived``: its arrival time (s, the
        receiver's clock: the node's receive time, a bag's log time; NaN: unknown), which
        tells holes lost in a backlog from silences (RateWatch)."""
        kind, stamp, v = sample
        st = self.stats
        received = st.received
        received[kind] = received.get(kind, 0) + 1
        if kind == "imu":  # check(), inlined for the most frequent message: a good one
            ax, ay, az, p, q, r = v
            lim_a, lim_w = _IMU_ACCEL, _IMU_RATE
            good = (abs(ax) <= lim_a and abs(ay) <= lim_a and abs(az) <= lim_a
                    and abs(p) <= lim_w and abs(q) <= lim_w and abs(r) <= lim_w
                    and 0.0 < stamp < _INF)
        else:
            good = False
        if not good:
            reason = check(kind, stamp, v)
            if reason is not None:
                st.reject(kind, reason)
                return
        est = self.estimator
        st.rates[kind].add(stamp, est.imu_gap_max, arrived, est.time_jump_forward)
        last = self._last_stamp
        if stamp == last.get(kind):
            st.reject(kind, "duplicate")
            return
        if self._hold:
            self._push_held(sample)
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
            if self._keep:
                hist = self._history
                if hist and (not is_imu or stamp - hist[-1][0][0] < self._cp_spacing):
                    self._recent.append((self._n_done, sample))  # _remember, no checkpoint
                    self._n_done += 1
                else:
                    self._remember(sample)
            if stamp > self.watermark:
                self.watermark = stamp
            st.processed[kind] += 1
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
        self._out_of_order(sample)

    def _out_of_order(self, sample: Sample) -> None:
        """A sample stamped before the newest processed IMU stamp: a time-jump hold, a
        time jump, late, a duplicate, or re-sequenced (and a reason to hold)."""
        kind, stamp, _ = sample
        st = self.stats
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
        if not self._keep:
            raise HistoryNeeded(f"a {kind} sample {behind:.6f} s late needs re-sequencing")
        if any(s.kind == kind and s.stamp == stamp for _, s in self._recent):
            st.reject(kind, "duplicate")
            return
        self._resequence(sample, (stamp, _ORDER[kind]))
        if kind == "imu" and self._can_hold:
            self._late_imu(stamp)

    # ------------------------------------------------------------------ the hold
    def _late_imu(self, stamp: float) -> None:
        """An IMU sample stamped ``stamp`` came after a later one: hold the inputs as long
        as it was late (times HOLD_MARGIN, at most the window)."""
        newest = self._imu_arrived = max(self._imu_arrived, self._imu_mark)
        behind = newest - stamp
        want = min(self.window, HOLD_MARGIN * behind)
        self._last_late = newest
        if want > self._hold:
            st = self.stats
            if not self._hold:
                st.held_episodes += 1
                if self.on_event is not None:
                    self.on_event("hold", f"IMU samples arrive out of order (one {behind:.3f}"
                                  f" s late): inputs held {want:.3f} s and processed in "
                                  "stamp order")
            self._hold = want
            st.hold_s = want
            st.hold_max_s = max(st.hold_max_s, want)

    def _push_held(self, sample: Sample) -> None:
        """Hold mode: keep the sample until the IMU has arrived ``hold`` s past it, then
        process everything due in stamp order."""
        kind, stamp, _ = sample
        if stamp < self._imu_mark:  # later than the hold: as without it
            self._out_of_order(sample)
            return
        if kind == "imu":
            if stamp < self._imu_arrived:  # late, but within the hold
                if any(s.kind == "imu" and s.stamp == stamp for _, _, _, s in self._held):
                    self.stats.reject(kind, "duplicate")
                    return
                self._late_imu(stamp)
            else:
                self._imu_arrived = stamp
                self._last_stamp[kind] = stamp
        elif stamp < self._last_stamp.get(kind, -math.inf):
            if any(s.kind == kind and s.stamp == stamp for _, _, _, s in self._held):
                self.stats.reject(kind, "duplicate")
                return
        else:
            self._last_stamp[kind] = stamp
        self._n_held += 1
        heapq.heappush(self._held, (stamp, _ORDER[kind], self._n_held, sample))
        if self._imu_arrived - self._last_late > HOLD_QUIET:
            self._release(math.inf)  # the jitter is over
            self._hold = self.stats.hold_s = 0.0
        else:
            self._release(self._imu_arrived - self._hold)

    def _release(self, until: float) -> None:
        """Process the held samples stamped up to ``until``, in stamp order."""
        held = self._held
        while held and held[0][0] <= until:
            sample = heapq.heappop(held)[3]
            if sample.stamp < self._imu_mark:  # a time jump back processed meanwhile
                self._out_of_order(sample)
                continue
            self._holding = False
            self._process(sample, emit=True)

    def flush(self) -> None:
        """The stream ended (or stalled): process every held sample."""
        if self._held:
            self._release(math.inf)

    @property
    def held(self) -> int:
        """Samples waiting in the hold."""
        return len(self._held)

    def new_segment(self, reason: str = "maneuver") -> None:
        """The samples that follow are another segment of the same aircraft's flight (the
        next maneuver, the next bag): the estimator restarts its motion states from them
        and keeps its instrument errors; stamp order starts again (the new segment's stamps
        may be earlier than the last one's)."""
        self.flush()
        self._hold = self.stats.hold_s = 0.0
        self._imu_arrived = self._last_late = -math.inf
        self.estimator.restart(reason)
        self._history.clear()
        self._recent.clear()
        self.watermark = -math.inf
        self._imu_mark = -math.inf
        self._reported_t, self._reported_ns = -math.inf, -1
        self._reported.clear()
        self._last_stamp.clear()
        self._holding = False
        self.stats.segments += 1

    # --------------------------------------------------------------- internals
    def _process(self, sample: Sample, emit: bool) -> None:
        kind, stamp, _ = sample
        if kind == "imu" and stamp > self._imu_mark:
            self._imu_mark = stamp
        if self._keep:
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
        1 ns apart are the same time in float seconds); with ``report_late``, also if its
        stamp was never passed on (a late IMU sample's, out of order)."""
        t = e.t
        if t > self._reported_t or (t == self._reported_t and e.stamp_ns > self._reported_ns):
            self._reported_t, self._reported_ns = t, e.stamp_ns
            if self.report_late:
                self._reported.append(self._reported_ns)
            assert self.on_estimate is not None
            self.on_estimate(e)
        elif self.report_late and e.stamp_ns not in self._reported:
            self._reported.append(e.stamp_ns)
            self.stats.late_reported += 1
            assert self.on_estimate is not None
            self.on_estimate(e)
        elif not self._redoing or t == self._redo_stamp:  # not a step reported before
            self.stats.unreported += 1

    def _estimator_event(self, kind: str, text: str) -> None:
        """The estimator's events (a forward time jump, ...), except while re-sequencing
        (they were passed on the first time)."""
        if self.on_event is not None and not self._redoing:
            self.on_event(kind, text)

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
        # steps already reported are not reported again (the next IMU step carries the
        # correction); the late sample's own estimate is, with report_late, else it is
        # counted unreported
        self._redoing = True
        self._redo_stamp = sample.stamp if sample.kind == "imu" else math.nan
        try:
            for s in redo:
                self._remember(s)
                self._dispatch(s, emit=s is sample or self.report_late)
        finally:
            self._redoing = False

    def _time_jump(self, sample: Sample, behind: float) -> None:
        if self._held:  # what was held is from before the jump
            self._release(math.inf)
        st = self.stats
        st.time_jumps += 1
        policy = str(self.estimator.params["time_jump_policy"])
        if policy == "reset":
            self._hold = st.hold_s = 0.0
            self._imu_arrived = self._last_late = -math.inf
            st.resets += 1
            self.estimator.reset()
            self._history.clear()
            self._recent.clear()
            self.watermark = -math.inf
            self._imu_mark = -math.inf
            self._reported_t, self._reported_ns = -math.inf, -1
            self._reported.clear()
            self._last_stamp.clear()
            if self.on_event:
                self.on_event("time_jump", f"stamps jumped back {behind:.3f} s: estimate reset")
            self._process(sample, emit=True)
        else:
            self._holding = True
            st.reject(sample.kind, "time_jump_hold")
            if self.on_event:
                self.on_event("time_jump", f"stamps jumped back {behind:.3f} s: holding")
