"""The verdict (core/verdict.py): each criterion on facts that trigger it and on facts that
do not; the innovation statistics (core/health.py) it is judged on; the accounting."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flight_state_estimator.core import verdict as vd
from flight_state_estimator.core.health import InnovationHealth


def _channel(n: int = 600, rejected: int = 0, nis: float = 1.0, tau: float = 1.0) -> dict:
    return {"updates": n, "rejected": rejected, "rejected_fraction": rejected / n,
            "outside_95": 0.05, "nis": nis, "tau": tau, "bins": 25}


def _facts(**over) -> vd.Facts:
    f = vd.Facts(initialized=True, channels={"V": _channel(), "h": _channel()},
                errors={"bias_V": (0.5, 0.0, 3.0, True), "bias_h": (3.0, 0.0, 20.0, True)},
                noise={"V": (0.3, 0.3)})
    for k, v in over.items():
        setattr(f, k, v)
    return f


def _levels(f: vd.Facts) -> dict[str, str]:
    return {text: level for level, text in vd.judge(f).findings}


def test_a_clean_flight_is_ok():
    v = vd.judge(_facts())
    assert v.status == "ok" and v.reasons == []
    assert v.as_dict() == {"status": "ok", "reasons": [], "levels": []}


def test_no_estimate_fails():
    assert vd.judge(_facts(initialized=False)).status == "failed"


@pytest.mark.parametrize(("rejected", "status"), [(20, "ok"), (40, "suspect"), (400, "failed")])
def test_gated_share_of_a_channel(rejected, status):
    f = _facts(channels={"V": _channel(rejected=rejected)})
    assert vd.judge(f).status == status


def test_few_updates_are_not_judged():
    f = _facts(channels={"V": _channel(n=20, rejected=15, nis=9.0, tau=50.0)})
    assert vd.judge(f).status == "ok"


@pytest.mark.parametrize(("nis", "level"), [(1.0, None), (2.5, "suspect"), (0.05, "note")])
def test_nis_of_a_channel(nis, level):
    found = [lv for text, lv in _levels(_facts(channels={"V": _channel(nis=nis)})).items()
             if "predicted variance" in text]
    assert found == ([] if level is None else [level])


@pytest.mark.parametrize(("tau", "nis", "status"), [
    (1.2, 1.0, "ok"), (4.9, 1.0, "ok"), (8.0, 1.0, "suspect"),
    (4.0, 1.5, "suspect"),  # 6 times the predicted variance over 1 s
    (10.0, 0.05, "ok"),  # correlated, but half the predicted variance over 1 s: a note
    (10.0, 0.4, "ok"),  # 4 times the predicted over 1 s: a note, up to 2x too small
])
def test_correlated_innovations(tau, nis, status):
    v = vd.judge(_facts(channels={"alpha": _channel(tau=tau, nis=nis)}))
    assert v.status == status
    if status == "suspect":
        assert "correlated" in v.reasons[0]
        assert f"{math.sqrt(tau * nis):.1f}x" in v.reasons[0]
    noted = [r for lv, r in v.findings if lv == "note" and "correlated" in r]
    assert len(noted) == (1 if status == "ok" and tau > vd.TAU_SUSPECT else 0)
    if noted:
        assert ("2.0x too small" in noted[0]) if tau * nis > 1.0 else ("cover" in noted[0])


@pytest.mark.parametrize(("value", "status"), [(10.0, "ok"), (18.0, "suspect"), (35.0, "failed")])
def test_an_error_far_beyond_its_prior(value, status):
    v = vd.judge(_facts(errors={"bias_V": (value, 0.0, 3.0, True)}))
    assert v.status == status
    # a held error is not judged
    assert vd.judge(_facts(errors={"bias_V": (value, 0.0, 3.0, False)})).status == "ok"


def test_restarts_gaps_and_maneuvers():
    gap = vd.judge(_facts(restarts={"gap": 1}, restart_events=[(31.0, "gap")], t0=1.0,
                         longest_gap_s=30.0))
    assert gap.status == "ok"
    assert any("gap" in r and "bridged" in r and "30.0 s" in r for r in gap.reasons)
    man = vd.judge(_facts(restarts={"maneuver": 1}))
    assert man.status == "ok" and "2 maneuvers" in man.reasons[0]
    lock = vd.judge(_facts(restarts={"lockout:V": 2}, restart_events=[(5.0, "lockout:V")]))
    assert lock.status == "suspect" and lock.reasons[0].startswith("V: gated for too long")


@pytest.mark.parametrize(("jump", "status"), [(1.0, "ok"), (4.0, "suspect")])
def test_a_jump_at_the_background_swap(jump, status):
    assert vd.judge(_facts(swap_jumps=[(45.0, "bias_V", jump)])).status == status


def test_the_offline_relinearized_pass_far_from_the_first():
    ok = vd.judge(_facts(relinearized_moves=[("bias_V", 1.5), ("static_alpha", 2.9)]))
    assert ok.status == "ok"
    v = vd.judge(_facts(relinearized_moves=[("bias_V", 2.9), ("static_alpha", 6.2),
                                            ("bias_az", 3.1)]))
    assert v.status == "suspect"
    assert "moved static_alpha by 6.2, bias_az by 3.1 combined sigmas from the first" in (
        v.reasons[0])


def test_a_swap_names_every_error_it_moved():
    v = vd.judge(_facts(swap_jumps=[(45.0, "static_alpha", 9.9), (45.0, "bias_V", 7.1),
                                    (45.0, "bias_alpha", 3.2), (60.0, "w", 1.0)]))
    found = [r for r in v.reasons if "relinearization" in r]
    assert len(found) == 1  # one finding per swap; the one at 60 s moved nothing much
    assert "static_alpha by 9.9, bias_V by 7.1, bias_alpha by 3.2 combined" in found[0]


def test_noise_far_from_the_configured_is_a_note():
    v = vd.judge(_facts(noise={"V": (0.05, 0.3)}))
    assert v.status == "ok" and "0.17x" in v.reasons[0]


def test_messages_not_used_for_other_reasons():
    acc = vd.build_accounting({"imu": 1000, "air_data": 1000}, {"air_data": {"late": 80}},
                             {"imu": 1000, "air_data": 900}, {"air_data": {"gate": 20}},
                             {})
    assert acc["air_data"] == {"messages": 1000, "used": 900,
                               "dropped": {"late": 80, "gate": 20}}
    f = _facts()
    f.with_accounting(acc)
    v = vd.judge(f)
    assert v.status == "suspect" and "8.0 % of 1000 messages not used (late 80)" in v.reasons[0]
    # what is not explained shows as unaccounted
    acc = vd.build_accounting({"imu": 10}, {}, {"imu": 7}, {}, {"imu": 1})
    assert acc["imu"]["dropped"] == {"pending_at_end": 1, "unaccounted": 2}


def test_health_tau_is_one_for_white_and_large_for_correlated_innovations():
    rng = np.random.default_rng(3)
    t = np.arange(0, 60, 0.02)
    for color, want in ((False, (0.7, 1.4)), (True, (5.0, 100.0))):
        h = InnovationHealth(1)
        e = rng.standard_normal(t.size)
        if color:  # a first-order process with a 0.5 s correlation time
            for k in range(1, e.size):
                e[k] = math.exp(-0.02 / 0.5) * e[k - 1] + 0.2 * rng.standard_normal()
        for tk, ek in zip(t, e, strict=True):
            h.add(float(tk), np.array([0]), np.array([2.0 * ek]), np.array([4.0]),
                  np.array([True]))
        s = h.summary(("V",))["V"]
        assert want[0] < s["tau"] < want[1], (color, s)
        assert s["updates"] == t.size and s["rejected"] == 0


# ------------------------------------------------------------ faults and plausibility
def _plaus(**over) -> dict:
    p = {"imu_samples": 12000, "mean_fz": -9.7, "airspeed_samples": 3000,
         "airspeed_low_share": 0.0, "alpha_samples": 3000, "alpha_out_share": 0.0,
         "beta_samples": 3000, "beta_out_share": 0.0}
    p.update(over)
    return p


@pytest.mark.parametrize(("over", "status", "word"), [
    ({}, "ok", None),
    ({"mean_fz": 9.6}, "failed", "IMU upside down"),
    ({"mean_fz": 1.0}, "ok", None),  # a climb, a push-over: not upside down
    ({"airspeed_low_share": 1.0}, "failed", "airspeed near zero"),
    ({"airspeed_low_share": 0.5}, "suspect", "airspeed near zero"),
    ({"airspeed_low_share": 0.1}, "ok", None),
    ({"alpha_out_share": 1.0}, "failed", "alpha beyond a vane's range"),
    ({"alpha_out_share": 0.1}, "suspect", "alpha beyond"),
    ({"beta_out_share": 0.9}, "failed", "beta beyond"),
    ({"imu_samples": 10, "mean_fz": 9.6}, "ok", None),  # too few to judge
])
def test_plausibility_of_the_whole_flight(over, status, word):
    v = vd.judge(_facts(plausibility=_plaus(**over)))
    assert v.status == status, v.reasons
    if word is not None:
        assert word in v.reasons[0]  # the cause first


def test_messages_not_used_by_their_share():
    def verdict(reasons, n=1000):
        f = _facts()
        f.with_accounting(vd.build_accounting({"imu": n}, {}, {"imu": n - sum(reasons.values())},
                                              {"imu": reasons}, {}))
        return vd.judge(f)
    assert verdict({"behind_estimate": 990}).status == "failed"
    assert verdict({"gap": 600}).status == "suspect"  # an IMU gap is judged by itself
    assert verdict({"spike": 100}).status == "suspect"
    v = verdict({"spike": 10, "stuck": 5})
    assert v.status == "ok" and "10 spike, 5 stuck message(s) dropped" in v.reasons[0]
    v = verdict({"wrong_type": 900})  # another type's messages: never this topic's data
    assert v.status == "ok" and "another type" in v.reasons[0]
    assert verdict({"before_init": 3}).reasons == []
    # a junk flood beside a complete stream (2.5 junk messages per real one): suspect,
    # not failed (the estimate had every real sample)
    for junk in ("malformed", "non_finite"):
        v = verdict({junk: 2500}, n=3500)
        assert v.status == "suspect" and junk in v.reasons[0], v.reasons


def test_forward_jumps_and_stuck_imu_are_notes():
    v = vd.judge(_facts(restarts={"time_jump_forward": 1}, longest_jump_s=3600.0,
                        restart_events=[(3627.0, "time_jump_forward")], t0=0.0))
    assert v.status == "ok" and "jumped forward" in v.reasons[0] and "3600 s" in v.reasons[0]
    v = vd.judge(_facts(restarts={"stuck": 1}, restart_events=[(28.0, "stuck")], t0=0.0))
    assert v.status == "ok" and v.reasons[0].startswith("IMU stuck")


def test_messages_missing_before_the_estimator():
    acc = vd.build_accounting({"imu": 1000}, {}, {"imu": 1000}, {}, {}, {"imu": 80})
    assert acc["imu"] == {"messages": 1000, "used": 1000, "dropped": {},
                          "missing_estimated": 80}
    f = _facts()
    f.with_accounting(acc)
    v = vd.judge(f)
    assert v.status == "suspect" and "about 80 messages missing" in v.reasons[0]


def test_time_shift_statistic_finds_a_late_channel():
    """Innovations nu = -d r + noise (a channel measured d late, r its rate): shift_ms
    close to d and |rate_z| large; the same rates with unrelated innovations: small."""
    rng = np.random.default_rng(12)
    n, d = 3000, 0.02
    r = np.sin(np.linspace(0.0, 60.0, n)) * 0.2  # the output's rate (rad/s)
    s = 0.002**2
    for late, expect in ((True, True), (False, False)):
        h = InnovationHealth(6)
        nu = (-d * r if late else 0.0) + rng.normal(0.0, 0.002, n)
        rates = np.zeros(6)
        for k in range(n):
            rates[2] = r[k]
            h.add(0.02 * k, np.array([2]), nu[k : k + 1], np.array([s]), np.array([True]),
                  rates)
        c = h.summary(("h", "V", "alpha", "beta", "theta", "phi"))["alpha"]
        assert (abs(c["rate_z"]) > vd.RATE_Z_SUSPECT) == expect, c
        if late:
            assert c["shift_ms"] == pytest.approx(1000 * d, rel=0.1)
    # without rates the statistic is not known
    h = InnovationHealth(6)
    h.add(0.0, np.array([2]), np.array([0.001]), np.array([s]), np.array([True]))
    assert math.isnan(h.summary(("h", "V", "alpha", "beta", "theta", "phi"))["alpha"]["rate_z"])


def test_a_channel_following_its_rate_is_suspect():
    late = dict(_channel(), rate_z=-6.7, shift_ms=16.0)
    f = _facts(channels={"V": _channel(), "alpha": late})
    v = vd.judge(f)
    assert v.status == "suspect"
    assert any("alpha: innovations follow the rate of alpha" in r and "16 ms late" in r
               and "delay.air_data" in r for r in v.reasons), v.reasons
    # below the threshold, or not known: nothing said
    for z in (2.0, -4.9, math.nan):
        ok = dict(_channel(), rate_z=z, shift_ms=3.0)
        assert vd.judge(_facts(channels={"V": _channel(), "alpha": ok})).status == "ok"


@pytest.mark.parametrize(("sigma_q", "status", "level"),
                         [(2e-4, "ok", None), (5e-5, "ok", "note"), (5e-6, "suspect", "suspect")])
def test_an_unset_latitude_with_gyro_biases_known_better_than_the_earth_rate(
        sigma_q, status, level):
    v = vd.judge(_facts(earth_unmodelled={"bias_p": 3e-4, "bias_q": sigma_q}))
    assert v.status == status
    found = [(lv, r) for lv, r in v.findings if r.startswith("latitude not given")]
    if level is None:
        assert found == []
    else:
        assert [lv for lv, _ in found] == [level]
        assert f"{7.292115e-5 / sigma_q:.0f} (bias_q)" in found[0][1]
        assert "(bias_p)" not in found[0][1]  # 0.24 of its sigma: not named


def test_a_given_latitude_has_no_earth_rate_finding():
    assert vd.judge(_facts(earth_unmodelled={})).status == "ok"
