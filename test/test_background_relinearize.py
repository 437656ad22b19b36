"""Background relinearization of a flight's start (background_relinearize.py), seeded.

The live estimator, once the job has swapped, must be exactly the filter that a separate
computation gives: passes 1 and 2 (relinearize.run_passes) over the samples up to the
trigger, then pass 3 over the whole flight, relinearized up to the reference's end and an
ordinary filter after it. Re-sequencing across every step of the job must give the same
estimate as the same samples in stamp order.
"""

from __future__ import annotations

import numpy as np
import pytest

from flight_state_estimator import analysis as an
from flight_state_estimator import params as pr
from flight_state_estimator import simulate as sim
from flight_state_estimator.estimator import FlightEstimator
from flight_state_estimator.names import AUG_INDEX
from flight_state_estimator.relinearize import run_passes
from flight_state_estimator.sequencer import Sequencer

AFTER = 12.0  # s: short, so the job runs and ends within a 40 s flight


@pytest.fixture(scope="module")
def flight():
    res = sim.simulate_flight(sim.SimConfig(duration=40.0, seed=11))
    return res, an.samples_from_simulation(res)


def _params(**over):
    return {**pr.defaults(), "relinearize_after": AFTER, **over}


def _run(samples, params, watch=None):
    est = FlightEstimator(params)
    seq = Sequencer(est, float(params["reorder_window"]))
    for i, s in enumerate(samples):
        seq.push(s)
        if watch is not None:
            watch(i, est)
    return est


def test_job_runs_swaps_and_drops_its_log(flight):
    _, samples = flight
    phases: list[tuple[int, object]] = []

    def watch(i, est):
        ph = None if est._job is None else est._job.phase
        if not phases or phases[-1][1] != ph:
            phases.append((i, ph))

    est = _run(samples, _params(), watch)
    assert [p for _, p in phases] == [None, 2, 3, "swapped", None]
    assert est.counters.relinearized == 1 and est._log is None
    # with speed 3: pass 2 takes a third of AFTER, pass 3 catches up at a net 2x
    t = {p: float(samples[i].stamp - samples[0].stamp) for i, p in phases}
    assert t[3] - t[2] == pytest.approx(AFTER / 3, abs=0.5)
    assert t["swapped"] - t[2] == pytest.approx(AFTER, rel=0.15)
    off = _run(samples, _params(relinearize_after=0.0))
    assert off._log is None and off.counters.relinearized == 0
    assert not np.array_equal(off.filter.z, est.filter.z)


def test_swapped_state_is_the_separately_computed_relinearized_filter(flight):
    _, samples = flight
    trigger = []

    def watch(i, est):
        if est._job is not None and not trigger:
            trigger.append(i)

    p = _params()
    live = _run(samples, p, watch)
    k = trigger[0]

    def feed(e, cb):
        sq = Sequencer(e, float(p["reorder_window"]), on_estimate=cb)
        for s in samples[: k + 1]:
            sq.push(s)

    ref = run_passes(p, feed)  # pass 1 over the samples to the trigger = the live filter
    ref.valid_until = float(ref.t[-1])
    pass3 = FlightEstimator(dict(p, relinearize_after=0.0), reference=ref)
    seq = Sequencer(pass3, float(p["reorder_window"]))
    for s in samples:
        seq.push(s)
    assert pass3.t == live.t
    np.testing.assert_allclose(live.filter.z, pass3.filter.z, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(live.filter.covariance(), pass3.filter.covariance(), rtol=1e-10, atol=1e-18)
    assert live._lagged.state()[0] is not None


@pytest.mark.parametrize("where", ["trigger", "pass3_start", "swap", "after_drop"])
def test_resequencing_across_the_job_gives_the_in_order_estimate(flight, where):
    _, samples = flight
    p = _params()
    marks: dict[str, int] = {}

    def watch(i, est):
        ph = None if est._job is None else est._job.phase
        key = {2: "trigger", 3: "pass3_start", "swapped": "swap"}.get(ph)
        if key and key not in marks:
            marks[key] = i
        if ph is None and "swap" in marks and "after_drop" not in marks:
            marks["after_drop"] = i

    ordered = _run(samples, p, watch)
    i = marks[where]
    # an air-data sample a few IMU steps before the mark arrives 20 ms late (< window)
    j = next(j for j in range(i - 1, 0, -1) if samples[j].kind == "air_data")
    late = [s for n, s in enumerate(samples) if n != j]
    t_late = samples[j].stamp + 0.02
    at = next(n for n, s in enumerate(late) if s.stamp > t_late)
    late.insert(at, samples[j])
    est = _run(late, p)
    assert est.counters.relinearized == ordered.counters.relinearized == 1
    np.testing.assert_array_equal(est.filter.z, ordered.filter.z)
    np.testing.assert_array_equal(est.filter.covariance(), ordered.filter.covariance())


def test_parameter_changes_are_replayed_in_the_background_passes(flight):
    _, samples = flight
    p = _params()
    a = FlightEstimator(p)
    seq = Sequencer(a, float(p["reorder_window"]))
    half = len(samples) // 8  # well before the trigger
    jobs = []
    for n, s in enumerate(samples):
        if n == half:
            a.set_param("noise.V", 2.0 * float(p["noise.V"]))
            a.set_param("estimate.scale_p", False)
        seq.push(s)
        if a._job is not None and not jobs:
            jobs.append(a._job)
    assert a.counters.relinearized == 1
    job = jobs[0]
    i = AUG_INDEX["scale_p"]
    for est in (job.pass3, a):  # pass 3 got both changes at the same point as the live one
        assert est.params["noise.V"] == 2.0 * float(p["noise.V"])
        assert est.filter.covariance()[i, i] == 0.0
    assert job.pass2.params["noise.V"] == 2.0 * float(p["noise.V"])
    # held at pass 3's value at the switch, which the swap brought into the live filter
    assert a.filter.z[i] == job.pass3.filter.z[i]
    # the log starts with the parameters as they were
    assert job.log.params0["noise.V"] == float(p["noise.V"])
