"""The filter pass that also keeps its inputs, and the output-error fit that follows it.

:class:`RecordingEstimator` is the FlightEstimator, unchanged, keeping every sample it is
given in the order it processes them (after the sequencer's re-sequencing: a checkpoint
remembers how much was kept, a restore forgets what came after) and the first estimate
after every (re)start. :func:`segments_from_recording` cuts that record into the fit's
segments: a new maneuver (``Sequencer.new_segment``), a reset (a time jump) and an IMU gap
longer than ``imu_gap_max`` each start one (the input over a gap is unknown); each begins
at the filter's first estimate in it, which is also the fit's starting state.
:func:`fit_recorded` runs the output-error fit from the filter's final errors. Memory:
about 0.5 kB per input sample (the filter's own included).
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

from .estimator import Checkpoint, Estimate, FlightEstimator
from .names import N_STATE
from .oem import OemFit, OemOptions, fit
from .oem_data import KIND_CHANNELS, MEAS_KINDS, Segment

_IMU, _AIR, _ALT, _ATT = range(4)
_KIND_CODE = {"air_data": _AIR, "altitude": _ALT, "attitude": _ATT}


class RecordingEstimator(FlightEstimator):
    """FlightEstimator that keeps its inputs for the output-error fit (see the module)."""

    def __init__(self, params: dict[str, Any], reference: Any = None) -> None:
        self.log: list[tuple[int, float, tuple[float, ...]]] = []
        """(kind code, stamp, values) of every sample, in processing order."""
        self.starts: list[tuple[int, float, np.ndarray]] = []
        """(log position, time, state) of the first estimate after every (re)start."""
        self.breaks: list[int] = []
        """Log positions where a new maneuver (or, after a reset, a new record) begins."""
        self._fresh = True
        super().__init__(params, reference)

    def reset(self) -> None:
        super().reset()
        if self.log:
            self.breaks.append(len(self.log))
        self._fresh = True

    def restart(self, reason: str, *args: Any, **kwargs: Any) -> None:
        was = self.filter is not None
        super().restart(reason, *args, **kwargs)
        if was:
            self._fresh = True
            if reason == "maneuver":
                self.breaks.append(len(self.log))

    def checkpoint(self) -> Checkpoint:
        cp = super().checkpoint()
        cp.extra = (len(self.log), len(self.starts), len(self.breaks), self._fresh)
        return cp

    def restore(self, cp: Checkpoint) -> None:
        super().restore(cp)
        n_log, n_starts, n_breaks, self._fresh = cp.extra
        del self.log[n_log:], self.starts[n_starts:], self.breaks[n_breaks:]

    def on_imu(self, t: float, imu_frd: np.ndarray) -> Estimate | None:
        pos = len(self.log)
        self.log.append((_IMU, t, tuple(np.asarray(imu_frd, float).tolist())))
        e = super().on_imu(t, imu_frd)
        if e is not None and self._fresh:
            self.starts.append((pos, float(e.t), np.array(e.z[:N_STATE])))
            self._fresh = False
        return e

    def on_air_data(self, t: float, V: float, alpha: float, beta: float) -> None:
        self.log.append((_AIR, t, (V, alpha, beta)))
        super().on_air_data(t, V, alpha, beta)

    def on_altitude(self, t: float, h: float) -> None:
        self.log.append((_ALT, t, (h,)))
        super().on_altitude(t, h)

    def on_attitude(self, t: float, theta: float, phi: float, psi: float = np.nan) -> None:
        self.log.append((_ATT, t, (theta, phi, psi)))
        super().on_attitude(t, theta, phi, psi)

    def final_errors(self) -> np.ndarray:
        """The filter's instrument errors now (21,): the running ones, or those carried
        over a restart."""
        if self.filter is not None:
            return np.array(self.filter.z[N_STATE:], float)
        if self._carry is not None:
            return np.array(self._carry[0], float)
        raise ValueError("output-error fit: the filter never initialized")


def segments_from_recording(est: RecordingEstimator, gap_max: float) -> list[Segment]:
    """The fit's segments of a recording (see the module text); named m1, m2, ... by
    maneuver and m1.2, ... by the pieces an IMU gap cuts a maneuver into."""
    bounds = [0, *est.breaks, len(est.log)]
    out: list[Segment] = []
    for b, (a, z) in enumerate(itertools.pairwise(bounds)):
        block = est.log[a:z]
        imu = [(t, v) for k, t, v in block if k == _IMU]
        if not imu:
            continue
        stamps = [t for t, _ in imu]
        t_imu = np.array([t for t, _ in imu], float)
        u_imu = np.array([v for _, v in imu], float)
        cuts = np.flatnonzero(np.diff(t_imu) > gap_max) + 1
        starts = [(t, x) for p, t, x in est.starts if a <= p < z]
        pieces = np.split(np.arange(t_imu.size), cuts)
        for j, idx in enumerate(pieces):
            t0, t1 = t_imu[idx[0]], t_imu[idx[-1]]
            first = next(((t, x) for t, x in starts if t0 <= t <= t1), None)
            if first is None:
                continue  # the filter never started in it
            keep = idx[t_imu[idx] >= first[0]]
            if keep.size < 2:
                continue
            ta, tb = t_imu[keep[0]], t_imu[keep[-1]]
            meas: dict[str, tuple[np.ndarray, np.ndarray]] = {}
            psi = None
            for kind in MEAS_KINDS:
                code, width = _KIND_CODE[kind], len(KIND_CHANNELS[kind])
                rows = [(t, v) for k, t, v in block if k == code and ta <= t <= tb]
                if not rows:
                    continue
                t = np.array([r[0] for r in rows], float)
                v = np.array([r[1] for r in rows], float)
                meas[kind] = (t, v[:, :width])
            heading = [(t, v[2]) for k, t, v in block if k == _ATT and t <= tb]
            if heading:  # also those before the segment: the heading held at its start
                hs = np.array(heading, float)
                order = np.argsort(hs[:, 0], kind="stable")
                psi = (hs[order, 0], hs[order, 1])
            name = f"m{b + 1}" + (f".{j + 1}" if len(pieces) > 1 else "")
            out.append(Segment(t_imu[keep], u_imu[keep], meas, first[1], name, psi,
                               [stamps[i] for i in keep.tolist()]))
    return out


def fit_recorded(est: RecordingEstimator, params: dict[str, Any],
                 names: list[str] | None = None) -> tuple[OemFit, list[Segment]]:
    """The output-error fit of a recording: every segment jointly, from the filter's final
    errors and its first estimate in each segment; ``names`` renames the maneuvers."""
    segs = segments_from_recording(est, float(params["imu_gap_max"]))
    if not segs:
        raise ValueError("output-error fit: the filter never started on any segment")
    if names:
        for s in segs:
            k = int(s.name[1:].split(".")[0]) - 1
            if k < len(names):
                s.name = names[k] + s.name[len(f"m{k + 1}"):]
    opt = OemOptions(int(params["oem.max_iterations"]), float(params["oem.tolerance"]))
    return fit(segs, params, est.final_errors(), opt), segs
