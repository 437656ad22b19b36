"""The batch output-error fit (core/oem*.py): kernels, sensitivities, recovery of the
injected errors on simulated flights without process noise, several segments, fixed
errors, the installation corrections, the recording filter pass, the verdict and the
Earth's rotation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flight_state_estimator.core import jit, oem, oem_sim
from flight_state_estimator.core.models.earth import (
    OMEGA_EARTH,
    earth_rate_body,
    imu_with_earth,
    imu_without_earth,
)
from flight_state_estimator.core.names import ERROR_NAMES, N_STATE
from flight_state_estimator.core.oem_data import Segment
from flight_state_estimator.core.oem_record import (
    RecordingEstimator,
    fit_recorded,
    segments_from_recording,
)
from flight_state_estimator.core.oem_verdict import oem_verdict
from flight_state_estimator.core.sequencer import Sample, Sequencer
from flight_state_estimator.params.schema import defaults
from flight_state_estimator.sim import analysis
from flight_state_estimator.sim import sensors as sim

QUIET_IMU = {k: 0.0 for k in ("ax", "ay", "az", "p", "q", "r")}


def params(**over: object) -> dict:
    p = defaults()
    p["relinearize_after"] = 0.0
    p.update(over)
    return p


def flight(seed: int, duration: float = 30.0, quiet: bool = True, **cfg: object) -> sim.SimResult:
    """A simulated flight, all 21 errors drawn from the estimator's priors, the estimator's
    noise on the outputs, no IMU noise when ``quiet``."""
    c = analysis.sim_config(params(), seed, duration, noise="matched", errors="prior")
    if quiet:
        c.noise.update(QUIET_IMU)
    for k, v in cfg.items():
        setattr(c, k, v)
    return sim.simulate_flight(c)


def segment(r: sim.SimResult, name: str = "m1", x0: np.ndarray | None = None) -> Segment:
    imu = r.samples["imu"]
    meas = {k: (r.samples[k]["t"], r.samples[k]["meas"]) for k in
            ("air_data", "altitude", "attitude")}
    start = r.state[0, :N_STATE] + np.array([0.5, -0.3, 0.2, 0.01, -0.01, 3.0]) if x0 is None else x0
    return Segment(imu["t"], imu["meas"], meas, start, name)


def truth(r: sim.SimResult) -> np.ndarray:
    return np.array([r.errors[n] for n in ERROR_NAMES])


def _record(samples: list[Sample], p: dict, breaks: tuple[int, ...] = ()) -> RecordingEstimator:
    est = RecordingEstimator(p)
    seq = Sequencer(est, float(p["reorder_window"]))
    for i, s in enumerate(samples):
        if i in breaks:
            seq.new_segment()
        seq.push(s)
    seq.flush()  # the end of the stream: what the sequencer holds is processed
    return est


def filter_then_fit(flights: list[sim.SimResult], p: dict) -> oem.OemFit:
    """The product's path: the filter pass over the flights (one maneuver each), then the
    fit from its final errors and its first estimates."""
    samples, breaks = [], []
    for r in flights:
        if samples:
            breaks.append(len(samples))
        samples += analysis.samples_from_simulation(r)
    return fit_recorded(_record(samples, p, tuple(breaks)), p)[0]


# --- kernels and sensitivities ----------------------------------------------------------

@pytest.fixture(scope="module")
def short() -> sim.SimResult:
    return flight(3, duration=3.0, quiet=False)


def _stamps(t: np.ndarray) -> np.ndarray:
    """Measurement stamps on IMU samples and between them (partial steps)."""
    return np.unique(np.r_[t[::4], t[1:-1:7] + 0.0013])


@pytest.mark.skipif(not jit.HAVE_NUMBA, reason="needs numba")
def test_kernels_equal_the_numpy_references(short):
    t, u = short.samples["imu"]["t"], short.samples["imu"]["meas"]
    e = truth(short)
    x0 = short.state[0, :N_STATE]
    ts = _stamps(t)
    a = oem_sim.simulate(x0, e, t, u, 9.80665, ts, True, True, use_jit=True)
    b = oem_sim.simulate(x0, e, t, u, 9.80665, ts, True, True, use_jit=False)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)
    psi = np.linspace(-3.0, 3.0, t.size)  # with the Earth's rotation taken out
    ea = oem_sim.simulate(x0, e, t, u, 9.80665, ts, True, True, 52.0, psi, use_jit=True)
    eb = oem_sim.simulate(x0, e, t, u, 9.80665, ts, True, True, 52.0, psi, use_jit=False)
    for x, y in zip(ea, eb, strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(ea[4][:, 3:] - u[:, 3:])) > 5e-5  # it did take something out
    stamp = np.repeat(np.arange(ts.size), 6)
    ch = np.tile(np.arange(6), ts.size)
    y = np.random.default_rng(0).normal(size=stamp.size) + np.tile(
        [1000.0, 60.0, 0.05, 0.0, 0.05, 0.0], ts.size)
    ra = oem_sim.residual_rows(a[1], a[2], e, stamp, ch, y, True, use_jit=True)
    rb = oem_sim.residual_rows(a[1], a[2], e, stamp, ch, y, True, use_jit=False)
    for x, z in zip(ra, rb, strict=True):
        np.testing.assert_allclose(x, z, rtol=1e-12, atol=1e-12)


def test_input_noise_propagation(short):
    """The IMU noise's adjoint: the kernels equal their numpy references, and both the
    covariance of an explicit linear map (sample noise -> states -> sum_k A_k dx_k)."""
    t, u = short.samples["imu"]["t"][:40], short.samples["imu"]["meas"][:40]
    e = truth(short)
    x0 = short.state[0, :N_STATE]
    Phis, Bns = oem_sim.transitions(x0, e, t, u, 9.80665)
    if jit.HAVE_NUMBA:
        ref = oem_sim.transitions(x0, e, t, u, 9.80665, use_jit=False)
        np.testing.assert_allclose(Phis, ref[0], rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(Bns, ref[1], rtol=1e-13, atol=1e-15)
    n = t.size
    A = np.random.default_rng(2).normal(size=(n, 5, N_STATE))
    q = np.array([4e-4] * 3 + [1e-6] * 3)
    C = oem_sim.input_noise(A, Phis, Bns, q)
    np.testing.assert_allclose(C, oem_sim.input_noise_numpy(A, Phis, Bns, q), rtol=1e-12)
    L = np.zeros((5, n * 6))
    for j in range(n):
        for i in range(6):
            noise = np.zeros((n, 6))
            noise[j, i] = 1.0
            dx, c = np.zeros(6), np.zeros(5)
            for k in range(n - 1):
                dx = Phis[k] @ dx + Bns[k] @ (0.5 * (noise[k] + noise[k + 1]))
                c += A[k + 1] @ dx
            L[:, 6 * j + i] = c
    np.testing.assert_allclose(C, (L * np.tile(q, n)) @ L.T, rtol=1e-10, atol=1e-15)


def test_state_sensitivities_match_finite_differences(short):
    t, u = short.samples["imu"]["t"], short.samples["imu"]["meas"]
    e = truth(short)
    x0 = short.state[0, :N_STATE]
    ts = _stamps(t)
    _, _, Sm, _, _ = oem_sim.simulate(x0, e, t, u, 9.80665, ts, True)
    steps = [1e-3, 1e-3, 1e-3, 1e-5, 1e-5, 1e-2] + [1e-3] * 3 + [1e-5] * 3 + [1e-3] * 6
    for c, h in enumerate(steps):
        xp, xm, ep, em = x0.copy(), x0.copy(), e.copy(), e.copy()
        if c < N_STATE:
            xp[c] += h
            xm[c] -= h
        else:
            ep[c - N_STATE] += h
            em[c - N_STATE] -= h
        fd = (oem_sim.simulate(xp, ep, t, u, 9.80665, ts, False)[1]
              - oem_sim.simulate(xm, em, t, u, 9.80665, ts, False)[1]) / (2 * h)
        scale = np.abs(fd).max(axis=0) + 1e-12
        assert np.all(np.abs(fd - Sm[:, :, c]).max(axis=0) <= 2e-3 * scale + 1e-9), c


@pytest.mark.parametrize("installed", [False, True])
def test_residual_jacobian_matches_finite_differences(installed):
    """The fit's Jacobian (sensitivities, H and, with a lever arm and delays, the
    corrections' own derivative) against central differences of its residuals."""
    over = {}
    cfg = {}
    if installed:
        over = {"air_data_position.x": 8.0, "air_data_position.y": 0.5,
                "air_data_position.z": 0.3, "delay.air_data": 0.02, "delay.attitude": 0.01}
        cfg = {"air_data_position": (8.0, 0.5, 0.3),
               "delays": {"air_data": 0.02, "attitude": 0.01}}
    r = flight(5, duration=4.0, **cfg)
    p = params(**over)
    f = oem.fit([segment(r, x0=r.state[0, :N_STATE])], p, truth(r),
                oem.OemOptions(max_iterations=3))
    prob = oem._Problem(f.segments, f.free, f.errors.copy(), np.zeros(f.free.size),
                        np.ones(f.free.size), f.g)
    J = prob.evaluate(f.theta, True)[0].J
    for j in range(f.theta.size):
        h = 1e-6 * max(1.0, abs(f.theta[j])) if j < N_STATE else max(1e-8, 1e-3 * f.sigma_cr[j])
        tp, tm = f.theta.copy(), f.theta.copy()
        tp[j] += h
        tm[j] -= h
        fd = -(prob.evaluate(tp, False)[0].res - prob.evaluate(tm, False)[0].res) / (2 * h)
        w = 1.0 / np.sqrt(f.R[f.segments[0].channel])  # compare in noise units
        err = np.abs((fd - J[:, j]) * w).max()
        assert err <= 2e-3 * np.abs(fd * w).max() + 1e-6, f.names[j]


