"""Output messages (rclpy message classes) built from an Estimate; shared by node and replay.

One builder per output topic of the contract:

- :func:`state_msg` -> nav_msgs/msg/Odometry (``state``)
- :func:`imu_corrected_msg` -> sensor_msgs/msg/Imu (``imu/corrected``)
- :func:`instrument_errors_msg` -> diagnostic_msgs/msg/DiagnosticArray (``instrument_errors``)
- :func:`diagnostics_msg` -> diagnostic_msgs/msg/DiagnosticArray (``/diagnostics``)

and, for the node's hot path, :class:`CdrEncoder` that gives the same three output
messages directly as serialized CDR bytes (``Publisher.publish(bytes)``), several
times faster than filling rclpy message objects (tested equal after deserialization).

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
import struct
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu

from ..core.names import AUG_INDEX, ERROR_NAMES, STATE_NAMES
from ..core.stamps import split_ns, stamp_ns
from ..text import one_line

if TYPE_CHECKING:  # not imported at run time: the replay's bag writer process stays light
    from ..core.estimator import Estimate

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


# ------------------------------------------------------------------- covariances
_IV = np.array([_I_U, _I_V, _I_W])
_IB_RATE = np.array([AUG_INDEX["bias_p"], AUG_INDEX["bias_q"], AUG_INDEX["bias_r"]])
_IS_RATE = np.array([AUG_INDEX["scale_p"], AUG_INDEX["scale_q"], AUG_INDEX["scale_r"]])
_POSE_IDX = np.array([_I_H, _I_PH, _I_TH])  # pose z, rot X (= phi), rot Y (= -theta)
_POSE_SIGN = np.multiply.outer([1.0, 1.0, -1.0], [1.0, 1.0, -1.0])
_TWIST_SIGN = np.multiply.outer(np.r_[_FLIP3, _FLIP3], np.r_[_FLIP3, _FLIP3])
_FLIP33 = np.multiply.outer(_FLIP3, _FLIP3)


def _block(P: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    return P[rows[:, None], cols[None, :]]


def pose_covariance(est: Estimate) -> np.ndarray:
    """6x6 pose covariance (x, y, z, rot X, rot Y, rot Z), FLU / ENU, REP-103 order.

    z = h, rotation about X = phi, about Y = -theta; x, y and yaw: UNKNOWN_VARIANCE.
    """
    sub = _block(est.P, _POSE_IDX, _POSE_IDX)
    C = np.zeros((6, 6))
    C[2:5, 2:5] = 0.5 * (sub + sub.T) * _POSE_SIGN
    C[0, 0] = C[1, 1] = C[5, 5] = UNKNOWN_VARIANCE
    return C


def twist_covariance(est: Estimate) -> np.ndarray:
    """6x6 twist covariance (vx, vy, vz, wx, wy, wz) in body FLU, REP-103 order.

    The angular block is est.imu_corrected_cov's rate block; the cross terms are
    cov(velocity, corrected rate) through the estimated rate biases and scale factors:
    rate_k = (meas_k - bias_k) / (1 + scale_k).
    """
    P = est.P
    scale = est.z[_IS_RATE]
    inv = 1.0 / (1.0 + scale)
    rate = np.asarray(est.imu_corrected)[3:]
    cross = -(_block(P, _IV, _IB_RATE) + _block(P, _IV, _IS_RATE) * rate) * inv
    vv = _block(P, _IV, _IV)
    rr = np.asarray(est.imu_corrected_cov)[3:, 3:]
    C = np.empty((6, 6))
    C[:3, :3] = 0.5 * (vv + vv.T)
    C[:3, 3:] = cross
    C[3:, :3] = cross.T
    C[3:, 3:] = 0.5 * (rr + rr.T)
    return C * _TWIST_SIGN


def _cov3(block: np.ndarray, flu: bool) -> np.ndarray:
    b = np.asarray(block, float)
    b = 0.5 * (b + b.T)
    return b * _FLIP33 if flu else b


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


def _set_stamp(header: Any, t: float) -> None:
    sec, ns = split_ns(stamp_ns(t))  # exact for an estimate's time (a Stamp)
    header.stamp.sec = sec
    header.stamp.nanosec = ns


def state_msg(
    est: Estimate, world_frame: str = "map", base_frame: str = "base_link",
    out: Odometry | None = None,
) -> Odometry:
    """nav_msgs/Odometry of the estimate (contract topic ``state``).

    ``out``: a message to fill in and return (reused by the node to save time).
    """
    z = est.z
    msg = Odometry() if out is None else out
    _set_stamp(msg.header, est.t)
    msg.header.frame_id = world_frame
    msg.child_frame_id = base_frame
    psi = est.psi if math.isfinite(est.psi) else 0.0
    q = quat_enu_flu(float(psi), float(z[_I_TH]), float(z[_I_PH]))
    pose = msg.pose.pose
    pose.position.x = 0.0
    pose.position.y = 0.0
    pose.position.z = float(z[_I_H])
    o = pose.orientation
    o.x, o.y, o.z, o.w = q
    msg.pose.covariance = pose_covariance(est).reshape(36)
    tw = msg.twist.twist
    tw.linear.x, tw.linear.y, tw.linear.z = float(z[_I_U]), -float(z[_I_V]), -float(z[_I_W])
    c = est.imu_corrected
    tw.angular.x, tw.angular.y, tw.angular.z = float(c[3]), -float(c[4]), -float(c[5])
    msg.twist.covariance = twist_covariance(est).reshape(36)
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
    """
    if imu_frame not in ("flu", "frd"):
        raise ValueError(f"imu_frame must be 'flu' or 'frd', got {imu_frame!r}")
    flu = imu_frame == "flu"
    msg = Imu() if out is None else out
    _set_stamp(msg.header, est.t)
    if frame_id is None:
        frame_id = original_header.frame_id if original_header is not None else "imu_link"
    msg.header.frame_id = frame_id
    a = [float(c) for c in est.imu_corrected]
    if flu:
        a[1], a[2], a[4], a[5] = -a[1], -a[2], -a[4], -a[5]
    la, av = msg.linear_acceleration, msg.angular_velocity
    la.x, la.y, la.z = a[0], a[1], a[2]
    av.x, av.y, av.z = a[3], a[4], a[5]
    cov = np.asarray(est.imu_corrected_cov, float)
    msg.linear_acceleration_covariance = _cov3(cov[:3, :3], flu).reshape(9)
    msg.angular_velocity_covariance = _cov3(cov[3:, 3:], flu).reshape(9)
    if out is None or msg.orientation_covariance[0] != -1.0:
        oc = np.zeros(9)
        oc[0] = -1.0
        msg.orientation_covariance = oc
        o = msg.orientation
        o.x = o.y = o.z = 0.0
        o.w = 1.0
    return msg


