"""Real flight-test data: the two DLR ATTAS elevator maneuvers (test/data/attas/).

The judge is an independent output-error fit of the same data (eval/attas_oem_reference.py,
numpy/scipy only; its results in eval/results/attas_oem_reference.json, variant
``full_h_alpha``: the product's error set with the pressure altitude's alpha error).
The bags come from the CSVs through the importer (config/import/attas.yaml), as a user's.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from flight_state_estimator.importer.cli import import_file
from flight_state_estimator.replay.pipeline import replay_bag

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "test" / "data" / "attas"
MAP = ROOT / "config" / "import" / "attas.yaml"
REFERENCE = ROOT / "eval" / "results" / "attas_oem_reference.json"
INSTALLATION = {  # the noseboom relative to the accelerometers (FLU, m); the book's gravity
    "gravity": 9.8,
    "air_data_position.x": 14.09, "air_data_position.y": 0.896, "air_data_position.z": 0.130,
}
IMU_BIASES = ("bias_ax", "bias_ay", "bias_az", "bias_p", "bias_q", "bias_r")


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """elv1, elv2 (one bag each) and gap: both maneuvers in one bag, 30 s apart."""
    d = tmp_path_factory.mktemp("attas")
    out = {}
    for name in ("Elv1", "Elv2"):
        out[name.lower()] = d / name.lower()
        import_file(DATA / f"fAttas{name}.csv", MAP, out[name.lower()])
    rows = []
    for name, shift in (("Elv1", 0.0), ("Elv2", 30.0)):
        with (DATA / f"fAttas{name}.csv").open(newline="") as f:
            reader = csv.reader(f)
            header = next(reader)
            rows += [[f"{float(r[0]) + shift:.2f}", *r[1:]] for r in reader]
    joined = d / "gap.csv"
    with joined.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    out["gap"] = d / "gap"
    import_file(joined, MAP, out["gap"])
    return out


@pytest.fixture(scope="module")
def both(bags: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The two maneuvers analysed together, installation set."""
    return replay_bag([bags["elv1"], bags["elv2"]], tmp_path_factory.mktemp("both") / "o",
                      INSTALLATION, report=False, write_bag=False)


