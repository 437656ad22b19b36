"""End to end (domain: ROS_DOMAIN_ID, else 72): play the demo bag -> live node -> test
subscriber; the final instrument errors equal the offline replay's summary within 1e-6
relative."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from node_harness import (
    REPO,
    Driver,
    NodeProcess,
    diag_status,
    kv,
    module_domain,
    no_traceback,
    ros_env,
    stamp_s,
)

from flight_state_estimator.core.names import ERROR_NAMES
from flight_state_estimator.replay import pipeline as replay
from flight_state_estimator.ros import bagio
from flight_state_estimator.ros import messages as rosmsgs

DOMAIN = module_domain(72)
BAG = REPO / "bags" / "demo"
PLAY_RATES = (2.0, 1.0)
"""Faster than real time first (400 Hz IMU; the node needs ~40 % of a core for it with a
state on every IMU step). On a machine so loaded that the node cannot get that, it falls
behind, and the node reports lost and late inputs: then real time is tried."""
REORDER_WINDOW = 0.2
"""s of stamps: covers the cross-topic delivery skew of DDS on a loaded machine (the four
topics arrive through different readers). Messages in stamp order (the replay) give the
same estimate with any window; the replay below uses the same value."""


def _run(rate: float, t_last: float, counts: dict[str, int]) -> tuple[dict | None, str]:
    driver = Driver(DOMAIN, outputs=("instrument_errors", "/diagnostics"))
    node = NodeProcess(DOMAIN, ros_args=["-p", "publish_rate:=0.0",
                                         "-p", f"reorder_window:={REORDER_WINDOW}"])
    try:
        assert node.wait_for_log("started", 30), node.output()
        assert driver.wait_for_node(timeout=20), node.output()
        play = subprocess.run(
            [sys.executable, "-m", "flight_state_estimator.ros.play", str(BAG), "--rate", str(rate)],
            env=ros_env(DOMAIN), capture_output=True, text=True, timeout=300,
        )
        assert play.returncode == 0, play.stderr

        def done():
            m = driver.messages("instrument_errors")
            return bool(m) and abs(stamp_s(m[-1]) - t_last) < 1e-6

        finished = driver.wait_for(done, 20)
        time.sleep(1.2)  # one more /diagnostics
        problems = []
        for topic, n in counts.items():
            v = kv(diag_status(driver.messages("/diagnostics"), f"input {topic}")[-1])
            if int(v["received"]) != n or int(v["rejected"]) != 0:
                problems.append(f"{topic}: received {v['received']} of {n}, "
                                f"rejected {v['rejected']}")
        if problems or not finished:
            return None, f"rate {rate}: " + "; ".join(problems or ["last step not published"])
        msg = driver.messages("instrument_errors")[-1]
        out = rosmsgs.values_from_instrument_errors(msg)
        filt = kv(diag_status(driver.messages("/diagnostics"), "filter")[-1])
        out["background_relinearization"] = filt["background_relinearization"]
        return out, ""
    finally:
        driver.close()
        if node.alive():
            assert node.stop() == 0
        assert no_traceback(node.output()), node.output()


@pytest.mark.skipif(not (BAG / "metadata.yaml").is_file(), reason="no demo bag")
def test_play_demo_bag_through_node_equals_replay(tmp_path):
    info = bagio.bag_info(BAG)
    counts = {t: d["count"] for t, d in info["topics"].items()}
    t_last = max(ts for _, _, ts, _ in bagio.iter_messages(BAG, ["/imu/data"], raw=True)) * 1e-9
    rates = [float(os.environ["FSE_PLAY_RATE"])] if "FSE_PLAY_RATE" in os.environ else PLAY_RATES
    node_final, notes = None, []
    for rate in rates:
        node_final, note = _run(rate, t_last, counts)
        if node_final is not None:
            break
        notes.append(note)
        print(f"node fell behind ({note}); load average {os.getloadavg()}")
    assert node_final is not None, "; ".join(notes)
    summary = replay.replay_bag(BAG, Path(tmp_path) / "out", params={"reorder_window":
                                REORDER_WINDOW}, report=False, write_bag=False)
    assert abs(summary["t_end"] - t_last) < 1e-6
    # the 68 s flight is relinearized in the background (10 s -> 15 s, 30 s -> 45 s) in both
    assert summary["background_relinearized"] == 2
    assert node_final["background_relinearization"] == "done 2"
    for n in ERROR_NAMES:
        assert node_final[n] == pytest.approx(summary["final"][n], rel=1e-6, abs=1e-12), n
        assert node_final[f"sigma_{n}"] == pytest.approx(summary["sigma"][n], rel=1e-6), n
