"""Flight simulator: a maneuvering flight with known instrument errors, written as a bag.

The true flight integrates the paper's kinematics (eq. 19, ``models.aircraft.
state_derivative``) plus the heading, psi_dot = (q sin phi + r cos phi) / cos theta,
with RK4 at a fine internal step (default 400 Hz). The true inputs (FRD specific
force and body rates) come from a simple "autopilot" closed on the state, which
flies a smooth maneuver program (trim, elevator 3-2-1-1, aileron and rudder
doublets, banked turns both ways, pull-up / push-over, speed change):

- lift: az = -k_L V^2 (alpha - alpha0), so the load factor follows alpha;
- q makes w track an alpha command (the load factor needed for the flight path,
  plus the 3-2-1-1); r makes v track a sideslip command (0, or the rudder
  doublet), so turns are coordinated; p makes phi track a bank command;
- side force ay = k_Y V^2 beta; ax (thrust - drag, soft-limited) tracks airspeed.

Sensors are sampled at their own rates (stamps exact multiples of the period
from t0), corrupted with the contract's error model in FRD axes, converted to
REP-103 messages at the edge (frames.frd_to_flu, frames.quat_enu_flu_from_euler)
and written with rosbags. The truth (``truth.json``, ``truth.csv``) is written
into the bag folder. Pure numpy + rosbags, no rclpy.

Wind (``--wind N,E,D``, constant): the state u, v, w is the ground-relative body
velocity (what eq. 19 integrates, h_dot from it); air data and the autopilot use
the air-relative velocity (u, v, w) - C_bn wind_ned.

Air-data sensor position (``--air-data-position X,Y,Z``, body FLU, m from the IMU): the
IMU is at the point whose motion eq. 19 integrates; the air data are those of the
sensor's velocity, (u, v, w) + omega x r (the estimator's ``air_data_position.*``).
"""

from __future__ import annotations

import argparse
import csv
import difflib
import io
import json
import math
import shutil
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.frames import (
    dcm_from_euler,
    flu_to_frd,
    frd_to_flu,
    quat_enu_flu_from_euler,
    wrap_angle,
)
from ..core.models.aircraft import (
    ALTITUDE_SCALE_TIME,
    air_data_from_air_velocity,
    air_data_moved,
    state_derivative,
    state_derivative_batch,
)
from ..core.models.atmosphere import pressure_altitude_from_height
from ..core.names import ERROR_NAMES, INPUT_NAMES, OUTPUT_NAMES, STATE_NAMES
from ..ros import bagio
from ..text import one_line

DEG = math.pi / 180.0
G0 = 9.80665
DEFAULT_T0 = 1_700_000_000.0
DEFAULT_DURATION = 180.0
DEFAULT_SEED = 1
DEFAULT_INTERNAL_RATE = 400.0
DISTURBANCE_NAMES = STATE_NAMES
"""States that an unmodelled disturbance (``SimConfig.disturbance``) can drive."""
DELAY_KINDS = ("air_data", "altitude", "attitude")
"""Sensors that can be delayed (``SimConfig.delays``)."""
MAX_DELAY = 1.0  # s
MAX_AIR_DATA_POSITION = 100.0  # m, each component


def _delay_ok(kind: str, delay: float) -> bool:
    return kind in DELAY_KINDS and math.isfinite(delay) and 0.0 <= delay <= MAX_DELAY

DEFAULT_RATES: dict[str, float] = {
    "imu": 200.0, "air_data": 50.0, "attitude": 50.0, "altitude": 25.0,
}  # fmt: skip
"""Sample rate (Hz) of each input kind (bagio.INPUT_TOPICS)."""

ERROR_SIGMA: dict[str, float] = {
    **{f"bias_{k}": 0.1 for k in ("ax", "ay", "az")},
    **{f"bias_{k}": 0.003 for k in ("p", "q", "r")},
    **{f"scale_{k}": 0.02 for k in INPUT_NAMES},
    "bias_h": 10.0,
    "bias_V": 1.5,
    "bias_alpha": 0.01,
    "bias_beta": 0.01,
    "bias_theta": 0.01,
    "bias_phi": 0.01,
}
"""One sigma of the random draw of every instrument error (SI, FRD)."""

NOISE_NAMES: tuple[str, ...] = INPUT_NAMES + OUTPUT_NAMES
NOISE_SIGMA: dict[str, float] = {
    "ax": 0.02, "ay": 0.02, "az": 0.02,
    "p": 0.001, "q": 0.001, "r": 0.001,
    "h": 0.5, "V": 0.2, "alpha": 0.002, "beta": 0.002, "theta": 0.002, "phi": 0.002,
}  # fmt: skip
"""Default one-sigma white noise per sample (SI, FRD)."""

OUTLIER_RANGE: dict[str, tuple[float, float]] = {
    "V": (15.0, 40.0),
    "alpha": (0.15, 0.4),
    "beta": (0.15, 0.4),
    "h": (100.0, 300.0),
}
"""Magnitude range of a gross error (uniform, random sign)."""

TRUTH_COLUMNS: tuple[str, ...] = (
    "t", "u", "v", "w", "theta", "phi", "h", "psi", "V", "alpha", "beta",
    "ax", "ay", "az", "p", "q", "r",
)  # fmt: skip
UNITS: dict[str, str] = {
    "t": "s since t0", "u": "m/s", "v": "m/s", "w": "m/s", "theta": "rad", "phi": "rad",
    "h": "m", "psi": "rad", "V": "m/s", "alpha": "rad", "beta": "rad",
    "ax": "m/s^2", "ay": "m/s^2", "az": "m/s^2", "p": "rad/s", "q": "rad/s", "r": "rad/s",
    "t0": "s (UNIX epoch)", "duration": "s", "wind": "m/s NED",
    "air_data_position": "m, body FLU, from the IMU",
    "delays": "s",
    "altitude_scale": "1",
    "isa_deviation": "K",
    "altitude_walk": "1 (bias_h walks; errors.bias_h is its value at the first sample)",
    "errors": "bias_a*: m/s^2, bias_p/q/r: rad/s, scale_*: 1, bias_h: m, bias_V: m/s, "
    "bias_alpha/beta/theta/phi: rad",
    "noise": "one sigma per sample, SI (m/s^2, rad/s, m, m/s, rad)",
    "rates": "Hz",
}  # fmt: skip


class SimError(ValueError):
    """Bad simulator input (options, errors file); the message is one line."""


# ---------------------------------------------------------------------------
# Airframe and autopilot parameters
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Airframe:
    """Point-mass lift/side-force model and the autopilot gains (SI, rad)."""

    v_trim: float = 60.0
    h_trim: float = 1000.0
    alpha_trim: float = 3.0 * DEG
    alpha0: float = -2.0 * DEG
    k_side: float = -0.004  # ay = k_side V^2 beta (1/m)
    ax_limit: float = 3.0  # |ax| soft limit (m/s^2)
    k_w: float = 5.0  # 1/s, w -> alpha command
    k_v: float = 4.0  # 1/s, v -> sideslip command
    k_phi: float = 2.0  # 1/s, bank
    k_speed: float = 0.3  # 1/s, airspeed
    k_gamma: float = 0.8  # 1/s, flight path
    k_h: float = 0.004  # rad/m, altitude hold
    gamma_hold_max: float = 4.0 * DEG
    cos_phi_min: float = 0.5

    def k_lift(self, g: float) -> float:
        """k_L (1/m) of az = -k_L V^2 (alpha - alpha0): n = 1 at v_trim, alpha_trim."""
        return g / (self.v_trim**2 * (self.alpha_trim - self.alpha0))


# ---------------------------------------------------------------------------
# Maneuver program: smooth commands built from minimum-jerk (quintic) ramps
# ---------------------------------------------------------------------------

CHANNELS: tuple[str, ...] = ("phi", "dalpha", "beta", "gamma", "V", "hold")
"""Command channels: bank (rad), alpha perturbation (rad), sideslip (rad),
flight-path program (rad), airspeed (m/s), altitude-hold weight (0..1)."""


