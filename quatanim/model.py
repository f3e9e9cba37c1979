"""The animation model: named tracks of keyed rotations and translations."""

from __future__ import annotations

import math
from dataclasses import dataclass
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import Any, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import interpolate, quat, stacked, timegrid
from .choices import TRANSLATION_MODES
from .errors import InvalidDataError, Location, OptionError

__all__ = ["Animation", "Hierarchy", "Joint", "PatternsTypeError", "Track"]

Array = NDArray[np.float64]


def _numeric_array(values: ArrayLike, field: str, track: str | None) -> Array:
    arr = np.asarray(values)
    if arr.dtype.kind not in "iuf":
        raise InvalidDataError(
            f"Expected `{field}` to hold numbers, got an array of dtype {arr.dtype}.",
            Location(track=track, field=field),
        )
    return np.array(arr, dtype=np.float64)


def _first_bad_row(mask: NDArray[np.bool_]) -> int:
    rows = mask.reshape(mask.shape[0], -1).any(axis=1)
    return int(np.flatnonzero(rows)[0])


def _check_finite(arr: Array, field: str, track: str | None) -> None:
    finite = np.isfinite(arr)
    if not finite.all():
        key = _first_bad_row(~finite)
        bad = arr[key][~finite[key]] if arr.ndim > 1 else arr[key]
        raise InvalidDataError(
            f"Expected `{field}` to be finite, got {np.ravel(bad)[0]}.",
            Location(track=track, key=key, field=field),
        )


def _check_times(times: Array, name: str | None, keys: bool = True) -> None:
    if times.ndim != 1:
        raise InvalidDataError(f"Expected `times` to have shape (N,), got {times.shape}.", Location(track=name))
    if times.shape[0] == 0:
        raise InvalidDataError("Expected at least one key, got an empty `times`.", Location(track=name))
    _check_finite(times, "times", name)
    with np.errstate(over="ignore"):
        steps = np.diff(times)
    if steps.size and not (steps > 0).all():
        key = int(np.flatnonzero(~(steps > 0))[0]) + 1
        raise InvalidDataError(
            f"Expected `times` to be strictly increasing, got {times[key]:.17g} after {times[key - 1]:.17g}.",
            Location(track=name, key=key, field="times"),
        )
    # Key spans enter the kernels; sample times are only compared with keys, so any finite ones will do.
    with np.errstate(over="ignore"):
        span = times[-1] - times[0]
    if keys and steps.size and not np.isfinite(span):
        raise InvalidDataError(
            f"Expected `times` to span a finite range, got {times[0]:.17g} to {times[-1]:.17g}: "
            "their difference overflows.",
            Location(track=name, field="times"),
        )


def _check_channel(arr: Array, field: str, width: int, count: int, name: str | None) -> None:
    if arr.ndim != 2 or arr.shape[1] != width:
        raise InvalidDataError(
            f"Expected `{field}` to have shape (N, {width}), got {arr.shape}.", Location(track=name, field=field)
        )
    if arr.shape[0] != count:
        raise InvalidDataError(
            f"Expected one entry of `{field}` per key time ({count}), got {arr.shape[0]}.",
            Location(track=name, field=field),
        )
    _check_finite(arr, field, name)
    if width == 3 and arr.shape[0] > 1:
        _check_steps(arr, field, name)


def _check_steps(arr: Array, field: str, name: str | None) -> None:
    """Refuse consecutive keys whose difference overflows: interpolating between them would give inf or nan."""
    with np.errstate(over="ignore", invalid="ignore"):
        steps = np.diff(arr, axis=0)
    finite = np.isfinite(steps)
    if not finite.all():
        key = _first_bad_row(~finite) + 1
        raise InvalidDataError(
            f"Expected consecutive `{field}` to differ by a finite amount, got {_row(arr[key])} after "
            f"{_row(arr[key - 1])}: their difference overflows float64.",
            Location(track=name, key=key, field=field),
        )


def _row(values: Array) -> str:
    return "(" + ", ".join(f"{v:.17g}" for v in values) + ")"


def _normalized_rotations(rotations: Array, name: str) -> tuple[Array, Array]:
    unit, norms = quat.scaled_unit(rotations)
    small = ~(norms >= quat.MIN_NORM)
    if small.any():
        key = int(np.flatnonzero(small)[0])
        raise InvalidDataError(
            f"Expected a nonzero quaternion, got norm {norms[key]:.3g}, too small to normalize "
            f"(below {quat.MIN_NORM:.3g}).",
            Location(track=name, key=key, field="rotations"),
        )
    return unit, norms


