"""The one parameter schema, shared by the live node and the offline tools.

``PARAMETERS`` lists every parameter in declaration order with its type,
default, range, unit, description and whether it may change while the node
runs; one builder function per group (``GROUPS``). On top of it:

- :func:`validate` checks one value (type, choices, range) and returns it
  normalized (ints given for floats become floats); :func:`defaults`;
- :func:`descriptor_fields` / :func:`check_live_change` give the node what it needs
  for ``ParameterDescriptor`` and its set-parameters callback without this module
  importing rclpy.

Parameter files and ``-p`` overrides are read by :mod:`.files`; the generated
``docs/parameters.md`` table and ``config/estimator.yaml`` come from :mod:`.docs`.

Every error is a :class:`ParameterError` whose message is one line naming the
parameter (and the file) and the reason.

Longer than 500 lines because most of it is the table itself (every parameter's
description), kept in one module so that the schema reads in one place.
"""

from __future__ import annotations

import difflib
import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.names import ERROR_NAMES, INPUT_NAMES, OUTPUT_NAMES, STATE_NAMES, UNITS
from ..text import one_line

DEFAULT_NODE_NAME = "flight_state_estimator"

# Parameters every rclpy node has; accepted in parameter files and ignored here.
ROS_BUILTIN_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})
ROS_BUILTIN_PREFIXES = ("qos_overrides.",)


class ParameterError(ValueError):
    """An invalid parameter, value or parameter file; the message is one line.

    Attributes: ``name`` (parameter name or None), ``reason`` and ``source``
    (file name, or None).
    """

    def __init__(self, name: str | None, reason: str, source: str | None = None) -> None:
        self.name = name
        self.reason = one_line(reason)
        self.source = source
        parts = [p for p in (source, name, self.reason) if p]
        super().__init__(": ".join(parts))


@dataclass(frozen=True)
class ParamSpec:
    """One parameter. ``min``/``max`` are inclusive unless ``min_exclusive``.

    For str parameters without ``choices`` the value must be non-empty.
    """

    name: str
    type: type
    default: Any
    min: float | int | None = None
    max: float | int | None = None
    choices: tuple[str, ...] | None = None
    unit: str = ""
    description: str = ""
    live: bool = False
    min_exclusive: bool = False
    unset_ok: bool = False
    """A float that may be NaN = unset (``.nan`` in YAML; its range then holds when set)."""


@dataclass(frozen=True)
class ParamGroup:
    """A group of parameters for the YAML file and the docs (``prefix`` = nested key)."""

    title: str
    description: str
    names: tuple[str, ...]
    prefix: str | None = None


# ---------------------------------------------------------------------------
# The schema
# ---------------------------------------------------------------------------

NOISE_KEYS: tuple[str, ...] = INPUT_NAMES + OUTPUT_NAMES
"""Keys of ``noise.<k>``: ax, ay, az, p, q, r, h, V, alpha, beta, theta, phi."""

_CHANNEL_TEXT = {
    "ax": "specific force along body x (forward)",
    "ay": "specific force along body y (right)",
    "az": "specific force along body z (down)",
    "p": "roll rate",
    "q": "pitch rate",
    "r": "yaw rate",
    "h": "pressure altitude",
    "V": "true airspeed",
    "alpha": "angle of attack",
    "beta": "sideslip angle",
    "theta": "pitch attitude",
    "phi": "roll attitude",
}
_CHANNEL_UNIT = {
    "ax": "m/s^2", "ay": "m/s^2", "az": "m/s^2",
    "p": "rad/s", "q": "rad/s", "r": "rad/s",
    "h": "m", "V": "m/s", "alpha": "rad", "beta": "rad", "theta": "rad", "phi": "rad",
}
_NOISE_DEFAULT = {
    "ax": 0.05, "ay": 0.05, "az": 0.05, "p": 0.002, "q": 0.002, "r": 0.002,
    "h": 1.0, "V": 0.3, "alpha": 0.003, "beta": 0.003, "theta": 0.003, "phi": 0.003,
}
_NOISE_MAX = {
    "ax": 100.0, "ay": 100.0, "az": 100.0, "p": 1.0, "q": 1.0, "r": 1.0,
    "h": 1000.0, "V": 100.0, "alpha": 1.0, "beta": 1.0, "theta": 1.0, "phi": 1.0,
}
_NOISE_MIN = {
    "ax": 1e-5, "ay": 1e-5, "az": 1e-5, "p": 1e-7, "q": 1e-7, "r": 1e-7,
    "h": 1e-3, "V": 1e-4, "alpha": 1e-6, "beta": 1e-6, "theta": 1e-6, "phi": 1e-6,
}
"""The bounds of every sigma, noise and density below keep each accepted value computable
(no variance overflows or underflows in the filter, whatever the others are; tested by
test_params_extremes.py): a sensor quieter than the minimum is modelled as well by it,
and beyond the maximum the channel carries no information anyway."""


