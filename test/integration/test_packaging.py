"""Packaging: every runtime import is declared, the install layout, the launch file.

- Every absolute import in flight_state_estimator/ (module and function level) and in
  launch/*.py, minus the standard library and the package itself, must be in
  :data:`DECLARATIONS`, and declared where that table says: package.xml (a ROS package
  or rosdep key, for `rosdep install`) and setup.py (install_requires, or an extra, for
  `pip install`). Optional imports (numba) must sit under a ``try`` or ``if``.
  Conversely, every runtime dependency declared must be imported (or be listed in
  :data:`KEPT` with its reason). Imports by name at run time (``importlib``: play's
  message classes of a bag's types) are not seen here.
- setup.py: entry points, packages, data_files, setup.cfg's script directory.
- launch/estimator.launch.py, run against small stand-ins of launch, launch_ros and
  ament_index_python (not installed here): the Node it starts, its arguments and how
  they become the node's command line (:func:`node_ros_args`, also used by
  test_colcon.py to start the installed node as ``ros2 launch`` would).
- A fresh venv with `pip install <package>` only (no ROS wheels, no numba): the
  estimator, replay and simulator import, the command line runs, a simulated flight
  is written.
"""

from __future__ import annotations

import ast
import contextlib
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import time
import types
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
PKG = "flight_state_estimator"
LAUNCH_FILE = REPO / "launch" / "estimator.launch.py"
INSTALL_DOC = REPO / "docs" / "guide" / "install.md"
SOURCES = ("package.xml", "setup.py", "setup.cfg", "resource", "config", "launch", PKG)
"""What a source checkout of the package consists of (copied for the venv install)."""


# ---------------------------------------------------------------------------
# Declarations
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Decl:
    """Where an imported top-level module is declared.

    key: package.xml <exec_depend> (ROS package name or rosdep key); None: not there.
    pip: distribution name in setup.py install_requires, or in extras_require[extra]
    when extra is set; None with an extra: the extra must exist (the ROS wheels, whose
    module-to-wheel mapping is checked in the venv, test_ros_extra_provides_...).
    optional: every import of it must be guarded (``try`` / ``if``), and it must not be
    required (neither install_requires nor package.xml).
    """

    key: str | None
    pip: str | None = None
    extra: str | None = None
    optional: bool = False


ROS = "ros"
DECLARATIONS: dict[str, Decl] = {
    # Python libraries: rosdep key + pip name
    "numpy": Decl("python3-numpy", "numpy"),
    "scipy": Decl("python3-scipy", "scipy"),
    "yaml": Decl("python3-yaml", "pyyaml"),
    "matplotlib": Decl("python3-matplotlib", "matplotlib"),
    "rosbags": Decl("python3-rosbags-pip", "rosbags"),  # rosdep installs it with pip
    "numba": Decl(None, "numba", extra="fast", optional=True),
    # ROS client library and interfaces: ROS packages; with pip, the "ros" extra's wheels
    "rclpy": Decl("rclpy", extra=ROS),
    "rcl_interfaces": Decl("rcl_interfaces", extra=ROS),
    "builtin_interfaces": Decl("builtin_interfaces", extra=ROS),
    "std_msgs": Decl("std_msgs", extra=ROS),
    "std_srvs": Decl("std_srvs", extra=ROS),
    "sensor_msgs": Decl("sensor_msgs", extra=ROS),
    "geometry_msgs": Decl("geometry_msgs", extra=ROS),
    "nav_msgs": Decl("nav_msgs", extra=ROS),
    "diagnostic_msgs": Decl("diagnostic_msgs", extra=ROS),
    "rosgraph_msgs": Decl("rosgraph_msgs", extra=ROS),
    # the launch file (ROS install only; not used by the Python package)
    "launch": Decl("launch"),
    "launch_ros": Decl("launch_ros"),
    "ament_index_python": Decl("ament_index_python"),
}

KEPT: dict[str, str] = {
    "std_msgs": "std_msgs/Header is inside every input and output message",
    "setuptools": "ament_python convention (ros2 pkg create); used to build, not imported",
}
"""Declared runtime dependencies that no module imports by name, with the reason."""


def canonical(name: str) -> str:
    """A requirement's distribution name, normalized (PEP 503); extras and pins dropped."""
    m = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", name)
    assert m, f"cannot read requirement {name!r}"
    return re.sub(r"[-_.]+", "-", m.group(1)).lower()


