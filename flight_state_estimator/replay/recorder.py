"""The replay's recorder: the estimator's and the sequencer's hooks during the output pass.

:class:`Recorder` takes every estimate (estimates.csv, the output bag, IMU gaps), every
sequencing event and every measurement update (innovation and NIS histories for the
report, NIS statistics against the 95 % chi-square bounds for the summary);
:class:`PassRecorder` is the silent one of the relinearization's first two passes.
"""

from __future__ import annotations

import math
import operator
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.estimate import Estimate
from ..core.names import OUTPUT_NAMES
from ..core.stats import chi2_bounds
from .sinks import CHUNK_ROWS, BagSink, CsvSink, Reservoir

MAX_GAPS_LISTED = 100
"""IMU gaps and sequencing events listed in the summary at most (the gaps are all counted)."""
INNOV_COLS = ("t", "y", "innovation", "sigma", "accepted")
_APPLIED = operator.attrgetter("applied")
_NIS = operator.attrgetter("nis")
_ACCEPTED = operator.attrgetter("accepted")
_S = operator.attrgetter("S")
_INNOVATION = operator.attrgetter("innovation")
NIS_COLS = ("t", "nis", "dof")


@dataclass
class NisStats:
    """Running NIS statistics of one kind of update (or of all)."""

    updates: int = 0
    sum_nis: float = 0.0
    sum_dof: int = 0
    sum_norm: float = 0.0
    outside: int = 0

    def as_dict(self) -> dict[str, Any]:
        n = self.updates
        if not n:
            return {"updates": 0}
        return {
            "updates": n,
            "mean": self.sum_nis / n,
            "dof": self.sum_dof / n,
            "mean_normalized": self.sum_norm / n,
            "outside_95": self.outside / n,
        }