def _error_kind(err: str) -> str:
    """Classify an instrument error: accel, rate, scale, vane, static, h, V or angle."""
    if err == "static_alpha":
        return "static"
    if err in ("scale_alpha", "scale_beta"):
        return "vane"
    if err.startswith("scale_"):
        return "scale"
    key = err.removeprefix("bias_")
    if key in ("ax", "ay", "az"):
        return "accel"
    if key in ("p", "q", "r"):
        return "rate"
    if key in ("h", "V"):
        return key
    return "angle"


_INITIAL_RANGE = {
    "accel": (-20.0, 20.0), "rate": (-1.0, 1.0), "scale": (-0.5, 0.5),
    "h": (-1000.0, 1000.0), "V": (-50.0, 50.0), "angle": (-0.5, 0.5), "vane": (-0.5, 0.5),
    "static": (-5.0, 5.0),
}
_PRIOR_SIGMA = {"accel": 0.3, "rate": 0.01, "scale": 0.05, "h": 20.0, "V": 3.0, "angle": 0.03,
                "vane": 0.1, "static": 0.2}
_PRIOR_SIGMA_RANGE = {
    "accel": (1e-5, 30.0), "rate": (1e-7, 1.0), "scale": (1e-6, 1.0), "h": (1e-3, 2000.0),
    "V": (1e-4, 300.0), "angle": (1e-6, 1.0), "vane": (1e-5, 1.0), "static": (1e-5, 10.0),
}
_INITIAL_SIGMA = {"u": 1.0, "v": 1.0, "w": 1.0, "theta": 0.01, "phi": 0.01, "h": 2.0}
_INITIAL_SIGMA_RANGE = {"u": (1e-4, 100.0), "v": (1e-4, 100.0), "w": (1e-4, 100.0),
                        "theta": (1e-6, 1.0), "phi": (1e-6, 1.0), "h": (1e-3, 1000.0)}
_PROCESS_NOISE = {"u": 0.1, "v": 0.1, "w": 0.1, "theta": 0.001, "phi": 0.001, "h": 0.1}
_PROCESS_NOISE_MAX = {"u": 100.0, "v": 100.0, "w": 100.0, "theta": 1.0, "phi": 1.0, "h": 100.0}
_RANDOM_WALK_MAX = {"accel": 1.0, "rate": 0.1, "scale": 0.1, "h": 10.0, "V": 10.0,
                    "angle": 0.1, "vane": 0.1, "static": 1.0}
_PROCESS_UNIT = {
    "u": "m/s^2/sqrt(Hz)", "v": "m/s^2/sqrt(Hz)", "w": "m/s^2/sqrt(Hz)",
    "theta": "rad/s/sqrt(Hz)", "phi": "rad/s/sqrt(Hz)", "h": "m/s/sqrt(Hz)",
}


def _error_text(err: str) -> str:
    """Human wording of an instrument error name (FRD axes)."""
    if err == "static_alpha":
        return ("the static source's error with angle of attack: pressure altitude reads "
                "static_alpha * alpha * V^2 / (2 * 9.80665) m too high")
    if err.startswith("scale_"):
        return f"scale factor of {_CHANNEL_TEXT[err[6:]]} (FRD)"
    return f"bias of {_CHANNEL_TEXT[err[5:]]}" + (" (FRD)" if err[5:] in INPUT_NAMES else "")


_Group = tuple[ParamGroup, list[ParamSpec]]


def _group(title: str, description: str, specs: list[ParamSpec],
           prefix: str | None = None) -> _Group:
    return ParamGroup(title, description, tuple(s.name for s in specs), prefix), specs


