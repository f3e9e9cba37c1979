"""The shared time grid that every track of an animation is resampled on."""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray

from .errors import OptionError

__all__ = ["MAX_SAMPLES", "GridError", "check_range", "key_range", "make_grid", "resolve_step"]

#: Refuse grids larger than this: a typo in --step should fail, not exhaust memory.
MAX_SAMPLES = 100_000_000

# Slack, in steps, so that an end time that is a whole number of steps away is
# included despite rounding in (end - start) / step.
_END_SLACK = 1e-9


class GridError(OptionError):
    """The grid parameters are inconsistent.

    `parameter` names the parameter at fault (``step``, ``fps``, ``start``,
    ``end``), or is None when the file's own time range is the problem.
    """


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
        return time_codes_per_second / fps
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


def make_grid(start: float, end: float, step: float) -> NDArray[np.float64]:
    """``start + k * step`` for ``k = 0 .. floor((end - start) / step + 1e-9)``.

    Each time is computed by one multiplication, not by accumulating steps, so
    long grids do not drift.
    """
    check_range(start, end)
    start, end = float(start), float(end)
    step = _finite(step, "step")
    if step <= 0:
        raise GridError(f"Expected `step` to be > 0, got {step:g}.", "step")
    count = (end - start) / step + _END_SLACK
    if not count < MAX_SAMPLES:  # also catches an overflowing span (inf)
        raise GridError(
            f"The grid from {start:g} to {end:g} every {step:g} would have more than the limit of "
            f"{MAX_SAMPLES:,} samples; use a coarser grid (a larger step or a lower fps).",
            "step",
        )
    last_index = math.floor(count)
    if last_index + 1 > MAX_SAMPLES:
        raise GridError(
            f"The grid from {start:g} to {end:g} every {step:g} would have {last_index + 1:,} samples, "
            f"more than the limit of {MAX_SAMPLES:,}; use a coarser grid (a larger step or a lower fps).",
            "step",
        )
    return start + np.arange(last_index + 1, dtype=np.float64) * step