def _sample_times(times: ArrayLike, name: str | None) -> Array:
    """Sample times as a validated, read-only float64 copy."""
    grid = _numeric_array(times, "times", name)
    _check_times(grid, name, keys=False)
    return _frozen(grid)


@overload
def _frozen(arr: None) -> None: ...


@overload
def _frozen(arr: Array) -> Array: ...


def _frozen(arr: Array | None) -> Array | None:
    if arr is not None:
        arr.flags.writeable = False
    return arr


class Track:
    """One animated transform: key times with rotations and/or translations.

    Parameters
    ----------
    name : str
        Unique within its animation.
    times : array_like, shape (N,)
        Key times in time codes, finite and strictly increasing.
    rotations : array_like, shape (N, 4), optional
        Quaternions (w, x, y, z), nonzero. They are stored normalized: a key
        ``p`` means the same rotation as ``p / |p|``. The norms as given are
        kept in ``rotation_norms`` (for :mod:`quatanim.inspection`).
    translations : array_like, shape (N, 3), optional
    scales : array_like, shape (N, 3), optional
        Per-axis scale factors, interpolated like translations.
    metadata : mapping, optional
        Free-form user data, carried through resampling and written back.
    source : mapping, optional
        What the reader knew of the track's origin (for USD: the attributes and
        their types), so that a writer can round-trip it. Not written as data.

    The arrays are copied and made read-only, so a Track never aliases or
    modifies its caller's data.

    Raises
    ------
    InvalidDataError
        Naming the track, key and field of the first problem.
    """

    __slots__ = ("metadata", "name", "rotation_norms", "rotations", "scales", "source", "times", "translations")

    #: The vector channels, interpolated component-wise (``translation`` mode).
    VECTOR_CHANNELS = ("translations", "scales")

    def __init__(
        self, name: str, times: ArrayLike, rotations: ArrayLike | None = None,
        translations: ArrayLike | None = None, metadata: Mapping[str, Any] | None = None,
        source: Mapping[str, Any] | None = None, scales: ArrayLike | None = None,
    ):
        if not isinstance(name, str) or not name:
            raise InvalidDataError(f"Expected a track name to be a non-empty string, got {name!r}.")
        if rotations is None and translations is None and scales is None:
            raise InvalidDataError(
                "Expected `rotations`, `translations` or `scales`, got none of them.", Location(track=name)
            )
        times_arr = _numeric_array(times, "times", name)
        _check_times(times_arr, name)
        count = times_arr.shape[0]
        rot = trans = scl = norms = None
        if rotations is not None:
            rot = _numeric_array(rotations, "rotations", name)
            _check_channel(rot, "rotations", 4, count, name)
            rot, norms = _normalized_rotations(rot, name)
        if translations is not None:
            trans = _numeric_array(translations, "translations", name)
            _check_channel(trans, "translations", 3, count, name)
        if scales is not None:
            scl = _numeric_array(scales, "scales", name)
            _check_channel(scl, "scales", 3, count, name)
        self.name = name
        self.times = _frozen(times_arr)
        self.rotations = _frozen(rot)
        self.translations = _frozen(trans)
        self.scales = _frozen(scl)
        self.metadata = dict(metadata or {})
        self.source = dict(source or {})
        self.rotation_norms = _frozen(norms)

    @classmethod
    def _from_validated(
        cls, name: str, times: Array, rotations: Array | None = None, translations: Array | None = None,
        rotation_norms: Array | None = None, scales: Array | None = None,
    ) -> Track:
        """A Track from arrays an adapter has already validated for many tracks at once.

        For readers that build hundreds of tracks from one parsed block (a BVH
        MOTION section): they check the whole block in one numpy pass, then skip
        the per-track checks of ``Track(...)``. The caller guarantees what those
        checks would: `name` is a non-empty string; `times` (N,) is finite and
        strictly increasing with a finite span; `rotations` (N, 4) are unit
        quaternions as :func:`quatanim.quat.scaled_unit` returns them, with
        `rotation_norms` (N,) the norms they had (all ``>= quat.MIN_NORM``);
        `translations` and `scales` (N, 3) are finite; at least one channel is
        given. The arrays must be float64 and not used by the caller afterwards
        (they are frozen in place, not copied; views of one shared block are fine).
        """
        track = cls.__new__(cls)
        track.name = name
        track.times = _frozen(times)
        track.rotations = _frozen(rotations)
        track.translations = _frozen(translations)
        track.scales = _frozen(scales)
        track.metadata = {}
        track.source = {}
        track.rotation_norms = _frozen(rotation_norms)
        return track

    def _trusted(self, times, rotations, translations, scales=None, norms=None) -> Track:
        """A sibling of this track built from arrays the kernels produced, unvalidated.

        `norms`, if given, are read-only ones for the rotations (shared by the tracks of one grid)."""
        track = Track.__new__(Track)
        track.name = self.name
        track.times = _frozen(times)
        track.rotations = _frozen(rotations)
        track.translations = _frozen(translations)
        track.scales = _frozen(scales)
        track.metadata = dict(self.metadata)
        track.source = dict(self.source)
        if rotations is not None and norms is None:
            norms = _frozen(np.ones(rotations.shape[0]))
        track.rotation_norms = None if rotations is None else norms
        return track

    def __len__(self) -> int:
        return self.times.shape[0]

    def method_or_own(self, method: str | None) -> str:
        """`method`, or where it is None this track's recorded interpolation (``source["interpolation"]``,
        as ``quatanim reduce`` writes it), else ``'slerp'``."""
        return method or self.source.get("interpolation") or "slerp"

    def __repr__(self) -> str:
        channels = [c for c in ("rotations", "translations", "scales") if getattr(self, c) is not None]
        return f"Track({self.name!r}, {len(self)} keys, {'+'.join(channels)})"

    def sample(
        self, times: ArrayLike, method: str = "slerp", extrapolate: str = "hold", translation: str = "linear",
    ) -> Track:
        """Resample at `times`, returning a new Track.

        Parameters
        ----------
        times : array_like, shape (M,)
            Strictly increasing sample times, in time codes.
        method : {'slerp', 'squad', 'spline', 'nlerp', 'step'}
            Rotation interpolation. Keys are hemisphere-corrected first, so
            every method takes the shortest path between keys, and the output
            is sign-continuous on any grid. ``spline`` is C2 (scipy's
            ``RotationSpline``). Holds (equal keys) are held exactly.
        extrapolate : {'hold', 'cycle', 'error'}
            Outside the key range: hold the end keys, repeat the key range, or
            raise :class:`InvalidDataError` naming the track.
        translation : {'linear', 'cubic'}
            Translation and scale interpolation; ``cubic`` holds equal keys
            exactly, with zero tangents at both ends of the hold.
        """
        return self._sample_on(_sample_times(times, self.name), method, extrapolate, translation)

    def _lookup(self, grid: Array, extrapolate: str) -> interpolate.Lookup:
        try:
            return interpolate.locate(self.times, grid, extrapolate)
        except interpolate.OutOfRangeError as exc:
            raise InvalidDataError(str(exc), Location(track=self.name)) from None
        except interpolate.KeySpacingError as exc:
            raise exc.at(track=self.name) from None

    def _sample_on(self, grid: Array, method: str, extrapolate: str, translation: str) -> Track:
        """:meth:`sample` on a grid that is already validated and frozen (shared, not copied)."""
        if self.source.get("gltf") is not None:
            # Read from glTF: each channel follows its own sampler (STEP, LINEAR, CUBICSPLINE) as the
            # specification evaluates it, from Python as from the CLI.
            from .io.gltf import sample_track

            return _sampled_with(sample_track(self, grid, method, extrapolate, translation), method)
        lookup = self._lookup(grid, extrapolate)
        rot = None
        if self.rotations is not None:
            rot = interpolate.sample_rotations(self.times, self.rotations, grid, method, lookup=lookup)
        vectors = [
            None if values is None else interpolate.sample_translations(self.times, values, grid, translation,
                                                                         lookup=lookup)
            for values in (self.translations, self.scales)
        ]
        for field, values in zip(("rotations", "translations", "scales"), (rot, *vectors), strict=True):
            # Kernels on keys at the edge of float64 (subnormal spacing, huge slopes) must never
            # hand NaN or inf to a writer: refuse, naming the channel.
            if values is not None and not np.isfinite(values).all():
                raise InvalidDataError(
                    f"interpolating `{field}` gave non-finite values; the keys are too close together or too "
                    "large for float64", Location(track=self.name, field=field),
                )
        return _sampled_with(self._trusted(grid, rot, *vectors), method)

    def angular_velocity(
        self, times: ArrayLike, method: str = "slerp", extrapolate: str = "hold",
        time_codes_per_second: float = 24.0,
    ) -> Array:
        """Angular velocity of the interpolated rotation at `times`, shape (M, 3).

        In radians per second of real time (time codes divided by
        `time_codes_per_second`), in the parent frame: the ω with
        ``dq/dt = ½ ω q``. ``slerp`` gives a constant vector per segment,
        ``squad`` and ``spline`` a continuous one (see
        :func:`quatanim.interpolate.angular_velocities`). A track without
        rotations does not turn: zeros.

        Parameters
        ----------
        times : array_like, shape (M,)
            Strictly increasing sample times, in time codes.
        method : {'slerp', 'squad', 'spline', 'nlerp', 'step'}
        extrapolate : {'hold', 'cycle', 'error'}
        time_codes_per_second : float, default 24
            :meth:`Animation.angular_velocities` passes the animation's own.
        """
        grid = _sample_times(times, self.name)
        tcps = float(time_codes_per_second)
        if not (math.isfinite(tcps) and tcps > 0):
            raise OptionError(f"Expected `time_codes_per_second` to be finite and > 0, got {time_codes_per_second!r}.",
                              "time_codes_per_second")
        if self.rotations is None:
            return np.zeros((grid.shape[0], 3))
        lookup = self._lookup(grid, extrapolate)
        omega = interpolate.angular_velocities(self.times, self.rotations, grid, method, lookup=lookup)
        omega *= tcps
        return omega


