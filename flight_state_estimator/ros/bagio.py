"""rosbag2 reading and writing helpers (pure rosbags + numpy, no rclpy).

Topic names: the contract names the input topics relatively (``imu/data``, ...);
a node in the root namespace resolves them to ``/imu/data``, which is how they
appear in a recorded bag. :data:`INPUT_TOPICS` holds the relative names,
:data:`BAG_TOPICS` the absolute ones written by the simulator, and every reader
here accepts either form (:func:`normalize_topic`).

Writing: :func:`encode_stamped_batch` builds the CDR bytes of many messages of
a fixed-layout type (``std_msgs/Header`` followed only by float64 fields, which
covers all four input types) at once with numpy, byte-identical to
``typestore.serialize_cdr`` (tested); :func:`write_bag` writes them with
``rosbags.rosbag2.Writer`` (sqlite3 or mcap).

Reading: :func:`iter_messages` yields ``(topic, msgtype, timestamp_ns, msg)`` via
``rosbags.highlevel.AnyReader`` (sqlite3 and mcap); every failure to read a bag
raises :class:`BagError` with a one-line message.

A little over 500 lines: the fixed-layout codec of the input messages stays here, beside
the reading and writing it serves, because the simulator and the replay use it without
rclpy (:mod:`.cdr`, the node's and the output bag's serialization, needs the ROS
message packages).
"""

from __future__ import annotations

import contextlib
import itertools
import json
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from ..text import one_line

INPUT_TOPICS: dict[str, str] = {
    "imu": "imu/data",
    "air_data": "air_data",
    "altitude": "altitude",
    "attitude": "attitude",
}
"""Input kind -> topic name as in the contract (relative)."""

INPUT_TYPES: dict[str, str] = {
    "imu": "sensor_msgs/msg/Imu",
    "air_data": "geometry_msgs/msg/Vector3Stamped",
    "altitude": "geometry_msgs/msg/PointStamped",
    "attitude": "geometry_msgs/msg/QuaternionStamped",
}
"""Input kind -> ROS 2 message type."""

FRAME_IDS: dict[str, str] = {
    "imu": "imu_link",
    "air_data": "base_link",
    "altitude": "base_link",
    "attitude": "base_link",
}
"""Input kind -> header.frame_id written by the simulator."""

N_FLOATS: dict[str, int] = {"imu": 37, "air_data": 3, "altitude": 3, "attitude": 4}
"""Number of float64 fields after the header of each input type (fixed layout)."""

TRUTH_JSON = "truth.json"
TRUTH_CSV = "truth.csv"


def normalize_topic(name: str) -> str:
    """Absolute form of a topic name: ``imu/data`` and ``/imu/data`` -> ``/imu/data``."""
    return "/" + name.strip().strip("/")


BAG_TOPICS: dict[str, str] = {k: normalize_topic(v) for k, v in INPUT_TOPICS.items()}
"""Input kind -> absolute topic name, as written into bags."""


def topic_kind(topic: str) -> str | None:
    """Input kind (``imu``, ``air_data``, ...) of a topic in either form, or None."""
    t = normalize_topic(topic)
    for kind, name in BAG_TOPICS.items():
        if t == name:
            return kind
    return None


def resolve_kind(name: str) -> str:
    """Input kind from a kind (``imu``) or a topic name (``imu/data``, ``/imu/data``)."""
    if name in INPUT_TOPICS:
        return name
    kind = topic_kind(name)
    if kind is None:
        choices = ", ".join(dict.fromkeys(list(INPUT_TOPICS) + list(INPUT_TOPICS.values())))
        raise ValueError(f"unknown input topic {name!r} (choose from {choices})")
    return kind


class BagError(ValueError):
    """A bag cannot be read or written; the message is one line."""


@lru_cache(maxsize=1)
def get_typestore() -> Any:
    """The rosbags typestore for ROS 2 Jazzy (Humble if this rosbags lacks Jazzy)."""
    from rosbags.typesys import Stores
    from rosbags.typesys import get_typestore as _get

    store = getattr(Stores, "ROS2_JAZZY", None) or Stores.ROS2_HUMBLE
    return _get(store)


