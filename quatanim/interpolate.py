"""Interpolation kernels: keys at times -> samples at other times.

All kernels are vectorized: one ``searchsorted`` (or less) locates every
sample's segment, per-segment constants are computed once per key, and the
per-sample work is a handful of array operations. No Python loop runs per
sample or per key.

Rotation keys are made hemisphere-continuous before anything else, so every
method interpolates along the shortest path between keys, and every output
stream is sign-continuous (consecutive samples have a non-negative dot
product), whatever the method, extrapolation or grid.

Holds: a segment whose two keys are the same rotation (within
:data:`HOLD_TOLERANCE` radians, either sign) is held exactly, and the
tangents at both of its ends are zero (clamped, as DCCs do), so step-baked data
does not overshoot. This deviates from Boyle's SQUAD controls at those keys.
"""

from __future__ import annotations

from dataclasses import dataclass
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import quat
from .choices import EXTRAPOLATIONS, METHODS, TRANSLATION_MODES  # defined without numpy, for the CLI's --help
from .errors import InvalidDataError, Location, OptionError, QuatanimError

__all__ = [
    "EXTRAPOLATIONS",
    "HOLD_TOLERANCE",
    "METHODS",
    "TRANSLATION_MODES",
    "KeySpacingError",
    "Lookup",
    "OutOfRangeError",
    "angular_velocities",
    "fold_into_range",
    "hermite_velocities",
    "locate",
    "rotation_holds",
    "sample_rotations",
    "sample_translations",
    "squad_control_warnings",
    "squad_controls",
]

Array = NDArray[np.float64]


# A loop is closed (its last key repeats its first) when they differ by less than this
# (radians for rotations, compared as rotations whatever their signs; units for vectors).
_CLOSED_LOOP_TOLERANCE = 1e-9

#: Two keys this close as rotations (radians, either sign) make a hold, held exactly.
HOLD_TOLERANCE = 1e-12

# Sample times this many units in the last place beyond the key range still count as inside
# with extrapolate='error': a grid time start + k * step carries about that much rounding.
_RANGE_ULPS = 8.0


class OutOfRangeError(QuatanimError, ValueError):
    """A sample time lies outside the key range while extrapolation is ``error``."""

    def __init__(self, first: float, last: float, low: float, high: float):
        super().__init__(
            f"sample times [{low:g}, {high:g}] leave the key range [{first:g}, {last:g}] "
            "and extrapolation is 'error'"
        )


class KeySpacingError(InvalidDataError):
    """Key or sample times that floating point cannot interpolate between (an InvalidDataError)."""

    def __init__(self, message: str, key: int | None = None):
        super().__init__(message, Location(key=key, field="times"))
        self.key = key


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


def fold_into_range(times: NDArray[np.float64], first: float, last: float) -> NDArray[np.float64]:
    """`times` with those outside ``[first, last]`` folded to ``first + (t - first) mod (last - first)``.

    Times inside the range, `last` included, stay as they are (what ``'cycle'`` extrapolation repeats).
    Times too far out to fold come back non-finite; `last` must be greater than `first`.
    """
    outside = (times < first) | (times > last)
    with np.errstate(over="ignore", invalid="ignore"):
        return np.where(outside, first + np.mod(times - first, last - first), times)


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
        if extrapolate == "error":
            # A grid's last time may round a few ulps past the last key (0.1 * 3 > 0.3): clamped, not refused.
            slack = _RANGE_ULPS * np.spacing(max(abs(first), abs(last), abs(low), abs(high)))
            if low < first - slack or high > last + slack:
                raise OutOfRangeError(first, last, low, high)
        if extrapolate == "cycle" and n > 1 and (low < first or high > last):
            times = fold_into_range(times, first, last)
            if not np.isfinite(times).all():
                raise KeySpacingError("sample times this far from the keys cannot be wrapped into the key range")
    if n == 1:
        zeros = np.zeros(times.shape)
        return Lookup(np.zeros(times.shape, dtype=np.intp), zeros, np.zeros(1), extrapolate)
    clamped = np.clip(times, first, last)
    segment = _segments_of(key_times, clamped)
    offset = clamped - key_times.take(segment)
    with np.errstate(divide="ignore", over="ignore"):
        inverse_span = np.concatenate([1.0 / np.diff(key_times), [0.0]])
    if not np.isfinite(inverse_span).all():
        key = int(np.flatnonzero(~np.isfinite(inverse_span))[0])
        raise KeySpacingError(
            f"keys {key} and {key + 1} are {key_times[key + 1] - key_times[key]:g} apart, too close to "
            "interpolate between (the reciprocal of their spacing overflows)", key + 1,
        )
    return Lookup(segment, offset, inverse_span, extrapolate)


