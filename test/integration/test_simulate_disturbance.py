"""The simulator's unmodelled disturbance (the model error process_noise.* allows for)."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from flight_state_estimator.params import schema as pr
from flight_state_estimator.sim import cli as sim_cli
from flight_state_estimator.sim import flight as sim_flight
from flight_state_estimator.sim import output as sim_output
from flight_state_estimator.sim import sensors as sim


def test_one_step_kick_is_the_drawn_increment() -> None:
    """After one RK4 step the disturbed state differs from the exact one by sqrt(dt) d N(0,1)."""
    prog = sim_flight.build_program(2.0)
    dt = 1.0 / 400.0
    dens = np.array([0.1, 0.2, 0.3, 0.001, 0.002, 0.05])
    exact = sim_flight.integrate(prog, 4 * dt, dt)
    dist = sim_flight.integrate(prog, 4 * dt, dt, disturbance=dens, rng=np.random.default_rng(3))
    kick = np.random.default_rng(3).standard_normal((4096, 6))[0] * math.sqrt(dt) * dens
    np.testing.assert_allclose(dist.x[1, :6] - exact.x[1, :6], kick, rtol=1e-9, atol=1e-15)
    assert dist.x[1, 6] == exact.x[1, 6]  # heading is not disturbed
    np.testing.assert_array_equal(dist.x[0], exact.x[0])


def test_increments_have_the_stated_density() -> None:
    """Over a flight, x_{k+1} - RK4(x_k) has std sqrt(dt) * density in each state."""
    dur, dt = 20.0, 1.0 / 400.0
    dens = np.array([sim.default_disturbance(1.0)[k] for k in sim.DISTURBANCE_NAMES])
    tr = sim_flight.integrate(sim_flight.build_program(dur), dur, dt, disturbance=dens,
                       rng=np.random.default_rng(11))
    # the RK4 step from x_k is x_k + dt * xdot_k + O(dt^2): what is left is the kick
    d = tr.x[1:, :6] - tr.x[:-1, :6] - dt * tr.xdot[:-1, :6]
    n = d.shape[0]
    std = d.std(axis=0)
    want = math.sqrt(dt) * dens
    # chi-square: the sample std of n draws is within 5 % for n = 8000 (z ~ 6)
    assert n == 8000
    np.testing.assert_allclose(std, want, rtol=0.05)


def test_default_is_exact_and_recorded() -> None:
    cfg = sim.SimConfig(duration=2.0, seed=4)
    a = sim.simulate_flight(cfg)
    cfg2 = sim.SimConfig(duration=2.0, seed=4, disturbance={k: 0.0 for k in sim.DISTURBANCE_NAMES})
    b = sim.simulate_flight(cfg2)
    np.testing.assert_array_equal(a.state, b.state)
    cfg3 = sim.SimConfig(duration=2.0, seed=4, disturbance=sim.default_disturbance(1.0))
    c = sim.simulate_flight(cfg3)
    assert not np.array_equal(a.state, c.state)
    # the sensor noise streams do not depend on the disturbance stream
    for s in (a, c):
        assert s.errors == a.errors
    gain = np.array([1.0, 1.0 + a.errors["scale_alpha"], 1.0 + a.errors["scale_beta"]])

    def air_noise(r: sim.SimResult) -> np.ndarray:  # measured - (gain * true): noise + bias
        return r.samples["air_data"]["meas"] - gain * r.samples["air_data"]["true"]

    np.testing.assert_allclose(air_noise(a), air_noise(c), atol=1e-12)
    truth = sim_output.truth_dict(c, {})
    assert truth["disturbance"] == pytest.approx(
        {k: float(pr.defaults()[f"process_noise.{k}"]) for k in sim.DISTURBANCE_NAMES})


def test_bad_disturbance_is_refused() -> None:
    with pytest.raises(sim_flight.SimError, match="unknown disturbance"):
        sim.SimConfig(duration=2.0, disturbance={"x": 1.0}).validate()
    with pytest.raises(sim_flight.SimError, match=">= 0"):
        sim.SimConfig(duration=2.0, disturbance={"u": -1.0}).validate()


def test_open_loop_inputs_are_those_of_the_undisturbed_flight() -> None:
    """Open loop: the true IMU inputs equal the exact flight's; closed loop they do not."""
    dur, dt = 20.0, 1.0 / 400.0
    dens = np.array([sim.default_disturbance(1.0)[k] for k in sim.DISTURBANCE_NAMES])
    prog = sim_flight.build_program(dur)
    exact = sim_flight.integrate(prog, dur, dt)
    opened = sim_flight.integrate(prog, dur, dt, disturbance=dens, rng=np.random.default_rng(5),
                           disturbance_feedback=False)
    closed = sim_flight.integrate(prog, dur, dt, disturbance=dens, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(opened.inputs, exact.inputs)
    assert np.abs(closed.inputs - exact.inputs).max() > 1e-4  # the autopilot reacted
    # the same kicks drive both disturbed flights: their first step is the same
    np.testing.assert_array_equal(opened.x[:2], closed.x[:2])
    assert np.abs(opened.x[:, :6] - exact.x[:, :6]).max() > 1e-3
    # open loop, x_{k+1} - RK4(x_k) with the recorded inputs is the kick alone (std check)
    d = opened.x[1:, :6] - opened.x[:-1, :6] - dt * opened.xdot[:-1, :6]
    np.testing.assert_allclose(d.std(axis=0), math.sqrt(dt) * dens, rtol=0.05)


def test_open_loop_is_recorded_in_the_truth() -> None:
    cfg = sim.SimConfig(duration=2.0, seed=4, disturbance=sim.default_disturbance(1.0),
                        disturbance_feedback=False)
    truth = sim_output.truth_dict(sim.simulate_flight(cfg), {})
    assert truth["disturbance_feedback"] is False
    parser = argparse.ArgumentParser()
    sim_cli.add_arguments(parser)
    opts = ["--out", "x", "--disturbance", "1"]
    assert sim_cli.config_from_args(parser.parse_args(opts)).disturbance_feedback is True
    cfg = sim_cli.config_from_args(parser.parse_args([*opts, "--disturbance-open-loop"]))
    assert cfg.disturbance_feedback is False