# ---------------------------------------------------------------------------
# Fast CDR encoding of Header + float64 messages
# ---------------------------------------------------------------------------


def _layout(frame_id: str, n_floats: int) -> tuple[np.dtype, int, int]:
    """Structured dtype of one CDR message: encapsulation, header, padding, float64s."""
    fid = frame_id.encode("utf-8") + b"\x00"
    # Offsets after the 4-byte encapsulation header: sec 0, nanosec 4, strlen 8, chars 12.
    end = 12 + len(fid)
    data_off = (end + 7) // 8 * 8
    size = 4 + data_off + 8 * n_floats
    dtype = np.dtype(
        {
            "names": ["enc", "sec", "nanosec", "strlen", "frame", "data"],
            "formats": ["V4", "<i4", "<u4", "<u4", f"S{len(fid)}", ("<f8", (n_floats,))],
            "offsets": [0, 4, 8, 12, 16, 4 + data_off],
            "itemsize": size,
        }
    )
    return dtype, len(fid), size


def split_stamp(stamp_ns: int) -> tuple[int, int]:
    """builtin_interfaces/Time (sec, nanosec) of a stamp in ns (nanosec in [0, 1e9))."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return sec, nsec


def encode_stamped_batch(
    stamps_ns: Sequence[int] | np.ndarray, frame_id: str, values: np.ndarray
) -> list[bytes]:
    """CDR (little endian) bytes of messages ``Header + float64[n]``, one per row of values.

    ``values`` has shape (N, n) in the message's field order, e.g. for
    sensor_msgs/Imu: orientation (4), orientation_covariance (9), angular_velocity
    (3), its covariance (9), linear_acceleration (3), its covariance (9).
    """
    vals = np.atleast_2d(np.asarray(values, dtype="<f8"))
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if stamps.ndim != 1 or vals.shape[0] != stamps.shape[0]:
        raise ValueError(f"{stamps.shape[0]} stamps for {vals.shape[0]} rows of values")
    dtype, slen, size = _layout(frame_id, vals.shape[1])
    buf = np.zeros(stamps.shape[0], dtype=dtype)
    buf["enc"] = np.void(b"\x00\x01\x00\x00")
    sec, nsec = np.divmod(stamps, 1_000_000_000)
    if np.any(sec > np.iinfo(np.int32).max) or np.any(sec < np.iinfo(np.int32).min):
        raise ValueError("stamp out of the int32 seconds range of builtin_interfaces/Time")
    buf["sec"] = sec
    buf["nanosec"] = nsec
    buf["strlen"] = slen
    buf["frame"] = frame_id.encode("utf-8")
    buf["data"] = vals
    raw = buf.tobytes()
    return [raw[i : i + size] for i in range(0, len(raw), size)]


def decode_stamped_batch(datas: Sequence[bytes], n_floats: int) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`encode_stamped_batch` for equal-length little-endian messages.

    Returns (stamps_ns (N,), values (N, n_floats)). Raises BagError when the
    messages do not have that layout (then deserialize them with rosbags).
    """
    if not datas:
        return np.zeros(0, dtype=np.int64), np.zeros((0, n_floats))
    first = bytes(datas[0][:16])
    if len(first) < 16 or first[:2] != b"\x00\x01":
        raise BagError("not a little-endian CDR message")
    slen = int.from_bytes(first[12:16], "little")
    size = 4 + (12 + slen + 7) // 8 * 8 + 8 * n_floats
    if any(len(d) != size for d in datas):
        raise BagError("messages do not share one fixed layout")
    arr = np.frombuffer(b"".join(bytes(d) for d in datas), dtype=np.uint8).reshape(-1, size)
    sec = arr[:, 4:8].copy().view("<i4")[:, 0].astype(np.int64)
    nsec = arr[:, 8:12].copy().view("<u4")[:, 0].astype(np.int64)
    vals = arr[:, size - 8 * n_floats :].copy().view("<f8").astype(float)
    return sec * 1_000_000_000 + nsec, vals