# --- rotations ---------------------------------------------------------------------------


# Per-sample work runs in blocks of this many samples, so that every temporary stays in
# cache and is reused instead of being faulted in afresh (a loop per block, not per sample).
_BLOCK = 16384

# A kernel is prepared once per track (per-segment tables, O(keys)) and returns a function
# that evaluates samples: evaluate(segment, offset, out) fills out (m, 4).
Evaluator = Callable[[NDArray[np.intp], Array, Array], object]


def rotation_holds(keys: Array) -> NDArray[np.bool_]:
    """Which segments are holds: both keys the same rotation within :data:`HOLD_TOLERANCE`.

    Parameters
    ----------
    keys : ndarray, shape (N, 4)
        Unit, sign-continuous keys.

    Returns
    -------
    ndarray of bool, shape (N - 1,)
    """
    # Continuous keys: the 4-vector angle is half the rotation angle.
    return quat.half_angle_between(keys[:-1], keys[1:]) <= 0.5 * HOLD_TOLERANCE


def _held_keys(keys: Array, holds: NDArray[np.bool_]) -> tuple[Array, Array]:
    """Segment start and end keys (the virtual last segment ``q_{N-1} -> q_{N-1}``); holds end where they start."""
    end = np.concatenate([keys[1:], keys[-1:]])
    end[:-1][holds] = keys[:-1][holds]
    return keys, end


def _slerp_plan(start: Array, end: Array, inverse_span: Array,
                theta: Array | None = None) -> Callable[[NDArray[np.intp], Array, Array], Array]:
    """SLERP from ``start[s]`` to ``end[s]`` along each sample's segment ``s``, on the arc as given.

    No shortest-path flip: the arc from ``start`` to ``end`` is followed even
    when it is longer than 90 degrees (SQUAD's inner arc), so the result is
    continuous in the arguments. Per segment: the arc angle θ in [0, π], the
    rate θ / span and the unit vector ``e`` that completes ``start`` to an
    orthonormal basis of the arc's plane, so that
    ``q(u) = cos(uθ) start + sin(uθ) e``. Per sample, when every θ is at most
    90 degrees, one sine gives both factors: with ``h = sin(uθ/2)``,
    ``cos uθ = 1 - 2h²`` and ``sin uθ = 2h sqrt(1 - h²)``, accurate to rounding
    as ``uθ/2 <= 45°``. At a key ``h = 0``, so the factors are exactly
    ``(1, 0)`` and keys are reproduced bit for bit.

    `theta`, if given, is ``quat.half_angle_between(start, end)`` computed already.
    """
    if theta is None:
        theta = quat.half_angle_between(start, end)
    clamped = np.maximum(theta, 1e-200)
    # For equal keys end - cos(θ) start is 0, so e = 0 and sin(uθ) e contributes nothing.
    toward = (end - np.cos(clamped)[:, None] * start) / np.sin(clamped)[:, None]
    wide = theta > 0.5 * np.pi
    if wide.any():
        # Near 180 degrees sin θ cancels: take e by Gram-Schmidt instead, and for exact
        # opposites (no plane) any perpendicular makes a valid arc; start * i is one.
        far = wide
        rest = end[far] - np.einsum("ij,ij->i", start[far], end[far])[:, None] * start[far]
        length = np.sqrt(np.einsum("ij,ij->i", rest, rest))
        degenerate = length < 1e-300
        rest /= np.where(degenerate, 1.0, length)[:, None]
        rest[degenerate] = quat.multiply(start[far][degenerate], np.array([0.0, 1.0, 0.0, 0.0]))
        toward[far] = rest
    half_rate = 0.5 * theta * inverse_span

    any_wide = bool(wide.any())

    def evaluate(segment: NDArray[np.intp], offset: Array, out: Array) -> Array:
        swept = offset * half_rate.take(segment)  # uθ/2
        half = np.sin(swept)
        square = half * half
        cos_swept = 1.0 - 2.0 * square
        sin_swept = np.sqrt(1.0 - square)
        sin_swept *= half
        sin_swept *= 2.0
        if any_wide:
            # Arcs beyond 90 degrees (rare: SQUAD's inner arcs on wild keys), where sqrt(1 - h²)
            # would lose digits near uθ = 180°: direct cosine and sine for their samples only.
            beyond = np.flatnonzero(wide.take(segment))
            if beyond.size:
                angle = 2.0 * swept.take(beyond)
                cos_swept[beyond] = np.cos(angle)
                sin_swept[beyond] = np.sin(angle)
        np.take(start, segment, axis=0, out=out, mode="clip")  # indices are in range; "raise" would buffer
        out *= cos_swept[:, None]
        far = np.take(toward, segment, axis=0)
        far *= sin_swept[:, None]
        out += far
        return out

    return evaluate


