"""Fixed-interval smoothing of the filter's pass (Rauch-Tung-Striebel, the two-step method).

The filter runs forward as always; :class:`RtsRecorder` watches it and keeps, for every
row (an estimate the filter reports: one per IMU sample), the backward kernel
p(z_j | z_{j+1}, data up to t_{j+1}) = N(m_j + G_j (z_{j+1} - zp_j), D_j):

- zp_j, Pp_j: the filter's prediction at row j+1 (before the measurements at t_{j+1});
- B = Cov(z_j, z_c | data so far), carried from row j to row j+1 through every time update
  (B <- B A^T, A = dz_next/dz of the process model at the recorded point) and every
  measurement update between them (seen as a change of the filter's state: with the
  prior (zc, Pc) and the posterior (z+, P+), Gu = B Pc^-1, m += Gu (z+ - zc),
  S -= Gu (Pc - P+) Gu^T, B = Gu P+, which is the Kalman update of the joint density);
- G_j = B Pp_j^-1 (Cholesky solve on the elements with a variance: fixed ones have none),
  D_j = S - G_j B^T, m_j = E[z_j | data up to t_{j+1}].

Measurements between two rows are folded into row j this way, so nothing is kept per time
update; the gains are formed during the pass in float64 from the filter's own
covariances, and only the kernel is stored (``storage``: float32 or float64). The backward
pass is then z_s,j = m_j + G_j (z_s,j+1 - zp_j), P_s,j = D_j + G_j P_s,j+1 G_j^T; the
last row's kernel is the filter's own estimate, so the smoothed last row equals it.

Restarts. A restart of the motion states (a new maneuver, an IMU gap, a forward time
jump) carries the instrument errors b and their covariance on; the new start depends on
the old record only through b. The recorder links the two: with R = Cov(z_j, b) P_bb^-1
at the restart, the new start's information reaches row j through b alone
(m += R (b+ - b), S -= R (P_bb - P+_bb) R^T, B = R P+[b, :]). So the smoothed errors of an
earlier maneuver use the later maneuvers' data too, and the carry-over is kept (the
smoothed errors at a restart equal the next maneuver's). A reset (a time jump back, which
starts the errors again from their prior) breaks the chain: the rows before it are
smoothed on their own. A replacement of the filter's state without a measurement (the
background relinearization's swap) is taken like a measurement update at that point.

Guards: a prediction covariance that is not positive definite where it has variances
(Cholesky fails) gives no gain: that row keeps its own (fold-smoothed) value and the
chain is cut there, counted in ``fallbacks``. Exactness: for a linear-Gaussian model and
the ``ekf`` filter this is the RTS smoother (equal to the batch least-squares solution).
The joint filters also correct b in their time update: their plain prediction is
recorded and the correction folded in like a measurement (an approximation).

Memory: per row two float64 vectors and an n x n gain plus a triangle in ``storage``
(27 states, float32: 4.9 kB per row), beyond a budget in a temporary file.

About 500 lines: the recorder, the kernels' storage, the backward pass and the recording
estimator share one kernel layout and one set of invariants (what a checkpoint holds,
which rows are linked), so they stay together; docs/design/smoother.md has the method.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from typing import Any

import numpy as np

from .estimate import Estimate
from .estimator import Checkpoint, FlightEstimator
from .filters.base import chol_solve
from .names import N_AUG, N_STATE

CHUNK_ROWS = 256
"""Rows per storage chunk (the record grows by chunks; a restore drops rows)."""
JOINT_FILTERS = ("joint", "joint_ud")
"""The filters whose time update also corrects b with the last measurement (eqs. 13-18):
the recorder takes their plain prediction and their correction like a measurement."""


def gain(B: np.ndarray, P: np.ndarray) -> np.ndarray | None:
    """B P^-1 by a Cholesky solve on the elements of P with a positive variance (the other
    columns are 0); None if that part of P is not positive definite."""
    d = np.diagonal(P)
    if d.min() > 0.0:  # the common case: every element has a variance
        try:
            X = chol_solve(P, B.T)
        except np.linalg.LinAlgError:
            return None
        return X.T.copy() if math.isfinite(X.sum()) else None
    active = np.flatnonzero(d > 0.0)
    G = np.zeros_like(B)
    if active.size == 0:
        return G
    try:
        X = chol_solve(P[np.ix_(active, active)], B[:, active].T)
    except np.linalg.LinAlgError:
        return None
    if not math.isfinite(X.sum()):
        return None
    G[:, active] = X.T
    return G


def _sym(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + P.T)


def plain_prediction(z: np.ndarray, P: np.ndarray, step: tuple[np.ndarray, ...],
                     fixed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The covariance form's time update of (z, P) with a process model's
    ``propagate`` result ``step`` = (z_next, A, Gamma, q): (z_next, A P A^T + Gamma
    diag(q) Gamma^T), the fixed elements held (their value, no variance)."""
    z_next, A, Gamma, q = (np.asarray(a, float) for a in step)
    z_next = np.array(z_next, float)
    Gq = Gamma * q
    Pn = _sym(A @ P @ A.T + Gq @ Gamma.T)
    if fixed.any():
        z_next[fixed] = z[fixed]
        Pn[fixed, :] = 0.0
        Pn[:, fixed] = 0.0
    return z_next, Pn


