"""ROS input messages -> Samples (FRD body, aerospace Euler, SI), at the edge, in one place.

Works on rclpy messages and on rosbags-deserialized messages alike (same field
names).  No rclpy import here.
"""

from __future__ import annotations

import math
from typing import Any

from .frames import euler_from_quat_enu_flu
from .sequencer import InvalidSample, Sample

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
    psi, theta, phi = euler_from_quat_enu_flu(vals)
    return Sample("attitude", t, (float(theta), float(phi), float(psi)))
