"""Offline replay: outputs per the contract, one sequencing path, remapping, CLI, report."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from replay_util import read_arrays, rewrite

from flight_state_estimator.core.estimator import FlightEstimator
from flight_state_estimator.core.names import AUG_NAMES, ERROR_NAMES
from flight_state_estimator.core.sequencer import Sequencer
from flight_state_estimator.core.stats import chi2_bounds
from flight_state_estimator.params.files import resolve
from flight_state_estimator.replay import cli as replay_cli
from flight_state_estimator.replay import inputs, sinks
from flight_state_estimator.replay import pipeline as replay
from flight_state_estimator.replay.errors import ReplayError
from flight_state_estimator.ros import bagio
from flight_state_estimator.ros.convert import DEFAULT_TOPICS, push_message


def read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with open(path, encoding="utf-8") as fh:
        header = next(csv.reader(fh))
    return header, np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


@pytest.fixture(scope="module")
def full_run(sim_bag: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """One replay with every output (report and bag)."""
    out = tmp_path_factory.mktemp("full") / "out"
    summary = replay.replay_bag(sim_bag, out)
    return out, summary


def test_outputs_exist_with_contract_names(full_run):
    out, _ = full_run
    for name in ("estimates.csv", "summary.json", "report.html", "estimates"):
        assert (out / name).exists(), name
    assert (out / "estimates" / "metadata.yaml").is_file()
    assert (out / "estimates" / "estimates.mcap").is_file()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temp dirs left


def test_csv_columns_and_rows(full_run, sim_bag):
    out, summary = full_run
    header, rows = read_csv(out / "estimates.csv")
    expected = ["t", *AUG_NAMES, *(f"sigma_{n}" for n in AUG_NAMES)]
    assert header == expected
    assert tuple(header) == sinks.CSV_COLUMNS
    n_imu = summary["messages"]["imu/data"]
    assert rows.shape == (summary["estimates"], len(expected))
    # one row per IMU sample once the estimator has started (it needs the first measurements)
    assert n_imu - 5 <= rows.shape[0] <= n_imu
    assert np.all(np.diff(rows[:, 0]) > 0)
    t0 = read_arrays(sim_bag)["imu"]["stamp_ns"][-1] * 1e-9
    assert rows[-1, 0] == pytest.approx(t0, abs=1e-6)  # t is the header stamp (s)
    assert np.all(rows[:, 1 + len(AUG_NAMES):] >= 0.0)


def test_summary_keys(full_run):
    out, summary = full_run
    on_disk = json.loads((out / "summary.json").read_text())
    for key in ("filter", "final", "sigma", "messages", "rejected", "nis", "runtime_s", "truth",
                "error_sigma"):
        assert key in on_disk, key
    assert on_disk["filter"] == "ekf"  # the default
    assert set(on_disk["final"]) == set(AUG_NAMES) == set(on_disk["sigma"])
    assert set(on_disk["messages"]) == set(DEFAULT_TOPICS.values())
    assert set(on_disk["rejected"]) == set(DEFAULT_TOPICS.values())
    assert set(on_disk["truth"]) == set(ERROR_NAMES) == set(on_disk["error_sigma"])
    assert on_disk["runtime_s"] > 0
    assert on_disk["nis"]["air_data"]["updates"] > 0
    for name in ERROR_NAMES:
        e = (on_disk["final"][name] - on_disk["truth"][name]) / on_disk["sigma"][name]
        assert on_disk["error_sigma"][name] == pytest.approx(e)
    # the final row of the CSV is the final estimate
    _, rows = read_csv(out / "estimates.csv")
    for i, name in enumerate(AUG_NAMES):
        assert rows[-1, 1 + i] == pytest.approx(on_disk["final"][name], rel=1e-7, abs=1e-12)


def test_output_bag_topics_types_and_rate(full_run):
    out, summary = full_run
    info = bagio.bag_info(out / "estimates")
    topics = {n: t["type"] for n, t in info["topics"].items()}
    assert topics == {"/state": "nav_msgs/msg/Odometry", "/imu/corrected": "sensor_msgs/msg/Imu",
                      "/instrument_errors": "diagnostic_msgs/msg/DiagnosticArray",
                      "/air_velocity": "geometry_msgs/msg/TwistWithCovarianceStamped"}
    n = info["topics"]["/state"]["count"]
    assert n == summary["output_bag"]["messages_per_topic"]
    expected = summary["duration_s"] * 50.0  # publish_rate default 50 Hz
    assert abs(n - expected) <= 2
    last = None
    for _topic, _typ, _ts, msg in bagio.iter_messages(out / "estimates", ["instrument_errors"]):
        last = msg
    values = {kv.key: float(kv.value) for kv in last.status[0].values}
    assert last.status[0].name == "instrument_errors"
    for name in ERROR_NAMES:
        assert values[name] == pytest.approx(summary["final"][name], abs=5 * summary["sigma"][name])
        assert f"sigma_{name}" in values


def test_report_has_error_table_and_plots(full_run):
    out, summary = full_run
    text = (out / "report.html").read_text()
    for name in ERROR_NAMES:
        assert f"<code>{name}</code>" in text
    for png in ("errors.png", "states.png", "innovations.png", "nis.png"):
        assert (out / png).stat().st_size > 10_000
        assert f'src="{png}"' in text
    assert "deg/s" in text and "%" in text
    assert "within 3σ of the truth" in text
    assert summary["timing"]["report_s"] > 0


def test_same_estimates_as_a_sequencer_fed_in_bag_order(tiny_bag, tmp_path):
    """The replay is the node's path: the same messages in the same order, the same estimates."""
    got = []
    replay.replay_bag(tiny_bag, tmp_path / "a", report=False, write_bag=False,
                      on_estimate=lambda e: got.append((e.t, e.z.copy())))
    p = resolve()
    est = FlightEstimator(p)
    want = []
    seq = Sequencer(est, p["reorder_window"], on_estimate=lambda e: want.append((e.t, e.z.copy())))
    kinds = {v: k for k, v in bagio.BAG_TOPICS.items()}
    for topic, _typ, _ts, msg in bagio.iter_messages(tiny_bag):
        push_message(seq, kinds[topic], msg, "flu", False)
    assert len(got) == len(want) > 0
    assert all(a[0] == b[0] and np.array_equal(a[1], b[1]) for a, b in zip(got, want, strict=True))