class KernelStore:
    """The rows' backward kernels (m, zp, G, D, linked) in chunks of CHUNK_ROWS rows: the
    first ``ram_bytes`` in memory, the rest written to a temporary file as each chunk is
    complete (read back a chunk at a time; deleted when the store is closed or dropped), so
    the memory is bounded whatever the flight's length."""

    def __init__(self, n: int, dtype: np.dtype, ram_bytes: float) -> None:
        self.n = n
        self.dtype = np.dtype(dtype)
        self.iu = np.triu_indices(n)
        self._flat = np.ravel_multi_index(self.iu, (n, n))
        """The upper triangle's positions in a flattened (n, n) matrix."""
        self._row_type = np.dtype([("m", float, (n,)), ("zp", float, (n,)),
                                   ("G", self.dtype, (n, n)),
                                   ("D", self.dtype, (self.iu[0].size,)), ("linked", bool)])
        chunk = self._row_type.itemsize * CHUNK_ROWS
        self._ram_chunks = int(ram_bytes // chunk) if math.isfinite(ram_bytes) else 2**62
        self._file: Any = None
        self._chunks: list[np.ndarray | None] = []
        """Per chunk its rows, or None: in the temporary file."""
        self._cache: tuple[int, np.ndarray | None] = (-1, None)
        """The last chunk read back from the file."""
        self._own: dict[int, np.ndarray] = {}
        """D of the unlinked rows in float64 (few: the last row, cuts): the last row is
        the filter's own estimate exactly."""
        self.rows = 0

    def _new_chunk(self, k: int) -> np.ndarray:
        """Chunk k (zeros); the earlier chunks beyond the budget but the last go to the file."""
        if k >= self._ram_chunks:
            for j in range(self._ram_chunks, k - 1):
                if self._chunks[j] is not None:
                    self._write(j)
        return np.zeros(CHUNK_ROWS, self._row_type)

    def _offset(self, k: int) -> int:
        return (k - self._ram_chunks) * CHUNK_ROWS * self._row_type.itemsize

    def _write(self, k: int) -> None:
        """Chunk k to the temporary file (written once: a chunk is complete when the next
        one starts), out of memory."""
        if self._file is None:
            self._file = tempfile.TemporaryFile(prefix="fse_smoother_")
        self._file.seek(self._offset(k))
        self._chunks[k].tofile(self._file)
        self._chunks[k] = None

    def _read(self, k: int) -> np.ndarray:
        """Chunk k, from memory or from the file."""
        ch = self._chunks[k]
        if ch is not None:
            return ch
        if self._cache[0] != k:
            self._file.seek(self._offset(k))
            self._cache = (k, np.fromfile(self._file, self._row_type, CHUNK_ROWS))
        return self._cache[1]

    def append(self, m: np.ndarray, zp: np.ndarray | None, G: np.ndarray | None,
               D: np.ndarray) -> None:
        """One row's kernel; G None: no link to the next row (the row's own value)."""
        k, i = divmod(self.rows, CHUNK_ROWS)
        if k == len(self._chunks):
            self._chunks.append(self._new_chunk(k))
        ch = self._chunks[k]
        assert ch is not None  # the last chunk is always in memory
        rec = ch[i]
        rec["m"] = m
        rec["D"] = D.ravel().take(self._flat)
        rec["linked"] = G is not None
        if G is not None:
            assert zp is not None
            rec["zp"] = zp
            rec["G"] = G
        else:
            self._own[self.rows] = np.array(D, float)
        self.rows += 1

    def truncate(self, rows: int) -> None:
        """Forget the rows from ``rows`` on (a restore)."""
        self.rows = min(self.rows, rows)
        keep = -(-self.rows // CHUNK_ROWS)  # chunks holding rows
        del self._chunks[keep:]
        if keep and self._chunks[-1] is None:  # rows are appended to it again
            self._chunks[-1] = self._read(keep - 1).copy()
        self._cache = (-1, None)
        for r in [r for r in self._own if r >= self.rows]:
            del self._own[r]

    def close(self) -> None:
        """Drop the rows and the temporary file."""
        self._chunks = []
        self._own = {}
        self._cache = (-1, None)
        self.rows = 0
        if self._file is not None:
            self._file.close()
            self._file = None

    @property
    def nbytes(self) -> int:
        """Bytes of the stored rows (in memory and in the file)."""
        return self.ram_bytes + self.file_bytes

    @property
    def ram_bytes(self) -> int:
        """Bytes of the rows held in memory."""
        n_ram = sum(ch is not None for ch in self._chunks)
        return (n_ram * CHUNK_ROWS * self._row_type.itemsize
                + sum(D.nbytes for D in self._own.values()))

    @property
    def file_bytes(self) -> int:
        """Bytes of the rows in the temporary file."""
        return sum(ch is None for ch in self._chunks) * CHUNK_ROWS * self._row_type.itemsize

    def row(self, r: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
        """(m, zp, G, D as a full symmetric float64 matrix, linked) of row r."""
        rec = self._read(r // CHUNK_ROWS)[r % CHUNK_ROWS]
        D = self._own.get(r)
        if D is None:
            D = np.zeros((self.n, self.n))
            D[self.iu] = rec["D"]
            D = D + np.triu(D, 1).T
        return (np.array(rec["m"]), np.array(rec["zp"]), rec["G"].astype(float), D,
                bool(rec["linked"]))


@dataclass
class Smoothed:
    """The backward pass's answer: z (rows, n), var (rows, n) and the full covariances of
    the rows asked for (``cov_rows``), in row order."""

    z: np.ndarray
    var: np.ndarray
    cov: dict[int, np.ndarray]
    negative: int = 0
    """Rows with a negative smoothed variance (written as sigma 0): none for the ekf."""


def backward(store: KernelStore, cov_rows: np.ndarray | None = None) -> Smoothed:
    """The RTS backward pass over every row of ``store`` (the last row must be unlinked:
    RtsRecorder.finish)."""
    N, n = store.rows, store.n
    z = np.empty((N, n))
    var = np.empty((N, n))
    want = set() if cov_rows is None else {int(r) for r in cov_rows}
    cov: dict[int, np.ndarray] = {}
    zn = Pn = None
    negative = 0
    for r in range(N - 1, -1, -1):
        m, zp, G, D, linked = store.row(r)
        if linked:
            assert zn is not None and Pn is not None, "the last row must be unlinked"
            zs = m + G @ (zn - zp)
            Ps = _sym(D + G @ Pn @ G.T)
        else:
            zs, Ps = np.array(m, float), D
        z[r], var[r] = zs, np.diagonal(Ps)
        negative += bool(var[r].min() < 0.0)
        if r in want:
            cov[r] = Ps
        zn, Pn = zs, Ps
    return Smoothed(z, var, cov, negative)


class RtsRecorder:
    """Keeps the backward kernels of a filter's pass (see the module). Feed it, in the
    filter's order: :meth:`before_predict`, :meth:`after_predict` around every time update,
    :meth:`row` at every estimate to smooth, :meth:`restart` / :meth:`cut` at restarts and
    resets, :meth:`finish` at the end. ``storage``: the kernels' float dtype; ``ram_bytes``:
    how much of them stays in memory (the rest goes to a temporary file). Every array it
    is given is copied or not modified (so a checkpoint holds references only)."""

    def __init__(self, n: int, storage: np.dtype, ram_bytes: float) -> None:
        self.n = n
        self.store = KernelStore(n, storage, ram_bytes)
        self.fallbacks = 0
        """Gains not formed (a prediction covariance not positive definite): cuts."""
        self.links = 0
        """Restarts linked through the instrument errors."""
        self.cuts = 0
        """Resets (and fallbacks) that cut the record into independently smoothed parts."""
        self._lag: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        """(m, S, B) of the open row, None before the first row or after a cut."""
        self._c: tuple[np.ndarray, np.ndarray] | None = None
        """The filter's (z, P) as last seen (after the last time update or row)."""
        self._link: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        """A restart not yet seen through: (R, b indices, b, P_bb) at the restart."""
        self._broken = False
        """A fold failed since the open row: it will be stored unlinked."""

    # ------------------------------------------------------------------ events
    def before_predict(self, z: np.ndarray, P: np.ndarray) -> None:
        """The filter's (z, P) just before a time update."""
        self._see(z, P)

    def after_predict(self, A: np.ndarray, z: np.ndarray, P: np.ndarray,
                      fixed: np.ndarray) -> None:
        """A completed time update: its transition A (dz_next/dz at the state before it;
        the rows of the ``fixed`` elements are taken as the identity's, as the filter
        holds them) and the filter's (z, P) after it."""
        if self._lag is not None and self._link is None:
            if fixed.any():
                A = np.array(A, float)
                A[fixed] = np.eye(self.n)[fixed]
            m, S, B = self._lag
            self._lag = (m, S, B @ A.T)
        self._c = (np.array(z, float), np.array(P, float))

    def row(self, z: np.ndarray, P: np.ndarray) -> None:
        """An estimate (z, P) of the filter to be smoothed: the previous row's kernel is
        stored, this row opens."""
        z, P = np.array(z, float), np.array(P, float)
        if self._lag is not None:
            if self._link is not None:
                self._see(z, P)
            m, S, B = self._lag
            assert self._c is not None
            zp, Pp = self._c  # the prediction, before any update at this row's time
            G = None if self._broken else gain(B, Pp)
            if G is None:
                if not self._broken:
                    self.fallbacks += 1
                    self.cuts += 1
                self.store.append(m, None, None, S)
            else:
                self.store.append(m, zp, G, _sym(S - G @ B.T))
        self._lag = (z, P, P)
        self._c = (z, P)
        self._broken = False

    def restart(self, z: np.ndarray, P: np.ndarray, errors: np.ndarray) -> None:
        """A restart of the motion states at the filter's (z, P), the elements ``errors``
        (indices) carried on with their covariance to the next start."""
        self._see(z, P)
        if self._lag is None:
            return
        b = np.asarray(errors)
        Pbb = np.array(P, float)[np.ix_(b, b)]
        R = gain(self._lag[2][:, b], Pbb)
        if R is None or self._broken:
            self.cut()
            return
        self._link = (R, b, np.array(z, float)[b], Pbb)
        self.links += 1

    def cut(self) -> None:
        """A reset: the open row keeps its own value, the next rows are a new record."""
        if self._lag is not None:
            m, S, _ = self._lag
            self.store.append(m, None, None, S)
            self.cuts += 1
        self._lag = self._c = self._link = None
        self._broken = False

    def finish(self) -> None:
        """The end of the record: the last row is stored (its own value)."""
        if self._lag is not None:
            m, S, _ = self._lag
            self.store.append(m, None, None, S)
        self._lag = self._c = self._link = None

    # ------------------------------------------------------------------ checkpoints
    def checkpoint(self) -> tuple[Any, ...]:
        """What evolves (references: nothing here is modified in place)."""
        return (self.store.rows, self._lag, self._c, self._link, self._broken,
                self.fallbacks, self.links, self.cuts)

    def restore(self, cp: tuple[Any, ...]) -> None:
        rows, self._lag, self._c, self._link, self._broken, \
            self.fallbacks, self.links, self.cuts = cp
        self.store.truncate(rows)

    # ------------------------------------------------------------------ internals
    def _see(self, z: np.ndarray, P: np.ndarray) -> None:
        """The filter's state now: fold whatever changed it since it was last seen."""
        if self._lag is None:
            return
        if self._link is not None:
            self._through_link(np.asarray(z, float), np.asarray(P, float))
            return
        assert self._c is not None
        zc, Pc = self._c
        if (z == zc).all() and (P == Pc).all():
            return
        z, P = np.array(z, float), np.array(P, float)
        self._c = (z, P)
        if self._broken:
            return
        m, S, B = self._lag
        Gu = gain(B, Pc)
        if Gu is None:
            self.fallbacks += 1
            self.cuts += 1
            self._broken = True
            return
        self._lag = (m + Gu @ (z - zc), _sym(S - Gu @ (Pc - P) @ Gu.T), Gu @ P)

    def _through_link(self, z: np.ndarray, P: np.ndarray) -> None:
        """The first state after a restart: the open row learns what it says of b."""
        assert self._lag is not None and self._link is not None
        R, b, b0, Pbb0 = self._link
        m, S, _ = self._lag
        Pbb = P[np.ix_(b, b)]
        self._lag = (m + R @ (z[b] - b0), _sym(S - R @ (Pbb0 - Pbb) @ R.T), R @ P[b, :])
        self._c = (np.array(z, float), np.array(P, float))
        self._link = None


class SmoothingEstimator(FlightEstimator):
    """FlightEstimator that records its pass for the smoother (see the module): the
    estimates are the filter's, unchanged; ``rts`` holds the kernels, ``stamps`` and
    ``side`` the rows' stamps, headings and measured IMU samples.

    The rows are the estimates the outputs take: every one when ``csv_rate`` or
    ``publish_rate`` is 0, else the first of each 1/csv_rate s (estimates.csv's rule) and
    each output-bag tick (the bag's rule), and the last estimate; the estimates between
    are folded into the rows before them like measurements (less memory)."""

    def __init__(self, params: dict[str, Any], reference: Any = None) -> None:
        self.rts = RtsRecorder(N_AUG, np.dtype(str(params["smoother.storage"])),
                               float(params["smoother.memory_mb"]) * 1e6)
        self.stamps: list[float] = []
        """The rows' stamps (the estimates' t), in row order."""
        self.side: list[tuple[float, np.ndarray]] = []
        """The rows' (psi, measured IMU sample), for the output bag."""
        rate, publish = float(params["csv_rate"]), float(params["publish_rate"])
        self._every = rate == 0.0 or publish == 0.0
        self._csv_rate, self._period = rate, (1.0 / publish if publish > 0.0 else 0.0)
        self._rule: tuple[int | None, float] = (None, -math.inf)
        """(estimates.csv's last bucket, the output bag's next tick) of the rows so far."""
        self._unrecorded: tuple[float, float, np.ndarray] | None = None
        """The last estimate, if it is not a row: (t, psi, IMU sample)."""
        self._joint = str(params["filter"]) in JOINT_FILTERS
        super().__init__(params, reference)

    def _propagate(self, t0: float, t1: float, u: np.ndarray, *args: Any, **kwargs: Any) -> None:
        f = self.filter
        assert f is not None
        z0, P0 = f.z, f.covariance()
        self.rts.before_predict(z0, P0)
        refused = self.counters.refused_nonfinite
        super()._propagate(t0, t1, u, *args, **kwargs)
        if self.counters.refused_nonfinite == refused:
            step = f.process.propagate(z0, np.asarray(u, float), float(t1 - t0), t0)
            fixed = f.fixed
            if self._joint:  # the plain prediction; the filter's b correction is folded
                z1, P1 = plain_prediction(z0, P0, step, fixed)  # in at the next look
                self.rts.after_predict(step[1], z1, P1, fixed)
            else:
                self.rts.after_predict(step[1], f.z, f.covariance(), fixed)

    def on_imu(self, t: float, imu_frd: np.ndarray) -> Estimate | None:
        e = super().on_imu(t, imu_frd)
        if e is not None:
            if self._wanted(e.t):
                self._row(e.t, e.psi, e.imu_meas)
            else:
                self._unrecorded = (e.t, e.psi, e.imu_meas)
        return e

    def _wanted(self, t: float) -> bool:
        """Whether an output takes the estimate at t (estimates.csv's and the bag's rules)."""
        if self._every:
            return True
        bucket, tick = self._rule
        want = False
        b = math.floor(t * self._csv_rate + 1e-6)
        if b != bucket:
            bucket, want = b, True
        if t >= tick:
            tick, want = (math.floor(t / self._period + 1e-6) + 1.0) * self._period, True
        self._rule = (bucket, tick)
        return want

    def _row(self, t: float, psi: float, imu: np.ndarray) -> None:
        f = self.filter
        assert f is not None
        self.rts.row(f.z, f.covariance())
        self.stamps.append(t)
        self.side.append((psi, imu))
        self._unrecorded = None

    def restart(self, reason: str, *args: Any, **kwargs: Any) -> None:
        f = self.filter
        if f is not None:
            self.rts.restart(f.z, f.covariance(), np.arange(N_STATE, N_AUG))
        self._unrecorded = None
        super().restart(reason, *args, **kwargs)

    def reset(self) -> None:
        self.rts.cut()
        self._unrecorded = None
        super().reset()

    def checkpoint(self) -> Checkpoint:
        cp = super().checkpoint()
        cp.extra = (self.rts.checkpoint(), len(self.stamps), self._rule, self._unrecorded)
        return cp

    def restore(self, cp: Checkpoint) -> None:
        super().restore(cp)
        rts_cp, n, self._rule, self._unrecorded = cp.extra
        self.rts.restore(rts_cp)
        del self.stamps[n:], self.side[n:]

    def close(self) -> None:
        """The end of the record: the last estimate made a row (if it is not one), the
        last row's kernel stored. ``stamps`` is then complete."""
        if self._unrecorded is not None and self.filter is not None:
            self._row(*self._unrecorded)  # the filter has not changed since
        self.rts.finish()

    def smooth(self, cov_rows: np.ndarray | None = None) -> Smoothed:
        """The record smoothed (closed first); ``cov_rows``: the rows whose full covariance
        is kept."""
        self.close()
        return backward(self.rts.store, cov_rows)


def rows_at_rate(stamps: list[float], rate: float) -> np.ndarray:
    """The rows an output at ``rate`` Hz takes (BagSink's tick rule: the first estimate at
    or after each tick of the rate's grid; 0 = every row)."""
    if rate == 0.0:
        return np.arange(len(stamps))
    period = 1.0 / rate
    out, nxt = [], -math.inf
    for k, t in enumerate(stamps):
        if t >= nxt:
            out.append(k)
            nxt = (math.floor(t / period + 1e-6) + 1.0) * period
    return np.array(out, dtype=int)
