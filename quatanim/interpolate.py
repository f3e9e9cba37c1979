"""Interpolation kernels: keys at times -> samples at other times.

All kernels are vectorized: one ``searchsorted`` (or less) locates every
sample's segment, per-segment constants are computed once per key, and the
per-sample work is a handful of array operations. No Python loop runs per
sample or per key.

Rotation keys are made hemisphere-continuous before anything else, so every
method interpolates along the shortest path and every output stream is
sign-continuous (consecutive samples have a non-negative dot product).
"""

from __future__ import annotations

from dataclasses import dataclass
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from . import quat
from .choices import EXTRAPOLATIONS, METHODS, TRANSLATION_MODES  # defined without numpy, for the CLI's --help
from .errors import OptionError, QuatanimError

__all__ = [
    "EXTRAPOLATIONS",
    "METHODS",
    "TRANSLATION_MODES",
    "Lookup",
    "locate",
    "sample_rotations",
    "sample_translations",
    "squad_controls",
]

Array = NDArray[np.float64]


# A loop is closed (its last key repeats its first) when they differ by less than this.
_CLOSED_LOOP_TOLERANCE = 1e-9


class OutOfRangeError(QuatanimError, ValueError):
    """A sample time lies outside the key range while extrapolation is ``error``."""

    def __init__(self, first: float, last: float, low: float, high: float):
        super().__init__(
            f"sample times [{low:g}, {high:g}] leave the key range [{first:g}, {last:g}] "
            "and extrapolation is 'error'"
        )


@dataclass(frozen=True)
class Lookup:
    """Where each sample time falls among the keys.

    Segment ``i < N - 1`` is ``[t_i, t_{i+1}]``. Segment ``N - 1`` is a virtual,
    degenerate one that holds the last key: times at or after the last key (and,
    with ``hold``, every time is first clamped into the key range) land there,
    so the last key is reproduced exactly without any per-sample clamping of
    interpolation weights.

    Attributes
    ----------
    segment : ndarray of int, shape (M,)
        Index of the last key at or before each (mapped, clamped) sample time.
    offset : ndarray, shape (M,)
        Time since that key: in ``[0, t_{i+1} - t_i]``, and 0 in the virtual segment.
    inverse_span : ndarray, shape (N,)
        ``1 / (t_{i+1} - t_i)`` per segment, 0 for the virtual one.
    extrapolate : str
        The extrapolation mode the lookup was made with.
    """

    segment: NDArray[np.intp]
    offset: Array
    inverse_span: Array
    extrapolate: str

    @property
    def u(self) -> Array:
        """Position within each sample's segment, in ``[0, 1]`` (0 in the virtual segment)."""
        return self.offset * self.inverse_span.take(self.segment)


