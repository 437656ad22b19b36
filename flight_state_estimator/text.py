"""Small text helpers shared by every layer (no imports of this package)."""

from __future__ import annotations


def one_line(err: object) -> str:
    """The text of an error (or any object) on one line: whitespace runs become one space.

    An exception without text gives its type name instead (``KeyError()`` ->
    ``"KeyError"``), so that a message built from it never ends in nothing.
    """
    text = " ".join(str(err).split())
    if not text and isinstance(err, BaseException):
        return type(err).__name__
    return text