def _rotations_slerp(key_times: Array, keys: Array, lookup: Lookup, holds: NDArray[np.bool_]) -> Evaluator:
    return _slerp_plan(*_held_keys(keys, holds), lookup.inverse_span)


def _rotations_nlerp(key_times: Array, keys: Array, lookup: Lookup, holds: NDArray[np.bool_]) -> Evaluator:
    start, end = _held_keys(keys, holds)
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


def _rotations_step(key_times: Array, keys: Array, lookup: Lookup, holds: NDArray[np.bool_]) -> Evaluator:
    def evaluate(segment: NDArray[np.intp], offset: Array, out: Array) -> None:
        np.take(keys, segment, axis=0, out=out, mode="clip")

    return evaluate


def _closed_loop(values: Array, rotations: bool = False) -> bool:
    """Whether the last key repeats the first: as rotations (either sign) or as vectors."""
    if rotations:
        return bool(quat.angle(values[-1], values[0]) <= _CLOSED_LOOP_TOLERANCE)
    return bool(np.max(np.abs(values[-1] - values[0])) <= _CLOSED_LOOP_TOLERANCE)


def _key_rates(slopes: Array, holds: NDArray[np.bool_], wrap: bool) -> Array:
    """Rates at the N keys from the N - 1 segment slopes: the mean of the adjacent ones.

    At the ends the end slope, unless `wrap` (a closed loop), where the slopes
    across the seam are averaged. At either end of a hold the rate is zero
    (clamped), where `holds` is a boolean mask of the segments, of the slopes'
    shape (or broadcastable to it).
    """
    rates = np.empty((slopes.shape[0] + 1, *slopes.shape[1:]))
    rates[1:-1] = 0.5 * (slopes[:-1] + slopes[1:])
    if wrap:
        rates[0] = rates[-1] = 0.5 * (slopes[-1] + slopes[0])
    else:
        rates[0], rates[-1] = slopes[0], slopes[-1]
    clamped = np.zeros(rates.shape, dtype=bool)
    clamped[:-1] |= holds
    clamped[1:] |= holds
    if wrap:
        clamped[0] = clamped[-1] = clamped[0] | clamped[-1]
    rates[clamped] = 0.0
    return rates


def _squad_offsets(key_times: Array, keys: Array, wrap: bool, holds: NDArray[np.bool_]) -> tuple[Array, Array, Array]:
    """Per segment: ``L_i = log(q_i⁻¹ q_{i+1})`` and the control offsets ``v_a``, ``v_b`` (all (N - 1, 3)).

    With key rates ``W_i`` (body frame, per time code, in log units), Boyle's
    ``W_i = ½(L_{i-1}/Δ_{i-1} + L_i/Δ_i)`` (eqs. A37-A38 of arXiv:1302.2919)::

        a_i = q_i exp(v_a),      v_a = (Δ_i W_i - L_i) / 2
        b_i = q_{i+1} exp(v_b),  v_b = (L_i - Δ_i W_{i+1}) / 2

    which makes SQUAD's angular velocity at key ``i`` equal ``2 q_i W_i q̄_i``
    from both sides. At the ends ``W`` is the end segment's secant (so
    ``a_0 = q_0`` and ``b_{N-2} = q_{N-1}``, as Boyle), unless `wrap`; at
    either end of a hold it is zero.
    """
    spans = np.diff(key_times)[:, None]
    logs = quat.log(quat.multiply(quat.conjugate(keys[:-1]), keys[1:]))[:, 1:]
    logs[holds] = 0.0
    # Keys a hair apart beside spans near the float64 limit overflow the rates: the controls come out
    # non-finite, which the callers refuse as data (no numpy warning reaches the user).
    with np.errstate(over="ignore", invalid="ignore"):
        rates = _key_rates(logs / spans, holds[:, None], wrap)
        offset_a = 0.5 * (spans * rates[:-1] - logs)
        offset_b = 0.5 * (logs - spans * rates[1:])
    return logs, offset_a, offset_b


def _pure(v: Array) -> Array:
    return np.concatenate([np.zeros((v.shape[0], 1)), v], axis=1)


