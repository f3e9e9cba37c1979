"""How USD resolves a value between two time samples, in the attribute's own precision (no pxr needed).

``UsdAttribute::Get(time)`` interpolates linearly between the samples around
`time` (quaternions by ``GfSlerp``), and OpenUSD does that arithmetic in the
value's own scalar type: a ``GfQuath`` slerp rounds its angle, the angle's sine,
both weights and each weighted term to half precision, and a ``GfVec3h`` lerp
rounds each weighted term. :func:`resolve` models those roundings with numpy, so
that :func:`quatanim.reduction.reduce` can hold its bound on the values pxr hands
out, not only on their float64 idealization (tests/test_reduce_storage.py compares
the model with pxr itself).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ... import interpolate
from ...model import Track

__all__ = ["gf_lerp", "resolve"]

Array = NDArray[np.float64]

#: Below this ``1 - cos(theta)`` GfSlerp blends linearly (OpenUSD's threshold).
_LINEAR_BELOW = 1e-5


def _narrow(values: Array, dtype: np.dtype) -> Array:
    return np.asarray(values, dtype=dtype).astype(np.float64)


def gf_lerp(lower: Array, upper: Array, u: Array, dtype: np.dtype) -> Array:
    """GfLerp: ``(1 - u) a + u b`` of values (N,) or vectors (N, k) of `dtype`, rounded as OpenUSD rounds.

    A vector's weighted terms are each rounded before the sum, and the sum (GfVec3f times a double is a
    GfVec3f; GfVec3h rounds the weights to float too); a scalar's arithmetic promotes to double and is
    rounded once (tests/test_usd_rotate_ops.py
    compares both with pxr).
    """
    if np.ndim(lower) == 1:
        return _narrow((1 - u) * lower + u * upper, dtype)
    if dtype == np.float16:  # GfHalf *= double goes through float: weights, products and the sum in float
        single = np.dtype(np.float32)
        terms = [_narrow(_narrow(_narrow(w, single) * v, single), dtype) for w, v in ((1 - u, lower), (u, upper))]
        return _narrow(_narrow(terms[0] + terms[1], single), dtype)
    return _narrow(_narrow((1 - u) * lower, dtype) + _narrow(u * upper, dtype), dtype)


def _gf_slerp(q0: Array, q1: Array, u: Array, dtype: np.dtype) -> Array:
    """GfSlerp of (x, y, z, w) quaternions of `dtype`, its roundings modelled; (N, 4) -> (N, 4)."""
    # half and float accumulate their dot products in float (GfHalf arithmetic promotes to float).
    wide = np.dtype(np.float64) if dtype == np.float64 else np.dtype(np.float32)
    products = _narrow(q0 * q1, wide)
    imaginary = _narrow(_narrow(_narrow(products[:, 0] + products[:, 1], wide) + products[:, 2], wide), dtype)
    cos_theta = _narrow(imaginary + products[:, 3], wide)
    flip = cos_theta < 0
    cos_theta = np.abs(cos_theta)
    linear = ~(1.0 - cos_theta > _LINEAR_BELOW)
    with np.errstate(invalid="ignore", divide="ignore"):
        theta = _narrow(np.arccos(np.clip(cos_theta, -1.0, 1.0)), dtype)
        sin_theta = _narrow(np.sin(theta), dtype)
        scale0 = np.where(linear, _narrow(1 - u, dtype), _narrow(np.sin((1 - u) * theta) / sin_theta, dtype))
        scale1 = np.where(linear, _narrow(u, dtype), _narrow(np.sin(u * theta) / sin_theta, dtype))
    scale1 = np.where(flip, -scale1, scale1)
    return _narrow(_narrow(scale0[:, None] * q0, dtype) + _narrow(scale1[:, None] * q1, dtype), dtype)


def resolve(track: Track, times: Array) -> dict[str, Array]:
    """Values of a stored track (:func:`.writing.stored`) as pxr resolves them at `times`, per channel.

    Quaternions are slerped (GfSlerp); an Euler or single-axis op's angles are
    interpolated linearly (USD interpolates the op's values, not the rotation) and
    then read as the reader reads them; vectors by GfLerp.

    Parameters
    ----------
    track : Track
        Keys as the file holds them: ``source["usd_values"]`` (per channel, the stored
        values), ``["resolves"]`` (their numpy dtypes), ``["rotation_op"]``.
    times : ndarray, shape (M,)
        In the track's time codes; outside its keys the end keys hold.

    Returns
    -------
    dict of str to ndarray
        ``rotations`` (M, 4) w first and normalized, ``translations`` and ``scales`` (M, 3),
        for the channels the track has.
    """
    from .xformops import rotations_of

    dtypes = track.source["resolves"]
    lookup = interpolate.locate(np.asarray(track.times), times, "hold")
    u = lookup.u
    lower = lookup.segment
    upper = np.minimum(lower + 1, len(track) - 1)  # the last key's virtual segment has u = 0
    out = {}
    for name, stored in track.source["usd_values"].items():
        dtype = np.dtype(dtypes[name])
        weights = u if stored.ndim == 1 else u[:, None]
        if name != "rotations":
            out[name] = gf_lerp(stored[lower], stored[upper], weights, dtype)
        elif track.source.get("rotation_op") is not None:
            angles = gf_lerp(stored[lower], stored[upper], weights, dtype)
            out[name] = rotations_of(track.source["rotation_op"], angles)
        else:  # (x, y, z, w) with the file's signs: GfSlerp picks the shorter arc itself
            got = _gf_slerp(stored[lower], stored[upper], u, dtype)[:, [3, 0, 1, 2]]
            out[name] = got / np.linalg.norm(got, axis=1, keepdims=True)
    return out
