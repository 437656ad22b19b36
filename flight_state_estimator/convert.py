"""ROS input messages -> Samples (FRD body, aerospace Euler, SI), at the edge, in one place.

Works on rclpy messages and on rosbags-deserialized messages alike (same field
names), and on the field values the replay decodes from a bag's raw bytes
(:func:`samples_from_fields`). Every message goes into the Sequencer through
:func:`push_converted` (the node and the replay through :func:`push_message`,
the replay's decoded topics directly). No rclpy import here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .sequencer import InvalidSample, Sample, Sequencer

INPUT_TYPES = {
    "imu": "sensor_msgs/msg/Imu",
    "air_data": "geometry_msgs/msg/Vector3Stamped",
    "altitude": "geometry_msgs/msg/PointStamped",
    "attitude": "geometry_msgs/msg/QuaternionStamped",
}
"""Message type of each input kind (the contract's)."""

DEFAULT_TOPICS = {"imu": "imu/data", "air_data": "air_data", "altitude": "altitude",
                  "attitude": "attitude"}
"""Contract topic (relative name) of each input kind."""

QUAT_NORM_TOLERANCE = 0.1


def stamp_seconds(header: Any) -> float:
    """header.stamp as float seconds."""
    return header.stamp.sec + header.stamp.nanosec * 1e-9


FIELD_COLUMNS: dict[str, tuple[int, ...]] = {
    "imu": (25, 26, 27, 13, 14, 15),  # linear_acceleration x, y, z; angular_velocity x, y, z
    "air_data": (0, 1, 2),  # vector x, y, z = V, alpha, beta
    "altitude": (2,),  # point.z
    "attitude": (0, 1, 2, 3),  # quaternion x, y, z, w
}
"""Positions, among a message's float64 fields after the header (bagio.decode_fixed), of
the fields a sample is made of (the order of :func:`sample_from_fields`)."""
IMU_ORIENTATION_COLUMNS = (0, 1, 2, 3)
"""Positions of an Imu message's orientation (x, y, z, w) among its float64 fields."""
IMU_ORIENTATION_COV0_COLUMN = 4
"""Position of orientation_covariance[0] (< 0: no orientation) among an Imu's float64 fields."""


def sample_from_fields(kind: str, t: float, fields: Sequence[float],
                       imu_frame: str = "flu") -> Sample:
    """A Sample from a message's stamp ``t`` (s) and its fields as in the message.

    ``fields``: imu (linear_acceleration x, y, z, angular_velocity x, y, z) in
    ``imu_frame``; air_data (vector x, y, z); altitude (point.z,); attitude
    (quaternion x, y, z, w). Raises InvalidSample (with a counter key) if unusable.
    """
    if kind == "imu":
        ax, ay, az, p, q, r = fields
        if imu_frame == "flu":
            return Sample("imu", t, (float(ax), -float(ay), -float(az), float(p), -float(q),
                                     -float(r)))
        return Sample("imu", t, (float(ax), float(ay), float(az), float(p), float(q), float(r)))
    if kind == "air_data":
        x, y, z = fields
        return Sample("air_data", t, (float(x), float(y), float(z)))
    if kind == "altitude":
        return Sample("altitude", t, (float(fields[0]),))
    if kind == "attitude":
        return attitude_sample(t, *fields)
    raise InvalidSample("unknown_kind", kind)


def sample_from_msg(kind: str, msg: Any, imu_frame: str = "flu") -> Sample:
    """Convert one input message; raises InvalidSample (with a counter key) if unusable."""
    t = stamp_seconds(msg.header)
    if kind == "imu":
        a, w = msg.linear_acceleration, msg.angular_velocity
        return sample_from_fields("imu", t, (a.x, a.y, a.z, w.x, w.y, w.z), imu_frame)
    if kind == "air_data":
        v = msg.vector
        return sample_from_fields("air_data", t, (v.x, v.y, v.z))
    if kind == "altitude":
        return sample_from_fields("altitude", t, (msg.point.z,))
    if kind == "attitude":
        q = msg.quaternion
        return attitude_sample(t, q.x, q.y, q.z, q.w)
    raise InvalidSample("unknown_kind", kind)


def imu_orientation_sample(msg: Any) -> Sample | None:
    """An attitude Sample from an Imu message's orientation, if it carries one."""
    if msg.orientation_covariance[0] < 0.0:
        return None
    o = msg.orientation
    return attitude_sample(stamp_seconds(msg.header), o.x, o.y, o.z, o.w)


def attitude_sample(t: float, qx: float, qy: float, qz: float, qw: float) -> Sample:
    """REP-103 orientation (FLU in ENU) -> Sample(theta, phi, psi), aerospace ZYX."""
    x, y, z, w = float(qx), float(qy), float(qz), float(qw)
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z) and math.isfinite(w)):
        raise InvalidSample("non_finite")
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if abs(n - 1.0) > QUAT_NORM_TOLERANCE:
        raise InvalidSample("bad_quaternion", f"quaternion norm {n:.3g}")
    x, y, z, w = x / n, y / n, z / n, w / n
    # R = rotation FLU -> ENU; C_nb (FRD -> NED) = P R D with P: ENU -> NED, D: FRD -> FLU,
    # so theta = asin(R20), phi = atan2(R21, R22), psi = atan2(R00, R10) (ZYX Euler of C_nb).
    r20 = max(-1.0, min(1.0, 2.0 * (x * z - w * y)))
    theta = math.asin(r20)
    phi = math.atan2(2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))
    psi = math.atan2(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z))
    return Sample("attitude", t, (theta, phi, psi))


