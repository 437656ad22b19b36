"""The estimator's fused compiled steps equal the steps they fuse, bit for bit.

- an EKF time update with the lagged Jacobian reference (models/_jit.
  lagged_propagate_covariance_kernel: the reference step, bias_h's walk and the covariance
  time update in one call) against LaggedJacobianOutputs.advance and then the time update;
- a covariance filter's measurement update with the aircraft outputs' innovation in the
  same call (models/_jit.innovation_update_kernel) against the innovation and then the
  compiled update (filters/_compiled.cov_update).
"""

import math

import numpy as np
import pytest

from flight_state_estimator.core import jit
from flight_state_estimator.core.filters import make_filter
from flight_state_estimator.core.names import N_AUG, N_ERROR, N_STATE

pytestmark = pytest.mark.skipif(not jit.HAVE_NUMBA, reason="numba not installed")

G = 9.80665


def _models():
    from flight_state_estimator.core.models.compiled import (
        CompiledAircraftModel,
        CompiledAircraftOutputs,
    )

    rw = np.full(N_ERROR, 1e-5)
    model = CompiledAircraftModel(G, np.full(6, 0.02), np.array([0.05, 0.05, 0.05, 0, 1e-3, 0.1]),
                                  rw, 0.01)
    return model, CompiledAircraftOutputs()


def _start(rng):
    x = np.array([60.0, 1.0, 3.0, 0.05, 0.1, 1000.0])
    z0 = np.concatenate([x + rng.normal(0, 0.1, N_STATE), rng.normal(0, 0.01, N_ERROR)])
    L = rng.normal(0, 0.05, (N_AUG, N_AUG))
    P0 = L @ L.T + np.diag(np.full(N_AUG, 1e-3))
    return z0, 0.5 * (P0 + P0.T)


def _imu(rng):
    return np.array([0.5, 0.0, -9.8, 0.0, 0.0, 0.0]) + rng.normal(0, 0.1, 6)


def _same(a, b):
    assert np.asarray(a).tobytes() == np.asarray(b).tobytes()


class _Unfused:
    """A measurement model that hides the wrapped one's fused update (the steps then run
    one after the other, as before the fused call)."""

    def __init__(self, inner):
        self.inner = inner

    def predict(self, z, channels, t=None):
        return self.inner.predict(z, channels, t)

    def residual(self, y, y_pred, channels):
        return self.inner.residual(y, y_pred, channels)

    def innovation(self, z, y, channels, t=None):
        return self.inner.innovation(z, y, channels, t)

    def innovation_update(self, *args, **kwargs):
        return None


@pytest.mark.parametrize("fix", [False, True])
def test_time_update_with_the_reference_fused_equals_advance_then_predict(fix):
    from flight_state_estimator.core.models.lagged import LaggedJacobianOutputs

    rng = np.random.default_rng(11)
    model_a, meas = _models()
    model_b, _ = _models()
    z0, P0 = _start(rng)
    lag_a = LaggedJacobianOutputs(meas, G, 0.02)
    lag_b = LaggedJacobianOutputs(meas, G, 0.02)
    assert lag_a.use_jit
    fa = make_filter("ekf", z0, P0, model_a, lag_a, N_STATE)
    fb = make_filter("ekf", z0, P0, model_b, lag_b, N_STATE)
    if fix:
        for f in (fa, fb):
            f.set_fixed(N_STATE + 3, True)
    for k in range(40):  # the reference is reset every 4 steps
        u = _imu(rng)
        if k == 25:
            u[1] = math.nan  # refused: the reference steps all the same
        assert fa.predict(u, 0.005, 0.005 * k, lag_a) == (k != 25)
        lag_b.advance(fb.z_view(), u, 0.005)
        assert fb.predict(u, 0.005, 0.005 * k) == (k != 25)
        _same(fa.z_view(), fb.z_view())
        _same(fa.covariance(), fb.covariance())
        _same(lag_a.x_ref, lag_b.x_ref)
        assert lag_a.age == lag_b.age
        _same(model_a._rw_var, model_b._rw_var)
        if k == 25:  # NaN in the reference: start it again from the estimate
            lag_a.set_state(None)
            lag_b.set_state(None)
    assert fa.counters == fb.counters


@pytest.mark.parametrize("name", ["ekf", "joint"])
@pytest.mark.parametrize("lagged", [False, True])
def test_update_with_the_innovation_fused_equals_innovation_then_update(name, lagged):
    from flight_state_estimator.core.models.lagged import LaggedJacobianOutputs

    rng = np.random.default_rng(12)
    model, meas = _models()
    z0, P0 = _start(rng)
    if lagged:
        ma = LaggedJacobianOutputs(meas, G, 0.5)
        mb = LaggedJacobianOutputs(meas, G, 0.5)
    else:
        ma = mb = meas
    fa = make_filter(name, z0, P0, model, ma, N_STATE, gate_sigma=3.0)
    fb = make_filter(name, z0, P0, model, _Unfused(mb), N_STATE, gate_sigma=3.0)
    kinds = [np.array([1, 2, 3]), np.array([0]), np.array([4, 5]), np.array([2, 3])]
    n_gated = n_applied = 0
    for k in range(60):
        u = _imu(rng)
        if lagged:
            ma.advance(fa.z_view(), u, 0.005)
            mb.advance(fb.z_view(), u, 0.005)
        fa.predict(u, 0.005, 0.005 * k)
        fb.predict(u, 0.005, 0.005 * k)
        ch = kinds[k % len(kinds)]
        y_pred, _ = meas.predict(fa.z_view(), ch)
        y = y_pred + rng.normal(0, 0.02, ch.size)
        if k % 7 == 3:
            y[0] += 5.0  # gated
        if k % 11 == 5:
            y[:] += 50.0  # every channel gated
        R = np.full(ch.size, 4e-4)
        # (the fused call is there: on copies, it gives a result)
        assert ma.innovation_update(fa.z_view().copy(), fa.covariance(), y, ch, R, 3.0,
                                    np.zeros(N_AUG, bool), np.zeros(N_AUG)) is not None
        ra = fa.update(y, ch, R, t=0.005 * k)
        rb = fb.update(y, ch, R, t=0.005 * k)
        for field in ("channels", "innovation", "S", "accepted"):
            _same(getattr(ra, field), getattr(rb, field))
        assert (ra.applied, math.isnan(ra.nis)) == (rb.applied, math.isnan(rb.nis))
        if ra.applied:
            assert ra.nis == rb.nis
        n_applied += ra.applied
        n_gated += not ra.accepted.all()
        _same(fa.z_view(), fb.z_view())
        _same(fa.covariance(), fb.covariance())
    assert fa.counters == fb.counters
    assert n_applied > 30 and n_gated > 5