# --- the fit on simulated flights -----------------------------------------------------------

def test_fit_recovers_the_errors_within_the_cramer_rao_bound():
    """10 seeds, 30 s, no IMU noise (no process noise) and no model error, from the filter
    pass: the estimated errors within 3 Cramer-Rao sigmas (of 210, at most 2 beyond, as
    a normal gives 0.6, none beyond 4), the CR sigma within 2x the spread over the seeds,
    the coloured-residual sigma close to the CR one (white residuals)."""
    p = params()
    errs, crs, mks, zs = [], [], [], []
    for seed in range(10):
        r = flight(100 + seed)
        f = filter_then_fit([r], p)
        assert f.converged, seed
        d = f.errors - truth(r)
        cr = f.error_sigmas("cramer_rao")
        z = np.abs(d[f.free]) / cr[f.free]
        assert np.all(z < 4.0), (seed, dict(zip([ERROR_NAMES[i] for i in f.free], z, strict=True)))
        zs.append(z)
        errs.append(d)
        crs.append(cr)
        mks.append(f.error_sigmas("coloured"))
        assert np.all(f.error_sigmas() >= cr * (1 - 1e-9))
        assert np.all(np.abs(f.lag1) < 0.15)
    assert np.sum(np.array(zs) > 3.0) <= 2
    errs, crs, mks = np.array(errs), np.array(crs), np.array(mks)
    prior = np.array([p["prior_sigma." + n] for n in ERROR_NAMES])
    informed = crs.mean(axis=0) < 0.5 * prior  # the spread of the others is the prior's
    spread = np.sqrt(np.mean(errs**2, axis=0))
    ratio = crs.mean(axis=0)[informed] / spread[informed]
    assert informed.sum() >= 12
    assert np.all((ratio > 0.5) & (ratio < 2.0)), dict(
        zip(np.array(ERROR_NAMES)[informed], ratio.round(2), strict=True))
    mk_over_cr = mks.mean(axis=0)[informed] / crs.mean(axis=0)[informed]
    assert np.all((mk_over_cr > 0.6) & (mk_over_cr < 1.6)), mk_over_cr


