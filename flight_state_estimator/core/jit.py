"""The one numba switch of the package.

numba is optional. It is used when it can be imported and the environment variable
``FSE_NO_NUMBA`` is unset or ``0`` (read once, at import). :data:`USE_NUMBA` is the
run-time switch (the tests set it False to run the numpy references in the same
process); compiled code runs only while :func:`enabled` is true. Every compiled kernel
sits beside its numpy reference, with a test that both give the same numbers.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

try:  # pragma: no cover - depends on the environment
    if os.environ.get("FSE_NO_NUMBA", "") not in ("", "0"):
        raise ImportError("disabled by FSE_NO_NUMBA")
    import numba

    HAVE_NUMBA = True
except Exception:  # pragma: no cover - depends on the environment
    numba = None
    HAVE_NUMBA = False

USE_NUMBA: bool = HAVE_NUMBA
"""Use the compiled kernels when numba is there; False forces the numpy references."""


def enabled() -> bool:
    """True when compiled kernels are to be used now (numba there and USE_NUMBA)."""
    return USE_NUMBA and HAVE_NUMBA


def compiled(**options: Any) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """The decorator that compiles a kernel (numba.njit, cached, without the GIL, with
    ``options``), or leaves it a Python function without numba."""
    if not HAVE_NUMBA:
        return lambda f: f
    return numba.njit(cache=True, nogil=True, **options)


njit = compiled()
"""``@njit``: :func:`compiled` with no options."""
