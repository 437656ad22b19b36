"""``flight-state-estimator simulate --out BAG [...]``: the simulator's command line.

:func:`add_arguments` (every option, checked as it is parsed), :func:`config_from_args`
(the :class:`~.sensors.SimConfig` of the options, reading an --errors file with
:func:`load_errors_file`), :func:`run` (simulate, write, print a summary) and
:func:`main` (``python -m flight_state_estimator.sim.cli``).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..core.frames import wrap_angle
from ..core.names import ERROR_NAMES
from ..ros import bagio
from ..text import one_line
from .flight import COMPACT_DURATION, DEFAULT_DURATION, DEG, G0, SimError
from .output import summarize_truth, write_simulation
from .sensors import (
    DEFAULT_INTERNAL_RATE,
    DEFAULT_RATES,
    DEFAULT_SEED,
    DEFAULT_T0,
    DELAY_KINDS,
    MAX_AIR_DATA_POSITION,
    NOISE_NAMES,
    NOISE_SIGMA,
    SimConfig,
    default_disturbance,
    delay_ok,
    reject_unknown,
    simulate_flight,
)


def _three_floats(text: str, expected: str, limit: float = math.inf) -> tuple[float, float, float]:
    """"A,B,C" as three finite floats, each within limit, or an argparse error."""
    try:
        parts = tuple(float(s) for s in text.split(","))
    except ValueError:
        parts = ()
    if len(parts) != 3 or not all(math.isfinite(p) and abs(p) <= limit for p in parts):
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
    return parts  # type: ignore[return-value]


def _parse_wind(text: str) -> tuple[float, float, float]:
    return _three_floats(text, "N,E,D in m/s")


def _parse_position(text: str) -> tuple[float, float, float]:
    return _three_floats(text, f"X,Y,Z in m (body FLU, each within {MAX_AIR_DATA_POSITION:g})",
                         MAX_AIR_DATA_POSITION)


def _parse_delay(text: str) -> tuple[str, float]:
    topic, sep, value = text.rpartition(":")
    try:
        if not sep:
            raise ValueError
        kind, d = bagio.resolve_kind(topic), float(value)
    except ValueError as err:
        msg = str(err) if "unknown input topic" in str(err) else f"expected TOPIC:SECONDS: {text!r}"
        raise argparse.ArgumentTypeError(msg) from None
    if not delay_ok(kind, d):
        raise argparse.ArgumentTypeError(
            f"delay {text!r}: need one of {', '.join(DELAY_KINDS)} and 0 <= SECONDS <= 1")
    return kind, d


def _parse_dropout(text: str) -> tuple[str, float, float]:
    name, sep, rest = text.rpartition(":")
    topic, sep2, a = name.rpartition(":")
    try:
        if not sep or not sep2:
            raise ValueError
        t_a, t_b = float(a), float(rest)
        kind = bagio.resolve_kind(topic)
    except ValueError as err:
        msg = str(err) if "unknown input topic" in str(err) else f"expected TOPIC:T0:T1: {text!r}"
        raise argparse.ArgumentTypeError(msg) from None
    if not (t_a < t_b):
        raise argparse.ArgumentTypeError(f"dropout {text!r}: need T0 < T1")
    return kind, t_a, t_b


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def _nonnegative(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0.0):
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def _fraction(text: str) -> float:
    v = _nonnegative(text)
    if v > 1.0:
        raise argparse.ArgumentTypeError(f"expected a fraction in [0, 1], got {text!r}")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``flight-state-estimator simulate``."""
    parser.add_argument("--out", required=True, metavar="BAG", help="bag folder to write")
    parser.add_argument("--force", action="store_true", help="replace an existing bag folder")
    parser.add_argument(
        "--seed",
        type=int,
        default=DEFAULT_SEED,
        help=f"random seed of errors and noise (default {DEFAULT_SEED})",
    )
    parser.add_argument(
        "--duration",
        type=_positive,
        default=DEFAULT_DURATION,
        metavar="S",
        help=f"flight length in s (default {DEFAULT_DURATION:g}; the maneuver "
        f"program is compressed down to {COMPACT_DURATION:.1f} s, then cut)",
    )
    parser.add_argument(
        "--t0",
        type=_nonnegative,
        default=DEFAULT_T0,
        metavar="EPOCH",
        help=f"stamp of the first sample, UNIX s (default {DEFAULT_T0:.1f})",
    )
    for kind, flag in (
        ("imu", "--imu-rate"),
        ("air_data", "--air-data-rate"),
        ("attitude", "--attitude-rate"),
        ("altitude", "--altitude-rate"),
    ):
        parser.add_argument(
            flag,
            type=_positive,
            default=DEFAULT_RATES[kind],
            metavar="HZ",
            dest=f"rate_{kind}",
            help=f"{bagio.INPUT_TOPICS[kind]} rate (default {DEFAULT_RATES[kind]:g})",
        )
    parser.add_argument(
        "--errors",
        metavar="YAML",
        help="instrument errors given exactly ({bias_ax: 0.1, ...}; unlisted = 0; "
        "optional 'noise:' section of sigmas); default: random with --seed",
    )
    parser.add_argument(
        "--noise-scale",
        type=_nonnegative,
        default=1.0,
        metavar="K",
        help="multiply every noise sigma by K (0 = noise free)",
    )
    parser.add_argument(
        "--dropout",
        type=_parse_dropout,
        action="append",
        default=[],
        metavar="TOPIC:T0:T1",
        help="no messages of TOPIC in [T0, T1) s from the start (repeatable)",
    )
    parser.add_argument(
        "--outliers",
        type=_fraction,
        default=0.0,
        metavar="RATE",
        help="fraction of air_data / altitude samples with a gross error",
    )
    parser.add_argument(
        "--wind",
        type=_parse_wind,
        default=(0.0, 0.0, 0.0),
        metavar="N,E,D",
        help="constant wind (m/s, NED) unknown to the model",
    )
    parser.add_argument(
        "--altitude-scale",
        type=float,
        default=0.0,
        metavar="K",
        help="the altitude sensor's changes are (1 + K) times the true height changes "
        "(pressure altitude on a non-standard day; |K| <= 0.5)",
    )
    parser.add_argument(
        "--latitude",
        type=float,
        default=math.nan,
        metavar="DEG",
        help="the Earth rotates: the IMU measures the Earth rate and the Coriolis "
        "acceleration at this geodetic latitude (the estimator's latitude parameter; "
        "default: a flat, non-rotating Earth)",
    )
    parser.add_argument(
        "--isa-deviation",
        type=float,
        default=0.0,
        metavar="DT",
        help="the air is the standard atmosphere's temperature + DT (K): the altitude "
        "sensor reads pressure altitude (|DT| <= 60)",
    )
    parser.add_argument(
        "--delay",
        type=_parse_delay,
        action="append",
        default=[],
        metavar="TOPIC:SECONDS",
        help="the sensor's samples are this late (they measure t - SECONDS); repeatable; "
        "the estimator's delay.* parameters",
    )
    parser.add_argument(
        "--air-data-position",
        type=_parse_position,
        default=(0.0, 0.0, 0.0),
        metavar="X,Y,Z",
        help="air-data sensor position relative to the IMU (m, body FLU); the estimator's "
        "air_data_position.* parameters",
    )
    parser.add_argument(
        "--disturbance",
        type=_nonnegative,
        default=0.0,
        metavar="K",
        help="unmodelled disturbance: white noise on the state derivatives at K times the "
        "estimator's default process_noise.* densities, not seen by the IMU (default 0)",
    )
    parser.add_argument(
        "--disturbance-open-loop",
        action="store_true",
        help="the autopilot does not correct the disturbance: the IMU's inputs are those "
        "of the undisturbed flight (default: closed loop)",
    )
    parser.add_argument(
        "--heading",
        type=float,
        default=0.0,
        metavar="DEG",
        help="initial heading psi (deg from north)",
    )
    parser.add_argument(
        "--gravity",
        type=_positive,
        default=G0,
        metavar="G",
        help=f"gravity used by the simulation (default {G0})",
    )
    parser.add_argument(
        "--internal-rate",
        type=_positive,
        default=DEFAULT_INTERNAL_RATE,
        metavar="HZ",
        help="RK4 integration rate (rounded up to a multiple of "
        f"the IMU rate; default {DEFAULT_INTERNAL_RATE:g})",
    )
    parser.add_argument(
        "--storage",
        choices=("sqlite3", "mcap"),
        default="sqlite3",
        help="bag storage (default sqlite3)",
    )
    parser.add_argument("--quiet", action="store_true", help="no summary")


