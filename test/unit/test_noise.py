"""The measurement-noise estimate (core/noise.py): its prior counts as updates."""

from __future__ import annotations

import numpy as np
import pytest

from flight_state_estimator.core.noise import FLOOR, NoiseEstimator


def _feed(est: NoiseEstimator, n: int, r_true: float, s_of_r, rng,
          state_part: bool = True) -> None:
    """n updates of channel 0 with the filter's S = s_of_r(R) computed from the estimate in
    use (as the estimator does) and innovations of variance M + r_true, M = S - R the
    state's part (``state_part`` False: innovations of variance r_true alone, smaller than
    the state's uncertainty predicts)."""
    ch = np.array([0])
    for _ in range(n):
        r = float(est.variance()[0])
        s = s_of_r(r)
        nu = rng.normal(0.0, np.sqrt((s - r if state_part else 0.0) + r_true))
        est.add(ch, np.array([nu]), np.array([s]), np.array([r]))


def test_the_prior_weighs_as_many_updates_as_configured():
    """After n0 updates of a channel whose noise is far below the configured one, the
    estimate sits about halfway (in variance) between the two: the prior counts as n0
    updates even while the updates' 1/S^2 weights grow as the estimate falls."""
    rng = np.random.default_rng(7)
    prior, true, n0 = 1.0, 1e-3, 20.0
    est = NoiseEstimator(np.array([prior]), n0, window=1e9)
    _feed(est, int(n0), true, lambda r: r, rng)
    assert est.variance()[0] == pytest.approx(0.5 * (prior + true), rel=0.05)
    _feed(est, 380, true, lambda r: r, rng)  # 400 updates: the data dominate
    assert est.variance()[0] == pytest.approx((n0 * prior + 400 * true) / (n0 + 400), rel=0.1)


def test_an_update_counts_by_the_share_of_noise_in_its_innovation_variance():
    """Updates whose S is 10 R (mostly the state's uncertainty) count as 1/100 of an update
    each: 200 of them move the estimate a tenth of the way that 20 with S = R do."""
    rng = np.random.default_rng(11)
    prior, true, n0 = 1.0, 1e-2, 20.0
    est = NoiseEstimator(np.array([prior]), n0, window=1e9)
    _feed(est, 200, true, lambda r: 10.0 * r, rng)
    assert est.samples()[0] == pytest.approx(2.0, rel=1e-6)
    assert est.variance()[0] > 0.8 * prior  # 20 updates with S = R: about 0.5


def test_many_updates_find_the_noise_and_the_floor_holds():
    rng = np.random.default_rng(8)
    est = NoiseEstimator(np.array([1.0, 1.0]), 20.0, window=1e9)
    _feed(est, 20000, 4.0, lambda r: r, rng)  # 2 x the configured sigma
    assert est.variance()[0] == pytest.approx(4.0, rel=0.05)
    assert est.variance()[1] == 1.0  # never updated: the prior
    low = NoiseEstimator(np.array([1.0]), 20.0, window=1e9)
    _feed(low, 2000, 0.0, lambda r: r + 0.5, rng, state_part=False)  # M explains all
    # far below the configured, never below the floor (the updates count less as R falls
    # under M: the estimate settles a little above the floor)
    assert FLOOR * 1.0 <= low.variance()[0] < 2.0 * FLOOR


def test_state_round_trip():
    rng = np.random.default_rng(9)
    est = NoiseEstimator(np.array([1.0]), 20.0, window=100.0)
    _feed(est, 50, 0.25, lambda r: r, rng)
    saved, v = est.state(), est.variance().copy()
    _feed(est, 50, 9.0, lambda r: r, rng)
    est.set_state(saved)
    assert est.variance() == pytest.approx(v)
