"""The simulated flight's files: the input messages as a bag, truth.json and truth.csv.

:func:`message_values` turns the measured samples into REP-103 messages at the edge
(frames.frd_to_flu, frames.quat_enu_flu_from_euler), :func:`serialize_messages` into
CDR (bagio's fixed-layout codec); :func:`write_simulation` writes the bag folder
(rosbags, sqlite3 or mcap) with the truth inside (:func:`truth_dict`,
:func:`truth_csv_text`), atomically. Pure numpy + rosbags, no rclpy.
"""

from __future__ import annotations

import csv
import io
import json
import math
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ..core.frames import frd_to_flu, quat_enu_flu_from_euler
from ..core.names import ERROR_NAMES
from ..ros import bagio
from .flight import SimError
from .sensors import DELAY_KINDS, DISTURBANCE_NAMES, NOISE_NAMES, SimResult, t0_to_ns

TRUTH_COLUMNS: tuple[str, ...] = (
    "t", "u", "v", "w", "theta", "phi", "h", "psi", "V", "alpha", "beta",
    "ax", "ay", "az", "p", "q", "r",
)  # fmt: skip
UNITS: dict[str, str] = {
    "t": "s since t0", "u": "m/s", "v": "m/s", "w": "m/s", "theta": "rad", "phi": "rad",
    "h": "m", "psi": "rad", "V": "m/s", "alpha": "rad", "beta": "rad",
    "ax": "m/s^2", "ay": "m/s^2", "az": "m/s^2", "p": "rad/s", "q": "rad/s", "r": "rad/s",
    "t0": "s (UNIX epoch)", "duration": "s", "wind": "m/s NED",
    "air_data_position": "m, body FLU, from the IMU",
    "delays": "s",
    "altitude_scale": "1",
    "isa_deviation": "K",
    "altitude_walk": "1 (bias_h walks; errors.bias_h is its value at the first sample)",
    "errors": "bias_a*: m/s^2, bias_p/q/r: rad/s, scale_*: 1, bias_h: m, bias_V: m/s, "
    "bias_alpha/beta/theta/phi: rad",
    "noise": "one sigma per sample, SI (m/s^2, rad/s, m, m/s, rad)",
    "rates": "Hz",
}  # fmt: skip


def message_values(result: SimResult) -> dict[str, np.ndarray]:
    """Float64 payload (N, n) of each input kind's messages in field order (FLU / ENU)."""
    noise = {k: float(result.config.noise.get(k, 0.0)) for k in NOISE_NAMES}
    out: dict[str, np.ndarray] = {}
    imu = result.samples["imu"]
    n = imu["meas"].shape[0]
    v = np.zeros((n, 37))
    v[:, 3] = 1.0  # orientation (0, 0, 0, 1), not provided:
    v[:, 4] = -1.0  # orientation_covariance[0] = -1
    v[:, 13:16] = frd_to_flu(imu["meas"][:, 3:6])
    v[:, 16] = noise["p"] ** 2
    v[:, 20] = noise["q"] ** 2
    v[:, 24] = noise["r"] ** 2
    v[:, 25:28] = frd_to_flu(imu["meas"][:, 0:3])
    v[:, 28] = noise["ax"] ** 2
    v[:, 32] = noise["ay"] ** 2
    v[:, 36] = noise["az"] ** 2
    out["imu"] = v
    out["air_data"] = result.samples["air_data"]["meas"].copy()
    alt = result.samples["altitude"]["meas"]
    out["altitude"] = np.column_stack([np.zeros(alt.shape[0]), np.zeros(alt.shape[0]), alt[:, 0]])
    att = result.samples["attitude"]
    out["attitude"] = (
        quat_enu_flu_from_euler(att["psi"], att["meas"][:, 0], att["meas"][:, 1]).reshape(-1, 4)
        if att["meas"].shape[0]
        else np.zeros((0, 4))
    )
    return out


def serialize_messages(result: SimResult) -> list[bagio.TopicData]:
    """CDR messages of the four input topics.

    Topic order (= bag order on equal stamps) is that of estimator.KIND_ORDER:
    air_data, altitude, attitude, then the IMU, so that playing the bag in order
    feeds the estimator in its processing order.
    """
    vals = message_values(result)
    topics = []
    for kind in ("air_data", "altitude", "attitude", "imu"):
        st = result.samples[kind]["stamp_ns"]
        data = bagio.encode_stamped_batch(st, bagio.FRAME_IDS[kind], vals[kind]) if st.size else []
        topics.append(bagio.TopicData(bagio.BAG_TOPICS[kind], bagio.INPUT_TYPES[kind], st, data))
    return topics


