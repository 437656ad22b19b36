"""The motion states at a (re)start, from the measured outputs and the instrument errors
carried: x0, its covariance and its correlation with the errors."""

from __future__ import annotations

import math

import numpy as np

from .models.aircraft import air_data_moved, output_gain, true_outputs
from .names import (
    CH_ALPHA,
    CH_BETA,
    CH_H,
    CH_PHI,
    CH_THETA,
    CH_V,
    G_STATIC,
    N_INPUT,
    N_STATE,
    OUTPUT_BIAS0,
    OUTPUT_NAMES,
    STATIC_ALPHA0,
    VANE_SCALE0,
)


def initial_motion_state(y: np.ndarray, r_var: np.ndarray, errors: np.ndarray,
                         P_err: np.ndarray, extra_var: np.ndarray, imu: np.ndarray,
                         air_pos: np.ndarray | None
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The motion states x0 (6,) from measured outputs y (6,: h, V, alpha, beta, theta,
    phi; NaN = not measured, V must be measured) with the instrument errors (20,) of
    covariance P_err, and (cov x0 (6, 6), cov(x0, errors) (6, 20)).

    x0 = g(y_true), y_true the outputs with the output errors taken off (true_outputs);
    an unmeasured alpha or beta is a loose guess (0.05, 0 rad; sigma 0.2 rad), an
    unmeasured theta (a switched-off channel, use.*) that of level flight (theta = alpha;
    sigma 0.2 rad), phi 0 (sigma 0.5 rad), h 0 (sigma 1000 m: unknown); an unmeasured
    channel's errors do not enter x0. With the
    air-data sensor at ``air_pos`` (FRD, m) from the IMU, y_true's air data are moved
    to the IMU with the IMU sample's rates (corrected by the errors). ``r_var``: the
    outputs' noise variances; ``extra_var``: added to the states' variances
    (``initial_sigma.*``).
    """
    z_err = np.concatenate([np.zeros(N_STATE), errors])
    channels = np.arange(len(OUTPUT_NAMES))
    measured = np.isfinite(y)
    gain = output_gain(z_err)
    yt = true_outputs(np.where(measured, y, 0.0), channels, z_err)
    r = r_var / gain**2
    # d y_true / d errors (6, 20): -1 / gain on the bias, -y_true / gain on the vane scale
    Je = np.zeros((len(OUTPUT_NAMES), errors.size))
    Je[channels, OUTPUT_BIAS0 - N_STATE + channels] = -1.0 / gain
    for k, ch in enumerate((CH_ALPHA, CH_BETA)):
        Je[ch, VANE_SCALE0 - N_STATE + k] = -yt[ch] / gain[ch]
    for ch, guess in ((CH_ALPHA, 0.05), (CH_BETA, 0.0)):
        if not measured[ch]:
            yt[ch], r[ch], Je[ch] = guess, 0.2**2, 0.0
    for ch, guess, sd in ((CH_THETA, yt[CH_ALPHA], 0.2), (CH_PHI, 0.0, 0.5), (CH_H, 0.0, 1e3)):
        if not measured[ch]:
            yt[ch], r[ch], Je[ch] = guess, sd**2, 0.0
    if measured[CH_H]:
        # h: the static source's error at the measured air data (z_err has no air velocity)
        static = yt[CH_ALPHA] * yt[CH_V] ** 2 / (2.0 * G_STATIC)
        yt[CH_H] -= errors[STATIC_ALPHA0 - N_STATE] * static
        Je[CH_H, STATIC_ALPHA0 - N_STATE] = -static
    if air_pos is not None and measured[CH_V : CH_BETA + 1].all():  # sensor -> IMU
        b, s = 0, N_INPUT
        omega = (imu[3:6] - errors[b + 3 : b + 6]) / (1.0 + errors[s + 3 : s + 6])
        yt[CH_V : CH_BETA + 1] = air_data_moved(yt[CH_V : CH_BETA + 1], omega, -air_pos)
    h, V, al, be, th, ph = yt
    ca, sa, cb, sb = math.cos(al), math.sin(al), math.cos(be), math.sin(be)
    x0 = np.array([V * ca * cb, V * sb, V * sa * cb, th, ph, h])
    Jg = np.zeros((N_STATE, len(OUTPUT_NAMES)))  # d x0 / d y_true
    Jg[0, CH_V], Jg[0, CH_ALPHA], Jg[0, CH_BETA] = ca * cb, -V * sa * cb, -V * ca * sb
    Jg[1, CH_V], Jg[1, CH_BETA] = sb, V * cb
    Jg[2, CH_V], Jg[2, CH_ALPHA], Jg[2, CH_BETA] = sa * cb, V * ca * cb, -V * sa * sb
    Jg[3, CH_THETA] = Jg[4, CH_PHI] = Jg[5, CH_H] = 1.0
    J = Jg @ Je  # d x0 / d errors
    P_xe = J @ P_err
    P_xx = Jg @ np.diag(r) @ Jg.T + P_xe @ J.T + np.diag(extra_var)
    return x0, 0.5 * (P_xx + P_xx.T), P_xe
