"""What a replay reads: the bag's input topics (with remapping) and the truth file.

:func:`parse_remaps` reads ``FROM:=TO`` rules as ROS remapping does; :func:`plan_topics`
picks each input kind's topic in the bag and checks it; :func:`load_truth` and
:func:`find_truth` read the simulator's truth.json.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from ..core.names import ERROR_NAMES, INPUT_KINDS
from ..ros import bagio
from ..ros.convert import DEFAULT_TOPICS, INPUT_TYPES
from ..text import one_line
from .bagwriter import OUTPUT_TOPICS
from .errors import ReplayError

REQUIRED_KINDS = INPUT_KINDS
"""The estimator starts from the first air data, attitude and altitude samples."""


# ---------------------------------------------------------------------------
# Topics and remapping
# ---------------------------------------------------------------------------


def bag_error_text(err: Exception) -> str:
    """A bag error's one-line text, with a hint when the bag cannot be opened or read."""
    text = one_line(err)
    if text.startswith(("cannot open bag", "cannot read bag")):
        text += " (truncated or corrupt bag?)"
    return text


def _norm(name: str) -> str:
    return bagio.normalize_topic(name)


def parse_remaps(
    rules: Iterable[str] | Mapping[str, str] | None,
) -> tuple[dict[str, str], dict[str, str]]:
    """``FROM:=TO`` rules -> ({input kind: bag topic}, {output topic: bag topic}).

    As ROS remapping does, ``imu/data:=/my/imu`` makes the estimator's
    ``imu/data`` read ``/my/imu``. The reversed form ``/my/imu:=imu/data`` is
    accepted too when only one side is one of the estimator's topics. Names are
    compared in absolute form (``imu/data`` == ``/imu/data``). Output topics
    (``state``, ``imu/corrected``, ``instrument_errors``) rename the topics of
    the output bag.
    """
    inputs = {_norm(v): k for k, v in DEFAULT_TOPICS.items()}
    outputs = {_norm(t): t for t in OUTPUT_TOPICS}
    kinds: dict[str, str] = {}
    outs: dict[str, str] = {}
    if rules is None:
        return kinds, outs
    pairs = rules.items() if isinstance(rules, Mapping) else (_split_rule(r) for r in rules)
    for a, b in pairs:
        na, nb = _norm(a), _norm(b)
        if na in inputs:
            kinds[inputs[na]] = nb
        elif nb in inputs:
            kinds[inputs[nb]] = na
        elif na in outputs:
            outs[outputs[na]] = nb
        elif nb in outputs:
            outs[outputs[nb]] = na
        else:
            names = ", ".join([*DEFAULT_TOPICS.values(), *OUTPUT_TOPICS])
            raise ReplayError(f"--remap {a}:={b}: names none of the estimator's topics ({names})")
    return kinds, outs


def _split_rule(rule: str) -> tuple[str, str]:
    a, sep, b = str(rule).partition(":=")
    if not sep or not a.strip() or not b.strip() or any(c.isspace() for c in a.strip() + b.strip()):
        raise ReplayError(f"--remap {rule!r}: expected FROM:=TO")
    return a.strip(), b.strip()


