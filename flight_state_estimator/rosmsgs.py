"""Output messages (rclpy message classes) built from an Estimate; shared by node and replay.

One builder per output topic of the contract:

- :func:`state_msg` -> nav_msgs/msg/Odometry (``state``)
- :func:`imu_corrected_msg` -> sensor_msgs/msg/Imu (``imu/corrected``)
- :func:`instrument_errors_msg` -> diagnostic_msgs/msg/DiagnosticArray (``instrument_errors``)
- :func:`diagnostics_msg` -> diagnostic_msgs/msg/DiagnosticArray (``/diagnostics``)

The estimator works in FRD body axes and aerospace Euler angles; here they are
turned into REP-103 (FLU body, ENU world) once. Conventions used:

- Orientation: quaternion of body FLU in world ENU from (psi, theta, phi), psi =
  the last measured heading or 0 (north) when none was measured.
- Orientation covariance (pose rows/columns 3..5): rotations about the FLU body
  axes X, Y, Z, i.e. the ROS roll/pitch/yaw. ROS roll = phi and ROS pitch =
  -theta (positive aerospace theta is nose up, a negative rotation about the
  FLU y axis, which points left), so var(roll) = P_phi,phi, var(pitch) =
  P_theta,theta, cov(roll, pitch) = -P_phi,theta, cov(z, pitch) = -P_h,theta.
  Yaw is not estimated: 1e6. x and y position are not estimated: 1e6.
- Twist: linear = FLU body velocity (u, -v, -w), angular = corrected rates
  (p, -q, -r) in FLU; its covariance includes the cross terms between the
  velocity states and the corrected rates (through the bias and scale-factor
  estimates).

Reading helpers (:func:`values_from_instrument_errors`, :func:`seconds_from_stamp`)
are the inverse, for tests, the replay and users.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu

from .estimator import Estimate
from .frames import quat_enu_flu_from_euler
from .names import AUG_INDEX, ERROR_NAMES, N_INPUT, N_STATE, STATE_NAMES

UNKNOWN_VARIANCE = 1e6
"""Variance reported for what is not estimated (x, y position, yaw)."""

INSTRUMENT_ERRORS_STATUS = "instrument_errors"
"""Name of the one DiagnosticStatus on the ``instrument_errors`` topic."""

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}

_FLIP3 = np.array([1.0, -1.0, -1.0])
_I_U, _I_V, _I_W = AUG_INDEX["u"], AUG_INDEX["v"], AUG_INDEX["w"]
_I_TH, _I_PH, _I_H = AUG_INDEX["theta"], AUG_INDEX["phi"], AUG_INDEX["h"]
_SL_BS = slice(N_STATE, N_STATE + 2 * N_INPUT)  # input biases and scale factors


# --------------------------------------------------------------------------- time
def stamp_from_seconds(t: float) -> Time:
    """builtin_interfaces/Time of t seconds, rounded to the nearest nanosecond."""
    t = float(t)
    if not math.isfinite(t):
        raise ValueError(f"stamp must be finite, got {t!r}")
    sec = math.floor(t)
    ns = round((t - sec) * 1e9)  # t - sec is exact in binary floating point
    if ns >= 1_000_000_000:
        sec, ns = sec + 1, ns - 1_000_000_000
    return Time(sec=int(sec), nanosec=int(ns))


def seconds_from_stamp(stamp: Any) -> float:
    """Float seconds of a builtin_interfaces/Time (the same formula as convert.stamp_seconds)."""
    return stamp.sec + stamp.nanosec * 1e-9


# ------------------------------------------------------------------- covariances
def _corrected_imu_jacobian(est: Estimate) -> np.ndarray:
    """d(corrected imu, FRD)/d(input biases, scale factors): (6, 12)."""
    scale = est.z[N_STATE + N_INPUT : N_STATE + 2 * N_INPUT]
    inv = 1.0 / (1.0 + scale)
    J = np.zeros((N_INPUT, 2 * N_INPUT))
    J[:, :N_INPUT] = np.diag(-inv)
    J[:, N_INPUT:] = np.diag(-np.asarray(est.imu_corrected) * inv)
    return J


def pose_covariance(est: Estimate) -> np.ndarray:
    """6x6 pose covariance (x, y, z, rot X, rot Y, rot Z), FLU / ENU, REP-103 order."""
    P = est.P
    # pose vector in terms of z: (x, y, h, phi, -theta, yaw); x, y, yaw unknown
    idx = [_I_H, _I_PH, _I_TH]
    sign = np.array([1.0, 1.0, -1.0])
    sub = P[np.ix_(idx, idx)] * np.multiply.outer(sign, sign)
    C = np.zeros((6, 6))
    C[np.ix_([2, 3, 4], [2, 3, 4])] = sub
    C[0, 0] = C[1, 1] = C[5, 5] = UNKNOWN_VARIANCE
    return 0.5 * (C + C.T)


def twist_covariance(est: Estimate) -> np.ndarray:
    """6x6 twist covariance (vx, vy, vz, wx, wy, wz) in body FLU, REP-103 order."""
    P = est.P
    iv = [_I_U, _I_V, _I_W]
    J = _corrected_imu_jacobian(est)[3:]  # rate rows
    C = np.zeros((6, 6))
    C[:3, :3] = P[np.ix_(iv, iv)]
    C[:3, 3:] = P[iv, _SL_BS] @ J.T
    C[3:, :3] = C[:3, 3:].T
    C[3:, 3:] = np.asarray(est.imu_corrected_cov)[3:, 3:]
    flip = np.concatenate([_FLIP3, _FLIP3])
    C = C * np.multiply.outer(flip, flip)
    return 0.5 * (C + C.T)


def _cov3(block: np.ndarray, flu: bool) -> np.ndarray:
    b = np.asarray(block, float)
    if flu:
        b = b * np.multiply.outer(_FLIP3, _FLIP3)
    return 0.5 * (b + b.T)


# --------------------------------------------------------------------- builders
def state_msg(est: Estimate, world_frame: str = "map", base_frame: str = "base_link") -> Odometry:
    """nav_msgs/Odometry of the estimate (contract topic ``state``)."""
    z = est.z
    msg = Odometry()
    msg.header.stamp = stamp_from_seconds(est.t)
    msg.header.frame_id = world_frame
    msg.child_frame_id = base_frame
    psi = est.psi if math.isfinite(est.psi) else 0.0
    q = quat_enu_flu_from_euler(psi, float(z[_I_TH]), float(z[_I_PH]))
    pose = msg.pose.pose
    pose.position.x = 0.0
    pose.position.y = 0.0
    pose.position.z = float(z[_I_H])
    o = pose.orientation
    o.x, o.y, o.z, o.w = (float(c) for c in q)
    msg.pose.covariance = pose_covariance(est).reshape(36)
    vel = z[[_I_U, _I_V, _I_W]] * _FLIP3
    rates = np.asarray(est.imu_corrected)[3:] * _FLIP3
    tw = msg.twist.twist
    tw.linear.x, tw.linear.y, tw.linear.z = (float(c) for c in vel)
    tw.angular.x, tw.angular.y, tw.angular.z = (float(c) for c in rates)
    msg.twist.covariance = twist_covariance(est).reshape(36)
    return msg


def imu_corrected_msg(
    est: Estimate,
    frame_id: str | None = None,
    original_header: Any = None,
    imu_frame: str = "flu",
) -> Imu:
    """sensor_msgs/Imu with the estimated biases and scale factors removed (``imu/corrected``).

    Stamped with the estimate time. frame_id: given, or the original message's,
    or ``imu_link``. imu_frame ``flu`` (REP-103) or ``frd`` (as the input was).
    Covariances include the uncertainty of the estimated errors; orientation is
    not provided (orientation_covariance[0] = -1).
    """
    if imu_frame not in ("flu", "frd"):
        raise ValueError(f"imu_frame must be 'flu' or 'frd', got {imu_frame!r}")
    flu = imu_frame == "flu"
    msg = Imu()
    msg.header.stamp = stamp_from_seconds(est.t)
    if frame_id is None:
        frame_id = original_header.frame_id if original_header is not None else "imu_link"
    msg.header.frame_id = frame_id
    a = np.asarray(est.imu_corrected, float)
    f, w = a[:3], a[3:]
    if flu:
        f, w = f * _FLIP3, w * _FLIP3
    la, av = msg.linear_acceleration, msg.angular_velocity
    la.x, la.y, la.z = (float(c) for c in f)
    av.x, av.y, av.z = (float(c) for c in w)
    cov = np.asarray(est.imu_corrected_cov, float)
    msg.linear_acceleration_covariance = _cov3(cov[:3, :3], flu).reshape(9)
    msg.angular_velocity_covariance = _cov3(cov[3:, 3:], flu).reshape(9)
    oc = np.zeros(9)
    oc[0] = -1.0
    msg.orientation_covariance = oc
    msg.orientation.w = 1.0
    return msg


def instrument_errors_values(est: Estimate, include_states: bool = True) -> list[tuple[str, float]]:
    """(name, value) pairs: the 18 errors, their sigma_<name>, then (optionally) the states."""
    sig = est.sigma()
    out = [(n, float(est.z[AUG_INDEX[n]])) for n in ERROR_NAMES]
    out += [(f"sigma_{n}", float(sig[AUG_INDEX[n]])) for n in ERROR_NAMES]
    if include_states:
        out += [(n, float(est.z[AUG_INDEX[n]])) for n in STATE_NAMES]
        out += [(f"sigma_{n}", float(sig[AUG_INDEX[n]])) for n in STATE_NAMES]
    return out


def instrument_errors_msg(
    est: Estimate, message: str = "estimated", hardware_id: str = "", include_states: bool = True
) -> DiagnosticArray:
    """DiagnosticArray with one status ``instrument_errors`` (contract topic of that name).

    values: every error name and its sigma_<name> (value = repr(float)), followed by
    the states and their sigmas (FRD, SI).
    """
    msg = DiagnosticArray()
    msg.header.stamp = stamp_from_seconds(est.t)
    st = DiagnosticStatus()
    st.level = OK
    st.name = INSTRUMENT_ERRORS_STATUS
    st.message = message
    st.hardware_id = hardware_id
    pairs = instrument_errors_values(est, include_states)
    st.values = [KeyValue(key=k, value=repr(v)) for k, v in pairs]
    msg.status = [st]
    return msg


def values_from_instrument_errors(msg: Any) -> dict[str, float]:
    """Inverse of :func:`instrument_errors_msg`: {name: float} of the instrument_errors status."""
    for st in msg.status:
        if st.name == INSTRUMENT_ERRORS_STATUS:
            return {kv.key: float(kv.value) for kv in st.values}
    raise ValueError(f"no DiagnosticStatus named {INSTRUMENT_ERRORS_STATUS!r}")


def _text(v: Any) -> str:
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def status(
    name: str,
    level: bytes,
    message: str,
    values: Mapping[str, Any] | Iterable[tuple[str, Any]] = (),
    hardware_id: str = "",
) -> DiagnosticStatus:
    """One DiagnosticStatus; values are turned into KeyValue text (floats with repr)."""
    st = DiagnosticStatus()
    st.level = level
    st.name = name
    st.message = message
    st.hardware_id = hardware_id
    items = values.items() if isinstance(values, Mapping) else values
    st.values = [KeyValue(key=str(k), value=_text(v)) for k, v in items]
    return st


def diagnostics_msg(stamp: Any, statuses: Iterable[DiagnosticStatus]) -> DiagnosticArray:
    """DiagnosticArray for ``/diagnostics``; stamp: float seconds or a builtin_interfaces Time."""
    msg = DiagnosticArray()
    msg.header.stamp = stamp if isinstance(stamp, Time) else stamp_from_seconds(stamp)
    msg.status = list(statuses)
    return msg


def level_name(level: bytes) -> str:
    """OK / WARN / ERROR / STALE of a DiagnosticStatus level."""
    return LEVEL_NAMES.get(bytes(level), repr(level))
