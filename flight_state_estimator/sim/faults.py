"""Faults injected into a simulated flight's messages: the fault-case suite's inputs.

A simulated flight (:func:`~.sensors.simulate_flight`) becomes a set of :class:`Stream`
(one per bag connection: topic, type, header stamps, receive times, payload in the
message's field order, REP-103 axes); each fault below edits them as a sensor, a clock, a
recorder or a transport would (a stuck IMU, spikes, a clock jump, zero stamps, an IMU
that starts late or arrives after everything else, a dropout, a backlog flushed through an
overflowing queue, jittered arrival, a second
connection of another type, corrupt payloads, an IMU mounted upside down, a dead vane
or pitot); :func:`write_streams` writes them as a bag with the simulation's truth.json,
so the replay (and the node, through the same bytes) can be run on them. Pure numpy +
rosbags, no rclpy. Used by test/integration/test_fault_cases.py and eval/fault_cases.py.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..ros import bagio
from .sensors import SimResult

KINDS = ("air_data", "altitude", "attitude", "imu")
"""Bag order on equal receive times (measurements before the IMU, as the simulator)."""

IMU_RATE_COLUMNS = (13, 14, 15)
IMU_ACCEL_COLUMNS = (25, 26, 27)


@dataclass
class Stream:
    """The messages of one bag connection."""

    topic: str
    msgtype: str
    stamp_ns: np.ndarray
    """(N,) int64 header stamps."""
    bag_ns: np.ndarray
    """(N,) int64 receive (bag) times: the bag's order."""
    values: np.ndarray
    """(N, n) float64 payload after the header, in the message's field order."""
    frame_id: str
    raw: dict[int, bytes] = field(default_factory=dict)
    """Message index -> bytes written instead of the encoded message (corruption)."""

    def keep(self, mask: np.ndarray) -> None:
        """Keep only the messages where ``mask`` is True."""
        idx = np.flatnonzero(~mask)
        self.raw = {int(i) - int(np.searchsorted(idx, i)): b for i, b in self.raw.items()
                    if mask[i]}
        self.stamp_ns, self.bag_ns = self.stamp_ns[mask], self.bag_ns[mask]
        self.values = self.values[mask]

    def t(self) -> np.ndarray:
        """Stamps in seconds from the flight's start (as the simulator's t0)."""
        return self.stamp_ns * 1e-9


Streams = dict[str, Stream]


def streams_from_simulation(result: SimResult) -> Streams:
    """The simulated flight's four input topics as streams (receive time = stamp)."""
    from .output import message_values

    vals = message_values(result)
    out: Streams = {}
    for kind in KINDS:
        st = np.asarray(result.samples[kind]["stamp_ns"], dtype=np.int64)
        out[kind] = Stream(bagio.BAG_TOPICS[kind], bagio.INPUT_TYPES[kind], st.copy(),
                           st.copy(), np.array(vals[kind], dtype=float),
                           bagio.FRAME_IDS[kind])
    return out


def _t0(s: Streams) -> int:
    return min(int(x.stamp_ns[0]) for x in s.values() if x.stamp_ns.size)


def _window(x: Stream, t0_ns: int, start: float, duration: float) -> np.ndarray:
    a = t0_ns + round(start * 1e9)
    return (x.stamp_ns >= a) & (x.stamp_ns < a + round(duration * 1e9))


# ------------------------------------------------------------------------------- faults
def stuck_imu(s: Streams, start: float, duration: float) -> int:
    """The IMU repeats its sample at ``start`` s for ``duration`` s (new stamps, the same
    values: a frozen driver). Returns the number of repeated messages."""
    imu = s["imu"]
    win = np.flatnonzero(_window(imu, _t0(s), start, duration))
    if win.size:
        imu.values[win] = imu.values[win[0]]
    return max(int(win.size) - 1, 0)


def imu_spikes(s: Streams, fraction: float, accel: float = 50.0, rate: float = 2.0,
               seed: int = 0) -> int:
    """``fraction`` of the IMU samples get a spike on one accelerometer (``accel`` m/s^2) or
    one gyro (``rate`` rad/s), random axis and sign. Returns the number of spikes."""
    imu = s["imu"]
    rng = np.random.default_rng(seed)
    n = imu.values.shape[0]
    hit = np.flatnonzero(rng.random(n) < fraction)
    for i in hit.tolist():
        axis = int(rng.integers(0, 6))
        sign = 1.0 if rng.random() < 0.5 else -1.0
        col = (IMU_ACCEL_COLUMNS + IMU_RATE_COLUMNS)[axis]
        imu.values[i, col] += sign * (accel if axis < 3 else rate)
    return int(hit.size)


