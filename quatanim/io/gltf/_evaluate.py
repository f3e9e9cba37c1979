"""Evaluating glTF samplers as the specification defines them (Appendix C).

quatanim's kernels know slerp, squad, nlerp and step; glTF's ``CUBICSPLINE`` is a
different curve (Hermite on the raw components with authored tangents, normalized
afterwards for rotations), so resampling a glTF clip exactly goes through here:

- ``STEP`` holds each key until the next (quatanim's ``step`` kernel).
- ``LINEAR`` takes `method` for rotations (``slerp`` is the spec's LINEAR) and
  `translation` for translations and scales (``linear`` is the spec's).
- ``CUBICSPLINE`` is evaluated from the key values and tangents kept in the track's
  ``source["gltf"]`` record, whatever `method` says: the file defines the curve.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ... import interpolate, quat, timegrid
from ...hermitesearch import hermite
from ...errors import InvalidDataError, Location, QuatanimWarning
from ...model import Animation, Track, record_method
from ._read import CHANNELS, GltfChannel, StepCurves, keyed_at

Array = NDArray[np.float64]


class CubicSplineBakedWarning(QuatanimWarning):
    """CUBICSPLINE channels were resampled: the spec's cubic at each grid time, linear in between."""


def _cubic_channels(animation: Animation) -> list[str]:
    """``track path`` of every channel of `animation` that is still an authored CUBICSPLINE curve."""
    found = []
    for track in animation:
        record = track.source.get("gltf")
        for channel in getattr(record, "channels", ()):
            if channel.interpolation == "CUBICSPLINE" and keyed_at(track, channel.times):
                found.append(f"{track.name} {channel.path}")
    return found


def _warn_baked(channels: list[str]) -> None:
    if channels:
        named = ", ".join(channels[:3]) + (f" and {len(channels) - 3} more" if len(channels) > 3 else "")
        warnings.warn(CubicSplineBakedWarning(
            f"{len(channels)} CUBICSPLINE channel(s) are baked ({named}): the spec's cubic at each grid time, "
            "interpolated linearly in between (quatanim has no method that keeps glTF's authored tangents; "
            "resample only the other tracks to keep these as authored)"), stacklevel=3)


def cubic_spline(channel: GltfChannel, lookup: interpolate.Lookup) -> Array:
    """The glTF cubic Hermite spline of `channel` at the samples of `lookup`, shape (M, k).

    ``p(t) = (2s³ - 3s² + 1) v_k + t_d (s³ - 2s² + s) b_k + (-2s³ + 3s²) v_{k+1} + t_d (s³ - s²) a_{k+1}``
    with ``t_d`` the key spacing and ``s`` the position in the segment.
    """
    values = channel.values
    a = channel.in_tangents if channel.in_tangents is not None else values  # both are set for CUBICSPLINE
    b = channel.out_tangents if channel.out_tangents is not None else values
    seg = lookup.segment
    nxt = np.minimum(seg + 1, values.shape[0] - 1)
    spans = np.concatenate([np.diff(channel.times), [0.0]]).take(seg)[:, None]
    return hermite(values.take(seg, axis=0), b.take(seg, axis=0), values.take(nxt, axis=0), a.take(nxt, axis=0),
                   spans, lookup.u[:, None])


def _record_matches(track: Track, channel: GltfChannel) -> bool:
    """The record still describes this track's keys (not a resampled or edited copy)."""
    return keyed_at(track, channel.times)


