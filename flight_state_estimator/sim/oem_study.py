"""Monte Carlo of the output-error fit on simulated flights: the cases, one flight, the
summary (eval/oem_study.py runs it and writes docs/results/oem.md; the tests run a few).

Each flight: all 21 instrument errors drawn from the estimator's priors, the estimator's
noise on the outputs (analysis.sim_config, ``matched``), then the product's path: the
filter pass (Sequencer -> RecordingEstimator, the defaults) and the fit from its result
(core/oem_record.fit_recorded). The estimator's ``noise.ax`` ... ``noise.r`` are the
simulator's IMU noise (0 told as 1e-9).

Per flight: the fit's errors against the truth with its sigmas (the product's, the
Cramer-Rao, the coloured as computed, the product's without its process-noise share and
with it at level 1 (the turbulence case's simulated level), the product's without the IMU
noise's share, the IMU noise's share, the process-noise share), the model-error level k
and its significance, the NEES of the estimated errors with the fit's covariance, with
the Cramer-Rao one, without the IMU noise's share, with the coloured covariance floored
at Cramer-Rao + the IMU noise's share in every direction (:func:`floored_in_matrix`: the
product's covariance without the process-noise share, computed apart) and at level 1,
and the posterior Cramer-Rao bound (PCRB) of the
fit: the inverse of the Fisher information of the segment's x0 and the estimated errors
at the true parameters and the true output noise, plus the priors' information
(core/oem.posterior_crb), its error block.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.models.earth import earth_rate_body
from ..core.names import ERROR_NAMES, INPUT_NAMES, N_STATE, OUTPUT_NAMES
from ..core.oem import floored_covariance, posterior_crb
from ..core.oem_record import RecordingEstimator, fit_recorded
from ..core.sequencer import Sequencer
from ..core.stats import anees_band, nees
from . import analysis
from . import sensors as sim

LATITUDE = 50.0
"""deg: where the Earth-rotation cases fly."""
INFORMED = 0.5
"""An error is informed by the data when its mean Cramer-Rao sigma is below this
fraction of its prior sigma."""


@dataclass(frozen=True)
class Case:
    """One Monte Carlo case."""

    description: str
    imu_noise: bool = False
    """The simulator's IMU noise (process noise to the output-error model)."""
    disturbance: float = 0.0
    """K times the estimator's process_noise.* as unmodelled open-loop turbulence."""
    latitude_sim: float = math.nan
    """deg: the simulated IMU measures the Earth's rotation (nan: a flat Earth)."""
    latitude_fit: float = math.nan
    """deg: the estimator's ``latitude`` (nan: unset)."""


CASES: dict[str, Case] = {
    "exact": Case("the exact model: no IMU noise, no model error"),
    "turbulence": Case("unmodelled turbulence: open-loop white noise on the state "
                       "derivatives at the estimator's process_noise.* (K = 1)",
                       disturbance=1.0),
    "earth_given": Case(f"the Earth's rotation at {LATITUDE:g} deg N, random heading, "
                        "latitude given", latitude_sim=LATITUDE, latitude_fit=LATITUDE),
    "earth_missing": Case(f"the Earth's rotation at {LATITUDE:g} deg N, random heading, "
                          "latitude not given", latitude_sim=LATITUDE),
    "imu_noise": Case("the simulator's IMU noise (0.02 m/s^2, 0.001 rad/s per sample)",
                      imu_noise=True),
}


def flight_setup(case: Case, seed: int, duration: float, base: dict[str, Any]
                 ) -> tuple[sim.SimConfig, dict[str, Any]]:
    """The flight's simulator configuration and the estimator's parameters."""
    c = analysis.sim_config(base, seed, duration, noise="matched", errors="prior")
    imu = {k: (sim.NOISE_SIGMA[k] if case.imu_noise else 0.0) for k in INPUT_NAMES}
    c.noise.update(imu)
    if case.disturbance > 0.0:
        c.disturbance = sim.default_disturbance(case.disturbance)
        c.disturbance_feedback = False
    if math.isfinite(case.latitude_sim):
        c.latitude = case.latitude_sim
        c.psi0 = float(np.random.default_rng([seed, 4409]).uniform(-math.pi, math.pi))
    p = dict(base, **{f"noise.{k}": max(v, 1e-9) for k, v in imu.items()})
    p["latitude"] = case.latitude_fit
    return c, p


