"""Aircraft kinematic model of the paper (eqs. 19-23) with the contract's instrument errors.

State x = (u, v, w, theta, phi, h): FRD body velocity (m/s), pitch, roll (rad),
altitude (m, up).  Inputs: the IMU's FRD specific force (ax, ay, az; m/s^2) and
body rates (p, q, r; rad/s).  Augmented state z = [x; b1; b2] with
b1 = 6 input biases + 6 input scale factors and b2 = 6 output biases and the
2 vane scale factors (names.AUG_NAMES).  Error model: measured = (1 + scale) * true
+ bias + noise (inputs, and the vanes alpha and beta) and measured = true + bias +
noise (the other outputs).

Singularities (documented in docs/model.md): cos(theta) is kept at least
COS_THETA_MIN in magnitude in the roll kinematics, and the airspeed used in
V, alpha, beta and their Jacobians is kept at least V_MIN, so the model never
produces NaN; near those points the estimate degrades and the filter's
innovation gate and guards report it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .. import jit
from ..names import (
    CH_ALPHA,
    CH_BETA,
    CH_H,
    CH_PHI,
    CH_THETA,
    CH_V,
    G_STATIC,
    N_AUG,
    N_INPUT,
    N_OUTPUT,
    N_STATE,
    OUTPUT_BIAS0,
    STATIC_ALPHA0,
    VANE_SCALE0,
)
from . import _jit

COS_THETA_MIN = 1e-3
"""Smallest |cos(theta)| used in the Euler-rate kinematics (theta within ~0.06 deg of 90)."""
V_MIN = 0.5
"""Smallest airspeed (m/s) used in the output functions and their Jacobians."""

_I_U, _I_V, _I_W, _I_TH, _I_PH, _I_H = range(6)


_BIAS_H = OUTPUT_BIAS0  # index of bias_h in z
ALTITUDE_SCALE_TIME = 20.0
"""s: with ``altitude_scale_sigma`` s, bias_h walks at a variance rate
(s * dh/dt)^2 * ALTITUDE_SCALE_TIME, so over a climb of up to this long its one-sigma
change covers s times the height climbed (a pressure altitude's scale error)."""


def climb_rate(x: np.ndarray) -> float:
    """dh/dt (m/s, up) of state x (eq. 19's last row)."""
    u, v, w, th, ph = np.asarray(x[:5], float).tolist()
    ct = math.cos(th)
    return u * math.sin(th) - v * math.sin(ph) * ct - w * math.cos(ph) * ct


def _safe_cos(c: float) -> float:
    if abs(c) >= COS_THETA_MIN:
        return c
    return COS_THETA_MIN if c >= 0.0 else -COS_THETA_MIN


def state_derivative(x: np.ndarray, imu_true: np.ndarray, g: float) -> np.ndarray:
    """Eq. 19: dx/dt for state x (6,) and true FRD inputs (ax, ay, az, p, q, r)."""
    return np.array(_deriv_scalar(x[0], x[1], x[2], x[3], x[4], tuple(imu_true), g))


def state_derivative_batch(x: np.ndarray, imu_true: np.ndarray, g: float) -> np.ndarray:
    """Vectorized eq. 19 for arrays x (N, 6) and imu_true (N, 6) (for the simulator)."""
    u, v, w, th, ph = (x[:, i] for i in range(5))
    ax, ay, az, p, q, r = (imu_true[:, i] for i in range(6))
    sth, cth = np.sin(th), np.cos(th)
    sph, cph = np.sin(ph), np.cos(ph)
    cth_safe = np.where(np.abs(cth) >= COS_THETA_MIN, cth, np.copysign(COS_THETA_MIN, cth))
    tth = sth / cth_safe
    return np.stack(
        [
            r * v - q * w - g * sth + ax,
            -r * u + p * w + g * cth * sph + ay,
            q * u - p * v + g * cth * cph + az,
            q * cph - r * sph,
            p + (q * sph + r * cph) * tth,
            u * sth - v * sph * cth - w * cph * cth,
        ],
        axis=1,
    )


def state_jacobians(x: np.ndarray, imu_true: np.ndarray, g: float) -> tuple[np.ndarray, np.ndarray]:
    """Analytic Jacobians of eq. 19: (df/dx (6,6), df/d(imu_true) (6,6))."""
    u, v, w, th, ph = x[0], x[1], x[2], x[3], x[4]
    p, q, r = imu_true[3], imu_true[4], imu_true[5]
    sth, cth = math.sin(th), math.cos(th)
    sph, cph = math.sin(ph), math.cos(ph)
    cs = _safe_cos(cth)
    tth = sth / cs
    qs_rc = q * sph + r * cph
    F = np.array(
        [
            [0.0, r, -q, -g * cth, 0.0, 0.0],
            [-r, 0.0, p, -g * sth * sph, g * cth * cph, 0.0],
            [q, -p, 0.0, -g * sth * cph, -g * cth * sph, 0.0],
            [0.0, 0.0, 0.0, 0.0, -q * sph - r * cph, 0.0],
            [0.0, 0.0, 0.0, qs_rc / (cs * cs), (q * cph - r * sph) * tth, 0.0],
            [sth, -sph * cth, -cph * cth, u * cth + v * sph * sth + w * cph * sth,
             -v * cph * cth + w * sph * cth, 0.0],
        ]
    )
    Fa = np.array(
        [
            [1.0, 0.0, 0.0, 0.0, -w, v],
            [0.0, 1.0, 0.0, w, 0.0, -u],
            [0.0, 0.0, 1.0, -v, u, 0.0],
            [0.0, 0.0, 0.0, 0.0, cph, -sph],
            [0.0, 0.0, 0.0, 1.0, sph * tth, cph * tth],
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ]
    )
    return F, Fa


def rk4_step(x: np.ndarray, imu_true: np.ndarray, g: float, dt: float) -> np.ndarray:
    """One RK4 step of eq. 19 with the inputs held over dt."""
    k1 = state_derivative(x, imu_true, g)
    k2 = state_derivative(x + 0.5 * dt * k1, imu_true, g)
    k3 = state_derivative(x + 0.5 * dt * k2, imu_true, g)
    k4 = state_derivative(x + dt * k3, imu_true, g)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def corrected_imu(imu_meas: np.ndarray, bias: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Invert the input error model: true = (measured - bias) / (1 + scale)."""
    return (imu_meas - bias) / (1.0 + scale)


def _deriv_scalar(
    u: float, v: float, w: float, th: float, ph: float, a: tuple, g: float
) -> tuple[float, ...]:
    ax, ay, az, p, q, r = a
    sth, cth = math.sin(th), math.cos(th)
    sph, cph = math.sin(ph), math.cos(ph)
    tth = sth / _safe_cos(cth)
    return (
        r * v - q * w - g * sth + ax,
        -r * u + p * w + g * cth * sph + ay,
        q * u - p * v + g * cth * cph + az,
        q * cph - r * sph,
        p + (q * sph + r * cph) * tth,
        u * sth - v * sph * cth - w * cph * cth,
    )


def _rk4_scalar(x: np.ndarray, a: np.ndarray, g: float, dt: float) -> tuple[list, np.ndarray]:
    """RK4 of eq. 19 in Python floats (fast for one state); returns (x_next, x at dt/2 Euler)."""
    x0 = x.tolist()
    at = tuple(a.tolist())
    h2 = 0.5 * dt
    k1 = _deriv_scalar(*x0[:5], at, g)
    xm = [x0[i] + h2 * k1[i] for i in range(6)]
    k2 = _deriv_scalar(*xm[:5], at, g)
    k3 = _deriv_scalar(*[x0[i] + h2 * k2[i] for i in range(5)], at, g)
    k4 = _deriv_scalar(*[x0[i] + dt * k3[i] for i in range(5)], at, g)
    d6 = dt / 6.0
    xn = [x0[i] + d6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in range(6)]
    return xn, np.array(xm)


class AircraftModel:
    """Discrete process model of the augmented state (generic ProcessModel protocol).

    propagate(z, u_meas, dt) returns z_next (RK4 on x, b constant), the
    transition A = [[Phi, G], [0, I]], the noise input matrix Gamma and the
    noise variances q.  Phi, G and Gamma use the Jacobians at the RK4 midpoint,
    which makes them accurate to second order in dt (eqs. 22, 1-3).

    Noise columns of Gamma: 6 IMU white noises (per-sample sigma, the
    `noise.<k>` parameters), then the model-error noises on the state
    derivative whose density is nonzero (`process_noise.<s>`), then the
    random walks of the instrument errors whose density is nonzero
    (`random_walk.<error>`).
    """

    def __init__(
        self,
        g: float,
        input_noise: np.ndarray,
        process_noise: np.ndarray | None = None,
        error_random_walk: np.ndarray | None = None,
        altitude_scale_sigma: float = 0.0,
    ) -> None:
        self.g = float(g)
        self.use_jit = jit.enabled()
        self.altitude_scale_sigma = float(altitude_scale_sigma)
        self.set_noise(input_noise, process_noise, error_random_walk)

    def set_altitude_scale_sigma(self, sigma: float) -> None:
        """The altitude's scale-error allowance (1, one sigma; 0 = none), see set_noise."""
        self.altitude_scale_sigma = float(sigma)
        self.set_noise(*self._noise_args)

    def set_noise(
        self,
        input_noise: np.ndarray,
        process_noise: np.ndarray | None = None,
        error_random_walk: np.ndarray | None = None,
    ) -> None:
        """Set the noise levels (one sigma; densities per sqrt(Hz) for model noise and walks).

        With an altitude scale-error allowance s (``altitude_scale_sigma``), bias_h also
        walks, at a variance rate (s * dh/dt)^2 * ALTITUDE_SCALE_TIME set at every step from
        the climb rate of the state being propagated (:meth:`_altitude_walk`).
        """
        self._noise_args = (input_noise, process_noise, error_random_walk)
        self.input_var = np.asarray(input_noise, float) ** 2
        pn = np.zeros(N_STATE) if process_noise is None else np.asarray(process_noise, float)
        rw = np.zeros(N_AUG - N_STATE) if error_random_walk is None else np.asarray(
            error_random_walk, float
        )
        self._pn_idx = np.flatnonzero(pn > 0.0)
        self._pn_var = pn[self._pn_idx] ** 2
        walks = rw > 0.0
        if self.altitude_scale_sigma > 0.0:
            walks[_BIAS_H - N_STATE] = True
        self._rw_idx = np.flatnonzero(walks) + N_STATE
        self._rw_base_var = rw[self._rw_idx - N_STATE] ** 2
        self._rw_var = self._rw_base_var.copy()
        self._alt_slot = (int(np.searchsorted(self._rw_idx, _BIAS_H))
                          if self.altitude_scale_sigma > 0.0 else -1)
        self.n_noise = N_INPUT + self._pn_idx.size + self._rw_idx.size

    def _altitude_walk(self, z: np.ndarray) -> None:
        """bias_h's walk for a step from z: pressure altitude's error grows with the climb."""
        k = self._alt_slot
        if k >= 0:
            s = self.altitude_scale_sigma * climb_rate(z)
            self._rw_var[k] = self._rw_base_var[k] + s * s * ALTITUDE_SCALE_TIME

    def propagate_covariance(self, z: np.ndarray, P: np.ndarray, u: np.ndarray, dt: float,
                             fixed: np.ndarray, fixed_value: np.ndarray,
                             t: float | None = None, reference: Any = None) -> bool | None:
        """None: this model has no fused time update (the estimator's compiled subclass
        has; the filters then call propagate); ``reference`` (or None) is stepped over dt
        from z."""
        if reference is not None:
            reference.advance(z, u, dt)
        return None

    def linearized_propagate_covariance(self, z: np.ndarray, z_ref: np.ndarray,
                                        P: np.ndarray, u: np.ndarray, dt: float,
                                        fixed: np.ndarray,
                                        fixed_value: np.ndarray) -> bool | None:
        """None: no fused time update linearized about z_ref either."""
        return None

    def propagate(
        self, z: np.ndarray, u_meas: np.ndarray, dt: float, t: float | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Discretize over dt: (z_next, A (24,24), Gamma (24,nw), q (nw,)); time-invariant
        (``t`` unused)."""
        if self.use_jit:
            self._altitude_walk(z)  # (propagate_numpy sets it itself)
            return _jit.propagate_kernel(
                z, np.asarray(u_meas, float), float(dt), self.g, self.input_var,
                self._pn_idx, self._pn_var, self._rw_idx, self._rw_var,
            )
        return self.propagate_numpy(z, u_meas, dt)

    def propagate_numpy(
        self, z: np.ndarray, u_meas: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The pure-numpy propagate (reference for the compiled kernel)."""
        self._altitude_walk(z)
        g = self.g
        x = z[:N_STATE]
        bias = z[N_STATE : N_STATE + N_INPUT]
        scale = z[N_STATE + N_INPUT : N_STATE + 2 * N_INPUT]
        inv1s = 1.0 / (1.0 + scale)
        a = (u_meas - bias) * inv1s
        x_next, x_mid = _rk4_scalar(x, a, g, dt)
        z_next = z.copy()
        z_next[:N_STATE] = x_next

        F, Fa = state_jacobians(x_mid, a, g)
        Fdt = F * dt
        phi_int = np.eye(N_STATE) * dt + Fdt * (0.5 * dt)  # int_0^dt Phi(dt, s) ds to 2nd order
        A = np.eye(N_AUG)
        A[:N_STATE, :N_STATE] += Fdt + 0.5 * (Fdt @ Fdt)
        Ba = phi_int @ Fa  # d x_next / d a
        Bn = Ba * (-inv1s)  # d x_next / d (bias or noise)
        A[:N_STATE, N_STATE : N_STATE + N_INPUT] = Bn
        A[:N_STATE, N_STATE + N_INPUT : N_STATE + 2 * N_INPUT] = Ba * (-a * inv1s)

        Gamma = np.zeros((N_AUG, self.n_noise))
        Gamma[:N_STATE, :N_INPUT] = Bn
        q = np.empty(self.n_noise)
        q[:N_INPUT] = self.input_var
        j = N_INPUT
        if self._pn_idx.size:
            half = np.eye(N_STATE) + 0.5 * Fdt
            Gamma[:N_STATE, j : j + self._pn_idx.size] = half[:, self._pn_idx]
            q[j : j + self._pn_idx.size] = self._pn_var * dt
            j += self._pn_idx.size
        if self._rw_idx.size:
            Gamma[self._rw_idx, j + np.arange(self._rw_idx.size)] = 1.0
            q[j:] = self._rw_var * dt
        return z_next, A, Gamma, q

    def measured_output_rates(self, z: np.ndarray, imu_meas: np.ndarray) -> np.ndarray:
        """d/dt of the six measured outputs (6,), OUTPUT_NAMES order, units of the output
        per s, at estimate z with the measured IMU sample imu_meas (FRD m/s^2, rad/s): the
        IMU corrected by z's errors, eq. 21 along eq. 19, times the output gain (the
        delays' first-order shift and the health's time-shift test). Compiled when the
        model is (models/_jit.py); the numpy reference is :func:`measured_output_rates`."""
        if self.use_jit:
            return _jit.measured_output_rates_kernel(z, imu_meas, self.g, N_INPUT, VANE_SCALE0)
        return measured_output_rates(z, imu_meas, self.g)


_ANGLE_CHANNEL_LIST = (False, False, True, True, True, True)
VANE_CHANNELS = (CH_ALPHA, CH_BETA)
"""Output channels with a scale factor (the vanes), in the order of VANE_SCALE_NAMES."""


def outputs(x: np.ndarray) -> np.ndarray:
    """Eq. 21 without errors: (h, V, alpha, beta, theta, phi) of state x (6,)."""
    u, v, w = x[0], x[1], x[2]
    V = max(math.sqrt(u * u + v * v + w * w), V_MIN)
    return np.array(
        [x[5], V, math.atan2(w, u), math.asin(max(-1.0, min(1.0, v / V))), x[3], x[4]]
    )


def output_jacobian(x: np.ndarray) -> np.ndarray:
    """d outputs / d x (6, 6), analytic."""
    u, v, w = x[0], x[1], x[2]
    V2 = max(u * u + v * v + w * w, V_MIN * V_MIN)
    V = math.sqrt(V2)
    uw2 = max(u * u + w * w, V_MIN * V_MIN * 1e-4)
    uw = math.sqrt(uw2)
    Hx = np.zeros((N_OUTPUT, N_STATE))
    Hx[CH_H, 5] = 1.0
    Hx[CH_V, 0:3] = (u / V, v / V, w / V)
    Hx[CH_ALPHA, 0] = -w / uw2
    Hx[CH_ALPHA, 2] = u / uw2
    Hx[CH_BETA, 0] = -u * v / (V2 * uw)
    Hx[CH_BETA, 1] = uw / V2
    Hx[CH_BETA, 2] = -w * v / (V2 * uw)
    Hx[CH_THETA, 3] = 1.0
    Hx[CH_PHI, 4] = 1.0
    return Hx


def output_rates(x: np.ndarray, imu_true: np.ndarray, g: float) -> np.ndarray:
    """d/dt of the six outputs (h, V, alpha, beta, theta, phi) (eq. 21) along eq. 19, at
    state x (6,) with true FRD inputs imu_true (6,): output_jacobian(x) @ dx/dt."""
    return output_jacobian(x) @ state_derivative(x, imu_true, g)


def air_velocity_from_air_data(air: np.ndarray) -> np.ndarray:
    """Air-relative body velocity (u, v, w) (FRD, m/s) of air data (V, alpha, beta) (..., 3)."""
    air = np.asarray(air, float)
    V, a, b = air[..., 0], air[..., 1], air[..., 2]
    cb = np.cos(b)
    return np.stack([V * np.cos(a) * cb, V * np.sin(b), V * np.sin(a) * cb], axis=-1)


def air_data_from_air_velocity(vel: np.ndarray) -> np.ndarray:
    """(V, alpha, beta) (..., 3) of an air-relative body velocity (u, v, w) (FRD, m/s)."""
    vel = np.asarray(vel, float)
    V = np.maximum(np.linalg.norm(vel, axis=-1), V_MIN)
    return np.stack([V, np.arctan2(vel[..., 2], vel[..., 0]),
                     np.arcsin(np.clip(vel[..., 1] / V, -1.0, 1.0))], axis=-1)


def air_data_moved(air: np.ndarray, omega: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Air data (V, alpha, beta) (..., 3) seen at a point `offset` (FRD, m) away on the
    rigid body turning at `omega` (p, q, r; FRD, rad/s): the velocity gains omega x offset.

    With the air-data sensor at r from the IMU (the point whose velocity the model's
    u, v, w are): sensor = air_data_moved(at_imu, omega, r) and, exactly,
    at_imu = air_data_moved(sensor, omega, -r) (the kinematic position correction).
    """
    vel = air_velocity_from_air_data(air)
    return air_data_from_air_velocity(vel + np.cross(np.asarray(omega, float),
                                                     np.asarray(offset, float)))


def output_gain(z: np.ndarray) -> np.ndarray:
    """d measured / d true of each output (6,) at z: 1 + the vane scale factors for alpha and
    beta, 1 for the others (the output error model's scale)."""
    gain = np.ones(N_OUTPUT)
    gain[list(VANE_CHANNELS)] += z[VANE_SCALE0 : VANE_SCALE0 + len(VANE_CHANNELS)]
    return gain


def measured_output_rates(z: np.ndarray, imu_meas: np.ndarray, g: float) -> np.ndarray:
    """AircraftModel.measured_output_rates in numpy: output_gain(z) * output_rates at the
    IMU sample corrected by z's biases and scale factors."""
    b, s = N_STATE, N_STATE + N_INPUT
    imu_true = corrected_imu(imu_meas, z[b:s], z[s : s + N_INPUT])
    return output_gain(z) * output_rates(z[:N_STATE], imu_true, g)


def static_error(x: np.ndarray, c: float) -> float:
    """The static source's altitude error (m) at state x with coefficient c = static_alpha:
    c * alpha * V^2 / (2 G_STATIC)."""
    y = outputs(x)
    return c * y[CH_ALPHA] * y[CH_V] ** 2 / (2.0 * G_STATIC)


def output_offset(z: np.ndarray) -> np.ndarray:
    """What the output error model adds to gain * true (6,) at z: the biases, and for h the
    static source's error at z's state."""
    off = np.array(z[OUTPUT_BIAS0 : OUTPUT_BIAS0 + N_OUTPUT], dtype=float)
    off[CH_H] += static_error(z[:N_STATE], z[STATIC_ALPHA0])
    return off


def true_outputs(y: np.ndarray, channels: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Invert the output error model with the errors of z: (y - offset) / gain per channel."""
    return (np.asarray(y, float) - output_offset(z)[channels]) / output_gain(z)[channels]


def measured_outputs(y_true: np.ndarray, channels: np.ndarray, z: np.ndarray) -> np.ndarray:
    """The output error model without noise: gain * y_true + offset per channel, errors of z."""
    return output_gain(z)[channels] * np.asarray(y_true, float) + output_offset(z)[channels]


class AircraftOutputs:
    """Measurement model of the six outputs with their biases (generic MeasurementModel)."""

    def __init__(self) -> None:
        self.use_jit = jit.enabled()

    def predict(self, z: np.ndarray, channels: np.ndarray,
                t: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(y_pred (m,), H (m, 26)) for channel indices into OUTPUT_NAMES (time-invariant:
        ``t`` unused)."""
        if self.use_jit:
            return _jit.outputs_kernel(z, np.asarray(channels, np.int64), OUTPUT_BIAS0,
                                       VANE_SCALE0, STATIC_ALPHA0)
        return self.predict_numpy(z, channels)

    def predict_numpy(self, z: np.ndarray, channels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pure-numpy predict (reference for the compiled kernel)."""
        x = z[:N_STATE]
        y_true = outputs(x)
        gain = output_gain(z)
        y_all = gain * y_true + output_offset(z)
        Hx = output_jacobian(x)
        H_all = np.zeros((N_OUTPUT, N_AUG))
        H_all[:, :N_STATE] = gain[:, None] * Hx
        H_all[:, OUTPUT_BIAS0 : OUTPUT_BIAS0 + N_OUTPUT] = np.eye(N_OUTPUT)
        for k, ch in enumerate(VANE_CHANNELS):
            H_all[ch, VANE_SCALE0 + k] = y_true[ch]
        # h's static source error c alpha V^2 / (2 g): its state and coefficient columns
        c, alpha, V = z[STATIC_ALPHA0], y_true[CH_ALPHA], y_true[CH_V]
        k2g = 1.0 / (2.0 * G_STATIC)
        H_all[CH_H, :N_STATE] += c * k2g * (V * V * Hx[CH_ALPHA] + 2.0 * alpha * V * Hx[CH_V])
        H_all[CH_H, STATIC_ALPHA0] = alpha * V * V * k2g
        return y_all[channels], H_all[channels]

    def innovation(self, z: np.ndarray, y: np.ndarray, channels: np.ndarray,
                   t: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(residual(y, predict(z)), H), z untouched (the estimator's subclass does it in
        one compiled call)."""
        y_pred, H = self.predict(z.copy(), channels)
        return self.residual(y, np.asarray(y_pred, float), channels), H

    def innovation_update(self, z: np.ndarray, P: np.ndarray, y: np.ndarray,
                          channels: np.ndarray, R: np.ndarray, gate: float,
                          fixed: np.ndarray, fixed_value: np.ndarray,
                          t: float | None = None) -> tuple[Any, ...] | None:
        """None: the plain model has no compiled innovation to fuse with a filter's update
        (the estimator's compiled subclass has)."""
        return None

    def residual(self, y: np.ndarray, y_pred: np.ndarray, channels: np.ndarray) -> np.ndarray:
        """y - y_pred with the angle channels wrapped to (-pi, pi]."""
        d = np.asarray(y, float) - y_pred
        for k, ch in enumerate(channels.tolist()):
            if _ANGLE_CHANNEL_LIST[ch]:
                e = float(d[k])
                if e > math.pi or e <= -math.pi:
                    d[k] = e - 2.0 * math.pi * math.ceil((e - math.pi) / (2.0 * math.pi))
        return d