def time_jump(s: Streams, at: float, offset: float) -> None:
    """Every topic's stamps (and receive times) from ``at`` s on move by ``offset`` s (a
    clock jump of the whole system)."""
    t0 = _t0(s)
    cut = t0 + round(at * 1e9)
    d = round(offset * 1e9)
    for x in s.values():
        after = x.stamp_ns >= cut
        x.stamp_ns = np.where(after, x.stamp_ns + d, x.stamp_ns)
        x.bag_ns = np.where(after, x.bag_ns + d, x.bag_ns)


def bad_stamps(s: Streams, start: float, duration: float, value_ns: int = 0) -> int:
    """Every topic's header stamps in [start, start + duration) s become ``value_ns``
    plus their offset within the window (0: zero stamps then tiny positive ones; negative:
    before 1970); receive times unchanged. Returns the number of messages changed."""
    t0 = _t0(s)
    n = 0
    for x in s.values():
        win = _window(x, t0, start, duration)
        if value_ns == 0:
            x.stamp_ns = np.where(win, 0, x.stamp_ns)
        else:
            a = t0 + round(start * 1e9)
            x.stamp_ns = np.where(win, value_ns + (x.stamp_ns - a), x.stamp_ns)
        n += int(win.sum())
    return n


def imu_starts_late(s: Streams, seconds: float) -> int:
    """The IMU's first ``seconds`` s are missing (the aiding runs before it). Returns the
    number of aiding messages stamped before the first IMU sample."""
    imu = s["imu"]
    imu.keep(~_window(imu, _t0(s), 0.0, seconds))
    first = int(imu.stamp_ns[0])
    return sum(int((x.stamp_ns < first).sum()) for k, x in s.items() if k != "imu")


def imu_after_aiding(s: Streams) -> None:
    """The bag holds every aiding message first, then every IMU message (topics recorded
    one after the other): the IMU's receive times start after the last aiding one."""
    last = max(int(x.bag_ns.max()) for k, x in s.items() if k != "imu")
    imu = s["imu"]
    imu.bag_ns = imu.bag_ns - int(imu.bag_ns[0]) + last + 1_000_000


def imu_dropout(s: Streams, start: float, duration: float) -> int:
    """No IMU messages for ``duration`` s from ``start`` (the aiding continues). Returns the
    number of aiding messages stamped inside the dropout."""
    t0 = _t0(s)
    s["imu"].keep(~_window(s["imu"], t0, start, duration))
    return sum(int(_window(x, t0, start, duration).sum()) for k, x in s.items() if k != "imu")


def imu_backlog(s: Streams, start: float, duration: float, head: int, kept: int,
                spacing: float = 20e-6) -> int:
    """The IMU messages stamped in ``duration`` s from ``start`` are held back (a driver
    that stalls) and received back to back, ``spacing`` s apart, when the last of them is
    due; a reader queue of ``kept`` that overflowed while the first ``head`` were taken
    loses the rest of them. The IMU messages due meanwhile are received after the
    backlog; the aiding on time. Returns the number of IMU messages lost."""
    imu = s["imu"]
    win = np.flatnonzero(_window(imu, _t0(s), start, duration))
    if win.size <= head + kept:
        return 0
    end = int(imu.bag_ns[win[-1]])
    step = round(spacing * 1e9)
    imu.bag_ns[win] = end + step * np.arange(win.size, dtype=np.int64)
    done = int(imu.bag_ns[win[-1]])
    after = np.arange(imu.bag_ns.size) > win[-1]
    imu.bag_ns[after] = np.maximum(imu.bag_ns[after],
                                   done + step * np.arange(1, int(after.sum()) + 1))
    mask = np.ones(imu.bag_ns.size, bool)
    mask[win[head:win.size - kept]] = False
    imu.keep(mask)
    return int(win.size - head - kept)


def jitter_arrival(s: Streams, kind: str, max_delay: float, seed: int = 0) -> None:
    """``kind``'s messages arrive up to ``max_delay`` s late (uniform): their receive times,
    and so the bag's order, are jittered; the stamps are not."""
    x = s[kind]
    rng = np.random.default_rng(seed)
    x.bag_ns = x.bag_ns + (rng.random(x.bag_ns.size) * max_delay * 1e9).astype(np.int64)