@dataclass
class Declared:
    """What setup.py and package.xml declare."""

    install_requires: set[str]
    extras: dict[str, set[str]]
    exec_depends: set[str]
    raw_extras: dict[str, list[str]] = field(default_factory=dict)


def _setup_call(path: Path = REPO / "setup.py") -> tuple[ast.Call, dict[str, Any]]:
    """setup.py's setup(...) call and the module-level constants it uses."""
    tree = ast.parse(path.read_text(), str(path))
    consts: dict[str, Any] = {}
    call = None
    for node in tree.body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(
                node.targets[0], ast.Name):
            with contextlib.suppress(ValueError):
                consts[node.targets[0].id] = ast.literal_eval(node.value)
        if (isinstance(node, ast.Expr) and isinstance(node.value, ast.Call)
                and isinstance(node.value.func, ast.Name) and node.value.func.id == "setup"):
            call = node.value
    assert call is not None, "setup.py has no top-level setup(...) call"
    return call, consts


def setup_kwargs(root: Path = REPO) -> dict[str, Any]:
    """The keyword arguments of setup.py's setup(...), evaluated as in `root`
    (glob and find_packages relative to it), without running setup.py."""
    from setuptools import find_packages

    call, consts = _setup_call(root / "setup.py")

    def glob_here(pattern: str) -> list[str]:
        return sorted(str(p.relative_to(root)) for p in root.glob(pattern))

    def find_here(where: str = ".", **kw: Any) -> list[str]:
        return find_packages(where=str(root / where), **kw)

    ns = {**consts, "glob": glob_here, "find_packages": find_here}
    out = {}
    for kw in call.keywords:
        assert kw.arg is not None, "setup(**...) is not supported by this test"
        out[kw.arg] = eval(compile(ast.Expression(kw.value), "setup.py", "eval"), ns)
    return out


def package_xml(path: Path = REPO / "package.xml") -> ET.Element:
    return ET.parse(path).getroot()


def declared(root: Path = REPO) -> Declared:
    kw = setup_kwargs(root)
    extras = kw.get("extras_require", {})
    xml = package_xml(root / "package.xml")
    return Declared(
        install_requires={canonical(r) for r in kw.get("install_requires", [])},
        extras={k: {canonical(r) for r in v} for k, v in extras.items()},
        exec_depends={e.text.strip() for e in xml.findall("exec_depend")}
        | {e.text.strip() for e in xml.findall("depend")},
        raw_extras=dict(extras),
    )