@dataclass
class Program:
    """Commands as base value + sum of ramps (t_start, T, delta) per channel.

    A ramp is the minimum-jerk quintic S(s) = 10 s^3 - 15 s^4 + 6 s^5, s = (t - t_start) / T:
    value, rate and acceleration are continuous, so the inputs (which use the rates)
    are continuously differentiable. Peak rate 1.875 delta / T.
    """

    base: dict[str, float]
    ramps: dict[str, list[tuple[float, float, float]]] = field(default_factory=dict)
    segments: list[tuple[str, float, float]] = field(default_factory=list)

    def ramp(self, channel: str, t_start: float, T: float, delta: float) -> None:
        """Add a smooth change of ``delta`` over [t_start, t_start + T]."""
        self.ramps.setdefault(channel, []).append((t_start, T, delta))

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """Values and time derivatives, shape (len(t), 2 * len(CHANNELS)): v0, d0, v1, d1, ..."""
        t = np.asarray(t, dtype=float)
        out = np.zeros((t.size, 2 * len(CHANNELS)))
        for i, ch in enumerate(CHANNELS):
            val = np.full(t.size, self.base.get(ch, 0.0))
            der = np.zeros(t.size)
            for t_start, T, delta in self.ramps.get(ch, []):
                s = np.clip((t - t_start) / T, 0.0, 1.0)
                s2 = s * s
                val += delta * s2 * s * (10.0 - 15.0 * s + 6.0 * s2)
                der += (delta / T) * 30.0 * s2 * (1.0 - s) ** 2
            out[:, 2 * i] = val
            out[:, 2 * i + 1] = der
        return out


# Elastic pieces of the program (min, nominal at 180 s), and how often each occurs.
_ELASTIC: dict[str, tuple[float, float]] = {
    "lead": (1.5, 10.0),
    "gap": (1.0, 8.0),
    "turn_hold": (1.5, 16.5),
    "turn_gap": (0.5, 5.0),
    "climb_hold": (0.5, 3.0),
    "dive_hold": (0.5, 2.0),
    "speed_T": (7.0, 12.0),
    "speed_hold": (0.5, 10.0),
    "tail": (0.5, 4.35),
}
_ELASTIC_COUNT = {"gap": 6, "turn_hold": 2, "speed_T": 2}
_SPEED_DV = (8.0, 15.0)  # airspeed step (m/s), scaled along with the elastic times
# Fixed transition times (s): 3-2-1-1, aileron, rudder, roll in/out, pull, push, recover.
_T3211, _T_AIL, _T_RUD, _T_ROLL, _T_PULL, _T_PUSH, _T_REC = 4.55, 4.0, 4.0, 3.5, 2.6, 8.5, 3.0
_FIXED = _T3211 + _T_AIL + _T_RUD + 4 * _T_ROLL + _T_PULL + _T_PUSH + _T_REC
_E_MIN = sum(lo * _ELASTIC_COUNT.get(k, 1) for k, (lo, _) in _ELASTIC.items())
_E_NOM = sum(hi * _ELASTIC_COUNT.get(k, 1) for k, (_, hi) in _ELASTIC.items())
COMPACT_DURATION = _FIXED + _E_MIN
"""Shortest flight (s) that still holds every maneuver (~67.7 s); shorter ones are cut."""
NOMINAL_DURATION = _FIXED + _E_NOM
"""Flight length (s) at which every phase has its nominal length (180 s)."""


def build_program(duration: float = DEFAULT_DURATION, airframe: Airframe | None = None) -> Program:
    """The default maneuver program laid out to fit ``duration`` (s).

    At 180 s (NOMINAL_DURATION) the trim and hold phases have their nominal
    lengths; shorter flights shrink them linearly down to COMPACT_DURATION
    (~67.7 s, every maneuver still complete); shorter still, the compact program
    is cut at ``duration``; longer, the final trim is extended. Transition times
    (and so the rates and load factors) do not change.
    """
    af = airframe or Airframe()
    s = float(np.clip((duration - COMPACT_DURATION) / (_E_NOM - _E_MIN), 0.0, 1.0))
    t3211, ail, rud, roll = _T3211, _T_AIL, _T_RUD, _T_ROLL
    pull, push, rec = _T_PULL, _T_PUSH, _T_REC
    el = dict(_ELASTIC, speed_dV=_SPEED_DV)

    def L(name: str) -> float:
        lo, hi = el[name]
        return lo + s * (hi - lo)

    p = Program(
        base={"phi": 0.0, "dalpha": 0.0, "beta": 0.0, "gamma": 0.0, "V": af.v_trim, "hold": 1.0}
    )
    t = L("lead")

    # Elevator 3-2-1-1 as an alpha-command perturbation, dt = 0.6 s, +-1 deg.
    dt, a, e = 0.6, 1.0 * DEG, 0.35
    t1 = t + e / 2
    switches = [
        (t1, a),
        (t1 + 3 * dt, -2 * a),
        (t1 + 5 * dt, 2 * a),
        (t1 + 6 * dt, -2 * a),
        (t1 + 7 * dt, a),
    ]
    for ts, d in switches:
        p.ramp("dalpha", ts - e / 2, e, d)
    p.segments.append(("elevator 3-2-1-1", t, t + t3211))
    t += t3211 + L("gap")

    # Aileron doublet: bank +12, -12, 0 deg (roll rate doublet, peak 22.5 deg/s).
    b = 12.0 * DEG
    p.ramp("phi", t, 1.0, b)
    p.ramp("phi", t + 1.0, 2.0, -2 * b)
    p.ramp("phi", t + 3.0, 1.0, b)
    p.segments.append(("aileron doublet", t, t + ail))
    t += ail + L("gap")

    # Rudder doublet: sideslip +3, -3, 0 deg.
    bb = 3.0 * DEG
    p.ramp("beta", t, 0.6, bb)
    p.ramp("beta", t + 1.5, 1.0, -2 * bb)
    p.ramp("beta", t + 3.4, 0.6, bb)
    p.segments.append(("rudder doublet", t, t + rud))
    t += rud + L("gap")

    # Banked turns, right then left, 45 deg.
    for sign, name in ((1.0, "turn right 45 deg"), (-1.0, "turn left 45 deg")):
        start = t
        p.ramp("phi", t, roll, sign * 45.0 * DEG)
        t += roll + L("turn_hold")
        p.ramp("phi", t, roll, -sign * 45.0 * DEG)
        t += roll
        p.segments.append((name, start, t))
        t += L("turn_gap") if sign > 0 else L("gap")

    # Pull-up / push-over: flight path 0 -> +12 -> -6 -> 0 deg; altitude hold off.
    start = t
    p.ramp("hold", t - 1.0, 1.0, -1.0)
    p.ramp("gamma", t, pull, 12.0 * DEG)
    t += pull + L("climb_hold")
    p.ramp("gamma", t, push, -18.0 * DEG)
    t += push + L("dive_hold")
    p.ramp("gamma", t, rec, 6.0 * DEG)
    t += rec
    p.ramp("hold", t, 4.0, 1.0)
    p.segments.append(("pull-up / push-over", start, t))
    t += L("gap")

    # Speed change: V_trim -> V_trim - dV -> V_trim.
    start = t
    dV, T = L("speed_dV"), L("speed_T")
    p.ramp("V", t, T, -dV)
    t += T + L("speed_hold")
    p.ramp("V", t, T, dV)
    t += T
    p.segments.append((f"speed change {af.v_trim:g} -> {af.v_trim - dV:.3g} m/s", start, t))
    t += L("gap")
    p.segments.append(("trim", t, max(duration, t)))
    p.segments = [(n, a0, min(a1, duration)) for n, a0, a1 in p.segments if a0 < duration]
    return p


# ---------------------------------------------------------------------------
# The autopilot (true inputs) and the integration
# ---------------------------------------------------------------------------


