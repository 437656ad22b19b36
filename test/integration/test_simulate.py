"""Tests of the flight simulator (sim/: flight, sensors, output, cli) and the bag helpers (bagio.py)."""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from flight_state_estimator.core.frames import (
    dcm_from_euler,
    euler_from_quat_enu_flu,
    flu_to_frd,
    wrap_angle,
)
from flight_state_estimator.core.models.aircraft import state_derivative_batch
from flight_state_estimator.core.names import ERROR_NAMES, G_STATIC, INPUT_NAMES
from flight_state_estimator.ros import bagio
from flight_state_estimator.sim import cli as sim_cli
from flight_state_estimator.sim import flight as sim_flight
from flight_state_estimator.sim import output as sim_output
from flight_state_estimator.sim import sensors as sim

DEG = math.pi / 180.0
RATES = {"imu": 200.0, "air_data": 50.0, "attitude": 50.0, "altitude": 25.0}
PERIOD_NS = {k: round(1e9 / r) for k, r in RATES.items()}


def exact_errors() -> dict[str, float]:
    """A fixed, non-zero value for every instrument error."""
    vals = {
        "bias_ax": 0.12, "bias_ay": -0.07, "bias_az": 0.15,
        "bias_p": 0.002, "bias_q": -0.003, "bias_r": 0.0025,
        "scale_ax": 0.01, "scale_ay": -0.02, "scale_az": 0.03,
        "scale_p": -0.015, "scale_q": 0.02, "scale_r": 0.01,
        "bias_h": 12.0, "bias_V": -1.3, "bias_alpha": 0.011,
        "bias_beta": -0.008, "bias_theta": 0.009, "bias_phi": -0.012,
        "scale_alpha": 0.04, "scale_beta": -0.05, "static_alpha": -0.2,
    }  # fmt: skip
    assert set(vals) == set(ERROR_NAMES)
    return vals


def run_cli(argv: list[str]) -> int:
    return sim_cli.main(argv)


@pytest.fixture(scope="module")
def default_flight() -> sim.SimResult:
    """The default 180 s flight (seed 1)."""
    return sim.simulate_flight(sim.SimConfig())


@pytest.fixture(scope="module")
def noiseless_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, sim.SimResult]:
    """A 10 s bag with exact errors (from a YAML file) and no noise, written by the CLI."""
    d = tmp_path_factory.mktemp("noiseless")
    errors_file = d / "errors.yaml"
    errors_file.write_text(yaml.safe_dump(exact_errors()))
    bag = d / "bag"
    assert (
        run_cli(
            [
                "--out",
                str(bag),
                "--duration",
                "10",
                "--errors",
                str(errors_file),
                "--noise-scale",
                "0",
                "--quiet",
            ]
        )
        == 0
    )
    argv = ["--out", str(bag), "--duration", "10", "--errors", str(errors_file)]
    cfg = sim_cli.config_from_args(_parse([*argv, "--noise-scale", "0"]))
    return bag, sim.simulate_flight(cfg)


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    sim_cli.add_arguments(parser)
    return parser.parse_args(argv)


def read_truth_csv(bag: Path) -> dict[str, np.ndarray]:
    with (bag / "truth.csv").open() as f:
        rows = list(csv.reader(f))
    header, data = rows[0], np.array(rows[1:], dtype=float)
    return {k: data[:, i] for i, k in enumerate(header)}


# --- bagio: encoding ----------------------------------------------------------


