"""Vt arrays to and from numpy, in the attribute's own precision.

Quaternions cross this boundary in Vt's order (x, y, z, w); callers reorder
to quatanim's (w, x, y, z).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from itertools import repeat

import numpy as np

from ...errors import InvalidDataError, Location, UnsupportedFormatError

__all__ = ["VECTOR3_TYPES", "Origin", "author_samples", "deferred_samples", "deferring_samples", "numpy_dtype",
           "set_samples", "stored_values", "to_numpy", "vt_array", "vt_type", "xyzw"]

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
    """The samples :func:`author_samples` has left for the crate patcher in the current block (none outside).

    One per attribute: an attribute authored twice holds its last samples, as
    authoring through Sdf (which clears the samples first) leaves it.
    """
    # A dict keeps the first authoring's place and the last one's samples.
    return list({item.path: item for item in _DEFERRED.get() or ()}.values())


@dataclass(frozen=True)
class Origin:
    """Where an attribute's values come from, for the error that refuses one its type cannot hold.

    Parameters
    ----------
    display : str
        The output as the user named it.
    channel : str
        The tracks' channel (``rotations``, ``translations``, ``scales``).
    tracks : str or sequence of str or None
        The track, or for an array type the track of each element (None:
        an element no track wrote, e.g. a joint's rest pose).
    """

    display: str
    channel: str
    tracks: str | Sequence[str | None]

    def track(self, element: int) -> str | None:
        return self.tracks if isinstance(self.tracks, str) else self.tracks[element]


_TYPE_WORDS = {np.dtype(np.float16): "half", np.dtype(np.float32): "float"}


def stored_values(values: np.ndarray, type_name: str, attr_path, origin: Origin | None) -> np.ndarray:
    """`values` in the attribute's own precision; a finite value that would become infinite there is refused.

    Raises
    ------
    InvalidDataError
        Naming the output, the track, the key (the sample's index), the
        channel, the attribute and its type, before anything is written.
    """
    dtype = numpy_dtype(type_name)
    values = np.asarray(values)
    with np.errstate(over="ignore"):  # an overflow is reported below, as an error rather than numpy's warning
        cast = np.array(values, dtype=dtype)
    # Inputs are finite (the writer refuses others first); the narrow test on `cast` alone keeps it one pass.
    if dtype.itemsize == 8 or not np.isinf(cast).any() or not (wild := np.isinf(cast) & np.isfinite(values)).any():
        return cast
    flat = wild.reshape(len(values), -1)
    key = int(np.flatnonzero(flat.any(axis=1))[0])
    # For an array type, the element (a joint) whose value overflows: each holds `width` scalars.
    column = int(np.flatnonzero(flat[key])[0])
    element = column // (flat.shape[1] // len(values[key])) if type_name.endswith("[]") else 0
    value = float(values.reshape(len(values), -1)[key, column])
    limit = np.finfo(dtype).max
    word = _TYPE_WORDS[dtype]
    message = (f"{value:g} exceeds {word}'s largest value {float(limit):g} ({type_name} {attr_path}); "
               "nothing was written")
    if origin is None:
        raise InvalidDataError(message)
    raise InvalidDataError(message, Location(path=origin.display, track=origin.track(element), key=key,
                                             field=origin.channel))


def author_samples(layer, attr_path, times: np.ndarray, type_name: str, values: np.ndarray,
                   origin: Origin | None = None) -> None:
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
    origin : Origin, optional
        Where the values come from, named by the error that refuses a value
        the type cannot hold (see :func:`stored_values`).

    Raises
    ------
    InvalidDataError
        When a value overflows the type (half: beyond 65504), whether the
        samples are authored or deferred: USD would store it as infinity.
    """
    from .crate import TYPES, Samples

    # A copy in the type's precision: the caller's arrays may be views of buffers it reuses or read-only.
    values = stored_values(values, type_name, attr_path, origin)
    deferred = _DEFERRED.get()
    if deferred is not None and type_name in TYPES:
        deferred.append(Samples(str(attr_path), type_name, np.array(times, dtype=np.float64), values))
        return
    if type_name.endswith("[]"):
        set_samples(layer, attr_path, times, [vt_array(type_name, frame) for frame in values])
    else:
        set_samples(layer, attr_path, times, vt_array(type_name, values))
