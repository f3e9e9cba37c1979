"""What is in an animation, and what is wrong with its keys (``quatanim inspect``).

The report is a plain dict, ready for JSON. Each finding in a track's
``warnings`` is a record with a stable ``code`` that scripts can match on
(the ``message`` is for people and may change):

=========================  ============================================================
code                       meaning
=========================  ============================================================
``hold``                   a run of identical keys (normal in baked animation: a note)
``large-step``             two keys nearly a half turn apart: the turn's direction is ambiguous
``sign-flip``              keys on the opposite hemisphere of the key before
``non-unit``               keys whose quaternion norm is not 1 (they are normalized on read)
``squad-control``          keys whose SQUAD control lies more than 90° from the key
``non-positive-scale``     keys with a zero or negative scale component
``outside-stage-range``    keys outside the file's start/end time codes
=========================  ============================================================

Every record has ``code``, ``severity`` (``"note"`` or ``"warning"``) and
``message``; most also name ``keys`` (``[first, last]``, inclusive) and a
``count``; ``squad-control`` lists its ``key_indices``.

A track of a USD rotate op (``xformOp:rotateY``, ``rotateXYZ``...) has a
``rotation_curve`` (``"USD xformOp:rotateY angles, interpolated linearly"``):
USD interpolates its angles, not its rotations, so its steps and speeds are the
turns along that curve (a key pair 0 -> 360 degrees is a 360-degree step, not a
hold), and the slerp/squad findings (``large-step``, ``sign-flip``,
``squad-control``) do not apply to it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from . import quat
from .model import Animation, Track

__all__ = ["CODES", "NEAR_HALF_TURN_DEGREES", "UNIT_TOLERANCE", "format_report", "report", "report_clips"]

#: A step between keys above this is nearly a half turn: which way it turns is ambiguous.
NEAR_HALF_TURN_DEGREES = 170.0
#: Keys whose norm differs from 1 by more than this count as non-unit.
UNIT_TOLERANCE = 1e-6
#: Near half turns listed one by one; the rest are summed up in one record.
_MAX_LISTED = 10
#: Rotation keys closer than this (radians) count as the same pose.
_SAME_ANGLE = 1e-12
#: Translation and scale keys closer than this, relative to their size (at least 1), too.
_SAME_RELATIVE = 1e-12
#: How finely an Euler op's curve is followed between two keys (see `_curve_turns`), and the parts per chunk.
_CURVE_PART_DEGREES = 10.0
_CURVE_MIN_PARTS = 8
_CURVE_MAX_PARTS = 256
_CURVE_SAMPLES = 1 << 18
#: The stable warning codes, in the order a track's warnings are listed.
CODES = ("outside-stage-range", "large-step", "sign-flip", "non-unit", "squad-control", "non-positive-scale",
         "hold")

_CHANNELS = ("rotations", "translations", "scales")


def _finding(code: str, message: str, severity: str = "warning", **fields: Any) -> dict[str, Any]:
    return {"code": code, "severity": severity, "message": message, **fields}


def _fmt(value: float) -> str:
    return f"{value:.6g}" if math.isfinite(value) else str(value)


def _times(track: Track) -> np.ndarray:
    # Track.times is never None; asarray (no copy) only says so to the type checker.
    return np.asarray(track.times)


def _runs(mask: np.ndarray) -> np.ndarray:
    """``(first, last)`` index pairs of each run of True in a 1-d bool array, shape (R, 2)."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return np.stack([np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1], axis=1)


def _angle_curve(track: Track) -> Any:
    """The track's USD rotate-op curve (:class:`quatanim.io.usd.angles.AuthoredAngles`) if it still has it."""
    curve = track.source.get("usd_angles")
    return curve if curve is not None and curve.describes(track) else None