def instrument_errors_values(
    est: Estimate, include_states: bool = False
) -> list[tuple[str, float]]:
    """(name, value) pairs: the 18 errors, their sigma_<name>, then (optionally) the states."""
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


# ------------------------------------------------------------------ CDR encoding
_ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR little endian
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")


def _stamp_bytes(t: float) -> bytes:
    """CDR of builtin_interfaces/Time (sec int32, nanosec uint32) of a time (exact for a
    Stamp)."""
    return _STAMP.pack(*split_ns(stamp_ns(t)))
_ZEROS = (b"", b"\x00", b"\x00\x00", b"\x00\x00\x00")


def _cdr_string(s: str, off: int) -> tuple[bytes, int]:
    """CDR of a string at offset `off` (after the encapsulation): (bytes, new offset)."""
    b = s.encode("utf-8") + b"\x00"
    pad = -off & 3
    return _ZEROS[pad] + _U32.pack(len(b)) + b, off + pad + 4 + len(b)


def _strings_then_doubles(strings: Iterable[str]) -> tuple[bytes, int]:
    """CDR of strings following an 8-byte stamp, padded for float64 fields: (bytes, pad)."""
    parts, off = [], 8
    for s in strings:
        b, off = _cdr_string(s, off)
        parts.append(b)
    pad = -off & 7
    return b"".join(parts) + b"\x00" * pad, pad


