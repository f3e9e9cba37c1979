"""The crate patcher: time samples written into a .usdc file that USD exported, vectorized, without Sdf.

USD's own path to a usdc file costs one binding call per time sample
(``SetTimeSample``) and then its crate writer packs, hashes and de-duplicates
every value one by one; for a resampled shot both are most of the run
(benchmarks/usd_end_to_end.py). Here USD exports the layer with the resampled
attributes' specs present but their ``timeSamples`` cleared, so that USD keeps
encoding everything else in the scene, whatever its types; :func:`patch` then
adds the samples to that file with numpy:

1. read the bootstrap header, the table of contents and the structural
   sections (TOKENS, STRINGS, FIELDS, FIELDSETS, PATHS, SPECS);
2. cut the file where the structural sections start and append the new value
   data there: each distinct times array, the values (one block per
   attribute, a held value once), and one TimeSamples record per attribute --
   what USD itself does when it saves edits to an existing crate file;
3. add a ``timeSamples`` field per attribute and a field set holding it, point
   the attribute's spec at that field set, write the sections again (STRINGS
   and PATHS as the same bytes), then the table of contents, then the
   header's offset of it.

The file format is OpenUSD's crate format (pxr/usd/sdf/crateFile.cpp,
integerCoding.cpp, pxr/base/tf/fastCompression.cpp), versions 0.7.0 to
0.14.0: array sizes are 64-bit there, and every encoding written here
(uncompressed arrays, inlined float and half, LZ4 blocks of literals) is one
those versions read. Anything else -- another version, an unknown section, a
value type not in :data:`TYPES`, a spec that is missing, not an attribute,
already has samples or has another value type -- raises
:class:`CrateUnsupported` *before the file is touched*, and the writer falls
back to USD's own authoring.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["TYPES", "CrateUnsupported", "Samples", "decode_integers", "encode_integers", "lz4_compress",
           "lz4_decompress", "patch"]

_MAGIC = b"PXR-USDC"
_BOOTSTRAP = struct.Struct("<8s8Bq64x")  # ident, version bytes, TOC offset, reserved
_SECTION = struct.Struct("<16sqq")  # name, start, size
_U64 = struct.Struct("<Q")
_SECTION_NAMES = ("TOKENS", "STRINGS", "FIELDS", "FIELDSETS", "PATHS", "SPECS")
_OLDEST, _NEWEST = (0, 7, 0), (0, 14, 0)

# ValueRep: flags in the top bits, the type in bits 48-55, a file offset or inlined bits in the low 48.
_ARRAY, _INLINED = 1 << 63, 1 << 62
_PAYLOAD_LIMIT = 1 << 48
_TYPE_SHIFT = 48
_TIME_SAMPLES_TYPE, _DOUBLE_VECTOR_TYPE = 46, 48
_ATTRIBUTE_SPEC = 1  # SdfSpecTypeAttribute
_NO_FIELD = 0xFFFFFFFF  # a default FieldIndex: ends a field set

#: LZ4's largest block; TfFastCompression splits larger inputs into chunks of this size.
_LZ4_MAX_INPUT = 0x7E000000


@dataclass(frozen=True)
class _Type:
    code: int  # the crate's TypeEnum
    dtype: str
    width: int  # scalars per element (a quaternion: 4)
    inlined: bool  # always inlined in the ValueRep (float, half: 4 bytes or less)


#: The value types this module writes: every type quatanim authors (xform ops, UsdSkel arrays), by USD name.
TYPES: dict[str, _Type] = {
    "quatf": _Type(17, "<f4", 4, False), "quatd": _Type(16, "<f8", 4, False), "quath": _Type(18, "<f2", 4, False),
    "float3": _Type(24, "<f4", 3, False), "double3": _Type(23, "<f8", 3, False), "half3": _Type(25, "<f2", 3, False),
    "float": _Type(8, "<f4", 1, True), "double": _Type(9, "<f8", 1, False), "half": _Type(7, "<f2", 1, True),
    "matrix4d": _Type(15, "<f8", 16, False),
}
for _role in ("vector", "point"):
    for _precision, _name in (("f", "float3"), ("d", "double3"), ("h", "half3")):
        TYPES[f"{_role}3{_precision}"] = TYPES[_name]
for _name in list(TYPES):
    TYPES[_name + "[]"] = TYPES[_name]


class CrateUnsupported(Exception):
    """The file or the samples are outside what :func:`patch` writes; the file is unchanged."""


@dataclass(frozen=True)
class Samples:
    """The time samples of one attribute.

    Parameters
    ----------
    path : str
        The attribute's path, e.g. ``/Root/arm.xformOp:orient``.
    type_name : str
        Its USD value type, a key of :data:`TYPES` (``quatf``, ``float3[]``...).
    times : numpy.ndarray, shape (N,)
        Strictly increasing, finite time codes.
    values : numpy.ndarray, shape (N, ...) or (N, M, ...) for an array type
        One value per time (M elements each for an array type), in Vt's layout
        (quaternions x, y, z, w; matrices row by row), any float dtype: they
        are stored rounded to the type's precision.
    """

    path: str
    type_name: str
    times: np.ndarray
    values: np.ndarray


# --- LZ4 blocks, as TfFastCompression frames them ----------------------------------------------------


def _extended(data: memoryview, pos: int, length: int) -> tuple[int, int]:
    """A length of 15 continues in the next bytes: each adds its value, until one below 255."""
    while True:
        if pos >= len(data):
            raise CrateUnsupported("corrupt LZ4 block: a length runs past the end")
        extra = data[pos]
        pos += 1
        length += extra
        if extra != 255:
            return length, pos


def _lz4_block_decompress(data: memoryview, limit: int) -> bytearray:
    """One LZ4 block. A Python loop per sequence: structural sections are small beside the samples."""
    out = bytearray()
    pos, end = 0, len(data)
    while pos < end:
        token = data[pos]
        length, pos = _extended(data, pos + 1, 15) if token >> 4 == 15 else (token >> 4, pos + 1)
        if pos + length > end:
            raise CrateUnsupported("corrupt LZ4 block: literals run past the end")
        out += data[pos:pos + length]
        pos += length
        if pos == end:
            break  # the last sequence holds literals only
        if pos + 2 > end:
            raise CrateUnsupported("corrupt LZ4 block: truncated match offset")
        offset = data[pos] | data[pos + 1] << 8
        match, pos = _extended(data, pos + 2, 19) if token & 15 == 15 else ((token & 15) + 4, pos + 2)
        if offset == 0 or offset > len(out) or len(out) + match > limit:
            raise CrateUnsupported("corrupt LZ4 block: bad match")
        start = len(out) - offset
        if offset >= match:
            out += out[start:start + match]
        else:  # an overlapping match repeats the last `offset` bytes
            out += (bytes(out[start:]) * (match // offset + 1))[:match]
    return out


def lz4_decompress(data: bytes | memoryview, size: int, exact: bool = True) -> bytes:
    """Decode a TfFastCompression buffer (a chunk-count byte, then one LZ4 block or counted chunks).

    Parameters
    ----------
    data : bytes
        The compressed buffer.
    size : int
        The decoded size the file announces; anything else is refused.
    exact : bool
        False: `size` is only an upper bound.

    Raises
    ------
    CrateUnsupported
        On a corrupt or truncated buffer, or one that decodes to another size.
    """
    view = memoryview(data)
    if not view:
        raise CrateUnsupported("empty compressed buffer")
    chunks = view[0]
    if chunks == 0:
        out = _lz4_block_decompress(view[1:], size)
    else:
        out, pos = bytearray(), 1
        for _ in range(chunks):
            if pos + 4 > len(view):
                raise CrateUnsupported("truncated compressed chunk")
            (length,) = struct.unpack_from("<i", view, pos)
            pos += 4
            if length < 0 or pos + length > len(view):
                raise CrateUnsupported("truncated compressed chunk")
            out += _lz4_block_decompress(view[pos:pos + length], size - len(out))
            pos += length
    if len(out) != size if exact else len(out) > size:
        raise CrateUnsupported(f"compressed data decodes to {len(out)} bytes, the file announces {size}")
    return bytes(out)


def _lz4_literals(data: bytes) -> bytes:
    """A valid LZ4 block holding `data` as one run of literals (no match search: these sections are small)."""
    length = len(data)
    if length < 15:
        return bytes([length << 4]) + data
    rest = length - 15
    return b"\xf0" + b"\xff" * (rest // 255) + bytes([rest % 255]) + data


def lz4_compress(data: bytes) -> bytes:
    """`data` as a TfFastCompression buffer that USD decodes: one literal-only block, or chunks of them."""
    if len(data) <= _LZ4_MAX_INPUT:
        return b"\0" + _lz4_literals(data)
    chunks = [data[i:i + _LZ4_MAX_INPUT] for i in range(0, len(data), _LZ4_MAX_INPUT)]
    _check_compressible(len(data))
    out = [bytes([len(chunks)])]
    for chunk in chunks:
        block = _lz4_literals(chunk)
        out += [struct.pack("<i", len(block)), block]
    return b"".join(out)


# --- Usd_IntegerCompression: deltas, a common value, 2-bit codes, 1/2/4-byte integers -----------------


def decode_integers(encoded: bytes, count: int) -> np.ndarray:
    """Decode `count` 32-bit integers coded as USD's integer coding (before LZ4), as int64 in [0, 2**32).

    Parameters
    ----------
    encoded : bytes
        The common value (int32), ``ceil(2 * count / 8)`` bytes of 2-bit codes
        (four per byte, lowest bits first), then the 1-, 2- or 4-byte deltas.
    count : int
        The number of integers.

    Returns
    -------
    numpy.ndarray, shape (count,)
        The integers modulo 2**32 (callers view them as int32 or uint32).
    """
    if count == 0:
        return np.zeros(0, dtype=np.int64)
    code_bytes = (2 * count + 7) // 8
    if len(encoded) < 4 + code_bytes:
        raise CrateUnsupported("truncated integer coding")
    common = np.frombuffer(encoded, dtype="<i4", count=1)[0]
    packed = np.frombuffer(encoded, dtype=np.uint8, count=code_bytes, offset=4)
    codes = ((packed[:, None] >> np.array([0, 2, 4, 6], dtype=np.uint8)) & 3).reshape(-1)[:count]
    widths = np.array([0, 1, 2, 4], dtype=np.int64)[codes]
    starts = np.cumsum(widths) - widths
    vints = np.frombuffer(encoded, dtype=np.uint8, offset=4 + code_bytes)
    if int(widths.sum()) > len(vints):
        raise CrateUnsupported("truncated integer coding")
    padded = np.concatenate([vints, np.zeros(4, dtype=np.uint8)])
    gathered = padded[starts[:, None] + np.arange(4)].astype(np.int64)
    raw = gathered[:, 0] | gathered[:, 1] << 8 | gathered[:, 2] << 16 | gathered[:, 3] << 24
    deltas = np.select(
        [codes == 0, codes == 1, codes == 2],
        [np.int64(common), (raw & 0xFF).astype(np.uint8).view(np.int8).astype(np.int64),
         (raw & 0xFFFF).astype(np.uint16).view(np.int16).astype(np.int64)],
        (raw & 0xFFFFFFFF).astype(np.uint32).view(np.int32).astype(np.int64))
    return np.cumsum(deltas) & 0xFFFFFFFF


def encode_integers(values: np.ndarray) -> bytes:
    """USD's integer coding of 32-bit integers (before LZ4): the inverse of :func:`decode_integers`.

    Parameters
    ----------
    values : numpy.ndarray, shape (N,)
        Integers in [-2**31, 2**32) (int32 or uint32 values).

    Returns
    -------
    bytes
        The most common delta (the largest on a tie, as USD picks it), the
        2-bit codes and the deltas in the fewest bytes that hold them.
    """
    values = np.asarray(values, dtype=np.int64)
    if len(values) == 0:
        return b""
    wrapped = (values & 0xFFFFFFFF).astype(np.uint32).view(np.int32).astype(np.int64)
    deltas = np.diff(wrapped, prepend=0)
    # 32-bit deltas wrap, as the C++ int32 arithmetic does; the decoder's sum wraps back.
    deltas = ((deltas + 2**31) & 0xFFFFFFFF) - 2**31
    unique, counts = np.unique(deltas, return_counts=True)
    common = int(unique[np.flatnonzero(counts == counts.max())[-1]])
    codes = np.where(deltas == common, 0,
                     np.where((deltas >= -128) & (deltas <= 127), 1,
                              np.where((deltas >= -32768) & (deltas <= 32767), 2, 3))).astype(np.uint8)
    padded = np.concatenate([codes, np.zeros(-len(codes) % 4, dtype=np.uint8)]).reshape(-1, 4)
    packed = (padded[:, 0] | padded[:, 1] << 2 | padded[:, 2] << 4 | padded[:, 3] << 6).astype(np.uint8)
    widths = np.array([0, 1, 2, 4])[codes]
    as_bytes = deltas.astype("<i4").view(np.uint8).reshape(-1, 4)
    vints = as_bytes[np.arange(4) < widths[:, None]]
    return struct.pack("<i", common) + packed.tobytes() + vints.tobytes()


# --- reading the structural sections ------------------------------------------------------------------


class _Cursor:
    def __init__(self, data: bytes, name: str):
        self.data, self.pos, self.name = data, 0, name

    def u64(self) -> int:
        if self.pos + 8 > len(self.data):
            raise CrateUnsupported(f"truncated {self.name} section")
        (value,) = _U64.unpack_from(self.data, self.pos)
        self.pos += 8
        return value

    def take(self, size: int) -> bytes:
        if size < 0 or self.pos + size > len(self.data):
            raise CrateUnsupported(f"truncated {self.name} section")
        self.pos += size
        return self.data[self.pos - size:self.pos]

    def integers(self, count: int) -> np.ndarray:
        # Each integer costs 2 bits of codes, and LZ4 shrinks data at most 255-fold: a bigger count is corrupt.
        if count > 4 * 255 * len(self.data) + 64:
            raise CrateUnsupported(f"corrupt {self.name} section")
        # The coded size is not stored: decode up to the largest it can be (4-byte deltas throughout).
        limit = 4 + (2 * count + 7) // 8 + 4 * count if count else 0
        return decode_integers(lz4_decompress(self.take(self.u64()), limit, exact=False), count)


def _compressed_integers(values: np.ndarray) -> bytes:
    block = lz4_compress(encode_integers(values))
    return _U64.pack(len(block)) + block


@dataclass
class _Crate:
    """The structural sections of a crate file, decoded."""

    version: tuple[int, int, int]
    start: int  # where the structural sections begin: the new data goes here
    raw: dict[str, bytes]
    tokens: list[str]
    field_tokens: np.ndarray
    field_reps: np.ndarray
    field_sets: np.ndarray
    path_count: int
    paths: dict[str, int]
    spec_paths: np.ndarray
    spec_sets: np.ndarray
    spec_types: np.ndarray


def _read_header(handle, size: int) -> tuple[tuple[int, int, int], dict[str, tuple[int, int]], int]:
    """The version, the sections (name -> start, size) and the table of contents' offset."""
    handle.seek(0)
    head = handle.read(_BOOTSTRAP.size)
    if len(head) < _BOOTSTRAP.size:
        raise CrateUnsupported("not a crate file: too small")
    ident, major, minor, patch_, *_, toc = _BOOTSTRAP.unpack(head)
    if ident != _MAGIC:
        raise CrateUnsupported("not a crate file")
    version = (major, minor, patch_)
    if not _OLDEST <= version <= (*_NEWEST[:2], 255):
        raise CrateUnsupported(f"crate version {'.'.join(map(str, version))} is not one this writer knows")
    if not _BOOTSTRAP.size <= toc < size:
        raise CrateUnsupported("corrupt table of contents offset")
    return version, _read_sections(handle, toc, size), toc


