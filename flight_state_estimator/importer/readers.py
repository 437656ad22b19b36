"""Read the columns of a flight-test export: CSV with a header row, or MATLAB .mat.

:func:`read_table` returns the wanted columns as float64 arrays of one length
(:class:`Table`); every failure is an :class:`ImporterError` with one line naming
the file, the column and the row. CSV: the delimiter (``,``, ``;`` or tab) is taken
from the header row, names are stripped of blanks and quotes, an empty cell is NaN;
``skip_rows`` lines under the header (a units row) are not data.
MATLAB v5/v7 (``scipy.io.loadmat``; v7.3 HDF5 files are not read): variables (or the
fields of structs, as ``field`` or ``struct.field``) that are vectors named like the
columns, or one 2-D matrix (rows = samples) whose column names the map's
``columns:`` gives.
"""

from __future__ import annotations

import csv
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .mapping import ImporterError, did_you_mean

MAT_MAGIC = b"MATLAB 5.0 MAT-file"


@dataclass
class Table:
    """The wanted columns of an export, each (N,) float64."""

    data: dict[str, np.ndarray]
    available: list[str]
    """Every column name the file offers."""
    n_rows: int
    kind: str
    """``csv`` or ``mat``."""


def _missing(name: str, available: list[str], path: Path) -> ImporterError:
    shown = ", ".join(available[:40]) + (", ..." if len(available) > 40 else "")
    return ImporterError(
        f"column {name!r} not in {path.name}{did_you_mean(name, available)}; available: {shown}"
    )


def file_kind(path: Path) -> str:
    """``mat`` for a .mat file (by suffix or MATLAB header), else ``csv``."""
    if path.suffix.lower() == ".mat":
        return "mat"
    with path.open("rb") as f:
        return "mat" if f.read(len(MAT_MAGIC)) == MAT_MAGIC else "csv"


def read_table(path: str | Path, wanted: list[str], columns: tuple[str | None, ...] | None = None,
               matrix: str | None = None, skip_rows: int = 0) -> Table:
    """The ``wanted`` columns of the export at ``path`` (CSV or .mat, see the module)."""
    p = Path(path)
    if not p.exists():
        raise ImporterError(f"file not found: {p}")
    if not p.is_file():
        raise ImporterError(f"not a file: {p}")
    try:
        kind = file_kind(p)
    except OSError as err:
        raise ImporterError(f"cannot read {p}: {err.strerror or err}") from None
    if kind == "mat":
        if skip_rows:
            raise ImporterError("skip_rows: is for a CSV (lines under its header); "
                                f"{p.name} is a MATLAB file")
        return _read_mat(p, wanted, columns, matrix)
    if columns is not None or matrix is not None:
        raise ImporterError("columns:/matrix: are for a .mat matrix; a CSV names its columns "
                            "in its header row")
    return _read_csv(p, wanted, skip_rows)


# ---------------------------------------------------------------------------
# CSV
# ---------------------------------------------------------------------------


def _header(p: Path) -> tuple[list[str], str]:
    try:
        with p.open(encoding="utf-8-sig", newline="") as f:
            line = f.readline()
    except UnicodeDecodeError:
        raise ImporterError(f"{p.name} is not a text (UTF-8) CSV file") from None
    except OSError as err:
        raise ImporterError(f"cannot read {p}: {err.strerror or err}") from None
    if not line.strip():
        raise ImporterError(f"{p.name} is empty or has no header row")
    delim = max((",", ";", "\t"), key=line.count)
    cells = next(csv.reader([line], delimiter=delim))
    names = [n.strip().strip('"').strip("'").strip() for n in cells]
    return names, delim


def _read_csv(p: Path, wanted: list[str], skip_rows: int = 0) -> Table:
    names, delim = _header(p)
    index: dict[str, int] = {}
    for i, n in enumerate(names):
        index.setdefault(n, i)
    for w in wanted:
        if w not in index:
            raise _missing(w, names, p)
        if names.count(w) > 1:
            raise ImporterError(f"{p.name} has two columns named {w!r}")
    cols = [index[w] for w in wanted]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data"
            arr = np.loadtxt(p, delimiter=delim, skiprows=1 + skip_rows, usecols=cols, ndmin=2,
                             dtype=float, encoding="utf-8-sig", quotechar='"')
    except UnicodeDecodeError:
        raise ImporterError(f"{p.name} is not a text (UTF-8) CSV file") from None
    except (ValueError, IndexError):
        arr = _read_csv_slowly(p, delim, names, cols, skip_rows)  # empty cells, or an error
    if arr.shape[0] == 0:
        raise ImporterError(f"{p.name} has no data rows")
    return Table({w: arr[:, k].copy() for k, w in enumerate(wanted)}, names, arr.shape[0], "csv")


def _read_csv_slowly(p: Path, delim: str, names: list[str], cols: list[int],
                     skip_rows: int = 0) -> np.ndarray:
    """Row by row: empty cells are NaN; the first bad cell or short row is an error."""
    try:
        return _parse_rows(p, delim, names, cols, skip_rows)
    except (csv.Error, UnicodeDecodeError) as err:
        raise ImporterError(f"cannot read {p.name} as CSV: {err}") from None


