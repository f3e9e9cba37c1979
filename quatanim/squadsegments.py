"""Testing many SQUAD segments against the bound at once: the evaluation behind :mod:`quatanim.squadsearch`.

A SQUAD segment ``[b, c]`` between kept keys is a function of the kept keys
``a, b, c, d`` around it (-1 beyond a track's end). Its parts read fewer of them:

* the slerp between its keys, and its linear translations and scales, read ``b, c``
  (a *pair*);
* its control at ``b`` reads ``a, b, c`` (Boyle's rate at ``b`` is the mean of the two
  secants there), and its control at ``c`` reads ``b, c, d``.

The dynamic programme of :mod:`quatanim.squadsearch` asks about every ``a`` and ``d``
for each pair (up to 49 of them), so :class:`Segments` computes each part once per
pair or per triple, and only the slerp between the controls and the outer slerp once
per segment. :func:`holds` also stops testing a segment at its first key over the
bound: it tries first the key where another segment of the same pair was worst.

The arithmetic is the kernels' own, operation for operation, on the same values
(:func:`interpolate._squad_offsets`'s, link by link, for the controls;
:func:`interpolate._slerp_plan`, :func:`interpolate._squad_blend` and
:func:`interpolate._onto_sphere` for the samples), so a segment with kept neighbours on
both sides has the errors :func:`interpolate.sample_rotations` gives on the reduced
track (tests/test_reduce_squad_segments.py checks them against the kernel and numpy-quaternion).
Beside a track's end, a virtual neighbour continuing the end segment's secant
stands in for the kernels' end rule (the same rate, to rounding); the reduction's
final check on each whole track is the kernels' own.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from . import interpolate, quat
from .keysearch import Batch, Bounds, axis_errors, distances, rotation_errors

__all__ = ["Segments", "Verdicts", "factor", "holds", "verdicts"]

Array = NDArray[np.float64]
Index = NDArray[np.intp]
Mask = NDArray[np.bool_]

# Skipped keys per kernel call: bounds the memory of the temporaries (about 1 kB per key).
_CHUNK = 1 << 17
# Samples evaluated together inside a call, so that the temporaries stay in cache.
_BLOCK = 16384


@dataclass(frozen=True)
class Verdicts:
    """Per tested segment: whether it holds every key it skips, and its worst key."""

    holds: Mask
    worst: Index  # -1 where the segment skips no key
    score: Array  # worst error over the bound (0 where the segment skips nothing)


def _aligned(values: Array, to: Array) -> Array:
    """`values` negated where that makes their dot product with `to` non-negative (as make_continuous)."""
    return values * np.where(np.einsum("ij,ij->i", values, to) < 0, -1.0, 1.0)[:, None]


@dataclass(frozen=True)
class _Links:
    """Per link ``x -> y`` of two keys of one track: the kernels' ``log(q_x⁻¹ q_y)`` (3-vector), span and hold."""

    logs: Array
    spans: Array
    holds: Mask

    @classmethod
    def between(cls, qx: Array, qy: Array, tx: Array, ty: Array) -> _Links:
        """Links from `qx` to `qy` (aligned to `qx` here) at times `tx`, `ty`, as :func:`interpolate._squad_offsets`."""
        qy = _aligned(qy, qx)
        holds = interpolate.rotation_holds(np.stack([qx, qy], axis=1).reshape(-1, 4))[0::2]
        logs = quat.log(quat.multiply(quat.conjugate(qx), qy))[:, 1:]
        logs[holds] = 0.0
        return cls(logs, ty - tx, holds)

    def __getitem__(self, rows: Index) -> _Links:
        return _Links(self.logs[rows], self.spans[rows], self.holds[rows])