def _sample_channel(track: Track, attribute: str, channel: GltfChannel | None, grid: Array,
                    lookup: interpolate.Lookup, method: str, translation: str) -> Array:
    keys = getattr(track, attribute)
    key_times: Array = np.asarray(track.times)
    interpolation = channel.interpolation if channel is not None else "LINEAR"
    if interpolation == "CUBICSPLINE" and channel is not None:
        out = cubic_spline(channel, lookup)
        bad = ~np.isfinite(out).all(axis=1)
        if attribute == "rotations":
            out, norms = quat.scaled_unit(out)
            bad |= ~(norms >= quat.MIN_NORM)
        if bad.any():
            at = float(grid[np.flatnonzero(bad)[0]])
            what = "passes through a zero quaternion" if attribute == "rotations" else "is not finite"
            raise InvalidDataError(f"the CUBICSPLINE {channel.path} of samplers[{channel.sampler}] {what} at "
                                   f"t = {at:.9g} s", Location(track=track.name))
        return quat.make_continuous(out) if attribute == "rotations" else out
    if attribute == "rotations":
        kernel = "step" if interpolation == "STEP" else method
        return interpolate.sample_rotations(key_times, keys, grid, kernel, lookup=lookup)
    if interpolation == "STEP":
        return np.take(keys, lookup.segment, axis=0)
    return interpolate.sample_translations(key_times, keys, grid, translation, lookup=lookup)


def sample_track(track: Track, times: ArrayLike, method: str | None = None, extrapolate: str = "hold",
                 translation: str = "linear") -> Track:
    """:meth:`Track.sample` that follows the glTF sampler each channel came from.

    Parameters
    ----------
    track : Track
        A track read by :func:`read` (others are sampled as by :meth:`Track.sample`).
    times : array_like, shape (M,)
        Strictly increasing sample times (seconds for glTF tracks).
    method, extrapolate, translation
        As for :meth:`Track.sample`; `method` and `translation` apply to ``LINEAR`` channels only.

    Returns
    -------
    Track
        Same name, metadata and source, keyed at `times`.
    """
    method = track.method_or_own(method)
    record = track.source.get("gltf")
    if record is None:
        return track.sample(times, method, extrapolate, translation)
    grid = np.array(times, dtype=np.float64)
    if grid.ndim != 1 or grid.size == 0 or not np.isfinite(grid).all() or (np.diff(grid) <= 0).any():
        return track.sample(grid, method, extrapolate, translation)  # its validation reports the problem
    try:
        lookup = interpolate.locate(np.asarray(track.times), grid, extrapolate)
    except interpolate.OutOfRangeError as exc:
        raise InvalidDataError(str(exc), Location(track=track.name)) from None
    arrays: list[Array | None] = []
    stepped = set()
    for path in ("rotation", "translation", "scale"):
        attribute = CHANNELS[path][0]
        if getattr(track, attribute) is None:
            arrays.append(None)
            continue
        channel = record.channel(path)
        if channel is not None and not _record_matches(track, channel):
            channel = None
        arrays.append(_sample_channel(track, attribute, channel, grid, lookup, method, translation))
        kind = channel.interpolation if channel is not None else "LINEAR"
        if kind == "STEP" or (kind == "LINEAR" and path == "rotation" and method == "step"):
            stepped.add(path)
    grid.flags.writeable = False
    sampled = track._trusted(grid, *arrays)
    # Held samples of a STEP curve are a STEP curve again: the writer keeps such channels STEP.
    sampled.source.pop("gltf_step", None)
    if stepped:
        sampled.source["gltf_step"] = StepCurves(grid, frozenset(stepped))
    return sampled


def resample(animation: Animation, step: float | None = None, fps: float | None = None,
             start: float | None = None, end: float | None = None, method: str | None = None,
             extrapolate: str = "hold", translation: str = "linear", times: ArrayLike | None = None) -> Animation:
    """:meth:`Animation.resample` for a clip read from glTF: every sampler as the spec evaluates it.

    Same parameters as :meth:`Animation.resample`. Tracks without a glTF record are
    resampled by quatanim's kernels. A clip without node tracks (only morph weights) is
    returned as it is.
    """
    if not animation.tracks:
        return animation
    grid = animation.grid(step, fps, start, end) if times is None else times
    out = _resample(animation, grid, method, extrapolate, translation)
    _warn_baked(_cubic_channels(animation))
    return out


