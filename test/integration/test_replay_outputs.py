"""The replay's output paths: the output bag's messages are the per-estimate encoder's
bytes; a failure to write estimates.csv (in its writing thread) stops the replay cleanly."""

from __future__ import annotations

import errno
import itertools

import pytest

from flight_state_estimator.replay import cli as replay_cli
from flight_state_estimator.replay import pipeline as replay
from flight_state_estimator.replay import sinks
from flight_state_estimator.ros import bagio, cdr


@pytest.mark.parametrize("rate", [0.0, 50.0])
def test_output_bag_messages_are_the_encoders_bytes(tiny_bag, tmp_path, monkeypatch, rate):
    """What the replay sends its writer (the state rows of P, its diagonal, the corrected
    IMU computed per batch) gives the bytes CdrEncoder makes from each whole estimate."""
    monkeypatch.setattr(sinks, "BAG_PROCESS_MIN_TICKS", 0)  # the writer process
    enc = cdr.CdrEncoder("map", "base_link", "flu")
    want: dict[int, tuple[bytes, bytes, bytes]] = {}

    def on_estimate(e):  # called after the replay's own sinks, while e.P is valid
        want[e.stamp_ns] = (enc.state(e), enc.imu_corrected(e, "imu_link"),
                            enc.instrument_errors(e), enc.air_velocity(e))

    s = replay.replay_bag(tiny_bag, tmp_path / "o", {"publish_rate": rate}, report=False,
                          on_estimate=on_estimate)
    got: dict[str, list[tuple[int, bytes]]] = {}
    for topic, _typ, ts, data in bagio.iter_messages(tmp_path / "o" / "estimates", raw=True):
        got.setdefault(topic, []).append((ts, bytes(data)))
    n = s["output_bag"]["messages_per_topic"]
    assert n > 0 and all(len(v) == n for v in got.values())
    for i, topic in enumerate(("/state", "/imu/corrected", "/instrument_errors",
                               "/air_velocity")):
        assert all(data == want[ts][i] for ts, data in got[topic]), topic
    ticks = [ts for ts, _ in got["/state"]]
    if rate == 0.0:
        assert ticks == list(want)  # every estimate, in order
    else:  # 50 Hz of stamp time (on the 200 Hz IMU samples)
        gaps = [b - a for a, b in itertools.pairwise(ticks)]
        assert set(gaps) <= {15_000_000, 20_000_000, 25_000_000}
        assert abs((ticks[-1] - ticks[0]) / len(gaps) - 20_000_000) < 200_000


def test_csv_write_failure_stops_the_replay(tiny_bag, tmp_path, monkeypatch, capsys):
    """An OSError while the thread writes estimates.csv (here: the disk is full) reaches
    the replay: exit code 1 with one line, nothing left behind, the writer process ended."""
    def full(block):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(sinks, "format_rows_bytes", full)
    monkeypatch.setattr(sinks, "BAG_PROCESS_MIN_TICKS", 0)
    out = tmp_path / "out"
    rc = replay_cli.main([str(tiny_bag), "--out", str(out), "--no-report"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and "No space left on device" in err[0], err
    assert "Traceback" not in err[0]
    assert not out.exists() and not list(tmp_path.glob(".out.*"))
