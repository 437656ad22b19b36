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
   b, gives for a linear system; on 100 flights it gives the same result);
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

from typing import Any

import numpy as np

from .names import N_STATE
from .relinearize import ReferenceTrajectory, _Growing

__all__ = ["BackgroundRelinearization", "Log", "ReferenceRecorder"]

IMU, AIR, ALT, ATT, PARAM = range(5)
"""Log entry kinds: the FlightEstimator call each entry repeats."""

OFF_PARAMS = {"relinearize": False, "relinearize_after": 0.0}
"""The background passes never start passes of their own."""


class Log:
    """The estimator's inputs since its last reset: (kind, t, values) in call order."""

    __slots__ = ("entries", "params0")

    def __init__(self, params0: dict[str, Any]) -> None:
        self.entries: list[tuple[int, Any, Any]] = []
        self.params0 = dict(params0)
        """The parameters at the start (later changes are PARAM entries)."""

    def __len__(self) -> int:
        return len(self.entries)

    def truncate(self, n: int) -> None:
        """Back to the first n entries (a restore); parameter changes after them are kept,
        at the end: parameters are not part of checkpoints, they stay changed."""
        if n >= len(self.entries):
            return
        kept = [e for e in self.entries[n:] if e[0] == PARAM]
        del self.entries[n:]
        self.entries.extend(kept)


def feed(est: Any, entry: tuple[int, Any, Any]) -> None:
    """Repeat one logged call on ``est`` (a FlightEstimator)."""
    kind, t, v = entry
    if kind == IMU:
        est.on_imu(t, v)
    elif kind == AIR:
        est.on_air_data(t, *v)
    elif kind == ALT:
        est.on_altitude(t, v)
    elif kind == ATT:
        est.on_attitude(t, *v)
    else:
        name, value = v
        if name in OFF_PARAMS:
            return
        est.set_param(name, value)


class ReferenceRecorder:
    """The live filter's predicted states and, every ``gain_every`` steps, the gain
    G = P_xb P_bb^-1 (6 x 18) that maps an instrument-error change onto the states.

    At the trigger, the reference is the conditional mean of the states given the
    instrument errors at their current estimate b: x(t) + G(t) (b - b(t)), which is what
    a second pass with the errors held at b gives for a linear system (relinearize.py's
    pass 2, measured to give the same result: docs/background_relinearization.md)."""

    def __init__(self, gain_every: int = 10) -> None:
        self.rows = _Growing(1 + N_STATE + 18)  # gain index, z
        self.gains: list[np.ndarray] = []
        self.gain_every = int(gain_every)
        self._since = 0

    def add(self, t: float, z: np.ndarray, filt: Any) -> None:
        """Record the predicted z at t; ``filt`` gives the covariance for a new gain."""
        if not self.gains or self._since >= self.gain_every:
            self.gains.append(_gain(filt))
            self._since = 0
        self._since += 1
        t = float(t)
        last = self.rows.last_t()
        if last is not None and t <= last:  # re-sequencing went back: the newest wins
            self.rows.drop_from(t)
        row = np.empty(1 + z.size)
        row[0] = len(self.gains) - 1
        row[1:] = z
        self.rows.append(t, row)

    def checkpoint(self) -> tuple[int, int, int]:
        return (self.rows.n, len(self.gains), self._since)

    def restore(self, cp: tuple[int, int, int]) -> None:
        self.rows.n, n_gains, self._since = cp
        del self.gains[n_gains:]

    def reference(self, errors: np.ndarray) -> ReferenceTrajectory | None:
        """The reference trajectory with the instrument errors at ``errors``; None if
        nothing was recorded."""
        if not self.rows.n:
            return None
        t, rows = self.rows.arrays()
        idx = rows[:, 0].astype(np.intp)
        z = rows[:, 1:].copy()
        G = np.array(self.gains)[idx]  # (K, 6, 18)
        z[:, :N_STATE] += np.einsum("kij,kj->ki", G, errors[None, :] - z[:, N_STATE:])
        z[:, N_STATE:] = errors
        if not np.isfinite(z).all():
            return None
        ref = ReferenceTrajectory(t.copy(), z)
        ref.valid_until = float(t[-1])
        return ref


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


class BackgroundRelinearization:
    """One relinearization job: the relinearized pass over the log, then the swap.

    ``phase``: ``"running"``, ``"swapped"`` (the live estimator has the relinearized
    state) or ``"failed"`` (no usable reference or a pass without estimate; nothing was
    changed)."""

    def __init__(self, live: Any, log: Log, recorder: ReferenceRecorder, speed: int) -> None:
        from .estimator import FlightEstimator  # estimator imports this module

        if live.filter is None:
            raise ValueError("the live estimator is not initialized")
        self.log = log
        self.speed = int(speed)
        self.errors = np.array(live.filter.z[N_STATE:], float)
        ref = recorder.reference(self.errors)
        self.pass3: Any = None
        self.phase = "failed"
        if ref is not None:
            self.pass3 = FlightEstimator(dict(log.params0, **OFF_PARAMS), reference=ref)
            self.phase = "running"
        self.pos = 0  # next log entry to feed
        self.end_t: float | None = None if ref is not None else live.t

    @property
    def running(self) -> bool:
        return self.phase == "running"

    def step(self, live: Any) -> None:
        """Advance by ``speed`` logged IMU samples (and what lies between them); swap
        the state into ``live`` once the pass has caught up with it."""
        if self.phase != "running":
            return
        entries = self.log.entries
        est = self.pass3
        budget = self.speed
        end = len(entries)
        while self.pos < end and budget > 0:
            e = entries[self.pos]
            self.pos += 1
            feed(est, e)
            if e[0] == IMU:
                budget -= 1
        if self.pos >= end:
            self._swap(live)
            self.end_t = live.t

    def _swap(self, live: Any) -> None:
        src = self.pass3
        if (src.filter is None or live.filter is None or src.t != live.t
                or not np.isfinite(src.filter.z).all()):
            self.phase = "failed"  # cannot happen with the same inputs; never swap blind
            return
        live.filter.restore(src.filter.snapshot())
        if live._lagged is not None and src._lagged is not None:
            live._lagged.set_state(src._lagged.state())
        live._queue = list(src._queue)
        live.version += 1
        live.counters.relinearized += 1
        self.phase = "swapped"

    # --------------------------------------------------------- checkpoints
    def checkpoint(self) -> tuple[Any, ...]:
        """Everything that evolves."""
        return (self.phase, self.pos, self.end_t,
                self.pass3.checkpoint() if self.phase == "running" else None)

    def restore(self, cp: tuple[Any, ...]) -> None:
        self.phase, self.pos, self.end_t, est_cp = cp
        if est_cp is not None:
            self.pass3.restore(est_cp)

    def finished_before(self, t: float, window: float) -> bool:
        """True when the job ended (swapped or failed) longer ago than any checkpoint a
        re-sequencing can go back to (twice ``window`` plus a margin, s of stamp time):
        the log can go."""
        return self.end_t is not None and float(t) - float(self.end_t) > 2.0 * window + 0.1
