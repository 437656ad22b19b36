"""``replay BAG --method smoother``: the filter pass unchanged, estimates.csv the smoothed
rows (closer to the truth, the last row the filter's), two maneuvers linked through their
instrument errors; and a small seeded Monte Carlo of the smoother's consistency."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from flight_state_estimator.core import stats
from flight_state_estimator.core.names import AUG_NAMES, ERROR_NAMES, N_STATE, STATE_NAMES
from flight_state_estimator.params import schema as pr
from flight_state_estimator.replay import cli as replay_cli
from flight_state_estimator.replay.sinks import CSV_COLUMNS
from flight_state_estimator.sim import analysis as an
from flight_state_estimator.sim import sensors as sim
from flight_state_estimator.sim.smoothed import run_smoother

CONSTANT = [n for n in ERROR_NAMES if n != "bias_h"]
"""The errors without a random walk by default (bias_h walks: altitude_scale_sigma)."""


@pytest.fixture(scope="module")
def runs(sim_bag, tmp_path_factory):
    base = tmp_path_factory.mktemp("smoother")
    out = {}
    for method in ("filter", "smoother"):
        d = base / method
        rc = replay_cli.main([str(sim_bag), "--out", str(d), "--method", method, "--quiet",
                              "-p", "publish_rate:=20.0"] + (["--no-report"] if method ==
                                                             "filter" else []))
        assert rc == 0
        out[method] = (d, json.loads((d / "summary.json").read_text()))
    return out


def _table(path):
    return np.loadtxt(path, delimiter=",", skiprows=1)


def test_smoother_writes_every_output(runs):
    d, s = runs["smoother"]
    for name in ("estimates.csv", "filter_estimates.csv", "summary.json", "report.html",
                 "estimates"):
        assert (d / name).exists(), name
    assert "report_error" not in s and "smoothed" in (d / "report.html").read_text()
    assert s["method"] == "smoother" and s["outputs"]["filter_csv"] == "filter_estimates.csv"
    sm = s["smoother"]
    assert sm["rows"] == s["estimates"] and sm["fallbacks"] == 0 and sm["links"] == 0
    assert sm["storage"] == "float32" and sm["memory_mb"] > 0 and sm["backward_s"] > 0
    fr = s["filter_result"]
    assert set(fr["final"]) == set(AUG_NAMES) and "verdict" in fr
    # the smoothed at the last sample is the filter's
    assert s["final"] == fr["final"]
    np.testing.assert_allclose([s["sigma"][n] for n in AUG_NAMES],
                               [fr["sigma"][n] for n in AUG_NAMES], rtol=1e-12, atol=0)
    # the filter pass's verdict and accounting
    _, f = runs["filter"]
    assert s["verdict"] == f["verdict"] and s["accounting"] == f["accounting"]
    # the output bag: the same ticks as the filter's
    assert s["output_bag"]["messages_per_topic"] == f["output_bag"]["messages_per_topic"]


def test_filter_pass_unchanged_and_same_rows(runs):
    (fd, _), (sd, _) = runs["filter"], runs["smoother"]
    assert (sd / "filter_estimates.csv").read_bytes() == (fd / "estimates.csv").read_bytes()
    head = (sd / "estimates.csv").read_text().splitlines()[0].split(",")
    assert tuple(head) == CSV_COLUMNS
    a, b = _table(sd / "estimates.csv"), _table(fd / "estimates.csv")
    assert a.shape == b.shape
    np.testing.assert_array_equal(a[:, 0], b[:, 0])
    np.testing.assert_allclose(a[-1], b[-1], rtol=1e-6, atol=1e-9)  # %.9g rows
    assert np.abs(a[0] - b[0]).max() > 1e-3  # the first row is not the filter's


def test_smoothed_motion_states_closer_to_truth(runs, sim_bag):
    """Against truth.csv (beside the bag): the smoothed RMSE of every motion state but h
    (h and bias_h are one unknown together) below the filter's; the errors constant."""
    (fd, _), (sd, _) = runs["filter"], runs["smoother"]
    with open(sim_bag / "truth.csv") as fh:
        names = next(csv.reader(fh))
    truth = np.loadtxt(sim_bag / "truth.csv", delimiter=",", skiprows=1)
    col = {n: i for i, n in enumerate(CSV_COLUMNS)}
    rmse, zrms = {}, {}
    for name, d in (("filter", fd), ("smoother", sd)):
        e = _table(d / "estimates.csv")
        t = e[:, 0] - e[0, 0]
        err = {s: e[:, col[s]] - np.interp(t, truth[:, 0], truth[:, names.index(s)])
               for s in STATE_NAMES}
        rmse[name] = {s: float(np.sqrt(np.mean(v ** 2))) for s, v in err.items()}
        zrms[name] = {s: float(np.sqrt(np.mean((v / e[:, col["sigma_" + s]]) ** 2)))
                      for s, v in err.items()}
    for s in ("v", "w", "theta", "phi"):
        assert rmse["smoother"][s] < rmse["filter"][s], (s, rmse)
    # u: on a 10 s flight the smoothed u error is the final bias_V's error, one constant
    # over the flight (about 1 sigma here), so its RMSE need not beat the causal one's on
    # one flight (eval/smoother_study.py: 0.36 of it over 10 flights); it must be covered
    assert zrms["smoother"]["u"] < 2.0, zrms
    e = _table(sd / "estimates.csv")
    for n in CONSTANT:  # constant errors: the smoothed ones are the final ones throughout
        c = col[n]
        sig = e[-1, col["sigma_" + n]]
        assert np.abs(e[:, c] - e[-1, c]).max() <= 1e-3 * sig + 1e-9, n


