"""Hamilton quaternion algebra on numpy arrays.

Conventions
-----------
* A quaternion ``q = s + x i + y j + z k = (s, v)`` is a float64 array whose last
  axis has length 4 and holds ``(w, x, y, z)``: the scalar part comes first.
* Products are Hamilton's: ``i j = k``, ``j k = i``, ``k i = j``,
  ``i^2 = j^2 = k^2 = i j k = -1``.
* Rotations are active and act on column vectors: ``v' = q v q^-1 = M v``.
  In ``multiply(p, q)`` the rotation ``q`` is applied first.
* Every function broadcasts over leading axes and never writes to its inputs.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import InvalidDataError

__all__ = [
    "MATRIX_TOLERANCE",
    "MIN_NORM",
    "angle",
    "as_quat",
    "conjugate",
    "exp",
    "from_axis_angle",
    "from_matrix",
    "identity",
    "inverse",
    "log",
    "make_continuous",
    "make_continuous_in_place",
    "multiply",
    "norm",
    "normalize",
    "power",
    "rotate",
    "rotation_between",
    "rotations_between",
    "slerp",
    "to_axis_angle",
    "to_complex_matrix",
    "to_matrix",
    "to_real_matrix",
]

Array = NDArray[np.float64]

#: Below this norm, ``|q|**2`` underflows and ``q / |q|`` is no longer a reliable
#: rotation, so such quaternions are refused rather than normalized.
MIN_NORM = float(np.sqrt(np.finfo(np.float64).tiny))


def as_quat(q: ArrayLike, name: str = "q") -> Array:
    """Return `q` as a float64 array of shape (..., 4), refusing anything else."""
    arr = np.asarray(q, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 4:
        raise InvalidDataError(f"Expected `{name}` to have shape (..., 4), got {arr.shape}.")
    return arr


def _as_vectors(v: ArrayLike, name: str) -> Array:
    arr = np.asarray(v, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise InvalidDataError(f"Expected `{name}` to have shape (..., 3), got {arr.shape}.")
    return arr


def _pack(w, x, y, z) -> Array:
    return np.stack(np.broadcast_arrays(w, x, y, z), axis=-1)


def identity(shape: tuple[int, ...] = ()) -> Array:
    """Identity rotations ``(1, 0, 0, 0)`` of the given batch shape."""
    out = np.zeros((*tuple(shape), 4))
    out[..., 0] = 1.0
    return out


def multiply(p: ArrayLike, q: ArrayLike) -> Array:
    """Hamilton product ``p q``.

    ``(s1, v1)(s2, v2) = (s1 s2 - v1.v2, s1 v2 + s2 v1 + v1 x v2)``. As rotations,
    ``p q`` applies ``q`` first, then ``p``.

    Parameters
    ----------
    p, q : array_like, shape (..., 4)
        Quaternions (w, x, y, z); batch shapes broadcast.

    Returns
    -------
    ndarray, shape (..., 4)
    """
    p = as_quat(p, "p")
    q = as_quat(q, "q")
    w1, x1, y1, z1 = np.moveaxis(p, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(q, -1, 0)
    return _pack(
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    )


def conjugate(q: ArrayLike) -> Array:
    """Conjugate ``q̄ = (s, -v)``, shape (..., 4)."""
    q = as_quat(q)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def norm(q: ArrayLike) -> NDArray[np.float64]:
    """Norm ``|q| = sqrt(q q̄)``, shape (...). Computed without overflow or underflow."""
    return np.linalg.norm(as_quat(q), axis=-1)


def scaled_unit(q: Array) -> tuple[Array, NDArray[np.float64]]:
    """``(q / |q|, |q|)`` without overflow or underflow in ``|q|^2``.

    Dividing by the largest component first keeps every square in range, so
    huge quaternions normalize exactly instead of overflowing to a zero result.
    Zero or non-finite quaternions give NaN.
    """
    # Component by component rather than np.max / np.linalg.norm over the last axis: the same values bit
    # for bit (max is exact; norm sums the squares in this order), several times faster on (N, 4) arrays.
    a = np.abs(q)
    scale = np.maximum(np.maximum(a[..., 0], a[..., 1]), np.maximum(a[..., 2], a[..., 3]))[..., None]
    with np.errstate(divide="ignore", invalid="ignore"):
        scaled = np.divide(q, scale, out=a)  # in place where possible: fresh large arrays cost page faults
        squares = scaled * scaled
        total = squares[..., 0] + squares[..., 1]
        total += squares[..., 2]
        total += squares[..., 3]
        length = np.sqrt(total)[..., None]
        norms = np.where(scale == 0, 0.0, scale * length)[..., 0]
        return np.divide(scaled, length, out=scaled), norms


def check_norms(norms: NDArray[np.float64], name: str = "q") -> None:
    """Refuse quaternions whose norm is not finite or below :data:`MIN_NORM`."""
    bad = ~(norms >= MIN_NORM) | ~np.isfinite(norms)
    if np.any(bad):
        where = np.argwhere(bad)[0] if np.ndim(norms) else np.array([], dtype=int)
        at = f" at index {tuple(int(i) for i in where)}" if where.size else ""
        value = float(norms[tuple(where)]) if where.size else float(norms)
        raise InvalidDataError(
            f"Expected `{name}` to have finite nonzero norm, got {value:.3g}{at}: "
            f"a quaternion needs a norm of at least {MIN_NORM:.3g} to be normalized."
        )


def _checked_norm(q: Array, name: str) -> NDArray[np.float64]:
    _, norms = scaled_unit(q)
    check_norms(norms, name)
    return norms


def normalize(q: ArrayLike) -> Array:
    """Unit quaternion ``q / |q|``, shape (..., 4).

    Exact for any finite magnitude (see :func:`scaled_unit`).

    Raises
    ------
    ValueError
        If any quaternion is not finite, or its norm is zero or below
        :data:`MIN_NORM` (such a key is almost surely corrupt data, and its
        direction carries few significant bits).
    """
    q = as_quat(q)
    unit, norms = scaled_unit(q)
    check_norms(norms, "q")
    return unit


def inverse(q: ArrayLike) -> Array:
    """Inverse ``q^-1 = q̄ / |q|^2``, shape (..., 4). Raises ValueError on zero norm."""
    q = as_quat(q)
    unit, n = scaled_unit(q)
    check_norms(n, "q")
    # q̄/|q|^2 = conj(q/|q|)/|q|: no square of |q| to overflow or underflow.
    return conjugate(unit) / n[..., None]


def _split_vector(q: Array) -> tuple[Array, Array, Array]:
    s = q[..., 0]
    v = q[..., 1:]
    return s, v, np.linalg.norm(v, axis=-1)


def exp(q: ArrayLike) -> Array:
    """Quaternion exponential ``e^s (cos|v|, v/|v| sin|v|)``, shape (..., 4)."""
    q = as_quat(q)
    s, v, vn = _split_vector(q)
    # sin|v|/|v|, with its series near 0. (np.sinc(|v|/pi) would round |v| through pi and
    # lose the angle for large |v|, giving non-unit results.)
    small = vn < 1e-4
    with np.errstate(invalid="ignore", divide="ignore"):
        sinc = np.where(small, 1.0 - vn * vn / 6.0, np.sin(vn) / np.where(small, 1.0, vn))
    scale = np.exp(s)
    return np.concatenate(
        [(scale * np.cos(vn))[..., None], (scale * sinc)[..., None] * v], axis=-1
    )


def log(q: ArrayLike) -> Array:
    """Quaternion logarithm ``(ln|q|, v/|v| atan2(|v|, s))``, shape (..., 4).

    For a unit quaternion ``(cos a, n sin a)`` with ``0 <= a <= pi`` this is
    ``(0, a n)``. For a negative real quaternion the axis is undefined; the
    x axis is used, so ``log(-1) = (0, pi, 0, 0)``.

    Raises
    ------
    ValueError
        If any norm is zero (the logarithm of 0 is undefined).
    """
    q = as_quat(q)
    n = _checked_norm(q, "q")
    s, v, vn = _split_vector(q)
    half_angle = np.arctan2(vn, s)
    with np.errstate(divide="ignore", invalid="ignore"):
        # atan2(|v|, s)/|v| -> 1/s as |v| -> 0 (s > 0 there, or the axis is undefined).
        factor = np.where(vn > 0, half_angle / np.where(vn > 0, vn, 1.0), 1.0 / s)
    vec = factor[..., None] * v
    negative_real = (vn == 0) & (s < 0)
    if np.any(negative_real):
        vec = np.where(negative_real[..., None], np.array([np.pi, 0.0, 0.0]), vec)
    return np.concatenate([np.log(n)[..., None], vec], axis=-1)


def power(q: ArrayLike, t: ArrayLike) -> Array:
    """Power ``q^t = exp(t log q)``, shape broadcast of (..., 4) and (...).

    For a unit quaternion this is the rotation about the same axis by ``t``
    times the angle (taking the angle of ``q`` itself, not of ``-q``).
    """
    t = np.asarray(t, dtype=np.float64)
    return exp(t[..., None] * log(q))


def from_axis_angle(axis: ArrayLike, angle: ArrayLike) -> Array:
    """Unit quaternion ``(cos(angle/2), n sin(angle/2))`` rotating by `angle` about `axis`.

    Parameters
    ----------
    axis : array_like, shape (..., 3)
        Rotation axes; normalized here. A zero axis is an error.
    angle : array_like, shape (...)
        Angles in radians, right-handed about the axis.

    Returns
    -------
    ndarray, shape (..., 4)
    """
    axis = _as_vectors(axis, "axis")
    angle = np.asarray(angle, dtype=np.float64)
    n = np.linalg.norm(axis, axis=-1)
    if np.any(~(n > 0)) or not np.all(np.isfinite(n)):
        raise InvalidDataError("Expected `axis` to be finite and nonzero.")
    half = 0.5 * angle
    unit = axis / n[..., None]
    batch = np.broadcast_shapes(axis.shape[:-1], angle.shape)
    scalar = np.broadcast_to(np.cos(half), batch)[..., None]
    vector = np.broadcast_to(np.sin(half)[..., None] * unit, (*batch, 3))
    return np.concatenate([scalar, vector], axis=-1)


def to_axis_angle(q: ArrayLike) -> tuple[Array, Array]:
    """Axis and angle of the rotation `q`.

    Returns
    -------
    axis : ndarray, shape (..., 3)
        Unit axes; ``(1, 0, 0)`` for the identity, where any axis would do.
    angle : ndarray, shape (...)
        Angles in ``[0, pi]`` (the sign of `q` is chosen so that the angle is
        the smaller one), computed with atan2 so that tiny angles keep full
        relative precision.
    """
    q = normalize(q)
    s, v, vn = _split_vector(q)
    sign = np.where(s < 0, -1.0, 1.0)
    angle = 2.0 * np.arctan2(vn, np.abs(s))
    with np.errstate(invalid="ignore", divide="ignore"):
        axis = np.where(
            (vn > 0)[..., None], sign[..., None] * v / np.where(vn > 0, vn, 1.0)[..., None],
            np.array([1.0, 0.0, 0.0]),
        )
    return axis, angle


def rotate(q: ArrayLike, v: ArrayLike) -> Array:
    """Rotate vectors: ``q v q^-1``, shape broadcast of (..., 3).

    Correct for non-unit `q` as well: the result depends only on the direction
    of `q` (the lecture's ``p r p^-1``).
    """
    q = normalize(q)
    v = _as_vectors(v, "v")
    w = q[..., :1]
    u = q[..., 1:]
    # q v q̄ for unit q, expanded: v + 2w (u x v) + 2 u x (u x v).
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def to_matrix(q: ArrayLike) -> Array:
    """Rotation matrix ``M`` with ``q v q^-1 = M v``, shape (..., 3, 3).

    Non-unit `q` give the matrix of ``q / |q|``.
    """
    w, x, y, z = np.moveaxis(normalize(q), -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    rows = [
        [1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)],
        [2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)],
        [2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


#: How far ``M Mᵀ`` may be from the identity (largest entry) for :func:`from_matrix` to take
#: `M` as a rotation: float32 matrices and rounding pass, any real scale or shear does not.
MATRIX_TOLERANCE = 1e-4


def _check_rotation_matrices(m: Array) -> None:
    gram = np.einsum("...ij,...kj->...ik", m, m) - np.eye(3)
    deviation = np.abs(gram).max(axis=(-2, -1))
    det = np.linalg.det(m)
    bad = ~(deviation <= MATRIX_TOLERANCE) | ~(det > 0)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        where = f"matrix {index[0] if len(index) == 1 else index} " if index else "a matrix "
        raise InvalidDataError(
            f"Expected a rotation matrix (orthonormal, det +1) in `m`, got {where}with M Mᵀ off the identity "
            f"by {float(deviation[index]):.3g} (tolerance {MATRIX_TOLERANCE:g}) and det {float(det[index]):.3g}."
        )


def from_matrix(m: ArrayLike) -> Array:
    """Unit quaternion of a rotation matrix, shape (..., 4), with ``w >= 0``.

    Uses Shepperd's method: of ``w, x, y, z`` it recovers the one of largest
    magnitude first, so it is accurate for every rotation, half turns included.
    A slightly non-orthogonal matrix (``M Mᵀ`` within :data:`MATRIX_TOLERANCE`
    of the identity, as float32 data gives) yields the nearest unit
    quaternion's direction; the result is always normalized.

    Parameters
    ----------
    m : array_like, shape (..., 3, 3)

    Raises
    ------
    InvalidDataError
        If `m` is not finite, or is not a rotation: ``M Mᵀ`` further than
        :data:`MATRIX_TOLERANCE` from the identity (scale, shear, zeros) or
        ``det M <= 0`` (a reflection such as ``-I``).
    """
    m = np.asarray(m, dtype=np.float64)
    if m.ndim < 2 or m.shape[-2:] != (3, 3):
        raise InvalidDataError(f"Expected `m` to have shape (..., 3, 3), got {m.shape}.")
    if not np.all(np.isfinite(m)):
        raise InvalidDataError("Expected `m` to be finite.")
    _check_rotation_matrices(m)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    # Four candidate (unnormalized) quaternions, each accurate when its pivot is large.
    d21, d02, d10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    s01, s02, s12 = m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1]
    candidates = np.stack(
        [
            _pack(1 + trace, d21, d02, d10),
            _pack(d21, 1 + m00 - m11 - m22, s01, s02),
            _pack(d02, s01, 1 - m00 + m11 - m22, s12),
            _pack(d10, s02, s12, 1 - m00 - m11 + m22),
        ],
        axis=-2,
    )
    pivot = np.argmax(np.stack([trace, m00, m11, m22], axis=-1), axis=-1)
    q = np.take_along_axis(candidates, pivot[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def angle(p: ArrayLike, q: ArrayLike) -> Array:
    """Rotation angle of ``p^-1 q`` in ``[0, pi]``, shape (...).

    Indifferent to the sign of either argument and to their norms. Computed as
    ``2 atan2(|vec(p̄ q)|, |scalar(p̄ q)|)``, which keeps full relative precision
    for tiny angles (where ``arccos`` of a dot product loses half the digits).
    """
    # Normalizing first keeps tiny or huge inputs from under- or overflowing in the product.
    r = multiply(conjugate(normalize(p)), normalize(q))
    return 2.0 * np.arctan2(np.linalg.norm(r[..., 1:], axis=-1), np.abs(r[..., 0]))


def slerp_coefficients(half_angle: Array, u: Array) -> tuple[Array, Array]:
    """Weights ``sin((1-u)θ)/sin θ`` and ``sin(uθ)/sin θ`` of SLERP.

    `half_angle` is θ, the angle between the two quaternions as 4-vectors
    (half the rotation angle), in ``[0, pi/2]`` after hemisphere correction.
    Where θ is 0 (equal keys) the limit ``(1 - u, u)`` is returned, so equal
    keys never give NaN. At ``u = 0`` and ``u = 1`` the weights are exactly
    ``(1, 0)`` and ``(0, 1)``, so keys are reproduced bit for bit.
    """
    # For θ below ~1e-154 sin θ = θ exactly and the ratio is (1-u, u) to the last bit;
    # flooring θ there removes the 0/0 without a per-sample branch.
    theta = np.maximum(half_angle, 1e-200)
    sin_theta = np.sin(theta)
    return np.sin((1.0 - u) * theta) / sin_theta, np.sin(u * theta) / sin_theta


def half_angle_between(p: Array, q: Array) -> Array:
    """Angle between unit 4-vectors, ``2 atan2(|p - q|, |p + q|)``: exact near 0 and pi."""
    return 2.0 * np.arctan2(np.linalg.norm(p - q, axis=-1), np.linalg.norm(p + q, axis=-1))


def slerp(p: ArrayLike, q: ArrayLike, u: ArrayLike) -> Array:
    """Spherical linear interpolation from `p` (``u = 0``) to `q` (``u = 1``).

    Pairwise and broadcasting. The inputs are normalized, and `q` is replaced by
    ``-q`` when ``p . q < 0`` (on a copy), so the path is the shortest rotation.
    The result moves at constant angular speed in `u`.

    Parameters
    ----------
    p, q : array_like, shape (..., 4)
    u : array_like, shape (...)
        Interpolation parameter; values outside [0, 1] extrapolate along the arc.

    Returns
    -------
    ndarray, shape (..., 4), unit norm.
    """
    p = normalize(p)
    q = normalize(q)
    u = np.asarray(u, dtype=np.float64)
    q = np.where((np.sum(p * q, axis=-1) < 0)[..., None], -q, q)
    a, b = slerp_coefficients(half_angle_between(p, q), u)
    return a[..., None] * p + b[..., None] * q


def make_continuous(q: ArrayLike) -> Array:
    """Hemisphere correction along axis 0.

    Returns a copy of `q` in which element ``k`` is negated whenever that makes
    its dot product with element ``k - 1`` (already corrected) non-negative.
    The rotations are unchanged (``q`` and ``-q`` are the same rotation) and
    the first element keeps its sign.

    Parameters
    ----------
    q : array_like, shape (N, ..., 4)
    """
    return make_continuous_in_place(as_quat(q).copy())


def make_continuous_in_place(q: Array) -> Array:
    """:func:`make_continuous` on a float64 array the caller owns; returns `q`.

    Costs one dot product per element when nothing needs flipping.
    """
    if q.ndim < 2 or q.shape[0] < 2:
        return q
    negative = np.einsum("...i,...i->...", q[1:], q[:-1]) < 0
    if negative.any():
        # Element k flips when an odd number of the steps up to it are negative.
        odd = np.cumsum(negative, axis=0, dtype=np.int64) % 2 == 1
        q[1:][odd] *= -1.0
    return q


def to_complex_matrix(q: ArrayLike) -> NDArray[np.complex128]:
    """The lecture's 2x2 complex form ``[[g, h], [-h̄, ḡ]]``, ``g = s + x i``, ``h = y + z i``.

    This map keeps the order of products: ``C(p q) = C(p) C(q)``, and
    ``det C(q) = |q|^2``. Shape (..., 2, 2).
    """
    s, x, y, z = np.moveaxis(as_quat(q), -1, 0)
    g = s + 1j * x
    h = y + 1j * z
    return np.stack(
        [np.stack([g, h], axis=-1), np.stack([-np.conj(h), np.conj(g)], axis=-1)], axis=-2
    )


def to_real_matrix(q: ArrayLike) -> Array:
    """The lecture's 4x4 real form, exactly as printed, shape (..., 4, 4).

    Rows ``[s, -x, z, -y]``, ``[x, s, y, z]``, ``[-z, -y, s, x]``, ``[y, -z, -x, s]``.
    This form reverses products: ``R(p q) = R(q) R(p)``.
    """
    s, x, y, z = np.moveaxis(as_quat(q), -1, 0)
    rows = [[s, -x, z, -y], [x, s, y, z], [-z, -y, s, x], [y, -z, -x, s]]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def rotation_between(a: ArrayLike, b: ArrayLike) -> Array:
    """Shortest-arc unit quaternion turning the direction of `a` into that of `b`.

    ``q = normalize((|a||b| + a.b, a x b))``: the half-way construction, which
    rotates about ``a x b`` by the angle between the vectors. For antiparallel
    vectors the axis ``a x b`` vanishes; any axis perpendicular to `a` then
    gives a half turn, and the one built from the coordinate axis least
    aligned with `a` is used.

    Parameters
    ----------
    a, b : array_like, shape (..., 3)
        Nonzero vectors; only their directions matter.

    Returns
    -------
    ndarray, shape (..., 4)
    """
    a = _as_vectors(a, "a")
    b = _as_vectors(b, "b")
    na = np.linalg.norm(a, axis=-1)
    nb = np.linalg.norm(b, axis=-1)
    if np.any(~(na > 0)) or np.any(~(nb > 0)):
        raise InvalidDataError("Expected `a` and `b` to be nonzero vectors.")
    a_unit = a / na[..., None]
    b_unit = b / nb[..., None]
    a_unit, b_unit = np.broadcast_arrays(a_unit, b_unit)
    w = 1.0 + np.sum(a_unit * b_unit, axis=-1)
    v = np.cross(a_unit, b_unit)
    q = np.concatenate([w[..., None], v], axis=-1)
    qn = np.linalg.norm(q, axis=-1)
    antiparallel = qn < 1e-7
    if np.any(antiparallel):
        helper = np.eye(3)[np.argmin(np.abs(a_unit), axis=-1)]
        perp = np.cross(a_unit, helper)
        perp /= np.linalg.norm(perp, axis=-1, keepdims=True)
        q = np.where(
            antiparallel[..., None], np.concatenate([np.zeros_like(w)[..., None], perp], axis=-1), q
        )
        qn = np.linalg.norm(q, axis=-1)
    return q / qn[..., None]


def rotations_between(a: ArrayLike, b: ArrayLike, angles: ArrayLike) -> Array:
    """The whole family of unit quaternions turning direction `a` into direction `b`.

    Any rotation taking ``â`` to ``b̂`` is the shortest arc ``q0`` followed or
    preceded by a spin that leaves an end fixed: ``q(φ) = r_b(φ) q0``, where
    ``r_b(φ)`` turns by φ about ``b̂``. Equivalently ``q0 r_a(φ)``. As φ runs over
    ``[0, 2 pi)`` this covers every such rotation exactly once (and ``[0, 4 pi)``
    covers every such unit quaternion once, because of the double cover).

    Example: for ``a = (1, 0, 0)`` and ``b = (0, 1, 0)``,
    ``q(φ) = (cos(φ/2) (1 + k) + sin(φ/2) (i + j)) / sqrt 2``: at φ = 0 the quarter
    turn about z, at φ = π the half turn about ``(1, 1, 0) / sqrt 2``.

    Parameters
    ----------
    a, b : array_like, shape (3,)
    angles : array_like, shape (M,)
        Spin angles φ in radians.

    Returns
    -------
    ndarray, shape (M, 4)
    """
    q0 = rotation_between(a, b)
    b = _as_vectors(b, "b")
    angles = np.asarray(angles, dtype=np.float64)
    spin = from_axis_angle(np.broadcast_to(b, (*angles.shape, 3)), angles)
    return multiply(spin, q0)