def _curve_turns(curve: Any) -> np.ndarray:
    """Degrees turned along a rotate op's curve between consecutive keys, shape (N - 1,).

    A single-axis op turns by its angle's change, exactly. An Euler op's three angles move linearly, so
    each segment is followed in parts that change no angle by more than `_CURVE_PART_DEGREES` (at least
    `_CURVE_MIN_PARTS`, at most `_CURVE_MAX_PARTS`), and the parts' turns are summed: the turn along the
    curve, not the short way between the end keys (a full turn between two keys is 360 degrees, not 0).
    Segments are taken in chunks of at most `_CURVE_SAMPLES` parts, so memory stays bounded.
    """
    values = np.asarray(curve.values)
    if values.ndim == 1:
        return np.abs(np.diff(values))
    change = np.abs(np.diff(values, axis=0)).max(axis=1)
    with np.errstate(invalid="ignore"):
        parts = np.clip(np.ceil(change / _CURVE_PART_DEGREES), _CURVE_MIN_PARTS, _CURVE_MAX_PARTS)
    parts = np.where(np.isfinite(parts), parts, _CURVE_MAX_PARTS).astype(np.int64)
    turns = np.empty(parts.shape[0])
    per_chunk = max(1, _CURVE_SAMPLES // _CURVE_MAX_PARTS)
    for low in range(0, parts.shape[0], per_chunk):  # chunks of segments, not a loop per key
        high = min(low + per_chunk, parts.shape[0])
        counts = parts[low:high]
        segment = np.repeat(np.arange(low, high), counts)
        starts = np.repeat(np.cumsum(counts) - counts, counts)
        u0 = (np.arange(segment.shape[0]) - starts) / counts.repeat(counts)
        u1 = u0 + 1.0 / counts.repeat(counts)
        delta = values[segment + 1] - values[segment]
        begin = curve.rotations(values[segment] + delta * u0[:, None])
        end = curve.rotations(values[segment] + delta * u1[:, None])
        turns[low:high] = np.bincount(segment - low, weights=quat.angle(begin, end), minlength=high - low)
    return np.degrees(turns)


def _holds(track: Track) -> list[dict[str, Any]]:
    """One note per run of identical keys (every channel equal to the key before)."""
    n = len(track)
    if n < 2:
        return []
    same = np.ones(n - 1, dtype=bool)
    curve = _angle_curve(track)
    if curve is not None:  # the op's angles: 0 and 360 degrees are the same pose, but a turn apart
        same &= _curve_turns(curve) <= math.degrees(_SAME_ANGLE)
    elif track.rotations is not None:
        same &= quat.angle(track.rotations[:-1], track.rotations[1:]) <= _SAME_ANGLE
    for values in (track.translations, track.scales):
        if values is not None:
            # Equal to rounding: bakes that round-trip through float32 or matrices jitter in the last bits.
            tolerance = _SAME_RELATIVE * np.maximum(1.0, np.abs(values[1:]))
            same &= np.all(np.abs(values[1:] - values[:-1]) <= tolerance, axis=1)
    times = _times(track)
    notes = []
    for first, last in _runs(same):
        # same[i] says key i + 1 equals key i, so the run covers keys first .. last + 1.
        keys = [int(first), int(last) + 1]
        if keys == [0, n - 1]:
            message = f"all {n} keys hold one pose: the track is static"
        else:
            message = (f"keys {keys[0]}\u2013{keys[1]} hold one pose "
                       f"(t {_fmt(times[keys[0]])} .. {_fmt(times[keys[1]])})")
        notes.append(_finding("hold", message, "note", keys=keys, count=keys[1] - keys[0] + 1))
    return notes


def _key_list(indices: np.ndarray, limit: int = 5) -> str:
    shown = ", ".join(str(int(k)) for k in indices[:limit])
    return shown + (", ..." if indices.size > limit else "")


def _rotation_report(track: Track, q: np.ndarray, tcps: float, entry: dict[str, Any]) -> list[dict[str, Any]]:
    """Fill in the rotation statistics of `entry` from `track`'s rotations `q`; return the findings."""
    times = _times(track)
    findings = []
    deviation = np.abs(np.asarray(track.rotation_norms) - 1.0)
    non_unit = np.flatnonzero(deviation > UNIT_TOLERANCE)
    entry["non_unit_keys"] = int(non_unit.size)
    entry["worst_norm_deviation"] = float(deviation.max())
    entry["hemisphere_flips"] = 0
    if non_unit.size:
        worst = int(np.argmax(deviation))
        findings.append(_finding(
            "non-unit", f"{non_unit.size} key(s) are not unit quaternions (keys {_key_list(non_unit)}; worst "
            f"|norm - 1| = {deviation[worst]:.3g} at key {worst}); they are read as normalized",
            keys=[int(non_unit[0]), int(non_unit[-1])], count=int(non_unit.size)))
    if len(track) < 2:
        return findings
    curve = _angle_curve(track)
    if curve is not None:
        _steps(entry, _curve_turns(curve), times, tcps)  # along the curve: no half turn is ambiguous
        return findings
    flips = np.flatnonzero(np.einsum("ij,ij->i", q[1:], q[:-1]) < 0) + 1
    steps = np.degrees(quat.angle(q[:-1], q[1:]))
    entry["hemisphere_flips"] = int(flips.size)
    _steps(entry, steps, times, tcps)
    large = np.flatnonzero(steps > NEAR_HALF_TURN_DEGREES)
    for k in large[:_MAX_LISTED]:
        findings.append(_finding(
            "large-step", f"keys {k} and {k + 1} are {steps[k]:.1f} degrees apart: the direction of the turn is "
            "ambiguous; add a key in between", keys=[int(k), int(k) + 1], degrees=float(steps[k])))
    if large.size > _MAX_LISTED:
        rest = large[_MAX_LISTED:]
        findings.append(_finding(
            "large-step", f"{rest.size} more pair(s) of keys are over {NEAR_HALF_TURN_DEGREES:g} degrees apart "
            f"(starting at keys {_key_list(rest)})", keys=[int(rest[0]), int(rest[-1]) + 1], count=int(rest.size)))
    if flips.size:
        findings.append(_finding(
            "sign-flip", f"{flips.size} key(s) have the opposite sign of the key before (keys {_key_list(flips)}); "
            "resampling makes the output sign-continuous, other tools may spin the long way",
            keys=[int(flips[0]), int(flips[-1])], count=int(flips.size)))
    findings.extend(_squad_controls(times, q))
    return findings


def _steps(entry: dict[str, Any], steps: np.ndarray, times: np.ndarray, tcps: float) -> None:
    speeds = steps / np.diff(times)
    largest, fastest = int(np.argmax(steps)), int(np.argmax(speeds))
    entry["largest_step"] = {"degrees": float(steps[largest]), "keys": [largest, largest + 1]}
    entry["highest_angular_speed"] = {
        "degrees_per_time_code": float(speeds[fastest]),
        "degrees_per_second": float(speeds[fastest] * tcps),
        "keys": [fastest, fastest + 1],
    }


def _squad_controls(times: np.ndarray, q: np.ndarray) -> list[dict[str, Any]]:
    """Keys whose SQUAD control lies more than 90° from the key (:func:`~quatanim.interpolate.squad_control_warnings`).

    There the curve swings the long way round between keys (very uneven key
    spacing while turning fast), and past a half turn of the control even
    Shoemake's definition loses C1 at the key.
    """
    from .interpolate import squad_control_warnings

    bad = squad_control_warnings(times, q)
    if not bad.size:
        return []
    shown = ", ".join(str(int(k)) for k in bad[:10]) + (", ..." if bad.size > 10 else "")
    return [_finding(
        "squad-control", f"squad's control points lie more than 90° from {bad.size} key(s) ({shown}): squad "
        "swings the long way round there; use slerp or spline, or add keys / even out their spacing",
        keys=[int(bad[0]), int(bad[-1])], count=int(bad.size), key_indices=[int(k) for k in bad])]


def _vector_report(track: Track, entry: dict[str, Any]) -> list[dict[str, Any]]:
    """Ranges of the translation and scale channels; findings for non-positive scales."""
    findings = []
    for channel in ("translations", "scales"):
        values = getattr(track, channel)
        if values is not None:
            entry[f"{channel}_range"] = {"min": values.min(axis=0).tolist(), "max": values.max(axis=0).tolist()}
    if track.scales is not None:
        bad = np.flatnonzero(np.any(track.scales <= 0, axis=1))
        if bad.size:
            findings.append(_finding(
                "non-positive-scale", f"{bad.size} key(s) have a zero or negative scale component (keys "
                f"{_key_list(bad)}): a collapse or a mirror", keys=[int(bad[0]), int(bad[-1])], count=int(bad.size)))
    return findings


def _outside_range(track: Track, stage_range: tuple[float, float] | None) -> list[dict[str, Any]]:
    if stage_range is None or not stage_range[0] <= stage_range[1]:
        return []  # no range, or one no grid can use (start after end, NaN): the stage line shows it
    first, last = stage_range
    times = _times(track)
    outside = np.flatnonzero((times < first) | (times > last))
    if not outside.size:
        return []
    times = times[outside]
    span = _fmt(times[0]) if times.size == 1 else f"{_fmt(times[0])} .. {_fmt(times[-1])}"
    return [_finding(
        "outside-stage-range", f"{outside.size} of {len(track)} keys (t {span}) lie "
        f"outside the stage's range {_fmt(first)} .. {_fmt(last)}: a default resample leaves them out; "
        "give `start`/`end` to include them", keys=[int(outside[0]), int(outside[-1])], count=int(outside.size))]


def _track_report(track: Track, tcps: float, stage_range: tuple[float, float] | None) -> dict[str, Any]:
    times = _times(track)
    entry: dict[str, Any] = {
        "name": track.name,
        "keys": len(track),
        "channels": [c for c in _CHANNELS if getattr(track, c) is not None],
        "time_range": [float(times[0]), float(times[-1])],
        "seconds": [float(times[0]) / tcps, float(times[-1]) / tcps],
    }
    curve = _angle_curve(track)
    if curve is not None:
        entry["rotation_curve"] = curve.label
    findings = _outside_range(track, stage_range)
    if track.rotations is not None:
        findings += _rotation_report(track, track.rotations, tcps, entry)
    findings += _vector_report(track, entry)
    findings += _holds(track)
    entry["warnings"] = sorted(findings, key=lambda f: CODES.index(f["code"]))
    return entry


def _stage(animation: Animation) -> dict[str, float]:
    """The file's own timing, as far as its reader recorded it."""
    source, stage = animation.source, {}
    time_range = source.get("time_range")
    if time_range is not None and len(time_range) == 2:
        stage["start_time_code"], stage["end_time_code"] = (float(t) for t in time_range)
    fps = source.get("frames_per_second")
    if fps:
        stage["frames_per_second"] = float(fps)
    if stage:
        stage["time_codes_per_second"] = animation.time_codes_per_second
    return stage


def report(animation: Animation, path: str | None = None) -> dict[str, Any]:
    """A JSON-ready report of `animation`'s tracks and what is wrong with their keys.

    Parameters
    ----------
    animation : Animation
    path : str, optional
        Recorded as ``"file"``.

    Returns
    -------
    dict
        ``time_codes_per_second``; ``stage`` (``start_time_code``,
        ``end_time_code``, ``frames_per_second``, ``time_codes_per_second``; as
        far as the reader knows them); ``tracks``, each with its key count,
        channels, time range in time codes and seconds, rotation statistics
        (hemisphere flips, non-unit keys, largest step and highest angular
        speed between keys), translation and scale ranges, and ``warnings``
        (records with a stable ``code``, see the module docstring).
    """
    tcps = animation.time_codes_per_second
    stage = _stage(animation)
    stage_range = (stage["start_time_code"], stage["end_time_code"]) if "start_time_code" in stage else None
    out: dict[str, Any] = {"time_codes_per_second": tcps}
    if stage:
        out["stage"] = stage
    out["tracks"] = [_track_report(t, tcps, stage_range) for t in animation.tracks]
    if "clip" in animation.source:
        out = {"clip": str(animation.source["clip"]), **out}
    if path is not None:
        out = {"file": path, **out}
    return out


def report_clips(clips: list[Animation], path: str | None = None) -> dict[str, Any]:
    """:func:`report` of each clip of a multi-clip file (glTF), under ``"clips"``.

    One clip gives its own :func:`report` (with ``"clip"``, its name); several give
    ``{"file": path, "clips": [report, ...]}``, each report with its ``"clip"``.
    """
    if len(clips) == 1:
        return report(clips[0], path)
    out: dict[str, Any] = {"clips": [report(clip) for clip in clips]}
    return out if path is None else {"file": path, **out}


def _vector(values: list[float]) -> str:
    return "(" + ", ".join(_fmt(v + 0.0) for v in values) + ")"  # + 0.0 prints -0 as 0


def _format_stage(stage: dict[str, float]) -> str:
    parts = []
    if "start_time_code" in stage:
        parts.append(f"start {_fmt(stage['start_time_code'])}, end {_fmt(stage['end_time_code'])}")
    if "frames_per_second" in stage:
        parts.append(f"{_fmt(stage['frames_per_second'])} frames per second")
    parts.append(f"{_fmt(stage['time_codes_per_second'])} time codes per second")
    return "stage: " + ", ".join(parts)


def _format_track(t: dict[str, Any]) -> list[str]:
    start, end = t["time_range"]
    s0, s1 = t["seconds"]
    lines = [f"{t['name']}: {t['keys']} keys, {'+'.join(t['channels'])}, "
             f"t {_fmt(start)} .. {_fmt(end)} ({_fmt(s0)} s .. {_fmt(s1)} s)"]
    if "rotation_curve" in t:
        lines.append(f"  rotation curve: {t['rotation_curve']} (not a slerp of the keys)")
    if "rotations" in t["channels"]:
        lines.append(f"  hemisphere flips: {t['hemisphere_flips']}; non-unit keys: {t['non_unit_keys']} "
                     f"(worst |norm - 1| = {t['worst_norm_deviation']:.3g})")
        if "largest_step" in t:
            step, speed = t["largest_step"], t["highest_angular_speed"]
            lines.append(f"  largest step: {step['degrees']:.3f} deg (keys {step['keys'][0]}-{step['keys'][1]}); "
                         f"highest angular speed: {speed['degrees_per_time_code']:.4g} deg/time code = "
                         f"{speed['degrees_per_second']:.4g} deg/s (keys {speed['keys'][0]}-{speed['keys'][1]})")
    for channel in ("translations", "scales"):
        if f"{channel}_range" in t:
            low, high = t[f"{channel}_range"]["min"], t[f"{channel}_range"]["max"]
            lines.append(f"  {channel}: min {_vector(low)}, max {_vector(high)}")
    lines.extend(f"  {w['severity']}: {w['message']} [{w['code']}]" for w in t["warnings"])
    return lines


def format_report(data: dict[str, Any]) -> str:
    """The report as text: a header, the stage's timing, then one block per track (and per clip)."""
    if "clips" in data:
        return "".join(format_report({"file": data["file"], **clip} if "file" in data else clip)
                       for clip in data["clips"])
    head = f"{len(data['tracks'])} track(s), {_fmt(data['time_codes_per_second'])} time codes per second"
    where = ", ".join(part for part in (data.get("file"), f"clip {data['clip']!r}" if "clip" in data else None)
                      if part)
    lines = [f"{where}: {head}" if where else head]
    if "stage" in data:
        lines.append(_format_stage(data["stage"]))
    for t in data["tracks"]:
        lines.extend(_format_track(t))
    return "\n".join(lines) + "\n"
