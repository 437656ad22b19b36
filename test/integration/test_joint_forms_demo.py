"""joint (covariance form) and joint_ud (U-D form) agree over the demo flight."""

from pathlib import Path

import numpy as np
import pytest

from flight_state_estimator.core.estimator import FlightEstimator
from flight_state_estimator.core.sequencer import Sequencer
from flight_state_estimator.params import schema as pr
from flight_state_estimator.ros import bagio
from flight_state_estimator.ros.convert import sample_from_msg

BAG = Path(__file__).resolve().parents[2] / "bags" / "demo"
SECONDS = 20.0  # of the demo flight: trim, the 3-2-1-1 and the first doublets


@pytest.fixture(scope="module")
def demo_samples():
    if not (BAG / "metadata.yaml").is_file():
        pytest.skip("no demo bag")
    out, t0 = [], None
    for topic, _, _, msg in bagio.iter_messages(BAG):
        s = sample_from_msg(bagio.topic_kind(topic), msg)
        t0 = s.stamp if t0 is None else t0
        if s.stamp - t0 > SECONDS:
            break
        out.append(s)
    return out


def _final(samples, filt):
    prm = pr.defaults()
    prm["filter"] = filt
    est = FlightEstimator(prm)
    seq = Sequencer(est, prm["reorder_window"])
    for s in samples:
        seq.push(s)
    return est.filter.z, est.filter.covariance(), est.counters


def test_joint_and_joint_ud_agree_on_demo_flight(demo_samples):
    z_c, P_c, n_c = _final(demo_samples, "joint")
    z_u, P_u, n_u = _final(demo_samples, "joint_ud")
    # the same inputs went the same way (what the swap moved depends on the filter)
    n_c.swap_jumps = n_u.swap_jumps = []
    assert n_c.imu_steps > 3000 and n_c == n_u
    scale = np.sqrt(np.maximum(np.diag(P_c), 1e-30))
    # state: relative to its own size or its sigma; covariance: relative to sigma_i sigma_j
    assert np.all(np.abs(z_u - z_c) <= 1e-9 * np.maximum(np.abs(z_c), scale))
    assert np.max(np.abs(P_u - P_c) / np.outer(scale, scale)) < 1e-9
