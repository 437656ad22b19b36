"""Arrival orders the live node sees (no ROS): measurements early or a clock ahead of the IMU.

DDS delivers each topic through its own reader, and an executor may take a burst
of one topic before the others (rclpy's SingleThreadedExecutor takes one message
per ready subscription in turn). Measurements that arrive *before* the IMU
samples that precede them must not make the IMU samples look like a time jump.
"""

from __future__ import annotations

import numpy as np
import pytest
from node_harness import sim_events, to_msg

from flight_state_estimator.core.estimator import FlightEstimator
from flight_state_estimator.core.sequencer import Sequencer
from flight_state_estimator.params import schema as params
from flight_state_estimator.ros.convert import sample_from_msg


@pytest.fixture(scope="module")
def samples():
    events, _ = sim_events(duration=4.0, seed=2)
    return [sample_from_msg(k, to_msg(k, d)) for _, k, d in events]


def _run(samples):
    est = FlightEstimator(params.defaults())
    out = []
    seq = Sequencer(est, 0.05, on_estimate=lambda e: out.append((e.t, e.z.copy())))
    for s in samples:
        seq.push(s)
    return seq, est, out


def test_measurements_early_give_the_same_estimate(samples):
    ref_seq, ref_est, ref = _run(samples)
    # after a start in order (the estimator initializes from the first samples it gets),
    # measurements are delivered 0.3 s (6 windows) of stamps ahead of the IMU stream
    t_in_order = samples[0].stamp + 0.5
    head = [s for s in samples if s.stamp <= t_in_order]
    imu = [s for s in samples if s.kind == "imu" and s.stamp > t_in_order]
    meas = [s for s in samples if s.kind != "imu" and s.stamp > t_in_order]
    mixed, j = list(head), 0
    for s in imu:
        while j < len(meas) and meas[j].stamp <= s.stamp + 0.3:
            mixed.append(meas[j])
            j += 1
        mixed.append(s)
    mixed += meas[j:]
    seq, est, out = _run(mixed)
    assert seq.stats.time_jumps == 0 and seq.stats.resets == 0
    assert all(not r for r in seq.stats.rejected.values()), seq.stats.rejected
    assert len(out) == len(ref)
    assert out[-1][0] == ref[-1][0]
    np.testing.assert_array_equal(out[-1][1], ref[-1][1])


def test_round_robin_bursts_are_exact_within_the_window(samples):
    """Per-topic bursts of 8 messages (what a busy executor does): same final estimate."""
    _, _, ref = _run(samples)
    queues = {k: [s for s in samples if s.kind == k] for k in ("imu", "air_data", "altitude",
                                                                "attitude")}
    mixed = []
    while any(queues.values()):
        for q in queues.values():
            mixed += q[:8]
            del q[:8]
    seq, _, out = _run(mixed)
    assert seq.stats.time_jumps == 0
    assert sum(seq.stats.rejected_total(k) for k in queues) == 0
    np.testing.assert_array_equal(out[-1][1], ref[-1][1])
