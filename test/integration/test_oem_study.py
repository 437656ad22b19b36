"""A small seeded run of the output-error Monte Carlo (sim/oem_study.py; the full one is
eval/oem_study.py, docs/results/oem.md): the exact model's sigmas at the fit's posterior
Cramer-Rao bound, its Cramer-Rao ANEES in the chi-square band and its model-error level 0,
unmodelled turbulence covered by the process-noise share (and not without it), the IMU's
noise covered by sigma with its share (and not without it), the Earth
rate absorbed by the gyro biases without ``latitude`` and not with it, and the report's
tables."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from flight_state_estimator.core.names import ERROR_NAMES
from flight_state_estimator.core.stats import anees_band
from flight_state_estimator.params.schema import defaults
from flight_state_estimator.sim import oem_study as st

SEEDS = (1000, 1001, 1002)


@pytest.fixture(scope="module")
def exact() -> dict:
    return st.run_case("exact", list(SEEDS), 20.0, defaults())


def test_exact_model_sigma_is_the_posterior_cramer_rao_bound(exact):
    """No IMU noise, no model error: the fit's sigma is its PCRB (from the true
    parameters) within 25 %, and the Cramer-Rao ANEES of the 21 errors is inside the
    99 % chi-square band of 3 flights."""
    assert exact["converged"] == exact["runs"] == len(SEEDS)
    ratio = [exact["errors"][n]["sigma_over_pcrb"] for n in exact["informed"]]
    assert len(ratio) >= 15
    assert 0.9 < np.median(ratio) < 1.1, ratio
    assert all(0.8 < r < 1.25 for r in ratio), ratio
    lo, hi = anees_band(exact["dof"], exact["runs"], 0.99)
    assert lo < exact["anees_cramer_rao"] < hi
    assert exact["anees_band_95"] == pytest.approx(list(anees_band(21, 3, 0.95)))
    io = exact["informed_over"]["rmse_over_sigma"]
    assert 0.5 < io["median"] < 1.5


def test_exact_model_has_no_model_error_level(exact):
    """Without model error the level is 0 on every flight, so the sigma is the one
    without the process-noise share, to the bit."""
    assert exact["model_error_level"]["nonzero"] == 0
    assert abs(exact["model_error_significance"]["max"]) < 4.0
    for n in exact["informed"]:
        e = exact["errors"][n]
        assert e["rmse_over_sigma"] == e["rmse_over_sigma_without_process"], n
    assert exact["anees"] == pytest.approx(exact["anees_floored_in_matrix"], rel=1e-9)


def _covered(r: dict, ratio: str, anees: str) -> bool:
    """The coverage check of a few flights: the informed errors' RMSE / bound with a
    median in 0.7-1.35 and none above 2, the ANEES inside the 99 % chi-square band."""
    vals = [r["errors"][n][ratio] for n in r["informed"]]
    lo, hi = anees_band(r["dof"], r["runs"], 0.99)
    return bool(0.7 < np.median(vals) < 1.35 and max(vals) < 2.0 and lo < r[anees] < hi)


def test_turbulence_covered_by_the_process_noise_share():
    """Six 30 s flights with unmodelled open-loop turbulence at process_noise.*: the
    level is measured near 1 on every flight and the sigma with its share covers the
    errors; the same check fails with the level forced to 0 (the sigma without the
    share, the negative control) and with the plain Cramer-Rao bound."""
    r = st.run_case("turbulence", [1000 + i for i in range(6)], 30.0, defaults())
    k = r["model_error_level"]
    assert k["nonzero"] == r["runs"] and 0.6 < k["median"] < 1.6 and k["min"] > 0.3, k
    assert _covered(r, "rmse_over_sigma", "anees"), (
        r["informed_over"]["rmse_over_sigma"], r["anees"])
    assert not _covered(r, "rmse_over_sigma_without_process", "anees_floored_in_matrix")
    assert not _covered(r, "rmse_over_cramer_rao", "anees_cramer_rao")
    assert r["informed_over"]["rmse_over_sigma_without_process"]["max"] > 2.0


@pytest.fixture(scope="module")
def imu_noise() -> dict:
    return st.run_case("imu_noise", [1000 + i for i in range(6)], 30.0, defaults())


def test_imu_noise_covered_by_sigma_with_its_share(imu_noise):
    """Six 30 s flights with the simulator's IMU noise, the estimator told it: sigma,
    which holds the IMU noise's share, covers the errors; the same check fails on the
    sigma without the share (the negative control), and the share makes most of some
    informed error's sigma."""
    r = imu_noise
    assert r["model_error_level"]["nonzero"] == 0
    assert _covered(r, "rmse_over_sigma", "anees"), (
        r["informed_over"]["rmse_over_sigma"], r["anees"])
    assert not _covered(r, "rmse_over_sigma_without_imu_noise", "anees_without_imu_noise"), (
        r["informed_over"]["rmse_over_sigma_without_imu_noise"], r["anees_without_imu_noise"])
    assert r["informed_over"]["imu_noise_over_sigma"]["max"] > 0.7


def test_earth_rate_taken_in_by_the_gyro_biases_without_latitude():
    """Two 30 s flights at 50 deg N with random headings: without ``latitude`` bias_q's
    error follows the Earth rate's body component (slope near 1) and exceeds its sigma;
    with it, it does not."""
    p = defaults()
    seeds = [1000, 1001]
    miss = st.run_case("earth_missing", seeds, 30.0, p)["errors"]["bias_q"]
    given = st.run_case("earth_given", seeds, 30.0, p)["errors"]["bias_q"]
    assert 0.7 < miss["slope_on_earth_rate"] < 1.3, miss
    assert miss["rmse_over_sigma"] > 1.5
    assert miss["rmse_less_earth_rate_over_sigma"] < 1.5
    assert given["rmse_over_sigma"] < 1.5
    assert abs(given["slope_on_earth_rate"]) < 0.5, given


def test_report_tables(exact, imu_noise, tmp_path):
    """eval/oem_study.py's report: every error a row, the markers around it, and the doc's
    section replaced between them only."""
    path = Path(__file__).resolve().parents[2] / "eval" / "oem_study.py"
    spec = importlib.util.spec_from_file_location("oem_study_eval", path)
    assert spec is not None and spec.loader is not None
    ev = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ev)
    res = {"command": "test", "seeds": [SEEDS[0], SEEDS[-1]], "runs_per_case": len(SEEDS),
           "duration_s": 20.0, "latitude_deg": st.LATITUDE, "cpu_s_per_flight": 1.0,
           "cases": {"exact": exact, "imu_noise": imu_noise}}
    text = ev.report(res)
    assert text.startswith(ev.BEGIN) and text.endswith(ev.END)
    assert "imu_noise, without the IMU share" in text and "| imu_noise |" in text
    for n in ERROR_NAMES:
        assert f"| {n} |" in text
    doc = tmp_path / "oem.md"
    doc.write_text(f"# head\n\n{ev.BEGIN}\nPLACEHOLDER\n{ev.END}\n\ntail\n")
    ev.write_doc(res, doc)
    out = doc.read_text()
    assert out.startswith("# head\n\n" + ev.BEGIN) and out.endswith(ev.END + "\n\ntail\n")
    assert "PLACEHOLDER" not in out
