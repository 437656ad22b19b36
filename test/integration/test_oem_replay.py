"""``flight-state-estimator replay BAG --out DIR --method oem``: every output written from
the output-error fit; an unknown method refused with one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flight_state_estimator.core.names import AUG_NAMES, ERROR_NAMES, STATE_NAMES
from flight_state_estimator.replay import cli as replay_cli
from flight_state_estimator.replay.sinks import CSV_COLUMNS
from flight_state_estimator.ros import bagio


@pytest.fixture(scope="module")
def oem_run(sim_bag, tmp_path_factory):
    out = tmp_path_factory.mktemp("oem") / "out"
    rc = replay_cli.main([str(sim_bag), "--out", str(out), "--method", "oem", "--quiet",
                          "-p", "publish_rate:=20.0"])
    assert rc == 0
    return out, json.loads((out / "summary.json").read_text())


def test_oem_writes_every_output(oem_run):
    out, s = oem_run
    for name in ("estimates.csv", "filter_estimates.csv", "summary.json", "report.html",
                 "oem_outputs.png", "oem_residuals.png", "oem_autocorr.png", "estimates"):
        assert (out / name).exists(), name
    assert "report_error" not in s
    assert s["method"] == "oem" and s["outputs"]["csv"] == "estimates.csv"
    assert s["outputs"]["filter_csv"] == "filter_estimates.csv"
    for key in ("final", "sigma", "sigma_cramer_rao", "filter_result", "verdict", "oem"):
        assert key in s, key
    assert set(s["final"]) == set(AUG_NAMES) == set(s["sigma_cramer_rao"])
    o = s["oem"]
    assert o["converged"] and o["iterations"] >= 1
    assert set(o["residuals"]) == {"h", "V", "alpha", "beta", "theta", "phi"}
    for r in o["residuals"].values():
        assert r["n"] > 0 and r["rms"] > 0 and abs(r["lag1_autocorrelation"]) < 1
    assert set(o["R"]) == set(o["residuals"])
    assert len(o["segments"]) == 1 and set(o["coloured_over_cramer_rao"]) == set(ERROR_NAMES)
    assert o["model_error_level"] >= 0.0 and o["model_error_significance"] is not None
    assert set(o["error_sigma_process_noise"]) == set(o["error_sigma_imu_noise"])
    if o["model_error_level"] == 0.0:  # no share: nothing added to sigma
        assert not any(o["error_sigma_process_noise"].values())
    for r in o["residuals"].values():
        assert "lag1_at_model_error_level" in r
    assert s["verdict"]["status"] in ("ok", "suspect", "failed")
    fr = s["filter_result"]
    assert fr["filter"] == "ekf" and set(fr["final"]) == set(AUG_NAMES)
    assert "verdict" in fr and fr["final"] != s["final"]
    assert s["timing"]["oem_fit_s"] > 0.0
    assert "truth" in s and set(s["error_sigma"]) == set(s["truth"])


def test_estimates_csv_is_the_fit(oem_run):
    """Every IMU sample from the filter's first estimate on, the fitted errors in every row,
    the last row the summary's final state; the filter's own rows beside it."""
    out, s = oem_run
    head = (out / "estimates.csv").read_text().splitlines()[0].split(",")
    assert tuple(head) == CSV_COLUMNS
    data = np.loadtxt(out / "estimates.csv", delimiter=",", skiprows=1)
    filt = np.loadtxt(out / "filter_estimates.csv", delimiter=",", skiprows=1)
    assert data.shape[0] == s["estimates"] == s["oem"]["segments"][0]["imu_samples"]
    col = {n: i for i, n in enumerate(CSV_COLUMNS)}
    for n in ERROR_NAMES:
        assert np.allclose(data[:, col[n]], s["final"][n], rtol=1e-6, atol=1e-12), n
        assert np.allclose(data[:, col["sigma_" + n]], s["sigma"][n], rtol=1e-5, atol=1e-12), n
    for n in STATE_NAMES:
        assert data[-1, col[n]] == pytest.approx(s["final"][n], rel=1e-6, abs=1e-9)
        assert np.all(data[:, col["sigma_" + n]] > 0.0)
    assert data[0, 0] == pytest.approx(filt[0, 0], abs=1e-6)
    assert not np.allclose(data[:, col["u"]], filt[:, col["u"]])


def test_output_bag_from_the_fit(oem_run):
    out, s = oem_run
    counts: dict[str, int] = {}
    for topic, _typ, _ts, _msg in bagio.iter_messages(out / "estimates"):
        counts[topic] = counts.get(topic, 0) + 1
    n = s["output_bag"]["messages_per_topic"]
    assert n > 0 and counts == {"/state": n, "/imu/corrected": n, "/instrument_errors": n,
                                "/air_velocity": n}
    assert abs(n - 20.0 * s["duration_s"]) <= 2


def test_report_has_the_fit(oem_run):
    out, _ = oem_run
    text = (out / "report.html").read_text()
    for part in ("Output-error fit", "Verdict", "Cramér-Rao", "lag-1 autocorrelation",
                 "oem_autocorr.png", "oem_residuals.png", "Model-error level",
                 "σ process noise", "lag-1 at the model-error level"):
        assert part in text, part


def test_filter_method_says_so(sim_bag, tmp_path):
    rc = replay_cli.main([str(sim_bag), "--out", str(tmp_path / "f"), "--no-report",
                          "--no-bag", "--quiet"])
    assert rc == 0
    s = json.loads((tmp_path / "f" / "summary.json").read_text())
    assert s["method"] == "filter" and "oem" not in s


def test_unknown_method_is_refused_with_one_line(sim_bag, tmp_path, capsys):
    out = tmp_path / "x"
    rc = replay_cli.main([str(sim_bag), "--out", str(out), "--method", "particle"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert "unknown method 'particle'" in err[0] and "filter, oem, smoother" in err[0]
    assert "Traceback" not in err[0] and not out.exists()


def test_two_bags_are_two_segments_of_one_fit(sim_bag, tmp_path):
    """Several bags are several maneuvers: one set of errors, each bag its own segment and
    initial state (named after the bag), the rows of both in estimates.csv."""
    from replay_util import replay_two_maneuvers
    out, s = replay_two_maneuvers(sim_bag, tmp_path, "oem")
    segs = s["oem"]["segments"]
    assert [g["name"] for g in segs] == [sim_bag.name, "short"]
    assert s["estimates"] == sum(g["imu_samples"] for g in segs)
    assert s["oem"]["parameters"] == 12 + len(s["oem"]["estimated_errors"])
    assert any("maneuvers analysed together" in r for r in s["verdict"]["reasons"])