def test_cdr_encoder_matches_rosbags_serializer() -> None:
    ts = bagio.get_typestore()
    T, H = ts.types["builtin_interfaces/msg/Time"], ts.types["std_msgs/msg/Header"]
    V3, Q = ts.types["geometry_msgs/msg/Vector3"], ts.types["geometry_msgs/msg/Quaternion"]
    P = ts.types["geometry_msgs/msg/Point"]
    gen = np.random.default_rng(3)
    stamps = [1_700_000_000_005_000_000, 0, 1_999_999_999_999_999_999]

    def build(kind: str, stamp: int, v: np.ndarray) -> object:
        sec, ns = divmod(stamp, 1_000_000_000)
        hdr = H(stamp=T(sec=sec, nanosec=ns), frame_id=bagio.FRAME_IDS[kind])
        cls = ts.types[bagio.INPUT_TYPES[kind]]
        if kind == "imu":
            return cls(
                header=hdr,
                orientation=Q(x=v[0], y=v[1], z=v[2], w=v[3]),
                orientation_covariance=v[4:13],
                angular_velocity=V3(x=v[13], y=v[14], z=v[15]),
                angular_velocity_covariance=v[16:25],
                linear_acceleration=V3(x=v[25], y=v[26], z=v[27]),
                linear_acceleration_covariance=v[28:37],
            )
        if kind == "air_data":
            return cls(header=hdr, vector=V3(x=v[0], y=v[1], z=v[2]))
        if kind == "altitude":
            return cls(header=hdr, point=P(x=v[0], y=v[1], z=v[2]))
        return cls(header=hdr, quaternion=Q(x=v[0], y=v[1], z=v[2], w=v[3]))

    for kind, n in bagio.N_FLOATS.items():
        vals = gen.normal(size=(len(stamps), n))
        data = bagio.encode_stamped_batch(stamps, bagio.FRAME_IDS[kind], vals)
        for stamp, v, b in zip(stamps, vals, data, strict=True):
            ref = bytes(ts.serialize_cdr(build(kind, stamp, v), bagio.INPUT_TYPES[kind]))
            assert b == ref, kind
            msg = ts.deserialize_cdr(b, bagio.INPUT_TYPES[kind])
            assert msg.header.frame_id == bagio.FRAME_IDS[kind]
        st, back = bagio.decode_stamped_batch(data, n)
        assert st.tolist() == stamps
        assert np.array_equal(back, vals)


def test_topic_names_relative_and_absolute() -> None:
    assert bagio.INPUT_TOPICS == {
        "imu": "imu/data",
        "air_data": "air_data",
        "altitude": "altitude",
        "attitude": "attitude",
    }
    assert bagio.BAG_TOPICS["imu"] == "/imu/data"
    assert bagio.topic_kind("imu/data") == bagio.topic_kind("/imu/data") == "imu"
    assert bagio.topic_kind("/other") is None
    assert bagio.resolve_kind("/air_data") == "air_data"
    with pytest.raises(ValueError, match="unknown input topic"):
        bagio.resolve_kind("gps")


# --- the written bag ------------------------------------------------------------


def test_short_bag_counts_stamps_and_frames(noiseless_bag: tuple[Path, sim.SimResult]) -> None:
    from rosbags.highlevel import AnyReader

    bag, _ = noiseless_bag
    assert {p.name for p in bag.iterdir()} == {
        "bag.db3",
        "metadata.yaml",
        "truth.json",
        "truth.csv",
    }
    t0_ns = 1_700_000_000 * 1_000_000_000
    expected = {"/imu/data": 2000, "/air_data": 500, "/attitude": 500, "/altitude": 250}
    # AnyReader directly: the extra truth files in the folder are ignored.
    with AnyReader([bag], default_typestore=bagio.get_typestore()) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == expected
        per_topic: dict[str, list[int]] = {k: [] for k in expected}
        for conn, stamp, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            hs = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            assert hs == stamp
            per_topic[conn.topic].append(hs)
            want = "imu_link" if conn.topic == "/imu/data" else "base_link"
            assert msg.header.frame_id == want
    for topic, stamps in per_topic.items():
        kind = bagio.topic_kind(topic)
        k = np.arange(expected[topic], dtype=np.int64)
        assert np.array_equal(np.array(stamps), t0_ns + k * PERIOD_NS[kind]), topic
    # Bag order on equal stamps = the estimator's processing order: measurements, then IMU.
    first = [t for t, _, s, _ in bagio.iter_messages(bag, raw=True) if s == t0_ns]
    assert first == ["/air_data", "/altitude", "/attitude", "/imu/data"]
    info = bagio.bag_info(bag)
    assert info["storage"] == "sqlite3"
    assert info["first_ns"] == t0_ns
    assert info["last_ns"] == t0_ns + 1999 * PERIOD_NS["imu"]


