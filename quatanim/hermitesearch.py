"""Reduction to cubic Hermite keys, as glTF's ``CUBICSPLINE`` sampler evaluates them.

The curve (glTF 2.0, Appendix C) between keys ``i`` and ``j`` with span
``h = t_j - t_i`` and ``s = (t - t_i) / h`` is

``p(s) = (2s³ - 3s² + 1) v_i + h (s³ - 2s² + s) b_i + (-2s³ + 3s²) v_j + h (s³ - s²) a_j``

on the raw components, with ``b_i`` the out-tangent of key ``i`` and ``a_j`` the
in-tangent of key ``j`` (per unit of time); rotations are normalized afterwards.
:func:`hermite` is that formula, the one implementation used by the glTF reader
(:func:`quatanim.io.gltf.cubic_spline`) and by the search.

Tangents
    Tangents are derivatives of the *input* keys at the kept key, per second:
    the parabola through the key and its two input neighbours (central), or the
    cubic through the key and the three before (left) or after (right), or the
    parabola through the key and the two before or after; see :func:`tangents`.
    glTF gives every key an in- and an out-tangent, and the out-tangent of key
    ``i`` shapes only the segment that starts there (the in-tangent of ``j``
    only the one that ends there), so every segment picks its own pair: central
    first (where both neighbours pick central the curve is C1), then the
    one-sided ones, which fit curves whose second derivative jumps at keys
    (baked Hermite, Bezier or squad keys). Whether segment ``[i, j]`` holds the
    bound therefore depends on keys ``i..j`` only, and every segment the search
    accepts is exactly the segment of the final curve. Rotations are the input's,
    sign-continuous along the *input* keys (what the tangents differentiate), so
    a kept segment may turn by more than 180 degrees.

Storage
    glTF holds float32: the curve searched and measured is the stored one (knots
    at float32 seconds, float32 values and tangents), evaluated at every input key
    time in float64 seconds and compared with the float64 input. A bound smaller
    than what float32 can hold at a kept key is refused rather than silently missed.

Search
    From each track's first key, the furthest valid end is found by doubling the
    span, bisection and looking a few keys past the boundary (validity is not
    monotone in the end), every trial testing every skipped key (a few probe keys
    first); all tracks walk in step, vectorized over tracks. The walk is greedy,
    so its count is not proven minimal (on CMU tracks a dynamic programme over the
    same segments keeps as many keys at 0.01 degree, 5-8 % fewer at 0.1-1 degree). Finally every input key is
    measured once more on the final curve; a skipped key over the bound is kept.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import NoReturn

import numpy as np
from numpy.typing import NDArray

from . import quat
from .errors import Location, OutputError
from .model import Track
from .keysearch import Batch, Bounds, axis_errors, distances, gallop, holds_first_key, rotation_errors

__all__ = ["CHANNELS", "GLTF_STORAGE", "CubicKeys", "describe_storage", "hermite", "keys_of", "refuse_stored", "search",
           "tangents"]

Array = NDArray[np.float64]
Index = NDArray[np.intp]
Mask = NDArray[np.bool_]

#: Track attributes a cubic curve is built for, in glTF's channel order.
CHANNELS = ("rotations", "translations", "scales")
# Keys looked past the boundary found by bisection, and how many rounds of that.
_LOOK_PAST = 4
_LOOK_PAST_ROUNDS = 2
# Elements (segments x skipped keys) evaluated per numpy call: bounds the working memory.
_CHUNK = 1 << 18
#: (out, in) tangent pairs a segment may use, as indices into ``_Channel.outs`` / ``ins`` (central, then
#: one-sided by a cubic, then by a parabola): central (a C1 curve) first; the one-sided ones fit curves
#: whose second derivative jumps at keys.
_COMBOS = tuple((out, in_) for out in range(3) for in_ in range(3))
_OUT, _IN = (np.array(side) for side in zip(*_COMBOS, strict=True))
# Keys probed before a long segment is tested in full.
_PROBES = 6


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


def tangents(times: Array, values: Array, first: Index, last: Index, side: int = 0, points: int = 3) -> Array:
    """Derivative at every key of the polynomial through it and its neighbours, per unit of time.

    Parameters
    ----------
    times : ndarray, shape (N,)
        Strictly increasing within each track.
    values : ndarray, shape (N, k)
    first, last : ndarray of int, shape (N,)
        Index of the first and last key of each key's own track (tracks concatenated).
    side : {0, -1, 1}
        Which neighbours: 0 centred on the key, -1 the key and those before it (the
        derivative from the left), 1 the key and those after it.
    points : {3, 4}
        Keys the polynomial goes through (a parabola or a cubic).

    Returns
    -------
    ndarray, shape (N, k)
        Where a track has too few keys on that side, its nearest keys; a track with
        fewer than `points` keys gets the one through all of them (the chord's slope
        for two keys, zero for one). Exact for polynomials of degree ``points - 1``. The
        one-sided ones stay so at a key where the curve's second derivative jumps (the
        keys of a baked Hermite, Bezier or squad curve), where the central one does not.
    """
    size = last - first + 1
    slope = np.zeros(values.shape)
    for count in range(2, points + 1):
        offset = {0: -((count - 1) // 2), -1: -(count - 1), 1: 0}[side]
        got = _newton_slope(times, values, first, last, count, offset)
        slope = np.where((size >= count)[:, None], got, slope)
    return slope


def _newton_slope(times: Array, values: Array, first: Index, last: Index, count: int, offset: int) -> Array:
    """P'(t_k) of the polynomial through `count` keys from ``k + offset`` (clamped into the track), Newton form."""
    index = np.arange(times.size)
    start = np.maximum(np.minimum(index + offset, last - (count - 1)), first)
    at = [np.minimum(start + n, last) for n in range(count)]
    with np.errstate(divide="ignore", invalid="ignore"):
        table = [values[a] for a in at]  # divided differences, one order per pass
        slope = np.zeros(values.shape)
        # d/dt of prod_{m<n} (t - t_m) at t_k, built up with the product rule.
        product, derivative = np.ones(times.size), np.zeros(times.size)
        for order in range(1, count):
            table = [(table[n + 1] - table[n]) / (times[at[n + order]] - times[at[n]])[:, None]
                     for n in range(count - order)]
            derivative = derivative * (times - times[at[order - 1]]) + product
            product = product * (times - times[at[order - 1]])
            slope = slope + table[0] * derivative[:, None]
    return slope


