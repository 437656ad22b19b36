"""Background relinearization of the start of a flight, in real time.

A forward EKF takes its Jacobians at its running estimate. Early in a flight the
instrument errors are still of the size of their priors, so the information from the
first maneuvers is taken in with Jacobians at the wrong point; the errors are constants,
so it is never forgotten and their sigmas end up too small (bias_alpha ANEES 1.53 on
100 simulated flights, docs/evaluation.md). The offline fix (relinearize.py) runs the
whole flight three times. Here the same is done for the first ``relinearize_after``
seconds only, while the flight goes on, and the result replaces the running estimate:

1. the estimator logs its inputs (the calls it gets, in order) from its start;
2. ``relinearize_after`` s after initialization, a second estimator (``pass 2``) runs
   over the log so far with the instrument errors held at the current estimate b,
   recording the reference trajectory (as relinearize.run_passes does);
3. a third estimator (``pass 3``), same prior, same noise, runs over the log from the
   start with its models expanded about that reference up to its end, and with the
   ordinary models after it; it follows the log until it has caught up with the live
   estimator;
4. then its state (estimate, covariance, lagged Jacobian reference, pending
   measurements) replaces the live one: from there on the live filter is the
   relinearized one.

The background passes advance by ``relinearize_speed`` logged IMU samples (with the
measurements between them) per live IMU sample, inside the live estimator's calls:
the work is tied to the inputs, not to the wall clock, so the replay and the node give
the same estimates, and the node's cost per message rises by about that factor only
while the job runs (W = 60 s, speed 3: from 60 s to about 120 s after initialization).

Everything here is part of the estimator's checkpoints, so re-sequencing a late sample
(sequencer.py) may go back across any step of the job, the swap included. The log is
dropped when the swap is older than any checkpoint the sequencer can still go back to.
Measured: docs/linearization.md, *Background relinearization*.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .names import N_STATE
from .relinearize import ReferenceTrajectory, _Growing, fixed_error_params

__all__ = ["BackgroundRelinearization", "Log"]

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


def feed(est: Any, entry: tuple[int, Any, Any], skip_error_switches: bool = False) -> None:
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
        if name in OFF_PARAMS or (skip_error_switches and name.startswith("estimate.")):
            return
        est.set_param(name, value)


class BackgroundRelinearization:
    """One relinearization job: passes 2 and 3 over the log, then the swap.

    ``phase``: 2, 3, ``"swapped"`` (the live estimator has the relinearized state) or
    ``"failed"`` (a pass gave no estimate; nothing was changed)."""

    def __init__(self, live: Any, log: Log, speed: int) -> None:
        from .estimator import FlightEstimator  # estimator imports this module

        if live.filter is None:
            raise ValueError("the live estimator is not initialized")
        self.log = log
        self.speed = int(speed)
        self.n_pass2 = len(log)  # pass 2 runs over the log so far
        self.errors = np.array(live.filter.z[N_STATE:], float)
        p2 = fixed_error_params(dict(log.params0, **OFF_PARAMS), self.errors)
        self.pass2 = FlightEstimator(dict(p2, **OFF_PARAMS))
        self.pass2.on_predicted = self._keep
        self.buf = _Growing(self.errors.size + N_STATE)
        self.pass3: Any = None
        self.phase: int | str = 2
        self.pos = 0  # next log entry to feed
        self.end_t: float | None = None
        self.t_start = live.t

    # -------------------------------------------------------------- pass 2
    def _keep(self, t: float, z: np.ndarray) -> None:
        """Pass 2's reference: its lagged Jacobian reference's states if on, else the
        predicted state (as relinearize.run_passes records it)."""
        lagged = self.pass2._lagged
        if lagged is not None and lagged.x_ref is not None:
            z = z.copy()
            z[:N_STATE] = lagged.x_ref
        t = float(t)
        last = self.buf.last_t()
        if last is not None and t <= last:
            self.buf.drop_from(t)
        self.buf.append(t, z)

    def _start_pass3(self) -> bool:
        from .estimator import FlightEstimator

        if not self.buf.n:
            self.phase = "failed"
            return False
        ref = ReferenceTrajectory(*(a.copy() for a in self.buf.arrays()))
        ref.valid_until = float(ref.t[-1])
        self.pass3 = FlightEstimator(dict(self.log.params0, **OFF_PARAMS), reference=ref)
        self.phase, self.pos = 3, 0
        return True

    # ---------------------------------------------------------------- step
    def step(self, live: Any) -> None:
        """Advance by ``speed`` logged IMU samples (and what lies between them); swap
        the state into ``live`` once pass 3 has caught up with it."""
        entries = self.log.entries
        budget = self.speed
        while budget > 0 and self.phase in (2, 3):
            if self.phase == 2:
                end = self.n_pass2
                est = self.pass2
            else:
                end = len(entries)
                est = self.pass3
            while self.pos < end and budget > 0:
                e = entries[self.pos]
                self.pos += 1
                feed(est, e, skip_error_switches=self.phase == 2)
                if e[0] == IMU:
                    budget -= 1
            if self.pos >= end:
                if self.phase == 3 or not self._start_pass3():
                    if self.phase == 3:
                        self._swap(live)
                    self.end_t = live.t
                    return

    def _swap(self, live: Any) -> None:
        src = self.pass3
        if src.filter is None or live.filter is None or src.t != live.t:
            self.phase = "failed"  # cannot happen with the same inputs; never swap blind
            return
        if not np.isfinite(src.filter.z).all():
            self.phase = "failed"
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
        """Everything that evolves (the pass-3 estimator object itself too: a restore to
        before pass 3 started makes a new one)."""
        est = self.pass2 if self.phase == 2 else self.pass3 if self.phase == 3 else None
        return (self.phase, self.pos, self.buf.n, self.end_t, self.pass3,
                None if est is None else est.checkpoint())

    def restore(self, cp: tuple[Any, ...]) -> None:
        phase, pos, n_buf, end_t, pass3, est_cp = cp
        self.phase, self.pos, self.end_t, self.pass3 = phase, pos, end_t, pass3
        self.buf.n = n_buf
        if phase == 2:
            self.pass2.restore(est_cp)
        elif phase == 3:
            pass3.restore(est_cp)

    @property
    def running(self) -> bool:
        return self.phase in (2, 3)

    def finished_before(self, t: float, window: float) -> bool:
        """True when the job ended (swapped or failed) longer ago than any checkpoint a
        re-sequencing can go back to (twice ``window`` plus a margin, s of stamp time):
        the log can go."""
        return self.end_t is not None and float(t) - float(self.end_t) > 2.0 * window + 0.1