def plan_topics(info: Mapping[str, Any], kind_topics: Mapping[str, str],
                use_imu_orientation: bool = False) -> dict[str, str]:
    """{input kind: bag topic as recorded} for the bag's topics; ReplayError if unusable.

    ``info`` is :func:`bagio.bag_info`; ``kind_topics`` the remapped topic of each
    kind (absolute). Checks: the bag has messages, the IMU topic and the other
    topics the estimator needs to start, each with a connection of its contract message
    type (connections of another type beside it: :func:`wrong_type_connections`).
    """
    topics: dict[str, dict[str, Any]] = info["topics"]
    if not topics or sum(int(t["count"]) for t in topics.values()) == 0:
        raise ReplayError("bag is empty (no messages)")
    by_norm = {_norm(name): name for name in topics}
    found: dict[str, str] = {}
    missing: list[str] = []
    for kind in REQUIRED_KINDS:
        want = kind_topics.get(kind, _norm(DEFAULT_TOPICS[kind]))
        name = by_norm.get(want)
        if name is None or int(topics[name]["count"]) == 0:
            if kind != "attitude" or not use_imu_orientation:
                missing.append(f"{want} ({INPUT_TYPES[kind]})")
            continue
        types = connection_types(info, name)
        if INPUT_TYPES[kind] not in types:
            typ = ", ".join(sorted(types))
            raise ReplayError(
                f"topic {name} has type {typ}, expected {INPUT_TYPES[kind]} "
                f"(use --remap {DEFAULT_TOPICS[kind]}:=TOPIC to read another topic)"
            )
        found[kind] = name
    if missing:
        listing = ", ".join(f"{n} ({t['type']}, {t['count']})" for n, t in sorted(topics.items()))
        hint = ""
        imu_like = [n for n, t in topics.items() if t["type"] == INPUT_TYPES["imu"]]
        if "imu" not in found and imu_like:
            hint = f"; use --remap imu/data:={imu_like[0]}"
        what = "no IMU messages" if "imu" not in found else "missing input topics"
        raise ReplayError(f"{what}: need {', '.join(missing)}; the bag has {listing}{hint}")
    return found


def connection_types(info: Mapping[str, Any], topic: str) -> dict[str, int]:
    """{message type: messages} of the connections of ``topic`` (bagio.bag_info)."""
    conns = info.get("connections")
    if conns is None:  # a reader without connection details: the topic's
        t = info["topics"][topic]
        return {t["type"]: int(t["count"])}
    out: dict[str, int] = {}
    for c in conns:
        if c["topic"] == topic:
            out[c["type"]] = out.get(c["type"], 0) + int(c["count"])
    return out


def wrong_type_connections(info: Mapping[str, Any],
                           topics: Mapping[str, str]) -> dict[str, dict[str, int]]:
    """{input kind: {message type: messages}} of the connections on the input topics whose
    type is not the contract's: they are not read (counted wrong_type), the others are."""
    out: dict[str, dict[str, int]] = {}
    for kind, name in topics.items():
        other = {t: n for t, n in connection_types(info, name).items()
                 if t != INPUT_TYPES[kind]}
        if other:
            out[kind] = other
    return out


def wrong_type_warning(topic: str, kind: str, other: Mapping[str, int]) -> str:
    """The one-line warning about a topic's connections of another type."""
    what = ", ".join(f"{t} ({n} messages)" for t, n in sorted(other.items()))
    return (f"{topic}: connection(s) of type {what} refused: not the contract's "
            f"{INPUT_TYPES[kind]} (counted wrong_type; the {INPUT_TYPES[kind]} ones are used)")


# ---------------------------------------------------------------------------
# Truth
# ---------------------------------------------------------------------------


def load_truth(path: str | Path) -> dict[str, Any]:
    """A truth.json (the simulator's): returns it with ``errors`` {name: float} checked."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except OSError as err:
        raise ReplayError(f"cannot read truth file {p}: {err.strerror or err}") from None
    except ValueError as err:
        raise ReplayError(f"truth file {p} is not JSON: {one_line(err)}") from None
    if not isinstance(data, dict):
        raise ReplayError(f"truth file {p}: expected a JSON object")
    errors = data.get("errors", data)
    if not isinstance(errors, dict):
        raise ReplayError(f"truth file {p}: 'errors' must be an object")
    clean = {}
    for name in ERROR_NAMES:
        v = errors.get(name)
        if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
            clean[name] = float(v)
    if not clean:
        raise ReplayError(f"truth file {p}: no instrument error values (bias_ax, ...)")
    data = dict(data)
    data["errors"] = clean
    data["_path"] = str(p)
    return data


def find_truth(bag: Path) -> Path | None:
    """truth.json inside the bag folder (the simulator writes it there), else ``BAG.truth.json``."""
    for cand in (bag / bagio.TRUTH_JSON, bag.parent / f"{bag.name}.truth.json"):
        if cand.is_file():
            return cand
    return None
