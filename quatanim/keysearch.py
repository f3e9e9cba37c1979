"""Which keys to keep: the segment search behind :mod:`quatanim.reduction`.

All tracks of an animation are searched together, concatenated into one
:class:`Batch` whose segments never cross a track's end, so that the per-call
cost of numpy is paid once per span length rather than once per track.

``slerp`` and ``step``: whether segment ``[i, j]`` may skip the keys between
depends only on keys ``i..j``. For every key ``i`` at once (a loop over the
span ``j - i``, vectorized over ``i``) the candidate end is tested against every
skipped key, and the search from ``i`` stops when its *cone* closes: the set of
linear slopes (translations, scales) and of body angular velocities
(rotations) that satisfy every key so far is empty, which proves that no later
end can be valid. For rotations the bound uses that the exponential map of
SO(3) is 1-Lipschitz and its inverse ``(r/2)/sin(r/2)``-Lipschitz on a geodesic
ball of radius ``r < pi/2``, so each skipped key confines the angular velocity
to a Euclidean ball (the cone keeps a ball enclosing the intersection). The
result is every valid segment and the furthest valid end ``reach(i)`` of
every key.

The fewest keys is a shortest path over valid segments. Walking greedily to the
furthest end is optimal wherever, at each key ``x`` the walk visits, no earlier
key reaches further than ``x`` (exchange argument). Keys that no valid segment
skips must be kept by every solution, so they cut a track into independent
pieces; a piece where the walk fails that test is solved exactly by dynamic
programming (all such pieces at once, one loop over the position in the
piece). Both are exact, so the count is proven minimal, unless a key's cone is
still open after ``EXHAUSTIVE_SPAN`` keys: such keys are extended by galloping
when the walk visits them, every piece of such a track is solved over the
segments known (never worse than the walk), and its count is not proven minimal.

``squad`` is searched by :mod:`quatanim.squadsearch`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from . import quat

__all__ = [
    "Batch", "Bounds", "axis_errors", "distances", "gallop", "holds_first_key", "rotation_errors", "search",
]

Array = NDArray[np.float64]
Index = NDArray[np.intp]
Mask = NDArray[np.bool_]

#: Spans up to this many keys are searched exhaustively for every key at once.
EXHAUSTIVE_SPAN = 16
# Open keys' ends are looked past by this many keys, for at most this many rounds.
_LOOK_PAST = 8
_LOOK_PAST_ROUNDS = 4
# Below this many walks still going, the walk is a pointer chase in Python.
_FEW_WALKS = 32
_CHASE_WINDOW = 4096
# Starts swept together, and rows of a long error measure (loops over blocks, so that the
# temporaries stay in cache).
_SWEEP_BLOCK = 32768
_BLOCK = 16384
# Pieces longer than this are left to the walk (the programme loops over the position in a piece).
_LONGEST_PIECE = 20000
# Keys probed before a long candidate segment is tested in full.
_PROBES = 6
# Keys per track probed before a track is tested in full for being constant.
_HOLD_PROBES = 8
# Rounding slack of the pruning tests, which may only ever be looser than the truth.
_SLACK = 1e-7
# Rounding guard of the fast rotation test, in |dot| units (a 4-vector dot is good to ~3e-16).
_DOT_GUARD = 8e-16
# Below this bound (radians) the rotation test compares interpolated points, not dot products,
# with a guard for the kernels' own rounding (a few ulps of a unit quaternion).
_SMALL_ANGLE = 1e-4
_ANGLE_GUARD = 4e-15


@dataclass(frozen=True)
class Bounds:
    """The error bound: radians, file units, scale factor (validated by the caller)."""

    angle: float
    distance: float
    scale: float


def rotation_errors(a: Array, b: Array) -> Array:
    """Rotation angle between unit quaternions `a` and `b` (..., 4), sign-insensitive, radians.

    ``4 atan2(|a - s b|, |a + s b|)`` with ``s`` the sign of ``a . b``: full relative
    precision at small angles, where ``2 arccos |a . b|`` loses half the digits.
    """
    if a.ndim == 2 and a.shape == b.shape and a.shape[0] > _BLOCK:
        # Long lists in blocks, so that the temporaries stay in cache.
        out = np.empty(a.shape[0])
        for low in range(0, a.shape[0], _BLOCK):
            out[low:low + _BLOCK] = _rotation_errors(a[low:low + _BLOCK], b[low:low + _BLOCK])
        return out
    return _rotation_errors(a, b)


def _rotation_errors(a: Array, b: Array) -> Array:
    sign = np.where(np.einsum("...i,...i->...", a, b) < 0, -1.0, 1.0)[..., None]
    near = b * sign
    diff = a - near
    summ = a + near
    return 4.0 * np.arctan2(np.sqrt(np.einsum("...i,...i->...", diff, diff)),
                            np.sqrt(np.einsum("...i,...i->...", summ, summ)))


def distances(a: Array, b: Array) -> Array:
    """Euclidean distance between 3-vectors, (..., 3) -> (...)."""
    d = a - b
    return np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2])


def axis_errors(a: Array, b: Array) -> Array:
    """Largest absolute per-axis difference, (..., 3) -> (...)."""
    return np.abs(a - b).max(axis=-1)


@dataclass(frozen=True)
class Batch:
    """Tracks concatenated for the search. Channels a track lacks are filled with constants.

    Attributes
    ----------
    times : ndarray, shape (N,)
    rotations : ndarray, shape (N, 4), or None
        Unit and hemisphere-continuous.
    translations, scales : ndarray, shape (N, 3), or None
    last : ndarray of int, shape (N,)
        Index of the last key of each key's own track.
    firsts : ndarray of int, shape (T,)
        Index of each track's first key.
    """

    times: Array
    rotations: Array | None
    translations: Array | None
    scales: Array | None
    last: Index
    firsts: Index

    @classmethod
    def of(cls, tracks: Sequence[tuple[Array, Array | None, Array | None, Array | None]]) -> Batch:
        """From ``(times, rotations, translations, scales)`` per track."""
        sizes = np.array([len(t[0]) for t in tracks], dtype=np.intp)
        firsts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.intp)
        last = np.repeat(firsts + sizes - 1, sizes)

        def joined(column: int, fill: Array) -> Array | None:
            if all(t[column] is None for t in tracks):
                return None
            return np.concatenate([np.broadcast_to(fill, (len(t[0]), fill.size)) if t[column] is None
                                   else np.asarray(t[column]) for t in tracks])

        rotations = joined(1, np.array([1.0, 0.0, 0.0, 0.0]))
        if rotations is not None:  # a fresh array (the concatenation): corrected in place
            rotations = quat.make_continuous_in_place(np.asarray(rotations, dtype=np.float64))
        return cls(np.asarray(np.concatenate([t[0] for t in tracks]), dtype=np.float64), rotations,
                   joined(2, np.zeros(3)), joined(3, np.ones(3)), last, firsts)

    @property
    def sizes(self) -> Index:
        """Keys per track, shape (T,)."""
        return np.diff(np.append(self.firsts, self.times.size))

    def subset(self, numbers: Index) -> Batch:
        """The tracks `numbers` (sorted) alone, sharing this batch's values (no second hemisphere pass)."""
        if numbers.size == self.firsts.size:
            return self
        sizes = self.sizes[numbers]
        rows = _ranges(self.firsts[numbers], sizes)
        firsts = (np.cumsum(sizes) - sizes).astype(np.intp)

        def pick(values: Array | None) -> Array | None:
            return None if values is None else values[rows]

        return Batch(self.times[rows], pick(self.rotations), pick(self.translations), pick(self.scales),
                     np.repeat(firsts + sizes - 1, sizes), firsts)


