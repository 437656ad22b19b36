"""Fast, byte-exact text of estimates.csv rows: ``%.6f`` for the first column, ``%.9g`` after.

:func:`format_rows` returns exactly ``"".join(fmt % tuple(row) for row in block)`` with
``fmt = "%.6f" + ",%.9g" * (ncols - 1) + "\\n"`` (Python's correctly rounded
formatting), about 20 times faster with numba: the digits are found by scaling each
value by one or two exactly representable powers of ten (at most two roundings,
relative error below 2^-52: less than 2.3e-7 on the 9-digit integer) and rounding to
the nearest integer. When that rounding could differ from the exact one (the scaled
value within 1e-6 of a half), or a value is outside the range the kernel handles
(magnitude below 1e-36 or from 1e52 up for ``%.9g``, from 1e15 up for ``%.6f``), the
row is formatted by Python instead. Without numba (or with FSE_NO_NUMBA=1) every
row is formatted by Python.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.jit import HAVE_NUMBA, compiled, njit

_inline = compiled(inline="always")

__all__ = ["format_rows", "format_rows_bytes", "row_format"]

_AMBIGUOUS = 1e-6
"""Half-distance (in units of the last digit) below which the kernel defers to Python."""
_P10 = np.array([10.0**k for k in range(23)])  # exact powers of ten
_D3 = np.array([[ord(c) for c in f"{i:03d}"] for i in range(1000)], dtype=np.uint8)
"""The three digits of 0..999 (ASCII)."""


def row_format(ncols: int) -> str:
    """The printf format of one row: ``%.6f`` then ``,%.9g`` for the other columns."""
    return "%.6f" + ",%.9g" * (ncols - 1) + "\n"


@_inline
def _put_int(out, pos, v, width):  # pragma: no cover - compiled
    """Write the non-negative integer v (at least `width` digits, zero padded) at pos."""
    ndig = 1
    t = v
    while t >= 10:
        t //= 10
        ndig += 1
    if ndig < width:
        ndig = width
    for k in range(ndig - 1, -1, -1):
        out[pos + k] = 48 + v % 10
        v //= 10
    return pos + ndig


@_inline
def _put_fixed6(out, pos, x, p10):  # pragma: no cover - compiled
    """%.6f of x at pos; returns (new pos, ok)."""
    if not math.isfinite(x):
        return pos, False
    neg = x < 0.0 or (x == 0.0 and math.copysign(1.0, x) < 0.0)
    a = -x if neg else x
    if a >= 1e15:
        return pos, False
    ip = math.floor(a)
    m = (a - ip) * p10[6]  # a - ip is exact
    fl = math.floor(m)
    fr = m - fl
    if abs(fr - 0.5) < _AMBIGUOUS * 1e-3:
        return pos, False
    r = int(fl) + (1 if fr > 0.5 else 0)
    ii = int(ip)
    if r == 1000000:
        r = 0
        ii += 1
    if neg:
        out[pos] = 45  # '-'
        pos += 1
    pos = _put_int(out, pos, ii, 1)
    out[pos] = 46  # '.'
    pos = _put_int(out, pos + 1, r, 6)
    return pos, True


@_inline
def _put_g9(out, pos, x, p10, digits):  # pragma: no cover - compiled
    """%.9g of x at pos; returns (new pos, ok)."""
    if x != x:
        out[pos] = 110  # nan
        out[pos + 1] = 97
        out[pos + 2] = 110
        return pos + 3, True
    neg = x < 0.0 or (x == 0.0 and math.copysign(1.0, x) < 0.0)
    a = -x if neg else x
    if neg:
        out[pos] = 45
        pos += 1
    if a == 0.0:
        out[pos] = 48
        return pos + 1, True
    if a == math.inf:
        out[pos] = 105  # inf
        out[pos + 1] = 110
        out[pos + 2] = 102
        return pos + 3, True
    if a < 1e-36 or a >= 1e52:
        return pos, False
    e = math.floor((math.frexp(a)[1] - 1) * 0.30102999566398120)  # log10(a), maybe -1
    m = 0.0
    for _ in range(3):  # adjust the estimate by one if needed
        k = 8 - e  # m = a 10^k, by at most two exact powers of ten (two roundings)
        if k > 22:
            m = a * p10[22] * p10[k - 22]
        elif k >= 0:
            m = a * p10[k]
        elif k >= -22:
            m = a / p10[-k]
        else:
            m = a / p10[22] / p10[-k - 22]
        if m < 1e8:
            e -= 1
        elif m >= 1e9:
            e += 1
        else:
            break
    if not 1e8 <= m < 1e9:
        return pos, False
    fl = math.floor(m)
    fr = m - fl
    if abs(fr - 0.5) < _AMBIGUOUS:
        return pos, False
    n = int(fl) + (1 if fr > 0.5 else 0)
    if n == 1000000000:
        n = 100000000
        e += 1
    hi = n // 1000000  # the nine digits, three at a time
    lo = n - hi * 1000000
    mid = lo // 1000
    lo -= mid * 1000
    for k, g in ((0, hi), (3, mid), (6, lo)):
        digits[k] = _D3[g, 0]
        digits[k + 1] = _D3[g, 1]
        digits[k + 2] = _D3[g, 2]
    last = 8  # drop trailing zeros
    while last > 0 and digits[last] == 48:
        last -= 1
    if -4 <= e < 9:
        if e >= 0:
            for k in range(e + 1):
                out[pos] = digits[k]
                pos += 1
            if last > e:
                out[pos] = 46
                pos += 1
                for k in range(e + 1, last + 1):
                    out[pos] = digits[k]
                    pos += 1
        else:
            out[pos] = 48
            out[pos + 1] = 46
            pos += 2
            for _ in range(-e - 1):
                out[pos] = 48
                pos += 1
            for k in range(last + 1):
                out[pos] = digits[k]
                pos += 1
        return pos, True
    out[pos] = digits[0]
    pos += 1
    if last > 0:
        out[pos] = 46
        pos += 1
        for k in range(1, last + 1):
            out[pos] = digits[k]
            pos += 1
    out[pos] = 101  # 'e'
    out[pos + 1] = 45 if e < 0 else 43
    pos = _put_int(out, pos + 2, -e if e < 0 else e, 2)
    return pos, True


@njit
def _format_kernel(block, p10):  # pragma: no cover - compiled
    """(text bytes, end offset of each row, row formatted?) of the rows of block."""
    nrows, ncols = block.shape
    out = np.empty(nrows * (26 + 18 * ncols), dtype=np.uint8)
    ends = np.empty(nrows, dtype=np.int64)
    ok = np.ones(nrows, dtype=np.bool_)
    digits = np.empty(9, dtype=np.uint8)
    pos = 0
    for i in range(nrows):
        start = pos
        pos, good = _put_fixed6(out, pos, block[i, 0], p10)
        for j in range(1, ncols):
            if not good:
                break
            out[pos] = 44  # ','
            pos, good = _put_g9(out, pos + 1, block[i, j], p10, digits)
        if good:
            out[pos] = 10  # '\n'
            pos += 1
        else:
            ok[i] = False
            pos = start
        ends[i] = pos
    return out[:pos], ends, ok


def format_rows(block: np.ndarray) -> str:
    """The text of the rows of ``block`` (2-D float array), ``row_format`` for each."""
    return format_rows_bytes(block).decode("ascii")


def format_rows_bytes(block: np.ndarray) -> bytes:
    """:func:`format_rows` as ASCII bytes (what the replay writes; the compiled kernel
    runs without the GIL, so a thread can format while the estimation goes on)."""
    block = np.ascontiguousarray(block, dtype=float)
    if block.ndim != 2:
        raise ValueError("block must be 2-D")
    nrows, ncols = block.shape
    fmt = row_format(ncols)
    if not nrows:
        return b""
    if not HAVE_NUMBA or ncols < 1:
        return "".join([fmt % tuple(r) for r in block.tolist()]).encode("ascii")
    text, ends, ok = _format_kernel(block, _P10)
    raw = text.tobytes()
    if ok.all():
        return raw
    parts: list[bytes] = []
    prev = 0
    for i in np.flatnonzero(~ok).tolist():
        parts.append(raw[prev : ends[i]])
        parts.append((fmt % tuple(block[i].tolist())).encode("ascii"))
        prev = int(ends[i])
    parts.append(raw[prev:])
    return b"".join(parts)