def wrong_type_connection(s: Streams, kind: str, msgtype: str, n_floats: int,
                          seed: int = 0) -> Stream:
    """A second connection on ``kind``'s topic with another message type (``n_floats``
    float64 fields after the header), publishing at the same times: e.g. a PointStamped
    publisher on /air_data, its numbers those of the topic's own messages, 20 % off (taken
    for the topic's type they look plausible). Added to ``s`` as ``kind + "_wrong_type"``;
    returned."""
    x = s[kind]
    rng = np.random.default_rng(seed)
    # plausible numbers for the topic's own type: decoded as it, they would pass its checks
    vals = np.zeros((x.stamp_ns.size, n_floats))
    k = min(n_floats, x.values.shape[1])
    vals[:, :k] = x.values[:, :k] * (1.0 + 0.2 * rng.standard_normal((x.stamp_ns.size, 1)))
    extra = Stream(x.topic, msgtype, x.stamp_ns.copy(), x.bag_ns.copy(), vals, x.frame_id)
    s[kind + "_wrong_type"] = extra
    return extra


def corrupt(s: Streams, kind: str, n: int, seed: int = 0) -> list[int]:
    """``n`` of ``kind``'s messages replaced by bytes that are not that message (random
    bytes, truncated, or a wrong CDR header). Returns their indices."""
    x = s[kind]
    rng = np.random.default_rng(seed)
    idx = sorted(rng.choice(x.stamp_ns.size, size=min(n, x.stamp_ns.size),
                            replace=False).tolist())
    for j, i in enumerate(idx):
        how = j % 3
        if how == 0:
            data = rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes()
        elif how == 1:
            good = bagio.encode_stamped_batch(x.stamp_ns[i : i + 1], x.frame_id,
                                              x.values[i : i + 1])[0]
            data = good[: len(good) // 2]
        else:
            data = b"\x07\x09\x00\x00" + rng.integers(0, 256, 60, dtype=np.uint8).tobytes()
        x.raw[int(i)] = data
    return idx


def imu_upside_down(s: Streams) -> None:
    """The IMU mounted upside down (turned 180 deg about x): its y and z axes, of the
    specific force and the rates, reversed."""
    v = s["imu"].values
    for c in (IMU_ACCEL_COLUMNS[1], IMU_ACCEL_COLUMNS[2], IMU_RATE_COLUMNS[1],
              IMU_RATE_COLUMNS[2]):
        v[:, c] = -v[:, c]


def constant_channel(s: Streams, kind: str, column: int, value: float) -> None:
    """Column ``column`` of ``kind``'s payload set to ``value`` over the whole flight (a
    vane stuck at a stop, a pitot that reads 0)."""
    s[kind].values[:, column] = value


# ------------------------------------------------------------------------------- output
def copy_streams(s: Streams) -> Streams:
    """An independent copy (the faults edit in place)."""
    return {k: replace(x, stamp_ns=x.stamp_ns.copy(), bag_ns=x.bag_ns.copy(),
                       values=x.values.copy(), raw=dict(x.raw)) for k, x in s.items()}


def encoded(x: Stream) -> list[bytes]:
    """The CDR bytes of a stream's messages (its ``raw`` overrides included)."""
    if not x.stamp_ns.size:
        return []
    data = bagio.encode_stamped_batch(x.stamp_ns, x.frame_id, x.values)
    for i, b in x.raw.items():
        data[i] = b
    return data


def write_streams(path: str | Path, s: Streams, result: SimResult | None = None,
                  storage: str = "sqlite3") -> Path:
    """Write the streams as a bag at ``path`` (must not exist), in receive-time order
    (measurements before the IMU on equal times), with ``result``'s truth.json inside."""
    from .output import truth_dict

    order = {k: i for i, k in enumerate(KINDS)}
    names = sorted(s, key=lambda k: (order.get(k, len(order)), k))
    tds = [bagio.TopicData(s[k].topic, s[k].msgtype, np.asarray(s[k].bag_ns, np.int64),
                           encoded(s[k])) for k in names if s[k].stamp_ns.size]
    path = Path(path)
    counts = bagio.write_bag(path, tds, storage=storage)
    if result is not None:
        truth = truth_dict(result, counts)
        (path / bagio.TRUTH_JSON).write_text(json.dumps(truth, indent=1) + "\n",
                                             encoding="utf-8")
    return path


def message_count(s: Streams) -> dict[str, int]:
    """Messages per stream."""
    return {k: int(x.stamp_ns.size) for k, x in s.items()}
