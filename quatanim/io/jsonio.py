"""The quatanim JSON keyframe format, version 1.

::

    {"format": "quatanim", "version": 1, "time_codes_per_second": 24,
     "quaternion_order": "wxyz",
     "tracks": [{"name": "arm", "times": [0, 12, 30],
                 "rotations": [[1, 0, 0, 0], [0.7071068, 0, 0.7071068, 0], [0, 0, 1, 0]],
                 "translations": [[0, 0, 0], [1, 0, 0], [1, 2, 0]]}]}

The JSON Schema ships as ``quatanim/schemas/quatanim-v1.schema.json``
(``quatanim schema`` prints it). Parsing uses orjson: it is strict JSON (no
NaN, Infinity or out-of-range numbers), reports line and column, bounds nesting
depth, and serializes float64 arrays with shortest round-trip digits.
"""

from __future__ import annotations

import re
from collections import Counter
from importlib import resources
from itertools import chain
from typing import Any, Iterator

import numpy as np
import orjson

from ..errors import InvalidDataError, Location, QuatanimError, UnsupportedFormatError
from ..model import Animation, Track

__all__ = ["FORMAT", "SUFFIXES", "VERSION", "dumps", "loads", "read", "schema", "write"]

FORMAT = "quatanim"
VERSION = 1
SUFFIXES = (".json",)
QUATERNION_ORDERS = ("wxyz", "xyzw")

_DOCUMENT_KEYS = ("format", "version", "time_codes_per_second", "quaternion_order", "tracks", "metadata")
_TRACK_KEYS = ("name", "times", "rotations", "translations", "scales", "euler", "interpolation", "metadata")
# A track's own interpolation (written by `quatanim reduce`): resample's default method for it.
INTERPOLATIONS = ("slerp", "squad", "step")
_EULER_KEYS = ("order", "degrees", "angles")
_WXYZ_FROM_XYZW = [3, 0, 1, 2]
_XYZW_FROM_WXYZ = [1, 2, 3, 0]
_NUMPY = orjson.OPT_SERIALIZE_NUMPY


def schema() -> str:
    """The JSON Schema of version 1, as text."""
    return resources.files("quatanim.schemas").joinpath("quatanim-v1.schema.json").read_text("utf-8")


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    return "an object"


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _unknown_keys(obj: dict, allowed: tuple[str, ...], where: Location) -> None:
    for key in obj:
        if key not in allowed:
            raise InvalidDataError(
                f"unknown key {key!r} (expected one of: {', '.join(allowed)})", where
            )


def _may_have_bools(data: bytes) -> bool:
    # Booleans are the one JSON value numpy silently turns into numbers (True -> 1.0);
    # only a document that spells true/false anywhere needs the exact type scan.
    return b"true" in data or b"false" in data