def one_flight(case: Case, seed: int, duration: float, base: dict[str, Any]
               ) -> dict[str, np.ndarray]:
    """One flight of ``case`` through the filter pass and the fit (see the module)."""
    cpu = time.process_time()
    c, p = flight_setup(case, seed, duration, base)
    r = sim.simulate_flight(c)
    est = RecordingEstimator(p)
    seq = Sequencer(est, float(p["reorder_window"]))
    t0 = time.perf_counter()
    for s in analysis.samples_from_simulation(r):
        seq.push(s)
    seq.flush()
    t1 = time.perf_counter()
    truth = analysis.error_truth(r)
    assert est.filter is not None
    filt = est.final_errors()
    filt_sig = np.sqrt(np.maximum(np.diag(est.filter.covariance()), 0.0))[N_STATE:]
    f, segs = fit_recorded(est, p)
    if len(segs) != 1:
        raise RuntimeError(f"seed {seed}: {len(segs)} segments, the study expects one")
    n0 = N_STATE
    free = f.free
    err = f.errors - truth
    e = err[free]
    cov, cov_cr = f.cov[n0:, n0:], f.cov_cr[n0:, n0:]
    floor = f.cov_cr + f.cov_imu  # the product's floor at k = 0
    sig_np = np.zeros(len(ERROR_NAMES))  # sigma without the process share
    sig_np[free] = np.sqrt(np.diag(floored_covariance(f.cov_coloured, floor))[n0:])
    k = f.model_error.level  # the product's covariance without the IMU noise's share
    cov_ni = floored_covariance(f.cov_coloured, f.cov_cr + k * f.cov_process)
    sig_ni = np.zeros(len(ERROR_NAMES))
    sig_ni[free] = np.sqrt(np.diag(cov_ni)[n0:])
    cov_k1 = floored_covariance(f.cov_coloured, floor + f.cov_process)  # at k = 1
    sig_k1 = np.zeros(len(ERROR_NAMES))
    sig_k1[free] = np.sqrt(np.diag(cov_k1)[n0:])
    # the PCRB at the true parameters: the true state at the segment's first IMU sample
    k0 = int(np.argmin(np.abs(r.samples["imu"]["stamp_ns"] * 1e-9 - segs[0].t_imu[0])))
    theta = np.concatenate([r.state[k0, :N_STATE], truth[free]])
    R = np.array([float(c.noise[n]) ** 2 for n in OUTPUT_NAMES])
    pcrb = np.zeros(len(ERROR_NAMES))
    pcrb[free] = np.sqrt(np.diag(posterior_crb(f, p, theta, R))[n0:])
    earth = np.zeros(3)  # the Earth rate's body components over the segment, mean
    if math.isfinite(c.latitude):
        x = r.state[k0:]
        earth = earth_rate_body(c.latitude, x[:, 6], x[:, 3], x[:, 4]).mean(axis=0)
    return {
        "err": err, "sig": f.error_sigmas(), "cr": f.error_sigmas("cramer_rao"),
        "mk": f.error_sigmas("coloured"), "imu": f.error_sigmas("imu_noise"),
        "proc": f.error_sigmas("process_noise"), "sig_np": sig_np, "sig_k1": sig_k1,
        "sig_ni": sig_ni, "nees_ni": np.array(nees(e, cov_ni[n0:, n0:])),
        "nees_k1": np.array(nees(e, cov_k1[n0:, n0:])),
        "k": np.array(f.model_error.level), "k_estimate": np.array(f.model_error.estimate),
        "z": np.array(f.model_error.significance),
        "pcrb": pcrb, "ferr": filt - truth, "fsig": filt_sig,
        "nees": np.array(nees(e, cov)), "nees_cr": np.array(nees(e, cov_cr)),
        "nees_floored": np.array(nees(e, floored_in_matrix(f.cov_coloured, floor)[n0:, n0:])),
        "dof": np.array(free.size), "converged": np.array(f.converged),
        "iterations": np.array(f.iterations), "filter_s": np.array(t1 - t0),
        "fit_s": np.array(f.seconds), "lag1": f.lag1, "psi0": np.array(c.psi0),
        "earth": earth, "cpu_s": np.array(time.process_time() - cpu),
    }


def floored_in_matrix(cov: np.ndarray, cov_cr: np.ndarray) -> np.ndarray:
    """The covariance ``cov`` with every direction floored at the Cramer-Rao one (not
    only the diagonal, as the product's ``sigma`` is): L max(I, L^-1 cov L^-T) L', L the
    Cholesky factor of cov_cr, the max taken on the eigenvalues. A diagnostic of the
    study (NEES), not the product's covariance."""
    L = np.linalg.cholesky(cov_cr)
    W = np.linalg.solve(L, np.linalg.solve(L, cov).T)
    lam, V = np.linalg.eigh(0.5 * (W + W.T))
    F = L @ V
    return (F * np.maximum(lam, 1.0)) @ F.T


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a**2)))


