"""End to end (domain 72): play the demo bag -> live node -> test subscriber; the final
instrument errors equal the offline replay's summary within 1e-6 relative."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from node_harness import REPO, Driver, NodeProcess, diag_status, kv, no_traceback, ros_env, stamp_s

from flight_state_estimator import rosmsgs
from flight_state_estimator.names import ERROR_NAMES

DOMAIN = 72
BAG = REPO / "bags" / "demo"
PLAY_RATE = 2.0
"""Faster than real time (400 Hz IMU), still well within what the node keeps up with."""
PLAY_ENV = {k: v for k, v in (a.split("=", 1) for a in os.environ.get("FSE_PLAY_ENV", "").split()) }
REORDER_WINDOW = 0.2
"""s of stamps: covers the cross-topic delivery skew of DDS on a loaded machine (the four
topics arrive through different readers). Messages in stamp order (the replay) give the
same estimate with any window; the replay below uses the same value."""


@pytest.mark.skipif(not (BAG / "metadata.yaml").is_file(), reason="no demo bag")
def test_play_demo_bag_through_node_equals_replay(tmp_path):
    from flight_state_estimator import bagio, replay

    driver = Driver(DOMAIN, outputs=("instrument_errors", "/diagnostics"))
    node = NodeProcess(DOMAIN, ros_args=["-p", "publish_rate:=0.0",
                                         "-p", f"reorder_window:={REORDER_WINDOW}"])
    try:
        assert node.wait_for_log("started", 30), node.output()
        assert driver.wait_for_node(timeout=20), node.output()
        play = subprocess.run(
            [sys.executable, "-m", "flight_state_estimator.play", str(BAG), "--rate",
             str(PLAY_RATE)], env=ros_env(DOMAIN, PLAY_ENV), capture_output=True, text=True, timeout=200,
        )
        assert play.returncode == 0, play.stderr
        info = bagio.bag_info(BAG)
        last_imu = max(ts for _, _, ts, _ in bagio.iter_messages(BAG, ["/imu/data"], raw=True))
        t_last = last_imu * 1e-9

        def done():
            m = driver.messages("instrument_errors")
            return bool(m) and abs(stamp_s(m[-1]) - t_last) < 1e-6

        assert driver.wait_for(done, 30), "the last IMU step was not published"
        time.sleep(1.2)  # one more /diagnostics
        # nothing was lost or dropped on the way
        counts = {t: d["count"] for t, d in info["topics"].items()}
        for topic, n in counts.items():
            st = diag_status(driver.messages("/diagnostics"), f"input {topic}")[-1]
            v = kv(st)
            assert int(v["received"]) == n, f"{topic}: node received {v['received']} of {n} " \
                f"(too slow a machine for --rate {PLAY_RATE}?)"
            assert int(v["rejected"]) == 0, str(v)
        f = kv(diag_status(driver.messages("/diagnostics"), ": filter")[-1])
        node_final = rosmsgs.values_from_instrument_errors(driver.messages("instrument_errors")[-1])
    finally:
        driver.close()
        if node.alive():
            assert node.stop() == 0
        assert no_traceback(node.output()), node.output()
    summary = replay.replay_bag(BAG, Path(tmp_path) / "out", params={"reorder_window":
                                REORDER_WINDOW}, report=False, write_bag=False)
    print(f"node: {f['imu_steps']} IMU steps, {f['reordered']} re-sequenced")
    assert abs(summary["t_end"] - t_last) < 1e-6
    for n in ERROR_NAMES:
        want = summary["final"][n]
        assert node_final[n] == pytest.approx(want, rel=1e-6, abs=1e-12), n
        assert node_final[f"sigma_{n}"] == pytest.approx(summary["sigma"][n], rel=1e-6), n
