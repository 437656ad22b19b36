"""Background relinearization of the start of a flight, in real time.

A forward EKF takes its Jacobians at its running estimate. Early in a flight the
instrument errors are still of the size of their priors, so the information from the
first maneuvers is taken in with Jacobians at the wrong point; the errors are constants,
so it is never forgotten and some sigmas end up too small (bias_alpha ANEES 1.53 on
100 simulated flights, docs/evaluation.md). The offline fix (relinearize.py) runs the
whole flight three times. Here the same is done for the first ``relinearize_after``
seconds only, while the flight goes on, and the result replaces the running estimate:

1. from its start the estimator logs its inputs (the calls it gets, in order) and its
   predicted states, with the gain G = P_xb P_bb^-1 every 10 steps;
2. ``relinearize_after`` s after initialization, with the instrument errors at their
   estimate b, the reference trajectory is the conditional mean of the states given b:
   x(t) + G(t) (b - b(t)) (what relinearize.py's pass 2, a run with the errors held at
   b, gives for a linear system; on 100 flights it gives the same result), with the
   lagged Jacobian reference's states along it, as pass 2 keeps them (models/lagged.py;
   ConditionalReference);
3. a second estimator, same prior, same noise, runs over the log from the start with
   its models expanded about that reference up to its end and the ordinary models
   after it (relinearize.py's pass 3); it follows the log until it has caught up;
4. then its state (estimate, covariance or factors, lagged Jacobian reference, pending
   measurements) replaces the live one: from there on the live filter is the
   relinearized one. After the reference's end the two passes are the same ordinary
   filter, so catching up gives exactly what swapping at the trigger would have.

The background pass advances by ``relinearize_speed`` logged IMU samples (with the
measurements between them) per live IMU sample, inside the live estimator's calls:
the work is tied to the inputs, not to the wall clock, so the replay and the node give
the same estimates. While it runs (W = relinearize_after, speed k: from W to
W k / (k - 1) after initialization) the estimator costs about k + 1 times as much per
IMU sample.

Everything here is part of the estimator's checkpoints, so re-sequencing a late sample
(sequencer.py) may go back across any step of the job, the swap included. The log is
dropped when the swap is older than any checkpoint the sequencer can still go back to.
Measured: docs/background_relinearization.md.
"""

from __future__ import annotations

import bisect
from collections.abc import Callable
from typing import Any

import numpy as np

from .models.lagged import LaggedJacobianOutputs
from .names import AUG_NAMES, N_AUG, N_INPUT, N_STATE
from .reference import Growing, ReferenceTrajectory
from .stamps import Stamp, stamp_with_ns

__all__ = ["BackgroundRelinearization", "Log", "ReferenceRecorder"]

RECORD_JUMP_SIGMA = 1.0
"""A swap's moves of instrument errors are recorded (counters.swap_jumps) from this many
combined sigmas on, besides the element it moved most; the verdict judges them at its own
SWAP_JUMP_SIGMA (3)."""

IMU, AIR, ALT, ATT = range(4)
"""Log entry kinds: the FlightEstimator call each entry repeats."""

OFF_PARAMS = {"relinearize": False, "relinearize_after": 0.0}
"""The background passes never start passes of their own."""