def squad_controls(key_times: Array, keys: Array, wrap: bool = False) -> tuple[Array, Array]:
    """Inner control quaternions ``a_i`` and ``b_i`` of SQUAD for non-uniform keys.

    Boyle's generalization (arXiv:1302.2919, eqs. A37-A38), with ``Δ_i = t_{i+1} - t_i``::

        a_i = q_i exp(¼[-log(q_i⁻¹ q_{i+1}) + log(q_{i-1}⁻¹ q_i) Δ_i/Δ_{i-1}])
        b_i = q_{i+1} exp(-¼[log(q_{i+1}⁻¹ q_{i+2}) Δ_i/Δ_{i+1} - log(q_i⁻¹ q_{i+1})])

    These make the angular velocity continuous at every interior key. At the
    ends ``a_0 = q_0`` and ``b_{n-2} = q_{n-1}``, unless `wrap` (a closed loop),
    in which case the keys across the seam are used as neighbours. At either
    end of a hold (two keys the same rotation) the tangent is zero instead, and
    the hold's own controls are its key.

    Each control is ``q exp(v)`` with the principal ``exp``: it is not flipped
    onto its key's hemisphere, because SQUAD's C1 condition holds for the
    control as computed (see :func:`squad_control_warnings`).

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
    holds = rotation_holds(keys)
    _, offset_a, offset_b = _squad_offsets(key_times, keys, wrap, holds)
    start, end = _held_keys(keys, holds)
    with np.errstate(invalid="ignore"):  # non-finite offsets (see _squad_offsets) give nan controls
        a = quat.multiply(start[:-1], quat.exp(_pure(offset_a)))
        b = quat.multiply(end[:-1], quat.exp(_pure(offset_b)))
    return a, b


def squad_control_warnings(key_times: ArrayLike, keys: ArrayLike, wrap: bool = False) -> NDArray[np.intp]:
    """Keys whose SQUAD control lies more than 90 degrees (as a 4-vector) from the key.

    Extreme spacing (a segment more than about three times as long as its
    neighbour, turning fast) can push Boyle's control ``a_i = q_i exp(v)``
    (or ``b_{i-1}``) so far that ``|v| > π/2``: the control is then on the far
    hemisphere of its key. SQUAD stays continuous there (its slerps follow the
    arcs as given), but the curve swings the long way round between keys, and
    once ``|v|`` passes π the principal ``exp`` wraps and even Shoemake's
    definition is no longer C1 at that key. ``quatanim inspect`` reports these
    keys; more keys, or ``method='spline'``, avoid them.

    Parameters
    ----------
    key_times : array_like, shape (N,)
    keys : array_like, shape (N, 4)
        Unit quaternions, any signs.
    wrap : bool, default False
        The controls of a closed loop under ``extrapolate='cycle'``.

    Returns
    -------
    ndarray of int, shape (K,)
        Sorted key indices.
    """
    key_times = np.asarray(key_times, dtype=np.float64)
    keys = quat.make_continuous(quat.normalize(keys))
    if keys.shape[0] < 3:
        return np.zeros(0, dtype=np.intp)
    holds = rotation_holds(keys)
    _, offset_a, offset_b = _squad_offsets(key_times, keys, wrap, holds)
    far_a = np.linalg.norm(offset_a, axis=1) > 0.5 * np.pi
    far_b = np.linalg.norm(offset_b, axis=1) > 0.5 * np.pi
    return np.union1d(np.flatnonzero(far_a), np.flatnonzero(far_b) + 1).astype(np.intp)


def _squad_tables(key_times: Array, keys: Array, lookup: Lookup, holds: NDArray[np.bool_]):
    wrap = lookup.extrapolate == "cycle" and _closed_loop(keys, rotations=True)
    a, b = squad_controls(key_times, keys, wrap=wrap)
    # The virtual last segment holds the last key.
    a = np.concatenate([a, keys[-1:]])
    b = np.concatenate([b, keys[-1:]])
    return a, b


def _rotations_squad(key_times: Array, keys: Array, lookup: Lookup, holds: NDArray[np.bool_]) -> Evaluator:
    if keys.shape[0] == 2:
        return _rotations_slerp(key_times, keys, lookup, holds)
    a, b = _squad_tables(key_times, keys, lookup, holds)
    inverse_span = lookup.inverse_span
    # SQUAD is slerp(slerp(q_i, q_i+1, u), slerp(a_i, b_i, u), 2u(1-u)), every slerp on the arc
    # between its arguments as given (Shoemake): no per-call shortest-path flip, which would
    # switch sides mid-segment and tear the curve. Keys are sign-continuous, controls are
    # q exp(v) beside their keys, so the arcs are the short ones wherever that is continuous.
    on_arc_at = _slerp_plan(*_held_keys(keys, holds), inverse_span)
    inner_at = _slerp_plan(a, b, inverse_span)

    def evaluate(segment: NDArray[np.intp], offset: Array, out: Array) -> None:
        on_arc = on_arc_at(segment, offset, out)
        inner = inner_at(segment, offset, np.empty_like(out))
        _squad_blend(on_arc, inner, offset * inverse_span.take(segment))

    return evaluate


def _squad_blend(on_arc: Array, inner: Array, u: Array) -> Array:
    """SQUAD's outer slerp ``slerp(on_arc, inner, 2u(1 - u))`` along the arc as given, into `on_arc`.

    Parameters
    ----------
    on_arc, inner : ndarray, shape (M, 4)
        The two inner slerps at each sample: between the keys and between the
        controls. Both are overwritten (the result is in `on_arc`).
    u : ndarray, shape (M,)
        Each sample's parameter in its segment, in [0, 1].

    Returns
    -------
    ndarray, shape (M, 4)
        `on_arc`.
    """
    weight = 2.0 * u * (1.0 - u)
    # The outer angle φ = arccos(c) in [0, π] is used consistently (cos φ = c to rounding),
    # so the weights
    #   towards = sin(wφ)/sin φ,  stay = sin((1-w)φ)/sin φ = cos(wφ) - c·towards
    # are insensitive to arccos's error at small angles (they tend to w and 1 - w). As
    # w <= 1/2, wφ/2 <= 45°, and one half-angle sine gives both sin(wφ) and cos(wφ).
    cos_phi = np.einsum("ij,ij->i", on_arc, inner)
    np.minimum(cos_phi, 1.0, out=cos_phi)  # two ufuncs: np.clip is markedly slower
    np.maximum(cos_phi, -1.0, out=cos_phi)
    phi = np.arccos(cos_phi)
    np.maximum(phi, 1e-200, out=phi)
    # sin φ from the same c as φ (1 - c is exact near 1), cheaper than a sine; floored with φ.
    sin_phi = 1.0 - cos_phi
    sin_phi *= 1.0 + cos_phi
    np.sqrt(sin_phi, out=sin_phi)
    np.maximum(sin_phi, 1e-200, out=sin_phi)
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
    on_arc *= stay[:, None]
    inner *= towards[:, None]
    on_arc += inner
    return on_arc


def _rotations_spline(key_times: Array, keys: Array, lookup: Lookup, holds: NDArray[np.bool_]) -> Evaluator:
    from .rotation_spline import RotationSplinePlan

    wrap = lookup.extrapolate == "cycle" and _closed_loop(keys, rotations=True)
    plan = RotationSplinePlan(key_times, keys, holds, lookup.inverse_span, wrap=wrap)
    return plan.evaluate


_ROTATION_KERNELS: dict[str, Callable[[Array, Array, Lookup, NDArray[np.bool_]], Evaluator]] = {
    "slerp": _rotations_slerp,
    "squad": _rotations_squad,
    "spline": _rotations_spline,
    "nlerp": _rotations_nlerp,
    "step": _rotations_step,
}


def _onto_sphere(block: Array, segment: NDArray[np.intp], offset: Array,
                 slerp: Callable[[], Evaluator]) -> None:
    """Keep a curved method's samples unit quaternions, in place.

    Extreme key spacing (a half turn in 1e-12 time codes beside a segment 1e9 times
    longer) pushes SQUAD's or the spline's controls so far that rounding throws a sample
    off the unit sphere, or past float64. A sample a little off is renormalized; one
    that cannot be trusted (not finite, or far off) becomes the slerp between its keys.
    """
    norms = np.einsum("ij,ij->i", block, block)
    bad = ~(np.abs(norms - 1.0) <= 2e-13)  # NaN too
    if not bad.any():
        return
    rows = np.flatnonzero(bad)
    with np.errstate(over="ignore", invalid="ignore"):
        norm = np.sqrt(norms[rows])
    near = np.isfinite(norm) & (np.abs(norm - 1.0) <= 1e-3)
    block[rows[near]] /= norm[near, None]
    far = rows[~near]
    if far.size:
        replaced = np.empty((far.size, 4))
        slerp()(segment[far], offset[far], replaced)
        block[far] = replaced


def _prepared(key_times: Array, keys: Array, times: Array, method: str, extrapolate: str,
              lookup: Lookup | None) -> tuple[Array, Lookup, NDArray[np.bool_]]:
    _check_choice(method, "method", METHODS)
    keys = quat.make_continuous(keys)
    if lookup is None:
        lookup = locate(key_times, times, extrapolate)
    return keys, lookup, rotation_holds(keys)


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
    method : {'slerp', 'squad', 'spline', 'nlerp', 'step'}
        ``spline`` is the C2 rotation spline of scipy's ``RotationSpline``
        (see :mod:`quatanim.rotation_spline`).
    extrapolate : {'hold', 'cycle', 'error'}
    lookup : Lookup, optional
        A precomputed :func:`locate` result for these key and sample times.

    Returns
    -------
    ndarray, shape (M, 4)
        Unit quaternions, sign-continuous from sample to sample (on any grid:
        even where the grid is coarser than the keys, each sample takes the
        sign nearer the previous one).
    """
    keys, lookup, holds = _prepared(key_times, keys, times, method, extrapolate, lookup)
    if keys.shape[0] == 1:
        return np.repeat(keys, lookup.offset.shape[0], axis=0)
    evaluate = _ROTATION_KERNELS[method](key_times, keys, lookup, holds)
    curved = method in ("squad", "spline")
    fallback: list[Evaluator] = []

    def slerp_evaluator() -> Evaluator:  # built only if a curved sample ever needs it
        if not fallback:
            fallback.append(_rotations_slerp(key_times, keys, lookup, holds))
        return fallback[0]

    count = lookup.segment.shape[0]
    out = np.empty((count, 4))
    for low in range(0, count, _BLOCK):
        high = min(low + _BLOCK, count)
        block = out[low:high]
        evaluate(lookup.segment[low:high], lookup.offset[low:high], block)
        if curved:
            _onto_sphere(block, lookup.segment[low:high], lookup.offset[low:high], slerp_evaluator)
        # Samples on coarse grids, or each restart of a cycle, may land on the other hemisphere;
        # -q is the same rotation, so continuity is restored while the block is still in cache.
        if low and np.dot(block[0], out[low - 1]) < 0:
            block *= -1.0  # continue from the previous block's (already corrected) last sample
        quat.make_continuous_in_place(block)
    return out