def _filter_frames_gravity() -> _Group:
    return _group("Filter, frames and gravity", "Choice of method, axes and output frame ids.", [
        ParamSpec(
            "filter", str, "ekf", choices=("joint_ud", "joint", "ekf"),
            description=(
                "Estimation method: ekf = augmented-state EKF (the default: it measures best, "
                "see docs/evaluation.md); joint_ud = the paper's joint state and "
                "instrument-error estimator in U-D factorized form; joint = the same method "
                "in covariance form (paper eqs. 10-18)."
            ),
        ),
        ParamSpec(
            "relinearize", bool, False,
            description=(
                "Offline only (replay, study): run the filter three times, the last one "
                "linearized about a reference trajectory from the first two (relinearize.py); "
                "consistent sigmas where a single pass is overconfident, at 3x the replay "
                "time (docs/evaluation.md). The live node runs a single pass and warns."
            ),
        ),
        ParamSpec(
            "relinearize_after", float, 10.0, 0.0, 600.0, unit="s",
            description=(
                "This many seconds after initialization, the flight so far is filtered again "
                "in the background (node and replay alike), linearized about the states "
                "consistent with the instrument errors estimated by then, and the result "
                "replaces the running estimate once it has caught up "
                "(background_relinearize.py). Without it the first maneuvers are taken in "
                "with Jacobians at prior-size errors, which leaves some sigmas too small "
                "(docs/background_relinearization.md). It should cover the first "
                "identification maneuvers. Memory: the inputs and states of that time are "
                "kept until then (about 0.2 kB per IMU sample: 6 MB for 30 s at 1 kHz). "
                "0 = off."
            ),
        ),
        ParamSpec(
            "relinearize_speed", int, 3, 2, 50, unit="IMU samples",
            description=(
                "How many logged IMU samples the background relinearization processes per "
                "live IMU sample (k): it catches up after relinearize_after * k / (k - 1) "
                "s, and meanwhile the estimator costs about k + 1 times as much per IMU "
                "sample."
            ),
        ),
        ParamSpec(
            "jacobian_reset_interval", float, 5.0, 0.0, 60.0, unit="s",
            description=(
                "The measurement Jacobians are evaluated at a reference state: the estimate "
                "at the last reset, propagated with the IMU, reset every this many seconds "
                "(models/lagged.py). At the running estimate (0) the gain is correlated with "
                "the noise in the innovation, which biases the estimate in directions the "
                "data cannot see, e.g. bias_V during a long trim (docs/linearization.md)."
            ),
        ),
        ParamSpec(
            "gravity", float, 9.80665, 9.7, 9.9, unit="m/s^2",
            description=(
                "Local gravity magnitude used by the dynamics. The default is standard gravity "
                "(sea level near 45 deg latitude); elsewhere set it from "
                "models.gravity.wgs84_normal_gravity, or the error shows up in bias_az."
            ),
        ),
        ParamSpec(
            "latitude", float, math.nan, -90.0, 90.0, unit="deg", unset_ok=True,
            description=(
                "Geodetic latitude of the flight. Set: the model (of the filters and of "
                "the output-error fit) includes the Earth's "
                "rotation, the Earth rate in the gyros and the Coriolis acceleration (with "
                "the heading of the attitude input; core/models/earth.py); unset (.nan, the "
                "default): the gyro biases take the Earth rate in (7.3e-5 rad/s at most; the "
                "verdict says suspect when a gyro bias's sigma is below a third of it)."
            ),
        ),
        ParamSpec(
            "imu_frame", str, "flu", choices=("flu", "frd"),
            description=(
                "Body axes of imu/data: flu = REP-103 (x forward, y left, z up); frd = the "
                "driver already publishes x forward, y right, z down."
            ),
        ),
        ParamSpec(
            "use_imu_orientation", bool, False,
            description=(
                "Also use the imu/data orientation as an attitude measurement (theta, phi) "
                "when its orientation_covariance[0] >= 0."
            ),
        ),
        ParamSpec(
            "use_message_covariance", bool, False,
            description=(
                "REP-145: take the IMU noise from each imu/data message's "
                "angular_velocity_covariance and linear_acceleration_covariance (their "
                "diagonals, where element 0 >= 0 and the diagonal is positive and finite) "
                "instead of noise.ax ... noise.r; a message without them uses noise.*. The "
                "measurement messages (Vector3Stamped, PointStamped, QuaternionStamped) carry "
                "no covariance: noise.h ... noise.phi stay."
            ),
        ),
        ParamSpec(
            "world_frame", str, "map",
            description=(
                "header.frame_id of the state output (its orientation is in these world axes, "
                "ENU; its position has only z = h)."
            ),
        ),
        ParamSpec(
            "base_frame", str, "base_link",
            description="child_frame_id of the state output; header.frame_id of air_velocity.",
        ),
    ])