def _read_sections(handle, toc: int, size: int) -> dict[str, tuple[int, int]]:
    handle.seek(toc)
    count_bytes = handle.read(8)
    if len(count_bytes) != 8:
        raise CrateUnsupported("truncated table of contents")
    (count,) = _U64.unpack(count_bytes)
    if toc + 8 + count * _SECTION.size != size:
        raise CrateUnsupported("the table of contents is not the end of the file")
    table = handle.read(count * _SECTION.size)
    sections: dict[str, tuple[int, int]] = {}
    for index in range(count):
        name, start, length = _SECTION.unpack_from(table, index * _SECTION.size)
        key = name.rstrip(b"\0").decode("ascii", "replace")
        if key not in _SECTION_NAMES or key in sections:
            raise CrateUnsupported(f"section {key!r} is not one this writer rewrites")
        if not (_BOOTSTRAP.size <= start and length >= 0 and start + length <= toc):
            raise CrateUnsupported(f"corrupt section {key}")
        sections[key] = (start, length)
    if set(sections) != set(_SECTION_NAMES):
        raise CrateUnsupported("a structural section is missing")
    return sections


def _child(parent: str, element: int, tokens: list[str]) -> str:
    token = tokens[abs(element)]
    if element < 0:  # a property
        return f"{parent}.{token}"
    if token.startswith((".", "{", "[")) or parent.endswith("}"):
        # `.mapper[...]`, `.expression`, variant selections and targets: never a path patched here
        return parent + token
    return ("" if parent == "/" else parent) + "/" + token


