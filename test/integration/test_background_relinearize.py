"""Background relinearization of a flight's start (background_relinearize.py), seeded.

The reference must be the conditional mean of the recorded states given the errors at
the trigger; the live estimator, once the job has swapped, must be exactly a separate
relinearized pass over the whole flight about that reference (an ordinary filter after
its end). Re-sequencing across every step of the job must give the same estimate as the
same samples in stamp order.
"""

from __future__ import annotations

import numpy as np
import pytest

from flight_state_estimator.core.estimator import FlightEstimator
from flight_state_estimator.core.names import AUG_INDEX, N_STATE
from flight_state_estimator.core.sequencer import Sequencer
from flight_state_estimator.params import schema as pr
from flight_state_estimator.sim import analysis as an
from flight_state_estimator.sim import sensors as sim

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
    # the first round swaps in; the second (at 3 AFTER, the flight's 36 s) is still running
    assert [p for _, p in phases] == [None, "running", "swapped", None, "running"]
    assert est.counters.relinearized == 1 and est._log is not None
    # speed 3: the pass covers the log at a net 2x, so it catches up after AFTER / 2
    t = {p: float(samples[i].stamp - samples[0].stamp) for i, p in phases[:3]}
    assert t["swapped"] - t["running"] == pytest.approx(AFTER / 2, rel=0.1)
    assert float(samples[phases[4][0]].stamp - samples[0].stamp) == pytest.approx(
        3 * AFTER, abs=0.5)
    # a flight that lets both rounds finish drops the log
    two = _run(samples, _params(relinearize_after=5.0))
    assert two.counters.relinearized == 2 and two._log is None and two._recorder is None
    off = _run(samples, _params(relinearize_after=0.0))
    assert off._log is None and off.counters.relinearized == 0
    assert not np.array_equal(off.filter.z, est.filter.z)