def summarize(runs: list[dict[str, np.ndarray]], base: dict[str, Any]) -> dict[str, Any]:
    """The case's summary: per error and over the informed errors (see the keys)."""
    a = {k: np.array([r[k] for r in runs]) for k in runs[0]}
    n = len(runs)
    prior = np.array([float(base["prior_sigma." + k]) for k in ERROR_NAMES])
    informed = a["cr"].mean(axis=0) < INFORMED * prior
    rows: dict[str, dict[str, Any]] = {}
    for i, name in enumerate(ERROR_NAMES):
        err, sig, cr = a["err"][:, i], a["sig"][:, i], a["cr"][:, i]
        pc = a["pcrb"][:, i]
        rows[name] = {
            "informed": bool(informed[i]),
            "rmse": _rms(err),
            "rms_sigma": _rms(sig),
            "rms_cramer_rao": _rms(cr),
            "rmse_over_sigma": _rms(err) / _rms(sig),
            "rmse_over_sigma_without_process": _rms(err) / _rms(a["sig_np"][:, i]),
            "rmse_over_sigma_at_level_1": _rms(err) / _rms(a["sig_k1"][:, i]),
            "process_noise_over_sigma": float(a["proc"][:, i].mean() / sig.mean()),
            "rmse_over_cramer_rao": _rms(err) / _rms(cr),
            "rmse_over_sigma_without_imu_noise": _rms(err) / _rms(a["sig_ni"][:, i]),
            "rmse_over_coloured": _rms(err) / _rms(a["mk"][:, i]),
            "coloured_over_cramer_rao": float(a["mk"][:, i].mean() / cr.mean()),
            "imu_noise_over_sigma": float(a["imu"][:, i].mean() / sig.mean()),
            "within_3_sigma": float(np.mean(np.abs(err) <= 3.0 * sig)),
            "sigma_over_pcrb": float(np.median(sig / pc)) if np.all(pc > 0) else None,
            "filter_sigma_over_pcrb": (float(np.median(a["fsig"][:, i] / pc))
                                       if np.all(pc > 0) else None),
            "rmse_filter": _rms(a["ferr"][:, i]),
            "rmse_filter_over_sigma_filter": _rms(a["ferr"][:, i]) / _rms(a["fsig"][:, i]),
            "filter_sigma_over_sigma": float(a["fsig"][:, i].mean() / sig.mean()),
        }
    for j, k in enumerate(("bias_p", "bias_q", "bias_r")):  # the Earth rate absorbed?
        i = ERROR_NAMES.index(k)
        w, err = a["earth"][:, j], a["err"][:, i]
        ww = float(w @ w)
        rows[k]["earth_rate_rms"] = _rms(w)
        rows[k]["slope_on_earth_rate"] = float(err @ w) / ww if ww > 0 else None
        rows[k]["rmse_less_earth_rate_over_sigma"] = _rms(err - w) / _rms(a["sig"][:, i])
    inf = [k for k in ERROR_NAMES if rows[k]["informed"]]

    def over(key: str) -> dict[str, Any]:
        vals = {k: rows[k][key] for k in inf if rows[k][key] is not None}
        if not vals:
            return {}
        lo, hi = min(vals, key=vals.__getitem__), max(vals, key=vals.__getitem__)
        return {"median": float(np.median(list(vals.values()))), "min": vals[lo],
                "min_error": lo, "max": vals[hi], "max_error": hi,
                "within_1_2": int(sum(v <= 1.2 for v in vals.values())), "of": len(vals)}

    dof = int(a["dof"][0])
    if np.any(a["dof"] != dof):
        raise RuntimeError("the study's flights estimate different error sets")
    band = anees_band(dof, n, 0.95)
    k = a["k"]
    return {
        "runs": n, "converged": int(a["converged"].sum()),
        "iterations_mean": float(a["iterations"].mean()),
        "filter_s_mean": float(a["filter_s"].mean()), "fit_s_mean": float(a["fit_s"].mean()),
        "cpu_s_mean": float(a["cpu_s"].mean()),
        "lag1_mean": dict(zip(OUTPUT_NAMES, a["lag1"].mean(axis=0).tolist(), strict=True)),
        "informed": inf,
        "dof": dof,
        "anees": float(a["nees"].mean() / dof),
        "anees_cramer_rao": float(a["nees_cr"].mean() / dof),
        "anees_without_imu_noise": float(a["nees_ni"].mean() / dof),
        "anees_floored_in_matrix": float(a["nees_floored"].mean() / dof),
        "anees_at_level_1": float(a["nees_k1"].mean() / dof),
        "anees_band_95": list(band),
        "model_error_level": {"median": float(np.median(k)), "min": float(k.min()),
                              "max": float(k.max()), "nonzero": int(np.sum(k > 0.0))},
        "model_error_significance": {"median": float(np.median(a["z"])),
                                     "min": float(a["z"].min()), "max": float(a["z"].max())},
        "informed_over": {key: over(key) for key in (
            "rmse_over_sigma", "rmse_over_sigma_without_process", "rmse_over_cramer_rao",
            "rmse_over_sigma_at_level_1",
            "rmse_over_sigma_without_imu_noise", "process_noise_over_sigma",
            "rmse_over_coloured", "coloured_over_cramer_rao", "imu_noise_over_sigma",
            "within_3_sigma", "sigma_over_pcrb", "filter_sigma_over_pcrb",
            "rmse_filter_over_sigma_filter", "filter_sigma_over_sigma")},
        "errors": rows,
    }


def run_case(name: str, seeds: list[int], duration: float, base: dict[str, Any]
             ) -> dict[str, Any]:
    """The summary of case ``name`` over the seeds."""
    case = CASES[name]
    out = summarize([one_flight(case, s, duration, base) for s in seeds], base)
    out["description"] = case.description
    return out
