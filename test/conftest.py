"""Shared set-up of the test suite.

Layers, one folder each (a marker of the same name is put on every test in it):

- ``unit/``: the core and the parameters, no bag, no ROS, under a minute together;
- ``integration/``: bags, the command line, simulated and real flights, packaging;
- ``ros/``: the ROS 2 node and player over DDS on this machine (the ROS wheels needed).

``pytest test/unit`` or ``pytest -m "not ros"`` runs a part. The helpers (node_harness,
synthetic, replay_util) are in ``helpers/``, on sys.path for every test. Everything is
seeded; DDS stays on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, each module
its own ROS_DOMAIN_ID).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", "90")
os.environ.setdefault("MPLBACKEND", "Agg")

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "helpers"))

from replay_util import TINY, first_seconds, rewrite, simulate_bag  # noqa: E402

LAYERS = {"unit": "the core and the parameters (no bag, no ROS)",
          "integration": "bags, the command line, flights, packaging",
          "ros": "the ROS 2 node and player over DDS (needs the ROS wheels)"}


def pytest_configure(config: pytest.Config) -> None:
    for name, text in LAYERS.items():
        config.addinivalue_line("markers", f"{name}: {text}")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        layer = Path(str(item.path)).parent.name
        if layer in LAYERS:
            item.add_marker(getattr(pytest.mark, layer))


@pytest.fixture(scope="session")
def sim_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 10 s simulated sqlite3 bag (seed 7) with truth.json inside."""
    return simulate_bag(tmp_path_factory.mktemp("replay") / "flight")


@pytest.fixture(scope="session")
def tiny_bag(sim_bag: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The first 4 s of sim_bag (truth.json copied): for tests that need no convergence."""
    return rewrite(sim_bag, tmp_path_factory.mktemp("replay") / "tiny", first_seconds(TINY),
                   truth_from=sim_bag)