@dataclass
class FixedBatch:
    """Messages ``Header + float64[n]`` decoded at once (:func:`decode_fixed`).

    Row i of ``stamp_s``, ``values`` and ``frame_ids`` is message i when ``ok[i]``;
    the messages with ``ok[i]`` False do not have the expected layout and are left
    to rosbags (:func:`deserialize`).
    """

    ok: np.ndarray
    """(N,) bool: decoded here."""
    stamp_s: np.ndarray
    """(N,) header.stamp as float seconds (sec + nanosec * 1e-9, as convert.stamp_seconds)."""
    values: np.ndarray
    """(N, n) the float64 fields after the header, in message order."""
    frame_ids: list[str]
    """header.frame_id of each message."""
    stamp_ns: np.ndarray | None = None
    """(N,) int64 header.stamp in nanoseconds (sec * 1e9 + nanosec), exact."""
    frame_id: str | None = None
    """The one frame_id of every message, when they are all decoded and share it; else None."""


def decode_fixed(datas: Sequence[bytes], n_floats: int) -> FixedBatch:
    """Decode many CDR messages of a type ``std_msgs/Header + float64[n_floats]`` with numpy.

    Covers the four input types (:data:`N_FLOATS`). Little-endian CDR only; a
    message whose length, string length, terminating NUL or encapsulation does not
    fit that layout (or whose frame_id is not UTF-8) gets ``ok`` False. The values
    are the exact float64s rosbags would give.
    """
    n = len(datas)
    ok = np.zeros(n, dtype=bool)
    stamp = np.zeros(n)
    stamp_ns = np.zeros(n, dtype=np.int64)
    vals = np.zeros((n, n_floats))
    frames = [""] * n
    if not n:
        return FixedBatch(ok, stamp, vals, frames, stamp_ns)
    lens = np.fromiter(map(len, datas), dtype=np.int64, count=n)
    sizes, counts = np.unique(lens, return_counts=True)
    size = int(sizes[counts.argmax()])  # the common length; the others go to rosbags
    same = lens == size
    # encapsulation 4, stamp 8, string length 4, >= 1 char (the NUL), padding to 8: >= 20
    if size < 20 + 8 * n_floats or (size - 4 - 8 * n_floats) % 8:
        return FixedBatch(ok, stamp, vals, frames, stamp_ns)
    idx = np.flatnonzero(same)
    arr = np.frombuffer(b"".join([datas[i] for i in idx.tolist()]), dtype=np.uint8)
    arr = arr.reshape(idx.size, size)
    data_off = size - 8 * n_floats
    slen = arr[:, 12:16].copy().view("<u4")[:, 0].astype(np.int64)
    good = (arr[:, 0] == 0) & (arr[:, 1] == 1) & (slen >= 1)
    good &= 4 + (12 + slen + 7) // 8 * 8 == data_off
    nul = np.minimum(15 + slen, size - 1)
    good &= arr[np.arange(idx.size), nul] == 0
    sec_i = arr[:, 4:8].copy().view("<i4")[:, 0].astype(np.int64)
    nsec_i = arr[:, 8:12].copy().view("<u4")[:, 0].astype(np.int64)
    sec, nsec = sec_i.astype(float), nsec_i.astype(float)
    rows = idx[good]
    ok[rows] = True
    stamp[rows] = sec[good] + nsec[good] * 1e-9
    stamp_ns[rows] = sec_i[good] * 1_000_000_000 + nsec_i[good]
    vals[rows] = arr[good, data_off:].copy().view("<f8")
    # frame ids: usually one for the whole topic
    common = None
    gi = np.flatnonzero(good)
    if gi.size:
        lengths = slen[gi]
        first = bytes(arr[gi[0], 16 : 16 + lengths[0] - 1])
        raw_ids = arr[gi, 16 : 16 + int(lengths.max()) - 1]
        if (lengths == lengths[0]).all() and (raw_ids == raw_ids[0]).all():
            try:
                text = first.decode("utf-8")
            except UnicodeDecodeError:
                ok[rows] = False
            else:
                if rows.size == n:
                    frames = [text] * n
                else:
                    for r in rows.tolist():
                        frames[r] = text
                common = text
        else:
            for k, r in zip(gi.tolist(), rows.tolist(), strict=True):
                try:
                    frames[r] = bytes(arr[k, 16 : 16 + slen[k] - 1]).decode("utf-8")
                except UnicodeDecodeError:
                    ok[r] = False
    return FixedBatch(ok, stamp, vals, frames, stamp_ns,
                      common if common is not None and ok.all() else None)


