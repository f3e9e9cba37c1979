"""Many small tracks on one grid, resampled as one stack: the same samples, bit for bit, in far fewer numpy calls.

A batch of small files (ten tracks of a hundred keys each) spends most of its
resampling time on the fixed cost of each numpy call, about forty per track,
not on the numbers. Here the keys of every track are concatenated, each track
being one *run* of the stack, and every step runs once over the whole stack:
one ``searchsorted`` of all key times into the shared grid, one table of
per-segment constants, one evaluation of every sample of every track.

Every value is computed by the same numpy operations, on the same operands,
as :meth:`quatanim.model.Track.sample` computes it track by track (element-wise
operations and row-wise reductions give the same bits wherever a row sits in
an array), so the samples are identical. Only the steps that look across keys
or samples (segments, the hemisphere continuity of keys and of samples, the
virtual last segment of each track) are done run by run, in the same order.

The stack covers what a bake step needs: ``slerp``, ``nlerp`` and ``step``
rotations, ``linear`` translations and scales, and ``hold`` or ``error``
extrapolation, on a strictly increasing grid. Anything else, and anything
the track-by-track path would refuse or treat specially (keys too close to
interpolate between, non-finite samples, samples out of range under
``error``), is left to that path: :func:`sample_stacked` then returns None.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from . import interpolate, quat
from .interpolate import HOLD_TOLERANCE, Lookup

__all__ = ["MAX_SAMPLES", "METHODS", "Stacked", "sample_stacked"]

Array = NDArray[np.float64]
Parts = Sequence[Array | None]

#: Rotation methods the stack evaluates (each one row-wise in its segment's two keys).
METHODS = ("slerp", "nlerp", "step")
#: Samples over all tracks of one stack, at most: a few MB of temporaries per channel.
MAX_SAMPLES = 65_536

_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


class Stacked:
    """The resampled channels of a stack of tracks: one (M, 4) or (M, D) array per track, or None.

    Attributes
    ----------
    rotations : list of ndarray or None
        Per track, shape (M, 4), sign-continuous.
    vectors : list of list of ndarray or None
        Per vector channel (in the order given), per track, shape (M, D).
    """

    __slots__ = ("rotations", "vectors")

    def __init__(self, rotations: list[Array | None], vectors: list[list[Array | None]]):
        self.rotations = rotations
        self.vectors = vectors


def _runs(lengths: NDArray[np.intp]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    ends = np.cumsum(lengths)
    return ends - lengths, ends


def _continuous_runs(q: Array, starts: NDArray[np.intp], lengths: NDArray[np.intp]) -> Array:
    """:func:`quatanim.quat.make_continuous_in_place` on each run ``q[starts[j]:starts[j] + lengths[j]]``."""
    if q.shape[0] < 2:
        return q
    negative = np.einsum("...i,...i->...", q[1:], q[:-1]) < 0
    if negative.any():
        before = np.zeros(q.shape[0], dtype=np.int64)
        np.cumsum(negative, out=before[1:])  # negative steps before each row, over the whole stack
        # Counted from each run's first row, which keeps its sign: the step into a run does not count.
        odd = (before - np.repeat(before[starts], lengths)) % 2 == 1
        q[odd] *= -1.0
    return q


def _lookup(key_times: Array, starts: NDArray[np.intp], ends: NDArray[np.intp], grid: Array,
            extrapolate: str) -> Lookup | None:
    """:func:`quatanim.interpolate.locate` of the sorted `grid` in every run, as one Lookup over the stack.

    Sample ``j * M + m`` is grid time ``m`` in run ``j``; its segment is a key index of the stack.
    None where ``locate`` would raise (a sample out of range under ``error``, keys too close).
    """
    count = grid.shape[0]
    first, last = key_times[starts], key_times[ends - 1]
    if extrapolate == "error":
        low, high = grid[0], grid[-1]
        slack = interpolate._RANGE_ULPS * np.spacing(
            np.maximum(np.maximum(np.abs(first), np.abs(last)), max(abs(low), abs(high))))
        if ((low < first - slack) | (high > last + slack)).any():
            return None
    clamped = np.clip(grid, first[:, None], last[:, None]).ravel()
    # A key's samples start at the first grid time at or after it (the grid is sorted, and clamping
    # into the run's range moves no sample across a later key of the run); a run's first key takes
    # every sample before its second key, its last key the rest of the grid.
    bounds = np.searchsorted(grid, key_times, side="left")
    bounds[starts] = 0
    following = np.empty_like(bounds)
    following[:-1] = bounds[1:]
    following[ends - 1] = count
    segment = np.repeat(np.arange(key_times.shape[0], dtype=np.intp), following - bounds)
    offset = clamped - key_times.take(segment)
    inverse_span = np.empty(key_times.shape[0])
    with np.errstate(divide="ignore", over="ignore"):
        np.divide(1.0, np.diff(key_times), out=inverse_span[:-1])
    inverse_span[ends - 1] = 0.0  # each run's virtual last segment
    if not np.isfinite(inverse_span).all():
        return None  # locate names the keys
    return Lookup(segment, offset, inverse_span, extrapolate)


def _filled(parts: Parts, lengths: NDArray[np.intp], fill: Array) -> Array:
    """The runs' arrays concatenated, `fill` rows where a track lacks the channel."""
    return np.concatenate([np.broadcast_to(fill, (n, fill.shape[0])) if part is None else part
                           for part, n in zip(parts, lengths, strict=True)])


