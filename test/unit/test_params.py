"""Tests of the parameter schema, validation, file/override loading and generated docs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from flight_state_estimator.core.names import ERROR_NAMES, STATE_NAMES
from flight_state_estimator.params import docs as pdocs
from flight_state_estimator.params import files as pfiles
from flight_state_estimator.params import schema as params

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config" / "estimator.yaml"
DOC = ROOT / "docs" / "guide" / "parameters.md"


def write(tmp_path: Path, text: str, name: str = "p.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def one_line_error(exc: pytest.ExceptionInfo[params.ParameterError], *parts: str) -> str:
    msg = str(exc.value)
    assert "\n" not in msg
    for part in parts:
        assert part in msg, f"{part!r} not in {msg!r}"
    return msg


# --- the schema -------------------------------------------------------------


def test_contract_parameters_present_with_defaults():
    d = params.defaults()
    assert d["filter"] == "ekf"  # the filter that measures best (docs/evaluation.md)
    assert params.PARAMETERS["filter"].choices == ("joint_ud", "joint", "ekf")
    assert d["gravity"] == 9.80665
    assert d["imu_frame"] == "flu"
    assert d["use_imu_orientation"] is False
    assert d["gate_sigma"] == 5.0
    assert d["world_frame"] == "map" and d["base_frame"] == "base_link"
    for k in ("ax", "ay", "az", "p", "q", "r", "h", "V", "alpha", "beta", "theta", "phi"):
        assert params.PARAMETERS[f"noise.{k}"].live
        assert d[f"noise.{k}"] > 0
    for e in ERROR_NAMES:
        assert d[f"estimate.{e}"] is True
        assert d[f"initial.{e}"] == 0.0
        assert d[f"prior_sigma.{e}"] > 0
        assert d[f"random_walk.{e}"] == 0.0
    for s in STATE_NAMES:
        assert d[f"initial_sigma.{s}"] > 0
        assert d[f"process_noise.{s}"] >= 0
    assert d["prior_sigma.bias_az"] == 0.3 and d["prior_sigma.scale_q"] == 0.05
    assert d["noise.ax"] == 0.05 and d["noise.p"] == 0.002 and d["noise.V"] == 0.3
    assert not params.PARAMETERS["filter"].live and not params.PARAMETERS["gravity"].live
    assert params.PARAMETERS["gate_sigma"].live
    assert list(d) == list(params.PARAMETERS)


def test_every_default_passes_its_own_validation_and_keeps_its_type():
    for name, spec in params.PARAMETERS.items():
        value = params.validate(name, spec.default)
        assert _same({name: value}, {name: spec.default})
        assert type(value) is spec.type, name
        assert spec.type in (bool, int, float, str)


def test_groups_cover_every_parameter_once():
    names = [n for g in params.GROUPS for n in g.names]
    assert names == list(params.PARAMETERS)


# --- validate ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "value", "parts"),
    [
        ("foo.bar", 1.0, ("foo.bar", "unknown parameter")),
        ("noise.axx", 1.0, ("noise.axx", "did you mean noise.ax")),
        ("noise", 1.0, ("noise", "group")),
        ("gate_sigma", "abc", ("gate_sigma", "expected float, got str 'abc'")),
        ("gravity", True, ("gravity", "expected float, got bool")),
        ("nis_window", 2.5, ("nis_window", "expected int")),
        ("nis_window", True, ("nis_window", "expected int")),
        ("estimate.bias_ax", 1, ("estimate.bias_ax", "expected bool")),
        ("world_frame", 3, ("world_frame", "expected str")),
        ("world_frame", "", ("world_frame", "non-empty")),
        ("noise.ax", -1.0, ("noise.ax", "must be >= 1e-05 (got -1.0)")),
        ("noise.ax", 0.0, ("noise.ax", "must be >= 1e-05")),
        ("noise.V", 1e-300, ("noise.V", "must be >= 0.0001")),
        ("prior_sigma.bias_ax", 1e308, ("prior_sigma.bias_ax", "must be <= 30")),
        ("process_noise.u", 1e155, ("process_noise.u", "must be <= 100")),
        ("noise.p", 2.0, ("noise.p", "must be <= 1")),
        ("gravity", 10.0, ("gravity", "<= 9.9")),
        ("gravity", math.nan, ("gravity", "finite")),
        ("gate_sigma", math.inf, ("gate_sigma", "finite")),
        ("process_noise.u", -0.1, ("process_noise.u", ">= 0")),
        ("initial.bias_p", 1.5, ("initial.bias_p", "<= 1")),
        ("initial.scale_ax", -0.6, ("initial.scale_ax", ">= -0.5")),
        ("filter", "kalman", ("filter", "one of joint_ud, joint, ekf", "'kalman'")),
        ("imu_frame", "ned", ("imu_frame", "one of flu, frd")),
        ("time_jump_policy", "ignore", ("time_jump_policy", "one of reset, hold")),
        ("noise.h", None, ("noise.h", "expected float, got null")),
        ("noise.h", [1.0], ("noise.h", "expected float, got list")),
    ],
)
def test_validate_errors_name_the_parameter(name, value, parts):
    with pytest.raises(params.ParameterError) as exc:
        params.validate(name, value)
    one_line_error(exc, *parts)
    assert exc.value.name == name
    assert isinstance(exc.value, ValueError)


def test_validate_normalizes_numbers():
    assert params.validate("gravity", 9.8) == 9.8
    v = params.validate("gate_sigma", 3)
    assert v == 3.0 and type(v) is float
    v = params.validate("noise.ax", np.float32(0.5))
    assert type(v) is float
    v = params.validate("nis_window", np.int64(10))
    assert v == 10 and type(v) is int
    assert params.validate("estimate.bias_h", np.bool_(False)) is False
    # Range ends are inclusive.
    assert params.validate("noise.ax", 100.0) == 100.0
    assert params.validate("gate_sigma", 1.0) == 1.0
    assert params.validate("publish_rate", 0.0) == 0.0
    assert params.validate("noise.ax", 1e-5) == 1e-5


def test_check_live_change():
    assert params.check_live_change("noise.ax", 0.2) == 0.2
    with pytest.raises(params.ParameterError) as exc:
        params.check_live_change("filter", "joint_ud", current="ekf")
    one_line_error(exc, "filter", "read-only while running")
    # Setting a read-only parameter to its current value is not a change.
    assert params.check_live_change("filter", "ekf", current="ekf") == "ekf"
    with pytest.raises(params.ParameterError, match="must be >= 1e-05"):
        params.check_live_change("noise.ax", -1.0)


# --- overrides --------------------------------------------------------------


def test_parse_override_yaml_scalars():
    assert pfiles.parse_override("estimate.bias_h:=true") == ("estimate.bias_h", True)
    assert pfiles.parse_override("noise.ax:=1.5") == ("noise.ax", 1.5)
    assert pfiles.parse_override("filter:=joint") == ("filter", "joint")
    assert pfiles.parse_override("nis_window:=50") == ("nis_window", 50)
    # ROS reads 1e-3 as a double; plain YAML 1.1 would give a string.
    assert pfiles.parse_override("noise.p:=1e-3") == ("noise.p", 0.001)
    # str parameters keep the text even when it looks like a number.
    assert pfiles.parse_override("base_frame:=1") == ("base_frame", "1")
    assert pfiles.parse_override("world_frame:=odom") == ("world_frame", "odom")


@pytest.mark.parametrize("text", ["noise.ax=1", ":=3", "noise.ax", " :=1", "a b:=1"])
def test_malformed_override(text):
    with pytest.raises(params.ParameterError) as exc:
        pfiles.parse_override(text)
    one_line_error(exc, "malformed override", repr(text))


def test_override_with_bad_yaml_value():
    with pytest.raises(params.ParameterError) as exc:
        pfiles.parse_override("noise.ax:=[1,")
    one_line_error(exc, "noise.ax", "cannot parse value")


# --- parameter files ----------------------------------------------------------


def test_nested_and_flat_yaml_equivalent(tmp_path):
    nested = write(
        tmp_path,
        "flight_state_estimator:\n  ros__parameters:\n"
        "    noise: {ax: 0.1, V: 1.0}\n    estimate:\n      bias_h: false\n"
        "    filter: joint\n",
        "nested.yaml",
    )
    flat = write(
        tmp_path,
        "/flight_state_estimator:\n  ros__parameters:\n"
        "    noise.ax: 0.1\n    noise.V: 1.0\n    estimate.bias_h: false\n    filter: joint\n",
        "flat.yaml",
    )
    expected = {"noise.ax": 0.1, "noise.V": 1.0, "estimate.bias_h": False, "filter": "joint"}
    assert pfiles.load_params_file(nested) == expected
    assert pfiles.load_params_file(flat) == expected


def test_wildcard_other_nodes_and_builtins(tmp_path):
    path = write(
        tmp_path,
        "/**:\n  ros__parameters:\n    use_sim_time: true\n    gate_sigma: 4\n"
        "other_node:\n  ros__parameters:\n    foo: 1\n"
        "/ns/flight_state_estimator:\n  ros__parameters:\n    gate_sigma: 6.0\n",
    )
    # Sections merge in file order; the other node and use_sim_time are ignored.
    assert pfiles.load_params_file(path) == {"gate_sigma": 6.0}
    assert pfiles.load_params_file(path, node_name="other") == {"gate_sigma": 4.0}


def test_overrides_win_over_file(tmp_path):
    path = write(
        tmp_path,
        "flight_state_estimator:\n  ros__parameters:\n    noise: {ax: 0.1}\n    filter: ekf\n",
    )
    p = pfiles.resolve(path, ["noise.ax:=0.2", "gate_sigma:=3"])
    assert p["noise.ax"] == 0.2
    assert p["filter"] == "ekf"
    assert p["gate_sigma"] == 3.0
    assert p["noise.ay"] == params.defaults()["noise.ay"]
    assert set(p) == set(params.PARAMETERS)
    assert pfiles.resolve(path, {"filter": "joint"})["filter"] == "joint"
    assert pfiles.resolve(None, [("noise.ax", 1)])["noise.ax"] == 1.0
    assert pfiles.resolve() == params.defaults()


def test_resolve_rejects_bad_override(tmp_path):
    with pytest.raises(params.ParameterError) as exc:
        pfiles.resolve(None, ["noise.ax:=-1"])
    one_line_error(exc, "noise.ax", "must be >= 1e-05")
    with pytest.raises(params.ParameterError) as exc:
        pfiles.resolve(None, ["nosuch:=1"])
    one_line_error(exc, "nosuch", "unknown parameter")


@pytest.mark.parametrize(
    ("text", "parts"),
    [
        (
            "flight_state_estimator:\n  ros__parameters:\n    noise.ax: [1\n",
            ("invalid YAML", "line"),
        ),
        ("flight_state_estimator: {ros__parameters: {a: 1}\n", ("invalid YAML",)),
        ("- 1\n- 2\n", ("top level", "list")),
        ("just a string\n", ("top level",)),
        ("", ("empty",)),
        ("other_node:\n  ros__parameters: {}\n", ("no section", "'other_node'")),
        ("flight_state_estimator:\n  noise.ax: 1.0\n", ("ros__parameters",)),
        ("flight_state_estimator: 3\n", ("ros__parameters",)),
        ("flight_state_estimator:\n  ros__parameters: [1, 2]\n", ("expected a mapping",)),
        (
            "flight_state_estimator:\n  ros__parameters: {}\n  extra: 1\n",
            ("unexpected key 'extra'",),
        ),
        (
            "flight_state_estimator:\n  ros__parameters:\n    noise: {ax: -1.0}\n",
            ("noise.ax", "must be >= 1e-05"),
        ),
        (
            "flight_state_estimator:\n  ros__parameters:\n    foo: {bar: 1}\n",
            ("foo.bar", "unknown parameter"),
        ),
        (
            "flight_state_estimator:\n  ros__parameters:\n    filter: kalman\n",
            ("filter", "one of"),
        ),
        (
            "flight_state_estimator:\n  ros__parameters:\n    gate_sigma: abc\n",
            ("gate_sigma", "expected float, got str 'abc'"),
        ),
        (
            "flight_state_estimator:\n  ros__parameters:\n"
            "    noise: {ax: 0.1}\n    noise.ax: 0.2\n",
            ("noise.ax", "twice"),
        ),
    ],
)
def test_bad_files_give_one_line_errors_with_file_name(tmp_path, text, parts):
    path = write(tmp_path, text, "bad_params.yaml")
    with pytest.raises(params.ParameterError) as exc:
        pfiles.load_params_file(path)
    msg = one_line_error(exc, *parts)
    assert msg.startswith(str(path))
    with pytest.raises(params.ParameterError):
        pfiles.resolve(path)


def test_missing_file(tmp_path):
    path = tmp_path / "nope.yaml"
    with pytest.raises(params.ParameterError) as exc:
        pfiles.load_params_file(path)
    one_line_error(exc, str(path), "cannot read")


def test_yaml_exponent_floats_read_as_numbers(tmp_path):
    path = write(tmp_path, "flight_state_estimator:\n  ros__parameters:\n    noise.p: 2e-3\n")
    assert pfiles.load_params_file(path) == {"noise.p": 0.002}


# --- shipped config and docs ------------------------------------------------


def _same(a: dict, b: dict) -> bool:
    """Equal dicts, NaN (an unset float, e.g. latitude) equal to NaN."""
    return a.keys() == b.keys() and all(
        a[k] == b[k] or (isinstance(a[k], float) and isinstance(b[k], float)
                         and math.isnan(a[k]) and math.isnan(b[k])) for k in a)


def _set_defaults() -> dict:
    """The defaults the config file writes (an unset float is left out, commented)."""
    return {k: v for k, v in params.defaults().items() if not params.PARAMETERS[k].unset_ok}


def test_config_file_is_every_default():
    assert _same(pfiles.load_params_file(CONFIG), _set_defaults())
    text = CONFIG.read_text(encoding="utf-8")
    raw = yaml.safe_load(text)["flight_state_estimator"]["ros__parameters"]
    flat: dict = {}
    pfiles._flatten(raw, "", flat, str(CONFIG))
    unset = {n for n, spec in params.PARAMETERS.items() if spec.unset_ok}  # commented out
    assert set(flat) == set(params.PARAMETERS) - unset
    for name in params.PARAMETERS:
        assert name.split(".")[-1] in text


def test_config_file_is_the_generated_template():
    assert CONFIG.read_text(encoding="utf-8") == pdocs.yaml_template(), (
        "config/estimator.yaml is stale: python -m flight_state_estimator.params.docs --yaml"
    )


def test_config_floats_are_float_literals():
    # A ROS node declared with a double default rejects an integer literal, so the
    # shipped file must write every float with a decimal point.
    raw = yaml.safe_load(CONFIG.read_text(encoding="utf-8"))["flight_state_estimator"]
    flat: dict = {}
    pfiles._flatten(raw["ros__parameters"], "", flat, "cfg")
    for name, value in flat.items():
        assert type(value) is params.PARAMETERS[name].type, name


def test_docs_contain_the_generated_table():
    table = pdocs.markdown_table()
    for name in params.PARAMETERS:
        assert f"| `{name}` |" in table
    assert DOC.exists()
    assert table in DOC.read_text(encoding="utf-8"), (
        "docs/guide/parameters.md is stale: python -m flight_state_estimator.params.docs --markdown"
    )


def test_descriptor_fields():
    f = params.descriptor_fields("noise.ax")
    assert f["name"] == "noise.ax"
    assert "m/s^2" in f["description"]
    assert f["floating_point_range"] == [(1e-05, 100.0, 0.0)]
    assert f["integer_range"] == []
    assert f["additional_constraints"] == "[1e-05, 100]"
    f = params.descriptor_fields(params.PARAMETERS["filter"])
    assert "read-only while running" in f["description"].lower()
    assert "joint_ud" in f["additional_constraints"]
    assert f["floating_point_range"] == [] and f["integer_range"] == []
    assert params.descriptor_fields("nis_window")["integer_range"] == [(1, 100000, 0)]
    lo, hi, step = params.descriptor_fields("process_noise.u")["floating_point_range"][0]
    assert lo == 0.0 and hi == 100.0 and step == 0.0
    assert "read-only" not in params.descriptor_fields("gate_sigma")["description"].lower()
    for spec in params.PARAMETERS.values():
        fields = params.descriptor_fields(spec)
        for lo, hi, _ in fields["floating_point_range"] + fields["integer_range"]:
            assert lo <= spec.default <= hi


def test_module_main(capsys):
    assert pdocs.main(["--markdown"]) == 0
    assert "`noise.ax`" in capsys.readouterr().out
    assert pdocs.main(["--yaml"]) == 0
    assert "ros__parameters" in capsys.readouterr().out
    assert pdocs.main([]) == 2


def test_ros_reads_the_config_file_the_same_way():
    rclpy_parameter = pytest.importorskip("rclpy.parameter")
    d = rclpy_parameter.parameter_dict_from_yaml_file(str(CONFIG))
    values = {k: rclpy_parameter.parameter_value_to_python(v.value) for k, v in d.items()}
    assert _same(values, _set_defaults())
    assert all(type(values[k]) is type(v) for k, v in _set_defaults().items())


def test_descriptor_fields_build_ros_descriptors():
    msg = pytest.importorskip("rcl_interfaces.msg")
    for spec in params.PARAMETERS.values():
        f = params.descriptor_fields(spec)
        desc = msg.ParameterDescriptor(
            name=f["name"],
            description=f["description"],
            additional_constraints=f["additional_constraints"],
            read_only=f["read_only"],
            floating_point_range=[
                msg.FloatingPointRange(from_value=a, to_value=b, step=s)
                for a, b, s in f["floating_point_range"]
            ],
            integer_range=[
                msg.IntegerRange(from_value=a, to_value=b, step=s) for a, b, s in f["integer_range"]
            ],
        )
        assert desc.name == spec.name