class Log:
    """The estimator's inputs since its last reset, in call order, in numpy arrays (no
    Python object per entry: nothing for the garbage collector to walk through).

    Row i of ``values``: (kind, t, up to 6 values); ``ns[i]``: the exact stamp in
    integer nanoseconds when t was a stamps.Stamp, else -1. Parameter changes are
    kept apart as (position, name, value): applied before entry ``position``."""

    __slots__ = ("carry", "n", "ns", "params", "params0", "values")

    def __init__(self, params0: dict[str, Any],
                 carry: tuple[np.ndarray, np.ndarray] | None = None,
                 capacity: int = 1 << 12) -> None:
        self.values = np.empty((capacity, 8))
        self.ns = np.empty(capacity, np.int64)
        self.n = 0
        self.params: list[tuple[int, str, Any]] = []
        self.params0 = dict(params0)
        """The parameters at the start."""
        self.carry = carry
        """The instrument errors and covariance the start began with (a restart's), or
        None (their prior)."""

    def __len__(self) -> int:
        return self.n

    def add(self, kind: int, t: float, values: Any) -> None:
        """Append one input (values: a sequence of up to 6 floats)."""
        i = self.n
        if i == self.ns.size:
            self.values = np.concatenate([self.values, np.empty_like(self.values)])
            self.ns = np.concatenate([self.ns, np.empty_like(self.ns)])
        row = self.values[i]
        row[0] = kind
        row[1] = t
        if kind == IMU:
            row[2:] = values
        elif kind == ALT:
            row[2] = values
        else:
            row[2:5] = values
        self.ns[i] = t.ns if isinstance(t, Stamp) else -1
        self.n = i + 1

    def add_param(self, name: str, value: Any) -> None:
        self.params.append((self.n, name, value))

    def truncate(self, n: int) -> None:
        """Back to the first n entries (a restore). Parameter changes after them are
        kept, at position n: parameters are not part of checkpoints, they stay changed."""
        if n >= self.n:
            return
        self.n = n
        self.params = [(min(pos, n), name, value) for pos, name, value in self.params]

    def feed(self, est: Any, i: int) -> bool:
        """Repeat entry i on ``est`` (a FlightEstimator); True if it was an IMU sample."""
        row = self.values[i]
        kind = int(row[0])
        ns = int(self.ns[i])
        t = float(row[1])
        if ns >= 0:  # the same float, with its exact nanoseconds
            t = stamp_with_ns(t, ns)
        if kind == IMU:
            est.on_imu(t, row[2:].copy())
            return True
        if kind == AIR:
            est.on_air_data(t, float(row[2]), float(row[3]), float(row[4]))
        elif kind == ALT:
            est.on_altitude(t, float(row[2]))
        else:
            est.on_attitude(t, float(row[2]), float(row[3]), float(row[4]))
        return False


def apply_param(est: Any, name: str, value: Any) -> None:
    """A logged parameter change, on a background estimator."""
    if name not in OFF_PARAMS:
        est.set_param(name, value)


class ReferenceRecorder:
    """The live filter's predicted states, the inputs of its steps and, every
    ``gain_every`` steps, the gain G = P_xb P_bb^-1 (6 x 21) that maps an
    instrument-error change onto the states.

    At the trigger, the reference is the conditional mean of the states given the
    instrument errors at their current estimate b: x(t) + G(t) (b - b(t)), which is what
    a second pass with the errors held at b gives for a linear system (relinearize.py's
    pass 2, measured to give the same result: docs/background_relinearization.md).
    ``lagged`` (the live filter's lagged Jacobian reference, or None when it is off): the
    reference's states are then a copy of it run along that conditional mean."""

    def __init__(self, gain_every: int = 10,
                 lagged: LaggedJacobianOutputs | None = None) -> None:
        self.rows = Growing(1 + N_AUG)  # gain index, z
        self.inputs = Growing(N_INPUT)  # the input of the step that ended at each row
        self.gains: list[np.ndarray] = []
        self.gain_every = int(gain_every)
        self._since = 0
        self.lagged = lagged

    def add(self, t: float, z: np.ndarray, u: np.ndarray, filt: Any) -> None:
        """Record (copies of) the predicted z at t and the input u of the step to it;
        ``filt`` gives the covariance for a new gain."""
        if not self.gains or self._since >= self.gain_every:
            self.gains.append(_gain(filt))
            self._since = 0
        self._since += 1
        t = float(t)
        last = self.rows.last_t()
        if last is not None and t <= last:  # re-sequencing went back: the newest wins
            self.rows.drop_from(t)
            self.inputs.drop_from(t)
        self.rows.append(t, z, lead=len(self.gains) - 1)
        self.inputs.append(t, u)

    def checkpoint(self) -> tuple[int, int, int]:
        return (self.rows.n, len(self.gains), self._since)

    def restore(self, cp: tuple[int, int, int]) -> None:
        self.rows.n, n_gains, self._since = cp
        self.inputs.n = self.rows.n
        del self.gains[n_gains:]

    def reference(self, errors: np.ndarray) -> ReferenceTrajectory | None:
        """The reference trajectory with the instrument errors at ``errors``; None if
        nothing was recorded. Its rows are made when the pass asks for them: building all
        at once would stall the live estimator (37,500 rows for 30 s at 1 kHz)."""
        if not self.rows.n:
            return None
        t, rows = self.rows.arrays()
        lag = self.lagged
        if lag is not None:  # a fresh one: each reference runs its own
            lag = LaggedJacobianOutputs(lag.base, lag.g, lag.interval)
        return ConditionalReference(t.copy(), rows.copy(), np.array(self.gains), errors,
                                    self.inputs.arrays()[1].copy(), lag)