def test_noiseless_messages_reproduce_truth_plus_errors(
    noiseless_bag: tuple[Path, sim.SimResult],
) -> None:
    bag, res = noiseless_bag
    err = exact_errors()
    arr = bagio.read_input_arrays(bag)
    # IMU, FLU -> FRD, against (1 + scale) * true + bias.
    imu = arr["imu"]
    meas = np.hstack([flu_to_frd(imu["linear_acceleration"]), flu_to_frd(imu["angular_velocity"])])
    scale = np.array([err[f"scale_{k}"] for k in INPUT_NAMES])
    bias = np.array([err[f"bias_{k}"] for k in INPUT_NAMES])
    np.testing.assert_allclose(meas, (1 + scale) * res.inputs + bias, rtol=0, atol=1e-9)
    assert np.all(imu["orientation_covariance"][:, 0] == -1.0)
    assert np.all(imu["angular_velocity_covariance"] == 0.0)  # noise 0 -> variance 0
    # The truth is a plausible flight: level at ~1 g specific force, FLU z up.
    assert 9.0 < imu["linear_acceleration"][0, 2] < 11.0
    # Outputs at 50 / 25 Hz are on the IMU grid: truth rows every 4 / 8 samples.
    air = arr["air_data"]["vector"]
    np.testing.assert_allclose(air[:, 0], res.air[::4, 0] + err["bias_V"], atol=1e-9)
    # the vanes: (1 + scale) * true + bias
    np.testing.assert_allclose(air[:, 1], (1 + err["scale_alpha"]) * res.air[::4, 1]
                               + err["bias_alpha"], atol=1e-9)
    np.testing.assert_allclose(air[:, 2], (1 + err["scale_beta"]) * res.air[::4, 2]
                               + err["bias_beta"], atol=1e-9)
    # pressure altitude: + bias and the static source's error static_alpha alpha V^2 / (2 g0)
    alt = arr["altitude"]["point"]
    static = err["static_alpha"] * res.air[::8, 1] * res.air[::8, 0] ** 2 / (2 * G_STATIC)
    np.testing.assert_allclose(alt[:, 2], res.state[::8, 5] + err["bias_h"] + static,
                               atol=1e-6)
    assert np.all(alt[:, :2] == 0.0)
    psi, theta, phi = euler_from_quat_enu_flu(arr["attitude"]["quaternion"])
    np.testing.assert_allclose(theta, res.state[::4, 3] + err["bias_theta"], atol=1e-9)
    np.testing.assert_allclose(phi, res.state[::4, 4] + err["bias_phi"], atol=1e-9)
    np.testing.assert_allclose(wrap_angle(psi - res.state[::4, 6]), 0.0, atol=1e-9)


def test_truth_files(noiseless_bag: tuple[Path, sim.SimResult]) -> None:
    bag, res = noiseless_bag
    truth = bagio.read_truth(bag)
    assert truth is not None
    assert truth["errors"] == exact_errors()
    assert list(truth["errors"]) == list(ERROR_NAMES)
    assert truth["rates"] == {
        "imu/data": 200.0,
        "air_data": 50.0,
        "attitude": 50.0,
        "altitude": 25.0,
    }
    assert truth["t0"] == 1_700_000_000.0 and truth["duration"] == 10.0
    assert truth["frames"] == "errors in FRD body axes, SI"
    assert all(v == 0.0 for v in truth["noise"].values())
    assert truth["outliers"] == 0 and truth["dropouts"] == [] and truth["wind"] == [0, 0, 0]
    assert truth["air_data_position"] == [0, 0, 0] and truth["altitude_scale"] == 0.0
    assert truth["isa_deviation"] == 0.0
    assert truth["delays"] == {"air_data": 0.0, "altitude": 0.0, "attitude": 0.0}
    for key in ("seed", "units", "summary", "maneuvers", "counts"):
        assert key in truth
    csvd = read_truth_csv(bag)
    assert list(csvd) == list(sim_output.TRUTH_COLUMNS)
    assert csvd["t"].size == 2000
    np.testing.assert_allclose(csvd["t"], np.arange(2000) * 0.005, atol=1e-9)
    cols = np.column_stack([csvd[k] for k in sim_output.TRUTH_COLUMNS[1:]])
    ref = np.column_stack([res.state, res.air, res.inputs])
    np.testing.assert_allclose(cols, ref, rtol=1e-8, atol=1e-12)


