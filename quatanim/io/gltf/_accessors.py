"""Accessors: typed views into buffers, decoded with numpy (no loop per element).

Normalized integers follow the glTF 2.0 specification (3.11): signed ``c / (2^(b-1) - 1)``
clamped at -1, unsigned ``c / (2^b - 1)``. Sparse accessors substitute their values at
their indices over the base (or zeros without a bufferView).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._document import Document, fail

#: componentType -> little-endian numpy dtype.
COMPONENT_TYPES: dict[int, np.dtype] = {
    5120: np.dtype("<i1"), 5121: np.dtype("<u1"), 5122: np.dtype("<i2"),
    5123: np.dtype("<u2"), 5125: np.dtype("<u4"), 5126: np.dtype("<f4"),
}
#: type -> number of components.
TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORMALIZED_DIVISOR = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}
_INDEX_TYPES = (5121, 5123, 5125)
#: Components an accessor without a bufferView (all zeros, maybe sparse) may have.
_MAX_IMPLICIT = 1 << 27


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _int_field(spec: dict[str, Any], key: str, default: int | None, path: str, where: str) -> int:
    value = spec.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise fail(path, where, f"expected {key} to be an integer >= 0, got {value!r}")
    return value


def view_bytes(doc: Document, index: Any, where: str) -> tuple[memoryview, int | None]:
    """The bytes of ``bufferViews[index]`` (checked against its buffer) and its byteStride."""
    view = doc.item("bufferViews", index, where)
    place = f"bufferViews[{index}]"
    offset = _int_field(view, "byteOffset", 0, doc.path, place)
    length = _int_field(view, "byteLength", None, doc.path, place)
    data = doc.buffer(_int_field(view, "buffer", None, doc.path, place), place)
    if offset + length > len(data):
        raise fail(doc.path, place, f"bytes {offset}..{offset + length} overrun the buffer's {len(data)} bytes")
    stride = view.get("byteStride")
    if stride is not None:
        stride = _int_field(view, "byteStride", None, doc.path, place)
    return memoryview(data)[offset:offset + length], stride


def _strided(doc: Document, view_index: Any, byte_offset: int, count: int, dtype: np.dtype, width: int,
             where: str, allow_stride: bool = True) -> NDArray:
    data, stride = view_bytes(doc, view_index, where)
    element = dtype.itemsize * width
    if stride is None or not allow_stride:
        stride = element
    elif stride < element:
        raise fail(doc.path, where, f"byteStride {stride} of bufferViews[{view_index}] is smaller than one "
                                    f"element ({element} bytes)")
    needed = byte_offset + stride * (count - 1) + element if count else 0
    if needed > len(data):
        raise fail(doc.path, where, f"{count} elements of {element} bytes (byteStride {stride}) from byteOffset "
                                    f"{byte_offset} need {needed} bytes; bufferViews[{view_index}] has {len(data)}")
    return np.ndarray((count, width), dtype=dtype, buffer=data, offset=byte_offset,
                      strides=(stride, dtype.itemsize))


def read_accessor(doc: Document, index: Any, where: str) -> tuple[NDArray[np.float64], dict[str, Any]]:
    """Decode ``accessors[index]`` as float64, shape (count, components), and return its JSON too."""
    spec = doc.item("accessors", index, where)
    place = f"accessors[{index}]"
    ctype = spec.get("componentType")
    if not _is_int(ctype) or ctype not in COMPONENT_TYPES:
        raise fail(doc.path, place, f"unknown componentType {ctype!r}")
    kind = spec.get("type")
    if not isinstance(kind, str) or kind not in TYPE_SIZES:
        raise fail(doc.path, place, f"unknown type {kind!r}")
    width, dtype = TYPE_SIZES[kind], COMPONENT_TYPES[ctype]
    count = _int_field(spec, "count", None, doc.path, place)
    if "bufferView" in spec:
        raw = _strided(doc, spec["bufferView"], _int_field(spec, "byteOffset", 0, doc.path, place), count, dtype,
                       width, place)
        values = np.array(raw, dtype=dtype)
    else:
        if count * width > _MAX_IMPLICIT:  # zeros cost memory the file never paid for: bound them
            raise fail(doc.path, place, f"count {count} without a bufferView is more than quatanim allocates "
                                        f"({_MAX_IMPLICIT:,} components)")
        values = np.zeros((count, width), dtype=dtype)
    if "sparse" in spec:
        _apply_sparse(doc, spec["sparse"], values, dtype, width, f"{place}.sparse")
    out = values.astype(np.float64)
    if spec.get("normalized"):
        if ctype not in _NORMALIZED_DIVISOR:
            raise fail(doc.path, place, f"normalized is true for componentType {ctype}, which cannot be normalized")
        out /= _NORMALIZED_DIVISOR[ctype]
        np.maximum(out, -1.0, out=out)
    return out, spec


def _apply_sparse(doc: Document, sparse: Any, values: NDArray, dtype: np.dtype, width: int, place: str) -> None:
    if not isinstance(sparse, dict) or not isinstance(sparse.get("indices"), dict) \
            or not isinstance(sparse.get("values"), dict):
        raise fail(doc.path, place, "expected an object with count, indices and values")
    count = _int_field(sparse, "count", None, doc.path, place)
    indices_spec, values_spec = sparse["indices"], sparse["values"]
    itype = indices_spec.get("componentType")
    if not _is_int(itype) or itype not in _INDEX_TYPES:
        raise fail(doc.path, f"{place}.indices", f"expected componentType 5121, 5123 or 5125, got {itype!r}")
    indices = _strided(doc, indices_spec.get("bufferView"),
                       _int_field(indices_spec, "byteOffset", 0, doc.path, f"{place}.indices"), count,
                       COMPONENT_TYPES[itype], 1, f"{place}.indices", allow_stride=False)[:, 0].astype(np.int64)
    if count and (indices.max() >= values.shape[0] or (np.diff(indices) <= 0).any()):
        raise fail(doc.path, f"{place}.indices",
                   f"expected strictly increasing indices below the accessor's count {values.shape[0]}")
    replacement = _strided(doc, values_spec.get("bufferView"),
                           _int_field(values_spec, "byteOffset", 0, doc.path, f"{place}.values"), count, dtype,
                           width, f"{place}.values", allow_stride=False)
    values[indices] = replacement