def summarize_truth(result: SimResult) -> dict[str, Any]:
    """Ranges of the true flight (deg for angles): V, alpha, beta, phi, theta, n, rates, ..."""
    g = result.config.gravity
    st, air, u = result.state, result.air, result.inputs

    def rng(a: np.ndarray, k: float = 1.0) -> list[float]:
        return [round(float(np.min(a)) * k, 3), round(float(np.max(a)) * k, 3)]

    r2d = 180.0 / math.pi
    return {
        "duration_s": round(float(result.t_imu[-1] - result.t_imu[0]), 3) if len(st) else 0.0,
        "V_mps": rng(air[:, 0]),
        "alpha_deg": rng(air[:, 1], r2d),
        "beta_deg": rng(air[:, 2], r2d),
        "phi_deg": rng(st[:, 4], r2d),
        "theta_deg": rng(st[:, 3], r2d),
        "h_m": rng(st[:, 5]),
        "load_factor": rng(-u[:, 2] / g),
        "ax_mps2": rng(u[:, 0]),
        "ay_mps2": rng(u[:, 1]),
        "max_abs_p_dps": round(float(np.max(np.abs(u[:, 3]))) * r2d, 3),
        "max_abs_q_dps": round(float(np.max(np.abs(u[:, 4]))) * r2d, 3),
        "max_abs_r_dps": round(float(np.max(np.abs(u[:, 5]))) * r2d, 3),
        "heading_change_deg": round(float(np.ptp(np.unwrap(st[:, 6]))) * r2d, 3),
    }


def truth_dict(result: SimResult, counts: dict[str, int]) -> dict[str, Any]:
    """The content of truth.json."""
    cfg = result.config
    return {
        "generator": "flight_state_estimator.sim",
        "seed": cfg.seed,
        "errors": {k: float(result.errors[k]) for k in ERROR_NAMES},
        "noise": {k: float(cfg.noise.get(k, 0.0)) for k in NOISE_NAMES},
        "rates": {bagio.INPUT_TOPICS[k]: float(cfg.rates[k]) for k in bagio.INPUT_TOPICS},
        "topics": {k: bagio.BAG_TOPICS[k] for k in bagio.INPUT_TOPICS},
        "counts": {
            bagio.INPUT_TOPICS[k]: int(counts.get(bagio.BAG_TOPICS[k], 0))
            for k in bagio.INPUT_TOPICS
        },
        "t0": float(cfg.t0),
        "t0_ns": t0_to_ns(cfg.t0),
        "duration": float(cfg.duration),
        "gravity": float(cfg.gravity),
        "wind": [float(w) for w in cfg.wind],
        "air_data_position": [float(r) for r in cfg.air_data_position],
        "delays": {k: float(cfg.delays.get(k, 0.0)) for k in DELAY_KINDS},
        "altitude_scale": float(cfg.altitude_scale),
        "isa_deviation": float(cfg.isa_deviation),
        "altitude_walk": float(cfg.altitude_walk),
        "disturbance": {k: float(cfg.disturbance.get(k, 0.0)) for k in DISTURBANCE_NAMES},
        "disturbance_feedback": bool(cfg.disturbance_feedback),
        "initial_state": {
            k: float(a) for k, a in zip(TRUTH_COLUMNS[1:8], result.state[0], strict=True)
        }
        if len(result.state)
        else {},
        "dropouts": [
            {"topic": bagio.INPUT_TOPICS[k], "t0": float(a), "t1": float(b)}
            for k, a, b in cfg.dropouts
        ],
        "dropped": {bagio.INPUT_TOPICS[k]: int(n) for k, n in result.dropped.items()},
        "outlier_rate": float(cfg.outlier_rate),
        "outliers": len(result.outlier_events),
        "outlier_events": result.outlier_events,
        "maneuvers": [
            {"name": n, "t0": round(a, 6), "t1": round(b, 6)} for n, a, b in result.program.segments
        ],
        "summary": summarize_truth(result),
        "units": UNITS,
        "frames": "errors in FRD body axes, SI",
        "truth_csv": {
            "columns": list(TRUTH_COLUMNS),
            "rate_hz": float(cfg.rates["imu"]),
            "velocity": "u, v, w: ground-relative FRD body velocity (the eq. 19 state); "
            "V, alpha, beta: air-relative (equal to those of u, v, w without wind)",
        },
    }


def truth_csv_text(result: SimResult) -> str:
    """truth.csv: header row, one row per IMU sample (columns TRUTH_COLUMNS)."""
    cols = np.column_stack([result.t_imu, result.state, result.air, result.inputs]) + 0.0  # no -0
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(TRUTH_COLUMNS)
    for row in cols:
        w.writerow([f"{row[0]:.10g}"] + [f"{v:.9g}" for v in row[1:]])
    return buf.getvalue()


def write_simulation(
    result: SimResult, out: str | Path, storage: str = "sqlite3", force: bool = False
) -> dict[str, int]:
    """Write the bag folder ``out`` with truth.json and truth.csv inside; returns counts."""
    out = Path(out)
    problem = bagio.bag_out_problem(out, force)
    if problem is not None:
        raise SimError(problem)
    out.parent.mkdir(parents=True, exist_ok=True)
    topics = serialize_messages(result)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        bag = tmp / out.name
        try:
            counts = bagio.write_bag(bag, topics, storage=storage)
        except bagio.BagError as err:
            raise SimError(str(err)) from None
        truth = truth_dict(result, counts)
        (bag / bagio.TRUTH_JSON).write_text(
            json.dumps(truth, indent=1, sort_keys=False) + "\n", encoding="utf-8"
        )
        (bag / bagio.TRUTH_CSV).write_text(truth_csv_text(result), encoding="utf-8")
        if out.exists():
            shutil.rmtree(out)
        bag.rename(out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return counts