def test_unidentifiable_error_keeps_its_prior_sigma():
    r = flight(11)
    p = params()
    f = oem.fit([segment(r)], p, truth(r))
    i = ERROR_NAMES.index("bias_h")  # the same as h0 to the data: only the prior splits them
    assert f.error_sigmas()[i] == pytest.approx(p["prior_sigma.bias_h"], rel=0.02)
    assert f.errors[i] == pytest.approx(p["initial.bias_h"], abs=0.05 * p["prior_sigma.bias_h"])


def test_several_segments_jointly():
    """Two maneuvers of one aircraft (same errors, their own starts): the joint fit
    recovers the errors within 3 CR sigmas and knows them better than either alone."""
    r1 = flight(21, duration=20.0)
    c = analysis.sim_config(params(), 22, 25.0, noise="matched", errors="prior")
    c.noise.update(QUIET_IMU)
    c.errors = dict(r1.errors)
    c.psi0 = 1.0
    r2 = sim.simulate_flight(c)
    p = params()
    joint = filter_then_fit([r1, r2], p)
    assert joint.converged and joint.x0.shape == (2, N_STATE)
    assert joint.names[:2] == ["m1.u0", "m1.v0"] and joint.names[6] == "m2.u0"
    cr = joint.error_sigmas("cramer_rao")
    d = joint.errors - truth(r1)
    assert np.all(np.abs(d[joint.free]) < 3.0 * cr[joint.free])
    for s, r in enumerate((r1, r2)):  # the initial states at each segment's first sample
        k = np.searchsorted(r.t_imu + r.config.t0, joint.segments[s].t_imu[0] - 1e-6)
        x_true = r.state[k, :N_STATE].copy()
        x_true[5] += r.errors["bias_h"] - joint.errors[ERROR_NAMES.index("bias_h")]
        sd = joint.sigma_cr[N_STATE * s : N_STATE * (s + 1)]
        assert np.all(np.abs(joint.x0[s] - x_true) < 4.0 * sd + np.r_[np.zeros(5), 1.0]), s
    alone = oem.fit([joint.segments[0].seg], p, joint.errors)
    assert np.all(cr[joint.free] < alone.error_sigmas("cramer_rao")[joint.free] * 1.001)