def _wind_body(psi: float, th: float, ph: float, wn: float, we: float, wd: float) -> tuple:
    """C_bn wind_ned: the NED wind in FRD body axes (the transpose of frames.dcm_from_euler)."""
    cps, sps = math.cos(psi), math.sin(psi)
    cth, sth = math.cos(th), math.sin(th)
    cph, sph = math.cos(ph), math.sin(ph)
    return (
        cth * cps * wn + cth * sps * we - sth * wd,
        (sph * sth * cps - cph * sps) * wn + (sph * sth * sps + cph * cps) * we + sph * cth * wd,
        (cph * sth * cps + sph * sps) * wn + (cph * sth * sps - sph * cps) * we + cph * cth * wd,
    )


class Autopilot:
    """True FRD inputs (ax, ay, az, p, q, r) from the state and the commands."""

    def __init__(self, airframe: Airframe, g: float, wind_ned: Sequence[float]) -> None:
        self.af = airframe
        self.g = g
        self.k_lift = airframe.k_lift(g)
        self.wind = tuple(float(w) for w in wind_ned)
        self.has_wind = any(w != 0.0 for w in self.wind)

    def air_velocity(self, x: Sequence[float]) -> tuple[float, float, float]:
        """Air-relative FRD body velocity of state x = (u, v, w, theta, phi, h, psi)."""
        if not self.has_wind:
            return float(x[0]), float(x[1]), float(x[2])
        wb = _wind_body(x[6], x[3], x[4], *self.wind)
        return x[0] - wb[0], x[1] - wb[1], x[2] - wb[2]

    def inputs(self, x: Sequence[float], c: Sequence[float]) -> tuple[float, ...]:
        """Inputs for state x (7,) and one row of Program.evaluate (command values, rates)."""
        af, g = self.af, self.g
        phi_c, phid_c, dal_c, dald_c, beta_c, betad_c, gam_p, gamd_p, V_c, Vd_c, hold, _ = c
        th, ph, h = x[3], x[4], x[5]
        ua, va, wa = self.air_velocity(x)
        V = math.sqrt(ua * ua + va * va + wa * wa)
        alpha = math.atan2(wa, ua)
        beta = math.asin(max(-1.0, min(1.0, va / V)))
        sth, cth = math.sin(th), math.cos(th)
        sph, cph = math.sin(ph), math.cos(ph)
        tth = sth / cth
        # Aerodynamic specific forces from the current air-relative state.
        az = -self.k_lift * V * V * (alpha - af.alpha0)
        ay = af.k_side * V * V * beta
        # Flight path (ground): sin(gamma) = h_dot / |v_ground|.
        u, v, w = x[0], x[1], x[2]
        hdot = u * sth - v * sph * cth - w * cph * cth
        vg = math.sqrt(u * u + v * v + w * w)
        gam = math.asin(max(-1.0, min(1.0, hdot / vg)))
        gam_hold = af.gamma_hold_max * math.tanh(af.k_h * (af.h_trim - h) / af.gamma_hold_max)
        gam_c = gam_p + hold * gam_hold
        n_c = (math.cos(gam) + V / g * (gamd_p + af.k_gamma * (gam_c - gam))) / max(
            cph, af.cos_phi_min
        )
        n_c = min(max(n_c, 0.4), 2.1)
        alpha_c = af.alpha0 + n_c * g / (self.k_lift * V * V) + dal_c
        # Desired body accelerations (air-relative; same kinematics for constant wind).
        ca = math.cos(alpha_c)
        wd_des = af.k_w * (ua * math.tan(alpha_c) - wa) + ua * dald_c / (ca * ca)
        vd_des = af.k_v * (V * math.sin(beta_c) - va) + V * math.cos(beta_c) * betad_c
        phid_des = phid_c + af.k_phi * (phi_c - ph)
        A = wd_des - g * cth * cph - az  # q u - p v = A
        B = vd_des - g * cth * sph - ay  # -r u + p w = B
        p = (phid_des - tth * (sph * A - cph * B) / ua) / (1.0 + tth * (sph * va + cph * wa) / ua)
        q = (A + p * va) / ua
        r = (p * wa - B) / ua
        Vd_des = Vd_c + af.k_speed * (V_c - V)
        ud_need = (V * Vd_des - va * vd_des - wa * wd_des) / ua
        ax_need = ud_need - (r * va - q * wa - g * sth)
        ax = af.ax_limit * math.tanh(ax_need / af.ax_limit)
        return ax, ay, az, p, q, r


def _deriv7(x: list[float], imu: tuple[float, ...], g: float) -> list[float]:
    """Eq. 19 (models.aircraft.state_derivative) plus psi_dot, on plain floats."""
    xd = state_derivative(x, imu, g).tolist()
    q, r = imu[4], imu[5]
    xd.append((q * math.sin(x[4]) + r * math.cos(x[4])) / math.cos(x[3]))
    return xd


@dataclass
class Trajectory:
    """The true flight on the internal grid: t (N,), x (N, 7), xdot (N, 7), inputs (N, 6)."""

    t: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    inputs: np.ndarray
    dt: float

    def interpolate(self, t: np.ndarray) -> np.ndarray:
        """State at times t: cubic Hermite on the RK4 nodes and derivatives (exact on nodes)."""
        t = np.asarray(t, dtype=float)
        tau = t / self.dt
        i = np.floor(tau + 1e-9).astype(int)
        i = np.clip(i, 0, len(self.t) - 1)
        s = np.clip(tau - i, 0.0, 1.0)
        s = np.where(np.abs(s) < 1e-9, 0.0, s)
        j = np.minimum(i + 1, len(self.t) - 1)
        s2, s3 = s * s, s * s * s
        h00 = (2 * s3 - 3 * s2 + 1)[:, None]
        h10 = (s3 - 2 * s2 + s)[:, None]
        h01 = (-2 * s3 + 3 * s2)[:, None]
        h11 = (s3 - s2)[:, None]
        return (
            h00 * self.x[i]
            + h10 * self.dt * self.xdot[i]
            + h01 * self.x[j]
            + h11 * self.dt * self.xdot[j]
        )


def trim_state(airframe: Airframe, g: float, wind_ned: Sequence[float], psi0: float) -> np.ndarray:
    """Initial state (u, v, w, theta, phi, h, psi): level, wings level, n = 1 at v_trim."""
    af = airframe
    alpha = af.alpha0 + g / (af.k_lift(g) * af.v_trim**2)
    ua, wa = af.v_trim * math.cos(alpha), af.v_trim * math.sin(alpha)
    wb = _wind_body(psi0, alpha, 0.0, *wind_ned)
    return np.array([ua + wb[0], wb[1], wa + wb[2], alpha, 0.0, af.h_trim, psi0])


