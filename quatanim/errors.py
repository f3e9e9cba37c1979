"""Exceptions raised by quatanim.

Every error about a file carries where it happened: the file, and where it
applies the track, key, and line:column, so that one line such as::

    samples/arm.json: track "arm", key 3: rotation has zero norm

tells a pipeline TD what to fix. The CLI prints that line after
``quatanim: error:`` and exits with status 1.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from typing import Any

__all__ = [
    "InvalidDataError",
    "Location",
    "OptionError",
    "OutputError",
    "QuatanimError",
    "QuatanimWarning",
    "UnsupportedFormatError",
    "describe_track",
]

_MAX_NAME = 80


def describe_track(name: str) -> str:
    """``track "name"``, quoted and escaped so that any name stays on one line."""
    quoted = json.dumps(name, ensure_ascii=False)
    if len(quoted) > _MAX_NAME:
        quoted = quoted[: _MAX_NAME - 4] + '..."'
    return f"track {quoted}"


@dataclass(frozen=True)
class Location:
    """Where in an input something is wrong. Every part is optional."""

    path: str | None = None
    line: int | None = None
    column: int | None = None
    track: str | None = None
    key: int | None = None
    field: str | None = None

    def __str__(self) -> str:
        parts = []
        if self.path is not None:
            where = self.path
            if self.line is not None:
                where += f":{self.line}"
                if self.column is not None:
                    where += f":{self.column}"
            parts.append(where)
        inner = []
        if self.track is not None:
            inner.append(describe_track(self.track))
        if self.key is not None:
            inner.append(f"key {self.key}")
        if self.field is not None:
            inner.append(f"`{self.field}`")
        if inner:
            parts.append(", ".join(inner))
        return ": ".join(parts)


# The words a sentence-case message starts with ("Expected ..., got ..."). Only these are
# lower-cased: a message may also start with a name from a file (a BVH keyword, a prim).
_SENTENCE_STARTS = frozenset({
    "Expected", "Give", "The", "There", "No", "Invalid", "Cannot", "Missing", "Got", "Both", "Only", "Error",
})


def lower_first(text: str) -> str:
    """`text` with its first word lower-cased if it is an ordinary sentence start such as "Expected"."""
    word = text.split(" ", 1)[0].rstrip(":,.")
    return text[0].lower() + text[1:] if word in _SENTENCE_STARTS else text


class QuatanimError(Exception):
    """Base class of every error quatanim raises on purpose."""

    def __init__(self, message: str, location: Location | None = None):
        super().__init__(message)
        self.message = message
        self.location = location or Location()

    def at(self, **where: Any) -> QuatanimError:
        """Fill in location parts that are still unknown (inner details win)."""
        current = self.location
        updates = {k: v for k, v in where.items() if getattr(current, k) is None}
        self.location = replace(current, **updates)
        return self

    def __str__(self) -> str:
        prefix = str(self.location)
        return f"{prefix}: {self.message}" if prefix else self.message

    def summary(self) -> str:
        """One line for a terminal: the location, then the message starting lower-case."""
        message = lower_first(" ".join(self.message.split()))
        prefix = " ".join(str(self.location).split())
        return f"{prefix}: {message}" if prefix else message

    def __reduce__(self) -> tuple[Any, ...]:
        # Pickled with its location and attributes (an error crosses to and from worker
        # processes), whatever the subclass's __init__ takes.
        return _rebuild, (type(self), self.message, dict(self.__dict__))


def _rebuild(cls: type[QuatanimError], message: str, state: dict[str, Any]) -> QuatanimError:
    error = cls.__new__(cls)
    Exception.__init__(error, message)
    error.__dict__.update(state)
    return error


class InvalidDataError(QuatanimError, ValueError):
    """The content of an input (a file, or arrays given to the API) is invalid."""


class UnsupportedFormatError(QuatanimError, ValueError):
    """A file suffix, document format or version quatanim does not handle."""


class OutputError(QuatanimError, OSError):
    """An output cannot be written where it was asked for."""


class QuatanimWarning(UserWarning):
    """Something in the input was left as it is rather than resampled, or needs the user's attention."""


class OptionError(QuatanimError, ValueError):
    """An option (a function parameter such as ``step`` or ``method``) has a value that cannot work.

    `parameter` names the library parameter (``"step"``, ``"fps"``, ``"start"``,
    ``"end"``, ``"method"`` ...), never a command-line flag: the CLI maps it to
    the flag the user gave. It is None when no single parameter is to blame.
    """

    def __init__(self, message: str, parameter: str | None = None, location: Location | None = None):
        super().__init__(message, location)
        self.parameter = parameter
