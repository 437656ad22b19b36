"""Late measurements (delay.* parameters): the output rates, the simulator, the estimator.

A sample stamped t that measured the aircraft at t - delay is taken forward to t with
y + delay * dy/dt. Seeded; the flights are simulated in memory (no bag).
"""

from __future__ import annotations

import numpy as np
import pytest

from flight_state_estimator.core.models.aircraft import output_rates, outputs, rk4_step
from flight_state_estimator.core.names import ERROR_NAMES, N_STATE
from flight_state_estimator.params import schema as params
from flight_state_estimator.sim import analysis
from flight_state_estimator.sim import flight as sim_flight
from flight_state_estimator.sim import sensors as sim

G = 9.80665
DELAYS = {"attitude": 0.03, "air_data": 0.05, "altitude": 0.1}


def test_output_rates_match_finite_differences() -> None:
    rng = np.random.default_rng(8)
    for _ in range(20):
        x = np.array([rng.uniform(40, 80), rng.uniform(-4, 4), rng.uniform(-6, 8),
                      rng.uniform(-0.4, 0.4), rng.uniform(-0.9, 0.9), rng.uniform(0, 3000)])
        imu = np.array([rng.uniform(-2, 2), rng.uniform(-1, 1), rng.uniform(-15, -5),
                        rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)])
        eps = 1e-5
        fd = (outputs(rk4_step(x, imu, G, eps)) - outputs(rk4_step(x, imu, G, -eps))) / (2 * eps)
        np.testing.assert_allclose(output_rates(x, imu, G), fd, rtol=1e-6, atol=1e-8)


def test_delay_parameters_declared_with_range_and_live() -> None:
    for kind in ("air_data", "altitude", "attitude"):
        spec = params.PARAMETERS[f"delay.{kind}"]
        assert spec.default == 0.0 and spec.unit == "s" and spec.live
        with pytest.raises(params.ParameterError):
            params.validate(f"delay.{kind}", -0.01)
        with pytest.raises(params.ParameterError):
            params.validate(f"delay.{kind}", 2.0)


def test_simulator_delays_the_samples() -> None:
    base = dict(duration=6.0, seed=5, noise={k: 0.0 for k in sim.NOISE_NAMES})
    plain = sim.simulate_flight(sim.SimConfig(**base))
    late = sim.simulate_flight(sim.SimConfig(**base, delays={"attitude": 0.04}))
    a0, a1 = plain.samples["attitude"]["true"], late.samples["attitude"]["true"]
    # 50 Hz: 0.04 s is two samples; the first ones hold the initial state
    np.testing.assert_allclose(a1[2:], a0[:-2], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(late.samples["air_data"]["true"],
                                  plain.samples["air_data"]["true"])
    with pytest.raises(sim_flight.SimError):
        sim.SimConfig(delays={"imu": 0.01}).validate()
    with pytest.raises(sim_flight.SimError):
        sim.SimConfig(delays={"attitude": -0.01}).validate()


def _worst(result, p) -> tuple[float, str]:
    run = analysis.run_filter(result, p)
    z = np.abs(run.err[-1, N_STATE:] / run.sigma[-1, N_STATE:])
    i = int(np.argmax(z))
    return float(z[i]), ERROR_NAMES[i]


@pytest.fixture(scope="module")
def late_flight():
    return sim.simulate_flight(sim.SimConfig(duration=60.0, seed=2, delays=DELAYS))


def test_estimator_with_the_delays_recovers_the_errors(late_flight) -> None:
    """Compensated, every error is inside 3 sigma; not compensated (the negative control),
    the delays show up as instrument errors outside it."""
    p = params.defaults()
    worst_off = _worst(late_flight, p)
    for k, v in DELAYS.items():
        p["delay." + k] = v
    worst_on = _worst(late_flight, p)
    assert worst_on[0] < 3.0, worst_on
    assert worst_off[0] > 3.5, worst_off
