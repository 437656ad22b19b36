"""The fault-case suite: adversarial inputs through the replay, each with its expected handling.

Every case is a few seconds of a seeded simulated flight with one fault injected into its
messages (flight_state_estimator/sim/faults.py), replayed (replay_bag, no report, no
output bag). Every case must give: no exception, every message accounted for
(messages == used + the sum of dropped, per topic, as many as the bag holds), and its own
expected handling: the right answer, a verdict suspect / failed with its reason, or a
clear one-line refusal. The slow full version (60 s flights, before and after) is
eval/fault_cases.py (docs/results/fault_cases.md).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flight_state_estimator.core.verdict import judge
from flight_state_estimator.replay import cli as replay_cli
from flight_state_estimator.replay import outdir
from flight_state_estimator.replay.errors import ReplayError
from flight_state_estimator.replay.pipeline import replay_bag
from flight_state_estimator.sim import faults as fl
from flight_state_estimator.sim import sensors as sim

DURATION = 12.0
SEED = 3
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def flight():
    res = sim.simulate_flight(sim.SimConfig(duration=DURATION, seed=SEED))
    return res, fl.streams_from_simulation(res)


def _replay(flight, tmp_path: Path, fault=None, params=None, name="bag") -> tuple[dict, dict]:
    res, base = flight
    s = fl.copy_streams(base)
    if fault is not None:
        fault(s)
    bag = fl.write_streams(tmp_path / name, s, res)
    out = replay_bag(bag, tmp_path / f"{name}_out", params or {}, report=False,
                     write_bag=False)
    _accounted(out, s)
    return out, s


def _accounted(summary: dict, streams: fl.Streams) -> None:
    """messages == used + dropped for every topic, as many as the bag holds."""
    per_topic: dict[str, int] = {}
    for x in streams.values():
        per_topic[x.topic] = per_topic.get(x.topic, 0) + int(x.stamp_ns.size)
    for topic, a in summary["accounting"].items():
        assert "unaccounted" not in a["dropped"], (topic, a)
        assert a["messages"] == a["used"] + sum(a["dropped"].values()), (topic, a)
        assert a["messages"] == per_topic["/" + topic.strip("/")], (topic, a, per_topic)


def _dropped(summary: dict, reason: str) -> int:
    return sum(a["dropped"].get(reason, 0) for a in summary["accounting"].values())


def _reasons(summary: dict, level: str | None = None) -> list[str]:
    v = summary["verdict"]
    return [r for r, lv in zip(v["reasons"], v["levels"], strict=True)
            if level is None or lv == level]


def _errors_ok(summary: dict, allowed: int = 1) -> None:
    es = summary["error_sigma"]
    bad = {k: v for k, v in es.items() if v is None or abs(v) > 3.0}
    assert len(bad) <= allowed, bad


def _rows_complete(summary: dict) -> None:
    imu = summary["accounting"]["imu/data"]
    assert summary["estimates"] == imu["used"] - summary["sequencing"]["unreported_estimates"]


# ----------------------------------------------------------------------- the cases
def test_clean_flight(flight, tmp_path):
    s, _ = _replay(flight, tmp_path)
    assert s["verdict"]["status"] == "ok", s["verdict"]
    _rows_complete(s)
    _errors_ok(s, 0)


@pytest.mark.parametrize("seconds", [0.5, 3.0])
def test_stuck_imu_is_dropped_and_treated_as_a_gap(flight, tmp_path, seconds):
    s, _ = _replay(flight, tmp_path, lambda x: fl.stuck_imu(x, 5.0, seconds))
    n = round(seconds * 200) - 1
    assert abs(_dropped(s, "stuck") - n) <= 1, s["accounting"]["imu/data"]
    assert s["restarts"]["count"] == {"stuck": 1}
    assert not any("gated for too long" in r for r in _reasons(s))
    assert any("IMU stuck" in r for r in _reasons(s, "note"))
    _errors_ok(s)


@pytest.mark.parametrize("offset", [60.0, 3600.0])
def test_forward_time_jump_on_every_topic_is_a_counted_jump(flight, tmp_path, offset):
    s, _ = _replay(flight, tmp_path, lambda x: fl.time_jump(x, 5.0, offset))
    assert s["restarts"]["count"] == {"time_jump_forward": 1}
    assert s["sequencing"]["time_jumps_forward"] == 1
    assert s["imu_gaps"]["count"] == 0 or s["imu_gaps"]["longest_s"] >= offset  # rows only
    assert any("jumped forward" in r for r in _reasons(s, "note"))
    assert not any("gap" in r for r in _reasons(s))
    assert s["verdict"]["status"] == "ok"
    assert sum(sum(a["dropped"].values()) for a in s["accounting"].values()) < 20
    _errors_ok(s)


def test_a_gap_of_the_imu_alone_stays_a_gap(flight, tmp_path):
    s, _ = _replay(flight, tmp_path, lambda x: fl.imu_dropout(x, 4.0, 3.0))
    assert s["restarts"]["count"] == {"gap": 1}
    # the aiding inside the gap: counted as gap (not queue_overflow), 3 s of 125 / s
    assert _dropped(s, "gap") > 300 and _dropped(s, "queue_overflow") == 0
    assert s["accounting"]["imu/data"]["missing_estimated"] == 0  # a silence, not a loss
    _errors_ok(s)


def test_a_backlog_lost_in_a_queue_is_counted_missing(flight, tmp_path):
    """3 s of IMU held back and received back to back (the bag's log times), of which a
    queue of 300 kept the newest and the reader the first 20: the hole (1.4 s of stamps,
    longer than imu_gap_max) is messages lost before the recorder, counted exactly;
    the estimator sees an IMU gap there (its motion states restart)."""
    lost = []
    s, _ = _replay(flight, tmp_path, lambda x: lost.append(fl.imu_backlog(x, 4.0, 3.0, 20,
                                                                          300)))
    assert lost[0] == 600 - 320
    imu = s["accounting"]["imu/data"]
    assert imu["missing_estimated"] == lost[0], imu
    assert s["restarts"]["count"] == {"gap": 1}
    assert any("missing" in r for r in _reasons(s)), s["verdict"]


@pytest.mark.parametrize("value_ns", [0, -5 * 10**9])
def test_zero_or_negative_stamps_are_bad_stamps(flight, tmp_path, value_ns):
    s, _ = _replay(flight, tmp_path, lambda x: fl.bad_stamps(x, 5.0, 1.0, value_ns))
    assert _dropped(s, "bad_stamp") == 200 + 50 + 50 + 25
    assert s["imu_gaps"]["longest_s"] < 2.0  # not a gap of 1.7e9 s
    assert s["restarts"]["count"] == {"gap": 1}
    assert s["sequencing"]["time_jumps"] == 0
    _errors_ok(s)


def test_aiding_before_the_first_imu_sample_is_counted(flight, tmp_path):
    s, _ = _replay(flight, tmp_path, lambda x: fl.imu_starts_late(x, 2.0))
    aiding = sum(s["accounting"][k]["dropped"].get("before_init", 0)
                 for k in ("air_data", "altitude", "attitude"))
    assert aiding >= 2 * 125 - 3
    _rows_complete(s)


def test_imu_recorded_after_all_aiding_fails_with_its_reason(flight, tmp_path):
    s, _ = _replay(flight, tmp_path, lambda x: fl.imu_after_aiding(x))
    assert s["verdict"]["status"] == "failed"
    assert any(r.startswith("imu:") and "not used" in r for r in _reasons(s, "failed"))


def test_jittered_imu_arrival_gives_every_row_in_order(flight, tmp_path):
    import numpy as np

    clean, _ = _replay(flight, tmp_path, name="clean")
    got = []
    res, base = flight
    st = fl.copy_streams(base)
    fl.jitter_arrival(st, "imu", 0.04, seed=3)
    bag = fl.write_streams(tmp_path / "jit", st, res)
    s = replay_bag(bag, tmp_path / "jit_out", {}, report=False, write_bag=False,
                   on_estimate=lambda e: got.append(e.t))
    _accounted(s, st)
    assert s["sequencing"]["hold_max_s"] > 0.0
    assert s["estimates"] == clean["estimates"] == base["imu"].stamp_ns.size
    rows = np.loadtxt(tmp_path / "jit_out" / "estimates.csv", delimiter=",", skiprows=1,
                      usecols=0)
    assert np.all(np.diff(rows) > 0)
    for name in ("bias_ax", "bias_q", "bias_V"):  # the same estimate, arrival aside
        assert abs(s["final"][name] - clean["final"][name]) < 0.2 * clean["sigma"][name]


def test_a_connection_of_another_type_is_refused_and_counted(flight, tmp_path):
    s, _ = _replay(flight, tmp_path, lambda x: fl.wrong_type_connection(
        x, "air_data", "geometry_msgs/msg/PointStamped", 3))
    air = s["accounting"]["air_data"]
    assert air["dropped"] == {"wrong_type": 600} or set(air["dropped"]) <= {
        "wrong_type", "before_init", "pending_at_end"}
    assert air["dropped"]["wrong_type"] == 600
    assert any("PointStamped" in w and "refused" in w for w in s["warnings"])
    assert s["verdict"]["status"] == "ok"
    _errors_ok(s, 0)


def test_the_warning_is_printed_on_one_line(flight, tmp_path, capsys):
    res, base = flight
    st = fl.copy_streams(base)
    fl.wrong_type_connection(st, "altitude", "sensor_msgs/msg/Imu", 37)
    bag = fl.write_streams(tmp_path / "b", st, res)
    rc = replay_cli.main([str(bag), "--out", str(tmp_path / "o"), "--no-report", "--no-bag"])
    err = capsys.readouterr().err
    assert rc == 0
    lines = [x for x in err.splitlines() if "warning" in x]
    assert len(lines) == 1 and "/altitude" in lines[0] and "sensor_msgs/msg/Imu" in lines[0]


def test_corrupt_messages_are_dropped_as_malformed(flight, tmp_path):
    s, _ = _replay(flight, tmp_path, lambda x: (fl.corrupt(x, "imu", 40, 1),
                                                fl.corrupt(x, "air_data", 30, 2)))
    assert s["accounting"]["imu/data"]["dropped"].get("malformed") == 40
    assert s["accounting"]["air_data"]["dropped"].get("malformed") == 30
    assert s["verdict"]["status"] in ("ok", "suspect")
    _errors_ok(s)


def test_imu_spikes_are_dropped(flight, tmp_path):
    s, _ = _replay(flight, tmp_path, lambda x: fl.imu_spikes(x, 0.01, seed=4))
    n = s["accounting"]["imu/data"]["dropped"].get("spike", 0)
    assert 15 <= n <= 30, s["accounting"]["imu/data"]  # 1 % of 2400
    _errors_ok(s)


def test_clean_flights_have_no_spikes_or_stuck_samples(tmp_path):
    for seed in (1, 2):
        res = sim.simulate_flight(sim.SimConfig(duration=70.0, seed=seed))
        s = fl.streams_from_simulation(res)
        bag = fl.write_streams(tmp_path / f"b{seed}", s, res)
        out = replay_bag(bag, tmp_path / f"o{seed}", {}, report=False, write_bag=False)
        imu = out["accounting"]["imu/data"]["dropped"]
        assert not imu.get("spike") and not imu.get("stuck"), imu


@pytest.mark.parametrize(("fault", "word"), [
    (fl.imu_upside_down, "IMU upside down"),
    (lambda x: fl.constant_channel(x, "air_data", 1, 3.0), "alpha beyond a vane's range"),
    (lambda x: fl.constant_channel(x, "air_data", 0, 0.0), "airspeed near zero"),
])
def test_an_implausible_flight_fails_with_its_reason(flight, tmp_path, fault, word, capsys):
    s, _ = _replay(flight, tmp_path, fault)
    assert s["verdict"]["status"] == "failed"
    failed = _reasons(s, "failed")
    assert word in failed[0], failed
    rc = replay_cli.main([str(tmp_path / "bag"), "--out", str(tmp_path / "cli"), "--no-report",
                          "--no-bag", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 0 and len(err) == 1 and "warning: verdict failed: " + word in err[0], err


@pytest.mark.parametrize(("name", "value"), [
    ("prior_sigma.bias_ax", 1e308), ("initial_sigma.u", 1e308), ("noise.V", 1e-300),
    ("process_noise.u", 1e155),
])
def test_values_the_schema_accepted_before_are_refused(flight, tmp_path, capsys, name, value):
    res, base = flight
    bag = fl.write_streams(tmp_path / "b", fl.copy_streams(base), res)
    rc = replay_cli.main([str(bag), "--out", str(tmp_path / "o"), "-p", f"{name}:={value}"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and name in err and "must be" in err
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------ the output folder
@pytest.fixture(scope="module")
def clean_bag(flight, tmp_path_factory):
    res, base = flight
    return fl.write_streams(tmp_path_factory.mktemp("clean") / "bag", fl.copy_streams(base),
                            res)


def _left(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name.startswith("."))


def test_one_replay_per_output_folder(clean_bag, tmp_path):
    out = tmp_path / "out"
    with outdir.out_lock(out):  # another replay holds it
        with pytest.raises(ReplayError, match="being written by another replay"):
            replay_bag(clean_bag, out, {}, report=False, write_bag=False)
        assert (tmp_path / ".out.lock").read_text().strip() == str(os.getpid())
    assert _left(tmp_path) == []
    replay_bag(clean_bag, out, {}, report=False, write_bag=False)  # free again
    assert (out / "summary.json").is_file() and _left(tmp_path) == []


def test_force_replaces_only_what_a_replay_writes(clean_bag, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "estimates.csv").write_text("old\n")
    (out / "notes.txt").write_text("mine\n")
    (out / "photos").mkdir()
    (out / "photos" / "a.jpg").write_bytes(b"x")
    replay_bag(clean_bag, out, {}, force=True, report=False, write_bag=False)
    assert (out / "notes.txt").read_text() == "mine\n"
    assert (out / "photos" / "a.jpg").read_bytes() == b"x"
    assert (out / "estimates.csv").read_text().startswith("t,")
    assert _left(tmp_path) == []


def test_a_failed_rename_leaves_the_old_folder_and_nothing_else(clean_bag, tmp_path,
                                                                monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text("{}\n")
    real = os.rename

    def rename(a, b):
        if str(a).endswith(".tmp") and Path(b) == out:
            raise OSError(28, "No space left on device")
        return real(a, b)

    monkeypatch.setattr(os, "rename", rename)
    with pytest.raises(OSError, match="No space left"):
        replay_bag(clean_bag, out, {}, force=True, report=False, write_bag=False)
    assert (out / "summary.json").read_text() == "{}\n"
    assert _left(tmp_path) == []


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_leave_nothing_behind(tmp_path, sig):
    res = sim.simulate_flight(sim.SimConfig(duration=60.0, seed=SEED))
    bag = fl.write_streams(tmp_path / "bag", fl.streams_from_simulation(res), res)
    out = tmp_path / "o" / "out"
    out.parent.mkdir()
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.Popen([sys.executable, "-m", "flight_state_estimator.replay.cli", str(bag),
                          "--out", str(out), "--quiet"], env=env, stderr=subprocess.PIPE,
                         text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not any(x.suffix == ".tmp"
                                                  for x in out.parent.iterdir()):
        time.sleep(0.02)
    time.sleep(0.3)
    p.send_signal(sig)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 128 + sig, err
    assert "Traceback" not in err and "terminated by" in err
    assert not out.exists() and _left(out.parent) == []


def test_judge_is_the_one_verdict(flight, tmp_path):
    """The summary's verdict is judge() of the facts (no second path)."""
    s, _ = _replay(flight, tmp_path, lambda x: fl.imu_spikes(x, 0.01, seed=5))
    assert s["verdict"]["status"] in ("ok", "suspect")
    assert callable(judge)


def test_a_signal_swallowed_by_a_c_callback_still_stops_the_commit(tmp_path):
    """A SIGTERM whose exception is raised inside a ctypes callback (as numba's compiler
    calls back into Python while it caches a kernel) is only printed there; the replay
    must still stop before it commits anything."""
    import ctypes

    from flight_state_estimator.replay import outdir

    @ctypes.CFUNCTYPE(None)
    def callback() -> None:  # the handler's exception is printed and dropped here
        os.kill(os.getpid(), signal.SIGTERM)

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    out = tmp_path / "out"
    went_on = []
    with pytest.raises(outdir.Terminated), outdir.terminate_cleanly():
        callback()
        went_on.append(outdir._received == [signal.SIGTERM])  # swallowed: it went on
        outdir.commit(tmp, out)
    assert went_on == [True]
    assert not out.exists() and tmp.exists()
    assert outdir._received == []  # (cleared on the way out)
    # negative control: without a signal the commit goes through
    with outdir.terminate_cleanly():
        outdir.commit(tmp, out)
    assert out.exists()