def _noise() -> _Group:
    return _group(
        "Measurement and input noise",
        "One-sigma white noise of each IMU input (FRD body axes) and of each measured output, "
        "per sample, SI units. Must be > 0 (within the range given).",
        [
            ParamSpec(
                f"noise.{k}", float, _NOISE_DEFAULT[k], _NOISE_MIN[k], _NOISE_MAX[k],
                unit=_CHANNEL_UNIT[k], live=True,
                description=f"One-sigma white noise per sample of the {_CHANNEL_TEXT[k]}.",
            )
            for k in NOISE_KEYS
        ],
        prefix="noise",
    )


def _estimate() -> _Group:
    return _group(
        "Which instrument errors to estimate",
        "true = estimate the error; false = hold it at its initial.<error> value.",
        [
            ParamSpec(
                f"estimate.{e}", bool, True, live=True,
                description=f"Estimate {e} ({_error_text(e)}); false holds it at initial.{e}.",
            )
            for e in ERROR_NAMES
        ],
        prefix="estimate",
    )


def _use() -> _Group:
    return _group(
        "Which measurement channels to use",
        "true = use the channel; false = switched off (a broken sensor, without editing the "
        "data): its measurements enter as not measured, as a NaN would, and are counted "
        "(skipped <channel>_switched_off; a message left with no channel is dropped as "
        "switched_off). The instrument errors only that channel informs (h: bias_h, "
        "static_alpha; V: bias_V; alpha: bias_alpha, scale_alpha; beta: bias_beta, "
        "scale_beta; theta: bias_theta; phi: bias_phi) then keep their prior.",
        [
            ParamSpec(
                f"use.{k}", bool, True, live=True,
                description=(
                    f"Use the {_CHANNEL_TEXT[k]} measurements; false: switched off, not used."
                    + (" The estimator starts from a measured airspeed: with use.V false it "
                       "does not start (switched off while running, it carries on)."
                       if k == "V" else "")
                ),
            )
            for k in OUTPUT_NAMES
        ],
        prefix="use",
    )


def _initial() -> _Group:
    return _group(
        "Initial (prior) instrument errors",
        "Prior value of each instrument error, in the contract's error model (FRD axes, SI): "
        "measured = (1 + scale) true + bias for IMU inputs, measured = true + bias for outputs. "
        "Also the held value when estimate.<error> is false.",
        [
            ParamSpec(
                f"initial.{e}", float, 0.0, *_INITIAL_RANGE[_error_kind(e)], unit=UNITS[e],
                description=f"Prior value of {e} ({_error_text(e)}).",
            )
            for e in ERROR_NAMES
        ],
        prefix="initial",
    )


def _prior_sigma() -> _Group:
    return _group(
        "Prior uncertainty of the instrument errors",
        "One-sigma uncertainty of each initial.<error>. Must be > 0.",
        [
            ParamSpec(
                f"prior_sigma.{e}", float, _PRIOR_SIGMA[_error_kind(e)],
                *_PRIOR_SIGMA_RANGE[_error_kind(e)], unit=UNITS[e],
                description=f"One-sigma prior uncertainty of {e} ({_error_text(e)}).",
            )
            for e in ERROR_NAMES
        ],
        prefix="prior_sigma",
    )


def _initial_sigma() -> _Group:
    return _group(
        "Initial uncertainty of the states",
        "The states are initialized from the first air data, attitude and altitude "
        "samples; their uncertainty follows from the measurement noise and the output-bias "
        "priors (with the cross-covariance). These sigmas are added on top, for what that "
        "misses (wind, sample timing). Must be > 0.",
        [
            ParamSpec(
                f"initial_sigma.{s}", float, _INITIAL_SIGMA[s], *_INITIAL_SIGMA_RANGE[s],
                unit=UNITS[s],
                description=f"Additional one-sigma uncertainty of the initial {s}.",
            )
            for s in STATE_NAMES
        ],
        prefix="initial_sigma",
    )


def _process_noise() -> _Group:
    return _group(
        "Process (model-error) noise",
        "White-noise density on each state derivative, allowing for model error (wind gusts, "
        "unmodelled dynamics) so that the reported sigmas stay honest on real data. "
        "0 = trust the model exactly. Must be >= 0.",
        [
            ParamSpec(
                f"process_noise.{s}", float, _PROCESS_NOISE[s], 0.0, _PROCESS_NOISE_MAX[s],
                unit=_PROCESS_UNIT[s], live=True,
                description=f"Model-error white-noise density on d{s}/dt.",
            )
            for s in STATE_NAMES
        ],
        prefix="process_noise",
    )


