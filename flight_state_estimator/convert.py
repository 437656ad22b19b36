"""ROS input messages -> Samples (FRD body, aerospace Euler, SI), at the edge, in one place.

Works on rclpy messages and on rosbags-deserialized messages alike (same field
names).  No rclpy import here.
"""

from __future__ import annotations

import math
from typing import Any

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


def sample_from_msg(kind: str, msg: Any, imu_frame: str = "flu") -> Sample:
    """Convert one input message; raises InvalidSample (with a counter key) if unusable."""
    t = stamp_seconds(msg.header)
    if kind == "imu":
        a, w = msg.linear_acceleration, msg.angular_velocity
        vals = (a.x, a.y, a.z, w.x, w.y, w.z)
        if imu_frame == "flu":
            vals = (vals[0], -vals[1], -vals[2], vals[3], -vals[4], -vals[5])
        return Sample("imu", t, tuple(float(x) for x in vals))
    if kind == "air_data":
        v = msg.vector
        return Sample("air_data", t, (float(v.x), float(v.y), float(v.z)))
    if kind == "altitude":
        return Sample("altitude", t, (float(msg.point.z),))
    if kind == "attitude":
        return _attitude_sample(t, msg.quaternion)
    raise InvalidSample("unknown_kind", kind)


def imu_orientation_sample(msg: Any) -> Sample | None:
    """An attitude Sample from an Imu message's orientation, if it carries one."""
    if msg.orientation_covariance[0] < 0.0:
        return None
    return _attitude_sample(stamp_seconds(msg.header), msg.orientation)


def _attitude_sample(t: float, q: Any) -> Sample:
    """REP-103 orientation (FLU in ENU) -> Sample(theta, phi, psi), aerospace ZYX."""
    vals = (float(q.x), float(q.y), float(q.z), float(q.w))
    if not all(math.isfinite(x) for x in vals):
        raise InvalidSample("non_finite")
    n = math.sqrt(sum(x * x for x in vals))
    if abs(n - 1.0) > QUAT_NORM_TOLERANCE:
        raise InvalidSample("bad_quaternion", f"quaternion norm {n:.3g}")
    x, y, z, w = (c / n for c in vals)
    # R = rotation FLU -> ENU; C_nb (FRD -> NED) = P R D with P: ENU -> NED, D: FRD -> FLU,
    # so theta = asin(R20), phi = atan2(R21, R22), psi = atan2(R00, R10) (ZYX Euler of C_nb).
    r20 = max(-1.0, min(1.0, 2.0 * (x * z - w * y)))
    theta = math.asin(r20)
    phi = math.atan2(2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))
    psi = math.atan2(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z))
    return Sample("attitude", t, (theta, phi, psi))


def push_message(seq: Sequencer, kind: str, msg: Any, imu_frame: str,
                 use_imu_orientation: bool) -> Sample | None:
    """Convert one input message and push it: the one front end of the node and the replay.

    A message that cannot be converted is counted as received and rejected with
    the conversion's reason. An Imu message carrying an orientation
    (orientation_covariance[0] >= 0) gives an attitude sample first when
    ``use_imu_orientation`` (an unusable one is rejected as
    ``imu_orientation_<reason>`` and the IMU sample is still used). Returns the
    sample pushed, or None if the message was rejected.
    """
    st = seq.stats
    try:
        sample = sample_from_msg(kind, msg, imu_frame)
    except InvalidSample as exc:
        st.received[kind] = st.received.get(kind, 0) + 1
        st.reject(kind, exc.reason)
        return None
    if kind == "imu" and use_imu_orientation:
        try:
            att = imu_orientation_sample(msg)
        except InvalidSample as exc:
            st.reject("attitude", "imu_orientation_" + exc.reason)
            att = None
        if att is not None:
            seq.push(att)
    seq.push(sample)
    return sample