@dataclass(frozen=True, eq=False)
class CubicKeys:
    """``Track.source["cubicspline"]``: the kept keys as the cubic curve needs them, a plain record.

    Attributes
    ----------
    times : ndarray, shape (M,)
        The track's key times (time codes), to tell whether the record still describes the track.
    time_codes_per_second : float
        Of the animation the tangents were chosen for.
    values : dict of str to ndarray, shape (M, k)
        Per channel attribute; rotations signed as the tangents assume (continuous along the input keys).
    in_tangents, out_tangents : dict of str to ndarray, shape (M, k)
        Per second, float32 values (what glTF stores).
    """

    times: Array
    time_codes_per_second: float
    values: dict[str, Array]
    in_tangents: dict[str, Array]
    out_tangents: dict[str, Array]


def keys_of(track: Track, name: str, time_codes_per_second: float) -> tuple[Array, Array, Array]:
    """Values, in- and out-tangents (per second) of one channel (`name`, e.g. ``"rotations"``) of a track's curve.

    The track's ``source["cubicspline"]`` record (written by ``reduce(..., method='cubicspline')``)
    when it still describes the track; otherwise tangents of the track's own keys by
    :func:`tangents`, rotations made sign-continuous along the keys.
    """
    times = np.asarray(track.times)
    record = track.source.get("cubicspline")
    present = {c: np.asarray(getattr(track, c)) for c in CHANNELS if getattr(track, c) is not None}
    if (isinstance(record, CubicKeys) and record.time_codes_per_second == time_codes_per_second
            and _describes(record, times, present)):
        return record.values[name], record.in_tangents[name], record.out_tangents[name]
    values = present[name]
    own = quat.make_continuous(values) if name == "rotations" else values
    slopes = tangents(times / time_codes_per_second, own, np.zeros(times.size, dtype=np.intp),
                      np.full(times.size, times.size - 1))
    return own, slopes, slopes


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
    """One channel as glTF will store it (float32 values) and the input (`reference`).

    ``outs[c]`` and ``ins[c]`` (each (N, k)) are the candidate out- and in-tangents of every
    key, per second: ``_COMBOS`` lists the pairs a segment may use, preferred first.
    """

    name: str
    values: Array
    outs: Array  # (candidates, N, k)
    ins: Array
    reference: Array
    bound: float
    error: Callable[[Array, Array], Array]


