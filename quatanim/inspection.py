"""What is in an animation, and what is wrong with its keys (``quatanim inspect``)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from . import quat
from .model import Animation, Track

__all__ = ["NEAR_HALF_TURN_DEGREES", "UNIT_TOLERANCE", "format_report", "report"]

#: A step between keys above this is nearly a half turn: which way it turns is ambiguous.
NEAR_HALF_TURN_DEGREES = 170.0
#: Keys whose norm differs from 1 by more than this count as non-unit.
UNIT_TOLERANCE = 1e-6


def _track_report(track: Track, tcps: float) -> dict[str, Any]:
    times = track.times
    channels = [c for c in ("rotations", "translations") if getattr(track, c) is not None]
    entry: dict[str, Any] = {
        "name": track.name,
        "keys": len(track),
        "channels": channels,
        "time_range": [float(times[0]), float(times[-1])],
        "seconds": [float(times[0]) / tcps, float(times[-1]) / tcps],
        "warnings": [],
    }
    if track.rotations is not None:
        q = track.rotations
        deviation = np.abs(track.rotation_norms - 1.0)
        entry["non_unit_keys"] = int(np.count_nonzero(deviation > UNIT_TOLERANCE))
        entry["worst_norm_deviation"] = float(deviation.max())
        if len(track) > 1:
            dots = np.einsum("ij,ij->i", q[1:], q[:-1])
            flips = np.flatnonzero(dots < 0)
            steps = np.degrees(quat.angle(q[:-1], q[1:]))
            speeds = steps / np.diff(times)
            largest = int(np.argmax(steps))
            fastest = int(np.argmax(speeds))
            entry["hemisphere_flips"] = int(flips.size)
            entry["largest_step"] = {"degrees": float(steps[largest]), "keys": [largest, largest + 1]}
            entry["highest_angular_speed"] = {
                "degrees_per_time_code": float(speeds[fastest]),
                "degrees_per_second": float(speeds[fastest] * tcps),
                "keys": [fastest, fastest + 1],
            }
            for k in np.flatnonzero(steps > NEAR_HALF_TURN_DEGREES):
                entry["warnings"].append(
                    f"keys {k} and {k + 1} are {steps[k]:.1f} degrees apart: the direction of the turn is "
                    "ambiguous; add a key in between"
                )
        else:
            entry["hemisphere_flips"] = 0
    if len(track) > 1:
        same = np.ones(len(track) - 1, dtype=bool)
        if track.rotations is not None:
            same &= quat.angle(track.rotations[:-1], track.rotations[1:]) <= 1e-12
        if track.translations is not None:
            same &= np.all(track.translations[1:] == track.translations[:-1], axis=1)
        for k in np.flatnonzero(same):
            entry["warnings"].append(f"keys {k} and {k + 1} are duplicates (the same value at times {times[k]:g} and {times[k + 1]:g})")
    return entry


def report(animation: Animation, path: str | None = None) -> dict[str, Any]:
    """A JSON-ready report: per track the key count, time range (time codes and
    seconds), channels, hemisphere flips, non-unit keys, largest step and highest
    angular speed between keys, and warnings (near half turns, duplicate keys)."""
    tcps = animation.time_codes_per_second
    out: dict[str, Any] = {"time_codes_per_second": tcps,
                           "tracks": [_track_report(t, tcps) for t in animation.tracks]}
    if path is not None:
        out = {"file": path, **out}
    return out


def _fmt(value: float) -> str:
    return f"{value:.6g}" if math.isfinite(value) else str(value)


def format_report(data: dict[str, Any]) -> str:
    """The report as text, one block per track."""
    lines = []
    head = f"{len(data['tracks'])} track(s), {_fmt(data['time_codes_per_second'])} time codes per second"
    lines.append(f"{data['file']}: {head}" if "file" in data else head)
    for t in data["tracks"]:
        start, end = t["time_range"]
        s0, s1 = t["seconds"]
        lines.append(f"{t['name']}: {t['keys']} keys, {'+'.join(t['channels'])}, "
                     f"t {_fmt(start)} .. {_fmt(end)} ({_fmt(s0)} s .. {_fmt(s1)} s)")
        if "rotations" in t["channels"]:
            lines.append(f"  hemisphere flips: {t['hemisphere_flips']}; non-unit keys: {t['non_unit_keys']} "
                         f"(worst |norm - 1| = {t['worst_norm_deviation']:.3g})")
            if "largest_step" in t:
                step, speed = t["largest_step"], t["highest_angular_speed"]
                lines.append(f"  largest step: {step['degrees']:.3f} deg (keys {step['keys'][0]}-{step['keys'][1]}); "
                             f"highest angular speed: {speed['degrees_per_time_code']:.4g} deg/time code = "
                             f"{speed['degrees_per_second']:.4g} deg/s (keys {speed['keys'][0]}-{speed['keys'][1]})")
        for warning in t["warnings"]:
            lines.append(f"  warning: {warning}")
    return "\n".join(lines) + "\n"