def record_method(source: dict[str, Any], method: str) -> None:
    """Record in a resampled track's `source` the method its samples came from, not its input's.

    The record (``source["interpolation"]``; slerp, the default, unrecorded) is the track's default method when
    it is resampled again, and JSON writes it as the track's ``"interpolation"``: a step track resampled by
    slerp must not go on being labelled step.
    """
    if method == "slerp":
        source.pop("interpolation", None)
    else:
        source["interpolation"] = method


def _sampled_with(sampled: Track, method: str) -> Track:
    record_method(sampled.source, method)
    return sampled


def _stackable(track: Track, method: str, translation: str) -> bool:
    """Whether :func:`quatanim.stacked.sample_stacked` computes `track`'s samples as its own sampling would."""
    return (track.source.get("gltf") is None and (track.rotations is None or method in stacked.METHODS)
            and translation in TRANSLATION_MODES
            and (translation == "linear" or len(track) <= 2 or (track.translations is None and track.scales is None)))


def _sample_tracks(tracks: Sequence[Track], grid: Array, method: str | None, extrapolate: str,
                   translation: str) -> list[Track]:
    """Every track sampled on the shared, validated `grid`, as :meth:`Track._sample_on` samples each.

    The tracks that :mod:`quatanim.stacked` covers are sampled as one stack (the
    same samples, in far fewer numpy calls: the cost of a batch of small files);
    the others, and all of them where the stack declines (so that a fault is
    raised exactly as track by track), one by one.
    """
    methods = [t.method_or_own(method) for t in tracks]
    chosen = [i for i, t in enumerate(tracks) if _stackable(t, methods[i], translation)]
    done: dict[int, Track] = {}
    if len(chosen) > 1:
        parts = [tracks[i] for i in chosen]
        result = stacked.sample_stacked(
            [t.times for t in parts], [t.rotations for t in parts],
            [[t.translations for t in parts], [t.scales for t in parts]], grid, [methods[i] for i in chosen],
            extrapolate)
        if result is not None:
            translations, scales = result.vectors
            ones = _frozen(np.ones(grid.shape[0]))
            for k, i in enumerate(chosen):
                done[i] = _sampled_with(tracks[i]._trusted(grid, result.rotations[k], translations[k], scales[k],
                                                           ones), methods[i])
    return [done[i] if i in done else t._sample_on(grid, methods[i], extrapolate, translation)
            for i, t in enumerate(tracks)]


