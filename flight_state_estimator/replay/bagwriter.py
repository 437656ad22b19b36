"""The replay's output bag writer (in the replay process or in a child process).

Kept light on purpose: the child process (``python -c "...bag_writer_child()"``)
imports only numpy, rosbags' writer and the ROS message packages (through ros.cdr),
not the estimator; it loads rosbags' type store for the message definitions
(:func:`message_definitions`) while the replay estimates, so that the replay's own
process does not (it decodes its inputs without it, ros/bagio.py). The replay sends it
batches of estimates, only what the three output messages need
(:meth:`BagWriter.write`); the messages are built by ``ros.cdr.CdrEncoder.encode_batch``,
the same bytes as the node's messages, stamped with the estimates' exact
integer-nanosecond stamps.
"""

from __future__ import annotations

import gc
import os
import pickle
import queue
import struct
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..ros import bagio
from ..text import one_line

OUTPUT_TOPICS: dict[str, str] = {
    "state": "nav_msgs/msg/Odometry",
    "imu/corrected": "sensor_msgs/msg/Imu",
    "instrument_errors": "diagnostic_msgs/msg/DiagnosticArray",
    "air_velocity": "geometry_msgs/msg/TwistWithCovarianceStamped",
}
"""Output topic (relative name, as in the contract) -> type."""


class BagWriterError(Exception):
    """The output bag cannot be written; the message is one line."""


def message_definitions() -> dict[str, tuple[str, str]]:
    """{output type: (message definition, RIHS01 hash)} from rosbags' type store, for
    :class:`BagWriter`."""
    store = bagio.get_typestore()
    return {typ: (store.generate_msgdef(typ, ros_version=2)[0], store.hash_rihs01(typ))
            for typ in OUTPUT_TOPICS.values()}


class BagWriter:
    """Builds the output messages (ros.cdr, shared with the node) and writes them (mcap).

    ``params``: world_frame, base_frame, imu_frame; ``topics``: output topic -> bag topic;
    ``msgdefs``: :func:`message_definitions` (computed here if not given).
    """

    def __init__(self, path: Path, params: Mapping[str, Any], topics: Mapping[str, str],
                 msgdefs: Mapping[str, tuple[str, str]] | None = None) -> None:
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        try:
            from ..ros.cdr import CdrEncoder
        except ImportError as err:
            raise BagWriterError(
                f"the output bag needs rclpy and the ROS message packages ({one_line(err)}); "
                "install them or use --no-bag"
            ) from None
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.encoder = CdrEncoder(str(params["world_frame"]), str(params["base_frame"]),
                                  str(params["imu_frame"]))
        self.count = 0
        try:
            defs = message_definitions() if msgdefs is None else msgdefs
            self.writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
            self.writer.open()
            self.conns = {
                t: self.writer.add_connection(bagio.normalize_topic(topics.get(t, t)), typ,
                                              msgdef=defs[typ][0], rihs01=defs[typ][1])
                for t, typ in OUTPUT_TOPICS.items()
            }
        except Exception as err:
            raise BagWriterError(f"cannot create output bag {path}: {one_line(err)}") from None
        self.fast = fast_mcap_ok(self.writer)

    def write(self, batch: Mapping[str, Any]) -> None:
        """Write a batch of ticks: arrays ``ns`` (N,) (the estimates' stamps, integer
        nanoseconds), ``z`` (N, 24), ``P`` (N, 6, 18) (the state rows of the covariance,
        columns 0..17) or (N, 24, 24), ``P_diag`` (N, 24) (its diagonal), ``psi`` (N,),
        ``imu_corrected`` (N, 6), ``imu_cov`` (N, 6, 6) and the list ``frame_id``; each
        tick's messages have its stamp as header stamp and bag time (``air_velocity``: the
        twist of its ``state``, CdrEncoder.air_velocity_from_state)."""
        ns = batch["ns"]
        states, imus, diags = self.encoder.encode_batch(
            ns, batch["z"], batch["P"], batch["psi"], batch["imu_corrected"],
            batch["imu_cov"], batch["frame_id"], p_diag=batch.get("P_diag"))
        c = self.conns
        air = self.encoder.air_velocity_from_state
        stamps = np.asarray(ns).tolist()
        msgs = [(conn, t, data) for t, st, im, di in zip(stamps, states, imus, diags, strict=True)
                for conn, data in ((c["state"], st), (c["imu/corrected"], im),
                                   (c["instrument_errors"], di), (c["air_velocity"], air(st)))]
        if self.fast:
            write_mcap_messages(self.writer, msgs)
        else:
            w = self.writer
            for conn, t, data in msgs:
                w.write(conn, t, data)
        self.count += len(states)

    def close(self) -> None:
        try:
            self.writer.close()
        except Exception as err:
            raise BagWriterError(f"cannot write output bag: {one_line(err)}") from None


