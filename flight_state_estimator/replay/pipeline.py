"""Offline replay: a bag in; estimates, a summary, a report and an output bag out.

``flight-state-estimator replay BAG --out DIR`` (and :func:`replay_bag` for
tests and tools). The bag's input messages are read in bag (arrival) order,
converted at the edge (:mod:`convert`) and pushed through the same
:class:`~flight_state_estimator.sequencer.Sequencer` the live node uses, so the
same messages give the same estimates. Times are the messages' header stamps.

Written into DIR (atomically: everything is written into a temporary folder
beside DIR that is renamed at the end, so DIR holds all files or none):

- ``estimates.csv``: ``t`` (s, header stamps), every state and instrument
  error, ``sigma_<name>`` of each; one row per IMU sample (streamed in chunks);
- ``summary.json``: filter, final estimate and sigma, message / rejected
  counts per input topic, NIS statistics, IMU gaps, sequencing events,
  run time; with a truth: ``truth`` and ``error_sigma``;
- ``report.html`` and its PNG plots (:mod:`report`);
- ``estimates/``: a rosbag2 folder (mcap: ``estimates/estimates.mcap``) with
  ``/state``, ``/imu/corrected`` and ``/instrument_errors`` at ``publish_rate``
  (stamp time; 0 = every IMU sample).

Bad input (not a bag, unreadable bag, missing topic, wrong type, no estimate,
existing DIR without --force, bad parameters) raises :class:`ReplayError` with
a one-line message; ``run`` prints it and returns 2 without a traceback.
docs/replay.md describes all of this in more detail.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import math
import operator
import os
import queue
import shutil
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, NamedTuple

import numpy as np

from ..core.estimator import Estimate, FlightEstimator, corrected_imu_covariance
from ..core.models._jit import HAVE_NUMBA
from ..core.models.aircraft import corrected_imu
from ..core.names import AUG_NAMES, ERROR_NAMES, N_AUG, N_INPUT, N_STATE, OUTPUT_NAMES
from ..core.relinearize import NoEstimateError, ReferenceTrajectory, run_passes
from ..core.sequencer import Sample, Sequencer
from ..core.stamps import stamp_ns
from ..core.stats import chi2_bounds
from ..params.files import resolve
from ..params.schema import ParameterError
from ..ros import bagio
from ..ros.convert import (
    DEFAULT_TOPICS,
    FIELD_COLUMNS,
    IMU_ORIENTATION_COLUMNS,
    IMU_ORIENTATION_COV0_COLUMN,
    INPUT_TYPES,
    push_converted,
    push_message,
    samples_from_fields,
)
from ..text import one_line
from .bagwriter import OUTPUT_TOPICS, BagWriter, BagWriterError, message_definitions
from .csvformat import format_rows_bytes

PROG = "flight-state-estimator replay"

CSV_NAME = "estimates.csv"
SUMMARY_NAME = "summary.json"
REPORT_NAME = "report.html"
BAG_NAME = "estimates"
"""Output bag folder inside DIR (mcap storage: ``estimates/estimates.mcap``)."""

CSV_COLUMNS: tuple[str, ...] = ("t", *AUG_NAMES, *(f"sigma_{n}" for n in AUG_NAMES))
"""Columns of estimates.csv (the contract's order)."""

REQUIRED_KINDS = ("imu", "air_data", "altitude", "attitude")
"""The estimator starts from the first air data, attitude and altitude samples."""

CHUNK_ROWS = 4096
"""Rows of estimates.csv formatted and written at once (memory stays flat)."""
HISTORY_ROWS = 6000
"""At most this many rows of each time history are kept for the report (decimated)."""
MAX_GAPS_LISTED = 100


class ReplayError(Exception):
    """Bad input or a failure to write the results; the message is one line."""


# ---------------------------------------------------------------------------
# Topics and remapping
# ---------------------------------------------------------------------------


def _bag_error_text(err: Exception) -> str:
    text = one_line(err)
    if text.startswith(("cannot open bag", "cannot read bag")):
        text += " (truncated or corrupt bag?)"
    return text


def _norm(name: str) -> str:
    return bagio.normalize_topic(name)


def parse_remaps(
    rules: Iterable[str] | Mapping[str, str] | None,
) -> tuple[dict[str, str], dict[str, str]]:
    """``FROM:=TO`` rules -> ({input kind: bag topic}, {output topic: bag topic}).

    As ROS remapping does, ``imu/data:=/my/imu`` makes the estimator's
    ``imu/data`` read ``/my/imu``. The reversed form ``/my/imu:=imu/data`` is
    accepted too when only one side is one of the estimator's topics. Names are
    compared in absolute form (``imu/data`` == ``/imu/data``). Output topics
    (``state``, ``imu/corrected``, ``instrument_errors``) rename the topics of
    the output bag.
    """
    inputs = {_norm(v): k for k, v in DEFAULT_TOPICS.items()}
    outputs = {_norm(t): t for t in OUTPUT_TOPICS}
    kinds: dict[str, str] = {}
    outs: dict[str, str] = {}
    if rules is None:
        return kinds, outs
    pairs = rules.items() if isinstance(rules, Mapping) else (_split_rule(r) for r in rules)
    for a, b in pairs:
        na, nb = _norm(a), _norm(b)
        if na in inputs:
            kinds[inputs[na]] = nb
        elif nb in inputs:
            kinds[inputs[nb]] = na
        elif na in outputs:
            outs[outputs[na]] = nb
        elif nb in outputs:
            outs[outputs[nb]] = na
        else:
            names = ", ".join([*DEFAULT_TOPICS.values(), *OUTPUT_TOPICS])
            raise ReplayError(f"--remap {a}:={b}: names none of the estimator's topics ({names})")
    return kinds, outs


def _split_rule(rule: str) -> tuple[str, str]:
    a, sep, b = str(rule).partition(":=")
    if not sep or not a.strip() or not b.strip() or any(c.isspace() for c in a.strip() + b.strip()):
        raise ReplayError(f"--remap {rule!r}: expected FROM:=TO")
    return a.strip(), b.strip()


def plan_topics(info: Mapping[str, Any], kind_topics: Mapping[str, str],
                use_imu_orientation: bool = False) -> dict[str, str]:
    """{input kind: bag topic as recorded} for the bag's topics; ReplayError if unusable.

    ``info`` is :func:`bagio.bag_info`; ``kind_topics`` the remapped topic of each
    kind (absolute). Checks: the bag has messages, the IMU topic and the other
    topics the estimator needs to start, each with its contract message type.
    """
    topics: dict[str, dict[str, Any]] = info["topics"]
    if not topics or sum(int(t["count"]) for t in topics.values()) == 0:
        raise ReplayError("bag is empty (no messages)")
    by_norm = {_norm(name): name for name in topics}
    found: dict[str, str] = {}
    missing: list[str] = []
    for kind in REQUIRED_KINDS:
        want = kind_topics.get(kind, _norm(DEFAULT_TOPICS[kind]))
        name = by_norm.get(want)
        if name is None or int(topics[name]["count"]) == 0:
            if kind != "attitude" or not use_imu_orientation:
                missing.append(f"{want} ({INPUT_TYPES[kind]})")
            continue
        typ = topics[name]["type"]
        if typ != INPUT_TYPES[kind]:
            raise ReplayError(
                f"topic {name} has type {typ}, expected {INPUT_TYPES[kind]} "
                f"(use --remap {DEFAULT_TOPICS[kind]}:=TOPIC to read another topic)"
            )
        found[kind] = name
    if missing:
        listing = ", ".join(f"{n} ({t['type']}, {t['count']})" for n, t in sorted(topics.items()))
        hint = ""
        imu_like = [n for n, t in topics.items() if t["type"] == INPUT_TYPES["imu"]]
        if "imu" not in found and imu_like:
            hint = f"; use --remap imu/data:={imu_like[0]}"
        what = "no IMU messages" if "imu" not in found else "missing input topics"
        raise ReplayError(f"{what}: need {', '.join(missing)}; the bag has {listing}{hint}")
    return found


# ---------------------------------------------------------------------------
# Truth
# ---------------------------------------------------------------------------


def load_truth(path: str | Path) -> dict[str, Any]:
    """A truth.json (the simulator's): returns it with ``errors`` {name: float} checked."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except OSError as err:
        raise ReplayError(f"cannot read truth file {p}: {err.strerror or err}") from None
    except ValueError as err:
        raise ReplayError(f"truth file {p} is not JSON: {one_line(err)}") from None
    if not isinstance(data, dict):
        raise ReplayError(f"truth file {p}: expected a JSON object")
    errors = data.get("errors", data)
    if not isinstance(errors, dict):
        raise ReplayError(f"truth file {p}: 'errors' must be an object")
    clean = {}
    for name in ERROR_NAMES:
        v = errors.get(name)
        if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
            clean[name] = float(v)
    if not clean:
        raise ReplayError(f"truth file {p}: no instrument error values (bias_ax, ...)")
    data = dict(data)
    data["errors"] = clean
    data["_path"] = str(p)
    return data


def find_truth(bag: Path) -> Path | None:
    """truth.json inside the bag folder (the simulator writes it there), else ``BAG.truth.json``."""
    for cand in (bag / bagio.TRUTH_JSON, bag.parent / f"{bag.name}.truth.json"):
        if cand.is_file():
            return cand
    return None


# ---------------------------------------------------------------------------
# Streaming outputs
# ---------------------------------------------------------------------------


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


class _CsvSink:
    """estimates.csv written in chunks of CHUNK_ROWS rows (t with %.6f, the rest %.9g).

    ``fh`` is a binary file. The rows of a chunk are gathered here; their text is made
    (csvformat.format_rows_bytes, compiled, without the GIL) and written by a thread, so
    formatting and writing run beside the estimation. Without numba they are formatted
    and written here (Python formatting would only compete for the GIL).
    """

    def __init__(self, fh: IO[bytes], history: Reservoir) -> None:
        self.fh = fh
        self.history = history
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


CSV_QUEUE = 4
"""CSV chunks waiting for the writing thread at most (memory stays flat)."""


BAG_BATCH = 256
"""Output-bag ticks sent to the writer at once."""
BAG_QUEUE = 8
"""Batches waiting to be sent to the writer process at most (memory stays flat)."""
_STOP = object()
BAG_PROCESS_MIN_TICKS = 2000
"""Write the output bag in a child process when the flight has more ticks than this."""


def _grow_pipe(f: Any, size: int = 1 << 20) -> None:
    """Let a pipe hold a whole batch (Linux: F_SETPIPE_SZ, up to pipe-max-size, 1 MiB by
    default), so that the sender thread writes it without waiting for the reader many
    times over (each wait and wake-up also takes the GIL from the estimation)."""
    try:
        import fcntl

        fcntl.fcntl(f.fileno(), getattr(fcntl, "F_SETPIPE_SZ", 1031), size)
    except (OSError, ValueError, ImportError, AttributeError):
        pass  # the default size (64 KiB) works too


class _BagSink:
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
            self._start_child({"path": str(path), "params": sub, "topics": dict(topics),
                               "msgdefs": message_definitions()})
        else:
            try:
                self.local = BagWriter(path, sub, topics, message_definitions())
            except BagWriterError as err:
                raise ReplayError(str(err)) from None

    def _start_child(self, cfg: dict[str, Any]) -> None:
        import pickle
        import subprocess

        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[1])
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


INNOV_COLS = ("t", "y", "innovation", "sigma", "accepted")
_APPLIED = operator.attrgetter("applied")
_NIS = operator.attrgetter("nis")
_ACCEPTED = operator.attrgetter("accepted")
_S = operator.attrgetter("S")
_INNOVATION = operator.attrgetter("innovation")
NIS_COLS = ("t", "nis", "dof")


@dataclass
class _NisStats:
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


class _Recorder:
    """Estimator / sequencer hooks: CSV rows, output bag, gaps, innovations and NIS."""

    def __init__(self, csv: _CsvSink, bag: _BagSink | None, gap_max: float) -> None:
        self.csv = csv
        self.bag = bag
        self.gap_max = gap_max
        self.last_t: float | None = None
        self.first_t: float | None = None
        self.last: Estimate | None = None
        self.gaps: list[dict[str, float]] = []
        self.n_gaps = 0
        self.longest_gap = 0.0
        self.events: list[dict[str, Any]] = []
        self.innov = {ch: Reservoir(len(INNOV_COLS)) for ch in OUTPUT_NAMES}
        self.nis_hist = {k: Reservoir(len(NIS_COLS)) for k in ("air_data", "altitude", "attitude")}
        self.nis = {k: _NisStats() for k in (*self.nis_hist, "all")}
        bounds = [chi2_bounds(d) if d else (math.nan, math.nan)
                  for d in range(len(OUTPUT_NAMES) + 1)]
        self._bound_tables = (np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds]))
        """Two-sided 95 % chi-square bounds (lower, upper) by degrees of freedom 0..6."""
        self._pending: list[tuple[Any, ...]] = []
        self._csv_add = csv.add

    # Sequencer.on_estimate: one call per IMU step
    def on_estimate(self, e: Estimate) -> None:
        t = e.t
        last = self.last_t
        if last is not None:
            dt = t - last
            if dt > self.gap_max:
                self.n_gaps += 1
                self.longest_gap = max(self.longest_gap, dt)
                if len(self.gaps) < MAX_GAPS_LISTED:
                    self.gaps.append({"t": float(last), "length_s": dt})
        else:
            self.first_t = t
        self.last_t = t
        self.last = e
        self._csv_add(e)
        bag = self.bag
        if bag is not None and t >= bag.next_t:
            bag.add(e)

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


# ---------------------------------------------------------------------------
# Output directory (atomic)
# ---------------------------------------------------------------------------

_OUR_FILES = (SUMMARY_NAME, CSV_NAME, REPORT_NAME)


def _check_out_dir(out: Path, bag: Path, force: bool) -> None:
    bag_r, out_r = bag.resolve(), out.resolve()
    if out_r == bag_r or out_r in bag_r.parents:
        raise ReplayError(f"--out {out} would contain the bag {bag}; choose another directory")
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise ReplayError(f"--out {out} exists and is not a directory")
    if out.exists():
        if not force:
            raise ReplayError(f"output directory {out} exists (use --force to replace it)")
        entries = list(out.iterdir())
        if entries and not any((out / f).is_file() for f in _OUR_FILES):
            raise ReplayError(
                f"output directory {out} exists and does not look like a replay output "
                f"(no {SUMMARY_NAME}); not replacing it even with --force"
            )


def _make_tmp(out: Path) -> Path:
    parent = out.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=parent))
        umask = os.umask(0o022)
        os.umask(umask)
        tmp.chmod(0o777 & ~umask)  # mkdtemp makes it private; DIR gets the usual mode
        return tmp
    except OSError as err:
        reason = err.strerror or err
        raise ReplayError(f"cannot create output directory in {parent}: {reason}") from None


def _commit(tmp: Path, out: Path) -> None:
    """Rename tmp to out, replacing an existing out (checked by _check_out_dir)."""
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".old", dir=out.parent))
        os.rename(out, old / "x")
    try:
        os.rename(tmp, out)
    except OSError:
        if old is not None:
            os.rename(old / "x", out)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


# ---------------------------------------------------------------------------
# Progress
# ---------------------------------------------------------------------------


class _Progress:
    """A one-line progress bar on stderr (only when enabled)."""

    def __init__(self, total: int, enabled: bool, stream: IO[str] | None = None) -> None:
        self.total = max(1, total)
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.start = time.perf_counter()
        self.last = 0.0
        self.shown = False

    def update(self, done: int, flight_s: float) -> None:
        now = time.perf_counter()
        if not self.enabled or now - self.last < 0.2:
            return
        self.last = now
        frac = min(1.0, done / self.total)
        width = 30
        bar = "#" * int(frac * width) + "." * (width - int(frac * width))
        wall = now - self.start
        speed = f"{flight_s / wall:6.1f}x real time" if wall > 0 and flight_s > 0 else ""
        self.stream.write(f"\rreplay [{bar}] {100 * frac:5.1f}%  {flight_s:8.1f} s flown  {speed}")
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            self.stream.write("\r" + " " * 79 + "\r")
            self.stream.flush()


# ---------------------------------------------------------------------------
# The replay
# ---------------------------------------------------------------------------


@dataclass
class ReplayResult:
    """What a replay produced, for the report (time histories decimated)."""

    summary: dict[str, Any]
    estimates: np.ndarray  # (n, len(CSV_COLUMNS)) decimated rows of estimates.csv
    innovations: dict[str, np.ndarray]  # output name -> (n, 5) INNOV_COLS
    nis: dict[str, np.ndarray]  # kind -> (n, 3) NIS_COLS
    truth: dict[str, Any] | None
    bag: Path
    params: dict[str, Any] = field(default_factory=dict)


def _params(params: Mapping[str, Any] | None, filter_name: str | None) -> dict[str, Any]:
    try:
        p = resolve(None, dict(params or {}))
        if filter_name is not None:
            p = resolve(None, {**p, "filter": filter_name})
    except ParameterError as err:
        raise ReplayError(f"parameter {err}") from None
    return p


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def replay_bag(
    bag: str | Path,
    out_dir: str | Path,
    params: Mapping[str, Any] | None = None,
    filter_name: str | None = None,
    remap: Iterable[str] | Mapping[str, str] | None = None,
    truth: str | Path | None = None,
    progress: bool = False,
    force: bool = False,
    report: bool = True,
    write_bag: bool = True,
    on_estimate: Callable[[Estimate], None] | None = None,
) -> dict[str, Any]:
    """Replay ``bag`` and write the outputs into ``out_dir``; returns the summary dict.

    ``params``: parameter values (validated with the shared schema; missing ones
    take their defaults); ``filter_name`` overrides ``params["filter"]``;
    ``remap``: ``FROM:=TO`` rules; ``truth``: a truth.json (default: the one
    inside the bag folder, if any). ``on_estimate`` is called with every
    estimate (tests). Raises ReplayError on bad input; nothing is left in
    ``out_dir`` then (an existing one is untouched).
    """
    wall0 = time.perf_counter()
    with _young_garbage_only():
        return _replay_bag(bag, out_dir, params, filter_name, remap, truth, progress, force,
                           report, write_bag, on_estimate, wall0)


@contextlib.contextmanager
def _young_garbage_only() -> Iterator[None]:
    """The garbage collector during a replay: the objects that existed before it (the
    imported modules: numpy, numba, rosbags, ...) are kept out of its full collections
    (gc.freeze), as the node does after its start, and it collects the young objects
    after every GC_YOUNG_THRESHOLD allocations instead of 700: the replay makes millions
    of short-lived objects (freed by their reference counts), and the collector's scans
    took about 15 % of its time. Cycles made during the replay are still collected.
    Left alone when the caller has frozen objects itself."""
    if gc.get_freeze_count():
        yield
        return
    threshold = gc.get_threshold()
    gc.freeze()
    gc.set_threshold(max(threshold[0], GC_YOUNG_THRESHOLD), *threshold[1:])
    try:
        yield
    finally:
        gc.set_threshold(*threshold)
        gc.unfreeze()


GC_YOUNG_THRESHOLD = 50_000
"""Allocations between two collections of the youngest generation during a replay."""


def _replay_bag(bag: str | Path, out_dir: str | Path, params: Mapping[str, Any] | None,
                filter_name: str | None, remap: Iterable[str] | Mapping[str, str] | None,
                truth: str | Path | None, progress: bool, force: bool, report: bool,
                write_bag: bool, on_estimate: Callable[[Estimate], None] | None,
                wall0: float) -> dict[str, Any]:
    bag = Path(bag)
    out = Path(out_dir)
    p = _params(params, filter_name)
    kind_topics, out_topics = parse_remaps(remap)
    if not bag.exists():
        raise ReplayError(f"bag not found: {bag}")
    _check_out_dir(out, bag, force)
    truth_path = Path(truth) if truth is not None else find_truth(bag)
    if truth is not None and not Path(truth).is_file():
        raise ReplayError(f"truth file not found: {truth}")
    truth_data = load_truth(truth_path) if truth_path is not None else None
    try:
        bagio.get_typestore()  # loaded once per process (not counted as reading this bag)
    except Exception as err:
        raise ReplayError(f"cannot load the ROS message types: {one_line(err)}") from None
    t_open = time.perf_counter()
    try:
        obag = bagio.OpenBag(bag)  # opened once: for its topics, then for its messages
        info = obag.info()
    except bagio.BagError as err:
        raise ReplayError(_bag_error_text(err)) from None
    open_s = time.perf_counter() - t_open
    try:
        return _replay_open(bag, obag, info, out, p, kind_topics, out_topics, truth_data,
                            progress, report, write_bag, on_estimate, open_s, wall0)
    finally:
        obag.close()


def _replay_open(bag: Path, obag: bagio.OpenBag, info: dict[str, Any], out: Path,
                 p: dict[str, Any], kind_topics: dict[str, str], out_topics: dict[str, str],
                 truth_data: dict[str, Any] | None, progress: bool, report: bool,
                 write_bag: bool, on_estimate: Callable[[Estimate], None] | None,
                 open_s: float, wall0: float) -> dict[str, Any]:
    use_att = bool(p["use_imu_orientation"])
    topics = plan_topics(info, kind_topics, use_att)
    kind_of = {name: kind for kind, name in topics.items()}
    total = sum(int(info["topics"][n]["count"]) for n in kind_of)
    n_imu = int(info["topics"][topics["imu"]]["count"])
    first = info.get("first_ns", info.get("start_ns")) or 0
    last = info.get("last_ns", info.get("end_ns")) or 0
    span = (last - first) * 1e-9
    rate = float(p["publish_rate"])
    bag_ticks = n_imu if rate == 0.0 else min(n_imu, int(span * rate) + 1)

    tmp = _make_tmp(out)
    try:
        result = _run(bag, obag, tmp, p, topics, kind_of, total, out_topics, truth_data,
                      progress, write_bag, on_estimate, bag_ticks, open_s)
        _check_counts(info, topics, result.summary["messages"])
        summary = result.summary
        summary["timing"]["replay_s"] = time.perf_counter() - wall0
        if report:
            from .report import render_report

            t0 = time.perf_counter()
            if progress:
                sys.stderr.write("replay: rendering the report ...")
                sys.stderr.flush()
            try:
                summary["report_files"] = render_report(tmp, result)
            except Exception as err:  # a plot problem must not lose the estimates
                for f in [*tmp.glob("*.png"), tmp / REPORT_NAME]:
                    f.unlink(missing_ok=True)
                summary["report_error"] = f"{type(err).__name__}: {one_line(str(err))}"
            finally:
                if progress:
                    sys.stderr.write("\r" + " " * 40 + "\r")
                    sys.stderr.flush()
            summary["timing"]["report_s"] = time.perf_counter() - t0
        _write_json(tmp / SUMMARY_NAME, summary)
        _commit(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return summary


def _write_json(path: Path, data: Mapping[str, Any]) -> None:
    path.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n", encoding="utf-8")


def _run(bag: Path, obag: bagio.OpenBag, tmp: Path, p: dict[str, Any], topics: dict[str, str],
         kind_of: dict[str, str], total: int, out_topics: Mapping[str, str],
         truth: dict[str, Any] | None, progress: bool, write_bag: bool,
         user_cb: Callable[[Estimate], None] | None, bag_ticks: int,
         open_s: float) -> ReplayResult:
    reference, passes_s = None, 0.0
    if p["relinearize"]:  # passes 1 and 2 (relinearize.py): no outputs, then this pass
        t_passes = time.perf_counter()
        reference = _reference_passes(obag, p, kind_of, total, progress)
        passes_s = time.perf_counter() - t_passes
    est = FlightEstimator(p, reference=reference)
    history = Reservoir(len(CSV_COLUMNS))
    bag_sink: _BagSink | None = None
    t_start = time.perf_counter()
    cpu_start = time.process_time()
    try:
        with open(tmp / CSV_NAME, "wb") as fh:
            csv = _CsvSink(fh, history)
            try:
                if write_bag:
                    bag_sink = _BagSink(tmp / BAG_NAME, p, float(p["publish_rate"]),
                                        out_topics, in_child=bag_ticks > BAG_PROCESS_MIN_TICKS,
                                        input_var=est.model.input_var)
                rec = _Recorder(csv, bag_sink, float(p["imu_gap_max"]))
                seq, counts, read_s = _feed(obag, p, est, rec, kind_of, total, progress,
                                            user_cb)
                csv.close()
            except BaseException:
                csv.abort()  # its thread stops before the file is closed
                raise
        rec.flush()
        if bag_sink is not None:
            bag_sink.close()
    except BaseException:
        if bag_sink is not None:
            bag_sink.abort()
        raise
    loop_s = time.perf_counter() - t_start + open_s + passes_s  # opening the bag is reading it
    cpu_s = time.process_time() - cpu_start
    if rec.last is None:
        raise ReplayError(_no_estimate_reason(seq, est, counts, topics))
    summary = _summary(p, bag, topics, counts, seq, est, rec, csv, bag_sink, truth, loop_s,
                       read_s + open_s)
    summary["timing"]["cpu_s"] = cpu_s
    summary["passes"] = 3 if reference is not None else 1
    summary["timing"]["reference_passes_s"] = passes_s
    if reference is not None and reference.first_pass is not None:
        z1, s1 = reference.first_pass  # what the single pass gave, for comparison
        summary["first_pass"] = {"final": _by_name(z1), "sigma": _by_name(s1)}
    summary["timing"]["csv_thread_s"] = csv.thread_seconds
    if bag_sink is None:
        summary["outputs"].pop("bag")
    return ReplayResult(
        summary=summary,
        estimates=history.array(),
        innovations={k: r.array() for k, r in rec.innov.items()},
        nis={k: r.array() for k, r in rec.nis_hist.items()},
        truth=truth,
        bag=bag,
        params=p,
    )


class _PassRecorder:
    """The recorder of a relinearization pass that writes nothing (only _feed's hooks)."""

    bag = None
    first_t = None
    last_t = None

    def on_estimate(self, e: Estimate) -> None:
        pass

    def on_event(self, kind: str, text: str) -> None:
        pass

    def on_update(self, t: float, kind: str, channels: np.ndarray, y: np.ndarray,
                  res: Any) -> None:
        pass


def _reference_passes(obag: bagio.OpenBag, p: dict[str, Any], kind_of: dict[str, str],
                      total: int, progress: bool) -> ReferenceTrajectory | None:
    """Passes 1 and 2 of ``relinearize``: the bag read twice through the same path; None
    if they give no estimate (the output pass then says why)."""
    n = [0]

    def feed(est: FlightEstimator, cb: Callable[[Estimate], None] | None) -> None:
        n[0] += 1
        if progress:
            sys.stderr.write(f"replay: relinearization pass {n[0]} of 3\n")
        _feed(obag, p, est, _PassRecorder(), kind_of, total, progress, cb)  # type: ignore[arg-type]

    try:
        return run_passes(p, feed)
    except NoEstimateError:
        return None  # the output pass reports why (the usual no-estimate reason)
    except RuntimeError as err:
        raise ReplayError(str(err)) from None


READ_CHUNK = 8192
"""Input messages read and decoded at once (bagio.decode_fixed, per topic): about 2.5 MB."""


class _Slow(NamedTuple):
    """A message in bag order that needs more than ``Sequencer.push(sample)``: an IMU
    message whose frame id must be taken first (frame ids changing within a chunk) or
    whose orientation gives an attitude sample, a message that could not be converted
    (``item`` is its InvalidSample), or one left to rosbags (``decoded`` False: ``item``
    is the message object, for convert.push_message)."""

    kind: str
    item: Any
    orientation: Any
    frame_id: str | None
    decoded: bool


def _decode_chunk(chunk: Sequence[tuple[Any, int, bytes]], kind_of: Mapping[str, str],
                  bag: Path, imu_frame: str, use_att: bool,
                  counts: dict[str, int]) -> tuple[list[Any], str | None]:
    """The messages of a chunk (rosbags (connection, bag time, CDR bytes)), in bag order:
    a Sample for each message that only needs ``Sequencer.push``, a :class:`_Slow` for the
    others; and the IMU frame id of the whole chunk (None: the IMU messages carry their
    own, in their _Slow entries). ``counts`` (messages per kind) is updated.

    The fixed-layout input messages of each topic are decoded and converted at once
    (bagio.decode_fixed, convert.samples_from_fields, their stamps made Stamps: float
    seconds with the exact nanoseconds); a message without the expected layout is
    deserialized by rosbags instead (and goes through convert.push_message).
    """
    conns, _, datas = zip(*chunk, strict=True)
    n = len(datas)
    ids = np.fromiter(map(id, conns), dtype=np.int64, count=n)
    order_parts: list[np.ndarray] = []
    out_parts: list[Any] = []
    frame: str | None = ""
    for uid in np.unique(ids).tolist():
        idx = np.flatnonzero(ids == uid)
        ilist = idx.tolist()
        conn = conns[ilist[0]]
        kind = kind_of[conn.topic]
        counts[kind] += len(ilist)
        batch = bagio.decode_fixed([datas[i] for i in ilist], bagio.N_FLOATS[kind])
        items: list[Any] = samples_from_fields(
            kind, batch.stamp_s.tolist(), batch.values[:, list(FIELD_COLUMNS[kind])], imu_frame,
            stamps_ns=batch.stamp_ns.tolist())
        if kind == "attitude" or not batch.ok.all():
            for j, good in enumerate(batch.ok.tolist()):
                if not good:
                    msg = bagio.deserialize(datas[ilist[j]], conn.msgtype, bag)
                    items[j] = _Slow(kind, msg, None, None, False)
                elif not isinstance(items[j], Sample):
                    items[j] = _Slow(kind, items[j], None, None, True)
        if kind == "imu":
            ori: list[Any] = [None] * len(ilist)
            if use_att:
                has = ~(batch.values[:, IMU_ORIENTATION_COV0_COLUMN] < 0.0)
                q = batch.values[:, list(IMU_ORIENTATION_COLUMNS)].tolist()
                ori = [qi if h else None for qi, h in zip(q, has.tolist(), strict=True)]
            if batch.frame_id is not None and not use_att:
                frame = batch.frame_id  # one frame id: taken once for the chunk
            else:  # each IMU message sets its frame id (if it has one) before its push
                frame = None
                items = [it if isinstance(it, _Slow) and not it.decoded
                         else _Slow(kind, it.item if isinstance(it, _Slow) else it, ori[j],
                                    batch.frame_ids[j], True)
                         for j, it in enumerate(items)]
        order_parts.append(idx)
        out_parts.extend(items)
    # back into bag order
    pos = np.empty(n, dtype=np.int64)
    pos[np.concatenate(order_parts)] = np.arange(n)
    entries = [out_parts[k] for k in pos.tolist()]
    return entries, frame


def _feed(obag: bagio.OpenBag, p: Mapping[str, Any], est: FlightEstimator, rec: _Recorder,
          kind_of: Mapping[str, str], total: int, progress: bool,
          user_cb: Callable[[Estimate], None] | None) -> tuple[Sequencer, dict[str, int], float]:
    """Read the bag in order, convert, push through the Sequencer; (seq, counts, read time)."""
    cb = rec.on_estimate
    if user_cb is not None:
        def cb(e: Estimate) -> None:
            rec.on_estimate(e)
            user_cb(e)
    seq = Sequencer(est, float(p["reorder_window"]), on_estimate=cb, on_event=rec.on_event)
    est.on_update = rec.on_update
    counts = dict.fromkeys(REQUIRED_KINDS, 0)
    imu_frame = str(p["imu_frame"])
    use_att = bool(p["use_imu_orientation"])
    sink = rec.bag
    bar = _Progress(total, progress)
    read_s = 0.0
    n = 0
    push = seq.push
    chunks = obag.raw_chunks(list(kind_of), READ_CHUNK)
    clock = time.perf_counter
    try:
        while True:
            r0 = clock()
            chunk = next(chunks, None)
            if chunk is None:
                break
            entries, frame = _decode_chunk(chunk, kind_of, obag.path, imu_frame, use_att,
                                           counts)
            read_s += clock() - r0
            if frame and sink is not None:
                sink.imu_frame_id = frame
            for item in entries:
                if item.__class__ is Sample:  # decoded, converted, nothing else to do
                    push(item)
                    continue
                kind, msg, ori, fid, decoded = item
                if decoded:
                    if sink is not None and fid is not None:
                        sink.imu_frame_id = fid or sink.imu_frame_id
                    push_converted(seq, kind, msg, ori)
                else:  # left to rosbags: the message object
                    if sink is not None and kind == "imu":
                        sink.imu_frame_id = msg.header.frame_id or sink.imu_frame_id
                    push_message(seq, kind, msg, imu_frame, use_att)
            n += len(entries)
            bar.update(n, (rec.last_t - rec.first_t) if rec.first_t is not None else 0.0)
    except bagio.BagError as err:
        raise ReplayError(_bag_error_text(err)) from None
    finally:
        bar.close()
        chunks.close()
    seq.flush()
    return seq, counts, read_s


def _check_counts(info: Mapping[str, Any], topics: Mapping[str, str],
                  read: Mapping[str, int]) -> None:
    """ReplayError if fewer messages were read than the bag declares (a damaged bag can end
    early without an error from the reader)."""
    for kind, name in topics.items():
        declared = int(info["topics"][name]["count"])
        got = int(read.get(DEFAULT_TOPICS[kind], 0))
        if got < declared:
            raise ReplayError(
                f"cannot read bag: {name} has {declared} messages but only {got} could be read "
                "(truncated or corrupt bag?)"
            )


def _no_estimate_reason(seq: Sequencer, est: FlightEstimator, counts: Mapping[str, int],
                        topics: Mapping[str, str]) -> str:
    st = seq.stats
    usable = {k: st.processed.get(k, 0) for k in REQUIRED_KINDS}
    lacking = [topics.get(k, DEFAULT_TOPICS[k]) for k in REQUIRED_KINDS if usable[k] == 0]
    if lacking:
        return (f"no estimate: no usable messages on {', '.join(lacking)} "
                f"(read {dict(counts)}, rejected {st.rejected})")
    return ("no estimate: the estimator never started (it needs an airspeed, an attitude and an "
            f"altitude before an IMU sample; skipped {est.counters.skipped})")


def _by_name(values: np.ndarray) -> dict[str, float]:
    """An augmented-state vector (24,) as {name: float} in AUG_NAMES order."""
    return {n: float(values[i]) for i, n in enumerate(AUG_NAMES)}


def _summary(p: dict[str, Any], bag: Path, topics: Mapping[str, str], counts: Mapping[str, int],
             seq: Sequencer, est: FlightEstimator, rec: _Recorder, csv: _CsvSink,
             bag_sink: _BagSink | None, truth: dict[str, Any] | None, loop_s: float,
             read_s: float) -> dict[str, Any]:
    e = rec.last
    assert e is not None and rec.first_t is not None
    sig = e.sigma()
    final, sigma = _by_name(e.z), _by_name(sig)
    st = seq.stats
    c = est.counters
    topic_name = {k: DEFAULT_TOPICS[k] for k in REQUIRED_KINDS}
    rejected: dict[str, int] = {}
    detail: dict[str, dict[str, int]] = {}
    for k in REQUIRED_KINDS:
        reasons = dict(st.rejected.get(k, {}))
        gate = int(c.rejected_gate.get(k, 0))
        if gate:
            reasons["gate"] = gate
        detail[topic_name[k]] = reasons
        rejected[topic_name[k]] = int(sum(reasons.values()))
    duration = float(rec.last_t - rec.first_t) if rec.last_t is not None else 0.0
    summary: dict[str, Any] = {
        "filter": str(p["filter"]),
        "final": final,
        "sigma": sigma,
        "messages": {topic_name[k]: int(counts[k]) for k in REQUIRED_KINDS},
        "rejected": rejected,
        "nis": {k: s.as_dict() for k, s in rec.nis.items()},
        "runtime_s": loop_s,
        "bag": str(bag),
        "topics": {topic_name[k]: topics.get(k) for k in REQUIRED_KINDS},
        "t_start": float(rec.first_t),
        "t_end": float(rec.last_t),
        "duration_s": duration,
        "realtime_factor": (duration / loop_s) if loop_s > 0 else None,
        "estimates": csv.rows,
        "rejected_detail": detail,
        "skipped": {k: int(v) for k, v in c.skipped.items()},
        "updates": {k: int(v) for k, v in c.updates.items()},
        "imu_gaps": {"count": rec.n_gaps, "longest_s": rec.longest_gap,
                     "threshold_s": float(p["imu_gap_max"]), "gaps": rec.gaps},
        "sequencing": {"reordered": int(st.reordered), "time_jumps": int(st.time_jumps),
                       "unreported_estimates": int(st.unreported),
                       "resets": int(st.resets), "events": rec.events},
        "refused_nonfinite": int(c.refused_nonfinite),
        "background_relinearized": int(c.relinearized),
        "background_relinearize_rejected": int(c.relinearize_rejected),
        "timing": {"read_s": read_s, "csv_s": csv.seconds,
                   "bag_s": bag_sink.seconds if bag_sink else 0.0,
                   "bag_writer_process_s": bag_sink.child_seconds if bag_sink else 0.0,
                   "estimate_s": loop_s - read_s - csv.seconds
                   - (bag_sink.seconds if bag_sink else 0.0)},
        "outputs": {"csv": CSV_NAME, "summary": SUMMARY_NAME, "bag": BAG_NAME},
        "output_bag": {"rate_hz": float(p["publish_rate"]),
                       "messages_per_topic": bag_sink.count if bag_sink else 0},
        "params": {k: v for k, v in p.items() if v != _default(k)},
        "sigma_over_prior": {n: sigma[n] / float(p[f"prior_sigma.{n}"]) for n in ERROR_NAMES},
    }
    if truth is not None:
        tv = truth["errors"]
        summary["truth"] = {n: tv[n] for n in ERROR_NAMES if n in tv}
        es: dict[str, float | None] = {}
        for n, v in summary["truth"].items():
            s = sigma[n]
            d = final[n] - v
            es[n] = _finite_or_none(d / s) if s > 0 else (0.0 if d == 0 else None)
        summary["error_sigma"] = es
        summary["truth_file"] = truth.get("_path")
    return summary


def _default(name: str) -> Any:
    from ..params.schema import PARAMETERS

    spec = PARAMETERS.get(name)
    return spec.default if spec is not None else None


# ---------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``flight-state-estimator replay``."""
    parser.add_argument("bag", metavar="BAG", help="rosbag2 folder (sqlite3 or mcap)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    parser.add_argument("--params-file", metavar="YAML",
                        help="ROS parameter file (the node's; flight_state_estimator: "
                        "{ros__parameters: {...}})")
    parser.add_argument("-p", "--param", action="append", default=[], metavar="NAME:=VALUE",
                        help="set a parameter (repeatable; after --params-file)")
    parser.add_argument("--filter", metavar="NAME", help="ekf, joint_ud or joint "
                        "(default: the parameter 'filter', ekf)")
    parser.add_argument("--remap", action="append", default=[], metavar="FROM:=TO",
                        help="read an input topic from another bag topic, as ROS remapping: "
                        "imu/data:=/my/imu (repeatable)")
    parser.add_argument("--truth", metavar="JSON",
                        help="truth.json to compare with (default: BAG/truth.json if present)")
    parser.add_argument("--force", action="store_true",
                        help="replace DIR if it exists (only a previous replay output)")
    parser.add_argument("--no-report", action="store_true", help="skip report.html and plots")
    parser.add_argument("--no-bag", action="store_true", help="skip the output bag")
    parser.add_argument("--quiet", action="store_true", help="no progress bar, no summary line")


def summary_line(summary: Mapping[str, Any], out: str | Path) -> str:
    """The one-line summary printed at the end."""
    dur = summary["duration_s"]
    rt = summary["runtime_s"]
    n = sum(summary["messages"].values())
    rej = sum(summary["rejected"].values())
    text = (f"replay: {dur:.1f} s flight, {n} messages ({rej} rejected), "
            f"{summary['filter']} in {rt:.1f} s ({dur / rt if rt > 0 else 0:.0f}x real time)")
    if "error_sigma" in summary:
        es = summary["error_sigma"]
        ok = sum(1 for v in es.values() if v is not None and abs(v) <= 3.0)
        text += f"; {ok}/{len(es)} errors within 3 sigma of truth"
    if summary["imu_gaps"]["count"]:
        text += f"; {summary['imu_gaps']['count']} IMU gaps"
    return text + f" -> {out}"


def run(args: argparse.Namespace) -> int:
    """Run the replay from parsed options: 0 on success, 2 on bad input, 1 on failure."""
    try:
        try:
            params = resolve(args.params_file, args.param)
        except ParameterError as err:
            raise ReplayError(f"parameter {err}") from None
        progress = (not args.quiet) and sys.stderr.isatty()
        summary = replay_bag(
            args.bag, args.out, params, filter_name=args.filter, remap=args.remap,
            truth=args.truth, progress=progress, force=args.force,
            report=not args.no_report, write_bag=not args.no_bag,
        )
    except ReplayError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"{PROG}: error: {one_line(err)}", file=sys.stderr)
        return 1
    if "report_error" in summary:
        print(f"{PROG}: warning: no report ({summary['report_error']}); the estimates are in "
              f"{args.out}", file=sys.stderr)
    if not args.quiet:
        print(summary_line(summary, args.out))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m flight_state_estimator.replay BAG --out DIR [...]``."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Estimate flight state and instrument errors offline from a bag; write "
        "estimates.csv, summary.json, report.html and an output bag into DIR.",
    )
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