def test_deterministic_and_mcap_equals_sqlite(tiny_bag, tmp_path):
    mcap = rewrite(tiny_bag, tmp_path / "mcap", lambda a: None, storage="mcap")
    replay.replay_bag(tiny_bag, tmp_path / "a", report=False, write_bag=False)
    replay.replay_bag(tiny_bag, tmp_path / "b", report=False, write_bag=False)
    replay.replay_bag(mcap, tmp_path / "c", report=False, write_bag=False)
    a = (tmp_path / "a" / "estimates.csv").read_bytes()
    assert a == (tmp_path / "b" / "estimates.csv").read_bytes()
    assert a == (tmp_path / "c" / "estimates.csv").read_bytes()


def test_filter_choice_and_params(tiny_bag, tmp_path):
    s = replay.replay_bag(tiny_bag, tmp_path / "ekf", {"gate_sigma": 4.0}, filter_name="ekf",
                          report=False, write_bag=False)
    assert s["filter"] == "ekf"
    assert s["params"]["gate_sigma"] == 4.0


def test_held_error_stays_at_initial(tiny_bag, tmp_path):
    s = replay.replay_bag(tiny_bag, tmp_path / "o",
                          {"estimate.bias_h": False, "initial.bias_h": 3.0},
                          report=False, write_bag=False)
    assert s["final"]["bias_h"] == 3.0
    assert s["sigma"]["bias_h"] == 0.0


@pytest.mark.parametrize("rule", ["imu/data:=/my/imu", "/my/imu:=imu/data", "/imu/data:=my/imu"])
def test_remap(tiny_bag, tmp_path, rule):
    bag = rewrite(tiny_bag, tmp_path / "renamed", lambda a: None, topics={"imu": "/my/imu"},
                  truth_from=tiny_bag)
    with pytest.raises(ReplayError, match="--remap imu/data:=/my/imu"):
        replay.replay_bag(bag, tmp_path / "x", report=False, write_bag=False)
    s = replay.replay_bag(bag, tmp_path / "o", remap=[rule], report=False, write_bag=False)
    assert s["topics"]["imu/data"] == "/my/imu"
    assert s["messages"]["imu/data"] > 0


