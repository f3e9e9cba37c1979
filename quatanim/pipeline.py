"""File to file: the steps behind ``quatanim resample``, for one input or many (see :mod:`quatanim.batch`)."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from . import io
from .batch import Outcome, Summary, Task, run_local
from .errors import Location, OutputError, QuatanimError
from .timegrid import GridError

__all__ = ["Settings", "Summary", "batch_outputs", "resample_file", "resample_many"]


@dataclass(frozen=True)
class Settings:
    """Everything ``resample`` needs besides the input and output paths."""

    step: float | None = None
    fps: float | None = None
    start: float | None = None
    end: float | None = None
    method: str = "slerp"
    extrapolate: str = "hold"
    translation: str = "linear"
    tracks: tuple[str, ...] = ()
    output_format: str | None = None
    writer_options: dict = field(default_factory=dict)


def resample_file(input_path: str, output_path: str, settings: Settings) -> Summary:
    """Read, resample on one grid, write atomically. Errors name the input file.

    An input with no animated track at all is written through unchanged
    (converted if the output format differs): a static asset in a bake step is
    not an error. Its summary's status is ``"unchanged"``.

    Raises
    ------
    QuatanimError
        Bad input or unwritable output.
    GridError
        Grid options that cannot work (raised before any file is written).
    """
    io.check_output(output_path, (input_path,), settings.output_format)
    animation = io.load(input_path)
    if not animation.tracks:
        io.save(animation, output_path, settings.output_format, **settings.writer_options)
        return Summary("unchanged")
    if settings.tracks:
        animation = animation.select(settings.tracks)
        if not animation.tracks:
            raise QuatanimError(f"no track matches {', '.join(map(repr, settings.tracks))}", Location(path=input_path))
    try:
        grid = animation.grid(step=settings.step, fps=settings.fps, start=settings.start, end=settings.end)
    except GridError as exc:
        if exc.option is None:  # the file has no usable range: the file's problem
            raise QuatanimError(str(exc), Location(path=input_path)) from None
        raise
    except QuatanimError as exc:  # the keys' own times cannot make a grid (overflowing span, resolution)
        raise exc.at(path=input_path) from None
    try:
        result = animation.resample(times=grid, method=settings.method, extrapolate=settings.extrapolate,
                                    translation=settings.translation)
    except QuatanimError as exc:
        raise exc.at(path=input_path)
    io.save(result, output_path, settings.output_format, **settings.writer_options)
    return Summary("ok", len(result.tracks), sum(len(t) for t in animation.tracks),
                   sum(len(t) for t in result.tracks))


def batch_outputs(inputs: Iterable[str], output_dir: str, output_format: str | None) -> list[tuple[str, str]]:
    """Pair each input with ``output_dir/<its name>``, in `output_format` or its own format.

    The folder is created, with its parents, when missing.

    Raises
    ------
    OutputError
        If the folder cannot be created, or two inputs would write the same file.
    """
    if os.path.exists(output_dir) and not os.path.isdir(output_dir):
        raise OutputError("is not a folder; --output-dir needs a folder", Location(path=output_dir))
    pairs: list[tuple[str, str]] = []
    claimed: dict[str, str] = {}
    for source in inputs:
        stem, suffix = os.path.splitext(os.path.basename(source))
        suffix = f".{output_format}" if output_format else suffix.lower()
        target = os.path.join(output_dir, stem + suffix)
        if target in claimed:
            raise OutputError(f"both {claimed[target]} and {source} would be written here", Location(path=target))
        claimed[target] = source
        pairs.append((source, target))
    try:
        os.makedirs(output_dir, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create the output folder: {exc.strerror or exc}",
                          Location(path=output_dir)) from None
    return pairs


def resample_many(pairs: list[tuple[str, str]], settings: Settings, jobs: int = 1,
                  on_done: Callable[[Outcome], None] | None = None) -> list[Outcome]:
    """Resample every (input, output) pair in `jobs` processes; a failure is reported and the rest go on."""
    return run_local(resample_file, [Task(source, target) for source, target in pairs], settings, jobs, on_done)
