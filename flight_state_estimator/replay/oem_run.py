"""``replay --method oem``: the filter pass, then the batch output-error fit of the record.

The filter pass runs as for ``--method filter`` (same sequencing, same estimator, which
also keeps its inputs: core/oem_record.py); its estimates go to ``filter_estimates.csv``
and its result into summary.json's ``filter_result``. The fit (core/oem.py) starts from
its final instrument errors and its first estimate of every segment and writes:

- ``estimates.csv``: the fit's simulated states at every IMU sample from the segment's
  first estimate on, the fitted errors, and sigmas from the sensitivities with the
  coloured-residual covariance (the fit's sigma): every column is the fit's;
- the output bag from the same rows at ``publish_rate`` (as for the filter);
- summary.json: ``method`` oem, ``final`` (fitted errors, last states), ``sigma`` (the
  coloured-residual bound, at least the Cramer-Rao one), ``sigma_cramer_rao``,
  ``filter_result``, ``verdict`` (the fit's: core/oem_verdict.py) and ``oem`` (iterations,
  convergence, R, residual RMS and autocorrelation per channel, initial states per
  segment, sigma ratios, the IMU noise's share of the error sigmas, which sigma leaves
  out, and the sigmas with it).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..core.estimate import Estimate
from ..core.names import ERROR_NAMES, N_STATE, OUTPUT_NAMES
from ..core.oem_record import fit_recorded
from ..core.oem_verdict import coloured_ratio, oem_verdict
from ..core.verdict import judge
from ..text import one_line
from .errors import ReplayError
from .outdir import BAG_NAME, CSV_NAME, OFFLINE_FILES
from .sinks import CSV_COLUMNS, BagSink, CsvSink, Reservoir, bag_in_child
from .summary import build_summary, by_name

if TYPE_CHECKING:
    from ..core.oem import OemFit
    from ..core.oem_data import Segment
    from .pipeline import OutputPass, ReplayJob, ReplayResult

METHODS = ("filter", "oem", "smoother")
"""The replay's methods (``--method``)."""
FILTER_CSV_NAME = OFFLINE_FILES[0]
"""With --method oem: the filter pass's own estimates (estimates.csv's columns)."""
RESTARTS_KEPT = ("maneuver", "gap")
"""The filter pass's restarts that the fit's verdict mentions (segment boundaries)."""


class FrameProbe:
    """Stands for the output bag during the filter pass of --method oem: the feed sets
    its IMU frame id from the bag; it takes no estimates (next_t is never reached)."""

    next_t = math.inf
    imu_frame_id = "imu_link"


class _Row:
    """A row of estimates.csv (what CsvSink.add reads of an Estimate)."""

    __slots__ = ("_var", "t", "z")

    def __init__(self, t: float, z: np.ndarray, var: np.ndarray) -> None:
        self.t, self.z, self._var = t, z, var

    def variance(self) -> np.ndarray:
        return self._var


def oem_result(job: ReplayJob, tmp: Path, run: OutputPass) -> ReplayResult:
    """The fit after the filter pass ``run``: its outputs written into ``tmp``."""
    p = job.params
    filt = build_summary(job, run)
    t0 = time.perf_counter()
    try:
        fit, segs = fit_recorded(run.est, p, names=[Path(str(b)).name for b in job.bags])
    except ValueError as err:
        raise ReplayError(one_line(err)) from None
    t1 = time.perf_counter()
    history = Reservoir(len(CSV_COLUMNS))
    rate = float(p["publish_rate"])
    n = sum(s.t_imu.size for s in segs)
    span = sum(float(s.t_imu[-1] - s.t_imu[0]) for s in segs)
    last: dict[str, Any] = {}

    def fill(csv: CsvSink, bag: BagSink | None) -> None:
        for s, seg in enumerate(segs):
            z, var, Sa = fit.history(s)
            stamps = seg.imu_stamps or seg.t_imu.tolist()
            for k, t in enumerate(stamps):
                csv.add(_Row(t, z[k], var[k]))
            if bag is not None:
                _bag_ticks(bag, fit, s, seg, stamps, z, Sa)
            last.update(z=z[-1], var=var[-1],
                        var_cr=np.diagonal(fit.covariance_at(s, Sa[-1:], cr=True)[0]))

    rows, bag_sink = write_offline_outputs(
        job, tmp, run, history, n if rate == 0.0 else min(n, int(span * rate) + 1), fill)
    t2 = time.perf_counter()
    summary = oem_summary(job, run, filt, fit, segs, last, rows, bag_sink)
    summary["timing"]["oem_fit_s"] = t1 - t0
    summary["timing"]["oem_outputs_s"] = t2 - t1
    return offline_result(job, run, filt, summary, t2 - t0, history, oem=fit)