@pytest.mark.parametrize("reset", [0.0, 5.0])
def test_reference_is_the_conditional_mean_of_the_recorded_states(flight, reset):
    """x(t) + P_xb P_bb^-1 (b - b(t)) with the predicted z and P of each step; with the
    lagged Jacobian reference on (jacobian_reset_interval > 0, the default), its states
    are what relinearize.py's pass 2 (the errors held at b) records: a lagged reference
    run along it (to first order: reset to the predicted, not the updated, mean)."""
    _, samples = flight
    p = _params(relinearize_after=3600.0, jacobian_reset_interval=reset)  # only records
    est = FlightEstimator(p)
    est._recorder.gain_every = 1
    seen = []

    def hook(t, z):
        P = est.filter.covariance()
        seen.append((float(t), z.copy(), P))

    est.on_predicted = hook
    seq = Sequencer(est, float(p["reorder_window"]))
    part = samples[: len(samples) // 4]
    for s in part:
        seq.push(s)
    b = est.filter.z[N_STATE:] + (1e-3 if reset == 0.0 else 0.0)  # any errors; the trigger's
    ref = est._recorder.reference(b)
    assert len(ref) == len(seen) and ref.valid_until == seen[-1][0]
    if reset == 0.0:
        for k in (0, len(seen) // 2, len(seen) - 1):
            t, z, P = seen[k]
            want = z[:N_STATE] + P[:N_STATE, N_STATE:] @ np.linalg.solve(
                P[N_STATE:, N_STATE:], b - z[N_STATE:])
            assert ref.t[k] == t
            row = ref.at(t)
            np.testing.assert_allclose(row[:N_STATE], want, rtol=1e-9, atol=1e-9)
            np.testing.assert_array_equal(row[N_STATE:], b)
        return
    from flight_state_estimator.core.relinearize import fixed_error_params

    pass2 = FlightEstimator(fixed_error_params(dict(p, relinearize_after=0.0), b))
    kept = []
    pass2.on_predicted = lambda t, z: kept.append((float(t), pass2._lagged.x_ref.copy()))
    seq = Sequencer(pass2, float(p["reorder_window"]))
    for s in part:
        seq.push(s)
    assert [t for t, _ in kept] == ref.t.tolist()
    late = ref.at(ref.t[-1])  # rows asked out of order (a pass that went back): the same
    rows = np.array([ref.at(t) for t in ref.t])
    np.testing.assert_array_equal(rows[-1], late)
    np.testing.assert_array_equal(rows[:, N_STATE:], np.broadcast_to(b, (len(ref), b.size)))
    d = np.abs(rows[:, :N_STATE] - np.array([x for _, x in kept])).max(axis=0)
    assert d[:3].max() < 0.5 and d[3:5].max() < np.radians(0.5) and d[5] < 0.5, d


def test_swapped_state_is_the_separately_computed_relinearized_filter(flight):
    _, samples = flight
    jobs = []

    def watch(i, est):
        if est._job is not None and not jobs:
            jobs.append(est._job)

    p = _params()
    live = _run(samples, p, watch)
    ref = jobs[0].pass3.reference  # what the recorder gave at the trigger
    assert ref.valid_until == ref.t[-1] and ref.t[-1] - ref.t[0] == pytest.approx(AFTER, abs=0.1)
    pass3 = FlightEstimator(dict(p, relinearize_after=0.0), reference=ref)
    seq = Sequencer(pass3, float(p["reorder_window"]))
    for s in samples:
        seq.push(s)
    assert pass3.t == live.t
    np.testing.assert_allclose(live.filter.z, pass3.filter.z, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(live.filter.covariance(), pass3.filter.covariance(),
                               rtol=1e-10, atol=1e-18)
    # and it is not the ordinary filter
    off = _run(samples, _params(relinearize_after=0.0))
    assert np.abs(off.filter.z - live.filter.z).max() > 1e-6


@pytest.mark.parametrize("where", ["trigger", "swap", "after_drop"])
def test_resequencing_across_the_job_gives_the_in_order_estimate(flight, where):
    _, samples = flight
    p = _params()
    marks: dict[str, int] = {}

    def watch(i, est):
        ph = None if est._job is None else est._job.phase
        key = {"running": "trigger", "swapped": "swap"}.get(ph)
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
    # held at pass 3's value at the switch, which the swap brought into the live filter
    assert a.filter.z[i] == job.pass3.filter.z[i]
    # the log starts with the parameters as they were
    assert job.log.params0["noise.V"] == float(p["noise.V"])


def test_log_keeps_exact_stamps_and_parameter_changes_across_truncation():
    from flight_state_estimator.core import background_relinearize as bg
    from flight_state_estimator.core.stamps import Stamp

    class Calls:
        def __init__(self):
            self.calls = []

        def on_imu(self, t, v):
            self.calls.append(("imu", t, tuple(v)))

        def on_altitude(self, t, h):
            self.calls.append(("alt", t, h))

        def on_attitude(self, t, th, ph, psi):
            self.calls.append(("att", t, (th, ph, psi)))

        def on_air_data(self, t, V, a, b):
            self.calls.append(("air", t, (V, a, b)))

    log = bg.Log({}, capacity=2)  # grows
    st = Stamp(1_700_000_000_123_456_789)
    log.add(bg.IMU, st, np.arange(6.0))
    log.add(bg.ALT, 2.5, 1000.0)
    log.add_param("noise.V", 1.0)
    log.add(bg.ATT, 3.0, (0.1, 0.2, float("nan")))
    log.add(bg.AIR, 4.0, (50.0, 0.05, 0.01))
    c = Calls()
    assert [log.feed(c, i) for i in range(len(log))] == [True, False, False, False]
    assert c.calls[0][1].ns == st.ns and c.calls[0][2] == tuple(range(6))
    assert c.calls[1] == ("alt", 2.5, 1000.0) and type(c.calls[1][1]) is float
    assert c.calls[2][2][:2] == (0.1, 0.2) and np.isnan(c.calls[2][2][2])
    assert log.params == [(2, "noise.V", 1.0)]
    log.truncate(1)  # the change stays, at the end
    assert len(log) == 1 and log.params == [(1, "noise.V", 1.0)]


def test_a_reference_that_misfits_the_data_is_rejected(flight):
    """A grossly wrong reference (velocity reversed, pitch and roll 100 deg off): the
    relinearized pass fits the measurements worse, so nothing is swapped in and the
    estimate is the single pass's. (A moderately wrong one, u 15 m/s and 20 deg off, still
    fits: NIS/dof 0.66 against the live 0.43; with 80 deg off, 1.44, just under the
    guard's 1.5: it is for gross failures.)"""
    from flight_state_estimator.core import background_relinearize as bg

    _, samples = flight
    real = bg.ReferenceRecorder.reference

    def wrong(self, errors):
        ref = real(self, errors)
        ref.z[:, :3] *= -1.0  # the recorded states the conditional mean is made from
        ref.z[:, 3:5] += np.radians(100.0)
        return ref

    jobs = []

    def watch(i, est):
        if est._job is not None and not jobs:
            jobs.append(est._job)

    bg.ReferenceRecorder.reference = wrong
    try:
        est = _run(samples, _params(), watch)
    finally:
        bg.ReferenceRecorder.reference = real
    job = jobs[0]
    assert job.phase == "rejected", job.nis
    assert job.nis[1] > bg.NIS_RATIO_MAX * max(job.nis[0], 1.0)
    assert est.counters.relinearized == 0 and est.counters.relinearize_rejected == 1
    assert est.relinearization_status() == "running"  # the second round, as misfit
    off = _run(samples, _params(relinearize_after=0.0))
    np.testing.assert_array_equal(est.filter.z, off.filter.z)
    # and the right reference passes the guard with room to spare
    ok = []
    _run(samples, _params(), lambda i, e: ok.append(e._job) if e._job and not ok else None)
    assert ok[0].phase == "swapped" and ok[0].nis[1] < 1.1 * ok[0].nis[0], ok[0].nis


@pytest.mark.parametrize("filt", ["ekf", "joint_ud"])
def test_warm_up_runs_every_step_of_the_background_relinearization(filt):
    """The node's start-up warm-up reaches the swap, so every kernel has run once."""
    from flight_state_estimator.core.estimator import warm_up

    assert warm_up({**pr.defaults(), "filter": filt}) == 1


def _level_program(duration, airframe=None):
    """No maneuvers: wings level at the trim speed and height (small disturbances only)."""
    return sim.Program(base={"V": (airframe or sim.Airframe()).v_trim, "hold": 1.0})


@pytest.mark.parametrize("filt", ["ekf", "joint_ud"])
def test_a_flight_without_maneuvers_does_not_jump_at_the_swap(filt, monkeypatch):
    """Wings level, no excitation: u - bias_V is nearly unobservable, its sigma still the
    prior's. Linearized about the live filter's predicted states (which carry the last
    measurements' noise) the relinearized pass drifted along it and the swap moved bias_V
    by -1.6 (ekf) and -3.0 (joint_ud) sigma here (on 120 s flights up to 9 sigma, and the
    final error -2.8 and -5.2 sigma on average); about the lagged reference's states,
    -0.2 and -0.3. The live filter is the one with the background relinearization off
    until the swap."""
    monkeypatch.setattr(sim, "build_program", _level_program)
    p = _params(filter=filt, relinearize_after=10.0)
    cfg = an.sim_config(p, 2, 15.5)  # the swap at 15 s (relinearize_speed 3)
    cfg.disturbance = sim.default_disturbance(0.5)
    samples = an.samples_from_simulation(sim.simulate_flight(cfg))
    on, off = FlightEstimator(p), FlightEstimator(dict(p, relinearize_after=0.0))
    sq_on = Sequencer(on, float(p["reorder_window"]))
    sq_off = Sequencer(off, float(p["reorder_window"]))
    for s in samples:
        sq_on.push(s)
        sq_off.push(s)
        if on.counters.relinearized:
            break
    assert on.counters.relinearized == 1
    i = AUG_INDEX["bias_V"]
    jump = (on.filter.z[i] - off.filter.z[i]) / np.sqrt(off.filter.variance()[i])
    assert abs(jump) < 1.0, jump
