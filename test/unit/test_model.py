"""Aircraft model: analytic Jacobians against finite differences, discretization order, guards."""

import math

import numpy as np
import pytest

from flight_state_estimator.core.models.aircraft import (
    AircraftModel,
    AircraftOutputs,
    output_jacobian,
    outputs,
    rk4_step,
    state_derivative,
    state_jacobians,
)
from flight_state_estimator.core.names import N_AUG, N_ERROR

G = 9.80665


def _fd(fun, x0, eps=1e-6):
    y0 = fun(x0)
    J = np.zeros((y0.size, x0.size))
    for i in range(x0.size):
        step = eps * max(1.0, abs(x0[i]))
        xp, xm = x0.copy(), x0.copy()
        xp[i] += step
        xm[i] -= step
        J[:, i] = (fun(xp) - fun(xm)) / (2 * step)
    return J


def _random_point(rng, phi_max=math.radians(80)):
    x = np.array(
        [
            rng.uniform(30, 90),
            rng.uniform(-8, 8),
            rng.uniform(-5, 12),
            rng.uniform(-0.5, 0.5),
            rng.uniform(-phi_max, phi_max),
            rng.uniform(0, 3000),
        ]
    )
    a = np.array(
        [
            rng.uniform(-3, 3),
            rng.uniform(-2, 2),
            rng.uniform(-20, -5),
            rng.uniform(-0.5, 0.5),
            rng.uniform(-0.5, 0.5),
            rng.uniform(-0.5, 0.5),
        ]
    )
    return x, a


def _rel_err(A, B):
    return np.max(np.abs(A - B)) / max(1.0, np.max(np.abs(B)))


@pytest.mark.parametrize("seed", range(20))
def test_state_jacobians_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    x, a = _random_point(rng)
    if seed < 4:
        x[4] = math.radians(80) * (1 if seed % 2 else -1) + rng.uniform(-0.01, 0.01)
    F, Fa = state_jacobians(x, a, G)
    assert _rel_err(F, _fd(lambda xx: state_derivative(xx, a, G), x)) < 1e-6
    assert _rel_err(Fa, _fd(lambda aa: state_derivative(x, aa, G), a)) < 1e-6


@pytest.mark.parametrize("seed", range(20))
def test_output_jacobian_matches_finite_differences(seed):
    rng = np.random.default_rng(100 + seed)
    x, _ = _random_point(rng)
    assert _rel_err(output_jacobian(x), _fd(outputs, x)) < 1e-6
    meas = AircraftOutputs()
    z = np.concatenate([x, rng.normal(0, 0.01, N_AUG - 6)])
    ch = np.arange(6)
    _, H = meas.predict(z, ch)
    assert _rel_err(H, _fd(lambda zz: meas.predict(zz, ch)[0], z)) < 1e-6


def test_outputs_definitions():
    x = np.array([50.0, 5.0, 4.0, 0.1, -0.2, 1234.0])
    h, V, alpha, beta, theta, phi = outputs(x)
    assert V == pytest.approx(math.sqrt(50**2 + 25 + 16))
    assert alpha == pytest.approx(math.atan2(4.0, 50.0))
    assert beta == pytest.approx(math.asin(5.0 / V))
    assert (h, theta, phi) == (1234.0, 0.1, -0.2)


def test_level_unaccelerated_flight_is_steady():
    th = 0.05
    x = np.array([60 * math.cos(th), 0, 60 * math.sin(th), th, 0.0, 1000.0])
    f = np.array([G * math.sin(th), 0.0, -G * math.cos(th), 0, 0, 0])  # specific force, FRD
    xd = state_derivative(x, f, G)
    assert np.allclose(xd, 0.0, atol=1e-12)


def _propagate_fun(model, u, dt):
    return lambda zz: model.propagate(zz, u, dt)[0]


@pytest.mark.parametrize("seed", range(6))
def test_discrete_transition_is_second_order(seed):
    """A (incl. the bias/scale block G) vs the exact Jacobian of the RK4 map: error ~ dt^3."""
    rng = np.random.default_rng(200 + seed)
    x, a = _random_point(rng)
    z = np.concatenate([x, rng.normal(0, 0.02, 6), rng.normal(0, 0.01, 6), np.zeros(6)])
    model = AircraftModel(G, np.full(6, 0.01))
    errs = []
    for dt in (0.04, 0.02, 0.01):
        A = model.propagate(z, a, dt)[1]
        J = _fd(_propagate_fun(model, a, dt), z, eps=1e-5)
        errs.append(np.max(np.abs(A - J)))
    # halving dt divides a third-order error by ~8; allow margin for FD noise
    assert errs[1] < errs[0] / 5 and errs[2] < errs[1] / 5
    assert errs[2] < 2e-5


