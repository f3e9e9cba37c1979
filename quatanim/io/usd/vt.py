"""Vt arrays to and from numpy, in the attribute's own precision.

Quaternions cross this boundary in Vt's order (x, y, z, w); callers reorder
to quatanim's (w, x, y, z).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from itertools import repeat

import numpy as np

from ...errors import UnsupportedFormatError

__all__ = ["VECTOR3_TYPES", "author_samples", "deferred_samples", "deferring_samples", "numpy_dtype", "set_samples",
           "to_numpy", "vt_array", "vt_type", "xyzw"]

_VT_TYPES = {
    "quatf": ("QuatfArray", np.float32), "quatd": ("QuatdArray", np.float64), "quath": ("QuathArray", np.float16),
    "float3": ("Vec3fArray", np.float32), "double3": ("Vec3dArray", np.float64), "half3": ("Vec3hArray", np.float16),
    "vector3f": ("Vec3fArray", np.float32), "vector3d": ("Vec3dArray", np.float64),
    "vector3h": ("Vec3hArray", np.float16),
    "point3f": ("Vec3fArray", np.float32), "point3d": ("Vec3dArray", np.float64), "point3h": ("Vec3hArray", np.float16),
    "float": ("FloatArray", np.float32), "double": ("DoubleArray", np.float64), "half": ("HalfArray", np.float16),
    "matrix4d": ("Matrix4dArray", np.float64),
}

#: The value types of a 3-vector, in every precision.
VECTOR3_TYPES = frozenset(name for name, (vt, _) in _VT_TYPES.items() if vt.startswith("Vec3"))


def numpy_dtype(type_name: str) -> np.dtype:
    """The numpy dtype USD stores an attribute type (array or not) in, without importing pxr."""
    base = type_name.removesuffix("[]")
    if base not in _VT_TYPES:
        raise UnsupportedFormatError(f"cannot handle USD values of type {type_name}")
    return np.dtype(_VT_TYPES[base][1])


def vt_type(type_name: str):
    """The Vt array class and numpy dtype of an attribute type (array or not)."""
    from pxr import Vt

    base = type_name.removesuffix("[]")
    if base not in _VT_TYPES:
        raise UnsupportedFormatError(f"cannot handle USD values of type {type_name}")
    name, dtype = _VT_TYPES[base]
    return getattr(Vt, name), dtype


def vt_array(type_name: str, values: np.ndarray):
    """A Vt array of the attribute's own precision, from float64 `values` of shape (N, ...)."""
    array_type, dtype = vt_type(type_name)
    return array_type.FromNumpy(np.ascontiguousarray(values, dtype=dtype))


def to_numpy(values: list, type_name: str) -> np.ndarray:
    """float64 array of the Gf values read from an attribute of `type_name` (quaternions x, y, z, w)."""
    array_type, _ = vt_type(type_name)
    return np.asarray(array_type(values), dtype=np.float64)


def xyzw(rotations: np.ndarray) -> np.ndarray:
    """(w, x, y, z) -> Vt's (x, y, z, w), shape (..., 4)."""
    return rotations[..., [1, 2, 3, 0]]


def set_samples(layer, attr_path, times: np.ndarray, values) -> None:
    """Author `values` (a Vt array or a list, one element per time) at `times`.

    ``map`` drives ``layer.SetTimeSample`` from C. Of every authoring path
    USD's Python bindings offer, it is the fastest that starts from arrays
    (benchmarks/usd_end_to_end.py, 1.6M samples): a Python loop over the same
    calls costs 1.1x as much, prebuilt Gf values 1.1x, ``Usd.Attribute.Set``
    2.2x; parsing the same samples as usda text alone costs 0.9x, before the
    text is generated and the samples copied into the output layer. There is
    no bulk setter: ``SetInfo("timeSamples", dict)`` is refused ("Invalid
    type for key"), as no Python value converts to a time-sample map. Bulk
    copies (``Sdf.CopySpec``, ``UsdUtils.StitchLayers``) need a layer that
    already holds the samples.
    """
    if len(values) != len(times):
        raise ValueError(f"Expected one value per time ({len(times)}), got {len(values)}.")
    deque(map(layer.SetTimeSample, repeat(attr_path, len(times)), times.tolist(), values), maxlen=0)


#: While a crate file is being made: the samples :func:`author_samples` leaves for the crate patcher.
_DEFERRED: ContextVar[list | None] = ContextVar("quatanim_usd_deferred_samples", default=None)


@contextmanager
def deferring_samples(enabled: bool = True) -> Iterator[list]:
    """Within the block, :func:`author_samples` collects samples into the yielded list instead of authoring them.

    The writer of a crate output (.usdc, .usd, the usdc of a .usdz) exports
    the layer without them and has :func:`.crate.patch` write them into the
    file (see :func:`.writing.write`); a context variable rather than a
    parameter, so that every authoring function between the writer and
    :func:`author_samples` (xform ops, UsdSkel) stays as it is. With
    `enabled` False the block authors as usual and the list stays empty.
    """
    deferred: list = []
    token = _DEFERRED.set(deferred if enabled else None)
    try:
        yield deferred
    finally:
        _DEFERRED.reset(token)


def deferred_samples() -> list:
    """The samples :func:`author_samples` has left for the crate patcher in the current block (none outside)."""
    return list(_DEFERRED.get() or ())


def author_samples(layer, attr_path, times: np.ndarray, type_name: str, values: np.ndarray) -> None:
    """Author `values` at `times` on the attribute, or leave them for the crate patcher.

    Parameters
    ----------
    layer : Sdf.Layer
    attr_path : Sdf.Path
        The attribute, its spec present and its time samples cleared.
    times : numpy.ndarray, shape (N,)
    type_name : str
        The attribute's value type (``quatf``, ``float3[]``...).
    values : numpy.ndarray, shape (N, ...) or (N, M, ...) for an array type
        float64 in Vt's layout (quaternions x, y, z, w), rounded to the type
        when stored.
    """
    from .crate import TYPES, Samples

    deferred = _DEFERRED.get()
    if deferred is not None and type_name in TYPES:
        # Copies: the caller's arrays may be views of buffers it reuses or of read-only track arrays.
        deferred.append(Samples(str(attr_path), type_name, np.array(times, dtype=np.float64),
                                np.array(values, dtype=numpy_dtype(type_name))))
        return
    if type_name.endswith("[]"):
        set_samples(layer, attr_path, times, [vt_array(type_name, frame) for frame in values])
    else:
        set_samples(layer, attr_path, times, vt_array(type_name, values))
