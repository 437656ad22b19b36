"""MAP.yaml: which column of the export is which input channel, in which unit and axes.

Loaded and validated into an :class:`ImportMap`; every mistake raises
:class:`ImporterError` with one line (unknown keys get a did-you-mean). The format
is documented in docs/guide/import.md; in short::

    time: {column: T, unit: s, t0: 1700000000.0}   # stamp = t0 + T (t0: UNIX s of T = 0)
    frame: frd                                     # body axes of the IMU columns: frd or flu
    imu: {ax: {column: AXCG, unit: m/s^2}, ..., r: {column: RRGZ, unit: deg/s}}
    air_data: {V: ..., alpha: ..., beta: ...}
    altitude: {h: {column: HQNH, unit: ft}}
    attitude: {phi: ..., theta: ..., psi: ...}
    columns: [T, AX, ...]   # only for a .mat holding one 2-D matrix: its column names
    matrix: DATA            # only when that .mat holds several matrices: which one
    skip_rows: 1            # only for a CSV: lines under the header that are not data (units)

A channel is ``{column, unit, sign: +-1, scale, offset}``; its SI value is
``sign * unit_factor * (scale * raw + offset)`` (offset in the column's unit).
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field
from decimal import Decimal
from pathlib import Path
from typing import Any

import numpy as np


class ImporterError(ValueError):
    """The export or its map cannot be imported; the message is one line."""


DEFAULT_T0 = 1700000000.0
"""UNIX time (s) of T = 0 when the map gives no ``time.t0``."""

STANDARD_GRAVITY = 9.80665
"""m/s^2 per ``g``."""

FT = 0.3048
"""m per ft."""

UNITS: dict[str, dict[str, float]] = {
    "acceleration": {"m/s^2": 1.0, "ft/s^2": FT, "g": STANDARD_GRAVITY},
    "rate": {"rad/s": 1.0, "deg/s": math.pi / 180.0},
    "speed": {"m/s": 1.0, "knots": 1852.0 / 3600.0, "kt": 1852.0 / 3600.0, "ft/s": FT,
              "km/h": 1.0 / 3.6},
    "angle": {"rad": 1.0, "deg": math.pi / 180.0},
    "length": {"m": 1.0, "ft": FT},
}
"""Quantity -> unit name -> factor to SI (m/s^2, rad/s, m/s, rad, m)."""

TIME_UNITS: dict[str, int] = {"s": 1_000_000_000, "ms": 1_000_000}
"""Time unit -> ns per unit."""

CHANNELS: dict[str, dict[str, str]] = {
    "imu": {"ax": "acceleration", "ay": "acceleration", "az": "acceleration",
            "p": "rate", "q": "rate", "r": "rate"},
    "air_data": {"V": "speed", "alpha": "angle", "beta": "angle"},
    "altitude": {"h": "length"},
    "attitude": {"phi": "angle", "theta": "angle", "psi": "angle"},
}
"""Topic kind -> channel -> quantity, in message order."""

REQUIRED: dict[str, tuple[str, ...]] = {
    "imu": ("ax", "ay", "az", "p", "q", "r"),
    "air_data": (),
    "altitude": ("h",),
    "attitude": ("phi", "theta"),
}
"""Channels a topic cannot do without (air_data: any subset; psi missing: 0)."""

FRAMES = ("frd", "flu")
TOP_KEYS = ("time", "frame", "columns", "matrix", "skip_rows", *CHANNELS)
TIME_KEYS = ("column", "unit", "t0")
CHANNEL_KEYS = ("column", "unit", "sign", "scale", "offset")


@dataclass(frozen=True)
class Channel:
    """One mapped channel: its column and how its raw values become SI."""

    column: str
    unit: str
    factor: float
    """SI per unit (UNITS)."""
    sign: float = 1.0
    scale: float = 1.0
    offset: float = 0.0
    """Added to scale * raw, in the column's unit."""

    def to_si(self, raw: np.ndarray) -> np.ndarray:
        """SI values of raw column values: sign * factor * (scale * raw + offset)."""
        x = np.asarray(raw, dtype=float)
        if self.scale != 1.0:
            x = self.scale * x
        if self.offset != 0.0:
            x = x + self.offset
        x = self.factor * x
        return -x if self.sign < 0 else x