def _outer(batch: Batch, links: _Links, outer: Index, b: Index, c: Index, side: int) -> _Links:
    """The outer links ``a -> b`` (`side` -1) or ``c -> d`` (1) of triples, by row of `links` (-1: virtual).

    Beside a track's end the kernel takes the end segment's secant as the key
    rate; a virtual neighbour one span away on the same secant makes the mean of
    the two secants that rate (to rounding), so end segments are tested as any other.
    """
    out = links[np.maximum(outer, 0)]
    virtual = np.flatnonzero(outer < 0)
    if virtual.size:
        q, t = np.asarray(batch.rotations), batch.times
        qb, qc = q[b[virtual]], _aligned(q[c[virtual]], q[b[virtual]])
        step = quat.multiply(quat.conjugate(qb), qc)
        span = t[c[virtual]] - t[b[virtual]]
        if side < 0:
            made = _Links.between(quat.multiply(qb, quat.conjugate(step)), qb, t[b[virtual]] - span, t[b[virtual]])
        else:
            made = _Links.between(qc, quat.multiply(qc, step), t[c[virtual]], t[c[virtual]] + span)
        out.logs[virtual], out.spans[virtual], out.holds[virtual] = made.logs, made.spans, made.holds
    return out


def _offsets(before: _Links, after: _Links, own: _Links, side: int) -> Array:
    """SQUAD's control offsets of the links `own` (3-vectors, (P, 3)), link by link.

    `side` -1: ``v_a`` at the start of `own`, whose rate reads the links ``before, own``;
    1: ``v_b`` at its end, whose rate reads ``own, after``. The operations are those of
    :func:`interpolate._squad_offsets` in the same order, so the results are the same.
    """
    outer = before if side < 0 else after
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        slopes = (outer.logs / outer.spans[:, None], own.logs / own.spans[:, None])
        rates = 0.5 * (slopes[0] + slopes[1])
        rates[outer.holds | own.holds] = 0.0  # clamped at either end of a hold
        spans = own.spans[:, None]
        return 0.5 * (spans * rates - own.logs) if side < 0 else 0.5 * (own.logs - spans * rates)


@dataclass(frozen=True)
class _Curves:
    """The rotation parts of :class:`Segments`: the slerp between each link's keys, and the controls."""

    on_arc: interpolate.Evaluator  # evaluated by link
    near: Array  # (Pn, 4): the control at b of each triple a, b, c
    far: Array  # (Pf, 4): the control at c of each triple b, c, d


def _curves(batch: Batch, x: Index, y: Index, inverse_span: Array, near: tuple[Index, Index],
            far: tuple[Index, Index]) -> _Curves:
    """The links' slerps and the triples' controls (see :meth:`Segments.of` for `near` and `far`).

    Links ``x -> y`` (L,); `near` = (outer link ``a -> b`` or -1, own link) per triple ``a, b, c``;
    `far` = (own link, outer link ``c -> d`` or -1) per triple ``b, c, d``.
    """
    q, t = np.asarray(batch.rotations), batch.times
    qy = _aligned(q[y], q[x])
    links = _Links.between(q[x], qy, t[x], t[y])
    # A hold ends where it starts (as interpolate._held_keys).
    end = np.where(links.holds[:, None], q[x], qy)
    on_arc = interpolate._slerp_plan(q[x], end, inverse_span)
    with np.errstate(over="ignore", invalid="ignore"):  # non-finite offsets give nan controls (see _squad_offsets)
        before, own = near
        offsets = _offsets(_outer(batch, links, before, x[own], y[own], -1), links, links[own], -1)
        near_controls = quat.multiply(q[x[own]], quat.exp(interpolate._pure(offsets)))
        own, after = far
        offsets = _offsets(links, _outer(batch, links, after, x[own], y[own], 1), links[own], 1)
        # The control at c starts from c, or from b where [b, c] is a hold.
        far_controls = quat.multiply(end[own], quat.exp(interpolate._pure(offsets)))
    return _Curves(on_arc, near_controls, far_controls)


