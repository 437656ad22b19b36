"""The replay's streaming outputs: estimates.csv, the output bag and the time histories.

- :class:`CsvSink`: estimates.csv in chunks, formatted and written by a thread;
- :class:`BagSink`: the output bag (``state``, ``imu/corrected``, ``instrument_errors``
  at ``publish_rate``), written by :class:`~.bagwriter.BagWriter` here or in a child
  process fed through a pipe (:func:`bag_in_child`);
- :class:`Reservoir`: a bounded, evenly decimated time history for the report.

Memory stays flat however long the flight is.
"""

from __future__ import annotations

import math
import os
import queue
import sys
import tempfile
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np

from ..core.estimate import Estimate, corrected_imu_covariance
from ..core.jit import HAVE_NUMBA
from ..core.models.aircraft import corrected_imu
from ..core.names import AUG_NAMES, N_AUG, N_INPUT, N_STATE
from ..core.stamps import stamp_ns
from ..text import one_line
from .bagwriter import BagWriter, BagWriterError, message_definitions
from .csvformat import format_rows_bytes
from .errors import ReplayError

CSV_COLUMNS: tuple[str, ...] = ("t", *AUG_NAMES, *(f"sigma_{n}" for n in AUG_NAMES))
"""Columns of estimates.csv (the contract's order)."""

CHUNK_ROWS = 4096
"""Rows of estimates.csv formatted and written at once (memory stays flat)."""
HISTORY_ROWS = 6000
"""At most this many rows of each time history are kept for the report (decimated)."""
CSV_QUEUE = 4
"""CSV chunks waiting for the writing thread at most (memory stays flat)."""


BAG_BATCH = 256
"""Output-bag ticks sent to the writer at once."""
BAG_QUEUE = 8
"""Batches waiting to be sent to the writer process at most (memory stays flat)."""
_STOP = object()
BAG_PROCESS_MIN_TICKS = 2000
"""Write the output bag in a child process when the flight has more ticks than this."""


def bag_in_child(ticks: int) -> bool:
    """Whether the output bag of a flight of ``ticks`` output ticks is written in a child
    process (more than BAG_PROCESS_MIN_TICKS)."""
    return ticks > BAG_PROCESS_MIN_TICKS


class Reservoir:
    """Bounded time history: keeps every ``stride``-th row, doubling the stride when full.

    Memory is fixed (``cap`` rows) however long the flight is, and the kept rows
    stay evenly spaced (global row indices multiple of the stride).
    """

    def __init__(self, ncols: int, cap: int = HISTORY_ROWS) -> None:
        self.cap = max(2, int(cap))
        self.data = np.empty((self.cap, ncols))
        self.n = 0  # rows kept
        self.seen = 0  # rows offered
        self.stride = 1

    def add(self, rows: np.ndarray) -> None:
        rows = np.asarray(rows, float)
        if rows.ndim == 1:
            rows = rows[None, :]
        idx = self.seen + np.arange(rows.shape[0])
        self.seen += rows.shape[0]
        while rows.shape[0]:
            if self.n == self.cap:  # full: keep every other row, double the stride
                kept = self.data[: self.n : 2].copy()
                self.n = kept.shape[0]
                self.data[: self.n] = kept
                self.stride *= 2
            mask = idx % self.stride == 0
            sel, sel_idx = rows[mask], idx[mask]
            take = min(sel.shape[0], self.cap - self.n)
            self.data[self.n : self.n + take] = sel[:take]
            self.n += take
            if take == sel.shape[0]:
                return
            rest = idx > sel_idx[take - 1]
            rows, idx = rows[rest], idx[rest]

    def array(self) -> np.ndarray:
        return self.data[: self.n].copy()