def test_two_maneuvers_linked_through_the_errors(sim_bag, tmp_path):
    """Two bags: the restart between them is linked, so the first maneuver's smoothed
    errors are the final ones (the second maneuver's data included), not its own."""
    from replay_util import replay_two_maneuvers
    out, s = replay_two_maneuvers(sim_bag, tmp_path, "smoother")
    assert s["smoother"]["links"] == 1 and s["smoother"]["cuts"] == 0
    e = _table(out / "estimates.csv")
    f = _table(out / "filter_estimates.csv")
    assert e.shape == f.shape
    col = {n: i for i, n in enumerate(CSV_COLUMNS)}
    first_end = int(np.flatnonzero(np.diff(e[:, 0]) < 0)[0])  # the last row of maneuver 1
    moved = 0
    for n in CONSTANT:
        c, sig = col[n], e[-1, col["sigma_" + n]]
        assert abs(e[first_end, c] - e[-1, c]) <= 1e-3 * sig + 1e-9, n
        moved += abs(f[first_end, c] - f[-1, c]) > 1e-3 * sig
    assert moved > 0  # the filter's errors did move in maneuver 2: the link did something


def test_monte_carlo_consistency_small():
    """3 seeded 20 s flights where the model holds: the smoothed motion-state ANEES inside
    the 95 % band of 3 flights, below the filter's RMSE (u, v, w, theta, phi)."""
    prm = pr.defaults()
    nees, sq_f, sq_s = [], [], []
    for seed in range(3):
        cfg = an.sim_config(prm, seed, 20.0, noise="matched", errors="prior")
        cfg.disturbance = {s: float(prm[f"process_noise.{s}"]) for s in STATE_NAMES}
        cfg.disturbance_feedback = False
        cfg.altitude_walk = float(prm["altitude_scale_sigma"])
        f, s, info = run_smoother(sim.simulate_flight(cfg), prm, 0.5)
        assert info["fallbacks"] == 0
        nees.append(stats.nees(s.err[:, :N_STATE], s.P[:, :N_STATE, :N_STATE]))
        sq_f.append(f.err[:, :N_STATE] ** 2)
        sq_s.append(s.err[:, :N_STATE] ** 2)
        np.testing.assert_array_equal(s.z[-1], f.z[-1])
    k = min(len(x) for x in nees)
    anees = float(np.mean([x[:k] for x in nees]) / N_STATE)
    lo, hi = stats.anees_band(N_STATE, 3)
    assert lo <= anees <= hi, (anees, lo, hi)
    rf = np.sqrt(np.mean(np.concatenate(sq_f), axis=0))
    rs = np.sqrt(np.mean(np.concatenate(sq_s), axis=0))
    assert (rs[:5] < rf[:5]).all(), (rs, rf)