def _random_walk() -> _Group:
    return _group(
        "Instrument-error random walks",
        "Random-walk density of each instrument error (its unit per sqrt(s)); "
        "0 = the error is constant. Must be >= 0.",
        [
            ParamSpec(
                f"random_walk.{e}", float, 0.0, 0.0, _RANDOM_WALK_MAX[_error_kind(e)],
                unit=("1" if e.startswith("scale_") else UNITS[e]) + "/sqrt(s)", live=True,
                description=f"Random-walk density of {e} ({_error_text(e)}).",
            )
            for e in ERROR_NAMES
        ],
        prefix="random_walk",
    )


def _altitude_scale() -> _Group:
    return _group(
        "Altitude scale error",
        "Pressure altitude is not geometric height: on a day off the standard atmosphere "
        "its changes are off by (T - T_ISA) / T_ISA, about 3.5 % per 10 K, and the static "
        "source adds its own position error. The model integrates geometric height, so this "
        "allowance lets bias_h walk in proportion to the climb rate.",
        [
            ParamSpec(
                "altitude_scale_sigma", float, 0.05, 0.0, 0.5, unit="1", live=True,
                description=(
                    "One-sigma scale error of the altitude measurement against geometric "
                    "height: bias_h random-walks at a variance rate (altitude_scale_sigma * "
                    "dh/dt)^2 * 20 s, covering this fraction of the height climbed over "
                    "climbs of up to 20 s. 0 for geometric altitude (GNSS) or simulated data "
                    "without the error."
                ),
            ),
            ParamSpec(
                "altitude_isa_deviation", float, 0.0, -60.0, 60.0, unit="K", live=True,
                description=(
                    "The day's air temperature minus the standard atmosphere's (ISA + dT), "
                    "if known: the altitude measurements are converted from pressure "
                    "altitude to height with it (models/atmosphere.py) before the update; "
                    "altitude_scale_sigma then covers only what is left. 0: no conversion."
                ),
            ),
        ],
    )


def _sensor_geometry() -> _Group:
    return _group(
        "Sensor geometry",
        "Where the air-data sensor (pitot and vanes, or boom) sits relative to the IMU, in "
        "body axes FLU (x forward, y left, z up), m, as a static transform from the IMU "
        "would give it. The states u, v, w are the velocity of the IMU's location; V, "
        "alpha and beta measured elsewhere on the airframe include omega x r, which is "
        "removed before each update (the kinematic position correction). 0, 0, 0: the "
        "air data are taken at the IMU.",
        [
            ParamSpec(
                f"air_data_position.{c}", float, 0.0, -100.0, 100.0, unit="m", live=True,
                description=(
                    f"{c} ({axis}) of the air-data sensor relative to the IMU, body FLU."
                ),
            )
            for c, axis in (("x", "forward"), ("y", "left"), ("z", "up"))
        ],
        prefix="air_data_position",
    )


def _sensor_delays() -> _Group:
    return _group(
        "Sensor delays",
        "How late each measurement is: a message stamped t measured the aircraft at "
        "t - delay (pressure lag, vane dynamics, an AHRS's filtering and transport). The "
        "estimator takes it forward to its stamp to first order, y + delay * dy/dt, with "
        "dy/dt from the model at the estimate and the corrected IMU sample at the stamp. "
        "Accurate while delay is small against the maneuvers' time scale (tens of ms). "
        "0 = on time.",
        [
            ParamSpec(
                f"delay.{kind}", float, 0.0, 0.0, 0.5, unit="s", live=True,
                description=f"Delay of the {kind} measurements behind their stamps.",
            )
            for kind in ("air_data", "altitude", "attitude")
        ],
        prefix="delay",
    )


