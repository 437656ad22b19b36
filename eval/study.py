"""Monte-Carlo study: the paper's joint filter (joint, joint_ud) against the augmented EKF.

Seeded simulated flights (the simulator's default maneuver program) with random
instrument errors; all three filters on the same samples with the same
parameters (params.defaults()); errors against truth; the posterior
Cramer-Rao bound along each true trajectory; NEES against chi-square bands.
Writes ``eval/results/<case>.json`` (small: per-run final values and aggregated
time series) and ``docs/results/evaluation.md`` with its plots in ``docs/img/``; the page's
prose is ``eval/templates/evaluation.md`` (named fragments this script fills with the
numbers).

Cases:

- ``matched``: the simulator's noise equals the filters' ``noise.*`` and the
  instrument errors are drawn from the filters' priors (``prior_sigma.*``):
  the filters' noise model is right except for the model-error allowance
  (``process_noise.*``), which the simulator (an exact eq. 19) does not need.
- ``realistic``: the simulator's own defaults (smaller noise, smaller errors
  than the filters assume): the filters do not know the truth's statistics.

Usage::

    .venv/bin/python eval/study.py --runs 50 --duration 180 --jobs 2
    .venv/bin/python eval/study.py --report-only      # docs from the cached JSON

About 1500 lines: one script from the seeded flights to the page (cases, the three
filters, the Cramer-Rao bound, the tables and plots, the cached results), run as one
job; its prose is in the template.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import multiprocessing as mp
import os
import platform
import re
import string
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from flight_state_estimator.core import stats as cstats  # noqa: E402
from flight_state_estimator.core.names import AUG_NAMES, ERROR_NAMES, STATE_NAMES  # noqa: E402
from flight_state_estimator.params import schema as pr  # noqa: E402
from flight_state_estimator.sim import analysis as an  # noqa: E402
from flight_state_estimator.sim import sensors as sim  # noqa: E402

FILTERS = ("joint_ud", "joint", "ekf")
_PN = ("u", "v", "w", "theta", "phi", "h")
PN_SCALES = (0.3, 0.1)
"""Scales of the default process_noise.* tried in the sensitivity cases (``pn_x<scale>``)."""
FULL_CASES = ("disturbed_open", "disturbed", "disturbed_open_fixed_h", "matched", "realistic",
              "exact_model")
CASES = FULL_CASES + tuple(f"pn_x{k:g}" for k in PN_SCALES)
EXACT = {**{f"process_noise.{k}": 0.0 for k in _PN}, "altitude_scale_sigma": 0.0}
"""The filters' model-error allowances removed (the simulator has none of those errors)."""
CASE_PARAMS: dict[str, dict[str, Any]] = {
    "disturbed_open": {}, "disturbed": {}, "disturbed_open_fixed_h": {}, "matched": {},
    "realistic": {}, "exact_model": EXACT,
    **{f"pn_x{k:g}": {f"process_noise.{n}": k * float(pr.defaults()[f"process_noise.{n}"])
                      for n in _PN} for k in PN_SCALES},
}
"""Parameter overrides of the filters per case (on top of params.defaults())."""
CASE_FILTERS: dict[str, tuple[str, ...]] = {
    "disturbed_open": FILTERS, "disturbed": FILTERS, "disturbed_open_fixed_h": FILTERS,
    "matched": FILTERS, "realistic": FILTERS,
    "exact_model": ("joint_ud", "ekf"),
    **{f"pn_x{k:g}": ("joint_ud", "ekf") for k in PN_SCALES},
}
"""Filters run per case (``joint`` equals ``joint_ud`` to round-off; it is left out of the
extra case to save time)."""


def _fl(res: dict[str, Any]) -> list[str]:
    """The filters present in a case's results, in FILTERS order."""
    return [f for f in FILTERS if f in res["filters"]]
RESULTS = ROOT / "eval" / "results"
DOC = ROOT / "docs" / "results" / "evaluation.md"
TEMPLATE = ROOT / "eval" / "templates" / "evaluation.md"
"""The page's prose: named fragments that write_report fills with the computed numbers."""
IMG = ROOT / "docs" / "img"
RECORD_EVERY = 0.5  # s, estimates recorded for convergence times
SERIES_EVERY = 2.0  # s, time series kept for NEES vs time and the plots
IDENT_RATIO = 0.5  # CRB / prior below this: identifiable
WEAK_RATIO = 0.9  # CRB / prior at or above this: not identifiable
PLOT_ERRORS = ("bias_q", "scale_az", "bias_V", "bias_alpha", "scale_ay", "bias_h")
DEG = 180.0 / math.pi

# Display units: (factor, unit) per element (engineers think in degrees and percent).
DISPLAY: dict[str, tuple[float, str]] = {
    "u": (1.0, "m/s"), "v": (1.0, "m/s"), "w": (1.0, "m/s"),
    "theta": (DEG, "deg"), "phi": (DEG, "deg"), "h": (1.0, "m"),
    "bias_ax": (1.0, "m/s²"), "bias_ay": (1.0, "m/s²"), "bias_az": (1.0, "m/s²"),
    "bias_p": (DEG, "deg/s"), "bias_q": (DEG, "deg/s"), "bias_r": (DEG, "deg/s"),
    **{f"scale_{k}": (100.0, "%") for k in ("ax", "ay", "az", "p", "q", "r")},
    "bias_h": (1.0, "m"), "bias_V": (1.0, "m/s"), "bias_alpha": (DEG, "deg"),
    "bias_beta": (DEG, "deg"), "bias_theta": (DEG, "deg"), "bias_phi": (DEG, "deg"),
    "scale_alpha": (100.0, "%"), "scale_beta": (100.0, "%"), "static_alpha": (1.0, "1/rad"),
}  # fmt: skip


# ----------------------------------------------------------------------------------
# One Monte-Carlo run (worker)
# ----------------------------------------------------------------------------------


@functools.lru_cache(maxsize=1)
def _fragments() -> dict[str, string.Template]:
    """The fragments of TEMPLATE: each from its line ``<!-- fragment NAME -->`` to the next
    one (without the newline before it), as string.Template."""
    parts = re.split(r"^<!-- fragment (\S+) -->\n", TEMPLATE.read_text(encoding="utf-8"),
                     flags=re.M)
    return {name: string.Template(text.removesuffix("\n"))
            for name, text in zip(parts[1::2], parts[2::2], strict=True)}


def _text(name: str, **values: Any) -> str:
    """Fragment ``name`` filled with ``values`` (str() of each; a missing one raises)."""
    return _fragments()[name].substitute(values)


def _lines(name: str, **values: Any) -> list[str]:
    """_text as the page's lines."""
    return _text(name, **values).split("\n")


def _block(lines: list[str]) -> str:
    """Computed lines as one value of a fragment."""
    return "\n".join(lines)


def _names(names: list[str]) -> str:
    """Element names as the page lists them: `a`, `b`."""
    return ", ".join(f"`{n}`" for n in names)


def _params() -> dict[str, Any]:
    return pr.defaults()


def case_config(case: str, seed: int, duration: float) -> Any:
    """The simulator configuration of flight ``seed`` of ``case`` (a SimConfig)."""
    prm = dict(_params(), **CASE_PARAMS[case])
    if case != "realistic":
        cfg = an.sim_config(prm, seed, duration, noise="matched", errors="prior")
    else:
        cfg = an.sim_config(prm, seed, duration, noise="simulator", errors="simulator")
    if case.startswith("disturbed"):
        # the unmodelled disturbance the filters' model-error allowance assumes; open loop:
        # the IMU's inputs are those of the undisturbed flight (the filters' assumption)
        cfg.disturbance = {k: float(prm[f"process_noise.{k}"]) for k in STATE_NAMES}
        cfg.disturbance_feedback = case == "disturbed"
        # and the altitude error's walk the altitude_scale_sigma allowance assumes (fixed_h:
        # a constant bias_h, as in the flights of the earlier versions of this case)
        if not case.endswith("_fixed_h"):
            cfg.altitude_walk = float(prm["altitude_scale_sigma"])
    return cfg