@dataclass(frozen=True)
class TimeSpec:
    """The time column: stamp_ns = t0_ns + round(raw * ns_per_unit)."""

    column: str
    unit: str
    ns_per_unit: int
    t0: float
    """UNIX s of T = 0."""
    t0_ns: int


@dataclass(frozen=True)
class ImportMap:
    """A validated MAP.yaml."""

    time: TimeSpec
    frame: str
    """Body axes of the export's IMU columns: ``frd`` or ``flu``."""
    topics: dict[str, dict[str, Channel]]
    """Kind -> mapped channel name -> Channel; a kind absent here is not written."""
    columns: tuple[str | None, ...] | None = None
    """Names of a .mat matrix's columns (None entries: unused)."""
    matrix: str | None = None
    """Variable name of that matrix in the .mat, if it holds several."""
    source: str = field(default="map")
    skip_rows: int = 0
    """CSV only: lines right under the header that are not data (a units row)."""

    def column_names(self) -> list[str]:
        """Every column the map reads, time first, without repeats."""
        names = [self.time.column]
        names += [ch.column for chans in self.topics.values() for ch in chans.values()]
        return list(dict.fromkeys(names))


def t0_to_ns(t0: float) -> int:
    """UNIX time (s) -> ns, rounded via the decimal representation (as the simulator)."""
    return int((Decimal(repr(float(t0))) * 1_000_000_000).to_integral_value())


