"""The output-error fit's data: segments as plain arrays, and the installation corrections.

A :class:`Segment` holds one maneuver's IMU stamps (s) and FRD samples and its measurements
as the sensors gave them: air data at the air-data sensor, pressure altitude, attitude,
each with its own stamps, not yet delay-corrected. The fit applies the filter's
installation corrections itself (:class:`Prepared`), with the same functions and in the
same order as :class:`~.estimator.FlightEstimator`:

- ``altitude_isa_deviation``: pressure altitude -> height (once, it depends on no estimate);
- ``min_airspeed``: alpha and beta dropped below it (once);
- ``air_data_position.*``: air data moved from the sensor to the IMU with the rates at the
  stamp corrected by the errors, output errors taken off before and put back after; the
  altitude's static-source error taken at the IMU's alpha;
- ``delay.*``: each measurement taken forward by delay * dy/dt along eq. 19;
- ``latitude``: the Earth's rotation out of the IMU (inside the simulation, oem_sim.py),
  with the heading held from the attitude input (:func:`held_heading`); the IMU at the
  stamps (the rates of the two above) is then the corrected one
  (:meth:`Prepared.inputs_at`).

The air-data position and the delays depend on the fit's states and errors: they are
recomputed at every evaluation from the current simulation, and their derivatives (by
forward differences, :meth:`Prepared.correction_jacobian`) enter the fit's Jacobian, so
that Gauss-Newton converges to the minimum of the cost it evaluates (the filter neglects
them; here they moved bias_alpha by 0.4 of its Cramer-Rao sigma on ATTAS).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .models.aircraft import (
    air_data_from_air_velocity,
    air_data_moved,
    output_gain,
    state_derivative_batch,
)
from .models.atmosphere import height_from_pressure_altitude
from .names import (
    G_STATIC,
    N_ERROR,
    N_INPUT,
    N_STATE,
    OUTPUT_BIAS0,
    OUTPUT_INDEX,
    STATIC_ALPHA0,
)

MEAS_KINDS: tuple[str, ...] = ("air_data", "altitude", "attitude")
"""Measurement kinds, in the order the rows of a segment are laid out."""
KIND_CHANNELS: dict[str, tuple[int, ...]] = {
    "air_data": (OUTPUT_INDEX["V"], OUTPUT_INDEX["alpha"], OUTPUT_INDEX["beta"]),
    "altitude": (OUTPUT_INDEX["h"],),
    "attitude": (OUTPUT_INDEX["theta"], OUTPUT_INDEX["phi"]),
}
"""Output channels of each kind's columns."""
_E = N_STATE  # offset of the errors in z
_BIAS_Y = OUTPUT_BIAS0 - N_STATE  # first output bias in the 21-error vector
_GYRO = slice(3, 6)
RATE_STEP = 1e-4
"""s: the time step of the central difference that gives the outputs' rates (delay.*)."""
STATE_STEP = np.array([1e-4, 1e-4, 1e-4, 1e-7, 1e-7, 1e-3])
"""Forward-difference steps of the states in the corrections' Jacobian (SI)."""
ERROR_STEP = np.array([1e-5] * 3 + [1e-7] * 3 + [1e-6] * 6 + [1e-3, 1e-4] + [1e-7] * 4
                      + [1e-6] * 2 + [1e-4])
"""Forward-difference steps of the 21 errors in the corrections' Jacobian (SI)."""


@dataclass
class Segment:
    """One maneuver: IMU stamps t_imu (N,) s and FRD samples imu (N, 6); ``meas`` kind ->
    (stamps (n,) s, values (n, k); NaN = not measured) with air_data (V, alpha, beta),
    altitude (h,), attitude (theta, phi); x0: the starting guess of the state at
    t_imu[0]; psi: optional (stamps, heading) for the output bag; imu_stamps: optional,
    the IMU stamps as given (stamps.Stamp: exact nanoseconds) for the outputs."""

    t_imu: np.ndarray
    imu: np.ndarray
    meas: dict[str, tuple[np.ndarray, np.ndarray]]
    x0: np.ndarray
    name: str = ""
    psi: tuple[np.ndarray, np.ndarray] | None = None
    imu_stamps: list[float] | None = None