class PatternsTypeError(OptionError, TypeError):
    """`patterns` is a single string, not a sequence of them: an OptionError, and a TypeError as before."""


@dataclass(frozen=True)
class Joint:
    """One joint of a :class:`Hierarchy`: a plain, picklable record.

    Attributes
    ----------
    name : str
        Unique within its hierarchy.
    parent : int
        Index of the parent joint in ``Hierarchy.joints``, or -1 for a root.
    offset : tuple of 3 floats
        Rest translation relative to the parent, in the file's units.
    track : str or None
        Name of the :class:`Track` that animates this joint, if any.
    rotation : tuple of 4 floats, default identity
        Rest rotation relative to the parent, unit quaternion (w, x, y, z).
    scale : tuple of 3 floats, default ones
        Rest scale along the joint's own axes.

    Notes
    -----
    The joint's local transform is ``T R S`` (glTF's and UsdSkel's order). Each channel its
    track animates replaces that part of the rest pose; a channel it lacks (or a joint without a
    track) holds ``offset``, ``rotation`` or ``scale``.
    """

    name: str
    parent: int
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    track: str | None = None
    rotation: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class Hierarchy:
    """Joints in parent-before-child order, kept in ``Animation.source["hierarchy"]``.

    Readers that know a skeleton (BVH, USD skeletons, glTF nodes) record it so that
    writers of other formats can rebuild the same hierarchy.

    Raises
    ------
    InvalidDataError
        If a parent index does not point to an earlier joint, or names repeat.
    """

    joints: tuple[Joint, ...]

    def __post_init__(self) -> None:
        seen: set[str] = set()
        for index, joint in enumerate(self.joints):
            if not -1 <= joint.parent < index:
                raise InvalidDataError(
                    f"Expected joint {joint.name!r} to have a parent index in [-1, {index}), got {joint.parent}."
                )
            if joint.name in seen:
                raise InvalidDataError(f"Expected unique joint names, got {joint.name!r} twice.")
            seen.add(joint.name)

    def children(self, index: int) -> list[int]:
        """Indices of the joints whose parent is `index`."""
        return [i for i, joint in enumerate(self.joints) if joint.parent == index]