def test_noise_input_matrix_matches_bias_sensitivity():
    rng = np.random.default_rng(7)
    x, a = _random_point(rng)
    z = np.concatenate([x, rng.normal(0, 0.02, N_ERROR)])
    model = AircraftModel(G, np.full(6, 0.01), np.full(6, 0.1), np.full(N_ERROR, 1e-4))
    z1, A, Gamma, q = model.propagate(z, a, 0.005)
    # IMU noise enters exactly like a bias
    assert np.allclose(Gamma[:6, :6], A[:6, 6:12])
    assert Gamma.shape == (N_AUG, 6 + 6 + N_ERROR) and q.shape == (12 + N_ERROR,)
    assert np.allclose(q[:6], 1e-4) and np.allclose(q[6:12], 0.01 * 0.005)
    assert np.allclose(Gamma[6:, 12:], np.eye(N_ERROR))


def test_rk4_matches_propagate_state():
    rng = np.random.default_rng(3)
    x, a = _random_point(rng)
    model = AircraftModel(G, np.full(6, 0.01))
    z = np.concatenate([x, np.zeros(N_ERROR)])
    assert np.allclose(model.propagate(z, a, 0.01)[0][:6], rk4_step(x, a, G, 0.01))


def test_singularities_do_not_produce_nan():
    model = AircraftModel(G, np.full(6, 0.01))
    for th in (math.pi / 2, -math.pi / 2, math.pi / 2 - 1e-9):
        z = np.zeros(N_AUG)
        z[:6] = (0.0, 0.0, 0.0, th, 0.3, 100.0)
        z1, A, Gam, q = model.propagate(z, np.array([0, 0, -G, 0.1, 0.1, 0.1]), 0.005)
        assert np.all(np.isfinite(z1)) and np.all(np.isfinite(A)) and np.all(np.isfinite(Gam))
        y, H = AircraftOutputs().predict(z, np.arange(6))
        assert np.all(np.isfinite(y)) and np.all(np.isfinite(H))


def test_residual_wraps_angles_only():
    meas = AircraftOutputs()
    ch = np.array([0, 2, 5])
    r = meas.residual(
        np.array([10.0, math.pi - 0.01, -math.pi + 0.01]),
        np.array([0.0, -math.pi + 0.01, math.pi - 0.01]),
        ch,
    )
    assert r[0] == pytest.approx(10.0)
    assert r[1] == pytest.approx(-0.02) and r[2] == pytest.approx(0.02)


@pytest.mark.skipif(
    not __import__("flight_state_estimator.core.jit", fromlist=["x"]).HAVE_NUMBA,
    reason="numba not installed",
)
@pytest.mark.parametrize("seed", range(5))
def test_compiled_propagate_equals_numpy(seed):
    rng = np.random.default_rng(300 + seed)
    x, a = _random_point(rng)
    z = np.concatenate([x, rng.normal(0, 0.02, N_ERROR)])
    rw = np.zeros(N_ERROR)
    rw[[1, 7, 15]] = 1e-4
    model = AircraftModel(G, np.full(6, 0.01), np.array([0.1, 0.1, 0.1, 0, 1e-3, 0.1]), rw)
    jit = model.propagate(z, a, 0.005)
    ref = model.propagate_numpy(z, a, 0.005)
    for got, want in zip(jit, ref, strict=True):
        assert got.shape == want.shape
        assert np.allclose(got, want, rtol=1e-12, atol=1e-14)


@pytest.mark.skipif(not __import__("flight_state_estimator.core.jit", fromlist=["x"]).HAVE_NUMBA,
                    reason="numba not installed")
