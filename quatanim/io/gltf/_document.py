"""The glTF document and its binary buffers: GLB chunks, data URIs, external files.

The document is kept as the plain JSON tree (dicts and lists from orjson) so that
every property, including extensions, extras and properties unknown to any schema,
is written back exactly as it was read.
"""

from __future__ import annotations

import base64
import binascii
import os
import struct
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import unquote

import orjson

from ...errors import InvalidDataError, Location

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
_HEADER = struct.Struct("<4sII")
_CHUNK = struct.Struct("<II")


def fail(path: str, where: str, what: str) -> InvalidDataError:
    """``path: where: what`` as an :class:`InvalidDataError`."""
    return InvalidDataError(f"{where}: {what}" if where else what, Location(path=path))


@dataclass
class Document:
    """A parsed glTF file: its JSON tree and lazily loaded buffers."""

    path: str
    tree: dict[str, Any]
    glb_bin: bytes | None = None
    _buffers: dict[int, bytes] = field(default_factory=dict)

    def items(self, key: str) -> list:
        value = self.tree.get(key, [])
        if not isinstance(value, list):
            raise fail(self.path, key, f"expected an array, got {type(value).__name__}")
        return value

    def item(self, key: str, index: Any, where: str) -> dict[str, Any]:
        """``tree[key][index]``, with an error naming `where` if the index is not valid."""
        items = self.items(key)
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < len(items):
            raise fail(self.path, where, f"{key} index {index!r} is out of range (the file has {len(items)})")
        value = items[index]
        if not isinstance(value, dict):
            raise fail(self.path, f"{key}[{index}]", "expected an object")
        return value

    def buffer(self, index: int, where: str) -> bytes:
        """The bytes of ``buffers[index]``, at least ``byteLength`` of them."""
        if index in self._buffers:
            return self._buffers[index]
        spec = self.item("buffers", index, where)
        place = f"buffers[{index}]"
        length = spec.get("byteLength")
        if isinstance(length, bool) or not isinstance(length, int) or length < 0:
            raise fail(self.path, place, f"expected a byteLength >= 0, got {length!r}")
        uri = spec.get("uri")
        if uri is None:
            if self.glb_bin is None:
                raise fail(self.path, place, "has no uri and the file has no GLB binary chunk")
            data = self.glb_bin
        elif not isinstance(uri, str):
            raise fail(self.path, place, f"expected uri to be a string, got {type(uri).__name__}")
        elif uri.startswith("data:"):
            data = decode_data_uri(uri, self.path, place)
        else:
            data = self._external(uri, place)
        if len(data) < length:
            raise fail(self.path, place, f"byteLength is {length} but the data holds only {len(data)} bytes")
        self._buffers[index] = data
        return data

    def _external(self, uri: str, place: str) -> bytes:
        target = os.path.join(os.path.dirname(os.path.abspath(self.path)), unquote(uri))
        try:
            with open(target, "rb") as handle:
                return handle.read()
        except FileNotFoundError:
            raise fail(self.path, place, f"cannot read {uri!r}: no such file beside the asset") from None
        except OSError as exc:
            raise fail(self.path, place, f"cannot read {uri!r}: {exc.strerror or exc}") from None


def decode_data_uri(uri: str, path: str, place: str) -> bytes:
    """The bytes of a ``data:...;base64,...`` URI."""
    header, comma, payload = uri.partition(",")
    if not comma or not header.endswith(";base64"):
        raise fail(path, place, "expected a base64 data URI (data:...;base64,...)")
    try:
        return base64.b64decode(payload, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise fail(path, place, f"invalid base64 in the data URI ({exc})") from None


def _parse_json(data: bytes, path: str, where: str) -> dict[str, Any]:
    try:
        tree = orjson.loads(data)
    except orjson.JSONDecodeError as exc:
        raise InvalidDataError(f"{where}invalid JSON: {exc.msg}", Location(path=path, line=exc.lineno,
                                                                              column=exc.colno)) from None
    if not isinstance(tree, dict):
        raise fail(path, "", f"{where}expected a JSON object at the top level")
    asset = tree.get("asset")
    version = asset.get("version") if isinstance(asset, dict) else None
    if not isinstance(version, str) or not version.startswith("2."):
        raise fail(path, "asset.version", f"expected a glTF 2.x asset, got version {version!r}")
    return tree


def _parse_glb(data: bytes, path: str) -> tuple[dict[str, Any], bytes | None]:
    if len(data) < _HEADER.size:
        raise fail(path, "GLB header", f"truncated: the file has {len(data)} bytes, the header needs 12")
    _, version, length = _HEADER.unpack_from(data)
    if version != 2:
        raise fail(path, "GLB header", f"expected container version 2, got {version}")
    if length > len(data):
        raise fail(path, "GLB header", f"truncated: the header declares {length} bytes, the file has {len(data)}")
    offset, chunks = _HEADER.size, list[tuple[int, bytes]]()
    while offset < length and len(chunks) < 2:  # JSON, then BIN; the spec has later chunks ignored
        if offset + _CHUNK.size > length:
            raise fail(path, f"GLB chunk {len(chunks)}", f"truncated chunk header at byte {offset}")
        size, kind = _CHUNK.unpack_from(data, offset)
        start = offset + _CHUNK.size
        if start + size > length:
            raise fail(path, f"GLB chunk {len(chunks)}",
                       f"truncated: declares {size} bytes at byte {start}, the file ends at {length}")
        chunks.append((kind, data[start:start + size]))
        offset = start + size + (-size % 4)
    if not chunks or chunks[0][0] != CHUNK_JSON:
        raise fail(path, "GLB chunk 0", "expected the JSON chunk first")
    binary = chunks[1][1] if len(chunks) > 1 and chunks[1][0] == CHUNK_BIN else None
    return _parse_json(chunks[0][1], path, "GLB JSON chunk: "), binary


def load(path: str) -> Document:
    """Parse `path` (``.gltf`` or ``.glb``, told apart by the GLB magic)."""
    try:
        with open(path, "rb") as handle:
            data = handle.read()
    except OSError as exc:
        raise InvalidDataError(f"cannot read: {exc.strerror or exc}", Location(path=path)) from None
    if data[:4] == GLB_MAGIC:
        tree, binary = _parse_glb(data, path)
        return Document(path, tree, binary)
    if path.lower().endswith(".glb"):
        raise fail(path, "GLB header", f"expected the magic b'glTF', got {data[:4]!r}")
    return Document(path, _parse_json(data, path, ""))
