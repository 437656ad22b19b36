"""FlightEstimator + Sequencer: recovery on a synthetic flight, ordering, bad input, time jumps."""

import math
import random

import numpy as np
import pytest
from synthetic import flight

from flight_state_estimator.core.estimator import FlightEstimator
from flight_state_estimator.core.names import AUG_INDEX, ERROR_NAMES
from flight_state_estimator.core.sequencer import Sample, Sequencer
from flight_state_estimator.params import schema as params


def _run(samples, **overrides):
    prm = params.defaults()
    prm.update(overrides)
    est = FlightEstimator(prm)
    rows = []
    seq = Sequencer(est, prm["reorder_window"], on_estimate=rows.append)
    for s in samples:
        seq.push(s)
    return est, seq, rows


@pytest.fixture(scope="module")
def short_flight():
    return flight(duration=12.0, seed=3)


@pytest.mark.parametrize("filt", ["joint", "joint_ud", "ekf"])
def test_errors_recovered_within_sigma(short_flight, filt):
    samples, truth = short_flight
    est, seq, rows = _run(samples, filter=filt)
    e = rows[-1]
    sig = e.sigma()
    assert np.all(np.isfinite(e.z))
    for name in ("bias_q", "bias_p", "bias_V", "bias_alpha", "bias_theta"):
        i = AUG_INDEX[name]
        err = e.z[i] - truth["errors"][name]
        assert abs(err) < 4 * sig[i], (filt, name, e.z[i], sig[i])
        # and the estimate is informative (sigma well below the prior)
        assert sig[i] < 0.5 * params.defaults()["prior_sigma." + name]
    # altitude bias is not identifiable without a known initial altitude: sigma stays at prior
    i = AUG_INDEX["bias_h"]
    assert sig[i] > 0.9 * params.defaults()["prior_sigma.bias_h"]
    assert len(rows) == sum(1 for s in samples if s.kind == "imu")  # measurements come first


def test_arrival_order_within_window_does_not_change_estimate(short_flight):
    samples, _ = short_flight
    samples = samples[:1200]
    est_a, _, _ = _run(samples, filter="joint")
    # delay each measurement by up to 20 ms (within the 50 ms window)
    rng = random.Random(5)
    t_end = samples[-1].stamp - 0.1  # the tail stays in order so that nothing is left queued
    keyed = [
        (s.stamp + (rng.uniform(0, 0.02) if s.kind != "imu" and s.stamp < t_end else 0.0), i, s)
        for i, s in enumerate(samples)
    ]
    shuffled = [s for _, _, s in sorted(keyed)]
    assert shuffled != samples
    est_b, seq_b, _ = _run(shuffled, filter="joint")
    assert seq_b.stats.reordered > 0
    assert est_a.counters == est_b.counters
    assert est_b.filter.counters == est_a.filter.counters
    assert est_b.filter.process is est_b.model  # restore keeps the live model (noise changes)
    za, zb = est_a.filter.z, est_b.filter.z
    assert np.allclose(za, zb, rtol=1e-9, atol=1e-12)
    assert np.allclose(est_a.filter.covariance(), est_b.filter.covariance(), rtol=1e-9, atol=1e-15)


def test_late_beyond_window_is_dropped_and_counted(short_flight):
    samples, _ = short_flight
    samples = list(samples[:800])
    late = next(s for s in samples[400:] if s.kind == "air_data")
    samples.remove(late)
    samples.insert(700, late)  # ~0.3 s late
    _, seq, _ = _run(samples)
    assert seq.stats.rejected["air_data"].get("late") == 1


def test_bad_values_rejected_counted_estimate_finite(short_flight):
    samples, _ = short_flight
    samples = list(samples[:1000])
    bad = [
        Sample("imu", samples[500].stamp + 1e-4, (math.nan, 0, 0, 0, 0, 0)),
        Sample("imu", samples[500].stamp + 2e-4, (0, 0, math.inf, 0, 0, 0)),
        Sample("imu", samples[500].stamp + 3e-4, (0, 0, -9.8, 1e3, 0, 0)),
        Sample("air_data", samples[500].stamp, (math.inf, 0.0, 0.0)),
        Sample("air_data", samples[500].stamp, (-5.0, 0.0, 0.0)),
        Sample("altitude", samples[500].stamp, (math.nan,)),
        Sample("attitude", samples[500].stamp, (0.1, math.nan, 0.0)),
    ]
    stream = samples[:501] + bad + samples[501:]
    est, seq, rows = _run(stream)
    r = seq.stats.rejected
    assert r["imu"] == {"non_finite": 2, "out_of_range": 1}
    assert r["air_data"] == {"non_finite": 1, "out_of_range": 1}
    assert r["altitude"] == {"non_finite": 1} and r["attitude"] == {"non_finite": 1}
    assert np.all(np.isfinite(rows[-1].z))


