"""Names and ordering of states, inputs, outputs and instrument errors (the contract's)."""

from __future__ import annotations

STATE_NAMES: tuple[str, ...] = ("u", "v", "w", "theta", "phi", "h")
"""Body FRD velocity (m/s), pitch and roll (rad), pressure altitude (m)."""

INPUT_NAMES: tuple[str, ...] = ("ax", "ay", "az", "p", "q", "r")
"""IMU inputs: FRD specific force (m/s^2) and FRD body rates (rad/s)."""

OUTPUT_NAMES: tuple[str, ...] = ("h", "V", "alpha", "beta", "theta", "phi")
"""Measured outputs: altitude (m), true airspeed (m/s), alpha, beta, theta, phi (rad)."""

INPUT_BIAS_NAMES = tuple(f"bias_{k}" for k in INPUT_NAMES)
INPUT_SCALE_NAMES = tuple(f"scale_{k}" for k in INPUT_NAMES)
OUTPUT_BIAS_NAMES = tuple(f"bias_{k}" for k in OUTPUT_NAMES)

ERROR_NAMES: tuple[str, ...] = INPUT_BIAS_NAMES + INPUT_SCALE_NAMES + OUTPUT_BIAS_NAMES
"""The 18 instrument errors in the contract's order."""

AUG_NAMES: tuple[str, ...] = STATE_NAMES + ERROR_NAMES
"""The 24-element augmented state z = [x; b1; b2]."""

N_STATE = len(STATE_NAMES)
N_INPUT = len(INPUT_NAMES)
N_OUTPUT = len(OUTPUT_NAMES)
N_ERROR = len(ERROR_NAMES)
N_AUG = len(AUG_NAMES)

AUG_INDEX: dict[str, int] = {name: i for i, name in enumerate(AUG_NAMES)}
OUTPUT_INDEX: dict[str, int] = {name: i for i, name in enumerate(OUTPUT_NAMES)}

# Slices of z.
SL_STATE = slice(0, N_STATE)
SL_INPUT_BIAS = slice(N_STATE, N_STATE + N_INPUT)
SL_INPUT_SCALE = slice(N_STATE + N_INPUT, N_STATE + 2 * N_INPUT)
SL_OUTPUT_BIAS = slice(N_STATE + 2 * N_INPUT, N_AUG)

# Which outputs are angles (residuals wrapped to (-pi, pi]).
ANGLE_OUTPUTS = frozenset({"alpha", "beta", "theta", "phi"})

UNITS: dict[str, str] = {
    "u": "m/s", "v": "m/s", "w": "m/s", "theta": "rad", "phi": "rad", "h": "m",
    "bias_ax": "m/s^2", "bias_ay": "m/s^2", "bias_az": "m/s^2",
    "bias_p": "rad/s", "bias_q": "rad/s", "bias_r": "rad/s",
    "scale_ax": "1", "scale_ay": "1", "scale_az": "1",
    "scale_p": "1", "scale_q": "1", "scale_r": "1",
    "bias_h": "m", "bias_V": "m/s", "bias_alpha": "rad", "bias_beta": "rad",
    "bias_theta": "rad", "bias_phi": "rad",
}
"""SI unit of every augmented-state element (FRD body axes, aerospace angles)."""