# ---------------------------------------------------------------------------
# The import checker
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Import:
    name: str  # top-level module
    line: int
    guarded: bool  # under a try or an if
    module: str = ""  # the dotted module imported
    names: tuple[str, ...] = ()  # from MODULE import NAMES


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def imports_of(source: str, filename: str = "<source>") -> list[Import]:
    """Absolute imports of a module's source, at any depth (functions, classes, try,
    if), except those under ``if TYPE_CHECKING:`` (never run)."""
    found: list[Import] = []

    def visit(node: ast.AST, guarded: bool) -> None:
        if isinstance(node, ast.If):
            if _is_type_checking(node.test):
                for child in node.orelse:
                    visit(child, True)
                return
            for child in ast.iter_child_nodes(node):
                visit(child, True)
            return
        if isinstance(node, ast.Try | ast.TryStar):
            for child in node.body:
                visit(child, True)
            for child in [*node.handlers, *node.orelse, *node.finalbody]:
                visit(child, guarded)
            return
        if isinstance(node, ast.Import):
            found.extend(Import(a.name.split(".")[0], node.lineno, guarded, a.name)
                         for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append(Import(node.module.split(".")[0], node.lineno, guarded, node.module,
                                tuple(a.name for a in node.names)))
        for child in ast.iter_child_nodes(node):
            visit(child, guarded)

    visit(ast.parse(source, filename), False)
    return found


def _third_party(imports: list[Import]) -> list[Import]:
    return [i for i in imports if i.name not in sys.stdlib_module_names and i.name != PKG]


def check_source(source: str, filename: str, decl: Declared,
                 table: Mapping[str, Decl] = DECLARATIONS) -> list[str]:
    """Problems with the imports of one module: each undeclared or wrongly declared
    import, as 'FILE:LINE: import NAME ...'."""
    problems = []
    for imp in _third_party(imports_of(source, filename)):
        where = f"{filename}:{imp.line}: import {imp.name}"
        d = table.get(imp.name)
        if d is None:
            problems.append(f"{where} is not declared: add it to package.xml and/or setup.py "
                            "and to DECLARATIONS in test/integration/test_packaging.py")
            continue
        if d.key is not None and d.key not in decl.exec_depends:
            problems.append(f"{where}: package.xml lacks <exec_depend>{d.key}</exec_depend>")
        if d.extra is not None:
            if d.extra not in decl.extras:
                problems.append(f"{where}: setup.py extras_require lacks the extra {d.extra!r}")
            elif d.pip is not None and canonical(d.pip) not in decl.extras[d.extra]:
                problems.append(f"{where}: setup.py extras_require[{d.extra!r}] lacks {d.pip}")
        elif d.pip is not None and canonical(d.pip) not in decl.install_requires:
            problems.append(f"{where}: setup.py install_requires lacks {d.pip}")
        if d.optional:
            if not imp.guarded:
                problems.append(f"{where} is optional but not under a try/if (the package "
                                "must import without it)")
            if d.pip is not None and canonical(d.pip) in decl.install_requires:
                problems.append(f"{where} is optional but required by install_requires")
            if d.key is not None and d.key in decl.exec_depends:
                problems.append(f"{where} is optional but required by package.xml")
    return problems


def runtime_sources() -> list[Path]:
    files = sorted((REPO / PKG).rglob("*.py")) + sorted((REPO / "launch").glob("*.py"))
    return [p for p in files if "__pycache__" not in p.parts]


def _rel(p: Path) -> str:
    return str(p.relative_to(REPO))


# ---------------------------------------------------------------------------
# Import tests
# ---------------------------------------------------------------------------


def test_every_runtime_import_is_declared():
    decl = declared()
    files = runtime_sources()
    assert len(files) > 30 and LAUNCH_FILE in files
    problems = [p for f in files for p in check_source(f.read_text(), _rel(f), decl)]
    assert not problems, "\n".join(problems)


def test_every_declared_runtime_dependency_is_imported():
    """No stale dependency: each exec_depend / install_requires entry is imported
    somewhere (or is in KEPT with its reason)."""
    decl = declared()
    used = {i.name for f in runtime_sources()
            for i in _third_party(imports_of(f.read_text(), _rel(f)))}
    keys = {DECLARATIONS[n].key for n in used if n in DECLARATIONS} | set(KEPT)
    pips = {canonical(DECLARATIONS[n].pip) for n in used
            if n in DECLARATIONS and DECLARATIONS[n].pip and not DECLARATIONS[n].extra}
    pips |= {canonical(k) for k in KEPT}
    assert sorted(decl.exec_depends - keys) == [], "package.xml declares unused exec_depends"
    assert sorted(decl.install_requires - pips) == [], "setup.py requires unused distributions"


def test_checker_flags_an_undeclared_import():
    """Negative control: the same checker on a synthetic module."""
    decl = declared()
    src = "import os\nimport numpy as np\nimport foo_not_declared\n"
    problems = check_source(src, "synthetic/mod.py", decl)
    assert len(problems) == 1, problems
    assert "synthetic/mod.py:3" in problems[0] and "foo_not_declared" in problems[0]
    # function level, from-import of a submodule, inside try: still found
    src = ("def f():\n    try:\n        from bar_not_declared.sub import x\n"
           "    except ImportError:\n        x = None\n    return x\n")
    problems = check_source(src, "synthetic/fn.py", decl)
    assert len(problems) == 1 and "synthetic/fn.py:3" in problems[0], problems
    assert "bar_not_declared" in problems[0]
    # not flagged: relative imports, the package itself, stdlib, TYPE_CHECKING-only
    src = ("from . import x\nfrom ..core import y\nimport flight_state_estimator.cli\n"
           "import json\nfrom typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
           "    import foo_types_only\n")
    assert check_source(src, "synthetic/ok.py", decl) == []


def test_checker_flags_a_missing_declaration_and_an_unguarded_optional_import():
    decl = declared()
    no_scipy = Declared(install_requires=decl.install_requires - {"scipy"},
                        extras=decl.extras, exec_depends=decl.exec_depends - {"python3-scipy"})
    problems = check_source("from scipy import stats\n", "synthetic/s.py", no_scipy)
    assert len(problems) == 2, problems
    assert any("<exec_depend>python3-scipy</exec_depend>" in p for p in problems)
    assert any("install_requires lacks scipy" in p for p in problems)
    no_ros_extra = Declared(install_requires=decl.install_requires, extras={},
                            exec_depends=decl.exec_depends - {"rclpy"})
    problems = check_source("import rclpy\n", "synthetic/r.py", no_ros_extra)
    assert len(problems) == 2, problems
    problems = check_source("import numba\n", "synthetic/n.py", decl)
    assert len(problems) == 1 and "optional but not under a try/if" in problems[0]
    assert check_source("try:\n    import numba\nexcept ImportError:\n    numba = None\n",
                        "synthetic/n2.py", decl) == []
    required = Declared(install_requires=decl.install_requires | {"numba"},
                        extras=decl.extras, exec_depends=decl.exec_depends)
    problems = check_source("if X:\n    import numba\n", "synthetic/n3.py", required)
    assert len(problems) == 1 and "required by install_requires" in problems[0]


def test_numba_is_optional_and_psutil_not_a_runtime_dependency():
    decl = declared()
    assert "numba" not in decl.install_requires and "python3-numba" not in decl.exec_depends
    assert decl.extras["fast"] == {"numba"}
    assert "psutil" not in decl.install_requires and "python3-psutil" not in decl.exec_depends
    # the pure-numpy fallback is there
    src = (REPO / PKG / "core" / "jit.py").read_text()  # the one numba switch
    assert "FSE_NO_NUMBA" in src and "HAVE_NUMBA = False" in src


def test_ros_extra_provides_every_ros_import():
    """The 'ros' extra (ROS 2 wheels from the package index) provides every ROS module
    the package imports: checked against the distributions installed in this venv."""
    import importlib.metadata as md

    requirements = pytest.importorskip("packaging.requirements")
    extra = declared().raw_extras[ROS]
    providers = md.packages_distributions()
    ros_imports = {n for n, d in DECLARATIONS.items() if d.extra == ROS}
    closure: set[str] = set()
    todo = [requirements.Requirement(r) for r in extra]
    while todo:
        req = todo.pop()
        name = canonical(req.name)
        if name in closure:
            continue
        try:
            reqs = md.requires(req.name) or []
        except md.PackageNotFoundError:
            pytest.skip(f"{req.name} (setup.py extra 'ros') is not installed here")
        closure.add(name)
        for text in reqs:
            sub = requirements.Requirement(text)
            if sub.marker is None or any(sub.marker.evaluate({"extra": e})
                                         for e in (req.extras or {""})):
                todo.append(sub)
    missing = {m: providers.get(m) for m in ros_imports
               if not closure & {canonical(d) for d in providers.get(m, [])}}
    assert not missing, f"not provided by the 'ros' extra {extra}: {missing}"


# ---------------------------------------------------------------------------
# setup.py, setup.cfg, package.xml
# ---------------------------------------------------------------------------


def test_package_xml_matches_setup_py():
    kw = setup_kwargs()
    xml = package_xml()
    assert xml.get("format") == "3"
    assert xml.findtext("name") == kw["name"] == PKG
    assert xml.findtext("version") == kw["version"]
    assert xml.findtext("license") == kw["license"]
    assert xml.find("export/build_type").text == "ament_python"
    deps = [e.text.strip() for e in xml if e.tag.endswith("depend")]
    assert len(deps) == len(set(deps)), "duplicate dependency in package.xml"


def test_entry_points_name_existing_functions():
    scripts = setup_kwargs()["entry_points"]["console_scripts"]
    found = {}
    for spec in scripts:
        name, _, target = (s.strip() for s in spec.partition("="))
        module, _, func = target.partition(":")
        path = REPO / (module.replace(".", "/") + ".py")
        assert path.is_file(), f"{name}: no module {module} ({_rel(path)})"
        tree = ast.parse(path.read_text())
        assert any(isinstance(n, ast.FunctionDef) and n.name == func for n in tree.body), (
            f"{name}: {module} has no top-level function {func}")
        found[name] = target
    assert found == {"flight-state-estimator": "flight_state_estimator.cli:main",
                     "estimator_node": "flight_state_estimator.ros.node:main"}


def test_find_packages_covers_every_subpackage():
    packages = set(setup_kwargs()["packages"])
    dirs = {p.parent for p in (REPO / PKG).rglob("*.py") if "__pycache__" not in p.parts}
    expected = {".".join(d.relative_to(REPO).parts) for d in dirs}
    no_init = sorted(_rel(d) for d in dirs if not (d / "__init__.py").is_file())
    assert not no_init, f"folders with modules but no __init__.py: {no_init}"
    assert packages == expected
    assert {"flight_state_estimator.core", "flight_state_estimator.params",
            "flight_state_estimator.ros", "flight_state_estimator.replay",
            "flight_state_estimator.sim"} <= packages


def test_data_files_install_marker_manifest_config_and_launch():
    data = dict(setup_kwargs()["data_files"])
    for dest, files in data.items():
        for f in files:
            assert (REPO / f).is_file(), f"data_files: {f} (for {dest}) does not exist"
    marker = REPO / "resource" / PKG
    assert marker.is_file()
    assert data["share/ament_index/resource_index/packages"] == [f"resource/{PKG}"]
    assert data[f"share/{PKG}"] == ["package.xml"]
    assert "config/estimator.yaml" in data[f"share/{PKG}/config"]
    assert data[f"share/{PKG}/launch"] == ["launch/estimator.launch.py"]


def test_setup_cfg_installs_executables_where_ros2_run_looks():
    import configparser

    cfg = configparser.ConfigParser()
    cfg.read(REPO / "setup.cfg")
    assert cfg["develop"]["script_dir"] == f"$base/lib/{PKG}"
    assert cfg["install"]["install_scripts"] == f"$base/lib/{PKG}"


# ---------------------------------------------------------------------------
# The launch file, against stand-ins of launch / launch_ros / ament_index_python
# ---------------------------------------------------------------------------


class LaunchConfiguration:
    def __init__(self, variable_name: str, default: Any = None) -> None:
        self.variable_name = variable_name
        self.default = default

    def __eq__(self, other: object) -> bool:
        return isinstance(other, LaunchConfiguration) and other.variable_name == self.variable_name

    def __hash__(self) -> int:
        return hash(self.variable_name)

    def __repr__(self) -> str:
        return f"LaunchConfiguration({self.variable_name!r})"


class DeclareLaunchArgument:
    def __init__(self, name: str, *, default_value: Any = None, description: str = "",
                 choices: list[str] | None = None, **kwargs: Any) -> None:
        assert not kwargs, kwargs
        self.name, self.default_value, self.description = name, default_value, description
        self.choices = choices


class LaunchDescription:
    def __init__(self, initial_entities: list[Any] | None = None) -> None:
        self.entities = list(initial_entities or [])


class Node:
    """launch_ros.actions.Node stand-in: records its arguments."""

    KNOWN: ClassVar[set[str]] = {"package", "executable", "name", "namespace", "exec_name", "parameters",
                                 "remappings", "ros_arguments", "arguments", "output",
                                 "emulate_tty", "respawn", "respawn_delay", "additional_env",
                                 "prefix", "condition"}

    def __init__(self, **kwargs: Any) -> None:
        unknown = set(kwargs) - self.KNOWN
        assert not unknown, f"Node() got unexpected arguments {unknown}"
        self.kwargs = kwargs


class ParameterValue:
    def __init__(self, value: Any, *, value_type: Any = None) -> None:
        self.value, self.value_type = value, value_type


class PackageNotFoundError(KeyError):
    pass


def ament_share_lookup(prefixes: list[Path]) -> Any:
    """get_package_share_directory as ament_index_python does it: the first prefix with
    the package's marker in share/ament_index/resource_index/packages."""
    calls: list[str] = []

    def get_package_share_directory(package_name: str, print_warning: bool = True) -> str:
        calls.append(package_name)
        for prefix in prefixes:
            if (Path(prefix) / "share/ament_index/resource_index/packages"
                    / package_name).is_file():
                return str(Path(prefix) / "share" / package_name)
        raise PackageNotFoundError(package_name)

    get_package_share_directory.calls = calls  # type: ignore[attr-defined]
    return get_package_share_directory


@contextlib.contextmanager
def stub_launch_modules(prefixes: list[Path]) -> Iterator[Any]:
    """sys.modules with stand-ins of launch, launch.actions, launch.substitutions,
    launch_ros, launch_ros.actions, launch_ros.parameter_descriptions, ament_index_python
    and ament_index_python.packages; restored afterwards. Yields the share lookup."""
    lookup = ament_share_lookup(prefixes)
    contents: dict[str, dict[str, Any]] = {
        "launch": {"LaunchDescription": LaunchDescription},
        "launch.actions": {"DeclareLaunchArgument": DeclareLaunchArgument},
        "launch.substitutions": {"LaunchConfiguration": LaunchConfiguration},
        "launch_ros": {},
        "launch_ros.actions": {"Node": Node},
        "launch_ros.parameter_descriptions": {"ParameterValue": ParameterValue},
        "ament_index_python": {},
        "ament_index_python.packages": {"get_package_share_directory": lookup,
                                        "PackageNotFoundError": PackageNotFoundError},
    }
    saved = {name: sys.modules.get(name) for name in contents}
    try:
        for name, attrs in contents.items():
            mod = types.ModuleType(name)
            mod.__path__ = []  # type: ignore[attr-defined]  # a package
            mod.__dict__.update(attrs)
            sys.modules[name] = mod
            parent, _, child = name.rpartition(".")
            if parent:
                setattr(sys.modules[parent], child, mod)
        yield lookup
    finally:
        for name, mod in saved.items():
            if mod is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = mod


def load_launch_description(path: Path, prefixes: list[Path]) -> tuple[LaunchDescription, Any]:
    """generate_launch_description() of a launch file, with the stand-ins; and the
    share lookup (its .calls)."""
    with stub_launch_modules(prefixes) as lookup:
        spec = importlib.util.spec_from_file_location("fse_launch_under_test", path)
        assert spec and spec.loader
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module.generate_launch_description(), lookup


@dataclass
class NodeLaunch:
    """What `ros2 launch` would run: the node and its --ros-args."""

    package: str
    executable: str
    ros_args: list[str]
    param_files: list[str]
    param_dicts: list[dict[str, Any]]
    remaps: dict[str, str]


def _nodes(ld: LaunchDescription) -> list[Node]:
    return [e for e in ld.entities if isinstance(e, Node)]


def launch_arguments(ld: LaunchDescription) -> dict[str, DeclareLaunchArgument]:
    return {e.name: e for e in ld.entities if isinstance(e, DeclareLaunchArgument)}


def node_ros_args(ld: LaunchDescription, args: Mapping[str, str], tmp: Path) -> NodeLaunch:
    """The node's command line as launch_ros (Jazzy) builds it: ``-r __node:=NAME``, a
    ``--params-file`` per parameter file, a dict of parameters written to a file
    ``{/**: {ros__parameters: {...}}}``, then ``-r FROM:=TO`` per remap. `args` are the
    launch arguments given (NAME:=VALUE); the others take their defaults."""
    declared_args = launch_arguments(ld)
    unknown = set(args) - set(declared_args)
    assert not unknown, f"launch arguments not declared: {unknown}"
    config = {n: a.default_value for n, a in declared_args.items()} | dict(args)

    def text(value: Any) -> str:
        if isinstance(value, LaunchConfiguration):
            v = config.get(value.variable_name, value.default)
            assert v is not None, f"launch argument {value.variable_name} has no value"
            return str(v)
        assert isinstance(value, str), f"unsupported substitution {value!r}"
        return value

    def param(value: Any) -> Any:
        if isinstance(value, ParameterValue):
            v = yaml.safe_load(text(value.value))
            if value.value_type is not None:
                assert isinstance(v, value.value_type), f"{v!r} is not {value.value_type}"
            return v
        if isinstance(value, LaunchConfiguration):
            return yaml.safe_load(text(value))
        return value

    (node,) = _nodes(ld)
    kw = node.kwargs
    ros_args: list[str] = []
    if kw.get("name") is not None:
        ros_args += ["-r", f"__node:={text(kw['name'])}"]
    files, dicts = [], []
    for i, p in enumerate(kw.get("parameters", [])):
        if isinstance(p, dict):
            d = {k: param(v) for k, v in p.items()}
            dicts.append(d)
            f = tmp / f"launch_params_{i}.yaml"
            f.write_text(yaml.dump({"/**": {"ros__parameters": d}}, default_flow_style=False))
            ros_args += ["--params-file", str(f)]
        else:
            path = text(p)
            files.append(path)
            ros_args += ["--params-file", path]
    remaps = {text(a): text(b) for a, b in kw.get("remappings", [])}
    for a, b in remaps.items():
        ros_args += ["-r", f"{a}:={b}"]
    return NodeLaunch(text(kw["package"]), text(kw["executable"]), ros_args, files, dicts,
                      remaps)


@pytest.fixture
def fake_prefix(tmp_path: Path) -> Path:
    """An install prefix with this package registered in the ament index."""
    prefix = tmp_path / "install"
    marker = prefix / "share/ament_index/resource_index/packages" / PKG
    marker.parent.mkdir(parents=True)
    marker.write_text("")
    (prefix / "share" / PKG / "config").mkdir(parents=True)
    shutil.copy2(REPO / "config" / "estimator.yaml", prefix / "share" / PKG / "config")
    return prefix


CONTRACT_TOPICS = {"imu_topic": "imu/data", "air_data_topic": "air_data",
                   "altitude_topic": "altitude", "attitude_topic": "attitude"}


def test_launch_file_parses_and_defines_generate_launch_description():
    tree = ast.parse(LAUNCH_FILE.read_text(), str(LAUNCH_FILE))
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description"
               and not n.args.args for n in tree.body)