@dataclass
class Installation:
    """The filter's installation corrections (the parameters of the same names)."""

    air_pos: np.ndarray | None = None
    """Air-data sensor from the IMU, FRD m (air_data_position.* is FLU); None: at the IMU."""
    delay: dict[str, float] = field(default_factory=dict)
    isa_deviation: float = 0.0
    min_airspeed: float = 0.0
    g: float = 9.80665
    latitude: float = math.nan
    """Geodetic latitude (deg) for the Earth's rotation in the IMU; nan: not modelled."""

    @classmethod
    def from_params(cls, p: dict[str, Any]) -> Installation:
        x, y, z = (float(p["air_data_position." + c]) for c in "xyz")
        pos = np.array([x, -y, -z]) if (x, y, z) != (0.0, 0.0, 0.0) else None
        return cls(pos, {k: float(p["delay." + k]) for k in MEAS_KINDS},
                   float(p["altitude_isa_deviation"]), float(p["min_airspeed"]),
                   float(p["gravity"]), float(p["latitude"]))


def held_heading(psi: tuple[np.ndarray, np.ndarray] | None, t: np.ndarray) -> np.ndarray:
    """The heading (rad) at times t (N,) as the filter holds it: the last attitude
    message's at or before t (psi: (stamps, headings) in stamp order), 0 (north) before
    the first message and where it carried none."""
    if psi is None or not psi[0].size:
        return np.zeros(t.size)
    j = np.searchsorted(psi[0], t, side="right") - 1
    out = np.where(j >= 0, psi[1][np.maximum(j, 0)], 0.0)
    return np.where(np.isfinite(out), out, 0.0)


def _outputs_batch(X: np.ndarray) -> np.ndarray:
    """models.aircraft.outputs (h, V, alpha, beta, theta, phi) of states X (n, 6)."""
    air = air_data_from_air_velocity(X[:, 0:3])
    return np.column_stack([X[:, 5], air, X[:, 3], X[:, 4]])


def _cat(parts: list[np.ndarray], dtype: type) -> np.ndarray:
    return np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype)


@dataclass
class _Kind:
    """One kind's measurements in a prepared segment."""

    stamp: np.ndarray  # (n,) index into Prepared.stamps
    y: np.ndarray  # (n, k) values after the fixed corrections, NaN = not measured
    rows: slice  # its rows in the segment's residual vector
    msg: np.ndarray  # (rows,) message index of each row
    col: np.ndarray  # (rows,) column of each row


