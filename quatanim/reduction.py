"""Keyframe reduction with a guaranteed error bound: dense curves -> the fewest input keys.

The kept keys are input keys with their values unchanged; the first and last key
are always kept, except that a track whose every channel stays within tolerance
of its first key becomes that one key. For every track and every input key time
``t_k``, the reduced track sampled with :meth:`Track.sample` and the chosen
`method` stays within

* `max_angle` of the input rotation (radians, the rotation angle between the
  two, sign-insensitive),
* `max_distance` of the input translation (Euclidean),
* `max_scale` of the input scale (absolute, per axis).

Translations and scales are interpolated linearly, as ``Track.sample`` does by
default (also under ``step``, which applies to rotations only). A track's
channels share one ``times`` array, so a key is kept when any channel needs it.

The search (:mod:`quatanim.keysearch`) is exact for ``slerp`` and ``step``: the
key count is the fewest under the bound, and each track's report says whether
that is proven. For ``squad`` the search is :mod:`quatanim.squadsearch` (candidate keys,
a dynamic programme and refinement, not proven minimal).

``cubicspline`` (glTF output only) is glTF's CUBICSPLINE for every channel, with
tangents that quatanim chooses; its search and its measure, on the curve as glTF
stores it, are in :mod:`quatanim.hermitesearch`.

The bound at the input key times is the curve's error only when the source curve
between its keys is the one the search assumes. A track whose rotations are an
authored step curve (glTF ``STEP``, JSON ``step``) is therefore reduced with ``step``
whatever `method` is, and a track with a glTF ``CUBICSPLINE`` channel or a ``STEP``
translation or scale is kept with every key, as authored, and named in one
:class:`AuthoredCurveKeptWarning` (see :func:`reduce_animation`).

Finally the result is checked against every input key with the interpolation
kernels themselves (:meth:`Track.sample`). Any key that rounding put over the
bound is put back (this converges: with every key kept the error is zero), so
the bound always holds.

Given the output `format` (as :func:`reduce_file` always gives it), the check is
made once more on the curve as that file will hold it: the kept keys' times and
values rounded the way its writer stores them (:func:`quatanim.io.stored`: glTF
float32 seconds and values, USD each attribute's own type), evaluated at the
exact float64 input key times and compared with the float64 input. Skipped keys
over the bound are put back; a kept key that is over the bound by its own
rounding cannot be helped by more keys, and is refused (the bound is finer than
the format can store).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace
from collections.abc import Callable, Mapping
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from . import hermitesearch, interpolate, keysearch, quat, squadsearch
from .choices import CUBICSPLINE, REDUCE_CHOICES, REDUCE_METHODS
from .errors import InvalidDataError, Location, OptionError, QuatanimWarning
from .keysearch import axis_errors, distances, rotation_errors
from .model import Animation, Track

__all__ = [
    "DEFAULT_MAX_ANGLE",
    "DEFAULT_MAX_DISTANCE",
    "DEFAULT_MAX_SCALE",
    "METHODS",
    "AuthoredCurveKeptWarning",
    "Reduction",
    "TrackReduction",
    "authored_curve",
    "reduce",
    "reduce_animation",
    "reduce_track",
]

Array = NDArray[np.float64]
Index = NDArray[np.intp]

METHODS = REDUCE_CHOICES
DEFAULT_MAX_ANGLE = math.radians(0.01)
DEFAULT_MAX_DISTANCE = 1e-4
DEFAULT_MAX_SCALE = 1e-4

Tolerances = keysearch.Bounds
#: A format's evaluation of a stored track at times (its time codes): channel -> values.
Resolver = Callable[[Track, Array], dict[str, Array]]


@dataclass(frozen=True)
class TrackReduction:
    """What reducing one track did: a plain, picklable record.

    Attributes
    ----------
    name : str
    keys_in, keys_out : int
        Input keys, and the keys the output holds: the kept ones, or for the joints of one UsdSkel
        SkelAnimation (``format`` USD), the time samples they share.
    max_angle : float
        Worst rotation error over the input key times, radians (0 without rotations).
    max_angle_time : float or None
        The input key time where it occurs.
    max_distance, max_scale : float
        Worst translation (Euclidean) and scale (per axis) errors.
    max_distance_time, max_scale_time : float or None
    minimal : bool
        True when the key count is proven to be the fewest under the bound for
        this method (slerp, step); False when it comes from a heuristic search
        (squad, very long segments).
    clip : str or None
        The clip the track belongs to, when a multi-clip file (glTF) was reduced clip by clip.
    method : str or None
        The method this track was reduced with, where it is not the one asked for: ``'step'`` for a
        track whose rotations are an authored step curve (see :func:`reduce_animation`).
    authored : str or None
        How and why the track was kept with every key, unchanged, because its authored curve cannot
        be measured (``'as authored: CUBICSPLINE rotation'``); None for a reduced track.
    """

    name: str
    keys_in: int
    keys_out: int
    max_angle: float
    max_angle_time: float | None
    max_distance: float
    max_distance_time: float | None
    max_scale: float
    max_scale_time: float | None
    minimal: bool
    clip: str | None = None
    method: str | None = None
    authored: str | None = None

    @property
    def ratio(self) -> float:
        """Kept keys over input keys."""
        return self.keys_out / self.keys_in

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready fields (angles in degrees as well as radians; ``clip`` where there is one)."""
        return {
            **({} if self.clip is None else {"clip": self.clip}), "name": self.name, "keys_in": self.keys_in,
            "keys_out": self.keys_out, "ratio": self.ratio,
            "max_angle": self.max_angle, "max_angle_degrees": math.degrees(self.max_angle),
            "max_angle_time": self.max_angle_time, "max_distance": self.max_distance,
            "max_distance_time": self.max_distance_time, "max_scale": self.max_scale,
            "max_scale_time": self.max_scale_time, "minimal": self.minimal,
            **({} if self.method is None else {"method": self.method}),
            **({} if self.authored is None else {"kept_as_authored": self.authored}),
        }