# --- translations ------------------------------------------------------------------------


def hermite_velocities(key_times: Array, values: Array, wrap: bool = False) -> Array:
    """Key velocities for a C1 cubic: the mean of the adjacent secant slopes, shape (N, D).

    This is the Euclidean counterpart of SQUAD's time-weighted controls: at an
    interior key the velocity is ``(s_{i-1} + s_i) / 2`` with
    ``s_i = (p_{i+1} - p_i) / Δ_i``; at the ends it is the end secant's slope,
    unless `wrap` (a closed loop), where the seam's neighbours are used. A hold
    (a segment whose two keys are equal) gets a zero velocity at both of its
    ends, as a DCC clamps its tangents, so the hold is exact and a step-baked
    curve does not overshoot (a deviation from the plain mean at those keys).
    """
    deltas = np.diff(values, axis=0)
    slopes = deltas / np.diff(key_times)[:, None]
    return _key_rates(slopes, np.all(deltas == 0.0, axis=1)[:, None], wrap)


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
    # A slope beyond float64 (a jump of 1e308 between keys 1e-300 apart) gives non-finite samples,
    # which the callers refuse as data; the numpy warning would only repeat it.
    with np.errstate(over="ignore", invalid="ignore"):
        return _translations(key_times, values, lookup, mode)