class Animation:
    """A set of uniquely named tracks on one time base.

    Parameters
    ----------
    tracks : iterable of Track
    time_codes_per_second : float, default 24
        Converts time codes to seconds, as USD's ``timeCodesPerSecond``.
    metadata : mapping, optional
        Free-form user data, carried through resampling and written back.
    source : mapping, optional
        What the reader knew of the file (such as its quaternion order), so
        that a writer can round-trip it.
    """

    __slots__ = ("metadata", "source", "time_codes_per_second", "tracks")

    def __init__(
        self, tracks: Iterable[Track], time_codes_per_second: float = 24.0,
        metadata: Mapping[str, Any] | None = None, source: Mapping[str, Any] | None = None,
    ):
        tracks = tuple(tracks)
        seen: set[str] = set()
        for index, track in enumerate(tracks):
            if not isinstance(track, Track):
                raise InvalidDataError(f"Expected a Track, got {type(track).__name__} at index {index}.")
            if track.name in seen:
                raise InvalidDataError("Expected unique track names, got a duplicate.", Location(track=track.name))
            seen.add(track.name)
        tcps = time_codes_per_second
        if isinstance(tcps, bool) or not isinstance(tcps, (int, float, np.integer, np.floating)):
            raise InvalidDataError(f"Expected `time_codes_per_second` to be a number, got {tcps!r}.")
        if not (math.isfinite(tcps) and tcps > 0):
            raise InvalidDataError(f"Expected `time_codes_per_second` to be finite and > 0, got {tcps!r}.")
        if not math.isfinite(1.0 / float(tcps)):
            # A time code would last longer than float64 can hold: every step in seconds overflows.
            raise InvalidDataError(f"Expected `time_codes_per_second` to have a finite reciprocal, got {tcps!r}.")
        self.tracks = tracks
        self.time_codes_per_second = float(tcps)
        self.metadata = dict(metadata or {})
        self.source = dict(source or {})

    def replace_tracks(self, tracks: Iterable[Track]) -> Animation:
        """The same animation (time base, metadata, source) with other tracks."""
        return Animation(tracks, self.time_codes_per_second, self.metadata, self.source)

    def __iter__(self) -> Iterator[Track]:
        return iter(self.tracks)

    def __len__(self) -> int:
        return len(self.tracks)

    def __getitem__(self, name: str) -> Track:
        for track in self.tracks:
            if track.name == name:
                return track
        raise KeyError(name)

    def __repr__(self) -> str:
        return f"Animation({len(self.tracks)} tracks, {self.time_codes_per_second:g} time codes per second)"

    def grid(
        self, step: float | None = None, fps: float | None = None,
        start: float | None = None, end: float | None = None, keep_end: bool = True,
        check_size: Callable[[int], None] | None = None,
    ) -> Array:
        """The shared sample times, shape (M,): see :func:`quatanim.timegrid.make_grid`.

        `start` and `end` default to the file's own time range where it has
        one (USD's ``startTimeCode``/``endTimeCode``, recorded by the reader as
        ``source["time_range"]``), else to the earliest and latest key over all
        tracks. With `fps` the times are ``start + (k * time_codes_per_second) / fps``
        exactly. The default step is one frame where the file gives a frame rate
        (``source["frames_per_second"]``), else one time code. With `keep_end`
        (the default) the last sample is at `end` even when `end` is not a whole
        number of steps from `start`. `check_size`, if given, is called with the
        number of samples before they are allocated.

        Raises
        ------
        GridError
            Inconsistent grid parameters.
        InvalidDataError
            The keys span more than float64 can hold, or their magnitude leaves
            no room for the step (times there are further apart than it).
        """
        if step is None and fps is None and self.source.get("frames_per_second"):
            fps = self.source["frames_per_second"]
        timegrid.resolve_step(self.time_codes_per_second, step=step, fps=fps)  # validates step and fps
        if start is None or end is None:
            if "time_range" in self.source:
                first, last = self.source["time_range"]
                if first > last:
                    raise timegrid.GridError(
                        f"the file's start time ({first:g}) is after its end time ({last:g}); give `start` and `end`"
                    )
            else:
                first, last = timegrid.key_range(t.times for t in self.tracks)
            start = first if start is None else start
            end = last if end is None else end
            with np.errstate(over="ignore"):
                span = float(end) - float(start)
            if math.isfinite(float(start)) and math.isfinite(float(end)) and not math.isfinite(span):
                raise InvalidDataError(
                    f"the key times span {float(start):.17g} to {float(end):.17g}, a range too large for float64 "
                    "(their difference overflows)"
                )
        try:
            return timegrid.make_grid(start, end, step, fps=fps, time_codes_per_second=self.time_codes_per_second,
                                      keep_end=keep_end, check_size=check_size)
        except timegrid.GridError as exc:
            if exc.parameter is None:  # the times' own magnitude, not a parameter, is at fault
                raise InvalidDataError(str(exc)) from None
            raise

    def resample(
        self, step: float | None = None, fps: float | None = None, start: float | None = None,
        end: float | None = None, method: str | None = None, extrapolate: str = "hold",
        translation: str = "linear", times: ArrayLike | None = None, keep_end: bool = True,
    ) -> Animation:
        """Resample every track on one grid (see :meth:`grid`), or on explicit `times`.

        `method` None means each track's own interpolation where its file
        records one (``source["interpolation"]``, e.g. written by ``quatanim
        reduce``), else ``'slerp'``.
        """
        if times is None:
            grid = _frozen(self.grid(step, fps, start, end, keep_end=keep_end))
        else:
            # Validated once for all tracks, under the first track's name as before.
            grid = _sample_times(times, self.tracks[0].name if self.tracks else None)
        if extrapolate == "cycle" and self.tracks and all(t.source.get("gltf") is not None for t in self.tracks):
            # A glTF clip cycles as a whole, on one clock (see quatanim.io.gltf.resample).
            from .io.gltf import resample as resample_gltf

            return resample_gltf(self, method=method, extrapolate=extrapolate, translation=translation, times=grid)
        return self.replace_tracks(_sample_tracks(self.tracks, grid, method, extrapolate, translation))

    def angular_velocities(
        self, times: ArrayLike, method: str | None = None, extrapolate: str = "hold",
    ) -> dict[str, Array]:
        """Each rotating track's :meth:`Track.angular_velocity` (rad/s, parent frame) at `times`, by name.

        `method` None means each track's own interpolation, as in :meth:`resample`.
        """
        return {
            t.name: t.angular_velocity(times, t.method_or_own(method), extrapolate, self.time_codes_per_second)
            for t in self.tracks if t.rotations is not None
        }

    def select(self, patterns: Sequence[str]) -> Animation:
        """Only the tracks named by `patterns`, in file order.

        A pattern that is exactly a track's name selects that track alone, even
        when it holds glob characters (USD names such as ``anim[Bone]``
        would otherwise match nothing); any other pattern is a glob
        (:func:`fnmatch.fnmatchcase`: ``*``, ``?``, ``[seq]``; ``[[]`` is a
        literal ``[``).
        """
        from fnmatch import fnmatchcase

        if isinstance(patterns, str):
            raise PatternsTypeError(f"Expected `patterns` to be a sequence of strings, got the string {patterns!r}.",
                                    "patterns")
        names = {t.name for t in self.tracks}
        exact = {p for p in patterns if p in names}
        globs = [p for p in patterns if p not in names]
        return self.replace_tracks(
            t for t in self.tracks if t.name in exact or any(fnmatchcase(t.name, p) for p in globs)
        )
