"""Reduction to cubic Hermite keys, as glTF's ``CUBICSPLINE`` sampler evaluates them.

The curve (glTF 2.0, Appendix C) between keys ``i`` and ``j`` with span
``h = t_j - t_i`` and ``s = (t - t_i) / h`` is

``p(s) = (2s³ - 3s² + 1) v_i + h (s³ - 2s² + s) b_i + (-2s³ + 3s²) v_j + h (s³ - s²) a_j``

on the raw components, with ``b_i`` the out-tangent of key ``i`` and ``a_j`` the
in-tangent of key ``j`` (per unit of time); rotations are normalized afterwards.
:func:`hermite` is that formula, the one implementation that the glTF reader, the
search and the writer's tangents are checked against.

Tangents
    Every kept key gets one tangent, in and out alike (so the curve is C1), taken
    from the *input* keys around it: the derivative of the parabola through the key
    and its two input neighbours (one-sided at a track's ends; see :func:`tangents`).
    Because a key's tangent does not depend on which other keys are kept, whether
    segment ``[i, j]`` holds the bound depends on keys ``i..j`` only, and every
    segment the search accepts is exactly the segment of the final curve.
    Rotations are the input's, sign-continuous along the *input* keys (what the
    tangents differentiate), so a kept segment may turn by more than 180 degrees.

Search
    From each track's first key, the furthest valid end is found by doubling the
    span, bisection and looking a few keys past the boundary (validity is not
    monotone in the end), every trial testing every skipped key; all tracks walk
    in step, vectorized over tracks. The walk is greedy, so its count is not proven
    minimal. Finally every input key is measured once more on the final curve.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from . import quat
from .model import Track
from .keysearch import Batch, Bounds, axis_errors, distances, holds_first_key, rotation_errors

__all__ = ["CHANNELS", "CubicKeys", "hermite", "keys_of", "search", "tangents"]

Array = NDArray[np.float64]
Index = NDArray[np.intp]
Mask = NDArray[np.bool_]

#: Track attributes a cubic curve is built for, in glTF's channel order.
CHANNELS = ("rotations", "translations", "scales")
# Keys looked past the boundary found by bisection, and how many rounds of that.
_LOOK_PAST = 8
_LOOK_PAST_ROUNDS = 4
# Elements (segments x skipped keys) evaluated per numpy call: bounds the working memory.
_CHUNK = 1 << 18


def hermite(start: Array, out_tangent: Array, end: Array, in_tangent: Array, span: Array, s: Array) -> Array:
    """The glTF ``CUBICSPLINE`` formula on raw components (no normalization).

    Parameters
    ----------
    start, end : ndarray, shape (..., k)
        Key values ``v_i`` and ``v_j``.
    out_tangent, in_tangent : ndarray, shape (..., k)
        ``b_i`` (out-tangent of the first key) and ``a_j`` (in-tangent of the second), per unit of time.
    span : ndarray, shape (..., 1)
        ``t_j - t_i`` in the same unit of time.
    s : ndarray, shape (..., 1)
        Position in the segment, 0 at ``t_i`` and 1 at ``t_j``.

    Returns
    -------
    ndarray, shape (..., k)
        Exactly `start` at ``s = 0`` and `end` at ``s = 1``.
    """
    s2 = s * s
    s3 = s2 * s
    return ((2 * s3 - 3 * s2 + 1) * start + span * (s3 - 2 * s2 + s) * out_tangent
            + (-2 * s3 + 3 * s2) * end + span * (s3 - s2) * in_tangent)


def tangents(times: Array, values: Array, first: Index, last: Index) -> Array:
    """Derivative at every key of the parabola through it and its neighbours, per unit of time.

    Parameters
    ----------
    times : ndarray, shape (N,)
        Strictly increasing within each track.
    values : ndarray, shape (N, k)
    first, last : ndarray of int, shape (N,)
        Index of the first and last key of each key's own track (tracks concatenated).

    Returns
    -------
    ndarray, shape (N, k)
        For an inner key the parabola through the key before, it and the key after;
        at a track's first (last) key the one through it and the two after (before);
        the chord's slope for a two-key track, and zero for a one-key track. Exact
        for quadratics, so it is second-order accurate on smoothly sampled curves.
    """
    index = np.arange(times.size)
    a = np.maximum(np.minimum(index - 1, last - 2), first)
    b = np.minimum(a + 1, last)
    c = np.minimum(a + 2, last)
    with np.errstate(divide="ignore", invalid="ignore"):
        ab = (values[b] - values[a]) / (times[b] - times[a])[:, None]
        bc = (values[c] - values[b]) / (times[c] - times[b])[:, None]
        curvature = (bc - ab) / (times[c] - times[a])[:, None]
        slope = ab + curvature * ((times - times[a]) + (times - times[b]))[:, None]
    size = last - first + 1
    slope = np.where((size == 2)[:, None], ab, slope)
    return np.where((size == 1)[:, None], 0.0, slope)


@dataclass(frozen=True, eq=False)
class CubicKeys:
    """``Track.source["cubicspline"]``: the kept keys as the cubic curve needs them, a plain record.

    Attributes
    ----------
    times : ndarray, shape (M,)
        The track's key times (time codes), to tell whether the record still describes the track.
    values : dict of str to ndarray, shape (M, k)
        Per channel attribute; rotations signed as the tangents assume (continuous along the input keys).
    tangents : dict of str to ndarray, shape (M, k)
        In- and out-tangent of every key, per time code.
    """

    times: Array
    values: dict[str, Array]
    tangents: dict[str, Array]


def keys_of(track: Track, name: str) -> tuple[Array, Array]:
    """Values and tangents (per time code) of one channel (`name`, e.g. ``"rotations"``) of a track's cubic curve.

    The track's ``source["cubicspline"]`` record (written by ``reduce(..., method='cubicspline')``)
    when it still describes the track; otherwise tangents of the track's own keys by
    :func:`tangents`, rotations made sign-continuous along the keys.
    """
    times = np.asarray(track.times)
    record = track.source.get("cubicspline")
    present = {c: np.asarray(getattr(track, c)) for c in CHANNELS if getattr(track, c) is not None}
    if isinstance(record, CubicKeys) and _describes(record, times, present):
        return record.values[name], record.tangents[name]
    values = present[name]
    own = quat.make_continuous(values) if name == "rotations" else values
    return own, tangents(times, own, np.zeros(times.size, dtype=np.intp), np.full(times.size, times.size - 1))


def _describes(record: CubicKeys, times: Array, present: dict[str, Array]) -> bool:
    if set(record.values) != set(present) or not np.array_equal(record.times, times):
        return False
    for name, values in present.items():
        mine = record.values[name]
        if name == "rotations":
            signs = np.where(np.einsum("ij,ij->i", mine, values) < 0, -1.0, 1.0)
            values = values * signs[:, None]
        if not np.array_equal(mine, values):
            return False
    return True


# --- the search -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Channel:
    name: str
    values: Array
    tangents: Array
    bound: float
    error: Callable[[Array, Array], Array]


def _channels(batch: Batch, bounds: Bounds) -> list[_Channel]:
    first = np.repeat(batch.firsts, np.diff(np.append(batch.firsts, batch.times.size)))
    out = []
    for name, values, bound, error in (("rotations", batch.rotations, bounds.angle, rotation_errors),
                                       ("translations", batch.translations, bounds.distance, distances),
                                       ("scales", batch.scales, bounds.scale, axis_errors)):
        if values is not None:
            out.append(_Channel(name, values, tangents(batch.times, values, first, batch.last), bound, error))
    return out


def _curve(channel: _Channel, times: Array, i: Index, j: Index, k: Array) -> Array:
    """The segments [i, j] at key times `k` (n, m) -> (n, m, c), normalized for rotations.

    Where ``j == i`` (a track held at one key) the curve is that key.
    """
    ti, tj = times[i][:, None], times[j][:, None]
    span = tj - ti
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(span > 0, (times[k] - ti) / span, 0.0)
    v, m = channel.values, channel.tangents
    p = hermite(v[i][:, None], m[i][:, None], v[j][:, None], m[j][:, None], span[..., None], s[..., None])
    if channel.name == "rotations":
        p, norms = quat.scaled_unit(p)
        # A curve through (near) zero has no rotation there: over any bound.
        p[~(norms >= quat.MIN_NORM)] = np.nan
    return p


def _chunks(rows: int, width: int) -> Iterator[slice]:
    step = max(1, _CHUNK // max(width, 1))
    for begin in range(0, rows, step):
        yield slice(begin, min(begin + step, rows))


def _valid(batch: Batch, channels: list[_Channel], i: Index, j: Index) -> Mask:
    """Segments [i, j] (any spans) hold every channel's bound at every key strictly between."""
    ok = np.ones(i.size, dtype=bool)
    if i.size == 0:
        return ok
    columns = np.arange(1, max(int((j - i).max()), 2))
    for rows in _chunks(i.size, columns.size):
        si, sj = i[rows], j[rows]
        # Rows padded by repeating j - 1 (or i itself when nothing is skipped, which the curve starts at).
        k = np.maximum(np.minimum(si[:, None] + columns, sj[:, None] - 1), si[:, None])
        for channel in channels:
            live = np.flatnonzero(ok[rows])
            if live.size == 0:
                break
            got = _curve(channel, batch.times, si[live], sj[live], k[live])
            # `~(e <= bound)`: a nan error is over the bound, never silently within it.
            bad = ~(channel.error(got, channel.values[k[live]]) <= channel.bound).all(axis=1)
            ok[rows][live[bad]] = False  # a view: this writes through to `ok`
    return ok