_MCAP_MESSAGE = struct.Struct("<BQHIQQ")
"""An MCAP Message record's opcode (0x05), record length, channel id, sequence (0), log
time and publish time, before the message data (rosbags' McapWriter.write layout)."""
_MCAP_CHUNK_BYTES = 2**20
"""rosbags' McapWriter closes a chunk after the message that takes it beyond this."""


def fast_mcap_ok(writer: Any) -> bool:
    """Whether :func:`write_mcap_messages` can write for this rosbags Writer: an
    uncompressed mcap storage of the rosbags version whose McapWriter it mirrors."""
    try:
        from importlib.metadata import version

        from rosbags.rosbag2.enums import CompressionMode
        from rosbags.rosbag2.storage_mcap import McapWriter
    except Exception:
        return False
    st = writer.storage
    return (version("rosbags").startswith(_FAST_MCAP_ROSBAGS) and type(st) is McapWriter
            and writer.compression_mode == CompressionMode.NONE
            and all(hasattr(st, a) for a in ("chunk", "channel_stats", "message_start_time",
                                                "message_end_time", "close_chunk")))


_FAST_MCAP_ROSBAGS = ("0.10.", "0.11.")
"""rosbags versions whose McapWriter.write this mirrors (tested byte for byte)."""


def write_mcap_messages(writer: Any, msgs: list[tuple[Any, int, bytes]]) -> None:
    """``writer.write(connection, timestamp, data)`` for each message, in order, with the
    same effect on the file (byte for byte, tested) and on the writer's counts, without
    rosbags' per-message Python (about 10 us a message): the Message records of a chunk
    are packed with one struct and written at once, and the chunk is closed where
    McapWriter.write would close it. Only when :func:`fast_mcap_ok`."""
    st = writer.storage
    counts = writer.counts
    stats = st.channel_stats
    pack = _MCAP_MESSAGE.pack
    limit = _MCAP_CHUNK_BYTES
    chunk = st.chunk
    index = chunk.msgs
    pos = chunk.bio.tell()
    parts: list[bytes] = []
    seg: list[int] = []  # timestamps of the messages in this chunk, from this call

    def finish() -> None:
        chunk.bio.write(b"".join(parts))
        parts.clear()
        lo, hi = min(seg), max(seg)
        chunk.message_start_time = min(lo, chunk.message_start_time)
        chunk.message_end_time = max(hi, chunk.message_end_time)
        st.message_start_time = min(lo, st.message_start_time)
        st.message_end_time = max(hi, st.message_end_time)
        writer.min_timestamp = min(lo, writer.min_timestamp)
        writer.max_timestamp = max(hi, writer.max_timestamp)
        seg.clear()

    for conn, ts, data in msgs:
        cid = conn.id
        counts[cid] += 1
        stats[cid] += 1
        index[cid].append((ts, pos))
        parts.append(pack(0x05, 22 + len(data), cid, 0, ts, ts))
        parts.append(data)
        seg.append(ts)
        pos += 31 + len(data)
        if pos > limit:
            finish()
            st.close_chunk()
            chunk = st.chunk
            index = chunk.msgs
            pos = chunk.bio.tell()
    if seg:
        finish()


def bag_writer_child() -> None:
    """Entry of the output-bag writer process (stdin: pickled config, batches, None).

    Answers on stdout with pickled ``("ok", seconds busy)`` or ``("error", text)``.
    """
    inp, outp = sys.stdin.buffer, sys.stdout.buffer
    # A reader thread drains the pipe while the batches are written, so the parent
    # never waits for a batch to be written before it can send the next one.
    batches: queue.Queue[Any] = queue.Queue(maxsize=16)

    def reader() -> None:
        try:
            while True:
                item = pickle.load(inp)
                batches.put(item)
                if item is None:
                    return
        except BaseException as err:
            batches.put(err)

    try:
        cfg = pickle.load(inp)
        writer = BagWriter(Path(cfg["path"]), cfg["params"], cfg["topics"], cfg.get("msgdefs"))
        gc.freeze()  # the imports' objects: out of the full collections' way
        threading.Thread(target=reader, daemon=True).start()
        busy = 0.0
        while True:
            batch = batches.get()
            if batch is None:
                break
            if isinstance(batch, BaseException):
                raise batch
            t0 = time.perf_counter()
            writer.write(batch)
            busy += time.perf_counter() - t0
        writer.close()
        pickle.dump(("ok", busy), outp)
    except BaseException as err:  # report everything to the parent, one line
        pickle.dump(("error", one_line(err)), outp)
    outp.flush()
