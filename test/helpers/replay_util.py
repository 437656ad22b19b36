"""Helpers for the replay tests: short simulated bags and bags rewritten with defects.

No tests here; the tests import what they need (the session bags built from these are
conftest.py's fixtures sim_bag and tiny_bag).
"""

from __future__ import annotations

import os

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", "90")
os.environ.setdefault("MPLBACKEND", "Agg")

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from flight_state_estimator.ros import bagio
from flight_state_estimator.sim import output as sim_output
from flight_state_estimator.sim import sensors as sim

DURATION = 10.0
TINY = 4.0
SEED = 7


def simulate_bag(path: Path, duration: float = DURATION, seed: int = SEED,
                 storage: str = "sqlite3", **config: object) -> Path:
    """A simulated flight written as a bag (truth.json inside)."""
    result = sim.simulate_flight(sim.SimConfig(duration=duration, seed=seed, **config))
    sim_output.write_simulation(result, path, storage=storage)
    return path


# Message payload (floats after the header) of each input kind, from read_input_arrays.
def payload(kind: str, d: dict[str, np.ndarray]) -> np.ndarray:
    if kind == "imu":
        return np.column_stack([d["orientation"], d["orientation_covariance"],
                                d["angular_velocity"], d["angular_velocity_covariance"],
                                d["linear_acceleration"], d["linear_acceleration_covariance"]])
    return {"air_data": d.get("vector"), "altitude": d.get("point"),
            "attitude": d.get("quaternion")}[kind]


Arrays = dict[str, dict[str, np.ndarray]]


def read_arrays(bag: Path) -> Arrays:
    """{kind: {"stamp_ns", "bag_ns", "values"}} of a bag's input topics."""
    raw = bagio.read_input_arrays(bag)
    return {k: {"stamp_ns": d["stamp_ns"].copy(), "bag_ns": d["bag_ns"].copy(),
                "values": payload(k, d).copy()} for k, d in raw.items()}


def write_arrays(path: Path, arrays: Arrays, storage: str = "sqlite3",
                 topics: dict[str, str] | None = None, types: dict[str, str] | None = None,
                 truth_from: Path | None = None) -> Path:
    """Write ``arrays`` (as read_arrays gives) as a bag; topic names / types overridable."""
    tds = []
    # measurements before the IMU on equal bag timestamps, as the simulator writes them
    for kind in ("air_data", "altitude", "attitude", "imu"):
        if kind not in arrays:
            continue
        d = arrays[kind]
        topic = (topics or {}).get(kind, bagio.BAG_TOPICS[kind])
        typ = (types or {}).get(kind, bagio.INPUT_TYPES[kind])
        data = bagio.encode_stamped_batch(d["stamp_ns"], bagio.FRAME_IDS[kind], d["values"])
        tds.append(bagio.TopicData(topic, typ, np.asarray(d["bag_ns"], np.int64), data))
    bagio.write_bag(path, tds, storage=storage)
    if truth_from is not None:
        shutil.copy(truth_from / bagio.TRUTH_JSON, path / bagio.TRUTH_JSON)
    return path


def rewrite(src: Path, dst: Path, edit: Callable[[Arrays], None], **kw: object) -> Path:
    """Copy bag src to dst with the arrays edited in place by ``edit``."""
    arrays = read_arrays(src)
    edit(arrays)
    return write_arrays(dst, arrays, **kw)


def first_seconds(seconds: float) -> Callable[[Arrays], None]:
    """An edit for rewrite(): keep the first ``seconds`` s of every topic."""
    def edit(arrays: Arrays) -> None:
        t0 = min(int(d["stamp_ns"][0]) for d in arrays.values())
        for d in arrays.values():
            keep = d["stamp_ns"] < t0 + int(seconds * 1e9)
            for k in d:
                d[k] = d[k][keep]

    return edit


def replay_two_maneuvers(sim_bag: Path, tmp: Path, method: str) -> tuple[Path, dict]:
    """``replay BAG SHORT --method method`` (no report, no bag), SHORT the first 2 TINY s of
    BAG: the output folder and its summary.json."""
    from flight_state_estimator.replay import cli as replay_cli
    short = rewrite(sim_bag, tmp / "short", first_seconds(2 * TINY))
    out = tmp / "two"
    rc = replay_cli.main([str(sim_bag), str(short), "--out", str(out), "--method", method,
                          "--quiet", "--no-report", "--no-bag"])
    assert rc == 0
    return out, json.loads((out / "summary.json").read_text())