@dataclass(frozen=True)
class Segments:
    """Segments ``[b, c]`` with their outer neighbours, factored by what each part of their curve reads.

    Build with :func:`factor` (any segments) or :meth:`of` (a factoring the caller knows).

    Attributes
    ----------
    b, c : ndarray of int, shape (L,)
        The links: pairs of keys of one track, ``b < c``. Each segment is one; the
        others are outer links ``a -> b`` and ``c -> d`` of segments.
    pair : ndarray of int, shape (M,)
        Each segment's link.
    near, far : ndarray of int, shape (M,)
        Each segment's triple ``a, b, c`` and ``b, c, d``: its row of the controls.
    inverse_span : ndarray, shape (L,)
        ``1 / (t_c - t_b)`` per link.
    curves : _Curves or None
        The controls (each on the hemisphere of its link's ``b``) and the links'
        slerps; None without rotations.
    """

    b: Index
    c: Index
    pair: Index
    near: Index
    far: Index
    inverse_span: Array
    curves: _Curves | None

    @classmethod
    def of(cls, batch: Batch, b: Index, c: Index, pair: Index, near: tuple[Index, Index, Index],
           far: tuple[Index, Index, Index]) -> Segments:
        """Segments on the links ``(b, c)``, given how they factor.

        Parameters
        ----------
        batch : Batch
        b, c : ndarray of int, shape (L,)
        pair : ndarray of int, shape (M,)
            Each segment's link.
        near : tuple of three ndarray of int, shapes (Pn,), (Pn,), (M,)
            The triples ``a, b, c``: each one's links ``a -> b`` (-1: ``b`` is a
            track's first key) and ``b -> c``, and each segment's triple.
        far : tuple of three ndarray of int, shapes (Pf,), (Pf,), (M,)
            The triples ``b, c, d``: their links ``b -> c`` and ``c -> d`` (-1: ``c``
            is a track's last key), and each segment's triple.
        """
        t = batch.times
        inverse_span = 1.0 / (t[c] - t[b])
        curves = None
        if batch.rotations is not None:
            curves = _curves(batch, b, c, inverse_span, (near[0], near[1]), (far[0], far[1]))
        return cls(b, c, pair, near[2], far[2], inverse_span, curves)

    @property
    def skipped(self) -> Index:
        """Keys each segment skips, shape (M,)."""
        return (self.c - self.b - 1)[self.pair]