def _decode_paths(data: bytes, tokens: list[str]) -> tuple[int, dict[str, int]]:
    """Path strings to path indexes, from the compressed path tree (pre-order, with sibling jumps)."""
    cursor = _Cursor(data, "PATHS")
    total = cursor.u64()
    encoded = cursor.u64()
    if encoded > total:
        raise CrateUnsupported("corrupt PATHS section")
    indexes = cursor.integers(encoded)
    elements = cursor.integers(encoded).astype(np.uint32).view(np.int32)
    jumps = cursor.integers(encoded).astype(np.uint32).view(np.int32)
    if encoded and (indexes.max() >= total or np.abs(elements.astype(np.int64)).max() >= len(tokens)):
        raise CrateUnsupported("corrupt PATHS section")
    index_list, element_list, jump_list = indexes.tolist(), elements.tolist(), jumps.tolist()
    names: dict[str, int] = {}
    stack: list[tuple[int, str | None]] = [(0, None)] if encoded else []
    visits = 0
    while stack:
        current, parent = stack.pop()
        while True:
            visits += 1
            if current >= encoded or visits > encoded:  # a well-formed tree visits each path once
                raise CrateUnsupported("corrupt PATHS section")
            path = "/" if parent is None else _child(parent, element_list[current], tokens)
            names[path] = index_list[current]
            jump = jump_list[current]
            has_child, has_sibling = jump > 0 or jump == -1, jump >= 0
            if has_child and has_sibling:
                stack.append((current + jump, parent))
            if has_child:
                parent = path
            elif not has_sibling:
                break
            current += 1
    return total, names