def write_offline_outputs(job: ReplayJob, tmp: Path, run: OutputPass, history: Reservoir,
                          bag_ticks: int, fill: Callable[[CsvSink, BagSink | None], None]
                          ) -> tuple[int, BagSink | None]:
    """estimates.csv and the output bag of an offline method after its filter pass:
    ``fill(csv, bag)`` adds the rows (bag None without an output bag; ``bag_ticks`` its
    expected messages per topic, which decides where it is written); both are closed when
    fill returns and aborted when it raises. (CSV rows at csv_rate, the bag sink or None.)"""
    p = job.params
    bag: BagSink | None = None
    try:
        with open(tmp / CSV_NAME, "wb") as fh:
            csv = CsvSink(fh, history, float(p["csv_rate"]))
            try:
                if job.write_bag:
                    bag = BagSink(tmp / BAG_NAME, p, float(p["publish_rate"]), job.out_topics,
                                  in_child=bag_in_child(bag_ticks),
                                  input_var=run.est.model.input_var)
                    probe = run.rec.bag  # the filter pass's frame probe: the input's frame
                    bag.imu_frame_id = probe.imu_frame_id if probe is not None else "imu_link"
                fill(csv, bag)
                csv.close()
            except BaseException:
                csv.abort()
                raise
        if bag is not None:
            bag.close()
    except BaseException:
        if bag is not None:
            bag.abort()
        raise
    return csv.rows, bag


def offline_outputs_summary(out: dict[str, Any], filt: dict[str, Any], p: dict[str, Any],
                            bag: BagSink | None) -> None:
    """The outputs of an offline method in its summary ``out`` (the filter pass's CSV
    beside estimates.csv; the output bag, its counts and timing)."""
    out["outputs"] = {**filt["outputs"], "csv": CSV_NAME, "filter_csv": FILTER_CSV_NAME}
    if bag is not None:
        out["outputs"]["bag"] = BAG_NAME
        out["output_bag"] = {"rate_hz": float(p["publish_rate"]),
                             "messages_per_topic": bag.count}
        out["timing"]["bag_s"] = bag.seconds
        out["timing"]["bag_writer_process_s"] = bag.child_seconds


def offline_result(job: ReplayJob, run: OutputPass, filt: dict[str, Any],
                   summary: dict[str, Any], method_s: float, history: Reservoir,
                   **extra: Any) -> ReplayResult:
    """The ReplayResult of an offline method: its summary's run time is the filter pass's
    plus ``method_s`` (the method and its outputs, s)."""
    from .pipeline import ReplayResult

    summary["runtime_s"] = filt["runtime_s"] + method_s
    dur = summary["duration_s"]
    summary["realtime_factor"] = dur / summary["runtime_s"] if summary["runtime_s"] > 0 else None
    return ReplayResult(summary=summary, estimates=history.array(),
                        innovations={k: r.array() for k, r in run.rec.innov.items()},
                        nis={k: r.array() for k, r in run.rec.nis_hist.items()},
                        truth=job.truth, bag=job.bag, params=job.params, **extra)


def _bag_ticks(bag: BagSink, fit: OemFit, s: int, seg: Segment, stamps: list[float],
               z: np.ndarray, Sa: np.ndarray) -> None:
    """The output bag's messages of segment s: the rows at its ticks, as Estimates."""
    period = bag.period
    nxt = bag.next_t
    ticks = []
    for k, t in enumerate(stamps):  # BagSink.add's tick rule, ahead of it
        if t >= nxt:
            ticks.append(k)
            nxt = (math.floor(t / period + 1e-6) + 1.0) * period if period else -math.inf
    if not ticks:
        return
    idx = np.array(ticks)
    psi = np.full(idx.size, math.nan)
    if seg.psi is not None and seg.psi[0].size:
        j = np.searchsorted(seg.psi[0], seg.t_imu[idx], side="right") - 1
        psi = np.where(j >= 0, seg.psi[1][np.maximum(j, 0)], math.nan)
    for a in range(0, idx.size, 256):
        part = idx[a : a + 256]
        P = fit.covariance_at(s, Sa[part])
        for i, k in enumerate(part.tolist()):
            bag.add(Estimate(stamps[k], z[k], P[i], float(psi[a + i]), seg.imu[k], None, None))