def _translations(key_times: Array, values: Array, lookup: Lookup, mode: str) -> Array:
    seg = lookup.segment
    if mode == "linear" or values.shape[0] == 2:
        rise = np.diff(values, axis=0) * lookup.inverse_span[:-1, None]
        slopes = np.concatenate([rise, np.zeros((1, values.shape[1]))])
        out = np.take(slopes, seg, axis=0)
        out *= lookup.offset[:, None]
        out += np.take(values, seg, axis=0)
        return out
    wrap = lookup.extrapolate == "cycle" and _closed_loop(values)
    velocities = hermite_velocities(key_times, values, wrap)
    spans = np.concatenate([np.diff(key_times), [0.0]])[:, None]
    rise = np.concatenate([np.diff(values, axis=0), np.zeros((1, values.shape[1]))])
    p0, d = np.take(values, seg, axis=0), np.take(rise, seg, axis=0)
    v0 = np.take(velocities * spans, seg, axis=0)
    v1 = np.take(np.concatenate([velocities[1:], velocities[-1:]]) * spans, seg, axis=0)
    u = lookup.u[:, None]
    u2 = u * u
    u3 = u2 * u
    # p0 + h01 (p1 - p0) + h10 v0 + h11 v1: a hold (p1 = p0, zero velocities) is p0 exactly.
    h10 = u3 - 2 * u2 + u
    h01 = -2 * u3 + 3 * u2
    h11 = u3 - u2
    return p0 + h01 * d + h10 * v0 + h11 * v1


