"""Euler angles: all 12 axis sequences, intrinsic and extrinsic, with the meaning of scipy's.

A sequence is three axis letters with no axis twice in a row:

* upper case (``"XYZ"``) is **intrinsic**: each rotation turns about an axis of
  the frame already rotated, ``R = R_X(a) R_Y(b) R_Z(c)``;
* lower case (``"xyz"``) is **extrinsic**: each rotation turns about a fixed
  axis, ``R = R_z(c) R_y(b) R_x(a)`` (``a`` is applied first).

An intrinsic sequence equals the reversed extrinsic one with reversed angles:
``XYZ (a, b, c) == zyx (c, b, a)``. Tait–Bryan sequences use three different
axes; proper Euler sequences repeat the first axis last (``"ZXZ"``).

The drawbacks the lecture lists are easy to see here: the same three angles
mean different rotations in different orders, and in different frames
(intrinsic vs extrinsic); recovering angles from a rotation
(:func:`to_euler`) needs case analysis; and at gimbal lock, the middle angle
at ±90° (Tait–Bryan) or 0°/180° (proper), the first and third axes line up,
so only their sum or difference is determined.
"""

from __future__ import annotations

import warnings

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import quat
from .errors import InvalidDataError, OptionError

__all__ = [
    "SEQUENCES",
    "GimbalLockWarning",
    "from_euler",
    "is_valid_sequence",
    "lecture_matrix",
    "parse_rotation_format",
    "to_euler",
    "unwrap",
]

Array = NDArray[np.float64]

_AXES = "xyz"
#: Every valid sequence: 12 extrinsic (lower case) and 12 intrinsic (upper case).
SEQUENCES = tuple(
    s for case in (str.lower, str.upper)
    for s in (case(a + b + c) for a in _AXES for b in _AXES for c in _AXES)
    if s[0].lower() != s[1].lower() and s[1].lower() != s[2].lower()
)

#: Middle angles within this many radians of a singular value count as gimbal lock (as in scipy).
GIMBAL_TOLERANCE = 1e-7


class GimbalLockWarning(UserWarning):
    """:func:`to_euler` met gimbal lock; the third angle was set to zero."""


def is_valid_sequence(seq: str) -> bool:
    return seq in SEQUENCES


def _check_sequence(seq: str) -> None:
    if not isinstance(seq, str) or not is_valid_sequence(seq):
        raise OptionError(
            "Expected `seq` to be three axes from 'xyz' (extrinsic) or 'XYZ' (intrinsic) "
            f"with no axis twice in a row, got {seq!r}.",
            "seq",
        )