def test_fixed_errors_stay_fixed():
    r = flight(31)
    held = {"bias_ax": float(r.errors["bias_ax"]), "scale_q": float(r.errors["scale_q"]),
            "static_alpha": 0.0}
    over = {f"estimate.{n}": False for n in held} | {f"initial.{n}": v for n, v in held.items()}
    f = oem.fit([segment(r)], params(**over), truth(r) + 0.001)
    for n, v in held.items():
        i = ERROR_NAMES.index(n)
        assert f.errors[i] == v and f.error_sigmas()[i] == 0.0 and n not in f.names
    assert len(f.names) == N_STATE + len(ERROR_NAMES) - len(held)
    d = f.errors - truth(r)
    cr = f.error_sigmas("cramer_rao")
    assert np.all(np.abs(d[f.free]) < 3.0 * cr[f.free])


def test_installation_corrections_inside_the_fit():
    """Air data at a boom 8 m ahead, air data and attitude late: with the same parameters
    as the filter gets, the fit recovers the errors as without them."""
    r = flight(41, air_data_position=(8.0, 0.5, 0.3),
               delays={"air_data": 0.02, "attitude": 0.01})
    over = {"air_data_position.x": 8.0, "air_data_position.y": 0.5,
            "air_data_position.z": 0.3, "delay.air_data": 0.02, "delay.attitude": 0.01}
    f = filter_then_fit([r], params(**over))
    assert f.converged
    d = f.errors - truth(r)
    cr = f.error_sigmas("cramer_rao")
    z = np.abs(d[f.free]) / cr[f.free]
    assert np.all(z < 3.0), dict(zip([ERROR_NAMES[i] for i in f.free], z.round(2), strict=True))
    ignored = oem.fit([f.segments[0].seg], params(), f.errors)
    assert ignored.rms[2] > 1.5 * f.rms[2]  # alpha without the lever arm: model error


def test_no_measurements_is_an_error():
    r = flight(3, duration=2.0)
    seg = segment(r)
    seg.meas = {}
    with pytest.raises(ValueError, match="no measurements"):
        oem.fit([seg], params(), np.zeros(len(ERROR_NAMES)))


# --- the recording filter pass ----------------------------------------------------------------

def test_recording_forgets_what_the_sequencer_redoes():
    """Late samples within the reorder window are re-sequenced: the record is the same as
    for the samples in stamp order."""
    r = flight(51, duration=4.0)
    samples = analysis.samples_from_simulation(r)
    late = list(samples)
    for i in range(50, len(late) - 5, 97):  # measurements a few samples late
        if late[i].kind != "imu":
            late[i + 3], late[i] = late[i], late[i + 3]
    p = params()
    a, b = _record(samples, p), _record(late, p)
    # the same samples (a measurement at the last IMU stamp is taken in order, not redone)
    assert sorted(b.log, key=lambda x: (x[0], x[1])) == sorted(a.log, key=lambda x: (x[0], x[1]))
    assert len(b.log) == len(samples)
    sa, sb = segments_from_recording(a, 0.1), segments_from_recording(b, 0.1)
    assert len(sa) == len(sb) == 1
    np.testing.assert_array_equal(sa[0].t_imu, sb[0].t_imu)
    for k in sa[0].meas:
        np.testing.assert_array_equal(sa[0].meas[k][1], sb[0].meas[k][1])