def _read_crate(handle, size: int) -> _Crate:
    version, sections, _ = _read_header(handle, size)
    raw = {}
    for name, (start, length) in sections.items():
        handle.seek(start)
        raw[name] = handle.read(length)
    cursor = _Cursor(raw["TOKENS"], "TOKENS")
    count, plain, packed = cursor.u64(), cursor.u64(), cursor.u64()
    text = lz4_decompress(cursor.take(packed), plain)
    tokens = text.decode("utf-8", "surrogateescape").split("\0")[:-1] if text else []
    if len(tokens) != count:
        raise CrateUnsupported("corrupt TOKENS section")
    cursor = _Cursor(raw["FIELDS"], "FIELDS")
    count = cursor.u64()
    field_tokens = cursor.integers(count)
    reps_size = cursor.u64()
    field_reps = np.frombuffer(lz4_decompress(cursor.take(reps_size), 8 * count), dtype="<u8")
    cursor = _Cursor(raw["FIELDSETS"], "FIELDSETS")
    field_sets = cursor.integers(cursor.u64())
    path_count, paths = _decode_paths(raw["PATHS"], tokens)
    cursor = _Cursor(raw["SPECS"], "SPECS")
    count = cursor.u64()
    spec_paths, spec_sets, spec_types = (cursor.integers(count) for _ in range(3))
    if (field_tokens >= len(tokens)).any() or ((field_sets != _NO_FIELD) & (field_sets >= len(field_reps))).any() \
            or (spec_paths >= path_count).any() or (spec_sets >= len(field_sets)).any():
        raise CrateUnsupported("corrupt structural sections")
    start = min(start for start, _ in sections.values())
    return _Crate(version, start, raw, tokens, field_tokens, field_reps, field_sets, path_count, paths,
                  spec_paths, spec_sets, spec_types)


