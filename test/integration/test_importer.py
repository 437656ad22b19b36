"""`flight-state-estimator import`: flight-test exports (CSV, .mat) -> contract bags.

(a) the shipped ATTAS map on the real data gives the hand conversion; (b) other units,
frames, signs and file kinds give the same bag as the SI export; (c) the imported bag
replays to the numbers of a hand-written bag; (d) bad input: one line, no traceback.
"""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from flight_state_estimator import cli
from flight_state_estimator.core.frames import euler_from_quat_enu_flu, quat_enu_flu_from_euler
from flight_state_estimator.importer import convert, mapping, readers
from flight_state_estimator.ros import bagio

ROOT = Path(__file__).resolve().parents[2]
ATTAS_MAP = ROOT / "config" / "import" / "attas.yaml"
ATTAS_CSV = ROOT / "test" / "data" / "attas" / "fAttasElv1.csv"
T0_NS = 1_700_000_000 * 1_000_000_000
DEG = math.pi / 180.0
FT = 0.3048
PREFIX = "flight-state-estimator import: error: "

needs_attas = pytest.mark.skipif(not ATTAS_CSV.is_file(), reason="ATTAS data not present")


def run_cli(capsys: pytest.CaptureFixture[str], *argv: object) -> tuple[int, str, str]:
    rc = cli.main(["import", *(str(a) for a in argv)])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def attas_columns() -> dict[str, np.ndarray]:
    """The CSV read independently of the importer (csv module)."""
    with ATTAS_CSV.open(newline="") as f:
        rows = list(csv.reader(f))
    return {name: np.array([float(r[i]) for r in rows[1:]]) for i, name in enumerate(rows[0])}


