"""Parameter files and overrides: ROS-form YAML, ``-p name:=value``, the full dict.

- :func:`load_params_file` reads a ROS-form YAML parameter file
  (``{node: {ros__parameters: {...}}}``, ``/**`` wildcard, nested or dotted keys);
- :func:`parse_override` reads ``name:=value`` like ``ros2 run ... -p``;
- :func:`resolve` builds the full validated dict: defaults <- file <- overrides.

Values are checked with the schema (:mod:`.schema`); every error is a
:class:`~.schema.ParameterError` with a one-line message.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from .schema import (
    DEFAULT_NODE_NAME,
    PARAMETERS,
    ROS_BUILTIN_PARAMETERS,
    ROS_BUILTIN_PREFIXES,
    ParameterError,
    _describe,
    defaults,
    validate,
)

# ---------------------------------------------------------------------------
# YAML: ROS-like scalar typing
# ---------------------------------------------------------------------------


class _RosYamlLoader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e-3`` as a float, as ROS does (YAML 1.1 would not)."""


_RosYamlLoader.yaml_implicit_resolvers = {
    k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_RosYamlLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def _yaml_error_text(exc: yaml.YAMLError) -> str:
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc)
    where = f"line {mark.line + 1} column {mark.column + 1}: " if mark is not None else ""
    return f"invalid YAML: {where}{problem}"


def _flatten(tree: Mapping[Any, Any], prefix: str, out: dict[str, Any], source: str) -> None:
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            if not value:
                raise ParameterError(name, "empty mapping, expected a value", source)
            _flatten(value, name + ".", out, source)
        else:
            if name in out:
                raise ParameterError(name, "given twice (nested and dotted form?)", source)
            out[name] = value


def _section_matches(key: Any, node_name: str) -> bool:
    """Does a top-level key of a ROS params file address ``node_name`` (any namespace)?"""
    if not isinstance(key, str):
        return False
    last = key.strip("/").split("/")[-1]
    return last in (node_name, "*", "**")


def load_params_file(path: str | Path, node_name: str = DEFAULT_NODE_NAME) -> dict[str, Any]:
    """Read and validate a ROS-form YAML parameter file; return the parameters it sets.

    Accepted sections: ``node_name``, ``/node_name``, ``/ns/node_name``, ``/**`` (and
    ``/**/node_name``), merged in file order; other nodes' sections are ignored.
    Nested mappings are flattened with '.' (``noise: {ax: 0.1}`` == ``noise.ax: 0.1``).
    ROS built-ins such as ``use_sim_time`` are ignored. Raises ParameterError
    (message starting with the file name) for every problem.
    """
    src = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = getattr(exc, "strerror", None) or str(exc)
        raise ParameterError(None, f"cannot read parameter file ({reason})", src) from None
    try:
        data = yaml.load(text, Loader=_RosYamlLoader)  # a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise ParameterError(None, _yaml_error_text(exc), src) from None
    shape = f"expected {{{node_name}: {{ros__parameters: {{...}}}}}}"
    if data is None:
        raise ParameterError(None, f"file is empty; {shape}", src)
    if not isinstance(data, Mapping):
        raise ParameterError(None, f"{shape}, got a {type(data).__name__} at top level", src)
    sections = [k for k in data if _section_matches(k, node_name)]
    if not sections:
        found = ", ".join(repr(k) for k in data) or "nothing"
        reason = f"no section for node '{node_name}' (found {found}); {shape}"
        raise ParameterError(None, reason, src)
    result: dict[str, Any] = {}
    for key in sections:
        section = data[key]
        if not isinstance(section, Mapping) or "ros__parameters" not in section:
            raise ParameterError(key, f"expected a mapping with key ros__parameters; {shape}", src)
        extra = [k for k in section if k != "ros__parameters"]
        if extra:
            raise ParameterError(key, f"unexpected key {extra[0]!r} beside ros__parameters", src)
        body = section["ros__parameters"]
        if body is None:
            continue
        if not isinstance(body, Mapping):
            raise ParameterError(
                f"{key}.ros__parameters", f"expected a mapping, got {_describe(body)}", src
            )
        flat: dict[str, Any] = {}
        _flatten(body, "", flat, src)
        for name, value in flat.items():
            if name in ROS_BUILTIN_PARAMETERS or name.startswith(ROS_BUILTIN_PREFIXES):
                continue
            try:
                result[name] = validate(name, value)
            except ParameterError as exc:
                raise ParameterError(exc.name, exc.reason, src) from None
    return result


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``name:=value`` (value read as a YAML scalar, like ROS ``-p``).

    For str parameters the raw text is kept when YAML would read another type
    (so ``base_frame:=1`` gives ``"1"``). The value is not validated here.
    """
    if not isinstance(text, str) or ":=" not in text:
        raise ParameterError(repr(text), "malformed override, expected NAME:=VALUE")
    name, raw = text.split(":=", 1)
    name = name.strip()
    if not name or any(c.isspace() for c in name):
        raise ParameterError(repr(text), "malformed override, expected NAME:=VALUE")
    try:
        value = yaml.load(raw, Loader=_RosYamlLoader)  # a SafeLoader subclass
    except yaml.YAMLError as exc:
        reason = f"cannot parse value {raw!r} ({_yaml_error_text(exc)})"
        raise ParameterError(name, reason) from None
    spec = PARAMETERS.get(name)
    if spec is not None and spec.type is str and not isinstance(value, str):
        value = raw.strip()
    return name, value


def resolve(
    params_file: str | Path | None = None,
    overrides: Iterable[str | tuple[str, Any]] | Mapping[str, Any] = (),
    node_name: str = DEFAULT_NODE_NAME,
) -> dict[str, Any]:
    """Full validated parameter dict: defaults <- params file <- overrides.

    ``overrides`` are ``"name:=value"`` strings, ``(name, value)`` pairs or a mapping.
    """
    params = defaults()
    if params_file is not None:
        params.update(load_params_file(params_file, node_name))
    items = overrides.items() if isinstance(overrides, Mapping) else overrides
    for item in items:
        name, value = parse_override(item) if isinstance(item, str) else item
        params[name] = validate(name, value)
    return params
