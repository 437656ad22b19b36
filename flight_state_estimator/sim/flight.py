"""The simulated aircraft: airframe, maneuver program, autopilot and the true flight.

The true flight integrates the paper's kinematics (eq. 19, ``models.aircraft.
state_derivative``) plus the heading, psi_dot = (q sin phi + r cos phi) / cos theta,
with RK4 at a fine internal step (:func:`integrate`). The true inputs (FRD specific
force and body rates) come from a simple "autopilot" closed on the state, which
flies a smooth maneuver program (:func:`build_program`: trim, elevator 3-2-1-1, aileron
and rudder doublets, banked turns both ways, pull-up / push-over, speed change):

- lift: az = -k_L V^2 (alpha - alpha0), so the load factor follows alpha;
- q makes w track an alpha command (the load factor needed for the flight path,
  plus the 3-2-1-1); r makes v track a sideslip command (0, or the rudder
  doublet), so turns are coordinated; p makes phi track a bank command;
- side force ay = k_Y V^2 beta; ax (thrust - drag, soft-limited) tracks airspeed.

Wind (constant, NED): the state u, v, w is the ground-relative body velocity (what
eq. 19 integrates, h_dot from it); air data and the autopilot use the air-relative
velocity (u, v, w) - C_bn wind_ned (:func:`air_data`). An unmodelled disturbance can
drive the state derivatives, with the autopilot correcting it or not.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.frames import dcm_from_euler
from ..core.models.aircraft import air_data_from_air_velocity, state_derivative

DEG = math.pi / 180.0
G0 = 9.80665
DEFAULT_DURATION = 180.0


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