def test_launch_file_starts_the_node_with_params_file_and_remaps(fake_prefix, tmp_path):
    ld, lookup = load_launch_description(LAUNCH_FILE, [tmp_path / "elsewhere", fake_prefix])
    assert lookup.calls == [PKG]
    (node,) = _nodes(ld)
    kw = node.kwargs
    assert (kw["package"], kw["executable"], kw["name"]) == (PKG, "estimator_node", PKG)
    assert "namespace" not in kw  # the params files' section is the bare node name
    params = kw["parameters"]
    assert params[0] == LaunchConfiguration("params_file")
    assert isinstance(params[1], dict) and set(params[1]) == {"use_sim_time"}
    sim = params[1]["use_sim_time"]
    assert isinstance(sim, ParameterValue) and sim.value_type is bool
    assert sim.value == LaunchConfiguration("use_sim_time")
    assert dict(kw["remappings"]) == {topic: LaunchConfiguration(arg)
                                      for arg, topic in CONTRACT_TOPICS.items()}

    args = launch_arguments(ld)
    assert set(args) == {"params_file", "use_sim_time", *CONTRACT_TOPICS}
    assert args["params_file"].default_value == str(fake_prefix / "share" / PKG / "config"
                                                    / "estimator.yaml")
    assert args["use_sim_time"].default_value == "false"
    assert {a: args[a].default_value for a in CONTRACT_TOPICS} == CONTRACT_TOPICS
    assert all(a.description for a in args.values())


