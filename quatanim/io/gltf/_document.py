"""The glTF document and its binary buffers: GLB chunks, data URIs, external files.

The document is kept as the plain JSON tree (dicts and lists from orjson) so that
every property, including extensions, extras and properties unknown to any schema,
is written back exactly as it was read.

External files (buffer and image URIs) are resolved as the glTF spec says: a URI
is a relative reference, percent-decoded, relative to the folder of the asset.
Because a pipeline reads assets it did not make, anything else is refused with
the place it came from (``buffers[0].uri``): a URI scheme other than ``data:``
(``file:``, ``https:``), a network-path reference (``//host/x``), an absolute
path, and a reference whose ``..`` steps leave the asset's folder. Containment is
checked on the path as written (lexically), so a symbolic link inside the folder
is followed, as asset libraries link shared files; what it leads to still goes
through :func:`quatanim.io.check_input`, which refuses FIFOs, devices and sockets
(``/dev/zero``) and files too large for memory. At most ``byteLength`` bytes
of a buffer file are read.
"""

from __future__ import annotations

import base64
import binascii
import os
import stat
import struct
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import unquote, urlsplit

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
            data = self._external(uri, f"{place}.uri", length)
        if len(data) < length:
            raise fail(self.path, place, f"byteLength is {length} but the data holds only {len(data)} bytes")
        self._buffers[index] = data
        return data

    def _external(self, uri: str, place: str, length: int) -> bytes:
        """At most `length` bytes of the file `uri` names (fewer only if the file is shorter)."""
        from .. import check_input, find_format

        target = resolve_uri(self.path, uri, place)
        try:
            check_input(target, find_format(self.path)[0])
        except InvalidDataError as exc:
            if exc.message == "no such file":
                raise fail(self.path, place, f"cannot read {uri!r}: no such file beside the asset") from None
            reason = exc.message.split(";", 1)[0]  # without the hint about standard input
            reason = f"it {reason}" if reason.startswith("is ") else reason
            raise fail(self.path, place, f"cannot read {uri!r}: {reason}") from None
        try:
            # O_NONBLOCK: a file swapped for a FIFO after the check must not block the open.
            fd = os.open(target, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_BINARY", 0))
        except OSError as exc:
            raise fail(self.path, place, f"cannot read {uri!r}: {exc.strerror or exc}") from None
        with os.fdopen(fd, "rb") as handle:
            try:
                if not stat.S_ISREG(os.fstat(fd).st_mode):
                    raise fail(self.path, place, f"cannot read {uri!r}: it is not a regular file")
                return handle.read(length)
            except OSError as exc:
                raise fail(self.path, place, f"cannot read {uri!r}: {exc.strerror or exc}") from None


def resolve_uri(path: str, uri: str, place: str) -> str:
    """The file a relative URI reference in the asset `path` names, refused if it is not one inside its folder.

    Parameters
    ----------
    path : str
        The glTF file holding the reference.
    uri : str
        The reference, not a ``data:`` URI.
    place : str
        Where it is (``images[2].uri``), for the message.

    Raises
    ------
    InvalidDataError
        `uri` has a scheme or a host, is absolute, or leaves the asset's folder.
    """
    parts = urlsplit(uri)
    if parts.scheme:
        raise fail(path, place, f"{uri!r} has the URI scheme {parts.scheme + ':'!r}; only relative file references "
                                "and data: URIs are read")
    if parts.netloc or uri.startswith("//"):
        raise fail(path, place, f"{uri!r} names a host; only relative file references and data: URIs are read")
    relative = unquote(parts.path)
    if "\0" in relative:
        raise fail(path, place, f"{uri!r} holds a NUL character")
    if not relative or relative.endswith("/"):
        raise fail(path, place, f"{uri!r} names a folder, not a file")
    if os.path.isabs(relative) or relative.startswith(("/", "\\")):
        raise fail(path, place, f"{uri!r} is an absolute path; give a path relative to the asset's folder")
    folder = os.path.dirname(os.path.abspath(path))
    target = os.path.normpath(os.path.join(folder, relative))
    if os.path.commonpath([folder, target]) != folder:
        raise fail(path, place, f"{uri!r} leads outside the asset's folder; keep external files in or below it")
    return target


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
        from ..jsonio import invalid_utf8_at

        message, place = exc.msg, (exc.lineno, exc.colno)
        bad = invalid_utf8_at(data) if "utf-8" in message.lower() or "unicode" in message.lower() else None
        if bad is not None:  # orjson says 1:1 for a bad byte anywhere
            message, place = "the file is not valid UTF-8 text", bad
        raise InvalidDataError(f"{where}invalid JSON: {message}", Location(path=path, line=place[0],
                                                                              column=place[1])) from None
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
