"""The layers: the core imports neither ROS, rosbags nor yaml; no import circle anywhere."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PKG = ROOT / "flight_state_estimator"


ALLOWED_IN_CORE = {"numpy", "scipy", "numba"}
"""What the core may import besides the standard library and itself."""


def core_imports_outside(path: Path) -> set[str]:
    """Everything ``path`` imports (at any level) that the core may not."""
    return core_imports_outside_text(path.read_text(), path)


def core_imports_outside_text(source: str, path: Path) -> set[str]:
    """core_imports_outside of ``source`` as if it were the file at ``path``."""
    bad = set()
    for node in ast.walk(ast.parse(source)):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            names = [node.module]
        for n in names:
            top = n.split(".")[0]
            if (top not in sys.stdlib_module_names and top not in ALLOWED_IN_CORE
                    and not n.startswith("flight_state_estimator.core")):
                bad.add(n)
        if isinstance(node, ast.ImportFrom) and node.level >= 2:  # out of core/ ?
            module = _module_of(path)
            up = module.split(".")[: -node.level]
            if up[:2] != ["flight_state_estimator", "core"]:
                bad.add("." * node.level + (node.module or ""))
    return bad


def test_the_core_imports_no_ros_no_bag_library_no_yaml():
    """Pure numpy: no rclpy, rosbags, yaml or any other layer of the package (read from
    the source, every import at any level; and at run time no ROS or bag library)."""
    files = sorted(p for p in (PKG / "core").rglob("*.py"))
    assert files
    bad = {str(p.relative_to(ROOT)): core_imports_outside(p) for p in files}
    assert not any(bad.values()), {k: v for k, v in bad.items() if v}
    mods = sorted(_module_of(p) for p in files if p.name != "__init__.py")
    code = ("import sys\n" + "".join(f"import {m}\n" for m in mods)
            + "print(sorted(m for m in sys.modules if m.split('.')[0] in "
              "('rclpy', 'rosbags', 'rosidl_runtime_py', 'matplotlib')))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True)
    assert res.stdout.strip() == "[]", res.stdout


def test_the_import_check_sees_a_ros_import(tmp_path):  # negative control
    f = PKG / "core" / "models" / "aircraft.py"  # a real core module's path, other source
    src = tmp_path / "x.py"
    src.write_text("def f():\n    import rclpy\n    from ...replay import pipeline\n")
    bad = core_imports_outside_text(src.read_text(), f)
    assert bad == {"rclpy", "...replay"}


def _module_of(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _is_module(dotted: str) -> bool:
    p = ROOT.joinpath(*dotted.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _type_checking_only(tree: ast.Module) -> set[int]:
    """ids of the import nodes inside ``if TYPE_CHECKING:`` (never executed)."""
    out: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
            out.update(id(n) for n in ast.walk(node))
    return out


def _imports(path: Path, module: str, inside_functions: bool = False) -> set[str]:
    """The package modules ``path`` imports at its top level (with ``inside_functions``:
    anywhere, a function-local import too; never those under ``if TYPE_CHECKING:``)."""
    tree = ast.parse(path.read_text())
    pkg = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out: set[str] = set()
    skip = _type_checking_only(tree)
    nodes = ast.walk(tree) if inside_functions else tree.body
    for node in nodes:
        if id(node) in skip:
            continue
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.startswith("flight_state_estimator"):
                subs = {f"{target}.{a.name}" for a in node.names}
                mods = {m for m in subs if _is_module(m)}
                out.update(mods)  # "from pkg import mod": needs mod, not pkg's __init__
                if mods != subs:
                    out.add(target)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("flight_state_estimator"))
    return out


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of the import graph, or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return [*stack[stack.index(m):], m]
            if m in graph and state.get(m, 0) == 0:
                found = visit(m)
                if found:
                    return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if state.get(n, 0) == 0:
            found = visit(n)
            if found:
                return found
    return None


def test_no_import_circle():
    files = {_module_of(p): p for p in PKG.rglob("*.py")}
    graph = {m: {t for t in _imports(p, m) if t in files and t != m} for m, p in files.items()}
    assert find_cycle(graph) is None, find_cycle(graph)


def test_no_circle_held_by_a_function_local_import_in_the_core():
    """The core's drivers (relinearize, background_relinearize) sit above the estimator:
    no module of the core imports, even inside a function, one that imports it back."""
    files = {_module_of(p): p for p in (PKG / "core").rglob("*.py")}
    graph = {m: {t for t in _imports(p, m, inside_functions=True) if t in files and t != m}
             for m, p in files.items()}
    assert find_cycle(graph) is None, find_cycle(graph)


def test_function_local_imports_are_seen(tmp_path):  # negative control
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from flight_state_estimator.core import estimator\n")
    mod = "flight_state_estimator.core.m"
    assert _imports(f, mod) == set()
    assert _imports(f, mod, inside_functions=True) == {"flight_state_estimator.core.estimator"}
    f.write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                 "    from flight_state_estimator.core import estimator\n")
    assert _imports(f, mod, inside_functions=True) == set()


def test_the_cycle_finder_finds_a_cycle():  # negative control
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None