def _parse_rows(p: Path, delim: str, names: list[str], cols: list[int],
                skip_rows: int = 0) -> np.ndarray:
    rows: list[list[float]] = []
    need = max(cols) + 1
    with p.open(encoding="utf-8-sig", newline="") as f:
        f.readline()  # the header
        for _ in range(skip_rows):
            f.readline()
        reader = csv.reader(f, delimiter=delim)
        first = 1 + skip_rows  # lines before the reader's first
        for row in reader:
            if not row or all(not c.strip() for c in row):
                continue
            n = len(rows) + 1
            if len(row) < need:
                raise ImporterError(f"{p.name}: data row {n} (line {first + reader.line_num}) has "
                                    f"{len(row)} fields, the header {len(names)}")
            vals = []
            for c in cols:
                cell = row[c].strip()
                try:
                    vals.append(float(cell) if cell else float("nan"))
                except ValueError:
                    hint = ("; if that line holds units or other text, not data, skip it "
                            f"with skip_rows: {skip_rows + 1} in the map") if not rows else ""
                    raise ImporterError(
                        f"{p.name}: non-numeric value {cell[:40]!r} in column {names[c]!r}, "
                        f"data row {n} (line {first + reader.line_num}){hint}"
                    ) from None
            rows.append(vals)
    return np.array(rows, dtype=float).reshape(len(rows), len(cols))


# ---------------------------------------------------------------------------
# MATLAB
# ---------------------------------------------------------------------------


def _loadmat(p: Path) -> dict[str, Any]:
    import scipy.io

    try:
        content = scipy.io.loadmat(p, simplify_cells=True)
    except NotImplementedError:
        raise ImporterError(f"{p.name}: MATLAB v7.3 (HDF5) files are not read; save it with "
                            "save(..., '-v7')") from None
    except Exception as err:  # scipy raises several types on a damaged file
        text = " ".join(str(err).split()) or type(err).__name__
        raise ImporterError(f"cannot read {p.name} as a MATLAB file: {text}") from None
    return {k: v for k, v in content.items() if not k.startswith("__")}


def _vectors(content: dict[str, Any]) -> dict[str, Any]:
    """Top-level variables plus the fields of top-level structs (``f`` and ``s.f``)."""
    out: dict[str, Any] = {k: v for k, v in content.items() if not isinstance(v, dict)}
    for s, v in content.items():
        if isinstance(v, dict):
            for f, fv in v.items():
                out[f"{s}.{f}"] = fv
                out.setdefault(f, fv)
    return out


def _numeric(name: str, value: Any, p: Path) -> np.ndarray:
    a = np.asarray(value)
    real = np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)
    if not (real or a.dtype == bool):
        raise ImporterError(f"{p.name}: column {name!r} is not numeric ({a.dtype})")
    return a.astype(float)


def _matrix(content: dict[str, Any], name: str | None, p: Path) -> tuple[str, np.ndarray]:
    if name is not None:
        if name not in content:
            raise ImporterError(f"{p.name} has no variable {name!r}"
                                f"{did_you_mean(name, list(content))}; it has {', '.join(content)}")
        return name, _numeric(name, content[name], p)
    found = [k for k, v in content.items()
             if not isinstance(v, dict) and np.ndim(v) == 2 and np.asarray(v).dtype != object]
    if len(found) != 1:
        what = f"several 2-D matrices ({', '.join(found)}); name one with matrix:" if found \
            else "no 2-D matrix"
        raise ImporterError(f"{p.name} has {what}")
    return found[0], _numeric(found[0], content[found[0]], p)


def _read_mat(p: Path, wanted: list[str], columns: tuple[str | None, ...] | None,
              matrix: str | None) -> Table:
    content = _loadmat(p)
    if columns is not None:
        var, m = _matrix(content, matrix, p)
        if m.ndim != 2:
            raise ImporterError(f"{p.name}: {var!r} is not a 2-D matrix (shape {m.shape})")
        if m.shape[1] != len(columns) and m.shape[0] == len(columns):
            m = m.T
        if m.shape[1] != len(columns):
            raise ImporterError(f"{p.name}: {var!r} has {m.shape[1]} columns, the map's columns: "
                                f"lists {len(columns)}")
        names = [c for c in columns if c is not None]
        vectors: dict[str, Any] = {c: m[:, i] for i, c in enumerate(columns) if c is not None}
    else:
        if matrix is not None:
            raise ImporterError("matrix: needs columns: (the names of its columns)")
        vectors = _vectors(content)
        names = list(vectors)
    data: dict[str, np.ndarray] = {}
    for w in wanted:
        if w not in vectors:
            raise _missing(w, names, p)
        a = _numeric(w, vectors[w], p)
        if a.ndim > 1 and sum(s > 1 for s in a.shape) > 1:
            raise ImporterError(f"{p.name}: column {w!r} is not a vector (shape {a.shape})")
        data[w] = a.reshape(-1)
    lengths = {w: a.size for w, a in data.items()}
    if len(set(lengths.values())) > 1:
        shown = ", ".join(f"{w} {n}" for w, n in lengths.items())
        raise ImporterError(f"{p.name}: columns of different lengths ({shown})")
    n = next(iter(lengths.values()), 0)
    if n == 0:
        raise ImporterError(f"{p.name} has no data rows")
    return Table(data, names, n, "mat")