class ConditionalReference(ReferenceTrajectory):
    """A ReferenceTrajectory whose row k is x_k + G_k (b - b_k), made on demand (``at``).

    ``rows``: (K, 1 + 27) gain index and recorded z; ``gains``: (n, 6, 21); ``errors``: b.
    With ``lagged`` (a LaggedJacobianOutputs) and ``inputs`` (K, 6), the input of the step
    to each row, the rows' states are instead those of ``lagged`` run along that mean with
    the errors at b: reset to it every interval, propagated open loop with the inputs in
    between, as relinearize.py's pass 2 records them. The predicted states carry the last
    measurements' noise: linearized about them the pass's gain is correlated with its
    innovations (the bias models/lagged.py takes out of the live filter), and it drifts
    along the trim-unobservable u - bias_V while that is still of its prior's size (a
    flight without maneuvers: bias_V -6 m/s, 2.4 sigma, in 30 s;
    docs/background_relinearization.md).
    """

    def __init__(self, t: np.ndarray, rows: np.ndarray, gains: np.ndarray,
                 errors: np.ndarray, inputs: np.ndarray | None = None,
                 lagged: LaggedJacobianOutputs | None = None) -> None:
        errors = np.array(errors, float)
        if not (np.isfinite(gains).all() and np.isfinite(errors).all()):
            raise ValueError("the recorded gains and errors must be finite")
        super().__init__(t, rows[:, 1:])  # the recorded z: validated (finite) there
        self._idx = rows[:, 0].astype(np.intp)
        self._gains = gains
        self._errors = errors
        self.valid_until = float(t[-1])
        self._last: tuple[int, np.ndarray] | None = None
        """The last row made (k, row): a predict and the updates at one stamp ask for the
        same row (up to four times at a measurement time)."""
        self._inputs = inputs
        self._lagged = lagged
        self._x = np.empty((t.size, N_STATE)) if lagged is not None else None
        self._n_lagged = 0
        """Rows of the lagged states made so far (in order; rows depend only on the
        recorded data, so a pass that goes back reuses them)."""

    def at(self, time: float) -> np.ndarray:
        """The reference at ``time`` (s), a new array."""
        k = max(bisect.bisect_right(self._t_list, float(time)) - 1, 0)
        last = self._last
        if last is not None and last[0] == k:
            return last[1].copy()
        z = self._mean(k) if self._x is None else np.concatenate(
            [self._lagged_states(k), self._errors])
        self._last = (k, z)
        return z.copy()

    def _mean(self, k: int) -> np.ndarray:
        """The conditional mean at row k."""
        rec = self.z[k]
        z = np.empty(rec.size)
        b = self._errors
        z[:N_STATE] = rec[:N_STATE] + self._gains[self._idx[k]] @ (b - rec[N_STATE:])
        z[N_STATE:] = b
        return z

    def _lagged_states(self, k: int) -> np.ndarray:
        """The lagged reference's states at row k, made up to there."""
        x, lag = self._x, self._lagged
        assert x is not None and lag is not None and self._inputs is not None
        while self._n_lagged <= k:
            j = self._n_lagged
            if j == 0:
                x[0] = self._mean(0)[:N_STATE]
            else:  # as the estimator: advanced at the step's start, reset there when due
                lag.advance(self._mean(j - 1), self._inputs[j], self.t[j] - self.t[j - 1])
                x[j] = lag.x_ref
            self._n_lagged = j + 1
        return x[k]