class Prepared:
    """A segment ready for the fit: measurement stamps inside the IMU span, the IMU at
    them, the scalar rows (stamp, channel) in kind blocks (MEAS_KINDS order; within a
    kind in time order, a message's channels together)."""

    def __init__(self, seg: Segment, inst: Installation) -> None:
        self.seg, self.inst = seg, inst
        self.t_imu = np.ascontiguousarray(seg.t_imu, float)
        self.imu = np.ascontiguousarray(seg.imu, float)
        t0, t1 = self.t_imu[0], self.t_imu[-1]
        kept: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for kind in MEAS_KINDS:
            if kind not in seg.meas:
                continue
            t, v = seg.meas[kind]
            t = np.asarray(t, float)
            v = np.array(v, float).reshape(t.size, len(KIND_CHANNELS[kind]))
            ok = (t >= t0) & (t <= t1)
            t, v = t[ok], v[ok]
            order = np.argsort(t, kind="stable")
            t, v = t[order], v[order]
            if kind == "altitude" and inst.isa_deviation:
                v = np.asarray(height_from_pressure_altitude(v, inst.isa_deviation), float)
            if kind == "air_data":
                slow = np.isfinite(v[:, 0]) & (v[:, 0] < inst.min_airspeed)
                v[slow, 1:] = math.nan
            kept[kind] = (t, v)
        all_t = [t for t, _ in kept.values()]
        self.stamps = np.unique(np.concatenate(all_t)) if all_t else np.zeros(0)
        self.imu_at = np.column_stack([np.interp(self.stamps, self.t_imu, self.imu[:, i])
                                       for i in range(N_INPUT)]) if self.stamps.size else (
            np.zeros((0, N_INPUT)))
        self.kinds: dict[str, _Kind] = {}
        stamp_rows, chan_rows, y_rows = [], [], []
        r = 0
        for kind, (t, v) in kept.items():
            si = np.searchsorted(self.stamps, t)
            msg, col = np.nonzero(np.isfinite(v))  # row-major: a message's channels together
            n = msg.size
            self.kinds[kind] = _Kind(si, v, slice(r, r + n), msg, col)
            stamp_rows.append(si[msg])
            chan_rows.append(np.asarray(KIND_CHANNELS[kind])[col])
            y_rows.append(v[msg, col])
            r += n
        self.stamp = _cat(stamp_rows, np.int64)
        self.channel = _cat(chan_rows, np.int64)
        self.y_raw = _cat(y_rows, np.float64)
        self.state_dependent = inst.air_pos is not None or any(inst.delay.get(k, 0.0)
                                                               for k in kept)
        self.latitude = inst.latitude
        self.earth = math.isfinite(inst.latitude)
        self.psi = held_heading(seg.psi, self.t_imu) if self.earth else None
        """With the Earth's rotation: the heading (rad) at each IMU sample, the filter's:
        the last attitude message's at or before it, north (0) when none or unmeasured."""

    @property
    def n_rows(self) -> int:
        return int(self.stamp.size)

    def inputs_at(self, U: np.ndarray) -> np.ndarray:
        """The IMU at the measurement stamps (M, 6) from the inputs the simulation used
        (U (N, 6): the samples less the Earth's rotation, oem_sim.simulate)."""
        if not self.earth or not self.stamps.size:
            return self.imu_at
        return np.column_stack([np.interp(self.stamps, self.t_imu, U[:, i])
                                for i in range(N_INPUT)])

    def measurements(self, Xm: np.ndarray, errors: np.ndarray,
                     imu_at: np.ndarray | None = None) -> np.ndarray:
        """The rows' measurements with the state-dependent corrections at the simulated
        states Xm (M, 6) and the errors (21,) (the raw values when there are none);
        imu_at: the IMU at the stamps as the simulation used it (:meth:`inputs_at`;
        None: the samples as given)."""
        if not self.state_dependent:
            return self.y_raw
        imu_at = self.imu_at if imu_at is None else imu_at
        inst = self.inst
        z = np.concatenate([np.zeros(N_STATE), errors])
        gain = output_gain(z)
        bias = errors[_BIAS_Y : _BIAS_Y + len(gain)]
        gyro_scale = errors[N_INPUT + 3 : 2 * N_INPUT]
        omega_all = ((imu_at[:, _GYRO] - errors[3:6]) / (1.0 + gyro_scale)
                     if inst.air_pos is not None else None)
        y = self.y_raw.copy()
        for kind, kd in self.kinds.items():
            v = kd.y
            if inst.air_pos is not None and kind == "air_data":
                v = self._air_at_imu(v, Xm[kd.stamp], omega_all[kd.stamp], gain, bias)
            elif inst.air_pos is not None and kind == "altitude":
                v = v - errors[STATIC_ALPHA0 - _E] * self._static_shift(
                    Xm[kd.stamp], omega_all[kd.stamp])[:, None]
            d = inst.delay.get(kind, 0.0)
            if d:
                v = v + d * self._rates(kind, kd, Xm, errors, gain, imu_at)
            y[kd.rows] = v[kd.msg, kd.col]
        return y

    def _air_at_imu(self, v: np.ndarray, X: np.ndarray, omega: np.ndarray, gain: np.ndarray,
                    bias: np.ndarray) -> np.ndarray:
        """The filter's _air_data_at_imu for many messages: the unmeasured channels from
        the simulated state, the output errors off before the move and on after it."""
        r = self.inst.air_pos
        ch = list(KIND_CHANNELS["air_data"])
        g, b = gain[ch], bias[ch]
        at_sensor = air_data_moved(air_data_from_air_velocity(X[:, 0:3]), omega, r)
        measured = np.isfinite(v)
        at_sensor = np.where(measured, (np.where(measured, v, 0.0) - b) / g, at_sensor)
        moved = air_data_moved(at_sensor, omega, -r)
        return np.where(measured, g * moved + b, v)

    def _static_shift(self, X: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """(alpha at the sensor - alpha at the IMU) V^2 / (2 g0): the filter's
        _altitude_at_imu, which takes static_alpha times this off the altitude."""
        at_imu = air_data_from_air_velocity(X[:, 0:3])
        at_sensor = air_data_moved(at_imu, omega, self.inst.air_pos)
        return (at_sensor[:, 1] - at_imu[:, 1]) * at_imu[:, 0] ** 2 / (2.0 * G_STATIC)

    def _rates(self, kind: str, kd: _Kind, Xm: np.ndarray, errors: np.ndarray,
               gain: np.ndarray, imu_at: np.ndarray) -> np.ndarray:
        """d(measured)/dt of the kind's channels at its stamps (the filter's _on_time:
        gain * output_rates at the state with the IMU at the stamp corrected), the outputs'
        rates as a central difference along eq. 19 (vectorized)."""
        ch = list(KIND_CHANNELS[kind])
        b, s = errors[:N_INPUT], errors[N_INPUT : 2 * N_INPUT]
        X = Xm[kd.stamp]
        a = (imu_at[kd.stamp] - b) / (1.0 + s)
        step = RATE_STEP * state_derivative_batch(X, a, self.inst.g)
        rates = (_outputs_batch(X + step) - _outputs_batch(X - step)) / (2.0 * RATE_STEP)
        return (gain * rates)[:, ch]

    def correction_jacobian(self, Xm: np.ndarray, errors: np.ndarray, y: np.ndarray,
                            imu_at: np.ndarray | None = None
                            ) -> tuple[np.ndarray, np.ndarray]:
        """d(rows' corrected measurements)/d(state at their stamps) (R, 6) and
        /d(errors) (R, 21), forward differences from y = measurements(Xm, errors,
        imu_at)."""
        Dx = np.zeros((self.n_rows, N_STATE))
        De = np.zeros((self.n_rows, N_ERROR))
        for i in range(N_STATE):
            Xp = Xm.copy()
            Xp[:, i] += STATE_STEP[i]
            Dx[:, i] = (self.measurements(Xp, errors, imu_at) - y) / STATE_STEP[i]
        for i in range(N_ERROR):
            ep = errors.copy()
            ep[i] += ERROR_STEP[i]
            De[:, i] = (self.measurements(Xm, ep, imu_at) - y) / ERROR_STEP[i]
        return Dx, De

    def groups(self) -> list[list[str]]:
        """Kinds whose stamps are the same: their residuals are correlated with each other
        in the coloured-residual bound (different stamps: taken as uncorrelated)."""
        out: list[list[str]] = []
        for kind, kd in self.kinds.items():
            for grp in out:
                other = self.kinds[grp[0]]
                if other.stamp.size == kd.stamp.size and np.array_equal(other.stamp, kd.stamp):
                    grp.append(kind)
                    break
            else:
                out.append([kind])
        return out