class CsvSink:
    """estimates.csv written in chunks of CHUNK_ROWS rows (t with %.6f, the rest %.9g).

    ``fh`` is a binary file. ``rate`` (Hz of stamp time, the ``csv_rate`` parameter): one
    row per 1/rate s, the first estimate of each period (the periods of the node's
    publish_rate: floor(t * rate)); 0 = every estimate (every IMU sample). The report's
    time series (``history``) take the rows written.

    The rows of a chunk are gathered here; their text is made (csvformat.format_rows_bytes,
    compiled, without the GIL) and written by a thread, so formatting and writing run
    beside the estimation. Without numba they are formatted and written here (Python
    formatting would only compete for the GIL).
    """

    def __init__(self, fh: IO[bytes], history: Reservoir, rate: float = 0.0) -> None:
        self.fh = fh
        self.history = history
        self.rate = float(rate)
        self._bucket: int | None = None
        self._t: list[float] = []
        self._z: list[np.ndarray] = []
        self._var: list[np.ndarray] = []
        self.rows = 0
        self.seconds = 0.0  # time spent in the replay's thread (gathering, waiting)
        self.thread_seconds = 0.0  # time the writing thread was busy
        fh.write((",".join(CSV_COLUMNS) + "\n").encode("ascii"))
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        if HAVE_NUMBA:
            self._blocks: queue.Queue[Any] = queue.Queue(maxsize=CSV_QUEUE)
            self._thread = threading.Thread(target=self._write_loop, daemon=True,
                                            name="estimates.csv")
            self._thread.start()

    def add(self, e: Estimate) -> None:
        if self.rate > 0.0:
            bucket = math.floor(e.t * self.rate + 1e-6)
            if bucket == self._bucket:
                return
            self._bucket = bucket
        self._t.append(e.t)
        self._z.append(e.z)  # the estimate's own arrays, never changed afterwards
        self._var.append(e.variance())  # sigma = sqrt(max(variance, 0)) at flush
        if len(self._t) == CHUNK_ROWS:
            self.flush()

    def flush(self) -> None:
        n = len(self._t)
        if not n:
            return
        t0 = time.perf_counter()
        block = np.empty((n, len(CSV_COLUMNS)))
        block[:, 0] = np.fromiter(self._t, dtype=float, count=n)
        block[:, 1 : 1 + N_AUG] = np.array(self._z)
        sig = block[:, 1 + N_AUG :]
        sig[:] = np.array(self._var)
        np.sqrt(np.maximum(sig, 0.0, out=sig), out=sig)
        self.history.add(block)
        self.rows += n
        self._t.clear()
        self._z.clear()
        self._var.clear()
        if self._thread is None:
            self.fh.write(format_rows_bytes(block))
        else:
            self._raise_error()
            self._blocks.put(block)
        self.seconds += time.perf_counter() - t0

    def close(self) -> None:
        """Flush, wait for the writing thread; raises what it raised (e.g. OSError)."""
        self.flush()
        if self._thread is not None:
            t0 = time.perf_counter()
            self._blocks.put(None)
            self._thread.join()
            self._thread = None
            self.seconds += time.perf_counter() - t0
        self._raise_error()

    def abort(self) -> None:
        """Stop the writing thread (after an error elsewhere) without waiting for the rows."""
        if self._thread is not None:
            try:
                while True:
                    self._blocks.get_nowait()
            except queue.Empty:
                pass
            self._blocks.put(None)
            self._thread.join()
            self._thread = None

    def _raise_error(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def _write_loop(self) -> None:
        while True:
            block = self._blocks.get()
            if block is None:
                return
            if self._error is not None:
                continue  # drain: the replay raises it
            t0 = time.perf_counter()
            try:
                self.fh.write(format_rows_bytes(block))
            except BaseException as err:
                self._error = err
            self.thread_seconds += time.perf_counter() - t0


def _grow_pipe(f: Any, size: int = 1 << 20) -> None:
    """Let a pipe hold a whole batch (Linux: F_SETPIPE_SZ, up to pipe-max-size, 1 MiB by
    default), so that the sender thread writes it without waiting for the reader many
    times over (each wait and wake-up also takes the GIL from the estimation)."""
    try:
        import fcntl

        fcntl.fcntl(f.fileno(), getattr(fcntl, "F_SETPIPE_SZ", 1031), size)
    except (OSError, ValueError, ImportError, AttributeError):
        pass  # the default size (64 KiB) works too


class BagSink:
    """Output bag: state, imu/corrected, instrument_errors every 1/rate s of stamp time.

    The estimates of the ticks are batched and written by a :class:`bagwriter.BagWriter`,
    in this process or (``in_child``) in a child process (a plain
    ``python -c`` subprocess fed through a pipe), so that building and
    serializing the messages runs beside the estimation.
    """

    def __init__(self, path: Path, params: Mapping[str, Any], rate: float,
                 topics: Mapping[str, str], in_child: bool, input_var: np.ndarray) -> None:
        self.period = 1.0 / rate if rate > 0.0 else 0.0
        self.input_var = np.array(input_var, float)  # IMU noise: corrected-IMU covariance
        self.next_t = -math.inf
        self.imu_frame_id = "imu_link"
        self.count = 0
        self.seconds = 0.0  # time spent in this process (batching, local writing, waiting)
        self.child_seconds = 0.0  # time the writer process spent building and writing
        self._new_batch()
        self.proc: Any = None
        self.local: BagWriter | None = None
        sub = {k: params[k] for k in ("world_frame", "base_frame", "imu_frame")}
        if in_child:
            import importlib.util

            missing = [m for m in ("rclpy", "nav_msgs", "sensor_msgs", "diagnostic_msgs")
                       if importlib.util.find_spec(m) is None]
            if missing:
                raise ReplayError(f"the output bag needs rclpy and the ROS message packages "
                                  f"(missing: {', '.join(missing)}); install them or use --no-bag")
            # absolute: the child runs in another working directory (the package's parent);
            # it takes the message definitions from rosbags' type store itself (loading it
            # takes 0.15-0.3 s, beside the estimation there)
            self._start_child({"path": str(Path(path).resolve()), "params": sub,
                               "topics": dict(topics), "msgdefs": None})
        else:
            try:
                self.local = BagWriter(path, sub, topics, message_definitions())
            except BagWriterError as err:
                raise ReplayError(str(err)) from None

    def _start_child(self, cfg: dict[str, Any]) -> None:
        import pickle
        import subprocess

        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])  # holds flight_state_estimator/
        env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self._stderr = tempfile.TemporaryFile()
        code = ("from flight_state_estimator.replay.bagwriter import bag_writer_child; "
                "bag_writer_child()")
        try:
            # cwd: "python -c" puts the working directory first on sys.path; this package's
            # parent folder makes the child import this very package
            self.proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                                         stdout=subprocess.PIPE, stderr=self._stderr, env=env,
                                         cwd=root)
        except OSError as err:
            raise ReplayError(f"cannot start the output bag writer: {one_line(err)}") from None
        _grow_pipe(self.proc.stdin)
        self._pickle = pickle
        # A sender thread writes the batches into the pipe, so the replay never waits for
        # the child to read them (it is still importing while the first batches are ready).
        self._outbox: queue.Queue[Any] = queue.Queue(maxsize=BAG_QUEUE)
        self._send_failed = False
        self._sender = threading.Thread(target=self._send_loop, daemon=True)
        self._sender.start()
        self._put(cfg)

    def _send_loop(self) -> None:
        stdin = self.proc.stdin
        while True:
            item = self._outbox.get()
            if item is _STOP:
                return
            try:
                self._pickle.dump(item, stdin, protocol=self._pickle.HIGHEST_PROTOCOL)
                stdin.flush()  # the configuration must not wait in the buffer
            except (BrokenPipeError, OSError, ValueError):
                self._send_failed = True
                return

    def _enqueue(self, obj: Any) -> bool:
        """Queue obj for the sender thread; False if the sender has stopped (pipe broken)."""
        while not self._send_failed and self._sender.is_alive():
            try:
                self._outbox.put(obj, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _put(self, obj: Any) -> None:
        if not self._enqueue(obj):
            self._finish_child()  # raises with the child's message
            raise ReplayError("output bag writer stopped early")

    def _finish_child(self) -> None:
        """Close the pipe, wait for the child's answer; ReplayError unless it wrote the bag."""
        proc = self.proc
        if self._enqueue(_STOP):
            self._sender.join()
        try:
            proc.stdin.close()
        except OSError:
            pass
        try:
            status, value = self._pickle.load(proc.stdout)
        except Exception:
            status, value = "error", None
        proc.wait()
        if status == "ok":
            self.child_seconds = float(value)
        else:
            if value is None:
                self._stderr.seek(0)
                tail = one_line(self._stderr.read()[-300:].decode("utf-8", "replace"))
                value = f"writer process failed (exit code {proc.returncode})"
                value += f": {tail}" if tail else ""
            raise ReplayError(f"output bag: {value}")

    def _new_batch(self) -> None:
        self._ns: list[int] = []
        self._z: list[np.ndarray] = []
        self._P: list[np.ndarray] = []
        self._psi: list[float] = []
        self._meas: list[np.ndarray] = []
        self._frames: list[str] = []

    def add(self, e: Estimate) -> None:
        """An estimate of a tick (at or after next_t; the caller checks)."""
        t = e.t
        if t < self.next_t:
            return
        if self.period:
            self.next_t = (math.floor(t / self.period + 1e-6) + 1.0) * self.period
        self._ns.append(stamp_ns(t))  # the input's exact stamp
        self._z.append(e.z)
        self._P.append(e.P)  # a new array (computed now: valid only inside the callback)
        self._psi.append(e.psi)
        self._meas.append(e.imu_meas)
        self._frames.append(self.imu_frame_id)
        self.count += 1
        if len(self._ns) == BAG_BATCH:
            self._send()

    def _send(self) -> None:
        """The batch to the writer: only what the three messages need (bagwriter.BagWriter
        .write): the state rows of P (6 x 18) and its diagonal, not all of P."""
        if not self._ns:
            return
        t0 = time.perf_counter()
        z = np.array(self._z)
        P = np.array(self._P)
        b, s = N_STATE, N_STATE + N_INPUT
        corr = corrected_imu(np.array(self._meas), z[:, b:s], z[:, s : s + N_INPUT])
        batch = {
            "ns": np.array(self._ns, dtype=np.int64),
            "z": z,
            "P": np.ascontiguousarray(P[:, :N_STATE, : N_STATE + 2 * N_INPUT]),
            "P_diag": np.diagonal(P, axis1=1, axis2=2).copy(),
            "psi": np.array(self._psi, dtype=float),
            "imu_corrected": corr,
            "imu_cov": corrected_imu_covariance(P, z, corr, self.input_var),
            "frame_id": self._frames,
        }
        if self.local is not None:
            try:
                self.local.write(batch)
            except BagWriterError as err:
                raise ReplayError(str(err)) from None
        else:
            self._put(batch)
        self._new_batch()
        self.seconds += time.perf_counter() - t0

    def close(self) -> None:
        self._send()
        t0 = time.perf_counter()
        if self.local is not None:
            try:
                self.local.close()
            except BagWriterError as err:
                raise ReplayError(str(err)) from None
        else:
            self._put(None)
            self._finish_child()
        self.seconds += time.perf_counter() - t0

    def abort(self) -> None:
        """Stop the writer process (after an error elsewhere)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        if self.proc is not None:
            try:  # the sender thread stops at its next item (its pipe is broken now)
                self._outbox.put_nowait(_STOP)
            except queue.Full:
                pass
