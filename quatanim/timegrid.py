"""The shared time grid that every track of an animation is resampled on."""

from __future__ import annotations

import math
from typing import Iterable

import numpy as np
from numpy.typing import NDArray

__all__ = ["MAX_SAMPLES", "GridError", "check_range", "key_range", "make_grid", "resolve_step"]

#: Refuse grids larger than this: a typo in --step should fail, not exhaust memory.
MAX_SAMPLES = 100_000_000

# Slack, in steps, so that an end time that is a whole number of steps away is
# included despite rounding in (end - start) / step.
_END_SLACK = 1e-9


class GridError(ValueError):
    """The grid parameters are inconsistent (a usage problem, not bad data)."""

    def __init__(self, message: str, option: str | None = None):
        super().__init__(message)
        self.option = option


def _finite(value: float, option: str) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise GridError(f"Expected {option} to be finite, got {value}.", option)
    return value


def resolve_step(time_codes_per_second: float, step: float | None = None, fps: float | None = None) -> float:
    """Grid step in time codes.

    ``step`` is already in time codes; ``fps`` (samples per second) means a step
    of ``time_codes_per_second / fps``. With neither, one sample per time code.
    """
    if step is not None and fps is not None:
        raise GridError("Give either a step or a frame rate, not both.", "--step")
    if step is not None:
        step = _finite(step, "--step")
        if step <= 0:
            raise GridError(f"Expected --step to be > 0, got {step:g}.", "--step")
        return step
    if fps is not None:
        fps = _finite(fps, "--fps")
        if fps <= 0:
            raise GridError(f"Expected --fps to be > 0, got {fps:g}.", "--fps")
        return time_codes_per_second / fps
    return 1.0


def check_range(start: float | None, end: float | None) -> None:
    """Refuse a non-finite start or end, or an end before the start."""
    if start is not None:
        start = _finite(start, "--start")
    if end is not None:
        end = _finite(end, "--end")
    if start is not None and end is not None and end < start:
        raise GridError(f"Expected --end ({end:g}) to be at or after --start ({start:g}).", "--end")


def key_range(key_times: Iterable[NDArray[np.float64]]) -> tuple[float, float]:
    """Earliest and latest key over several tracks' key times."""
    firsts, lasts = [], []
    for times in key_times:
        firsts.append(float(times[0]))
        lasts.append(float(times[-1]))
    if not firsts:
        raise GridError("There are no keys to take the grid's range from; give a start and an end.")
    return min(firsts), max(lasts)


def _count(start: float, end: float, step: float) -> float:
    """``(end - start) / step`` without overflow: a span of ±1e308 still counts its samples."""
    with np.errstate(over="ignore"):
        span = end - start
    if math.isfinite(span):
        return span / step
    return end / step - start / step  # each quotient is finite when the span alone overflows


def _check_resolution(start: float, end: float, step: float, grid: NDArray[np.float64]) -> None:
    """Refuse a step that floating point cannot resolve at the grid's magnitude.

    Two grid times ``step`` apart round to distinct, increasing values once the
    step exceeds the sum of their rounding errors, a few units in the last place
    at the largest magnitude; only below that are the times themselves checked
    (they might repeat or go backwards).
    """
    magnitude = max(abs(start), abs(end))
    resolution = float(np.spacing(magnitude))
    if step <= 4.0 * resolution and grid.size > 1 and not np.all(grid[1:] > grid[:-1]):
        raise GridError(
            f"the step {step:g} is below the time resolution at {magnitude:g}: float64 times there are "
            f"{resolution:g} apart, so a grid every {step:g} cannot be represented; use a larger step"
        )


def make_grid(
    start: float, end: float, step: float | None = None, *, fps: float | None = None,
    time_codes_per_second: float | None = None, keep_end: bool = True,
) -> NDArray[np.float64]:
    """The sample times from `start` to `end`, shape (M,).

    With `step` (in time codes) the times are ``start + k * step``; with `fps`
    (samples per second) they are ``start + (k * time_codes_per_second) / fps``,
    so that 30 fps at 24 time codes per second gives 0.8, 1.6, 2.4 exactly as
    written, with no accumulated ``step`` rounding. Either way ``k = 0 .. K``
    with ``K = floor((end - start) / step + 1e-9)``, each time computed by one
    multiplication, never by accumulating steps.

    Parameters
    ----------
    start, end : float
        Finite, ``end >= start``.
    step : float, optional
        Grid step in time codes, > 0. Give either `step` or `fps`.
    fps : float, optional
        Samples per second; needs `time_codes_per_second`.
    time_codes_per_second : float, optional
    keep_end : bool, default True
        If `end` is not on the grid (it lies more than ``1e-9 * step`` past the
        last grid time), add one last sample at exactly `end`, so the end pose
        is kept. A last grid time within that slack of `end` is set to `end`
        exactly. ``False`` gives the strictly uniform grid.

    Raises
    ------
    GridError
        Inconsistent parameters, more than :data:`MAX_SAMPLES` samples, or a
        step below the float64 time resolution at the grid's magnitude (the
        last with ``option`` None: it is a property of the data's times).
    """
    check_range(start, end)
    start, end = float(start), float(end)
    if fps is not None:
        if step is not None:
            raise GridError("Give either a step or a frame rate, not both.", "--step")
        if time_codes_per_second is None:
            raise GridError("Expected time_codes_per_second with fps, got None.", "--fps")
        step = resolve_step(float(time_codes_per_second), fps=fps)
        fps = float(fps)
    elif step is None:
        step = 1.0
    step = _finite(step, "--step")
    if step <= 0:
        raise GridError(f"Expected --step to be > 0, got {step:g}.", "--step")
    count = _count(start, end, step) + _END_SLACK
    if not count < MAX_SAMPLES:  # also catches an overflowing count (inf)
        raise GridError(
            f"The grid from {start:g} to {end:g} every {step:g} would have more than the limit of "
            f"{MAX_SAMPLES:,} samples; use a larger step.",
            "--step",
        )
    last_index = math.floor(count)
    k = np.arange(last_index + 1, dtype=np.float64)
    if fps is not None:
        k *= float(time_codes_per_second)  # type: ignore[arg-type]
        k /= fps
        grid = start + k
    elif math.isfinite(abs(start) + last_index * step):
        grid = start + k * step
    else:
        # k * step overflows though every time fits (a range of ±1e308): halving is exact,
        # so this rounds exactly as start + k * step would without the overflow.
        grid = 2.0 * (0.5 * start + k * (0.5 * step))
    last = float(grid[-1])
    if last > end:  # within the slack past the end: the end itself
        grid[-1] = end
    elif keep_end and last < end and not math.isclose(last, end, rel_tol=0.0, abs_tol=_END_SLACK * step):
        if last_index + 2 > MAX_SAMPLES:
            raise GridError(
                f"The grid from {start:g} to {end:g} every {step:g} would have more than the limit of "
                f"{MAX_SAMPLES:,} samples; use a larger step.",
                "--step",
            )
        grid = np.append(grid, end)
    elif keep_end:
        grid[-1] = end
    _check_resolution(start, end, step, grid)
    return grid