def holds_first_key(batch: Batch, bounds: Bounds) -> Mask:
    """Per track: every key within the bound of the track's first key (the track can be that one key)."""
    firsts, sizes = batch.firsts, batch.sizes
    # Most tracks move: one of a few spread keys beyond the bound settles those cheaply, and only
    # the remaining candidates are checked key by key.
    probes = (firsts[:, None] + (sizes - 1)[:, None] * np.arange(1, _HOLD_PROBES + 1) // _HOLD_PROBES).ravel()
    candidate = _within(batch, bounds, np.repeat(firsts, _HOLD_PROBES), probes).reshape(-1, _HOLD_PROBES).all(axis=1)
    holds = np.zeros(firsts.size, dtype=bool)
    numbers = np.flatnonzero(candidate)
    if numbers.size:
        keys = _ranges(firsts[numbers], sizes[numbers])
        ok = _within(batch, bounds, np.repeat(firsts[numbers], sizes[numbers]), keys)
        holds[numbers] = np.logical_and.reduceat(ok, np.cumsum(sizes[numbers]) - sizes[numbers])
    return holds


def _within(batch: Batch, bounds: Bounds, a: Index, b: Index) -> Mask:
    """Keys `b` within the bound of keys `a`, every channel."""
    ok = np.ones(a.size, dtype=bool)
    if batch.rotations is not None:
        ok &= rotation_errors(batch.rotations[a], batch.rotations[b]) <= bounds.angle
    if batch.translations is not None:
        ok &= distances(batch.translations[a], batch.translations[b]) <= bounds.distance
    if batch.scales is not None:
        ok &= axis_errors(batch.scales[a], batch.scales[b]) <= bounds.scale
    return ok


def _ranges(starts: Index, sizes: Index) -> Index:
    """The concatenated ranges ``starts[p] .. starts[p] + sizes[p] - 1``."""
    offsets = np.cumsum(sizes) - sizes
    return np.arange(int(sizes.sum()), dtype=np.intp) + np.repeat(starts - offsets, sizes)


# --- segment tests ----------------------------------------------------------------------------


def _linear(values: Array, times: Array, i: Index, j: Index, k: Index) -> Array:
    """Linear interpolation from key i to key j at keys k (n, m), in the kernel's operation order."""
    slope = (values[j] - values[i]) * (1.0 / (times[j] - times[i]))[:, None]
    offset = times[k] - times[i][:, None]
    return slope[:, None, :] * offset[..., None] + values[i][:, None, :]


def _arcs(q: Array, i: Index, j: Index) -> tuple[Array, Array]:
    """Per segment [i, j]: the signed dot product of its keys and their 4-vector angle (shorter way)."""
    qi, qj = q[i], q[j]
    dot = np.einsum("ij,ij->i", qi, qj)
    return dot, quat.half_angle_between(qi, qj * np.where(dot < 0, -1.0, 1.0)[:, None])


def _slerp_rotation_valid(q: Array, t: Array, bounds: Bounds, i: Index, j: Index, k: Index, dot: Array,
                          theta: Array) -> Mask:
    """The slerp from key i to key j stays within the angle at every key k, via 4-vector dot products.

    `dot`, `theta`: as :func:`_arcs` gives them.
    """
    qi = q[i]
    qj = q[j] * np.where(dot < 0, -1.0, 1.0)[:, None]
    theta = np.maximum(theta, 1e-200)[:, None]
    sin_theta = np.sin(theta)
    u = (t[k] - t[i][:, None]) / (t[j] - t[i])[:, None]
    qk = q[k]
    # With θ floored at 1e-200, equal keys give the limit weights (1 - u, u) without a branch.
    wi = np.sin((1.0 - u) * theta)
    wi /= sin_theta
    wj = np.sin(u * theta)
    wj /= sin_theta
    if bounds.angle < _SMALL_ANGLE:
        # |dot| near 1 cannot resolve such angles: compare the points themselves.
        points = wi[..., None] * qi[:, None, :] + wj[..., None] * qj[:, None, :]
        return np.asarray((rotation_errors(points, qk) <= bounds.angle - _ANGLE_GUARD).all(axis=1), dtype=bool)
    dots = np.abs(wi * np.einsum("nd,nmd->nm", qi, qk) + wj * np.einsum("nd,nmd->nm", qj, qk))
    return (dots >= math.cos(bounds.angle / 2) + _DOT_GUARD).all(axis=1)


def _skipped(i: Index, j: Index, columns: Index | None = None) -> Index:
    """The keys strictly between i and j, as (n, max span - 1) rows padded by repeating j - 1.

    A repeated key is tested twice, which changes nothing; a segment with nothing to skip
    gets key i itself, which every test passes (the curve starts exactly there).
    """
    if columns is None:
        columns = np.arange(1, max(int((j - i).max()), 2))
    return np.maximum(np.minimum(i[:, None] + columns, j[:, None] - 1), i[:, None])


def _vectors_valid(batch: Batch, bounds: Bounds, i: Index, j: Index, k: Index) -> Mask:
    """Linear translations and scales of segments [i, j] stay within bounds at keys k (n, m)."""
    ok = np.ones(i.shape[0], dtype=bool)
    if batch.translations is not None:
        got = _linear(batch.translations, batch.times, i, j, k)
        ok &= (distances(got, batch.translations[k]) <= bounds.distance).all(axis=1)
    if batch.scales is not None:
        got = _linear(batch.scales, batch.times, i, j, k)
        ok &= (axis_errors(got, batch.scales[k]) <= bounds.scale).all(axis=1)
    return ok


def _segments_valid(batch: Batch, bounds: Bounds, i: Index, j: Index, method: str,
                    step_rotations: bool = False, arcs: tuple[Array, Array] | None = None,
                    span: int | None = None) -> Mask:
    """Full test of segments [i, j] (any spans). For ``step`` rotations are tested only if `step_rotations`.

    `arcs`: for ``slerp``, each segment's signed key dot product and 4-vector angle, if known;
    `span`: ``j - i`` if it is the same for every segment (then nothing needs padding).
    """
    k = _skipped(i, j) if span is None else i[:, None] + np.arange(1, span)
    ok = _vectors_valid(batch, bounds, i, j, k)
    if batch.rotations is None or not ok.any():
        return ok
    rows = np.flatnonzero(ok)
    q = batch.rotations
    if method == "step":
        if step_rotations:
            ok[rows] = (rotation_errors(q[i[rows], None], q[k[rows]]) <= bounds.angle).all(axis=1)
        return ok
    dot, theta = _arcs(q, i, j) if arcs is None else arcs
    if k.shape[1] > 2 * _PROBES:
        # A few evenly spread keys first: most invalid candidates fail there, cheaply.
        spans = (j[rows] - i[rows])[:, None]
        probe = i[rows, None] + np.rint(1 + (spans - 2) * np.linspace(0, 1, _PROBES)).astype(np.intp)
        probe = np.maximum(np.minimum(probe, j[rows, None] - 1), i[rows, None])
        rows = rows[_slerp_rotation_valid(q, batch.times, bounds, i[rows], j[rows], probe, dot[rows], theta[rows])]
        ok[:] = False
        ok[rows] = True
    ok[rows] = _slerp_rotation_valid(q, batch.times, bounds, i[rows], j[rows], k[rows], dot[rows], theta[rows])
    return ok


def gallop(x: Index, good: Index, last: Index, valid: Callable[[Index, Index], Mask]) -> Index:
    """For every start x at once: a far end in ``[good, last]`` that ``valid(x, end)`` accepts, by doubling the
    span from x, then bisection. `good` (valid, and updated in place) is where each search starts."""
    bad = np.full(x.size, -1, dtype=np.intp)
    rising = good < last
    while rising.any():
        rows = np.flatnonzero(rising)
        trial = np.minimum(x[rows] + 2 * (good[rows] - x[rows]), last[rows])
        ok = valid(x[rows], trial)
        good[rows[ok]] = trial[ok]
        bad[rows[~ok]] = trial[~ok]
        rising[rows] = ok & (trial < last[rows])
    open_ = (bad >= 0) & (bad - good > 1)
    while open_.any():
        rows = np.flatnonzero(open_)
        mid = (good[rows] + bad[rows]) // 2
        ok = valid(x[rows], mid)
        good[rows[ok]] = mid[ok]
        bad[rows[~ok]] = mid[~ok]
        open_[rows] = bad[rows] - good[rows] > 1
    return good


def _extend(batch: Batch, bounds: Bounds, method: str, x: Index, good: Index) -> Index:
    """For every x at once: a far valid end beyond `good` (valid), by doubling the span, then bisection."""
    last = batch.last[x]
    gallop(x, good, last, lambda i, j: _segments_valid(batch, bounds, i, j, method, step_rotations=True))
    # Validity is not monotone in the end: look a little past the boundary found.
    ahead = np.arange(1, _LOOK_PAST + 1)
    for _ in range(_LOOK_PAST_ROUNDS):
        # All the ends past each boundary in one test: rows (x, good + ahead).
        trial = np.minimum(good[:, None] + ahead, last[:, None])
        valid = _segments_valid(batch, bounds, np.repeat(x, _LOOK_PAST), trial.ravel(), method,
                                step_rotations=True).reshape(trial.shape)
        better = np.maximum(good, np.where(valid, trial, good[:, None]).max(axis=1))
        if (better == good).all():
            break
        good = better
    return good


# --- the cones -----------------------------------------------------------------------------------


def _norms(v: Array) -> Array:
    """Euclidean lengths of the columns of `v` (3, n)."""
    return np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


class _Ball:
    """Per-start balls enclosing the admissible velocities (vectorized over starts), centres (3, n)."""

    def __init__(self, count: int):
        self.center = np.zeros((3, count))
        self.radius = np.full(count, np.inf)
        self.bounded = False  # False while every radius is still infinite

    def admits(self, point: Array) -> Mask:
        return ~(_norms(point - self.center) > self.radius * (1 + _SLACK) + 1e-300)

    def gap(self, center: Array, radius: Array) -> tuple[Array | None, Mask]:
        """Distances from the centres to `center`, and where ``self ∩ B(center, radius)`` is empty."""
        if not self.bounded:  # infinite balls meet every ball (the distances are not needed)
            return None, np.zeros(radius.shape, dtype=bool)
        d = _norms(center - self.center)
        with np.errstate(invalid="ignore", over="ignore"):
            return d, d > (self.radius + radius) * (1 + _SLACK) + 1e-300

    def intersect(self, rows: Index | None, center: Array, radius: Array, d: Array | None) -> None:
        """Keep `rows` only (all if None), each shrunk to a ball containing ``self ∩ B(center, radius)``.

        `d` is :meth:`gap`'s distance. An infinite `radius` is no constraint. Where the
        two spheres cross with the plane of their circle between the centres, the
        circle's ball contains the lens; otherwise the smaller ball that contains it is kept.
        """
        if rows is not None:
            self.center, self.radius = self.center[:, rows], self.radius[rows]
            center, radius = center[:, rows], radius[rows]
        finite = np.isfinite(radius)
        if d is None:  # every radius infinite: the new ball is the intersection
            self.center = np.where(finite, center, self.center)
            self.radius = radius
            self.bounded = True
            return
        if rows is not None:
            d = d[rows]
        e, big = self.center, self.radius
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            x = (d * d + big * big - radius * radius) / (2 * d)  # the circle's plane, from e
            h = np.sqrt(np.maximum(big * big - x * x, 0.0))
            between = (x >= 0) & (x <= d) & (h < np.minimum(big, radius))
            mid = e + (center - e) * (x / np.where(d > 0, d, 1.0))
        take_new = finite & ((d + radius <= big) | ~np.isfinite(big) | (x > d))
        between &= finite & ~take_new
        self.center = np.where(take_new, center, np.where(between, mid, e))
        self.radius = np.where(take_new, radius, np.where(between, h * (1 + _SLACK), big))


@dataclass(frozen=True)
class _Turn:
    """From each start to one later key: the body angular velocity ``omega`` (3, n), and the keys'
    signed dot product ``dot`` and 4-vector angle ``theta`` (half the rotation angle), (n,)."""

    omega: Array
    dot: Array
    theta: Array

    def __getitem__(self, rows: Index | Mask) -> _Turn:
        return _Turn(self.omega[:, rows], self.dot[rows], self.theta[rows])

    def per(self, tau: Array) -> _Turn:
        """The same turn with ``omega`` divided by the times `tau` (n,): a rotation vector becomes a velocity."""
        return _Turn(self.omega / tau, self.dot, self.theta)


def _turn(columns: Array, i: Index | slice, k: Index | slice) -> _Turn:
    """:class:`_Turn` from keys `i` to keys `k`, with ``omega`` the rotation vector (per unit time).

    `columns` are the rotations by component (4, N); `i`, `k` index arrays or slices
    (a slice reads the keys in place, much cheaper than a gather).
    """
    a, b = columns[:, i], columns[:, k]
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    dot = aw * bw + ax * bx + ay * by + az * bz
    # vec(conj(a) b) = a_w b_v - b_w a_v - a_v x b_v, taken the shorter way (the sign of the dot)
    v = aw * b[1:]
    v -= bw * a[1:]
    v[0] -= ay * bz - az * by
    v[1] -= az * bx - ax * bz
    v[2] -= ax * by - ay * bx
    sin_half = _norms(v)
    theta = np.arctan2(sin_half, np.abs(dot))
    # |rotation vector| / |v| = 2 theta / sin(theta), 2 in the limit; signed.
    rate = np.divide(2.0 * theta, sin_half, out=np.full(sin_half.shape, 2.0), where=sin_half > 0)
    v *= np.copysign(rate, dot)
    return _Turn(v, dot, theta)


class _Cone:
    """What the keys skipped so far allow, per start: balls and boxes of velocities (3, n)."""

    def __init__(self, batch: Batch, bounds: Bounds, method: str, count: int):
        self.batch, self.bounds, self.method = batch, bounds, method
        self.rotation = _Ball(count)
        self.translation = _Ball(count)
        # By component, so that the gathers and the arithmetic run on contiguous rows.
        self.positions = None if batch.translations is None else np.ascontiguousarray(batch.translations.T)
        self.scales = None if batch.scales is None else np.ascontiguousarray(batch.scales.T)
        self.low = np.full((3, count), -np.inf)
        self.high = np.full((3, count), np.inf)

    def add(self, starts: Index, k: Index, tau: Array, turn: _Turn | None, going: Mask) -> Mask:
        """Add key k's constraint to the cones of the `going` starts; where they stay open (only those are kept).

        `tau`: the time from each start to k; `turn`: from each start to k (``slerp`` rotations), else None.
        """
        b, bounds = self.batch, self.bounds
        open_ = going.copy()
        # Every channel's emptiness first, so that the new balls are computed for the open rows only.
        updates = []
        if self.positions is not None:
            slope = (self.positions[:, k] - self.positions[:, starts]) / tau
            radius = bounds.distance / tau
            d, empty = self.translation.gap(slope, radius)
            open_ &= ~empty
            updates.append((self.translation, slope, radius, d))
        if self.scales is not None:
            slope = (self.scales[:, k] - self.scales[:, starts]) / tau
            pad = (bounds.scale / tau) * (1 + _SLACK) + 1e-300
            self.low = np.maximum(self.low, slope - pad)
            self.high = np.minimum(self.high, slope + pad)
            open_ &= ~(self.low > self.high).any(axis=0)
        if b.rotations is not None:
            if self.method == "step":
                open_ &= rotation_errors(b.rotations[starts], b.rotations[k]) <= bounds.angle
            elif turn is not None:
                # |omega tau - phi| <= angle * L(r) is necessary, r = |phi| + angle < pi/2.
                r = 2.0 * turn.theta + bounds.angle
                half = np.maximum(r / 2, 1e-300)
                radius = np.where(r < 0.99 * math.pi / 2,  # else the ball is not convex: no constraint
                                  bounds.angle * (half / np.sin(half)) / tau, np.inf)
                d, empty = self.rotation.gap(turn.omega, radius)
                open_ &= ~empty
                updates.append((self.rotation, turn.omega, radius, d))
        rows = None if open_.all() else np.flatnonzero(open_)
        for ball, center, radius, d in updates:
            ball.intersect(rows, center, radius, d)
        if rows is not None and self.scales is not None:
            self.low, self.high = self.low[:, rows], self.high[:, rows]
        return open_

    def admits(self, starts: Index, j: Index, tau: Array, turn: _Turn | None) -> Mask:
        """A necessary condition for segment [start, j] to be valid. `tau`, `turn`: from each start to j."""
        ok = np.ones(starts.size, dtype=bool)
        if self.positions is not None:
            ok &= self.translation.admits((self.positions[:, j] - self.positions[:, starts]) / tau)
        if self.scales is not None:
            slope = (self.scales[:, j] - self.scales[:, starts]) / tau
            ok &= ((slope >= self.low) & (slope <= self.high)).all(axis=0)
        if turn is not None:
            ok &= self.rotation.admits(turn.omega)
        return ok


@dataclass(frozen=True)
class _Segments:
    reach: Index
    open_at_cap: Mask
    starts: Index  # every valid segment of span >= 2
    ends: Index


def _all_segments(batch: Batch, bounds: Bounds, method: str) -> _Segments:
    """Every valid segment, and the furthest valid end of every key."""
    n = batch.times.shape[0]
    reach = np.minimum(np.arange(n, dtype=np.intp) + 1, batch.last)
    open_at_cap = np.zeros(n, dtype=bool)
    found: list[tuple[Index, Index]] = []
    every = np.flatnonzero(batch.last - np.arange(n) >= 2)
    columns = None if batch.rotations is None or method != "slerp" else np.ascontiguousarray(batch.rotations.T)
    # A start's sweep reads only the keys up to its span cap, so blocks of starts are independent;
    # blocks keep the temporaries in cache.
    for low in range(0, every.size, _SWEEP_BLOCK):
        still_open = _sweep(batch, bounds, method, columns, every[low:low + _SWEEP_BLOCK], reach, found)
        open_at_cap[still_open] = True
    empty = np.zeros(0, dtype=np.intp)
    return _Segments(reach, open_at_cap, np.concatenate([f[0] for f in found] or [empty]),
                     np.concatenate([f[1] for f in found] or [empty]))


def _sweep(batch: Batch, bounds: Bounds, method: str, columns: Array | None, starts: Index, reach: Index,
           found: list[tuple[Index, Index]]) -> Index:
    """Spans 2 to ``EXHAUSTIVE_SPAN`` from `starts`: valid segments into `found` and `reach`; the starts left open.

    `columns`: the rotations by component (4, N) for ``slerp``, else None. Per start the
    sweep carries its time, room to its track's end, and the time and turn to its last
    candidate end, so that each key is gathered once per span.
    """
    cone = _Cone(batch, bounds, method, starts.size)
    times = batch.times
    start_time, room = times[starts], batch.last[starts] - starts
    # Every start of the block for the first two spans: read the keys in place (slices), then pick the starts.
    first, rows = int(starts[0]), starts - starts[0]
    block = slice(first, int(starts[-1]) + 1)
    ahead = [slice(first + d, int(starts[-1]) + 1 + d) for d in (1, 2)]
    tau_k = (times[ahead[0]] - times[block])[rows]
    to_k = None if columns is None else _turn(columns, block, ahead[0])[rows].per(tau_k)
    for span in range(2, EXHAUSTIVE_SPAN + 1):
        k = starts + span - 1
        alive = cone.add(starts, k, tau_k, to_k, room >= span)
        if not alive.all():
            starts, start_time, room, tau_k = starts[alive], start_time[alive], room[alive], tau_k[alive]
            if starts.size == 0:
                return starts
            if to_k is not None:
                to_k = to_k[alive]
        j = starts + span
        if span == 2 and starts.size == rows.size:
            tau_j = (times[ahead[1]] - times[block])[rows]
            to_j = None if columns is None else _turn(columns, block, ahead[1])[rows].per(tau_j)
        else:
            tau_j = times[j] - start_time
            to_j = None if columns is None else _turn(columns, starts, j).per(tau_j)
        admitted = np.flatnonzero(cone.admits(starts, j, tau_j, to_j))
        if admitted.size:
            arcs = None if to_j is None else (to_j.dot[admitted], to_j.theta[admitted])
            valid = admitted[_segments_valid(batch, bounds, starts[admitted], j[admitted], method, arcs=arcs,
                                             span=span)]
            if valid.size:
                reach[starts[valid]] = j[valid]
                found.append((starts[valid], j[valid]))
        to_k, tau_k = to_j, tau_j
    return starts


# --- from segments to keys ---------------------------------------------------------------------


def _walk(batch: Batch, bounds: Bounds, method: str, segments: _Segments) -> tuple[Index, Index]:
    """Greedy-furthest walks through every track, keys open at the span cap extended on the way.

    The walks of all tracks advance together, one kept key per round (vectorized over
    the tracks). A walk that reaches an open key waits; when every walk waits or is
    done, the waiting keys are extended together (vectorized) and the walks go on.
    Returns the path and the furthest known valid end of every key (open keys that
    were visited now extended).
    """
    far = segments.reach.copy()
    unknown = segments.open_at_cap.copy()
    on_path = np.zeros(far.size, dtype=bool)
    at = batch.firsts.copy()
    on_path[at] = True
    ends = batch.last[at]
    while at.size:
        going = at < ends
        at, ends = at[going], ends[going]
        movable = ~unknown[at]
        if movable.all() and at.size <= _FEW_WALKS:
            # Rounds over a handful of walks cost more than chasing each one in Python.
            at = _chase(far, unknown, on_path, at, ends)
            continue
        if movable.any():
            at = np.where(movable, far[at], at)
            on_path[at] = True
            continue
        far[at] = _extend(batch, bounds, method, at, far[at])
        unknown[at] = False
    return np.flatnonzero(on_path), far


def _chase(far: Index, unknown: Mask, on_path: Mask, at: Index, ends: Index) -> Index:
    """Walk each of a few walks on to its end or its next open key, marking `on_path`; their new positions."""
    stops, visited = [], []
    for x, end in zip(at.tolist(), ends.tolist(), strict=True):
        while x < end:
            # Python lists of a window of keys at a time: cheap steps, and no pass over the whole batch.
            low, high = x, min(x + _CHASE_WINDOW, end)
            steps, open_ = far[low:high].tolist(), unknown[low:high].tolist()
            while x < high and not open_[x - low]:
                x = steps[x - low]
                visited.append(x)
            if x < high:
                break  # at an open key
        stops.append(x)
    on_path[visited] = True
    return np.asarray(stops, dtype=np.intp)


def _exact_pieces(batch: Batch, starts: Index, ends: Index, reach: Index, path: Index, trusted: Mask) -> Index:
    """Replace the walk by a shortest path over the valid segments in every piece where it may not be optimal.

    `starts`, `ends`: every valid segment known (span >= 2). `trusted` marks keys of tracks
    whose segments are all known (no open cone): there a piece is solved only where the
    walk's optimality test fails, and the result is exact. Elsewhere every piece is
    solved over the segments known, which can only improve on the walk.
    """
    n = batch.times.shape[0]
    # Keys no valid segment skips: every solution keeps them, so they split the problem.
    cover = np.bincount(starts + 1, minlength=n + 1) - np.bincount(ends, minlength=n + 1)
    cut = np.cumsum(cover[:n]) == 0
    cut[batch.firsts] = True
    piece = np.cumsum(cut) - 1  # piece number of each key; a piece starts at its cut
    visited = path[path < batch.last[path]]
    # Reach never decreases across a cut, so one running maximum serves every piece.
    failing = visited[reach[visited] < np.maximum.accumulate(reach)[visited]]
    pieces = np.concatenate([piece[failing[trusted[failing]]], piece[visited[~trusted[visited]]]])
    if pieces.size == 0:
        return path
    pieces = np.unique(pieces)
    cut_keys = np.flatnonzero(cut)
    lo, hi = cut_keys[pieces], np.append(cut_keys, n)[pieces + 1]
    hi = np.minimum(hi, batch.last[lo])  # a track's last key closes its last piece
    # Neighbouring pieces share their cut key: solve them as one, so that every key has one piece.
    joins = np.flatnonzero(hi[:-1] == lo[1:])
    keep_lo, keep_hi = np.ones(lo.size, dtype=bool), np.ones(lo.size, dtype=bool)
    keep_lo[joins + 1] = False
    keep_hi[joins] = False
    lo, hi = lo[keep_lo], hi[keep_hi]
    small = hi - lo <= _LONGEST_PIECE  # the programme loops over the position in a piece
    lo, hi = lo[small], hi[small]
    if lo.size == 0:
        return path
    kept = _shortest_paths(n, starts, ends, lo, hi)
    # The pieces' own keys (ends included) replace the walk's there.
    chosen = np.zeros(n, dtype=bool)
    chosen[path[~_in_ranges(n, lo, hi)[path]]] = True
    chosen[kept] = True
    return np.flatnonzero(chosen)


def _in_ranges(n: int, lo: Index, hi: Index) -> Mask:
    """Keys inside any of the closed ranges [lo[p], hi[p]] (disjoint but for shared ends)."""
    count = np.bincount(lo, minlength=n + 1) - np.bincount(hi + 1, minlength=n + 1)
    return np.cumsum(count[:n]) > 0


def _shortest_paths(n: int, starts: Index, ends: Index, lo: Index, hi: Index) -> Index:
    """Fewest keys from lo[p] to hi[p] for every piece p (disjoint) over adjacent and the given segments.

    Dynamic programming over all pieces at once, one loop over the position in a
    piece. Segments up to ``EXHAUSTIVE_SPAN`` keys long go in a dense table; the few
    longer ones (found by galloping) are applied one by one at their end.
    """
    lengths = hi - lo
    inside = _in_ranges(n, lo, hi)
    keep = inside[ends] & inside[starts]
    starts, ends = starts[keep], ends[keep]
    spans = ends - starts
    dense = spans <= EXHAUSTIVE_SPAN
    width = int(spans[dense].max()) if dense.any() else 1
    # pred[row of j, d]: segment [j - d, j] is valid (d = 1 always is); rows only for the pieces' keys.
    row = np.full(n, -1, dtype=np.intp)
    members = np.flatnonzero(inside)
    row[members] = np.arange(members.size)
    pred = np.zeros((members.size, width + 1), dtype=bool)
    pred[:, 1] = True
    pred[row[ends[dense]], spans[dense]] = True
    # Long segments by the position of their end in its piece.
    piece_lo = np.repeat(lo, lengths + 1)[row[ends[~dense]]] if (~dense).any() else np.zeros(0, dtype=np.intp)
    long_by_offset: dict[int, list[tuple[int, int]]] = {}
    for start, end, base in zip(starts[~dense].tolist(), ends[~dense].tolist(), piece_lo.tolist(), strict=True):
        long_by_offset.setdefault(end - base, []).append((start, end))
    big = np.iinfo(np.int64).max // 4
    cost = np.full(n, big, dtype=np.int64)
    back = np.arange(n, dtype=np.intp)
    cost[lo] = 0
    steps = np.arange(width + 1)
    for offset in range(1, int(lengths.max()) + 1):
        live = lengths >= offset
        j = lo[live] + offset
        options_from = j[:, None] - steps
        allowed = pred[row[j]] & (options_from >= lo[live][:, None])
        options = np.where(allowed, cost[np.maximum(options_from, 0)], big)
        best = np.argmin(options, axis=1)
        cost[j] = options[np.arange(j.size), best] + 1
        back[j] = j - best
        for start, end in long_by_offset.get(offset, ()):
            if cost[start] + 1 < cost[end]:
                cost[end] = cost[start] + 1
                back[end] = start
    kept = [hi]
    node = hi
    while (node > lo).any():
        node = np.where(node > lo, back[node], node)
        kept.append(node)
    nodes = np.sort(np.concatenate(kept))
    return nodes[np.append(True, np.diff(nodes) > 0)]


def search(batch: Batch, bounds: Bounds, method: str) -> tuple[Index, Mask]:
    """The kept keys (global indices, sorted) for ``slerp`` or ``step``, and per track whether proven minimal."""
    segments = _all_segments(batch, bounds, method)
    path, far = _walk(batch, bounds, method, segments)
    track_of = np.repeat(np.arange(batch.firsts.size), np.diff(np.append(batch.firsts, batch.times.size)))
    open_tracks = np.zeros(batch.firsts.size, dtype=bool)
    open_tracks[track_of[segments.open_at_cap]] = True
    # The walk's extensions of open keys are valid segments too.
    extended = np.flatnonzero(segments.open_at_cap & (far - np.arange(far.size) >= 2))
    starts = np.concatenate([segments.starts, extended])
    ends = np.concatenate([segments.ends, far[extended]])
    kept = _exact_pieces(batch, starts, ends, far, path, ~open_tracks[track_of])
    return kept, ~open_tracks
