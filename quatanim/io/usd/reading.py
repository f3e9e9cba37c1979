"""Reading a stage into an Animation (the part that runs in the isolated child)."""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np

from ... import timegrid
from ...errors import QuatanimError
from ...model import Animation, Track
from .diagnostics import QuatanimWarning, report_usd_warnings, usd_diagnostics
from .records import StageSource
from .skel import skel_tracks, skeleton_hierarchy
from .stage import check_clip_layers, open_stage, stage_source
from .xformops import xform_tracks

__all__ = ["OutsideStageRangeWarning", "read_stage"]


class OutsideStageRangeWarning(QuatanimWarning):
    """Composed keys lie outside the stage's startTimeCode..endTimeCode, so the default grid leaves them out."""


def _tracks(stage, display: str) -> tuple[list[Track], list]:
    """The tracks, and the Skeleton prims met on the way."""
    from pxr import UsdGeom, UsdSkel

    tracks: list[Track] = []
    skeletons = []
    for prim in stage.Traverse():
        if prim.HasAuthoredMetadata("clips"):
            check_clip_layers(prim, display)  # before any of its (or its descendants') values are read
        if prim.IsA(UsdSkel.Animation):
            tracks.extend(skel_tracks(prim, display, UsdSkel))
        elif prim.IsA(UsdSkel.Skeleton):
            skeletons.append(prim)
        elif prim.IsA(UsdGeom.Xformable):
            tracks.extend(xform_tracks(prim, display, UsdGeom))
    return tracks, skeletons


def _warn_outside_range(tracks: list[Track], source: StageSource, display: str) -> None:
    start, end = source.start_time_code, source.end_time_code
    if start is None or end is None or not tracks or not start <= end:
        return  # no range, or one the grid refuses (after its end, NaN): that error alone is said
    outside = sum(int(np.count_nonzero((t.times < start) | (t.times > end))) for t in tracks)
    if not outside:
        return
    total = sum(len(t) for t in tracks)
    first = min(float(t.times[0]) for t in tracks)
    last = max(float(t.times[-1]) for t in tracks)
    warnings.warn(
        f"{display}: {outside} of {total} keys lie outside the stage's range {start:g} to {end:g} "
        f"(startTimeCode, endTimeCode), so the default grid leaves them out; the keys run from {first:g} to "
        f"{last:g}: give `start` {first:g} and `end` {last:g} to include them",
        OutsideStageRangeWarning, stacklevel=2,
    )


def _time_range(record: StageSource, tracks: list[Track]) -> tuple[float, float] | None:
    """The default grid range: the authored startTimeCode and endTimeCode.

    One authored alone is no range, unless it is not finite (``startTimeCode = nan``): then the keys give the
    other end, so that the grid refuses the file's value, as it refuses it beside an authored other end.
    """
    start, end = record.start_time_code, record.end_time_code
    if start is not None and end is not None:
        return (start, end)
    authored = start if start is not None else end
    if authored is None or math.isfinite(authored) or not tracks:
        return None
    first, last = timegrid.key_range(t.times for t in tracks)
    return (authored, last) if start is not None else (first, authored)


def read_stage(path: str) -> Animation:
    """Every animated transform and skeletal animation of the stage at `path`, in this process."""
    with usd_diagnostics() as said:
        stage = open_stage(path)
        tracks, skeletons = _tracks(stage, path)
        hierarchy = skeleton_hierarchy(skeletons, tracks, path)
    report_usd_warnings(said, path)
    record = stage_source(stage, path)
    source: dict[str, Any] = {"format": "usd", "usd": record}
    time_range = _time_range(record, tracks)
    if time_range is not None:
        source["time_range"] = time_range
    if record.frames_per_second is not None:
        source["frames_per_second"] = record.frames_per_second
    if hierarchy is not None:
        source["hierarchy"] = hierarchy
    _warn_outside_range(tracks, record, path)
    try:
        return Animation(tracks, record.time_codes_per_second, source=source)
    except QuatanimError as exc:
        raise exc.at(path=path) from None