class Recorder:
    """Estimator / sequencer hooks: CSV rows, output bag, gaps, innovations and NIS.

    The estimates come in stamp order but for a late IMU sample's (re-sequenced; the
    Sequencer's report_late), which can be up to the reorder window behind: the rows wait
    that long here and go to estimates.csv in stamp order (the output bag takes each
    estimate at once: its covariance is only valid then)."""

    def __init__(self, csv: CsvSink, bag: BagSink | None, gap_max: float,
                 window: float = 0.0) -> None:
        self.csv = csv
        self.bag = bag
        self.gap_max = gap_max
        self.window = float(window) + 1e-9
        self.last_t: float | None = None
        """The newest estimate's time."""
        self.first_t: float | None = None
        self.last: Estimate | None = None
        """The newest estimate."""
        self._rows: deque[Estimate] = deque()
        """Estimates waiting for their rows (the last reorder window's), in stamp order."""
        self._row_t: float | None = None
        """The time of the last row written."""
        self.gaps: list[dict[str, float]] = []
        self.n_gaps = 0
        self.longest_gap = 0.0
        self.events: list[dict[str, Any]] = []
        self.innov = {ch: Reservoir(len(INNOV_COLS)) for ch in OUTPUT_NAMES}
        self.nis_hist = {k: Reservoir(len(NIS_COLS)) for k in ("air_data", "altitude", "attitude")}
        self.nis = {k: NisStats() for k in (*self.nis_hist, "all")}
        bounds = [chi2_bounds(d) if d else (math.nan, math.nan)
                  for d in range(len(OUTPUT_NAMES) + 1)]
        self._bound_tables = (np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds]))
        """Two-sided 95 % chi-square bounds (lower, upper) by degrees of freedom 0..6."""
        self._pending: list[tuple[Any, ...]] = []
        self._csv_add = csv.add

    # Sequencer.on_estimate: one call per IMU step
    def on_estimate(self, e: Estimate) -> None:
        t = e.t
        bag = self.bag
        if bag is not None and t >= bag.next_t:
            bag.add(e)
        rows = self._rows
        last = self.last_t
        if last is None or t >= last:
            self.last_t = t
            self.last = e
            if self.first_t is None:
                self.first_t = t
            rows.append(e)
            horizon = t - self.window
            while rows[0].t < horizon:
                self._row(rows.popleft())
            return
        # a late IMU sample's estimate: its row in place
        if self.first_t is None or t < self.first_t:
            self.first_t = t
        i = len(rows)
        while i and rows[i - 1].t > t:
            i -= 1
        if i == 0 and self._row_t is not None and t < self._row_t:
            self._row(e)  # later than the window (cannot be): written as it comes
        else:
            rows.insert(i, e)

    def _row(self, e: Estimate) -> None:
        """One row of estimates.csv (in stamp order), and the IMU gaps between rows."""
        t = e.t
        last = self._row_t
        if last is not None:
            dt = t - last
            if dt > self.gap_max:
                self.n_gaps += 1
                self.longest_gap = max(self.longest_gap, dt)
                if len(self.gaps) < MAX_GAPS_LISTED:
                    self.gaps.append({"t": float(last), "length_s": dt})
        self._row_t = t
        self._csv_add(e)

    def end(self) -> None:
        """The input ended: every waiting row to estimates.csv."""
        rows = self._rows
        while rows:
            self._row(rows.popleft())

    def on_event(self, kind: str, text: str) -> None:
        if len(self.events) < MAX_GAPS_LISTED:
            t = None if self.last_t is None else float(self.last_t)
            self.events.append({"t": t, "event": kind, "message": text})

    # FlightEstimator.on_update: one call per measurement update (recorded at flush)
    def on_update(self, t: float, kind: str, channels: np.ndarray, y: np.ndarray, res: Any) -> None:
        self._pending.append((t, kind, channels, y, res))
        if len(self._pending) >= CHUNK_ROWS:
            self.flush()

    def flush(self) -> None:
        """NIS statistics, innovation and NIS histories of the updates since the last flush.

        Vectorized over the updates (those with the same number of channels at once); the
        sums are accumulated in update order (cumsum), and the histories get their rows in
        update order, as one update at a time would.
        """
        pend = self._pending
        if not pend:
            return
        n = len(pend)
        t_, kinds_, ch_, y_, res = zip(*pend, strict=True)
        kinds = np.array(kinds_)
        t = np.fromiter(t_, dtype=float, count=n)
        sizes = np.fromiter(map(len, ch_), dtype=np.int64, count=n)
        applied = np.fromiter(map(_APPLIED, res), dtype=bool, count=n)
        nis = np.fromiter(map(_NIS, res), dtype=float, count=n)
        dof = np.zeros(n, dtype=np.int64)
        # per channel of every update: (update, channel, y, innovation, sigma, accepted)
        parts: list[tuple[np.ndarray, ...]] = []
        for m in np.unique(sizes).tolist():
            if m == 0:
                continue
            sel = np.flatnonzero(sizes == m)
            get = operator.itemgetter(*sel.tolist()) if sel.size > 1 else (
                lambda seq, i=int(sel[0]): (seq[i],))
            grp = get(res)
            acc = np.array(list(map(_ACCEPTED, grp)), dtype=bool).reshape(sel.size, m)
            dof[sel] = acc.sum(axis=1)
            S = np.array(list(map(_S, grp)), dtype=float).reshape(sel.size, m, m)
            parts.append((np.repeat(sel, m),
                          np.concatenate(get(ch_)),
                          np.concatenate(get(y_)).astype(float, copy=False),
                          np.concatenate(list(map(_INNOVATION, grp))).astype(float, copy=False),
                          np.sqrt(np.maximum(np.diagonal(S, axis1=1, axis2=2), 0.0)).reshape(-1),
                          acc.reshape(-1)))
        good = applied & np.isfinite(nis) & (dof > 0)
        lo, hi = self._bound_tables
        d = np.where(good, dof, 0)
        out = good & ((nis < lo[d]) | (nis > hi[d]))
        for kind in (*self.nis_hist, "all"):
            sel = good if kind == "all" else good & (kinds == kind)
            if not sel.any():
                continue
            st = self.nis[kind]
            st.updates += int(sel.sum())
            st.sum_nis = float(np.cumsum(np.r_[st.sum_nis, nis[sel]])[-1])
            st.sum_dof += int(dof[sel].sum())
            st.sum_norm = float(np.cumsum(np.r_[st.sum_norm, nis[sel] / dof[sel]])[-1])
            st.outside += int(out[sel].sum())
        for kind, hist in self.nis_hist.items():
            sel = applied & (kinds == kind)
            if sel.any():
                hist.add(np.column_stack([t[sel], nis[sel], dof[sel].astype(float)]))
        if parts:
            upd, ch, y, nu, sd, acc = (np.concatenate(c) for c in zip(*parts, strict=True))
            order = np.argsort(upd, kind="stable")  # update order, channels in their order
            upd, ch = upd[order], ch[order]
            rows = np.column_stack([t[upd], y[order], nu[order], sd[order],
                                    acc[order].astype(float)])
            for c in np.unique(ch).tolist():
                self.innov[OUTPUT_NAMES[c]].add(rows[ch == c])
        pend.clear()


class PassRecorder:
    """The recorder of a relinearization pass that writes nothing (only feed's hooks)."""

    bag = None
    first_t = None
    last_t = None

    def on_estimate(self, e: Estimate) -> None:
        pass

    def end(self) -> None:
        pass

    def on_event(self, kind: str, text: str) -> None:
        pass

    def on_update(self, t: float, kind: str, channels: np.ndarray, y: np.ndarray,
                  res: Any) -> None:
        pass
