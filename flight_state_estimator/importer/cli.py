"""``flight-state-estimator import FILE --map MAP.yaml --out BAG``.

Reads a flight-test export (CSV or MATLAB .mat), converts it with the map and writes
a bag folder on the four input topics; prints one summary line (rows, duration,
messages per topic, skipped rows). Bad input: one line on stderr, exit 2; a failure
to write: exit 1. Never a traceback.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from ..ros import bagio
from .convert import Converted, convert_table, topic_data
from .mapping import ImporterError, load_map
from .readers import read_table

PROG = "flight-state-estimator import"
DESCRIPTION = "flight-test CSV or .mat export -> bag on the input topics"
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``flight-state-estimator import``."""
    parser.add_argument("file", metavar="FILE", help="the export: CSV with a header row, or .mat")
    parser.add_argument("--map", required=True, metavar="MAP.yaml",
                        help="column-to-channel map: units, axes (docs/guide/import.md)")
    parser.add_argument("--out", required=True, metavar="BAG", help="bag folder to write")
    parser.add_argument("--storage", choices=("sqlite3", "mcap"), default="sqlite3",
                        help="bag storage (default sqlite3)")
    parser.add_argument("--force", action="store_true", help="replace an existing bag folder")
    parser.add_argument("--quiet", action="store_true", help="print nothing on success")


def check_out(out: Path, force: bool) -> None:
    """ImporterError unless ``out`` may be written (absent, or replaceable with --force)."""
    problem = bagio.bag_out_problem(out, force)
    if problem is not None:
        raise ImporterError(problem)


def write_converted(conv: Converted, out: str | Path, storage: str = "sqlite3",
                    force: bool = False) -> dict[str, int]:
    """Write the bag folder ``out`` (via a temporary folder beside it); message counts."""
    out = Path(out)
    check_out(out, force)
    out.parent.mkdir(parents=True, exist_ok=True)
    topics = topic_data(conv)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        bag = tmp / out.name
        counts = bagio.write_bag(bag, topics, storage=storage)
        if out.exists():
            shutil.rmtree(out)
        bag.rename(out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return counts


def import_file(file: str | Path, map_path: str | Path, out: str | Path,
                storage: str = "sqlite3", force: bool = False) -> tuple[Converted, dict[str, int]]:
    """Import ``file`` with the map into the bag ``out``; (converted data, counts)."""
    m = load_map(map_path)
    check_out(Path(out), force)  # before the (possibly long) read
    table = read_table(file, m.column_names(), m.columns, m.matrix, m.skip_rows)
    conv = convert_table(table, m)
    return conv, write_converted(conv, out, storage, force)


def summary_line(file: str | Path, out: str | Path, storage: str, conv: Converted,
                 counts: dict[str, int], seconds: float) -> str:
    """One line: rows, duration, messages per topic, skipped rows, NaN air-data channels."""
    st = conv.stamps_ns
    dur = (int(st[-1]) - int(st[0])) * 1e-9
    topics = ", ".join(f"{t} {counts.get(t, 0)}" for t in bagio.BAG_TOPICS.values())
    skipped = ", ".join(f"{bagio.BAG_TOPICS[k]} {n}" for k, n in conv.skipped.items() if n)
    nan = ", ".join(f"{c} {n}" for c, n in conv.nan_air.items() if n)
    return (f"imported {Path(file).name}: {st.size} rows, {dur:.2f} s -> {out} ({storage}): "
            f"messages {topics}; skipped rows: {skipped or 'none'}"
            + (f"; air_data NaN (not measured): {nan}" if nan else "")
            + f"; {seconds:.2f} s")


def run(args: argparse.Namespace) -> int:
    """Run the import from parsed options: 0 on success, 2 on bad input, 1 on failure."""
    started = time.perf_counter()
    try:
        conv, counts = import_file(args.file, args.map, args.out, args.storage, args.force)
    except ImporterError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    except (OSError, bagio.BagError) as err:
        text = " ".join(str(err).split()) or type(err).__name__
        print(f"{PROG}: error: {text}", file=sys.stderr)
        return 1
    except Exception as err:  # a bug: still one line, never a traceback
        text = " ".join(str(err).split())
        print(f"{PROG}: error: unexpected {type(err).__name__}: {text}", file=sys.stderr)
        return 1
    for w in conv.warnings:
        print(f"{PROG}: warning: {w}", file=sys.stderr)
    if not args.quiet:
        print(summary_line(args.file, args.out, args.storage, conv, counts,
                           time.perf_counter() - started))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m flight_state_estimator.importer.cli FILE --map MAP --out BAG``."""
    parser = argparse.ArgumentParser(prog=PROG, description=DESCRIPTION)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