# --- angular velocity --------------------------------------------------------------------

# A velocity kernel is prepared once per track and returns velocity(segment, offset) -> (m, 3),
# parent-frame angular velocities in radians per time code.
VelocityEvaluator = Callable[[NDArray[np.intp], Array], Array]


def _without_virtual_segment(key_times: Array, lookup: Lookup) -> Lookup:
    """The lookup with samples at the last key moved from the virtual segment onto a real one.

    Under ``cycle`` the last key is also the start of the next period, so it
    takes the first segment's velocity at its start; otherwise the motion ends
    there, and it takes the last segment's velocity at its end.
    """
    last = lookup.segment == key_times.shape[0] - 1
    if not last.any():
        return lookup
    if lookup.extrapolate == "cycle":
        segment, offset = np.where(last, 0, lookup.segment), np.where(last, 0.0, lookup.offset)
    else:
        segment = np.where(last, key_times.shape[0] - 2, lookup.segment)
        offset = np.where(last, key_times[-1] - key_times[-2], lookup.offset)
    return Lookup(segment, offset, lookup.inverse_span, lookup.extrapolate)


def _velocity_slerp(key_times: Array, keys: Array, lookup: Lookup, holds: NDArray[np.bool_]) -> VelocityEvaluator:
    """Closed form: constant per segment, ``2 log(q_{i+1} q_i⁻¹) / Δ_i`` (parent frame)."""
    start, end = _held_keys(keys, holds)
    table = 2.0 * quat.log(quat.multiply(end, quat.conjugate(start)))[:, 1:] * lookup.inverse_span[:, None]
    return lambda segment, offset: np.take(table, segment, axis=0)


def _velocity_nlerp(key_times: Array, keys: Array, lookup: Lookup, holds: NDArray[np.bool_]) -> VelocityEvaluator:
    start, end = _held_keys(keys, holds)
    chords = end - start
    inverse_span = lookup.inverse_span

    def velocity(segment: NDArray[np.intp], offset: Array) -> Array:
        rate = inverse_span.take(segment)[:, None]
        chord = np.take(chords, segment, axis=0)
        blend = np.take(start, segment, axis=0) + chord * (offset[:, None] * rate)
        length = np.sqrt(np.einsum("ij,ij->i", blend, blend))[:, None]
        unit = blend / length
        # d(p/|p|)/du = (p' - q (q·p')) / |p|; dq/dt = ½ ω q gives ω = 2 (dq/dt) q̄.
        dq = (chord - unit * np.einsum("ij,ij->i", unit, chord)[:, None]) * (rate / length)
        return 2.0 * quat.multiply(dq, quat.conjugate(unit))[:, 1:]

    return velocity


def _velocity_squad(key_times: Array, keys: Array, lookup: Lookup, holds: NDArray[np.bool_]) -> VelocityEvaluator:
    """SQUAD's angular velocity in closed form, by the chain rule through its three slerps.

    With ``P = q_i exp(u L_1)``, ``S = a_i exp(u L_2)`` (the arcs as given) and
    ``Q = P exp(w L)``, ``L = log(P̄ S)``, ``w = 2u(1 - u)``, the body rates
    ``ω = 2 R̄ dR/du`` compose as::

        ω_P = 2 L_1,  ω_S = 2 L_2,  ω_Y = ω_S - Ȳ ω_P Y  (Y = P̄ S)
        dL/du = ½ A(2L) ω_Y,  ω_X = J(2wL) · 2(w' L + w dL/du)  (X = exp(wL))
        ω_Q = X̄ ω_P X + ω_X

    where ``J`` maps a rotation vector's derivative to the body rate and ``A``
    is its inverse (:mod:`quatanim.rotation_spline`). The parent-frame velocity
    is ``Q ω_Q Q̄ / Δ_i``.
    """
    from .rotation_spline import rate_to_rotvec_dot, rotvec_dot_to_rate

    a, b = _squad_tables(key_times, keys, lookup, holds)
    start, end = _held_keys(keys, holds)
    inverse_span = lookup.inverse_span
    on_arc_at = _slerp_plan(start, end, inverse_span)
    inner_at = _slerp_plan(a, b, inverse_span)
    rate_p = 2.0 * quat.log(quat.multiply(quat.conjugate(start), end))[:, 1:]
    rate_s = 2.0 * quat.log(quat.multiply(quat.conjugate(a), b))[:, 1:]

    def velocity(segment: NDArray[np.intp], offset: Array) -> Array:
        p = on_arc_at(segment, offset, np.empty((segment.shape[0], 4)))
        s = inner_at(segment, offset, np.empty((segment.shape[0], 4)))
        u = offset * inverse_span.take(segment)
        w, w_du = (2.0 * u * (1.0 - u))[:, None], (2.0 - 4.0 * u)[:, None]
        y = quat.multiply(quat.conjugate(p), s)
        log_y = quat.log(y)[:, 1:]
        rho_p = np.take(rate_p, segment, axis=0)
        rho_y = np.take(rate_s, segment, axis=0) - quat.rotate(quat.conjugate(y), rho_p)
        log_y_du = 0.5 * rate_to_rotvec_dot(2.0 * log_y, rho_y)
        x = quat.exp(np.concatenate([np.zeros((u.shape[0], 1)), w * log_y], axis=1))
        rho_x = rotvec_dot_to_rate(2.0 * w * log_y, 2.0 * (w_du * log_y + w * log_y_du))
        rho_q = quat.rotate(quat.conjugate(x), rho_p) + rho_x
        omega = quat.rotate(quat.multiply(p, x), rho_q)
        omega *= inverse_span.take(segment)[:, None]
        return omega

    return velocity