def oem_summary(job: ReplayJob, run: OutputPass, filt: dict[str, Any], fit: OemFit,
                segs: list[Segment], last: dict[str, Any], rows: int,
                bag: BagSink | None) -> dict[str, Any]:
    """summary.json of --method oem: the filter pass's summary with the fit's answer."""
    p = job.params
    sig = np.sqrt(np.maximum(last["var"], 0.0))
    sig_cr = np.sqrt(np.maximum(last["var_cr"], 0.0))
    final, sigma, sigma_cr = by_name(last["z"]), by_name(sig), by_name(sig_cr)
    c = run.est.counters
    restarts = {k: v for k, v in c.restarts.items() if k in RESTARTS_KEPT}
    events = [(t, r) for t, r in c.restart_events if r in RESTARTS_KEPT]
    verdict = oem_verdict(fit, p, restarts, events, float(filt["t_start"]))
    filter_verdict = filt.get("verdict") or judge(run.est.facts()).as_dict()
    keep = ("filter", "final", "sigma", "sigma_over_prior", "truth", "error_sigma", "nis",
            "first_pass")
    out = dict(filt)
    out["filter_result"] = {k: filt[k] for k in keep if k in filt}
    out["filter_result"]["verdict"] = filter_verdict
    ratio = coloured_ratio(fit)
    n0 = N_STATE * len(fit.segments)
    lag1_level = fit.model_error.lag1_at_level(fit.rms**2 * fit.n_channel)
    out.update({
        "method": "oem",
        "final": final,
        "sigma": sigma,
        "sigma_cramer_rao": sigma_cr,
        "verdict": verdict.as_dict(),
        "estimates": rows,
        "sigma_over_prior": {n: sigma[n] / float(p[f"prior_sigma.{n}"]) for n in ERROR_NAMES},
        "oem": {
            "iterations": fit.iterations,
            "converged": bool(fit.converged),
            "last_step_over_cramer_rao": fit.step_ratio,
            "cost": fit.cost,
            "parameters": len(fit.names),
            "estimated_errors": [ERROR_NAMES[e] for e in fit.free.tolist()],
            "segments": [{
                "name": seg.name, "t_start": float(seg.t_imu[0]), "t_end": float(seg.t_imu[-1]),
                "imu_samples": int(seg.t_imu.size), "rows": fit.segments[s].n_rows,
                "x0": dict(zip(fit.names[N_STATE * s : N_STATE * (s + 1)],
                               fit.theta[N_STATE * s : N_STATE * (s + 1)].tolist(), strict=True)),
                "sigma_x0": fit.sigma[N_STATE * s : N_STATE * (s + 1)].tolist(),
                "sigma_cramer_rao_x0": fit.sigma_cr[N_STATE * s : N_STATE * (s + 1)].tolist(),
            } for s, seg in enumerate(segs)],
            "residuals": {OUTPUT_NAMES[ch]: {
                "n": int(fit.n_channel[ch]), "rms": _num(fit.rms[ch]),
                "noise_sigma": _num(math.sqrt(fit.R[ch])),
                "noise_configured": float(p[f"noise.{OUTPUT_NAMES[ch]}"]),
                "lag1_autocorrelation": _num(fit.lag1[ch]),
                "lag1_at_model_error_level": _num(lag1_level[ch]),
            } for ch in range(len(OUTPUT_NAMES)) if fit.n_channel[ch] > 0},
            "R": {OUTPUT_NAMES[ch]: _num(fit.R[ch]) for ch in range(len(OUTPUT_NAMES))},
            "coloured_over_cramer_rao": ratio,
            "sigma_filter_over_oem": {
                n: (filt["sigma"][n] / sigma[n] if sigma[n] > 0 else None)
                for n in (ERROR_NAMES[e] for e in fit.free.tolist())},
            "seconds": fit.seconds,
        },
    })
    out["oem"]["error_sigma_cramer_rao"] = {
        ERROR_NAMES[e]: float(fit.sigma_cr[n0 + j]) for j, e in enumerate(fit.free.tolist())}
    out["oem"]["error_sigma_coloured"] = {  # as computed; sigma floors it at Cramer-Rao
        ERROR_NAMES[e]: float(fit.sigma_coloured[n0 + j])
        for j, e in enumerate(fit.free.tolist())}
    imu = fit.error_sigmas("imu_noise")
    out["oem"]["error_sigma_imu_noise"] = {  # the IMU noise's share, inside sigma
        ERROR_NAMES[e]: float(imu[e]) for e in fit.free.tolist()}
    out["oem"]["model_error_level"] = float(fit.model_error.level)
    out["oem"]["model_error_significance"] = _num(fit.model_error.significance)
    proc = fit.error_sigmas("process_noise")
    out["oem"]["error_sigma_process_noise"] = {  # the process-noise share, inside sigma
        ERROR_NAMES[e]: float(proc[e]) for e in fit.free.tolist()}
    if job.truth is not None and "truth" in filt:
        es: dict[str, float | None] = {}
        for n, v in filt["truth"].items():
            s_, d = sigma[n], final[n] - v
            es[n] = _num(d / s_) if s_ > 0 else (0.0 if d == 0 else None)
        out["error_sigma"] = es
    offline_outputs_summary(out, filt, p, bag)
    return out


def _num(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None