# --- the new value data ----------------------------------------------------------------------------


@dataclass(frozen=True)
class _Checked:
    samples: Samples
    kind: _Type
    times: np.ndarray
    values: np.ndarray  # (N, width) or (N, M, width), in the type's own dtype

    @property
    def is_array(self) -> bool:
        return self.samples.type_name.endswith("[]")

    def most_bytes(self) -> int:
        """An upper bound of the value data it adds (times, values with their array headers, the record)."""
        count = len(self.times)
        return 16 + 8 * count + self.values.nbytes + 16 * count * self.is_array + 32 + 8 * count


def _check(samples: Samples) -> _Checked:
    kind = TYPES.get(samples.type_name)
    if kind is None:
        raise CrateUnsupported(f"value type {samples.type_name} is not one this writer encodes")
    times = np.asarray(samples.times, dtype=np.float64)
    values = np.asarray(samples.values)
    is_array = samples.type_name.endswith("[]")
    shape = (len(times), -1, kind.width) if is_array else (len(times), kind.width)
    if times.ndim != 1 or len(times) == 0 or values.shape[:1] != times.shape or values.dtype.kind != "f":
        raise CrateUnsupported(f"{samples.path}: expected one float value per time")
    if not np.isfinite(times).all() or (np.diff(times) <= 0).any():
        raise CrateUnsupported(f"{samples.path}: times are not finite and strictly increasing")
    elements = int(np.prod(values.shape[1:], dtype=np.int64))
    if elements % kind.width or (not is_array and elements != kind.width):
        raise CrateUnsupported(f"{samples.path}: values of shape {values.shape} are not {samples.type_name}")
    with np.errstate(over="ignore"):  # an overflow is refused just below, not warned about
        stored = np.ascontiguousarray(values.reshape(shape), dtype=kind.dtype)
    if not np.isfinite(stored).all():  # NaN, infinity, or a value beyond the type's range
        raise CrateUnsupported(f"{samples.path}: values that are not finite as {samples.type_name}")
    return _Checked(samples, kind, times, stored)


