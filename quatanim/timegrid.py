"""The shared time grid that every track of an animation is resampled on."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

import numpy as np
from numpy.typing import NDArray

from .errors import OptionError

__all__ = ["MAX_SAMPLES", "GridError", "GridSizeError", "check_range", "key_range", "make_grid", "resolve_step"]

#: Refuse grids larger than this: a typo in --step should fail, not exhaust memory.
MAX_SAMPLES = 100_000_000

# Slack, in steps, so that an end time that is a whole number of steps away is
# included despite rounding in (end - start) / step.
_END_SLACK = 1e-9


class GridError(OptionError):
    """The grid parameters are inconsistent.

    `parameter` names the parameter at fault (``step``, ``fps``, ``start``,
    ``end``), or is None when the times themselves are the problem.
    """


class GridSizeError(GridError):
    """The grid would have more than :data:`MAX_SAMPLES` samples: a fault of its range and its step together,
    so of whichever of ``start``, ``end``, ``step`` and ``fps`` the caller gave."""


def _finite(value: float, option: str) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise GridError(f"Expected `{option}` to be finite, got {value}.", option)
    return value


def resolve_step(time_codes_per_second: float, step: float | None = None, fps: float | None = None) -> float:
    """Grid step in time codes.

    ``step`` is already in time codes; ``fps`` (samples per second) means a step
    of ``time_codes_per_second / fps``. With neither, one sample per time code.
    """
    if step is not None and fps is not None:
        raise GridError("Give either a step or a frame rate, not both.", "step")
    if step is not None:
        step = _finite(step, "step")
        if step <= 0:
            raise GridError(f"Expected `step` to be > 0, got {step:g}.", "step")
        return step
    if fps is not None:
        fps = _finite(fps, "fps")
        if fps <= 0:
            raise GridError(f"Expected `fps` to be > 0, got {fps:g}.", "fps")
        with np.errstate(over="ignore", under="ignore"):
            step = float(np.float64(time_codes_per_second) / np.float64(fps))
        if not (math.isfinite(step) and step > 0):
            # The rate is finite with a finite reciprocal (Animation checks), so the fps is at fault.
            raise GridError(
                f"Expected `fps` to give a finite step > 0 at {time_codes_per_second:g} time codes per second, "
                f"got fps {fps:g} (a step of {step:g} time codes).",
                "fps",
            )
        return step
    return 1.0


def check_range(start: float | None, end: float | None) -> None:
    """Refuse a non-finite start or end, or an end before the start."""
    if start is not None:
        start = _finite(start, "start")
    if end is not None:
        end = _finite(end, "end")
    if start is not None and end is not None and end < start:
        raise GridError(f"Expected `end` ({end:g}) to be at or after `start` ({start:g}).", "end")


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


def _grid_step(step: float | None, fps: float | None,
               time_codes_per_second: float | None) -> tuple[float, tuple[float, float] | None]:
    """The step in time codes, and ``(time_codes_per_second, fps)`` on the frame-rate path."""
    if fps is None:
        step = _finite(1.0 if step is None else step, "step")
        if step <= 0:
            raise GridError(f"Expected `step` to be > 0, got {step:g}.", "step")
        return step, None
    if step is not None:
        raise GridError("Give either a step or a frame rate, not both.", "step")
    if time_codes_per_second is None:
        raise GridError("Expected time_codes_per_second with fps, got None.", "fps")
    tcps = float(time_codes_per_second)
    return resolve_step(tcps, fps=fps), (tcps, float(fps))


def _times(start: float, k: NDArray[np.float64], step: float,
           frame: tuple[float, float] | None) -> NDArray[np.float64]:
    """``start + (k * tcps) / fps`` on the frame-rate path, else ``start + k * step`` (k is consumed)."""
    if frame is not None:
        k *= frame[0]
        k /= frame[1]
        return start + k
    if k.size and not math.isfinite(abs(start) + float(k[-1]) * step):
        # k * step overflows though every time fits (a range of ±1e308): halving is exact,
        # so this rounds exactly as start + k * step would without the overflow.
        k *= 0.5 * step
        k += 0.5 * start
        k *= 2.0
        return k
    k *= step
    k += start
    return k


def make_grid(
    start: float, end: float, step: float | None = None, *, fps: float | None = None,
    time_codes_per_second: float | None = None, keep_end: bool = True,
    check_size: Callable[[int], None] | None = None,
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
    check_size : callable, optional
        Called with the number of samples before the grid is allocated, so a
        caller can refuse work that would not fit in memory (see
        :func:`quatanim.budget.check`) before any of it is done.

    Raises
    ------
    GridError
        Inconsistent parameters, more than :data:`MAX_SAMPLES` samples, or a
        step below the float64 time resolution at the grid's magnitude (the
        last with ``parameter`` None: it is a property of the times, not of a
        parameter).
    """
    check_range(start, end)
    start, end = float(start), float(end)
    step, frame = _grid_step(step, fps, time_codes_per_second)
    count = _count(start, end, step) + _END_SLACK
    last_index = math.floor(count) if count < MAX_SAMPLES else MAX_SAMPLES  # `<` is also False for inf
    last = float(_times(start, np.array([float(last_index)]), step, frame)[0])
    # The slack snaps a last grid time onto the end, never the start: with a step far beyond the span
    # the slack is wider than the span, and the start pose must stay with the end added after it.
    near_end = last_index > 0 and math.isclose(last, end, rel_tol=0.0, abs_tol=_END_SLACK * step)
    off_grid = keep_end and last < end and not near_end
    size = last_index + 1 + off_grid
    if size > MAX_SAMPLES:
        raise GridSizeError(
            f"The grid from {start:g} to {end:g} every {step:g} would have more than the limit of "
            f"{MAX_SAMPLES:,} samples; use a coarser grid (a larger step or a lower fps).",
            "step",
        )
    if check_size is not None:
        check_size(size)
    grid = _times(start, np.arange(size, dtype=np.float64), step, frame)
    if off_grid or (last_index > 0 and (keep_end or last > end)):
        # The end pose itself: added off the grid, or as the last grid time when that is within
        # the slack of the end (and never past it, which extrapolate='error' would refuse).
        grid[-1] = end
    _check_resolution(start, end, step, grid)
    return grid