def factor(batch: Batch, a: Index, b: Index, c: Index, d: Index) -> Segments:
    """:class:`Segments` ``[b[m], c[m]]`` with outer kept neighbours ``a[m]``, ``d[m]`` (-1: a track's end).

    Parameters
    ----------
    batch : Batch
    a, b, c, d : ndarray of int, shape (M,)
        Keys of `batch`; ``a < b < c < d`` in one track.
    """
    n = batch.times.size + 1
    own, before, after = b * n + c, np.where(a < 0, -1, a * n + b), np.where(d < 0, -1, c * n + d)
    codes = np.unique(np.concatenate([own, before[a >= 0], after[d >= 0]]))

    def link(code: Index) -> Index:
        return np.where(code < 0, -1, np.searchsorted(codes, code)).astype(np.intp)

    pair = link(own)
    near_codes, near_rows = np.unique(pair * n + (a + 1), return_inverse=True)
    far_codes, far_rows = np.unique(pair * n + (d + 1), return_inverse=True)
    near_first = np.unique(near_rows, return_index=True)[1]
    far_first = np.unique(far_rows, return_index=True)[1]
    return Segments.of(batch, (codes // n).astype(np.intp), (codes % n).astype(np.intp), pair,
                       (link(before[near_first]), near_codes // n, near_rows.astype(np.intp)),
                       (far_codes // n, link(after[far_first]), far_rows.astype(np.intp)))


# --- sampling ------------------------------------------------------------------------------------


def _samples(b: Index, skipped: Index) -> tuple[Index, Index, Index]:
    """Per skipped key: its segment's position among these, and the key; and each segment's first sample."""
    owner = np.repeat(np.arange(b.size), skipped)
    starts = np.cumsum(skipped) - skipped
    return owner, np.arange(owner.size) - np.repeat(starts, skipped) + np.repeat(b + 1, skipped), starts


def _chunks(skipped: Index, rows: Index) -> Iterator[Index]:
    """`rows` (all skipping keys) in consecutive runs of about :data:`_CHUNK` skipped keys."""
    if rows.size == 0:
        return
    piece = (np.cumsum(skipped[rows]) - 1) // _CHUNK  # non-decreasing
    yield from np.split(rows, np.flatnonzero(np.diff(piece)) + 1)


def _rotation_errors(batch: Batch, segments: Segments, curves: _Curves, rows: Index, owner: Index,
                     keys: Index) -> Array:
    """Rotation error of segment ``rows[owner[i]]``'s SQUAD curve at input key ``keys[i]``, for every i."""
    q, t = np.asarray(batch.rotations), batch.times
    pair = segments.pair[rows]
    start_times = t[segments.b]
    out = np.empty(keys.size)
    # Controls beside extreme spacing may be non-finite: such a sample runs away and becomes the slerp.
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inner_at = interpolate._slerp_plan(curves.near[segments.near[rows]], curves.far[segments.far[rows]],
                                           segments.inverse_span[pair])
        for low in range(0, keys.size, _BLOCK):
            own, at = owner[low:low + _BLOCK], keys[low:low + _BLOCK]
            p = pair[own]
            offset = t[at] - start_times[p]
            got = np.empty((at.size, 4))
            curves.on_arc(p, offset, got)
            inner = np.empty_like(got)
            inner_at(own, offset, inner)
            interpolate._squad_blend(got, inner, offset * segments.inverse_span.take(p))
            interpolate._onto_sphere(got, p, offset, lambda: curves.on_arc)
            out[low:low + _BLOCK] = rotation_errors(got, q[at])
    return out


def _linear(batch: Batch, values: Array, b: Index, c: Index, owner: Index, keys: Index) -> Array:
    """The linear interpolation from ``b[owner[i]]`` to ``c[owner[i]]`` at key ``keys[i]``, by the kernel."""
    t = batch.times
    chain = np.stack([b, c], axis=1).ravel()
    inverse_span = np.zeros(chain.size)
    inverse_span[0::2] = 1.0 / (t[c] - t[b])
    lookup = interpolate.Lookup(2 * owner, t[keys] - t[b][owner], inverse_span, "hold")
    return interpolate.sample_translations(t[chain], values[chain], t[keys], lookup=lookup)


def _linear_channels(batch: Batch, bounds: Bounds) -> list[tuple[Array, float, Callable[[Array, Array], Array]]]:
    return [(values, bound, error) for values, bound, error in ((batch.translations, bounds.distance, distances),
                                                                (batch.scales, bounds.scale, axis_errors))
            if values is not None]


def _worst(values: Array, owner: Index, starts: Index, keys: Index, count: int) -> tuple[Array, Index]:
    """Per segment: the largest of `values` over its samples, and the first key where it is reached."""
    score = np.maximum.reduceat(values, starts)
    at_worst = np.flatnonzero(values == score[owner])
    first = at_worst[np.append(True, owner[at_worst][1:] != owner[at_worst][:-1])]
    worst = np.empty(count, dtype=np.intp)
    worst[owner[first]] = keys[first]
    return score, worst


# --- the tests -----------------------------------------------------------------------------------


def verdicts(batch: Batch, bounds: Bounds, segments: Segments) -> Verdicts:
    """Test every segment against every key it skips: whether it holds, its worst key and score.

    The score is the worst error over its bound, over all channels (``inf`` where
    an error is not a number). Segments that skip no key hold, with score 0.
    """
    count = segments.pair.size
    out = Verdicts(np.ones(count, dtype=bool), np.full(count, -1, dtype=np.intp), np.zeros(count))
    skipped = segments.skipped
    for rows in _chunks(skipped, np.flatnonzero(skipped > 0)):
        pair = segments.pair[rows]
        owner, keys, starts = _samples(segments.b[pair], skipped[rows])
        ratio = np.zeros(keys.size)
        over = np.zeros(keys.size, dtype=bool)
        parts = [] if segments.curves is None else [
            (_rotation_errors(batch, segments, segments.curves, rows, owner, keys), bounds.angle)]
        parts += [(error(_linear(batch, values, segments.b[pair], segments.c[pair], owner, keys), values[keys]), bound)
                  for values, bound, error in _linear_channels(batch, bounds)]
        for errors, bound in parts:
            over |= ~(errors <= bound)  # nan is over
            ratio = np.fmax(ratio, errors / max(bound, 1e-300))
        ratio[np.isnan(ratio)] = np.inf
        out.holds[rows] = ~np.logical_or.reduceat(over, starts)
        out.score[rows], out.worst[rows] = _worst(ratio, owner, starts, keys, rows.size)
    return out


def _rotations_hold(batch: Batch, bound: float, segments: Segments, curves: _Curves,
                    rows: Index) -> tuple[Mask, Index]:
    """Per segment of `rows` (all skipping keys): whether its rotations hold, and its worst key."""
    held = np.ones(rows.size, dtype=bool)
    worst = np.empty(rows.size, dtype=np.intp)
    skipped = segments.skipped
    done = 0
    for part in _chunks(skipped, rows):
        owner, keys, starts = _samples(segments.b[segments.pair[part]], skipped[part])
        errors = _rotation_errors(batch, segments, curves, part, owner, keys)
        here = slice(done, done + part.size)
        held[here] = ~np.logical_or.reduceat(~(errors <= bound), starts)
        worst[here] = _worst(np.where(np.isnan(errors), np.inf, errors), owner, starts, keys, part.size)[1]
        done += part.size
    return held, worst


def _linear_hold(batch: Batch, bounds: Bounds, segments: Segments) -> Mask:
    """Per pair: whether the translations and scales hold (they read only ``b`` and ``c``)."""
    skipped = segments.c - segments.b - 1
    ok = np.ones(skipped.size, dtype=bool)
    channels = _linear_channels(batch, bounds)
    used = np.zeros(skipped.size, dtype=bool)
    used[segments.pair] = True
    for rows in _chunks(skipped, np.flatnonzero(used & (skipped > 0))) if channels else ():
        owner, keys, starts = _samples(segments.b[rows], skipped[rows])
        over = np.zeros(keys.size, dtype=bool)
        for values, bound, error in channels:
            over |= ~(error(_linear(batch, values, segments.b[rows], segments.c[rows], owner, keys), values[keys])
                      <= bound)
        ok[rows] = ~np.logical_or.reduceat(over, starts)
    return ok


def holds(batch: Batch, bounds: Bounds, segments: Segments) -> Mask:
    """Whether each segment holds every key it skips: :attr:`Verdicts.holds` of :func:`verdicts`, sooner.

    The linear channels are tested once per pair. Of the segments of one pair, the
    first is tested at every key; the others first at its worst key (where most of
    those that fail are over the bound), and at every key only if they hold there.
    """
    skipped = segments.skipped
    out = np.ones(skipped.size, dtype=bool)
    busy = skipped > 0
    open_ = busy & _linear_hold(batch, bounds, segments)[segments.pair]
    out[busy & ~open_] = False
    curves = segments.curves
    if curves is None:
        return out
    rows = np.flatnonzero(open_)
    pairs, first = np.unique(segments.pair[rows], return_index=True)
    leaders = rows[first]
    out[leaders], worst = _rotations_hold(batch, bounds.angle, segments, curves, leaders)
    probe = np.zeros(segments.b.size, dtype=np.intp)
    probe[pairs] = worst
    rest = np.delete(rows, first)
    failed = np.zeros(rest.size, dtype=bool)
    for low in range(0, rest.size, _CHUNK):
        part = rest[low:low + _CHUNK]
        errors = _rotation_errors(batch, segments, curves, part, np.arange(part.size), probe[segments.pair[part]])
        failed[low:low + _CHUNK] = ~(errors <= bounds.angle)
    out[rest[failed]] = False
    survivors = rest[~failed]
    out[survivors] = _rotations_hold(batch, bounds.angle, segments, curves, survivors)[0]
    return out
