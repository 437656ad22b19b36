"""Pressure altitude and height in an atmosphere off the standard one (ISA + dT).

Pressure altitude is the height at which the ISA has the measured static pressure. In
an atmosphere whose temperature is the ISA's plus a constant dT, hydrostatics give
d(height) / d(pressure altitude) = (T_ISA(h_p) + dT) / T_ISA(h_p), so height climbs
faster than pressure altitude on a warm day. Integrated from h_p = 0 (the constant
offset of a pressure altitude, e.g. from the altimeter setting, is bias_h):

- troposphere (h_p <= 11 km, T_ISA = T0 - L h_p):
  h = h_p - (dT / L) ln(1 - L h_p / T0);
- above (isothermal 216.65 K): h = h(11 km) + (h_p - 11 km) (1 + dT / 216.65).

The difference between geopotential and geometric height (0.3 % at 10 km) is left out.
"""

from __future__ import annotations

import numpy as np

T0 = 288.15  # K, ISA sea-level temperature
LAPSE = 0.0065  # K/m, ISA troposphere lapse rate
H_TROPOPAUSE = 11000.0  # m
T_TROPOPAUSE = T0 - LAPSE * H_TROPOPAUSE  # 216.65 K


def height_from_pressure_altitude(h_p: float | np.ndarray,
                                  isa_deviation: float) -> float | np.ndarray:
    """Height (m) of pressure altitude h_p (m) in ISA + isa_deviation (K); 0 at h_p = 0."""
    dT = float(isa_deviation)
    hp = np.asarray(h_p, float)
    low = np.minimum(hp, H_TROPOPAUSE)
    h = low - (dT / LAPSE) * np.log1p(-LAPSE * low / T0)
    h = h + np.maximum(hp - H_TROPOPAUSE, 0.0) * (1.0 + dT / T_TROPOPAUSE)
    return float(h) if np.ndim(h) == 0 else h


def pressure_altitude_from_height(h: float | np.ndarray,
                                  isa_deviation: float) -> float | np.ndarray:
    """The inverse of height_from_pressure_altitude (Newton; to 1e-9 m)."""
    hh = np.asarray(h, float)
    hp = hh.copy()
    dT = float(isa_deviation)
    for _ in range(50):
        t_isa = np.where(hp <= H_TROPOPAUSE, T0 - LAPSE * np.minimum(hp, H_TROPOPAUSE),
                         T_TROPOPAUSE)
        step = (height_from_pressure_altitude(hp, dT) - hh) * t_isa / (t_isa + dT)
        hp = hp - step
        if np.max(np.abs(step)) < 1e-9:
            break
    return float(hp) if np.ndim(hp) == 0 else hp