@dataclass(frozen=True)
class Reduction:
    """The reduced animation and one :class:`TrackReduction` per track.

    From a multi-clip file into a multi-clip one (glTF), `clips` holds every reduced
    clip (`animation` is the first) and `tracks` the reports of all their tracks.
    """

    animation: Animation
    tracks: tuple[TrackReduction, ...]
    method: str
    tolerances: Tolerances
    clips: tuple[Animation, ...] = ()

    @property
    def keys_in(self) -> int:
        return sum(t.keys_in for t in self.tracks)

    @property
    def keys_out(self) -> int:
        return sum(t.keys_out for t in self.tracks)

    def as_dict(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "max_angle": self.tolerances.angle, "max_angle_degrees": math.degrees(self.tolerances.angle),
            "max_distance": self.tolerances.distance, "max_scale": self.tolerances.scale,
            "keys_in": self.keys_in, "keys_out": self.keys_out,
            "ratio": self.keys_out / self.keys_in if self.keys_in else 1.0,
            "tracks": [t.as_dict() for t in self.tracks],
        }


# --- validation ------------------------------------------------------------------------------


def _tolerance(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise OptionError(f"Expected `{name}` to be a number, got {value!r}.", name)
    value = float(value)
    if not (math.isfinite(value) and value >= 0):
        raise OptionError(f"Expected `{name}` to be a finite number >= 0, got {value!r}.", name)
    return value


def _check_method(method: Any) -> str:
    if method not in METHODS:
        raise OptionError(f"Expected `method` to be one of {', '.join(map(repr, METHODS))}, got {method!r}.",
                          "method")
    return method


def tolerances(max_angle: float, max_distance: float, max_scale: float) -> Tolerances:
    """Validated tolerances; raises OptionError naming the parameter."""
    return Tolerances(_tolerance(max_angle, "max_angle"), _tolerance(max_distance, "max_distance"),
                      _tolerance(max_scale, "max_scale"))


# --- one track -------------------------------------------------------------------------------


def _arrays(track: Track) -> tuple[Array, Array | None, Array | None, Array | None]:
    return np.asarray(track.times), track.rotations, track.translations, track.scales


def _subset(track: Track, kept: Index, method: str) -> Track:
    def pick(values: Array | None) -> Array | None:
        return None if values is None else values[kept]  # a fresh array: indexing by an index array copies

    rotations = pick(track.rotations)
    if rotations is not None and method != CUBICSPLINE:
        # The same rotations, signs chosen so that the written keys are sign-continuous (as every output
        # stream is); cubicspline keeps the signs its tangents were taken with (its record).
        quat.make_continuous_in_place(rotations)
    # Rows of a validated track: no need to validate them again.
    reduced = track._trusted(np.asarray(track.times)[kept], rotations, pick(track.translations),
                             pick(track.scales))
    reduced.source["interpolation"] = method
    return reduced


def _select(tracks: tuple[Track, ...], everything: keysearch.Batch, tol: Tolerances,
            method: str) -> tuple[Index, NDArray[np.bool_]]:
    """Kept keys (indices into `everything`, sorted) and per track whether the count is proven minimal."""
    constant = keysearch.holds_first_key(everything, tol)
    firsts = everything.firsts
    sizes = np.diff(np.append(firsts, everything.times.size))
    minimal = np.ones(len(tracks), dtype=bool)
    parts = [firsts[constant]]  # a constant track is its first key
    short = ~constant & (sizes <= 2)
    parts += [firsts[short], (firsts + sizes - 1)[short & (sizes == 2)]]
    searched = np.flatnonzero(~constant & ~short)
    if method == "squad":
        parts.append(squadsearch.search_tracks(everything, searched, tol))
        minimal[searched] = False
    elif searched.size:
        batch = everything.subset(searched)
        kept, proven = keysearch.search(batch, tol, method)
        # Back from the searched tracks' numbering to everything's.
        shift = np.repeat(firsts[searched] - batch.firsts, np.diff(np.append(batch.firsts, batch.times.size)))
        parts.append(kept + shift[kept])
        minimal[searched] = proven
    chosen = np.zeros(everything.times.size, dtype=bool)  # sorted by a mask: cheaper than a sort
    for part in parts:
        chosen[part] = True
    return np.flatnonzero(chosen), minimal


@dataclass(frozen=True)
class _Errors:
    angle: Array
    distance: Array
    scale: Array


def _measure(batch: keysearch.Batch, kept: Index, method: str) -> _Errors:
    """Errors of the kept keys, sampled by the interpolation kernels at every key time of `batch`.

    Each track is evaluated exactly as :meth:`Track.sample` evaluates it on its own: every
    sample's segment and offset come from its own track, and the segment after each track's
    last kept key is the kernels' degenerate one (inverse span 0), which holds that key.
    SQUAD's controls read neighbouring keys, so under ``squad`` each track is sampled alone.
    """
    n = batch.times.size
    mask = np.zeros(n, dtype=bool)
    mask[kept] = True
    segment = np.cumsum(mask) - 1  # the last kept key at or before each key (a track's first is kept)
    key_times = batch.times[kept]
    offset = batch.times - key_times[segment]
    with np.errstate(divide="ignore", invalid="ignore"):
        inverse_span = np.append(1.0 / np.diff(key_times), 0.0)
    # A track's last kept key is its last key, or its first if the track became one key.
    inverse_span[np.append(batch.last[kept[:-1]] < kept[1:], True)] = 0.0
    lookup = interpolate.Lookup(segment, offset, inverse_span, "hold")
    zero = np.zeros(n)
    angle = distance = scale = zero
    if batch.rotations is not None:
        if method == "squad":
            got = np.concatenate([_squad_samples(batch, mask, first) for first in batch.firsts])
        else:
            got = interpolate.sample_rotations(key_times, batch.rotations[kept], batch.times, method, lookup=lookup)
        angle = rotation_errors(got, batch.rotations)
    if batch.translations is not None:
        got = interpolate.sample_translations(key_times, batch.translations[kept], batch.times, lookup=lookup)
        distance = distances(got, batch.translations)
    if batch.scales is not None:
        got = interpolate.sample_translations(key_times, batch.scales[kept], batch.times, lookup=lookup)
        scale = axis_errors(got, batch.scales)
    return _Errors(angle, distance, scale)


def _squad_samples(batch: keysearch.Batch, mask: NDArray[np.bool_], first: int) -> Array:
    rows = slice(first, int(batch.last[first]) + 1)
    own = np.flatnonzero(mask[rows]) + first
    rotations = np.asarray(batch.rotations)
    return interpolate.sample_rotations(batch.times[own], rotations[own], batch.times[rows], "squad")


def _over(errors: _Errors, tol: Tolerances) -> NDArray[np.bool_]:
    # `~(e <= tol)`: a nan error (from an overflow) is over the bound, never silently within it.
    return ~(errors.angle <= tol.angle) | ~(errors.distance <= tol.distance) | ~(errors.scale <= tol.scale)


def _loosened(tol: Tolerances) -> Tolerances:
    """The bound plus what rounding can explain; anything beyond is a bug in the search."""
    return Tolerances(tol.angle * (1 + 1e-6) + 1e-12, tol.distance * (1 + 1e-9) + 1e-12,
                      tol.scale * (1 + 1e-9) + 1e-12)


def _check_measurable(errors: _Errors, batch: keysearch.Batch, tracks: tuple[Track, ...]) -> None:
    """Refuse keys whose error is nan: float64 cannot tell whether they hold the bound."""
    bad = np.isnan(errors.angle) | np.isnan(errors.distance) | np.isnan(errors.scale)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        number = int(np.searchsorted(batch.firsts, row, side="right")) - 1
        raise InvalidDataError(
            "the reduction error at this key is not a number: the key values are too large for float64 "
            "arithmetic", Location(track=tracks[number].name, key=row - int(batch.firsts[number])),
        )


def _verified(batch: keysearch.Batch, kept: Index, method: str, tol: Tolerances,
              minimal: NDArray[np.bool_], tracks: tuple[Track, ...]) -> tuple[Index, _Errors]:
    """Check the kept keys against every input key; put back any that rounding pushed over the bound."""
    errors = _measure(batch, kept, method)
    over = _over(errors, tol)
    if over.any():
        _check_measurable(errors, batch, tracks)
        if _over(errors, _loosened(tol)).any():
            raise RuntimeError("reduce: the reduced keys exceed the error bound (a bug in quatanim)")
    # The search and the kernels round differently, so a key can land a hair over the bound: keep it (and split
    # half turns). This ends: with every key kept, every error is zero and no segment skips a key.
    while (back := _put_back(batch, kept, over, method)).size:
        minimal[np.searchsorted(batch.firsts, back, side="right") - 1] = False
        kept = np.union1d(kept, back)
        errors = _measure(batch, kept, method)
        over = _over(errors, tol)
        if over.any():
            _check_measurable(errors, batch, tracks)
    return kept, errors


def _put_back(batch: keysearch.Batch, kept: Index, over: NDArray[np.bool_], method: str) -> Index:
    """The keys to keep as well: those over the bound, and the middle of each kept half turn (step holds: none)."""
    halves = np.empty(0, dtype=np.intp) if method == "step" else _half_turns(batch, kept)
    return np.union1d(np.flatnonzero(over), halves)


#: A kept rotation segment that skips keys must turn visibly less than 180 degrees: at 180 the two shortest
#: paths tie, and the signs a reader sees decide between them (float32 storage moves |dot| by about 1e-7).
MIN_SEGMENT_DOT = 1e-5


def _half_turns(batch: keysearch.Batch, kept: Index) -> Index:
    """The middle input key of each kept segment that skips keys and turns by about 180 degrees."""
    if batch.rotations is None or kept.size < 2:
        return np.empty(0, dtype=np.intp)
    a, b = kept[:-1], kept[1:]
    spans = (b - a >= 2) & (batch.last[a] == batch.last[b])  # within one track
    a, b = a[spans], b[spans]
    dots = np.abs(np.einsum("nd,nd->n", batch.rotations[a], batch.rotations[b]))
    tied = dots < MIN_SEGMENT_DOT
    return np.asarray((a[tied] + b[tied]) // 2, dtype=np.intp)


def _eval_times(times: Array, time_codes_per_second: float, held: Animation) -> Array:
    """Input key times in the time base of the file's curve `held` (seconds for glTF), float64."""
    if held.time_codes_per_second == time_codes_per_second:
        return times
    seconds = times / time_codes_per_second
    return seconds if held.time_codes_per_second == 1 else seconds * held.time_codes_per_second


def _stored_errors(batch: keysearch.Batch, held: Animation, method: str, time_codes_per_second: float,
                   resolve: Resolver | None) -> _Errors:
    """Errors of the file's curve `held` (one track per batch track) at every input key time of `batch`.

    Each stored track is evaluated at the exact float64 input key times, holding its end
    keys outside its (rounded) key range, as glTF and USD do: by the format's own `resolve`
    (USD: pxr's arithmetic) or else by :meth:`Track.sample`, rounded as the reader hands
    values out (``source["resolves"]``: glTF runtimes' float32).
    """
    n = batch.times.size
    errors = _Errors(np.zeros(n), np.zeros(n), np.zeros(n))
    bounds = np.append(batch.firsts, n)
    for number, track in enumerate(held.tracks):
        rows = slice(int(bounds[number]), int(bounds[number + 1]))
        at = _eval_times(batch.times[rows], time_codes_per_second, held)
        if resolve is not None:
            got = resolve(track, at)
        else:
            sampled = track.sample(at, method, "hold")
            resolves = track.source.get("resolves", {})
            got = {name: _resolved(getattr(sampled, name), resolves.get(name), name) for name in hermitesearch.CHANNELS
                   if getattr(sampled, name) is not None}
        for name, reference, measure, out in (("rotations", batch.rotations, rotation_errors, errors.angle),
                                              ("translations", batch.translations, distances, errors.distance),
                                              ("scales", batch.scales, axis_errors, errors.scale)):
            if name in got and reference is not None:
                out[rows] = measure(got[name], reference[rows])
    return errors


def _resolved(values: Array, dtype: str | None, name: str) -> Array:
    """Interpolated `values` as the reader hands them out: rounded to its `dtype` (None: float64)."""
    if dtype is None or dtype == "float64":
        return values
    rounded = values.astype(dtype).astype(np.float64)
    return quat.normalize(rounded) if name == "rotations" else rounded


def _refuse_stored(batch: keysearch.Batch, errors: _Errors, tol: Tolerances, tracks: tuple[Track, ...],
                   held: Animation, row: int, time_codes_per_second: float) -> None:
    """A kept key over the bound: its own stored value or time is, and keeping more keys cannot help."""
    _check_measurable(errors, batch, tracks)
    number = int(np.searchsorted(batch.firsts, row, side="right")) - 1
    channel, error, bound = next((name, float(e[row]), b) for name, e, b in (
        ("rotations", errors.angle, tol.angle), ("translations", errors.distance, tol.distance),
        ("scales", errors.scale, tol.scale)) if not e[row] <= b)
    hermitesearch.refuse_stored(held.tracks[number].source.get("storage", {"format": "the output"}),
                                float(batch.times[row]) / time_codes_per_second, channel, error, bound,
                                Location(track=tracks[number].name, key=row - int(batch.firsts[number])))


def _verified_stored(batch: keysearch.Batch, kept: Index, method: str, tol: Tolerances,
                     minimal: NDArray[np.bool_], animation: Animation, target: _Target) -> tuple[Index, _Errors]:
    """Check the curve as the output file holds it (`target`: the writer's rounding) against every input key.

    A skipped key over the bound is put back; a kept key over it is refused (see
    :func:`quatanim.hermitesearch.refuse_stored`). This ends: each round keeps more keys.
    """
    tracks = animation.tracks
    tcps = animation.time_codes_per_second
    bounds = np.append(batch.firsts, batch.times.size)
    while True:
        cuts = np.searchsorted(kept, bounds)
        held = target.hold(animation.replace_tracks(
            [_subset(track, kept[cuts[number]:cuts[number + 1]] - bounds[number], method)
             for number, track in enumerate(tracks)]))
        errors = _stored_errors(batch, held, method, tcps, target.resolve)
        over = _over(errors, tol)
        stuck = np.intersect1d(np.flatnonzero(over), kept)
        if stuck.size:
            _refuse_stored(batch, errors, tol, tracks, held, int(stuck[0]), tcps)
        back = _put_back(batch, kept, over, method)  # put back keys can leave a shorter half turn: split it too
        if not back.size:
            return kept, errors
        minimal[np.searchsorted(batch.firsts, back, side="right") - 1] = False
        kept = np.union1d(kept, back)


def _worst(values: Array, batch: keysearch.Batch) -> tuple[list[float], list[float | None]]:
    """Per track: the largest of `values` and the first key time where it occurs (None where all are 0)."""
    if not values.any():  # a channel no track has, or no error anywhere
        return [0.0] * batch.firsts.size, [None] * batch.firsts.size
    worst = np.maximum.reduceat(values, batch.firsts)
    sizes = batch.sizes
    rows = np.arange(values.size)
    # np.argmax's choice among equal maxima: the first.
    where = np.minimum.reduceat(np.where(values == np.repeat(worst, sizes), rows, values.size), batch.firsts)
    times = batch.times[where].tolist()
    return worst.tolist(), [None if w == 0 else t for w, t in zip(worst.tolist(), times, strict=True)]


def _reports(tracks: tuple[Track, ...], batch: keysearch.Batch, kept: Index, errors: _Errors,
             minimal: NDArray[np.bool_], groups: list[list[int]]) -> list[TrackReduction]:
    worst = [_worst(values, batch) for values in (errors.angle, errors.distance, errors.scale)]
    kept_per_track = _written_counts(batch, kept, groups)
    return [TrackReduction(track.name, len(track), kept_per_track[number], worst[0][0][number], worst[0][1][number],
                           worst[1][0][number], worst[1][1][number], worst[2][0][number], worst[2][1][number],
                           bool(minimal[number]))
            for number, track in enumerate(tracks)]


def reduce_track(
    track: Track, *, max_angle: float = DEFAULT_MAX_ANGLE, max_distance: float = DEFAULT_MAX_DISTANCE,
    max_scale: float = DEFAULT_MAX_SCALE, method: str = "slerp",
) -> tuple[Track, TrackReduction]:
    """Reduce one track to the fewest of its keys that stay within the tolerances.

    Parameters
    ----------
    track : Track
        N keys.
    max_angle, max_distance, max_scale, method
        As for :func:`reduce`.

    Returns
    -------
    reduced : Track
        M <= N of the input keys, values unchanged; ``source["interpolation"]``
        records `method`.
    report : TrackReduction

    Raises
    ------
    OptionError
        If a tolerance is negative or not finite, or `method` is unknown.
    """
    result = reduce_animation(Animation([track]), max_angle=max_angle, max_distance=max_distance,
                              max_scale=max_scale, method=method)
    return result.animation.tracks[0], result.tracks[0]


# --- animations --------------------------------------------------------------------------------


def reduce_animation(
    animation: Animation, *, max_angle: float = DEFAULT_MAX_ANGLE, max_distance: float = DEFAULT_MAX_DISTANCE,
    max_scale: float = DEFAULT_MAX_SCALE, method: str = "slerp", format: str | None = None,
    writer_options: Mapping[str, Any] | None = None,
) -> Reduction:
    """:func:`reduce`, returning the per-track reports as well (a :class:`Reduction`).

    `writer_options` are those the result will be written with (e.g. USD's
    ``frames_per_second``), which can change how `format` stores it.

    The bound is measured at the input key times, which is only the source curve's
    error when the source curve between its keys is one the reduction knows. So tracks
    whose authored curve is not the one `method` would replace are treated on their own
    (see :func:`authored_curve`):

    - a track whose rotations are a step curve (glTF ``STEP``, a JSON ``step`` track) is
      reduced with ``step`` whatever `method` is, and written as a step curve (glTF
      ``STEP``): a step curve's kept keys hold between the input keys exactly as the input
      did, so the bound at the input key times is the bound everywhere;
    - a track with a glTF ``CUBICSPLINE`` channel, or a ``STEP`` translation or scale (the
      search measures those linearly), is kept with every key, unchanged, and written as
      authored, with one :class:`AuthoredCurveKeptWarning` naming them; its report says so
      (``authored``) instead of a ratio. Reducing a Hermite curve with its authored
      tangents would need its own measure between keys, which quatanim does not have
      (``cubicspline`` measures the curve it writes, with tangents of its own, at the key
      times only).
    """
    result, kept = _reduce_by_curve(animation, method=method, max_angle=max_angle, max_distance=max_distance,
                                    max_scale=max_scale, format=format, writer_options=writer_options)
    _warn_kept(kept)
    return result


def _reduce_by_curve(animation: Animation, *, method: str, **settings: Any) -> tuple[Reduction, list[tuple[str, str]]]:
    """:func:`reduce_animation`, and the (name, why) of the tracks kept as authored (not warned of yet)."""
    tol = tolerances(settings["max_angle"], settings["max_distance"], settings["max_scale"])
    method = _check_method(method)
    format, writer_options = settings["format"], settings["writer_options"]
    kinds = [authored_curve(track, method, format) for track in animation.tracks]
    if all(kind is None for kind in kinds):
        return _reduce_uniform(animation, method=method, **settings), []
    by_kind: dict[str | None, list[int]] = {}
    for number, curve in enumerate(kinds):
        by_kind.setdefault(None if curve is None else curve[0], []).append(number)
    tracks: list[Track | None] = [None] * len(kinds)
    reports: list[TrackReduction | None] = [None] * len(kinds)
    for kind, numbers in by_kind.items():
        part = animation.replace_tracks([animation.tracks[n] for n in numbers])
        if kind == "kept":
            done: list[Track] = list(part.tracks)
            notes = [TrackReduction(t.name, len(t), len(t), 0.0, None, 0.0, None, 0.0, None, False,
                                    authored=cast(tuple[str, str], kinds[n])[1])
                     for n, t in zip(numbers, done, strict=True)]
            done = [_written_as_authored(track, format) for track in done]
        else:
            options = dict(writer_options or {})
            if kind == "step" and _family(format) == "gltf":
                options["interpolation"] = {"rotation": "STEP"}
            result = _reduce_uniform(part, method=kind or method, **{**settings, "writer_options": options})
            done = list(result.animation.tracks)
            notes = [replace(r, method="step") if kind == "step" else r for r in result.tracks]
            if kind == "step":
                done = [_written_as_step(track, format) for track in done]
        for n, track, note in zip(numbers, done, notes, strict=True):
            tracks[n], reports[n] = track, note
    kept = [(animation.tracks[n].name, cast(tuple[str, str], kinds[n])[1]) for n in by_kind.get("kept", [])]
    return Reduction(animation.replace_tracks(cast(list[Track], tracks)), tuple(cast(list[TrackReduction], reports)),
                     method, tol), kept


class AuthoredCurveKeptWarning(QuatanimWarning):
    """Tracks whose authored curve cannot be reduced with a measured bound were kept with every key."""


def _family(format: str | None) -> str | None:
    return None if format is None else output_format("-", format)


def authored_curve(track: Track, method: str, format: str | None = None) -> tuple[str, str] | None:
    """How `track`'s authored curve must be reduced: None (with `method`), ``('step', why)`` or ``('kept', why)``.

    ``step``: its rotations are an authored step curve (glTF ``STEP`` or a track whose
    ``source["interpolation"]`` is ``'step'``) and `method` is another. ``kept``: it has a glTF
    ``CUBICSPLINE`` channel or a ``STEP`` translation or scale, or it is a step curve and the
    output `format` cannot hold step keys (USD). See :func:`reduce_animation`.
    """
    record = track.source.get("gltf")
    channels = [c for c in getattr(record, "channels", ()) if np.array_equal(c.times, np.asarray(track.times))]
    family = _family(format)
    # Unchanged, the glTF writer keeps the authored samplers; another format interpolates the keys its own way.
    kept = "as authored" if family in (None, "gltf") else f"with every key, which {family} output interpolates"
    odd = [f"{c.interpolation} {c.path}" for c in channels
           if c.interpolation == "CUBICSPLINE" or (c.interpolation == "STEP" and c.path != "rotation")]
    angles = track.source.get("usd_angles")  # a USD rotate op: its angles, not its rotations, are interpolated
    if angles is not None and angles.describes(track) and not angles.is_slerp_of_its_keys():
        every = "as authored" if family in (None, "usd") else f"with every key, which {family} output interpolates"
        return ("kept", f"{every}: {angles.label}")
    if odd:
        return ("kept", f"{kept}: {', '.join(odd)}")
    stepped = track.source.get("interpolation") == "step" or any(
        c.interpolation == "STEP" and c.path == "rotation" for c in channels)
    if not stepped or method == "step":
        return None
    if family is not None and "step" not in OUTPUT_METHODS[family][0]:
        return ("kept", f"with every key: step rotations, which {family} output cannot hold")
    return ("step", "step rotations")


def _written_as_authored(track: Track, format: str | None) -> Track:
    """`track` (unchanged) marked for the glTF writer to keep every channel's authored sampler."""
    record = track.source.get("gltf")
    if _family(format) != "gltf" or record is None:
        return track
    from .io.gltf import ChannelInterpolations

    kept = track._trusted(track.times, track.rotations, track.translations, track.scales, track.rotation_norms)
    kept.source["gltf_interpolation"] = ChannelInterpolations(
        np.asarray(track.times), {c.path: c.interpolation for c in record.channels})
    return kept


def _written_as_step(track: Track, format: str | None) -> Track:
    """A track reduced with ``step`` for a file reduced with another method: its rotations written STEP."""
    if _family(format) != "gltf":
        return track
    from .io.gltf import ChannelInterpolations

    track.source["gltf_interpolation"] = ChannelInterpolations(np.asarray(track.times), {"rotation": "STEP"})
    return track


def _warn_kept(kept: list[tuple[str, str]]) -> None:
    if kept:
        named = "; ".join(f"{name} kept {why}" for name, why in kept[:3]) + (
            f"; and {len(kept) - 3} more" if len(kept) > 3 else "")
        warnings.warn(AuthoredCurveKeptWarning(
            f"{len(kept)} track(s) not reduced, their curve between keys is not one quatanim measures a reduction "
            f"against: {named}"), stacklevel=3)


def _reduce_uniform(
    animation: Animation, *, max_angle: float, max_distance: float, max_scale: float, method: str,
    format: str | None, writer_options: Mapping[str, Any] | None,
) -> Reduction:
    """:func:`reduce_animation` of tracks that are all reduced with `method`."""
    tol = tolerances(max_angle, max_distance, max_scale)
    target = _holder(format, writer_options or {})
    tracks = animation.tracks
    if not tracks:
        return Reduction(animation.replace_tracks(()), (), method, tol)
    batch = keysearch.Batch.of([_arrays(track) for track in tracks])
    # Key values near the float64 limit overflow in the error measures: an infinite error is
    # simply over the bound (the key is kept), and a nan one is refused in _verified.
    cubic = None
    groups: list[list[int]] = []
    with np.errstate(over="ignore", invalid="ignore"):
        if method == CUBICSPLINE:  # its own curve and search, measured by the glTF formula
            cubic = hermitesearch.search(batch, tol, animation.time_codes_per_second, [t.name for t in tracks])
            kept, minimal = cubic.kept, cubic.minimal.copy()
            errors = _Errors(*(cubic.errors.get(name, np.zeros(batch.times.size)) for name in hermitesearch.CHANNELS))
        else:
            kept, minimal = _select(tracks, batch, tol, method)
            groups = _time_groups(animation, format)
            if groups and method != "squad":
                kept = _shared_search(batch, kept, groups, tol, method)
                minimal[[n for group in groups for n in group]] = False
            while True:
                kept, errors = _verified(batch, kept, method, tol, minimal, tracks)
                if target is not None:
                    kept, errors = _verified_stored(batch, kept, method, tol, minimal, animation, target)
                shared = _on_shared_times(batch, kept, groups)
                if shared.size == kept.size:
                    break
                # Put back keys can break the bound elsewhere (slerp is not monotone in its keys): check again.
                minimal[np.searchsorted(batch.firsts, np.setdiff1d(shared, kept), side="right") - 1] = False
                kept = shared
    bounds = np.append(batch.firsts, batch.times.size)
    cuts = np.searchsorted(kept, bounds)
    reduced = [_subset(track, kept[cuts[number]:cuts[number + 1]] - bounds[number], method)
               for number, track in enumerate(tracks)]
    if cubic is not None:
        for number, track in enumerate(reduced):
            track.source["cubicspline"] = cubic.record(track, kept[cuts[number]:cuts[number + 1]])
    return Reduction(animation.replace_tracks(reduced), tuple(_reports(tracks, batch, kept, errors, minimal, groups)),
                     method, tol)


def _time_groups(animation: Animation, format: str | None) -> list[list[int]]:
    """Tracks the output file holds on one set of times (USD: the joints of a SkelAnimation), by index."""
    from . import io

    if format is None or output_format(io.STDIO, format) != "usd":
        return []
    from .io.usd.skel import shared_time_groups

    return shared_time_groups(animation)


def _group_times(batch: keysearch.Batch, kept: Index, group: list[int]) -> Array:
    """The union of the kept key times of the tracks in `group`: the time samples they share in the file."""
    cuts = np.searchsorted(kept, np.append(batch.firsts, batch.times.size))
    return np.unique(np.concatenate([batch.times[kept[cuts[n]:cuts[n + 1]]] for n in group]))


def _on_shared_times(batch: keysearch.Batch, kept: Index, groups: list[list[int]]) -> Index:
    """`kept` and, in each group, every track's input keys at the times any track of the group keeps.

    So that the samples a group shares are input keys with their values (not one track's reduced
    curve evaluated at another's key times), and each track keeps the time samples the file holds.
    """
    if not groups:  # nothing shared: `kept` as it is (np.unique of a few 100k keys costs a quarter of a search)
        return kept
    ends = np.append(batch.firsts, batch.times.size)
    parts = [kept]
    for group in groups:
        times = _group_times(batch, kept, group)
        for n in group:
            rows = np.arange(ends[n], ends[n + 1])
            parts.append(rows[np.isin(batch.times[rows], times)])
    return np.unique(np.concatenate(parts))


def _joint_walk(batch: keysearch.Batch, firsts: Index, size: int, tol: Tolerances, method: str) -> Index:
    """Positions (0 .. size-1) of keys that every track starting at `firsts` (all `size` keys, at the same
    times) can share: from each kept key, the furthest end that is a valid segment of every track.

    Greedy and exact in what it keeps (each segment is tested on every skipped key of every track), not
    proven minimal. A Python step per kept key, each a few tests vectorized over the tracks.
    """
    def valid(starts: Index, ends: Index) -> NDArray[np.bool_]:
        i = (firsts[None, :] + starts[:, None]).ravel()
        j = (firsts[None, :] + ends[:, None]).ravel()
        ok = keysearch._segments_valid(batch, tol, i, j, method, step_rotations=True)
        return np.asarray(ok.reshape(starts.size, firsts.size).all(axis=1), dtype=bool)

    ahead = np.arange(1, 9)  # validity is not monotone in the end: look a little past the boundary found
    positions = [0]
    at = 0
    while at < size - 1:
        good = keysearch.gallop(np.array([at]), np.array([at + 1]), np.array([size - 1]), valid)
        trial = np.minimum(good[0] + ahead, size - 1)
        passed = trial[valid(np.full(trial.size, at), trial)]
        at = int(max(good[0], passed.max(initial=good[0])))
        positions.append(at)
    return np.array(positions, dtype=np.intp)


def _shared_search(batch: keysearch.Batch, kept: Index, groups: list[list[int]], tol: Tolerances,
                   method: str) -> Index:
    """`kept`, with each group of tracks keyed at the same times searched together (:func:`_joint_walk`)
    where that keeps fewer shared times than the union of the tracks' own kept times."""
    ends = np.append(batch.firsts, batch.times.size)
    for group in groups:
        sizes = {int(ends[n + 1] - ends[n]) for n in group}
        first = batch.times[ends[group[0]]:ends[group[0] + 1]]
        if len(sizes) != 1 or not all(np.array_equal(batch.times[ends[n]:ends[n + 1]], first) for n in group):
            continue  # keyed at different times: the union of their own keys (see _on_shared_times)
        firsts = batch.firsts[group]
        positions = _joint_walk(batch, firsts, first.size, tol, method)
        if positions.size < _group_times(batch, kept, group).size:
            rows = (firsts[:, None] + positions[None, :]).ravel()
            in_group = np.isin(np.searchsorted(batch.firsts, kept, side="right") - 1, group)
            kept = np.union1d(kept[~in_group], rows)
    return kept


def _written_counts(batch: keysearch.Batch, kept: Index, groups: list[list[int]]) -> list[int]:
    """Per track, the keys the file holds: its kept keys, or its group's shared time samples (a track keyed
    at other times than the rest of its group is evaluated at theirs)."""
    counts = np.diff(np.searchsorted(kept, np.append(batch.firsts, batch.times.size))).tolist()
    for group in groups:
        shared = _group_times(batch, kept, group).size
        for n in group:
            counts[n] = shared
    return counts


@dataclass(frozen=True)
class _Target:
    """An output format's rounding (`hold`, see :func:`quatanim.io.stored`) and its readers' evaluation."""

    hold: Callable[[Animation], Animation]
    resolve: Resolver | None


def _holder(format: str | None, writer_options: Mapping[str, Any]) -> _Target | None:
    """The writer's rounding for `format` (None where the format holds float64 exactly, or none is given)."""
    if format is None:
        return None
    from . import io
    from .errors import UnsupportedFormatError

    if not isinstance(format, str):
        raise OptionError(f"Expected `format` to be a format name or suffix such as 'gltf', got {format!r}.", "format")
    try:
        module = io.find_format(io.STDIO, format)[0].adapter()
    except UnsupportedFormatError as exc:
        raise OptionError(f"Expected `format` to be a format name or suffix such as 'gltf': {exc.message}",
                          "format") from None
    if not hasattr(module, "stored"):
        return None
    return _Target(lambda animation: io.stored(animation, io.STDIO, format, **writer_options), io.resolver(format))


def reduce(
    animation: Animation, *, max_angle: float = DEFAULT_MAX_ANGLE, max_distance: float = DEFAULT_MAX_DISTANCE,
    max_scale: float = DEFAULT_MAX_SCALE, method: str = "slerp", format: str | None = None,
) -> Animation:
    """Keep the fewest input keys of every track such that the error bound holds.

    Parameters
    ----------
    animation : Animation
    max_angle : float, default ``radians(0.01)``
        Largest rotation error at any input key time, radians.
    max_distance : float, default 1e-4
        Largest translation error (Euclidean), in the file's units.
    max_scale : float, default 1e-4
        Largest scale error, per axis.
    method : {'slerp', 'squad', 'step', 'cubicspline'}
        How the reduced keys will be interpolated (rotations; translations and
        scales are linear). Recorded per track as ``source["interpolation"]``.
        ``cubicspline`` is glTF's CUBICSPLINE for every channel, with tangents
        chosen by quatanim (kept in ``source["cubicspline"]``, see
        :mod:`quatanim.hermitesearch`); only glTF output can hold it.
    format : str, optional
        The format the result will be written to (a name or suffix: ``'gltf'``,
        ``'usdc'``). The bound is then verified on the curve as that format
        stores it (:func:`quatanim.io.stored`: glTF float32 seconds and values,
        USD each attribute's own type), at the exact float64 input key times,
        and keys are put back where the rounding needs them. Without it (the
        default) the bound holds in float64, as JSON stores it; ``cubicspline``
        is always measured as glTF stores it.

    Returns
    -------
    Animation
        The same time base, metadata and source, each track with a subset of
        its keys. See the module docstring for the guarantee.

    Raises
    ------
    OptionError
        A negative or non-finite tolerance, or an unknown `method` (``parameter`` names it).
    InvalidDataError
        Key values so large that the reduction error is not a number in float64.
    OutputError
        With `format`: a key whose own stored value or time is over the bound (the
        bound is finer than the format can hold), or times that collide as stored.
    """
    return reduce_animation(animation, max_angle=max_angle, max_distance=max_distance, max_scale=max_scale,
                            method=method, format=format).animation


# --- files ---------------------------------------------------------------------------------------

#: Output format -> (the methods it can represent, why). A reduced track is only right when the
#: reader of the file interpolates it the way the reduction assumed.
OUTPUT_METHODS: dict[str, tuple[tuple[str, ...], str]] = {
    "json": (REDUCE_METHODS, "quatanim JSON records each track's interpolation but has no tangents"),
    "usd": (("slerp",), "USD interpolates quaternion time samples by slerp only"),
    "gltf": (("slerp", "step", CUBICSPLINE), "glTF samplers are LINEAR (slerp), STEP or CUBICSPLINE (cubicspline, "
             "with quatanim's tangents), none of them squad"),
    "bvh": ((), "BVH stores every frame at one frame time, so it cannot hold reduced keys"),
}
def output_format(path: str, format: str | None = None) -> str | None:
    """The registry's format name for an output `path` (or the explicit `format`), or None if unknown."""
    from . import io
    from .errors import QuatanimError

    try:
        return io.find_format(path, format)[0].name
    except QuatanimError:
        return None  # refused by the writer's own lookup, with its message



def check_output_method(path: str, method: str, format: str | None = None) -> None:
    """Refuse a `method` that the format of `path` (or the explicit `format`) cannot represent.

    Raises
    ------
    UnsupportedFormatError
        Naming the format, the method, and why.
    """
    from .errors import Location, UnsupportedFormatError

    family = output_format(path, format)
    if family is None:
        return  # unknown suffixes are refused by the writer's lookup with its own message
    allowed, why = OUTPUT_METHODS[family]
    if method not in allowed:
        hint = f"; use method {' or '.join(map(repr, allowed))}" if allowed else ""
        raise UnsupportedFormatError(f"{family} output cannot represent {method!r} keys: {why}{hint}",
                                     Location(path=path))


def reduce_file(
    input_path: str, output_path: str, *, max_angle: float = DEFAULT_MAX_ANGLE,
    max_distance: float = DEFAULT_MAX_DISTANCE, max_scale: float = DEFAULT_MAX_SCALE, method: str = "slerp",
    tracks: tuple[str, ...] = (), animations: tuple[str, ...] = (), output_format: str | None = None,
) -> Reduction:
    """Read, reduce and write atomically; errors name the input file. Returns the reports.

    `tracks` are glob patterns selecting tracks; `animations` selects a clip of a
    multi-clip input (glTF) by name or index.

    Raises
    ------
    OptionError
        A bad tolerance or method (before any file is touched).
    QuatanimError
        Bad input, an output format that cannot represent `method`, or an unwritable output.
    """
    from . import io
    from .errors import QuatanimError

    tolerances(max_angle, max_distance, max_scale)
    _check_method(method)
    check_output_method(output_path, method, output_format)
    fmt = io.check_output(output_path, (input_path,), output_format)
    options: dict[str, Any] = {}
    if fmt.name == "gltf" and method != "slerp":
        # glTF samplers are per channel: `step` steps rotations only, translations and scales stay linear (as
        # the search measured them); cubicspline is every channel's.
        options["interpolation"] = {"rotation": "STEP"} if method == "step" else "CUBICSPLINE"
    # Checked on the curve as the output will hold it.
    settings: dict[str, Any] = {"max_angle": max_angle, "max_distance": max_distance, "max_scale": max_scale,
                                "method": method, "format": fmt.name, "writer_options": options}
    if fmt.multi_clip and io.find_format(input_path)[0].multi_clip:
        clips = io.load_clips(input_path, animations) or [io.load(input_path)]  # no clip: the reader's refusal
        result = _reduce_clips(clips, input_path, tracks, settings)
        io.save(list(result.clips), output_path, output_format, **options)
        return result
    load: Callable[..., Animation] = io.load  # `animations` is for multi-clip formats (glTF)
    animation = load(input_path, animations=animations) if animations else load(input_path)
    from .pipeline import select_tracks

    animation = select_tracks(animation, tracks, input_path)
    try:
        result = reduce_animation(animation, **settings)
    except QuatanimError as exc:
        raise exc.at(path=input_path) from None
    io.save(result.animation, output_path, output_format, **options)
    return result


def _reduce_clips(clips: list[Animation], input_path: str, tracks: tuple[str, ...],
                  settings: dict[str, Any]) -> Reduction:
    """Every clip reduced on its own (as ``resample`` resamples every clip of a glTF into a glTF).

    With `tracks`, only matching tracks are reduced; the others keep their authored samplers.
    """
    from .errors import QuatanimError
    from .pipeline import no_track_matches

    chosen = [clip.select(tracks) if tracks else clip for clip in clips]
    if tracks and not any(clip.tracks for clip in chosen):
        raise no_track_matches(tracks, input_path)
    results, kept = [], []
    try:
        for number, clip in enumerate(chosen):
            result, kept_here = _reduce_by_curve(clip, **settings)
            results.append(result)
            named = f"clip {str(clip.source.get('clip', number))!r} " if len(chosen) > 1 else ""
            kept += [(f"{named}{name}", why) for name, why in kept_here]
    except QuatanimError as exc:
        raise exc.at(path=input_path) from None
    _warn_kept(kept)  # one line for the file, not one a clip
    reports = tuple(replace(report, clip=str(clip.source.get("clip", number)))
                    for number, (clip, result) in enumerate(zip(chosen, results, strict=True))
                    for report in result.tracks)
    reduced = tuple(result.animation for result in results)
    return Reduction(reduced[0], reports, results[0].method, results[0].tolerances, reduced)


@dataclass(frozen=True)
class ReduceSettings:
    """What ``quatanim reduce`` does to each input of a batch: a plain, picklable record."""

    max_angle: float = DEFAULT_MAX_ANGLE
    max_distance: float = DEFAULT_MAX_DISTANCE
    max_scale: float = DEFAULT_MAX_SCALE
    method: str = "slerp"
    tracks: tuple[str, ...] = ()
    animations: tuple[str, ...] = ()
    output_format: str | None = None

    def __post_init__(self) -> None:
        tolerances(self.max_angle, self.max_distance, self.max_scale)
        _check_method(self.method)

    @property
    def writer_options(self) -> dict[str, Any]:
        """None from the command line: the writer's options follow from `method` (see :func:`reduce_file`)."""
        return {}


def reduce_job(input_path: str, output_path: str, settings: ReduceSettings) -> Any:
    """:func:`reduce_file` as a batch job (:mod:`quatanim.batch`): the counts for the report.

    In a batch line, ``keys`` counts the input keys and ``samples`` the keys kept.
    """
    from .batch import Summary

    result = reduce_file(input_path, output_path, max_angle=settings.max_angle, max_distance=settings.max_distance,
                         max_scale=settings.max_scale, method=settings.method, tracks=settings.tracks,
                         animations=settings.animations, output_format=settings.output_format)
    return Summary("ok", len(result.tracks), result.keys_in, result.keys_out)


def format_report(reduction: Reduction) -> str:
    """The per-track report as text lines: keys kept, ratio, worst errors and where."""
    from .errors import describe_track

    lines = []
    for t in reduction.tracks:
        worst = [f"{math.degrees(t.max_angle):.3g} deg at t={t.max_angle_time:g}" if t.max_angle_time is not None
                 else "0 deg"]
        if t.max_distance_time is not None:
            worst.append(f"distance {t.max_distance:.3g} at t={t.max_distance_time:g}")
        if t.max_scale_time is not None:
            worst.append(f"scale {t.max_scale:.3g} at t={t.max_scale_time:g}")
        proof = "" if t.minimal else " (not proven minimal)"
        clip = "" if t.clip is None else f"clip {t.clip!r}, "
        if t.authored is not None:
            lines.append(f"{clip}{describe_track(t.name)}: {t.keys_in} keys, kept {t.authored}")
            continue
        if t.method is not None:
            proof += f", reduced with {t.method} (its authored curve)"
        lines.append(f"{clip}{describe_track(t.name)}: {t.keys_in} -> {t.keys_out} keys ({100 * t.ratio:.1f}%), "
                     f"worst {', '.join(worst)}{proof}")
    total = reduction.keys_in
    ratio = reduction.keys_out / total if total else 1.0
    lines.append(f"total: {total} -> {reduction.keys_out} keys ({100 * ratio:.1f}%) with {reduction.method}")
    return "\n".join(lines) + "\n"