@pytest.fixture(scope="module")
def single(bags: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    """Each maneuver alone, installation set."""
    return {m: replay_bag(bags[m], tmp_path_factory.mktemp(m) / "o", INSTALLATION,
                          report=False, write_bag=False) for m in ("elv1", "elv2")}


def _reference(maneuvers: tuple[str, ...] = ("elv1", "elv2")) -> dict[str, tuple[float, float]]:
    """The output-error fit of these maneuvers: (estimate, coloured-residual sigma)."""
    data = json.loads(REFERENCE.read_text())
    run = next(r for r in data["runs"]
               if r["variant"] == "full_h_alpha" and r["maneuvers"] == list(maneuvers))
    return {k: (v["estimate"], v["sigma_coloured"]) for k, v in run["parameters"].items()}


@pytest.mark.parametrize("maneuver", ["elv1", "elv2"])
def test_each_maneuver_alone_agrees_with_its_fit(single, maneuver):
    """The IMU biases and the vane and attitude biases within 3 combined sigma of the fit of
    that maneuver, and no altitude channel lost to the gate: a pressure altitude whose errors
    are correlated over seconds must not be taken as white noise at its 0.5 ft steps (the
    noise estimate's prior counted as updates; with it weighted away, static_alpha was learned
    with the wrong sign before the first pull-up, 7-10 % of h was gated and bias_alpha,
    bias_theta ended 4 combined sigma off the fit with sigmas of 0.06 deg)."""
    s, ref = single[maneuver], _reference((maneuver,))
    for name in (*IMU_BIASES, "bias_alpha", "bias_theta"):
        est, sig = s["final"][name], s["sigma"][name]
        r, rs = ref[name]
        assert abs(est - r) < 3.0 * math.hypot(sig, rs), (name, est, sig, r, rs)
    for topic, a in s["accounting"].items():
        assert sum(a["dropped"].values()) <= 0.05 * a["messages"], (topic, a)


def test_imu_biases_agree_with_the_output_error_fit(both):
    ref = _reference()
    for name in IMU_BIASES:
        est, sig = both["final"][name], both["sigma"][name]
        r, rs = ref[name]
        assert abs(est - r) < 3.0 * math.hypot(sig, rs), (name, est, sig, r, rs)
    # the static source's alpha error: the fit's h_alpha (m/rad) is static_alpha V^2 / 2 g0
    v = both["final"]["u"]
    h_alpha = both["final"]["static_alpha"] * v * v / (2 * 9.80665)
    r, rs = ref["h_alpha"]
    assert abs(h_alpha - r) < 3.0 * math.hypot(both["sigma"]["static_alpha"] * v * v / 19.6, rs)


@pytest.mark.parametrize("maneuvers", [("elv1",), ("elv2",), ("elv1", "elv2")])
def test_no_error_far_from_the_fit_without_a_reason(single, both, maneuvers):
    """No confident wrong answer: an instrument error more than 3 combined sigmas from the
    fit's is named by a suspect or failed reason of the verdict (on the second maneuver
    alone bias_V is, about +12 m/s against the fit's -0.9 +- 3.5: the background
    relinearization moved it by 8 combined sigmas, and the verdict says so).

    Not judged: bias_h (not identifiable), and bias_beta of the two maneuvers together,
    where the fit is no reference: its joint value (-0.13 deg) lies outside both of its
    single-maneuver ones (-0.49, -0.90 deg; correlation with each start's v0 above 0.998);
    the filter's (about -1.5 deg) agrees with its own single-maneuver ones (-1.5, -1.4)."""
    s = both if len(maneuvers) == 2 else single[maneuvers[0]]
    ref = _reference(maneuvers)
    v = s["verdict"]
    judged = " ".join(r for r, lv in zip(v["reasons"], v["levels"], strict=True)
                      if lv != "note")
    skip = {"bias_h", *(("bias_beta",) if len(maneuvers) == 2 else ())}
    for name, (r, rs) in ref.items():
        if name not in s["final"] or name in skip:
            continue
        est, sig = s["final"][name], s["sigma"][name]
        if abs(est - r) > 3.0 * math.hypot(sig, rs):
            assert v["status"] != "ok" and name in judged, (name, est, sig, r, rs, v)


def test_every_message_is_accounted_for(both):
    for topic, a in both["accounting"].items():
        assert "unaccounted" not in a["dropped"], topic
        assert a["messages"] == a["used"] + sum(a["dropped"].values()), topic
        assert a["messages"] == 1252, topic


def test_without_the_noseboom_position_the_verdict_is_not_ok(bags, tmp_path):
    s = replay_bag(bags["elv1"], tmp_path / "o", {"gravity": 9.8}, report=False,
                   write_bag=False)
    v = s["verdict"]
    assert v["status"] in ("suspect", "failed")
    air = [r for r, lv in zip(v["reasons"], v["levels"], strict=True)
           if lv != "note" and r.split(":")[0] in ("V", "alpha", "beta")]
    assert air, v["reasons"]  # the air data say it


@pytest.mark.parametrize(("jump", "reason", "note"), [
    (60.0, "gap", "bridged"),  # 30 s of silence on every input: an IMU gap
    (10.0, "time_jump_forward", "jumped forward"),  # the default: a forward time jump
])
def test_one_bag_with_a_gap_is_the_two_maneuvers(bags, both, tmp_path, jump, reason, note):
    s = replay_bag(bags["gap"], tmp_path / "o", {**INSTALLATION, "time_jump_forward": jump},
                   report=False, write_bag=False)
    assert s["restarts"]["count"].get(reason) == 1
    for name, value in both["final"].items():
        if name not in ("u", "v", "w", "theta", "phi", "h"):
            assert value == pytest.approx(s["final"][name], rel=1e-9, abs=1e-12), name
    notes = [r for r, lv in zip(s["verdict"]["reasons"], s["verdict"]["levels"], strict=True)
             if lv == "note"]
    assert any(note in r for r in notes), notes