class CdrEncoder:
    """Serialized output messages for fixed frame ids (the node's fast path).

    ``state(est)``, ``imu_corrected(est, frame_id)`` and ``instrument_errors(est)``
    return the CDR bytes of :func:`state_msg`, :func:`imu_corrected_msg` and
    :func:`instrument_errors_msg` with the same arguments.
    """

    def __init__(self, world_frame: str = "map", base_frame: str = "base_link",
                 imu_frame: str = "flu", message: str = "estimated", hardware_id: str = "",
                 include_states: bool = False) -> None:
        if imu_frame not in ("flu", "frd"):
            raise ValueError(f"imu_frame must be 'flu' or 'frd', got {imu_frame!r}")
        self.flu = imu_frame == "flu"
        self._state_mid, _ = _strings_then_doubles([world_frame, base_frame])
        self._imu_mid: dict[str, bytes] = {}
        self.include_states = include_states
        # instrument_errors: header frame_id "", one status; its fixed part
        parts, off = [], 8
        b, off = _cdr_string("", off)
        parts.append(b)
        parts.append(_ZEROS[-off & 3] + _U32.pack(1))
        off += (-off & 3) + 4
        parts.append(bytes(OK))
        off += 1
        for text in (INSTRUMENT_ERRORS_STATUS, message, hardware_id):
            b, off = _cdr_string(text, off)
            parts.append(b)
        names = _instrument_errors_names(include_states)
        parts.append(_ZEROS[-off & 3] + _U32.pack(len(names)))
        off += (-off & 3) + 4
        self._diag_mid = b"".join(parts)
        self._diag_off = off
        keys = []
        for k in names:
            kb = k.encode("utf-8") + b"\x00"
            keys.append(_U32.pack(len(kb)) + kb)  # always starts 4-aligned
        self._keys = keys
        self._keys_padded = [k + _ZEROS[-len(k) & 3] for k in keys]  # encode_batch's

    def state(self, est: Estimate) -> bytes:
        z = est.z
        psi = est.psi if math.isfinite(est.psi) else 0.0
        v = np.empty(85)
        v[0:3] = (0.0, 0.0, z[_I_H])
        v[3:7] = quat_enu_flu(float(psi), float(z[_I_TH]), float(z[_I_PH]))
        v[7:43] = pose_covariance(est).ravel()
        v[43:46] = (z[_I_U], -z[_I_V], -z[_I_W])
        c = est.imu_corrected
        v[46:49] = (c[3], -c[4], -c[5])
        v[49:85] = twist_covariance(est).ravel()
        return _ENCAPSULATION + _stamp_bytes(est.t) + self._state_mid + v.tobytes()

    def imu_corrected(self, est: Estimate, frame_id: str = "imu_link") -> bytes:
        mid = self._imu_mid.get(frame_id)
        if mid is None:
            mid = self._imu_mid[frame_id] = _strings_then_doubles([frame_id])[0]
        a = np.asarray(est.imu_corrected, float)
        cov = np.asarray(est.imu_corrected_cov, float)
        v = np.zeros(37)
        v[3] = 1.0  # orientation (0, 0, 0, 1), not provided
        v[4] = -1.0  # orientation_covariance[0]
        flip = _FLIP3 if self.flu else np.ones(3)
        v[13:16] = a[3:] * flip
        v[16:25] = _cov3(cov[3:, 3:], self.flu).ravel()
        v[25:28] = a[:3] * flip
        v[28:37] = _cov3(cov[:3, :3], self.flu).ravel()
        return _ENCAPSULATION + _stamp_bytes(est.t) + mid + v.tobytes()

    def instrument_errors(self, est: Estimate) -> bytes:
        idx = _DIAG_IDX_STATES if self.include_states else _DIAG_IDX
        z = est.z[idx]
        sig = np.sqrt(np.maximum(np.diagonal(est.P)[idx], 0.0))
        n = _ERR_IDX.size
        vals = np.concatenate([z[:n], sig[:n], z[n:], sig[n:]]).tolist()
        parts = [_ENCAPSULATION, _stamp_bytes(est.t), self._diag_mid]
        append = parts.append
        off = self._diag_off  # 4-aligned here
        for key, val in zip(self._keys, vals, strict=True):
            pad = -off & 3
            vb = repr(val).encode()
            nv = len(vb)
            append(_ZEROS[pad] + key)
            off += pad + len(key)
            pad = -off & 3
            append(_ZEROS[pad] + _LEN[nv + 1] + vb + b"\x00")
            off += pad + 5 + nv
        return b"".join(parts)


    def encode_batch(self, stamps_ns: np.ndarray, z: np.ndarray, P: np.ndarray,
                     psi: np.ndarray, imu_corrected: np.ndarray, imu_cov: np.ndarray,
                     frame_ids: list[str], p_diag: np.ndarray | None = None,
                     ) -> tuple[list[bytes], list[bytes], list[bytes]]:
        """The three output messages of many estimates at once (the replay's output bag).

        Row i of ``stamps_ns`` (N,) (integer nanoseconds: the estimates' exact stamps),
        ``z`` (N, 24), ``P``, ``psi`` (N,), ``imu_corrected`` (N, 6), ``imu_cov``
        (N, 6, 6) and ``frame_ids`` is one estimate; returns the lists of ``state``,
        ``imu_corrected`` (with that frame id) and ``instrument_errors`` bytes, equal to
        the per-estimate methods' bytes (the same arithmetic, vectorized over the rows;
        tested). ``P``: the covariances (N, 24, 24), or only what the messages use of
        them: the rows of the 6 states and the columns 0..17 (N, 6, 18), with ``p_diag``
        the diagonals (N, 24) (the replay sends only these to its bag writer).
        """
        stamps_ns = np.asarray(stamps_ns)
        if stamps_ns.dtype.kind not in "iu":
            raise TypeError("stamps_ns must be integer nanoseconds")
        n = stamps_ns.shape[0]
        stamps = _stamps(stamps_ns)
        # state: nav_msgs/Odometry
        v = np.empty((n, 85))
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
        states = _fixed_messages(stamps, self._state_mid, v)
        # imu_corrected: sensor_msgs/Imu
        w = np.zeros((n, 37))
        w[:, 3] = 1.0  # orientation (0, 0, 0, 1), not provided
        w[:, 4] = -1.0  # orientation_covariance[0]
        flip = _FLIP3 if self.flu else np.ones(3)
        w[:, 13:16] = c[:, 3:] * flip
        w[:, 16:25] = _cov3_batch(imu_cov[:, 3:, 3:], self.flu).reshape(n, 9)
        w[:, 25:28] = c[:, :3] * flip
        w[:, 28:37] = _cov3_batch(imu_cov[:, :3, :3], self.flu).reshape(n, 9)
        fids = list(dict.fromkeys(frame_ids))
        if len(fids) == 1:
            imus = _fixed_messages(stamps, self._imu_frame_mid(fids[0]), w)
        else:
            imus = [b""] * n
            for fid in fids:
                rows = [i for i, f in enumerate(frame_ids) if f == fid]
                for i, b in zip(rows, _fixed_messages(stamps[rows], self._imu_frame_mid(fid),
                                                      w[rows]), strict=True):
                    imus[i] = b
        # instrument_errors: diagnostic_msgs/DiagnosticArray, values as repr(float)
        idx = _DIAG_IDX_STATES if self.include_states else _DIAG_IDX
        ze = z[:, idx]
        diag = np.diagonal(P, axis1=1, axis2=2) if p_diag is None else p_diag
        sig = np.sqrt(np.maximum(diag[:, idx], 0.0))
        k = _ERR_IDX.size
        vals = np.concatenate([ze[:, :k], sig[:, :k], ze[:, k:], sig[:, k:]], axis=1)
        diags = self._key_values_messages(stamps, vals)
        return states, imus, diags

    def _imu_frame_mid(self, frame_id: str) -> bytes:
        mid = self._imu_mid.get(frame_id)
        if mid is None:
            mid = self._imu_mid[frame_id] = _strings_then_doubles([frame_id])[0]
        return mid

    def _key_values_messages(self, stamps: np.ndarray, vals: np.ndarray) -> list[bytes]:
        """The instrument_errors messages of rows of values (N, number of keys): the bytes of
        :meth:`instrument_errors`, assembled for all rows at once with numpy.

        Each KeyValue is its key (fixed bytes, 4-aligned), the value's length + 1 (uint32),
        repr(value) and a NUL, padded to 4 bytes before the next key (not after the last).
        """
        n, m = vals.shape
        if not n:
            return []
        keys = self._keys_padded
        assert m == len(keys)
        text = repr(vals.ravel().tolist())  # "[v0, v1, ...]": repr of each float
        texts = text[1:-1].split(", ")
        L = np.fromiter(map(len, texts), dtype=np.int64, count=n * m).reshape(n, m)
        chars = np.frombuffer(text[1:-1].replace(", ", "").encode("ascii"), dtype=np.uint8)
        kb = np.array([len(k) for k in keys], dtype=np.int64)  # each a multiple of 4
        pad = -(L + 1) & 3
        pad[:, -1] = 0  # nothing after the last value
        seg = kb + 4 + L + 1 + pad  # one KeyValue
        head = 4 + 8 + len(self._diag_mid)
        size = head + seg.sum(axis=1)  # each message
        start = np.cumsum(size) - size
        off = start[:, None] + head + (np.cumsum(seg, axis=1) - seg)  # each KeyValue
        out = np.zeros(int(size.sum()), dtype=np.uint8)
        # fixed part: encapsulation, stamp, everything before the values
        fixed = np.frombuffer(_ENCAPSULATION + b"\0" * 8 + self._diag_mid, dtype=np.uint8)
        out[start[:, None] + np.arange(head)] = fixed
        out[start[:, None] + np.arange(4, 12)] = stamps.view(np.uint8).reshape(n, 8)
        for j, key in enumerate(keys):  # the keys, one column at a time
            out[off[:, j, None] + np.arange(len(key))] = np.frombuffer(key, dtype=np.uint8)
        lens = (L + 1).astype("<u4").view(np.uint8).reshape(n, m, 4)
        out[(off + kb)[:, :, None] + np.arange(4)] = lens
        # the characters of the values: value i's at its offset, in order
        dest = off + kb + 4
        cum = np.cumsum(L.ravel()) - L.ravel()
        out[np.repeat(dest.ravel() - cum, L.ravel()) + np.arange(chars.size)] = chars
        raw = out.tobytes()
        ends = (start + size).tolist()
        return [raw[a:b] for a, b in zip(start.tolist(), ends, strict=True)]