class _Appender:
    """Appends value data at the end of the file, tracking offsets (the ValueReps' payloads)."""

    def __init__(self, handle, start: int):
        self.handle, self.offset = handle, start
        self.times: dict[bytes, int] = {}

    def write(self, data: bytes | memoryview, align: int = 1) -> int:
        pad = -self.offset % align
        if pad:
            self.handle.write(b"\0" * pad)
            self.offset += pad
        at = self.offset
        self.handle.write(data)
        self.offset += len(data)
        return at

    def times_rep(self, times: np.ndarray) -> int:
        """A DoubleVector of the times, written once per distinct array (attributes on one grid share it)."""
        data = times.astype("<f8").tobytes()
        if data not in self.times:
            self.times[data] = self.write(_U64.pack(len(times)) + data)
        return _DOUBLE_VECTOR_TYPE << _TYPE_SHIFT | self.times[data]


def _runs(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The first row of each run of equal rows (bytes compared: -0.0 is not 0.0), and each row's run.

    A held value (a constant channel, scales of 1, a pose between keys) is
    written once, as USD's de-duplication writes it; runs rather than all
    duplicates, because finding runs costs one comparison per row.
    """
    whole = np.ascontiguousarray(rows).view(f"V{rows.shape[1]}").reshape(-1)  # a row as one opaque value
    starts = np.ones(len(rows), dtype=bool)
    starts[1:] = whole[1:] != whole[:-1]  # numpy compares opaque values byte by byte
    if starts.all():  # nothing held: no copy
        return rows, np.arange(len(rows))
    return rows[starts], np.cumsum(starts) - 1


def _value_reps(out: _Appender, kind: _Type, values: np.ndarray, is_array: bool) -> np.ndarray:
    """Write one attribute's values; their ValueReps, shape (N,) uint64."""
    count = len(values)
    type_bits = np.uint64(kind.code << _TYPE_SHIFT)
    if kind.inlined and not is_array:  # float and half: the value's own bits are the payload
        bits = values.reshape(count).view(np.uint32 if values.dtype.itemsize == 4 else np.uint16)
        return np.uint64(_INLINED) | type_bits | bits.astype(np.uint64)
    if is_array and values.shape[1] == 0:  # empty arrays are inlined: payload 0
        return np.full(count, np.uint64(_ARRAY) | type_bits, dtype=np.uint64)
    rows = values.reshape(count, -1).view(np.uint8)
    if is_array:
        # Each array: its element count (uint64), its elements, padding to 8 (USD aligns arrays for zero-copy).
        body = rows.shape[1]
        rows = np.concatenate([np.tile(np.frombuffer(_U64.pack(values.shape[1]), dtype=np.uint8), (count, 1)), rows,
                               np.zeros((count, -body % 8), dtype=np.uint8)], axis=1)
        type_bits |= np.uint64(_ARRAY)
    unique, run = _runs(rows)
    at = out.write(unique.reshape(-1).data, align=8 if is_array else 1)
    return type_bits | (at + rows.shape[1] * run.astype(np.uint64))


def _time_samples(out: _Appender, item: _Checked) -> int:
    """Write one attribute's TimeSamples record; its ValueRep."""
    times_rep = out.times_rep(item.times)
    reps = _value_reps(out, item.kind, item.values, item.is_array)
    # Two forward jumps of 8 (the times and the values were written before the record), the times' rep,
    # the count, the values' reps.
    head = struct.pack("<qQqQ", 8, times_rep, 8, len(reps))
    at = out.write(head + reps.astype("<u8").tobytes())
    return _TIME_SAMPLES_TYPE << _TYPE_SHIFT | at


# --- the patch ----------------------------------------------------------------------------------


def _targets(crate: _Crate, samples: Sequence[Samples]) -> list[int]:
    """The spec index of each attribute; refuse what cannot be patched."""
    spec_of = {int(p): i for i, p in enumerate(crate.spec_paths.tolist())}
    tokens = crate.tokens
    type_token = tokens.index("typeName") if "typeName" in tokens else -1
    samples_token = tokens.index("timeSamples") if "timeSamples" in tokens else -1
    seen: set[str] = set()
    specs = []
    for item in samples:
        if item.path in seen:
            raise CrateUnsupported(f"{item.path}: samples given twice")
        seen.add(item.path)
        spec = spec_of.get(crate.paths.get(item.path, -1))
        if spec is None or crate.spec_types[spec] != _ATTRIBUTE_SPEC:
            raise CrateUnsupported(f"{item.path}: no attribute spec in the file")
        fields = _field_set(crate, int(crate.spec_sets[spec]))
        names = crate.field_tokens[fields]
        if (names == samples_token).any():
            raise CrateUnsupported(f"{item.path}: the attribute already has time samples")
        type_fields = fields[names == type_token]
        reps = crate.field_reps[type_fields]
        # typeName is a token, inlined: its payload is the token's index.
        written = [tokens[int(r) & 0xFFFFFFFF] if int(r) >> _TYPE_SHIFT & 0xFF == 11
                   and int(r) & 0xFFFFFFFF < len(tokens) else None for r in reps]
        if written != [item.type_name]:
            raise CrateUnsupported(f"{item.path}: the file's value type is {written}, not {item.type_name}")
        specs.append(spec)
    return specs


def _field_set(crate: _Crate, start: int) -> np.ndarray:
    ends = np.flatnonzero(crate.field_sets[start:] == _NO_FIELD)
    if not len(ends):
        raise CrateUnsupported("corrupt FIELDSETS section")
    return crate.field_sets[start:start + ends[0]].astype(np.int64)


@dataclass(frozen=True)
class _Layout:
    """The new structural sections, all but the new fields' ValueReps (known once the values are written)."""

    crate: _Crate
    samples_token: int
    sections: dict[str, bytes]  # every section but FIELDS

    def with_reps(self, reps: list[int]) -> dict[str, bytes]:
        """The sections in the file's order, FIELDS holding `reps` (one per patched spec, in order)."""
        crate = self.crate
        field_tokens = np.concatenate([crate.field_tokens, np.full(len(reps), self.samples_token)])
        field_reps = np.concatenate([crate.field_reps, np.array(reps, dtype=np.uint64)])
        reps_block = lz4_compress(field_reps.astype("<u8").tobytes())
        fields = (_U64.pack(len(field_reps)) + _compressed_integers(field_tokens)
                  + _U64.pack(len(reps_block)) + reps_block)
        return {name: fields if name == "FIELDS" else self.sections[name] for name in _SECTION_NAMES}


def _check_compressible(size: int) -> None:
    if size > 127 * _LZ4_MAX_INPUT:
        raise CrateUnsupported("a structural section over 127 LZ4 chunks")


def _layout(crate: _Crate, specs: list[int]) -> _Layout:
    """Everything of the new sections that can be refused, computed before the file changes."""
    tokens = list(crate.tokens)
    if "timeSamples" not in tokens:
        tokens.append("timeSamples")
    samples_token = tokens.index("timeSamples")
    # The FIELDS section's blocks: their largest sizes are known before the reps are.
    count = len(crate.field_reps) + len(specs)
    _check_compressible(8 * count)
    _check_compressible(4 + (2 * count + 7) // 8 + 4 * count)
    new_sets, spec_sets, at = [], crate.spec_sets.copy(), len(crate.field_sets)
    for number, spec in enumerate(specs):
        # Each patched spec gets its own field set: USD shares one among specs with equal fields.
        fields = np.concatenate([_field_set(crate, int(crate.spec_sets[spec])), [len(crate.field_reps) + number],
                                 [_NO_FIELD]])
        new_sets.append(fields)
        spec_sets[spec] = at
        at += len(fields)
    field_sets = np.concatenate([crate.field_sets, *new_sets]) if new_sets else crate.field_sets
    text = "".join(token + "\0" for token in tokens).encode("utf-8", "surrogateescape")
    packed = lz4_compress(text)
    return _Layout(crate, samples_token, {
        "TOKENS": struct.pack("<QQQ", len(tokens), len(text), len(packed)) + packed,
        "STRINGS": crate.raw["STRINGS"],
        "FIELDSETS": _U64.pack(len(field_sets)) + _compressed_integers(field_sets),
        "PATHS": crate.raw["PATHS"],
        "SPECS": _U64.pack(len(crate.spec_paths)) + b"".join(
            _compressed_integers(column) for column in (crate.spec_paths, spec_sets, crate.spec_types)),
    })


def patch(path: str | os.PathLike, samples: Iterable[Samples]) -> None:
    """Add `samples` to the attributes of the crate file at `path`, in place.

    Parameters
    ----------
    path : str or os.PathLike
        A .usdc file as USD exported it (a temporary: the caller renames it
        into place only once this returns and the result checks out).
    samples : iterable of Samples
        One per attribute; each attribute must exist in the file, as an
        attribute spec of that value type without time samples.

    Raises
    ------
    CrateUnsupported
        When the file or the samples are outside what this writer handles
        (see the module docs), or the file would outgrow the format's
        2**48-byte offsets; always raised before the file is changed.
    OSError
        When the file cannot be read or written; the file may then be partly
        written, and the caller discards it.
    """
    checked = [_check(item) for item in samples]
    with open(path, "r+b") as handle:
        size = os.fstat(handle.fileno()).st_size
        crate = _read_crate(handle, size)
        specs = _targets(crate, [item.samples for item in checked])
        if crate.start + sum(item.most_bytes() for item in checked) + 8 * len(checked) >= _PAYLOAD_LIMIT:
            raise CrateUnsupported("the file would exceed the crate format's 2**48-byte offsets")
        layout = _layout(crate, specs)
        # From here on the file changes: cut it where the structural sections started, as USD does when it
        # saves edits to an existing crate file (it too relies on all value data lying before them), and
        # append the values, then the sections.
        handle.seek(crate.start)
        handle.truncate()
        out = _Appender(handle, crate.start)
        reps = [_time_samples(out, item) for item in checked]
        table = []
        for name, data in layout.with_reps(reps).items():
            table.append(_SECTION.pack(name.encode("ascii"), out.write(data), len(data)))
        toc = out.write(_U64.pack(len(table)) + b"".join(table))
        handle.seek(16)  # the bootstrap's TOC offset, after the ident and the version
        handle.write(struct.pack("<q", toc))