def _check_choice(value: str, name: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise OptionError(f"Expected `{name}` to be one of {', '.join(map(repr, choices))}, got {value!r}.", name)


def _segments_of(key_times: Array, times: Array) -> NDArray[np.intp]:
    """Index of the last key at or before each time (times already inside the key range)."""
    if times.size > 1 and np.all(times[1:] >= times[:-1]):
        # A sorted grid (the usual case): count the samples per segment and repeat the
        # indices, which is about ten times faster than a binary search per sample.
        starts = np.searchsorted(times, key_times[1:], side="left")
        counts = np.diff(np.concatenate([[0], starts, [times.size]]))
        return np.repeat(np.arange(key_times.size, dtype=np.intp), counts)
    return np.searchsorted(key_times, times, side="right") - 1


def locate(key_times: Array, times: Array, extrapolate: str = "hold") -> Lookup:
    """Map sample `times` onto the segments of strictly increasing `key_times`.

    ``hold`` clamps to the first and last key, ``cycle`` repeats the key range
    with period ``key_times[-1] - key_times[0]`` (times inside the range are
    untouched), and ``error`` raises :class:`OutOfRangeError` if any time is
    outside the range.
    """
    _check_choice(extrapolate, "extrapolate", EXTRAPOLATIONS)
    key_times = np.asarray(key_times, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    n = key_times.shape[0]
    first, last = key_times[0], key_times[-1]
    if times.size and extrapolate != "hold":  # hold needs no range check: clamping does it
        low, high = times.min(), times.max()
        if extrapolate == "error" and (low < first or high > last):
            raise OutOfRangeError(first, last, low, high)
        if extrapolate == "cycle" and n > 1 and (low < first or high > last):
            outside = (times < first) | (times > last)
            times = np.where(outside, first + np.mod(times - first, last - first), times)
    if n == 1:
        zeros = np.zeros(times.shape)
        return Lookup(np.zeros(times.shape, dtype=np.intp), zeros, np.zeros(1), extrapolate)
    clamped = np.clip(times, first, last)
    segment = _segments_of(key_times, clamped)
    offset = clamped - key_times.take(segment)
    inverse_span = np.concatenate([1.0 / np.diff(key_times), [0.0]])
    return Lookup(segment, offset, inverse_span, extrapolate)


# --- rotations ---------------------------------------------------------------------------


# Per-sample work runs in blocks of this many samples, so that every temporary stays in
# cache and is reused instead of being faulted in afresh (a loop per block, not per sample).
_BLOCK = 16384

# A kernel is prepared once per track (per-segment tables, O(keys)) and returns a function
# that evaluates samples: evaluate(segment, offset, out) fills out (m, 4).
Evaluator = Callable[[NDArray[np.intp], Array, Array], None]


def _with_virtual_segment(keys: Array) -> tuple[Array, Array]:
    """Segment start and end keys, the last segment being ``q_{N-1} -> q_{N-1}``."""
    return keys, np.concatenate([keys[1:], keys[-1:]])


def _slerp_plan(start: Array, end: Array, inverse_span: Array) -> Callable[[NDArray[np.intp], Array, Array], Array]:
    """SLERP from ``start[s]`` to ``end[s]`` along each sample's segment ``s``.

    The arc angle θ between the quaternions must be at most 90 degrees (keys are
    hemisphere-corrected; SQUAD's controls are flipped to the shorter way).
    Per segment: θ, the angular rate θ / span, and the unit vector ``e`` that
    completes ``start`` to an orthonormal basis of the arc's plane, so that
    ``q(u) = cos(uθ) start + sin(uθ) e``. Per sample, one sine gives both
    factors: with ``h = sin(uθ/2)``, ``cos uθ = 1 - 2h²`` and
    ``sin uθ = 2h sqrt(1 - h²)``; as ``uθ/2 <= 45°``, both are accurate to
    rounding. At a key ``h = 0``, so the factors are exactly ``(1, 0)`` and keys
    are reproduced bit for bit.
    """
    theta = np.maximum(quat.half_angle_between(start, end), 1e-200)
    # For equal keys end - cos(θ) start is 0, so e = 0 and sin(uθ) e contributes nothing.
    toward = (end - np.cos(theta)[:, None] * start) / np.sin(theta)[:, None]
    half_rate = 0.5 * theta * inverse_span

    def evaluate(segment: NDArray[np.intp], offset: Array, out: Array) -> Array:
        half = offset * half_rate.take(segment)  # uθ/2
        np.sin(half, out=half)
        square = half * half
        cos_swept = 1.0 - 2.0 * square
        sin_swept = np.sqrt(1.0 - square)
        sin_swept *= half
        sin_swept *= 2.0
        np.take(start, segment, axis=0, out=out, mode="clip")  # indices are in range; "raise" would buffer
        out *= cos_swept[:, None]
        far = np.take(toward, segment, axis=0)
        far *= sin_swept[:, None]
        out += far
        return out

    return evaluate


def _rotations_slerp(key_times: Array, keys: Array, lookup: Lookup) -> Evaluator:
    return _slerp_plan(*_with_virtual_segment(keys), lookup.inverse_span)


def _rotations_nlerp(key_times: Array, keys: Array, lookup: Lookup) -> Evaluator:
    start, end = _with_virtual_segment(keys)
    inverse_span = lookup.inverse_span

    def evaluate(segment: NDArray[np.intp], offset: Array, out: Array) -> None:
        u = (offset * inverse_span.take(segment))[:, None]
        np.take(start, segment, axis=0, out=out, mode="clip")  # indices are in range; "raise" would buffer
        out *= 1.0 - u
        far = np.take(end, segment, axis=0)
        far *= u
        out += far
        # Continuous keys are at most 90 degrees apart as 4-vectors, so |blend| >= 1/sqrt(2).
        out /= np.sqrt(np.einsum("ij,ij->i", out, out))[:, None]

    return evaluate


def _rotations_step(key_times: Array, keys: Array, lookup: Lookup) -> Evaluator:
    def evaluate(segment: NDArray[np.intp], offset: Array, out: Array) -> None:
        np.take(keys, segment, axis=0, out=out, mode="clip")

    return evaluate


def _closed_loop(values: Array) -> bool:
    return bool(np.max(np.abs(values[-1] - values[0])) <= _CLOSED_LOOP_TOLERANCE)


def _neighbours(key_times: Array, values: Array, wrap: bool) -> tuple[Array, Array]:
    """Keys extended by one neighbour at each end, and the N + 1 spacings between them.

    With `wrap`, the neighbours come from the other end of a closed loop
    (``values[-2]`` before the first key, ``values[1]`` after the last) and so do
    their spacings, so tangents match across the seam. Otherwise the end keys are
    repeated (callers then overwrite the end controls). Spacings are taken from
    the keys' own differences, never from shifted times, which could round to
    zero next to a large time.
    """
    spans = np.diff(key_times)
    if wrap:
        ext = np.concatenate([values[-2:-1], values, values[1:2]])
        deltas = np.concatenate([spans[-1:], spans, spans[:1]])
    else:
        ext = np.concatenate([values[:1], values, values[-1:]])
        deltas = np.concatenate([spans[:1], spans, spans[-1:]])
    return deltas, ext


def squad_controls(key_times: Array, keys: Array, wrap: bool = False) -> tuple[Array, Array]:
    """Inner control quaternions ``a_i`` and ``b_i`` of SQUAD for non-uniform keys.

    Boyle's generalization (arXiv:1302.2919, eqs. A37-A38), with ``Δ_i = t_{i+1} - t_i``::

        a_i = q_i exp(¼[-log(q_i⁻¹ q_{i+1}) + log(q_{i-1}⁻¹ q_i) Δ_i/Δ_{i-1}])
        b_i = q_{i+1} exp(-¼[log(q_{i+1}⁻¹ q_{i+2}) Δ_i/Δ_{i+1} - log(q_i⁻¹ q_{i+1})])

    These make the angular velocity continuous at every interior key. At the
    ends ``a_0 = q_0`` and ``b_{n-2} = q_{n-1}``, unless `wrap` (a closed loop),
    in which case the keys across the seam are used as neighbours.

    Parameters
    ----------
    key_times : ndarray, shape (N,), N >= 2
    keys : ndarray, shape (N, 4)
        Unit, sign-continuous keys.

    Returns
    -------
    a, b : ndarray, shape (N - 1, 4)
        Controls for segments ``0 .. N-2``.
    """
    deltas, ext = _neighbours(key_times, keys, wrap)
    # Bring each borrowed neighbour onto the hemisphere of the key beside it.
    for end, inner in ((0, 1), (-1, -2)):
        if np.dot(ext[end], ext[inner]) < 0:
            ext[end] = -ext[end]
    # log(q_k⁻¹ q_{k+1}) for k = -1 .. N-1 (keys are unit, so q⁻¹ = q̄).
    steps = quat.log(quat.multiply(quat.conjugate(ext[:-1]), ext[1:]))
    steps[:, 0] = 0.0
    before, here, after = steps[:-2], steps[1:-1], steps[2:]
    ratio_before = (deltas[1:-1] / deltas[:-2])[:, None]
    ratio_after = (deltas[1:-1] / deltas[2:])[:, None]
    a = quat.multiply(ext[1:-2], quat.exp(0.25 * (-here + before * ratio_before)))
    b = quat.multiply(ext[2:-1], quat.exp(-0.25 * (after * ratio_after - here)))
    if not wrap:
        a[0] = keys[0]
        b[-1] = keys[-1]
    return a, b


def _rotations_squad(key_times: Array, keys: Array, lookup: Lookup) -> Evaluator:
    if keys.shape[0] == 2:
        return _rotations_slerp(key_times, keys, lookup)
    wrap = lookup.extrapolate == "cycle" and _closed_loop(keys)
    a, b = squad_controls(key_times, keys, wrap=wrap)
    # The virtual last segment holds the last key.
    a = np.concatenate([a, keys[-1:]])
    b = np.concatenate([b, keys[-1:]])
    inverse_span = lookup.inverse_span
    on_arc_at = _slerp_plan(*_with_virtual_segment(keys), inverse_span)
    # SQUAD is slerp(slerp(q_i, q_i+1, u), slerp(a_i, b_i, u), 2u(1-u)) with slerp taking the
    # shortest path, as quat.slerp does (and numpy-quaternion's squad): the inner slerp flips b_i
    # once per segment, the outer one flips per sample. On ordinary keys no flip triggers; on
    # wild ones (steps near 180 degrees, very uneven spacing) this is what the definition gives.
    b = np.where((np.einsum("ij,ij->i", a, b) < 0)[:, None], -b, b)
    inner_at = _slerp_plan(a, b, inverse_span)

    def evaluate(segment: NDArray[np.intp], offset: Array, out: Array) -> None:
        on_arc = on_arc_at(segment, offset, out)
        inner = inner_at(segment, offset, np.empty_like(out))
        u = offset * inverse_span.take(segment)
        weight = 2.0 * u * (1.0 - u)
        signed_cos = np.einsum("ij,ij->i", on_arc, inner)
        # Shortest path: with the sign folded in, the outer angle φ is at most 90 degrees.
        # φ = arccos(c) is used consistently (cos φ = c to rounding), so the weights
        #   towards = sin(wφ)/sin φ,  stay = sin((1-w)φ)/sin φ = cos(wφ) - c·towards
        # are insensitive to arccos's error at small angles (they tend to w and 1 - w), and
        # stay >= 1/2 leaves nothing to cancel. As wφ <= 45°, one half-angle sine gives
        # both sin(wφ) and cos(wφ).
        cos_phi = np.minimum(np.abs(signed_cos), 1.0)
        phi = np.arccos(cos_phi)
        np.maximum(phi, 1e-200, out=phi)
        sin_phi = np.sin(phi)
        half = weight
        half *= 0.5
        half *= phi  # wφ/2
        np.sin(half, out=half)
        square = half * half
        towards = np.sqrt(1.0 - square)
        towards *= half
        towards *= 2.0  # sin(wφ)
        towards /= sin_phi
        stay = 1.0 - 2.0 * square  # cos(wφ)
        stay -= cos_phi * towards
        np.copysign(towards, signed_cos, out=towards)
        on_arc *= stay[:, None]
        inner *= towards[:, None]
        on_arc += inner

    return evaluate


_ROTATION_KERNELS: dict[str, Callable[[Array, Array, Lookup], Evaluator]] = {
    "slerp": _rotations_slerp,
    "squad": _rotations_squad,
    "nlerp": _rotations_nlerp,
    "step": _rotations_step,
}


def sample_rotations(
    key_times: Array, keys: Array, times: Array, method: str = "slerp",
    extrapolate: str = "hold", lookup: Lookup | None = None,
) -> Array:
    """Interpolate unit quaternion keys at sample times.

    Parameters
    ----------
    key_times : ndarray, shape (N,)
        Strictly increasing key times.
    keys : ndarray, shape (N, 4)
        Unit quaternions (w, x, y, z); any signs.
    times : ndarray, shape (M,)
        Sample times.
    method : {'slerp', 'squad', 'nlerp', 'step'}
    extrapolate : {'hold', 'cycle', 'error'}
    lookup : Lookup, optional
        A precomputed :func:`locate` result for these key and sample times.

    Returns
    -------
    ndarray, shape (M, 4)
        Unit quaternions, sign-continuous from sample to sample.
    """
    _check_choice(method, "method", METHODS)
    keys = quat.make_continuous(keys)
    if lookup is None:
        lookup = locate(key_times, times, extrapolate)
    if keys.shape[0] == 1:
        return np.repeat(keys, lookup.offset.shape[0], axis=0)
    evaluate = _ROTATION_KERNELS[method](key_times, keys, lookup)
    count = lookup.segment.shape[0]
    out = np.empty((count, 4))
    # Each loop may restart on the other hemisphere, and SQUAD's shortest-path outer slerp
    # can switch sides mid-segment on extreme keys. Either way -q is the same rotation, so
    # sign continuity is restored, block by block while each block is still in cache.
    continuity = lookup.extrapolate == "cycle" or method == "squad"
    for low in range(0, count, _BLOCK):
        high = min(low + _BLOCK, count)
        block = out[low:high]
        evaluate(lookup.segment[low:high], lookup.offset[low:high], block)
        if continuity:
            if low and np.dot(block[0], out[low - 1]) < 0:
                block *= -1.0  # continue from the previous block's (already corrected) last sample
            quat.make_continuous_in_place(block)
    return out


# --- translations ------------------------------------------------------------------------


def hermite_velocities(key_times: Array, values: Array, wrap: bool = False) -> Array:
    """Key velocities for a C1 cubic: the mean of the adjacent secant slopes.

    This is the Euclidean counterpart of SQUAD's time-weighted controls: at an
    interior key the velocity is ``(s_{i-1} + s_i) / 2`` with
    ``s_i = (p_{i+1} - p_i) / Δ_i``; at the ends it is the end secant's slope,
    unless `wrap` (a closed loop), where the seam's neighbours are used.
    """
    deltas, ext = _neighbours(key_times, values, wrap)
    slopes = np.diff(ext, axis=0) / deltas[:, None]
    velocities = 0.5 * (slopes[:-1] + slopes[1:])
    if not wrap:
        velocities[0] = slopes[1]
        velocities[-1] = slopes[-2]
    return velocities


def sample_translations(
    key_times: Array, values: Array, times: Array, mode: str = "linear",
    extrapolate: str = "hold", lookup: Lookup | None = None,
) -> Array:
    """Interpolate vector keys (translations) at sample times.

    Parameters
    ----------
    key_times : ndarray, shape (N,)
    values : ndarray, shape (N, D)
    times : ndarray, shape (M,)
    mode : {'linear', 'cubic'}
        ``cubic`` is a C1 Hermite spline with :func:`hermite_velocities`.
    extrapolate : {'hold', 'cycle', 'error'}
    lookup : Lookup, optional

    Returns
    -------
    ndarray, shape (M, D)
    """
    _check_choice(mode, "mode", TRANSLATION_MODES)
    if lookup is None:
        lookup = locate(key_times, times, extrapolate)
    if values.shape[0] == 1:
        return np.repeat(values, lookup.offset.shape[0], axis=0)
    seg = lookup.segment
    if mode == "linear" or values.shape[0] == 2:
        slopes = np.concatenate([np.diff(values, axis=0) * lookup.inverse_span[:-1, None], np.zeros((1, values.shape[1]))])
        out = np.take(slopes, seg, axis=0)
        out *= lookup.offset[:, None]
        out += np.take(values, seg, axis=0)
        return out
    wrap = lookup.extrapolate == "cycle" and _closed_loop(values)
    velocities = hermite_velocities(key_times, values, wrap)
    spans = np.concatenate([np.diff(key_times), [0.0]])[:, None]
    p0, p1 = np.take(values, seg, axis=0), np.take(np.concatenate([values[1:], values[-1:]]), seg, axis=0)
    v0 = np.take(velocities * spans, seg, axis=0)
    v1 = np.take(np.concatenate([velocities[1:], velocities[-1:]]) * spans, seg, axis=0)
    u = lookup.u[:, None]
    u2 = u * u
    u3 = u2 * u
    h00 = 2 * u3 - 3 * u2 + 1
    h10 = u3 - 2 * u2 + u
    h01 = -2 * u3 + 3 * u2
    h11 = u3 - u2
    return h00 * p0 + h10 * v0 + h01 * p1 + h11 * v1