def _stamps(stamps_ns: np.ndarray) -> np.ndarray:
    """builtin_interfaces/Time (sec int32, nanosec uint32) of stamps in integer ns, 8 bytes
    per row (a structured array)."""
    sec, nsec = np.divmod(np.asarray(stamps_ns, dtype=np.int64), 1_000_000_000)
    if sec.size and (sec.max() > np.iinfo(np.int32).max or sec.min() < np.iinfo(np.int32).min):
        raise ValueError("stamp out of the int32 seconds range of builtin_interfaces/Time")
    out = np.empty(sec.shape[0], dtype=[("sec", "<i4"), ("nanosec", "<u4")])
    out["sec"] = sec
    out["nanosec"] = nsec
    return out


def _fixed_messages(stamps: np.ndarray, mid: bytes, values: np.ndarray) -> list[bytes]:
    """CDR of messages encapsulation + stamp + ``mid`` + float64 values, one per row."""
    n, k = values.shape
    dt = np.dtype({"names": ["enc", "stamp", "mid", "vals"],
                   "formats": ["V4", stamps.dtype, f"V{len(mid)}", ("<f8", (k,))],
                   "offsets": [0, 4, 12, 12 + len(mid)],
                   "itemsize": 12 + len(mid) + 8 * k})
    buf = np.empty(n, dtype=dt)
    buf["enc"] = np.void(_ENCAPSULATION)
    buf["stamp"] = stamps
    buf["mid"] = np.void(mid)
    buf["vals"] = values
    raw = buf.tobytes()
    size = dt.itemsize
    return [raw[i : i + size] for i in range(0, n * size, size)]


