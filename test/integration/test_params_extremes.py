"""Every value the schema accepts is computable: each numeric parameter at its extremes.

For every float and int parameter with a range, the smallest and the largest value
``params.validate`` accepts run a short simulated flight through the Sequencer and the
FlightEstimator (what the replay and the node run): no exception, an estimate, and a
finite one (state, errors and sigmas). Values just outside the range are refused with a
one-line ParameterError naming the parameter. The schema's bounds are what make this hold
(before them: prior_sigma.* 1e308 overflowed, noise.V 1e-300 raised a ValueError,
process_noise.* 1e155 froze the estimate).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from flight_state_estimator.core.estimator import FlightEstimator
from flight_state_estimator.core.sequencer import Sequencer
from flight_state_estimator.params import schema as params
from flight_state_estimator.sim import analysis
from flight_state_estimator.sim import sensors as sim

DURATION = 2.0
SKIP = {"diagnostics_rate", "publish_rate", "stale_timeout", "nis_window", "overload_lag"}
"""The node's output and diagnostics rates: no effect on the estimate."""


def _numeric() -> list[tuple[str, float | int]]:
    out = []
    for name, spec in params.PARAMETERS.items():
        if spec.type not in (float, int) or name in SKIP:
            continue
        for bound in (spec.min, spec.max):
            if bound is None:
                continue
            v = bound
            if bound == spec.min and spec.min_exclusive:
                v = math.nextafter(float(bound), math.inf)
            out.append((name, spec.type(v)))
    return out


EXTREMES = _numeric()


@pytest.fixture(scope="module")
def samples():
    res = sim.simulate_flight(sim.SimConfig(duration=DURATION, seed=4))
    return analysis.samples_from_simulation(res)


def _run(p: dict, samples) -> tuple[FlightEstimator, object]:
    est = FlightEstimator(p)
    last = []
    seq = Sequencer(est, float(p["reorder_window"]), on_estimate=last.append)
    for s in samples:
        seq.push(s)
    seq.flush()
    return est, (last[-1] if last else None)


def test_every_numeric_parameter_has_a_finite_range():
    """No open upper bound on a sigma, a noise or a density (a huge one overflows)."""
    for name, spec in params.PARAMETERS.items():
        if spec.type in (float, int) and name not in SKIP:
            assert spec.max is not None and math.isfinite(spec.max), name
            assert spec.min is not None, name


@pytest.mark.parametrize(("name", "value"), EXTREMES, ids=[f"{n}={v:g}" for n, v in EXTREMES])
def test_extreme_value_gives_a_finite_estimate(samples, name, value):
    assert params.validate(name, value) == value
    p = params.defaults()
    p[name] = value
    est, e = _run(p, samples)
    assert e is not None, (name, value, est.counters.skipped, est.counters.dropped)
    assert np.all(np.isfinite(e.z)), (name, value, e.z)
    assert np.all(np.isfinite(e.sigma())), (name, value, e.sigma())
    assert est.counters.refused_nonfinite < 10, (name, value, est.counters.refused_nonfinite)


@pytest.mark.parametrize(("name", "value"), [
    ("prior_sigma.bias_ax", 1e308), ("initial_sigma.u", 1e308), ("noise.V", 1e-300),
    ("process_noise.u", 1e155), ("random_walk.bias_h", 1e200), ("noise.ax", 0.0),
])
def test_values_that_cannot_be_computed_are_refused_in_one_line(name, value):
    with pytest.raises(params.ParameterError) as exc:
        params.validate(name, value)
    text = str(exc.value)
    assert name in text and "\n" not in text and "must be" in text


def test_live_changes_to_the_extremes_keep_the_estimate_finite(samples):
    """The node applies live changes through set_param: the extremes of every live
    parameter, set half way through, keep it finite too."""
    base = params.defaults()
    half = len(samples) // 2
    for name, value in EXTREMES:
        if not params.PARAMETERS[name].live:
            continue
        est = FlightEstimator(base)
        last = []
        seq = Sequencer(est, float(base["reorder_window"]), on_estimate=last.append)
        for i, s in enumerate(samples):
            if i == half:
                est.set_param(name, params.check_live_change(name, value, base[name]))
            seq.push(s)
        assert last and np.all(np.isfinite(last[-1].z)), (name, value)
        assert np.all(np.isfinite(last[-1].sigma())), (name, value)