def _reach(batch: Batch, channels: list[_Channel], x: Index) -> Index:
    """For every key x at once: a far valid end, by doubling the span, bisection, then looking past."""
    last = batch.last[x]
    good = np.minimum(x + 1, last)
    bad = np.full(x.size, -1, dtype=np.intp)
    rising = good < last
    while rising.any():
        rows = np.flatnonzero(rising)
        trial = np.minimum(x[rows] + 2 * (good[rows] - x[rows]), last[rows])
        valid = _valid(batch, channels, x[rows], trial)
        good[rows[valid]] = trial[valid]
        bad[rows[~valid]] = trial[~valid]
        rising[rows] = valid & (trial < last[rows])
    open_ = (bad >= 0) & (bad - good > 1)
    while open_.any():
        rows = np.flatnonzero(open_)
        mid = (good[rows] + bad[rows]) // 2
        valid = _valid(batch, channels, x[rows], mid)
        good[rows[valid]] = mid[valid]
        bad[rows[~valid]] = mid[~valid]
        open_[rows] = bad[rows] - good[rows] > 1
    for _ in range(_LOOK_PAST_ROUNDS):
        better = good.copy()
        for ahead in range(1, _LOOK_PAST + 1):
            trial = np.minimum(good + ahead, last)
            valid = _valid(batch, channels, x, trial)
            better = np.where(valid, np.maximum(better, trial), better)
        if (better == good).all():
            break
        good = better
    return good


