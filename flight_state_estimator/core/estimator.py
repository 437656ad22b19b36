"""FlightEstimator: the aircraft model and a generic filter, driven by plain samples.

Times are seconds (header stamps), vectors are FRD body axes, SI units.  The
estimator initializes itself from the first air data, attitude and altitude
samples, propagates on IMU samples (the input over an interval is the linear
interpolation of the two IMU samples that bound it, evaluated at the middle of
the sub-interval) and applies measurements at their own stamps: a measurement
is held until the IMU sample that follows it, so that the state can be
propagated exactly to its stamp.

About 1,100 lines, one class and its checkpoint: FlightEstimator is one state machine
over one filter (initialize, propagate, queue and apply measurements, restart, the background
relinearization's bookkeeping, checkpoints for the sequencer), whose parts share that
state at every step. What does not need it lives beside it: estimate.py (the outputs and
counters), initial.py (a start's motion states), health.py, noise.py, screen.py,
verdict.py, background_relinearize.py.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from . import _stats_jit, jit
from . import background_relinearize as bg
from .estimate import MAX_EVENTS, Counters, Estimate, corrected_imu_covariance
from .filters import make_filter
from .filters.base import FilterState
from .health import InnovationHealth
from .initial import initial_motion_state
from .models.aircraft import (
    AircraftModel,
    AircraftOutputs,
    air_data_from_air_velocity,
    air_data_moved,
    measured_output_rates,
    measured_outputs,
    true_outputs,
)
from .models.atmosphere import height_from_pressure_altitude
from .models.compiled import CompiledAircraftModel, CompiledAircraftOutputs
from .models.earth import earth_rate_body, imu_without_earth
from .models.lagged import LaggedJacobianOutputs
from .names import (
    AUG_INDEX,
    CH_V,
    ERROR_NAMES,
    G_STATIC,
    INPUT_NAMES,
    INPUT_SCALE_NAMES,
    KIND_OUTPUTS,
    N_AUG,
    N_INPUT,
    N_STATE,
    OUTPUT_INDEX,
    OUTPUT_NAMES,
    STATE_NAMES,
    STATIC_ALPHA0,
)
from .noise import NoiseEstimator
from .reference import LinearizedOutputs, LinearizedProcess, ReferenceTrajectory
from .screen import ImuScreen, Plausibility
from .verdict import Facts

KIND_ORDER = {"air_data": 0, "altitude": 1, "attitude": 2, "imu": 3}
"""Order of samples with equal stamps: measurements first, in this order, then the IMU."""

_CHANNELS = {k: np.array([OUTPUT_INDEX[o] for o in outs]) for k, outs in KIND_OUTPUTS.items()}
"""Output channels of each measurement kind (read-only, shared)."""
for _ch in _CHANNELS.values():
    _ch.flags.writeable = False
_IMU_SCALE = np.array([AUG_INDEX[n] for n in INPUT_SCALE_NAMES])
"""The IMU's scale errors (ax ... r) in the augmented state."""

MAX_QUEUED_MEASUREMENTS = 1000
"""Measurements waiting for an IMU sample beyond this many are dropped (counted)."""
NOISE_CLIP_SIGMA = 5.0
"""Innovations enter the noise estimate clipped at the gate, or at this many sigmas when
the gate is off."""
RELINEARIZE_ROUNDS = 2
"""Background relinearizations of each start: at relinearize_after s, then at
RELINEARIZE_GROWTH times that (the first serves short maneuvers, the second covers the
first maneuvers of a longer flight)."""
RELINEARIZE_GROWTH = 3.0

_LOG_KIND = {"air_data": bg.AIR, "altitude": bg.ALT, "attitude": bg.ATT}
"""Measurement kind -> the background log's entry kind."""
IMU_VARIANCE = "_imu_message_variance"
"""The name under which set_imu_variance's changes are logged for the background pass."""


class _Pending(NamedTuple):
    """A measurement waiting for the IMU sample that follows it (sorted by (t, order))."""

    t: float
    order: int  # KIND_ORDER[kind]
    kind: str
    channels: np.ndarray
    y: np.ndarray
    raw: tuple[float, ...]  # the values as they came in (on_air_data's, ...)


_pending_key = operator.itemgetter(0, 1)