@pytest.mark.parametrize("seed", range(5))
def test_compiled_outputs_equal_numpy(seed):
    rng = np.random.default_rng(400 + seed)
    x, _ = _random_point(rng)
    z = np.concatenate([x, rng.normal(0, 0.02, N_ERROR)])
    meas = AircraftOutputs()
    for ch in (np.arange(6), np.array([1, 2, 3]), np.array([4, 5]), np.array([0])):
        y, H = meas.predict(z, ch)
        y0, H0 = meas.predict_numpy(z, ch)
        assert np.allclose(y, y0, rtol=1e-13, atol=1e-15) and np.allclose(H, H0, rtol=1e-13, atol=1e-15)


def test_residual_wrap_range():
    meas = AircraftOutputs()
    d = np.linspace(-20, 20, 4001)
    ch = np.full(d.size, 2)
    r = meas.residual(d, np.zeros_like(d), ch)
    assert np.all(r > -math.pi) and np.all(r <= math.pi)
    assert np.allclose(np.cos(r), np.cos(d)) and np.allclose(np.sin(r), np.sin(d))
    assert meas.residual(np.array([-math.pi]), np.array([0.0]), np.array([3]))[0] == pytest.approx(math.pi)


@pytest.mark.skipif(not __import__("flight_state_estimator.core.jit", fromlist=["x"]).HAVE_NUMBA,
                    reason="numba not installed")
def test_compiled_measured_output_rates_equal_the_numpy_reference():
    """The measured outputs' rates (the delays' shift, the health's time-shift test):
    AircraftModel.measured_output_rates compiled (models/_jit.measured_output_rates_kernel)
    equals its numpy reference, output_gain * output_rates at the corrected IMU, to
    round-off; the numpy model gives the reference itself."""
    from flight_state_estimator.core.models.aircraft import (
        AircraftModel,
        corrected_imu,
        measured_output_rates,
        output_gain,
        output_rates,
    )
    from flight_state_estimator.core.names import N_INPUT, N_STATE

    compiled = AircraftModel(9.81, np.full(6, 0.01))
    if not compiled.use_jit:
        pytest.skip("numba switched off (FSE_NO_NUMBA)")
    plain = AircraftModel(9.81, np.full(6, 0.01))
    plain.use_jit = False
    rng = np.random.default_rng(21)
    for _ in range(50):
        z = np.zeros(N_AUG)
        z[:N_STATE] = [rng.uniform(30, 120), rng.uniform(-5, 5), rng.uniform(-8, 10),
                       rng.uniform(-0.5, 0.5), rng.uniform(-1.0, 1.0), rng.uniform(0, 5000)]
        z[N_STATE:] = rng.normal(0.0, 0.02, N_AUG - N_STATE)
        imu = np.r_[rng.normal(0, 3, 3) + np.array([0.0, 0.0, -9.8]), rng.normal(0, 0.3, 3)]
        b, s = N_STATE, N_STATE + N_INPUT
        ref = output_gain(z) * output_rates(z[:N_STATE], corrected_imu(imu, z[b:s],
                                                                     z[s : s + N_INPUT]), 9.81)
        np.testing.assert_array_equal(measured_output_rates(z, imu, 9.81), ref)
        np.testing.assert_array_equal(plain.measured_output_rates(z, imu), ref)
        got = compiled.measured_output_rates(z, imu)
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)


@pytest.mark.skipif(not __import__("flight_state_estimator.core.jit", fromlist=["x"]).HAVE_NUMBA,
                    reason="numba not installed")
def test_compiled_altitude_walk_equals_the_python_reference():
    """bias_h's walk of a step (models/_jit.altitude_walk_kernel, used by the compiled
    model's time updates) is AircraftModel._altitude_walk bit for bit, at any attitude."""
    from flight_state_estimator.core.models.compiled import CompiledAircraftModel

    rng = np.random.default_rng(5)
    model = CompiledAircraftModel(G, np.full(6, 0.01), None, np.full(N_ERROR, 1e-4), 0.02)
    assert model._alt_slot >= 0
    for _ in range(2000):
        z = np.r_[rng.uniform(-150, 150, 3), rng.uniform(-math.pi, math.pi, 2),
                  rng.uniform(0, 9000), rng.normal(0.0, 0.05, N_ERROR)]
        model._altitude_walk(z)
        want = model._rw_var.copy()
        model._rw_var[model._alt_slot] = -1.0
        model._altitude_walk_compiled(z)
        assert model._rw_var.tobytes() == want.tobytes()
    model.set_altitude_scale_sigma(0.0)  # no walk: nothing to set
    model._altitude_walk_compiled(z)
    assert model._alt_slot == -1