def _single_key_rows(lengths: NDArray[np.intp], count: int) -> NDArray[np.intp] | None:
    """Sample rows of the tracks with one key (held as the key itself, as the per-track path repeats it)."""
    single = np.flatnonzero(lengths == 1)
    if not single.size:
        return None
    return (single[:, None] * count + np.arange(count)).ravel()


def _rotations(key_times: Array, keys: Array, lookup: Lookup, starts: NDArray[np.intp], ends: NDArray[np.intp],
               lengths: NDArray[np.intp], methods: Sequence[str], count: int) -> Array:
    keys = _continuous_runs(keys, starts, lengths)
    angles = quat.half_angle_between(keys[:-1], keys[1:])
    holds = angles <= 0.5 * HOLD_TOLERANCE
    holds[ends[:-1] - 1] = True  # a run's last key ends its virtual segment, as a hold does
    out = np.empty((lookup.segment.shape[0], 4))
    names = sorted(set(methods))
    for name in names:
        evaluate: interpolate.Evaluator
        if name == "slerp":
            # The angles of the holds (and of the virtual segments) are 0, as _slerp_plan would find them.
            theta = np.zeros(keys.shape[0])
            np.copyto(theta[:-1], angles, where=~holds)
            evaluate = interpolate._slerp_plan(*interpolate._held_keys(keys, holds), lookup.inverse_span, theta)
        else:
            evaluate = interpolate._ROTATION_KERNELS[name](key_times, keys, lookup, holds)
        if len(names) == 1:
            for low in range(0, out.shape[0], interpolate._BLOCK):
                high = low + interpolate._BLOCK
                evaluate(lookup.segment[low:high], lookup.offset[low:high], out[low:high])
        else:
            rows = (np.flatnonzero(np.asarray(methods) == name)[:, None] * count + np.arange(count)).ravel()
            part = np.empty((rows.shape[0], 4))
            evaluate(lookup.segment[rows], lookup.offset[rows], part)
            out[rows] = part
    single = _single_key_rows(lengths, count)
    if single is not None:
        out[single] = keys.take(lookup.segment[single], axis=0)
    return _continuous_runs(out, np.arange(0, out.shape[0], count), np.full(lengths.shape[0], count))