def _as_angles(angles: ArrayLike, degrees: bool) -> Array:
    arr = np.asarray(angles, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise InvalidDataError(f"Expected `angles` to have shape (..., 3), got {arr.shape}.")
    return np.deg2rad(arr) if degrees else arr


def _levi_civita(a: int, b: int) -> float:
    """The sign of ``e_a x e_b`` along the third axis: +1 for (x, y), (y, z), (z, x), else -1."""
    return 1.0 if (b - a) % 3 == 1 else -1.0


def _compose(c: Array, s: Array, seq: str) -> Array:
    """The product of the three elementary rotations, from the cosines `c` and sines `s` (3, ...) of the half angles.

    Written out in closed form: ``(cos h, sin h e_axis)`` has two nonzero
    components, so the product of the first two factors has one product per
    component and each component of the full product is a sum of two. The
    results are those of :func:`quatanim.quat.multiply` on the factors, term
    for term (it adds only exact zeros besides), without building the factors.
    """
    axes = [_AXES.index(axis) for axis in seq.lower()]
    intrinsic = seq.isupper()
    # Intrinsic: (e1 e2) e3. Extrinsic: e3 (e2 e1). The inner product first, as p = e_A e_B.
    a_col, b_col = (0, 1) if intrinsic else (1, 0)
    a, b, k = axes[a_col], axes[b_col], axes[2]
    ca, sa, cb, sb, ck, sk = c[a_col], s[a_col], c[b_col], s[b_col], c[2], s[2]
    pw = ca * cb
    p = [pw, pw, pw]  # the vector part, by axis (every entry is set below)
    p[a] = sa * cb
    p[b] = ca * sb
    cross = p[3 - a - b] = sa * sb
    if _levi_civita(a, b) < 0:
        np.negative(cross, out=cross)
    out = np.empty((*c.shape[1:], 4))
    first, second = np.empty(c.shape[1:]), np.empty(c.shape[1:])  # scratch: no fresh array per term

    def put(column: int, x: Array, y: Array, u: Array, v: Array, sign: float) -> None:
        np.multiply(x, y, out=first)
        np.multiply(u, v, out=second)
        (np.add if sign > 0 else np.subtract)(first, second, out=out[..., column])

    # p e_k (intrinsic) or e_k p (extrinsic): the same products, so the same sums, but for the cross terms.
    put(0, pw, ck, p[k], sk, -1.0)
    put(1 + k, pw, sk, p[k], ck, 1.0)
    for axis in range(3):
        if axis != k:
            other = 3 - axis - k
            # e_other x e_k (or e_k x e_other) lies along `axis`, with this sign.
            put(1 + axis, p[axis], ck, p[other], sk, _levi_civita(other, k) if intrinsic else _levi_civita(k, other))
    # The full product adds +0 terms, which turn a -0 (from a channel of -0.0) into +0: so does this.
    out += 0.0
    return out


def from_euler(angles: ArrayLike, seq: str, degrees: bool = False) -> Array:
    """Unit quaternions (w, x, y, z) from Euler angles.

    Parameters
    ----------
    angles : array_like, shape (..., 3)
        The three angles, in the order of `seq`.
    seq : str
        One of :data:`SEQUENCES`, e.g. ``"XYZ"`` (intrinsic) or ``"zxz"`` (extrinsic).
    degrees : bool
        Angles in degrees rather than radians.

    Returns
    -------
    ndarray, shape (..., 4)
        Same as ``scipy.spatial.transform.Rotation.from_euler(seq, angles)``,
        in scalar-first order.
    """
    _check_sequence(seq)
    angles = _as_angles(angles, degrees)
    # The half angles, one contiguous row per angle; cos and sin once for all three.
    single = angles.ndim == 1  # one triple: computed as a batch of one (the kernels write into arrays)
    half = np.multiply(np.moveaxis(angles[None] if single else angles, -1, 0), 0.5, order="C")
    sines = np.sin(half)
    out = _compose(np.cos(half, out=half), sines, seq)
    return out[0] if single else out


def _wrap(angles: Array) -> Array:
    return (angles + np.pi) % (2 * np.pi) - np.pi


def to_euler(q: ArrayLike, seq: str, degrees: bool = False, warn: bool = True) -> Array:
    """Euler angles of rotations, the inverse of :func:`from_euler`.

    Uses the direct method of Bernardes & Viollet (2022), which handles all
    12 sequences with one formula and computes the middle angle with atan2.
    The first and third angles are in ``[-pi, pi)``; the middle one is in
    ``[-pi/2, pi/2]`` for Tait–Bryan sequences and ``[0, pi]`` for proper ones.

    At gimbal lock the rotation fixes only the sum or the difference of the
    first and third angles. As in scipy, the third angle is then set to zero
    and the first carries the whole turn, so the angles still reproduce the
    rotation; a :class:`GimbalLockWarning` is issued unless `warn` is False.

    Parameters
    ----------
    q : array_like, shape (..., 4)
    seq : str
    degrees : bool
    warn : bool

    Returns
    -------
    ndarray, shape (..., 3)
    """
    _check_sequence(seq)
    q = quat.normalize(q)
    extrinsic = seq.islower()
    i, j, k = (_AXES.index(a) for a in (seq.lower() if extrinsic else seq.lower()[::-1]))
    symmetric = i == k
    if symmetric:
        k = 3 - i - j
    sign = (i - j) * (j - k) * (k - i) // 2  # parity of the axis permutation: +1 or -1
    w, vi, vj, vk = q[..., 0], q[..., 1 + i], q[..., 1 + j], q[..., 1 + k] * sign
    if symmetric:
        a, b, c, d = w, vi, vj, vk
    else:
        # Rotating the frame by 45 degrees turns a Tait–Bryan sequence into a proper one.
        a, b, c, d = w - vj, vi + vk, vj + w, vk - vi
    middle = 2.0 * np.arctan2(np.hypot(c, d), np.hypot(a, b))
    half_sum = np.arctan2(b, a)
    half_diff = np.arctan2(d, c)
    lock_zero = np.abs(middle) <= GIMBAL_TOLERANCE
    lock_pi = np.abs(middle - np.pi) <= GIMBAL_TOLERANCE
    locked = lock_zero | lock_pi
    if warn and np.any(locked):
        warnings.warn(
            f"Gimbal lock in {int(np.count_nonzero(locked))} rotation(s) for sequence {seq!r}: "
            "the first and third axes align, so the third angle was set to zero.",
            GimbalLockWarning, stacklevel=2,
        )
    first = half_sum - half_diff
    third = half_sum + half_diff
    if extrinsic:
        first = np.where(locked, np.where(lock_zero, 2 * half_sum, -2 * half_diff), first)
        third = np.where(locked, 0.0, third)
    else:
        first = np.where(locked, 0.0, first)
        third = np.where(locked, np.where(lock_zero, 2 * half_sum, 2 * half_diff), third)
    if not symmetric:
        third = third * sign
        middle = middle - np.pi / 2
    angles = np.stack([first, middle, third], axis=-1)
    angles = _wrap(angles) if symmetric else np.concatenate(
        [_wrap(angles[..., :1]), angles[..., 1:2], _wrap(angles[..., 2:])], axis=-1)
    if not extrinsic:
        angles = angles[..., ::-1]
    return np.rad2deg(angles) if degrees else angles


def _equivalent(angles: Array, seq: str) -> Array:
    """The other triple for the same rotation: (a+pi, pi-b, c+pi) or, proper, (a+pi, -b, c+pi)."""
    proper = seq[0].lower() == seq[2].lower()
    middle = -angles[..., 1] if proper else np.pi - angles[..., 1]
    return np.stack([angles[..., 0] + np.pi, middle, angles[..., 2] + np.pi], axis=-1)


def unwrap(angles: ArrayLike, seq: str, degrees: bool = False) -> Array:
    """Make a sequence of Euler triples continuous, for writing curves back.

    Every triple has an equivalent one (see below) and every angle may move by
    whole turns, all without changing the rotation. Along axis 0 this picks,
    for each triple, the equivalent whose angles are nearest to the previous
    triple's, then removes ±360° jumps, so a DCC curve built from the result
    has no spurious spins.

    The equivalent triple is ``(a + 180°, 180° - b, c + 180°)`` for Tait–Bryan
    sequences and ``(a + 180°, -b, c + 180°)`` for proper Euler sequences.

    Parameters
    ----------
    angles : array_like, shape (N, 3)
    seq : str
    degrees : bool

    Returns
    -------
    ndarray, shape (N, 3), the same rotations as `angles`.
    """
    _check_sequence(seq)
    rad = _as_angles(angles, degrees)
    if rad.ndim != 2:
        raise InvalidDataError(f"Expected `angles` to have shape (N, 3), got {rad.shape}.")
    if rad.shape[0] < 2:
        return np.array(angles, dtype=np.float64)
    candidates = np.stack([rad, _equivalent(rad, seq)])  # (2, N, 3)
    # cost[p, c, k]: squared wrapped distance from candidate p at key k-1 to candidate c at key k.
    steps = candidates[None, :, 1:, :] - candidates[:, None, :-1, :]
    cost = np.sum(_wrap(steps) ** 2, axis=-1)
    best_after = np.argmin(cost, axis=1)  # (2, N-1): the best choice given the previous one
    # Each key maps the previous choice to the next: identity, swap, or constant. Compose them
    # by scan: the choice is the last constant's value, toggled once per swap since.
    after0, after1 = best_after[0], best_after[1]
    constant = after0 == after1
    swap = (after0 == 1) & (after1 == 0)
    index = np.arange(1, rad.shape[0])
    last_constant = np.maximum.accumulate(np.where(constant, index, 0))
    value_at = np.concatenate([[0], np.where(constant, after0, 0)])
    parity = np.concatenate([[0], np.cumsum(swap)])
    choice = np.concatenate([[0], (value_at[last_constant] + parity[index] - parity[last_constant]) % 2])
    chosen = candidates[choice, np.arange(rad.shape[0])]
    chosen[0] = rad[0]
    out = np.unwrap(chosen, axis=0)
    _settle_gimbal_locks(out, seq)
    return np.rad2deg(out) if degrees else out


def _settle_gimbal_locks(angles: Array, seq: str) -> None:
    """At gimbal lock only a combination of the outer angles is defined; pick the nearest.

    There, ``(a + t, b, c + s t)`` is the same rotation for every ``t`` (with
    ``s = ±1`` set by the sequence and the lock), and :func:`to_euler` returned
    ``t`` such that ``c = 0``. Choosing ``t`` closest, in least squares, to the
    previous triple keeps the curve continuous through the lock. Locked
    samples are rare, so this loops over them only.
    """
    proper = seq[0].lower() == seq[2].lower()
    middle = angles[:, 1]
    locked = np.flatnonzero(
        (np.abs(np.sin(middle)) if proper else np.abs(np.cos(middle))) <= GIMBAL_TOLERANCE
    )
    locked = locked[locked > 0]
    if locked.size == 0:
        return

    def locked_rotation(first: float, third: float) -> Array:
        n = locked.size
        return from_euler(np.column_stack([np.full(n, first), middle[locked], np.full(n, third)]), seq)

    same_with_plus = quat.angle(locked_rotation(0.5, 0.5), locked_rotation(0.0, 0.0)) < 1e-9
    signs = np.where(same_with_plus, 1.0, -1.0)
    for index, sign in zip(locked, signs, strict=True):
        previous = angles[index - 1]
        da = _wrap(previous[0] - angles[index, 0])
        dc = _wrap(previous[2] - angles[index, 2])
        t = 0.5 * (da + sign * dc)
        angles[index, 0] += t
        angles[index, 2] += sign * t
    angles[:] = np.unwrap(angles, axis=0)


def lecture_matrix(alpha: ArrayLike, beta: ArrayLike, gamma: ArrayLike) -> Array:
    """The lecture's Euler matrix, exactly as printed, shape (..., 3, 3).

    The lecture (``rotations-and-quaternions.txt``, "Eulerovy úhly - maticový
    zápis") writes ``R(α, β, γ)`` as the product of three *frame* (passive)
    rotations, the sine positive above the diagonal for z and x and, as
    printed, ``-sin β`` above it for y::

        [ cos α  sin α  0]   [cos β  0  -sin β]   [1    0      0   ]
        [-sin α  cos α  0] · [  0    1    0   ] · [0  cos γ  sin γ ]
        [   0      0    1]   [sin β  0   cos β]   [0 -sin γ  cos γ ]

    Each factor is the transpose (inverse) of the usual active rotation, so the
    product is ``(R_x(γ) R_y(β) R_z(α))ᵀ`` in active matrices. It expresses a
    vector's coordinates in the frame turned by yaw α, pitch β and roll γ.
    As an active rotation on column vectors it equals::

        to_matrix(from_euler([-γ, -β, -α], "xyz"))   # extrinsic x, y, z: x by -γ first
        == to_matrix(from_euler([-α, -β, -γ], "ZYX"))  # intrinsic Z, Y', X''
        == Rotation.from_euler("zyx", [α, β, γ]).inv().as_matrix()   # scipy

    At ``β = ±90°`` it depends only on ``α ± γ``: gimbal lock.
    """
    alpha, beta, gamma = (np.asarray(v, dtype=np.float64) for v in (alpha, beta, gamma))
    ca, sa = np.cos(alpha), np.sin(alpha)
    cb, sb = np.cos(beta), np.sin(beta)
    cg, sg = np.cos(gamma), np.sin(gamma)
    # The printed product multiplied out: row r, column c of Rz'(α) Ry'(β) Rx'(γ).
    rows = [
        [ca * cb, ca * sb * sg + sa * cg, -ca * sb * cg + sa * sg],
        [-sa * cb, -sa * sb * sg + ca * cg, sa * sb * cg + ca * sg],
        [sb, -cb * sg, cb * cg],
    ]
    return np.stack([np.stack(np.broadcast_arrays(*r), axis=-1) for r in rows], axis=-2)


def parse_rotation_format(text: str) -> tuple[str, bool]:
    """Parse ``euler:ORDER`` or ``euler:ORDER:degrees|radians`` into (sequence, degrees).

    Degrees are the default, as in DCC curves.
    """
    parts = text.split(":")
    if len(parts) not in (2, 3) or parts[0] != "euler" or not is_valid_sequence(parts[1]):
        raise OptionError(
            f"Expected `rotation_format` to be 'quat' or 'euler:ORDER[:degrees|radians]' with ORDER such as XYZ "
            f"or xyz, got {text!r}.",
            "rotation_format",
        )
    unit = parts[2] if len(parts) == 3 else "degrees"
    if unit not in ("degrees", "radians"):
        raise OptionError(
            f"Expected the unit in `rotation_format` to be 'degrees' or 'radians', got {unit!r}.", "rotation_format"
        )
    return parts[1], unit == "degrees"
