"""The replay's output folder DIR: its files, the checks before a replay, the atomic commit.

Everything is written into a temporary folder beside DIR (:func:`make_tmp`) that is
renamed to DIR at the end (:func:`commit`), so DIR holds all files or none; an
existing DIR is replaced only with --force and only if it is a previous replay's
output (:func:`check_out_dir`), and then only what a replay writes
(:data:`REPLAY_ENTRIES`) is replaced: anything else in it is kept. One replay writes a
DIR at a time (:func:`out_lock`: a lock file beside it, ``.DIR.lock``); a failed
replay leaves neither its temporary folder nor the lock behind (the command line turns
SIGTERM and SIGHUP into the same clean exit, :func:`terminate_cleanly`).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import shutil
import signal
import tempfile
import threading
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from .errors import ReplayError

CSV_NAME = "estimates.csv"
SUMMARY_NAME = "summary.json"
REPORT_NAME = "report.html"
BAG_NAME = "estimates"
"""Output bag folder inside DIR (mcap storage: ``estimates/estimates.mcap``)."""

_OUR_FILES = (SUMMARY_NAME, CSV_NAME, REPORT_NAME)
REPORT_PLOTS = ("states.png", "errors.png", "innovations.png", "nis.png")
"""The report's plots (report.py)."""
OFFLINE_FILES = ("filter_estimates.csv", "oem_outputs.png", "oem_residuals.png",
                 "oem_autocorr.png")
"""What --method smoother and oem write besides: the filter pass's rows, the fit's plots."""
REPLAY_ENTRIES = frozenset({*_OUR_FILES, BAG_NAME, *REPORT_PLOTS, *OFFLINE_FILES})
"""Everything a replay writes into DIR: what --force replaces (the rest stays)."""
_SIGNALS = tuple(getattr(signal, n) for n in ("SIGTERM", "SIGHUP", "SIGINT")
                 if hasattr(signal, n))


class Terminated(BaseException):
    """SIGTERM or SIGHUP during a replay (raised like KeyboardInterrupt, so that every
    cleanup runs); ``signum``: the signal."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


_received: list[int] = []
"""SIGTERM / SIGHUP received inside terminate_cleanly, not yet raised."""


def raise_if_terminated() -> None:
    """Raise :class:`Terminated` if a SIGTERM or SIGHUP came inside terminate_cleanly: the
    replay calls it between chunks of input and before the commit (so a signal stops it
    within one chunk, and never after a partial commit)."""
    if _received:
        raise Terminated(_received[0])


@contextlib.contextmanager
def terminate_cleanly() -> Iterator[None]:
    """SIGTERM and SIGHUP make :func:`raise_if_terminated` raise :class:`Terminated` inside
    (main thread only; elsewhere nothing changes): the temporary folder, the output bag's
    writer and the lock are cleaned up as after an error. The handler itself only records
    the signal: an exception raised in a handler while C code calls back into Python
    (numba's compiler caching a kernel does) is printed with a traceback and dropped."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        _received.append(signum)

    _received.clear()
    old = {}
    for sig in _SIGNALS:
        if sig == signal.SIGINT:
            continue  # KeyboardInterrupt already
        old[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        _received.clear()


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """SIGTERM, SIGHUP and SIGINT wait until the block is done (the renames of a commit);
    a signal that came meanwhile is delivered after it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def lock_path(out: Path) -> Path:
    """The lock file of output folder ``out`` (beside it)."""
    return out.parent / f".{out.name}.lock"


@contextlib.contextmanager
def out_lock(out: Path) -> Iterator[None]:
    """Hold the lock of ``out`` for the block: ReplayError at once if another replay holds
    it. The lock file (with the holder's pid) is removed at the end; a replay that dies
    releases the lock with its process (flock)."""
    out = Path(out)
    parent = out.parent
    made: list[Path] = []
    try:
        p = parent
        while not p.exists():
            made.append(p)
            p = p.parent
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ReplayError(f"cannot create output directory in {parent}: "
                          f"{err.strerror or err}") from None
    path = lock_path(out)
    fd = -1
    try:
        while True:
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as err:
                raise ReplayError(f"cannot create the lock {path}: {err.strerror or err}"
                                  ) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as err:
                holder = ""
                with contextlib.suppress(OSError, ValueError):
                    holder = f" (pid {int(os.pread(fd, 32, 0).decode().strip())})"
                os.close(fd)
                fd = -1
                if err.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                    raise ReplayError(f"output directory {out} is being written by another "
                                      f"replay{holder}; wait for it or choose another --out"
                                      ) from None
                raise ReplayError(f"cannot lock {path}: {err.strerror or err}") from None
            try:  # the file locked must still be the one at the path (not unlinked)
                same = os.fstat(fd).st_ino == os.stat(path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
            fd = -1
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        if fd >= 0:
            with contextlib.suppress(OSError):
                os.unlink(path)
            os.close(fd)
        for d in made:  # folders made for the lock only, left empty by a failed replay
            with contextlib.suppress(OSError):
                d.rmdir()


def check_out_dir(out: Path, bag: Path, force: bool) -> None:
    """ReplayError unless ``out`` may be written: not the bag or around it, and new, or
    (with ``force``) a previous replay output (its files other than a replay's are kept)."""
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
    """Rename tmp to out. An existing out (checked by check_out_dir) is replaced in what a
    replay writes (REPLAY_ENTRIES); its other entries are moved into the new out. On a
    failure the old out is back in place and nothing else is left."""
    with _signals_held():
        raise_if_terminated()  # a signal whose exception was swallowed: no commit
        if not out.exists():
            os.rename(tmp, out)
            return
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".old", dir=out.parent))
        try:
            os.rename(out, old / "x")
        except OSError:
            old.rmdir()
            raise
        try:
            os.rename(tmp, out)
        except OSError:
            os.rename(old / "x", out)
            old.rmdir()
            raise
        kept: list[str] = []
        for entry in sorted((old / "x").iterdir()):
            if entry.name in REPLAY_ENTRIES:
                continue
            try:
                os.rename(entry, out / entry.name)
            except OSError:
                kept.append(entry.name)
        if kept:  # cannot be on one file system; say where they are rather than lose them
            raise ReplayError(f"the replay is in {out}, but {', '.join(kept)} of the old "
                              f"folder could not be moved into it: they are in {old / 'x'}")
        shutil.rmtree(old, ignore_errors=True)


def write_json(path: Path, data: Mapping[str, Any]) -> None:
    """summary.json: indented, strict JSON (no NaN)."""
    path.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n", encoding="utf-8")
