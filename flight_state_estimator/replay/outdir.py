"""The replay's output folder DIR: its files, the checks before a replay, the atomic commit.

Everything is written into a temporary folder beside DIR (:func:`make_tmp`) that is
renamed to DIR at the end (:func:`commit`), so DIR holds all files or none; an
existing DIR is replaced only with --force and only if it is a previous replay's
output (:func:`check_out_dir`).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .errors import ReplayError

CSV_NAME = "estimates.csv"
SUMMARY_NAME = "summary.json"
REPORT_NAME = "report.html"
BAG_NAME = "estimates"
"""Output bag folder inside DIR (mcap storage: ``estimates/estimates.mcap``)."""

_OUR_FILES = (SUMMARY_NAME, CSV_NAME, REPORT_NAME)


def check_out_dir(out: Path, bag: Path, force: bool) -> None:
    """ReplayError unless ``out`` may be written: not the bag or around it, and new, or
    (with ``force``) a previous replay output."""
    bag_r, out_r = bag.resolve(), out.resolve()
    if out_r == bag_r or out_r in bag_r.parents:
        raise ReplayError(f"--out {out} would contain the bag {bag}; choose another directory")
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise ReplayError(f"--out {out} exists and is not a directory")
    if out.exists():
        if not force:
            raise ReplayError(f"output directory {out} exists (use --force to replace it)")
        entries = list(out.iterdir())
        if entries and not any((out / f).is_file() for f in _OUR_FILES):
            raise ReplayError(
                f"output directory {out} exists and does not look like a replay output "
                f"(no {SUMMARY_NAME}); not replacing it even with --force"
            )


def make_tmp(out: Path) -> Path:
    """A new empty folder beside ``out`` (the usual mode) to write the outputs into."""
    parent = out.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=parent))
        umask = os.umask(0o022)
        os.umask(umask)
        tmp.chmod(0o777 & ~umask)  # mkdtemp makes it private; DIR gets the usual mode
        return tmp
    except OSError as err:
        reason = err.strerror or err
        raise ReplayError(f"cannot create output directory in {parent}: {reason}") from None


def commit(tmp: Path, out: Path) -> None:
    """Rename tmp to out, replacing an existing out (checked by check_out_dir)."""
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".old", dir=out.parent))
        os.rename(out, old / "x")
    try:
        os.rename(tmp, out)
    except OSError:
        if old is not None:
            os.rename(old / "x", out)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_json(path: Path, data: Mapping[str, Any]) -> None:
    """summary.json: indented, strict JSON (no NaN)."""
    path.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n", encoding="utf-8")