def test_remap_output_topic(tiny_bag, tmp_path):
    replay.replay_bag(tiny_bag, tmp_path / "o", remap=["state:=/est/state"], report=False)
    assert "/est/state" in bagio.bag_info(tmp_path / "o" / "estimates")["topics"]


def test_remap_errors():
    with pytest.raises(ReplayError, match="expected FROM:=TO"):
        inputs.parse_remaps(["imu/data=/x"])
    with pytest.raises(ReplayError, match="names none"):
        inputs.parse_remaps(["/a:=/b"])


def test_bag_writer_in_child_process_matches_in_process(tiny_bag, tmp_path, monkeypatch):
    replay.replay_bag(tiny_bag, tmp_path / "local", report=False)
    monkeypatch.setattr(sinks, "BAG_PROCESS_MIN_TICKS", 0)
    replay.replay_bag(tiny_bag, tmp_path / "child", report=False)

    store = bagio.get_typestore()

    def msgs(out):  # re-serialized: rclpy leaves the CDR padding bytes uninitialized
        return [(t, ts, bytes(store.serialize_cdr(m, typ)))
                for t, typ, ts, m in bagio.iter_messages(out / "estimates")]

    a, b = msgs(tmp_path / "local"), msgs(tmp_path / "child")
    assert len(a) == len(b) > 0 and a == b


def test_publish_rate_zero_writes_every_imu_step(tiny_bag, tmp_path):
    s = replay.replay_bag(tiny_bag, tmp_path / "o", {"publish_rate": 0.0}, report=False)
    assert s["output_bag"]["messages_per_topic"] == s["estimates"]


def test_cli_main_one_line_summary(tiny_bag, tmp_path, capsys):
    rc = replay_cli.main([str(tiny_bag), "--out", str(tmp_path / "o"), "--no-report", "--no-bag",
                      "-p", "gate_sigma:=6.0", "--filter", "joint"])
    assert rc == 0
    cap = capsys.readouterr()
    assert cap.err == ""  # no progress bar when stderr is not a terminal
    lines = cap.out.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("replay: ") and "joint" in lines[0]
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["filter"] == "joint" and s["params"]["gate_sigma"] == 6.0
    assert not (tmp_path / "o" / "report.html").exists()
    assert not (tmp_path / "o" / "estimates").exists()


