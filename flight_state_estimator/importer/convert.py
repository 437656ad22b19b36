"""Table + map -> the four input topics: units to SI, body axes to FLU, Euler to quaternion.

Per row of the export (stamp = t0 + T, in integer ns):

* ``/imu/data`` (sensor_msgs/Imu): angular_velocity (p, q, r) rad/s and
  linear_acceleration (ax, ay, az) specific force m/s^2, body FLU (an ``frd`` export
  has y and z negated); orientation (0, 0, 0, 1) with orientation_covariance[0] = -1
  (not provided); the other covariances 0 (unknown).
* ``/air_data`` (Vector3Stamped): (V m/s, alpha rad, beta rad); an unmapped or NaN
  channel is NaN (not measured).
* ``/altitude`` (PointStamped): (0, 0, h m).
* ``/attitude`` (QuaternionStamped): body FLU in ENU from (psi, theta, phi) rad, the
  aerospace ZYX Euler angles of FRD in NED (``frames.quat_enu_flu_from_euler``);
  psi unmapped: 0.

A row with a non-finite value in an imu, altitude or attitude channel is left out of
that topic (counted in ``skipped``), as is an air_data row with no finite channel.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.frames import frd_to_flu, quat_enu_flu_from_euler
from ..ros import bagio
from .mapping import CHANNELS, ImporterError, ImportMap, TimeSpec
from .readers import Table

BAG_ORDER = ("air_data", "altitude", "attitude", "imu")
"""Topic order in the bag (on equal stamps the IMU comes last, as the simulator writes)."""

_INT32_MAX_NS = (2**31 - 1) * 1_000_000_000


@dataclass
class Converted:
    """The export as message payloads, ready for :func:`topic_data`."""

    stamps_ns: np.ndarray
    """(N,) int64 stamp of every row."""
    topics: dict[str, tuple[np.ndarray, np.ndarray]]
    """Kind -> (stamps_ns (M,), float64 fields (M, n) in message order)."""
    skipped: dict[str, int] = field(default_factory=dict)
    """Kind -> rows left out (a non-finite value)."""
    nan_air: dict[str, int] = field(default_factory=dict)
    """Mapped air_data channel -> rows where it is NaN (not measured)."""
    warnings: list[str] = field(default_factory=list)


def stamps_from_time(raw: np.ndarray, spec: TimeSpec) -> np.ndarray:
    """Integer ns stamps t0_ns + round(raw * ns_per_unit); ImporterError on NaN, a step
    that does not increase, or a stamp outside [1970, 2038)."""
    name = spec.column
    bad = np.flatnonzero(~np.isfinite(raw))
    if bad.size:
        raise ImporterError(
            f"time column {name!r} has {float(raw[bad[0]])} at data row {bad[0] + 1}"
        )
    ns = np.round(raw * float(spec.ns_per_unit))
    if np.any(np.abs(ns) > 2.0**62):
        big = float(np.abs(raw).max())
        raise ImporterError(f"time column {name!r} is out of range (|T| up to {big!r})")
    stamps = spec.t0_ns + ns.astype(np.int64)
    step = np.flatnonzero(np.diff(stamps) <= 0)
    if step.size:
        k = int(step[0]) + 1
        raise ImporterError(
            f"time column {name!r} is not strictly increasing at data row {k + 1} "
            f"({float(raw[k])!r} {spec.unit} after {float(raw[k - 1])!r} {spec.unit})"
        )
    if stamps[0] < 0 or stamps[-1] > _INT32_MAX_NS:
        raise ImporterError(f"stamps t0 + T outside 1970..2038 (t0 = {spec.t0!r} s, T from "
                            f"{float(raw[0])!r} to {float(raw[-1])!r} {spec.unit}); set time.t0")
    return stamps


def _channels(table: Table, m: ImportMap, kind: str) -> dict[str, np.ndarray]:
    """SI values of the mapped channels of a kind (unmapped ones absent)."""
    return {c: ch.to_si(table.data[ch.column]) for c, ch in m.topics[kind].items()}


def _imu(table: Table, m: ImportMap) -> np.ndarray:
    ch = _channels(table, m, "imu")
    acc = np.column_stack([ch["ax"], ch["ay"], ch["az"]])
    rate = np.column_stack([ch["p"], ch["q"], ch["r"]])
    if m.frame == "frd":
        acc, rate = frd_to_flu(acc), frd_to_flu(rate)
    v = np.zeros((table.n_rows, 37))
    v[:, 3] = 1.0  # orientation (0, 0, 0, 1), not provided:
    v[:, 4] = -1.0  # orientation_covariance[0] = -1
    v[:, 13:16] = rate
    v[:, 25:28] = acc
    return v


def _specific_force_warning(acc_z_flu: np.ndarray) -> str | None:
    """A warning when the z specific force (FLU) does not look like level flight's +g."""
    if acc_z_flu.size == 0:
        return None
    med = float(np.median(acc_z_flu))
    if med > 4.0:
        return None
    what = "gravity removed?" if abs(med) < 4.0 else "z down or acceleration, not specific force?"
    return (f"IMU z specific force (FLU) has median {med:.2f} m/s^2, level flight reads about "
            f"+9.8 ({what}); check frame: and sign: in the map")


def convert_table(table: Table, m: ImportMap) -> Converted:
    """The four topics' payloads from a table read with the map's columns."""
    stamps = stamps_from_time(table.data[m.time.column], m.time)
    n = table.n_rows
    conv = Converted(stamps, {})
    for kind in BAG_ORDER:
        if kind not in m.topics:
            continue
        if kind == "imu":
            vals = _imu(table, m)
            keep = np.isfinite(vals).all(axis=1)
            w = _specific_force_warning(vals[keep, 27])
            if w:
                conv.warnings.append(w)
        elif kind == "air_data":
            ch = _channels(table, m, kind)
            vals = np.column_stack([ch.get(c, np.full(n, np.nan)) for c in CHANNELS[kind]])
            vals[~np.isfinite(vals)] = np.nan
            keep = np.isfinite(vals).any(axis=1)
            conv.nan_air = {c: int((~np.isfinite(ch[c])).sum()) for c in ch}
        elif kind == "altitude":
            h = _channels(table, m, kind)["h"]
            vals = np.column_stack([np.zeros(n), np.zeros(n), h])
            keep = np.isfinite(h)
        else:
            ch = _channels(table, m, kind)
            psi = ch.get("psi", np.zeros(n))
            keep = np.isfinite(ch["phi"]) & np.isfinite(ch["theta"]) & np.isfinite(psi)
            vals = np.zeros((n, 4))
            if keep.any():
                vals[keep] = quat_enu_flu_from_euler(psi[keep], ch["theta"][keep],
                                                     ch["phi"][keep]).reshape(-1, 4)
        conv.skipped[kind] = int(n - keep.sum())
        if not keep.any():
            conv.warnings.append(f"{bagio.BAG_TOPICS[kind]}: no row with finite values; "
                                 "not written")
            continue
        conv.topics[kind] = (stamps[keep], vals[keep])
    return conv


def topic_data(conv: Converted) -> list[bagio.TopicData]:
    """CDR messages of the converted topics, in :data:`BAG_ORDER`."""
    out = []
    for kind in BAG_ORDER:
        if kind in conv.topics:
            st, vals = conv.topics[kind]
            data = bagio.encode_stamped_batch(st, bagio.FRAME_IDS[kind], vals)
            out.append(bagio.TopicData(bagio.BAG_TOPICS[kind], bagio.INPUT_TYPES[kind], st, data))
    return out
