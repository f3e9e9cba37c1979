"""A C2 rotation spline: continuous angular acceleration through non-uniform keys.

The construction is that of scipy's ``RotationSpline`` (scipy.spatial.transform),
so that the two agree to rounding on the same keys. Over segment ``i`` the
rotation is ``q(t) = q_i exp(r(t) / 2)``, where ``r`` is a rotation vector in
``q_i``'s body frame, cubic in ``τ = t - t_i``::

    r(τ) = c0 τ³ + c1 τ² + ω_i τ,   r(Δ_i) = r_i = 2 log(q_i⁻¹ q_{i+1})

The key angular rates ``ω_i`` (body frame) make the angular acceleration
continuous at every interior key. They solve a block-tridiagonal system that is
nonlinear through the rotation-vector kinematics, by the same fixed-point
iteration as scipy (at most ten solves of one linear system, which
a block cyclic reduction factors once, in numpy alone). At the two ends the rate
is the end segment's secant, as in scipy.

Holds (two keys the same rotation) deviate on purpose: the hold is exact
(``r = 0`` over it) and the rates at both of its ends are zero, so the spline is
clamped there instead of overshooting; each stretch between holds is then its
own C2 spline.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from . import quat

__all__ = ["RotationSplinePlan", "key_rates", "rate_to_rotvec_dot", "rotvec_dot_to_rate"]

Array = NDArray[np.float64]

# scipy's RotationSpline: iteration cap and relative tolerance of the angular rates.
_MAX_ITER = 10
_TOL = 1e-9
# Below this rotation-vector norm the kinematic coefficients use their series (as scipy).
_SMALL = 1e-4
# Rates beyond this (rad per time code) mean the fixed-point iteration is running away; their
# squares, in the next right-hand side, would overflow.
_RUNAWAY = 1e100
#: Keys borrowed from the other end on each side of a closed loop: 0.27**24 < 1e-13.
WRAP_KEYS = 24


def _norms(v: Array) -> Array:
    return np.sqrt(np.einsum("ij,ij->i", v, v))


def rate_to_rotvec_dot(r: Array, w: Array) -> Array:
    """``ṙ = A(r) ω``: rotation-vector derivative from a body angular rate, both (n, 3)."""
    n = _norms(r)
    small = n <= _SMALL
    safe = np.where(small, 1.0, n)
    k = np.where(small, 1 / 12 + n * n / 720, (1 - 0.5 * safe / np.tan(0.5 * safe)) / safe**2)
    cross = np.cross(r, w)
    return w + 0.5 * cross + k[:, None] * np.cross(r, cross)


def rotvec_dot_to_rate(r: Array, rdot: Array) -> Array:
    """``ω = J(r) ṙ``: body angular rate from a rotation-vector derivative, both (n, 3)."""
    n = _norms(r)
    small = n <= _SMALL
    safe = np.where(small, 1.0, n)
    k1 = np.where(small, 0.5 - n * n / 24, (1 - np.cos(safe)) / safe**2)
    k2 = np.where(small, 1 / 6 - n * n / 120, (safe - np.sin(safe)) / safe**3)
    cross = np.cross(r, rdot)
    return rdot - k1[:, None] * cross + k2[:, None] * np.cross(r, cross)


def _nonlinear_term(r: Array, rdot: Array) -> Array:
    """The part of the angular acceleration quadratic in ``ṙ`` (scipy's formula)."""
    n = _norms(r)
    small = n <= _SMALL
    safe = np.where(small, 1.0, n)
    k1 = np.where(small, 1 / 12 - n * n / 180, (-safe * np.sin(safe) - 2 * (np.cos(safe) - 1)) / safe**4)
    k2 = np.where(small, -1 / 60 + n * n / 12604, (-2 * safe + 3 * np.sin(safe) - safe * np.cos(safe)) / safe**5)
    k3 = np.where(small, 1 / 6 - n * n / 120, (safe - np.sin(safe)) / safe**3)
    dot = np.einsum("ij,ij->i", r, rdot)[:, None]
    cp = np.cross(r, rdot)
    return dot * (k1[:, None] * cp + k2[:, None] * np.cross(r, cp)) + k3[:, None] * np.cross(rdot, cp)


def _matrices(r: Array) -> tuple[Array, Array]:
    """``A(r)`` and ``J(r)`` as (n, 3, 3) stacks, by applying them to the unit vectors."""
    eye = np.eye(3)
    a = np.stack([rate_to_rotvec_dot(r, np.broadcast_to(e, r.shape)) for e in eye], axis=-1)
    j = np.stack([rotvec_dot_to_rate(r, np.broadcast_to(e, r.shape)) for e in eye], axis=-1)
    return a, j


def _inverse3(m: Array) -> Array:
    """Inverses of a (k, 3, 3) stack, by the adjugate.

    The blocks it meets are block-diagonally dominant, hence well conditioned, and
    the cofactors, on contiguous rows of entries, are faster than a batched LAPACK
    call per 3x3 block; a singular block gives non-finite entries (the caller's stop)
    instead of raising.
    """
    a, b, c, d, e, f, g, h, i = np.ascontiguousarray(m.reshape(-1, 9).T)
    adjugate = np.stack([e * i - f * h, c * h - b * i, b * f - c * e,
                         f * g - d * i, a * i - c * g, c * d - a * f,
                         d * h - e * g, b * g - a * h, a * e - b * d])
    adjugate /= a * adjugate[0] + b * adjugate[3] + c * adjugate[6]
    return np.ascontiguousarray(adjugate.T).reshape(-1, 3, 3)


def _apply(m: Array, v: Array) -> Array:
    """``m @ v`` for stacks of 3x3 blocks (k, 3, 3) and vectors (k, 3)."""
    return np.einsum("kij,kj->ki", m, v)


class _BlockTridiagonal:
    """A block-tridiagonal system with 3x3 blocks, factored once by block cyclic reduction.

    Row ``i`` reads ``lower[i-1] x[i-1] + diag[i] x[i] + upper[i] x[i+1] = b[i]``.
    Each level of the reduction eliminates the odd-indexed unknowns from the even
    rows, halving the system, so a factorization or a solve takes about
    ``log2(N)`` vectorized steps, each a handful of batched 3x3 products. Without
    pivoting, this is stable for block-diagonally dominant systems, whose dominance
    every level preserves. The spline's is: in each row the off-diagonal blocks sum,
    in norm, to at most π/4 of the diagonal (``‖J(r)‖ <= 1``, ``‖A(r)‖ <= π/2`` for
    ``|r| <= π``), and fixed rows are the identity.

    Parameters
    ----------
    lower : ndarray, shape (N - 1, 3, 3)
    diag : ndarray, shape (N, 3, 3), N >= 1
    upper : ndarray, shape (N - 1, 3, 3)
    """

    def __init__(self, lower: Array, diag: Array, upper: Array):
        zero = np.zeros((1, 3, 3))
        # Row i's blocks at index i: lower[0] and upper[-1] couple to nothing.
        low = np.concatenate([zero, lower])
        up = np.concatenate([upper, zero])
        self._levels: list[tuple[Array, Array, Array, Array, Array]] = []
        with np.errstate(all="ignore"):  # overflow or a singular block: non-finite rates, the caller's stop
            while diag.shape[0] > 1:
                m = diag.shape[0]
                evens, odds = (m + 1) // 2, m // 2
                # Odd row k:  x_odd[k] = D⁻¹ b_odd[k] - P[k] x_even[k] - Q[k] x_even[k + 1].
                inverse = _inverse3(diag[1::2])
                p = inverse @ low[1::2]
                q = (inverse @ up[1::2])[:evens - 1]  # for even m, the last odd row has no right neighbour
                # Even row k couples to odd rows k - 1 (its lower block) and k (its upper block).
                left, right = low[2::2], up[0:2 * odds:2]
                reduced = diag[0::2].copy()
                reduced[1:] -= left @ q
                reduced[:odds] -= right @ p
                low = np.zeros_like(reduced)
                up = np.zeros_like(reduced)
                low[1:] = -(left @ p[:evens - 1])
                up[:evens - 1] = -(right[:evens - 1] @ q)
                self._levels.append((inverse, p, q, left, right))
                diag = reduced
            self._last = _inverse3(diag)

    def solve(self, b: Array) -> Array:
        """``x`` with ``A x = b``, both (N, 3); `b` is not modified."""
        forward = []
        with np.errstate(all="ignore"):
            for inverse, _, _, left, right in self._levels:
                y = _apply(inverse, b[1::2])
                reduced = b[0::2].copy()
                reduced[1:] -= _apply(left, y[:reduced.shape[0] - 1])
                reduced[:y.shape[0]] -= _apply(right, y)
                forward.append(y)
                b = reduced
            x = _apply(self._last, b)
            for (_, p, q, _, _), y in zip(reversed(self._levels), reversed(forward), strict=True):
                full = np.empty((x.shape[0] + y.shape[0], 3))
                full[0::2] = x
                odd = y - _apply(p, x[:y.shape[0]])
                odd[:q.shape[0]] -= _apply(q, x[1:])
                full[1::2] = odd
                x = full
        return x


def rate_system(spans: Array, rotvecs: Array, fixed: NDArray[np.bool_]) -> tuple[Array, Array, Array]:
    """The block-tridiagonal matrix of :func:`key_rates`: (N-1, 3, 3) lower, (N, 3, 3) diagonal, (N-1, 3, 3) upper.

    Row of key k: (2/Δ_{k-1}) J(r_{k-1}) ω_{k-1} + 4(1/Δ_{k-1} + 1/Δ_k) ω_k + (2/Δ_k) A(r_k) ω_{k+1};
    the row of a `fixed` key is the identity.
    """
    n = spans.shape[0] + 1
    a, j = _matrices(rotvecs)
    free = ~fixed
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    inner = 4.0 * (1.0 / spans[:-1] + 1.0 / spans[1:])
    diag = np.where(free[:, None, None], eye * np.concatenate([[1.0], inner, [1.0]])[:, None, None], eye)
    lower = np.where(free[1:, None, None], 2.0 * j / spans[:, None, None], 0.0)
    upper = np.where(free[:-1, None, None], 2.0 * a / spans[:, None, None], 0.0)
    return lower, diag, upper


def key_rates(spans: Array, rotvecs: Array, fixed: NDArray[np.bool_], fixed_rates: Array) -> Array:
    """Body angular rates at the keys that make the spline C2, shape (N, 3).

    Parameters
    ----------
    spans : ndarray, shape (N - 1,)
        ``t_{i+1} - t_i``.
    rotvecs : ndarray, shape (N - 1, 3)
        ``2 log(q_i⁻¹ q_{i+1})`` per segment.
    fixed : ndarray of bool, shape (N,)
        Keys whose rate is given (the ends, and both ends of each hold).
    fixed_rates : ndarray, shape (N, 3)
        The given rates where `fixed`, and the first guess elsewhere.
    """
    dt = spans
    n = spans.shape[0] + 1
    free = ~fixed
    system = _BlockTridiagonal(*rate_system(spans, rotvecs, fixed))  # the same for every iteration: factored once
    base = np.zeros((n, 3))
    base[1:-1] = 6.0 * (rotvecs[:-1] / dt[:-1, None] ** 2 + rotvecs[1:] / dt[1:, None] ** 2)
    base[fixed] = fixed_rates[fixed]
    rates = fixed_rates.copy()
    for _ in range(_MAX_ITER):  # a handful of solves, not a loop over keys
        rhs = base.copy()
        with np.errstate(all="ignore"):
            rhs[1:-1] -= np.where(free[1:-1, None],
                                  _nonlinear_term(rotvecs[:-1], rate_to_rotvec_dot(rotvecs[:-1], rates[1:-1])), 0.0)
        if not np.isfinite(rhs).all():
            break  # keys so unevenly spaced that the iteration runs away: keep the last finite rates
        new = system.solve(rhs)
        if not np.max(np.abs(new)) < _RUNAWAY:
            break  # diverging (extreme spacing): the last iterate is the best there is
        converged = np.all(np.abs(new - rates) < _TOL * (1.0 + np.abs(new)))
        rates = new
        if converged:
            break
    return rates


def _coefficients(spans: Array, keys: Array, holds: NDArray[np.bool_]) -> Array:
    """Cubic coefficients ``(c0, c1, ω_i)`` of each segment's rotation vector, shape (3, N - 1, 3)."""
    n = keys.shape[0]
    dt = spans[:, None]
    rotvecs = 2.0 * quat.log(quat.multiply(quat.conjugate(keys[:-1]), keys[1:]))[:, 1:]
    rotvecs[holds] = 0.0
    secants = rotvecs / dt
    fixed = np.zeros(n, dtype=bool)
    fixed[0] = fixed[-1] = True
    fixed[:-1] |= holds
    fixed[1:] |= holds
    # First guess as scipy: each key's incoming secant; the ends keep their end secants.
    guess = np.concatenate([secants[:1], secants])
    guess[-1] = secants[-1]
    guess[:-1][holds] = 0.0
    guess[1:][holds] = 0.0
    rates = guess if n == 2 else key_rates(spans, rotvecs, fixed, guess)
    end_dot = rate_to_rotvec_dot(rotvecs, rates[1:])
    start_rate = rates[:-1]
    return np.stack([
        (-2.0 * rotvecs + dt * start_rate + dt * end_dot) / dt**3,
        (3.0 * rotvecs - 2.0 * dt * start_rate - dt * end_dot) / dt**2,
        start_rate,
    ])


class RotationSplinePlan:
    """Per-segment cubic coefficients of the rotation vector, and evaluation on a lookup.

    Parameters
    ----------
    key_times : ndarray, shape (N,), N >= 2
    keys : ndarray, shape (N, 4)
        Unit, sign-continuous keys.
    holds : ndarray of bool, shape (N - 1,)
        Segments to hold exactly (their keys are the same rotation).
    inverse_span : ndarray, shape (N,)
        From the :class:`~quatanim.interpolate.Lookup` (only its shape is used).
    wrap : bool, default False
        The keys are a closed loop (the last key is the first rotation) that
        repeats (``extrapolate='cycle'``): the spline is solved on the loop
        extended by :data:`WRAP_KEYS` keys from the other end on each side, so
        that it is C2 across the seam too (the end conditions' influence decays
        geometrically, by a factor of about 0.27 per key).
    """

    def __init__(self, key_times: Array, keys: Array, holds: NDArray[np.bool_], inverse_span: Array,
                 wrap: bool = False):
        n = keys.shape[0]
        spans = np.diff(key_times)
        coeff = np.zeros((3, n, 3))  # the virtual last segment holds the last key: all zero
        if wrap and n >= 3:
            period = n - 1  # keys per period: the last is the first again
            index = np.arange(-WRAP_KEYS, period + WRAP_KEYS + 1) % period
            ext_keys = quat.make_continuous(keys[index])
            segments = index[:-1]
            coeff[:, :-1] = _coefficients(spans[segments], ext_keys, holds[segments])[:, WRAP_KEYS:WRAP_KEYS + period]
            self.keys = np.concatenate([ext_keys[WRAP_KEYS:WRAP_KEYS + period], keys[-1:]])
        else:
            coeff[:, :-1] = _coefficients(spans, keys, holds)
            self.keys = keys
        self.coeff = coeff

    def rotvecs(self, segment: NDArray[np.intp], offset: Array) -> tuple[Array, Array]:
        """``r`` and ``ṙ`` (per time code) at each sample, both (m, 3)."""
        c0, c1, c2 = (np.take(c, segment, axis=0) for c in self.coeff)
        tau = offset[:, None]
        r = ((c0 * tau + c1) * tau + c2) * tau
        rdot = (3.0 * c0 * tau + 2.0 * c1) * tau + c2
        return r, rdot

    def evaluate(self, segment: NDArray[np.intp], offset: Array, out: Array) -> Array:
        """Fill `out` (m, 4) with ``q_s exp(r / 2)``."""
        r, _ = self.rotvecs(segment, offset)
        half = np.concatenate([np.zeros((r.shape[0], 1)), 0.5 * r], axis=1)
        out[:] = quat.multiply(np.take(self.keys, segment, axis=0), quat.exp(half))
        return out

    def angular_velocity(self, segment: NDArray[np.intp], offset: Array, rotations: Array) -> Array:
        """Parent-frame angular velocity (rad per time code) at samples whose rotations are given."""
        r, rdot = self.rotvecs(segment, offset)
        return quat.rotate(rotations, rotvec_dot_to_rate(r, rdot))