def test_segments_at_maneuvers_and_imu_gaps():
    r = flight(52, duration=6.0)
    samples = analysis.samples_from_simulation(r)
    t_gap = samples[0].stamp + 3.0
    gapped = [s for s in samples if not (s.kind == "imu" and t_gap <= s.stamp < t_gap + 0.3)]
    p = params()
    est = _record(gapped + samples, p, breaks=(len(gapped),))  # the flight twice: 2 maneuvers
    segs = segments_from_recording(est, float(p["imu_gap_max"]))
    assert [s.name for s in segs] == ["m1.1", "m1.2", "m2"]
    assert segs[0].t_imu[-1] < t_gap <= segs[1].t_imu[0]
    f, _ = fit_recorded(est, p, names=["first", "second"])
    assert [s.seg.name for s in f.segments] == ["first.1", "first.2", "second"]
    assert f.x0.shape == (3, N_STATE) and f.converged


def test_verdict_sees_coloured_residuals():
    """Unmodelled disturbance on the state derivative: strongly coloured residuals give a
    suspect finding; white ones none."""
    p = params()
    white = filter_then_fit([flight(61)], p)
    v = oem_verdict(white, p)
    assert not any("coloured" in r for r in v.reasons), v.reasons
    r = flight(61, disturbance={"u": 0.2, "v": 0.2, "w": 0.2, "theta": 0.002,
                                "phi": 0.002}, disturbance_feedback=False)
    dist = filter_then_fit([r], p)
    v = oem_verdict(dist, p)
    assert v.status != "ok" and any("strongly coloured" in r for r in v.reasons), v.reasons
    assert max(dist.lag1) > 0.5


def test_verdict_sees_the_imu_noise():
    """IMU noise is process noise to the output-error model: with the estimator told the
    IMU's true noise, sigma holds its share (the covariance is above Cramer-Rao + the
    share), which makes most of bias_p's, and the verdict notes it (a note, not suspect);
    with a quiet IMU (noise.* of the IMU 1e-12) the share is nil and no note."""
    imu = {f"noise.{k}": sim.NOISE_SIGMA[k] for k in QUIET_IMU}
    noisy = filter_then_fit([flight(71, duration=60.0, quiet=False)], params(**imu))
    v = oem_verdict(noisy, params(**imu))
    note = [(lv, r) for lv, r in v.findings if "IMU noise's share" in r]
    assert len(note) == 1 and note[0][0] == "note" and "bias_p" in note[0][1], v.findings
    i = ERROR_NAMES.index("bias_p")
    share, sig = noisy.error_sigmas("imu_noise")[i], noisy.error_sigmas()[i]
    assert 0.7 * sig < share <= sig * (1 + 1e-12)
    d = np.sqrt(np.diag(noisy.cov))
    gap = (noisy.cov - noisy.cov_cr - noisy.cov_imu) / np.outer(d, d)
    assert np.linalg.eigvalsh(0.5 * (gap + gap.T)).min() > -1e-9
    quiet_p = params(**{k: 1e-12 for k in imu})
    quiet = oem.fit([segment(flight(72))], quiet_p, truth(flight(72)))
    assert np.all(quiet.error_sigmas("imu_noise") < 1e-6 * quiet.error_sigmas() + 1e-30)
    assert not any("IMU noise's share" in r for r in oem_verdict(quiet, quiet_p).reasons)


def test_autocorrelation_and_fast_len():
    assert oem._fast_len(17) >= 17 and oem._fast_len(1001) in (1024, 1080, 1125)
    v = np.random.default_rng(1).normal(size=5000)
    rho = oem.autocorrelation(v, 3)
    assert rho[0] == 1.0 and np.all(np.abs(rho[1:]) < 0.05)
    assert math.isnan(oem.autocorrelation(np.zeros(0), 2)[0])


# --- the Earth's rotation -------------------------------------------------------------------