class _Reader:
    """One document's parse, remembering whether it can contain booleans."""

    def __init__(self, may_have_bools: bool, path: str):
        self.path = path
        self.may_have_bools = may_have_bools

    def location(self, **where) -> Location:
        return Location(path=self.path, **where)

    def number_array(self, value: Any, width: int | None, field: str, track: str) -> np.ndarray:
        """`value` as float64 of shape (N,) or (N, width), or the first offending entry."""
        if not isinstance(value, list):
            raise InvalidDataError(f"expected an array, got {_kind(value)}", self.location(track=track, field=field))
        if not value:
            return np.empty((0,) if width is None else (0, width))
        arr = None
        try:
            arr = np.array(value)
        except (ValueError, OverflowError):
            pass
        expected = (len(value),) if width is None else (len(value), width)
        ok = arr is not None and arr.dtype.kind in "if" and arr.shape == expected
        if ok and self.may_have_bools and arr.size:
            items = value if width is None else chain.from_iterable(value)
            ok = bool not in set(map(type, items))
        if not ok:
            self._explain(value, width, field, track)
        return arr.astype(np.float64, copy=False)

    def _explain(self, value: list, width: int | None, field: str, track: str) -> None:
        for key, row in enumerate(value):
            where = self.location(track=track, key=key, field=field)
            if width is None:
                if not _is_number(row):
                    raise InvalidDataError(f"expected a number, got {_kind(row)}", where)
                continue
            if not isinstance(row, list) or len(row) != width:
                got = f"{len(row)} entries" if isinstance(row, list) else _kind(row)
                raise InvalidDataError(f"expected an array of {width} numbers, got {got}", where)
            for item in row:
                if not _is_number(item):
                    raise InvalidDataError(f"expected a number, got {_kind(item)}", where)
        # Numbers numpy cannot hold as float64 (huge integers) end here.
        raise InvalidDataError("expected finite numbers", self.location(track=track, field=field))

    def document(self, doc: Any) -> Animation:
        top = self.location()
        if not isinstance(doc, dict):
            raise InvalidDataError(f"expected the document to be a JSON object, got {_kind(doc)}", top)
        fmt = doc.get("format", FORMAT)
        if fmt != FORMAT:
            raise UnsupportedFormatError(
                f"unsupported format {orjson.dumps(fmt).decode()[:60]}; this reader handles {FORMAT!r}",
                self.location(field="format"),
            )
        version = doc.get("version", VERSION)
        if not _is_number(version) or version != int(version):
            shown = repr(version) if _is_number(version) else _kind(version)
            raise InvalidDataError(f"expected an integer version, got {shown}", self.location(field="version"))
        if version > VERSION:
            raise UnsupportedFormatError(
                f"version {version:g} is newer than this quatanim reads (up to {VERSION}); upgrade quatanim",
                self.location(field="version"),
            )
        if version < 1:
            raise UnsupportedFormatError(f"unknown version {version:g} (known: 1)", self.location(field="version"))
        _unknown_keys(doc, _DOCUMENT_KEYS, top)
        tcps = doc.get("time_codes_per_second", 24)
        if not _is_number(tcps) or not (tcps > 0 and np.isfinite(tcps)):
            shown = f"{tcps!r}" if _is_number(tcps) else _kind(tcps)
            raise InvalidDataError(
                f"expected a number > 0, got {shown}", self.location(field="time_codes_per_second")
            )
        order = doc.get("quaternion_order", "wxyz")
        if order not in QUATERNION_ORDERS:
            raise InvalidDataError(
                f"expected 'wxyz' or 'xyzw', got {order!r}" if isinstance(order, str) else f"expected a string, got {_kind(order)}",
                self.location(field="quaternion_order"),
            )
        metadata = doc.get("metadata", {})
        if not isinstance(metadata, dict):
            raise InvalidDataError(f"expected an object, got {_kind(metadata)}", self.location(field="metadata"))
        if "tracks" not in doc:
            raise InvalidDataError("missing the required key 'tracks'", top)
        tracks = doc["tracks"]
        if not isinstance(tracks, list):
            raise InvalidDataError(f"expected an array, got {_kind(tracks)}", self.location(field="tracks"))
        seen: set[str] = set()
        parsed = []
        for index, entry in enumerate(tracks):
            track = self.track(entry, index, order)
            if track.name in seen:
                raise InvalidDataError(f"duplicate track name (track {index})", self.location(track=track.name))
            seen.add(track.name)
            parsed.append(track)
        return Animation(parsed, float(tcps), metadata, source={"format": "json", "quaternion_order": order})

    def track(self, entry: Any, index: int, order: str) -> Track:
        where = self.location(field=f"tracks[{index}]")
        if not isinstance(entry, dict):
            raise InvalidDataError(f"expected a track object, got {_kind(entry)}", where)
        name = entry.get("name")
        if not isinstance(name, str) or not name:
            got = "no name" if name is None else ("an empty name" if name == "" else _kind(name))
            raise InvalidDataError(f"expected a non-empty string `name`, got {got}", where)
        _unknown_keys(entry, _TRACK_KEYS, self.location(track=name))
        if "times" not in entry:
            raise InvalidDataError("missing the required key 'times'", self.location(track=name))
        times = self.number_array(entry["times"], None, "times", name)
        rotations = translations = None
        if "rotations" in entry and "euler" in entry:
            raise InvalidDataError("give either 'rotations' or 'euler', not both", self.location(track=name))
        if "rotations" in entry:
            rotations = self.number_array(entry["rotations"], 4, "rotations", name)
            if order == "xyzw":
                rotations = rotations[:, _WXYZ_FROM_XYZW]
        elif "euler" in entry:
            rotations = self.euler(entry["euler"], name)
        if "translations" in entry:
            translations = self.number_array(entry["translations"], 3, "translations", name)
        scales = self.number_array(entry["scales"], 3, "scales", name) if "scales" in entry else None
        metadata = entry.get("metadata", {})
        if not isinstance(metadata, dict):
            raise InvalidDataError(f"expected an object, got {_kind(metadata)}", self.location(track=name, field="metadata"))
        source = {}
        if "interpolation" in entry:
            value = entry["interpolation"]
            if value not in INTERPOLATIONS:
                shown = repr(value) if isinstance(value, str) else _kind(value)
                raise InvalidDataError(f"expected one of {', '.join(map(repr, INTERPOLATIONS))}, got {shown}",
                                       self.location(track=name, field="interpolation"))
            source["interpolation"] = value
        try:
            return Track(name, times, rotations, translations, metadata, source, scales=scales)
        except QuatanimError as exc:
            raise exc.at(path=self.path, track=name) from None

    def euler(self, spec: Any, name: str) -> np.ndarray:
        from .. import euler

        where = self.location(track=name, field="euler")
        if not isinstance(spec, dict):
            raise InvalidDataError(f"expected an object, got {_kind(spec)}", where)
        _unknown_keys(spec, _EULER_KEYS, where)
        order = spec.get("order")
        if not isinstance(order, str) or not euler.is_valid_sequence(order):
            raise InvalidDataError(
                f"expected an axis order such as 'XYZ' (intrinsic) or 'xyz' (extrinsic), got {order!r}",
                self.location(track=name, field="euler.order"),
            )
        degrees = spec.get("degrees", False)
        if not isinstance(degrees, bool):
            raise InvalidDataError(f"expected true or false, got {_kind(degrees)}", self.location(track=name, field="euler.degrees"))
        if "angles" not in spec:
            raise InvalidDataError("missing the required key 'angles'", where)
        angles = self.number_array(spec["angles"], 3, "euler.angles", name)
        finite = np.isfinite(angles).all(axis=1)
        if not finite.all():
            key = int(np.flatnonzero(~finite)[0])
            raise InvalidDataError("expected finite angles", self.location(track=name, key=key, field="euler.angles"))
        return euler.from_euler(angles, order, degrees=degrees)