def _resample(animation: Animation, grid: ArrayLike, method: str | None, extrapolate: str,
              translation: str) -> Animation:
    if extrapolate == "cycle":
        out = _cycled(animation, np.asarray(grid, dtype=np.float64), method, translation)
    else:
        out = animation.replace_tracks(sample_track(t, grid, method, extrapolate, translation) for t in animation)
    for source, sampled in zip(animation.tracks, out.tracks, strict=True):
        record_method(sampled.source, source.method_or_own(method))
    return out


def _cycled(animation: Animation, grid: Array, method: str | None, translation: str) -> Animation:
    """``extrapolate='cycle'`` for a glTF clip: the whole clip repeats, on one clock.

    A glTF animation is played as a whole over its time range, every channel holding its end keys within it
    (the specification's clamping). So each track is evaluated as inside the clip, with ``hold``, at the grid
    times folded into the clip's range [c0, c1] -- not cycled over its own keys, which would set a channel that
    is keyed on part of the clip spinning where the clip holds it. Times inside the range stay as they are
    (c1 included); the others fold to ``c0 + (t - c0) mod (c1 - c0)``. The folded times are evaluated once,
    sorted and unique, and gathered back: no loop per period.
    """
    if grid.ndim != 1 or grid.size == 0 or not np.isfinite(grid).all() or (np.diff(grid) <= 0).any():
        return animation.replace_tracks(sample_track(t, grid, method, "cycle", translation) for t in animation)
    first, last = timegrid.key_range(t.times for t in animation.tracks)
    if not last > first:
        return animation.replace_tracks(sample_track(t, grid, method, "hold", translation) for t in animation)
    folded = interpolate.fold_into_range(grid, first, last)
    unique, back = np.unique(folded, return_inverse=True)
    tracks = []
    for track in animation.tracks:
        inside = sample_track(track, unique, method, "hold", translation)
        rotations = None if inside.rotations is None else quat.make_continuous(inside.rotations.take(back, axis=0))
        vectors = [None if v is None else v.take(back, axis=0) for v in (inside.translations, inside.scales)]
        times = grid.copy()
        times.flags.writeable = False
        sampled = inside._trusted(times, rotations, *vectors)
        stepped = sampled.source.pop("gltf_step", None)
        if stepped is not None:  # held samples of a STEP curve are still a step curve, on the whole grid
            sampled.source["gltf_step"] = StepCurves(times, stepped.paths)
        tracks.append(sampled)
    return animation.replace_tracks(tracks)


def resample_clips(clips: Sequence[Animation], tracks: Sequence[str] = (), step: float | None = None,
                   fps: float | None = None, start: float | None = None, end: float | None = None,
                   method: str | None = None, extrapolate: str = "hold",
                   translation: str = "linear") -> list[Animation]:
    """Resample every clip on its own grid over its own key range (glTF -> glTF).

    Parameters
    ----------
    clips : sequence of Animation
        From :func:`read_clips`.
    tracks : sequence of str, optional
        Glob patterns: only matching tracks are resampled; the channels of the
        others stay as authored when the clips are written back.
    step, fps, start, end, method, extrapolate, translation
        As for :func:`resample`, applied to each clip. The default range is the
        clip's whole key range, even when `tracks` selects some of its tracks.
        Clips with no (matching) tracks are returned without tracks.

    Raises
    ------
    InvalidDataError
        If `tracks` matches no track of any clip.
    """
    out = []
    baked: list[str] = []
    matched = False
    for clip in clips:
        chosen = clip.select(tracks) if tracks else clip
        matched = matched or bool(chosen.tracks)
        if not chosen.tracks:
            out.append(chosen)
            continue
        # A glTF animation has one clock: its grid spans all its channels, selected or not.
        grid = clip.grid(step, fps, start, end)
        out.append(_resample(chosen, grid, method, extrapolate, translation))
        baked += _cubic_channels(chosen)
    if tracks and not matched:
        raise InvalidDataError(f"no track matches {', '.join(map(repr, tracks))} in any animation")
    _warn_baked(baked)
    return out