def _gyro_fit(r: sim.SimResult, latitude: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The product's path with ``latitude`` (deg, nan: not modelled): the gyro biases'
    error (3,), their sigma (3,), and the Earth rate's body components at the true
    attitude and heading at 50 deg N averaged over the flight (3,), rad/s. The estimator
    is told the IMU is quiet (noise.* 1e-9, as the flights are), so sigma holds no IMU
    noise's share."""
    quiet = {f"noise.{k}": 1e-9 for k in QUIET_IMU}
    f = filter_then_fit([r], params(latitude=latitude, **quiet))
    assert f.converged
    z = np.abs(f.errors - truth(r))[f.free] / f.error_sigmas()[f.free]
    gyro = [ERROR_NAMES.index(f"bias_{k}") for k in "pqr"]
    others = [i for i, e in enumerate(f.free.tolist()) if e not in gyro]
    if math.isfinite(latitude) == math.isfinite(r.config.latitude):  # the right model
        assert np.all(z[others] < 4.0), z
    w = earth_rate_body(50.0, r.state[:, 6], r.state[:, 3], r.state[:, 4]).mean(axis=0)
    return (f.errors - truth(r))[gyro], f.error_sigmas()[gyro], w


def test_earth_rotation_out_as_the_sensors_measure_it():
    """With the scale errors, imu_without_earth inverts what a strapdown IMU with those
    errors measures: (1 + s) (true + Earth's) + b -> (1 + s) true + b, the model's input."""
    rng = np.random.default_rng(5)
    true, b, s = rng.normal(size=6), rng.normal(size=6), 0.05 * rng.normal(size=6)
    w = earth_rate_body(50.0, 0.7, 0.1, -0.2)
    v = np.array([120.0, 3.0, 5.0])
    sensed = (1.0 + s) * imu_with_earth(true, w, v) + b
    np.testing.assert_allclose(imu_without_earth(sensed, w, v, s), (1.0 + s) * true + b,
                               rtol=0, atol=1e-12)
    off = imu_without_earth(sensed, w, v) - ((1.0 + s) * true + b)  # the filter's rule
    np.testing.assert_allclose(off[3:], s[3:] * w, rtol=1e-9, atol=0)


def test_earth_rotation_in_the_fit():
    """45 s flights at 50 deg N heading north and east, no IMU noise: with ``latitude``
    the fit recovers the gyro biases within 3 sigma; without it bias_p and bias_q (known
    to a fifth of the Earth rate) take the Earth rate's body components (their mean over
    the flight), more than 3 sigma off, and move with heading as the Earth rate does. The
    negative control: a flight on a non-rotating Earth fitted with ``latitude`` takes
    minus the Earth rate."""
    om = OMEGA_EARTH
    d_none = {}
    for psi0 in (0.0, 0.5 * math.pi):
        r = flight(31, duration=45.0, latitude=50.0, psi0=psi0)
        d, sg, w = _gyro_fit(r, 50.0)
        assert np.all(np.abs(d) < 3.0 * sg), (psi0, d / sg)
        assert np.all(sg[:2] < 0.2 * om)
        d, sg, w = _gyro_fit(r, math.nan)
        assert np.all(np.abs(d[:2] - w[:2]) < 0.25 * om), (psi0, d, w)
        big = np.abs(w[:2]) > 0.5 * om
        assert np.all(np.abs(d[:2][big]) > 3.0 * sg[:2][big]), (psi0, d / sg)
        d_none[psi0] = (d, w)
    (dn, wn), (de, we) = d_none.values()
    assert np.all(np.abs((de - dn)[:2] - (we - wn)[:2]) < 0.25 * om), (de - dn, we - wn)
    assert np.all(np.abs((we - wn)[:2]) > 0.4 * om)  # the heading did move the Earth rate
    flat = flight(31, duration=45.0, psi0=0.0)
    d, sg, w = _gyro_fit(flat, 50.0)
    assert np.all(np.abs(d[:2] + w[:2]) < 0.25 * om), (d, w)
    assert np.abs(d[0]) > 3.0 * sg[0]


def test_verdict_says_when_the_latitude_is_missing():
    """A flight at 50 deg N fitted without ``latitude``: the gyro biases are known better
    than the Earth rate they then hold, so the verdict is suspect and says to set it; with
    ``latitude`` given, no such finding. The estimator is told the IMU is quiet (noise.*
    1e-9, as the flight is), so sigma holds no IMU noise's share."""
    r = flight(31, duration=45.0, latitude=50.0, psi0=0.0)
    quiet = {f"noise.{k}": 1e-9 for k in QUIET_IMU}
    for lat, expect in ((math.nan, True), (50.0, False)):
        p = params(latitude=lat, **quiet)
        v = oem_verdict(filter_then_fit([r], p), p)
        found = [lv for lv, text in v.findings if text.startswith("latitude not given")]
        assert found == (["suspect"] if expect else []), v.reasons
        if expect:
            assert v.status == "suspect"
