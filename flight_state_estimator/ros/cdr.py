"""Serialized (CDR) messages: the outputs as bytes, and the inputs' bytes decoded.

- :class:`CdrEncoder` (numpy): ``state``, ``imu/corrected`` and ``instrument_errors`` of
  one estimate, or of many at once (:meth:`CdrEncoder.encode_batch`: the replay's output
  bag), as the CDR bytes of the :mod:`.messages` builders (tested equal after
  deserialization), several times faster than filling rclpy message objects;
  ``air_velocity`` from the bytes of a ``state`` (:meth:`CdrEncoder.air_velocity_from_state`:
  the same twist);
- :class:`OutputWriter`: the node's fast path for ``state`` and ``imu/corrected``, one
  compiled call per message (the numba kernels of :mod:`._cdr_compiled`; CdrEncoder
  without numba);
- :func:`decode_input`: an input message from its bytes (the node's subscriptions are raw).

The numbers of ``state`` and ``imu/corrected`` are messages.state_values and
messages.imu_values (computed once there), or their compiled twins. This module imports
neither numba nor the estimator (the replay's bag-writer process uses it and stays light).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import numpy as np

from ..core.names import AUG_INDEX, ERROR_NAMES, N_INPUT, STATE_NAMES
from ..core.stamps import split_ns, stamp_ns
from ..text import one_line
from .messages import (
    IMU_DOUBLES,
    INSTRUMENT_ERRORS_STATUS,
    OK,
    STATE_DOUBLES,
    TWIST_SLICE,
    imu_values,
    one_imu_values,
    one_state_values,
    state_values,
)

if TYPE_CHECKING:  # not imported at run time: the replay's bag writer process stays light
    from ..core.estimate import Estimate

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
    """Serialized output messages for fixed frame ids (numpy).

    ``state(est)``, ``imu_corrected(est, frame_id)`` and ``instrument_errors(est)``
    return the CDR bytes of messages.state_msg, imu_corrected_msg and
    instrument_errors_msg with the same arguments; :meth:`encode_batch` those of many
    estimates at once (the replay's output bag).
    """

    def __init__(self, world_frame: str = "map", base_frame: str = "base_link",
                 imu_frame: str = "flu", message: str = "estimated", hardware_id: str = "",
                 include_states: bool = False) -> None:
        if imu_frame not in ("flu", "frd"):
            raise ValueError(f"imu_frame must be 'flu' or 'frd', got {imu_frame!r}")
        self.flu = imu_frame == "flu"
        self._state_mid, _ = _strings_then_doubles([world_frame, base_frame])
        self._air_mid, _ = _strings_then_doubles([base_frame])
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
        v = one_state_values(est)
        return _ENCAPSULATION + _stamp_bytes(est.t) + self._state_mid + v.tobytes()

    def air_velocity(self, est: Estimate) -> bytes:
        """``air_velocity`` (messages.air_velocity_msg) of the estimate."""
        return self.air_velocity_from_state(self.state(est))

    def air_velocity_from_state(self, state: bytes) -> bytes:
        """``air_velocity`` from the CDR bytes of a ``state`` of this encoder (the node's
        compiled one too): its stamp, frame id base_frame and the state's twist and twist
        covariance, the message's last 42 float64."""
        return state[:12] + self._air_mid + state[-_TWIST_BYTES:]

    def imu_corrected(self, est: Estimate, frame_id: str = "imu_link") -> bytes:
        v = one_imu_values(est, self.flu)
        return _ENCAPSULATION + _stamp_bytes(est.t) + self._imu_frame_mid(frame_id) + v.tobytes()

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
        states = _fixed_messages(stamps, self._state_mid,
                                 state_values(z, P, psi, imu_corrected, imu_cov))
        w = imu_values(imu_corrected, imu_cov, self.flu)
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


_TWIST_BYTES = 8 * (TWIST_SLICE.stop - TWIST_SLICE.start)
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
    from ..core.estimate import Estimate
    from ..core.names import N_AUG

    return Estimate(0.0, np.zeros(N_AUG), np.eye(N_AUG), math.nan, np.zeros(6), np.zeros(6),
                    np.eye(6))


# ------------------------------------------------------------- the node's fast path
class OutputWriter:
    """CDR bytes of ``state`` and ``imu/corrected`` for fixed frame ids: the node's fast path.

    One compiled call (numba) per message fills its numbers straight from the estimate's
    z and P, instead of tens of numpy operations (50 to 90 us warm, three times that
    after the CPU has been idle, as it is between IMU samples); the lazy 6x6 covariance
    of the corrected IMU is not needed. Without numba (``compiled`` False; default:
    whether numba is available): :class:`CdrEncoder`. The values are those of
    messages.state_values / imu_values to round-off (the same formulas, elementwise;
    tested).
    """

    def __init__(self, world_frame: str, base_frame: str, imu_frame: str,
                 compiled: bool | None = None) -> None:
        self._enc = CdrEncoder(world_frame, base_frame, imu_frame)
        self._state_mid = self._enc._state_mid
        self._imu_mid: dict[str, bytes] = {}
        self._state_vals = np.empty(STATE_DOUBLES)
        self._imu_vals = np.empty(IMU_DOUBLES)
        self.flu = imu_frame == "flu"
        if compiled is None:
            from ..core.jit import HAVE_NUMBA

            compiled = HAVE_NUMBA
        self.compiled = bool(compiled)
        if self.compiled:
            from . import _cdr_compiled as k

            self._finite, self._state_k, self._imu_k = k.finite, k.state_values, k.imu_values

    def warm_up(self) -> None:
        """Load (or compile, the first time) the compiled functions now, not on the first
        estimate: 0.3 s from numba's cache, a few seconds without it."""
        e = _dummy_estimate()
        var = np.ones(N_INPUT)
        self.finite(e)
        self.state(e, var)
        self.imu_corrected(e, var, "imu_link")
        self._imu_mid.clear()

    def finite(self, est: Estimate) -> bool:
        """z and P are finite (nothing is published otherwise)."""
        if self.compiled:
            return bool(self._finite(_c(est.P), _c(est.z)))
        return bool(np.all(np.isfinite(est.z)) and np.all(np.isfinite(est.P)))

    def state(self, est: Estimate, input_var: np.ndarray) -> bytes:
        """The serialized state. input_var: variances of the IMU input noise
        (FlightEstimator.model.input_var), for the covariance of the corrected rates."""
        if not self.compiled:
            return self._enc.state(est)
        v = self._state_vals
        self._state_k(_c(est.P), _c(est.z), _c(est.imu_corrected), _c(input_var),
                      float(est.psi), v)
        return _ENCAPSULATION + _stamp_bytes(est.t) + self._state_mid + v.tobytes()

    def imu_corrected(self, est: Estimate, input_var: np.ndarray, frame_id: str) -> bytes:
        """The serialized imu/corrected with this frame id."""
        if not self.compiled:
            return self._enc.imu_corrected(est, frame_id)
        mid = self._imu_mid.get(frame_id)
        if mid is None:
            if len(self._imu_mid) > 100:
                self._imu_mid.clear()
            mid = self._imu_mid[frame_id] = _strings_then_doubles([frame_id])[0]
        v = self._imu_vals
        self._imu_k(_c(est.P), _c(est.z), _c(est.imu_corrected), _c(input_var), self.flu, v)
        return _ENCAPSULATION + _stamp_bytes(est.t) + mid + v.tobytes()


def _c(a: Any) -> np.ndarray:
    """A C-contiguous float64 array (a itself if it is one): the one layout the
    compiled functions are specialized for (warm_up), so none is compiled mid-run."""
    return np.ascontiguousarray(a, dtype=np.float64)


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
    from sensor_msgs.msg import Imu

    types = {"imu": Imu, "air_data": Vector3Stamped, "altitude": PointStamped,
             "attitude": QuaternionStamped}
    try:
        return deserialize_message(data, types[kind])
    except Exception as exc:
        raise MalformedMessage(one_line(exc)) from None