def _walk(batch: Batch, channels: list[_Channel], starts: Index) -> Index:
    """Greedy furthest-reach walks from every start to its track's last key, all tracks in step."""
    kept = [starts]
    x = starts
    moving = x < batch.last[x]
    while moving.any():
        x = x[moving]
        x = _reach(batch, channels, x)
        kept.append(x)
        moving = x < batch.last[x]
    return np.concatenate(kept)


def errors(batch: Batch, channels: list[_Channel], kept: Index) -> dict[str, Array]:
    """Per channel the error at every key of the final curve through `kept` (sorted), shape (N,).

    Kept keys are where the curve passes through the key itself: their error is zero.
    A track reduced to its first key is held there.
    """
    n = batch.times.size
    mask = np.zeros(n, dtype=bool)
    mask[kept] = True
    segment = np.cumsum(mask) - 1
    skipped = np.flatnonzero(~mask)
    i = kept[segment[skipped]]
    after = np.append(kept, n)[segment[skipped] + 1]
    j = np.where(after <= batch.last[skipped], after, i)  # past a one-key track's key: held
    out = {}
    for channel in channels:
        error = np.zeros(n)
        for rows in _chunks(skipped.size, 1):
            got = _curve(channel, batch.times, i[rows], j[rows], skipped[rows, None])[:, 0]
            error[skipped[rows]] = channel.error(got, channel.values[skipped[rows]])
        out[channel.name] = error
    return out


@dataclass(frozen=True)
class Result:
    """What :func:`search` found: kept keys, errors at every key, and the curve's data."""

    kept: Index
    errors: dict[str, Array]
    values: dict[str, Array]
    tangents: dict[str, Array]

    def record(self, times: Array, rows: Index) -> CubicKeys:
        """The :class:`CubicKeys` of one track whose kept keys are the batch rows `rows`."""
        return CubicKeys(np.array(times), {name: self.values[name][rows] for name in self.values},
                         {name: self.tangents[name][rows] for name in self.tangents})


def search(batch: Batch, bounds: Bounds) -> Result:
    """Kept keys (global indices, sorted) of every track of `batch` for a cubic curve within `bounds`.

    Tracks within the bound of their first key keep that key alone; two-key tracks keep
    both. The result is measured once more at every key; a key over the bound (which
    the search's own tests rule out) is kept, which always ends: every key kept, every
    error is zero.
    """
    channels = _channels(batch, bounds)
    constant = holds_first_key(batch, bounds)
    firsts = batch.firsts
    kept = np.sort(np.concatenate([firsts[constant], _walk(batch, channels, firsts[~constant])]))
    while True:
        measured = errors(batch, channels, kept)
        over = np.zeros(batch.times.size, dtype=bool)
        for channel in channels:
            over |= ~(measured[channel.name] <= channel.bound)
        if not over.any():
            break
        kept = np.union1d(kept, np.flatnonzero(over))
    return Result(kept, measured, {c.name: c.values for c in channels}, {c.name: c.tangents for c in channels})