def test_launch_defaults_are_the_contract_topics_and_the_installed_defaults(fake_prefix,
                                                                            tmp_path):
    from flight_state_estimator.ros.convert import DEFAULT_TOPICS

    ld, _ = load_launch_description(LAUNCH_FILE, [fake_prefix])
    run = node_ros_args(ld, {}, tmp_path)
    assert run.remaps == {t: t for t in DEFAULT_TOPICS.values()}  # no remap by default
    assert sorted(run.remaps) == sorted(DEFAULT_TOPICS.values())
    (params_file,) = run.param_files
    assert Path(params_file).is_file()
    assert list(yaml.safe_load(Path(params_file).read_text())) == [PKG]  # the node's section
    assert run.param_dicts == [{"use_sim_time": False}]
    assert run.ros_args[:2] == ["-r", f"__node:={PKG}"]


def test_launch_arguments_become_remaps_params_file_and_sim_time(fake_prefix, tmp_path):
    ld, _ = load_launch_description(LAUNCH_FILE, [fake_prefix])
    mine = tmp_path / "my_aircraft.yaml"
    mine.write_text(f"{PKG}:\n  ros__parameters:\n    gate_sigma: 3.5\n")
    run = node_ros_args(ld, {"params_file": str(mine), "use_sim_time": "true",
                             "imu_topic": "/ins/imu", "attitude_topic": "/ins/attitude"},
                        tmp_path)
    assert run.param_files == [str(mine)]
    assert run.param_dicts == [{"use_sim_time": True}]
    assert run.remaps == {"imu/data": "/ins/imu", "air_data": "air_data",
                          "altitude": "altitude", "attitude": "/ins/attitude"}
    assert ["-r", "imu/data:=/ins/imu"] == run.ros_args[-8:-6]
    with pytest.raises(AssertionError, match="not declared"):
        node_ros_args(ld, {"imu": "/x"}, tmp_path)  # a misspelt argument