def _gating_timing() -> _Group:
    return _group("Gating, input handling and timing", "Measurement rejection and time handling.", [
        ParamSpec(
            "gate_sigma", float, 5.0, 1.0, 1000.0, unit="sigma", live=True,
            description=(
                "Innovation gate, per channel: a measurement channel whose innovation exceeds "
                "gate_sigma standard deviations of its predicted innovation is rejected."
            ),
        ),
        ParamSpec(
            "min_airspeed", float, 5.0, 0.1, 100.0, unit="m/s",
            description=(
                "Below this airspeed alpha and beta are not used and the model guards V "
                "against division by a small airspeed."
            ),
        ),
        ParamSpec(
            "reorder_window", float, 0.05, 0.0, 2.0, unit="s",
            description=(
                "A message that arrives late, at most this far behind the newest stamp, is "
                "re-sequenced exactly (the filter goes back to a checkpoint and processes "
                "again in header.stamp order); older ones are dropped and counted. Adds no "
                "latency; 0 disables re-sequencing."
            ),
        ),
        ParamSpec(
            "imu_gap_max", float, 0.1, 0.001, 10.0, unit="s", live=True,
            description=(
                "An IMU gap longer than this restarts the motion states (u, v, w, theta, phi, "
                "h) from the measurements after it; the instrument errors and their "
                "covariance carry on. Counted and reported."
            ),
        ),
        ParamSpec(
            "reacquire_after", float, 1.5, 0.0, 60.0, unit="s", live=True,
            description=(
                "A measurement channel whose updates are all gated for longer than this is "
                "re-acquired: the motion states restart from the measurements (the "
                "instrument errors carry on), counted and reported; 0 = never."
            ),
        ),
        ParamSpec(
            "time_jump_policy", str, "reset", choices=("reset", "hold"), live=True,
            description=(
                "What to do when stamps jump backwards by more than reorder_window (bag loop, "
                "clock reset): reset = restart the estimate; hold = keep the estimate and drop "
                "the older messages."
            ),
        ),
        ParamSpec(
            "time_jump_forward", float, 10.0, 0.1, 1e10, unit="s", live=True,
            description=(
                "Stamps that jump ahead by more than this on every input, with nothing "
                "stamped in between (a clock jump, a recording paused), are a forward time "
                "jump: the motion states restart from the measurements after it, the "
                "instrument errors carry on; counted (time_jump_forward) and reported. A "
                "shorter silence of every input, or an IMU silent while the aiding goes "
                "on, is an IMU gap (imu_gap_max)."
            ),
        ),
        ParamSpec(
            "screen_imu", bool, True,
            description=(
                "Drop IMU samples that repeat the one before exactly (a stuck sensor; a run "
                "of them is an IMU gap) or spike: an increment far beyond the running scale "
                "of the increments, or a specific force beyond 15 g (core/screen.py); "
                "counted as stuck and spike."
            ),
        ),
        ParamSpec(
            "overload_lag", float, 0.25, 0.01, 60.0, unit="s", live=True,
            description=(
                "The node is overloaded when its callbacks are busy for more than 60 % of a "
                "diagnostics period and it falls behind: IMU messages lost or late, or "
                "arriving this much later behind their stamps than before (the smallest lag "
                "of the period above that of the last 30); it sheds the background "
                "relinearization and says so in /diagnostics. Inputs this late while the "
                "node is not busy are reported as late upstream."
            ),
        ),
        ParamSpec(
            "stale_timeout", float, 0.5, 0.01, 60.0, unit="s", live=True,
            description="An input silent for longer than this is reported stale in /diagnostics.",
        ),
        ParamSpec(
            "nis_window", int, 200, 1, 100000, unit="updates", live=True,
            description=(
                "Number of recent updates over which the normalized innovation squared (NIS) "
                "statistics are computed."
            ),
        ),
    ])


def _noise_estimation() -> _Group:
    return _group(
        "Noise levels from the data",
        "The measurement noise of each output channel estimated from the innovations, with "
        "the configured noise.* as its prior (core/noise.py).",
        [
            ParamSpec(
                "adapt_noise", bool, True, live=False,
                description=(
                    "Estimate the noise of h, V, alpha, beta, theta and phi from the "
                    "innovations (covariance matching, at least a tenth of the configured "
                    "sigma); false = use noise.* as given."
                ),
            ),
            ParamSpec(
                "adapt_noise_prior", float, 20.0, 1.0, 1e6, unit="samples", live=False,
                description=("Weight of the configured noise.* in the estimate, in updates "
                             "(an update counts (R / S)^2: by the share of noise in its "
                             "innovation variance)."),
            ),
            ParamSpec(
                "adapt_noise_window", float, 1000.0, 10.0, 1e9, unit="samples", live=False,
                description="The estimate forgets exponentially over this many updates.",
            ),
        ],
    )


def _output_rates() -> _Group:
    return _group("Output rates", "How often the node publishes and the replay writes.", [
        ParamSpec(
            "publish_rate", float, 50.0, 0.0, 1000.0, unit="Hz", live=True,
            description=(
                "Rate of state, imu/corrected, instrument_errors and air_velocity; 0 = on every "
                "IMU sample."
            ),
        ),
        ParamSpec(
            "diagnostics_rate", float, 1.0, 0.1, 10.0, unit="Hz",
            description="Publishing rate of /diagnostics.",
        ),
        ParamSpec(
            "csv_rate", float, 0.0, 0.0, 1000.0, unit="Hz",
            description=(
                "Offline replay: rows of estimates.csv (and of the report's time series) "
                "per second of stamp time, the first estimate of each 1/csv_rate s; 0 = one "
                "row per IMU sample. The estimates, the summary (but its row count), the "
                "verdict and the output bag do not depend on it. The node ignores it."
            ),
        ),
    ])


