"""The simulated sensors and the whole simulated flight (no I/O).

:class:`SimConfig` is everything a flight depends on (with the seed, it is
reproducible); :func:`simulate_flight` flies it (:mod:`.flight`) and samples the
sensors: each at its own rate (stamps exact multiples of the period from t0,
:func:`sample_stamps`), corrupted with the contract's error model in FRD axes
(instrument errors drawn from their sigmas, :func:`draw_errors`, or given; white
noise; gross errors on air data and altitude), late by their delays, with dropouts,
and the altitude's scale error, non-standard atmosphere and walk
(:func:`altitude_walk`). The result, :class:`SimResult`, holds the truth at the IMU
rate and the measured samples of each kind.

Air-data sensor position (body FLU, m from the IMU): the IMU is at the point whose
motion eq. 19 integrates; the air data are those of the sensor's velocity,
(u, v, w) + omega x r (the estimator's ``air_data_position.*``).
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.frames import flu_to_frd, wrap_angle
from ..core.models.aircraft import ALTITUDE_SCALE_TIME, air_data_moved, state_derivative_batch
from ..core.models.atmosphere import pressure_altitude_from_height
from ..core.models.earth import earth_rate_body, imu_with_earth
from ..core.names import ERROR_NAMES, G_STATIC, INPUT_NAMES, OUTPUT_NAMES, STATE_NAMES
from ..params.schema import defaults
from ..ros import bagio
from .flight import (
    DEFAULT_DURATION,
    G0,
    Airframe,
    Program,
    SimError,
    air_data,
    build_program,
    integrate,
)

DEFAULT_T0 = 1_700_000_000.0
DEFAULT_SEED = 1
DEFAULT_INTERNAL_RATE = 400.0
DISTURBANCE_NAMES = STATE_NAMES
"""States that an unmodelled disturbance (``SimConfig.disturbance``) can drive."""
DELAY_KINDS = ("air_data", "altitude", "attitude")
"""Sensors that can be delayed (``SimConfig.delays``)."""
MAX_DELAY = 1.0  # s
MAX_AIR_DATA_POSITION = 100.0  # m, each component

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
    "scale_alpha": 0.03,
    "scale_beta": 0.03,
    "static_alpha": 0.1,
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


def delay_ok(kind: str, delay: float) -> bool:
    """A sensor delay the simulator takes: a delayable kind, 0 <= delay <= MAX_DELAY."""
    return kind in DELAY_KINDS and math.isfinite(delay) and 0.0 <= delay <= MAX_DELAY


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
    # the Earth's rotation in the IMU at this geodetic latitude (deg; nan: a flat,
    # non-rotating Earth): Earth rate in the gyros, Coriolis in the accelerometers
    latitude: float = math.nan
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
        if not (math.isnan(self.latitude) or abs(self.latitude) <= 90.0):
            raise SimError(f"latitude must be within 90 deg, got {self.latitude}")
        if not (math.isfinite(self.isa_deviation) and abs(self.isa_deviation) <= 60.0):
            raise SimError(f"ISA deviation must be within 60 K, got {self.isa_deviation}")
        if not (math.isfinite(self.altitude_scale) and abs(self.altitude_scale) <= 0.5):
            raise SimError(f"altitude scale must be within 0.5, got {self.altitude_scale}")
        if not (math.isfinite(self.altitude_walk) and 0.0 <= self.altitude_walk <= 0.5):
            raise SimError(f"altitude walk must be in [0, 0.5], got {self.altitude_walk}")
        for kind, d in self.delays.items():
            if not delay_ok(kind, d):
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


def reject_unknown(names: Sequence[str], known: Sequence[str], what: str) -> None:
    """SimError naming the first of ``names`` not in ``known`` (with a close match)."""
    for k in names:
        if k not in known:
            close = difflib.get_close_matches(str(k), list(known), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise SimError(f"unknown {what} {k!r}{hint}; known: {', '.join(known)}")


def default_disturbance(k: float = 1.0) -> dict[str, float]:
    """k times the estimator's default model-error densities ``process_noise.*``."""
    d = defaults()
    return {s: k * float(d[f"process_noise.{s}"]) for s in DISTURBANCE_NAMES} if k > 0 else {}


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
    reject_unknown(list(errors), ERROR_NAMES, "instrument error")
    noise = {k: float(cfg.noise.get(k, 0.0)) for k in NOISE_NAMES}

    t0_ns = t0_to_ns(cfg.t0)
    samples: dict[str, dict[str, np.ndarray]] = {}

    # IMU: on the RK4 nodes, every `sub` nodes.
    st = sample_stamps(t0_ns, rates["imu"], cfg.duration)
    idx = np.arange(st.size) * sub
    idx = idx[idx < len(traj.t)]
    st = st[: idx.size]
    true_in = traj.inputs[idx]
    if not math.isnan(cfg.latitude):  # a strapdown IMU on the rotating Earth
        xi = traj.x[idx]
        true_in = imu_with_earth(true_in, earth_rate_body(cfg.latitude, xi[:, 6], xi[:, 3],
                                                          xi[:, 4]), xi[:, 0:3])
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
            if errors["static_alpha"]:  # the static source's error with alpha, at the sensor
                air = air_data(xk, cfg.wind)
                if any(r != 0.0 for r in cfg.air_data_position):
                    omega = np.stack([np.interp(t_seen, traj.t, traj.inputs[:, j])
                                      for j in (3, 4, 5)], axis=1)
                    air = air_data_moved(air, omega, flu_to_frd(cfg.air_data_position))
                true = true + (errors["static_alpha"] * air[:, 1] * air[:, 0] ** 2
                               / (2.0 * G_STATIC))[:, None]
            if cfg.altitude_scale:  # a pressure altitude off the standard atmosphere
                true = true[:1] + (1.0 + cfg.altitude_scale) * (true - true[:1])
            if cfg.isa_deviation:  # the pressure altitude of the true height
                true = pressure_altitude_from_height(true, cfg.isa_deviation)
            if walk is not None:
                true = true + np.interp(t_seen, traj.t[idx], walk)[:, None]
        else:
            true = xk[:, 3:5]
        b = np.array([errors[f"bias_{c}"] for c in chans])
        gain = np.array([1.0 + errors.get(f"scale_{c}", 0.0) if c in ("alpha", "beta") else 1.0
                         for c in chans])  # the vanes' scale factors
        s = np.array([noise[c] for c in chans])
        m = gain * true + b + s * rng.standard_normal(true.shape)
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