def _gain(filt: Any) -> np.ndarray:
    """P_xb P_bb^-1 over the free instrument errors (fixed ones: zero columns)."""
    P = filt.covariance()
    free = np.flatnonzero(np.diagonal(P)[N_STATE:] > 0.0)
    G = np.zeros((N_STATE, P.shape[0] - N_STATE))
    if free.size:
        Pbb = P[N_STATE + free[:, None], N_STATE + free]
        Pbx = P[N_STATE + free, :N_STATE]
        try:
            G[:, free] = np.linalg.solve(Pbb, Pbx).T
        except np.linalg.LinAlgError:
            G[:, free] = np.linalg.lstsq(Pbb, Pbx, rcond=None)[0].T
    return G


NIS_RATIO_MAX = 1.5
"""The swap is refused (phase ``rejected``) when the relinearized pass's NIS per degree of
freedom over the relinearized span is above this times the live filter's (or times 1,
whichever is larger): a reference so wrong that the linearized models misfit the data."""


def nis_per_dof(history: list[tuple[float, str, float, int]], t_start: float,
                t_end: float) -> float:
    """Sum of NIS / sum of dof of the updates stamped in [t_start, t_end] (nan if none)."""
    s = dof = 0.0
    for t, _, nis, m in history:
        if t > t_end:
            break
        if t >= t_start:
            s += nis
            dof += m
    return s / dof if dof else float("nan")