def test_rows_at_csv_rate_are_the_full_records(runs, sim_bag, tmp_path):
    """With csv_rate the smoother keeps only the rows the outputs take (the others folded
    in): fewer kernels, the same smoothed values at those rows as the every-row record."""
    out = tmp_path / "r50"
    rc = replay_cli.main([str(sim_bag), "--out", str(out), "--method", "smoother", "--quiet",
                          "--no-report", "-p", "publish_rate:=20.0", "-p", "csv_rate:=50.0"])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    full_dir, full_s = runs["smoother"]
    assert s["smoother"]["rows"] < 0.5 * full_s["smoother"]["rows"]
    assert s["smoother"]["memory_mb"] < 0.5 * full_s["smoother"]["memory_mb"]
    part, full = _table(out / "estimates.csv"), _table(full_dir / "estimates.csv")
    filt = _table(out / "filter_estimates.csv")
    np.testing.assert_array_equal(part[:, 0], filt[:, 0])  # the filter's csv_rate rows
    idx = np.searchsorted(full[:, 0], part[:, 0])
    np.testing.assert_array_equal(full[idx, 0], part[:, 0])
    scale = np.maximum(np.abs(full).max(axis=0), 1e-12)
    assert (np.abs(part - full[idx]) / scale).max() < 1e-5
    assert s["final"] == full_s["final"]


def test_force_replaces_the_filter_rows(sim_bag, tmp_path):
    """--force over a previous smoother output: filter_estimates.csv is the new run's (it
    is one of a replay's files), and a filter replay over it leaves no stale one."""
    out = tmp_path / "o"
    args = [str(sim_bag), "--out", str(out), "--quiet", "--no-report", "--no-bag", "--force"]
    assert replay_cli.main([*args, "--method", "smoother", "-p", "process_noise.u:=0.3"]) == 0
    first = (out / "filter_estimates.csv").read_bytes()
    assert replay_cli.main([*args, "--method", "smoother"]) == 0
    second = (out / "filter_estimates.csv").read_bytes()
    assert second != first
    assert replay_cli.main(args) == 0
    assert not (out / "filter_estimates.csv").exists()


def test_reset_cuts_and_gap_links(sim_bag, tmp_path):
    """A time jump back resets the estimate (errors from their prior again): the record is
    cut, the row before it keeps the filter's value. An IMU gap restarts the motion
    states with the errors carried on: linked. The rows are the filter's in both."""
    from replay_util import rewrite

    def jump(a):  # every source's stamps go back 3 s at 7.5 s
        t_jump = a["imu"]["stamp_ns"][1500]
        for d in a.values():
            d["stamp_ns"][d["stamp_ns"] >= t_jump] -= 3_000_000_000

    def gap(a):  # no IMU for 0.6 s at 5 s
        imu = a["imu"]
        t = (imu["stamp_ns"] - imu["stamp_ns"][0]) * 1e-9
        keep = (t < 5.0) | (t >= 5.6)
        for k in imu:
            imu[k] = imu[k][keep]

    for name, edit, links, cuts in (("jump", jump, 0, 1), ("gap", gap, 1, 0)):
        bag = rewrite(sim_bag, tmp_path / name, edit)
        out = tmp_path / f"{name}_out"
        assert replay_cli.main([str(bag), "--out", str(out), "--method", "smoother",
                                "--quiet", "--no-report", "--no-bag"]) == 0
        s = json.loads((out / "summary.json").read_text())
        assert (s["smoother"]["links"], s["smoother"]["cuts"]) == (links, cuts), name
        e, f = _table(out / "estimates.csv"), _table(out / "filter_estimates.csv")
        np.testing.assert_array_equal(e[:, 0], f[:, 0])
        if name == "jump":
            k = int(np.argmax(e[:, 0]))  # the last row before it (the latest stamp)
            np.testing.assert_allclose(e[k], f[k], rtol=1e-6, atol=1e-9)
            assert np.abs(e[100] - f[100]).max() > 1e-4  # smoothed before that