def test_noise_matches_sigma(tmp_path: Path) -> None:
    errors_file = tmp_path / "errors.yaml"
    errors_file.write_text(yaml.safe_dump({**exact_errors(), "noise": {"h": 1.0}}))
    cfg = sim_cli.config_from_args(
        _parse(
            ["--out", "x", "--duration", "10", "--errors", str(errors_file), "--noise-scale", "2"]
        )
    )
    assert cfg.noise["h"] == 2.0 and cfg.noise["ax"] == pytest.approx(0.04)
    res = sim.simulate_flight(cfg)
    err = exact_errors()
    imu = res.samples["imu"]
    scale = np.array([err[f"scale_{k}"] for k in INPUT_NAMES])
    bias = np.array([err[f"bias_{k}"] for k in INPUT_NAMES])
    resid = imu["meas"] - ((1 + scale) * imu["true"] + bias)
    want = np.array([cfg.noise[k] for k in INPUT_NAMES])
    np.testing.assert_allclose(resid.std(axis=0), want, rtol=0.08)
    assert np.all(np.abs(resid.mean(axis=0)) < 4 * want / math.sqrt(2000))
    for kind, chans in (
        ("air_data", ("V", "alpha", "beta")),
        ("altitude", ("h",)),
        ("attitude", ("theta", "phi")),
    ):
        d = res.samples[kind]
        r = d["meas"] - d["true"] - np.array([err[f"bias_{c}"] for c in chans])
        np.testing.assert_allclose(r.std(axis=0), [cfg.noise[c] for c in chans], rtol=0.15)
    # The IMU message covariances are the noise variances (FLU diagonal).
    vals = sim_output.message_values(res)["imu"]
    assert vals[0, 28] == pytest.approx(0.04**2) and vals[0, 24] == pytest.approx(0.002**2)


# --- the flight ----------------------------------------------------------------


def test_default_flight_envelope(default_flight: sim.SimResult) -> None:
    s = sim_output.summarize_truth(default_flight)
    g = default_flight.config.gravity
    u = default_flight.inputs
    n = -u[:, 2] / g
    assert 0.5 <= n.min() < 0.7 and 1.8 < n.max() <= 2.0, s
    assert np.max(np.abs(u[:, 3:6])) <= 30.0 * DEG, s
    phi = default_flight.state[:, 4]
    assert 44.0 * DEG < np.max(phi) <= 46.0 * DEG and -46.0 * DEG <= np.min(phi) < -44.0 * DEG
    alpha, beta = default_flight.air[:, 1], default_flight.air[:, 2]
    assert -2.0 * DEG <= alpha.min() and alpha.max() <= 12.0 * DEG
    assert np.max(np.abs(beta)) <= 3.5 * DEG
    V = default_flight.air[:, 0]
    assert 40.0 < V.min() < 50.0 and V.max() < 61.0
    assert 950.0 < default_flight.state[:, 5].min() and default_flight.state[:, 5].max() < 1150.0
    names = [m[0] for m in default_flight.program.segments]
    for want in (
        "elevator 3-2-1-1",
        "aileron doublet",
        "rudder doublet",
        "turn right 45 deg",
        "turn left 45 deg",
        "pull-up / push-over",
    ):
        assert want in names
    assert any(m.startswith("speed change") for m in names)
    # Smooth inputs, no steps: at most 0.2 m/s^2 and 1 deg/s between 200 Hz samples.
    jumps = np.max(np.abs(np.diff(u, axis=0)), axis=0)
    assert np.all(jumps[:3] < 0.2) and np.all(jumps[3:] < 1.0 * DEG), jumps
    # Coordinated: the side force stays small except during the rudder doublet.
    assert np.max(np.abs(u[:, 1])) < 1.0
    assert s["load_factor"] == [round(n.min(), 3), round(n.max(), 3)]


def test_compact_program_has_every_maneuver() -> None:
    assert 60.0 < sim_flight.COMPACT_DURATION < 70.0 and sim_flight.NOMINAL_DURATION == pytest.approx(180.0)
    prog = sim_flight.build_program(68.0)
    assert len(prog.segments) == 8
    assert prog.segments[-2][0].startswith("speed change")
    assert prog.segments[-2][2] < 68.0
    assert sim_flight.build_program(10.0).segments[-1][2] == 10.0