def integrate(
    program: Program,
    duration: float,
    dt: float,
    g: float = G0,
    wind_ned: Sequence[float] = (0.0, 0.0, 0.0),
    psi0: float = 0.0,
    airframe: Airframe | None = None,
    disturbance: Sequence[float] | None = None,
    rng: np.random.Generator | None = None,
    disturbance_feedback: bool = True,
) -> Trajectory:
    """RK4 of eq. 19 + heading at step dt over [0, duration] with the autopilot's inputs.

    disturbance: white-noise densities (u, v, w, theta, phi, h; per sqrt(Hz)) added to
    the state derivatives and not seen by the IMU: after each RK4 step the state gets
    sqrt(dt) * density * N(0, 1) (Euler-Maruyama), drawn from ``rng``.
    disturbance_feedback: True (closed loop): the autopilot flies the disturbed
    aircraft and corrects the disturbance, so the IMU's inputs depend on it. False
    (open loop): the inputs are exactly those of the undisturbed flight (an
    undisturbed copy is integrated in lockstep and the autopilot flies that copy),
    as in stick-fixed or pre-programmed identification maneuvers.
    """
    af = airframe or Airframe()
    ap = Autopilot(af, g, wind_ned)
    n = round(duration / dt)
    cmd = program.evaluate(np.arange(2 * n + 1) * (0.5 * dt)).tolist()
    x = trim_state(af, g, wind_ned, psi0).tolist()
    xs = np.empty((n + 1, 7))
    xds = np.empty((n + 1, 7))
    us = np.empty((n + 1, 6))
    h2, h6 = 0.5 * dt, dt / 6.0
    kick = None
    if disturbance is not None and any(d > 0.0 for d in disturbance):
        if rng is None:
            raise SimError("a disturbance needs a random generator")
        sd = math.sqrt(dt) * np.asarray(disturbance, float)
        kick = []
    if kick is None or disturbance_feedback:
        x_ref = None
    else:
        x_ref = list(x)  # the undisturbed copy the autopilot flies (open loop)

    def step(xa: list[float], k1: list[float], k: int,
             inp: list[tuple[float, ...]] | None) -> tuple[list[float], list[Any]]:
        """One RK4 step from xa (slope k1 there) with the autopilot's stage inputs, or
        with ``inp`` (the three later stages' inputs of another step) if given."""
        cm = cmd[2 * k + 1]
        x2 = [a + h2 * b for a, b in zip(xa, k1, strict=True)]
        i2 = ap.inputs(x2, cm) if inp is None else inp[0]
        k2 = _deriv7(x2, i2, g)
        x3 = [a + h2 * b for a, b in zip(xa, k2, strict=True)]
        i3 = ap.inputs(x3, cm) if inp is None else inp[1]
        k3 = _deriv7(x3, i3, g)
        x4 = [a + dt * b for a, b in zip(xa, k3, strict=True)]
        i4 = ap.inputs(x4, cmd[2 * k + 2]) if inp is None else inp[2]
        k4 = _deriv7(x4, i4, g)
        xn = [
            a + h6 * (b1 + 2.0 * (b2 + b3) + b4)
            for a, b1, b2, b3, b4 in zip(xa, k1, k2, k3, k4, strict=True)
        ]
        return xn, [i2, i3, i4]

    for k in range(n + 1):
        u1 = ap.inputs(x if x_ref is None else x_ref, cmd[2 * k])
        k1 = _deriv7(x, u1, g)
        xs[k], xds[k], us[k] = x, k1, u1
        if k == n:
            break
        if x_ref is None:
            x, _ = step(x, k1, k, None)
        else:
            x_ref, stage_inputs = step(x_ref, _deriv7(x_ref, u1, g), k, None)
            x, _ = step(x, k1, k, stage_inputs)
        if kick is not None:
            if k % 4096 == 0:  # drawn in blocks: memory stays flat with flight length
                kick = (rng.standard_normal((4096, sd.size)) * sd).tolist()
            for i, d in enumerate(kick[k % 4096]):
                x[i] += d
        if k % 1000 == 0 and not math.isfinite(sum(x)):
            raise SimError(f"the simulated flight diverged at t = {(k + 1) * dt:.3f} s")
    if not np.all(np.isfinite(xs)):
        raise SimError("the simulated flight diverged (non-finite state)")
    return Trajectory(t=np.arange(n + 1) * dt, x=xs, xdot=xds, inputs=us, dt=dt)


def air_data(x: np.ndarray, wind_ned: Sequence[float]) -> np.ndarray:
    """True (V, alpha, beta) (N, 3) of states x (N, 7), air-relative."""
    vb = x[:, 0:3].copy()
    if any(w != 0.0 for w in wind_ned):
        c_nb = dcm_from_euler(x[:, 6], x[:, 3], x[:, 4])
        vb -= np.einsum("nji,j->ni", c_nb, np.asarray(wind_ned, dtype=float))
    return air_data_from_air_velocity(vb)


# ---------------------------------------------------------------------------
# Configuration, errors, sensors
# ---------------------------------------------------------------------------


@dataclass
class SimConfig:
    """Everything a simulated flight depends on (with the seed, it is reproducible)."""

    duration: float = DEFAULT_DURATION
    seed: int = DEFAULT_SEED
    t0: float = DEFAULT_T0
    rates: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_RATES))
    errors: dict[str, float] | None = None  # None: drawn with error_sigma
    error_sigma: dict[str, float] = field(default_factory=lambda: dict(ERROR_SIGMA))
    noise: dict[str, float] = field(default_factory=lambda: dict(NOISE_SIGMA))
    dropouts: list[tuple[str, float, float]] = field(default_factory=list)  # (kind, t0, t1)
    outlier_rate: float = 0.0
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # the air-data sensor's position relative to the IMU, body FLU, m (0: at the IMU)
    air_data_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # measurement delays, s: a sample stamped t measures the aircraft at t - delay
    delays: dict[str, float] = field(default_factory=dict)
    # pressure altitude's scale error: measured h changes by (1 + altitude_scale) times the
    # true height change from the first sample (a non-standard atmosphere)
    altitude_scale: float = 0.0
    # the air's temperature minus the ISA's (K): the altitude sensor reads the pressure
    # altitude of the true height in that atmosphere (models/atmosphere.py)
    isa_deviation: float = 0.0
    # the altitude sensor's error walks exactly as the estimator's altitude_scale_sigma
    # allowance assumes: bias_h gains white noise of variance rate
    # (altitude_walk * dh/dt)^2 * ALTITUDE_SCALE_TIME (m^2/s) along the true climb rate
    # (1; 0 = constant bias_h). For studies of the filters' consistency with that allowance.
    altitude_walk: float = 0.0
    gravity: float = G0
    internal_rate: float = DEFAULT_INTERNAL_RATE
    psi0: float = 0.0
    airframe: Airframe = field(default_factory=Airframe)
    # Unmodelled disturbance: white-noise density on each state derivative (u, v, w in
    # m/s^2/sqrt(Hz), theta, phi in rad/s/sqrt(Hz), h in m/s/sqrt(Hz)), not seen by the
    # IMU; the model error the filters' process_noise.* allows for. 0 = exact eq. 19.
    disturbance: dict[str, float] = field(default_factory=dict)
    # True: the autopilot corrects the disturbance (closed loop, the IMU's inputs depend
    # on it); False: the inputs are those of the undisturbed flight (open loop).
    disturbance_feedback: bool = True

    def validate(self) -> None:
        """Raise SimError on an impossible configuration."""
        if not (math.isfinite(self.duration) and 0.0 < self.duration <= 3600.0):
            raise SimError(f"duration must be in (0, 3600] s, got {self.duration}")
        for kind in bagio.INPUT_TOPICS:
            r = self.rates.get(kind)
            if r is None or not (math.isfinite(r) and 0.0 < r <= 2000.0):
                raise SimError(f"{kind} rate must be in (0, 2000] Hz, got {r}")
        if not (0.0 <= self.outlier_rate <= 1.0):
            raise SimError(f"outlier rate must be in [0, 1], got {self.outlier_rate}")
        if not (math.isfinite(self.t0) and 0.0 <= self.t0 < 2**31 - 1 - self.duration):
            raise SimError(f"t0 must be a UNIX time in [0, 2^31), got {self.t0}")
        if not (math.isfinite(self.gravity) and 1.0 < self.gravity < 30.0):
            raise SimError(f"gravity must be in (1, 30) m/s^2, got {self.gravity}")
        if not all(math.isfinite(w) and abs(w) < 40.0 for w in self.wind):
            raise SimError(f"wind components must be finite and below 40 m/s, got {self.wind}")
        if not (len(self.air_data_position) == 3
                and all(math.isfinite(r) and abs(r) <= MAX_AIR_DATA_POSITION
                        for r in self.air_data_position)):
            raise SimError("air-data position components must be finite and within 100 m, "
                           f"got {self.air_data_position}")
        for k, s in self.noise.items():
            if not (math.isfinite(s) and s >= 0.0):
                raise SimError(f"noise sigma of {k} must be >= 0, got {s}")
        if not (math.isfinite(self.isa_deviation) and abs(self.isa_deviation) <= 60.0):
            raise SimError(f"ISA deviation must be within 60 K, got {self.isa_deviation}")
        if not (math.isfinite(self.altitude_scale) and abs(self.altitude_scale) <= 0.5):
            raise SimError(f"altitude scale must be within 0.5, got {self.altitude_scale}")
        if not (math.isfinite(self.altitude_walk) and 0.0 <= self.altitude_walk <= 0.5):
            raise SimError(f"altitude walk must be in [0, 0.5], got {self.altitude_walk}")
        for kind, d in self.delays.items():
            if not _delay_ok(kind, d):
                raise SimError(f"bad delay {kind}:{d} (need one of {', '.join(DELAY_KINDS)} "
                               "and 0 <= delay <= 1 s)")
        for kind, a, b in self.dropouts:
            if kind not in bagio.INPUT_TOPICS or not (a < b):
                raise SimError(f"bad dropout {kind}:{a}:{b} (need a known topic and T0 < T1)")
        for k, d in self.disturbance.items():
            if k not in DISTURBANCE_NAMES:
                raise SimError(f"unknown disturbance {k!r} (known: {', '.join(DISTURBANCE_NAMES)})")
            if not (math.isfinite(d) and d >= 0.0):
                raise SimError(f"disturbance density of {k} must be >= 0, got {d}")
        if not (math.isfinite(self.internal_rate) and 0.0 < self.internal_rate <= 20000.0):
            raise SimError(f"internal rate must be in (0, 20000] Hz, got {self.internal_rate}")