def config_from_args(args: argparse.Namespace) -> SimConfig:
    """SimConfig of parsed command-line options (reads the --errors file)."""
    errors: dict[str, float] | None = None
    noise = dict(NOISE_SIGMA)
    if args.errors:
        errors, noise_over = load_errors_file(args.errors)
        noise.update(noise_over)
    noise = {k: v * args.noise_scale for k, v in noise.items()}
    return SimConfig(
        duration=float(args.duration),
        seed=int(args.seed),
        t0=float(args.t0),
        rates={k: float(getattr(args, f"rate_{k}")) for k in bagio.INPUT_TOPICS},
        errors=errors,
        noise=noise,
        dropouts=list(args.dropout),
        outlier_rate=float(args.outliers),
        wind=tuple(args.wind),
        air_data_position=tuple(args.air_data_position),
        delays=dict(args.delay),
        altitude_scale=float(args.altitude_scale),
        isa_deviation=float(args.isa_deviation),
        latitude=float(args.latitude),
        gravity=float(args.gravity),
        internal_rate=float(args.internal_rate),
        psi0=float(wrap_angle(args.heading * DEG)),
        disturbance=default_disturbance(float(args.disturbance)),
        disturbance_feedback=not args.disturbance_open_loop,
    )


def _finite_float(v: Any, name: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise SimError(f"{name} must be a finite number, got {v!r}")
    return float(v)


def load_errors_file(path: str | Path) -> tuple[dict[str, float], dict[str, float]]:
    """Read an errors YAML: ``{bias_ax: 0.1, ..., noise: {ax: 0.02, ...}}``.

    Returns (errors, noise overrides). Error names not listed are 0. Unknown
    names, non-numbers and unreadable files raise SimError.
    """
    import yaml

    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except OSError as err:
        raise SimError(f"cannot read errors file {p}: {err.strerror or err}") from None
    except yaml.YAMLError as err:
        raise SimError(f"errors file {p} is not valid YAML: {one_line(err)}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise SimError(f"errors file {p} must be a mapping of error names to values")
    noise_in = data.pop("noise", None) or {}
    if not isinstance(noise_in, dict):
        raise SimError(f"errors file {p}: 'noise' must be a mapping of channel names to sigmas")
    reject_unknown([str(k) for k in data], ERROR_NAMES, f"instrument error in {p}:")
    reject_unknown([str(k) for k in noise_in], NOISE_NAMES, f"noise channel in {p}:")
    errors = {k: 0.0 for k in ERROR_NAMES}
    for k, v in data.items():
        errors[str(k)] = _finite_float(v, f"{p}: {k}")
    noise = {str(k): _finite_float(v, f"{p}: noise.{k}") for k, v in noise_in.items()}
    for k, v in noise.items():
        if v < 0.0:
            raise SimError(f"{p}: noise.{k} must be >= 0, got {v}")
    return errors, noise


def format_summary(summary: dict[str, Any]) -> str:
    """Short human-readable summary of summarize_truth()."""
    lines = []
    for k, v in summary.items():
        lines.append(
            f"  {k:20s} {v[0]:9.3f} .. {v[1]:9.3f}"
            if isinstance(v, list)
            else f"  {k:20s} {v:9.3f}"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run ``simulate`` from parsed options; 0 on success, 2 on bad input, 1 on failure."""
    started = time.perf_counter()
    try:
        cfg = config_from_args(args)
        result = simulate_flight(cfg)
        counts = write_simulation(result, args.out, storage=args.storage, force=args.force)
    except SimError as err:
        print(f"flight-state-estimator simulate: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"flight-state-estimator simulate: error: {err}", file=sys.stderr)
        return 1
    if not args.quiet:
        summary = summarize_truth(result)
        print(f"wrote {args.out} ({args.storage}) in {time.perf_counter() - started:.1f} s:")
        for topic, n in counts.items():
            print(f"  {topic:20s} {n:9d} messages")
        print(f"truth: {Path(args.out) / bagio.TRUTH_JSON}, {Path(args.out) / bagio.TRUTH_CSV}")
        print("flight (true values):")
        print(format_summary(summary))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m flight_state_estimator.sim.cli --out BAG [...]``."""
    parser = argparse.ArgumentParser(
        prog="flight-state-estimator simulate",
        description="Simulate a maneuvering flight with known instrument errors and write it "
        "as a rosbag2 on the estimator's input topics, with truth.json and truth.csv inside.",
    )
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
