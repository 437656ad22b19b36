"""Reported estimate times only increase, whatever order the samples arrive in.

The failure this guards against (found by CI through DDS delivery order): the IMU
arrives late against the measurements, the estimate initializes at a measurement stamp
ahead of the IMU and is reported there; a late IMU sample then re-sequences across the
initialization, which moves it back, and the next IMU sample at that same stamp (or
earlier ones) were reported again. Seeded arrival orders, no ROS.
"""

from __future__ import annotations

import itertools
import random

import pytest

from flight_state_estimator.core.estimator import FlightEstimator
from flight_state_estimator.core.sequencer import Sample, Sequencer
from flight_state_estimator.core.stamps import from_sec_nsec
from flight_state_estimator.params import schema as params
from flight_state_estimator.sim import analysis
from flight_state_estimator.sim import sensors as sim


@pytest.fixture(scope="module")
def rows() -> list[tuple[int, str, tuple[float, ...]]]:
    """(ns, kind, values) of a 4 s flight, the IMU stamps jittered by -1, 0, +1 ns."""
    res = sim.simulate_flight(sim.SimConfig(duration=4.0, seed=3))
    out, k = [], 0
    for s in analysis.samples_from_simulation(res):
        ns = round(s.stamp * 1e9) + 123_456_789
        if s.kind == "imu":
            ns += (k % 3) - 1
            k += 1
        out.append((ns, s.kind, tuple(s[2])))
    return out


def _run(rows, trial: int, meas_delay: float, imu_delay: float) -> tuple[list[int], int]:
    rng = random.Random(trial)
    arrival = sorted(rows, key=lambda r: r[0] * 1e-9 + rng.uniform(
        0.0, imu_delay if r[1] == "imu" else meas_delay))
    p = params.defaults()
    est = FlightEstimator(p)
    reported: list[int] = []
    seq = Sequencer(est, float(p["reorder_window"]),
                    on_estimate=lambda e: reported.append(e.stamp_ns))
    for ns, kind, v in arrival:
        seq.push(Sample(kind, from_sec_nsec(*divmod(ns, 10**9)), v))
    return reported, seq.stats.unreported


@pytest.mark.parametrize(("trial", "meas_delay", "imu_delay"),
                         [(121, 0.002, 0.03), (41, 0.01, 0.06), (43, 0.01, 0.06),
                          (5, 0.03, 0.002), (7, 0.0, 0.0)])
def test_reported_times_increase(rows, trial: int, meas_delay: float,
                                 imu_delay: float) -> None:
    reported, unreported = _run(rows, trial, meas_delay, imu_delay)
    assert len(reported) > 200  # a late IMU sample is re-sequenced, not reported
    assert all(b > a for a, b in itertools.pairwise(reported)), reported[:6]
    if trial in (121, 41, 43):  # these orders move the initialization back
        assert unreported > 0
    if imu_delay == 0.0 and meas_delay == 0.0:  # in order: every IMU sample reported once
        assert unreported == 0