def _vectors(values: Array, lookup: Lookup, ends: NDArray[np.intp], lengths: NDArray[np.intp],
             count: int) -> Array:
    # As interpolate.sample_translations: a slope beyond float64 gives non-finite samples, refused later.
    with np.errstate(over="ignore", invalid="ignore"):
        slopes = np.empty_like(values)
        np.multiply(np.diff(values, axis=0), lookup.inverse_span[:-1, None], out=slopes[:-1])
        slopes[ends - 1] = 0.0  # each run's virtual last segment holds its last key
        out = np.take(slopes, lookup.segment, axis=0)
        out *= lookup.offset[:, None]
        out += np.take(values, lookup.segment, axis=0)
    single = _single_key_rows(lengths, count)
    if single is not None:
        out[single] = values.take(lookup.segment[single], axis=0)
    return out


def _split(samples: Array, present: Parts, count: int) -> list[Array | None]:
    return [None if part is None else samples[index * count:(index + 1) * count]
            for index, part in enumerate(present)]


def sample_stacked(key_times: Sequence[Array], rotations: Parts, vectors: Sequence[Parts], grid: Array,
                   methods: Sequence[str], extrapolate: str = "hold") -> Stacked | None:
    """Resample many tracks on one strictly increasing grid at once, or None where the stack does not apply.

    Parameters
    ----------
    key_times : sequence of ndarray, shape (N_j,)
        Each track's validated key times (finite, strictly increasing).
    rotations : sequence of ndarray, shape (N_j, 4), or None
        Each track's unit rotation keys, or None where it has none.
    vectors : sequence of sequences of ndarray, shape (N_j, D), or None
        Per vector channel (translations, scales), each track's keys or None; interpolated linearly.
    grid : ndarray, shape (M,)
        Strictly increasing sample times.
    methods : sequence of str
        Each track's rotation method, one of :data:`METHODS` where it has rotations.
    extrapolate : {'hold', 'error'}

    Returns
    -------
    Stacked or None
        The samples, equal bit for bit to :func:`quatanim.interpolate.sample_rotations` and
        :func:`~quatanim.interpolate.sample_translations` track by track; None when that path
        would raise or when the stack does not cover the input (then resample track by track).
    """
    count = grid.shape[0]
    rotating = [method for method, part in zip(methods, rotations, strict=True) if part is not None]
    if (not key_times or count == 0 or count > interpolate._BLOCK or count * len(key_times) > MAX_SAMPLES
            or extrapolate not in ("hold", "error") or not set(rotating) <= set(METHODS)):
        return None
    # A track without rotations has no method of its own here: it joins the others' evaluation.
    filler = rotating[0] if rotating else METHODS[0]
    methods = [method if part is not None else filler for method, part in zip(methods, rotations, strict=True)]
    lengths = np.array([times.shape[0] for times in key_times], dtype=np.intp)
    starts, ends = _runs(lengths)
    all_times = np.concatenate(key_times)
    lookup = _lookup(all_times, starts, ends, grid, extrapolate)
    if lookup is None:
        return None
    sampled_rotations: list[Array | None] = [None] * len(key_times)
    if any(part is not None for part in rotations):
        keys = _filled(rotations, lengths, _IDENTITY)
        samples = _rotations(all_times, keys, lookup, starts, ends, lengths, methods, count)
        if not np.isfinite(samples).all():
            return None
        sampled_rotations = _split(samples, rotations, count)
    sampled_vectors: list[list[Array | None]] = []
    for parts in vectors:
        present = next((part for part in parts if part is not None), None)
        if present is None:
            sampled_vectors.append([None] * len(key_times))
            continue
        samples = _vectors(_filled(parts, lengths, np.zeros(present.shape[1])), lookup, ends, lengths, count)
        if not np.isfinite(samples).all():
            return None
        sampled_vectors.append(_split(samples, parts, count))
    return Stacked(sampled_rotations, sampled_vectors)