@dataclass(frozen=True)
class _Curves:
    """The batch as glTF stores it: float32 seconds as knots, input key times in seconds to measure at."""

    batch: Batch
    knots: Array
    seconds: Array
    channels: list[_Channel]


def _stored(values: Array) -> Array:
    return values.astype(np.float32).astype(np.float64)


def _curves(batch: Batch, bounds: Bounds, time_codes_per_second: float, names: Sequence[str]) -> _Curves:
    seconds = batch.times / time_codes_per_second
    knots = _stored(seconds)
    inner = np.flatnonzero(batch.last[:-1] > np.arange(batch.times.size - 1))
    collide = inner[~(knots[inner + 1] > knots[inner])]
    if collide.size:
        number = int(np.searchsorted(batch.firsts, collide[0], side="right")) - 1
        raise OutputError("key times collide when stored as float32 seconds (glTF); resample to a coarser grid first",
                          Location(track=names[number], key=int(collide[0] + 1 - batch.firsts[number])))
    first = np.repeat(batch.firsts, np.diff(np.append(batch.firsts, batch.times.size)))
    out = []
    for name, values, bound, error in (("rotations", batch.rotations, bounds.angle, rotation_errors),
                                       ("translations", batch.translations, bounds.distance, distances),
                                       ("scales", batch.scales, bounds.scale, axis_errors)):
        if values is not None:
            central, *outs = (_stored(tangents(seconds, values, first, batch.last, side, points))
                              for side, points in ((0, 3), (1, 4), (1, 3)))
            ins = [_stored(tangents(seconds, values, first, batch.last, -1, points)) for points in (4, 3)]
            out.append(_Channel(name, _stored(values), np.stack([central, *outs]), np.stack([central, *ins]), values,
                                bound, error))
    return _Curves(batch, knots, seconds, out)


def _curve(curves: _Curves, channel: _Channel, i: Index, j: Index, k: Index, out_tangents: Array,
           in_tangents: Array) -> Array:
    """The stored segments [i, j] at the input key times of `k` (n, m) -> (..., n, m, c), rotations normalized.

    `out_tangents` and `in_tangents` (..., n, c): of the keys `i` and `j`, per row (a leading axis
    evaluates several tangent pairs at once).
    `s` is clipped to the segment, as the spec holds the first and last key outside the
    knots; where ``j == i`` (a track held at one key, or past its last) the curve is that key.
    """
    ti, tj = curves.knots[i][:, None], curves.knots[j][:, None]
    span = tj - ti
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(span > 0, np.clip((curves.seconds[k] - ti) / span, 0.0, 1.0), 0.0)
    v = channel.values
    p = hermite(v[i][:, None], out_tangents[..., None, :], v[j][:, None], in_tangents[..., None, :], span[..., None],
                s[..., None])
    if channel.name == "rotations":
        norms = np.sqrt(np.einsum("...i,...i->...", p, p))[..., None]
        # A curve through (near) zero has no rotation there, and one that overflows is not
        # measurable: nan, over any bound.
        p = p / np.where(norms >= quat.MIN_NORM, norms, np.nan)
    return p