@dataclass(slots=True)
class Checkpoint:
    """Everything of a FlightEstimator that evolves, as a value (FlightEstimator.checkpoint,
    .restore: the sequencer re-sequences late samples with these). ``extra``: what a
    subclass adds (oem_record.RecordingEstimator)."""

    filter: FilterState | None
    """The filter's snapshot (None before the first initialization or after a restart)."""
    filter_counters: dict[str, int] | None
    spare_counters: dict[str, int] | None
    t: float | None
    imu_last: np.ndarray | None
    imu_last_t: float | None
    queue: list[_Pending]
    latest: dict[str, Any]
    psi: float
    counters: Counters
    health: np.ndarray
    n_nis: int
    """The length of nis_history (restore truncates it)."""
    lagged: Any
    t_init: float | None
    carry: Any
    rejected_since: dict[int, float]
    lockout: str | None
    screen: Any
    plausibility: Any
    gap_aiding: Any
    noise: Any
    relin: tuple[Any, ...] | None
    """The background relinearization: (log length, recorder checkpoint, job, its
    checkpoint, round), None without one."""
    extra: Any = None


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
        self.on_event: Callable[[str, str], None] | None = None
        """Optional hook called with (kind, text) on an event worth a log line (a forward
        time jump); the Sequencer sets it to pass them on."""
        p = self.params
        self.model = (CompiledAircraftModel if jit.enabled() else AircraftModel)(
            p["gravity"],
            self._vec("noise.", INPUT_NAMES),
            self._vec("process_noise.", STATE_NAMES),
            self._vec("random_walk.", ERROR_NAMES),
            float(p["altitude_scale_sigma"]),
        )
        self.measurement = CompiledAircraftOutputs() if jit.enabled() else AircraftOutputs()
        self._noise = (NoiseEstimator(self._vec("noise.", OUTPUT_NAMES) ** 2,
                                      float(p["adapt_noise_prior"]),
                                      float(p["adapt_noise_window"]))
                       if bool(p["adapt_noise"]) else None)
        """The measurement noise estimated from the updates (core/noise.py), or None."""
        self._reacquire_after = float(p["reacquire_after"])
        self.health = InnovationHealth(len(OUTPUT_NAMES))
        """Statistics of the innovations per output channel (core/health.py)."""
        self._rates: np.ndarray | None = None
        self._rates_key: Any = None
        """The output rates at an IMU step and that step's time (_rates_now)."""
        self._imu_var = np.full(N_INPUT, math.nan)
        """The IMU noise variances of the messages' covariances (set_imu_variance); NaN:
        noise.<k>."""
        self._set_use()
        self._set_r_var()
        self._gap_max = float(p["imu_gap_max"])
        self._jump_forward = float(p["time_jump_forward"])
        self.screen_imu = bool(p["screen_imu"])
        """Drop stuck and spiking IMU samples (core/screen.py; the background pass, fed
        the screened samples, does not screen again)."""
        self.plausibility = Plausibility()
        """Whole-flight plausibility statistics (core/screen.py) for the verdict."""
        self._min_airspeed = float(p["min_airspeed"])
        self._set_installation()
        self._jacobian_reset = float(p["jacobian_reset_interval"])
        self._window = float(p["reorder_window"])
        self._lagged: LaggedJacobianOutputs | None = None
        # background relinearization of the flight's start (background_relinearize.py):
        # never inside a relinearized pass, which is one itself
        self._relin_after = float(p["relinearize_after"]) if reference is None else 0.0
        self._relin_speed = int(p["relinearize_speed"])
        self._shed = False
        """The background relinearization was shed (shed_background)."""
        self.filter = None
        self.counters = Counters()
        self._t_first: float | None = None
        """Time of the first initialization (s)."""
        self.nis_history: list[tuple[float, str, float, int]] = []
        self.on_update: Callable[[float, str, np.ndarray, np.ndarray, Any], None] | None = None
        """Optional hook called after every measurement update with
        (t, kind, channels, y, UpdateResult) (the replay records innovations with it)."""
        self.version = 0
        """Bumped by every change of the estimate (Estimate.P checks it)."""
        self._queue: list[_Pending] = []
        self._latest: dict[str, tuple[float, np.ndarray, tuple[float, ...]]] = {}
        self.reset()

    # ------------------------------------------------------------------ set-up
    def _vec(self, prefix: str, names: tuple[str, ...]) -> np.ndarray:
        return np.array([float(self.params[prefix + n]) for n in names])

    def _set_installation(self) -> None:
        """The measurement corrections for the sensor installation (air_data_position.*,
        delay.*, altitude_isa_deviation) from the parameters."""
        p = self.params
        # FLU (the parameters) -> FRD; None: at the IMU, no correction
        x, y, z = (float(p["air_data_position." + c]) for c in "xyz")
        self._air_pos = np.array([x, -y, -z]) if (x, y, z) != (0.0, 0.0, 0.0) else None
        self._delay = {k: float(p["delay." + k]) for k in _CHANNELS}
        self._isa_dT = float(p["altitude_isa_deviation"])
        lat = float(p["latitude"])
        self._latitude = lat if math.isfinite(lat) else None
        """deg, or None: the Earth's rotation is not modelled."""

    def _set_use(self) -> None:
        """The use.* switches: ``_use`` (6,) by output channel, ``_off`` {kind: [(position in
        the message, channel), ...] switched off}, ``_need``: the measurement kinds the
        initialization waits for (those with a channel switched on)."""
        self._use = np.array([bool(self.params.get("use." + k, True)) for k in OUTPUT_NAMES])
        self._off = {kind: [(i, int(ch)) for i, ch in enumerate(chs.tolist())
                            if not self._use[ch]] for kind, chs in _CHANNELS.items()}
        self._need = tuple(k for k in ("air_data", "attitude", "altitude")
                           if self._use[_CHANNELS[k]].any())

    def _switched_off(self, kind: str, values: tuple[float, ...]) -> tuple[tuple[float, ...], bool]:
        """``values`` with the switched-off channels not measured (NaN), and whether one of
        them had a value (each such value counted: skipped <channel>_switched_off)."""
        vals = list(values)
        had = False
        for i, ch in self._off[kind]:
            if math.isfinite(vals[i]):
                self.counters.bump(self.counters.skipped, OUTPUT_NAMES[ch] + "_switched_off")
                had = True
            vals[i] = math.nan
        return tuple(vals), had

    def _input_sigma(self) -> np.ndarray:
        """One-sigma IMU input noise (FRD ax ... r): the messages' where they carry it
        (set_imu_variance), else noise.<k>."""
        configured = self._vec("noise.", INPUT_NAMES)
        var = self._imu_var
        return np.where(np.isfinite(var), np.sqrt(np.where(np.isfinite(var), var, 0.0)),
                        configured)

    def set_imu_variance(self, var: np.ndarray | None) -> None:
        """The IMU input noise from the messages (REP-145 covariances, the
        ``use_message_covariance`` parameter), from the next IMU sample on: ``var`` (6,)
        variances of (ax, ay, az, p, q, r) FRD, NaN where the message carries none
        (noise.<k> then); None = noise.* for all. Only a change costs anything."""
        v = np.full(N_INPUT, math.nan) if var is None else np.array(var, float)
        if np.array_equal(v, self._imu_var, equal_nan=True):
            return
        self._imu_var = v
        if self._log is not None:
            self._log.add_param(IMU_VARIANCE, v.copy())
        self.model.set_noise(self._input_sigma(), self._vec("process_noise.", STATE_NAMES),
                             self._vec("random_walk.", ERROR_NAMES))

    def _set_r_var(self, estimated: np.ndarray | None = None) -> None:
        """The noise variances of the next updates: configured, or estimated (given:
        ``estimated``, the noise estimate's variance() just computed)."""
        if estimated is not None:
            self.r_var = estimated
        elif self._noise is None:
            self.r_var = self._vec("noise.", OUTPUT_NAMES) ** 2
        else:
            self.r_var = self._noise.variance()
        self._r_kind: dict[str, np.ndarray] = {}  # a kind's: made on its next update

    def noise_sigma(self) -> np.ndarray:
        """One-sigma noise of the six outputs (h, V, alpha, beta, theta, phi; m, m/s, rad)
        the updates use now: estimated from the data with ``adapt_noise``, else
        ``noise.*``."""
        return np.sqrt(self.r_var)

    def reset(self) -> None:
        """Forget the estimate; the next samples initialize it again."""
        for m in self._queue:
            self.counters.drop(m.kind, "reset")
        for kind in self._latest:
            self.counters.drop(kind, "reset")
        self.filter = None
        self.version += 1
        self.t: float | None = None  # time of the estimate (last IMU sample processed)
        self._imu_last: np.ndarray | None = None
        self._imu_last_t: float | None = None
        self._queue = []
        self._latest = {}
        self.psi = math.nan
        self._t_init: float | None = None
        self._rejected_since: dict[int, float] = {}
        """Output channel -> stamp of the first of its current run of gated measurements."""
        self._screen = ImuScreen(self._vec("noise.", INPUT_NAMES))
        self._gap_aiding = math.inf
        """Stamp of the first measurement received more than imu_gap_max after the last IMU
        sample (inf: none): whether the aiding went on while the IMU was silent (a gap),
        or nothing came in between (a forward jump of every stamp)."""
        self._lockout: str | None = None
        """A channel gated for longer than reacquire_after: restart at the next IMU step."""
        self._carry: tuple[np.ndarray, np.ndarray] | None = None
        """After a restart: the instrument errors and their covariance to start from."""
        self._spare: Any = None
        """After a restart: the filter (with its models) to start again."""
        self._parked: tuple[Any, Any, Any, float] | None = None
        """A background relinearization given up by a restart (log, recorder, job, time),
        kept for a reorder window in case the sequencer goes back to before it."""
        self._log: bg.Log | None = None
        self._recorder: bg.ReferenceRecorder | None = None
        self._job: bg.BackgroundRelinearization | None = None
        self._relin_round = 0
        """Background relinearizations of this start done (RELINEARIZE_ROUNDS in all)."""
        self._arm_background(None)

    def _arm_background(self, carry: tuple[np.ndarray, np.ndarray] | None) -> None:
        """A new background relinearization of the next start (off: nothing), from the
        instrument errors ``carry`` (a restart's; None: their prior)."""
        if not self._relin_after > 0.0:
            return
        self._log = bg.Log(self.params, carry)
        self._relin_round = 0
        lagged = (LaggedJacobianOutputs(self.measurement, self.model.g, self._jacobian_reset)
                  if self._jacobian_reset > 0.0 else None)  # the reference's, as pass 2's
        self._recorder = bg.ReferenceRecorder(lagged=lagged)
        self._job = None

    def shed_background(self) -> bool:
        """Give up the background relinearization (running or waiting) and arm no other:
        the node sheds it first when it falls behind its inputs. The estimate carries on
        as the single pass it is (it then differs from an offline replay's). True if
        there was one to give up."""
        self._relin_after = 0.0
        had = self._log is not None  # (not counted in Counters: a checkpoint restores those)
        self._log = self._recorder = self._job = None
        self._parked = None
        self._shed = True
        self.version += 1
        return had

    def relinearization_status(self) -> str:
        """The background relinearization (background_relinearize.py): ``off``,
        ``waiting`` (until relinearize_after s after initialization), ``running``, or
        ``done N`` (N swapped in so far; 0: it failed, nothing was changed), with
        ``, M rejected`` when M were refused (they fitted the measurements worse);
        ``shed`` when the node gave it up (overloaded)."""
        if self._shed:
            return "shed"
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
    def imu_gap_max(self) -> float:
        """The longest IMU gap bridged (s; imu_gap_max): a longer one restarts."""
        return self._gap_max

    @property
    def time_jump_forward(self) -> float:
        """The shortest forward jump of every input's stamps that is a time jump (s;
        time_jump_forward)."""
        return self._jump_forward

    @property
    def initialized(self) -> bool:
        return self.filter is not None

    def set_param(self, name: str, value: Any) -> None:
        """Apply a (validated) parameter change while running (or, logged by the
        background relinearization, a set_imu_variance)."""
        if name == IMU_VARIANCE:
            self.set_imu_variance(value)
            return
        self.params[name] = value
        if self._log is not None:
            self._log.add_param(name, value)
        if name.startswith(("noise.", "process_noise.", "random_walk.")):
            if self._noise is not None:
                self._noise.set_prior(self._vec("noise.", OUTPUT_NAMES) ** 2)
            self.model.set_noise(
                self._input_sigma(),
                self._vec("process_noise.", STATE_NAMES),
                self._vec("random_walk.", ERROR_NAMES),
            )
            self._set_r_var()
        elif name == "imu_gap_max":
            self._gap_max = float(value)
        elif name == "time_jump_forward":
            self._jump_forward = float(value)
        elif name == "min_airspeed":
            self._min_airspeed = float(value)
        elif name == "reacquire_after":
            self._reacquire_after = float(value)
        elif name.startswith(("air_data_position.", "delay.")) or (
                name == "altitude_isa_deviation"):
            self._set_installation()
        elif name == "altitude_scale_sigma":
            self.model.set_altitude_scale_sigma(float(value))
        elif name.startswith("use."):
            self._set_use()
            if not value:
                self._rejected_since.pop(OUTPUT_INDEX[name[4:]], None)
                for kind in [k for k in self._latest if k not in self._need]:
                    del self._latest[kind]  # waited for the start: no longer used
                    self.counters.drop(kind, "switched_off")
        elif name == "gate_sigma" and self.filter is not None:
            self.filter.gate_sigma = float(value)
        elif name.startswith("estimate.") and self.filter is not None:
            self.version += 1
            err = name.split(".", 1)[1]
            self.filter.set_fixed(
                AUG_INDEX[err], not bool(value), sigma=float(self.params["prior_sigma." + err])
            )

    def start_from_errors(self, errors: np.ndarray, P_err: np.ndarray) -> None:
        """Initialize (at the next complete set of measurements) with these instrument
        errors and covariance instead of their prior: a restart's start, repeated by the
        background relinearization of that start."""
        if self.filter is not None:
            raise RuntimeError("start_from_errors: the estimator is already running")
        self._carry = (np.array(errors, float), np.array(P_err, float))

    def adopt(self, other: FlightEstimator) -> None:
        """Take over the estimate of ``other`` (a pass over the same inputs up to the same
        time, e.g. the background relinearization's): its filter state, the Jacobian
        reference, the queued measurements and the noise estimate; the counters, the
        statistics and the models stay this estimator's."""
        assert self.filter is not None and other.filter is not None
        self.filter.restore(other.filter.snapshot())
        if self._lagged is not None and other._lagged is not None:
            self._lagged.set_state(other._lagged.state())
        self._queue = list(other._queue)
        if self._noise is not None and other._noise is not None:
            self._noise.set_state(other._noise.state())
            self._set_r_var()
        self.version += 1

    # ------------------------------------------------------------ checkpoints
    def checkpoint(self) -> Checkpoint:
        """A copy of everything that evolves (for re-sequencing late samples)."""
        f = self.filter
        return Checkpoint(
            filter=None if f is None else f.snapshot(),
            filter_counters=None if f is None else dict(f.counters),
            spare_counters=None if self._spare is None else dict(self._spare.counters),
            t=self.t,
            imu_last=self._imu_last,
            imu_last_t=self._imu_last_t,
            queue=list(self._queue),
            latest=dict(self._latest),
            psi=self.psi,
            counters=self.counters.copy(),
            health=self.health.state(),
            n_nis=len(self.nis_history),
            lagged=None if self._lagged is None else self._lagged.state(),
            t_init=self._t_init,
            carry=self._carry,
            rejected_since=dict(self._rejected_since),
            lockout=self._lockout,
            screen=self._screen.state(),
            plausibility=self.plausibility.state(),
            gap_aiding=self._gap_aiding,
            noise=None if self._noise is None else self._noise.state(),
            relin=None if self._log is None else (
                len(self._log), self._recorder.checkpoint(), self._job,
                None if self._job is None else self._job.checkpoint(), self._relin_round),
        )

    def restore(self, cp: Checkpoint) -> None:
        """Return to a checkpoint (the filter object and the models are kept)."""
        self.version += 1
        if cp.filter is None:
            spare = self.filter if self.filter is not None else self._spare
            if cp.spare_counters is not None and spare is not None:
                spare.counters.clear()  # back to after a restart: its filter carries on
                spare.counters.update(cp.spare_counters)
                self._spare = spare
            else:  # back to before the first initialization: a new filter then
                self._spare = None
            self.filter = None
        else:
            if self.filter is None:  # back to before a restart
                self.filter, self._spare = self._spare, None
            assert self.filter is not None
            self.filter.restore(cp.filter)
            self.filter.counters.clear()
            self.filter.counters.update(cp.filter_counters)
        self.t = cp.t
        self._imu_last = cp.imu_last
        self._imu_last_t = cp.imu_last_t
        self._queue = list(cp.queue)
        self._latest = dict(cp.latest)
        self.psi = cp.psi
        self.counters = cp.counters.copy()
        self.health.set_state(cp.health)
        self._rates_key = None  # (another branch of the flight may reach the same time)
        del self.nis_history[cp.n_nis :]
        if self._lagged is not None and cp.filter is not None:
            self._lagged.set_state(cp.lagged)
        self._t_init = cp.t_init
        self._carry = cp.carry
        self._rejected_since = dict(cp.rejected_since)
        self._lockout = cp.lockout
        self._screen.set_state(cp.screen)
        self.plausibility.set_state(cp.plausibility)
        self._gap_aiding = cp.gap_aiding
        if self._noise is not None:
            self._noise.set_state(cp.noise)
            self._set_r_var()
        relin = cp.relin
        if relin is not None and not self._shed:
            n, rec_cp, job, job_cp, relin_round = relin
            if self._log is None and self._parked is not None:  # back to before a restart
                self._log, self._recorder, self._job = self._parked[:3]
                self._parked = None
            if self._log is None:  # dropped: only after the job ended, long enough ago
                if job is None or job.running:
                    raise RuntimeError("restore to before the background relinearization "
                                       "ended, after its log was dropped")
            else:
                self._log.truncate(n)
                self._recorder.restore(rec_cp)
                self._job = job
                self._relin_round = relin_round
                if job is not None:
                    job.restore(job_cp)

    # ------------------------------------------------------------------ input
    def on_imu(self, t: float, imu_frd: np.ndarray) -> Estimate | None:
        """IMU sample at t (FRD specific force m/s^2, rates rad/s): propagate; the estimate.

        t: the sample's stamp in seconds; a stamps.Stamp (float seconds with the exact
        integer nanoseconds) is kept as the estimate's time, so the Estimate's stamp_ns
        is the message's header stamp exactly.

        A stuck or spiking sample (core/screen.py) is dropped first (counted; None)."""
        imu = np.asarray(imu_frd, float)
        if self.screen_imu:
            last_t = self._imu_last_t
            why = self._screen.check(imu, last_t is None or t - last_t > self._gap_max)
            if why is not None:
                self.counters.drop("imu", why)
                return None
        self.plausibility.add_imu(float(imu[2]))
        log = self._log
        if log is None:
            if self._parked is not None and abs(t - self._parked[3]) > self._window:
                self._parked = None  # no checkpoint the sequencer keeps can need it
            return self._on_imu(t, imu)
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
            due = self._relin_after * RELINEARIZE_GROWTH ** self._relin_round
            if self.t is None or self._t_init is None or self.t - self._t_init < due:
                return
            assert self._log is not None and self._recorder is not None
            job = self._job = bg.BackgroundRelinearization(
                self, self._log, self._recorder, self._relin_speed, FlightEstimator)
        if job.running:
            job.step(self)
        elif job.finished_before(self.t, float(self.params["reorder_window"])):
            if self._relin_round + 1 < RELINEARIZE_ROUNDS:  # the next, longer one
                self._relin_round += 1
                self._job = None
            else:  # done: no checkpoint the sequencer keeps can need them
                self._log = None
                self._recorder = None
                self._job = None

    def _on_imu(self, t: float, imu_frd: np.ndarray) -> Estimate | None:
        imu = np.asarray(imu_frd, float)
        if self._latitude is not None and self.filter is not None:
            imu = self._without_earth(imu)
        if self._lockout is not None and self.filter is not None:
            # re-acquire: start again from the measurements that came since the last step
            keep = self._imu_last_t if self._imu_last_t is not None else -math.inf
            self.restart(self._lockout, now=t, keep_after=keep, imu=(t, imu))
        if self.filter is not None and self._imu_last_t is not None:
            span = t - self._imu_last_t
            if span > self._gap_max:  # the input over the gap is unknown: start again
                c = self.counters
                if (span > self._jump_forward and not self._gap_aiding < t - self._gap_max
                        and not self._screen.after_stuck):
                    # nothing stamped in between on any input: the stamps jumped
                    reason = "time_jump_forward"
                    c.time_jumps_forward += 1
                    c.longest_time_jump_s = max(c.longest_time_jump_s, span)
                    if self.on_event is not None:
                        self.on_event("time_jump", f"stamps jumped forward {span:.3f} s on "
                                      "every input: motion states restarted, instrument "
                                      "errors carried on")
                else:
                    reason = "stuck" if self._screen.after_stuck else "gap"
                    c.imu_gaps += 1
                    c.longest_imu_gap_s = max(c.longest_imu_gap_s, span)
                self.restart(reason, now=t, keep_after=t - self._gap_max, imu=(t, imu))
        initializing = self.filter is None
        if initializing:
            self._imu_last, self._imu_last_t = imu, t
            self._try_initialize(t)
            if self.filter is None:
                self.counters.bump(self.counters.skipped, "imu_before_init")
                self.counters.drop("imu", "before_init")
                return None
        prev, prev_t = self._imu_last, self._imu_last_t
        assert prev is not None and prev_t is not None and self.t is not None
        span = t - prev_t
        # the input over a sub-interval: the two bounding samples interpolated at its middle
        # (with no span: the last sample)
        interp = span > 0.0
        step = imu - prev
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
                        u = prev + ((tm - prev_t) / span) * step if interp else prev
                        self._propagate(t0, tm_, u)
                    delay = self._delay[m.kind]
                    moved = self._air_pos is not None and m.kind != "attitude"
                    if moved or delay:  # the rates (and forces) at the stamp
                        u = prev + ((tm_ - prev_t) / span) * step if interp else prev
                        if moved:
                            m = (self._air_data_at_imu(m, u) if m.kind == "air_data"
                                 else self._altitude_at_imu(m, u))
                        if delay:
                            m = self._on_time(m, u, delay)
                    self._apply(m)
        t0 = self.t
        if t > t0:
            tm = 0.5 * (t0 + t)
            u = prev + ((tm - prev_t) / span) * step if interp else prev
            self._propagate(t0, t, u)
        self._imu_last, self._imu_last_t = imu, t
        self._gap_aiding = math.inf
        self.counters.imu_steps += 1
        if self.t == t:  # at this sample's time (maybe reached at a measurement's equal
            self.t = t   # stamp): the estimate carries the IMU message's own stamp
        elif not initializing and t < self.t:
            # only just after an initialization at a measurement newer than this sample:
            # the estimate is still ahead of it, so there is no new estimate to report
            # (reporting it again would repeat a stamp that is not this sample's)
            self.counters.bump(self.counters.skipped, "imu_behind_estimate")
            self.counters.drop("imu", "behind_estimate")
            return None
        self.counters.bump(self.counters.used, "imu")
        return self.estimate() if self.emit_estimates else None

    def on_air_data(self, t: float, V: float, alpha: float, beta: float) -> None:
        """Air data at t: true airspeed (m/s), alpha, beta (rad); NaN = not measured."""
        raw = (V, alpha, beta)
        if self._log is not None:
            self._log.add(bg.AIR, t, raw)
        off = False
        if self._off["air_data"]:  # use.* false: not measured
            (V, alpha, beta), off = self._switched_off("air_data", raw)
        # judged as used: a vane switched off (broken) does not make the flight implausible
        self.plausibility.add_air(V, alpha, beta, self._min_airspeed)
        if math.isfinite(V) and V < self._min_airspeed:
            # alpha and beta are meaningless at low airspeed
            if math.isfinite(alpha) or math.isfinite(beta):
                self.counters.bump(self.counters.skipped, "alpha_beta_low_airspeed")
            alpha = beta = math.nan
        self._measurement(t, "air_data", (V, alpha, beta), raw, off)

    def on_altitude(self, t: float, h: float) -> None:
        """Pressure altitude h (m, up) at t."""
        if self._log is not None:
            self._log.add(bg.ALT, t, h)
        raw = (h,)
        off = False
        if self._off["altitude"]:
            (h,), off = self._switched_off("altitude", raw)
        if self._isa_dT and math.isfinite(h):  # pressure altitude -> height (ISA + dT)
            h = float(height_from_pressure_altitude(h, self._isa_dT))
        self._measurement(t, "altitude", (h,), raw, off)

    def on_attitude(self, t: float, theta: float, phi: float, psi: float = math.nan) -> None:
        """Measured pitch, roll (and heading) (rad, aerospace ZYX Euler of FRD in NED) at t."""
        if self._log is not None:
            self._log.add(bg.ATT, t, (theta, phi, psi))
        self.psi = psi  # heading: only for the state's orientation (whatever use.* says)
        off = False
        if self._off["attitude"]:
            (theta, phi), off = self._switched_off("attitude", (theta, phi))
        self._measurement(t, "attitude", (theta, phi), (theta, phi, psi), off)

    # --------------------------------------------------------------- internals
    def _measurement(self, t: float, kind: str, values: tuple[float, ...],
                     raw: tuple[float, ...], switched_off: bool = False) -> None:
        """Queue (or, before initialization, keep) the finite channels of a measurement
        (``raw``: the values as they came in, which a restart's background log takes;
        ``switched_off``: a channel with a value was switched off, use.*)."""
        channels = _CHANNELS[kind]
        y = np.array(values, float)
        last_t = self._imu_last_t
        if last_t is not None and t - last_t > self._gap_max and t < self._gap_aiding:
            self._gap_aiding = t  # the IMU is silent, the aiding goes on
        if not all(map(math.isfinite, values)):
            ok = np.isfinite(y)
            if not ok.any():
                if switched_off:
                    self.counters.drop(kind, "switched_off")
                    return
                self.counters.bump(self.counters.skipped, kind + "_empty")
                self.counters.drop(kind, "empty")
                return
            channels, y = channels[ok], y[ok]
        if self.filter is None:
            if kind in self._latest:
                self.counters.drop(kind, "before_init")  # a newer one replaces it
            self._latest[kind] = (t, np.concatenate([channels, y]), raw)
            self._try_initialize(t)
            return
        assert self.t is not None
        if t < self.t:
            # older than the estimate: the sequencer re-sequences within its window
            self.counters.bump(self.counters.skipped, kind + "_before_estimate")
            self.counters.drop(kind, "late")
            return
        if len(self._queue) >= MAX_QUEUED_MEASUREMENTS:
            old = self._queue.pop(0)
            if self._gap_aiding < math.inf:  # no IMU for imu_gap_max: inside an IMU gap
                self.counters.drop(old.kind, "gap")
            else:
                self.counters.bump(self.counters.skipped, "queue_overflow")
                self.counters.drop(old.kind, "queue_overflow")
        self._queue.append(_Pending(t, KIND_ORDER[kind], kind, channels, y, raw))

    def _propagate(self, t0: float, t1: float, u: np.ndarray) -> None:
        f = self.filter
        assert f is not None
        self.version += 1
        dt = t1 - t0
        # the lagged Jacobian reference steps from the estimate before the time update (in
        # the model's compiled step with it where it has one); t0: where a reference
        # trajectory's models take their point
        if not f.predict(u, dt, t0, self._lagged):
            self.counters.refused_nonfinite += 1
        self.t = t1
        if self._recorder is not None:  # (also while a job runs: the next round needs it)
            self._recorder.add(t1, f.z_view(), u, f)  # copies them
        if self.on_predicted is not None:
            self.on_predicted(t1, f.z)

    def _without_earth(self, imu: np.ndarray) -> np.ndarray:
        """The IMU sample with the Earth's rotation taken out (``latitude``; models/earth.py),
        at the estimate's attitude, velocity and IMU scale errors and the last measured
        heading (no heading measured: north, counted)."""
        assert self.filter is not None and self._latitude is not None
        z = self.filter.z_view()
        psi = self.psi
        if not math.isfinite(psi):
            self.counters.bump(self.counters.skipped, "earth_rate_without_heading")
            psi = 0.0
        w = earth_rate_body(self._latitude, psi, z[3], z[4])
        # as the sensors measure it, times 1 + their scale errors (the output-error fit's rule)
        return imu_without_earth(imu, w, z[0:3], z[_IMU_SCALE])

    def _air_data_at_imu(self, m: _Pending, imu: np.ndarray) -> _Pending:
        """The air data of m moved from the sensor (air_data_position) to the IMU, where the
        model's u, v, w are: minus omega x r, with the rates of the IMU sample at m.t
        corrected by the estimated gyro errors; the estimated output errors (biases, vane
        scales) are taken off before and put back after; unmeasured channels are filled
        from the estimate."""
        assert self.filter is not None and self._air_pos is not None
        z = self.filter.z_view()
        b, s = N_STATE, N_STATE + N_INPUT
        omega = (imu[3:6] - z[b + 3 : b + 6]) / (1.0 + z[s + 3 : s + 6])
        col = m.channels - CH_V  # V, alpha, beta -> 0, 1, 2
        at_sensor = air_data_moved(air_data_from_air_velocity(z[0:3]), omega, self._air_pos)
        at_sensor[col] = true_outputs(m.y, m.channels, z)
        moved = air_data_moved(at_sensor, omega, -self._air_pos)[col]
        return m._replace(y=measured_outputs(moved, m.channels, z))

    def _altitude_at_imu(self, m: _Pending, imu: np.ndarray) -> _Pending:
        """The pressure altitude of m with its static source's error taken at the IMU's
        alpha: the static ports sit with the air-data sensor (air_data_position), whose
        alpha differs from the IMU's by the rotation (omega x r), so the part of
        static_alpha * alpha * V^2 / (2 g0) that the difference makes is taken off."""
        assert self.filter is not None and self._air_pos is not None
        z = self.filter.z_view()
        b, s = N_STATE, N_STATE + N_INPUT
        omega = (imu[3:6] - z[b + 3 : b + 6]) / (1.0 + z[s + 3 : s + 6])
        at_imu = air_data_from_air_velocity(z[0:3])
        at_sensor = air_data_moved(at_imu, omega, self._air_pos)
        V = float(at_imu[0])
        diff = float(at_sensor[1] - at_imu[1]) * V * V / (2.0 * G_STATIC)
        return m._replace(y=m.y - z[STATIC_ALPHA0] * diff)

    def _on_time(self, m: _Pending, imu: np.ndarray, delay: float) -> _Pending:
        """m taken forward from t - delay (when it was measured) to its stamp t, to first
        order: y + delay * dy/dt, dy/dt of the measured outputs (eq. 21 with the vane
        scales) along eq. 19 at the estimate with the IMU sample at t corrected by the
        estimated errors (delay.* parameters)."""
        assert self.filter is not None
        # the numpy one (the health's, _rates_now, is compiled when the model is: the two
        # differ in round-off, and the delayed estimates have always taken these numbers)
        rates = measured_output_rates(self.filter.z_view(), imu, self.model.g)
        return m._replace(y=m.y + delay * rates[m.channels])

    def _rates_now(self) -> np.ndarray | None:
        """The model's rates of the measured outputs at the estimate (for the health's
        time-shift test), computed once per IMU step (None before an IMU sample)."""
        key = self.t
        if self._rates_key == key and self._rates is not None:
            return self._rates
        imu = self._imu_last
        if imu is None or self.filter is None:
            return None
        self._rates = self.model.measured_output_rates(self.filter.z_view(), imu)
        self._rates_key = key
        return self._rates

    def _apply(self, m: _Pending) -> None:
        assert self.filter is not None
        self.version += 1
        t, _, kind, channels, y, _ = m
        # the noise at the update (with adapt_noise it changes; the time of arrival must not
        # matter)
        if channels is _CHANNELS[kind]:  # all of the kind's channels (nearly always)
            r = self._r_kind.get(kind)
            if r is None:
                r = self._r_kind[kind] = self.r_var[channels]
        else:
            r = self.r_var[channels]
        rates = self._rates_now()  # at the prior state
        f = self.filter
        res = f.update(y, channels, r, t=t)
        c = self.counters
        accepted = res.accepted
        ok = accepted.tolist()
        n_ok = ok.count(True)  # cheaper than np.count_nonzero for a few
        n_ch = len(ok)
        streak = self._rejected_since
        if n_ok < n_ch:
            c.bump(c.rejected_gate, kind, n_ch - n_ok)
            for ch, good in zip(channels.tolist(), ok, strict=True):
                if good:
                    streak.pop(ch, None)
                elif t - streak.setdefault(ch, t) > self._reacquire_after > 0.0:
                    self._lockout = "lockout:" + OUTPUT_NAMES[ch]  # restart at the next step
        elif streak:  # all accepted: their runs of gated measurements end
            for ch in channels.tolist():
                streak.pop(ch, None)
        if n_ch:
            # the noise estimate takes every channel, the gated ones too (clipped at the
            # gate): a channel that the gate keeps rejecting has more noise (or model
            # error) than its R says
            gate = f.gate_sigma
            gate = NOISE_CLIP_SIGMA if gate is None or not gate < math.inf else gate
            if self.model.use_jit:  # the same steps in one compiled call (_stats_jit.py)
                r_new = _stats_jit.add_update(self.health, self._noise, t, channels,
                                              res.innovation, res.S, accepted, rates, gate, r)
                if r_new is not None:
                    self._set_r_var(r_new)
            else:
                self._update_stats(t, channels, res, rates, gate, r)
        if res.applied:
            table = c.used
            table[kind] = table.get(kind, 0) + 1
            table = c.updates
            table[kind] = table.get(kind, 0) + 1
            hist = self.nis_history
            hist.append((t, kind, float(res.nis), n_ok))
            if len(hist) > 100_000:
                del hist[:50_000]
        else:
            c.drop(kind, "gate" if n_ok == 0 else "refused")
        if self.on_update is not None:
            self.on_update(t, kind, channels, y, res)

    def _update_stats(self, t: float, channels: np.ndarray, res: Any, rates: np.ndarray | None,
                      gate: float, r: np.ndarray) -> None:
        """An update's innovations into the health statistics and the noise estimate (the
        numpy reference of _stats_jit.add_update)."""
        s_diag = np.diagonal(res.S)
        if (s_diag > 0.0).all() and np.isfinite(res.innovation).all():
            self.health.add(t, channels, res.innovation, s_diag, res.accepted, rates)
        if self._noise is not None:
            nu = np.clip(res.innovation, -gate * np.sqrt(s_diag), gate * np.sqrt(s_diag))
            if np.isfinite(nu).all() and (s_diag > 0.0).all():
                self._noise.add(channels, nu, s_diag, r)
                self._set_r_var()

    def _prior_errors(self) -> tuple[np.ndarray, np.ndarray]:
        """The instrument errors and their covariance before any data: ``initial.*``,
        ``prior_sigma.*`` (uncorrelated)."""
        p = self.params
        errors = np.array([float(p["initial." + n]) for n in ERROR_NAMES])
        sigma = np.array([float(p["prior_sigma." + n]) for n in ERROR_NAMES])
        return errors, np.diag(sigma**2)

    def _try_initialize(self, t: float) -> None:
        """Start (or restart) the filter once an IMU sample and the measurement kinds are
        there (air data, attitude, altitude; a kind whose channels are all switched off,
        use.*, is not waited for): the motion states from the measurements, the instrument
        errors from their prior or, after a restart, as the filter left them."""
        need = self._need  # the kinds with a channel switched on (use.*)
        if self._imu_last is None or any(k not in self._latest for k in need):
            return
        p = self.params
        errors, P_err = self._prior_errors() if self._carry is None else self._carry
        y = np.full(6, math.nan)
        for kind in need:
            data = self._latest[kind][1]
            n = data.size // 2
            y[data[:n].astype(int)] = data[n:]
        if not math.isfinite(y[CH_V]):
            return
        extra = np.array([float(p["initial_sigma." + s]) for s in STATE_NAMES]) ** 2
        x0, P_xx, P_xe = initial_motion_state(y, self.r_var, errors, P_err, extra,
                                              self._imu_last, self._air_pos)
        z0 = np.concatenate([x0, errors])
        P0 = np.zeros((N_AUG, N_AUG))
        P0[:N_STATE, :N_STATE] = P_xx
        P0[:N_STATE, N_STATE:] = P_xe
        P0[N_STATE:, :N_STATE] = P_xe.T
        P0[N_STATE:, N_STATE:] = P_err
        t0 = max(t, *(self._latest[k][0] for k in need))
        if self._spare is not None:  # a restart: the same filter and models, a new start
            self.filter, self._spare = self._spare, None
            self.filter.reset(z0, P0)
            if self._lagged is not None:
                self._lagged.set_state(None)
        else:
            self._make_filter(z0, P0)
        self._carry = None
        for kind in need:
            self.counters.bump(self.counters.used, kind)
        self.t = t0
        self._t_init = t0
        if self._t_first is None:
            self._t_first = t0
        self._imu_last_t = t0
        self._latest.clear()
        self.version += 1

    def _make_filter(self, z0: np.ndarray, P0: np.ndarray) -> None:
        """The filter of the ``filter`` parameter with its models, started at (z0, P0)."""
        p = self.params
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

    def restart(self, reason: str, now: float | None = None, keep_after: float = math.inf,
                imu: tuple[float, np.ndarray] | None = None) -> None:
        """Restart the motion states (u, v, w, theta, phi, h) from the next measurements;
        the instrument errors and their covariance carry on (they belong to the aircraft,
        not to the maneuver). ``reason``: what caused it (counted); ``now``: the time it takes
        effect (default: the estimate's); queued measurements
        stamped at or after ``keep_after`` s are kept for the new start, the others are
        dropped (counted as ``restart``). A background relinearization that has not
        finished is given up, and a new one armed for the new start (``imu``: the IMU sample
        (t, FRD values) being processed, the new start's first). Nothing happens before the
        first initialization."""
        f = self.filter
        if f is None:
            return
        now = float(self.t if now is None else now)
        z, P = f.z, f.covariance()
        self._carry = (z[N_STATE:].copy(), P[N_STATE:, N_STATE:].copy())
        self._spare, self.filter = f, None
        c = self.counters
        c.bump(c.restarts, reason)
        if len(c.restart_events) < MAX_EVENTS:
            c.restart_events.append((now, reason))
        why = ("gap" if reason in ("gap", "stuck") else
               "time_jump" if reason == "time_jump_forward" else "restart")
        for m in self._queue:
            if m.t >= keep_after:
                data = np.concatenate([m.channels, m.y])
                if m.kind not in self._latest or self._latest[m.kind][0] <= m.t:
                    if m.kind in self._latest:
                        c.drop(m.kind, "before_init")
                    self._latest[m.kind] = (m.t, data, m.raw)
                else:
                    c.drop(m.kind, "before_init")
            else:
                c.bump(c.skipped, "restart")
                c.drop(m.kind, why)
        self._queue = []
        self.health.restart()
        self._rejected_since.clear()
        self._lockout = None
        self.t = None
        self._imu_last = self._imu_last_t = None
        if self._log is not None:  # a relinearization of the start before: given up
            c.relinearize_cancelled += 1
            self._parked = (self._log, self._recorder, self._job, now)
            self._log = self._recorder = self._job = None
        if self.reference is None:  # and one of this new start, from what it starts with
            self._arm_background(self._carry)
            log = self._log
            if log is not None:
                for t_m, kind, raw in sorted((v[0], k, v[2]) for k, v in self._latest.items()):
                    log.add(_LOG_KIND[kind], t_m, raw[0] if kind == "altitude" else raw)
                if imu is not None:
                    log.add(bg.IMU, imu[0], imu[1])
        self.version += 1

    def pending(self) -> dict[str, int]:
        """Measurements received but not (yet) used, by kind: waiting for the next IMU
        sample, or for the (re)initialization."""
        out: dict[str, int] = {}
        for m in self._queue:
            out[m.kind] = out.get(m.kind, 0) + 1
        for kind in self._latest:
            out[kind] = out.get(kind, 0) + 1
        return out

    # ----------------------------------------------------------------- output
    def facts(self) -> Facts:
        """What the verdict (core/verdict.py) judges, as the estimator sees it now."""
        p = self.params
        c = self.counters
        f = self.filter if self.filter is not None else self._spare
        errors = {}
        if f is not None:
            z = f.z if self.filter is not None else None
            if z is None and self._carry is not None:
                z = np.concatenate([np.zeros(N_STATE), self._carry[0]])
            if z is not None:
                for i, name in enumerate(ERROR_NAMES):
                    errors[name] = (float(z[N_STATE + i]), float(p["initial." + name]),
                                    float(p["prior_sigma." + name]),
                                    bool(p["estimate." + name]))
        configured = self._vec("noise.", OUTPUT_NAMES)
        used = self.noise_sigma()
        moves: list[tuple[str, float]] = []  # offline relinearization: pass 3 against pass 1
        first = self.reference.first_pass if self.reference is not None else None
        if first is not None and self.filter is not None:
            var = self.filter.variance()[N_STATE:] + first[1][N_STATE:] ** 2
            d = np.abs(self.filter.z[N_STATE:] - first[0][N_STATE:])
            moves = [(name, float(d[i] / math.sqrt(var[i])))
                     for i, name in enumerate(ERROR_NAMES) if var[i] > 0.0]
        return Facts(
            initialized=f is not None,
            channels=self.health.summary(OUTPUT_NAMES),
            restarts=dict(c.restarts),
            restart_events=list(c.restart_events),
            longest_gap_s=c.longest_imu_gap_s,
            longest_jump_s=c.longest_time_jump_s,
            plausibility=self.plausibility.summary(),
            swap_jumps=list(c.swap_jumps),
            relinearized_moves=moves,
            relinearize_cancelled=c.relinearize_cancelled,
            errors=errors,
            noise={n: (float(used[i]), float(configured[i]))
                   for i, n in enumerate(OUTPUT_NAMES)},
            t0=math.nan if self._t_first is None else float(self._t_first),
            earth_unmodelled=self._gyro_sigmas() if self._latitude is None else {},
        )

    def _gyro_sigmas(self) -> dict[str, float]:
        """Sigma (rad/s) of each estimated gyro bias (empty before initialization)."""
        if self.filter is None:
            return {}
        var = self.filter.variance()
        return {n: float(math.sqrt(max(var[N_STATE + ERROR_NAMES.index(n)], 0.0)))
                for n in ("bias_p", "bias_q", "bias_r") if self.params["estimate." + n]}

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