def _period_ns(rate: float) -> float:
    return 1e9 / rate


def sample_stamps(t0_ns: int, rate: float, duration: float) -> np.ndarray:
    """Stamps t0 + round(k * 1e9 / rate) ns for k / rate < duration (exact for 200, 50, 25 Hz)."""
    n = max(math.ceil(duration * rate - 1e-9), 0)
    k = np.arange(n, dtype=np.int64)
    period = _period_ns(rate)
    if float(period).is_integer():
        return t0_ns + k * int(period)
    return t0_ns + np.round(k * period).astype(np.int64)


def t0_to_ns(t0: float) -> int:
    """UNIX time (s, float) -> ns, rounding via the decimal representation."""
    from decimal import Decimal

    return int((Decimal(repr(float(t0))) * 1_000_000_000).to_integral_value())


def draw_errors(rng: np.random.Generator, sigma: dict[str, float]) -> dict[str, float]:
    """Random instrument errors: one normal draw per name, in ERROR_NAMES order."""
    z = rng.standard_normal(len(ERROR_NAMES))
    return {k: float(sigma.get(k, 0.0) * z[i]) for i, k in enumerate(ERROR_NAMES)}


def _reject_unknown(names: Sequence[str], known: Sequence[str], what: str) -> None:
    for k in names:
        if k not in known:
            close = difflib.get_close_matches(str(k), list(known), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise SimError(f"unknown {what} {k!r}{hint}; known: {', '.join(known)}")


def _finite_float(v: Any, name: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise SimError(f"{name} must be a finite number, got {v!r}")
    return float(v)


def load_errors_file(path: str | Path) -> tuple[dict[str, float], dict[str, float]]:
    """Read an errors YAML: ``{bias_ax: 0.1, ..., noise: {ax: 0.02, ...}}``.

    Returns (errors, noise overrides). Error names not listed are 0. Unknown
    names, non-numbers and unreadable files raise SimError.
    """
    import yaml

    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except OSError as err:
        raise SimError(f"cannot read errors file {p}: {err.strerror or err}") from None
    except yaml.YAMLError as err:
        raise SimError(f"errors file {p} is not valid YAML: {one_line(err)}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise SimError(f"errors file {p} must be a mapping of error names to values")
    noise_in = data.pop("noise", None) or {}
    if not isinstance(noise_in, dict):
        raise SimError(f"errors file {p}: 'noise' must be a mapping of channel names to sigmas")
    _reject_unknown([str(k) for k in data], ERROR_NAMES, f"instrument error in {p}:")
    _reject_unknown([str(k) for k in noise_in], NOISE_NAMES, f"noise channel in {p}:")
    errors = {k: 0.0 for k in ERROR_NAMES}
    for k, v in data.items():
        errors[str(k)] = _finite_float(v, f"{p}: {k}")
    noise = {str(k): _finite_float(v, f"{p}: noise.{k}") for k, v in noise_in.items()}
    for k, v in noise.items():
        if v < 0.0:
            raise SimError(f"{p}: noise.{k} must be >= 0, got {v}")
    return errors, noise


@dataclass
class SimResult:
    """A simulated flight: truth at the IMU rate, measured samples per kind, metadata."""

    config: SimConfig
    program: Program
    errors: dict[str, float]
    t_imu: np.ndarray  # s since t0
    state: np.ndarray  # (N, 7) u, v, w, theta, phi, h, psi (psi wrapped)
    air: np.ndarray  # (N, 3) true V, alpha, beta (air-relative)
    inputs: np.ndarray  # (N, 6) true FRD ax, ay, az, p, q, r
    samples: dict[str, dict[str, np.ndarray]]  # kind -> stamp_ns, t, true, meas (FRD, SI)
    outlier_events: list[list[Any]]
    dropped: dict[str, int]
    # (N,) m: the part of the altitude sensor's error that walks (SimConfig.altitude_walk)
    # at the IMU times; the true bias_h at t_imu[k] is errors["bias_h"] + bias_h_walk[k]
    bias_h_walk: np.ndarray | None = None


def _keep_mask(kind: str, t: np.ndarray, dropouts: list[tuple[str, float, float]]) -> np.ndarray:
    keep = np.ones(t.size, dtype=bool)
    for k, a, b in dropouts:
        if k == kind:
            keep &= ~((t >= a - 1e-12) & (t < b - 1e-12))
    return keep


def altitude_walk(t: np.ndarray, x: np.ndarray, sigma: float,
                  rng: np.random.Generator) -> np.ndarray | None:
    """bias_h's walk (m) at times t (s) along true states x (N, >= 6), as the estimator's
    ``altitude_scale_sigma`` = sigma assumes it (models.aircraft.ALTITUDE_SCALE_TIME):
    0 at t[0], each step's increment N(0, (sigma * dh/dt)^2 * T * dt) with dh/dt the climb
    rate at the step's start (eq. 19's last row). None when sigma is 0."""
    if sigma <= 0.0 or t.size == 0:
        return None
    climb = state_derivative_batch(x[:, :6], np.zeros((x.shape[0], 6)), G0)[:, 5]
    sd = sigma * np.abs(climb[:-1]) * np.sqrt(ALTITUDE_SCALE_TIME * np.diff(t))
    return np.r_[0.0, np.cumsum(sd * rng.standard_normal(sd.size))]


def simulate_flight(config: SimConfig) -> SimResult:
    """Fly the program and sample the sensors with instrument errors (no I/O)."""
    cfg = config
    cfg.validate()
    g = cfg.gravity
    rates = cfg.rates
    sub = max(1, math.ceil(cfg.internal_rate / rates["imu"] - 1e-9))
    dt = 1.0 / (rates["imu"] * sub)
    program = build_program(cfg.duration, cfg.airframe)
    ss = np.random.SeedSequence(cfg.seed)
    rng_err, rng_imu, rng_air, rng_alt, rng_att, rng_out, rng_dist, rng_walk = (
        np.random.default_rng(s) for s in ss.spawn(8)
    )  # the first seven streams are those of the earlier versions with fewer streams
    disturbance = [float(cfg.disturbance.get(k, 0.0)) for k in DISTURBANCE_NAMES]
    # Integrate to the last sample of any sensor (all lie before `duration`).
    traj = integrate(program, cfg.duration, dt, g, cfg.wind, cfg.psi0, cfg.airframe,
                     disturbance, rng_dist, cfg.disturbance_feedback)

    errors = dict(cfg.errors) if cfg.errors is not None else draw_errors(rng_err, cfg.error_sigma)
    missing = [k for k in ERROR_NAMES if k not in errors]
    for k in missing:
        errors[k] = 0.0
    _reject_unknown(list(errors), ERROR_NAMES, "instrument error")
    noise = {k: float(cfg.noise.get(k, 0.0)) for k in NOISE_NAMES}

    t0_ns = t0_to_ns(cfg.t0)
    samples: dict[str, dict[str, np.ndarray]] = {}

    # IMU: on the RK4 nodes, every `sub` nodes.
    st = sample_stamps(t0_ns, rates["imu"], cfg.duration)
    idx = np.arange(st.size) * sub
    idx = idx[idx < len(traj.t)]
    st = st[: idx.size]
    true_in = traj.inputs[idx]
    bias = np.array([errors[f"bias_{k}"] for k in INPUT_NAMES])
    scale = np.array([errors[f"scale_{k}"] for k in INPUT_NAMES])
    sig = np.array([noise[k] for k in INPUT_NAMES])
    meas = (1.0 + scale) * true_in + bias + sig * rng_imu.standard_normal(true_in.shape)
    samples["imu"] = {"stamp_ns": st, "t": traj.t[idx], "true": true_in, "meas": meas}
    x_imu = traj.x[idx]
    air_imu = air_data(x_imu, cfg.wind)
    walk = altitude_walk(traj.t[idx], x_imu, cfg.altitude_walk, rng_walk)

    # Outputs: Hermite-interpolated state at each sensor's own stamps.
    events: list[list[Any]] = []
    for kind, rng, chans in (
        ("air_data", rng_air, ("V", "alpha", "beta")),
        ("altitude", rng_alt, ("h",)),
        ("attitude", rng_att, ("theta", "phi")),
    ):
        stk = sample_stamps(t0_ns, rates[kind], cfg.duration)
        tk = (stk - t0_ns) * 1e-9
        tk = tk[tk <= traj.t[-1] + 1e-12]
        stk = stk[: tk.size]
        t_seen = np.maximum(tk - float(cfg.delays.get(kind, 0.0)), 0.0)  # a late sensor
        xk = traj.interpolate(t_seen)
        if kind == "air_data":
            true = air_data(xk, cfg.wind)
            if any(r != 0.0 for r in cfg.air_data_position):  # at the sensor, not the IMU
                omega = np.stack([np.interp(t_seen, traj.t, traj.inputs[:, j])
                                  for j in (3, 4, 5)], axis=1)
                true = air_data_moved(true, omega, flu_to_frd(cfg.air_data_position))
        elif kind == "altitude":
            true = xk[:, 5:6]
            if cfg.altitude_scale:  # a pressure altitude off the standard atmosphere
                true = true[:1] + (1.0 + cfg.altitude_scale) * (true - true[:1])
            if cfg.isa_deviation:  # the pressure altitude of the true height
                true = pressure_altitude_from_height(true, cfg.isa_deviation)
            if walk is not None:
                true = true + np.interp(t_seen, traj.t[idx], walk)[:, None]
        else:
            true = xk[:, 3:5]
        b = np.array([errors[f"bias_{c}"] for c in chans])
        s = np.array([noise[c] for c in chans])
        m = true + b + s * rng.standard_normal(true.shape)
        keep = _keep_mask(kind, tk, cfg.dropouts)
        if kind in ("air_data", "altitude") and cfg.outlier_rate > 0.0:
            # Drawn for every sample (dropouts do not change the others), kept ones recorded.
            hit = rng_out.random(tk.size) < cfg.outlier_rate
            ch = rng_out.integers(0, len(chans), tk.size)
            sign = np.where(rng_out.random(tk.size) < 0.5, -1.0, 1.0)
            u01 = rng_out.random(tk.size)
            for i in np.flatnonzero(hit):
                c = chans[int(ch[i])]
                lo, hi = OUTLIER_RANGE[c]
                delta = float(sign[i] * (lo + (hi - lo) * u01[i]))
                m[i, int(ch[i])] += delta
                if keep[i]:
                    events.append([bagio.INPUT_TOPICS[kind], round(float(tk[i]), 9), c, delta])
        samples[kind] = {"stamp_ns": stk, "t": tk, "true": true, "meas": m}
        samples[kind]["psi"] = np.asarray(wrap_angle(xk[:, 6]))

    # Dropouts: remove the samples in the dropout windows.
    dropped: dict[str, int] = {}
    for kind, d in samples.items():
        keep = _keep_mask(kind, d["t"], cfg.dropouts)
        dropped[kind] = int((~keep).sum())
        for key in list(d):
            d[key] = d[key][keep]

    state = x_imu.copy()
    state[:, 6] = wrap_angle(state[:, 6])
    return SimResult(
        config=cfg,
        program=program,
        errors=errors,
        t_imu=traj.t[idx],
        state=state,
        air=air_imu,
        inputs=true_in,
        samples=samples,
        outlier_events=events,
        dropped=dropped,
        bias_h_walk=walk,
    )


# ---------------------------------------------------------------------------
# ROS messages, bag and truth files
# ---------------------------------------------------------------------------


def message_values(result: SimResult) -> dict[str, np.ndarray]:
    """Float64 payload (N, n) of each input kind's messages in field order (FLU / ENU)."""
    noise = {k: float(result.config.noise.get(k, 0.0)) for k in NOISE_NAMES}
    out: dict[str, np.ndarray] = {}
    imu = result.samples["imu"]
    n = imu["meas"].shape[0]
    v = np.zeros((n, 37))
    v[:, 3] = 1.0  # orientation (0, 0, 0, 1), not provided:
    v[:, 4] = -1.0  # orientation_covariance[0] = -1
    v[:, 13:16] = frd_to_flu(imu["meas"][:, 3:6])
    v[:, 16] = noise["p"] ** 2
    v[:, 20] = noise["q"] ** 2
    v[:, 24] = noise["r"] ** 2
    v[:, 25:28] = frd_to_flu(imu["meas"][:, 0:3])
    v[:, 28] = noise["ax"] ** 2
    v[:, 32] = noise["ay"] ** 2
    v[:, 36] = noise["az"] ** 2
    out["imu"] = v
    out["air_data"] = result.samples["air_data"]["meas"].copy()
    alt = result.samples["altitude"]["meas"]
    out["altitude"] = np.column_stack([np.zeros(alt.shape[0]), np.zeros(alt.shape[0]), alt[:, 0]])
    att = result.samples["attitude"]
    out["attitude"] = (
        quat_enu_flu_from_euler(att["psi"], att["meas"][:, 0], att["meas"][:, 1]).reshape(-1, 4)
        if att["meas"].shape[0]
        else np.zeros((0, 4))
    )
    return out


def serialize_messages(result: SimResult) -> list[bagio.TopicData]:
    """CDR messages of the four input topics.

    Topic order (= bag order on equal stamps) is that of estimator.KIND_ORDER:
    air_data, altitude, attitude, then the IMU, so that playing the bag in order
    feeds the estimator in its processing order.
    """
    vals = message_values(result)
    topics = []
    for kind in ("air_data", "altitude", "attitude", "imu"):
        st = result.samples[kind]["stamp_ns"]
        data = bagio.encode_stamped_batch(st, bagio.FRAME_IDS[kind], vals[kind]) if st.size else []
        topics.append(bagio.TopicData(bagio.BAG_TOPICS[kind], bagio.INPUT_TYPES[kind], st, data))
    return topics


def summarize_truth(result: SimResult) -> dict[str, Any]:
    """Ranges of the true flight (deg for angles): V, alpha, beta, phi, theta, n, rates, ..."""
    g = result.config.gravity
    st, air, u = result.state, result.air, result.inputs

    def rng(a: np.ndarray, k: float = 1.0) -> list[float]:
        return [round(float(np.min(a)) * k, 3), round(float(np.max(a)) * k, 3)]

    r2d = 180.0 / math.pi
    return {
        "duration_s": round(float(result.t_imu[-1] - result.t_imu[0]), 3) if len(st) else 0.0,
        "V_mps": rng(air[:, 0]),
        "alpha_deg": rng(air[:, 1], r2d),
        "beta_deg": rng(air[:, 2], r2d),
        "phi_deg": rng(st[:, 4], r2d),
        "theta_deg": rng(st[:, 3], r2d),
        "h_m": rng(st[:, 5]),
        "load_factor": rng(-u[:, 2] / g),
        "ax_mps2": rng(u[:, 0]),
        "ay_mps2": rng(u[:, 1]),
        "max_abs_p_dps": round(float(np.max(np.abs(u[:, 3]))) * r2d, 3),
        "max_abs_q_dps": round(float(np.max(np.abs(u[:, 4]))) * r2d, 3),
        "max_abs_r_dps": round(float(np.max(np.abs(u[:, 5]))) * r2d, 3),
        "heading_change_deg": round(float(np.ptp(np.unwrap(st[:, 6]))) * r2d, 3),
    }


def truth_dict(result: SimResult, counts: dict[str, int]) -> dict[str, Any]:
    """The content of truth.json."""
    cfg = result.config
    return {
        "generator": "flight_state_estimator.simulate",
        "seed": cfg.seed,
        "errors": {k: float(result.errors[k]) for k in ERROR_NAMES},
        "noise": {k: float(cfg.noise.get(k, 0.0)) for k in NOISE_NAMES},
        "rates": {bagio.INPUT_TOPICS[k]: float(cfg.rates[k]) for k in bagio.INPUT_TOPICS},
        "topics": {k: bagio.BAG_TOPICS[k] for k in bagio.INPUT_TOPICS},
        "counts": {
            bagio.INPUT_TOPICS[k]: int(counts.get(bagio.BAG_TOPICS[k], 0))
            for k in bagio.INPUT_TOPICS
        },
        "t0": float(cfg.t0),
        "t0_ns": t0_to_ns(cfg.t0),
        "duration": float(cfg.duration),
        "gravity": float(cfg.gravity),
        "wind": [float(w) for w in cfg.wind],
        "air_data_position": [float(r) for r in cfg.air_data_position],
        "delays": {k: float(cfg.delays.get(k, 0.0)) for k in DELAY_KINDS},
        "altitude_scale": float(cfg.altitude_scale),
        "isa_deviation": float(cfg.isa_deviation),
        "altitude_walk": float(cfg.altitude_walk),
        "disturbance": {k: float(cfg.disturbance.get(k, 0.0)) for k in DISTURBANCE_NAMES},
        "disturbance_feedback": bool(cfg.disturbance_feedback),
        "initial_state": {
            k: float(a) for k, a in zip(TRUTH_COLUMNS[1:8], result.state[0], strict=True)
        }
        if len(result.state)
        else {},
        "dropouts": [
            {"topic": bagio.INPUT_TOPICS[k], "t0": float(a), "t1": float(b)}
            for k, a, b in cfg.dropouts
        ],
        "dropped": {bagio.INPUT_TOPICS[k]: int(n) for k, n in result.dropped.items()},
        "outlier_rate": float(cfg.outlier_rate),
        "outliers": len(result.outlier_events),
        "outlier_events": result.outlier_events,
        "maneuvers": [
            {"name": n, "t0": round(a, 6), "t1": round(b, 6)} for n, a, b in result.program.segments
        ],
        "summary": summarize_truth(result),
        "units": UNITS,
        "frames": "errors in FRD body axes, SI",
        "truth_csv": {
            "columns": list(TRUTH_COLUMNS),
            "rate_hz": float(cfg.rates["imu"]),
            "velocity": "u, v, w: ground-relative FRD body velocity (the eq. 19 state); "
            "V, alpha, beta: air-relative (equal to those of u, v, w without wind)",
        },
    }


def truth_csv_text(result: SimResult) -> str:
    """truth.csv: header row, one row per IMU sample (columns TRUTH_COLUMNS)."""
    cols = np.column_stack([result.t_imu, result.state, result.air, result.inputs]) + 0.0  # no -0
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(TRUTH_COLUMNS)
    for row in cols:
        w.writerow([f"{row[0]:.10g}"] + [f"{v:.9g}" for v in row[1:]])
    return buf.getvalue()


_BAG_FILE_SUFFIXES = (
    ".db3",
    ".mcap",
    ".db3-shm",
    ".db3-wal",
    ".db3-journal",
    ".yaml",
    ".json",
    ".csv",
)


def _removable(path: Path) -> bool:
    """True if an existing --out may be replaced with --force: a bag folder or empty dir."""
    if path.is_file() or path.is_symlink():
        return False
    entries = list(path.iterdir())
    if not entries:
        return True
    if not (path / "metadata.yaml").is_file():
        return False
    return all(e.is_file() and e.name.endswith(_BAG_FILE_SUFFIXES) for e in entries)


def write_simulation(
    result: SimResult, out: str | Path, storage: str = "sqlite3", force: bool = False
) -> dict[str, int]:
    """Write the bag folder ``out`` with truth.json and truth.csv inside; returns counts."""
    out = Path(out)
    if out.exists() or out.is_symlink():
        if not force:
            raise SimError(f"{out} exists (use --force to replace it)")
        if not _removable(out):
            raise SimError(f"{out} exists and is not a bag folder; not replacing it")
    if out.parent.exists() and not out.parent.is_dir():
        raise SimError(f"parent of {out} is not a directory")
    out.parent.mkdir(parents=True, exist_ok=True)
    topics = serialize_messages(result)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        bag = tmp / out.name
        try:
            counts = bagio.write_bag(bag, topics, storage=storage)
        except bagio.BagError as err:
            raise SimError(str(err)) from None
        truth = truth_dict(result, counts)
        (bag / bagio.TRUTH_JSON).write_text(
            json.dumps(truth, indent=1, sort_keys=False) + "\n", encoding="utf-8"
        )
        (bag / bagio.TRUTH_CSV).write_text(truth_csv_text(result), encoding="utf-8")
        if out.exists():
            shutil.rmtree(out)
        bag.rename(out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return counts


# ---------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------


def _three_floats(text: str, expected: str, limit: float = math.inf) -> tuple[float, float, float]:
    """"A,B,C" as three finite floats, each within limit, or an argparse error."""
    try:
        parts = tuple(float(s) for s in text.split(","))
    except ValueError:
        parts = ()
    if len(parts) != 3 or not all(math.isfinite(p) and abs(p) <= limit for p in parts):
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
    return parts  # type: ignore[return-value]


def _parse_wind(text: str) -> tuple[float, float, float]:
    return _three_floats(text, "N,E,D in m/s")


def _parse_position(text: str) -> tuple[float, float, float]:
    return _three_floats(text, f"X,Y,Z in m (body FLU, each within {MAX_AIR_DATA_POSITION:g})",
                         MAX_AIR_DATA_POSITION)


def _parse_delay(text: str) -> tuple[str, float]:
    topic, sep, value = text.rpartition(":")
    try:
        if not sep:
            raise ValueError
        kind, d = bagio.resolve_kind(topic), float(value)
    except ValueError as err:
        msg = str(err) if "unknown input topic" in str(err) else f"expected TOPIC:SECONDS: {text!r}"
        raise argparse.ArgumentTypeError(msg) from None
    if not _delay_ok(kind, d):
        raise argparse.ArgumentTypeError(
            f"delay {text!r}: need one of {', '.join(DELAY_KINDS)} and 0 <= SECONDS <= 1")
    return kind, d


def _parse_dropout(text: str) -> tuple[str, float, float]:
    name, sep, rest = text.rpartition(":")
    topic, sep2, a = name.rpartition(":")
    try:
        if not sep or not sep2:
            raise ValueError
        t_a, t_b = float(a), float(rest)
        kind = bagio.resolve_kind(topic)
    except ValueError as err:
        msg = str(err) if "unknown input topic" in str(err) else f"expected TOPIC:T0:T1: {text!r}"
        raise argparse.ArgumentTypeError(msg) from None
    if not (t_a < t_b):
        raise argparse.ArgumentTypeError(f"dropout {text!r}: need T0 < T1")
    return kind, t_a, t_b


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def _nonnegative(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0.0):
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def _fraction(text: str) -> float:
    v = _nonnegative(text)
    if v > 1.0:
        raise argparse.ArgumentTypeError(f"expected a fraction in [0, 1], got {text!r}")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``flight-state-estimator simulate``."""
    parser.add_argument("--out", required=True, metavar="BAG", help="bag folder to write")
    parser.add_argument("--force", action="store_true", help="replace an existing bag folder")
    parser.add_argument(
        "--seed",
        type=int,
        default=DEFAULT_SEED,
        help=f"random seed of errors and noise (default {DEFAULT_SEED})",
    )
    parser.add_argument(
        "--duration",
        type=_positive,
        default=DEFAULT_DURATION,
        metavar="S",
        help=f"flight length in s (default {DEFAULT_DURATION:g}; the maneuver "
        f"program is compressed down to {COMPACT_DURATION:.1f} s, then cut)",
    )
    parser.add_argument(
        "--t0",
        type=_nonnegative,
        default=DEFAULT_T0,
        metavar="EPOCH",
        help=f"stamp of the first sample, UNIX s (default {DEFAULT_T0:.1f})",
    )
    for kind, flag in (
        ("imu", "--imu-rate"),
        ("air_data", "--air-data-rate"),
        ("attitude", "--attitude-rate"),
        ("altitude", "--altitude-rate"),
    ):
        parser.add_argument(
            flag,
            type=_positive,
            default=DEFAULT_RATES[kind],
            metavar="HZ",
            dest=f"rate_{kind}",
            help=f"{bagio.INPUT_TOPICS[kind]} rate (default {DEFAULT_RATES[kind]:g})",
        )
    parser.add_argument(
        "--errors",
        metavar="YAML",
        help="instrument errors given exactly ({bias_ax: 0.1, ...}; unlisted = 0; "
        "optional 'noise:' section of sigmas); default: random with --seed",
    )
    parser.add_argument(
        "--noise-scale",
        type=_nonnegative,
        default=1.0,
        metavar="K",
        help="multiply every noise sigma by K (0 = noise free)",
    )
    parser.add_argument(
        "--dropout",
        type=_parse_dropout,
        action="append",
        default=[],
        metavar="TOPIC:T0:T1",
        help="no messages of TOPIC in [T0, T1) s from the start (repeatable)",
    )
    parser.add_argument(
        "--outliers",
        type=_fraction,
        default=0.0,
        metavar="RATE",
        help="fraction of air_data / altitude samples with a gross error",
    )
    parser.add_argument(
        "--wind",
        type=_parse_wind,
        default=(0.0, 0.0, 0.0),
        metavar="N,E,D",
        help="constant wind (m/s, NED) unknown to the model",
    )
    parser.add_argument(
        "--altitude-scale",
        type=float,
        default=0.0,
        metavar="K",
        help="the altitude sensor's changes are (1 + K) times the true height changes "
        "(pressure altitude on a non-standard day; |K| <= 0.5)",
    )
    parser.add_argument(
        "--isa-deviation",
        type=float,
        default=0.0,
        metavar="DT",
        help="the air is the standard atmosphere's temperature + DT (K): the altitude "
        "sensor reads pressure altitude (|DT| <= 60)",
    )
    parser.add_argument(
        "--delay",
        type=_parse_delay,
        action="append",
        default=[],
        metavar="TOPIC:SECONDS",
        help="the sensor's samples are this late (they measure t - SECONDS); repeatable; "
        "the estimator's delay.* parameters",
    )
    parser.add_argument(
        "--air-data-position",
        type=_parse_position,
        default=(0.0, 0.0, 0.0),
        metavar="X,Y,Z",
        help="air-data sensor position relative to the IMU (m, body FLU); the estimator's "
        "air_data_position.* parameters",
    )
    parser.add_argument(
        "--disturbance",
        type=_nonnegative,
        default=0.0,
        metavar="K",
        help="unmodelled disturbance: white noise on the state derivatives at K times the "
        "estimator's default process_noise.* densities, not seen by the IMU (default 0)",
    )
    parser.add_argument(
        "--disturbance-open-loop",
        action="store_true",
        help="the autopilot does not correct the disturbance: the IMU's inputs are those "
        "of the undisturbed flight (default: closed loop)",
    )
    parser.add_argument(
        "--heading",
        type=float,
        default=0.0,
        metavar="DEG",
        help="initial heading psi (deg from north)",
    )
    parser.add_argument(
        "--gravity",
        type=_positive,
        default=G0,
        metavar="G",
        help=f"gravity used by the simulation (default {G0})",
    )
    parser.add_argument(
        "--internal-rate",
        type=_positive,
        default=DEFAULT_INTERNAL_RATE,
        metavar="HZ",
        help="RK4 integration rate (rounded up to a multiple of "
        f"the IMU rate; default {DEFAULT_INTERNAL_RATE:g})",
    )
    parser.add_argument(
        "--storage",
        choices=("sqlite3", "mcap"),
        default="sqlite3",
        help="bag storage (default sqlite3)",
    )
    parser.add_argument("--quiet", action="store_true", help="no summary")


def config_from_args(args: argparse.Namespace) -> SimConfig:
    """SimConfig of parsed command-line options (reads the --errors file)."""
    errors: dict[str, float] | None = None
    noise = dict(NOISE_SIGMA)
    if args.errors:
        errors, noise_over = load_errors_file(args.errors)
        noise.update(noise_over)
    noise = {k: v * args.noise_scale for k, v in noise.items()}
    return SimConfig(
        duration=float(args.duration),
        seed=int(args.seed),
        t0=float(args.t0),
        rates={k: float(getattr(args, f"rate_{k}")) for k in bagio.INPUT_TOPICS},
        errors=errors,
        noise=noise,
        dropouts=list(args.dropout),
        outlier_rate=float(args.outliers),
        wind=tuple(args.wind),
        air_data_position=tuple(args.air_data_position),
        delays=dict(args.delay),
        altitude_scale=float(args.altitude_scale),
        isa_deviation=float(args.isa_deviation),
        gravity=float(args.gravity),
        internal_rate=float(args.internal_rate),
        psi0=float(wrap_angle(args.heading * DEG)),
        disturbance=default_disturbance(float(args.disturbance)),
        disturbance_feedback=not args.disturbance_open_loop,
    )


def default_disturbance(k: float = 1.0) -> dict[str, float]:
    """k times the estimator's default model-error densities ``process_noise.*``."""
    from ..params.schema import defaults

    d = defaults()
    return {s: k * float(d[f"process_noise.{s}"]) for s in DISTURBANCE_NAMES} if k > 0 else {}


def format_summary(summary: dict[str, Any]) -> str:
    """Short human-readable summary of summarize_truth()."""
    lines = []
    for k, v in summary.items():
        lines.append(
            f"  {k:20s} {v[0]:9.3f} .. {v[1]:9.3f}"
            if isinstance(v, list)
            else f"  {k:20s} {v:9.3f}"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run ``simulate`` from parsed options; 0 on success, 2 on bad input, 1 on failure."""
    started = time.perf_counter()
    try:
        cfg = config_from_args(args)
        result = simulate_flight(cfg)
        counts = write_simulation(result, args.out, storage=args.storage, force=args.force)
    except SimError as err:
        print(f"flight-state-estimator simulate: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"flight-state-estimator simulate: error: {err}", file=sys.stderr)
        return 1
    if not args.quiet:
        summary = summarize_truth(result)
        print(f"wrote {args.out} ({args.storage}) in {time.perf_counter() - started:.1f} s:")
        for topic, n in counts.items():
            print(f"  {topic:20s} {n:9d} messages")
        print(f"truth: {Path(args.out) / bagio.TRUTH_JSON}, {Path(args.out) / bagio.TRUTH_CSV}")
        print("flight (true values):")
        print(format_summary(summary))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m flight_state_estimator.simulate --out BAG [...]``."""
    parser = argparse.ArgumentParser(
        prog="flight-state-estimator simulate",
        description="Simulate a maneuvering flight with known instrument errors and write it "
        "as a rosbag2 on the estimator's input topics, with truth.json and truth.csv inside.",
    )
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