def _oem() -> _Group:
    return _group(
        "Output-error method (replay --method oem)",
        "The batch output-error fit of the whole record after the filter pass (core/oem.py): "
        "relaxation Gauss-Newton from the filter's result.",
        [
            ParamSpec(
                "oem.max_iterations", int, 30, 1, 1000,
                description="Gauss-Newton iterations at most (each simulates the record once "
                            "with sensitivities, and once or more without).",
            ),
            ParamSpec(
                "oem.tolerance", float, 0.01, 0.0, 1.0, min_exclusive=True,
                description="Converged when every parameter's step is below this fraction "
                            "of its Cramer-Rao sigma.",
            ),
        ],
        prefix="oem",
    )


def _smoother() -> _Group:
    return _group(
        "Smoother (replay --method smoother)",
        "The fixed-interval (Rauch-Tung-Striebel) smoother of the filter's pass "
        "(core/smoother.py).",
        [
            ParamSpec(
                "smoother.storage", str, "float32", choices=("float32", "float64"),
                description="Precision of the stored backward gains and covariances (the "
                            "gains are formed in float64 during the pass either way): "
                            "float32 holds about 4.9 kB per row (175 MB for 180 s at 200 Hz "
                            "with csv_rate 0), float64 about twice that.",
            ),
            ParamSpec(
                "smoother.memory_mb", float, 500.0, 0.0, 1e6, unit="MB",
                description="The stored kernels beyond this many MB go to a temporary file "
                            "in the system's temporary folder (written during the pass, read "
                            "back by the backward pass, deleted at the end), so the replay's "
                            "memory stays bounded on long flights.",
            ),
        ],
        prefix="smoother",
    )


_GROUP_BUILDERS = (
    _filter_frames_gravity,
    _noise,
    _estimate,
    _use,
    _initial,
    _prior_sigma,
    _initial_sigma,
    _process_noise,
    _random_walk,
    _altitude_scale,
    _sensor_geometry,
    _sensor_delays,
    _gating_timing,
    _noise_estimation,
    _output_rates,
    _oem,
    _smoother,
)
"""The group builders in declaration order (the YAML file's and the docs' order)."""


def _build() -> tuple[dict[str, ParamSpec], tuple[ParamGroup, ...]]:
    specs: list[ParamSpec] = []
    groups: list[ParamGroup] = []
    for make in _GROUP_BUILDERS:
        group, new = make()
        specs.extend(new)
        groups.append(group)
    table = {s.name: s for s in specs}
    if len(table) != len(specs):  # pragma: no cover - guards the table above
        raise RuntimeError("duplicate parameter names in the schema")
    return table, tuple(groups)


PARAMETERS, GROUPS = _build()
"""``PARAMETERS``: name -> ParamSpec in declaration order; ``GROUPS``: their grouping."""


# ---------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------


def _describe(value: Any) -> str:
    if value is None:
        return "null"
    return f"{type(value).__name__} {value!r}"


def _unknown_reason(name: str) -> str:
    children = [n for n in PARAMETERS if n.startswith(name + ".")]
    if children:
        return f"is a group, not a parameter; set {name}.<key> (e.g. {children[0]})"
    close = difflib.get_close_matches(name, PARAMETERS.keys(), n=1, cutoff=0.75)
    return "unknown parameter" + (f" (did you mean {close[0]}?)" if close else "")


def _fmt_num(x: float | int) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def range_text(spec: ParamSpec) -> str:
    """Human text of a parameter's allowed values, e.g. ``(0, 100]`` or ``>= 0``."""
    if spec.choices is not None:
        return "one of " + ", ".join(spec.choices)
    if spec.type is str:
        return "non-empty"
    if spec.type is bool:
        return "true or false"
    lo, hi = spec.min, spec.max
    if spec.unset_ok:
        return f"[{_fmt_num(lo)}, {_fmt_num(hi)}] or .nan (unset)"
    if lo is not None and hi is not None:
        left = "(" if spec.min_exclusive else "["
        return f"{left}{_fmt_num(lo)}, {_fmt_num(hi)}]"
    if lo is not None:
        return f"{'>' if spec.min_exclusive else '>='} {_fmt_num(lo)}"
    if hi is not None:
        return f"<= {_fmt_num(hi)}"
    return "any"


