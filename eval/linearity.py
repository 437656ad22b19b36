"""Where the augmented EKF's overconfidence on exact-model data comes from (diagnosis).

With the exact model (``process_noise.*`` = 0, no disturbance) the EKF is
consistent when the instrument errors are small (priors / 3: the linear-regime
positive control of test/integration/test_consistency.py) and far from it at prior size.
This script measures, on the same seeded 180 s flights, the final per-element
ANEES and the ANEES over time for:

- ``priors/3``: every prior / 3 (the linear regime);
- ``bias_V full``: every prior / 3 except ``bias_V`` (3 m/s, the largest state-like error);
- ``full``: the default priors (the ``exact_model`` case of eval/study.py);
- ``full, linear input errors``: the default priors, but the filter's process model
  carries the input errors in the form that is linear in its parameters,
  a = m (1 - kappa) - beta with kappa = s / (1 + s), beta = b / (1 + s) (exactly
  the contract's error model, reparametrized), compared with the truth in the same form;
- ``disturbed`` and ``disturbed, linear input errors``: the default settings (with
  ``process_noise.*``) on flights that carry that disturbance (eval/study.py's
  ``disturbed`` case), in both forms.

Writes ``eval/results/linearity.json``; eval/study.py puts it into docs/results/evaluation.md.

Usage: ``.venv/bin/python eval/linearity.py --runs 6 --jobs 2``
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from flight_state_estimator.core import estimator as est_mod  # noqa: E402
from flight_state_estimator.core import stats as cstats  # noqa: E402
from flight_state_estimator.core.models import aircraft as ac  # noqa: E402
from flight_state_estimator.core.names import (  # noqa: E402
    AUG_NAMES,
    ERROR_NAMES,
    N_AUG,
    N_INPUT,
    N_STATE,
    STATE_NAMES,
)
from flight_state_estimator.params import schema as pr  # noqa: E402
from flight_state_estimator.sim import analysis as an  # noqa: E402
from flight_state_estimator.sim import sensors as sim  # noqa: E402

RESULTS = ROOT / "eval" / "results" / "linearity.json"
_ESTIMATOR_MODELS = {n: getattr(est_mod, n) for n in ("AircraftModel", "_Model")
                     if hasattr(est_mod, n)}
"""The model classes the estimator may build (numpy, and with the fused numba step)."""
CONFIGS = ("priors/3", "bias_V full", "full", "full, linear input errors", "disturbed",
           "disturbed, linear input errors")
SEED0 = 100
RECORD_EVERY = 30.0


class LinearInputErrorModel(ac.AircraftModel):
    """Eq. 19 with the input errors as (beta, kappa): a = m (1 - kappa) - beta (numpy)."""

    def propagate_covariance(self, *args: object) -> None:
        """No fused (contract-form) step: the filters call propagate."""
        return None

    def propagate(self, z: np.ndarray, u_meas: np.ndarray, dt: float,
                  t: float | None = None) -> tuple:
        x = z[:N_STATE]
        beta = z[N_STATE : N_STATE + N_INPUT]
        kap = z[N_STATE + N_INPUT : N_STATE + 2 * N_INPUT]
        m = np.asarray(u_meas, float)
        a = m * (1.0 - kap) - beta
        x_next, x_mid = ac._rk4_scalar(x, a, self.g, dt)
        z_next = z.copy()
        z_next[:N_STATE] = x_next
        F, Fa = ac.state_jacobians(x_mid, a, self.g)
        Fdt = F * dt
        phi_int = np.eye(N_STATE) * dt + Fdt * (0.5 * dt)
        A = np.eye(N_AUG)
        A[:N_STATE, :N_STATE] += Fdt + 0.5 * (Fdt @ Fdt)
        Ba = phi_int @ Fa
        A[:N_STATE, N_STATE : N_STATE + N_INPUT] = -Ba
        A[:N_STATE, N_STATE + N_INPUT : N_STATE + 2 * N_INPUT] = -Ba * m
        Gamma = np.zeros((N_AUG, self.n_noise))
        Gamma[:N_STATE, :N_INPUT] = Ba * (1.0 - kap)
        q = np.empty(self.n_noise)
        q[:N_INPUT] = self.input_var
        j = N_INPUT
        if self._pn_idx.size:  # as AircraftModel.propagate_numpy
            half = np.eye(N_STATE) + 0.5 * Fdt
            Gamma[:N_STATE, j : j + self._pn_idx.size] = half[:, self._pn_idx]
            q[j : j + self._pn_idx.size] = self._pn_var * dt
        return z_next, A, Gamma, q  # (no instrument-error random walks in this check)


def _params(config: str) -> dict[str, Any]:
    p = pr.defaults()
    p["filter"] = "ekf"
    if config.startswith("disturbed"):
        return p
    for s in STATE_NAMES:
        p[f"process_noise.{s}"] = 0.0
    for n in ERROR_NAMES:
        if config == "priors/3" or (config == "bias_V full" and n != "bias_V"):
            p[f"prior_sigma.{n}"] /= 3.0
    return p


def run_one(job: tuple[str, int]) -> np.ndarray:
    """(K, 24) squared normalized errors of one flight, recorded every RECORD_EVERY s."""
    config, seed = job
    prm = _params(config)
    linear = config.endswith("linear input errors")
    for name, original in _ESTIMATOR_MODELS.items():  # the estimator builds its model
        setattr(est_mod, name, LinearInputErrorModel if linear else original)  # from these
    cfg = an.sim_config(prm, seed, 180.0, noise="matched", errors="prior")
    if config.startswith("disturbed"):
        cfg.disturbance = sim.default_disturbance(1.0)
    res = sim.simulate_flight(cfg)
    r = an.run_filter(res, prm, record_every=RECORD_EVERY)
    err = r.err.copy()
    if linear:  # compare with the truth in the filter's (beta, kappa) form
        tb = an.error_truth(res)
        b, s = tb[:N_INPUT], tb[N_INPUT : 2 * N_INPUT]
        err[:, N_STATE : N_STATE + 2 * N_INPUT] += tb[: 2 * N_INPUT] - np.r_[b / (1 + s),
                                                                            s / (1 + s)]
    sig = np.sqrt(np.einsum("kii->ki", r.P))
    return (err / sig) ** 2, r.t - r.t[0]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=6)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    out: dict[str, Any] = {"runs": args.runs, "seeds": [SEED0, SEED0 + args.runs - 1],
                           "duration_s": 180.0, "configs": {}}
    jobs = [(c, SEED0 + i) for c in CONFIGS for i in range(args.runs)]
    with mp.Pool(args.jobs) as pool:
        res = pool.map(run_one, jobs)
    for c in CONFIGS:
        e2 = np.array([r[0] for (cc, _), r in zip(jobs, res, strict=True) if cc == c])
        t = res[0][1]
        a = e2.mean(axis=0)  # (K, 24)
        out["configs"][c] = {
            "t": np.round(t, 1).tolist(),
            "anees_errors_vs_t": np.round(a[:, N_STATE:].mean(axis=1), 3).tolist(),
            "final": {n: round(float(v), 3) for n, v in zip(AUG_NAMES, a[-1], strict=True)},
        }
        print(c, out["configs"][c]["anees_errors_vs_t"], flush=True)
    out["band_1dof"] = list(cstats.anees_band(1, args.runs))
    RESULTS.write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
