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

from ..core.sequencer import InvalidSample, Sample, Sequencer
from ..core.stamps import Stamp, from_sec_nsec, make_stamps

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


def header_stamp(header: Any) -> Stamp:
    """header.stamp as a Stamp: the float seconds of :func:`stamp_seconds` carrying the
    exact integer nanoseconds (the output stamps are built from them)."""
    st = header.stamp
    return from_sec_nsec(st.sec, st.nanosec)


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
IMU_VARIANCE_COLUMNS = (28, 32, 36, 16, 20, 24)
"""Positions of the diagonals of linear_acceleration_covariance (x, y, z) and
angular_velocity_covariance (x, y, z) among an Imu's float64 fields (the order of
:func:`imu_message_variance`)."""


def imu_message_variance(angular_velocity_covariance: Sequence[float],
                         linear_acceleration_covariance: Sequence[float]) -> np.ndarray:
    """The IMU noise variances an Imu message carries (REP-145), FRD order (ax, ay, az, p,
    q, r): each vector's covariance diagonal where its element 0 is >= 0 (-1: not
    provided) and its three diagonal elements are finite and > 0 (zeros: unknown); NaN
    otherwise. The variances are the same in FLU and FRD (the axes only change sign)."""
    return imu_variances(np.array([[linear_acceleration_covariance[0],
                                    linear_acceleration_covariance[4],
                                    linear_acceleration_covariance[8],
                                    angular_velocity_covariance[0],
                                    angular_velocity_covariance[4],
                                    angular_velocity_covariance[8]]], dtype=float))[0]


def imu_variances(diag: np.ndarray) -> np.ndarray:
    """:func:`imu_message_variance` of many messages: ``diag`` (N, 6) the covariance
    diagonals (linear acceleration x, y, z, angular velocity x, y, z) -> (N, 6), NaN
    where a vector carries none."""
    d = np.array(diag, dtype=float)
    with np.errstate(invalid="ignore"):
        for cols in (slice(0, 3), slice(3, 6)):
            block = d[:, cols]
            good = np.isfinite(block).all(axis=1) & (block > 0.0).all(axis=1)
            block[~good] = np.nan
    return d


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
    t = header_stamp(msg.header)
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
    return attitude_sample(header_stamp(msg.header), o.x, o.y, o.z, o.w)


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
                        imu_frame: str = "flu",
                        stamps_ns: Sequence[int] | None = None) -> list[Sample | InvalidSample]:
    """:func:`sample_from_fields` of many messages of one kind at once (the replay's decoded
    topics): element i is the Sample of row i of ``fields`` (N, k) at ``stamps[i]`` (a
    Stamp, or float seconds), or the InvalidSample it raises. With ``stamps_ns`` (the
    same stamps in integer nanoseconds) the samples' stamps are made Stamps of both (as
    stamps.make_stamps). The same numbers as one message at a time (tested)."""
    if stamps_ns is not None:
        if kind not in ("imu", "air_data", "altitude"):
            stamps = make_stamps(stamps, stamps_ns)
        else:
            f = np.asarray(fields, dtype=float)
            if kind == "imu" and imu_frame == "flu":
                f = f * _FLU_TO_FRD  # exact: a sign change
            new, newf, out = _tuple_new, _new_float, []
            append = out.append
            for s, ns, r in zip(stamps, stamps_ns, map(tuple, f.tolist()), strict=True):
                st = newf(Stamp, s)
                st.ns = ns
                append(new(Sample, (kind, st, r)))
            return out
    if kind in ("imu", "air_data", "altitude"):
        f = np.asarray(fields, dtype=float)
        if kind == "imu" and imu_frame == "flu":
            f = f * _FLU_TO_FRD  # exact: a sign change
        new = _tuple_new
        return [new(Sample, (kind, t, r)) for t, r in zip(stamps, map(tuple, f.tolist()),
                                                          strict=True)]
    if kind == "attitude":
        out2: list[Sample | InvalidSample] = []
        for t, q in zip(stamps, np.asarray(fields, dtype=float).tolist(), strict=True):
            try:
                out2.append(attitude_sample(t, *q))
            except InvalidSample as exc:
                out2.append(exc)
        return out2
    return [InvalidSample("unknown_kind", kind)] * len(stamps)


_new_float = float.__new__
_tuple_new = tuple.__new__
_FLU_TO_FRD = np.array([1.0, -1.0, -1.0, 1.0, -1.0, -1.0])


def push_message(seq: Sequencer, kind: str, msg: Any, imu_frame: str,
                 use_imu_orientation: bool, use_message_covariance: bool = False,
                 arrived: float = math.nan) -> Sample | None:
    """Convert one input message and push it: the one front end of the node and the replay.

    A message that cannot be converted is counted as received and rejected with
    the conversion's reason. An Imu message carrying an orientation
    (orientation_covariance[0] >= 0) gives an attitude sample first when
    ``use_imu_orientation`` (an unusable one is rejected as
    ``imu_orientation_<reason>`` and the IMU sample is still used). With
    ``use_message_covariance`` an Imu message's covariances give the IMU noise
    (:func:`imu_message_variance`, FlightEstimator.set_imu_variance). ``arrived``: the
    message's arrival time (s; Sequencer.push). Returns the
    sample pushed, or None if the message was rejected. The replay converts the
    fields it decoded from the bag (:func:`samples_from_fields`) and pushes them with
    :func:`push_converted`, the same steps.
    """
    try:
        sample: Sample | InvalidSample = sample_from_msg(kind, msg, imu_frame)
    except InvalidSample as exc:
        sample = exc
    ori = None
    var = None
    if kind == "imu":
        if use_imu_orientation and not msg.orientation_covariance[0] < 0.0:
            o = msg.orientation
            ori = (o.x, o.y, o.z, o.w)
        if use_message_covariance:
            var = imu_message_variance(msg.angular_velocity_covariance,
                                       msg.linear_acceleration_covariance)
    return push_converted(seq, kind, sample, ori, var, arrived)


def push_converted(seq: Sequencer, kind: str, sample: Sample | InvalidSample,
                   orientation: Sequence[float] | None = None,
                   imu_variance: np.ndarray | None = None,
                   arrived: float = math.nan) -> Sample | None:
    """Push a converted message, or count the one that could not be converted (its
    InvalidSample); an Imu message's orientation (x, y, z, w), if given, goes first as an
    attitude sample, and its noise variances (``imu_variance``, (6,) FRD, NaN = none
    carried: :func:`imu_message_variance`), if given, are set first. ``arrived``: the
    message's arrival time (s, the receiver's clock; NaN: unknown; Sequencer.push).
    Returns the sample pushed, or None if the message was rejected."""
    if isinstance(sample, InvalidSample):
        st = seq.stats
        st.received[kind] = st.received.get(kind, 0) + 1
        st.reject(kind, sample.reason)
        return None
    if imu_variance is not None:
        seq.estimator.set_imu_variance(imu_variance)
    if orientation is not None:
        try:
            att = attitude_sample(sample.stamp, *orientation)
        except InvalidSample as exc:
            seq.stats.reject("attitude", "imu_orientation_" + exc.reason)
        else:
            seq.push(att, arrived)
    seq.push(sample, arrived)
    return sample
