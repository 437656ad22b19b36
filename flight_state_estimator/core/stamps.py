"""Message stamps: float seconds for the arithmetic, exact integer nanoseconds for the outputs.

A ``builtin_interfaces/Time`` (sec, nanosec) as float seconds ``sec + nanosec * 1e-9``
loses up to about 0.12 us at today's epoch (float64 resolution at 1.7e9 s is 0.24 us),
so an output stamp built back from those seconds can differ from the input's.
:class:`Stamp` is that same float (so every computation on stamps gives the same
numbers as before: ordering, intervals, interpolation) carrying the stamp's exact
integer nanoseconds in ``ns``.

The inputs' stamps are made here once, at the edge (``convert``, ``bagio``); the
Sequencer and the estimator pass them on untouched: the estimator's time is always
one of its input samples' stamps (it is assigned, never computed), so an Estimate's
``t`` is the Stamp of the sample it stands at, and every output stamp is built from
:func:`stamp_ns` of it: exactly the input's stamp. A plain float (a caller that
made its own times) still works: its nanoseconds are rounded from the seconds.

No imports beyond the standard library: the replay's bag writer process uses it.
"""

from __future__ import annotations

import math
from typing import Any

NS_PER_S = 1_000_000_000


class Stamp(float):
    """Float seconds ``sec + nanosec * 1e-9`` that remembers the exact integer ``ns``.

    Arithmetic gives plain floats (the ns belong to this one instant only);
    comparisons, hashing, ``repr`` and formatting are the float's.
    """

    __slots__ = ("ns",)
    ns: int

    def __new__(cls, ns: int) -> Stamp:
        """The Stamp of ``ns`` nanoseconds (seconds computed as :func:`seconds`)."""
        ns = int(ns)
        sec, nsec = divmod(ns, NS_PER_S)
        self = float.__new__(cls, sec + nsec * 1e-9)
        self.ns = ns
        return self

    def __reduce__(self) -> tuple[Any, ...]:
        return (Stamp, (self.ns,))


_new_float = float.__new__


def stamp_with_ns(seconds: float, ns: int) -> Stamp:
    """One Stamp: ``seconds`` must be :func:`seconds` of ``ns`` (as for make_stamps)."""
    st = _new_float(Stamp, seconds)
    st.ns = ns
    return st


def make_stamps(seconds: list[float], ns: list[int]) -> list[Stamp]:
    """Stamps of many messages at once: ``seconds[i]`` must be :func:`seconds` of ``ns[i]``
    (as computed elementwise with numpy: ``sec + nanosec * 1e-9``)."""
    out = []
    append = out.append
    for s, n in zip(seconds, ns, strict=True):
        st = _new_float(Stamp, s)
        st.ns = n
        append(st)
    return out


def from_sec_nsec(sec: int, nanosec: int) -> Stamp:
    """The Stamp of a builtin_interfaces/Time (sec, nanosec)."""
    st = _new_float(Stamp, sec + nanosec * 1e-9)  # the float of convert.stamp_seconds
    st.ns = int(sec) * NS_PER_S + int(nanosec)
    return st


def seconds(sec: int, nanosec: int) -> float:
    """Float seconds of (sec, nanosec): ``sec + nanosec * 1e-9`` (the one formula)."""
    return sec + nanosec * 1e-9


def stamp_ns(t: float) -> int:
    """Integer nanoseconds of a time: exact for a :class:`Stamp`; a plain float's rounded
    to the nearest nanosecond (``floor(t)`` seconds and ``round`` of the rest)."""
    if isinstance(t, Stamp):
        return t.ns
    t = float(t)
    if not math.isfinite(t):
        raise ValueError(f"stamp must be finite, got {t!r}")
    sec = math.floor(t)
    return int(sec) * NS_PER_S + round((t - sec) * 1e9)  # t - sec is exact


def split_ns(ns: int) -> tuple[int, int]:
    """(sec, nanosec) of a stamp in nanoseconds, nanosec in [0, 1e9)."""
    sec, nsec = divmod(int(ns), NS_PER_S)
    return sec, nsec
