"""Replay on bad input: a clear one-line message, exit code 2, no traceback, nothing written.

And defects inside a usable bag (NaN/inf, duplicated or late stamps, IMU gaps):
skipped and counted, the replay completes.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from replay_util import rewrite

from flight_state_estimator.replay import cli as replay_cli
from flight_state_estimator.replay import pipeline as replay
from flight_state_estimator.replay import sinks
from flight_state_estimator.replay.errors import ReplayError
from flight_state_estimator.replay.outdir import CSV_NAME
from flight_state_estimator.ros import bagio

PREFIX = "flight-state-estimator replay: error: "


def run_cli(capsys: pytest.CaptureFixture[str], *argv: object) -> tuple[int, str, str]:
    rc = replay_cli.main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def assert_refused(capsys, bag, out: Path, *extra, match: str) -> str:
    """The CLI refuses: exit 2, one line on stderr, no traceback, no output, no temp dirs."""
    parent_before = set(out.parent.iterdir()) if out.parent.exists() else set()
    rc, stdout, err = run_cli(capsys, bag, "--out", out, *extra)
    assert rc == 2, err
    assert stdout == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(PREFIX), err
    assert "Traceback" not in err
    assert match in lines[0], lines[0]
    if out.parent.exists():
        left = {p for p in set(out.parent.iterdir()) - parent_before if p.name.startswith(".")}
        assert not left, left  # no temporary directories left behind
    return lines[0]


def corrupt_copy(src: Path, dst: Path, how: str, frac: float) -> Path:
    shutil.copytree(src, dst)
    f = next(p for p in dst.iterdir() if p.suffix in (".db3", ".mcap"))
    data = bytearray(f.read_bytes())
    i = int(len(data) * frac)
    if how == "truncate":
        data = data[:i]
    else:
        rng = np.random.default_rng(1)
        data[i : i + 4096] = rng.integers(0, 256, 4096, dtype=np.uint8).tobytes()
    f.write_bytes(bytes(data))
    return dst


@pytest.fixture(scope="module")
def mcap_bag(tiny_bag: Path, tmp_path_factory) -> Path:
    return rewrite(tiny_bag, tmp_path_factory.mktemp("m") / "mcap", lambda a: None,
                   storage="mcap")


# --------------------------------------------------------------------- not a usable bag


def test_missing_path(capsys, tmp_path):
    assert_refused(capsys, tmp_path / "nope", tmp_path / "out", match="bag not found")


def test_directory_that_is_not_a_bag(capsys, tmp_path):
    d = tmp_path / "notabag"
    d.mkdir()
    (d / "readme.txt").write_text("hello")
    assert_refused(capsys, d, tmp_path / "out", match="not a rosbag2 folder")


def test_file_that_is_not_a_bag(capsys, tmp_path):
    f = tmp_path / "flight.txt"
    f.write_text("not a bag\n")
    assert_refused(capsys, f, tmp_path / "out", match="not a rosbag2 folder")


@pytest.mark.parametrize("how,frac", [("truncate", 0.5), ("truncate", 0.9), ("corrupt", 0.3)])
def test_truncated_or_corrupt_db3(capsys, sim_bag, tmp_path, how, frac):
    bag = corrupt_copy(sim_bag, tmp_path / "bad", how, frac)
    assert_refused(capsys, bag, tmp_path / "out", match="cannot")


@pytest.mark.parametrize("how,frac", [("truncate", 0.5), ("truncate", 0.99), ("corrupt", 0.1),
                                      ("corrupt", 0.8)])
def test_truncated_or_corrupt_mcap(capsys, mcap_bag, tmp_path, how, frac):
    bag = corrupt_copy(mcap_bag, tmp_path / "bad", how, frac)
    assert_refused(capsys, bag, tmp_path / "out", match="cannot")


def test_reader_ending_early_without_an_error_is_caught(capsys, mcap_bag, tmp_path,
                                                       monkeypatch):
    """rosbags can stop in a damaged mcap chunk without raising: the declared counts tell."""
    bag = corrupt_copy(mcap_bag, tmp_path / "bad", "corrupt", 0.4)
    assert_refused(capsys, bag, tmp_path / "out", match="cannot")
    real = bagio.OpenBag.raw_chunks

    def ends_early(self, *args, **kw):  # the replay's reader: chunks of messages
        n = 0
        for chunk in real(self, *args, **kw):
            if n + len(chunk) >= 1000:
                yield chunk[: 1000 - n]
                return
            n += len(chunk)
            yield chunk

    monkeypatch.setattr(bagio.OpenBag, "raw_chunks", ends_early)
    line = assert_refused(capsys, mcap_bag, tmp_path / "out2", match="could be read")
    assert "/imu/data has 800 messages but only" in line


def test_bag_without_imu_topic(capsys, sim_bag, tmp_path):
    bag = rewrite(sim_bag, tmp_path / "noimu", lambda a: a.pop("imu"))
    assert_refused(capsys, bag, tmp_path / "out", match="no IMU messages: need /imu/data")


def test_bag_with_imu_under_another_name_gets_a_hint(capsys, sim_bag, tmp_path):
    bag = rewrite(sim_bag, tmp_path / "renamed", lambda a: None, topics={"imu": "/vn100/imu"})
    assert_refused(capsys, bag, tmp_path / "out", match="--remap imu/data:=/vn100/imu")


def test_bag_without_air_data(capsys, sim_bag, tmp_path):
    bag = rewrite(sim_bag, tmp_path / "noair", lambda a: a.pop("air_data"))
    assert_refused(capsys, bag, tmp_path / "out", match="missing input topics: need /air_data")


def test_topic_with_unexpected_type(capsys, sim_bag, tmp_path):
    bag = rewrite(sim_bag, tmp_path / "wrongtype", lambda a: None,
                  types={"altitude": "geometry_msgs/msg/Vector3Stamped"})
    line = assert_refused(capsys, bag, tmp_path / "out", match="topic /altitude has type")
    assert "geometry_msgs/msg/PointStamped" in line


def test_empty_bag(capsys, sim_bag, tmp_path):
    def empty(a):
        for d in a.values():
            for k in d:
                d[k] = d[k][:0]

    bag = rewrite(sim_bag, tmp_path / "empty", empty)
    assert_refused(capsys, bag, tmp_path / "out", match="bag is empty")
    from rosbags.rosbag2 import Writer

    with Writer(tmp_path / "notopics", version=9):
        pass  # a bag with no topics at all
    assert_refused(capsys, tmp_path / "notopics", tmp_path / "out2", match="bag is empty")


def test_no_estimate_when_all_airspeed_is_unusable(capsys, sim_bag, tmp_path):
    def bad_air(a):
        a["air_data"]["values"][:] = np.nan

    bag = rewrite(sim_bag, tmp_path / "nanair", bad_air)
    assert_refused(capsys, bag, tmp_path / "out", match="no estimate")


# ----------------------------------------------------------------- bad options, params


def test_bad_parameter_value(capsys, sim_bag, tmp_path):
    assert_refused(capsys, sim_bag, tmp_path / "out", "-p", "gate_sigma:=-1", match="gate_sigma")


def test_unknown_parameter(capsys, sim_bag, tmp_path):
    assert_refused(capsys, sim_bag, tmp_path / "out", "-p", "gate_sigm:=3", match="unknown")


def test_bad_filter_name(capsys, sim_bag, tmp_path):
    assert_refused(capsys, sim_bag, tmp_path / "out", "--filter", "ukf", match="filter")


def test_bad_params_file(capsys, sim_bag, tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("flight_state_estimator: [1, 2\n")
    assert_refused(capsys, sim_bag, tmp_path / "out", "--params-file", f, match="p.yaml")


def test_bad_remap(capsys, sim_bag, tmp_path):
    assert_refused(capsys, sim_bag, tmp_path / "out", "--remap", "imu/data", match="FROM:=TO")


def test_truth_file_missing_or_invalid(capsys, sim_bag, tmp_path):
    assert_refused(capsys, sim_bag, tmp_path / "o1", "--truth", tmp_path / "no.json",
                   match="truth file not found")
    bad = tmp_path / "t.json"
    bad.write_text("{not json")
    assert_refused(capsys, sim_bag, tmp_path / "o2", "--truth", bad, match="not JSON")


# ------------------------------------------------------------------- output directory


def test_existing_out_dir_refused_without_force(capsys, tiny_bag, tmp_path):
    out = tmp_path / "out"
    rc, _, _ = run_cli(capsys, tiny_bag, "--out", out, "--no-report", "--no-bag", "--quiet")
    assert rc == 0
    before = (out / "summary.json").read_bytes()
    (out / "mine.txt").write_text("keep?")
    assert_refused(capsys, tiny_bag, out, "--no-report", match="exists (use --force")
    assert (out / "summary.json").read_bytes() == before and (out / "mine.txt").exists()
    rc, _, _ = run_cli(capsys, tiny_bag, "--out", out, "--no-report", "--no-bag", "--force",
                       "--filter", "ekf")
    assert rc == 0
    assert json.loads((out / "summary.json").read_text())["filter"] == "ekf"
    assert (out / "mine.txt").read_text() == "keep?"  # only what a replay writes replaced
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_force_does_not_replace_a_foreign_directory(capsys, tiny_bag, tmp_path):
    out = tmp_path / "home"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    assert_refused(capsys, tiny_bag, out, "--force", match="does not look like a replay output")
    assert (out / "thesis.tex").read_text() == "precious"


def test_out_dir_may_not_be_the_bag_or_contain_it(capsys, tiny_bag, tmp_path):
    bag = tmp_path / "work" / "bag"
    shutil.copytree(tiny_bag, bag)
    assert_refused(capsys, bag, bag, "--force", match="would contain the bag")
    assert_refused(capsys, bag, bag.parent, "--force", match="would contain the bag")
    assert (bag / "metadata.yaml").is_file()


def test_out_is_a_file(capsys, tiny_bag, tmp_path):
    f = tmp_path / "out"
    f.write_text("x")
    assert_refused(capsys, tiny_bag, f, "--force", match="not a directory")


def test_failure_while_reading_leaves_nothing(capsys, mcap_bag, tmp_path):
    """A bag that opens but fails part-way: no DIR, no temporary directory, old DIR kept."""
    bag = corrupt_copy(mcap_bag, tmp_path / "bad", "corrupt", 0.4)
    out = tmp_path / "out"
    rc, _, _ = run_cli(capsys, mcap_bag, "--out", out, "--no-report", "--no-bag", "--quiet")
    assert rc == 0
    before = (out / "estimates.csv").read_bytes()
    assert_refused(capsys, bag, out, "--force", "--no-report", match="cannot read bag")
    assert (out / "estimates.csv").read_bytes() == before


def test_parent_of_out_is_created(tiny_bag, tmp_path):
    replay.replay_bag(tiny_bag, tmp_path / "a" / "b" / "out", report=False, write_bag=False)
    assert (tmp_path / "a" / "b" / "out" / "estimates.csv").is_file()


# ---------------------------------------------------- defects inside a usable bag


def _replay(bag: Path, out: Path, **params) -> dict:
    return replay.replay_bag(bag, out, params, report=False, write_bag=False)


def test_nan_and_inf_fields_are_skipped_and_counted(sim_bag, tmp_path):
    def poison(a):
        imu = a["imu"]["values"]
        imu[100:105, 13] = np.nan  # angular_velocity.x
        imu[200:203, 27] = np.inf  # linear_acceleration.z
        air = a["air_data"]["values"]
        air[50:54, :] = np.nan  # nothing measured
        air[80:82, 0] = np.inf
        air[90, 1] = np.nan  # alpha not measured: a valid message
        a["altitude"]["values"][40:42, 2] = np.nan
        a["attitude"]["values"][60:62, 0] = np.nan

    bag = rewrite(sim_bag, tmp_path / "nan", poison)
    s = _replay(bag, tmp_path / "out")
    det = s["rejected_detail"]
    assert det["imu/data"].get("non_finite") == 8
    assert det["air_data"].get("empty") == 4 and det["air_data"].get("non_finite") == 2
    assert det["altitude"].get("non_finite") == 2
    assert det["attitude"].get("non_finite") == 2
    assert s["rejected"]["imu/data"] >= 8
    rows = np.loadtxt(tmp_path / "out" / "estimates.csv", delimiter=",", skiprows=1)
    assert np.isfinite(rows).all()
    assert rows.shape[0] <= s["messages"]["imu/data"] - 8


def test_duplicated_and_late_stamps_are_counted(sim_bag, tmp_path):
    def shuffle(a):
        imu = a["imu"]
        # a duplicated IMU message (same stamp, arriving right after the original)
        for k in ("stamp_ns", "bag_ns"):
            imu[k] = np.insert(imu[k], 300, imu[k][300])
        imu["values"] = np.insert(imu["values"], 300, imu["values"][300], axis=0)
        air = a["air_data"]
        air["bag_ns"][100] += 20_000_000  # 20 ms late: re-sequenced (window 50 ms)
        air["bag_ns"][200] += 500_000_000  # 0.5 s late: dropped as late
        air["bag_ns"][300] += 1  # and a duplicated air-data message
        for k in ("stamp_ns", "bag_ns"):
            air[k] = np.insert(air[k], 301, air[k][300])
        air["values"] = np.insert(air["values"], 301, air["values"][300], axis=0)

    bag = rewrite(sim_bag, tmp_path / "late", shuffle)
    s = _replay(bag, tmp_path / "out")
    det = s["rejected_detail"]
    assert det["imu/data"].get("duplicate") == 1
    assert det["air_data"].get("late") == 1
    assert det["air_data"].get("duplicate") == 1
    assert s["sequencing"]["reordered"] >= 1
    rows = np.loadtxt(tmp_path / "out" / "estimates.csv", delimiter=",", skiprows=1)
    assert np.all(np.diff(rows[:, 0]) > 0)  # one row per IMU stamp, in order


def _late_air_data(a):
    air = a["air_data"]
    air["bag_ns"][100] += 20_000_000  # 20 ms late: re-sequenced (window 50 ms)
    air["bag_ns"][400] += 30_000_000


@pytest.mark.parametrize("late", [False, True])
def test_the_pass_without_checkpoints_gives_the_same_outputs(sim_bag, tmp_path, monkeypatch,
                                                             late):
    """The filter's pass runs without the sequencer's checkpoints and starts again with
    them at the first sample to re-sequence: estimates.csv, the output bag's messages and
    summary.json (but its timings) are those of a pass with checkpoints throughout (an
    on_estimate callback keeps them from the start)."""
    from flight_state_estimator.replay import feed as feed_module

    bag = rewrite(sim_bag, tmp_path / "late", _late_air_data) if late else sim_bag
    calls: list[bool] = []
    real_feed = feed_module.feed

    def feed(*args, history=True, **kw):
        calls.append(history)
        return real_feed(*args, history=history, **kw)

    monkeypatch.setattr(replay, "feed", feed)
    a = replay.replay_bag(bag, tmp_path / "a", {}, report=False)
    assert calls == ([False, True] if late else [False])
    calls.clear()
    b = replay.replay_bag(bag, tmp_path / "b", {}, report=False, on_estimate=lambda e: None)
    assert calls == [True]
    assert (a["sequencing"]["reordered"] >= 2) == late
    for s in (a, b):
        for k in ("timing", "runtime_s", "realtime_factor"):
            s.pop(k)
    assert a == b
    for name in (CSV_NAME,):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    from rosbags.highlevel import AnyReader

    def messages(out):
        bag_dir = next(p for p in out.iterdir() if p.is_dir())
        with AnyReader([bag_dir]) as reader:
            return [(c.topic, t, raw) for c, t, raw in reader.messages()]

    assert messages(tmp_path / "a") == messages(tmp_path / "b")


@pytest.mark.parametrize("policy", ["reset", "hold"])
def test_imu_stamps_jumping_back(sim_bag, tmp_path, policy):
    def jump(a):  # every source's stamps go back 3 s at 7.5 s (a looped or restarted log)
        t_jump = a["imu"]["stamp_ns"][1500]
        for d in a.values():
            d["stamp_ns"][d["stamp_ns"] >= t_jump] -= 3_000_000_000

    bag = rewrite(sim_bag, tmp_path / "jump", jump)
    s = _replay(bag, tmp_path / "out", time_jump_policy=policy)
    assert s["sequencing"]["time_jumps"] == 1
    if policy == "reset":
        assert s["sequencing"]["resets"] == 1
        assert s["sequencing"]["events"][0]["event"] == "time_jump"
    else:
        assert s["rejected_detail"]["imu/data"].get("time_jump_hold", 0) > 0


def test_imu_gap_coasts_and_is_reported(sim_bag, tmp_path):
    def gap(a):
        imu = a["imu"]
        t = (imu["stamp_ns"] - imu["stamp_ns"][0]) * 1e-9
        keep = (t < 5.0) | (t >= 5.6)
        for k in ("stamp_ns", "bag_ns"):
            imu[k] = imu[k][keep]
        imu["values"] = imu["values"][keep]

    bag = rewrite(sim_bag, tmp_path / "gap", gap)
    s = _replay(bag, tmp_path / "out")
    g = s["imu_gaps"]
    assert g["count"] == 1
    assert g["longest_s"] == pytest.approx(0.605, abs=1e-6)
    assert g["gaps"][0]["t"] - s["t_start"] == pytest.approx(4.995, abs=0.01)
    rows = np.loadtxt(tmp_path / "out" / "estimates.csv", delimiter=",", skiprows=1)
    dt = np.diff(rows[:, 0])
    assert dt.max() == pytest.approx(0.605, abs=1e-6)
    assert np.isfinite(rows).all()
    assert rows[-1, 0] - rows[0, 0] > 9.0  # the estimate carried on after the gap


def test_keyboard_interrupt_leaves_nothing(tiny_bag, tmp_path):
    calls = []

    def stop(e):
        calls.append(e)
        if len(calls) == 500:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        replay.replay_bag(tiny_bag, tmp_path / "out", on_estimate=stop)
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("in_child", [False, True])
def test_output_bag_failure_is_reported_and_leaves_nothing(tiny_bag, tmp_path, monkeypatch,
                                                           in_child):
    monkeypatch.setattr(replay, "BAG_NAME", CSV_NAME)  # the bag folder cannot be made
    if in_child:
        monkeypatch.setattr(sinks, "BAG_PROCESS_MIN_TICKS", 0)
    with pytest.raises(ReplayError, match="output bag"):
        replay.replay_bag(tiny_bag, tmp_path / "out", report=False)
    assert os.listdir(tmp_path) == []


def test_relinearize_refuses_a_backward_time_jump(sim_bag, tmp_path):
    """Two parts of the flight at the same stamps would share one reference: a clear
    error with relinearize and policy reset; with policy hold (the earlier stamps are
    dropped) it runs."""
    def jump(a):
        t_jump = a["imu"]["stamp_ns"][1500]
        for d in a.values():
            d["stamp_ns"][d["stamp_ns"] >= t_jump] -= 3_000_000_000

    bag = rewrite(sim_bag, tmp_path / "jump", jump)
    with pytest.raises(ReplayError, match=r"time goes back by (2\.9|3)"):
        _replay(bag, tmp_path / "out", time_jump_policy="reset", relinearize=True)
    assert not (tmp_path / "out").exists()
    s = _replay(bag, tmp_path / "held", time_jump_policy="hold", relinearize=True)
    assert s["passes"] == 3 and s["sequencing"]["time_jumps"] == 1
