"""Names and ordering of states, inputs, outputs and instrument errors (the contract's)."""

from __future__ import annotations

INPUT_KINDS: tuple[str, ...] = ("imu", "air_data", "altitude", "attitude")
"""The four input message kinds (topics imu/data, air_data, altitude, attitude)."""

STATE_NAMES: tuple[str, ...] = ("u", "v", "w", "theta", "phi", "h")
"""Body FRD velocity (m/s), pitch and roll (rad), pressure altitude (m)."""

INPUT_NAMES: tuple[str, ...] = ("ax", "ay", "az", "p", "q", "r")
"""IMU inputs: FRD specific force (m/s^2) and FRD body rates (rad/s)."""

OUTPUT_NAMES: tuple[str, ...] = ("h", "V", "alpha", "beta", "theta", "phi")
"""Measured outputs: altitude (m), true airspeed (m/s), alpha, beta, theta, phi (rad)."""

INPUT_BIAS_NAMES = tuple(f"bias_{k}" for k in INPUT_NAMES)
INPUT_SCALE_NAMES = tuple(f"scale_{k}" for k in INPUT_NAMES)
OUTPUT_BIAS_NAMES = tuple(f"bias_{k}" for k in OUTPUT_NAMES)
VANE_SCALE_NAMES: tuple[str, ...] = ("scale_alpha", "scale_beta")
"""Scale factors of the vanes (upwash, sidewash): measured alpha = (1 + scale_alpha) alpha
+ bias_alpha + noise, the same for beta."""

STATIC_ALPHA_NAME = "static_alpha"
"""The static source's error with angle of attack (1/rad): measured pressure altitude =
h + bias_h + static_alpha * alpha * V^2 / (2 G_STATIC) + noise, a pressure coefficient
change per radian of alpha (a static-source position error; beyond the contract's list)."""
G_STATIC = 9.80665
"""m/s^2: the standard gravity in static_alpha's definition (not the local gravity)."""

ERROR_NAMES: tuple[str, ...] = (INPUT_BIAS_NAMES + INPUT_SCALE_NAMES + OUTPUT_BIAS_NAMES
                                + VANE_SCALE_NAMES + (STATIC_ALPHA_NAME,))
"""The 21 instrument errors: the contract's 20 in its order, then static_alpha."""

AUG_NAMES: tuple[str, ...] = STATE_NAMES + ERROR_NAMES
"""The 27-element augmented state z = [x; b1; b2]: b1 the 12 IMU errors, b2 the 6 output
biases, the 2 vane scale factors and the static source's alpha error."""

N_STATE = len(STATE_NAMES)
N_INPUT = len(INPUT_NAMES)
N_OUTPUT = len(OUTPUT_NAMES)
N_ERROR = len(ERROR_NAMES)
N_AUG = len(AUG_NAMES)
N_IMU_ERROR = 2 * N_INPUT
"""Errors of the IMU (the paper's b1): input biases, then input scale factors."""

AUG_INDEX: dict[str, int] = {name: i for i, name in enumerate(AUG_NAMES)}
OUTPUT_INDEX: dict[str, int] = {name: i for i, name in enumerate(OUTPUT_NAMES)}
CH_H, CH_V, CH_ALPHA, CH_BETA, CH_THETA, CH_PHI = (OUTPUT_INDEX[k] for k in OUTPUT_NAMES)
"""Output channel indices (rows of H, positions in the output vector)."""
KIND_OUTPUTS: dict[str, tuple[str, ...]] = {"air_data": ("V", "alpha", "beta"),
                                          "altitude": ("h",), "attitude": ("theta", "phi")}
"""The output channels each measurement kind carries."""
OUTPUT_KIND: dict[str, str] = {o: k for k, outs in KIND_OUTPUTS.items() for o in outs}
"""The measurement kind (and delay.* parameter) of each output channel."""

# Slices of z.
SL_STATE = slice(0, N_STATE)
SL_INPUT_BIAS = slice(N_STATE, N_STATE + N_INPUT)
SL_INPUT_SCALE = slice(N_STATE + N_INPUT, N_STATE + 2 * N_INPUT)
OUTPUT_BIAS0 = N_STATE + 2 * N_INPUT
"""Index in z of the first output bias (bias_h); the bias of output channel c is at + c."""
VANE_SCALE0 = OUTPUT_BIAS0 + N_OUTPUT
"""Index in z of scale_alpha (scale_beta follows)."""
SL_OUTPUT_BIAS = slice(OUTPUT_BIAS0, OUTPUT_BIAS0 + N_OUTPUT)
SL_VANE_SCALE = slice(VANE_SCALE0, VANE_SCALE0 + len(VANE_SCALE_NAMES))
STATIC_ALPHA0 = VANE_SCALE0 + len(VANE_SCALE_NAMES)
"""Index in z of static_alpha."""

# Which outputs are angles (residuals wrapped to (-pi, pi]).
ANGLE_OUTPUTS = frozenset({"alpha", "beta", "theta", "phi"})

UNITS: dict[str, str] = {
    "u": "m/s", "v": "m/s", "w": "m/s", "theta": "rad", "phi": "rad", "h": "m",
    "bias_ax": "m/s^2", "bias_ay": "m/s^2", "bias_az": "m/s^2",
    "bias_p": "rad/s", "bias_q": "rad/s", "bias_r": "rad/s",
    "scale_ax": "1", "scale_ay": "1", "scale_az": "1",
    "scale_p": "1", "scale_q": "1", "scale_r": "1",
    "bias_h": "m", "bias_V": "m/s", "bias_alpha": "rad", "bias_beta": "rad",
    "bias_theta": "rad", "bias_phi": "rad", "scale_alpha": "1", "scale_beta": "1",
    "static_alpha": "1/rad",
}
"""SI unit of every augmented-state element (FRD body axes, aerospace angles)."""