def _chunks(rows: int, width: int) -> Iterator[slice]:
    step = max(1, _CHUNK // max(width, 1))
    for begin in range(0, rows, step):
        yield slice(begin, min(begin + step, rows))


def _choices(curves: _Curves, i: Index, j: Index) -> tuple[Mask, dict[str, Index]]:
    """Whether segments [i, j] (any spans) can hold every channel's bound at every key strictly between.

    Returns the mask and, per channel, the first pair of ``_COMBOS`` that holds it (-1 where none does).
    """
    ok = np.ones(i.size, dtype=bool)
    chosen = {channel.name: np.full(i.size, -1, dtype=np.intp) for channel in curves.channels}
    if i.size == 0:
        return ok, chosen
    columns = np.arange(1, max(int((j - i).max()), 2))
    for rows in _chunks(i.size, columns.size * len(_COMBOS)):
        si, sj = i[rows], j[rows]
        # Rows padded by repeating j - 1 (or i itself when nothing is skipped, which the curve starts at).
        k = np.maximum(np.minimum(si[:, None] + columns, sj[:, None] - 1), si[:, None])
        probe = None
        if columns.size > 2 * _PROBES:
            # A few evenly spread keys first: most segments that fail, fail there, cheaply.
            spread = np.rint(1 + ((sj - si) - 2)[:, None] * np.linspace(0, 1, _PROBES)).astype(np.intp)
            probe = np.maximum(np.minimum(si[:, None] + spread, sj[:, None] - 1), si[:, None])
        for channel in curves.channels:
            live = np.flatnonzero(ok[rows])
            passing = None
            if probe is not None and live.size:
                passing = _holds(curves, channel, si[live], sj[live], probe[live])
                hopeful = passing.any(axis=0)
                live, passing = live[hopeful], passing[:, hopeful]
            choice = np.full(rows.stop - rows.start, -1, dtype=np.intp)
            if live.size:
                good = _holds(curves, channel, si[live], sj[live], k[live])
                if passing is not None:
                    good &= passing
                choice[live] = np.where(good.any(axis=0), good.argmax(axis=0), -1)
            chosen[channel.name][rows] = choice
            ok[rows] &= choice >= 0
    return ok, chosen


def _holds(curves: _Curves, channel: _Channel, i: Index, j: Index, k: Index) -> NDArray[np.bool_]:
    """For every pair of ``_COMBOS``: segments [i, j] hold the channel's bound at the keys `k` (n, m) -> (pairs, n)."""
    got = _curve(curves, channel, i, j, k, channel.outs[:, i][_OUT], channel.ins[:, j][_IN])
    # `e <= bound`: a nan error is over the bound, never silently within it.
    return np.asarray((channel.error(got, channel.reference[k]) <= channel.bound).all(axis=-1), dtype=bool)


def _valid(curves: _Curves, i: Index, j: Index) -> Mask:
    return _choices(curves, i, j)[0]


def _reach(curves: _Curves, x: Index) -> Index:
    """For every key x at once: a far valid end, by doubling the span, bisection, then looking past."""
    batch = curves.batch
    last = batch.last[x]
    good = gallop(x, np.minimum(x + 1, last), last, lambda i, j: _valid(curves, i, j))
    for _ in range(_LOOK_PAST_ROUNDS):
        better = good.copy()
        for ahead in range(1, _LOOK_PAST + 1):
            trial = np.minimum(good + ahead, last)
            valid = _valid(curves, x, trial)
            better = np.where(valid, np.maximum(better, trial), better)
        if (better == good).all():
            break
        good = better
    return good


def _walk(curves: _Curves, starts: Index) -> Index:
    """Greedy furthest-reach walks from every start to its track's last key, all tracks in step."""
    batch = curves.batch
    kept = [starts]
    x = starts
    moving = x < batch.last[x]
    while moving.any():
        x = x[moving]
        x = _reach(curves, x)
        kept.append(x)
        moving = x < batch.last[x]
    return np.concatenate(kept)


@dataclass(frozen=True)
class _Tangents:
    """The tangents of the final curve: per channel, every key's in- and out-tangent (N, k)."""

    ins: dict[str, Array]
    outs: dict[str, Array]


def _tangents_for(curves: _Curves, kept: Index) -> _Tangents:
    """Each kept segment's first holding pair of ``_COMBOS`` (the preferred pair where none holds)."""
    batch = curves.batch
    i, j = kept[:-1], kept[1:]
    inner = j <= batch.last[i]
    i, j = i[inner], j[inner]
    _, chosen = _choices(curves, i, j)
    ins, outs = {}, {}
    for channel in curves.channels:
        combo = np.asarray(_COMBOS)[np.maximum(chosen[channel.name], 0)]
        out_tangent, in_tangent = channel.outs[0].copy(), channel.ins[0].copy()
        for side in range(len(channel.outs)):
            rows = combo[:, 0] == side
            out_tangent[i[rows]] = channel.outs[side][i[rows]]
            rows = combo[:, 1] == side
            in_tangent[j[rows]] = channel.ins[side][j[rows]]
        ins[channel.name], outs[channel.name] = in_tangent, out_tangent
    return _Tangents(ins, outs)


def _errors(curves: _Curves, kept: Index, chosen: _Tangents) -> dict[str, Array]:
    """Per channel the error at every input key of the stored curve through `kept` (sorted), shape (N,).

    Each key time is located among the float32 knots as a glTF reader does: a key's own
    float64 time may fall just before its knot, in the previous segment (at most one back:
    rounding is monotone and the knots are distinct). Kept keys are measured too: their
    stored value is float32.
    """
    batch = curves.batch
    n = batch.times.size
    mask = np.zeros(n, dtype=bool)
    mask[kept] = True
    segment = np.cumsum(mask) - 1
    back = (curves.seconds < curves.knots[kept[segment]]) & (kept[segment] > np.repeat(
        batch.firsts, np.diff(np.append(batch.firsts, n))))
    segment = segment - back
    i = kept[segment]
    after = np.append(kept, n)[segment + 1]
    j = np.where(after <= batch.last, after, i)  # past a track's last kept key: held
    out = {}
    for channel in curves.channels:
        error = np.empty(n)
        for rows in _chunks(n, 1):
            got = _curve(curves, channel, i[rows], j[rows], np.arange(rows.start, rows.stop)[:, None],
                         chosen.outs[channel.name][i[rows]], chosen.ins[channel.name][j[rows]])[:, 0]
            error[rows] = channel.error(got, channel.reference[rows])
        out[channel.name] = error
    return out


@dataclass(frozen=True)
class Result:
    """What :func:`search` found: kept keys, errors at every key, and the stored curve's data (per batch key)."""

    kept: Index
    minimal: Mask  # per track: proven fewest (one key, or two keys); the walk is greedy
    restored: int  # keys the final measure put back (none, unless the search and the measure disagree)
    errors: dict[str, Array]
    values: dict[str, Array]
    tangents: _Tangents
    time_codes_per_second: float

    def record(self, track: Track, rows: Index) -> CubicKeys:
        """The :class:`CubicKeys` of a reduced `track` whose kept keys are the batch rows `rows`.

        Only the track's own channels: the batch fills the others with constants.
        """
        own = [name for name in self.values if getattr(track, name) is not None]
        return CubicKeys(np.array(track.times), self.time_codes_per_second,
                         {name: self.values[name][rows] for name in own},
                         {name: self.tangents.ins[name][rows] for name in own},
                         {name: self.tangents.outs[name][rows] for name in own})


def search(batch: Batch, bounds: Bounds, time_codes_per_second: float, names: Sequence[str]) -> Result:
    """Kept keys (global indices, sorted) of every track of `batch` for a cubic curve within `bounds`.

    Parameters
    ----------
    batch : Batch
        N keys of T tracks (times in time codes).
    bounds : Bounds
    time_codes_per_second : float
        glTF keeps float32 seconds: the curve searched and measured is the stored one.
    names : sequence of str, length T
        Track names, for messages.

    Returns
    -------
    Result
        Tracks within the bound of their first key keep that key alone; two-key tracks
        keep both. The result is measured once more at every key; a skipped key over the
        bound (which the search's own tests rule out) is kept.

    Raises
    ------
    OutputError
        Key times that collide as float32 seconds, or a bound so tight that a kept key's
        own float32 value (or time) is over it.
    """
    curves = _curves(batch, bounds, time_codes_per_second, names)
    constant = holds_first_key(batch, bounds)
    firsts = batch.firsts
    kept = np.sort(np.concatenate([firsts[constant], _walk(curves, firsts[~constant])]))
    walked = kept.size
    while True:
        chosen = _tangents_for(curves, kept)
        measured = _errors(curves, kept, chosen)
        over = np.zeros(batch.times.size, dtype=bool)
        for channel in curves.channels:
            over |= ~(measured[channel.name] <= channel.bound)
        if not over.any():
            break
        stuck = np.intersect1d(np.flatnonzero(over), kept)
        if stuck.size:
            _refuse(curves, measured, names, int(stuck[0]))
        kept = np.union1d(kept, np.flatnonzero(over))
    sizes = np.diff(np.append(firsts, batch.times.size))
    minimal = constant | (sizes <= 2)
    return Result(kept, minimal, kept.size - walked, measured, {c.name: c.reference for c in curves.channels}, chosen,
                  time_codes_per_second)


def _refuse(curves: _Curves, measured: dict[str, Array], names: Sequence[str], row: int) -> None:
    batch = curves.batch
    number = int(np.searchsorted(batch.firsts, row, side="right")) - 1
    channel = next(c for c in curves.channels if not measured[c.name][row] <= c.bound)
    refuse_stored(GLTF_STORAGE, float(curves.seconds[row]), channel.name, float(measured[channel.name][row]),
                  channel.bound, Location(track=names[number], key=row - int(batch.firsts[number])))


#: How glTF holds every channel and its key times (see :func:`describe_storage`).
GLTF_STORAGE = {"format": "glTF", "times": "float32 seconds", "rotations": "float32", "translations": "float32",
                "scales": "float32"}


def describe_storage(storage: Mapping[str, str], seconds: float, channel: str) -> str:
    """What a file stores, for a message: ``storage`` maps ``format``, ``times`` and channels to their types.

    Float32 seconds say how far apart they are near `seconds`: at 310 s, 3e-5 s.
    """
    times = storage.get("times", "float64")
    if times == "float32 seconds":
        if all(storage.get(c) == "float32" for c in CHANNELS if c in storage):
            what = "float32 values and seconds"
        else:
            what = f"{channel} as {storage[channel]} and float32 seconds"
        grain = float(np.spacing(np.float32(abs(seconds))))
        return f"{storage['format']} stores {what} (float32 times near {seconds:.6g} s are {grain:.3g} s apart)"
    return f"{storage['format']} stores {channel} as {storage.get(channel, 'float64')} and times as {times}"


def refuse_stored(storage: Mapping[str, str], seconds: float, channel: str, error: float, bound: float,
                  location: Location) -> NoReturn:
    """Refuse a key whose own stored value (or time) is `error` from the input, over `bound`.

    Keeping more keys cannot help there: the bound is finer than the storage can hold.

    Raises
    ------
    OutputError
        Always, at `location` (the track and key).
    """
    raise OutputError(f"{describe_storage(storage, seconds, channel)}: this key itself is {error:.3g} from the input "
                      f"in {channel}, over the bound of {bound:.3g}; use a larger tolerance", location)