def test_nan_channel_means_not_measured(short_flight):
    samples, _ = short_flight
    stream = [
        Sample(s.kind, s.stamp, (s.values[0], math.nan, math.nan)) if s.kind == "air_data" else s
        for s in samples[:1500]
    ]
    est, seq, _ = _run(stream)
    assert seq.stats.rejected_total("air_data") == 0
    assert est.counters.updates["air_data"] > 0
    # alpha bias unobservable without alpha: stays at its prior sigma
    i = AUG_INDEX["bias_alpha"]
    assert est.filter.sigma()[i] == pytest.approx(params.defaults()["prior_sigma.bias_alpha"], rel=0.01)


def test_duplicates_counted(short_flight):
    samples, _ = short_flight
    stream = list(samples[:300])
    stream.insert(200, stream[199])
    _, seq, _ = _run(stream)
    kind = stream[199].kind
    assert seq.stats.rejected[kind].get("duplicate") == 1


@pytest.mark.parametrize("policy", ["reset", "hold"])
def test_time_jump_backwards(short_flight, policy):
    samples, _ = short_flight
    first = samples[:1000]
    events = []
    prm = params.defaults()
    prm["time_jump_policy"] = policy
    est = FlightEstimator(prm)
    seq = Sequencer(est, prm["reorder_window"], on_event=lambda k, m: events.append((k, m)))
    for s in first + first:  # the bag loops
        seq.push(s)
    assert seq.stats.time_jumps == 1 and events and events[0][0] == "time_jump"
    if policy == "reset":
        assert seq.stats.resets == 1 and est.initialized
        assert seq.stats.processed["imu"] == 2 * sum(s.kind == "imu" for s in first)
    else:
        assert seq.stats.resets == 0
        rej = seq.stats.rejected["imu"]
        # the last repeated sample has the newest stamp again: a duplicate
        assert rej.get("time_jump_hold", 0) + rej.get("duplicate", 0) == sum(
            s.kind == "imu" for s in first
        )


def test_imu_gap_coasts_and_is_counted(short_flight):
    samples, _ = short_flight
    t_gap = samples[0].stamp + 4.0
    stream = [s for s in samples[:2400] if not (s.kind == "imu" and t_gap <= s.stamp < t_gap + 0.5)]
    est, seq, rows = _run(stream)
    assert est.counters.imu_gaps == 1
    assert est.counters.longest_imu_gap_s == pytest.approx(0.505, abs=1e-6)
    assert np.all(np.isfinite(rows[-1].z))


def test_fixed_error_held_and_live_toggle(short_flight):
    samples, _ = short_flight
    est, seq, rows = _run(samples[:1500], **{"estimate.bias_q": False, "initial.bias_q": 0.001})
    i = AUG_INDEX["bias_q"]
    assert est.filter.z[i] == 0.001 and est.filter.sigma()[i] == 0.0
    est.set_param("estimate.bias_q", True)
    assert est.filter.sigma()[i] == pytest.approx(params.defaults()["prior_sigma.bias_q"])
    for s in samples[1500:3000]:
        seq.push(s)
    assert est.filter.z[i] != 0.001


def test_corrected_imu_removes_errors(short_flight):
    samples, truth = short_flight
    _, _, rows = _run(samples)
    e = rows[-1]
    z = e.z
    b = z[6:12]
    s = z[12:18]
    assert np.allclose(e.imu_corrected, (e.imu_meas - b) / (1 + s))
    assert np.allclose(e.imu_corrected_cov, e.imu_corrected_cov.T)
    assert np.all(np.linalg.eigvalsh(e.imu_corrected_cov) > 0)
    assert set(ERROR_NAMES) <= set(AUG_INDEX)


def test_estimate_covariance_is_never_stale(short_flight):
    samples, _ = short_flight
    est, _, rows = _run(samples[:400])
    e = rows[-1]
    assert np.allclose(e.P, est.filter.covariance())  # valid: nothing changed since
    old = rows[-5]
    with pytest.raises(RuntimeError):
        old.P  # noqa: B018 - the estimator moved on: refuse, never another step's covariance