def _cov3_batch(block: np.ndarray, flu: bool) -> np.ndarray:
    b = 0.5 * (block + block.transpose(0, 2, 1))
    return b * _FLIP33 if flu else b


_LEN = [_U32.pack(i) for i in range(64)]
_ERR_IDX = np.array([AUG_INDEX[n] for n in ERROR_NAMES])
_STATE_IDX = np.array([AUG_INDEX[n] for n in STATE_NAMES])
_DIAG_IDX = _ERR_IDX
_DIAG_IDX_STATES = np.concatenate([_ERR_IDX, _STATE_IDX])


def _instrument_errors_names(include_states: bool) -> list[str]:
    """The keys of instrument_errors_values, in its order (tested equal)."""
    names = [*ERROR_NAMES, *(f"sigma_{n}" for n in ERROR_NAMES)]
    if include_states:
        names += [*STATE_NAMES, *(f"sigma_{n}" for n in STATE_NAMES)]
    return names


def _dummy_estimate() -> Estimate:
    from ..core.estimator import Estimate
    from ..core.names import N_AUG

    return Estimate(0.0, np.zeros(N_AUG), np.eye(N_AUG), math.nan, np.zeros(6), np.zeros(6),
                    np.eye(6))


# ------------------------------------------------------------------ CDR decoding
class _NS:
    """A plain attribute holder (duck-typed stand-in for an rclpy message)."""

    __slots__ = ("__dict__",)

    def __init__(self, **kw: Any) -> None:
        self.__dict__.update(kw)