def _velocity_spline(key_times: Array, keys: Array, lookup: Lookup, holds: NDArray[np.bool_]) -> VelocityEvaluator:
    from .rotation_spline import RotationSplinePlan

    wrap = lookup.extrapolate == "cycle" and _closed_loop(keys, rotations=True)
    plan = RotationSplinePlan(key_times, keys, holds, lookup.inverse_span, wrap=wrap)

    def velocity(segment: NDArray[np.intp], offset: Array) -> Array:
        return plan.angular_velocity(segment, offset, plan.evaluate(segment, offset, np.empty((segment.shape[0], 4))))

    return velocity


def _velocity_step(key_times: Array, keys: Array, lookup: Lookup, holds: NDArray[np.bool_]) -> VelocityEvaluator:
    return lambda segment, offset: np.zeros((segment.shape[0], 3))


_VELOCITY_KERNELS: dict[str, Callable[[Array, Array, Lookup, NDArray[np.bool_]], VelocityEvaluator]] = {
    "slerp": _velocity_slerp,
    "squad": _velocity_squad,
    "spline": _velocity_spline,
    "nlerp": _velocity_nlerp,
    "step": _velocity_step,
}


def angular_velocities(
    key_times: Array, keys: Array, times: Array, method: str = "slerp",
    extrapolate: str = "hold", lookup: Lookup | None = None,
) -> Array:
    """Angular velocity of :func:`sample_rotations`' curve, in radians per time code.

    In the parent frame: the vector ω with ``dq/dt = ½ ω q``. At a key the
    velocity of the segment that starts there is given (it is the same from both
    sides for ``squad`` and ``spline``, which are C1), except at the last key,
    where the motion arriving there is given (under ``cycle``: the next
    period's start). Samples outside the key range under ``extrapolate='hold'``
    are still (ω = 0).

    Per method, in closed form: ``slerp`` constant per segment, ``nlerp``,
    ``squad`` (the chain rule through its three slerps) and ``spline`` (scipy's
    ``RotationSpline(t, 1)``, rotated into the parent frame); ``step`` zero.

    Parameters
    ----------
    key_times : ndarray, shape (N,)
    keys : ndarray, shape (N, 4)
    times : ndarray, shape (M,)
    method, extrapolate : str
        As for :func:`sample_rotations`.
    lookup : Lookup, optional

    Returns
    -------
    ndarray, shape (M, 3)
    """
    keys, lookup, holds = _prepared(key_times, keys, times, method, extrapolate, lookup)
    count = lookup.segment.shape[0]
    out = np.zeros((count, 3))
    if keys.shape[0] == 1:
        return out
    if method == "squad" and keys.shape[0] == 2:
        method = "slerp"  # SQUAD on two keys is SLERP
    lookup = _without_virtual_segment(key_times, lookup)
    velocity = _VELOCITY_KERNELS[method](key_times, keys, lookup, holds)
    for low in range(0, count, _BLOCK):
        high = min(low + _BLOCK, count)
        out[low:high] = velocity(lookup.segment[low:high], lookup.offset[low:high])
    if lookup.extrapolate == "hold":
        times = np.asarray(times, dtype=np.float64)
        out[(times < key_times[0]) | (times > key_times[-1])] = 0.0
    return out
