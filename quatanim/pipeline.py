"""File to file: the steps behind ``quatanim resample``, for one input or many in parallel."""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator

from . import io
from .errors import Location, OutputError, QuatanimError
from .timegrid import GridError

__all__ = ["Settings", "batch_outputs", "resample_file", "resample_many"]


@dataclass(frozen=True)
class Settings:
    """Everything ``resample`` needs besides the input and output paths."""

    step: float | None = None
    fps: float | None = None
    start: float | None = None
    end: float | None = None
    method: str | None = None  # None: each track's recorded interpolation, else slerp
    extrapolate: str = "hold"
    translation: str = "linear"
    tracks: tuple[str, ...] = ()
    output_format: str | None = None
    writer_options: dict = field(default_factory=dict)


def resample_file(input_path: str, output_path: str, settings: Settings) -> None:
    """Read, resample on one grid, write atomically. Errors name the input file.

    Raises
    ------
    QuatanimError
        Bad input or unwritable output.
    GridError
        Grid options that cannot work (raised before any file is written).
    """
    io.check_output(output_path, (input_path,), settings.output_format)
    animation = io.load(input_path)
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
    try:
        result = animation.resample(times=grid, method=settings.method, extrapolate=settings.extrapolate,
                                    translation=settings.translation)
    except QuatanimError as exc:
        raise exc.at(path=input_path)
    io.save(result, output_path, settings.output_format, **settings.writer_options)


def batch_outputs(inputs: Iterable[str], output_dir: str, output_format: str | None) -> list[tuple[str, str]]:
    """Pair each input with ``output_dir/<its name>``, in `output_format` or its own format.

    Raises OutputError if the folder is missing or two inputs would write the same file.
    """
    if not os.path.isdir(output_dir):
        raise OutputError("the output folder does not exist", Location(path=output_dir))
    pairs, claimed = [], {}
    for source in inputs:
        stem, suffix = os.path.splitext(os.path.basename(source))
        suffix = f".{output_format}" if output_format else suffix.lower()
        target = os.path.join(output_dir, stem + suffix)
        if target in claimed:
            raise OutputError(f"both {claimed[target]} and {source} would be written here", Location(path=target))
        claimed[target] = source
        pairs.append((source, target))
    return pairs


def _run_one(job: tuple[str, str, Settings]) -> tuple[str, str | None]:
    source, target, settings = job
    try:
        resample_file(source, target, settings)
    except (QuatanimError, GridError) as exc:
        return source, " ".join(str(exc).split())
    except MemoryError:
        return source, f"{source}: out of memory"
    except Exception as exc:  # noqa: BLE001 - one bad input must not stop the others
        return source, f"{source}: internal error ({type(exc).__name__}: {' '.join(str(exc).split())})"
    return source, None


def resample_many(pairs: list[tuple[str, str]], settings: Settings, jobs: int = 1,
                  on_done: Callable[[str, str | None], None] | None = None) -> list[tuple[str, str | None]]:
    """Resample every (input, output) pair; a failure is reported and the rest go on.

    Returns ``(input, error message or None)`` in input order. With ``jobs > 1`` the
    inputs run in that many worker processes (spawned: USD's thread pools do not
    survive a fork safely).
    """
    work = [(source, target, settings) for source, target in pairs]
    results: dict[str, str | None] = {}

    def finished(outcomes: Iterator[tuple[str, str | None]]) -> None:
        for source, message in outcomes:
            results[source] = message
            if on_done is not None:
                on_done(source, message)

    if jobs <= 1 or len(work) <= 1:
        finished(map(_run_one, work))
    else:
        import multiprocessing

        with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = [pool.submit(_run_one, job) for job in work]
            finished(future.result() for future in as_completed(futures))
    return [(source, results[source]) for source, _ in pairs]