def attas_by_hand(c: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The contract's message fields of the ATTAS columns, converted by hand (FRD->FLU)."""
    deg = np.deg2rad
    return {
        "stamp_ns": T0_NS + np.round(c["T"] * 1e9).astype(np.int64),
        "angular_velocity": np.column_stack([deg(c["PRGX"]), -deg(c["QRGY"]), -deg(c["RRGZ"])]),
        "linear_acceleration": np.column_stack([c["AXCG"], -c["AYCG"], -c["AZCG"]]),
        "vector": np.column_stack([c["VTASCG"], deg(c["ALCG"]), deg(c["BECG"])]),
        "point": np.column_stack([0 * c["T"], 0 * c["T"], c["HQNH"] * FT]),
        "quaternion": quat_enu_flu_from_euler(deg(c["PSI"]), deg(c["THE"]), deg(c["PHI"])),
    }


# ---------------------------------------------------------------------------
# (a) the ATTAS map on the real data
# ---------------------------------------------------------------------------


@needs_attas
def test_attas_map_gives_the_hand_conversion(tmp_path, capsys):
    out = tmp_path / "attas1"
    rc, stdout, err = run_cli(capsys, ATTAS_CSV, "--map", ATTAS_MAP, "--out", out)
    assert rc == 0, err
    assert err == ""
    line, = stdout.strip().splitlines()
    assert "626 rows, 25.00 s" in line and "/imu/data 626" in line and "skipped rows: none" in line
    got = bagio.read_input_arrays(out)
    want = attas_by_hand(attas_columns())
    assert set(got) == {"imu", "air_data", "altitude", "attitude"}
    for kind in got:
        assert got[kind]["stamp_ns"].shape == (626,)
        np.testing.assert_array_equal(got[kind]["stamp_ns"], want["stamp_ns"])
        np.testing.assert_array_equal(got[kind]["bag_ns"], want["stamp_ns"])
    assert want["stamp_ns"][-1] - want["stamp_ns"][0] == 25_000_000_000
    imu = got["imu"]
    np.testing.assert_array_equal(imu["angular_velocity"], want["angular_velocity"])
    np.testing.assert_array_equal(imu["linear_acceleration"], want["linear_acceleration"])
    np.testing.assert_array_equal(imu["orientation"], np.tile([0.0, 0.0, 0.0, 1.0], (626, 1)))
    assert (imu["orientation_covariance"][:, 0] == -1.0).all()
    assert not imu["orientation_covariance"][:, 1:].any()
    assert not imu["angular_velocity_covariance"].any()
    assert not imu["linear_acceleration_covariance"].any()
    np.testing.assert_array_equal(got["air_data"]["vector"], want["vector"])
    np.testing.assert_array_equal(got["altitude"]["point"], want["point"])
    np.testing.assert_array_equal(got["attitude"]["quaternion"], want["quaternion"])
    # the meaning, not only the same functions: level flight reads +g up in FLU, ~16000 ft,
    # and the quaternion gives back the data set's angles
    assert 9.0 < np.median(imu["linear_acceleration"][:, 2]) < 10.5
    assert abs(got["altitude"]["point"][0, 2] - 16003 * FT) < 1e-9
    c = attas_columns()
    psi, theta, phi = euler_from_quat_enu_flu(got["attitude"]["quaternion"])
    np.testing.assert_allclose(np.rad2deg(phi), c["PHI"], atol=1e-9)
    np.testing.assert_allclose(np.rad2deg(theta), c["THE"], atol=1e-9)
    np.testing.assert_allclose(np.rad2deg(psi), c["PSI"], atol=1e-9)


# ---------------------------------------------------------------------------
# (b) other units, frames, signs and file kinds: the same bag
# ---------------------------------------------------------------------------

N = 200
NAN_ALPHA_ROW = 17
NAN_H_ROW = 101


def si_flight(seed: int = 7) -> dict[str, np.ndarray]:
    """A made-up flight in SI, body FRD, 50 Hz."""
    rng = np.random.default_rng(seed)
    t = np.arange(N) * 0.02
    f = {
        "t": t,
        "ax": 0.3 + 0.1 * rng.standard_normal(N), "ay": 0.05 * rng.standard_normal(N),
        "az": -9.8 + 0.2 * rng.standard_normal(N),
        "p": 0.02 * rng.standard_normal(N), "q": 0.01 * rng.standard_normal(N),
        "r": 0.01 * rng.standard_normal(N),
        "V": 120.0 + rng.standard_normal(N), "alpha": 0.05 + 0.01 * rng.standard_normal(N),
        "beta": 0.01 * rng.standard_normal(N), "h": 3000.0 + 5.0 * rng.standard_normal(N),
        "phi": 0.1 * rng.standard_normal(N), "theta": 0.05 + 0.02 * rng.standard_normal(N),
        "psi": 1.0 + 0.1 * rng.standard_normal(N),
    }
    f["alpha"][NAN_ALPHA_ROW] = np.nan
    f["h"][NAN_H_ROW] = np.nan
    return f


SI_MAP = """
time: {column: TIME, unit: s}
frame: frd
imu:
  ax: {column: AX, unit: m/s^2}
  ay: {column: AY, unit: m/s^2}
  az: {column: AZ, unit: m/s^2}
  p: {column: P, unit: rad/s}
  q: {column: Q, unit: rad/s}
  r: {column: R, unit: rad/s}
air_data: {V: {column: V, unit: m/s}, alpha: {column: A, unit: rad}, beta: {column: B, unit: rad}}
altitude: {h: {column: H, unit: m}}
attitude: {phi: {column: PHI, unit: rad}, theta: {column: THE, unit: rad}, psi: {column: PSI, unit: rad}}
"""

OTHER_MAP = """
time: {column: t_ms, unit: ms}
frame: flu
imu:
  ax: {column: ax_fps2, unit: ft/s^2}
  ay: {column: ay_g, unit: g}
  az: {column: az_down, unit: m/s^2, sign: -1}   # this accelerometer axis points down
  p: {column: p_dps, unit: deg/s}
  q: {column: q_rps, unit: rad/s}
  r: {column: r_dps, unit: deg/s}
air_data:
  V: {column: tas_kt, unit: knots}
  alpha: {column: aoa, unit: rad}
  beta: {column: aos_deg, unit: deg}
altitude: {h: {column: alt_ft, unit: ft}}
attitude:
  phi: {column: roll, unit: deg}
  theta: {column: pitch, unit: rad}
  psi: {column: hdg, unit: deg}
"""


def si_columns(f: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {"TIME": f["t"], "AX": f["ax"], "AY": f["ay"], "AZ": f["az"], "P": f["p"],
            "Q": f["q"], "R": f["r"], "V": f["V"], "A": f["alpha"], "B": f["beta"],
            "H": f["h"], "PHI": f["phi"], "THE": f["theta"], "PSI": f["psi"]}


def other_columns(f: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The same flight as another export would give it: FLU, mixed units, z axis down."""
    return {
        "t_ms": np.arange(N) * 20.0,
        "ax_fps2": f["ax"] / FT, "ay_g": -f["ay"] / 9.80665, "az_down": f["az"],
        "p_dps": f["p"] / DEG, "q_rps": -f["q"], "r_dps": -f["r"] / DEG,
        "tas_kt": f["V"] / (1852.0 / 3600.0), "aoa": f["alpha"], "aos_deg": f["beta"] / DEG,
        "alt_ft": f["h"] / FT, "roll": f["phi"] / DEG, "pitch": f["theta"], "hdg": f["psi"] / DEG,
    }


def write_csv(path: Path, cols: dict[str, np.ndarray], extra: bool = False) -> Path:
    names = list(cols)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([*names, "NOTE"] if extra else names)
        for i in range(N):
            row = [repr(float(cols[n][i])) for n in names]
            w.writerow([*row, "free text, unused"] if extra else row)
    return path


def import_ok(capsys, src: Path, map_text: str, out: Path, warnings: bool = False) -> str:
    """Import; returns stdout (one line). stderr is empty, or with ``warnings`` returned."""
    m = out.parent / f"{out.name}.yaml"
    m.write_text(map_text)
    rc, stdout, err = run_cli(capsys, src, "--map", m, "--out", out)
    assert rc == 0, err
    assert len(stdout.strip().splitlines()) == 1, stdout
    if warnings:
        return err
    assert err == ""
    return stdout


def assert_same_bag(a: Path, b: Path) -> None:
    ga, gb = bagio.read_input_arrays(a), bagio.read_input_arrays(b)
    assert set(ga) == set(gb) == {"imu", "air_data", "altitude", "attitude"}
    for kind in ga:
        assert set(ga[kind]) == set(gb[kind])
        for key in ga[kind]:
            if key.endswith("_ns"):
                np.testing.assert_array_equal(ga[kind][key], gb[kind][key], err_msg=key)
            else:
                np.testing.assert_allclose(ga[kind][key], gb[kind][key], rtol=1e-12,
                                           atol=1e-12, err_msg=f"{kind}.{key}")


@pytest.mark.parametrize("kind", ["csv", "mat_vectors", "mat_struct", "mat_matrix"])
def test_other_units_frames_and_files_give_the_same_bag(tmp_path, capsys, kind):
    f = si_flight()
    write_csv(tmp_path / "si.csv", si_columns(f))
    stdout = import_ok(capsys, tmp_path / "si.csv", SI_MAP, tmp_path / "si_bag")
    assert "skipped rows: /altitude 1" in stdout
    assert "air_data NaN (not measured): alpha 1" in stdout
    cols = other_columns(f)
    map_text = OTHER_MAP
    if kind == "csv":
        src = write_csv(tmp_path / "other.csv", cols, extra=True)
    elif kind == "mat_vectors":
        src = tmp_path / "other.mat"
        scipy.io.savemat(src, {k: v.reshape(-1, 1) for k, v in cols.items()})
    elif kind == "mat_struct":
        src = tmp_path / "other.mat"
        scipy.io.savemat(src, {"flight": dict(cols)})
    else:
        src = tmp_path / "other.mat"
        names = list(cols)
        matrix = np.column_stack([np.zeros(N), *[cols[n] for n in names]])
        scipy.io.savemat(src, {"DATA": matrix, "info": np.ones((2, 2))})
        map_text += f"columns: [null, {', '.join(names)}]\nmatrix: DATA\n"
    import_ok(capsys, src, map_text, tmp_path / "other_bag")
    assert_same_bag(tmp_path / "si_bag", tmp_path / "other_bag")
    got = bagio.read_input_arrays(tmp_path / "other_bag")
    assert got["imu"]["stamp_ns"].size == got["air_data"]["stamp_ns"].size == N
    assert got["altitude"]["stamp_ns"].size == N - 1
    assert np.isnan(got["air_data"]["vector"][NAN_ALPHA_ROW, 1])
    assert np.isfinite(got["air_data"]["vector"][NAN_ALPHA_ROW, [0, 2]]).all()
    np.testing.assert_allclose(got["imu"]["linear_acceleration"][:, 2], -f["az"], rtol=1e-12)


def test_unmapped_channels_nan_topics_absent_psi_zero(tmp_path, capsys):
    f = si_flight()
    write_csv(tmp_path / "si.csv", si_columns(f))
    text = SI_MAP.replace("air_data: {V: {column: V, unit: m/s}, ", "air_data: {")
    text = text.replace(", psi: {column: PSI, unit: rad}", "")
    text = "\n".join(ln for ln in text.splitlines() if not ln.startswith("altitude"))
    import_ok(capsys, tmp_path / "si.csv", text, tmp_path / "bag")
    got = bagio.read_input_arrays(tmp_path / "bag")
    assert set(got) == {"imu", "air_data", "attitude"}
    assert np.isnan(got["air_data"]["vector"][:, 0]).all()
    psi, theta, phi = euler_from_quat_enu_flu(got["attitude"]["quaternion"])
    np.testing.assert_allclose(psi, 0.0, atol=1e-12)
    np.testing.assert_allclose(theta, f["theta"], atol=1e-12)


def test_mcap_storage_and_force(tmp_path, capsys):
    f = si_flight()
    write_csv(tmp_path / "si.csv", si_columns(f))
    (tmp_path / "m.yaml").write_text(SI_MAP)
    args = [tmp_path / "si.csv", "--map", tmp_path / "m.yaml", "--out", tmp_path / "bag"]
    assert run_cli(capsys, *args)[0] == 0
    rc, _, err = run_cli(capsys, *args, "--storage", "mcap", "--force")
    assert rc == 0, err
    assert any(p.suffix == ".mcap" for p in (tmp_path / "bag").iterdir())
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert bagio.read_input_arrays(tmp_path / "bag")["imu"]["stamp_ns"].size == N


def test_specific_force_sign_warning(tmp_path, capsys):
    f = si_flight()
    cols = si_columns(f)
    cols["AZ"] = -cols["AZ"]  # z down given as up: acceleration, not specific force
    write_csv(tmp_path / "si.csv", cols)
    err = import_ok(capsys, tmp_path / "si.csv", SI_MAP, tmp_path / "bag", warnings=True)
    assert "warning: IMU z specific force (FLU) has median -9.8" in err


def with_units_row(src: Path, dst: Path) -> Path:
    """``src`` as a data logger would write it: semicolons, quoted names, a units row
    under the header, empty cells for NaN."""
    lines = src.read_text().splitlines()
    names = lines[0].split(",")
    units = ["s", "m/s^2", "m/s^2", "m/s^2", "rad/s", "rad/s", "rad/s", "m/s", "rad", "rad",
             "m", "rad", "rad", "rad"]
    assert len(units) == len(names)
    body = [ln.replace("nan", "").replace(",", ";") for ln in lines[1:]]
    header = ";".join(f'"{n}"' for n in names)
    dst.write_text("\n".join([header, ";".join(units), *body]) + "\n")
    return dst


def test_units_row_under_the_header_is_skipped_with_skip_rows(tmp_path, capsys):
    f = si_flight()
    write_csv(tmp_path / "si.csv", si_columns(f))
    import_ok(capsys, tmp_path / "si.csv", SI_MAP, tmp_path / "si_bag")
    src = with_units_row(tmp_path / "si.csv", tmp_path / "logger.csv")
    refused(capsys, tmp_path, src, SI_MAP, "non-numeric value 's' in column 'TIME', "
                   "data row 1 (line 2); if that line holds units or other text, not data, "
                   "skip it with skip_rows: 1 in the map")
    stdout = import_ok(capsys, src, SI_MAP + "skip_rows: 1\n", tmp_path / "logger_bag")
    assert "200 rows" in stdout and "skipped rows: /altitude 1" in stdout
    assert "air_data NaN (not measured): alpha 1" in stdout
    assert_same_bag(tmp_path / "si_bag", tmp_path / "logger_bag")
    # a bad cell further down names the file's own line, counting the skipped one
    text = src.read_text().splitlines()
    text[11] = text[11].replace(text[11].split(";")[3], "n/a", 1)
    (tmp_path / "bad.csv").write_text("\n".join(text) + "\n")
    line = refused(capsys, tmp_path, tmp_path / "bad.csv", SI_MAP + "skip_rows: 1\n",
                   "non-numeric value 'n/a' in column 'AZ', data row 10 (line 12)")
    assert "skip_rows" not in line  # not the first data row: no hint


def test_skip_rows_must_be_a_count_and_is_for_csv_only(tmp_path, capsys, si_csv):
    for bad in ("-1", "one", "true", "1.5"):
        refused(capsys, tmp_path, si_csv, SI_MAP + f"skip_rows: {bad}\n",
                "skip_rows must be a whole number >= 0")
    src = tmp_path / "si.mat"
    scipy.io.savemat(src, {k: v.reshape(-1, 1) for k, v in si_columns(si_flight()).items()})
    refused(capsys, tmp_path, src, SI_MAP + "skip_rows: 1\n", "skip_rows: is for a CSV")
    m = mapping.parse_map({"time": {"column": "T", "unit": "s"},
                           "imu": {c: {"column": c, "unit": "g"} for c in ("ax", "ay", "az")}
                           | {c: {"column": c, "unit": "rad/s"} for c in ("p", "q", "r")}})
    assert m.skip_rows == 0


# ---------------------------------------------------------------------------
# (c) the imported bag replays as a hand-written bag of the same data
# ---------------------------------------------------------------------------


@needs_attas
def test_imported_bag_replays_as_a_hand_written_bag(tmp_path, capsys):
    from flight_state_estimator.replay.pipeline import replay_bag

    imported = tmp_path / "imported"
    rc, _, err = run_cli(capsys, ATTAS_CSV, "--map", ATTAS_MAP, "--out", imported)
    assert rc == 0, err
    want = attas_by_hand(attas_columns())
    st = want["stamp_ns"]
    imu = np.zeros((st.size, 37))
    imu[:, 3], imu[:, 4] = 1.0, -1.0
    imu[:, 13:16], imu[:, 25:28] = want["angular_velocity"], want["linear_acceleration"]
    values = {"air_data": want["vector"], "altitude": want["point"],
              "attitude": want["quaternion"], "imu": imu}
    topics = [
        bagio.TopicData(bagio.BAG_TOPICS[k], bagio.INPUT_TYPES[k], st,
                        bagio.encode_stamped_batch(st, bagio.FRAME_IDS[k], values[k]))
        for k in ("air_data", "altitude", "attitude", "imu")  # the simulator's order
    ]
    hand = tmp_path / "hand"
    bagio.write_bag(hand, topics)
    params = {"gravity": 9.8, "air_data_position.x": 14.09, "air_data_position.y": 0.896,
              "air_data_position.z": 0.130}
    a = replay_bag(imported, tmp_path / "out_a", params, report=False, write_bag=False)
    b = replay_bag(hand, tmp_path / "out_b", params, report=False, write_bag=False)
    assert a["final"] == b["final"]
    assert a["messages"] == b["messages"]
    assert all(math.isfinite(v) for v in a["final"].values())


# ---------------------------------------------------------------------------
# (d) bad input: one line on stderr, non-zero exit, no traceback, nothing written
# ---------------------------------------------------------------------------


def refused(capsys, tmp_path, src, map_text: str | None, match: str, out=None, *extra) -> str:
    m = tmp_path / ("map.yaml" if map_text is not None else "missing.yaml")
    if map_text is not None:
        m.write_text(map_text)
    out = out or tmp_path / "out_bag"
    existed = out.exists()
    rc, stdout, err = run_cli(capsys, src, "--map", m, "--out", out, *extra)
    assert rc != 0
    assert stdout == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(PREFIX), err
    assert "Traceback" not in err
    assert match in lines[0], lines[0]
    assert out.exists() == existed
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    return lines[0]


@pytest.fixture
def si_csv(tmp_path) -> Path:
    return write_csv(tmp_path / "si.csv", si_columns(si_flight()))


def test_error_missing_column(tmp_path, capsys, si_csv):
    line = refused(capsys, tmp_path, si_csv, SI_MAP.replace("column: THE", "column: THETA"),
                   "column 'THETA' not in si.csv")
    assert "available: TIME, AX, AY, AZ" in line and "did you mean 'THE'" in line


def test_error_unknown_unit(tmp_path, capsys, si_csv):
    line = refused(capsys, tmp_path, si_csv, SI_MAP.replace("{column: V, unit: m/s}",
                                                            "{column: V, unit: mph}"),
                   "unknown unit 'mph' for air_data.V")
    assert "known: m/s, knots, kt, ft/s, km/h" in line


def test_error_unknown_key(tmp_path, capsys, si_csv):
    line = refused(capsys, tmp_path, si_csv, SI_MAP.replace("unit: m}}", "unit: m, sing: -1}}"),
                   "unknown key 'altitude.h.sing'")
    assert "did you mean 'sign'?" in line
    line = refused(capsys, tmp_path, si_csv, SI_MAP.replace("attitude:", "atitude:"),
                   "unknown key 'atitude'")
    assert "did you mean 'attitude'?" in line


def test_error_missing_files(tmp_path, capsys, si_csv):
    refused(capsys, tmp_path, tmp_path / "nope.csv", SI_MAP, "file not found:")
    refused(capsys, tmp_path, si_csv, None, "map not found:")


def test_error_non_monotonic_time(tmp_path, capsys):
    cols = si_columns(si_flight())
    cols["TIME"][50] = cols["TIME"][48]
    src = write_csv(tmp_path / "si.csv", cols)
    refused(capsys, tmp_path, src, SI_MAP,
            "time column 'TIME' is not strictly increasing at data row 51 (0.96 s after 0.98 s)")


def test_error_nan_time_and_non_numeric(tmp_path, capsys):
    cols = si_columns(si_flight())
    cols["TIME"][3] = np.nan
    refused(capsys, tmp_path, write_csv(tmp_path / "si.csv", cols), SI_MAP,
            "time column 'TIME' has nan at data row 4")
    text = (tmp_path / "si.csv").read_text().replace("nan", "0.06", 1).splitlines()
    text[10] = text[10].replace(text[10].split(",")[3], "n/a", 1)
    (tmp_path / "bad.csv").write_text("\n".join(text) + "\n")
    refused(capsys, tmp_path, tmp_path / "bad.csv", SI_MAP,
            "non-numeric value 'n/a' in column 'AZ', data row 10 (line 11)")


def test_error_existing_out(tmp_path, capsys, si_csv):
    out = tmp_path / "existing"
    out.mkdir()
    (out / "keep.txt").write_text("not a bag")
    refused(capsys, tmp_path, si_csv, SI_MAP, "exists (use --force to replace it)", out)
    refused(capsys, tmp_path, si_csv, SI_MAP, "exists and is not a bag folder", out, "--force")
    assert (out / "keep.txt").read_text() == "not a bag"


def test_error_bad_map_values_and_files(tmp_path, capsys, si_csv):
    refused(capsys, tmp_path, si_csv, SI_MAP.replace("frame: frd", "frame: fru"),
            "unknown frame 'fru'")
    refused(capsys, tmp_path, si_csv, SI_MAP.replace("unit: m/s^2}", "unit: m/s^2, sign: 2}", 1),
            "imu.ax.sign must be 1 or -1")
    refused(capsys, tmp_path, si_csv, SI_MAP.replace("  r: {column: R, unit: rad/s}\n", ""),
            "imu misses r")
    refused(capsys, tmp_path, si_csv, "time: [", "is not valid YAML")
    (tmp_path / "broken.mat").write_bytes(b"MATLAB 5.0 MAT-file" + bytes(200))
    refused(capsys, tmp_path, tmp_path / "broken.mat", SI_MAP, "broken.mat")


def test_cli_as_a_module_in_a_subprocess(tmp_path):
    """``python -m flight_state_estimator.cli import``: the same one line, exit 2."""
    (tmp_path / "map.yaml").write_text(SI_MAP)
    res = subprocess.run(
        [sys.executable, "-m", "flight_state_estimator.cli", "import", str(tmp_path / "x.csv"),
         "--map", str(tmp_path / "map.yaml"), "--out", str(tmp_path / "bag")],
        capture_output=True, text=True, cwd=ROOT, timeout=60,
    )
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [f"{PREFIX}file not found: {tmp_path / 'x.csv'}"]


def test_parse_map_and_channel_conversion():
    m = mapping.parse_map({
        "time": {"column": "T", "unit": "ms", "t0": 0.5},
        "imu": {c: {"column": c.upper(), "unit": u} for c, u in
                [("ax", "g"), ("ay", "g"), ("az", "g"), ("p", "deg/s"), ("q", "deg/s"),
                 ("r", "deg/s")]},
        "air_data": {"alpha": {"column": "AL", "unit": "deg", "sign": -1, "scale": 2.0,
                               "offset": 1.0}},
    })
    assert m.frame == "frd" and m.time.t0_ns == 500_000_000 and m.time.ns_per_unit == 1_000_000
    assert m.column_names() == ["T", "AX", "AY", "AZ", "P", "Q", "R", "AL"]
    al = m.topics["air_data"]["alpha"]
    assert al.to_si(np.array([1.0]))[0] == pytest.approx(-3.0 * DEG)
    table = readers.Table({n: np.arange(3.0) + 1 for n in m.column_names()}, [], 3, "csv")
    conv = convert.convert_table(table, m)
    assert conv.stamps_ns.tolist() == [501_000_000, 502_000_000, 503_000_000]
    assert set(conv.topics) == {"air_data", "imu"}
    v = conv.topics["air_data"][1]
    assert np.isnan(v[:, [0, 2]]).all()