def samples_from_fields(kind: str, stamps: Sequence[float], fields: np.ndarray,
                        imu_frame: str = "flu") -> list[Sample | InvalidSample]:
    """:func:`sample_from_fields` of many messages of one kind at once (the replay's decoded
    topics): element i is the Sample of row i of ``fields`` (N, k), or the InvalidSample
    it raises. The same numbers as one message at a time (tested)."""
    if kind == "imu":
        f = np.asarray(fields, dtype=float)
        if imu_frame == "flu":
            f = f * _FLU_TO_FRD  # exact: a sign change
        return [Sample("imu", t, tuple(r)) for t, r in zip(stamps, f.tolist(), strict=True)]
    if kind in ("air_data", "altitude"):
        rows = np.asarray(fields, dtype=float).tolist()
        return [Sample(kind, t, tuple(r)) for t, r in zip(stamps, rows, strict=True)]
    if kind == "attitude":
        out: list[Sample | InvalidSample] = []
        for t, q in zip(stamps, np.asarray(fields, dtype=float).tolist(), strict=True):
            try:
                out.append(attitude_sample(t, *q))
            except InvalidSample as exc:
                out.append(exc)
        return out
    return [InvalidSample("unknown_kind", kind)] * len(stamps)


_FLU_TO_FRD = np.array([1.0, -1.0, -1.0, 1.0, -1.0, -1.0])


def push_message(seq: Sequencer, kind: str, msg: Any, imu_frame: str,
                 use_imu_orientation: bool) -> Sample | None:
    """Convert one input message and push it: the one front end of the node and the replay.

    A message that cannot be converted is counted as received and rejected with
    the conversion's reason. An Imu message carrying an orientation
    (orientation_covariance[0] >= 0) gives an attitude sample first when
    ``use_imu_orientation`` (an unusable one is rejected as
    ``imu_orientation_<reason>`` and the IMU sample is still used). Returns the
    sample pushed, or None if the message was rejected. The replay converts the
    fields it decoded from the bag (:func:`samples_from_fields`) and pushes them with
    :func:`push_converted`, the same steps.
    """
    try:
        sample: Sample | InvalidSample = sample_from_msg(kind, msg, imu_frame)
    except InvalidSample as exc:
        sample = exc
    ori = None
    if kind == "imu" and use_imu_orientation and not msg.orientation_covariance[0] < 0.0:
        o = msg.orientation
        ori = (o.x, o.y, o.z, o.w)
    return push_converted(seq, kind, sample, ori)


def push_converted(seq: Sequencer, kind: str, sample: Sample | InvalidSample,
                   orientation: Sequence[float] | None = None) -> Sample | None:
    """Push a converted message, or count the one that could not be converted (its
    InvalidSample); an Imu message's orientation (x, y, z, w), if given, goes first as an
    attitude sample. Returns the sample pushed, or None if the message was rejected."""
    if isinstance(sample, InvalidSample):
        st = seq.stats
        st.received[kind] = st.received.get(kind, 0) + 1
        st.reject(kind, sample.reason)
        return None
    if orientation is not None:
        try:
            att = attitude_sample(sample.stamp, *orientation)
        except InvalidSample as exc:
            seq.stats.reject("attitude", "imu_orientation_" + exc.reason)
        else:
            seq.push(att)
    seq.push(sample)
    return sample