def test_truth_obeys_the_model_kinematics(default_flight: sim.SimResult) -> None:
    """The truth satisfies eq. 19 (models.aircraft) with the true inputs: central differences."""
    x, u, dt = default_flight.state, default_flight.inputs, 1.0 / 200.0
    xdot = state_derivative_batch(x[:, :6], u, default_flight.config.gravity)

    def d5(y: np.ndarray) -> np.ndarray:  # 5-point central difference
        return (y[:-4] - 8 * y[1:-3] + 8 * y[3:-1] - y[4:]) / (12 * dt)

    err = np.abs(d5(x[:, :6]) - xdot[2:-2]).max(axis=0)
    # A wrong sign or term of eq. 19 would be ~g = 9.8 m/s^2 off; these are the FD errors.
    assert np.all(err < [2e-3, 2e-3, 2e-3, 1e-4, 1e-4, 1e-5]), err
    # Heading: psi_dot = (q sin phi + r cos phi) / cos theta.
    psi = np.unwrap(x[:, 6])
    pd = (u[:, 4] * np.sin(x[:, 4]) + u[:, 5] * np.cos(x[:, 4])) / np.cos(x[:, 3])
    assert np.max(np.abs(d5(psi) - pd[2:-2])) < 1e-4


def test_rk4_converged() -> None:
    prog = sim_flight.build_program(12.0)  # includes the 3-2-1-1, the sharpest inputs
    a = sim_flight.integrate(prog, 12.0, 1.0 / 400.0)
    b = sim_flight.integrate(prog, 12.0, 1.0 / 1600.0)
    np.testing.assert_allclose(a.x, b.x[::4], rtol=0, atol=1e-7)


def test_wind_air_data_are_air_relative(tmp_path: Path) -> None:
    wind = (6.0, -4.0, 0.5)
    cfg = sim.SimConfig(
        duration=8.0,
        wind=wind,
        psi0=0.7,
        noise={k: 0.0 for k in sim.NOISE_NAMES},
        errors={k: 0.0 for k in ERROR_NAMES},
    )
    res = sim.simulate_flight(cfg)
    x = res.state
    c_nb = dcm_from_euler(x[:, 6], x[:, 3], x[:, 4])
    v_air = x[:, :3] - np.einsum("nji,j->ni", c_nb, np.array(wind))
    V = np.linalg.norm(v_air, axis=1)
    np.testing.assert_allclose(res.air[:, 0], V, atol=1e-9)
    np.testing.assert_allclose(res.air[:, 1], np.arctan2(v_air[:, 2], v_air[:, 0]), atol=1e-9)
    assert np.max(np.abs(np.linalg.norm(x[:, :3], axis=1) - V)) > 1.0  # ground != air speed
    # The autopilot flies the air-relative trim: V ~ 60 m/s, beta ~ 0.
    assert np.max(np.abs(V - 60.0)) < 1.0 and np.max(np.abs(res.air[:, 2])) < 0.01
    air = res.samples["air_data"]
    np.testing.assert_allclose(air["meas"], res.air[::4], atol=1e-9)


