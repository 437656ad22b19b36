"""A small, seeded synthetic flight (samples, no bag) for estimator and sequencer tests."""

from __future__ import annotations

import math

import numpy as np

from flight_state_estimator.core.models.aircraft import outputs, rk4_step
from flight_state_estimator.core.names import ERROR_NAMES
from flight_state_estimator.core.sequencer import Sample

G = 9.80665
ERRORS = {n: 0.0 for n in ERROR_NAMES}
ERRORS.update(
    bias_ax=0.1,
    bias_az=-0.1,
    bias_q=0.003,
    bias_p=-0.002,
    scale_az=0.02,
    bias_V=1.0,
    bias_alpha=0.01,
    bias_theta=-0.01,
    bias_h=5.0,
)
NOISE = {"imu": (0.02, 0.02, 0.02, 0.001, 0.001, 0.001), "V": 0.2, "angle": 0.002, "h": 0.5}


def flight(duration: float = 20.0, seed: int = 0, t0: float = 1000.0) -> tuple[list[Sample], dict]:
    """Samples in stamp order (IMU 200 Hz, air data / attitude 50 Hz, altitude 25 Hz), truth."""
    rng = np.random.default_rng(seed)
    eb = np.array([ERRORS[n] for n in ERROR_NAMES])
    th = 0.05
    x = np.array([60 * math.cos(th), 0, 60 * math.sin(th), th, 0, 1000.0])
    dt = 0.005
    out: list[Sample] = []
    for i in range(round(duration / dt)):
        t = i * dt
        p, q, r = 0.3 * math.sin(0.5 * t), 0.05 * math.sin(1.3 * t), 0.1 * math.sin(0.4 * t)
        u, v, w, th_, ph, _ = x
        az = -(G * math.cos(th_) * math.cos(ph) + q * u - p * v) - 0.5 * (w - 3.0)
        ay = -(-r * u + p * w + G * math.cos(th_) * math.sin(ph)) - 0.5 * v
        ax = G * math.sin(th_) - r * v + q * w + 0.3 * math.sin(0.2 * t)
        a = np.array([ax, ay, az, p, q, r])
        meas = (1 + eb[6:12]) * a + eb[:6] + rng.normal(0, NOISE["imu"])
        ts = t0 + t
        if i % 4 == 0:
            y = outputs(x) + eb[12:18]  # (no vane scale or static errors in this flight)
            na = NOISE["angle"]
            out.append(
                Sample(
                    "air_data",
                    ts,
                    (
                        y[1] + rng.normal(0, NOISE["V"]),
                        y[2] + rng.normal(0, na),
                        y[3] + rng.normal(0, na),
                    ),
                )
            )
            out.append(
                Sample("attitude", ts, (y[4] + rng.normal(0, na), y[5] + rng.normal(0, na), 0.0))
            )
        if i % 8 == 0:
            out.append(Sample("altitude", ts, (x[5] + eb[12] + rng.normal(0, NOISE["h"]),)))
        out.append(Sample("imu", ts, tuple(float(m) for m in meas)))
        x = rk4_step(x, a, G, dt)
    return out, {"errors": dict(ERRORS), "x_final": x}
