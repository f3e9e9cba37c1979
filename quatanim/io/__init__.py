"""Readers and writers, one module per format, chosen by file suffix.

Every format module offers the same functions:

``read(path) -> Animation``
    Parse a file. Errors are :class:`~quatanim.errors.QuatanimError` naming the
    file and the place.
``write(animation, path, **options) -> None``
    Write a file at `path` (called on a temporary path; see :func:`save`).
``dumps(animation, **options) -> bytes``
    The file's bytes, for ``-o -`` (text formats only).
"""

from __future__ import annotations

import importlib
import os
import sys
from types import ModuleType

from ..errors import InvalidDataError, Location, OutputError, UnsupportedFormatError
from ..model import Animation
from ..resampled import ResampledAnimation
from .atomic import atomic_path

__all__ = ["FORMATS", "STDIO", "check_output", "format_module", "load", "save"]

#: File suffix -> module implementing the format. Imported on first use, so
#: that JSON work never imports pxr.
FORMATS: dict[str, str] = {
    ".json": "quatanim.io.jsonio",
    ".usd": "quatanim.io.usdio",
    ".usda": "quatanim.io.usdio",
    ".usdc": "quatanim.io.usdio",
    ".usdz": "quatanim.io.usdio",
}

#: The path that means standard input or output.
STDIO = "-"


def suffix_of(path: str, format: str | None = None) -> str:
    """The format suffix for `path`, or for an explicit `format` name such as ``usda``."""
    if format:
        suffix = f".{format.lower().lstrip('.')}"
    elif path == STDIO:
        suffix = ".json"  # Standard input and output carry JSON unless told otherwise.
    else:
        suffix = os.path.splitext(path)[1].lower()
    if suffix not in FORMATS:
        known = ", ".join(FORMATS)
        what = f"format {format!r}" if format else (f"suffix {suffix!r}" if suffix else "no suffix")
        raise UnsupportedFormatError(f"unknown file type ({what}); known suffixes: {known}", Location(path=path))
    return suffix


def format_module(path: str, format: str | None = None) -> ModuleType:
    """The module that handles `path` (by its suffix) or the named `format`."""
    return importlib.import_module(FORMATS[suffix_of(path, format)])


def load(path: "str | os.PathLike[str]", format: str | None = None) -> Animation:
    """Read an animation from a file (``-`` reads JSON from standard input)."""
    path = os.fspath(path)
    if path == STDIO:
        from . import jsonio

        return jsonio.loads(sys.stdin.buffer.read(), "<stdin>")
    module = format_module(path, format)
    if not os.path.exists(path):
        raise InvalidDataError("no such file", Location(path=path))
    if os.path.isdir(path):
        raise InvalidDataError("is a directory, not a file", Location(path=path))
    return module.read(path)


def check_output(path: str, inputs: tuple[str, ...] = (), format: str | None = None) -> ModuleType:
    """Refuse an output path before any work is done; return its format module."""
    module = format_module(path, format)
    if path == STDIO:
        if not hasattr(module, "dumps"):
            raise OutputError("this format cannot be written to standard output", Location(path=path))
        return module
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise OutputError("the output folder does not exist", Location(path=path))
    if os.path.isdir(path):
        raise OutputError("is a directory; give a file name", Location(path=path))
    for source in inputs:
        if source != STDIO and os.path.exists(path) and os.path.exists(source) and os.path.samefile(path, source):
            raise OutputError("the output is the input file; write somewhere else", Location(path=path))
    return module


def save(
    animation: "Animation | ResampledAnimation", path: "str | os.PathLike[str]", format: str | None = None, **options,
) -> None:
    """Write `animation` to `path`, atomically (``-`` writes to standard output).

    `options` go to the format's writer (for JSON, ``rotation_format``).

    The file is written under a temporary name in the same folder and renamed
    over `path` only when complete, so a failure or a kill never leaves a
    partial or damaged output, and an existing file stays as it was.
    """
    path = os.fspath(path)
    module = check_output(path, format=format)
    if path == STDIO:
        data = module.dumps(animation, **options)
        sys.stdout.buffer.write(data)
        sys.stdout.buffer.flush()
        return
    with atomic_path(path) as temp:
        try:
            module.write(animation, temp, **options)
        except OSError as exc:
            raise OutputError(f"cannot write: {exc.strerror or exc}", Location(path=path)) from None