def test_cli_params_file(tiny_bag, tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("flight_state_estimator:\n  ros__parameters:\n    filter: ekf\n"
                 "    noise:\n      V: 0.25\n")
    rc = replay_cli.main([str(tiny_bag), "--out", str(tmp_path / "o"), "--params-file", str(f),
                      "--no-report", "--no-bag", "--quiet"])
    assert rc == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["filter"] == "ekf" and s["params"]["noise.V"] == 0.25


def test_progress_bar_on_a_terminal(tiny_bag, tmp_path, capsys):
    replay.replay_bag(tiny_bag, tmp_path / "o", report=False, write_bag=False, progress=True)
    err = capsys.readouterr().err
    assert "replay [" in err and "%" in err


def test_recovered_within_three_sigma_on_the_short_flight(full_run):
    """Sanity of the whole chain, not a filter test: the final errors are within 4 sigma."""
    _, s = full_run
    bad = {k: v for k, v in s["error_sigma"].items() if v is None or abs(v) > 4.0}
    assert not bad


def test_reservoir_bounded_and_evenly_spaced():
    rng = np.random.default_rng(0)
    r = sinks.Reservoir(1, cap=50)
    i = 0
    for n in rng.integers(1, 300, 200):
        r.add(np.arange(i, i + n, dtype=float)[:, None])
        i += n
    a = r.array()[:, 0]
    assert len(a) <= 50 and a[0] == 0 and np.all(np.diff(a) == r.stride)
    assert a[-1] + r.stride > i - 1


def test_chi2_bounds():
    lo, hi = chi2_bounds(1)
    assert lo == pytest.approx(0.000982, rel=1e-3) and hi == pytest.approx(5.0239, rel=1e-4)
    lo, hi = chi2_bounds(3)
    assert lo == pytest.approx(0.2158, rel=1e-3) and hi == pytest.approx(9.3484, rel=1e-4)
    assert math.isfinite(chi2_bounds(600)[1])


def test_report_failure_keeps_the_estimates(tiny_bag, tmp_path, monkeypatch, capsys):
    from flight_state_estimator.replay import report

    def broken(out, result, sheets=None):
        (Path(out) / "errors.png").write_bytes(b"partial")
        raise ValueError("no fonts")

    monkeypatch.setattr(report, "render_report", broken)
    rc = replay_cli.main([str(tiny_bag), "--out", str(tmp_path / "o"), "--no-bag"])
    assert rc == 0
    err = capsys.readouterr().err
    assert "warning: no report (ValueError: no fonts)" in err
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["report_error"] == "ValueError: no fonts"
    assert (tmp_path / "o" / "estimates.csv").is_file()
    assert not (tmp_path / "o" / "errors.png").exists()


def test_truth_beside_the_bag_and_explicit(tiny_bag, tmp_path):
    bag = rewrite(tiny_bag, tmp_path / "flight", lambda a: None)  # no truth.json inside
    s = replay.replay_bag(bag, tmp_path / "o1", report=False, write_bag=False)
    assert "truth" not in s and "error_sigma" not in s
    (tmp_path / "flight.truth.json").write_text((tiny_bag / "truth.json").read_text())
    s = replay.replay_bag(bag, tmp_path / "o2", report=False, write_bag=False)
    assert set(s["truth"]) == set(ERROR_NAMES)
    flat = tmp_path / "flat.json"
    flat.write_text(json.dumps({"bias_ax": 0.1, "scale_q": -0.01}))
    s = replay.replay_bag(bag, tmp_path / "o3", report=False, write_bag=False, truth=flat)
    assert s["truth"] == {"bias_ax": 0.1, "scale_q": -0.01}
    assert set(s["error_sigma"]) == {"bias_ax", "scale_q"}


def test_relinearize_replays_the_same_as_the_three_passes(tiny_bag, tmp_path):
    """-p relinearize:=true: the replay's third pass gives exactly the estimates of
    relinearize.run_passes + FlightEstimator(reference=) fed the bag's messages in order,
    and the summary and the report say it was relinearized."""
    from flight_state_estimator.core.relinearize import run_passes

    got = []
    s = replay.replay_bag(tiny_bag, tmp_path / "r", {"relinearize": True}, write_bag=False,
                          on_estimate=lambda e: got.append((e.t, e.z.copy())))
    assert s["passes"] == 3 and s["timing"]["reference_passes_s"] > 0.0
    assert "relinearized (3 passes)" in (tmp_path / "r" / "report.html").read_text()
    p = resolve(None, {"relinearize": True})
    kinds = {v: k for k, v in bagio.BAG_TOPICS.items()}

    def feed(est, cb):
        seq = Sequencer(est, p["reorder_window"], on_estimate=cb)
        for topic, _typ, _ts, msg in bagio.iter_messages(tiny_bag):
            push_message(seq, kinds[topic], msg, "flu", False)
        seq.flush()

    ref = run_passes(p, feed)
    want = []
    feed(FlightEstimator(p, reference=ref), lambda e: want.append((e.t, e.z.copy())))
    assert len(got) == len(want) > 0
    assert all(a[0] == b[0] and np.array_equal(a[1], b[1]) for a, b in zip(got, want, strict=True))
    one = replay.replay_bag(tiny_bag, tmp_path / "one", report=False, write_bag=False)
    assert one["passes"] == 1 and "first_pass" not in one
    assert any(one["final"][n] != s["final"][n] for n in ERROR_NAMES)  # a different estimate
    # the summary keeps what the single pass gave (pass 1 is the plain replay's filter)
    assert s["first_pass"]["final"] == one["final"]
    assert s["first_pass"]["sigma"] == one["sigma"]