def run_one(job: tuple[str, int, float]) -> dict[str, Any]:
    """Simulate flight ``seed`` of ``case``; run the three filters and the CRB on it."""
    case, seed, duration = job
    prm = dict(_params(), **CASE_PARAMS[case])
    cfg = case_config(case, seed, duration)
    t0 = time.perf_counter()
    res = sim.simulate_flight(cfg)
    samples = an.samples_from_simulation(res)
    sim_s = time.perf_counter() - t0
    out: dict[str, Any] = {"case": case, "seed": seed, "sim_s": sim_s, "filters": {}}
    step = round(SERIES_EVERY / RECORD_EVERY)
    first = None
    for name in CASE_FILTERS[case]:
        p = dict(prm, filter=name)
        r = an.run_filter(res, p, samples, record_every=RECORD_EVERY)
        sig = r.sigma
        finite = np.isfinite(r.err).all(axis=1) & np.isfinite(sig).all(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            big = np.abs(r.err) > 10.0 * sig
        n_aug = len(AUG_NAMES)
        conv2 = [an.convergence_time(r.t, r.err[:, i], sig[:, i], 2.0) for i in range(n_aug)]
        settle = [an.convergence_time(r.t, r.err[:, i], sig[-1, i], 2.0) for i in range(n_aug)]
        sel = np.r_[0 : r.t.size - 1 : step, r.t.size - 1]
        out["filters"][name] = {
            "t": r.t[sel],
            "err": r.err[sel].astype(np.float32),
            "P": r.P[sel].astype(np.float64),
            "final_err": r.err[-1],
            "final_sigma": sig[-1],
            "diverged": (~finite).any() | big.any(axis=0),
            "nonfinite": bool((~finite).any()),
            "conv2": np.array(conv2),
            "settle": np.array(settle),
            "wall_s": r.wall_s,
            "steps": r.n_steps,
            "nis": r.nis,
            "rejected": r.counters["rejected_gate"],
            "refused": r.counters["refused_nonfinite"],
        }
        if first is None:
            first = r
    assert first is not None
    rec_idx = first.idx[np.r_[0 : first.t.size - 1 : step, first.t.size - 1]]
    t1 = time.perf_counter()
    crb = an.crb_along_truth(res, prm, first.P[0], int(first.idx[0]), rec_idx.tolist())
    out["crb_s"] = time.perf_counter() - t1
    out["crb"] = crb
    if case != "realistic" and not case.startswith("disturbed"):
        # The bound of the simulated data themselves: same noise, no model-error noise
        # (the simulator integrates eq. 19 exactly; the disturbed cases' flights, as in
        # case_config, carry model error), same prior.
        exact = dict(prm, **EXACT)
        out["crb_exact"] = an.crb_along_truth(res, exact, first.P[0], int(first.idx[0]),
                                              [int(rec_idx[-1])])[-1]
    out["crb_t"] = res.t_imu[rec_idx]
    out["truth"] = an.error_truth(res)
    return out


# ----------------------------------------------------------------------------------
# Aggregation (main process)
# ----------------------------------------------------------------------------------


def _bootstrap_ratio(a2: np.ndarray, b2: np.ndarray, rng: np.random.Generator, n: int = 2000
                     ) -> tuple[float, float]:
    """95% bootstrap interval (paired over runs) of RMSE(a) / RMSE(b) from squared errors."""
    N = a2.shape[0]
    idx = rng.integers(0, N, size=(n, N))
    ra = np.sqrt(a2[idx].mean(axis=1))
    rb = np.sqrt(b2[idx].mean(axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        q = ra / rb
    lo, hi = np.nanpercentile(q, [2.5, 97.5], axis=0)
    return lo, hi


@functools.lru_cache(maxsize=1)
def _code_version() -> str:
    """git HEAD and whether the estimation code differs from it (for the record)."""
    import subprocess

    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True,
                              capture_output=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "flight_state_estimator"],
                               cwd=ROOT, text=True, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + (" + uncommitted changes in flight_state_estimator/" if dirty.strip() else "")


LAGGED_JACOBIAN_COMMIT = "71b1147"
BACKGROUND_RELIN_COMMIT = "ec6e12d"
"""First commit with the background relinearization of the start as it is now (default
relinearize_after 30 s, conditional-mean reference)."""
"""The commit that made the lagged Jacobian reference (models/lagged.py) the default."""


def _has_commit(commit: str, code: str) -> bool | None:
    """Whether a case's code version (``code``, "<rev>[ + ...]") contains ``commit``;
    None without git."""
    import subprocess

    try:
        return subprocess.run(["git", "merge-base", "--is-ancestor", commit,
                               code.split(" ")[0]], cwd=ROOT,
                              capture_output=True).returncode == 0
    except OSError:
        return None


def _code_point(commit: str, code: str, yes: str, no: str) -> str:
    """Fragment ``yes`` if a case's code version contains ``commit``, else ``no``."""
    has = _has_commit(commit, code)
    return _text("no_git" if has is None else yes if has else no)


def _jacobian_point(code: str) -> str:
    """Which linearization point of the measurements a case's code version used."""
    return _code_point(LAGGED_JACOBIAN_COMMIT, code, "jacobian_lagged", "jacobian_running")


def _background_point(code: str) -> str:
    """Whether a case's code version had the background relinearization of the start."""
    return _code_point(BACKGROUND_RELIN_COMMIT, code, "background_on", "background_none")


def aggregate(runs: list[dict[str, Any]], case: str, duration: float) -> dict[str, Any]:
    """Everything the report needs, JSON-ready (lists, rounded)."""
    runs = sorted(runs, key=lambda r: r["seed"])
    N = len(runs)
    prm = _params()
    prior = np.array([float(prm["prior_sigma." + n]) if n in ERROR_NAMES else math.nan
                      for n in AUG_NAMES])  # fmt: skip
    crb_final = np.array([r["crb"][-1] for r in runs])  # (N, 24)
    crb_rms = np.sqrt(np.mean(crb_final**2, axis=0))
    has_exact = all("crb_exact" in r for r in runs)
    crb_exact_rms = (np.sqrt(np.mean(np.array([r["crb_exact"] for r in runs]) ** 2, axis=0))
                     if has_exact else np.full(len(AUG_NAMES), math.nan))
    ratio = crb_rms / prior
    ident = [n for i, n in enumerate(AUG_NAMES) if n in ERROR_NAMES and ratio[i] < IDENT_RATIO]
    weak = [n for i, n in enumerate(AUG_NAMES)
            if n in ERROR_NAMES and IDENT_RATIO <= ratio[i] < WEAK_RATIO]  # fmt: skip
    nonid = [n for i, n in enumerate(AUG_NAMES) if n in ERROR_NAMES and ratio[i] >= WEAK_RATIO]
    sub = an.aug_index(ident)
    band1 = cstats.anees_band(1, N)
    rng = np.random.default_rng(12345)
    out: dict[str, Any] = {
        "case": case, "runs": N, "duration_s": duration, "seeds": [r["seed"] for r in runs],
        "names": list(AUG_NAMES), "prior_sigma": prior.tolist(),
        "crb_rms": crb_rms.tolist(), "crb_over_prior": ratio.tolist(),
        "crb_exact_rms": crb_exact_rms.tolist(),
        "identifiable": ident, "weakly_identifiable": weak, "not_identifiable": nonid,
        "band_1dof": band1,
        "band_24": cstats.anees_band(24, N), "band_sub": cstats.anees_band(max(len(sub), 1), N),
        "sim_s_mean": float(np.mean([r["sim_s"] for r in runs])),
        "crb_s_mean": float(np.mean([r["crb_s"] for r in runs])),
        "filters": {},
        "platform": f"{platform.python_version()} numpy {np.__version__}, {os.cpu_count()} CPUs",
        "code": _code_version(),
    }
    fl = [f for f in FILTERS if f in runs[0]["filters"]]
    t_series = runs[0]["filters"][fl[0]]["t"]
    out["t_series"] = np.round(t_series, 3).tolist()
    sq: dict[str, np.ndarray] = {}
    for name in fl:
        fr = [r["filters"][name] for r in runs]
        e = np.array([f["final_err"] for f in fr])
        s = np.array([f["final_sigma"] for f in fr])
        sq[name] = e**2
        with np.errstate(invalid="ignore", divide="ignore"):
            z2 = (e / s) ** 2
        rmse = np.sqrt(np.mean(e**2, axis=0))
        err_s = np.array([f["err"] for f in fr], dtype=float)  # (N, K, 24)
        P_s = np.array([f["P"] for f in fr])  # (N, K, 24, 24)
        K = min(err_s.shape[1], len(t_series))
        err_s, P_s = err_s[:, :K], P_s[:, :K]
        nees24 = cstats.nees(err_s, P_s)
        nees_sub = cstats.nees(err_s[..., sub], P_s[..., sub[:, None], sub]) if sub.size else nees24
        var_s = np.diagonal(P_s, axis1=-2, axis2=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            z2_s = err_s**2 / var_s
        a24 = cstats.anees(nees24, 24)
        asub = cstats.anees(nees_sub, max(sub.size, 1))
        conv2 = np.array([f["conv2"] for f in fr])
        settle = np.array([f["settle"] for f in fr])
        wall = np.array([f["wall_s"] for f in fr])
        steps = np.array([f["steps"] for f in fr])
        nis: dict[str, list[float]] = {}
        for f in fr:
            for kind, (v, dof, cnt) in f["nis"].items():
                a = nis.setdefault(kind, [0.0, 0, 0])
                a[0] += v
                a[1] += dof
                a[2] += cnt
        nis_out = {}
        for kind, (v, dof, cnt) in nis.items():
            lo, hi = cstats.nis_band(int(dof), int(dof))  # band of sum / dof
            nis_out[kind] = {"mean_per_dof": v / dof, "band": [lo, hi], "updates": cnt}
        out["filters"][name] = {
            "rmse": rmse.tolist(),
            "mean_sigma": np.mean(s, axis=0).tolist(),
            "rms_sigma": np.sqrt(np.mean(s**2, axis=0)).tolist(),
            "anees": np.nanmean(z2, axis=0).tolist(),
            "over3": np.sum(~(z2 <= 9.0), axis=0).tolist(),
            "diverged": np.sum([f["diverged"] for f in fr], axis=0).tolist(),
            "nonfinite_runs": int(sum(f["nonfinite"] for f in fr)),
            "conv2_median": np.nanmedian(np.where(np.isnan(conv2), np.inf, conv2), axis=0)
            .tolist(),
            "conv2_never": np.sum(np.isnan(conv2), axis=0).tolist(),
            "settle_median": np.nanmedian(np.where(np.isnan(settle), np.inf, settle), axis=0)
            .tolist(),
            "rmse_over_crb": (rmse / crb_rms).tolist(),
            "rmse_over_crb_exact": (rmse / crb_exact_rms).tolist(),
            "anees24_t": a24.tolist(),
            "anees_sub_t": asub.tolist(),
            "anees24_tavg": float(np.nanmean(a24)),
            "anees_sub_tavg": float(np.nanmean(asub)),
            "anees_elem_t": np.nanmean(z2_s, axis=0).T.tolist(),  # (24, K)
            "wall_s_mean": float(wall.mean()),
            "wall_s_std": float(wall.std()),
            "us_per_step": float(1e6 * np.mean(wall / steps)),
            "rejected": {k: int(sum(f["rejected"].get(k, 0) for f in fr))
                         for k in ("air_data", "altitude", "attitude")},
            "refused": int(sum(f["refused"] for f in fr)),
            "nis": nis_out,
            "final_err": e.tolist(),
            "final_sigma": s.tolist(),
        }
    # Paired comparisons (same runs): RMSE ratio with a bootstrap interval.
    comp = {}
    for a_, b_ in (("joint_ud", "ekf"), ("joint", "ekf"), ("joint_ud", "joint")):
        if a_ not in sq or b_ not in sq:
            continue
        lo, hi = _bootstrap_ratio(sq[a_], sq[b_], rng)
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio_ab = np.sqrt(sq[a_].mean(0)) / np.sqrt(sq[b_].mean(0))
        comp[f"{a_}/{b_}"] = {"ratio": ratio_ab.tolist(), "lo": lo.tolist(), "hi": hi.tolist()}
    out["compare"] = comp
    # The example run (seed of the first run) for the convergence plot.
    r0 = runs[0]
    ex: dict[str, Any] = {"seed": r0["seed"], "truth": dict(zip(ERROR_NAMES, r0["truth"].tolist(),
                                                                strict=True))}
    idx = an.aug_index(PLOT_ERRORS)
    K = len(t_series)
    ex["crb"] = r0["crb"][:K, idx].T.tolist()
    for name in fl:
        f = r0["filters"][name]
        ex[name] = {"err": f["err"][:K, idx].astype(float).T.tolist(),
                    "sigma": np.sqrt(np.diagonal(f["P"][:K], axis1=-2, axis2=-1))[:, idx].T
                    .tolist()}  # fmt: skip
    out["example"] = ex
    out["crb_final"] = crb_final.tolist()
    return _rounded(out)


def _rounded(x: Any, sig: int = 5) -> Any:
    if isinstance(x, float):
        if not math.isfinite(x):
            return None if math.isnan(x) else ("inf" if x > 0 else "-inf")
        return float(f"{x:.{sig}g}")
    if isinstance(x, dict):
        return {k: _rounded(v, sig) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_rounded(v, sig) for v in x]
    if isinstance(x, np.generic):
        return _rounded(x.item(), sig)
    return x


def _arr(x: Any) -> np.ndarray:
    """JSON list -> float array (None -> nan, 'inf' -> inf)."""
    def conv(v: Any) -> Any:
        if isinstance(v, list):
            return [conv(u) for u in v]
        if v is None:
            return math.nan
        if isinstance(v, str):
            return float(v)
        return v

    return np.array(conv(x), dtype=float)


# ----------------------------------------------------------------------------------
# Running
# ----------------------------------------------------------------------------------


def run_case(case: str, runs: int, duration: float, jobs: int, seed0: int) -> dict[str, Any]:
    jobs_list = [(case, seed0 + i, duration) for i in range(runs)]
    t0 = time.perf_counter()
    results: list[dict[str, Any]] = []
    if jobs > 1:
        ctx = mp.get_context("fork")
        with ctx.Pool(jobs) as pool:
            for k, r in enumerate(pool.imap_unordered(run_one, jobs_list), 1):
                results.append(r)
                _progress(case, k, runs, t0)
    else:
        for k, job in enumerate(jobs_list, 1):
            results.append(run_one(job))
            _progress(case, k, runs, t0)
    agg = aggregate(results, case, duration)
    agg["elapsed_s"] = round(time.perf_counter() - t0, 1)
    agg["jobs"] = jobs
    return agg


def _progress(case: str, k: int, n: int, t0: float) -> None:
    el = time.perf_counter() - t0
    print(f"[{case}] {k}/{n} runs, {el:.0f} s elapsed, ~{el / k * (n - k):.0f} s left",
          flush=True)


# ----------------------------------------------------------------------------------
# Report
# ----------------------------------------------------------------------------------


def _fmt(v: float, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—" if v is None or math.isnan(v) else "∞"
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1000 or a < 1e-3:
        return f"{v:.2e}"
    return f"{v:.{digits}g}"


def _disp(name: str, v: float) -> str:
    k, _ = DISPLAY[name]
    return _fmt(v * k)


def _in_band(v: float, band: tuple[float, float]) -> bool:
    return band[0] <= v <= band[1]


def plots(res: dict[str, Any], tag: str) -> dict[str, str]:
    """Write the case's PNGs; return {key: relative path}."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    plain = FuncFormatter(lambda v, _pos: f"{v:g}")
    IMG.mkdir(parents=True, exist_ok=True)
    names = res["names"]
    errs = [n for n in names if n in ERROR_NAMES]
    ei = an.aug_index(errs)
    colors = {"joint_ud": "tab:blue", "joint": "tab:cyan", "ekf": "tab:red"}
    paths: dict[str, str] = {}
    nonid = set(res["not_identifiable"])
    weak = set(res["weakly_identifiable"])

    # 1. RMSE / CRB per instrument error.
    fig, ax = plt.subplots(figsize=(12, 4.6))
    x = np.arange(len(errs))
    w = 0.27
    for j, name in enumerate(_fl(res)):
        v = _arr(res["filters"][name]["rmse_over_crb"])[ei]
        ax.bar(x + (j - 1) * w, v, w, label=name, color=colors[name])
    ax.axhline(1.0, color="k", lw=0.8)
    ax.axhline(1.5, color="k", lw=0.8, ls="--", label="target 1.5 × CRB")
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(plain)
    ax.yaxis.set_minor_formatter(plain)
    ax.set_xticks(x)
    ax.set_xticklabels([n + (" (n.i.)" if n in nonid else " (weak)" if n in weak else "")
                        for n in errs], rotation=60, ha="right")  # fmt: skip
    ax.set_ylabel("RMSE / CRB (final estimate)")
    ax.set_title(f"{tag}: RMSE across {res['runs']} runs relative to the posterior CRB "
                 f"({res['duration_s']:g} s flights)")  # fmt: skip
    ax.grid(True, axis="y", which="both", alpha=0.3)
    ax.legend(ncol=4)
    fig.tight_layout()
    p = IMG / f"eval_{tag}_rmse_crb.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    paths["rmse"] = Path(os.path.relpath(p, DOC.parent)).as_posix()

    # 2. ANEES: per error (final) and vs time.
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(14, 4.6), gridspec_kw={"width_ratios": [3, 2]})
    b1 = res["band_1dof"]
    for j, name in enumerate(_fl(res)):
        v = _arr(res["filters"][name]["anees"])[ei]
        a1.bar(x + (j - 1) * w, v, w, label=name, color=colors[name])
    a1.axhspan(b1[0], b1[1], color="g", alpha=0.15, label="95% band")
    a1.set_yscale("log")
    a1.yaxis.set_major_formatter(plain)
    a1.yaxis.set_minor_formatter(plain)
    a1.set_xticks(x)
    a1.set_xticklabels(errs, rotation=60, ha="right")
    a1.set_ylabel("ANEES (1 dof, final estimate)")
    a1.set_title("ANEES per instrument error")
    a1.grid(True, axis="y", which="both", alpha=0.3)
    a1.legend(ncol=2, fontsize=8)
    t = _arr(res["t_series"])
    bs = res["band_sub"]
    for name in _fl(res):
        v = _arr(res["filters"][name]["anees_sub_t"])
        a2.plot(t[: v.size], v, color=colors[name], label=name)
    a2.axhspan(bs[0], bs[1], color="g", alpha=0.15, label="95% band (one epoch)")
    a2.set_yscale("log")
    a2.yaxis.set_major_formatter(plain)
    a2.yaxis.set_minor_formatter(plain)
    a2.set_xlabel("time (s)")
    a2.set_ylabel(f"ANEES of the {len(res['identifiable'])} identifiable errors")
    a2.set_title("Joint NEES of the identifiable errors vs time")
    a2.grid(True, which="both", alpha=0.3)
    a2.legend(fontsize=8)
    fig.tight_layout()
    p = IMG / f"eval_{tag}_anees.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    paths["anees"] = Path(os.path.relpath(p, DOC.parent)).as_posix()

    # 3. Convergence of a few errors in one run (error and +-3 sigma, CRB).
    ex = res["example"]
    fig, axes = plt.subplots(2, 3, figsize=(14, 7), sharex=True)
    for k, (n, axk) in enumerate(zip(PLOT_ERRORS, axes.flat, strict=True)):
        fac, unit = DISPLAY[n]
        for name in _fl(res):
            e = _arr(ex[name]["err"][k]) * fac
            s = _arr(ex[name]["sigma"][k]) * fac
            lw, ls = (2.4, "-") if name == "joint_ud" else (1.0, "-.") if name == "joint" else (
                1.2, "-")
            axk.plot(t[: e.size], e, color=colors[name], lw=lw, ls=ls, label=f"{name} error")
            axk.plot(t[: s.size], 3 * s, color=colors[name], lw=0.8, ls="--")
            axk.plot(t[: s.size], -3 * s, color=colors[name], lw=0.8, ls="--")
        c = _arr(ex["crb"][k]) * fac
        axk.plot(t[: c.size], 3 * c, color="k", lw=0.8, ls=":", label="±3 CRB")
        axk.plot(t[: c.size], -3 * c, color="k", lw=0.8, ls=":")
        axk.set_title(n + (" (not identifiable)" if n in nonid else ""))
        axk.set_ylabel(f"error ({unit})")
        axk.grid(True, alpha=0.3)
        if k >= 3:
            axk.set_xlabel("time (s)")
        if k == 0:
            axk.legend(fontsize=7)
    fig.suptitle(f"{tag}, run seed {ex['seed']}: estimation error and ±3σ (dashed) of each filter")
    fig.tight_layout()
    p = IMG / f"eval_{tag}_convergence.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    paths["convergence"] = Path(os.path.relpath(p, DOC.parent)).as_posix()
    return paths


def _case_tables(res: dict[str, Any], default: str) -> list[str]:
    names = res["names"]
    N = res["runs"]
    b1 = res["band_1dof"]
    L: list[str] = []
    nonid = set(res["not_identifiable"])
    weak = set(res["weakly_identifiable"])
    crb = _arr(res["crb_rms"])
    prior = _arr(res["prior_sigma"])
    F = {n: res["filters"][n] for n in _fl(res)}

    exact = _arr(res.get("crb_exact_rms", [math.nan] * len(names)))
    has_exact = bool(np.isfinite(exact).any())
    L += _lines("key_table", runs=N, exact_note=_text("key_table_exact") if has_exact else "",
                band_lo=f"{b1[0]:.2f}", band_hi=f"{b1[1]:.2f}")
    hdr = "| element | unit | CRB/prior | CRB |" + (" CRB exact |" if has_exact else "")
    hdr += "".join(f" {f} RMSE |" for f in _fl(res))
    hdr += "".join(f" {f} RMSE/CRB |" for f in _fl(res))
    hdr += "".join(f" {f} ANEES |" for f in _fl(res))
    ncol = 4 + int(has_exact) + 3 * len(_fl(res))
    L += [hdr, "|" + "---|" * ncol]
    for i, n in enumerate(names):
        tag = " (n.i.)" if n in nonid else " (weak)" if n in weak else ""
        ratio = crb[i] / prior[i] if math.isfinite(prior[i]) else math.nan
        row = f"| `{n}`{tag} | {DISPLAY[n][1]} | {_fmt(ratio, 2)} | {_disp(n, crb[i])} |"
        if has_exact:
            row += f" {_disp(n, exact[i])} |"
        row += "".join(f" {_disp(n, _arr(F[f]['rmse'])[i])} |" for f in _fl(res))
        row += "".join(f" {_fmt(_arr(F[f]['rmse_over_crb'])[i], 3)} |" for f in _fl(res))
        for f in _fl(res):
            a_ = _arr(F[f]["anees"])[i]
            txt = _fmt(a_, 3)
            row += f" {txt if _in_band(a_, b1) else '**' + txt + '**'} |"
        L.append(row)
    L.append("")

    L += _lines("sigma_table", expected=f"{0.0027 * N:.2f}", runs=N, every=f"{SERIES_EVERY:g}")
    hdr = "| element |" + "".join(f" {f} σ | {f} mean error | {f} >3σ | {f} div |"
                                  for f in _fl(res))  # fmt: skip
    L += [hdr, "|---|" + "---|---|---|---|" * len(_fl(res))]
    bias_t = {f: _bias_t(F[f]) for f in _fl(res)}
    for i, n in enumerate(names):
        row = f"| `{n}` |"
        for f in _fl(res):
            d = F[f]
            me = _disp(n, float(np.mean(_arr(d["final_err"])[:, i])))
            if abs(bias_t[f][i]) > 3.0:
                me = f"**{me}**"
            row += (f" {_disp(n, _arr(d['mean_sigma'])[i])} | {me} | {int(d['over3'][i])} | "
                    f"{int(d['diverged'][i])} |")
        L.append(row)
    L.append("")

    # Joint NEES
    bs, b24 = res["band_sub"], res["band_24"]
    L += _lines("joint_nees", runs=N, n_identifiable=len(res["identifiable"]),
                every=f"{SERIES_EVERY:g}", b24_lo=f"{b24[0]:.3f}", b24_hi=f"{b24[1]:.3f}",
                bs_lo=f"{bs[0]:.3f}", bs_hi=f"{bs[1]:.3f}")
    L += ["| filter | 24: final | 24: time avg | 24: max | ident.: final | ident.: time avg | "
          "ident.: max |", "|---|---|---|---|---|---|---|"]  # fmt: skip
    for f in _fl(res):
        d = F[f]
        a24 = _arr(d["anees24_t"])
        asub = _arr(d["anees_sub_t"])
        L.append(f"| {f} | {a24[-1]:.3f} | {d['anees24_tavg']:.3f} | {np.nanmax(a24):.3f} | "
                 f"{asub[-1]:.3f} | {d['anees_sub_tavg']:.3f} | {np.nanmax(asub):.3f} |")
    L.append("")

    # Convergence
    L += _lines("convergence", expected=f"{0.0455 * N:.1f}", runs=N, every=f"{RECORD_EVERY:g}")
    hdr = "| error |" + "".join(f" {f} t2σ | {f} never | {f} settle |" for f in _fl(res))
    L += [hdr, "|---|" + "---|---|---|" * len(_fl(res))]
    for i, n in enumerate(names):
        if n not in ERROR_NAMES:
            continue
        row = f"| `{n}` |"
        for f in _fl(res):
            d = F[f]
            row += (f" {_fmt(_arr(d['conv2_median'])[i], 3)} | {int(d['conv2_never'][i])} | "
                    f"{_fmt(_arr(d['settle_median'])[i], 3)} |")
        L.append(row)
    L.append("")

    # Comparison joint vs ekf
    L += _lines("paired_table")
    keys = [k for k in ("joint_ud/ekf", "joint/ekf", "joint_ud/joint") if k in res["compare"]]
    cu = res["compare"]["joint_ud/ekf"]
    L += ["| element | joint_ud / ekf | 95% interval |" + "".join(f" {k.replace('/', ' / ')} |"
                                                             for k in keys[1:]),
          "|---|---|---|" + "---|" * (len(keys) - 1)]  # fmt: skip
    for i, n in enumerate(names):
        L.append(f"| `{n}` | {_fmt(cu['ratio'][i], 3)} | [{_fmt(cu['lo'][i], 3)}, "
                 f"{_fmt(cu['hi'][i], 3)}] |"
                 + "".join(f" {_fmt(res['compare'][k]['ratio'][i], 4)} |" for k in keys[1:]))
    L.append("")

    # NIS, wall time
    L += _lines("nis_table", duration=f"{res['duration_s']:g}", jobs=res.get("jobs", 2))
    L += ["| filter | NIS/dof air data | NIS/dof altitude | NIS/dof attitude | gate rejections | "
          "non-finite refused | wall time per flight (s) | per IMU step (µs) |",
          "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for f in _fl(res):
        d = F[f]
        nis = d["nis"]

        def nv(k: str, nis: dict = nis) -> str:
            if k not in nis:
                return "—"
            b = nis[k]["band"]
            return f"{nis[k]['mean_per_dof']:.3f} [{b[0]:.3f}, {b[1]:.3f}]"

        rej = sum(d["rejected"].values())
        L.append(f"| {f} | {nv('air_data')} | {nv('altitude')} | {nv('attitude')} | {rej} | "
                 f"{d['refused']} | {d['wall_s_mean']:.1f} ± {d['wall_s_std']:.1f} | "
                 f"{d['us_per_step']:.0f} |")
    L.append("")
    _ = default
    return L


def _bias_t(d: dict[str, Any]) -> np.ndarray:
    """t statistic of the mean final error over runs (mean / standard error), per element."""
    e = _arr(d["final_err"])
    sd = e.std(axis=0, ddof=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(sd > 0, e.mean(axis=0) / (sd / np.sqrt(e.shape[0])), 0.0)


def _feedback_section(results: dict[str, dict[str, Any]], default: str) -> list[str]:
    """Closed loop (``disturbed``) against open loop (``disturbed_open``): same flights."""
    op, cl = results.get("disturbed_open"), results.get("disturbed")
    if not (op and cl) or default not in op["filters"] or default not in cl["filters"]:
        return []
    names = op["names"]
    rows = []
    biased = []
    per_case = [(res["filters"][default], _bias_t(res["filters"][default])) for res in (cl, op)]
    for n in op["identifiable"] + ["u"]:
        i = names.index(n)
        cells = []
        for d, tt in per_case:
            e, sg = _arr(d["final_err"])[:, i], _arr(d["final_sigma"])[:, i]
            z = e / sg
            k, unit = DISPLAY[n]
            cells += [f"{e.mean() * k:+.3g} {unit}", f"{z.mean():+.2f}", f"{tt[i]:+.1f}",
                      _fmt(float(np.mean(z**2)), 2)]
        if abs(per_case[0][1][i]) > 3.0:
            biased.append(n)
        rows.append(f"| `{n}` | " + " | ".join(cells) + " |")
    return _lines("feedback", runs_closed=cl["runs"], runs_open=op["runs"],
                  runs_common=min(cl["runs"], op["runs"]), default=default,
                  rows=_block(rows), biased=_names(biased) or "none")


def _targets(res: dict[str, Any], filt: str) -> tuple[list[str], list[str], list[str]]:
    """(met, anees failures, rmse failures) of the identifiable errors for ``filt``."""
    names = res["names"]
    d = res["filters"][filt]
    b1 = res["band_1dof"]
    met, fa, fr = [], [], []
    for n in res["identifiable"]:
        i = names.index(n)
        an = _arr(d["anees"])[i]
        rc = _arr(d["rmse_over_crb"])[i]
        ok_a = _in_band(an, b1)
        ok_r = rc <= 1.5
        if ok_a and ok_r:
            met.append(n)
        if not ok_a:
            fa.append(f"`{n}` {an:.2f}")
        if not ok_r:
            fr.append(f"`{n}` {rc:.2f}")
    return met, fa, fr


def _familywise(results: dict[str, dict[str, Any]], default: str) -> list[str]:
    """What the per-error 95% bands mean when n errors are tested at once."""
    res = results.get("disturbed_open") or results.get("disturbed")
    if res is None or default not in res["filters"]:
        return []
    n, N = len(res["identifiable"]), int(res["runs"])
    p_all = 0.95**n
    fw = cstats.anees_band(1, N, 1.0 - 0.05 / n)
    names = res["names"]
    a = _arr(res["filters"][default]["anees"])
    out = [f"`{k}` {a[names.index(k)]:.2f}" for k in res["identifiable"]
           if not _in_band(float(a[names.index(k)]), fw)]
    z = _arr(res["filters"][default]["final_err"]) / _arr(res["filters"][default]["final_sigma"])
    idx = [names.index(k) for k in res["identifiable"]]
    c = np.corrcoef(z[:, idx].T)
    pairs = [f"`{res['identifiable'][i]}`/`{res['identifiable'][j]}` {c[i, j]:+.2f}"
             for i in range(n) for j in range(i + 1, n) if abs(c[i, j]) > 0.8]
    return _lines("familywise", n=n, p_all=f"{p_all:.2f}", n_out=f"{0.05 * n:.1f}", runs=N,
                  lo=f"{fw[0]:.2f}", hi=f"{fw[1]:.2f}", case=res["case"],
                  outside=", ".join(out) or "none", pairs=", ".join(pairs) or "none")


def write_report(results: dict[str, dict[str, Any]], timing: dict[str, Any] | None = None
                 ) -> None:
    """docs/results/evaluation.md from the cached results of each case."""
    default = str(pr.defaults()["filter"])
    ref = results.get("matched") or next(iter(results.values()))
    L = _lines("head", duration=f"{ref['duration_s']:g}", ident_ratio=IDENT_RATIO,
               weak_ratio=WEAK_RATIO)
    for case in FULL_CASES:
        res = results.get(case)
        if res is None:
            continue
        paths = plots(res, case)
        code = res.get("code", "")
        L += _lines(
            "case", case=case, runs=res["runs"], duration=f"{res['duration_s']:g}",
            jacobian=_jacobian_point(code), background=_background_point(code),
            n_identifiable=len(res["identifiable"]), identifiable=_names(res["identifiable"]),
            weak=_names(res["weakly_identifiable"]) or "none",
            not_identifiable=_names(res["not_identifiable"]) or "none",
            tables=_block(_case_tables(res, default) + _nonident_table(res)),
            rmse_png=paths["rmse"], anees_png=paths["anees"],
            convergence_png=paths["convergence"],
            elapsed=f"{res.get('elapsed_s', math.nan):.0f}", jobs=res.get("jobs", "?"),
            sim_s=f"{res['sim_s_mean']:.1f}", crb_s=f"{res['crb_s_mean']:.1f}")
    L += _sensitivity(results)
    L += _conclusion(results, default, timing)
    L += _lines("suite")  # the numbers the suite (5 x 40 s) measured when it was written
    DOC.write_text("\n".join(L).rstrip() + "\n", encoding="utf-8")


def summary_scores(res: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Per filter: targets met, geometric-mean RMSE/CRB and ANEES of the identifiable errors."""
    names = res["names"]
    idx = [names.index(n) for n in res["identifiable"]]
    out = {}
    for f in _fl(res):
        d = res["filters"][f]
        met, fa, fr = _targets(res, f)
        rc = _arr(d["rmse_over_crb"])[idx]
        an_ = _arr(d["anees"])[idx]
        out[f] = {
            "met": len(met), "anees_fail": fa, "rmse_fail": fr,
            "gm_rmse_crb": float(np.exp(np.mean(np.log(rc)))),
            "max_rmse_crb": float(np.max(rc)),
            "gm_anees": float(np.exp(np.mean(np.log(an_)))),
            "tavg_sub": float(d["anees_sub_tavg"]), "final_sub": float(_arr(d["anees_sub_t"])[-1]),
            "wall": float(d["wall_s_mean"]),
        }
    return out


def best_filter(res: dict[str, Any]) -> str:
    """The filter that measures best: most identifiable errors meeting both targets,
    then the smaller geometric-mean RMSE/CRB."""
    sc = summary_scores(res)
    return min(_fl(res), key=lambda f: (-sc[f]["met"], sc[f]["gm_rmse_crb"]))


def _paired(res: dict[str, Any], key: str) -> tuple[list[str], list[str], list[str]]:
    """Identifiable errors where the first filter is significantly better, worse, or neither."""
    c = res["compare"][key]
    names = res["names"]
    better, worse, same = [], [], []
    for n in res["identifiable"]:
        i = names.index(n)
        lo, hi, r = _arr(c["lo"])[i], _arr(c["hi"])[i], _arr(c["ratio"])[i]
        txt = f"`{n}` {r:.2f}"
        (better if hi < 1.0 else worse if lo > 1.0 else same).append(txt)
    return better, worse, same


def _nonident_table(res: dict[str, Any]) -> list[str]:
    names = res["names"]
    rows = [n for n in names if n in res["not_identifiable"] or n in res["weakly_identifiable"]]
    if not rows:
        return []
    prior = _arr(res["prior_sigma"])
    L = _lines("nonident_table")
    L += ["| error | CRB/prior | " + " | ".join(f"{f} σ/prior | {f} RMSE/prior | {f} ANEES"
                                                for f in _fl(res)) + " |",
          "|---|---|" + "---|---|---|" * len(_fl(res))]  # fmt: skip
    crb = _arr(res["crb_rms"])
    for n in rows:
        i = names.index(n)
        row = f"| `{n}` | {crb[i] / prior[i]:.3f} |"
        for f in _fl(res):
            d = res["filters"][f]
            row += (f" {_arr(d['mean_sigma'])[i] / prior[i]:.3f} | "
                    f"{_arr(d['rmse'])[i] / prior[i]:.3f} | {_arr(d['anees'])[i]:.3f} |")
        L.append(row)
    L.append("")
    return L


def _over_flight(tavg: float, band: tuple[float, float]) -> str:
    """What a time-averaged joint ANEES says, as a clause (for the EKF's section)."""
    if tavg > band[1]:
        return _text("over_flight_over", factor=f"{math.sqrt(tavg):.2f}")
    if tavg < band[0]:
        return _text("over_flight_under", factor=f"{1.0 / math.sqrt(max(tavg, 1e-12)):.2f}")
    return _text("over_flight_inside")


def _conclusion(results: dict[str, dict[str, Any]], default: str,
                timing: dict[str, Any] | None = None) -> list[str]:
    L = _lines("targets")
    for case, res in results.items():
        for f in _fl(res):
            met, fa, fr = _targets(res, f)
            L.append(_text("target_line", case=case, filter=f,
                           default_tag=_text("default_tag") if f == default else "",
                           met=len(met), n=len(res["identifiable"]),
                           lo=f"{res['band_1dof'][0]:.2f}", hi=f"{res['band_1dof'][1]:.2f}",
                           anees_out=", ".join(fa) or "none", rmse_out=", ".join(fr) or "none"))
        L.append("")
    L += _familywise(results, default)
    L += _lines("summary_scores")
    for case, res in results.items():
        sc = summary_scores(res)
        for f in _fl(res):
            d = sc[f]
            L.append(f"| {case} | {f} | {d['met']}/{len(res['identifiable'])} | "
                     f"{d['gm_rmse_crb']:.3f} | {d['max_rmse_crb']:.3f} | {d['gm_anees']:.3f} | "
                     f"{d['tavg_sub']:.3f} [{res['band_sub'][0]:.2f}, {res['band_sub'][1]:.2f}] "
                     f"| {d['final_sub']:.3f} |")
    L.append("")
    L += _lines("paired_head")
    for case, res in results.items():
        b, w, s_ = _paired(res, "joint_ud/ekf")
        L += _lines("paired_case", case=case, better=", ".join(b) or "none",
                    worse=", ".join(w) or "none", same=", ".join(s_) or "none")
    L += _discussion(results, default, timing)
    return L





def _sensitivity(results: dict[str, dict[str, Any]]) -> list[str]:
    """Compact table: the same flights with the model-error allowance scaled."""
    rows = [(1.0, "matched")] + [(k, f"pn_x{k:g}") for k in PN_SCALES] + [(0.0, "exact_model")]
    rows = [(k, c) for k, c in rows if c in results]
    if len(rows) < 2 or "matched" not in results:
        return []
    ident = results["matched"]["identifiable"]
    L = _lines("sensitivity", n=len(ident))
    summ: dict[str, list[tuple[float, float, float]]] = {}
    both: list[str] = []
    acc: list[str] = []
    cons: list[str] = []
    neither: list[str] = []
    for k, c in rows:
        res = results[c]
        names = res["names"]
        idx = [names.index(n) for n in ident]
        exact = _arr(res["crb_exact_rms"])[idx]
        own = _arr(res["crb_rms"])[idx]
        for f in _fl(res):
            if f == "joint":
                continue
            d = res["filters"][f]
            rm = _arr(d["rmse"])[idx]
            gm_e = float(np.exp(np.mean(np.log(rm / exact))))
            gm_o = float(np.exp(np.mean(np.log(rm / own))))
            at = _arr(d["anees_sub_t"])
            band = res["band_sub"]
            lab = f" ({len(res['identifiable'])})"
            L.append(f"| {k:g} | {res['runs']} | {f} | {gm_e:.2f} | {gm_o:.2f} | "
                     f"{np.nanmean(at):.2f}{lab} | {np.nanmax(at):.2f} | {at[-1]:.2f} | "
                     f"[{band[0]:.2f}, {band[1]:.2f}] |")
            summ.setdefault(f, []).append((k, gm_e, float(np.nanmean(at))))
            inband = band[0] <= float(np.nanmean(at)) <= band[1]
            close = gm_e <= 1.5
            (both if inband and close else acc if close else cons if inband else
             neither).append(f"`{f}` k = {k:g}")
    L.append("")
    parts = []
    for f, v in summ.items():
        kb, gb, ab = min(v, key=lambda r: r[1])
        kc, gc, ac = min(v, key=lambda r: abs(math.log(r[2])))
        parts.append(_text("sensitivity_filter", filter=f, k_best=f"{kb:g}",
                           gm_best=f"{gb:.2f}", anees_best=f"{ab:.2f}", k_cons=f"{kc:g}",
                           anees_cons=f"{ac:.2f}", gm_cons=f"{gc:.2f}"))
    L += _lines("sensitivity_summary", filters="; ".join(parts),
                both=", ".join(both) or "no setting tried", accurate=", ".join(acc) or "none",
                consistent=", ".join(cons) or "none", neither=", ".join(neither) or "none")
    return L


def _cost_line(t: dict[str, Any] | None) -> str:
    if not t:
        return _text("cost_unmeasured")
    return _text("cost", duration=f"{t['duration_s']:g}", runs=t["runs"], filters=", ".join(
        _text("cost_filter", filter=f, median=f"{t['filters'][f]['median_s']:.2f}",
              us=f"{t['filters'][f]['us_per_step']:.0f}")
        for f in FILTERS if f in t["filters"]))


def run_timing(runs: int, duration: float) -> dict[str, Any]:
    """Wall time per flight of each filter, one process, flights one after the other."""
    walls: dict[str, list[float]] = {f: [] for f in FILTERS}
    steps: dict[str, list[int]] = {f: [] for f in FILTERS}
    for seed in range(runs):
        r = run_one(("matched", seed, duration))
        for f in FILTERS:
            walls[f].append(r["filters"][f]["wall_s"])
            steps[f].append(r["filters"][f]["steps"])
    return _rounded({
        "runs": runs, "duration_s": duration, "code": _code_version(),
        "platform": f"{platform.python_version()} numpy {np.__version__}, {os.cpu_count()} CPUs",
        "filters": {f: {"median_s": float(np.median(walls[f])), "min_s": float(np.min(walls[f])),
                        "us_per_step": float(1e6 * np.median(np.array(walls[f]) /
                                                             np.array(steps[f])))}
                    for f in FILTERS},
    })  # fmt: skip


def _peak(res: dict[str, Any], f: str) -> tuple[float, float, str, float]:
    """(max joint ANEES of the identifiable errors, its time, worst element, its ANEES)."""
    a = _arr(res["filters"][f]["anees_sub_t"])
    k = int(np.nanargmax(a))
    E = _arr(res["filters"][f]["anees_elem_t"])[:, k]
    idx = [res["names"].index(n) for n in res["identifiable"]]
    w = idx[int(np.nanargmax(E[idx]))]
    return float(a[k]), float(_arr(res["t_series"])[k]), res["names"][w], float(E[w])


def _linearity_section() -> list[str]:
    """The diagnosis of eval/linearity.py (eval/results/linearity.json), if it was run."""
    path = RESULTS / "linearity.json"
    if not path.is_file():
        return []
    d = json.loads(path.read_text(encoding="utf-8"))
    c = d["configs"]
    err = [n for n in ERROR_NAMES if n != "bias_h"]

    def worst(cfg: str, k: int = 5) -> str:
        f = c[cfg]["final"]  # the errors the diagnosis measured (an older run: fewer)
        top = sorted((n for n in err if n in f), key=lambda n: -f[n])[:k]
        return ", ".join(f"`{n}` {f[n]:.1f}" for n in top)

    def curve(cfg: str) -> str:
        return ", ".join(f"{v:.2f}" for v in c[cfg]["anees_errors_vs_t"])

    L = _lines("linearity", runs=d["runs"], seed0=d["seeds"][0], seed1=d["seeds"][1],
               t=", ".join(f"{v:g}" for v in c[CASE_LIN_REF]["t"]),
               lo=f"{d['band_1dof'][0]:.2f}", hi=f"{d['band_1dof'][1]:.2f}",
               rows=_block([f"| {cfg} | {curve(cfg)} | {worst(cfg)} |" for cfg in c]))
    if "disturbed" in c and "disturbed, linear input errors" in c:
        a0 = c["disturbed"]["anees_errors_vs_t"]
        a1 = c["disturbed, linear input errors"]["anees_errors_vs_t"]
        L += _lines("linearity_disturbed", contract=f"{np.mean(a0):.2f}",
                    linear=f"{np.mean(a1):.2f}")
    return L


CASE_LIN_REF = "full"


def _pooled_anees(ds: list[dict[str, Any]], label: str) -> dict[str, float]:
    """Per-error final ANEES of variant ``label`` pooled over result sets (run-weighted)."""
    n_all = sum(d["runs"] for d in ds)
    return {n: sum(d["runs"] * d["filters"][label]["anees"][n] for d in ds) / n_all
            for n in ds[0]["filters"][label]["anees"]}


def _variant_rows(d: dict[str, Any], strip: str = "") -> list[str]:
    """Table rows of one eval/relinearize_study.py result (one per variant)."""
    c = d["case"]
    s0, s1 = d.get("seeds", [0, d["runs"] - 1])
    lo, hi = d["band_1dof"]
    rows = []
    for k, f in d["filters"].items():
        out = [f"`{n}` {a:.2f}" for n, a in f["anees"].items() if not lo <= a <= hi]
        rows.append(f"| `{c}` | {s0}-{s1} | {k.replace(strip, '') if strip else k} | "
                    f"{', '.join(out) or 'none'} | "
                    f"{max(f['rmse_over_crb'].values()):.2f} | {f['joint_anees_final']:.3f} | "
                    f"{f['joint_anees_tavg']:.3f} | {f['joint_anees_max']:.2f} | "
                    f"[{d['band_sub'][0]:.2f}, {d['band_sub'][1]:.2f}] | "
                    f"{f['wall_s_mean']:.1f} |")
    return rows


def _relinearize_section() -> list[str]:
    """The offline relinearization (eval/relinearize_study.py's results), if measured."""
    order = ("disturbed_open", "disturbed", "disturbed_open_fixed_h", "matched", "realistic")
    files = [f for c in order for f in (sorted(RESULTS.glob(f"relinearize_{c}.json"))
                                        + sorted(RESULTS.glob(f"relinearize_{c}_s*.json")))]
    cases = [c for c in order if (RESULTS / f"relinearize_{c}.json").is_file()]
    if not files:
        return []
    L = _lines("relinearize", rows=_block(
        [r for path in files for r in _variant_rows(json.loads(path.read_text(encoding="utf-8")))]))
    points = sorted({_jacobian_point(str(json.loads(p.read_text(encoding="utf-8"))
                                         .get("code", ""))) for p in files})
    L += _lines("relinearize_points", points="; ".join(points))
    by_case: dict[str, list[dict[str, Any]]] = {}
    for path in files:
        d = json.loads(path.read_text(encoding="utf-8"))
        by_case.setdefault(d["case"], []).append(d)
    for c, ds in by_case.items():
        if len(ds) < 2:
            continue
        n_all = sum(d["runs"] for d in ds)
        lo, hi = cstats.anees_band(1, n_all)
        variants = ""
        for k in ds[0]["filters"]:
            pooled = _pooled_anees(ds, k)
            out = [f"`{n}` {a:.2f}" for n, a in pooled.items() if not lo <= a <= hi]
            variants += _text("relinearize_pooled_variant", variant=k,
                              outside=", ".join(out) or "none")
        L += _lines("relinearize_pooled", n_sets=len(ds), case=c, n_flights=n_all,
                    lo=f"{lo:.2f}", hi=f"{hi:.2f}", variants=variants.rstrip(";"))
    notes = []
    if "disturbed" in cases:
        notes.append(_text("relinearize_closed_loop"))
    if "matched" in cases:
        d = json.loads((RESULTS / "relinearize_matched.json").read_text(encoding="utf-8"))
        f0, f1 = (d["filters"][k] for k in ("ekf", "ekf relinearized"))
        notes.append(_text(
            "relinearize_matched",
            realistic=_text("relinearize_realistic") if "realistic" in cases else "",
            before=f"{max(f0['rmse_over_crb'].values()):.2f}",
            after=f"{max(f1['rmse_over_crb'].values()):.2f}",
            peak_before=f"{f0['joint_anees_max']:.2f}", peak_after=f"{f1['joint_anees_max']:.2f}"))
    if notes:
        L += ["", " ".join(notes)]
    L += _lines("relinearize_end")
    return L


def _background_section() -> list[str]:
    """The background relinearization (eval/relinearize_study.py --set background)."""
    order = ("disturbed_open", "disturbed", "disturbed_open_fixed_h", "matched", "realistic")
    files = [f for c in order for st in ("background", "default")
             for f in (sorted(RESULTS.glob(f"{st}_{c}.json"))
                       + sorted(RESULTS.glob(f"{st}_{c}_s*.json")))]
    if not files:
        return []
    L = _lines("background", rows=_block(
        [r for path in files for r in _variant_rows(json.loads(path.read_text(encoding="utf-8")),
                                                    strip="relinearize_after ")]))
    by_case: dict[str, list[dict[str, Any]]] = {}
    for path in files:
        d = json.loads(path.read_text(encoding="utf-8"))
        by_case.setdefault(d["case"], []).append(d)
    for c, ds in by_case.items():
        common = [k for k in ds[0]["filters"] if all(k in d["filters"] for d in ds)]
        if len(ds) < 2 or not common:
            continue
        n_all = sum(d["runs"] for d in ds)
        lo, hi = cstats.anees_band(1, n_all)
        parts = []
        for k in common:
            pooled = _pooled_anees(ds, k)
            out = [f"`{n}` {a:.2f}" for n, a in pooled.items() if not lo <= a <= hi]
            parts.append(_text("background_pooled_variant",
                               variant=k.replace("relinearize_after ", ""),
                               outside=", ".join(out) or "none"))
        L += _lines("background_pooled", n_sets=len(ds), case=c, n_flights=n_all,
                    lo=f"{lo:.2f}", hi=f"{hi:.2f}", variants="; ".join(parts))
    L += _lines("background_end")
    return L


def _mean_z_t(d: dict[str, Any], label: str, n: str) -> tuple[float, float]:
    """(mean error / σ, its t statistic) of error n: var(e/σ) = ANEES - mean²."""
    f = d["filters"][label]
    m = f["mean_error_over_sigma"][n]
    var = max(f["anees"][n] - m * m, 1e-12)
    return m, m / math.sqrt(var / d["runs"])


def _mean_z_text(ds: list[dict[str, Any]], label: str, names: list[str]) -> str:
    """' (mean error / σ ...)' per set from the results that have it, else ''."""
    have = [d for d in ds if "mean_error_over_sigma" in d["filters"][label]]
    if not have:
        return ""
    parts = []
    for d in have:
        s0, s1 = d["seeds"]
        parts.append(_text("mean_z_set", seed0=s0, seed1=s1, values=", ".join(
            "`{}` {:+.2f} (t {:+.1f})".format(n, *_mean_z_t(d, label, n)) for n in names)))
    return _text("mean_z", sets="; ".join(parts))


def _matched_truth_text(label: str, names: list[str]) -> str:
    """What the truth-linearized filter does on `matched` flights (no disturbance in the
    truth), if measured."""
    f = RESULTS / "truth_matched.json"
    if not f.is_file():
        return ""
    d = json.loads(f.read_text(encoding="utf-8"))
    if "mean_error_over_sigma" not in d["filters"].get(label, {}):
        return ""
    t = {n: _mean_z_t(d, label, n) for n in names}
    big = [n for n in names if abs(t[n][1]) > 3.0]
    return _text("matched_truth", runs=d["runs"],
                 values=", ".join(f"`{n}` {m:+.2f} σ (t {tt:+.1f})" for n, (m, tt) in t.items()),
                 verdict=(_text("matched_truth_none") if not big
                          else _text("matched_truth_some", names=", ".join(big))))


def _truth_section() -> list[str]:
    """The default against a filter linearized about the truth (relinearize_study.py
    --set truth), if measured: are the default's remaining misses in its linearization?"""
    files = (sorted(RESULTS.glob("truth_disturbed_open.json"))
             + sorted(RESULTS.glob("truth_disturbed_open_s*.json")))
    if not files:
        return []
    ds = [json.loads(f.read_text(encoding="utf-8")) for f in files]
    dflt, tru = list(ds[0]["filters"])
    # the default's misses, compared where the truth-linearized filter is not itself
    # overconfident (there the two cannot be compared: see the end of the section)
    diffs = [abs(d["filters"][tru]["anees"][n] - a) for d in ds
             for n, a in d["filters"][dflt]["anees"].items()
             if not d["band_1dof"][0] <= a <= d["band_1dof"][1]
             and d["filters"][tru]["anees"][n] <= d["band_1dof"][1]]
    reproduced = bool(diffs) and max(diffs) <= 0.05
    L = _lines("truth", heading=_text("truth_heading_reproduced" if reproduced
                                      else "truth_heading"),
               rows=_block([r for d in ds for r in _variant_rows(d)]))
    L += [""]
    for d in ds:
        lo, hi = d["band_1dof"]
        a0, a1 = d["filters"][dflt]["anees"], d["filters"][tru]["anees"]
        miss = [n for n, a in a0.items() if not lo <= a <= hi]
        if miss:
            s0, s1 = d["seeds"]
            L.append(_text("truth_seed_misses", seed0=s0, seed1=s1, misses=", ".join(
                _text("truth_seed_miss", element=n, default=f"{a0[n]:.2f}", truth=f"{a1[n]:.2f}")
                for n in miss)))
    n_all = sum(d["runs"] for d in ds)
    lo, hi = cstats.anees_band(1, n_all)
    pooled = {k: _pooled_anees(ds, k) for k in (dflt, tru)}
    for k in (dflt, tru):
        out = [f"`{n}` {a:.2f}" for n, a in pooled[k].items() if not lo <= a <= hi]
        L.append(_text("truth_pooled", n_flights=n_all, lo=f"{lo:.2f}", hi=f"{hi:.2f}",
                       variant=k, outside=", ".join(out) or _text("truth_pooled_none")))
    if diffs:
        L += ["", _text("truth_reproduced", diff=f"{max(diffs):.2f}", ratios=", ".join(
            f"`{n}` {d['filters'][dflt]['rmse_over_crb'][n]:.2f}"
            for d in ds for n, a in d["filters"][dflt]["anees"].items()
            if not d["band_1dof"][0] <= a <= d["band_1dof"][1])) if reproduced
            else _text("truth_differ", diff=f"{max(diffs):.2f}")]
    low = [n for n, a in pooled[dflt].items() if a < lo]
    comparable = [n for n in low if pooled[tru][n] <= hi]
    same = [n for n in comparable if abs(pooled[tru][n] - pooled[dflt][n]) <= 0.05]
    if low and not comparable:
        L += ["", _text("truth_low_incomparable",
                        values=", ".join(f"`{n}` {pooled[dflt][n]:.2f}" for n in low))]
    elif low:
        L += ["", _text(
            "truth_low", same=_names(same) or "none",
            differ=("" if len(same) == len(comparable) else _text(
                "truth_low_differ", names=_names([n for n in comparable if n not in same]))),
            incomparable=("" if len(comparable) == len(low) else _text(
                "truth_low_cannot", names=_names([n for n in low if n not in comparable]))))]
    hi_t = [n for n, a in pooled[tru].items() if a > hi]
    if hi_t:
        L += ["", _text("truth_overconfident",
                        values=", ".join(f"`{n}` {pooled[tru][n]:.2f}" for n in hi_t),
                        mean_z=_mean_z_text(ds, tru, hi_t),
                        matched=_matched_truth_text(tru, hi_t))]
    return [*L, ""]


def _discussion(results: dict[str, dict[str, Any]], default: str,
                timing: dict[str, Any] | None = None) -> list[str]:
    """The written conclusion; the numbers in it are read from the results."""
    m = (results.get("disturbed_open") or results.get("disturbed") or results.get("matched")
         or next(iter(results.values())))
    mm = results.get("matched")
    ex = results.get("exact_model")
    rl = results.get("realistic")
    sc = summary_scores(m)
    best = best_filter(m)
    names = m["names"]
    n_id = len(m["identifiable"])
    all_met = [f for f in _fl(m) if sc[f]["met"] == n_id]
    L = _lines(
        "conclusion", best=best, case=m["case"], default=default,
        default_verdict=(_text("default_same") if best == default
                         else _text("default_differs", best=best)),
        all_met=(_text("all_met_none") if not all_met
                 else _text("all_met", filters=_names(all_met))),
        met=", ".join(f"`{f}` {sc[f]['met']}/{n_id}" for f in _fl(m)),
        gm=", ".join(f"`{f}` {sc[f]['gm_rmse_crb']:.2f}" for f in _fl(m)),
        max=", ".join(f"`{f}` {sc[f]['max_rmse_crb']:.2f}" for f in _fl(m)),
        tavg=", ".join(f"`{f}` {sc[f]['tavg_sub']:.2f}" for f in _fl(m)),
        lo=f"{m['band_sub'][0]:.2f}", hi=f"{m['band_sub'][1]:.2f}",
        final=", ".join(f"`{f}` {sc[f]['final_sub']:.2f}" for f in _fl(m)),
        cost=_cost_line(timing))
    if "ekf" in m["filters"]:
        _met, fa, fr = _targets(m, "ekf")
        se = sc["ekf"]
        tt = _bias_t(m["filters"]["ekf"])
        tmax = max(abs(float(tt[names.index(n)])) for n in m["identifiable"])
        mean_error = "" if tmax >= 3.0 else _text(
            "ekf_no_mean_error", t=f"{tmax:.1f}",
            end=(_text("ekf_no_mean_error_end") if se["tavg_sub"] <= m["band_sub"][1]
                 else _text("ekf_excess_in_spread")))
        L += _lines(
            "ekf_holds", case=m["case"],
            rmse_within=(_text("every_identifiable") if not fr
                         else _text("all_but", names=", ".join(fr))),
            max=f"{se['max_rmse_crb']:.2f}", lo=f"{m['band_1dof'][0]:.2f}",
            hi=f"{m['band_1dof'][1]:.2f}", n_in=n_id - len(fa), n=n_id,
            outside=", ".join(fa) or "none", tavg=f"{se['tavg_sub']:.2f}",
            blo=f"{m['band_sub'][0]:.2f}", bhi=f"{m['band_sub'][1]:.2f}",
            over_flight=_over_flight(se["tavg_sub"], m["band_sub"]),
            final=f"{se['final_sub']:.2f}",
            where=_text("inside" if _in_band(se["final_sub"], m["band_sub"]) else "outside"),
            mean_error=mean_error)
    b, w, s_ = _paired(m, "joint_ud/ekf")
    pk, tk, _, _ = _peak(m, "joint_ud")
    pe, te, _, _ = _peak(m, "ekf")
    fj, fe = m["filters"]["joint_ud"], m["filters"]["ekf"]
    se_ = sc["ekf"]
    iu, iv = names.index("u"), names.index("bias_V")
    verdict = _text("beats_no" if len(w) > len(b) else
                    "beats_yes" if len(b) > len(w) else "beats_neither")
    L += _lines("beats", verdict=verdict, n_worse=len(w), n=len(m["identifiable"]),
                worse=", ".join(w) or "none", better=", ".join(b) or "none",
                same=", ".join(s_) or "none")
    sj = sc["joint_ud"]
    _mj, faj, _frj = _targets(m, "joint_ud")
    lo_b, hi_b = m["band_sub"]
    if sj["tavg_sub"] > hi_b:
        tone = "tone_over"
    elif sj["final_sub"] < lo_b:
        tone = "tone_conservative"
    else:
        tone = "tone_consistent"
    L += _lines("joint_consistency", tone=_text(tone), peak=f"{pk:.2f}", t_peak=f"{tk:.0f}",
                peak_ekf=f"{pe:.2f}", t_peak_ekf=f"{te:.0f}", tavg=f"{sj['tavg_sub']:.2f}",
                final=f"{sj['final_sub']:.2f}", lo=f"{lo_b:.2f}", hi=f"{hi_b:.2f}",
                tavg_ekf=f"{se_['tavg_sub']:.2f}", final_ekf=f"{se_['final_sub']:.2f}",
                outside=", ".join(faj) or "none", div_u=int(fj["diverged"][iu]),
                runs=m["runs"], div_v=int(fj["diverged"][iv]),
                div_u_ekf=int(fe["diverged"][iu]), div_v_ekf=int(fe["diverged"][iv]))
    bj, be = _bias_t(fj), _bias_t(fe)
    big = [n for n in m["identifiable"] + ["u"] if abs(bj[names.index(n)]) > 3.0]
    big_e = [n for n in m["identifiable"] + ["u"] if abs(be[names.index(n)]) > 3.0]

    def share(d: dict[str, Any], n: str) -> str:
        e = _arr(d["final_err"])[:, names.index(n)]
        return f"`{n}` {abs(e.mean()) / np.sqrt(np.mean(e**2)):.0%}"

    tj = max(abs(float(bj[names.index(n)])) for n in m["identifiable"] + ["u"])
    L += _lines(
        "systematic",
        joint=(_text("systematic_significant", names=_names(big)) if big
               else _text("systematic_none_joint", t=f"{tj:.1f}")),
        share=", ".join(share(fj, n) for n in ("bias_V", "scale_r")),
        ekf=(_text("systematic_significant_ekf", names=_names(big_e)) if big_e
             else _text("systematic_none")),
        share_ekf=", ".join(share(fe, n) for n in ("bias_V", "scale_r")))
    if _jacobian_point(str(m.get("code", ""))) == _text("jacobian_lagged"):
        L += _lines("lagged_before")

    ref = mm or m
    crb, exact = _arr(ref["crb_rms"]), _arr(ref.get("crb_exact_rms", [math.nan] * len(names)))
    idx = [names.index(n) for n in ref["identifiable"]]
    if np.isfinite(exact[idx]).all():
        ratio = crb[idx] / exact[idx]
        L += _lines("allowance", lo=f"{ratio.min():.1f}", hi=f"{ratio.max():.1f}",
                    pn_u=f"{float(_params()['process_noise.u']):g}")
    if ex:
        sce = summary_scores(ex)
        bx, wx, sx = _paired(ex, "joint_ud/ekf")
        ju, ek = sce["joint_ud"], sce["ekf"]
        less_over = ju["tavg_sub"] < ek["tavg_sub"]
        more_acc = ju["gm_rmse_crb"] < ek["gm_rmse_crb"]
        blo, bhi = ex["band_sub"]
        usable = [f for f in ("joint_ud", "ekf") if blo <= sce[f]["tavg_sub"] <= bhi]
        verdict = _text("exact_claim_holds" if less_over and more_acc else
                        "exact_claim_consistency" if less_over else "exact_claim_fails")
        L += _lines(
            "exact_model",
            heading=_text("exact_heading_wins") if less_over and more_acc else "",
            runs=ex["runs"],
            met=", ".join(f"`{f}` {sce[f]['met']}/{len(ex['identifiable'])}" for f in _fl(ex)),
            gm=", ".join(f"`{f}` {sce[f]['gm_rmse_crb']:.2f}" for f in _fl(ex)),
            tavg=", ".join(f"`{f}` {sce[f]['tavg_sub']:.1f}" for f in _fl(ex)),
            lo=f"{blo:.2f}", hi=f"{bhi:.2f}",
            final=", ".join(f"`{f}` {sce[f]['final_sub']:.1f}" for f in _fl(ex)),
            less_more=_text("less" if less_over else "more"),
            more_less=_text("more" if more_acc else "less"),
            better=", ".join(bx) or "none", worse=", ".join(wx) or "none", n_same=len(sx),
            verdict=verdict,
            usable=(_text("exact_none_consistent") if not usable
                    else _text("exact_consistent", filters=", ".join(usable))))
    L += _feedback_section(results, default)
    L += _linearity_section()
    L += _relinearize_section()
    L += _background_section()
    L += _truth_section()
    if rl:
        scr = summary_scores(rl)
        L += _lines(
            "realistic", runs=rl["runs"],
            gm=", ".join(f"`{f}` {scr[f]['gm_rmse_crb']:.2f}" for f in _fl(rl)),
            tavg=", ".join(f"`{f}` {scr[f]['tavg_sub']:.2f}" for f in _fl(rl)),
            peak=f"{_peak(rl, 'joint_ud')[0]:.2f}", t_peak=f"{_peak(rl, 'joint_ud')[1]:.0f}",
            peak_ekf=f"{_peak(rl, 'ekf')[0]:.2f}",
            worse=", ".join(_paired(rl, "joint_ud/ekf")[1]) or "none",
            better=", ".join(_paired(rl, "joint_ud/ekf")[0]) or "none")
    weak = m["weakly_identifiable"]
    L += _lines("identifiability", n=len(m["identifiable"]),
                weak=_text("identifiability_weak", names=_names(weak)) if weak else "")
    return L


# ----------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--duration", type=float, default=180.0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("--case", choices=(*CASES, "all"), default="all")
    ap.add_argument("--timing", type=int, default=0, metavar="N",
                    help="instead: time N flights of each filter in one process "
                    "(eval/results/timing.json)")
    ap.add_argument("--report-only", action="store_true",
                    help="regenerate docs/results/evaluation.md and the plots from "
                    "eval/results/*.json")
    args = ap.parse_args(argv)
    _code_version()  # the code the runs start on (cached: later commits do not relabel them)
    RESULTS.mkdir(parents=True, exist_ok=True)
    cases = CASES if args.case == "all" else (args.case,)
    if args.timing:
        t = run_timing(args.timing, args.duration)
        (RESULTS / "timing.json").write_text(json.dumps(t, indent=1) + "\n", encoding="utf-8")
        print(json.dumps(t["filters"]))
    elif not args.report_only:
        for case in cases:
            agg = run_case(case, args.runs, args.duration, args.jobs, args.seed0)
            (RESULTS / f"{case}.json").write_text(json.dumps(agg, separators=(",", ":")) + "\n",
                                                  encoding="utf-8")
            print(f"wrote {RESULTS / f'{case}.json'}", flush=True)
    results = {}
    for case in CASES:
        p = RESULTS / f"{case}.json"
        if p.is_file():
            results[case] = json.loads(p.read_text(encoding="utf-8"))
    timing = None
    if (RESULTS / "timing.json").is_file():
        timing = json.loads((RESULTS / "timing.json").read_text(encoding="utf-8"))
    if not results:
        print("no results in eval/results/: run without --report-only first", file=sys.stderr)
        return 2
    write_report(results, timing)
    print(f"wrote {DOC}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
