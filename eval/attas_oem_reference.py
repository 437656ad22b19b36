"""Independent output-error (maximum-likelihood) reference fit of the ATTAS instrument errors.

    .venv/bin/python eval/attas_oem_reference.py               # all runs, tables, JSON
    .venv/bin/python eval/attas_oem_reference.py --no-scan     # without the time-shift scans
    .venv/bin/python eval/attas_oem_reference.py --selftest 10 # plus synthetic-data checks

Written from scratch; it does not import ``flight_state_estimator`` so that it can judge it.
Data: the two DLR ATTAS elevator maneuvers of Jategaonkar's FVSysID data set
(``/work/shared/data/attas``, 25 Hz, 626 samples each), fitted alone and jointly (common
instrument errors, each maneuver its own initial state).

Model (the product's, states at the accelerometer point, body FRD, SI)::

    x = (u, v, w, theta, phi, h [, psi])
    udot = r v - q w - g sin(theta) + ax          thetadot = q cos(phi) - r sin(phi)
    vdot = -r u + p w + g cos(theta) sin(phi) + ay
    wdot = q u - p v + g cos(theta) cos(phi) + az  phidot = p + (q sin(phi) + r cos(phi)) tan(theta)
    hdot = u sin(theta) - v sin(phi) cos(theta) - w cos(phi) cos(theta)
    psidot = (q sin(phi) + r cos(phi)) / cos(theta)          (``book`` variants only)

with true inputs (meas - bias) / (1 + scale). Outputs: the air velocity at the noseboom
(u, v, w) + omega x r_nb; V = |.| + bias_V, alpha_m = (1 + scale_alpha) atan2(w, u) +
bias_alpha, beta_m = (1 + scale_beta) asin(v / V) + bias_beta, theta + bias_theta, phi +
bias_phi, h + bias_h, psi. RK4 at the sample interval, inputs linear between samples.

Variants: ``full`` (the product's 20 errors, its priors), ``book`` (FVSysID test case 22:
six input biases and the vanes' scale and bias, psi added, no priors),
``full_no_vane_scale``, ``full_scale_h`` (a pressure-altitude scale factor), and the
exploratory ``book_bookdefs`` (the book's V at the CG and beta = atan2(v, u)),
``full_h_alpha`` (a static-source error h_m += k alpha), ``full_acc_pitch`` (a pitch
misalignment of the accelerometers), ``full_delays`` / ``full_h_alpha_delays`` (free delays
of h, V, the vanes and the attitude behind the IMU; 1 s trimmed from both ends of each
maneuver, ``full_trim`` being the same cost window without them).

Estimator: relaxation Gauss-Newton / Levenberg-Marquardt on the ML cost (the diagonal R
re-estimated from the residuals at every iteration), optional Gaussian priors on the
instrument errors, central finite-difference sensitivities vectorised over the parameters
(numba RK4), a BFGS polish where Gauss-Newton only creeps. Sigmas: the Cramer-Rao bound
(inverse information matrix with the prior) and the Morelli & Klein coloured-residual bound
M^-1 [sum_i sum_j S_i' R^-1 Rvv(i-j) R^-1 S_j + P^-1] M^-1. Diagnostics: residual
cross-correlations at small lags, least-squares delays, and time-shift scans (a channel
group modelled as d samples late, refitted, cost change).

Writes ``eval/results/attas_oem_reference.json`` and prints the tables.

About 1000 lines: self-contained on purpose (its own model, sensitivities, coloured-
residual correction, variants and self-test), so that it shares no code with what it
judges.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numba
import numpy as np
import scipy
import scipy.linalg
import scipy.optimize

ROOT = Path(__file__).resolve().parents[1]
DATA_DIR = Path("/work/shared/data/attas")
DATA_FILES = ("fAttasElv1.csv", "fAttasElv2.csv")
RESULTS = ROOT / "eval" / "results" / "attas_oem_reference.json"
SCAN_FAST = [-1.0, -0.5, -0.25, 0.0, 0.25, 0.5, 1.0]
SCAN_SLOW = [-2.0, -1.0, 0.0, 1.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 16.0, 20.0]
SCAN_TRIM = 21

G = 9.80
FT = 0.3048
DEG = np.pi / 180.0
R_ACC = np.array([-1.010, 0.886, 0.103])
R_NB_CG = np.array([13.080, -0.010, -0.027])
R_NB = R_NB_CG - R_ACC
"""Noseboom relative to the accelerometer package (body FRD, m)."""

STATES = ("u", "v", "w", "theta", "phi", "h", "psi")
OUTPUTS = ("h", "V", "alpha", "beta", "theta", "phi", "psi")
OUT_UNIT = {"h": "m", "V": "m/s", "alpha": "deg", "beta": "deg", "theta": "deg",
            "phi": "deg", "psi": "deg"}
OUT_DISPLAY = {"h": 1.0, "V": 1.0, "alpha": 1 / DEG, "beta": 1 / DEG, "theta": 1 / DEG,
               "phi": 1 / DEG, "psi": 1 / DEG}
INPUTS = ("ax", "ay", "az", "p", "q", "r")
ERRORS = (
    tuple(f"bias_{k}" for k in INPUTS)
    + tuple(f"scale_{k}" for k in INPUTS)
    + ("bias_h", "bias_V", "bias_alpha", "bias_beta", "bias_theta", "bias_phi",
       "scale_alpha", "scale_beta", "scale_h", "h_alpha", "acc_pitch",
       "delay_h", "delay_V", "delay_vanes", "delay_attitude")
)
"""All errors the model knows; h_alpha (pressure-altitude error per rad of alpha, a static
source position error) and acc_pitch (pitch misalignment of the accelerometer triad) are
only in the exploratory variants, as are the delays (s) of the altitude, the airspeed, the
two vanes and the two attitude angles behind the IMU (the model output at t - delay is
compared with the sample at t)."""
DELAY_CHANNELS = {"delay_h": (0,), "delay_V": (1,), "delay_vanes": (2, 3),
                  "delay_attitude": (4, 5)}
EI = {n: i for i, n in enumerate(ERRORS)}
FULL20 = ERRORS[:20]
BOOK = ("bias_ax", "bias_ay", "bias_az", "bias_p", "bias_q", "bias_r",
        "scale_alpha", "bias_alpha", "scale_beta", "bias_beta")

PRIOR_SIGMA: dict[str, float] = {
    **{f"bias_{k}": 0.3 for k in ("ax", "ay", "az")},
    **{f"bias_{k}": 0.01 for k in ("p", "q", "r")},
    **{f"scale_{k}": 0.05 for k in INPUTS},
    "bias_h": 20.0, "bias_V": 3.0,
    **{f"bias_{k}": 0.03 for k in ("alpha", "beta", "theta", "phi")},
    "scale_alpha": 0.1, "scale_beta": 0.1,
    "scale_h": 0.05,
}
"""The product's priors (scale_h: its altitude_scale_sigma default; h_alpha and acc_pitch
have none)."""

UNIT = {
    **{f"bias_{k}": "m/s^2" for k in ("ax", "ay", "az")},
    **{f"bias_{k}": "rad/s" for k in ("p", "q", "r")},
    **{f"scale_{k}": "1" for k in (*INPUTS, "alpha", "beta", "h")},
    "bias_h": "m", "bias_V": "m/s", "h_alpha": "m/rad", "acc_pitch": "rad",
    **{k: "s" for k in DELAY_CHANNELS},
    **{f"bias_{k}": "rad" for k in ("alpha", "beta", "theta", "phi")},
    "u0": "m/s", "v0": "m/s", "w0": "m/s", "theta0": "rad", "phi0": "rad", "h0": "m",
    "psi0": "rad",
}
DISPLAY = {"m/s^2": (1.0, "m/s^2"), "rad/s": (1 / DEG, "deg/s"), "1": (100.0, "%"),
           "m": (1.0, "m"), "m/s": (1.0, "m/s"), "rad": (1 / DEG, "deg"),
           "m/rad": (DEG, "m/deg"), "s": (1000.0, "ms")}

# Finite-difference steps (absolute, SI).
FD_STEP = {
    "u0": 1e-4, "v0": 1e-4, "w0": 1e-4, "theta0": 1e-6, "phi0": 1e-6, "h0": 1e-3,
    "psi0": 1e-6,
    **{f"bias_{k}": 1e-5 for k in ("ax", "ay", "az")},
    **{f"bias_{k}": 1e-7 for k in ("p", "q", "r")},
    **{f"scale_{k}": 1e-4 for k in (*INPUTS, "alpha", "beta", "h")},
    "bias_h": 1e-3, "bias_V": 1e-4, "h_alpha": 1e-2, "acc_pitch": 1e-6,
    **{k: 1e-4 for k in DELAY_CHANNELS},
    **{f"bias_{k}": 1e-6 for k in ("alpha", "beta", "theta", "phi")},
}


@dataclass
class Maneuver:
    """One maneuver's measured inputs (SI, FRD) and outputs (h, V, alpha, beta, theta, phi,
    psi; m, m/s, rad)."""

    name: str
    t: np.ndarray
    u: np.ndarray
    z: np.ndarray
    dt: float = 0.04


@dataclass
class Variant:
    """Which errors are free, whether priors apply, whether psi is a state and output."""

    name: str
    free: tuple[str, ...]
    priors: bool
    psi: bool
    book_outputs: bool = False
    skip: tuple[str, ...] = ()
    trim: int = 0
    """Samples left out of the cost at both ends (room for the delays)."""


VARIANTS = {
    "full": Variant("full", FULL20, True, False),
    "book": Variant("book", BOOK, False, True),
    "full_no_vane_scale": Variant(
        "full_no_vane_scale", tuple(e for e in FULL20 if e not in ("scale_alpha", "scale_beta")),
        True, False),
    "full_scale_h": Variant("full_scale_h", (*FULL20, "scale_h"), True, False),
    "full_h_alpha": Variant("full_h_alpha", (*FULL20, "h_alpha"), True, False),
    "full_acc_pitch": Variant("full_acc_pitch", (*FULL20, "acc_pitch"), True, False),
    "full_trim": Variant("full_trim", FULL20, True, False, trim=25),
    "full_delays": Variant("full_delays", (*FULL20, *DELAY_CHANNELS), True, False, trim=25),
    "full_h_alpha_delays": Variant("full_h_alpha_delays", (*FULL20, "h_alpha", *DELAY_CHANNELS),
                                   True, False, trim=25),
    "book_bookdefs": Variant("book_bookdefs", BOOK, False, True, book_outputs=True),
}


def load_maneuver(path: Path) -> Maneuver:
    """Read one ATTAS CSV file into SI units."""
    d = np.genfromtxt(path, delimiter=",", names=True)
    u = np.column_stack([d["AXCG"], d["AYCG"], d["AZCG"],
                         d["PRGX"] * DEG, d["QRGY"] * DEG, d["RRGZ"] * DEG])
    z = np.column_stack([d["HQNH"] * FT, d["VTASCG"], d["ALCG"] * DEG, d["BECG"] * DEG,
                         d["THE"] * DEG, d["PHI"] * DEG, d["PSI"] * DEG])
    dt = float(np.median(np.diff(d["T"])))
    return Maneuver(path.stem.replace("fAttas", "").lower(), d["T"], u, z, dt)


# ----------------------------------------------------------------------------------------
# Model
# ----------------------------------------------------------------------------------------

@numba.njit(cache=False)
def _deriv(x: np.ndarray, ui: np.ndarray, psi: bool, out: np.ndarray) -> None:
    u, v, w, th, ph = x[0], x[1], x[2], x[3], x[4]
    p, q, r = ui[3], ui[4], ui[5]
    sth, cth, sph, cph = np.sin(th), np.cos(th), np.sin(ph), np.cos(ph)
    qs_rc = q * sph + r * cph
    out[0] = r * v - q * w - G * sth + ui[0]
    out[1] = -r * u + p * w + G * cth * sph + ui[1]
    out[2] = q * u - p * v + G * cth * cph + ui[2]
    out[3] = q * cph - r * sph
    out[4] = p + qs_rc * sth / cth
    out[5] = u * sth - v * sph * cth - w * cph * cth
    if psi:
        out[6] = qs_rc / cth


@numba.njit(cache=False)
def _integrate(ut: np.ndarray, x0: np.ndarray, dt: float, psi: bool) -> np.ndarray:
    """RK4 of the kinematics: corrected inputs ut (N, 6, P), x0 (nx, P) -> X (N, nx, P)."""
    N, _, P = ut.shape
    nx = x0.shape[0]
    X = np.empty((N, nx, P))
    x = np.empty(nx)
    xt = np.empty(nx)
    k1 = np.empty(nx)
    k2 = np.empty(nx)
    k3 = np.empty(nx)
    k4 = np.empty(nx)
    u0 = np.empty(6)
    um = np.empty(6)
    u1 = np.empty(6)
    for j in range(P):
        for i in range(nx):
            x[i] = x0[i, j]
            X[0, i, j] = x[i]
        for k in range(N - 1):
            for i in range(6):
                u0[i] = ut[k, i, j]
                u1[i] = ut[k + 1, i, j]
                um[i] = 0.5 * (u0[i] + u1[i])
            _deriv(x, u0, psi, k1)
            for i in range(nx):
                xt[i] = x[i] + 0.5 * dt * k1[i]
            _deriv(xt, um, psi, k2)
            for i in range(nx):
                xt[i] = x[i] + 0.5 * dt * k2[i]
            _deriv(xt, um, psi, k3)
            for i in range(nx):
                xt[i] = x[i] + dt * k3[i]
            _deriv(xt, u1, psi, k4)
            for i in range(nx):
                x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
                X[k + 1, i, j] = x[i]
    return X


def corrected_inputs(man: Maneuver, err: np.ndarray) -> np.ndarray:
    """True inputs (N, 6, P) = (meas - bias) / (1 + scale) for P error vectors (P, nerr)."""
    b = err[:, 0:6]
    s = err[:, 6:12]
    um = np.repeat(man.u[:, :, None], err.shape[0], axis=2)
    eps = err[:, EI["acc_pitch"]]
    if np.any(eps):
        ce, se = np.cos(eps)[None], np.sin(eps)[None]
        ax, az = man.u[:, 0:1], man.u[:, 2:3]
        um[:, 0] = ce * ax + se * az
        um[:, 2] = -se * ax + ce * az
    return (um - b.T[None]) / (1.0 + s.T[None])


def simulate(man: Maneuver, x0: np.ndarray, err: np.ndarray, var: Variant) -> np.ndarray:
    """Outputs (P, N, ny) for P parameter sets: x0 (P, 7), err (P, len(ERRORS))."""
    nx = 7 if var.psi else 6
    ut = corrected_inputs(man, err)
    X = _integrate(np.ascontiguousarray(ut), np.ascontiguousarray(x0.T[:nx]), man.dt, var.psi)
    return observe(X, ut, err, var)


def observe(X: np.ndarray, ut: np.ndarray, err: np.ndarray, var: Variant) -> np.ndarray:
    """Model outputs (P, N, ny) from states (N, nx, P) and corrected inputs (N, 6, P)."""
    p, q, r = ut[:, 3], ut[:, 4], ut[:, 5]
    rx, ry, rz = R_NB
    un = X[:, 0] + q * rz - r * ry
    vn = X[:, 1] + r * rx - p * rz
    wn = X[:, 2] + p * ry - q * rx
    vnb = np.sqrt(un * un + vn * vn + wn * wn)
    alpha = np.arctan2(wn, un)
    if var.book_outputs:
        cx, cy, cz = -R_ACC
        uc = X[:, 0] + q * cz - r * cy
        vc = X[:, 1] + r * cx - p * cz
        wc = X[:, 2] + p * cy - q * cx
        V = np.sqrt(uc * uc + vc * vc + wc * wc)
        beta = np.arctan2(vn, un)
    else:
        V = vnb
        beta = np.arcsin(vn / vnb)
    e = err.T[:, None, :]  # (nerr, 1, P)
    h = X[:, 5]
    hm = h + e[EI["bias_h"]] + e[EI["scale_h"]] * (h - X[0, 5][None]) + e[EI["h_alpha"]] * alpha
    ys = [hm, V + e[EI["bias_V"]],
          (1.0 + e[EI["scale_alpha"]]) * alpha + e[EI["bias_alpha"]],
          (1.0 + e[EI["scale_beta"]]) * beta + e[EI["bias_beta"]],
          X[:, 3] + e[EI["bias_theta"]], X[:, 4] + e[EI["bias_phi"]]]
    if var.psi:
        ys.append(X[:, 6])
    return np.stack(ys, axis=-1).transpose(1, 0, 2)  # (P, N, ny)


# ----------------------------------------------------------------------------------------
# Problem set-up and the estimator
# ----------------------------------------------------------------------------------------

@dataclass
class Problem:
    """Parameter bookkeeping: per-maneuver initial states, then the free errors."""

    mans: list[Maneuver]
    var: Variant
    names: list[str] = field(default_factory=list)
    fixed_err: np.ndarray = field(default_factory=lambda: np.zeros(len(ERRORS)))
    delay: np.ndarray | None = None
    """Per output channel, samples by which the measurement is modelled as late."""
    trim: int = 0
    """Samples left out of the cost at both ends of each maneuver (for the delays)."""

    def __post_init__(self) -> None:
        self.trim = max(self.trim, self.var.trim)
        self.nx = 7 if self.var.psi else 6
        self.ny = self.nx
        self.names = [f"{m.name}.{s}0" for m in self.mans for s in STATES[: self.nx]]
        self.names += list(self.var.free)
        self.n0 = self.nx * len(self.mans)
        self.free_idx = np.array([EI[e] for e in self.var.free], dtype=int)
        self.prior_inv = np.zeros(len(self.names))
        if self.var.priors:
            for j, e in enumerate(self.var.free):
                if e in PRIOR_SIGMA:
                    self.prior_inv[self.n0 + j] = 1.0 / PRIOR_SIGMA[e] ** 2
        self.step = np.array([FD_STEP[n.split(".")[-1]] for n in self.names])
        self.use = np.array([o not in self.var.skip for o in OUTPUTS[: self.ny]], dtype=float)

    def initial(self) -> np.ndarray:
        """Initial guess: initial states from the first sample, errors 0."""
        th = []
        for m in self.mans:
            h, V, a, b, tht, ph, ps = m.z[0]
            vnb = V * np.array([np.cos(a) * np.cos(b), np.sin(b), np.sin(a) * np.cos(b)])
            vimu = vnb - np.cross(m.u[0, 3:6], R_NB)
            th += [*vimu, tht, ph, h, ps][: self.nx]
        return np.array(th + [0.0] * len(self.var.free))

    def split(self, theta: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(x0, err) of maneuver i for a batch of parameter vectors theta (P, np)."""
        x0 = theta[:, i * self.nx:(i + 1) * self.nx]
        if x0.shape[1] < 7:
            x0 = np.hstack([x0, np.zeros((x0.shape[0], 7 - x0.shape[1]))])
        err = np.tile(self.fixed_err, (theta.shape[0], 1))
        err[:, self.free_idx] = theta[:, self.n0:]
        return x0, err

    def window(self, y: np.ndarray, err: np.ndarray, dt: float) -> np.ndarray:
        """Model outputs (P, N, ny) delayed per channel (cubic interpolation of the model,
        not of the noisy data) and cut to the samples in the cost."""
        P, N, ny = y.shape
        k = np.arange(self.trim, N - self.trim)
        D = np.zeros((P, ny))
        if self.delay is not None:
            D += self.delay[None, :ny]
        for name, chans in DELAY_CHANNELS.items():
            for c in chans:
                D[:, c] += err[:, EI[name]] / dt
        if not np.any(D):
            return y[:, k]
        out = np.empty((P, len(k), ny))
        for c in range(ny):
            if not np.any(D[:, c]):
                out[:, :, c] = y[:, k, c]
                continue
            # Catmull-Rom cubic through the model samples: smooth in the delay (C1)
            f = k[None, :] - D[:, c:c + 1]
            i0 = np.clip(np.floor(f).astype(int), 1, N - 3)
            w = f - i0
            yc = y[:, :, c]

            def at(i: np.ndarray, yc: np.ndarray = yc) -> np.ndarray:
                return np.take_along_axis(yc, i, axis=1)

            y0, y1, ym, y2 = at(i0), at(i0 + 1), at(i0 - 1), at(i0 + 2)
            m0, m1 = 0.5 * (y1 - ym), 0.5 * (y2 - y0)
            w2, w3 = w * w, w * w * w
            out[:, :, c] = ((2 * w3 - 3 * w2 + 1) * y0 + (w3 - 2 * w2 + w) * m0
                            + (-2 * w3 + 3 * w2) * y1 + (w3 - w2) * m1)
        return out

    def outputs(self, theta: np.ndarray) -> list[np.ndarray]:
        """Model outputs (N, ny) per maneuver."""
        out = []
        for i, m in enumerate(self.mans):
            x0, err = self.split(theta[None], i)
            out.append(self.window(simulate(m, x0, err, self.var), err, m.dt)[0])
        return out

    def sensitivities(self, theta: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Outputs and central-difference sensitivities (N, ny, np) per maneuver."""
        ys, Ss = [], []
        npar = len(theta)
        for i, m in enumerate(self.mans):
            idx = np.r_[np.arange(i * self.nx, (i + 1) * self.nx), np.arange(self.n0, npar)]
            k = len(idx)
            th = np.tile(theta, (1 + 2 * k, 1))
            th[1 + np.arange(k), idx] += self.step[idx]
            th[1 + k + np.arange(k), idx] -= self.step[idx]
            x0, err = self.split(th, i)
            y = self.window(simulate(m, x0, err, self.var), err, m.dt)
            S = np.zeros((y.shape[1], self.ny, npar))
            S[:, :, idx] = ((y[1:1 + k] - y[1 + k:]) / (2.0 * self.step[idx])[:, None, None]
                            ).transpose(1, 2, 0)
            ys.append(y[0])
            Ss.append(S)
        return ys, Ss

    def residuals(self, ys: list[np.ndarray]) -> list[np.ndarray]:
        """Measured minus model outputs per maneuver."""
        return [m.z[self.trim:m.z.shape[0] - self.trim, : self.ny] - y
                for m, y in zip(self.mans, ys, strict=True)]

    def cost(self, theta: np.ndarray, res: list[np.ndarray] | None = None) -> float:
        """Concentrated negative log-likelihood (R at its ML value) plus the prior term."""
        if res is None:
            res = self.residuals(self.outputs(theta))
        v = np.vstack(res)
        n = v.shape[0]
        R = np.mean(v * v, axis=0)
        return float(0.5 * n * np.sum(self.use * np.log(R)) + 0.5 * n * np.sum(self.use)
                     + 0.5 * np.sum(self.prior_inv * theta ** 2))


def scaled_inverse(M: np.ndarray) -> np.ndarray:
    """Inverse of a symmetric information matrix after scaling to unit diagonal; rows
    without any information get NaN."""
    d = np.sqrt(np.diag(M))
    zero = d == 0.0
    d[zero] = 1.0
    Ms = M / np.outer(d, d)
    Ms[zero, zero] = 1.0
    inv = np.linalg.inv(Ms) / np.outer(d, d)
    inv[zero, :] = np.nan
    inv[:, zero] = np.nan
    return inv


def coloured_middle(Ss: list[np.ndarray], res: list[np.ndarray], Rinv: np.ndarray) -> np.ndarray:
    """sum_i sum_j S_i' R^-1 Rvv(i-j) R^-1 S_j over all lags, maneuvers independent."""
    npar = Ss[0].shape[2]
    B = np.zeros((npar, npar))
    for S, v in zip(Ss, res, strict=True):
        N, ny = v.shape
        Z = S * Rinv[None, :, None]
        for a in range(ny):
            for b in range(ny):
                # Rvv_ab(m) = 1/N sum_j v_a(j+m) v_b(j), m = -(N-1)..N-1
                full = np.correlate(v[:, a], v[:, b], mode="full") / N  # index m + N - 1
                col = full[N - 1:]          # m >= 0: T[i, j] with i >= j
                row = full[N - 1::-1]       # m <= 0
                T = scipy.linalg.toeplitz(col, row)
                B += Z[:, a, :].T @ (T @ Z[:, b, :])
    return B


def lag_corr(x: np.ndarray, y: np.ndarray, lag: int) -> float:
    """corr(x(t), y(t - lag)) over the overlap."""
    if lag > 0:
        x, y = x[lag:], y[:-lag]
    elif lag < 0:
        x, y = x[:lag], y[-lag:]
    x = x - x.mean()
    y = y - y.mean()
    return float(np.sum(x * y) / np.sqrt(np.sum(x * x) * np.sum(y * y)))


def _gn_system(prob: Problem, theta: np.ndarray) -> tuple[Any, ...]:
    """Outputs, sensitivities, residuals, R = mean residual^2, information M and the
    gradient g of minus the cost, all at theta with R held."""
    ys, Ss = prob.sensitivities(theta)
    res = prob.residuals(ys)
    v = np.vstack(res)
    R = np.mean(v * v, axis=0)
    Rinv = prob.use / R
    M = np.diag(prob.prior_inv).astype(float)
    g = -prob.prior_inv * theta
    for S, r in zip(Ss, res, strict=True):
        SW = S * Rinv[None, :, None]
        M += np.einsum("nip,niq->pq", SW, S)
        g += np.einsum("nip,ni->p", SW, r)
    return ys, Ss, res, R, M, g


def _scaling(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = np.sqrt(np.diag(M))
    zero = d == 0.0  # a parameter without information (only in exploratory runs)
    d[zero] = 1.0
    Ms = M / np.outer(d, d)
    Ms[zero, zero] = 1.0
    return d, Ms


def _gauss_newton(prob: Problem, theta: np.ndarray, max_iter: int, tol_cost: float,
                  tol_step: float) -> tuple[np.ndarray, float, int, bool, list[float]]:
    """Relaxation iterations: R from the residuals, then a Levenberg-Marquardt step."""
    lam = 0.0
    J = prob.cost(theta)
    history = [J]
    it = 0
    for it in range(1, max_iter + 1):
        _, _, _, _, M, g = _gn_system(prob, theta)
        d, Ms = _scaling(M)
        gs = g / d
        accepted = False
        for _ in range(14):
            step = np.linalg.solve(Ms + lam * np.eye(len(d)), gs) / d
            Jn = prob.cost(theta + step)
            if Jn <= J:
                accepted = True
                break
            lam = 1e-3 if lam == 0.0 else lam * 10.0
        if not accepted:
            # no decrease along any LM step: converged if the GN model predicts none either
            st = np.linalg.solve(Ms, gs)
            return theta, J, it, bool(0.5 * gs @ st < tol_cost), history
        crb = np.sqrt(np.abs(np.diag(scaled_inverse(M))))
        dJ = J - Jn
        theta = theta + step
        J = Jn
        history.append(J)
        lam = 0.0 if lam <= 1e-3 else lam / 10.0
        if dJ < tol_cost and np.nanmax(np.abs(step) / crb) < tol_step:
            return theta, J, it, True, history
    return theta, J, it, False, history


def fit(prob: Problem, theta0: np.ndarray | None = None, max_iter: int = 15,
        tol_cost: float = 1e-4, tol_step: float = 1e-2, sigmas: bool = True) -> dict[str, Any]:
    """ML output-error fit: relaxation Gauss-Newton (R = mean residual^2, then an LM step).

    Where the Gauss-Newton iterations only creep (a long curved valley of nearly
    unidentifiable combinations, e.g. phi0 / bias_phi / bias_ay on one maneuver, on which
    the Gauss-Newton model of the cost is poor), the cost with R at its ML value is
    polished by BFGS (exact gradient from the sensitivities, initial inverse Hessian the
    Gauss-Newton one) and the Gauss-Newton iterations are then resumed to confirm the
    minimum. Same cost, same minimum; only the route differs.
    """
    theta = prob.initial() if theta0 is None else theta0.copy()
    theta, J, it, converged, history = _gauss_newton(prob, theta, max_iter, tol_cost, tol_step)
    method = "gauss-newton"
    bfgs_iter = 0
    if not converged:
        _, _, _, _, M, _ = _gn_system(prob, theta)
        d, Ms = _scaling(M)
        H0 = np.linalg.inv(Ms)
        H0 = 0.5 * (H0 + H0.T)
        base = theta.copy()

        def fun(xs: np.ndarray) -> tuple[float, np.ndarray]:
            th = base + xs / d
            _, _, res, _, _, g = _gn_system(prob, th)
            return prob.cost(th, res), -g / d

        r = scipy.optimize.minimize(fun, np.zeros(len(d)), jac=True, method="BFGS",
                                    options={"hess_inv0": H0, "gtol": 1e-6, "maxiter": 3000})
        bfgs_iter = int(r.nit)
        if r.fun < J:
            theta = base + r.x / d
        theta, J, it2, converged, hist2 = _gauss_newton(prob, theta, 20, tol_cost, tol_step)
        it += it2
        history += hist2
        method = "gauss-newton + bfgs"
    out = {"theta": theta, "cost": J, "iterations": it, "converged": converged,
           "history": history, "method": method, "bfgs_iterations": bfgs_iter}
    ys, Ss, res, R, M, g = _gn_system(prob, theta)
    Rinv = prob.use / R
    out.update(ys=ys, res=res, R=R, M=M, gradient_scaled_max=float(
        np.max(np.abs(g / _scaling(M)[0]))))
    if sigmas:
        Minv = scaled_inverse(M)
        B = coloured_middle(Ss, res, Rinv) + np.diag(prob.prior_inv)
        nan = np.isnan(np.diag(Minv))
        Mi0 = np.nan_to_num(Minv)
        Cc = Mi0 @ B @ Mi0
        Cc[nan, :] = np.nan
        Cc[:, nan] = np.nan
        out.update(cov=Minv, cov_col=Cc)
    return out


# ----------------------------------------------------------------------------------------
# Runs and reporting
# ----------------------------------------------------------------------------------------

def summarise(prob: Problem, out: dict[str, Any]) -> dict[str, Any]:
    """JSON-ready record of one fit."""
    names = prob.names
    th = out["theta"]
    sd = np.sqrt(np.diag(out["cov"]))
    sdc = np.sqrt(np.diag(out["cov_col"]))
    corr = out["cov"] / np.outer(sd, sd)
    res = out["res"]
    outs = OUTPUTS[: prob.ny]
    params = {}
    for j, n in enumerate(names):
        key = n.split(".")[-1]
        rec = {"estimate": float(th[j]), "sigma_cr": float(sd[j]), "sigma_coloured": float(sdc[j]),
               "unit": UNIT[key]}
        if prob.prior_inv[j] > 0:
            rec["prior_sigma"] = PRIOR_SIGMA[key]
            rec["sigma_over_prior"] = float(sd[j] * np.sqrt(prob.prior_inv[j]))
        params[n] = rec
    pairs = []
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            if abs(corr[i, j]) > 0.9 and (i >= prob.n0 or j >= prob.n0):
                pairs.append({"a": names[i], "b": names[j], "rho": float(corr[i, j])})
    pairs.sort(key=lambda p: -abs(p["rho"]))
    ie = list(range(prob.n0, len(names)))
    rms, lag1 = {}, {}
    for c, o in enumerate(outs):
        allv = np.concatenate([r[:, c] for r in res])
        rms[o] = float(np.sqrt(np.mean(allv ** 2)) * OUT_DISPLAY[o])
        num = sum(float(np.sum(r[1:, c] * r[:-1, c])) for r in res)
        lag1[o] = num / float(np.sum(allv ** 2))
    return {
        "variant": prob.var.name, "maneuvers": [m.name for m in prob.mans],
        "free_errors": list(prob.var.free), "priors": prob.var.priors,
        "outputs": list(outs), "n_samples": int(sum(m.u.shape[0] for m in prob.mans)),
        "parameters": params,
        "residual_rms": rms, "residual_rms_units": {o: OUT_UNIT[o] for o in outs},
        "R_estimated_SI": {o: float(out["R"][c]) for c, o in enumerate(outs)},
        "cost": float(out["cost"]),
        "cost_definition": "N/2 sum ln R_ii + N ny / 2 + 1/2 sum (theta/sigma_prior)^2",
        "ln_det_R": float(np.sum(prob.use * np.log(out["R"]))),
        "outputs_not_in_cost": list(prob.var.skip),
        "iterations": int(out["iterations"]), "converged": bool(out["converged"]),
        "method": out["method"], "bfgs_iterations": out["bfgs_iterations"],
        "gradient_max_scaled": out["gradient_scaled_max"],
        "correlations_over_0.9": pairs,
        "correlation_matrix_errors": {
            "names": [names[i] for i in ie],
            "rho": [[round(float(corr[i, j]), 4) for j in ie] for i in ie]},
        "correlation_with_initial_u": {
            names[i]: [round(float(corr[i, k * prob.nx]), 4) for k in range(len(prob.mans))]
            for i in ie},
        "residual_lag1_autocorrelation": lag1,
    }


def diagnostics(prob: Problem, out: dict[str, Any], lags: range) -> dict[str, Any]:
    """Residual cross-correlations at small lags and LS delay estimates per channel."""
    outs = OUTPUTS[: prob.ny]
    oi = {o: c for c, o in enumerate(outs)}
    res, ys = out["res"], out["ys"]

    def xc(fa, fb) -> dict[str, float]:
        d = {}
        for lag in lags:
            vals = [lag_corr(fa(i), fb(i), lag) for i in range(len(res))]
            d[str(lag)] = float(np.mean(vals))
        return d

    def r_(o):
        return lambda i: res[i][:, oi[o]]

    def q_(i):
        return prob.mans[i].u[:, 4]

    def p_(i):
        return prob.mans[i].u[:, 3]

    def rr_(i):
        return prob.mans[i].u[:, 5]

    cross = {
        "res_alpha__q_meas": xc(r_("alpha"), q_),
        "res_alpha__res_theta": xc(r_("alpha"), r_("theta")),
        "res_V__res_theta": xc(r_("V"), r_("theta")),
        "res_h__res_theta": xc(r_("h"), r_("theta")),
        "res_beta__p_meas": xc(r_("beta"), p_),
        "res_beta__r_meas": xc(r_("beta"), rr_),
        "res_beta__res_phi": xc(r_("beta"), r_("phi")),
        "res_alpha__res_V": xc(r_("alpha"), r_("V")),
    }
    # residual ~ -tau * d(model output)/dt: least-squares tau per channel (s)
    tau = {}
    for o in outs:
        c = oi[o]
        num = den = 0.0
        for i, m in enumerate(prob.mans):
            yd = np.gradient(ys[i][:, c], m.dt)
            num += float(np.sum(res[i][:, c] * yd))
            den += float(np.sum(yd * yd))
        tau[o] = -num / den
    return {"lags_samples": list(lags),
            "lag_convention": "corr(a(t), b(t - lag)); lag > 0: a follows b",
            "cross_correlation": cross,
            "ls_delay_s": tau,
            "ls_delay_note": "tau fitted in residual = -tau * d(y_model)/dt; tau > 0: the "
                             "measured channel lags the model"}


SHIFT_GROUPS: dict[str, tuple[tuple[int, ...], list[float]]] = {
    "h": ((0,), SCAN_SLOW), "V": ((1,), SCAN_SLOW), "alpha": ((2,), SCAN_FAST),
    "beta": ((3,), SCAN_FAST), "theta": ((4,), SCAN_FAST), "phi": ((5,), SCAN_FAST),
    "vanes(alpha,beta)": ((2, 3), SCAN_FAST), "attitude(theta,phi)": ((4, 5), SCAN_FAST),
    "imu_inputs": ((), SCAN_FAST),
}
"""Channel groups shifted together, with their grids of shifts (samples)."""


def delay_scan(mans: list[Maneuver], var: Variant, theta: np.ndarray, trim: int
               ) -> dict[str, Any]:
    """Refit (warm start) with one channel group modelled as d samples late; cost change.

    The model output is shifted (interpolated), not the noisy measurement, so a fractional
    shift does not smooth the data; the same samples (trim at both ends) enter every cost.
    ``imu_inputs`` late by d is all outputs early by d.
    """
    out: dict[str, Any] = {"trim_samples": trim, "variant": var.name,
                           "shift_convention": "d > 0: the channel is modelled as d samples "
                                               "late (its sample at t is the model at t - d dt)",
                           "groups": {}}
    ny = 7 if var.psi else 6
    for gname, (chans, shifts) in SHIFT_GROUPS.items():
        rows = {}
        for d in shifts:
            delay = np.zeros(ny)
            if gname == "imu_inputs":
                delay[:] = -d
            else:
                delay[list(chans)] = d
            prob = Problem(mans, var, delay=delay, trim=trim)
            r = fit(prob, theta, sigmas=False)
            v = np.vstack(r["res"])
            rows[f"{d:g}"] = {"cost": float(r["cost"]),
                              "rms": {o: float(np.sqrt(np.mean(v[:, c] ** 2)) * OUT_DISPLAY[o])
                                      for c, o in enumerate(OUTPUTS[:ny])},
                              "converged": bool(r["converged"]), "iterations": r["iterations"]}
        c0 = rows["0"]["cost"]
        for row in rows.values():
            row["delta_cost"] = row["cost"] - c0
        keys = list(rows)
        costs = np.array([rows[k]["cost"] for k in keys])
        ib = int(np.argmin(costs))
        best = float(shifts[ib])
        if 0 < ib < len(shifts) - 1:  # parabola through the best grid point and neighbours
            a2, a1, _ = np.polyfit(np.array(shifts[ib - 1:ib + 2]), costs[ib - 1:ib + 2], 2)
            if a2 > 0:
                best = float(-a1 / (2 * a2))
        out["groups"][gname] = {"by_shift": rows, "best_grid_shift": float(shifts[ib]),
                                "best_shift_refined": best,
                                "best_delta_cost": float(costs[ib] - c0)}
    return out


def fmt_param(name: str, rec: dict[str, Any]) -> str:
    """One table row in display units."""
    f, u = DISPLAY[rec["unit"]]
    s = (f"  {name:18s} {rec['estimate'] * f:12.5g} {rec['sigma_cr'] * f:11.4g} "
         f"{rec['sigma_coloured'] * f:11.4g}  {u:6s}")
    if "sigma_over_prior" in rec:
        s += f"  {rec['sigma_over_prior']:.3f}"
    return s


def print_run(rec: dict[str, Any]) -> None:
    """Readable table of one run."""
    print(f"\n=== {rec['variant']} | {'+'.join(rec['maneuvers'])} | cost {rec['cost']:.2f} | "
          f"iter {rec['iterations']} ({rec['method']}) | converged {rec['converged']}")
    print(f"  {'parameter':18s} {'estimate':>12s} {'sigma CR':>11s} {'sigma col':>11s}  "
          f"{'unit':6s}  sigma/prior")
    for n, p in rec["parameters"].items():
        print(fmt_param(n, p))
    print("  residual RMS: " + ", ".join(
        f"{o} {v:.4g} {rec['residual_rms_units'][o]}" for o, v in rec["residual_rms"].items()))
    print("  lag-1 autocorr: " + ", ".join(
        f"{o} {v:.3f}" for o, v in rec["residual_lag1_autocorrelation"].items()))
    if rec["correlations_over_0.9"]:
        print("  |rho| > 0.9: " + "; ".join(
            f"{p['a']}/{p['b']} {p['rho']:+.3f}" for p in rec["correlations_over_0.9"][:12]))


def definition_difference(prob: Problem, out: dict[str, Any]) -> dict[str, float]:
    """Size of the book's output definitions (V at the CG, beta = atan2) on the fit."""
    d: dict[str, float] = {}
    dv, db = [], []
    for i, m in enumerate(prob.mans):
        x0, err = prob.split(out["theta"][None], i)
        var_p = Variant("x", prob.var.free, False, prob.var.psi)
        var_b = Variant("x", prob.var.free, False, prob.var.psi, book_outputs=True)
        yp = simulate(m, x0, err, var_p)[0]
        yb = simulate(m, x0, err, var_b)[0]
        dv.append(yp[:, 1] - yb[:, 1])
        db.append((yp[:, 3] - yb[:, 3]) / (1.0 + err[0, EI["scale_beta"]]))
    dv_a, db_a = np.concatenate(dv), np.concatenate(db)
    d["V_nb_minus_V_cg_mean_m_s"] = float(dv_a.mean())
    d["V_nb_minus_V_cg_maxabs_m_s"] = float(np.max(np.abs(dv_a)))
    d["V_nb_minus_V_cg_std_m_s"] = float(dv_a.std())
    d["beta_asin_minus_atan2_maxabs_deg"] = float(np.max(np.abs(db_a)) / DEG)
    return d


RUN_PLAN: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("full", ("elv1", "elv2", "elv1+elv2")),
    ("book", ("elv1", "elv2", "elv1+elv2")),
    ("full_no_vane_scale", ("elv1", "elv2", "elv1+elv2")),
    ("full_scale_h", ("elv1", "elv2", "elv1+elv2")),
    ("book_bookdefs", ("elv1+elv2",)),
    ("full_h_alpha", ("elv1", "elv2", "elv1+elv2")),
    ("full_acc_pitch", ("elv1", "elv2", "elv1+elv2")),
    ("full_trim", ("elv1+elv2",)),
    ("full_delays", ("elv1", "elv2", "elv1+elv2")),
    ("full_h_alpha_delays", ("elv1", "elv2", "elv1+elv2")),
)
"""Variants 1-4 of the brief, then the exploratory ones (model deficiencies)."""


def selftest(mans: list[Maneuver], var: Variant, theta: np.ndarray, R: np.ndarray, n: int,
             seed: int = 0) -> dict[str, Any]:
    """Fit n synthetic data sets made by this model plus white noise of covariance R.

    Truth: theta's initial states; the errors are theta's (no priors) or drawn from the
    priors (with priors, so that the sigma with the prior is the right yardstick).
    Returns per error: RMS estimation error / mean CR sigma, mean coloured / CR sigma.
    """
    rng = np.random.default_rng(seed)
    prob0 = Problem(mans, var)
    errs, crs, cols = [], [], []
    for _ in range(n):
        th = theta.copy()
        if var.priors:
            for j in range(prob0.n0, len(th)):
                if prob0.prior_inv[j] > 0:
                    th[j] = rng.normal() / np.sqrt(prob0.prior_inv[j])
        ys = prob0.outputs(th)
        ms = []
        for m, y in zip(mans, ys, strict=True):
            z = m.z.copy()
            z[:, :prob0.ny] = y + rng.normal(size=y.shape) * np.sqrt(R)[None]
            ms.append(Maneuver(m.name, m.t, m.u, z, m.dt))
        prob = Problem(ms, var)
        o = fit(prob)
        errs.append(o["theta"] - th)
        crs.append(np.sqrt(np.diag(o["cov"])))
        cols.append(np.sqrt(np.diag(o["cov_col"])))
    e, c, k = np.array(errs), np.array(crs), np.array(cols)
    rows = {}
    for j, name in enumerate(prob0.names):
        if j < prob0.n0:
            continue
        rows[name] = {"rms_error_over_cr": float(np.sqrt(np.mean(e[:, j] ** 2)) / c[:, j].mean()),
                      "mean_error_over_cr": float(e[:, j].mean() / c[:, j].mean()),
                      "coloured_over_cr": float(k[:, j].mean() / c[:, j].mean())}
    return {"variant": var.name, "replicates": n, "seed": seed, "errors": rows}


COMPARE = ("full", "full_no_vane_scale", "full_scale_h", "full_h_alpha", "full_acc_pitch",
           "full_trim", "full_delays", "full_h_alpha_delays", "book")


def print_comparison(runs: list[dict[str, Any]], sname: str) -> None:
    """Estimates (coloured sigma) of each error across variants for one maneuver set."""
    recs = [next((r for r in runs if r["variant"] == v and r["maneuver_set"] == sname), None)
            for v in COMPARE]
    recs = [r for r in recs if r is not None]
    print(f"\nComparison across variants, {sname}: estimate (coloured-residual sigma), "
          "display units; '-' held at 0; costs of the *_trim/*_delays runs are over a window "
          "1 s shorter at both ends")
    print("  " + f"{'error':15s}" + "".join(f"{r['variant']:>22s}" for r in recs))
    names = [e for e in ERRORS if any(e in r["parameters"] for r in recs)]
    for e in names:
        f, u = DISPLAY[UNIT[e]]
        cells = []
        for r in recs:
            p = r["parameters"].get(e)
            cells.append(f"{'-':>22s}" if p is None else
                         f"{p['estimate'] * f:>12.4g} ({p['sigma_coloured'] * f:.3g})")
        print(f"  {e + ' ' + u:15s}" + "".join(f"{c:>22s}" for c in cells))
    print(f"  {'cost':15s}" + "".join(f"{r['cost']:>22.1f}" for r in recs))


def main(argv: list[str] | None = None) -> int:
    """Run every variant on elv1, elv2 and both; print; write the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-scan", action="store_true", help="skip the time-shift scans")
    ap.add_argument("--scan-variants", nargs="*", default=["full", "book"],
                    choices=sorted(VARIANTS))
    ap.add_argument("--selftest", type=int, default=0, metavar="N",
                    help="also fit N synthetic data sets per variant (full, book; joint)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    mans = [load_maneuver(DATA_DIR / f) for f in DATA_FILES]
    sets = {"elv1": [mans[0]], "elv2": [mans[1]], "elv1+elv2": mans}
    runs: list[dict[str, Any]] = []
    fits: dict[tuple[str, str], tuple[Problem, dict[str, Any]]] = {}
    for vname, snames in RUN_PLAN:
        for sname in snames:
            prob = Problem(sets[sname], VARIANTS[vname])
            t0 = time.perf_counter()
            out = fit(prob)
            rec = summarise(prob, out)
            rec["maneuver_set"] = sname
            rec["seconds"] = time.perf_counter() - t0
            if sname == "elv1+elv2" and prob.trim == 0:
                rec["diagnostics"] = diagnostics(prob, out, range(-5, 6))
            runs.append(rec)
            fits[(vname, sname)] = (prob, out)
            print_run(rec)
    for sname in sets:
        print_comparison(runs, sname)
    prob_b, out_b = fits[("book", "elv1+elv2")]
    defdiff = definition_difference(prob_b, out_b)
    print("\nBook output definitions vs the product's on the book fit (elv1+elv2):",
          {k: round(v, 5) for k, v in defdiff.items()})
    for vname in ("full", "book"):
        dg = next(r for r in runs if r["variant"] == vname and r["maneuver_set"] == "elv1+elv2")
        dg = dg["diagnostics"]
        print(f"\nDiagnostics ({vname}, elv1+elv2): LS delay per channel (ms): "
              + ", ".join(f"{k} {1000 * v:+.1f}" for k, v in dg["ls_delay_s"].items()))
        print("  cross-correlations corr(a(t), b(t - lag)), lags in samples:")
        for k, v in dg["cross_correlation"].items():
            print(f"  {k:24s} " + " ".join(f"{lag}:{c:+.2f}" for lag, c in v.items()))
    scans = {}
    if not args.no_scan:
        for sv in args.scan_variants:
            prob_s, out_s = fits[(sv, "elv1+elv2")]
            scan = delay_scan(mans, prob_s.var, out_s["theta"], SCAN_TRIM)
            scans[sv] = scan
            print(f"\nTime-shift scan ({sv}, elv1+elv2, trim {SCAN_TRIM}): delta cost (nats) by "
                  "shift d in samples (d > 0: channel modelled as late)")
            for gname, g in scan["groups"].items():
                print(f"  {gname:20s} " + " ".join(
                    f"{d}:{r['delta_cost']:+.0f}" for d, r in g["by_shift"].items())
                    + f"   best {g['best_shift_refined']:+.2f}")
    tests = []
    if args.selftest:
        for sv in ("book", "full"):
            prob_t, out_t = fits[(sv, "elv1+elv2")]
            st = selftest(mans, prob_t.var, out_t["theta"], out_t["R"], args.selftest)
            tests.append(st)
            print(f"\nSelf-test ({sv}, {args.selftest} synthetic sets, white noise): "
                  "rms error / CR sigma, coloured / CR sigma")
            for e, r in st["errors"].items():
                print(f"  {e:14s} {r['rms_error_over_cr']:6.2f} {r['coloured_over_cr']:6.2f}")
    result = {
        "description": "Independent output-error ML reference fit of the ATTAS instrument "
                       "errors (eval/attas_oem_reference.py); does not import "
                       "flight_state_estimator.",
        "command": ".venv/bin/python eval/attas_oem_reference.py"
                   + (f" --selftest {args.selftest}" if args.selftest else ""),
        "data_dir": str(DATA_DIR), "data_files": list(DATA_FILES),
        "versions": {"python": platform.python_version(), "numpy": np.__version__,
                     "scipy": scipy.__version__, "numba": numba.__version__},
        "model": {"g": G, "r_acc_from_cg": R_ACC.tolist(), "r_nb_from_cg": R_NB_CG.tolist(),
                  "r_nb_from_acc": R_NB.tolist(),
                  "integration": "RK4 at the sample interval, inputs linear between samples",
                  "units": "parameters in SI (rad, rad/s, m, m/s, s; scale factors as "
                           "fractions); residual RMS in the units given with each run",
                  "lag1_autocorrelation": "sum v(k) v(k-1) / sum v(k)^2 within maneuvers",
                  "coloured_sigma": "M^-1 [sum_ij S_i' R^-1 Rvv(i-j) R^-1 S_j + P^-1] M^-1, "
                                    "all lags, full cross-channel Rvv, maneuvers independent"},
        "priors": PRIOR_SIGMA,
        "variants": {k: {"free": list(v.free), "priors": v.priors, "psi": v.psi,
                         "book_outputs": v.book_outputs, "trim_samples": v.trim}
                     for k, v in VARIANTS.items()},
        "runs": runs,
        "book_definition_difference": defdiff,
        "time_shift_scans": scans,
        "selftests": tests,
        "seconds_total": time.perf_counter() - t_start,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"\nwrote {args.out} in {result['seconds_total']:.1f} s")
    return 0


def _trajectory(m: Maneuver, x0: np.ndarray, err: np.ndarray, var: Variant) -> np.ndarray:
    """State history (N, nx) for one parameter set (x0 (7,), err (nerr,))."""
    nx = 7 if var.psi else 6
    ut = corrected_inputs(m, err[None])
    return _integrate(np.ascontiguousarray(ut), x0[:nx, None].copy(), m.dt, var.psi)[:, :, 0]


if __name__ == "__main__":
    sys.exit(main())