def test_launch_without_the_package_installed_fails_to_find_it(tmp_path):
    with pytest.raises(PackageNotFoundError):
        load_launch_description(LAUNCH_FILE, [tmp_path])


# ---------------------------------------------------------------------------
# The install guide
# ---------------------------------------------------------------------------


def _yaml_blocks(md: str) -> list[str]:
    return re.findall(r"```yaml\n(.*?)```", md, flags=re.S)


def test_install_guide_params_example_is_valid_and_arguments_exist(tmp_path, fake_prefix):
    from flight_state_estimator.params.files import load_params_file

    md = INSTALL_DOC.read_text()
    blocks = _yaml_blocks(md)
    assert blocks, "docs/guide/install.md has no yaml example"
    for i, block in enumerate(blocks):
        f = tmp_path / f"example{i}.yaml"
        f.write_text(block)
        assert load_params_file(f)  # raises ParameterError on an unknown or bad value
    ld, _ = load_launch_description(LAUNCH_FILE, [fake_prefix])
    # NAME:=VALUE outside ROS remaps (-r FROM:=TO): launch arguments or -p parameters
    used = set(re.findall(r"(?<![\w/.-])(?<!-r )([A-Za-z_][\w.]*):=", md))
    launch_args = set(launch_arguments(ld))
    assert {"params_file", *CONTRACT_TOPICS} <= used
    for name in used - launch_args:  # the others are node parameters (-p NAME:=VALUE)
        assert name in {"use_sim_time"} or name.split(".")[0] in _parameter_roots(), name
    for name in ("python3-rosbags-pip", "numba", "[ros]"):
        assert name in md
    assert "http" not in md


