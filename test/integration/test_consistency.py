"""Monte-Carlo consistency of the filters on the simulator (seeded, small).

A few short flights of the simulator's maneuver program with instrument errors
drawn from the filter's own priors and sensor noise equal to the filter's
``noise.*``; each flight goes through the one sequencing path
(Sequencer -> FlightEstimator). The time-averaged normalized ANEES of the
24-element error, and of the instrument errors the posterior CRB calls
identifiable, must lie in the 95% chi-square band of N runs x dof
(``core.stats.anees_band``; the one-epoch band, which is the right, conservative
band for a time average of strongly time-correlated errors).

Negative control: the same filter with ``noise.*`` / 10 must fail the test.
Positive control: in the linear regime with an exactly matched model (errors
drawn from priors 3x tighter, no model-error allowances, which the simulator
does not need) the augmented EKF must pass it: that checks the simulator, the
conversion, the sequencing and the NEES machinery themselves.

Model holds: on flights that also carry the unmodelled disturbance that the
filter's ``process_noise.*`` describes (``SimConfig.disturbance``) and the altitude error
walk its ``altitude_scale_sigma`` describes (``SimConfig.altitude_walk``), open loop
(the autopilot does not react to it, so the IMU's inputs are exogenous, as
every Kalman filter with known inputs assumes), every assumption of the
default filter is true, and it must pass the two-sided test (and its noise/10
version fail it). With the autopilot correcting the disturbance (closed loop)
the gyro scale factors carry a bias (docs/evaluation.md, case ``disturbed``).

The default filter (params ``filter``) runs always; the other filters and the
joint filter's positive control are slow and run with FSE_SLOW=1.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from flight_state_estimator.core import stats as cstats
from flight_state_estimator.core.filters import FILTER_NAMES
from flight_state_estimator.core.names import AUG_NAMES, ERROR_NAMES, N_AUG, STATE_NAMES
from flight_state_estimator.params import schema as pr
from flight_state_estimator.sim import analysis as an
from flight_state_estimator.sim import sensors as sim

N_RUNS = 5
DURATION = 40.0  # s (the maneuver program cut at 40 s: 3-2-1-1, doublets, first turn)
SEED0 = 1000
RECORD_EVERY = 1.0  # s
NEG_WINDOW = 20.0  # s of each flight used by the negative controls
IDENT_RATIO = 0.5  # CRB / prior below this: identifiable (as in eval/study.py)

slow = pytest.mark.skipif(not os.environ.get("FSE_SLOW"), reason="slow: set FSE_SLOW=1")


def _params(**over: object) -> dict:
    p = pr.defaults()
    p.update(over)
    return p


def _small_noise(p: dict) -> dict:
    return {k: v / 10.0 for k, v in p.items() if k.startswith("noise.")}


def _linear_regime() -> dict:
    """Exactly matched, linear regime: priors / 3, no model-error allowances."""
    d = pr.defaults()
    over: dict = {f"prior_sigma.{n}": d[f"prior_sigma.{n}"] / 3.0 for n in ERROR_NAMES}
    over.update({f"process_noise.{s}": 0.0 for s in STATE_NAMES})
    over["altitude_scale_sigma"] = 0.0  # the flights' bias_h is constant
    return _params(**over)


def _flights(prm: dict, disturbed: bool = False) -> list:
    out = []
    for i in range(N_RUNS):
        cfg = an.sim_config(prm, SEED0 + i, DURATION)
        if disturbed:  # the model error the filter's process_noise.* describes, exactly,
            cfg.disturbance = {k: float(prm[f"process_noise.{k}"]) for k in STATE_NAMES}
            cfg.disturbance_feedback = False  # open loop: the IMU's inputs are exogenous
            # and the walk of bias_h that its altitude_scale_sigma allowance describes
            cfg.altitude_walk = float(prm["altitude_scale_sigma"])
        res = sim.simulate_flight(cfg)
        out.append((res, an.samples_from_simulation(res)))
    return out


@pytest.fixture(scope="module")
def default_flights():
    return _flights(pr.defaults())


@pytest.fixture(scope="module")
def disturbed_flights():
    return _flights(pr.defaults(), disturbed=True)


@pytest.fixture(scope="module")
def linear_flights():
    return _flights(_linear_regime())


def _identifiable(flight, prm: dict) -> np.ndarray:
    """Instrument errors with CRB / prior < IDENT_RATIO at the end of the flight."""
    res, samples = flight
    run = an.run_filter(res, prm, samples[:50], record_every=1.0)  # P at the first estimate
    crb = an.crb_along_truth(res, prm, run.P[0], int(run.idx[0]), [res.t_imu.size - 1])[-1]
    idx = [AUG_NAMES.index(n) for n in ERROR_NAMES
           if crb[AUG_NAMES.index(n)] < IDENT_RATIO * prm[f"prior_sigma.{n}"]]
    return np.array(idx)


def _mc(flights, prm: dict, sub: np.ndarray, t_max: float | None = None,
        t_from: float = 0.0) -> dict:
    """ANEES over the flights; the time averages over the records from ``t_from`` s on."""
    errs, covs = [], []
    for res, samples in flights:
        if t_max is not None:
            t_end = samples[0].stamp + t_max
            samples = [s for s in samples if s.stamp < t_end]
        run = an.run_filter(res, prm, samples, record_every=RECORD_EVERY)
        keep = run.t - run.t[0] >= t_from
        errs.append(run.err[keep])
        covs.append(run.P[keep])
    err, cov = np.array(errs), np.array(covs)
    n24 = cstats.nees(err, cov)
    nsub = cstats.nees(err[..., sub], cov[..., sub[:, None], sub])
    a24, asub = cstats.anees(n24, N_AUG), cstats.anees(nsub, sub.size)
    return {
        "tavg24": float(np.mean(a24)), "tavg_sub": float(np.mean(asub)),
        "final24": float(a24[-1]), "final_sub": float(asub[-1]), "max24": float(np.max(a24)),
        "band24": cstats.anees_band(N_AUG, len(flights)), "band_sub": cstats.anees_band(sub.size, len(flights)),
        "dof_sub": int(sub.size),
    }  # fmt: skip


def _describe(name: str, r: dict) -> str:
    return (f"{name}: time-avg ANEES {N_AUG}-dof {r['tavg24']:.3f} band "
            f"[{r['band24'][0]:.3f}, {r['band24'][1]:.3f}] (final {r['final24']:.3f}, "
            f"max {r['max24']:.3f}); identifiable ({r['dof_sub']} dof) {r['tavg_sub']:.3f} band "
            f"[{r['band_sub'][0]:.3f}, {r['band_sub'][1]:.3f}] (final {r['final_sub']:.3f})")


def _consistent(r: dict) -> bool:
    b24, bs = r["band24"], r["band_sub"]
    return bool(b24[0] <= r["tavg24"] <= b24[1] and bs[0] <= r["tavg_sub"] <= bs[1])


def _check_consistent(flights, filt: str, t_from: float = 0.0) -> None:
    prm = _params(filter=filt)
    r = _mc(flights, prm, _identifiable(flights[0], prm), t_from=t_from)
    print(_describe(filt, r))
    assert _consistent(r), _describe(filt, r)


def _check_negative_control(flights, filt: str) -> None:
    base = _params(filter=filt)
    prm = dict(base, **_small_noise(base))
    r = _mc(flights, prm, _identifiable(flights[0], base), t_max=NEG_WINDOW)
    print(_describe(filt + " noise/10", r))
    assert not _consistent(r), _describe(filt + " noise/10", r)
    assert r["tavg24"] > r["band24"][1]  # overconfident, as a too-small R and Q make it


# Findings (reported to the lead, numbers in docs/evaluation.md). These tests record them
# instead of being tuned to pass: strict xfail, so a fix shows up as an XPASS failure.
# Measured here (5 runs x 40 s, seeds 1000-1004; code of 2026-12-14): joint_ud / joint 0.551
# (24 dof; 0.358 for the 15 identifiable errors) against [0.763, 1.268]; ekf 0.526 (0.364);
# in the linear regime ekf 1.003 and joint_ud 0.943 (both inside); noise / 10: 1182 (ekf)
# and 7141 (joint). (Before the lagged Jacobian reference the joint filters were
# overconfident here, 1.88.)
JOINT_FINDING = (
    "finding: with the default model-error allowances (process_noise, altitude_scale_sigma) "
    "the paper's joint filter (joint_ud, joint) is conservative on the exact-model "
    "simulator: time-avg ANEES 0.55 (24 dof), 0.36 (identifiable errors), band [0.76, 1.27]"
)
EKF_FINDING = (
    "finding: with the default process_noise (a model-error allowance ~30x the "
    "accelerometer noise density) the augmented EKF is conservative on the exact-model "
    "simulator: time-avg ANEES 0.53 (24 dof), 0.36 (identifiable errors), band [0.76, 1.27]"
)


FINDINGS = {"joint_ud": JOINT_FINDING, "joint": JOINT_FINDING, "ekf": EKF_FINDING}
DEFAULT = str(pr.defaults()["filter"])


def _per_filter(xfail: bool) -> list:
    """One case per filter: the default filter fast, the others slow."""
    out = []
    for f in FILTER_NAMES:
        marks = [] if f == DEFAULT else [slow]
        if xfail:
            marks.append(pytest.mark.xfail(strict=True, reason=FINDINGS[f]))
        out.append(pytest.param(f, marks=marks, id=f + ("-default" if f == DEFAULT else "")))
    return out


@pytest.mark.parametrize("filt", _per_filter(xfail=True))
def test_nees_consistent(default_flights, filt):
    _check_consistent(default_flights, filt)


@pytest.mark.parametrize("filt", _per_filter(xfail=False))
def test_negative_control_fails(default_flights, filt):
    _check_negative_control(default_flights, filt)


AFTER_SWAP = 20.0
"""s: by then the background relinearization of the start (relinearize_after 10 s) has
swapped in. Before it the single pass, linearized at prior-size instrument errors (the vane
scale factors and static_alpha enter the outputs bilinearly), is overconfident: on these
flights the 27-dof ANEES averaged from the start is 2.8 (peak 12.8) although its final value
is 0.95 (docs/design/background_relinearization.md)."""


def test_default_filter_consistent_when_its_model_holds(disturbed_flights):
    """On flights that carry the disturbance its process_noise.* assumes, the default
    filter is consistent (two-sided) once its start is relinearized, and its noise/10
    version is not."""
    _check_consistent(disturbed_flights, DEFAULT, t_from=AFTER_SWAP)
    _check_negative_control(disturbed_flights, DEFAULT)


def test_positive_control_ekf_consistent_in_the_linear_regime(linear_flights):
    prm = _linear_regime()
    prm["filter"] = "ekf"
    r = _mc(linear_flights, prm, _identifiable(linear_flights[0], prm))
    print(_describe("ekf linear regime", r))
    assert _consistent(r), _describe("ekf linear regime", r)


@slow
def test_positive_control_joint_ud_linear_regime(linear_flights):
    prm = _linear_regime()
    prm["filter"] = "joint_ud"
    r = _mc(linear_flights, prm, _identifiable(linear_flights[0], prm))
    print(_describe("joint_ud linear regime", r))
    assert _consistent(r), _describe("joint_ud linear regime", r)


def test_default_filter_is_not_overconfident(default_flights):
    """The default filter's sigmas cover its errors once its start is relinearized: ANEES
    not above the band (one-sided).

    It is conservative on this exact-model simulator (the strict xfail above records
    that); what must hold on any data is that it does not claim more than it knows.
    """
    assert DEFAULT == "ekf"  # the filter that measures best (docs/evaluation.md)
    r = _mc(default_flights, _params(), _identifiable(default_flights[0], pr.defaults()),
            t_from=AFTER_SWAP)
    print(_describe("ekf (default)", r))
    assert r["tavg24"] <= r["band24"][1] and r["tavg_sub"] <= r["band_sub"][1], _describe("ekf", r)
    assert r["max24"] <= 2.0 * r["band24"][1], _describe("ekf", r)


def test_relinearized_ekf_consistent_when_its_model_holds(disturbed_flights):
    """The offline relinearization (relinearize.py, three passes) on the same flights:
    consistent two-sided, and its noise/10 version is not (the passes do not hide an
    overconfident noise model)."""
    prm = _params(filter=DEFAULT, relinearize=True)
    sub = _identifiable(disturbed_flights[0], _params(filter=DEFAULT))
    r = _mc(disturbed_flights, prm, sub)
    print(_describe("ekf relinearized", r))
    assert _consistent(r), _describe("ekf relinearized", r)
    bad = dict(prm, **_small_noise(prm))
    rb = _mc(disturbed_flights, bad, sub, t_max=NEG_WINDOW)
    print(_describe("ekf relinearized noise/10", rb))
    assert not _consistent(rb) and rb["tavg24"] > rb["band24"][1], _describe("noise/10", rb)
