"""The input screening and the sequencer's fault mechanisms, on plain samples (no bags).

core/screen.py (stuck and spiking IMU samples, plausibility), core/sequencer.py (bad stamps,
the hold for jittered arrival, late estimates, messages missing from a stream), and the
estimator's forward time jump (every input silent, then ahead) against an IMU gap (the
aiding goes on).
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from flight_state_estimator.core import screen as sc
from flight_state_estimator.core import sequencer
from flight_state_estimator.core.estimator import FlightEstimator
from flight_state_estimator.core.sequencer import RateWatch, Sequencer, check
from flight_state_estimator.params import schema as params
from flight_state_estimator.sim import analysis
from flight_state_estimator.sim import sensors as sim

NOISE = np.array([0.05, 0.05, 0.05, 0.002, 0.002, 0.002])


def _noisy(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    base = np.array([0.5, 0.0, -9.8, 0.0, 0.02, 0.0])
    return [base + rng.normal(0.0, 1.0, 6) * NOISE * 0.5 for _ in range(n)]


def test_a_repeated_sample_is_stuck_once_the_sensor_is_alive():
    s = sc.ImuScreen(NOISE)
    xs = _noisy(40)
    assert all(s.check(x) is None for x in xs)
    assert [s.check(xs[-1]) for _ in range(5)] == ["stuck"] * 5
    assert s.check(xs[0]) is None and s.after_stuck == 5  # back: the run before it
    assert s.check(xs[1]) is None and s.after_stuck == 0


def test_a_source_that_repeats_from_the_start_is_taken_as_it_is():
    s = sc.ImuScreen(NOISE)
    x = np.array([0.49, 0.0, -9.79, 0.0, 0.0, 0.0])
    assert all(s.check(x) is None for _ in range(100))  # a noiseless simulation


def test_spikes_are_dropped_and_a_change_of_level_is_not():
    s = sc.ImuScreen(NOISE)
    xs = _noisy(300)
    for x in xs[:200]:
        assert s.check(x) is None
    spike = xs[200].copy()
    spike[2] += 50.0
    assert s.check(spike) == "spike"
    assert s.check(xs[201]) is None  # the next sample is fine
    rate = xs[202].copy()
    rate[4] += 2.0
    assert s.check(rate) == "spike"
    assert s.check(xs[203]) is None
    step = [x + np.array([0.0, 0.0, 5.0, 0.0, 0.0, 0.0]) for x in xs[204:211]]
    got = [s.check(x) for x in step]
    assert got[: sc.SPIKE_RUN] == ["spike"] * sc.SPIKE_RUN and got[sc.SPIKE_RUN:] == [None] * 4
    huge = xs[211].copy()
    huge[0] = 200.0
    assert s.check(huge) == "spike"  # beyond 15 g, whatever came before
    assert s.check(xs[212], rebase=True) is None


def test_the_screen_passes_a_simulated_flight_and_an_attas_like_maneuver():
    res = sim.simulate_flight(sim.SimConfig(duration=70.0, seed=8))
    s = sc.ImuScreen(NOISE)
    meas = res.samples["imu"]["meas"]
    assert [s.check(m) for m in meas].count(None) == meas.shape[0]
    # a sharp elevator doublet at 25 Hz: q steps by 0.05 rad/s, az by 2 m/s^2 per sample
    s = sc.ImuScreen(NOISE)
    rng = np.random.default_rng(2)
    for k in range(500):
        x = np.array([0.4, 0.0, -9.7, 0.0, 0.0, 0.0]) + rng.normal(0, 0.01, 6)
        phase = (k // 12) % 4
        x[4] += (0.05, 0.1, 0.05, 0.0)[phase] * (1 if k % 48 < 24 else -1)
        x[2] += (0.0, 2.0, 0.0, -2.0)[phase]
        assert s.check(x) is None, k


def test_state_round_trip():
    s = sc.ImuScreen(NOISE)
    for x in _noisy(30):
        s.check(x)
    st = s.state()
    a = [s.check(x) for x in _noisy(10, seed=1)]
    s.set_state(st)
    assert [s.check(x) for x in _noisy(10, seed=1)] == a
    p = sc.Plausibility()
    p.add_imu(-9.8)
    p.add_air(60.0, 3.0, math.nan, 5.0)
    q = sc.Plausibility()
    q.set_state(p.state())
    assert q.summary() == p.summary()
    assert q.summary()["alpha_out_share"] == 1.0 and math.isnan(q.summary()["beta_out_share"])


@pytest.mark.parametrize(("stamp", "reason"), [(0.0, "bad_stamp"), (-3.0, "bad_stamp"),
                                               (math.inf, "bad_stamp"), (1e-9, None)])
def test_stamps_after_1970_only(stamp, reason):
    assert check("imu", stamp, (0.0, 0.0, -9.8, 0.0, 0.0, 0.0)) == reason


def test_rate_watch_counts_holes_in_a_stream():
    w = RateWatch()
    t = [k * 0.005 for k in range(1, 200)]
    lost = set(random.Random(1).sample(range(20, 190), 15))
    for k, tk in enumerate(t):
        if k not in lost:
            w.add(tk)
    assert w.missing == 15
    w.add(t[-1] + 30.0)  # a 30 s silence: a gap, not losses
    assert w.missing == 15
    r = RateWatch()
    order = list(range(1, 200))
    for i in range(10, 190, 10):  # one message in ten arrives after the next one
        order[i], order[i + 1] = order[i + 1], order[i]
    for k in order:
        r.add(k * 0.005)
    assert r.missing == 0


def _through_a_queue(sends, depth: int, service: float):
    """What a reader with a KEEP_LAST queue of ``depth`` takes from ``sends`` ((send time,
    item) in send order) when taking one item costs ``service`` s: [(item, take time)];
    when the queue is full the oldest is dropped (a best-effort DDS reader's history)."""
    from collections import deque

    q: deque = deque()
    taken = []
    free = 0.0

    def drain(until: float) -> None:
        nonlocal free
        while q and max(free, q[0][0]) <= until:
            t_in, item = q.popleft()
            at = max(free, t_in)
            taken.append((item, at))
            free = at + service

    for t_send, item in sends:
        drain(t_send)
        q.append((t_send, item))
        if len(q) > depth:
            q.popleft()
    drain(math.inf)
    return taken


def _burst_sends(stamps, at: int, held: int, spacing: float):
    """A stream stamped ``stamps``, sent on time except messages at..at+held (held back,
    then sent ``spacing`` s apart when the last of them is due; those due meanwhile follow
    them): [(send time, index)] in send order."""
    sends, t_free = [], -math.inf
    for k, stamp in enumerate(stamps):
        if at <= k < at + held:
            t_send = stamps[at + held - 1] + (k - at) * spacing
        else:
            t_send = max(stamp, t_free)
        t_free = t_send + (spacing if t_send > stamp else 0.0)
        sends.append((t_send, k))
    return sends


def test_rate_watch_counts_a_burst_lost_in_a_queue():
    """A 1 kHz stream stalls for 10 s and flushes its 10,000 messages back to back into a
    reader that keeps the newest 1,000 and takes one per 100 us: the holes in its stamps
    are up to seconds long, and the arrival times tell they were lost, not silent."""
    stamps = [100.0 + k * 1e-3 for k in range(30_000)]
    taken = _through_a_queue(_burst_sends(stamps, 5_000, 10_000, 20e-6), 1000, 100e-6)
    lost = len(stamps) - len(taken)
    assert 5_000 < lost < 9_900  # a real loss, and not of everything
    w, blind = RateWatch(), RateWatch()
    for k, arrived in taken:
        stamp = stamps[k]
        w.add(stamp, 0.1, arrived, 10.0)
        blind.add(stamp, 0.1)  # no arrival times: only the short holes
    assert abs(w.missing - lost) <= 0.02 * lost, (w.missing, lost)
    assert blind.missing < 0.5 * lost, (blind.missing, lost)  # what was missed before


def test_rate_watch_a_silence_and_a_clock_jump_are_not_losses():
    period = 1e-3
    # a real silence: 0.5 s of no stamps and no arrivals (a sensor that stopped)
    w = RateWatch()
    t = [100.0 + k * period for k in range(3000)]
    stream = [(tk, tk + 0.002) for k, tk in enumerate(t) if not 1000 <= k < 1500]
    for stamp, arrived in stream:
        w.add(stamp, 0.1, arrived, 10.0)
    assert w.missing == 0
    # the same silence met in a backlog the receiver takes back to back is a loss to it
    b = RateWatch()
    for i, (stamp, _) in enumerate(stream):
        b.add(stamp, 0.1, 200.0 + i * 1e-5, 10.0)
    assert b.missing == 500
    # a clock jump forward: stamps 30 s ahead, arrival on time; then one message lost
    j = RateWatch()
    for k in range(2000):
        stamp = 100.0 + k * period + (30.0 if k >= 1000 else 0.0)
        if k != 1500:
            j.add(stamp, 0.1, 100.0 + k * period, 10.0)
    assert j.missing == 1  # the jump is not a loss, nor a new period
    # shorter than time_jump_forward, and the same hole with a lower time_jump_forward
    for jump, expect in ((10.0, 5000), (2.0, 0)):
        r = RateWatch()
        for k in range(2000):
            r.add(100.0 + k * period + (5.0 if k >= 1000 else 0.0), 0.1,
                  100.0 + k * period, jump)
        assert r.missing == expect, (jump, r.missing)


def test_the_sequencer_counts_a_burst_lost_before_it(samples):
    """The sequencer gets the arrival times (Sequencer.push(sample, arrived)): a simulated
    flight whose IMU is held back for 3 s and flushed through a queue of 100; the aiding
    on time. What the queue dropped is missing_estimated, within 2 %."""
    imu = [s for s in samples if s.kind == "imu"]
    period = imu[1].stamp - imu[0].stamp
    taken = _through_a_queue(_burst_sends([s.stamp for s in imu], 400, 600, 20e-6), 100,
                             1e-3)
    lost = len(imu) - len(taken)
    assert lost > 300
    arrivals = [(t, imu[k]) for k, t in taken]
    arrivals += [(s.stamp, s) for s in samples if s.kind != "imu"]
    arrivals.sort(key=lambda x: x[0])
    p = params.defaults()
    seq = Sequencer(FlightEstimator(p), float(p["reorder_window"]))
    for t, s in arrivals:
        seq.push(s, t)
    seq.flush()
    assert abs(seq.stats.missing["imu"] - lost) <= 0.02 * lost, (seq.stats.missing, lost)
    assert seq.stats.missing["air_data"] == 0
    assert seq.stats.received["imu"] == len(taken)
    assert period == pytest.approx(1 / 200, abs=1e-6)
    blind = Sequencer(FlightEstimator(p), float(p["reorder_window"]))
    for _, s in arrivals:
        blind.push(s)
    assert blind.stats.missing["imu"] < 0.5 * lost


@pytest.fixture(scope="module")
def samples():
    res = sim.simulate_flight(sim.SimConfig(duration=8.0, seed=6))
    return analysis.samples_from_simulation(res)


def _run(samples, **kw):
    p = params.defaults()
    est = FlightEstimator(p)
    got = []
    seq = Sequencer(est, float(p["reorder_window"]), on_estimate=lambda e: got.append(e),
                    **kw)
    for s in samples:
        seq.push(s)
    seq.flush()
    return seq, est, got


def test_the_hold_puts_a_jittered_imu_back_in_order(samples):
    ref_seq, _, ref = _run(samples)
    rng = random.Random(5)
    key = [(s.stamp + (rng.uniform(0, 0.03) if s.kind == "imu" else 0.0), i)
           for i, s in enumerate(samples)]
    arrival = [samples[i] for _, i in sorted(key)]
    seq, est, got = _run(arrival)
    assert seq.stats.held_episodes == 1 and 0.0 < seq.stats.hold_max_s <= 0.05
    t = [e.t for e in got]
    assert t == sorted(t) and len(t) >= len(ref) - 10  # only those before the hold started
    assert seq.stats.unreported == len(ref) - len(t)
    assert seq.stats.reordered < 20  # re-sequenced only until the hold took over
    np.testing.assert_allclose(got[-1].z, ref[-1].z, rtol=0, atol=1e-6)
    # without the hold: re-sequencing throughout, the late samples' estimates not reported
    seq2, _, got2 = _run(arrival, hold=False)
    assert seq2.stats.reordered > 200 and seq2.stats.unreported > 200
    assert len(got2) + seq2.stats.unreported == len(ref)
    # report_late: every IMU sample's estimate, once (out of order where late)
    seq3, _, got3 = _run(arrival, hold=False, report_late=True)
    assert sorted(e.stamp_ns for e in got3) == sorted(e.stamp_ns for e in ref)
    assert seq3.stats.late_reported > 200 and seq3.stats.unreported == 0


def test_the_hold_ends_when_the_jitter_does(samples, monkeypatch):
    monkeypatch.setattr(sequencer, "HOLD_QUIET", 3.0)
    rng = random.Random(2)
    cut = samples[0].stamp + 1.0
    key = [(s.stamp + (rng.uniform(0, 0.02) if s.kind == "imu" and s.stamp < cut else 0.0), i)
           for i, s in enumerate(samples)]
    seq, _, got = _run([samples[i] for _, i in sorted(key)])
    assert seq.stats.held_episodes == 1 and seq.stats.hold_s == 0.0  # over after 3 s quiet
    assert seq.held == 0
    t = [e.t for e in got]
    assert t == sorted(t)


def _shift(samples, at: float, offset: float, kinds=("imu", "air_data", "altitude",
                                                      "attitude"), drop: float = 0.0):
    t0 = samples[0].stamp
    out = []
    for s in samples:
        if t0 + at <= s.stamp < t0 + at + drop and s.kind in kinds:
            continue
        if s.stamp >= t0 + at:
            s = s._replace(stamp=s.stamp + offset)
        out.append(s)
    return out


def test_forward_jump_of_every_input_against_an_imu_gap(samples):
    events = []
    p = params.defaults()
    est = FlightEstimator(p)
    seq = Sequencer(est, 0.05, on_event=lambda k, t: events.append((k, t)))
    for s in _shift(samples, 4.0, 120.0):
        seq.push(s)
    assert est.counters.restarts == {"time_jump_forward": 1}
    assert est.counters.time_jumps_forward == 1 and est.counters.imu_gaps == 0
    assert [k for k, _ in events] == ["time_jump"] and "jumped forward 120" in events[0][1]
    # the IMU alone silent for 20 s, the aiding going on: a gap
    est = FlightEstimator(p)
    seq = Sequencer(est, 0.05)
    for s in _shift(samples, 4.0, 0.0, kinds=("imu",), drop=2.0):
        seq.push(s)
    assert est.counters.restarts == {"gap": 1}
    # every input silent for 2 s (under time_jump_forward): a gap too
    est = FlightEstimator(p)
    seq = Sequencer(est, 0.05)
    for s in _shift(samples, 4.0, 0.0, drop=2.0):
        seq.push(s)
    assert est.counters.restarts == {"gap": 1}
