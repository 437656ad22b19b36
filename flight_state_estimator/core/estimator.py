"""FlightEstimator: the aircraft model and a generic filter, driven by plain samples.

Times are seconds (header stamps), vectors are FRD body axes, SI units.  The
estimator initializes itself from the first air data, attitude and altitude
samples, propagates on IMU samples (the input over an interval is the linear
interpolation of the two IMU samples that bound it, evaluated at the middle of
the sub-interval) and applies measurements at their own stamps: a measurement
is held until the IMU sample that follows it, so that the state can be
propagated exactly to its stamp.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from . import background_relinearize as bg
from .filters import make_filter
from .models import _jit
from .models.aircraft import (
    AircraftModel,
    AircraftOutputs,
    air_data_from_air_velocity,
    air_data_moved,
    corrected_imu,
    output_rates,
)
from .models.atmosphere import height_from_pressure_altitude
from .models.lagged import LaggedJacobianOutputs
from .names import (
    AUG_INDEX,
    ERROR_NAMES,
    INPUT_NAMES,
    N_AUG,
    N_INPUT,
    N_OUTPUT,
    N_STATE,
    OUTPUT_INDEX,
    OUTPUT_NAMES,
    STATE_NAMES,
)
from .relinearize import LinearizedOutputs, LinearizedProcess, ReferenceTrajectory
from .stamps import stamp_ns

CH_H, CH_V, CH_ALPHA, CH_BETA, CH_THETA, CH_PHI = (OUTPUT_INDEX[k] for k in OUTPUT_NAMES)

_OUTPUT_BIAS0 = N_AUG - N_OUTPUT
"""Index in z of the first output bias (bias_h); bias of output channel c: + c."""
KIND_ORDER = {"air_data": 0, "altitude": 1, "attitude": 2, "imu": 3}
"""Order of samples with equal stamps: measurements first, in this order, then the IMU."""

GAP_INPUT_SIGMA = np.array([5.0, 5.0, 5.0, 0.3, 0.3, 5.0])
"""Over an IMU gap (> imu_gap_max) the held input is wrong by an unknown amount: the
states' variance grows by (GAP_INPUT_SIGMA * gap)^2 (u, v, w: m/s^2; theta, phi: rad/s;
h: m/s), so the estimate coasts without dragging the instrument errors."""

_CHANNELS = {"air_data": np.array([CH_V, CH_ALPHA, CH_BETA]), "altitude": np.array([CH_H]),
             "attitude": np.array([CH_THETA, CH_PHI])}
"""Output channels of each measurement kind (read-only, shared)."""
for _ch in _CHANNELS.values():
    _ch.flags.writeable = False

MAX_QUEUED_MEASUREMENTS = 1000
"""Measurements waiting for an IMU sample beyond this many are dropped (counted)."""


class Estimate:
    """One estimate: time t (s), augmented state z (24,), FRD body axes, SI units.

    t is the stamp of the input sample the estimate stands at (the estimator's times are
    always its inputs' stamps, assigned, never computed): a stamps.Stamp when the inputs
    carry one, so :attr:`stamp_ns` is exactly that message's header stamp.

    imu_meas / imu_corrected: (ax, ay, az, p, q, r) FRD; psi: last measured heading
    (rad, NED, from north clockwise) or nan.  The covariance `P` (24x24) and
    `imu_corrected_cov` (6x6) are computed on first use, which must happen before
    the estimator changes again (e.g. inside the on_estimate callback); later use
    raises RuntimeError rather than return another step's covariance.
    """

    __slots__ = ("_P", "_corr", "_cov", "_owner", "_sigma", "_var", "_version", "imu_meas",
                 "psi", "t", "z")

    def __init__(self, t: float, z: np.ndarray, P: np.ndarray, psi: float,
                 imu_meas: np.ndarray, imu_corrected: np.ndarray,
                 imu_corrected_cov: np.ndarray) -> None:
        self.t, self.z, self.psi = t, z, psi
        self.imu_meas, self._corr = imu_meas, imu_corrected
        self._P: np.ndarray | None = P
        self._cov: np.ndarray | None = imu_corrected_cov
        self._var = np.diagonal(P).copy()
        self._sigma: np.ndarray | None = None
        self._owner: FlightEstimator | None = None
        self._version = 0

    @classmethod
    def lazy(cls, owner: FlightEstimator, t: float, z: np.ndarray, variance: np.ndarray,
             psi: float, imu_meas: np.ndarray) -> Estimate:
        """An estimate whose covariances are computed from `owner` on first use
        (``variance``: the diagonal of P; z, variance and imu_meas are owned by the
        estimate; the corrected IMU is computed from them on first use)."""
        e = cls.__new__(cls)
        e.t, e.z, e._var, e.psi, e.imu_meas = t, z, variance, psi, imu_meas
        e._P = e._cov = e._sigma = e._corr = None
        e._owner, e._version = owner, owner.version
        return e

    @property
    def stamp_ns(self) -> int:
        """The time in integer nanoseconds: exact for a Stamp t, else rounded from t."""
        return stamp_ns(self.t)

    @property
    def imu_corrected(self) -> np.ndarray:
        """The IMU sample (ax, ay, az, p, q, r; FRD) with the estimated biases and scale
        factors removed: (measured - bias) / (1 + scale)."""
        if self._corr is None:
            z = self.z
            self._corr = corrected_imu(self.imu_meas, z[N_STATE : N_STATE + N_INPUT],
                                       z[N_STATE + N_INPUT : N_STATE + 2 * N_INPUT])
        return self._corr

    def sigma(self) -> np.ndarray:
        """One-sigma of every augmented element (sqrt of the diagonal of P)."""
        if self._sigma is None:
            self._sigma = np.sqrt(np.maximum(self._var, 0.0))
        return self._sigma

    def variance(self) -> np.ndarray:
        """The diagonal of P (sigma() = sqrt(max(variance(), 0)))."""
        return self._var

    @property
    def P(self) -> np.ndarray:
        """Covariance of z (24x24)."""
        if self._P is None:
            o = self._owner
            if o is None or o.version != self._version or o.filter is None:
                raise RuntimeError("Estimate.P used after the estimator moved on")
            self._P = o.filter.covariance()
        return self._P

    @property
    def imu_corrected_cov(self) -> np.ndarray:
        """Covariance (6x6, FRD) of the corrected IMU: noise plus bias/scale uncertainty."""
        if self._cov is None:
            P = self.P
            assert self._owner is not None
            self._cov = self._owner.corrected_imu_cov(P, self.z, self.imu_corrected)
        return self._cov


class _Pending(NamedTuple):
    """A measurement waiting for the IMU sample that follows it (sorted by (t, order))."""

    t: float
    order: int  # KIND_ORDER[kind]
    kind: str
    channels: np.ndarray
    y: np.ndarray
    r: np.ndarray  # noise variances of the channels


_pending_key = operator.itemgetter(0, 1)


@dataclass
class Counters:
    """Counts of what the estimator did with its input, by reason."""

    imu_steps: int = 0
    updates: dict[str, int] = field(default_factory=dict)
    rejected_gate: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)
    imu_gaps: int = 0
    longest_imu_gap_s: float = 0.0
    refused_nonfinite: int = 0
    relinearized: int = 0
    """Background relinearizations swapped in (background_relinearize.py)."""
    relinearize_rejected: int = 0
    """Background relinearizations refused: they fitted the measurements worse."""

    def bump(self, table: dict[str, int], key: str, n: int = 1) -> None:
        table[key] = table.get(key, 0) + n

    def copy(self) -> Counters:
        """An independent copy (cheaper than deepcopy)."""
        c = Counters.__new__(Counters)
        d = c.__dict__
        d.update(self.__dict__)
        d["updates"] = self.updates.copy()
        d["rejected_gate"] = self.rejected_gate.copy()
        d["skipped"] = self.skipped.copy()
        return c


class _Model(AircraftModel):
    """The aircraft model plus its fused compiled EKF time update (``propagate_covariance``,
    used by filters that support it: propagate() and P = A P A^T + Gamma diag(q) Gamma^T
    in one call, models/_jit.py)."""

    def propagate_covariance(self, z: np.ndarray, P: np.ndarray, u: np.ndarray, dt: float,
                             fixed: np.ndarray, fixed_value: np.ndarray) -> bool:
        """z, P <- the time update over dt, in place; False (untouched) if refused."""
        self._altitude_walk(z)
        return bool(_jit.propagate_covariance_kernel(
            z, P, u, dt, self.g, self.input_var, self._pn_idx, self._pn_var, self._rw_idx,
            self._rw_var, fixed, fixed_value))

    def linearized_propagate_covariance(self, z: np.ndarray, z_ref: np.ndarray, P: np.ndarray,
                                        u: np.ndarray, dt: float, fixed: np.ndarray,
                                        fixed_value: np.ndarray) -> bool:
        """The same linearized about z_ref (relinearize.LinearizedProcess), in place."""
        self._altitude_walk(z_ref)
        return bool(_jit.linearized_propagate_covariance_kernel(
            z, z_ref, P, u, dt, self.g, self.input_var, self._pn_idx, self._pn_var,
            self._rw_idx, self._rw_var, fixed, fixed_value))


class _Outputs(AircraftOutputs):
    """The aircraft outputs plus ``innovation`` (predict and residual in one compiled call,
    models/_jit.py), which Filter.update uses when present."""

    def innovation(self, z: np.ndarray, y: np.ndarray,
                   channels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(y - y_pred with angles wrapped, H) for channel indices into OUTPUT_NAMES."""
        return _jit.innovation_kernel(z, y, channels, N_STATE, N_AUG - N_OUTPUT)


class FlightEstimator:
    """Joint flight-state and instrument-error estimator (pure numpy, no ROS)."""

    def __init__(self, params: dict[str, Any],
                 reference: ReferenceTrajectory | None = None) -> None:
        """``reference``: linearize the models about this trajectory instead of the running
        estimate (the offline relinearized pass, relinearize.py); None: a normal filter."""
        self.params = dict(params)
        self.reference = reference
        self.on_predicted: Callable[[float, np.ndarray], None] | None = None
        """Optional hook called after every time update with (t, z): the predicted state
        at t, before any measurement at t (relinearize.run_passes records its reference)."""
        self.emit_estimates = True
        """False: on_imu returns None instead of an Estimate (a background pass, whose
        estimates nobody reads; its state is taken from the filter at the swap)."""
        p = self.params
        self.model = (_Model if _jit.HAVE_NUMBA else AircraftModel)(
            p["gravity"],
            self._vec("noise.", INPUT_NAMES),
            self._vec("process_noise.", STATE_NAMES),
            self._vec("random_walk.", ERROR_NAMES),
            float(p.get("altitude_scale_sigma", 0.0)),
        )
        self.measurement = _Outputs() if _jit.HAVE_NUMBA else AircraftOutputs()
        self._set_r_var()
        self._gap_max = float(p["imu_gap_max"])
        self._min_airspeed = float(p["min_airspeed"])
        self._set_installation()
        self._jacobian_reset = float(p["jacobian_reset_interval"])
        self._lagged: LaggedJacobianOutputs | None = None
        # background relinearization of the flight's start (background_relinearize.py):
        # never inside a relinearized pass, which is one itself
        self._relin_after = float(p.get("relinearize_after", 0.0)) if reference is None else 0.0
        self._relin_speed = int(p.get("relinearize_speed", 3))
        self.filter = None
        self.counters = Counters()
        self.nis_history: list[tuple[float, str, float, int]] = []
        self.on_update: Callable[[float, str, np.ndarray, np.ndarray, Any], None] | None = None
        """Optional hook called after every measurement update with
        (t, kind, channels, y, UpdateResult) (the replay records innovations with it)."""
        self.reset()

    # ------------------------------------------------------------------ set-up
    def _vec(self, prefix: str, names: tuple[str, ...]) -> np.ndarray:
        return np.array([float(self.params[prefix + n]) for n in names])

    def _set_installation(self) -> None:
        """The measurement corrections for the sensor installation (air_data_position.*,
        delay.*, altitude_isa_deviation) from the parameters."""
        p = self.params
        # FLU (the parameters) -> FRD; None: at the IMU, no correction
        x, y, z = (float(p.get("air_data_position." + c, 0.0)) for c in "xyz")
        self._air_pos = np.array([x, -y, -z]) if (x, y, z) != (0.0, 0.0, 0.0) else None
        self._delay = {k: float(p.get("delay." + k, 0.0)) for k in _CHANNELS}
        self._isa_dT = float(p.get("altitude_isa_deviation", 0.0))

    def _set_r_var(self) -> None:
        self.r_var = self._vec("noise.", OUTPUT_NAMES) ** 2
        self._r_kind = {k: self.r_var[ch] for k, ch in _CHANNELS.items()}

    def reset(self) -> None:
        """Forget the estimate; the next samples initialize it again."""
        self.filter = None
        self.version = getattr(self, "version", 0) + 1
        self.t: float | None = None  # time of the estimate (last IMU sample processed)
        self._imu_last: np.ndarray | None = None
        self._imu_last_t: float | None = None
        self._queue: list[_Pending] = []
        self._latest: dict[str, tuple[float, np.ndarray]] = {}
        self.psi = math.nan
        self._t_init: float | None = None
        on = self._relin_after > 0.0
        self._log = bg.Log(self.params) if on else None
        self._recorder = bg.ReferenceRecorder() if on else None
        self._job: bg.BackgroundRelinearization | None = None

    def relinearization_status(self) -> str:
        """The background relinearization (background_relinearize.py): ``off``,
        ``waiting`` (until relinearize_after s after initialization), ``running``, or
        ``done N`` (N swapped in so far; 0: it failed, nothing was changed), with
        ``, M rejected`` when M were refused (they fitted the measurements worse)."""
        job = self._job
        if job is not None and job.running:
            return "running"
        if self._log is not None and job is None:
            return "waiting"
        if self._relin_after <= 0.0:
            return "off"
        c = self.counters
        return f"done {c.relinearized}" + (
            f", {c.relinearize_rejected} rejected" if c.relinearize_rejected else "")

    @property
    def initialized(self) -> bool:
        return self.filter is not None

    def set_param(self, name: str, value: Any) -> None:
        """Apply a (validated) parameter change while running."""
        self.params[name] = value
        if self._log is not None:
            self._log.add_param(name, value)
        if name.startswith(("noise.", "process_noise.", "random_walk.")):
            self.model.set_noise(
                self._vec("noise.", INPUT_NAMES),
                self._vec("process_noise.", STATE_NAMES),
                self._vec("random_walk.", ERROR_NAMES),
            )
            self._set_r_var()
        elif name == "imu_gap_max":
            self._gap_max = float(value)
        elif name == "min_airspeed":
            self._min_airspeed = float(value)
        elif name.startswith(("air_data_position.", "delay.")) or (
                name == "altitude_isa_deviation"):
            self._set_installation()
        elif name == "altitude_scale_sigma":
            self.model.set_altitude_scale_sigma(float(value))
        elif name == "gate_sigma" and self.filter is not None:
            self.filter.gate_sigma = float(value)
        elif name.startswith("estimate.") and self.filter is not None:
            self.version += 1
            err = name.split(".", 1)[1]
            self.filter.set_fixed(
                AUG_INDEX[err], not bool(value), sigma=float(self.params["prior_sigma." + err])
            )

    # ------------------------------------------------------------ checkpoints
    def checkpoint(self) -> dict[str, Any]:
        """A copy of everything that evolves (for re-sequencing late samples)."""
        f = self.filter
        return {
            "filter": None if f is None else f.snapshot(),
            "filter_counters": None if f is None else dict(f.counters),
            "t": self.t,
            "imu_last": self._imu_last,
            "imu_last_t": self._imu_last_t,
            "queue": list(self._queue),
            "latest": dict(self._latest),
            "psi": self.psi,
            "counters": self.counters.copy(),
            "n_nis": len(self.nis_history),
            "lagged": None if self._lagged is None else self._lagged.state(),
            "t_init": self._t_init,
            "relin": None if self._log is None else (
                len(self._log), self._recorder.checkpoint(), self._job,
                None if self._job is None else self._job.checkpoint()),
        }

    def restore(self, cp: dict[str, Any]) -> None:
        """Return to a checkpoint (the filter object and the models are kept)."""
        self.version += 1
        if cp["filter"] is None:
            self.filter = None
        else:
            assert self.filter is not None
            self.filter.restore(cp["filter"])
            self.filter.counters.clear()
            self.filter.counters.update(cp["filter_counters"])
        self.t = cp["t"]
        self._imu_last = cp["imu_last"]
        self._imu_last_t = cp["imu_last_t"]
        self._queue = list(cp["queue"])
        self._latest = dict(cp["latest"])
        self.psi = cp["psi"]
        self.counters = cp["counters"].copy()
        del self.nis_history[cp["n_nis"] :]
        if self._lagged is not None and cp["filter"] is not None:
            self._lagged.set_state(cp["lagged"])
        self._t_init = cp["t_init"]
        relin = cp["relin"]
        if relin is not None:
            n, rec_cp, job, job_cp = relin
            if self._log is None:  # dropped: only after the job ended, long enough ago
                if job is None or job.running:
                    raise RuntimeError("restore to before the background relinearization "
                                       "ended, after its log was dropped")
            else:
                self._log.truncate(n)
                self._recorder.restore(rec_cp)
                self._job = job
                if job is not None:
                    job.restore(job_cp)

    # ------------------------------------------------------------------ input
    def on_imu(self, t: float, imu_frd: np.ndarray) -> Estimate | None:
        """IMU sample at t (FRD specific force m/s^2, rates rad/s): propagate; the estimate.

        t: the sample's stamp in seconds; a stamps.Stamp (float seconds with the exact
        integer nanoseconds) is kept as the estimate's time, so the Estimate's stamp_ns
        is the message's header stamp exactly."""
        log = self._log
        if log is None:
            return self._on_imu(t, imu_frd)
        imu = np.asarray(imu_frd, float)
        log.add(bg.IMU, t, imu)
        e = self._on_imu(t, imu)
        if self.filter is not None:
            version = self.version
            self._background()
            if e is not None and self.version != version:
                e = self.estimate()  # the relinearized state was swapped in
        return e

    def _background(self) -> None:
        """Start, advance or end the background relinearization (after an IMU step)."""
        job = self._job
        if job is None:
            if self.t is None or self._t_init is None or self.t - self._t_init < self._relin_after:
                return
            assert self._log is not None and self._recorder is not None
            job = self._job = bg.BackgroundRelinearization(
                self, self._log, self._recorder, self._relin_speed)
        if job.running:
            job.step(self)
        elif job.finished_before(self.t, float(self.params["reorder_window"])):
            self._log = None  # done: no checkpoint the sequencer keeps can need them
            self._recorder = None
            self._job = None

    def _on_imu(self, t: float, imu_frd: np.ndarray) -> Estimate | None:
        imu = np.asarray(imu_frd, float)
        initializing = self.filter is None
        if initializing:
            self._imu_last, self._imu_last_t = imu, t
            self._try_initialize(t)
            if self.filter is None:
                self.counters.bump(self.counters.skipped, "imu_before_init")
                return None
        prev, prev_t = self._imu_last, self._imu_last_t
        assert prev is not None and prev_t is not None and self.t is not None
        span = t - prev_t
        gap = span > self._gap_max
        if gap:
            self.counters.imu_gaps += 1
            self.counters.longest_imu_gap_s = max(self.counters.longest_imu_gap_s, span)
            # over a gap the input is unknown: widen the state's process noise so that
            # var grows by (GAP_INPUT_SIGMA * span)^2 and the measurements in and after
            # the gap correct the states, not the instrument errors
            pn = self._vec("process_noise.", STATE_NAMES)
            self.model.set_noise(self._vec("noise.", INPUT_NAMES),
                                 np.sqrt(pn**2 + GAP_INPUT_SIGMA**2 * span),
                                 self._vec("random_walk.", ERROR_NAMES))
        # the input over a sub-interval: the two bounding samples interpolated at its middle
        # (over a gap, or with no span: coast on the last sample)
        interp = not gap and span > 0.0
        try:
            # measurements stamped up to t, in stamp order
            queue = self._queue
            if queue:
                if len(queue) > 1:
                    queue.sort(key=_pending_key)  # stable: arrival order on equal keys
                n_due = 0
                for m in queue:
                    if m.t > t:
                        break
                    n_due += 1
                if n_due:
                    if n_due == len(queue):  # the common case: all of them
                        self._queue = []
                    else:
                        self._queue = queue[n_due:]
                        queue = queue[:n_due]
                    for m in queue:
                        tm_ = m.t
                        if tm_ > self.t:
                            t0 = self.t
                            tm = 0.5 * (t0 + tm_)
                            u = prev + ((tm - prev_t) / span) * (imu - prev) if interp else prev
                            self._propagate(t0, tm_, u)
                        delay = self._delay[m.kind]
                        moved = self._air_pos is not None and m.kind == "air_data"
                        if moved or delay:  # the rates (and forces) at the stamp
                            u = prev + ((tm_ - prev_t) / span) * (imu - prev) if interp else prev
                            if moved:
                                m = self._air_data_at_imu(m, u)
                            if delay:
                                m = self._on_time(m, u, delay)
                        self._apply(m)
            t0 = self.t
            if t > t0:
                tm = 0.5 * (t0 + t)
                u = prev + ((tm - prev_t) / span) * (imu - prev) if interp else prev
                self._propagate(t0, t, u)
        finally:
            if gap:
                self.model.set_noise(self._vec("noise.", INPUT_NAMES), pn,
                                     self._vec("random_walk.", ERROR_NAMES))
        self._imu_last, self._imu_last_t = imu, t
        self.counters.imu_steps += 1
        if self.t == t:  # at this sample's time (maybe reached at a measurement's equal
            self.t = t   # stamp): the estimate carries the IMU message's own stamp
        elif not initializing and t < self.t:
            # only just after an initialization at a measurement newer than this sample:
            # the estimate is still ahead of it, so there is no new estimate to report
            # (reporting it again would repeat a stamp that is not this sample's)
            self.counters.bump(self.counters.skipped, "imu_behind_estimate")
            return None
        return self.estimate() if self.emit_estimates else None

    def on_air_data(self, t: float, V: float, alpha: float, beta: float) -> None:
        """Air data at t: true airspeed (m/s), alpha, beta (rad); NaN = not measured."""
        if self._log is not None:
            self._log.add(bg.AIR, t, (V, alpha, beta))
        if math.isfinite(V) and V < self._min_airspeed:
            # alpha and beta are meaningless at low airspeed
            if math.isfinite(alpha) or math.isfinite(beta):
                self.counters.bump(self.counters.skipped, "alpha_beta_low_airspeed")
            alpha = beta = math.nan
        self._measurement(t, "air_data", (V, alpha, beta))

    def on_altitude(self, t: float, h: float) -> None:
        """Pressure altitude h (m, up) at t."""
        if self._log is not None:
            self._log.add(bg.ALT, t, h)
        if self._isa_dT and math.isfinite(h):  # pressure altitude -> height (ISA + dT)
            h = float(height_from_pressure_altitude(h, self._isa_dT))
        self._measurement(t, "altitude", (h,))

    def on_attitude(self, t: float, theta: float, phi: float, psi: float = math.nan) -> None:
        """Measured pitch, roll (and heading) (rad, aerospace ZYX Euler of FRD in NED) at t."""
        if self._log is not None:
            self._log.add(bg.ATT, t, (theta, phi, psi))
        self.psi = psi
        self._measurement(t, "attitude", (theta, phi))

    # --------------------------------------------------------------- internals
    def _measurement(self, t: float, kind: str, values: tuple[float, ...]) -> None:
        """Queue (or, before initialization, keep) the finite channels of a measurement."""
        channels = _CHANNELS[kind]
        y = np.array(values, float)
        if all(map(math.isfinite, values)):
            r = self._r_kind[kind]
        else:
            ok = np.isfinite(y)
            if not ok.any():
                self.counters.bump(self.counters.skipped, kind + "_empty")
                return
            channels, y = channels[ok], y[ok]
            r = self.r_var[channels]
        if self.filter is None:
            self._latest[kind] = (t, np.concatenate([channels, y]))
            self._try_initialize(t)
            return
        assert self.t is not None
        if t < self.t:
            # older than the estimate: the sequencer re-sequences within its window
            self.counters.bump(self.counters.skipped, kind + "_before_estimate")
            return
        if len(self._queue) >= MAX_QUEUED_MEASUREMENTS:
            self._queue.pop(0)
            self.counters.bump(self.counters.skipped, "queue_overflow")
        self._queue.append(_Pending(t, KIND_ORDER[kind], kind, channels, y, r))

    def _propagate(self, t0: float, t1: float, u: np.ndarray) -> None:
        f = self.filter
        assert f is not None
        self.version += 1
        if self.reference is not None:
            self.reference.now = t0
        dt = t1 - t0
        if self._lagged is not None:
            self._lagged.advance(f.z_view(), u, dt)  # copies what it keeps
        if not f.predict(u, dt):
            self.counters.refused_nonfinite += 1
        self.t = t1
        if self._recorder is not None and self._job is None:
            self._recorder.add(t1, f.z_view(), f)  # copies it
        if self.on_predicted is not None:
            self.on_predicted(t1, f.z)

    def _air_data_at_imu(self, m: _Pending, imu: np.ndarray) -> _Pending:
        """The air data of m moved from the sensor (air_data_position) to the IMU, where the
        model's u, v, w are: minus omega x r, with the rates of the IMU sample at m.t
        corrected by the estimated gyro errors; the estimated output biases are taken
        off before and put back after; unmeasured channels are filled from the estimate."""
        assert self.filter is not None and self._air_pos is not None
        z = self.filter.z_view()
        b, s = N_STATE, N_STATE + N_INPUT
        omega = (imu[3:6] - z[b + 3 : b + 6]) / (1.0 + z[s + 3 : s + 6])
        col = m.channels - CH_V  # V, alpha, beta -> 0, 1, 2
        bias = z[_OUTPUT_BIAS0 + m.channels]
        at_sensor = air_data_moved(air_data_from_air_velocity(z[0:3]), omega, self._air_pos)
        at_sensor[col] = m.y - bias
        y = air_data_moved(at_sensor, omega, -self._air_pos)[col] + bias
        return m._replace(y=y)

    def _on_time(self, m: _Pending, imu: np.ndarray, delay: float) -> _Pending:
        """m taken forward from t - delay (when it was measured) to its stamp t, to first
        order: y + delay * dy/dt, dy/dt of the outputs (eq. 21) along eq. 19 at the estimate
        with the IMU sample at t corrected by the estimated errors (delay.* parameters)."""
        assert self.filter is not None
        z = self.filter.z_view()
        b, s = N_STATE, N_STATE + N_INPUT
        x = z[:N_STATE]
        imu_true = corrected_imu(imu, z[b:s], z[s : s + N_INPUT])
        return m._replace(y=m.y + delay * output_rates(x, imu_true, self.model.g)[m.channels])

    def _apply(self, m: _Pending) -> None:
        assert self.filter is not None
        self.version += 1
        t, _, kind, channels, y, r = m
        if self.reference is not None:
            self.reference.now = t
        res = self.filter.update(y, channels, r)
        c = self.counters
        accepted = res.accepted
        n_ok = accepted.tolist().count(True)  # cheaper than np.count_nonzero for a few
        if n_ok < accepted.size:
            c.bump(c.rejected_gate, kind, accepted.size - n_ok)
        if res.applied:
            c.bump(c.updates, kind)
            hist = self.nis_history
            hist.append((t, kind, float(res.nis), n_ok))
            if len(hist) > 100_000:
                del hist[:50_000]
        if self.on_update is not None:
            self.on_update(t, kind, channels, y, res)

    def _try_initialize(self, t: float) -> None:
        need = ("air_data", "attitude", "altitude")
        if self._imu_last is None or any(k not in self._latest for k in need):
            return
        p = self.params
        b0 = np.array([float(p["initial." + n]) for n in ERROR_NAMES])
        y = np.full(6, math.nan)
        r = self.r_var.copy()
        for kind in need:
            data = self._latest[kind][1]
            n = data.size // 2
            ch = data[:n].astype(int)
            y[ch] = data[n:]
        out_bias = b0[12:]
        prior_out = np.array([float(p["prior_sigma." + n]) ** 2 for n in ERROR_NAMES[12:]])
        air_complete = bool(np.isfinite(y[CH_V : CH_BETA + 1]).all())
        # unmeasured alpha/beta: a loose guess
        if not math.isfinite(y[CH_ALPHA]):
            y[CH_ALPHA], r[CH_ALPHA], prior_out[CH_ALPHA] = 0.05 + out_bias[CH_ALPHA], 0.2**2, 0.0
        if not math.isfinite(y[CH_BETA]):
            y[CH_BETA], r[CH_BETA], prior_out[CH_BETA] = out_bias[CH_BETA], 0.2**2, 0.0
        if not math.isfinite(y[CH_V]):
            return
        yt = y - out_bias  # measured minus believed bias
        if self._air_pos is not None and air_complete:  # from the sensor to the IMU
            imu = self._imu_last
            omega = (imu[3:6] - b0[3:6]) / (1.0 + b0[9:12])
            yt[CH_V : CH_BETA + 1] = air_data_moved(yt[CH_V : CH_BETA + 1], omega,
                                                    -self._air_pos)
        h, V, al, be, th, ph = yt
        ca, sa, cb, sb = math.cos(al), math.sin(al), math.cos(be), math.sin(be)
        x0 = np.array([V * ca * cb, V * sb, V * sa * cb, th, ph, h])
        # x0 = g(y - b): covariance of x0 and its cross-covariance with the output biases
        Jg = np.zeros((N_STATE, 6))
        Jg[0, CH_V], Jg[0, CH_ALPHA], Jg[0, CH_BETA] = ca * cb, -V * sa * cb, -V * ca * sb
        Jg[1, CH_V], Jg[1, CH_BETA] = sb, V * cb
        Jg[2, CH_V], Jg[2, CH_ALPHA], Jg[2, CH_BETA] = sa * cb, V * ca * cb, -V * sa * sb
        Jg[3, CH_THETA] = Jg[4, CH_PHI] = Jg[5, CH_H] = 1.0
        extra = np.array([float(p["initial_sigma." + s]) for s in STATE_NAMES]) ** 2
        P0 = np.zeros((N_AUG, N_AUG))
        P0[:N_STATE, :N_STATE] = Jg @ np.diag(r + prior_out) @ Jg.T + np.diag(extra)
        prior = np.array([float(p["prior_sigma." + n]) ** 2 for n in ERROR_NAMES])
        P0[N_STATE:, N_STATE:] = np.diag(prior)
        cross = -Jg * prior_out  # cov(x0, b2) = -Jg P_b2
        P0[:N_STATE, N_STATE + 12 :] = cross
        P0[N_STATE + 12 :, :N_STATE] = cross.T
        z0 = np.concatenate([x0, b0])
        t0 = max(t, *(self._latest[k][0] for k in need))
        process: Any = self.model
        measurement: Any = self.measurement
        self._lagged = None
        if self.reference is not None:  # the relinearized pass: models expanded about it
            after = None
            if math.isfinite(self.reference.valid_until) and self._jacobian_reset > 0.0:
                # relinearized up to valid_until, an ordinary filter after it
                self._lagged = after = LaggedJacobianOutputs(
                    self.measurement, self.model.g, self._jacobian_reset)
            process = LinearizedProcess(self.model, self.reference)
            measurement = LinearizedOutputs(self.measurement, self.reference, after=after)
        elif self._jacobian_reset > 0.0:  # H at a lagged reference (models/lagged.py)
            self._lagged = LaggedJacobianOutputs(
                self.measurement, self.model.g, self._jacobian_reset)
            measurement = self._lagged
        self.filter = make_filter(
            str(p["filter"]), z0, P0, process, measurement, N_STATE,
            gate_sigma=float(p["gate_sigma"]),
        )
        for i, name in enumerate(ERROR_NAMES):
            if not bool(p["estimate." + name]):
                self.filter.set_fixed(N_STATE + i, True)
        self.t = t0
        self._t_init = t0
        self._imu_last_t = t0
        self._latest.clear()
        self.version += 1

    # ----------------------------------------------------------------- output
    def estimate(self) -> Estimate | None:
        """The current estimate, or None before initialization."""
        if self.filter is None or self.t is None or self._imu_last is None:
            return None
        f = self.filter
        return Estimate.lazy(self, self.t, f.z, f.variance(), self.psi, self._imu_last.copy())

    def corrected_imu_cov(self, P: np.ndarray, z: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Covariance of the corrected IMU a = (m - b) / (1 + s): noise + (b, s) uncertainty."""
        return corrected_imu_covariance(P, z, a, self.model.input_var)


_DIAG6 = np.arange(N_INPUT)


def warm_up(params: dict[str, Any]) -> int:
    """Compile (or load from numba's cache) every kernel the estimator uses, the
    background relinearization's included, on a synthetic 0.3 s level flight: so that
    none is compiled mid-flight (the node calls it before it subscribes). Returns the
    number of background relinearizations swapped in (1 when it all ran)."""
    from .stamps import from_sec_nsec

    p = dict(params, relinearize_after=0.05, relinearize_speed=3)
    est = FlightEstimator(p)
    base = 1_000_000_000_000_000_000
    for k in range(60):
        t = from_sec_nsec(*divmod(base + k * 5_000_000, 10**9))
        if k % 4 == 0:
            est.on_air_data(t, 60.0, 0.05, 0.0)
            est.on_altitude(t, 1000.0)
            est.on_attitude(t, 0.05, 0.0, 0.3)
        est.on_imu(t, np.array([0.49, 0.0, -9.79, 0.0, 0.0, 0.0]))
    return est.counters.relinearized


def corrected_imu_covariance(P: np.ndarray, z: np.ndarray, a: np.ndarray,
                             input_var: np.ndarray) -> np.ndarray:
    """Covariance (6x6, FRD) of the corrected IMU a = (m - b) / (1 + s) of estimate (z, P).

    J P_bs J^T + diag(input_var / (1 + s)^2), J = [diag(-1 / (1 + s)), diag(-a / (1 + s))],
    computed elementwise; works on stacks of estimates too (P (..., 24, 24), z (..., 24),
    a (..., 6) -> (..., 6, 6)) with the same numbers.
    """
    b0, s0 = N_STATE, N_STATE + N_INPUT
    inv = 1.0 / (1.0 + z[..., s0 : s0 + N_INPUT])
    ai, aj = a[..., :, None], a[..., None, :]
    Pbb = P[..., b0:s0, b0:s0]
    Pbs = P[..., b0:s0, s0 : s0 + N_INPUT]
    Psb = P[..., s0 : s0 + N_INPUT, b0:s0]
    Pss = P[..., s0 : s0 + N_INPUT, s0 : s0 + N_INPUT]
    cov = (Pbb + Pbs * aj + ai * Psb + ai * aj * Pss) * (inv[..., :, None] * inv[..., None, :])
    cov[..., _DIAG6, _DIAG6] += input_var * inv * inv
    return 0.5 * (cov + np.swapaxes(cov, -1, -2))
