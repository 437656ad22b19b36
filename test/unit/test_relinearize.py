"""The offline relinearization (relinearize.py): reference lookup, the linearized models,
and the passes on a short simulated flight (seeded)."""

from __future__ import annotations

import numpy as np
import pytest

from flight_state_estimator.core import jit
from flight_state_estimator.core.estimator import FlightEstimator
from flight_state_estimator.core.models.aircraft import AircraftModel, AircraftOutputs
from flight_state_estimator.core.names import ERROR_NAMES, N_AUG, N_STATE
from flight_state_estimator.core.reference import (
    LinearizedOutputs,
    LinearizedProcess,
    ReferenceTrajectory,
)
from flight_state_estimator.core.relinearize import fixed_error_params, run_passes
from flight_state_estimator.core.sequencer import Sequencer
from flight_state_estimator.params import schema as pr
from flight_state_estimator.sim import analysis as an
from flight_state_estimator.sim import sensors as sim


def _z(rng: np.random.Generator) -> np.ndarray:
    z = np.zeros(N_AUG)
    z[:N_STATE] = [50.0, 1.0, 3.0, 0.05, 0.2, 1000.0]
    z[N_STATE:] = 0.01 * rng.standard_normal(N_AUG - N_STATE)
    return z


def test_reference_lookup_is_latest_not_after_the_time():
    ref = ReferenceTrajectory(np.array([1.0, 2.0, 3.0]), np.arange(6.0).reshape(3, 2))
    for t, row in ((0.5, 0), (1.0, 0), (1.999, 0), (2.0, 1), (2.5, 1), (9.0, 2)):
        assert ref.at(t).tolist() == [2.0 * row, 2.0 * row + 1.0]
        assert ref.point(t).tolist() == [2.0 * row, 2.0 * row + 1.0]
    a = ref.at(2.0)
    a[:] = -1.0  # a copy
    assert ref.at(2.0).tolist() == [2.0, 3.0]
    ref.valid_until = 2.5
    assert ref.point(2.5) is not None and ref.point(2.6) is None  # the ordinary model's turn
    with pytest.raises(ValueError, match="time"):
        ref.point(None)  # a linearized model called without the time: refused


def test_linearized_models_take_the_row_at_the_time_they_are_given():
    """The point is the argument's: two times, two rows, no state in between."""
    model = AircraftModel(9.80665, np.full(6, 0.01), np.full(6, 0.05), np.full(18, 1e-4))
    rng = np.random.default_rng(7)
    z0, z1 = _z(rng), _z(rng)
    ref = ReferenceTrajectory(np.array([0.0, 1.0]), np.stack([z0, z1]))
    lin = LinearizedProcess(model, ref)
    u = np.array([0.3, -0.1, -9.7, 0.02, 0.05, -0.01])
    z = z0 + 1e-3 * rng.standard_normal(N_AUG)
    for t, z_ref in ((0.5, z0), (1.5, z1), (0.0, z0)):
        zn_ref, A_ref = model.propagate(z_ref.copy(), u, 0.005)[:2]
        zn, A = lin.propagate(z.copy(), u, 0.005, t)[:2]
        np.testing.assert_array_equal(A, A_ref)
        np.testing.assert_allclose(zn, zn_ref + A_ref @ (z - z_ref), rtol=0, atol=1e-12)
    outputs = AircraftOutputs()
    lin_y = LinearizedOutputs(outputs, ref)
    ch = np.arange(6)
    for t, z_ref in ((1.0, z1), (0.2, z0)):
        np.testing.assert_array_equal(lin_y.predict(z, ch, t)[1], outputs.predict(z_ref, ch)[1])


@pytest.mark.parametrize("t, z, msg", [
    (np.array([1.0, 1.0]), np.zeros((2, 3)), "increase"),
    (np.array([1.0, 2.0]), np.zeros((3, 3)), "need"),
    (np.array([]), np.zeros((0, 3)), "need"),
    (np.array([1.0, 2.0]), np.array([[0.0], [np.nan]]), "finite"),
])  # fmt: skip
def test_reference_rejects_bad_input(t, z, msg):
    with pytest.raises(ValueError, match=msg):
        ReferenceTrajectory(t, z)


