"""Output messages (rclpy message classes) built from an Estimate; shared by node and replay.

One builder per output topic of the contract:

- :func:`state_msg` -> nav_msgs/msg/Odometry (``state``)
- :func:`air_velocity_msg` -> geometry_msgs/msg/TwistWithCovarianceStamped
  (``air_velocity``: the twist of ``state``, stated as what it is, relative to the air)
- :func:`imu_corrected_msg` -> sensor_msgs/msg/Imu (``imu/corrected``)
- :func:`instrument_errors_msg` -> diagnostic_msgs/msg/DiagnosticArray (``instrument_errors``)
- :func:`diagnostics_msg` -> diagnostic_msgs/msg/DiagnosticArray (``/diagnostics``)

The numbers of ``state`` and ``imu/corrected`` are computed once, by
:func:`state_values` and :func:`imu_values` (many estimates at once); the builders here
and :mod:`.cdr`'s serialized messages (the node's and the replay's output bag) all take
them from there; the node's compiled kernels (:mod:`._cdr_compiled`) are their
elementwise twins, tested equal to round-off.

The estimator works in FRD body axes and aerospace Euler angles; here they are
turned into REP-103 (FLU body, ENU world) once. Conventions used:

- Orientation: quaternion of body FLU in world ENU from (psi, theta, phi), psi =
  the last measured heading or 0 (north) when none was measured.
- Orientation covariance (pose rows/columns 3..5): rotations about the FLU body
  axes X, Y, Z, i.e. the ROS roll/pitch/yaw. ROS roll = phi and ROS pitch =
  -theta (positive aerospace theta is nose up, a negative rotation about the
  FLU y axis, which points left), so var(roll) = P_phi,phi, var(pitch) =
  P_theta,theta, cov(roll, pitch) = -P_phi,theta, cov(z, pitch) = -P_h,theta.
  Yaw is not estimated: 1e6. x and y position are not estimated: position 0,
  variance UNKNOWN_VARIANCE (1e6 m^2, the contract's "unknown"; REP-105 has no
  other marker for an Odometry). The only position is z = h.
- Twist: linear = FLU body velocity (u, -v, -w) of the IMU's location relative to
  the air (the air data measure it; it is the velocity over the ground only when
  there is no wind), angular = corrected rates (p, -q, -r) in FLU; its
  covariance includes the cross terms between the velocity states and the
  corrected rates (through the bias and scale-factor estimates). ``air_velocity``
  carries the same twist and covariance with header.frame_id = base_frame, for
  consumers that must not take it for an odometry twist.

Reading helpers (:func:`values_from_instrument_errors`, :func:`seconds_from_stamp`)
are the inverse, for tests, the replay and users. Serialized bytes (CDR) in and out are
:mod:`.cdr`'s.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistWithCovarianceStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu

from ..core.names import AUG_INDEX, ERROR_NAMES, STATE_NAMES
from ..core.stamps import split_ns, stamp_ns

if TYPE_CHECKING:  # not imported at run time: the replay's bag writer process stays light
    from ..core.estimate import Estimate

UNKNOWN_VARIANCE = 1e6
"""Variance reported for what is not estimated (x, y position, yaw): "unknown" (m^2,
rad^2; the contract's value)."""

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


# --------------------------------------------------------------------------- time
def stamp_from_seconds(t: float) -> Time:
    """builtin_interfaces/Time of a time: exactly the stamp of a stamps.Stamp (an
    estimate's time, an input's stamp); a plain float rounded to the nearest nanosecond."""
    sec, ns = split_ns(stamp_ns(t))
    return Time(sec=sec, nanosec=ns)


def stamp_from_ns(ns: int) -> Time:
    """builtin_interfaces/Time of a stamp in integer nanoseconds."""
    sec, nsec = split_ns(ns)
    return Time(sec=sec, nanosec=nsec)


def seconds_from_stamp(stamp: Any) -> float:
    """Float seconds of a builtin_interfaces/Time (the same formula as convert.stamp_seconds)."""
    return stamp.sec + stamp.nanosec * 1e-9


# --------------------------------------------------------------------- builders
def quat_enu_flu(psi: float, theta: float, phi: float) -> tuple[float, float, float, float]:
    """REP-103 quaternion (x, y, z, w), w >= 0, of FLU in ENU from aerospace ZYX Euler (rad).

    Scalar fast path of frames.quat_enu_flu_from_euler (equal to round-off; tested):
    ROS roll = phi, pitch = -theta, yaw = pi/2 - psi.
    """
    hr, hp, hy = 0.5 * phi, -0.5 * theta, 0.5 * (0.5 * math.pi - psi)
    cr, sr = math.cos(hr), math.sin(hr)
    cp, sp = math.cos(hp), math.sin(hp)
    cy, sy = math.cos(hy), math.sin(hy)
    x = sr * cp * cy - cr * sp * sy
    y = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    w = cr * cp * cy + sr * sp * sy
    if w < 0.0:
        return -x, -y, -z, -w
    return x, y, z, w


# ------------------------------------------------------- the numbers of the outputs
_IV = np.array([_I_U, _I_V, _I_W])
_IB_RATE = np.array([AUG_INDEX["bias_p"], AUG_INDEX["bias_q"], AUG_INDEX["bias_r"]])
_IS_RATE = np.array([AUG_INDEX["scale_p"], AUG_INDEX["scale_q"], AUG_INDEX["scale_r"]])
_POSE_IDX = np.array([_I_H, _I_PH, _I_TH])  # pose z, rot X (= phi), rot Y (= -theta)
_POSE_SIGN = np.multiply.outer([1.0, 1.0, -1.0], [1.0, 1.0, -1.0])
_TWIST_SIGN = np.multiply.outer(np.r_[_FLIP3, _FLIP3], np.r_[_FLIP3, _FLIP3])
_FLIP33 = np.multiply.outer(_FLIP3, _FLIP3)

STATE_DOUBLES = 85
"""nav_msgs/Odometry after its header and frame ids: position 3, orientation 4, pose
covariance 36, twist linear 3 and angular 3, twist covariance 36 (all float64)."""
TWIST_SLICE = slice(43, 85)
"""The twist (linear 3, angular 3) and its covariance (36) among the STATE_DOUBLES: the
numbers of ``air_velocity`` after its header (geometry_msgs/TwistWithCovarianceStamped)."""
IMU_DOUBLES = 37
"""sensor_msgs/Imu after its header: orientation 4 and its covariance 9, angular velocity 3
and its covariance 9, linear acceleration 3 and its covariance 9 (all float64)."""


def state_values(z: np.ndarray, P: np.ndarray, psi: np.ndarray, imu_corrected: np.ndarray,
                 imu_cov: np.ndarray) -> np.ndarray:
    """The STATE_DOUBLES numbers of ``state`` (Odometry) of N estimates, (N, 85).

    Row i from ``z`` (N, 24), ``P`` (N, 24, 24), or only what is used of it: the rows of
    the 6 states and the columns 0..17 (N, 6, 18), ``psi`` (N,) (not finite: north),
    ``imu_corrected`` (N, 6) and its covariance ``imu_cov`` (N, 6, 6).

    - position (0, 0, h); orientation: :func:`quat_enu_flu` of (psi, theta, phi);
    - pose covariance (x, y, z, rot X, rot Y, rot Z), FLU / ENU, REP-103 order: z = h,
      rotation about X = phi, about Y = -theta; x, y and yaw: UNKNOWN_VARIANCE;
    - twist: FLU body velocity (u, -v, -w) and corrected rates (p, -q, -r); its
      covariance (vx, vy, vz, wx, wy, wz): the velocity block of P, the rate block of
      ``imu_cov`` and the cross terms cov(velocity, corrected rate) through the rate
      biases and scale factors, rate_k = (meas_k - bias_k) / (1 + scale_k).
    """
    n = z.shape[0]
    v = np.empty((n, STATE_DOUBLES))
    v[:, 0:2] = 0.0
    v[:, 2] = z[:, _I_H]
    heading = np.where(np.isfinite(psi), psi, 0.0).tolist()
    v[:, 3:7] = [quat_enu_flu(h, th, ph) for h, th, ph in
                 zip(heading, z[:, _I_TH].tolist(), z[:, _I_PH].tolist(), strict=True)]
    sub = P[:, _POSE_IDX[:, None], _POSE_IDX[None, :]]
    C = np.zeros((n, 6, 6))
    C[:, 2:5, 2:5] = 0.5 * (sub + sub.transpose(0, 2, 1)) * _POSE_SIGN
    C[:, 0, 0] = C[:, 1, 1] = C[:, 5, 5] = UNKNOWN_VARIANCE
    v[:, 7:43] = C.reshape(n, 36)
    v[:, 43] = z[:, _I_U]
    v[:, 44] = -z[:, _I_V]
    v[:, 45] = -z[:, _I_W]
    c = imu_corrected
    v[:, 46] = c[:, 3]
    v[:, 47] = -c[:, 4]
    v[:, 48] = -c[:, 5]
    inv = 1.0 / (1.0 + z[:, _IS_RATE])
    rate = c[:, 3:]
    cross = -(P[:, _IV[:, None], _IB_RATE[None, :]]
              + P[:, _IV[:, None], _IS_RATE[None, :]] * rate[:, None, :]) * inv[:, None, :]
    vv = P[:, _IV[:, None], _IV[None, :]]
    rr = imu_cov[:, 3:, 3:]
    T = np.empty((n, 6, 6))
    T[:, :3, :3] = 0.5 * (vv + vv.transpose(0, 2, 1))
    T[:, :3, 3:] = cross
    T[:, 3:, :3] = cross.transpose(0, 2, 1)
    T[:, 3:, 3:] = 0.5 * (rr + rr.transpose(0, 2, 1))
    v[:, 49:85] = (T * _TWIST_SIGN).reshape(n, 36)
    return v


def imu_values(imu_corrected: np.ndarray, imu_cov: np.ndarray, flu: bool) -> np.ndarray:
    """The IMU_DOUBLES numbers of ``imu/corrected`` (Imu) of N estimates, (N, 37).

    Orientation not provided: (0, 0, 0, 1) with orientation_covariance[0] = -1; rates and
    accelerations of ``imu_corrected`` (N, 6) and their covariance blocks of ``imu_cov``
    (N, 6, 6), symmetrized, in FLU (``flu``) or FRD axes.
    """
    n = imu_corrected.shape[0]
    w = np.zeros((n, IMU_DOUBLES))
    w[:, 3] = 1.0  # orientation (0, 0, 0, 1), not provided
    w[:, 4] = -1.0  # orientation_covariance[0]
    flip = _FLIP3 if flu else np.ones(3)
    c = imu_corrected
    w[:, 13:16] = c[:, 3:] * flip
    w[:, 16:25] = _cov3(imu_cov[:, 3:, 3:], flu).reshape(n, 9)
    w[:, 25:28] = c[:, :3] * flip
    w[:, 28:37] = _cov3(imu_cov[:, :3, :3], flu).reshape(n, 9)
    return w


def _cov3(block: np.ndarray, flu: bool) -> np.ndarray:
    b = 0.5 * (block + block.transpose(0, 2, 1))
    return b * _FLIP33 if flu else b


def one_state_values(est: Estimate) -> np.ndarray:
    """:func:`state_values` of one estimate, (85,)."""
    return state_values(est.z[None], est.P[None], np.array([est.psi], dtype=float),
                        np.asarray(est.imu_corrected, float)[None],
                        np.asarray(est.imu_corrected_cov, float)[None])[0]


def one_imu_values(est: Estimate, flu: bool) -> np.ndarray:
    """:func:`imu_values` of one estimate, (37,)."""
    return imu_values(np.asarray(est.imu_corrected, float)[None],
                      np.asarray(est.imu_corrected_cov, float)[None], flu)[0]


def _set_stamp(header: Any, t: float) -> None:
    sec, ns = split_ns(stamp_ns(t))  # exact for an estimate's time (a Stamp)
    header.stamp.sec = sec
    header.stamp.nanosec = ns


def state_msg(
    est: Estimate, world_frame: str = "map", base_frame: str = "base_link",
    out: Odometry | None = None,
) -> Odometry:
    """nav_msgs/Odometry of the estimate (contract topic ``state``; :func:`state_values`).

    ``out``: a message to fill in and return (reused by the node to save time).
    """
    v = one_state_values(est)
    msg = Odometry() if out is None else out
    _set_stamp(msg.header, est.t)
    msg.header.frame_id = world_frame
    msg.child_frame_id = base_frame
    pose = msg.pose.pose
    pose.position.x, pose.position.y, pose.position.z = v[0:3].tolist()
    o = pose.orientation
    o.x, o.y, o.z, o.w = v[3:7].tolist()
    msg.pose.covariance = v[7:43]
    tw = msg.twist.twist
    tw.linear.x, tw.linear.y, tw.linear.z = v[43:46].tolist()
    tw.angular.x, tw.angular.y, tw.angular.z = v[46:49].tolist()
    msg.twist.covariance = v[49:85]
    return msg


def air_velocity_msg(
    est: Estimate, base_frame: str = "base_link",
    out: TwistWithCovarianceStamped | None = None,
) -> TwistWithCovarianceStamped:
    """geometry_msgs/TwistWithCovarianceStamped ``air_velocity``: header.frame_id =
    base_frame (body FLU); twist.linear = the velocity of the IMU's location relative to the
    air, twist.angular = the corrected body rates, with their covariance: the twist of
    :func:`state_msg`, the same numbers (:data:`TWIST_SLICE` of :func:`state_values`)."""
    v = one_state_values(est)
    msg = TwistWithCovarianceStamped() if out is None else out
    _set_stamp(msg.header, est.t)
    msg.header.frame_id = base_frame
    tw = msg.twist.twist
    tw.linear.x, tw.linear.y, tw.linear.z = v[43:46].tolist()
    tw.angular.x, tw.angular.y, tw.angular.z = v[46:49].tolist()
    msg.twist.covariance = v[49:85]
    return msg


def imu_corrected_msg(
    est: Estimate,
    frame_id: str | None = None,
    original_header: Any = None,
    imu_frame: str = "flu",
    out: Imu | None = None,
) -> Imu:
    """sensor_msgs/Imu with the estimated biases and scale factors removed (``imu/corrected``).

    Stamped with the estimate time. frame_id: given, or the original message's,
    or ``imu_link``. imu_frame ``flu`` (REP-103) or ``frd`` (as the input was).
    Covariances include the uncertainty of the estimated errors; orientation is
    not provided (orientation_covariance[0] = -1). ``out``: a message to fill in.
    The numbers are :func:`imu_values`'.
    """
    if imu_frame not in ("flu", "frd"):
        raise ValueError(f"imu_frame must be 'flu' or 'frd', got {imu_frame!r}")
    w = one_imu_values(est, imu_frame == "flu")
    msg = Imu() if out is None else out
    _set_stamp(msg.header, est.t)
    if frame_id is None:
        frame_id = original_header.frame_id if original_header is not None else "imu_link"
    msg.header.frame_id = frame_id
    av, la = msg.angular_velocity, msg.linear_acceleration
    av.x, av.y, av.z = w[13:16].tolist()
    la.x, la.y, la.z = w[25:28].tolist()
    msg.angular_velocity_covariance = w[16:25]
    msg.linear_acceleration_covariance = w[28:37]
    if out is None or msg.orientation_covariance[0] != -1.0:
        msg.orientation_covariance = w[4:13]
        o = msg.orientation
        o.x, o.y, o.z, o.w = w[0:4].tolist()
    return msg


def instrument_errors_values(
    est: Estimate, include_states: bool = False
) -> list[tuple[str, float]]:
    """(name, value) pairs: the instrument errors, their sigma_<name>, then (optionally) the
    states."""
    sig = est.sigma()
    out = [(n, float(est.z[AUG_INDEX[n]])) for n in ERROR_NAMES]
    out += [(f"sigma_{n}", float(sig[AUG_INDEX[n]])) for n in ERROR_NAMES]
    if include_states:
        out += [(n, float(est.z[AUG_INDEX[n]])) for n in STATE_NAMES]
        out += [(f"sigma_{n}", float(sig[AUG_INDEX[n]])) for n in STATE_NAMES]
    return out


def instrument_errors_msg(
    est: Estimate, message: str = "estimated", hardware_id: str = "", include_states: bool = False,
    out: DiagnosticArray | None = None,
) -> DiagnosticArray:
    """DiagnosticArray with one status ``instrument_errors`` (contract topic of that name).

    values: every error name and its sigma_<name> (value = repr(float)); with
    include_states, followed by the states and their sigmas (FRD, SI; they are also in
    ``state``, and each KeyValue costs publishing time). ``out``: a message made by this function
    earlier (same include_states) to fill in again.
    """
    pairs = instrument_errors_values(est, include_states)
    if out is not None and len(out.status) == 1 and len(out.status[0].values) == len(pairs):
        msg = out
        st = msg.status[0]
        for kv, (_, v) in zip(st.values, pairs, strict=True):
            kv.value = repr(v)
        st.message = message
    else:
        msg = DiagnosticArray()
        st = DiagnosticStatus()
        st.level = OK
        st.name = INSTRUMENT_ERRORS_STATUS
        st.message = message
        st.hardware_id = hardware_id
        st.values = [KeyValue(key=k, value=repr(v)) for k, v in pairs]
        msg.status = [st]
    _set_stamp(msg.header, est.t)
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
    """DiagnosticArray for ``/diagnostics``; stamp: float seconds (exact for a Stamp) or a
    builtin_interfaces Time."""
    msg = DiagnosticArray()
    msg.header.stamp = stamp if isinstance(stamp, Time) else stamp_from_seconds(stamp)
    msg.status = list(statuses)
    return msg


def level_name(level: bytes) -> str:
    """OK / WARN / ERROR / STALE of a DiagnosticStatus level."""
    return LEVEL_NAMES.get(bytes(level), repr(level))
