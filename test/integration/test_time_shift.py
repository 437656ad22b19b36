"""A sensor late against the IMU and not described by delay.*: the verdict says so.

A simulated 120 s flight whose air data are 80 ms late (seed 11): with delay.air_data
unset, several instrument errors end beyond 3 sigma and the innovations of alpha and beta
follow their rates (core/health.py), so the verdict is suspect with that reason; the same
flight with delay.air_data = 0.08, and the flight without the delay, carry no such reason.
"""

from __future__ import annotations

import pytest

from flight_state_estimator.core.estimator import FlightEstimator
from flight_state_estimator.core.sequencer import Sequencer
from flight_state_estimator.core.verdict import judge
from flight_state_estimator.params import schema as params
from flight_state_estimator.sim import analysis
from flight_state_estimator.sim import sensors as sim

REASON = "innovations follow the rate of"


def _verdict(delay: float, configured: float) -> list[str]:
    delays = {"air_data": delay} if delay else {}
    result = sim.simulate_flight(sim.SimConfig(duration=120.0, seed=11, delays=delays))
    p = dict(params.defaults(), **{"delay.air_data": configured})
    est = FlightEstimator(p)
    seq = Sequencer(est, float(p["reorder_window"]))
    for sample in analysis.samples_from_simulation(result):
        seq.push(sample)
    seq.flush()
    return judge(est.facts()).reasons


@pytest.mark.parametrize(("delay", "configured", "said"),
                         [(0.08, 0.0, True), (0.08, 0.08, False), (0.0, 0.0, False)])
def test_an_unmodelled_delay_is_said(delay: float, configured: float, said: bool) -> None:
    reasons = _verdict(delay, configured)
    assert any(REASON in r for r in reasons) == said, reasons
