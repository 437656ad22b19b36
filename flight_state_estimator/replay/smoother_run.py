"""``replay --method smoother``: the filter pass, then the fixed-interval (RTS) smoother.

The filter pass runs as for ``--method filter`` (same sequencing, same estimator, which
also records the backward kernels: core/smoother.py); its estimates go to
``filter_estimates.csv`` and its summary into summary.json's ``filter_result``. The
backward pass then gives, at every row of the filter pass (every IMU sample's estimate):

- ``estimates.csv``: the smoothed states and errors and their smoothed sigmas (the same
  columns and rows as the filter's estimates.csv; the corrected IMU from the smoothed
  errors);
- the output bag from the same rows at ``publish_rate``, with the smoothed covariances;
- summary.json: ``method`` smoother, ``final`` / ``sigma`` (the last row's: the filter's
  own at the last sample), ``filter_result``, ``verdict`` and ``accounting`` (the filter
  pass's: the smoother adds no data and drops none), ``smoother`` (rows, links, cuts,
  fallbacks, storage, memory, timing).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..core.estimate import Estimate
from ..core.names import ERROR_NAMES
from ..core.smoother import SmoothingEstimator, rows_at_rate
from ..core.verdict import judge
from .errors import ReplayError
from .oem_run import _Row, offline_outputs_summary, offline_result, write_offline_outputs
from .recorder import Recorder
from .sinks import CSV_COLUMNS, BagSink, CsvSink, Reservoir
from .summary import build_summary, by_name

if TYPE_CHECKING:
    from ..core.smoother import Smoothed
    from .pipeline import OutputPass, ReplayJob, ReplayResult

KEPT = ("filter", "final", "sigma", "sigma_over_prior", "truth", "error_sigma", "nis",
        "first_pass")
"""The filter pass's summary entries kept in ``filter_result``."""


def smoother_result(job: ReplayJob, tmp: Path, run: OutputPass) -> ReplayResult:
    """The smoother after the filter pass ``run``: its outputs written into ``tmp``."""
    est = run.est
    assert isinstance(est, SmoothingEstimator)
    filt = build_summary(job, run)
    t0 = time.perf_counter()
    est.close()
    if not est.stamps:
        raise ReplayError("smoother: the filter gave no estimate")
    ticks = (rows_at_rate(est.stamps, float(job.params["publish_rate"]))
             if job.write_bag else np.zeros(0, int))
    store = est.rts.store
    sm = est.smooth(ticks)
    mem = {"rows": store.rows, "memory_mb": store.nbytes / 1e6,
           "memory_in_file_mb": store.file_bytes / 1e6}
    store.close()  # the kernels (and their temporary file) are not needed any more
    t1 = time.perf_counter()
    history = Reservoir(len(CSV_COLUMNS))
    p = job.params

    def fill(csv: CsvSink, bag: BagSink | None) -> None:
        # the rows in the filter pass's order: the Recorder's (a late estimate's row in its
        # stamp place, within the reorder window)
        order = Recorder(csv, None, float(p["imu_gap_max"]), float(p["reorder_window"]))
        for k, t in enumerate(est.stamps):
            order.on_estimate(_Row(t, sm.z[k], sm.var[k]))  # type: ignore[arg-type]
        order.end()
        if bag is not None:
            for k in ticks.tolist():
                psi, imu = est.side[k]
                bag.add(Estimate(est.stamps[k], sm.z[k], sm.cov[k], psi, imu, None, None))

    rows, bag = write_offline_outputs(job, tmp, run, history, int(ticks.size), fill)
    t2 = time.perf_counter()
    summary = _summary(job, run, filt, sm, rows, bag)
    summary["smoother"].update({
        **mem,
        "backward_s": t1 - t0,
        "outputs_s": t2 - t1,
    })
    return offline_result(job, run, filt, summary, t2 - t0, history)


def _summary(job: ReplayJob, run: OutputPass, filt: dict[str, Any], sm: Smoothed, rows: int,
             bag: BagSink | None) -> dict[str, Any]:
    """summary.json of --method smoother: the filter pass's summary with the smoothed
    answer at the last row (the filter's own there)."""
    p = job.params
    est = run.est
    assert isinstance(est, SmoothingEstimator)
    final = by_name(sm.z[-1])
    sigma = by_name(np.sqrt(np.maximum(sm.var[-1], 0.0)))
    out = dict(filt)
    out["filter_result"] = {k: filt[k] for k in KEPT if k in filt}
    out["filter_result"]["verdict"] = filt.get("verdict") or judge(est.facts()).as_dict()
    rts = est.rts
    out.update({
        "method": "smoother",
        "final": final,
        "sigma": sigma,
        "estimates": rows,
        "sigma_over_prior": {n: sigma[n] / float(p[f"prior_sigma.{n}"]) for n in ERROR_NAMES},
        "smoother": {
            "links": int(rts.links),
            "cuts": int(rts.cuts),
            "fallbacks": int(rts.fallbacks),
            "negative_variance_rows": int(sm.negative),
            "storage": str(p["smoother.storage"]),
        },
    })
    offline_outputs_summary(out, filt, p, bag)
    return out