def _parameter_roots() -> set[str]:
    from flight_state_estimator.params.schema import PARAMETERS

    return {n.split(".")[0] for n in PARAMETERS}


# ---------------------------------------------------------------------------
# A fresh venv with the declared pip dependencies only
# ---------------------------------------------------------------------------


def _copy_sources(dest: Path) -> Path:
    dest.mkdir(parents=True)
    for name in SOURCES:
        p = REPO / name
        if p.is_dir():
            shutil.copytree(p, dest / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(p, dest / name)
    return dest


def test_fresh_venv_with_declared_dependencies_runs_the_offline_tools(tmp_path):
    """`pip install <package>` into an empty venv (from the package index: about 20 s
    here with pip's cache) gives the estimator, replay, simulator and command line,
    without rclpy or numba."""
    src = _copy_sources(tmp_path / "src" / PKG)
    venv = tmp_path / "venv"
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    r = subprocess.run([str(py), "-m", "pip", "install", "--quiet", str(src)], env=env,
                       cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    install_s = time.monotonic() - t0

    # every module of install_requires' libraries that the package imports, also the
    # ones imported inside functions (scipy.io, matplotlib.figure, rosbags.highlevel, ...)
    required = sorted({(i.module, i.names) for f in (REPO / PKG).rglob("*.py")
                       for i in _third_party(imports_of(f.read_text(), _rel(f)))
                       if DECLARATIONS[i.name].pip and not DECLARATIONS[i.name].extra})
    assert {"numpy", "scipy", "scipy.io", "matplotlib.figure", "rosbags.highlevel",
            "yaml"} <= {m for m, _ in required}
    probe = (
        "import importlib, importlib.util, json, sys\n"
        "import flight_state_estimator.core.estimator\n"
        "import flight_state_estimator.replay.pipeline\n"
        "import flight_state_estimator.sim.sensors\n"
        "import flight_state_estimator.sim.analysis\n"
        "import flight_state_estimator.params.schema\n"
        f"for m, names in {required!r}:\n"
        "    mod = importlib.import_module(m)\n"
        "    for n in names:\n"
        "        getattr(mod, n)\n"
        "print(json.dumps({'file': flight_state_estimator.__file__,\n"
        "  'absent': [m for m in ('rclpy', 'numba', 'sensor_msgs', 'launch')\n"
        "             if importlib.util.find_spec(m) is not None]}))\n"
    )
    r = subprocess.run([str(py), "-c", probe], env=env, cwd=tmp_path, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    import json

    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["file"].startswith(str(venv)), got
    assert got["absent"] == [], f"not expected in the fresh venv: {got['absent']}"

    cli = venv / "bin" / "flight-state-estimator"
    r = subprocess.run([str(cli), "--help"], env=env, cwd=tmp_path, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0 and "usage: flight-state-estimator" in r.stdout, r.stderr
    for command in ("replay", "simulate"):
        r = subprocess.run([str(cli), command, "--help"], env=env, cwd=tmp_path,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0 and "usage:" in r.stdout, r.stderr
    bag = tmp_path / "flight"
    r = subprocess.run([str(cli), "simulate", "--out", str(bag), "--duration", "5", "--quiet"],
                       env=env, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert (bag / "metadata.yaml").is_file() and (bag / "truth.json").is_file()
    assert install_s < 600, f"install took {install_s:.0f} s"