_INPUT_FLOATS = {"imu": 37, "air_data": 3, "altitude": 3, "attitude": 4}
_HEAD = struct.Struct("<iII")
_DOUBLES = {n: struct.Struct(f"<{n}d") for n in set(_INPUT_FLOATS.values())}


class MalformedMessage(ValueError):
    """Serialized bytes that are not a message of the expected type."""


def decode_input(kind: str, data: bytes) -> Any:
    """Input message from its CDR bytes, as a light object with the rclpy field names.

    For the node's hot path: the four input types are a std_msgs/Header followed by
    float64 fields only, so one struct unpack gives every field, several times
    faster than rclpy's deserialization. The result has the attributes that
    convert.sample_from_msg reads (header.stamp.sec/nanosec, header.frame_id and
    the type's fields; Imu covariances as tuples). Big-endian CDR falls back to
    rclpy. Raises MalformedMessage.
    """
    n = _INPUT_FLOATS[kind]
    if len(data) < 16 or data[0] != 0 or data[1] not in (0, 1):
        raise MalformedMessage("not a CDR message")
    if data[1] == 0:  # big endian: let rclpy do it
        return _decode_rclpy(kind, data)
    try:
        sec, nsec, slen = _HEAD.unpack_from(data, 4)
        end = 12 + slen
        start = (end + 7) & ~7
        if slen < 1 or 4 + start + 8 * n > len(data):
            raise MalformedMessage(f"{len(data)} bytes are too few")
        frame = data[16 : 16 + slen - 1].decode("utf-8")
        v = _DOUBLES[n].unpack_from(data, 4 + start)
    except (struct.error, UnicodeDecodeError) as exc:
        raise MalformedMessage(str(exc)) from None
    header = _NS(stamp=_NS(sec=sec, nanosec=nsec), frame_id=frame)
    if kind == "imu":
        return _NS(header=header,
                   orientation=_NS(x=v[0], y=v[1], z=v[2], w=v[3]),
                   orientation_covariance=v[4:13],
                   angular_velocity=_NS(x=v[13], y=v[14], z=v[15]),
                   angular_velocity_covariance=v[16:25],
                   linear_acceleration=_NS(x=v[25], y=v[26], z=v[27]),
                   linear_acceleration_covariance=v[28:37])
    if kind == "air_data":
        return _NS(header=header, vector=_NS(x=v[0], y=v[1], z=v[2]))
    if kind == "altitude":
        return _NS(header=header, point=_NS(x=v[0], y=v[1], z=v[2]))
    return _NS(header=header, quaternion=_NS(x=v[0], y=v[1], z=v[2], w=v[3]))


def _decode_rclpy(kind: str, data: bytes) -> Any:
    from geometry_msgs.msg import PointStamped, QuaternionStamped, Vector3Stamped
    from rclpy.serialization import deserialize_message

    types = {"imu": Imu, "air_data": Vector3Stamped, "altitude": PointStamped,
             "attitude": QuaternionStamped}
    try:
        return deserialize_message(data, types[kind])
    except Exception as exc:
        raise MalformedMessage(one_line(exc)) from None