def loads(data: bytes, path: str = "<string>") -> Animation:
    """Parse a quatanim JSON document from bytes."""
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]  # Editors on Windows add a UTF-8 byte order mark.
    may_have_bools = _may_have_bools(data)
    try:
        doc = orjson.loads(data)
    except orjson.JSONDecodeError as exc:
        raise _syntax_error(exc, data, path) from None
    _refuse_duplicate_keys(data, doc, path)
    del data  # the parsed document is all we need; free the raw bytes early
    return _Reader(may_have_bools, path).document(doc)


_SCHEMA_KEYS = tuple(dict.fromkeys(_DOCUMENT_KEYS + _TRACK_KEYS + _EULER_KEYS))
_KEY_TOKEN = re.compile(rb'"(' + b"|".join(k.encode() for k in _SCHEMA_KEYS) + rb')"\s*:')


def _schema_key_counts(doc: Any) -> Counter:
    """How often each schema key occurs as a key in the parsed document, at any depth."""
    counts: Counter = Counter()
    stack = [doc]
    while stack:
        node = stack.pop()
        if isinstance(node, dict):
            counts.update(k for k in node if k in _SCHEMA_KEYS)
            stack.extend(v for v in node.values() if isinstance(v, (dict, list)))
        elif isinstance(node, list) and node and not _numeric_rows(node):
            stack.extend(v for v in node if isinstance(v, (dict, list)))
    return counts


def _numeric_rows(node: list) -> bool:
    """A list of numbers, or of lists of numbers: key data, where no object can hide.

    Judged by the first element; anything else in such a list is refused later
    by the type checks, so skipping it here loses nothing.
    """
    first = node[0]
    if isinstance(first, list):
        return bool(first) and _is_number(first[0])
    return _is_number(first)


def _refuse_duplicate_keys(data: bytes, doc: Any, path: str) -> None:
    """Refuse an object with a repeated key: JSON parsers keep one value and drop the other.

    Cheap first: the schema's keys are counted in the raw bytes and in the parsed
    document. Only when the counts differ (a repeated key, or such a word inside a
    string) does a strict second parse confirm it and name the key.
    """
    if Counter(m.group(1).decode() for m in _KEY_TOKEN.finditer(data)) == _schema_key_counts(doc):
        return

    def pairs(items: list[tuple[str, Any]]) -> dict:
        seen = set()
        for key, _ in items:
            if key in seen:
                owner = next((v for k, v in items if k == "name" and isinstance(v, str)), None)
                raise InvalidDataError(f"the key {key!r} appears twice in one object; only one value would be kept",
                                       Location(path=path, track=owner))
            seen.add(key)
        return dict(items)

    import json

    json.loads(data, object_pairs_hook=pairs)