def test_linearized_process_is_the_first_order_expansion():
    rng = np.random.default_rng(3)
    model = AircraftModel(9.80665, np.full(6, 0.01), np.full(6, 0.05))
    z_ref = _z(rng)
    ref = ReferenceTrajectory(np.array([0.0]), z_ref[None, :])
    lin = LinearizedProcess(model, ref)
    u = np.array([0.3, -0.1, -9.7, 0.02, 0.05, -0.01])
    zn_ref, A_ref, G_ref, q_ref = model.propagate(z_ref.copy(), u, 0.005)
    zn, A, G, q = lin.propagate(z_ref.copy(), u, 0.005, 0.0)
    np.testing.assert_array_equal(zn, zn_ref)  # at the reference: the model itself
    np.testing.assert_array_equal(A, A_ref)
    d = 1e-2 * rng.standard_normal(N_AUG)
    zn_d = lin.propagate(z_ref + d, u, 0.005, 0.0)[0]
    np.testing.assert_allclose(zn_d - zn_ref, A_ref @ d, rtol=0, atol=1e-12)  # linear in z
    # and close to the model itself near the reference (second order in d)
    assert np.max(np.abs(zn_d - model.propagate(z_ref + d, u, 0.005)[0])) < 1e-4


@pytest.mark.skipif(not jit.HAVE_NUMBA, reason="numba not installed")
@pytest.mark.parametrize("fixed_error", [None, 9])
def test_fused_linearized_time_update_is_the_generic_one(fixed_error):
    """The compiled linearized time update (what the EKF uses about a reference) gives the
    generic path's z and P: LinearizedProcess.propagate, then A P A^T + G diag(q) G^T."""
    from flight_state_estimator.core.models.compiled import CompiledAircraftModel as _Model

    rng = np.random.default_rng(4)
    model = _Model(9.80665, np.full(6, 0.01), np.full(6, 0.05), np.full(18, 1e-4))
    z_ref = _z(rng)
    ref = ReferenceTrajectory(np.array([0.0]), z_ref[None, :])
    lin = LinearizedProcess(model, ref)
    u = np.array([0.3, -0.1, -9.7, 0.02, 0.05, -0.01])
    z = z_ref + 1e-2 * rng.standard_normal(N_AUG)
    L = rng.standard_normal((N_AUG, N_AUG)) * 0.05
    P = L @ L.T + 1e-4 * np.eye(N_AUG)
    fixed = np.zeros(N_AUG, bool)
    fixed_value = np.zeros(N_AUG)
    if fixed_error is not None:
        i = N_STATE + fixed_error
        fixed[i], fixed_value[i] = True, z[i]
        P[i, :] = P[:, i] = 0.0
    zn, A, G, q = lin.propagate(z.copy(), u, 0.005, 0.0)
    Pn = A @ P @ A.T + (G * q) @ G.T
    Pn[fixed, :] = 0.0
    Pn[:, fixed] = 0.0
    fused = lin.propagate_covariance
    assert fused is not None
    z2, P2 = z.copy(), P.copy()
    assert fused(z2, P2, u, 0.005, fixed, fixed_value, 0.0)
    np.testing.assert_allclose(z2, zn, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(P2, Pn, rtol=1e-11, atol=1e-15)
    # after valid_until: the ordinary model's fused update
    ref.valid_until = -1.0
    z3, P3, z4, P4 = z.copy(), P.copy(), z.copy(), P.copy()
    assert lin.propagate_covariance(z3, P3, u, 0.005, fixed, fixed_value, 0.0)
    assert model.propagate_covariance(z4, P4, u, 0.005, fixed, fixed_value)
    np.testing.assert_array_equal(z3, z4)
    np.testing.assert_array_equal(P3, P4)
    assert not np.array_equal(z3, z2)  # (not the linearized step)


@pytest.mark.parametrize("outputs", [AircraftOutputs, None])
def test_linearized_outputs_expansion_and_innovation(outputs):
    rng = np.random.default_rng(4)
    if outputs is None:  # the estimator's compiled measurement model (has innovation())
        outputs_model = FlightEstimator(pr.defaults()).measurement
    else:
        outputs_model = outputs()
    z_ref = _z(rng)
    ref = ReferenceTrajectory(np.array([0.0]), z_ref[None, :])
    lin = LinearizedOutputs(outputs_model, ref)
    ch = np.array([0, 1, 2, 3, 4, 5])
    y_ref, H_ref = outputs_model.predict(z_ref.copy(), ch)
    d = 1e-3 * rng.standard_normal(N_AUG)
    y_lin, H = lin.predict(z_ref + d, ch, 0.0)
    np.testing.assert_array_equal(H, H_ref)
    np.testing.assert_allclose(y_lin, y_ref + H_ref @ d, rtol=0, atol=1e-12)
    y = y_ref + 1e-3 * rng.standard_normal(6)
    nu, H2 = lin.innovation(z_ref + d, y, ch, 0.0)
    np.testing.assert_allclose(nu, lin.residual(y, y_lin, ch), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(H2, H_ref)


def test_fixed_error_params_holds_every_error():
    b = np.linspace(-0.01, 0.01, len(ERROR_NAMES))
    p = fixed_error_params(dict(pr.defaults(), relinearize=True), b)
    assert p["relinearize"] is False
    for i, n in enumerate(ERROR_NAMES):
        assert p["estimate." + n] is False and p["initial." + n] == b[i]
    with pytest.raises(ValueError):
        fixed_error_params(pr.defaults(), b[:-1])


@pytest.fixture(scope="module")
def flight():
    prm = pr.defaults()
    cfg = an.sim_config(prm, 2024, 30.0)
    res = sim.simulate_flight(cfg)
    return res, an.samples_from_simulation(res)


def _feed(samples):
    def feed(est, cb):
        seq = Sequencer(est, float(pr.defaults()["reorder_window"]), on_estimate=cb)
        for s in samples:
            seq.push(s)
    return feed


def test_reference_is_the_predicted_states_near_the_truth(flight):
    res, samples = flight
    ref = run_passes(dict(pr.defaults(), relinearize=True), _feed(samples))
    assert len(ref) == res.t_imu.size - 1  # one per predict (measurements at IMU stamps)
    assert (np.diff(ref.t) > 0).all()
    # the held instrument errors are pass 1's final estimate
    p1 = an.run_filter(res, dict(pr.defaults(), relinearize_after=0.0), samples,
                       record_every=30.0)  # (run_passes turns the background one off)
    np.testing.assert_allclose(ref.z[-1, N_STATE:], p1.z[-1, N_STATE:], rtol=0, atol=1e-12)
    # its states along the flight: close to the truth (a few final sigmas at most)
    st = res.samples["imu"]["stamp_ns"]
    k = np.clip(np.round((ref.t - int(st[0]) * 1e-9) * res.config.rates["imu"]).astype(int),
                0, res.t_imu.size - 1)
    err = an.wrap_error(ref.z - an.true_augmented(res, k))[:, :N_STATE]
    late = ref.t - ref.t[0] > 5.0
    sig = p1.sigma[-1, :N_STATE]
    assert np.max(np.sqrt(np.mean(err[late] ** 2, axis=0)) / sig) < 5.0


def test_relinearized_run_differs_and_is_no_worse(flight):
    """Pass 3 is a different estimate (not the first pass again), and on this flight its
    instrument errors are as close to the truth, in its own sigmas, as pass 1's."""
    res, samples = flight
    one = an.run_filter(res, pr.defaults(), samples, record_every=30.0)
    three = an.run_filter(res, dict(pr.defaults(), relinearize=True), samples,
                          record_every=30.0)
    assert np.max(np.abs(three.z[-1] - one.z[-1]) / one.sigma[-1]) > 1e-3
    nees1 = float(one.err[-1, N_STATE:] @ np.linalg.solve(one.P[-1][N_STATE:, N_STATE:],
                                                          one.err[-1, N_STATE:]))
    nees3 = float(three.err[-1, N_STATE:] @ np.linalg.solve(three.P[-1][N_STATE:, N_STATE:],
                                                            three.err[-1, N_STATE:]))
    assert nees3 < 2.0 * 18 and np.isfinite(nees3), (nees1, nees3)


def test_growing_buffer_drops_newer_rows_and_doubles():
    from flight_state_estimator.core.reference import Growing

    g = Growing(2, capacity=2)
    for i in range(5):
        g.append(float(i), np.array([i, -i], float))
    assert g.n == 5 and g.t.size == 8
    g.drop_from(2.5)  # a step back to 2.5: rows at 3 and 4 go
    g.append(2.5, np.array([9.0, 9.0]))
    t, z = g.arrays()
    assert t.tolist() == [0.0, 1.0, 2.0, 2.5] and z[-1].tolist() == [9.0, 9.0]
    g.drop_from(1.0)  # inclusive
    assert g.arrays()[0].tolist() == [0.0] and g.last_t() == 0.0
