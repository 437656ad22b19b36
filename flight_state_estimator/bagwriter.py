"""The replay's output bag writer (in the replay process or in a child process).

Kept light on purpose: the child process (``python -c "...bag_writer_child()"``)
imports only numpy, rosbags and the ROS message packages (through rosmsgs), not the
estimator, so that it is ready within a few tenths of a second. The replay sends it
batches of estimates (:class:`BagWriter.write`); the messages are built by
``rosmsgs.CdrEncoder.encode_batch``, the same bytes as the node's messages.
"""

from __future__ import annotations

import os
import pickle
import queue
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from . import bagio

OUTPUT_TOPICS: dict[str, str] = {
    "state": "nav_msgs/msg/Odometry",
    "imu/corrected": "sensor_msgs/msg/Imu",
    "instrument_errors": "diagnostic_msgs/msg/DiagnosticArray",
}
"""Output topic (relative name, as in the contract) -> type."""


class BagWriterError(Exception):
    """The output bag cannot be written; the message is one line."""


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


class BagWriter:
    """Builds the output messages (rosmsgs, shared with the node) and writes them (mcap).

    ``params``: world_frame, base_frame, imu_frame; ``topics``: output topic -> bag topic.
    """

    def __init__(self, path: Path, params: Mapping[str, Any], topics: Mapping[str, str]) -> None:
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        try:
            from . import rosmsgs
        except ImportError as err:
            raise BagWriterError(
                f"the output bag needs rclpy and the ROS message packages ({_one_line(err)}); "
                "install them or use --no-bag"
            ) from None
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.encoder = rosmsgs.CdrEncoder(str(params["world_frame"]), str(params["base_frame"]),
                                          str(params["imu_frame"]))
        self.count = 0
        store = bagio.get_typestore()
        try:
            self.writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
            self.writer.open()
            self.conns = {
                t: self.writer.add_connection(bagio.normalize_topic(topics.get(t, t)), typ,
                                              typestore=store)
                for t, typ in OUTPUT_TOPICS.items()
            }
        except Exception as err:
            raise BagWriterError(f"cannot create output bag {path}: {_one_line(err)}") from None

    def write(self, batch: Mapping[str, Any]) -> None:
        """Write a batch of ticks: arrays ``t`` (N,), ``z`` (N, 24), ``P`` (N, 24, 24),
        ``psi`` (N,), ``imu_corrected`` (N, 6), ``imu_cov`` (N, 6, 6) and the list
        ``frame_id``; each tick's three messages stamped (bag time) with its t."""
        t = batch["t"]
        states, imus, diags = self.encoder.encode_batch(
            t, batch["z"], batch["P"], batch["psi"], batch["imu_corrected"], batch["imu_cov"],
            batch["frame_id"])
        w, c = self.writer, self.conns
        cs, ci, cd = c["state"], c["imu/corrected"], c["instrument_errors"]
        stamps = np.rint(t * 1e9).astype(np.int64).tolist()  # round(t * 1e9), as the stamps
        for ns, st, im, di in zip(stamps, states, imus, diags, strict=True):
            w.write(cs, ns, st)
            w.write(ci, ns, im)
            w.write(cd, ns, di)
        self.count += len(states)

    def close(self) -> None:
        try:
            self.writer.close()
        except Exception as err:
            raise BagWriterError(f"cannot write output bag: {_one_line(err)}") from None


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
        writer = BagWriter(Path(cfg["path"]), cfg["params"], cfg["topics"])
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
        pickle.dump(("error", _one_line(err) or type(err).__name__), outp)
    outp.flush()