def deserialize(data: bytes, msgtype: str, bag_path: str | Path = "") -> Any:
    """A rosbags message object from its CDR bytes; BagError (one line) if they are not one."""
    try:
        return get_typestore().deserialize_cdr(data, msgtype)
    except Exception as err:
        raise BagError(f"cannot read bag {bag_path}: {one_line(err)}") from None


# ---------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------


@dataclass
class TopicData:
    """Serialized messages of one topic: CDR bytes and their bag timestamps (ns)."""

    topic: str
    msgtype: str
    timestamps_ns: np.ndarray
    data: list[bytes]


def write_bag(
    path: str | Path,
    topics: Sequence[TopicData],
    storage: str = "sqlite3",
    version: int = 9,
) -> dict[str, int]:
    """Write a rosbag2 folder at ``path`` (must not exist) with the given topics.

    Messages of all topics are written in timestamp order; on equal timestamps
    the order of ``topics`` decides (the simulator puts the IMU last, after the
    measurements, as the estimator orders equal stamps). Returns the message
    count per topic. Raises BagError on failure (the partial folder is left for
    the caller to remove).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugins = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
    if storage not in plugins:
        raise BagError(f"unknown storage {storage!r} (choose sqlite3 or mcap)")
    for td in topics:
        if len(td.data) != len(td.timestamps_ns):
            raise BagError(f"{td.topic}: {len(td.data)} messages, {len(td.timestamps_ns)} stamps")
    typestore = get_typestore()
    # Global order: by timestamp, then by topic order, then by index (stable).
    stamps = np.concatenate([np.asarray(td.timestamps_ns, dtype=np.int64) for td in topics])
    which = np.concatenate([np.full(len(td.data), i) for i, td in enumerate(topics)])
    index = np.concatenate([np.arange(len(td.data)) for td in topics])
    order = np.lexsort((index, which, stamps))
    try:
        with Writer(Path(path), version=version, storage_plugin=plugins[storage]) as writer:
            conns = [
                writer.add_connection(td.topic, td.msgtype, typestore=typestore) for td in topics
            ]
            for k in order:
                i = int(which[k])
                writer.write(conns[i], int(stamps[k]), topics[i].data[int(index[k])])
    except Exception as err:  # rosbags raises several types; report one line
        raise BagError(f"cannot write bag {path}: {one_line(err)}") from None
    return {td.topic: len(td.data) for td in topics}


# ---------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------


BAG_FOLDER_SUFFIXES = (".db3", ".mcap", ".db3-shm", ".db3-wal", ".db3-journal", ".yaml",
                       ".json", ".csv")
"""The files a bag folder written here holds (the bag, its metadata, truth.json/.csv)."""


def bag_out_problem(out: Path, force: bool) -> str | None:
    """Why a bag folder may not be written to ``out`` (None: it may): it exists and
    ``force`` is off, it exists and is not a bag folder or an empty folder (--force
    replaces only those), or its parent is not a directory."""
    if out.exists() or out.is_symlink():
        if not force:
            return f"{out} exists (use --force to replace it)"
        if not _replaceable(out):
            return f"{out} exists and is not a bag folder; not replacing it"
    if out.parent.exists() and not out.parent.is_dir():
        return f"parent of {out} is not a directory"
    return None


def _replaceable(path: Path) -> bool:
    """An existing folder --force may replace: empty, or a bag folder (metadata.yaml and
    only the files of BAG_FOLDER_SUFFIXES)."""
    if path.is_symlink() or not path.is_dir():
        return False
    entries = list(path.iterdir())
    if not entries:
        return True
    return (path / "metadata.yaml").is_file() and all(
        e.is_file() and e.name.endswith(BAG_FOLDER_SUFFIXES) for e in entries)


def _check_bag_path(bag_path: str | Path) -> Path:
    p = Path(bag_path)
    if not p.exists():
        raise BagError(f"bag not found: {p}")
    if p.is_dir() and not (p / "metadata.yaml").is_file():
        raise BagError(f"not a rosbag2 folder (no metadata.yaml): {p}")
    if p.is_file() and p.suffix not in (".bag",):
        raise BagError(f"not a rosbag2 folder: {p} (give the bag's directory)")
    return p


def _open_reader(p: Path) -> Any:
    from rosbags.highlevel import AnyReader

    try:
        reader = AnyReader([p], default_typestore=get_typestore())
        reader.open()
    except Exception as err:
        raise BagError(f"cannot open bag {p}: {one_line(err)}") from None
    return reader


def _select(reader: Any, topics: Iterable[str] | None) -> list[Any]:
    if topics is None:
        return list(reader.connections)
    wanted = {normalize_topic(t) for t in topics}
    return [c for c in reader.connections if normalize_topic(c.topic) in wanted]


@contextlib.contextmanager
def _opened(bag_path: str | Path) -> Iterator[Any]:
    """An open AnyReader; any read failure inside becomes a one-line BagError; always closed."""
    p = _check_bag_path(bag_path)
    reader = _open_reader(p)
    try:
        yield reader
    except BagError:
        raise
    except Exception as err:
        raise BagError(f"cannot read bag {p}: {one_line(err)}") from None
    finally:
        try:
            reader.close()
        except Exception:
            pass


def iter_messages(
    bag_path: str | Path, topics: Iterable[str] | None = None, raw: bool = False
) -> Iterator[tuple[str, str, int, Any]]:
    """Yield ``(topic, msgtype, timestamp_ns, msg)`` in bag-timestamp order.

    ``topics`` filters by name, relative or absolute (``imu/data`` matches
    ``/imu/data``); the topic yielded is the name recorded in the bag.
    ``msg`` is the rosbags message object, or the CDR bytes with ``raw=True``.
    Reads sqlite3 and mcap bags. Raises BagError on any read failure.
    """
    with _opened(bag_path) as reader:
        conns = _select(reader, topics)
        if topics is not None and not conns:
            return
        for conn, stamp, data in reader.messages(connections=conns):
            msg = data if raw else reader.deserialize(data, conn.msgtype)
            yield conn.topic, conn.msgtype, int(stamp), msg


class OpenBag:
    """A bag opened once for the replay: its :meth:`info` and its raw messages in chunks
    (:meth:`raw_chunks`). Every failure to read it raises BagError (one line). Use as a
    context manager, or :meth:`close` it."""

    def __init__(self, bag_path: str | Path) -> None:
        self.path = _check_bag_path(bag_path)
        if self.path.is_dir():
            # rosbags' rosbag2 Reader itself: the raw messages are all the replay needs
            # (not AnyReader's type store built from the bag's message definitions, nor its
            # merge of several bags)
            from rosbags.rosbag2 import Reader

            try:
                self.reader = Reader(self.path)
                self.reader.open()
            except Exception as err:
                raise BagError(f"cannot open bag {self.path}: {one_line(err)}") from None
        else:
            self.reader = _open_reader(self.path)

    def __enter__(self) -> OpenBag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        reader, self.reader = self.reader, None
        if reader is not None:
            try:
                reader.close()
            except Exception:
                pass

    def info(self) -> dict[str, Any]:
        """As :func:`bag_info`."""
        reader = self.reader
        try:
            topics: dict[str, dict[str, Any]] = {}
            connections: list[dict[str, Any]] = []
            for c in reader.connections:
                entry = topics.setdefault(c.topic, {"type": c.msgtype, "count": 0})
                entry["count"] += int(c.msgcount)
                connections.append({"topic": c.topic, "type": c.msgtype,
                                    "count": int(c.msgcount)})
            first = int(reader.start_time) if topics else None
            last = int(reader.end_time) - 1 if topics else None
        except Exception as err:
            raise BagError(f"cannot read bag {self.path}: {one_line(err)}") from None
        storage = ""
        try:
            import yaml

            meta = yaml.safe_load((self.path / "metadata.yaml").read_text(encoding="utf-8"))
            storage = str(meta["rosbag2_bagfile_information"]["storage_identifier"])
        except Exception:
            storage = ""
        return {"topics": topics, "first_ns": first, "last_ns": last, "storage": storage,
                "connections": connections}

    def raw_chunks(self, topics: Iterable[str] | None, size: int,
                   types: dict[str, str] | None = None) -> Iterator[list[tuple[Any, int, bytes]]]:
        """The messages of ``topics`` (relative or absolute names; None: all) in bag order,
        as lists of up to ``size`` rosbags tuples ``(connection, timestamp_ns, CDR bytes)``
        (``connection.topic``, ``connection.msgtype``). ``types``: {topic: message type}:
        only the connections of that type (another publisher's type is left out). Raises
        BagError on a read failure."""
        conns = _select(self.reader, topics)
        if types is not None:
            want = {normalize_topic(t): m for t, m in types.items()}
            conns = [c for c in conns if want.get(normalize_topic(c.topic), c.msgtype)
                     == c.msgtype]
        if topics is not None and not conns:
            return
        try:
            it = self.reader.messages(connections=conns)
            while True:
                chunk = list(itertools.islice(it, size))
                if not chunk:
                    return
                yield chunk
        except BagError:
            raise
        except Exception as err:
            raise BagError(f"cannot read bag {self.path}: {one_line(err)}") from None


def bag_info(bag_path: str | Path) -> dict[str, Any]:
    """Topics of a bag: ``{"topics": {name: {"type", "count"}}, "first_ns", "last_ns",
    "storage", "connections": [{"topic", "type", "count"}]}`` (a topic's ``type`` is its
    first connection's; ``count`` all its connections')."""
    with OpenBag(bag_path) as bag:
        return bag.info()


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def read_input_arrays(bag_path: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """The four input topics of a bag as plain arrays, ROS axes as in the messages.

    Returns ``{kind: {...}}`` for the kinds present: every kind has ``stamp_ns``
    (header stamps) and ``bag_ns``; ``imu`` has ``angular_velocity`` (N, 3),
    ``linear_acceleration`` (N, 3), ``orientation`` (N, 4), the three
    covariances (N, 9); ``air_data`` ``vector`` (N, 3) = (V, alpha, beta);
    ``altitude`` ``point`` (N, 3); ``attitude`` ``quaternion`` (N, 4) xyzw.
    """
    rows: dict[str, list[Any]] = {k: [] for k in INPUT_TOPICS}
    for topic, _typ, stamp, msg in iter_messages(bag_path, topics=INPUT_TOPICS.values()):
        kind = topic_kind(topic)
        assert kind is not None
        rows[kind].append((stamp, msg))
    out: dict[str, dict[str, np.ndarray]] = {}
    for kind, items in rows.items():
        if not items:
            continue
        d: dict[str, np.ndarray] = {
            "bag_ns": np.array([s for s, _ in items], dtype=np.int64),
            "stamp_ns": np.array([_stamp_ns(m.header) for _, m in items], dtype=np.int64),
        }
        msgs = [m for _, m in items]
        if kind == "imu":
            d["orientation"] = np.array(
                [[m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w] for m in msgs]
            )
            for f in ("angular_velocity", "linear_acceleration"):
                d[f] = np.array([[getattr(m, f).x, getattr(m, f).y, getattr(m, f).z] for m in msgs])
            for f in (
                "orientation_covariance",
                "angular_velocity_covariance",
                "linear_acceleration_covariance",
            ):
                d[f] = np.array([np.asarray(getattr(m, f), dtype=float) for m in msgs])
        elif kind == "air_data":
            d["vector"] = np.array([[m.vector.x, m.vector.y, m.vector.z] for m in msgs])
        elif kind == "altitude":
            d["point"] = np.array([[m.point.x, m.point.y, m.point.z] for m in msgs])
        else:
            d["quaternion"] = np.array(
                [[m.quaternion.x, m.quaternion.y, m.quaternion.z, m.quaternion.w] for m in msgs]
            )
        out[kind] = d
    return out


def read_truth(bag_path: str | Path) -> dict[str, Any] | None:
    """``BAG/truth.json`` written by the simulator, or None when the bag has none."""
    p = Path(bag_path) / TRUTH_JSON
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise BagError(f"cannot read {p}: {one_line(err)}") from None
