"""Monte-Carlo check of the relinearizations (relinearize.py, background_relinearize.py).

The same seeded flights as a case of eval/study.py (default `disturbed_open`: open loop,
the unmodelled disturbance the filters' model-error allowance describes), with the CRB
computed per flight as eval/study.py does. Variant sets (``--set``):

- ``relinearize``: `ekf` without any relinearization, `ekf` as by default (the background
  relinearization of the start, ``relinearize_after``), and `ekf` with ``relinearize``
  (three passes over the whole flight);
- ``background``: ``relinearize_after`` 0 (off), 15, 30 (the default) and 60 s;
- ``default``: ``relinearize_after`` 0 and 30 s only (for more seeds);
- ``truth``: `ekf` as by default against `ekf` linearized about the true trajectory for
  the whole flight (analysis.truth_reference: a diagnostic no estimator can run, the
  linearization point the relinearizations aim at).

Writes eval/results/<set>_<case>[_s<seed0>].json and docs/results/relinearize.md (every result
so far).

    .venv/bin/python eval/relinearize_study.py --runs 100 --jobs 2 [--set S] [--case C]

``--cache DIR``: pickled (SimResult, samples) per seed (``<seed>.pkl``) reused or written.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import pickle
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from flight_state_estimator.core import stats as cstats  # noqa: E402
from flight_state_estimator.core.names import AUG_NAMES  # noqa: E402
from flight_state_estimator.params import schema as pr  # noqa: E402
from flight_state_estimator.sim import analysis as an  # noqa: E402
from flight_state_estimator.sim import sensors as sim  # noqa: E402

RESULTS = ROOT / "eval" / "results"
DOC = ROOT / "docs" / "results" / "relinearize.md"
SETS: dict[str, dict[str, dict[str, Any]]] = {
    "relinearize": {
        "ekf, no relinearization": {"filter": "ekf", "relinearize_after": 0.0},
        "ekf (default)": {"filter": "ekf"},
        "ekf relinearized": {"filter": "ekf", "relinearize": True},
    },
    "default": {
        f"relinearize_after {w:g} s": {"filter": "ekf", "relinearize_after": w}
        for w in (0.0, 30.0)
    },
    "truth": {
        "ekf (default)": {"filter": "ekf"},
        "ekf linearized about the truth": {"filter": "ekf", "reference": "truth"},
    },
    "background": {
        f"relinearize_after {w:g} s": {"filter": "ekf", "relinearize_after": w}
        for w in (0.0, 15.0, 30.0, 60.0)
    },
}


CASES = ("disturbed_open", "disturbed", "disturbed_open_fixed_h", "matched", "realistic")


def _flight(case: str, seed: int, duration: float, cache: Path | None) -> tuple[Any, list]:
    """The flight of eval/study.py's ``case`` and ``seed`` (its run_one's configuration)."""
    f = cache / f"{seed}.pkl" if cache is not None else None
    if f is not None and f.exists():
        with open(f, "rb") as fh:
            return pickle.load(fh)
    from study import case_config  # eval/study.py: the same flights

    cfg = case_config(case, seed, duration)
    res = sim.simulate_flight(cfg)
    samples = an.samples_from_simulation(res)
    if f is not None:
        tmp = f.with_suffix(".tmp")
        with open(tmp, "wb") as fh:
            pickle.dump((res, samples), fh, protocol=5)
        tmp.rename(f)
    return res, samples


def run_one(job: tuple[str, int, float, str | None, str]) -> dict[str, Any]:
    case, seed, duration, cache, vset = job
    res, samples = _flight(case, seed, duration, Path(cache) if cache else None)
    out: dict[str, Any] = {"seed": seed}
    first = None
    for label, over in SETS[vset].items():
        over = dict(over)
        ref = an.truth_reference(res) if over.pop("reference", None) == "truth" else None
        r = an.run_filter(res, dict(pr.defaults(), **over), samples, record_every=2.0,
                          reference=ref)
        out[label] = {"err": r.err, "P": r.P, "wall_s": r.wall_s}
        first = first or r
    assert first is not None
    # the posterior CRB at the end (as eval/study.py: from the first estimate's P)
    from study import CASE_PARAMS

    prm = dict(pr.defaults(), **CASE_PARAMS[case])
    out["crb"] = an.crb_along_truth(res, prm, first.P[0], int(first.idx[0]),
                                    [int(first.idx[-1])])[-1]
    return out


def summarize(runs: list[dict[str, Any]], crb_final: np.ndarray, ident: list[str],
              labels: list[str]) -> dict[str, Any]:
    N = len(runs)
    sub = an.aug_index(ident)
    lo, hi = cstats.anees_band(1, N)
    out: dict[str, Any] = {"runs": N, "band_1dof": [lo, hi],
                           "band_sub": list(cstats.anees_band(sub.size, N)), "filters": {}}
    crb_rms = np.sqrt(np.mean(crb_final**2, axis=0))
    for label in labels:
        e = np.array([r[label]["err"][-1] for r in runs])
        P = np.array([r[label]["P"][-1] for r in runs])
        s = np.sqrt(np.diagonal(P, axis1=1, axis2=2))
        z2 = (e / s) ** 2
        K = min(r[label]["err"].shape[0] for r in runs)
        es = np.array([r[label]["err"][:K] for r in runs])
        Ps = np.array([r[label]["P"][:K] for r in runs])
        a_t = cstats.anees(cstats.nees(es[..., sub], Ps[..., sub[:, None], sub]), sub.size)
        rmse = np.sqrt(np.mean(e**2, axis=0))
        out["filters"][label] = {
            "anees": {n: float(z2[:, AUG_NAMES.index(n)].mean()) for n in ident},
            "mean_error_over_sigma": {n: float((e / s)[:, AUG_NAMES.index(n)].mean())
                                      for n in ident},
            "rmse_over_crb": {n: float(rmse[AUG_NAMES.index(n)] / crb_rms[AUG_NAMES.index(n)])
                              for n in ident},
            "joint_anees_final": float(a_t[-1]), "joint_anees_tavg": float(np.mean(a_t)),
            "joint_anees_max": float(np.max(a_t)),
            "wall_s_mean": float(np.mean([r[label]["wall_s"] for r in runs])),
        }
    return out


def _case_doc(res: dict[str, Any]) -> list[str]:
    lo, hi = res["band_1dof"]
    blo, bhi = res["band_sub"]
    labels = list(res["filters"])
    f0 = res["filters"][labels[0]]
    lines = [
        f"## Case `{res['case']}`: {res['runs']} runs × {res['duration_s']:g} s, seeds "
        f"{res.get('seeds', [0, res['runs'] - 1])[0]}-{res.get('seeds', [0, res['runs'] - 1])[1]}",
        "",
        f"Variant set `{res.get('set', 'relinearize')}`. "
        "Final estimate, identifiable errors: ANEES (95% band for "
        f"{res['runs']} runs [{lo:.2f}, {hi:.2f}], **bold** outside) and RMSE / CRB.",
        "",
        "| error | " + " | ".join(f"{k} ANEES | {k} RMSE/CRB" for k in labels) + " |",
        "|---|" + "---|---|" * len(labels),
    ]
    for n in f0["anees"]:
        cells = []
        for k in labels:
            a = res["filters"][k]["anees"][n]
            cells.append(f"**{a:.2f}**" if not lo <= a <= hi else f"{a:.2f}")
            cells.append(f"{res['filters'][k]['rmse_over_crb'][n]:.2f}")
        lines.append(f"| `{n}` | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"Joint ANEES of the {len(f0['anees'])} identifiable errors (band [{blo:.2f}, "
        f"{bhi:.2f}]): final, averaged over the flight, maximum; mean wall time per flight "
        "(s, the filtering loop; relinearized: all three passes; background: its pass "
        "included).",
        "",
        "| filter | final | time avg | max | wall s |",
        "|---|---|---|---|---|",
    ]
    for k in labels:
        f = res["filters"][k]
        lines.append(f"| {k} | {f['joint_anees_final']:.3f} | {f['joint_anees_tavg']:.3f} | "
                     f"{f['joint_anees_max']:.2f} | {f['wall_s_mean']:.1f} |")
    outside = []
    for k in labels:
        f = res["filters"][k]
        out = [n for n, a in f["anees"].items() if not lo <= a <= hi]
        outside.append(f"`{k}` {', '.join(out) or 'none'} (largest RMSE/CRB "
                       f"{max(f['rmse_over_crb'].values()):.2f})")
    lines += ["", "Outside the per-error band: " + "; ".join(outside) + ".", ""]
    return lines


def relinearize_results() -> list[Path]:
    """eval/results/<set>_<case>[_s<seed0>].json, by set, in CASES order."""
    out = []
    for vset in SETS:
        for case in CASES:
            out += sorted(RESULTS.glob(f"{vset}_{case}.json"))
            out += sorted(RESULTS.glob(f"{vset}_{case}_s*.json"))
    return out


def write_doc() -> None:
    """docs/results/relinearize.md from every eval/results/relinearize_<case>.json present."""
    lines = [
        "# Offline relinearization: measured",
        "",
        "Generated by `eval/relinearize_study.py`. The flights are those of eval/study.py's "
        "case of the same name (same configuration; seeds as given); the CRB is computed per "
        "flight as eval/study.py does. `ekf relinearized` is `ekf` with `relinearize: true` "
        "(relinearize.py: pass 1 "
        "the filter, pass 2 the instrument errors held at pass 1's result, pass 3 the "
        "filter linearized about pass 2's lagged Jacobian reference states; in an earlier "
        "version, about pass 2's predicted states: of the set `relinearize` tables below, all "
        "but `disturbed_open_fixed_h` seeds 0-99 were made with it). Each case's JSON "
        "records the code version it ran on. docs/results/evaluation.md discusses "
        "the result. Results made before the background relinearization existed (set "
        "`relinearize` with two columns) call the single pass `ekf`. The background "
        "relinearization (background_relinearize.py, docs/design/linearization.md) does the same "
        "for the first `relinearize_after` s while the flight goes on, and is on by default.",
        "",
    ]
    for f in relinearize_results():
        lines += _case_doc(json.loads(f.read_text()))
    DOC.write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--duration", type=float, default=180.0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--cache", type=Path, default=None)
    ap.add_argument("--case", choices=CASES, default="disturbed_open")
    ap.add_argument("--set", choices=tuple(SETS), default="relinearize", dest="vset")
    ap.add_argument("--report-only", action="store_true")
    ap.add_argument("--seed0", type=int, default=0, help="first seed (default 0)")
    a = ap.parse_args(argv)
    if a.report_only:
        write_doc()
        return 0
    base = json.loads((RESULTS / f"{a.case}.json").read_text())  # its identifiable errors
    if a.duration != base["duration_s"]:
        raise SystemExit(f"eval/results/{a.case}.json is for {base['duration_s']:g} s flights")
    if a.cache is not None:
        a.cache.mkdir(parents=True, exist_ok=True)
    import subprocess

    # the code the runs start on (later commits do not relabel them)
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True,
                          capture_output=True).stdout.strip()
    t0 = time.time()
    seeds = range(a.seed0, a.seed0 + a.runs)
    jobs = [(a.case, s, a.duration, str(a.cache) if a.cache else None, a.vset) for s in seeds]
    with mp.Pool(a.jobs) as pool:
        runs = pool.map(run_one, jobs, chunksize=1)
    crb = np.array([r["crb"] for r in runs])
    res = summarize(runs, crb, base["identifiable"], list(SETS[a.vset]))
    res["seeds"] = [a.seed0, a.seed0 + a.runs - 1]
    res.update(case=a.case, duration_s=a.duration, code=head or "unknown", set=a.vset,
               elapsed_s=time.time() - t0)
    tag = a.case if a.seed0 == 0 else f"{a.case}_s{a.seed0}"
    (RESULTS / f"{a.vset}_{tag}.json").write_text(json.dumps(res, indent=1))
    write_doc()
    print(DOC.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
