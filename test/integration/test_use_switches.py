"""Per-channel use switches ``use.<channel>`` (h, V, alpha, beta, theta, phi).

A channel switched off is not used: its measurements enter as not measured, exactly as a
NaN in the data would (the same estimates, byte for byte), and are counted; a message left
with no channel is dropped as ``switched_off`` (a note in the verdict, not a suspect
share). The instrument errors only that channel informs keep their prior. The estimator
starts without a kind whose channels are all off, and the switches work live.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from replay_util import rewrite

from flight_state_estimator.core.estimator import FlightEstimator
from flight_state_estimator.core.names import OUTPUT_NAMES
from flight_state_estimator.core.sequencer import Sequencer
from flight_state_estimator.params import schema
from flight_state_estimator.replay import pipeline as replay
from flight_state_estimator.replay.errors import ReplayError
from flight_state_estimator.sim import analysis
from flight_state_estimator.sim import sensors as sim


def _run(bag, out, params=None):
    return replay.replay_bag(bag, out, params or {}, report=False, write_bag=False)


def test_use_parameters_are_live_bools():
    for ch in OUTPUT_NAMES:
        spec = schema.PARAMETERS[f"use.{ch}"]
        assert spec.type is bool and spec.default is True and spec.live
    with pytest.raises(schema.ParameterError):
        schema.validate("use.alpha", 0)


def test_switched_off_equals_not_measured(sim_bag, tmp_path):
    """use.alpha false gives the estimates of the same data with every alpha NaN."""
    def no_alpha(arrays):
        arrays["air_data"]["values"][:, 1] = math.nan

    nan_bag = rewrite(sim_bag, tmp_path / "nan_alpha", no_alpha)
    a = _run(nan_bag, tmp_path / "a")
    b = _run(sim_bag, tmp_path / "b", {"use.alpha": False})
    assert (tmp_path / "a" / "estimates.csv").read_bytes() == (
        tmp_path / "b" / "estimates.csv").read_bytes()
    n_air = a["messages"]["air_data"]
    # counted: every alpha not used
    assert b["skipped"]["alpha_switched_off"] == n_air
    assert "alpha_switched_off" not in a["skipped"]
    assert b["accounting"] == a["accounting"]


def test_switched_off_vane_errors_keep_their_prior(sim_bag, tmp_path):
    s = _run(sim_bag, tmp_path / "o", {"use.alpha": False, "use.beta": False})
    p = schema.defaults()
    for name in ("bias_alpha", "scale_alpha", "bias_beta", "scale_beta"):
        assert s["final"][name] == p[f"initial.{name}"]
        assert s["sigma"][name] == pytest.approx(p[f"prior_sigma.{name}"], rel=1e-12)
    # the others are still estimated
    assert s["sigma"]["bias_V"] < p["prior_sigma.bias_V"]
    assert s["channels"].get("alpha", {}).get("updates", 0) == 0
    assert s["channels"]["V"]["updates"] > 0
    for acc in s["accounting"].values():
        assert acc["messages"] == acc["used"] + sum(acc["dropped"].values())


def test_altitude_switched_off_starts_without_it(sim_bag, tmp_path):
    s = _run(sim_bag, tmp_path / "o", {"use.h": False})
    n = s["messages"]["altitude"]
    assert s["accounting"]["altitude"] == {"messages": n, "used": 0,
                                           "dropped": {"switched_off": n},
                                           "missing_estimated": 0}
    assert s["skipped"]["h_switched_off"] == n
    p = schema.defaults()
    assert s["final"]["bias_h"] == p["initial.bias_h"]  # not observed: its prior value
    assert s["final"]["static_alpha"] == p["initial.static_alpha"]
    assert s["sigma"]["static_alpha"] == pytest.approx(p["prior_sigma.static_alpha"], rel=1e-12)
    assert s["sigma"]["h"] > 100.0  # h is not measured: unknown
    # switched off on purpose: a note, not a suspect share of unused messages
    assert not any("altitude" in r and lv != "note"
                   for r, lv in zip(s["verdict"]["reasons"], s["verdict"]["levels"],
                                    strict=True))
    assert any("switched off" in r for r in s["verdict"]["reasons"])
    assert s["estimates"] > 0


def test_airspeed_switched_off_cannot_start(sim_bag, tmp_path):
    with pytest.raises(ReplayError, match=r"use\.V is false"):
        _run(sim_bag, tmp_path / "o", {"use.V": False})


@pytest.fixture(scope="module")
def samples():
    res = sim.simulate_flight(sim.SimConfig(duration=12.0, seed=4))
    return analysis.samples_from_simulation(res)


def test_switch_works_live(samples):
    p = dict(schema.defaults(), relinearize_after=0.0)
    est = FlightEstimator(p)
    seq = Sequencer(est, float(p["reorder_window"]))
    third = len(samples) // 3
    beta_ch = OUTPUT_NAMES.index("beta")

    def beta_updates():
        return int(est.health.table[beta_ch][0])

    for s in samples[:third]:
        seq.push(s)
    before = beta_updates()
    assert before > 0
    est.set_param("use.beta", False)
    updates = dict(est.counters.updates)
    for s in samples[third : 2 * third]:
        seq.push(s)
    assert beta_updates() == before  # no beta update while off
    n_air = sum(1 for s in samples[third : 2 * third] if s.kind == "air_data")
    assert est.counters.skipped["beta_switched_off"] == n_air
    assert est.counters.updates["air_data"] > updates["air_data"]  # V and alpha still used
    est.set_param("use.beta", True)
    for s in samples[2 * third :]:
        seq.push(s)
    assert beta_updates() > before  # used again
    assert np.isfinite(est.filter.z).all()