class BackgroundRelinearization:
    """One relinearization job: the relinearized pass over the log, then the swap.

    ``phase``: ``"running"``, ``"swapped"`` (the live estimator has the relinearized
    state), ``"rejected"`` (the relinearized pass fitted the measurements worse:
    NIS_RATIO_MAX; nothing was changed) or ``"failed"`` (no usable reference or a pass
    without estimate; nothing was changed)."""

    def __init__(self, live: Any, log: Log, recorder: ReferenceRecorder, speed: int,
                 make_pass: Callable[..., Any]) -> None:
        """``make_pass(params, reference=)``: the relinearized pass's estimator (the live
        one's class, FlightEstimator: given, so that this module needs no estimator)."""
        if live.filter is None:
            raise ValueError("the live estimator is not initialized")
        self.log = log
        self.speed = int(speed)
        self.errors = np.array(live.filter.z[N_STATE:], float)
        try:
            ref = recorder.reference(self.errors)
        except ValueError:  # not finite: no relinearization (phase "failed")
            ref = None
        self.pass3: Any = None
        self.phase = "failed"
        if ref is not None:
            self.pass3 = make_pass(dict(log.params0, **OFF_PARAMS), reference=ref)
            if log.carry is not None:  # the start of a restart: the errors it began with
                self.pass3.start_from_errors(*log.carry)
            self.pass3.emit_estimates = False  # only its filter state is used (the swap)
            self.pass3.screen_imu = False  # the log holds the samples the live one took
            self.phase = "running"
        self.pos = 0  # next log entry to feed
        self.n_params = 0  # logged parameter changes applied
        self.end_t: float | None = None if ref is not None else live.t
        self.nis: tuple[float, float] | None = None
        """(live, relinearized) NIS per dof over the relinearized span, at the swap."""
        self.jump: tuple[str, float] | None = None
        """The element the swap moved most, and by how many of its pre-swap sigmas."""

    @property
    def running(self) -> bool:
        return self.phase == "running"

    def step(self, live: Any) -> None:
        """Advance by ``speed`` logged IMU samples (and what lies between them); swap
        the state into ``live`` once the pass has caught up with it."""
        if self.phase != "running":
            return
        log = self.log
        est = self.pass3
        budget = self.speed
        end = len(log)
        while self.pos < end and budget > 0:
            self._apply_params(self.pos)
            i = self.pos
            self.pos += 1
            if log.feed(est, i):
                budget -= 1
        if self.pos >= end:
            self._apply_params(end)  # changes made after the last entry
            self._swap(live)
            self.end_t = live.t

    def _apply_params(self, pos: int) -> None:
        """The logged parameter changes made before entry ``pos``, not yet applied."""
        params = self.log.params
        while self.n_params < len(params) and params[self.n_params][0] <= pos:
            _, name, value = params[self.n_params]
            apply_param(self.pass3, name, value)
            self.n_params += 1

    def _swap(self, live: Any) -> None:
        src = self.pass3
        if (src.filter is None or live.filter is None or src.t != live.t
                or not np.isfinite(src.filter.z).all()):
            self.phase = "failed"  # cannot happen with the same inputs; never swap blind
            return
        # a guard, not a tuning: the relinearized pass must explain the measurements of
        # the relinearized span at least about as well as the live filter did
        t_end = float(src.reference.valid_until)
        hl, hs = live.nis_history, src.nis_history
        t0 = max(hl[0][0], hs[0][0]) if hl and hs else -np.inf  # the live's may be trimmed
        self.nis = (nis_per_dof(hl, t0, t_end), nis_per_dof(hs, t0, t_end))
        if self.nis[1] > NIS_RATIO_MAX * max(self.nis[0], 1.0):
            self.phase = "rejected"
            live.counters.relinearize_rejected += 1
            return
        # how far the swap moves the estimate, in the combined sigma of the two estimates
        # (the live sigma alone would count a correct move of an overconfident estimate)
        var = live.filter.variance() + src.filter.variance()
        moved = np.abs(src.filter.z - live.filter.z)
        with np.errstate(divide="ignore", invalid="ignore"):
            jump = np.where(var > 0.0, moved / np.sqrt(var), 0.0)
        k = int(np.argmax(jump))
        self.jump = (AUG_NAMES[k], float(jump[k]))
        # the element moved most, then every other instrument error moved by more than
        # RECORD_JUMP_SIGMA (most first): the verdict names those beyond its threshold
        moved_errors = [i for i in np.argsort(-jump).tolist()
                        if i != k and i >= N_STATE and jump[i] > RECORD_JUMP_SIGMA]
        live.counters.swap_jumps += [(float(live.t), AUG_NAMES[i], float(jump[i]))
                                     for i in (k, *moved_errors)]
        live.adopt(src)
        live.counters.relinearized += 1
        self.phase = "swapped"

    # --------------------------------------------------------- checkpoints
    def checkpoint(self) -> tuple[Any, ...]:
        """Everything that evolves."""
        return (self.phase, self.pos, self.n_params, self.end_t,
                self.pass3.checkpoint() if self.phase == "running" else None)

    def restore(self, cp: tuple[Any, ...]) -> None:
        self.phase, self.pos, self.n_params, self.end_t, est_cp = cp
        if est_cp is not None:
            self.pass3.restore(est_cp)

    def finished_before(self, t: float, window: float) -> bool:
        """True when the job ended (swapped or failed) longer ago than any checkpoint a
        re-sequencing can go back to (twice ``window`` plus a margin, s of stamp time):
        the log can go."""
        return self.end_t is not None and float(t) - float(self.end_t) > 2.0 * window + 0.1
