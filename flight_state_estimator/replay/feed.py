"""Reading the bag into the estimator: the replay's input path.

The bag's input messages are read in bag (arrival) order, in chunks; the fixed-layout
messages of each topic are decoded and converted at once (:func:`decode_chunk`), the
others one at a time as the node does (convert.push_message), and all are pushed through
the same Sequencer the live node uses (:func:`feed`). A progress bar on stderr if asked.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, NamedTuple

import numpy as np

from ..core.estimator import Estimate, FlightEstimator
from ..core.sequencer import InvalidSample, Sample, Sequencer
from ..ros import bagio
from ..ros.convert import (
    FIELD_COLUMNS,
    IMU_ORIENTATION_COLUMNS,
    IMU_ORIENTATION_COV0_COLUMN,
    IMU_VARIANCE_COLUMNS,
    INPUT_TYPES,
    imu_variances,
    push_converted,
    push_message,
    samples_from_fields,
)
from .errors import ReplayError
from .inputs import REQUIRED_KINDS, bag_error_text
from .outdir import raise_if_terminated

if TYPE_CHECKING:
    from .pipeline import ReplayJob, Segment
    from .recorder import PassRecorder, Recorder


class Progress:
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


READ_CHUNK = 8192
"""Input messages read and decoded at once (bagio.decode_fixed, per topic): about 2.5 MB."""


class _Slow(NamedTuple):
    """A message in bag order that needs more than ``Sequencer.push(sample)``: an IMU
    message whose frame id must be taken first (frame ids changing within a chunk) or
    whose orientation gives an attitude sample or whose covariances change the IMU noise
    (``imu_variance``, use_message_covariance), a message that could not be converted
    (``item`` is its InvalidSample), or one left to rosbags (``decoded`` False: ``item``
    is the message object, for convert.push_message)."""

    kind: str
    item: Any
    orientation: Any
    frame_id: str | None
    decoded: bool
    imu_variance: Any = None


def decode_chunk(chunk: Sequence[tuple[Any, int, bytes]], kind_of: Mapping[str, str],
                  bag: Path, imu_frame: str, use_att: bool,
                  counts: dict[str, int], use_cov: bool = False,
                  ) -> tuple[list[Any], str | None]:
    """The messages of a chunk (rosbags (connection, bag time, CDR bytes)), in bag order:
    a Sample for each message that only needs ``Sequencer.push``, a :class:`_Slow` for the
    others; and the IMU frame id of the whole chunk (None: the IMU messages carry their
    own, in their _Slow entries). ``counts`` (messages per kind) is updated.

    The fixed-layout input messages of each topic are decoded and converted at once
    (bagio.decode_fixed, convert.samples_from_fields, their stamps made Stamps: float
    seconds with the exact nanoseconds); a message without the expected layout is
    deserialized by rosbags instead (and goes through convert.push_message); one that is
    not a message of its type at all is dropped as ``malformed`` (counted, as the node
    does), not a reason to refuse the flight. With ``use_cov`` (use_message_covariance)
    an IMU message whose covariances differ from the one before it carries them (its
    _Slow's imu_variance).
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
                    try:
                        msg = bagio.deserialize(datas[ilist[j]], conn.msgtype, bag)
                    except bagio.BagError:
                        items[j] = _Slow(kind, InvalidSample("malformed"), None, None, True)
                    else:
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
                items = [it if isinstance(it, _Slow) and (
                             not it.decoded or isinstance(it.item, InvalidSample))
                         else _Slow(kind, it.item if isinstance(it, _Slow) else it, ori[j],
                                    batch.frame_ids[j], True)
                         for j, it in enumerate(items)]
            if use_cov:
                items = _with_variances(items, batch.values[:, list(IMU_VARIANCE_COLUMNS)])
        order_parts.append(idx)
        out_parts.extend(items)
    # back into bag order
    pos = np.empty(n, dtype=np.int64)
    pos[np.concatenate(order_parts)] = np.arange(n)
    entries = [out_parts[k] for k in pos.tolist()]
    return entries, frame


def _with_variances(items: list[Any], diag: np.ndarray) -> list[Any]:
    """The IMU items of a chunk with their noise variances (convert.imu_variances of the
    covariance diagonals ``diag``) where they change: the first message and every one
    whose variances differ from the message before."""
    var = imu_variances(diag)
    prev = np.vstack([np.full((1, var.shape[1]), -1.0), var[:-1]])
    changed = ~((var == prev) | (np.isnan(var) & np.isnan(prev))).all(axis=1)
    out = list(items)
    for j in np.flatnonzero(changed).tolist():
        it = out[j]
        if isinstance(it, _Slow):
            if it.decoded:  # a message left to rosbags gets its own from push_message
                out[j] = it._replace(imu_variance=var[j])
        else:
            out[j] = _Slow("imu", it, None, None, True, var[j])
    return out


def feed(job: ReplayJob, est: FlightEstimator, rec: Recorder | PassRecorder,
         user_cb: Callable[[Estimate], None] | None = None, history: bool = True,
         ) -> tuple[Sequencer, dict[str, int], float]:
    """Read the job's bags in order, convert, push through a Sequencer into ``est``, with
    ``rec``'s hooks (and ``user_cb`` after rec.on_estimate); (seq, counts, read time). A
    bag after the first is another maneuver: Sequencer.new_segment before it.
    ``history`` False: the Sequencer keeps no checkpoints (sequencer.HistoryNeeded at the
    first sample to re-sequence)."""
    p = job.params
    cb = rec.on_estimate
    if user_cb is not None:
        def cb(e: Estimate) -> None:
            rec.on_estimate(e)
            user_cb(e)
    # report_late: a late IMU sample's estimate too (the recorder puts its row in place)
    seq = Sequencer(est, float(p["reorder_window"]), on_estimate=cb, on_event=rec.on_event,
                    report_late=True, history=history)
    est.on_update = rec.on_update
    counts = dict.fromkeys(REQUIRED_KINDS, 0)
    bar = Progress(job.total, job.progress)
    read_s = 0.0
    done = 0
    try:
        for i, seg in enumerate(job.segments):
            if i:
                seq.new_segment()
            seg_counts = dict.fromkeys(REQUIRED_KINDS, 0)
            read_s += _feed_segment(seg, p, seq, rec, seg_counts, bar, done)
            check_counts(seg, seg_counts)
            for kind, n in seg.wrong_type.items():  # not read: counted as such
                seg_counts[kind] += n
                seq.stats.received[kind] += n
                seq.stats.reject(kind, "wrong_type", n)
            for k, n in seg_counts.items():
                counts[k] += n
            done += sum(seg_counts.values())
        seq.flush()
    finally:
        bar.close()
    rec.end()
    return seq, counts, read_s


def check_counts(seg: Segment, read: Mapping[str, int]) -> None:
    """ReplayError if fewer messages were read than the bag declares (a damaged bag can end
    early without an error from the reader)."""
    for kind, name in seg.topics.items():
        declared = int(seg.info["topics"][name]["count"]) - seg.wrong_type.get(kind, 0)
        got = int(read.get(kind, 0))
        if got < declared:
            raise ReplayError(
                f"cannot read bag {seg.path}: {name} has {declared} messages but only {got} "
                "could be read (truncated or corrupt bag?)"
            )


def _feed_segment(seg: Segment, p: Mapping[str, Any], seq: Sequencer,
                  rec: Recorder | PassRecorder, counts: dict[str, int], bar: Progress,
                  done: int) -> float:
    """One bag into the sequencer; the time spent reading and decoding it."""
    obag, kind_of = seg.obag, seg.kind_of
    imu_frame = str(p["imu_frame"])
    use_att = bool(p["use_imu_orientation"])
    use_cov = bool(p["use_message_covariance"])
    sink = rec.bag
    read_s = 0.0
    n = done
    push = seq.push
    chunks = obag.raw_chunks(list(kind_of), READ_CHUNK,
                             types={name: INPUT_TYPES[kind] for name, kind in kind_of.items()})
    clock = time.perf_counter
    try:
        while True:
            r0 = clock()
            chunk = next(chunks, None)
            if chunk is None:
                break
            entries, frame = decode_chunk(chunk, kind_of, obag.path, imu_frame, use_att,
                                          counts, use_cov)
            read_s += clock() - r0
            if frame and sink is not None:
                sink.imu_frame_id = frame
            # the bag's log time: the recorder's receive time, the messages' arrival
            arrivals = (np.fromiter((c[1] for c in chunk), np.int64, len(chunk))
                        * 1e-9).tolist()
            for item, arrived in zip(entries, arrivals, strict=True):
                if item.__class__ is Sample:  # decoded, converted, nothing else to do
                    push(item, arrived)
                    continue
                kind, msg, ori, fid, decoded, var = item
                if decoded:
                    if sink is not None and fid is not None:
                        sink.imu_frame_id = fid or sink.imu_frame_id
                    push_converted(seq, kind, msg, ori, var, arrived)
                else:  # left to rosbags: the message object
                    if sink is not None and kind == "imu":
                        sink.imu_frame_id = msg.header.frame_id or sink.imu_frame_id
                    push_message(seq, kind, msg, imu_frame, use_att, use_cov, arrived)
            n += len(entries)
            raise_if_terminated()
            bar.update(n, (rec.last_t - rec.first_t) if rec.first_t is not None else 0.0)
    except bagio.BagError as err:
        raise ReplayError(bag_error_text(err)) from None
    finally:
        chunks.close()
    return read_s