def validate(name: str, value: Any) -> Any:
    """Check ``value`` for parameter ``name``; return it normalized or raise ParameterError.

    Ints are accepted for float parameters (and converted); bools are not numbers;
    floats must be finite; choices and ranges are enforced.
    """
    spec = PARAMETERS.get(name)
    if spec is None:
        raise ParameterError(name, _unknown_reason(name))
    is_bool = isinstance(value, bool | np.bool_)
    want = spec.type.__name__
    if spec.type is bool:
        if not is_bool:
            raise ParameterError(name, f"expected bool, got {_describe(value)}")
        return bool(value)
    if spec.type is str:
        if not isinstance(value, str):
            raise ParameterError(name, f"expected str, got {_describe(value)}")
        if spec.choices is not None and value not in spec.choices:
            raise ParameterError(
                name, f"must be one of {', '.join(spec.choices)} (got {value!r})"
            )
        if not value.strip():
            raise ParameterError(name, "must be a non-empty string")
        return value
    if spec.type is int:
        if is_bool or not isinstance(value, numbers.Integral):
            raise ParameterError(name, f"expected int, got {_describe(value)}")
        v: float | int = int(value)
    else:
        if is_bool or not isinstance(value, numbers.Real):
            raise ParameterError(name, f"expected {want}, got {_describe(value)}")
        v = float(value)
        if spec.unset_ok and math.isnan(v):
            return v
        if not math.isfinite(v):
            raise ParameterError(name, f"must be finite (got {v!r})")
    lo, hi = spec.min, spec.max
    if lo is not None and (v <= lo if spec.min_exclusive else v < lo):
        op = ">" if spec.min_exclusive else ">="
        raise ParameterError(name, f"must be {op} {_fmt_num(lo)} (got {v!r})")
    if hi is not None and v > hi:
        raise ParameterError(name, f"must be <= {_fmt_num(hi)} (got {v!r})")
    return v


def defaults() -> dict[str, Any]:
    """Every parameter at its default, in declaration order."""
    return {name: spec.default for name, spec in PARAMETERS.items()}


def check_live_change(name: str, value: Any, current: Any = None) -> Any:
    """For the node's set-parameters callback: validate a change made while running.

    Raises ParameterError if the value is invalid, or if the parameter is not
    ``live`` and the value differs from ``current``. Returns the normalized value.
    """
    v = validate(name, value)
    if not PARAMETERS[name].live and v != current:
        raise ParameterError(name, "read-only while running (set it at startup and restart)")
    return v


# ---------------------------------------------------------------------------
# For the node: ParameterDescriptor fields without importing rclpy
# ---------------------------------------------------------------------------


def descriptor_fields(spec: ParamSpec | str) -> dict[str, Any]:
    """Fields for an rcl_interfaces ParameterDescriptor of ``spec`` (or its name).

    Keys: ``name``, ``description`` (with unit, and "Read-only while running"
    when not live), ``additional_constraints`` (allowed values as text),
    ``read_only`` (always False: the node rejects live changes itself, with a
    reason, via :func:`check_live_change`), ``floating_point_range`` /
    ``integer_range``: lists of ``(from_value, to_value, step)`` tuples, step 0;
    an open upper bound is ``inf``; a strict lower bound (e.g. noise > 0) is given
    as the inclusive bound here and enforced by :func:`validate`.
    """
    if isinstance(spec, str):
        spec = PARAMETERS[spec]
    desc = spec.description
    if spec.unit:
        desc += f" Unit: {spec.unit}."
    if not spec.live:
        desc += " Read-only while running (restart to change)."
    fields: dict[str, Any] = {
        "name": spec.name,
        "description": desc,
        "additional_constraints": range_text(spec),
        "read_only": False,
        "floating_point_range": [],
        "integer_range": [],
    }
    if spec.type is float and not spec.unset_ok and (spec.min is not None
                                                      or spec.max is not None):
        lo = -math.inf if spec.min is None else float(spec.min)
        hi = math.inf if spec.max is None else float(spec.max)
        fields["floating_point_range"] = [(lo, hi, 0.0)]
    elif spec.type is int and spec.min is not None and spec.max is not None:
        fields["integer_range"] = [(int(spec.min), int(spec.max), 0)]
    return fields
