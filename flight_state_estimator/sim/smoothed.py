"""A simulated flight through the filter and the fixed-interval smoother (core/smoother.py).

:func:`run_smoother` is :func:`.analysis.run_filter` with the smoother's recording
estimator: the same sequencing path, the filter's estimates unchanged, and the smoothed
ones at the same IMU steps (eval/smoother_study.py, test/integration/test_smoother_replay.py).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..core.estimate import Estimate
from ..core.sequencer import Sequencer
from ..core.smoother import SmoothingEstimator
from .analysis import FlightRun, samples_from_simulation, true_augmented, wrap_error


def run_smoother(result: Any, params: Mapping[str, Any],
                 record_every: float = 0.5) -> tuple[FlightRun, FlightRun, dict[str, Any]]:
    """(the filter's run, the smoother's run, the smoother's accounting) on a SimResult:
    both recorded every ``record_every`` s of flight (on IMU steps) and at the last IMU
    step, with full covariances (``wall_s``: the filter pass; the smoother's adds the
    backward pass)."""
    p = dict(params)
    est = SmoothingEstimator(p)
    imu_st = result.samples["imu"]["stamp_ns"]
    t0_s = int(imu_st[0]) * 1e-9
    rate = float(result.config.rates["imu"])
    every = max(1, round(record_every * rate))
    filt: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def on_estimate(e: Estimate) -> None:
        k = round((e.t - t0_s) * rate)
        if k % every == 0:
            filt[k] = (e.z.copy(), e.P.copy())

    seq = Sequencer(est, float(p["reorder_window"]), on_estimate=on_estimate)
    started = time.perf_counter()
    for s in samples_from_simulation(result):
        seq.push(s)
    seq.flush()
    wall = time.perf_counter() - started
    est.close()
    if not est.stamps:
        raise RuntimeError("the estimator never initialized on the simulated flight")
    f = est.filter
    assert f is not None
    k_rows = np.array([round((t - t0_s) * rate) for t in est.stamps])
    last = k_rows.size - 1
    filt[int(k_rows[last])] = (f.z, f.covariance())
    rows = np.array([r for r, k in enumerate(k_rows.tolist())
                     if (k % every == 0 or r == last) and k in filt])
    t1 = time.perf_counter()
    sm = est.smooth(rows)
    backward_s = time.perf_counter() - t1
    idx = k_rows[rows]
    truth = true_augmented(result, idx)
    zf = np.array([filt[int(k)][0] for k in idx])
    Pf = np.array([filt[int(k)][1] for k in idx])
    zs = sm.z[rows]
    Ps = np.array([sm.cov[int(r)] for r in rows])
    t = result.t_imu[idx]
    name = str(p["filter"])
    runs = tuple(FlightRun(filter=name, idx=idx, t=t, z=z, P=P, err=wrap_error(z - truth),
                           wall_s=w, n_steps=est.counters.imu_steps)
                 for z, P, w in ((zf, Pf, wall), (zs, Ps, wall + backward_s)))
    info = {"rows": est.rts.store.rows, "links": est.rts.links, "cuts": est.rts.cuts,
            "fallbacks": est.rts.fallbacks, "memory_mb": est.rts.store.nbytes / 1e6,
            "backward_s": backward_s}
    est.rts.store.close()
    return runs[0], runs[1], info
