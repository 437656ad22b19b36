"""Measurement Jacobians at a lagged reference (models/lagged.py): the wrapper, its compiled
kernels against numpy, the estimator's wiring, and the long-trim drift it removes (seeded)."""

from __future__ import annotations

import numpy as np
import pytest

from flight_state_estimator.core import jit
from flight_state_estimator.core.estimator import FlightEstimator
from flight_state_estimator.core.models.aircraft import AircraftOutputs, _rk4_scalar
from flight_state_estimator.core.models.lagged import LaggedJacobianOutputs
from flight_state_estimator.core.names import AUG_NAMES, N_AUG, N_STATE, VANE_SCALE0
from flight_state_estimator.core.reference import LinearizedOutputs, ReferenceTrajectory
from flight_state_estimator.core.sequencer import Sequencer
from flight_state_estimator.params import schema as pr
from flight_state_estimator.sim import analysis as an
from flight_state_estimator.sim import sensors as sim

G = 9.80665
ALL = np.arange(6)


def _z(rng: np.random.Generator) -> np.ndarray:
    z = np.zeros(N_AUG)
    z[:N_STATE] = [50.0, 1.0, 3.0, 0.05, 0.2, 1000.0]
    z[N_STATE:] = 0.01 * rng.standard_normal(N_AUG - N_STATE)
    return z


def _imu(rng: np.random.Generator) -> np.ndarray:
    return np.array([0.5, 0.1, -9.7, 0.02, -0.01, 0.03]) + 0.01 * rng.standard_normal(6)