def _syntax_error(exc: orjson.JSONDecodeError, data: bytes, path: str) -> InvalidDataError:
    message = exc.msg
    if not data.strip():
        message = "the file is empty"
    elif "utf-8" in message.lower() or "unicode" in message.lower():
        message = "the file is not valid UTF-8 text"
    return InvalidDataError(f"invalid JSON: {message}", Location(path=path, line=exc.lineno, column=exc.colno))


def read(path: str) -> Animation:
    """Read a quatanim JSON file."""
    try:
        with open(path, "rb") as handle:
            # Handed straight to loads, which drops the bytes once parsed.
            return loads(handle.read(), path)
    except OSError as exc:
        raise InvalidDataError(f"cannot read: {exc.strerror or exc}", Location(path=path)) from None


def _array(values: np.ndarray) -> bytes:
    return orjson.dumps(np.ascontiguousarray(values, dtype=np.float64), option=_NUMPY)


def _track_fields(track: Track, order: str, rotation_format: str | None) -> list[tuple[str, bytes]]:
    fields = [("name", orjson.dumps(track.name)), ("times", _array(track.times))]
    if track.rotations is not None:
        if rotation_format is not None:
            from .. import euler

            seq, degrees = euler.parse_rotation_format(rotation_format)
            angles = euler.unwrap(euler.to_euler(track.rotations, seq, degrees=degrees, warn=False), seq, degrees=degrees)
            body = b'{"order": %s, "degrees": %s, "angles": %s}' % (
                orjson.dumps(seq), b"true" if degrees else b"false", _array(angles))
            fields.append(("euler", body))
        else:
            rotations = track.rotations[:, _XYZW_FROM_WXYZ] if order == "xyzw" else track.rotations
            fields.append(("rotations", _array(rotations)))
    if track.translations is not None:
        fields.append(("translations", _array(track.translations)))
    if track.scales is not None:
        fields.append(("scales", _array(track.scales)))
    if track.source.get("interpolation") in INTERPOLATIONS:
        fields.append(("interpolation", orjson.dumps(track.source["interpolation"])))
    if track.metadata:
        fields.append(("metadata", orjson.dumps(track.metadata)))
    return fields


def _chunks(animation: Animation, rotation_format: str | None) -> Iterator[bytes]:
    order = animation.source.get("quaternion_order", "wxyz")
    head = [
        ("format", orjson.dumps(FORMAT)),
        ("version", orjson.dumps(VERSION)),
        ("time_codes_per_second", orjson.dumps(animation.time_codes_per_second)),
        ("quaternion_order", orjson.dumps(order)),
    ]
    if animation.metadata:
        head.append(("metadata", orjson.dumps(animation.metadata)))
    yield b"{\n"
    for key, value in head:
        yield b'  "%s": %s,\n' % (key.encode(), value)
    if not animation.tracks:
        yield b'  "tracks": []\n}\n'
        return
    yield b'  "tracks": [\n'
    for index, track in enumerate(animation.tracks):
        yield b"    {\n"
        fields = _track_fields(track, order, rotation_format)
        for number, (key, value) in enumerate(fields):
            yield b'      "%s": ' % key.encode()
            yield value
            yield b",\n" if number < len(fields) - 1 else b"\n"
        yield b"    },\n" if index < len(animation.tracks) - 1 else b"    }\n"
    yield b"  ]\n}\n"


def dumps(animation: Animation, rotation_format: str | None = None) -> bytes:
    """Serialize to a quatanim JSON document (bytes, UTF-8, ending in a newline).

    The layout is one field per line and one array per line: readable in a
    diff, compact for large curves. Floats are written with the shortest digits
    that round-trip exactly, so the output is byte-identical for equal input.
    The quaternion order is the one the animation was read with (``wxyz`` by
    default). With `rotation_format` such as ``'euler:XYZ'`` (or
    ``'euler:XYZ:radians'``), rotations are written as unwrapped Euler angles.
    """
    return b"".join(_chunks(animation, rotation_format))


def write(animation: Animation, path: str, rotation_format: str | None = None) -> None:
    """Write a quatanim JSON file at `path`."""
    with open(path, "wb") as handle:
        # Piece by piece: a large curve is never held twice in memory.
        for chunk in _chunks(animation, rotation_format):
            handle.write(chunk)
