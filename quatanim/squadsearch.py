"""Which keys to keep under ``squad``: the segment search behind :mod:`quatanim.reduction`.

A SQUAD segment ``[b, c]`` between kept keys reads the kept keys on both sides:
its inner controls come from the key rates at ``b`` and ``c``, each the mean of
the two adjacent secants (Boyle), so its curve is a function of the four kept
keys ``a, b, c, d`` around it (a track's end has a secant rate instead).
Inserting or removing a key therefore changes three or four segments, and every
question the search asks is "do these segments, with these neighbours, hold
every input key they skip?", asked for many segments of every track at once
(:mod:`quatanim.squadsegments`: the kernels' arithmetic, each part of a segment's
curve computed once for all the neighbours it is tried with). The search:

1. **Candidates.** A curve baked from sparse keys is one smooth piece per
   segment; at its keys a derivative jumps (angular acceleration for SQUAD, jerk
   for a C2 spline, slope for linear translations). Keys where the one-sided
   finite differences of the two sides disagree by much more than either side's
   own curvature are the candidates, with the first and last key.
2. **A dynamic programme over the candidates** (:func:`_choose`): the state is
   the last three kept keys, so every segment is judged with its true
   neighbours; it finds the fewest failing segments, then the fewest keys. On a
   curve baked by SQUAD from sparse keys, these are the original keys, exactly.
   Every run's segment is tested up front (:func:`squadsegments.holds`), then
   the programme steps through all tracks at once, one place in a track a step.
3. **Refinement and pruning.** Every failing segment gets its worst key until
   all hold; then kept keys are removed, cheapest first, in rounds of keys far
   enough apart not to interact, while their three changed segments hold.
4. Where the candidates left failing segments (curves SQUAD does not reproduce:
   spline-baked, mocap), **the programme over every key** at short spans, then
   pruning; and where the kept keys are sparse or the track small, one round of
   the programme over the kept keys and their neighbours (which moves and drops
   keys, and is never worse: the kept keys are one of its paths). Each track
   takes the fewest keys found.

The verified greedy search of earlier versions (:func:`greedy`) is kept as a
reference for tests and benchmarks: the search above keeps fewer or as many keys
on every layout measured (benchmarks/reduce.py, ``squad_recovery``), in a small
fraction of its time. The reduction checks the result with the kernels on each
whole track before it is returned, as for every method.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from . import interpolate, quat, squadsegments
from .keysearch import Batch, Bounds, axis_errors, distances, rotation_errors

__all__ = ["candidates", "greedy", "search"]

Array = NDArray[np.float64]
Index = NDArray[np.intp]
Mask = NDArray[np.bool_]

# Kept keys this many places either side of a removed key read it (see _removal_verdicts).
_REACH = 3
# A derivative jump counts as a key where it is this many times the noise of the differences beside it,
# and above this fraction of the values' magnitude (rounding of the differences is below it).
_CLEAR = 4.0
_FLOOR = 1e-12
# Transitions of the dynamic programme per group of tracks (a few hundred bytes each while it runs).
_TRANSITIONS = 1 << 21
# Span (in keys) of the programme over every key, for tracks the candidates do not carry: three is most
# of the gain (spline-baked curves, mocap), at a cost growing with its cube.
_DENSE_SPAN = 3
# Rounds of the programme over the kept keys and their neighbours, at this span (in those candidates), on
# tracks where they are at most this fraction of the keys.
_POLISH_ROUNDS = 1
_POLISH_SPAN = 5
_POLISH_DENSITY = 0.5
_POLISH_SMALL = 200
# The derivative orders whose jumps mark keys: 1 (linear), 2 (SQUAD, C1), 3 (C2 splines).
_ORDERS = (1, 2, 3)


# --- evaluating segments ------------------------------------------------------------------------


def _evaluate(batch: Batch, bounds: Bounds, a: Index, b: Index, c: Index, d: Index) -> squadsegments.Verdicts:
    """Test segments ``[b[m], c[m]]`` whose outer kept neighbours are ``a[m]``, ``d[m]`` (-1: a track's end)."""
    return squadsegments.verdicts(batch, bounds, squadsegments.factor(batch, a, b, c, d))


# --- the kept set -------------------------------------------------------------------------------


class _Kept:
    """The kept keys of every track, with their kept neighbours (-1 beyond a track's ends)."""

    def __init__(self, batch: Batch, mask: Mask):
        self.batch = batch
        self.mask = mask.copy()
        self.mask[batch.firsts] = True
        self.mask[batch.last[batch.firsts]] = True
        self.update()

    def update(self) -> None:
        """Recompute the kept list and neighbours after the mask changed."""
        self.keys = np.flatnonzero(self.mask)
        # Position of each kept key in `keys`; neighbours in the same track, else -1.
        self.position = np.full(self.mask.size, -1, dtype=np.intp)
        self.position[self.keys] = np.arange(self.keys.size)
        is_first = np.zeros(self.keys.size, dtype=bool)
        is_first[self.position[self.batch.firsts]] = True
        self.is_first = is_first
        self.is_last = np.append(is_first[1:], True)

    def shifted(self, positions: Index, by: int) -> Index:
        """The kept keys `by` places from the kept keys at `positions` (-1 past the track's end)."""
        out = positions.copy()
        stop = self.is_last if by > 0 else self.is_first
        for _ in range(abs(by)):
            live = out >= 0
            ends = np.zeros(out.size, dtype=bool)
            ends[live] = stop[out[live]]
            out = np.where(live & ~ends, out + (1 if by > 0 else -1), -1)
        return out

    def at(self, positions: Index) -> Index:
        """Key indices of kept positions (-1 stays -1)."""
        return np.where(positions >= 0, self.keys[np.maximum(positions, 0)], -1)

    def segments(self, positions: Index) -> tuple[Index, Index, Index, Index]:
        """``a, b, c, d`` of the segments starting at the kept positions (none may be a track's last)."""
        return (self.at(self.shifted(positions, -1)), self.keys[positions], self.at(self.shifted(positions, 1)),
                self.at(self.shifted(positions, 2)))


# --- the passes ---------------------------------------------------------------------------------


def _jumps(values: Array, order: int) -> Array:
    """Per key, how clearly the `order`-th derivative of `values` (N, D) jumps there, as a signal-to-noise ratio.

    Each side's derivative at the key is extrapolated (linearly) from the
    one-sided differences on that side only; their difference is the jump. The
    noise is what the linear extrapolation misses on each side (the next
    difference). At a key of a piecewise smooth curve the jump dominates; beside
    it, one side's window straddles the key and counts it as noise.
    """
    n = values.shape[0]
    out = np.zeros(n)
    lo, hi = order + 2, n - order - 2  # keys with three one-sided differences on either side
    if hi <= lo:
        return out
    with np.errstate(all="ignore"):  # keys at the edge of float64 give non-finite scores: no candidate
        out[lo:hi] = _jump_ratios(values, order, np.arange(lo, hi))
    return out


def _jump_ratios(values: Array, order: int, i: Index) -> Array:
    diff = np.diff(values, n=order, axis=0)  # diff[j] uses keys j .. j + order, centred at j + order / 2
    half = 0.5 * order
    left = diff[i - order] + half * (diff[i - order] - diff[i - order - 1])
    right = diff[i] - half * (diff[i + 1] - diff[i])
    bend_left = diff[i - order] - 2 * diff[i - order - 1] + diff[i - order - 2]
    bend_right = diff[i] - 2 * diff[i + 1] + diff[i + 2]
    jump = np.sqrt(np.einsum("ij,ij->i", right - left, right - left))
    noise = np.sqrt(np.einsum("ij,ij->i", bend_left, bend_left)) + np.sqrt(np.einsum("ij,ij->i", bend_right,
                                                                                        bend_right))
    floor = _FLOOR * max(float(np.abs(values).max()), 1.0)
    return np.where(jump > floor, jump / (noise + floor), 0.0)


def _prominent(score: Array) -> Mask:
    """Keys whose jump stands clear of the noise, and of both neighbours' jumps."""
    out = np.zeros(score.size, dtype=bool)
    if score.size >= 3:
        middle = score[1:-1]
        out[1:-1] = (middle > _CLEAR) & (middle >= score[:-2]) & (middle >= score[2:])
    return out


def candidates(batch: Batch) -> Mask:
    """Keys where a baked smooth curve probably had a key: a derivative of some channel jumps there.

    Parameters
    ----------
    batch : Batch
        The tracks searched.

    Returns
    -------
    ndarray of bool, shape (N,)
        Each track's first and last key are candidates.
    """
    n = batch.times.size
    found = np.zeros(n, dtype=bool)
    channels: list[Array] = []
    if batch.rotations is not None:
        q = batch.rotations
        # The body-frame rotation vector from each key to the next, per time code, placed at the key.
        steps = quat.log(quat.multiply(quat.conjugate(q[:-1]), q[1:]))[:, 1:] * 2.0
        with np.errstate(all="ignore"):  # non-finite rates only make no candidates
            rates = steps / np.diff(batch.times)[:, None]
        # Integrating the rates back gives a curve whose derivatives jump where the rotation's do.
        channels.append(np.concatenate([np.zeros((1, 3)), np.cumsum(rates, axis=0)]))
    channels += [values for values in (batch.translations, batch.scales) if values is not None]
    for first, end in zip(batch.firsts.tolist(), (batch.last[batch.firsts] + 1).tolist(), strict=True):
        for values in channels:
            piece = values[first:end]
            if first > 0 and values is channels[0] and batch.rotations is not None:
                piece = piece - piece[0]  # the cumulative rates run on across tracks: only differences matter
            for order in _ORDERS:
                found[first:end] |= _prominent(_jumps(piece, order))
    found[batch.firsts] = True
    found[batch.last[batch.firsts]] = True
    return found


def _widened(batch: Batch, found: Mask) -> Mask:
    """`found` with each key's neighbours in its track."""
    out = found.copy()
    firsts = np.zeros(found.size, dtype=bool)
    firsts[batch.firsts] = True
    out[1:] |= found[:-1] & ~firsts[1:]
    out[:-1] |= found[1:] & ~firsts[1:]
    return out


@dataclass(frozen=True)
class _Transitions:
    """Every way to continue a kept run ``a, b, c`` among the candidates by ``d`` (see :func:`_choose`)."""

    source: Index  # flat state (k, s1, s0): c = C[k], b = C[k - s1], a = C[k - s1 - s0] (s0 = 0: none)
    target: Index  # flat state (k + s2, s2, s1); -1 where c is its track's last key (the run ends)
    fails: NDArray[np.int64]  # 1 where segment [b, c] breaks the bound


def _compact(slots: Index, size: int) -> tuple[Index, Index]:
    """The distinct `slots` (in ``0 .. size - 1``) numbered in order: (numbers of `slots`, the distinct slots)."""
    used = np.zeros(size, dtype=bool)
    used[slots] = True
    number = np.cumsum(used) - 1
    return number[slots], np.flatnonzero(used)


def _runs(batch: Batch, chosen: Index, span: int, k: Index, s1: Index, s0: Index, s2: Index) -> squadsegments.Segments:
    """The segments ``[b, c]`` of the runs ``a, b, c, d`` of :func:`_transitions`, factored by their structure.

    Every link is ``chosen[j - s] -> chosen[j]`` for some ``1 <= s <= span``: its slot is
    ``j * span + s - 1``. A run's outer links are those of its ``s0`` and ``s2``, and
    its triples ``a, b, c`` and ``b, c, d`` are its link's slot with ``s0`` and ``s2``.
    """
    width = span + 1
    own = k * span + s1 - 1
    before = np.where(s0 > 0, (k - s1) * span + s0 - 1, -1)
    after = np.where(s2 > 0, (k + s2) * span + s2 - 1, -1)
    numbers, slots = _compact(np.concatenate([own, before[s0 > 0], after[s2 > 0]]), chosen.size * span)
    link = np.full(chosen.size * span, -1, dtype=np.intp)
    link[slots] = np.arange(slots.size)
    ends = slots // span
    near_rows, near_slots = _compact(own * width + s0, chosen.size * span * width)
    far_rows, far_slots = _compact(own * width + s2, chosen.size * span * width)

    def outer(triples: Index) -> Index:  # the outer link of each triple slot (own * width + s), -1 for s = 0
        s = triples % width
        j = np.where(s > 0, triples // width // span - (triples // width % span + 1), 0)
        return np.where(s > 0, link[np.maximum(j * span + s - 1, 0)], -1)

    def far_outer(triples: Index) -> Index:
        s = triples % width
        j = triples // width // span + s
        return np.where(s > 0, link[np.minimum(j, chosen.size - 1) * span + np.maximum(s - 1, 0)], -1)

    return squadsegments.Segments.of(
        batch, chosen[ends - slots % span - 1], chosen[ends], numbers[:own.size],
        (outer(near_slots), link[near_slots // width], near_rows), (link[far_slots // width], far_outer(far_slots),
                                                                    far_rows))


def _transitions(batch: Batch, bounds: Bounds, chosen: Index, track: Index, span: int) -> _Transitions:
    """Evaluate segment ``[b, c]`` for every run ``a, b, c, d`` of candidates at most `span` apart."""
    count = chosen.size
    place = np.arange(count) - np.searchsorted(track, track)  # each candidate's place in its track
    room = np.bincount(track)[track] - 1 - place  # candidates after it in its track
    # Runs in the order (k, s1, s0, s2): b = C[k - s1] in k's track; a run starts at a track's first b (s0 = 0)
    # or reaches back s0 <= span candidates before b; it ends at a track's last c (s2 = 0) or goes on s2 <= span.
    k = np.repeat(np.arange(count), span)
    s1 = np.tile(np.arange(1, span + 1), count)
    k, s1 = k[s1 <= place[k]], s1[s1 <= place[k]]
    ib = k - s1
    before = np.minimum(place[ib], span)
    after = np.minimum(room[k], span)
    choices = np.maximum(before, 1) * np.maximum(after, 1)
    pick = np.arange(int(choices.sum())) - np.repeat(np.cumsum(choices) - choices, choices)
    k, s1, before, after = (np.repeat(v, choices) for v in (k, s1, before, after))
    s0, s2 = np.divmod(pick, np.maximum(after, 1))
    s0 = np.where(before > 0, s0 + 1, 0)
    s2 = np.where(after > 0, s2 + 1, 0)
    id_ = k + s2
    holds = squadsegments.holds(batch, bounds, _runs(batch, chosen, span, k, s1, s0, s2))
    width = span + 1
    source = (k * width + s1) * width + s0
    target = np.where(s2 == 0, -1, (id_ * width + s2) * width + s1)
    return _Transitions(source, target, (~holds).astype(np.int64))


def _choose(batch: Batch, bounds: Bounds, found: Mask, span: int = 6) -> Mask:
    """The fewest-failures, then fewest-keys subset of the candidates, skipping fewer than `span` at a time.

    Tracks are independent: they are solved in groups of whole tracks with at
    most about :data:`_TRANSITIONS` transitions each, which bounds the memory.
    """
    chosen = np.flatnonzero(found)
    track = np.searchsorted(batch.firsts, chosen, side="right") - 1
    per_track = np.bincount(track, minlength=batch.firsts.size)
    group = np.cumsum(per_track) * (span * (span + 1) ** 2) // _TRANSITIONS
    mask = np.zeros(batch.times.size, dtype=bool)
    for number in np.unique(group[track]).tolist():
        mask |= _choose_tracks(batch, bounds, chosen[group[track] == number], span)
    return mask


def _choose_tracks(batch: Batch, bounds: Bounds, chosen: Index, span: int) -> Mask:
    """:func:`_choose` for the candidates `chosen` (sorted, whole tracks).

    A dynamic programme over runs of three kept candidates: a segment's verdict
    depends on the kept keys around it, so the state is the last three kept
    keys. Every transition's segment is evaluated up front, in one batch.
    """
    track = np.searchsorted(batch.firsts, chosen, side="right") - 1
    moves = _transitions(batch, bounds, chosen, track, span)
    width = span + 1
    big = np.int64(1) << 40  # a failing segment outweighs any number of keys
    cost = np.full(chosen.size * width * width, np.iinfo(np.int64).max // 2, dtype=np.int64)
    back = np.full(cost.size, -1, dtype=np.intp)
    starts = moves.source[moves.source % width == 0]  # b is the track's first: the run holds b and c
    cost[starts] = 2
    finals = np.full(cost.size, -1, dtype=np.int64)
    # Tracks are independent, and within a track c always moves forward: one step per candidate's place in its
    # track handles that place in every track at once.
    place = np.arange(chosen.size) - np.searchsorted(track, track)
    c_of = moves.source // (width * width)
    order = np.argsort(place[c_of], kind="stable")
    source, target, fails = moves.source[order], moves.target[order], moves.fails[order]
    bounds_at = np.searchsorted(place[c_of[order]], np.arange(int(place.max(initial=0)) + 2))
    for lo, hi in zip(bounds_at[:-1].tolist(), bounds_at[1:].tolist(), strict=True):
        if lo == hi:
            continue
        src, dst, bad = source[lo:hi], target[lo:hi], fails[lo:hi]
        value = cost[src] + bad * big
        end = dst < 0
        finals[src[end]] = value[end]
        move = ~end
        better = value[move] + 1 < cost[dst[move]]
        np.minimum.at(cost, dst[move], value[move] + 1)
        # The cheapest source of each target wins its backpointer (ties: the last in order).
        winners = dst[move][better]
        hit = value[move][better] + 1 == cost[winners]
        back[winners[hit]] = src[move][better][hit]
    # Each track's cheapest final state (the first of equals), then all tracks' back pointers followed together.
    ended = np.flatnonzero(finals >= 0)
    owner = track[ended // (width * width)]
    ranked = ended[np.lexsort((ended, finals[ended], owner))]
    state = ranked[np.append(True, np.diff(track[ranked // (width * width)]) != 0)]
    mask = np.zeros(batch.times.size, dtype=bool)
    while state.size:
        k, rest = np.divmod(state, width * width)
        mask[chosen[k]] = True
        mask[chosen[k - rest // width]] = True
        state = back[state]
        state = state[state >= 0]
    return mask


def _refine(batch: Batch, bounds: Bounds, kept: _Kept) -> None:
    """Insert each failing segment's worst key, re-evaluating the segments around them, until all hold."""
    pending = np.flatnonzero(~kept.is_last)
    while pending.size:
        a, b, c, d = kept.segments(pending)
        verdict = _evaluate(batch, bounds, a, b, c, d)
        failing = ~verdict.holds
        if not failing.any():
            return
        new = verdict.worst[failing]
        kept.mask[new] = True
        kept.update()
        where = kept.position[new]
        around = np.concatenate([kept.shifted(where, -2), kept.shifted(where, -1), where, kept.shifted(where, 1)])
        around = np.unique(around[around >= 0])
        pending = around[~kept.is_last[around]]


def _removal_verdicts(batch: Batch, bounds: Bounds, kept: _Kept, positions: Index) -> tuple[Mask, Array]:
    """Whether removing each kept key (positions, interior) keeps its three changed segments within the bound.

    Removing ``x`` (kept neighbours ``pp p x n nn``) changes ``[pp, p]`` (now
    followed by ``n``), merges ``[p, x]`` and ``[x, n]`` into ``[p, n]``, and
    changes ``[n, nn]`` (now preceded by ``p``); these read the kept keys
    ``_REACH`` places either side of ``x``.
    """
    around = {by: kept.at(kept.shifted(positions, by)) for by in (-3, -2, -1, 1, 2, 3)}
    left = around[-2] >= 0
    right = around[2] >= 0
    parts = [
        (around[-3][left], around[-2][left], around[-1][left], around[1][left], np.flatnonzero(left)),
        (around[-2], around[-1], around[1], around[2], np.arange(positions.size)),
        (around[-1][right], around[1][right], around[2][right], around[3][right], np.flatnonzero(right)),
    ]
    a, b, c, d, owner = (np.concatenate(column) for column in zip(*parts, strict=True))
    verdict = _evaluate(batch, bounds, a, b, c, d)
    holds = np.ones(positions.size, dtype=bool)
    np.logical_and.at(holds, owner, verdict.holds)
    cost = np.zeros(positions.size)
    np.maximum.at(cost, owner, verdict.score)
    return holds, cost


def _prune(batch: Batch, bounds: Bounds, kept: _Kept) -> None:
    """Remove kept keys whose segments hold without them, cheapest first, until none can go."""
    removable = kept.mask.copy()  # keys not yet found necessary; a change nearby makes them worth a new try
    removable[batch.firsts] = False
    removable[batch.last[batch.firsts]] = False
    cost = np.full(kept.mask.size, np.inf)
    dirty = removable.copy()
    while True:
        tried = np.flatnonzero(dirty & kept.mask)
        if tried.size:
            holds, tried_cost = _removal_verdicts(batch, bounds, kept, kept.position[tried])
            cost[tried] = np.where(holds, tried_cost, np.inf)
            dirty[tried] = False
        # Remove keys that are the cheapest within reach on both sides: no two removed keys read each other.
        order = cost[kept.keys]
        rank = np.argsort(np.argsort(order, kind="stable"), kind="stable").astype(np.float64)
        rank[~np.isfinite(order)] = np.inf
        local = rank.copy()
        for by in range(1, _REACH + 1):
            for side in (by, -by):
                neighbour = kept.shifted(np.arange(kept.keys.size), side)
                local = np.minimum(local, np.where(neighbour >= 0, rank[np.maximum(neighbour, 0)], np.inf))
        chosen = kept.keys[np.isfinite(rank) & (rank == local)]
        if chosen.size == 0:
            return
        positions = kept.position[chosen]
        touched = np.concatenate([kept.at(kept.shifted(positions, by)) for by in range(-_REACH, _REACH + 1)])
        kept.mask[chosen] = False
        cost[chosen] = np.inf
        touched = touched[touched >= 0]
        touched = touched[kept.mask[touched]]
        dirty[touched] = removable[touched]
        kept.update()


def _per_track(batch: Batch, mask: Mask) -> Array:
    """A per-key mask summed per track, shape (T,)."""
    return np.add.reduceat(mask.astype(np.intp), batch.firsts)


def _tracks_of(batch: Batch, keys: Index) -> Index:
    return np.searchsorted(batch.firsts, keys, side="right") - 1


def _failing_tracks(batch: Batch, bounds: Bounds, kept: _Kept) -> Mask:
    """Per track: whether any of its segments breaks the bound."""
    positions = np.flatnonzero(~kept.is_last)
    failing = kept.keys[positions[~_evaluate(batch, bounds, *kept.segments(positions)).holds]]
    out = np.zeros(batch.firsts.size, dtype=bool)
    out[_tracks_of(batch, failing)] = True
    return out


def _fewer(batch: Batch, bounds: Bounds, kept: Mask, trial: _Kept, tracks: Mask) -> tuple[Mask, Mask]:
    """`kept` with the keys of `trial` in those of `tracks` where trial keeps fewer and holds; which took them."""
    better = tracks & (_per_track(batch, trial.mask) < _per_track(batch, kept)) & ~_failing_tracks(batch, bounds,
                                                                                                   trial)
    rows = np.repeat(better, np.diff(np.append(batch.firsts, batch.times.size)))
    return np.where(rows, trial.mask, kept), better


def _keys_of(batch: Batch, tracks: Mask) -> Mask:
    return np.repeat(tracks, np.diff(np.append(batch.firsts, batch.times.size)))


def search(batch: Batch, bounds: Bounds) -> Index:
    """Kept keys under ``squad`` for every track of `batch` (each of at least three keys).

    The candidates' programme, refined and pruned; where the candidates did not
    give every segment within the bound, also the programme over every key at
    short spans (:data:`_DENSE_SPAN`); then, where the kept keys are sparse,
    rounds of the programme over the kept keys and their neighbours, which
    moves and drops keys (its result is never worse: the kept keys are one of
    its paths). Each track takes the fewest keys found.

    Parameters
    ----------
    batch : Batch
    bounds : Bounds

    Returns
    -------
    ndarray of int, shape (K,)
        Indices into `batch`, sorted; every track's first and last key among them.
    """
    first = _Kept(batch, _choose(batch, bounds, candidates(batch)))
    rough = _failing_tracks(batch, bounds, first)
    _refine(batch, bounds, first)
    _prune(batch, bounds, first)
    kept = first.mask
    if rough.any():
        # The candidates did not carry these tracks: every key is a candidate, at short spans.
        dense = _Kept(batch, _choose(batch, bounds, _keys_of(batch, rough), span=_DENSE_SPAN))
        _prune(batch, bounds, dense)
        kept, _ = _fewer(batch, bounds, kept, dense, rough)
    sizes = np.diff(np.append(batch.firsts, batch.times.size))
    for _ in range(_POLISH_ROUNDS):
        corridor = _widened(batch, kept)
        # Where the corridor is most of a long track's keys, the dense programme has already searched it.
        width = _per_track(batch, corridor)
        sparse = (width <= _POLISH_DENSITY * sizes) | (width <= _POLISH_SMALL)
        if not sparse.any():
            break
        trial = _Kept(batch, _choose(batch, bounds, corridor & _keys_of(batch, sparse), span=_POLISH_SPAN))
        _prune(batch, bounds, trial)
        kept, improved = _fewer(batch, bounds, kept, trial, sparse)
        if not improved.any():
            break
    return np.flatnonzero(kept)


#: Keys of one track searched together at most: the programme's memory grows with a group's keys (about
#: 4.5 kB a key), so a longer track is searched in windows that share their end keys, and then refined whole
#: (keys put back where a segment at a window's end fails with its real neighbours).
WINDOW = 8192


def search_tracks(batch: Batch, tracks: Index, bounds: Bounds) -> Index:
    """:func:`search` over the tracks of `batch` numbered `tracks` only; indices into `batch`."""
    if tracks.size == 0:
        return np.zeros(0, dtype=np.intp)
    firsts, sizes = batch.firsts[tracks], np.diff(np.append(batch.firsts, batch.times.size))[tracks]
    whole = _rows_of(batch, firsts, sizes)
    if (sizes <= WINDOW + 1).all():
        return whole.rows[search(whole.batch, bounds)]
    ends = firsts + sizes - 1
    starts = [start for first, end in zip(firsts.tolist(), ends.tolist(), strict=True)
              for start in range(first, end, WINDOW)]
    window_ends = np.minimum(np.array(starts) + WINDOW, np.repeat(ends, (sizes - 2) // WINDOW + 1))
    windows = _rows_of(batch, np.array(starts, dtype=np.intp), window_ends - starts + 1)
    found = np.unique(windows.rows[search(windows.batch, bounds)])  # a window's end key is the next one's first
    kept = _Kept(whole.batch, np.isin(whole.rows, found))
    _refine(whole.batch, bounds, kept)  # the segments across windows' ends, with their real neighbours
    return whole.rows[kept.keys]


@dataclass
class _Rows:
    rows: Index  # into the batch they were taken from
    batch: Batch


def _rows_of(batch: Batch, firsts: Index, sizes: Index) -> _Rows:
    """The runs of keys ``firsts[i] : firsts[i] + sizes[i]`` of `batch`, each as one track of a new batch."""
    rows = np.concatenate([np.arange(first, first + size) for first, size in
                           zip(firsts.tolist(), sizes.tolist(), strict=True)])
    own = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.intp)

    def pick(values: Array | None) -> Array | None:
        return None if values is None else values[rows]

    return _Rows(rows, Batch(batch.times[rows], pick(batch.rotations), pick(batch.translations),
                             pick(batch.scales), np.repeat(own + sizes - 1, sizes), own))


# --- the verified greedy search (reference) -----------------------------------------------------


def _gallop(valid: Callable[[int], bool], low: int, last: int) -> int:
    """A large ``c`` in ``(low, last]`` with ``valid(c)``, by doubling then bisection; ``low + 1`` is valid."""
    good, step = low + 1, 1
    bad = None
    while good < last:
        trial = min(low + 2 * step, last)
        if not valid(trial):
            bad = trial
            break
        good, step = trial, 2 * step
    if bad is None:
        return good
    while bad - good > 1:
        mid = (good + bad) // 2
        if valid(mid):
            good = mid
        else:
            bad = mid
    return good


def greedy(batch: Batch, bounds: Bounds) -> Index:  # noqa: C901 - the trials share the kept list
    """Kept keys of a one-track batch for ``squad``: a verified greedy search.

    A trial key ``c`` after the last kept key ``b`` changes two segments: the one
    ending at ``b`` (its outgoing control reads ``c``) and ``[b, c]``, whose curve
    also reads ``c``'s successor, not chosen yet. The trial passes if both
    segments hold every skipped key with that successor either the next input
    key (safe: the next step can always go on from there) or at the spacing of
    ``[b, c]`` again (what evenly keyed curves have, so their keys are found
    again). When the successor found later breaks ``[b, c]``, ``c`` is chosen
    again the safe way. Every trial evaluates the real kernel.
    """
    last = int(batch.last[0])
    kept = [0]

    def holds(c: int, successor: int | None) -> bool:
        b = kept[-1]
        a = kept[-2] if len(kept) > 1 else b
        keys = kept[-3:] + [c] + ([successor] if successor is not None else [])
        samples = np.arange(a + 1, c)
        samples = samples[samples != b]
        if samples.size == 0:
            return True
        index = np.asarray(keys, dtype=np.intp)
        key_times, times = batch.times[index], batch.times[samples]
        if batch.rotations is not None:
            got = interpolate.sample_rotations(key_times, batch.rotations[index], times, "squad")
            if not (rotation_errors(got, batch.rotations[samples]) <= bounds.angle).all():
                return False
        for values, bound, error in ((batch.translations, bounds.distance, distances),
                                     (batch.scales, bounds.scale, axis_errors)):
            if values is not None:
                got = interpolate.sample_translations(key_times, values[index], times)
                if not (error(got, values[samples]) <= bound).all():
                    return False
        return True

    def safe(c: int) -> bool:
        return holds(c, c + 1 if c < last else None)

    def hopeful(c: int) -> bool:
        again = min(c + (c - kept[-1]), last)
        return safe(c) or (again > c + 1 and holds(c, again))

    while kept[-1] < last:
        b = kept[-1]
        start = b + 1 if safe(b + 1) else next((c for c in range(b + 2, min(last, 3 * b - 2 * kept[-2]) + 1)
                                                 if len(kept) > 1 and hopeful(c)), None)
        if start is None:  # b's hoped-for successor did not come: choose b again, safely
            kept.pop()
            while not safe(kept[-1] + 1):  # back to a key chosen safely (the first key is)
                kept.pop()
            kept.append(_gallop(safe, kept[-1], last))
            continue
        kept.append(_scan_on(hopeful, _gallop(hopeful, start - 1, last), b, last))
    return np.asarray(kept, dtype=np.intp)


def _scan_on(valid: Callable[[int], bool], good: int, low: int, last: int) -> int:
    """Look past a galloped `good` key: validity is not monotone, and a curve's own keys lie beyond gaps."""
    misses, c = 0, good
    while c < last and misses < max(32, 4 * (good - low)):
        c += 1
        if valid(c):
            good, misses = c, 0
        else:
            misses += 1
    return good