@pytest.mark.parametrize("use_jit", [False, True])
def test_reference_is_the_open_loop_rk4_with_the_estimates_errors(use_jit):
    if use_jit and not jit.HAVE_NUMBA:
        pytest.skip("numba not installed")
    rng = np.random.default_rng(1)
    z, u, dt = _z(rng), _imu(rng), 0.005
    outputs = AircraftOutputs()
    outputs.use_jit = use_jit
    lag = LaggedJacobianOutputs(outputs, G, interval=0.02)
    assert lag.use_jit == use_jit
    lag.advance(z, u, dt)  # the first call starts the reference at z's states
    bias, scale = z[N_STATE:N_STATE + 6], z[N_STATE + 6:N_STATE + 12]
    a = (u - bias) / (1.0 + scale)
    expect = np.array(_rk4_scalar(z[:N_STATE], a, G, dt)[0])
    np.testing.assert_allclose(lag.x_ref, expect, rtol=1e-13, atol=1e-12)
    # open loop: the next steps integrate the reference itself, whatever z's states are
    z2 = z.copy()
    z2[:N_STATE] += 0.3
    lag.advance(z2, u, dt)
    expect = np.array(_rk4_scalar(expect, a, G, dt)[0])
    np.testing.assert_allclose(lag.x_ref, expect, rtol=1e-13, atol=1e-12)
    # reset when the interval has elapsed (0.005 s steps, 0.02 s interval: the 5th advance)
    for _ in range(2):
        lag.advance(z2, u, dt)
    assert lag.age == pytest.approx(0.02)
    lag.advance(z2, u, dt)
    expect = np.array(_rk4_scalar(z2[:N_STATE], a, G, dt)[0])
    np.testing.assert_allclose(lag.x_ref, expect, rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize("use_jit", [False, True])
def test_residual_at_the_estimate_jacobian_at_the_reference(use_jit):
    if use_jit and not jit.HAVE_NUMBA:
        pytest.skip("numba not installed")
    rng = np.random.default_rng(2)
    z = _z(rng)
    outputs = AircraftOutputs()
    outputs.use_jit = use_jit
    lag = LaggedJacobianOutputs(outputs, G, interval=5.0)
    y = outputs.predict(z, ALL)[0] + 1e-3 * rng.standard_normal(6)
    # no reference yet: exactly the wrapped model
    nu, H = lag.innovation(z, y, ALL)
    yp, H0 = outputs.predict(z, ALL)
    np.testing.assert_array_equal(nu, outputs.residual(y, yp, ALL))
    np.testing.assert_array_equal(H, H0)
    lag.advance(z, _imu(rng), 0.01)
    lag.x_ref = lag.x_ref + np.array([0.5, -0.3, 0.4, 0.01, -0.02, 3.0])
    zr = z.copy()
    zr[:N_STATE] = lag.x_ref
    nu, H = lag.innovation(z, y, ALL)
    np.testing.assert_allclose(nu, outputs.residual(y, outputs.predict(z, ALL)[0], ALL),
                               rtol=0, atol=1e-15)
    np.testing.assert_allclose(H, outputs.predict(zr, ALL)[1], rtol=1e-14, atol=1e-15)
    assert np.abs(H[:, :N_STATE] - H0[:, :N_STATE]).max() > 1e-4  # the slope did change
    # the error columns: unit for the biases, the (reference's) true alpha and beta for
    # the vane scale factors
    np.testing.assert_array_equal(H[:, N_STATE:VANE_SCALE0], H0[:, N_STATE:VANE_SCALE0])
    yp2, H2 = lag.predict(z, ALL)
    np.testing.assert_array_equal(yp2, outputs.predict(z, ALL)[0])
    np.testing.assert_allclose(H2, H, rtol=1e-14, atol=1e-15)
    sub = np.array([1, 2, 3])
    nu_s, H_s = lag.innovation(z, y[sub], sub)
    np.testing.assert_allclose(nu_s, nu[sub], rtol=0, atol=1e-15)
    np.testing.assert_allclose(H_s, H[sub], rtol=1e-14, atol=1e-15)


def test_interval_must_be_positive():
    with pytest.raises(ValueError, match="reset interval"):
        LaggedJacobianOutputs(AircraftOutputs(), G, 0.0)


def _initialized(params: dict, reference=None) -> FlightEstimator:
    res = sim.simulate_flight(sim.SimConfig(duration=2.0, seed=3))
    samples = an.samples_from_simulation(res)
    est = FlightEstimator(params, reference)
    seq = Sequencer(est, float(params["reorder_window"]))
    for s in samples:
        seq.push(s)
        if est.filter is not None:
            break
    assert est.filter is not None
    return est


def test_estimator_wiring():
    est = _initialized(pr.defaults())
    assert isinstance(est.filter.measurement, LaggedJacobianOutputs)
    assert est.filter.measurement.interval == pr.defaults()["jacobian_reset_interval"]
    est0 = _initialized(dict(pr.defaults(), jacobian_reset_interval=0.0))
    assert not isinstance(est0.filter.measurement, LaggedJacobianOutputs)
    assert est0._lagged is None
    # the relinearized pass linearizes about its reference instead
    ref = ReferenceTrajectory(np.array([0.0]), np.zeros((1, N_AUG)))
    est_r = _initialized(pr.defaults(), ref)
    assert isinstance(est_r.filter.measurement, LinearizedOutputs)
    assert est_r._lagged is None


@pytest.fixture(scope="module")
def trim_flight():
    """600 s: the maneuver program (180 s), then 7 min of trim; seed 5 (sim defaults)."""
    res = sim.simulate_flight(sim.SimConfig(duration=600.0, seed=5))
    return res, an.samples_from_simulation(res)


def test_long_trim_no_drift_with_the_lagged_reference(trim_flight):
    """During a trim u, bias_V and the gyro scale factors are not observable: they must not
    move. With H at the running estimate (0 s, the negative control) bias_V drifts with
    the square of the alpha/beta noise; with the default lagged reference it does not."""
    res, samples = trim_flight
    i = AUG_NAMES.index("bias_V")
    drift = {}
    for lag in (pr.defaults()["jacobian_reset_interval"], 0.0):
        r = an.run_filter(res, dict(pr.defaults(), jacobian_reset_interval=lag), samples,
                          record_every=60.0)
        k180 = int(np.argmin(np.abs(r.t - 180.0)))
        drift[lag] = (r.err[-1, i] - r.err[k180, i], r.sigma[-1, i])
    (d5, s5), (d0, s0) = drift[pr.defaults()["jacobian_reset_interval"]], drift[0.0]
    assert abs(d5) < 0.2 * s5, drift  # measured: -0.005 m/s, sigma 0.15
    assert d0 < -0.5 * s0, drift  # the negative control does drift (measured -0.13 m/s)


def test_long_trim_no_drift_relinearized(trim_flight):
    """The relinearized pass 3 takes its Jacobians at pass 2's lagged reference states, not
    at pass 2's predicted states (which carry the noise and made it drift: -0.127 m/s of
    bias_V over this trim, -0.85 sigma)."""
    res, samples = trim_flight
    i = AUG_NAMES.index("bias_V")
    r = an.run_filter(res, dict(pr.defaults(), relinearize=True), samples, record_every=60.0)
    k180 = int(np.argmin(np.abs(r.t - 180.0)))
    drift = r.err[-1, i] - r.err[k180, i]
    assert abs(drift) < 0.2 * r.sigma[-1, i], (drift, r.sigma[-1, i])