def did_you_mean(name: str, known: list[str] | tuple[str, ...]) -> str:
    """`` (did you mean 'x'?)`` for the closest known name, or ''."""
    close = difflib.get_close_matches(str(name), [str(k) for k in known], n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _check_keys(d: dict[str, Any], known: tuple[str, ...], where: str) -> None:
    for key in d:
        if key not in known:
            raise ImporterError(
                f"unknown key {where + str(key)!r}{did_you_mean(key, known)}; "
                f"known: {', '.join(known)}"
            )


def _mapping(value: Any, where: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ImporterError(f"{where} must be a mapping of keys to values, not {value!r}")
    return value


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ImporterError(f"{where} must be a finite number, not {value!r}")
    return float(value)


def _column(value: Any, where: str) -> str:
    if isinstance(value, bool) or not isinstance(value, str | int) or str(value).strip() == "":
        raise ImporterError(f"{where}.column must be a column name, not {value!r}")
    return str(value).strip()


def _unit(value: Any, known: dict[str, Any], where: str) -> str:
    if value is None:
        raise ImporterError(f"{where}.unit is missing (one of: {', '.join(known)})")
    if not isinstance(value, str) or value.strip() not in known:
        raise ImporterError(
            f"unknown unit {value!r} for {where}{did_you_mean(str(value), list(known))}; "
            f"known: {', '.join(known)}"
        )
    return value.strip()


def _channel(value: Any, quantity: str, where: str) -> Channel:
    d = _mapping(value, where)
    _check_keys(d, CHANNEL_KEYS, f"{where}.")
    if "column" not in d:
        raise ImporterError(f"{where}.column is missing")
    units = UNITS[quantity]
    unit = _unit(d.get("unit"), units, where)
    sign = _number(d.get("sign", 1), f"{where}.sign")
    if sign not in (1.0, -1.0):
        raise ImporterError(f"{where}.sign must be 1 or -1, not {d['sign']!r}")
    scale = _number(d.get("scale", 1.0), f"{where}.scale")
    if scale == 0.0:
        raise ImporterError(f"{where}.scale must not be 0")
    offset = _number(d.get("offset", 0.0), f"{where}.offset")
    return Channel(_column(d["column"], where), unit, units[unit], sign, scale, offset)


def _time(value: Any) -> TimeSpec:
    d = _mapping(value, "time")
    _check_keys(d, TIME_KEYS, "time.")
    if "column" not in d:
        raise ImporterError("time.column is missing")
    unit = _unit(d.get("unit"), TIME_UNITS, "time")
    t0 = _number(d.get("t0", DEFAULT_T0), "time.t0")
    if t0 < 0.0 or t0 >= 2.0**31:
        raise ImporterError(f"time.t0 must be UNIX seconds in [0, 2^31), not {t0!r}")
    return TimeSpec(_column(d["column"], "time"), unit, TIME_UNITS[unit], t0, t0_to_ns(t0))


def _topic(kind: str, value: Any) -> dict[str, Channel]:
    d = _mapping(value, kind)
    known = tuple(CHANNELS[kind])
    _check_keys(d, known, f"{kind}.")
    missing = [c for c in REQUIRED[kind] if c not in d]
    if missing:
        raise ImporterError(
            f"{kind} misses {', '.join(missing)} (it needs {', '.join(REQUIRED[kind])})"
        )
    if not d:
        raise ImporterError(f"{kind} maps no channel (give some of {', '.join(known)})")
    return {c: _channel(d[c], CHANNELS[kind][c], f"{kind}.{c}") for c in known if c in d}


def parse_map(raw: Any, source: str = "map") -> ImportMap:
    """An ImportMap from the loaded YAML content; ImporterError on any mistake."""
    d = _mapping(raw, "the map")
    _check_keys(d, TOP_KEYS, "")
    if "time" not in d:
        raise ImporterError("the map has no time: {column: ..., unit: s|ms}")
    frame = d.get("frame", "frd")
    if frame not in FRAMES:
        raise ImporterError(
            f"unknown frame {frame!r}{did_you_mean(str(frame), FRAMES)}; known: frd, flu"
        )
    topics = {kind: _topic(kind, d[kind]) for kind in CHANNELS if d.get(kind) is not None}
    if "imu" not in topics:
        raise ImporterError("the map has no imu: section (the estimator needs the IMU)")
    columns = d.get("columns")
    if columns is not None:
        if not isinstance(columns, list) or not columns:
            raise ImporterError("columns must be a list of column names (null: unused)")
        columns = tuple(None if c is None else _column(c, "columns[]") for c in columns)
        named = [c for c in columns if c is not None]
        if len(set(named)) != len(named):
            dup = next(c for c in named if named.count(c) > 1)
            raise ImporterError(f"columns names {dup!r} twice")
    matrix = d.get("matrix")
    if matrix is not None and (not isinstance(matrix, str) or not matrix):
        raise ImporterError(f"matrix must be a variable name, not {matrix!r}")
    skip_rows = d.get("skip_rows", 0)
    if isinstance(skip_rows, bool) or not isinstance(skip_rows, int) or skip_rows < 0:
        raise ImporterError(f"skip_rows must be a whole number >= 0 (lines under the CSV's "
                            f"header that are not data), not {skip_rows!r}")
    return ImportMap(_time(d["time"]), frame, topics, columns, matrix, source,
                     skip_rows=skip_rows)


def load_map(path: str | Path) -> ImportMap:
    """Read and validate MAP.yaml; ImporterError (one line) when it is missing or wrong."""
    import yaml

    p = Path(path)
    if not p.is_file():
        raise ImporterError(f"map not found: {p}" if not p.exists() else f"map is not a file: {p}")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ImporterError(f"cannot read map {p}: {err}") from None
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        problem = getattr(err, "problem", None) or type(err).__name__
        raise ImporterError(f"map {p} is not valid YAML{where}: {problem}") from None
    if raw is None:
        raise ImporterError(f"map {p} is empty")
    try:
        return parse_map(raw, str(p))
    except ImporterError as err:
        raise ImporterError(f"map {p}: {err}") from None