def test_dropouts_and_outliers(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    assert (
        run_cli(
            [
                "--out",
                str(bag),
                "--duration",
                "12",
                "--outliers",
                "0.05",
                "--seed",
                "4",
                "--dropout",
                "imu/data:2:3",
                "--dropout",
                "/altitude:5:7.5",
                "--dropout",
                "air_data:0:1",
                "--quiet",
            ]
        )
        == 0
    )
    truth = bagio.read_truth(bag)
    assert truth is not None
    info = bagio.bag_info(bag)["topics"]
    assert info["/imu/data"]["count"] == 2400 - 200
    assert info["/altitude"]["count"] == 300 - 63  # stamps 5.00 .. 7.48 at 25 Hz
    assert info["/air_data"]["count"] == 600 - 50
    assert info["/attitude"]["count"] == 600
    assert truth["dropped"] == {"imu/data": 200, "air_data": 50, "altitude": 63, "attitude": 0}
    arr = bagio.read_input_arrays(bag)
    t_imu = (arr["imu"]["stamp_ns"] - arr["imu"]["stamp_ns"][0]) * 1e-9
    assert not np.any((t_imu >= 2.0) & (t_imu < 3.0)) and np.any(np.isclose(t_imu, 3.0))
    events = truth["outlier_events"]
    assert truth["outliers"] == len(events) and 20 < len(events) < 80
    # Every recorded gross error is in the message at its stamp, far above the noise.
    truth_csv = read_truth_csv(bag)
    err = truth["errors"]
    for topic, t, chan, delta in events:
        kind = bagio.topic_kind(topic)
        assert kind in ("air_data", "altitude")
        tt = (arr[kind]["stamp_ns"] - 1_700_000_000 * 10**9) * 1e-9
        i = int(np.argmin(np.abs(tt - t)))
        assert abs(tt[i] - t) < 1e-9
        j = int(np.argmin(np.abs(truth_csv["t"] - t)))
        col = {"V": 0, "alpha": 1, "beta": 2}.get(chan, 2)
        val = arr[kind]["vector" if kind == "air_data" else "point"][i, col]
        clean = truth_csv[chan][j] + err[f"bias_{chan}"]
        assert abs(val - clean - delta) < 6 * truth["noise"][chan] + 1e-6
        assert abs(delta) >= sim.OUTLIER_RANGE[chan][0]


def test_mcap_storage_readable(tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    bag = tmp_path / "mcap_bag"
    assert run_cli(["--out", str(bag), "--duration", "3", "--storage", "mcap", "--quiet"]) == 0
    assert (bag / "mcap_bag.mcap").is_file() and (bag / "truth.json").is_file()
    assert bagio.bag_info(bag)["storage"] == "mcap"
    with AnyReader([bag], default_typestore=bagio.get_typestore()) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts == {"/imu/data": 600, "/air_data": 150, "/attitude": 150, "/altitude": 75}
    seen: dict[str, int] = {}
    last = -1
    for topic, _typ, stamp, msg in bagio.iter_messages(bag, topics=["imu/data", "/altitude"]):
        seen[topic] = seen.get(topic, 0) + 1
        assert stamp >= last
        last = stamp
        assert msg.header.frame_id in ("imu_link", "base_link")
    assert seen == {"/imu/data": 600, "/altitude": 75}


def test_determinism(tmp_path: Path) -> None:
    def raw(bag: Path) -> list[tuple[str, int, bytes]]:
        return [(t, s, bytes(m)) for t, _, s, m in bagio.iter_messages(bag, raw=True)]

    bags = []
    for name, seed in (("a", "7"), ("b", "7"), ("c", "8")):
        d = tmp_path / name
        d.mkdir()
        bag = d / "bag"
        assert run_cli(["--out", str(bag), "--duration", "4", "--seed", seed, "--quiet"]) == 0
        bags.append(bag)
    a, b, c = bags
    assert raw(a) == raw(b)
    assert (a / "truth.json").read_bytes() == (b / "truth.json").read_bytes()
    assert (a / "truth.csv").read_bytes() == (b / "truth.csv").read_bytes()
    assert (a / "bag.db3").read_bytes() == (b / "bag.db3").read_bytes()
    assert raw(a) != raw(c)
    ta, tc = bagio.read_truth(a), bagio.read_truth(c)
    assert ta is not None and tc is not None and ta["errors"] != tc["errors"]


def test_random_errors_drawn_with_default_sigmas() -> None:
    draws = np.array(
        [
            list(sim.draw_errors(np.random.default_rng(s), sim.ERROR_SIGMA).values())
            for s in range(400)
        ]
    )
    sig = np.array([sim.ERROR_SIGMA[k] for k in ERROR_NAMES])
    np.testing.assert_allclose(draws.std(axis=0) / sig, 1.0, atol=0.15)


# --- bad input -------------------------------------------------------------------


def test_errors_yaml_rejects_unknown_names(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    f = tmp_path / "errors.yaml"
    f.write_text("bias_ax: 0.1\nbias_axx: 0.2\n")
    with pytest.raises(sim_flight.SimError, match=r"unknown instrument error .*'bias_axx'.*bias_ax"):
        sim_cli.load_errors_file(f)
    assert run_cli(["--out", str(tmp_path / "bag"), "--errors", str(f)]) == 2
    err = capsys.readouterr().err
    assert "bias_axx" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bag").exists()
    f.write_text("noise: {ax: 0.1, gyro: 0.2}\n")
    with pytest.raises(sim_flight.SimError, match="unknown noise channel"):
        sim_cli.load_errors_file(f)
    f.write_text("bias_ax: fast\n")
    with pytest.raises(sim_flight.SimError, match="finite number"):
        sim_cli.load_errors_file(f)
    f.write_text("[1, 2\n")
    with pytest.raises(sim_flight.SimError, match="not valid YAML"):
        sim_cli.load_errors_file(f)
    with pytest.raises(sim_flight.SimError, match="cannot read"):
        sim_cli.load_errors_file(tmp_path / "missing.yaml")
    f.write_text("bias_ax: 0.1\n")
    errors, noise = sim_cli.load_errors_file(f)
    assert errors["bias_ax"] == 0.1 and errors["scale_r"] == 0.0 and noise == {}


def test_existing_output_refused_unless_force(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    bag = tmp_path / "bag"
    assert run_cli(["--out", str(bag), "--duration", "1", "--quiet"]) == 0
    assert run_cli(["--out", str(bag), "--duration", "1", "--quiet"]) == 2
    assert "exists" in capsys.readouterr().err
    assert run_cli(["--out", str(bag), "--duration", "2", "--quiet", "--force"]) == 0
    truth = bagio.read_truth(bag)
    assert truth is not None and truth["duration"] == 2.0
    other = tmp_path / "notabag"
    other.mkdir()
    (other / "keep.txt").write_text("precious")
    assert run_cli(["--out", str(other), "--duration", "1", "--quiet", "--force"]) == 2
    assert (other / "keep.txt").read_text() == "precious"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp left


def test_bag_errors(tmp_path: Path) -> None:
    with pytest.raises(bagio.BagError, match="not found"):
        list(bagio.iter_messages(tmp_path / "nope"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(bagio.BagError, match=r"metadata\.yaml"):
        list(bagio.iter_messages(tmp_path / "empty"))
    bag = tmp_path / "bag"
    assert run_cli(["--out", str(bag), "--duration", "1", "--quiet"]) == 0
    (bag / "bag.db3").write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(bagio.BagError) as info:
        list(bagio.iter_messages(bag))
    assert "\n" not in str(info.value)
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 9}\n")
    with pytest.raises(bagio.BagError, match="cannot open"):
        bagio.bag_info(bag)
    assert isinstance(bagio.BagError("x"), ValueError)


def test_bad_options(capsys: pytest.CaptureFixture) -> None:
    for argv in (
        ["--wind", "1,2"],
        ["--air-data-position", "1,2"],
        ["--air-data-position", "0,200,0"],
        ["--delay", "imu/data:0.1"],
        ["--delay", "attitude:-1"],
        ["--delay", "attitude"],
        ["--dropout", "gps:1:2"],
        ["--dropout", "imu:3:1"],
        ["--outliers", "2"],
        ["--duration", "-1"],
        ["--imu-rate", "0"],
    ):
        with pytest.raises(SystemExit) as e:
            run_cli(["--out", "x", *argv])
        assert e.value.code == 2
    assert "Traceback" not in capsys.readouterr().err
    assert run_cli(["--out", "x", "--altitude-scale", "0.8", "--quiet"]) != 0
    err = capsys.readouterr().err
    assert "altitude scale" in err and "Traceback" not in err
    assert run_cli(["--out", "x", "--isa-deviation", "100", "--quiet"]) != 0
    err = capsys.readouterr().err
    assert "ISA deviation" in err and "Traceback" not in err
    with pytest.raises(sim_flight.SimError, match="internal rate"):
        sim.SimConfig(internal_rate=-1.0).validate()
    with pytest.raises(sim_flight.SimError, match="duration"):
        sim.SimConfig(duration=1e6).validate()
    # An internal rate below the IMU rate means one RK4 step per IMU sample.
    res = sim.simulate_flight(sim.SimConfig(duration=1.0, internal_rate=50.0))
    assert res.samples["imu"]["stamp_ns"].size == 200


def test_json_is_plain() -> None:
    res = sim.simulate_flight(sim.SimConfig(duration=2.0))
    text = json.dumps(sim_output.truth_dict(res, {}))
    assert "NaN" not in text and "Infinity" not in text
