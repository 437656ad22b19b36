"""The product's output-error fit on the two ATTAS maneuvers against the independent reference.

    .venv/bin/python eval/oem_attas.py          # tables; eval/results/oem_attas.json

The bags are imported from /work/shared/data/attas with config/import/attas.yaml (into a
temporary folder), fed through the replay's path (Sequencer -> the recording filter, a
new segment per maneuver: what ``replay elv1 elv2 --method oem`` does) with the ATTAS
installation (gravity 9.8, air_data_position 14.09, 0.896, 0.130), and fitted
(core/oem_record.fit_recorded). Compared per error, alone and jointly, with
eval/results/attas_oem_reference.json (eval/attas_oem_reference.py, which does not use the
package):

- the product with static_alpha held at 0 against the reference's ``full`` (the same
  error set);
- the product as shipped (static_alpha estimated) against ``full_h_alpha``, its
  altitude term h_alpha * alpha; h_alpha = static_alpha * V^2 / (2 * 9.80665) with V the
  mean measured airspeed (the product's term is static_alpha * alpha * V^2 / (2 g0), so it
  also varies with V: not quite the same model).

Columns: both estimates, the product's sigma (with the IMU noise's share at the default
noise.ax ... noise.r and the process-noise share at the model-error level it measures),
its sigma without the IMU noise's share, and without both shares (the coloured-residual
one floored at Cramer-Rao, what the reference computes), the reference's corrected
(coloured-residual) sigma, the difference over the combined sigma without the shares (the
two implementations compared like for like), and the filter's sigma over the fit's. The
summary table (one row per set, bias_h left out: the prior alone determines it) is the
one of docs/results/oem.md.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flight_state_estimator.core.names import ERROR_NAMES, G_STATIC  # noqa: E402
from flight_state_estimator.core.oem import floored_covariance  # noqa: E402
from flight_state_estimator.core.oem_record import RecordingEstimator, fit_recorded  # noqa: E402
from flight_state_estimator.core.sequencer import Sequencer  # noqa: E402
from flight_state_estimator.importer.cli import import_file  # noqa: E402
from flight_state_estimator.params.files import resolve  # noqa: E402
from flight_state_estimator.ros import bagio  # noqa: E402
from flight_state_estimator.ros.convert import push_message  # noqa: E402

DATA = Path("/work/shared/data/attas")
FILES = {"elv1": "fAttasElv1.csv", "elv2": "fAttasElv2.csv"}
SETS = {"elv1": ["elv1"], "elv2": ["elv2"], "elv1+elv2": ["elv1", "elv2"]}
INSTALLATION = ["gravity:=9.8", "air_data_position.x:=14.09", "air_data_position.y:=0.896",
                "air_data_position.z:=0.130"]
REFERENCE = ROOT / "eval" / "results" / "attas_oem_reference.json"
RESULTS = ROOT / "eval" / "results" / "oem_attas.json"
DISPLAY = {"m/s^2": (1.0, "m/s²"), "rad/s": (180 / np.pi, "deg/s"), "1": (100.0, "%"),
           "m": (1.0, "m"), "m/s": (1.0, "m/s"), "rad": (180 / np.pi, "deg"),
           "m/rad": (np.pi / 180, "m/deg")}


def run(bags: dict[str, Path], names: list[str], extra: list[str]) -> dict[str, Any]:
    """The filter pass over the maneuvers, then the fit; per error and timing."""
    p = resolve(None, INSTALLATION + extra)
    est = RecordingEstimator(p)
    seq = Sequencer(est, float(p["reorder_window"]))
    t0 = time.perf_counter()
    for i, name in enumerate(names):
        if i:
            seq.new_segment()
        for topic, _typ, _ts, msg in bagio.iter_messages(bags[name],
                                                        topics=bagio.INPUT_TOPICS.values()):
            push_message(seq, bagio.topic_kind(topic), msg, p["imu_frame"], False)
    seq.flush()
    t1 = time.perf_counter()
    f = est.filter if est.filter is not None else None
    P = f.covariance() if f is not None else None
    filt = est.final_errors()
    filt_sigma = np.sqrt(np.diag(P))[6:] if P is not None else np.full(len(ERROR_NAMES), np.nan)
    fit, segs = fit_recorded(est, p, names=names)
    V = float(np.nanmean(np.concatenate([s.meas["air_data"][1][:, 0] for s in segs])))
    sig, cr = fit.error_sigmas(), fit.error_sigmas("cramer_rao")
    raw, proc = fit.error_sigmas("coloured"), fit.error_sigmas("process_noise")
    n0 = 6 * len(segs)
    plain = np.zeros(len(ERROR_NAMES))  # sigma without the IMU and process-noise shares
    plain[fit.free] = np.sqrt(np.diag(floored_covariance(fit.cov_coloured, fit.cov_cr))[n0:])
    no_imu = np.zeros(len(ERROR_NAMES))  # sigma without the IMU noise's share
    no_imu[fit.free] = np.sqrt(np.diag(floored_covariance(
        fit.cov_coloured, fit.cov_cr + fit.model_error.level * fit.cov_process))[n0:])
    imu = fit.error_sigmas("imu_noise")
    lag_level = fit.model_error.lag1_at_level(fit.rms**2 * fit.n_channel)
    return {
        "maneuvers": names, "iterations": fit.iterations, "converged": fit.converged,
        "filter_s": t1 - t0, "fit_s": fit.seconds, "mean_V": V,
        "model_error_level": fit.model_error.level,
        "model_error_significance": fit.model_error.significance,
        "residual_lag1_at_level": dict(zip(("h", "V", "alpha", "beta", "theta", "phi"),
                                           lag_level.tolist(), strict=True)),
        "residual_rms": dict(zip(("h", "V", "alpha", "beta", "theta", "phi"),
                                 fit.rms.tolist(), strict=True)),
        "residual_lag1": dict(zip(("h", "V", "alpha", "beta", "theta", "phi"),
                                  fit.lag1.tolist(), strict=True)),
        "errors": {n: {"estimate": float(fit.errors[i]), "sigma": float(sig[i]),
                       "sigma_cramer_rao": float(cr[i]), "sigma_coloured_raw": float(raw[i]),
                       "sigma_without_process": float(plain[i]),
                       "sigma_process_noise": float(proc[i]),
                       "sigma_without_imu_noise": float(no_imu[i]),
                       "sigma_imu_noise": float(imu[i]),
                       "filter": float(filt[i]),
                       "filter_sigma": float(filt_sigma[i])}
                   for i, n in enumerate(ERROR_NAMES) if i in set(fit.free.tolist())},
        "x0": {fit.names[k]: [float(fit.theta[k]), float(fit.sigma[k])]
               for k in range(6 * len(segs))},
    }


def compare(prod: dict[str, Any], ref: dict[str, Any], to_h_alpha: bool) -> list[dict[str, Any]]:
    """Rows: error, unit, product and reference estimate and sigma, difference / combined
    sigma, filter sigma / product sigma."""
    rows = []
    for n, e in prod["errors"].items():
        key = "h_alpha" if (n == "static_alpha" and to_h_alpha) else n
        r = ref["parameters"].get(key)
        if r is None:
            continue
        k = prod["mean_V"] ** 2 / (2.0 * G_STATIC) if key == "h_alpha" else 1.0
        est, sig, plain = e["estimate"] * k, e["sigma"] * k, e["sigma_without_process"] * k
        no_imu = e["sigma_without_imu_noise"] * k
        comb = float(np.hypot(plain, r["sigma_coloured"]))
        rows.append({"error": key, "unit": r["unit"], "product": est, "product_sigma": sig,
                     "product_sigma_without_process": plain,
                     "product_sigma_without_imu_noise": no_imu,
                     "reference": r["estimate"], "reference_sigma": r["sigma_coloured"],
                     "difference_over_combined_sigma": (est - r["estimate"]) / comb,
                     "filter_over_product_sigma": e["filter_sigma"] / e["sigma"]})
    return rows


def table(title: str, rows: list[dict[str, Any]]) -> str:
    out = [f"\n{title}", "| error | unit | product | σ | σ without the IMU share | "
           "σ without the shares | reference | σ | Δ/σ_comb | σ filter/OEM |",
           "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        f, u = DISPLAY[r["unit"]]
        out.append(f"| {r['error']} | {u} | {r['product'] * f:.4g} | {r['product_sigma'] * f:.3g}"
                   f" | {r['product_sigma_without_imu_noise'] * f:.3g}"
                   f" | {r['product_sigma_without_process'] * f:.3g}"
                   f" | {r['reference'] * f:.4g} | {r['reference_sigma'] * f:.3g}"
                   f" | {r['difference_over_combined_sigma']:+.2f}"
                   f" | {r['filter_over_product_sigma']:.2f} |")
    return "\n".join(out)


def summary(result: dict[str, Any]) -> str:
    """docs/results/oem.md's table: per set and comparison, over the errors but bias_h."""
    out = ["| maneuvers | product | reference | k, z | max \\|Δ\\|/σ (error) | "
           "median \\|Δ\\|/σ | σ without the shares / σ reference | σ / σ without the shares: "
           "median (range) | σ / σ without the IMU share: median (range) | iterations | "
           "σ filter / σ OEM, median (range) |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for sname, entry in result["sets"].items():
        for label, x in entry.items():
            rows = [r for r in x["rows"] if r["error"] != "bias_h"]
            d = np.abs([r["difference_over_combined_sigma"] for r in rows])
            ratio = [r["product_sigma_without_process"] / r["reference_sigma"] for r in rows]
            share = [r["product_sigma"] / r["product_sigma_without_process"] for r in rows]
            by_imu = [r["product_sigma"] / r["product_sigma_without_imu_noise"] for r in rows]
            filt = [r["filter_over_product_sigma"] for r in rows]
            p = x["product"]
            out.append(
                f"| {sname} | {label.replace('_', ' ')} | {x['reference_variant']} | "
                f"{p['model_error_level']:.3g}, {p['model_error_significance']:.0f} | "
                f"{d.max():.2f} ({rows[int(d.argmax())]['error']}) | {np.median(d):.3f} | "
                f"{min(ratio):.3f}-{max(ratio):.3f} | {np.median(share):.2f} "
                f"({min(share):.2f}-{max(share):.2f}) | {np.median(by_imu):.2f} "
                f"({min(by_imu):.2f}-{max(by_imu):.2f}) | {p['iterations']} | "
                f"{np.median(filt):.2f} ({min(filt):.2f}-{max(filt):.1f}) |")
    return "\n".join(out)


def main() -> int:
    ref = json.loads(REFERENCE.read_text())
    result: dict[str, Any] = {"reference": str(REFERENCE.relative_to(ROOT)), "sets": {}}
    with tempfile.TemporaryDirectory() as tmp:
        bags = {}
        for name, f in FILES.items():
            bags[name] = Path(tmp) / name
            import_file(DATA / f, ROOT / "config" / "import" / "attas.yaml", bags[name])
        for sname, names in SETS.items():
            entry = {}
            for label, extra, variant in (
                    ("static_alpha_held", ["estimate.static_alpha:=false"], "full"),
                    ("as_shipped", [], "full_h_alpha")):
                prod = run(bags, names, extra)
                refrun = next(r for r in ref["runs"]
                              if r["variant"] == variant and r["maneuver_set"] == sname)
                rows = compare(prod, refrun, variant == "full_h_alpha")
                entry[label] = {"reference_variant": variant, "product": prod, "rows": rows}
                print(table(f"{sname}: product ({label}) vs reference {variant}; "
                            f"{prod['iterations']} iterations, converged {prod['converged']}, "
                            f"fit {prod['fit_s']:.2f} s", rows))
                d = np.abs([r["difference_over_combined_sigma"] for r in rows])
                entry[label]["max_abs_difference_over_combined_sigma"] = float(d.max())
            result["sets"][sname] = entry
    print("\n" + summary(result))
    RESULTS.write_text(json.dumps(result, indent=1) + "\n")
    print(f"\nwrote {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
