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

Large key arrays are parsed from the bytes straight into float64 arrays
(:mod:`quatanim.io.jsonarrays`), never held as Python floats, under the same
strict rules. A repeated key anywhere in the document is refused with its line
and column. The writer streams: given a
:class:`~quatanim.resampled.ResampledAnimation`, it evaluates and writes each
field block by block, with the same bytes as a whole resample.
"""

from __future__ import annotations

import re
from importlib import resources
from itertools import chain
from typing import Any, NamedTuple
from collections.abc import Callable, Iterable, Iterator, Mapping

import numpy as np
import orjson

from . import jsonarrays
from .. import quat
from ..choices import REDUCE_METHODS
from ..errors import InvalidDataError, Location, QuatanimError, UnsupportedFormatError
from ..model import Animation, Track
from ..resampled import BLOCK, ResampledAnimation, ResampledTrack, nonfinite_error

__all__ = ["FORMAT", "STREAMS", "VERSION", "dumps", "loads", "read", "schema", "write"]

FORMAT = "quatanim"
VERSION = 1
QUATERNION_ORDERS = ("wxyz", "xyzw")

#: The smallest rate whose reciprocal (seconds per time code) is a finite float64.
_MIN_RATE = 1.0 / float(np.finfo(np.float64).max)

_DOCUMENT_KEYS = ("format", "version", "time_codes_per_second", "quaternion_order", "tracks", "metadata")
_TRACK_KEYS = ("name", "times", "rotations", "translations", "scales", "euler", "interpolation", "metadata",
               "angular_velocities")  # derived output (rad/s per sample), ignored on reading
# A track's own interpolation (written by `quatanim reduce`): resample's default method for it.
INTERPOLATIONS = REDUCE_METHODS
_EULER_KEYS = ("order", "degrees", "angles")
_WXYZ_FROM_XYZW = [3, 0, 1, 2]
_XYZW_FROM_WXYZ = [1, 2, 3, 0]
_NUMPY = orjson.OPT_SERIALIZE_NUMPY

#: The writer takes a :class:`~quatanim.resampled.ResampledAnimation` and streams it.
STREAMS = True
#: Bytes of text gathered before each write (a small document is written at once).
_WRITE_BYTES = 1 << 20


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
    return _spells(data, b"true", 2) or _spells(data, b"false", 0)


def _spells(data: bytes, word: bytes, rare: int, tries: int = 16) -> bool:
    """Whether `word` occurs in `data`, found through its letter ``word[rare]``, which numbers never hold.

    A one-byte search (memchr) skips the numbers that fill a key file many
    times faster than a search for the whole word; after `tries` occurrences of
    the letter elsewhere (text in names and metadata) the whole word is searched.
    """
    letter = word[rare:rare + 1]
    position = data.find(letter)
    for _ in range(tries):
        if position < 0:
            return False
        if data.startswith(word, position - rare):
            return True
        position = data.find(letter, position + 1)
    return position >= 0 and word in data[max(0, position - rare):]


class _Keys(NamedTuple):
    """One track's fields as read, before the checks of :class:`~quatanim.model.Track`."""

    name: str
    times: np.ndarray
    rotations: np.ndarray | None
    translations: np.ndarray | None
    scales: np.ndarray | None
    metadata: dict
    source: dict


#: Documents with at most this many keys in all are checked in one numpy pass over every track
#: (many small tracks: per-track checks would cost more than the numbers); larger ones track by track,
#: which copies one track at a time instead of all of them at once.
_AT_ONCE_KEYS = 65_536


def _validated_at_once(parsed: list[_Keys]) -> list[Track] | None:
    """Every track of `parsed`, checked as :class:`~quatanim.model.Track` checks each; None if any is at fault.

    The checks run on the concatenation of every track's arrays: finite,
    strictly increasing times with a finite span; at least one channel per
    track, each finite with one row per key; nonzero rotations, normalized as
    ``Track`` does it (row by row: the same bits); translation and scale steps
    that do not overflow. Where anything fails, the caller builds the tracks
    one by one, which names the first fault exactly.
    """
    counts = [len(keys.times) for keys in parsed]
    if not parsed or not all(counts):
        return None
    if not all(keys.rotations is not None or keys.translations is not None or keys.scales is not None
               for keys in parsed):
        return None  # a track without a channel: Track names the fault
    runs = _Runs(counts)
    times = _block([keys.times for keys in parsed], runs, None)
    channels: dict[str, list[np.ndarray | None]] = {}
    for field, width in (("rotations", 4), ("translations", 3), ("scales", 3)):
        block = _block([getattr(keys, field) for keys in parsed], runs, width)
        if block is None:
            return None
        channels[field] = block
    normalized = _normalized(channels["rotations"])
    if times is None or normalized is None:
        return None
    rotations, norms = normalized
    tracks = []
    for index, keys in enumerate(parsed):
        track = Track._from_validated(keys.name, times[index], rotations[index],  # type: ignore[arg-type]
                                      channels["translations"][index], norms[index], channels["scales"][index])
        track.metadata, track.source = dict(keys.metadata), dict(keys.source)
        tracks.append(track)
    return tracks


Parts = list[np.ndarray | None]


class _Runs:
    """Where each track's keys lie in a concatenation of all of them (every track has `counts[j]` keys)."""

    def __init__(self, counts: list[int]):
        self.counts = counts
        ends = np.cumsum(counts)
        self.ends = ends.tolist()
        self.starts = (ends - counts).tolist()
        self.seams = ends[:-1] - 1  # the steps from one track's last key to the next one's first


def _normalized(rotations: Parts) -> tuple[Parts, Parts] | None:
    """Each track's unit rotations and their norms (None where it has none), normalized in one pass as
    :class:`~quatanim.model.Track` normalizes each; None if any is too small to normalize."""
    norms: Parts = [None] * len(rotations)
    if all(part is None for part in rotations):
        return rotations, norms
    unit, all_norms = quat.scaled_unit(np.concatenate([part for part in rotations if part is not None]))
    if not (all_norms >= quat.MIN_NORM).all():
        return None
    units: Parts = list(rotations)
    start = 0
    for index, part in enumerate(rotations):
        if part is not None:
            stop = start + part.shape[0]
            units[index], norms[index] = unit[start:stop], all_norms[start:stop]
            start = stop
    return units, norms


def _block(values: Parts, runs: _Runs, width: int | None) -> Parts | None:
    """Fresh copies of one field of every track (None where a track lacks it), checked in one pass over their
    concatenation: one finite row per key, and times strictly increasing with a finite span, or vector steps
    that do not overflow. None if any check fails."""
    if all(v is None for v in values):
        return list(values)
    if any(v is None for v in values):
        # Some tracks lack the field: a concatenation of the others, in runs of their own.
        present = [(v, n) for v, n in zip(values, runs.counts, strict=True) if v is not None]
        checked = _block([v for v, _ in present], _Runs([n for _, n in present]), width)
        if checked is None:
            return None
        parts = iter(checked)
        return [None if v is None else next(parts) for v in values]
    for v, n in zip(values, runs.counts, strict=True):
        if v.shape != ((n,) if width is None else (n, width)):  # type: ignore[union-attr]
            return None  # a row count the caller explains
    block: np.ndarray = np.concatenate(values)  # type: ignore[arg-type]
    if not (np.isfinite(block).all() and _steps_hold(block, runs, width)):
        return None
    return [block[start:end] for start, end in zip(runs.starts, runs.ends, strict=True)]


def _steps_hold(block: np.ndarray, runs: _Runs, width: int | None) -> bool:
    """Times: strictly increasing within each track, with a finite span; vectors (width 3): finite steps."""
    if width not in (None, 3):
        return True
    with np.errstate(over="ignore", invalid="ignore"):
        steps = np.diff(block, axis=0)
        good = steps > 0 if width is None else np.isfinite(steps)
        good[runs.seams] = True  # from one track's last key to the next one's first: no step of either
        if width is None and not np.isfinite(block[np.array(runs.ends) - 1] - block[runs.starts]).all():
            return False
    return bool(good.all())


class _Reader:
    """One document's parse, remembering whether it can contain booleans."""

    def __init__(self, may_have_bools: bool, path: str):
        self.path = path
        self.may_have_bools = may_have_bools

    def location(self, **where) -> Location:
        return Location(path=self.path, **where)

    def number_array(self, value: Any, width: int | None, field: str, track: str) -> np.ndarray:
        """`value` as float64 of shape (N,) or (N, width), or the first offending entry."""
        if isinstance(value, np.ndarray):  # parsed from the bytes already, rows checked (see jsonarrays)
            return value
        if not isinstance(value, list):
            raise InvalidDataError(f"expected an array, got {_kind(value)}", self.location(track=track, field=field))
        if not value:
            return np.empty((0,) if width is None else (0, width))
        try:
            arr = np.array(value)
        except (ValueError, OverflowError):
            arr = np.empty(0, dtype=object)
        expected = (len(value),) if width is None else (len(value), width)
        ok = arr.dtype.kind in "if" and arr.shape == expected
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

    def document(self, doc: Any) -> Animation:  # noqa: C901 - one check per top-level key, in the schema's order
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
        if not np.isfinite(1.0 / tcps):  # a time code longer than float64 holds: every step overflows
            raise InvalidDataError(
                f"expected a rate whose reciprocal is finite (at least {_MIN_RATE:g}), got {tcps!r}",
                self.location(field="time_codes_per_second"),
            )
        order = doc.get("quaternion_order", "wxyz")
        if order not in QUATERNION_ORDERS:
            raise InvalidDataError(
                f"expected 'wxyz' or 'xyzw', got {order!r}" if isinstance(order, str)
                else f"expected a string, got {_kind(order)}",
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
        parsed: list[_Keys] = []
        try:
            for index, entry in enumerate(tracks):
                keys = self.track(entry, index, order)
                parsed.append(keys)
                if keys.name in seen:
                    raise InvalidDataError(f"duplicate track name (track {index})", self.location(track=keys.name))
                seen.add(keys.name)
        except QuatanimError:
            self.tracks(parsed)  # the keys of an earlier track may be at fault first, as one by one
            raise
        return Animation(self.tracks(parsed), float(tcps), metadata,
                         source={"format": "json", "quaternion_order": order})

    def tracks(self, parsed: list[_Keys]) -> list[Track]:
        """The Tracks of `parsed`, checked all at once when small, else (or to name a fault) one by one."""
        if sum(len(keys.times) for keys in parsed) <= _AT_ONCE_KEYS:
            tracks = _validated_at_once(parsed)
            if tracks is not None:
                return tracks
        built = []
        for keys in parsed:
            try:
                built.append(Track(keys.name, keys.times, keys.rotations, keys.translations, keys.metadata,
                                   keys.source, scales=keys.scales))
            except QuatanimError as exc:
                raise exc.at(path=self.path, track=keys.name) from None
        return built

    def track(self, entry: Any, index: int, order: str) -> _Keys:  # noqa: C901 - one check per track key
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
            raise InvalidDataError(f"expected an object, got {_kind(metadata)}",
                                   self.location(track=name, field="metadata"))
        source = {}
        if "interpolation" in entry:
            value = entry["interpolation"]
            if value not in INTERPOLATIONS:
                shown = repr(value) if isinstance(value, str) else _kind(value)
                raise InvalidDataError(f"expected one of {', '.join(map(repr, INTERPOLATIONS))}, got {shown}",
                                       self.location(track=name, field="interpolation"))
            source["interpolation"] = value
        return _Keys(name, times, rotations, translations, scales, metadata, source)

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
            raise InvalidDataError(f"expected true or false, got {_kind(degrees)}",
                                   self.location(track=name, field="euler.degrees"))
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
    return _load([data], path)


def _load(holder: list[bytes], path: str) -> Animation:
    """:func:`loads` of ``holder[0]``, which is dropped once parsed so that its memory is freed."""
    data = holder.pop()
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]  # Editors on Windows add a UTF-8 byte order mark.
    doc, rest, cuts = _parse(data, path)
    may_have_bools = _may_have_bools(rest)  # the cut arrays hold numbers only
    _refuse_repeated_keys(rest, doc, data, cuts, path)
    del data, rest  # the parsed document is all we need; free the raw bytes early
    return _Reader(may_have_bools, path).document(doc)


def _parse(data: bytes, path: str) -> tuple[Any, bytes, list[jsonarrays.Cut]]:
    """The document, the text orjson parsed (`data` less its cut-out arrays) and the cuts."""
    split = jsonarrays.split(data)
    if split is not None:
        rest, cuts = split
        try:
            doc = orjson.loads(rest)
        except orjson.JSONDecodeError:
            doc = None
        if doc is not None and _put_back(doc, cuts):
            return doc, rest, cuts
        del rest, cuts, split
    try:
        return orjson.loads(data), data, []
    except orjson.JSONDecodeError as exc:
        raise _syntax_error(exc, data, path) from None


def _put_back(doc: Any, cuts: list[jsonarrays.Cut]) -> bool:
    """Put each cut array back in its track field; False unless every one sits where the schema puts it."""
    markers = {cut.marker: cut for cut in cuts}
    placed = 0
    tracks = doc.get("tracks") if isinstance(doc, dict) else None
    for entry in tracks if isinstance(tracks, list) else ():
        if not isinstance(entry, dict):
            continue
        spec = entry.get("euler")
        slots = [(entry, name) for name in ("times", "rotations", *Track.VECTOR_CHANNELS)]
        slots += [(spec, "angles")] if isinstance(spec, dict) else []
        for owner, name in slots:
            value = owner.get(name)
            cut = markers.get(value) if isinstance(value, str) else None
            if cut is not None and cut.field == name:
                owner[name] = cut.values
                placed += 1
    return placed == len(cuts)


def _pair_count(doc: Any) -> int:
    """How many key-value pairs the parsed document holds, in every object at any depth.

    Lists of numbers (key data, where no object can hide) are judged by their
    first element and skipped. Skipping can only undercount, which makes the
    caller run the strict check, never miss a repeated key.
    """
    count = 0
    stack = [doc]
    while stack:
        node = stack.pop()
        if isinstance(node, dict):
            count += len(node)
            stack.extend(v for v in node.values() if isinstance(v, (dict, list)))
        elif isinstance(node, list) and node and not _numeric_rows(node):
            stack.extend(v for v in node if isinstance(v, (dict, list)))
    return count


def _numeric_rows(node: list) -> bool:
    first = node[0]
    if isinstance(first, list):
        return bool(first) and _is_number(first[0])
    return _is_number(first)


def _refuse_repeated_keys(text: bytes, doc: Any, data: bytes, cuts: list[jsonarrays.Cut], path: str) -> None:
    """Refuse an object anywhere in the document with a repeated key: parsers keep one value and drop the other.

    Cheap first: every pair of every object has its own colon outside strings,
    so if `text` holds no more colons than the parsed document holds pairs, no
    pair was dropped. Otherwise (a repeated key, or a colon inside a string)
    the keys are counted exactly, as strings followed by a colon, in one regex
    pass that takes each string whole. Only a difference is then located, by
    a scan that finds the repeated key's line and column.
    """
    pairs = _pair_count(doc)
    if text.count(b":") <= pairs:
        return
    tokens = _STRING_OR_OTHER.findall(text)
    if len(tokens) - tokens.count(b"") <= pairs:
        return
    del tokens
    found = _first_repeated_key(text)
    if found is None:
        return
    offset, key, owner = found
    shift = 0
    for cut in cuts:  # from the parsed text back to the file's bytes
        if offset < cut.start - shift:
            break
        shift += cut.shrink
    line, column = _line_column(data, offset + shift)
    raise InvalidDataError(f"the key {key!r} appears twice in one object; only one value would be kept",
                           Location(path=path, line=line, column=column, track=owner))


# A whole string, with the colon after it if it is a key; or a run of anything else.
_STRING_OR_OTHER = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"([ \t\r\n]*:)?|[^"]+')
_NUMBER_RUN = re.compile(rb"(?:[-+.0-9eE\s,]+|\[[-+.0-9eE\s,]*\])+")
_TOKEN = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"|[{}\[\],:]')


def _first_repeated_key(text: bytes) -> tuple[int, str, str | None] | None:  # noqa: C901 - a branch per token kind
    """Offset of the first repeated key (innermost object first), the key, and its object's "name"; None if none.

    A plain scan of strings and punctuation with an explicit stack (no
    recursion, so any depth), run only once a repeated key is suspected.
    Numbers, literals and whitespace are skipped by the scan, and inside an
    array so are whole runs of numbers and flat arrays of numbers (key data),
    in one regex match each.
    """
    stack: list[dict | None] = []  # one record per open object, None per open array
    position = 0
    while True:
        if stack and stack[-1] is None:
            run = _NUMBER_RUN.match(text, position)
            position = run.end() if run else position
        match = _TOKEN.search(text, position)
        if match is None:
            return None
        position = match.end()
        token = match.group()
        top = stack[-1] if stack else None
        if token in (b"{", b"["):
            stack.append({"keys": set(), "expect_key": True, "repeat": None, "name": None, "last": None}
                         if token == b"{" else None)
        elif token in (b"}", b"]"):
            if top is not None and top["repeat"] is not None:
                offset, key = top["repeat"]
                return offset, key, top["name"]
            if stack:
                stack.pop()
        elif top is None:
            continue
        elif token == b",":
            top["expect_key"] = True
        elif token == b":":
            top["expect_key"] = False
        elif top["expect_key"]:
            key = orjson.loads(token)
            if key in top["keys"] and top["repeat"] is None:
                top["repeat"] = (match.start(), key)
            top["keys"].add(key)
            top["last"] = key
        elif top["last"] == "name" and top["name"] is None:
            top["name"] = orjson.loads(token)


def _line_column(data: bytes, offset: int) -> tuple[int, int]:
    """1-based line and column (in characters) of byte `offset`, as orjson counts them."""
    line_start = data.rfind(b"\n", 0, offset) + 1
    return data.count(b"\n", 0, offset) + 1, len(data[line_start:offset].decode("utf-8", "replace")) + 1


def invalid_utf8_at(data: bytes) -> tuple[int, int] | None:
    """1-based line and column of the first byte of `data` that is not UTF-8 text, or None if it all is.

    orjson reports a bad byte at 1:1 whatever its place; this finds the place.
    """
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as exc:
        return _line_column(data, exc.start)
    return None


def _syntax_error(exc: orjson.JSONDecodeError, data: bytes, path: str) -> InvalidDataError:
    message, line, column = exc.msg, exc.lineno, exc.colno
    if not data.strip():
        message = "the file is empty"
    elif "utf-8" in message.lower() or "unicode" in message.lower():
        message = "the file is not valid UTF-8 text"
        line, column = invalid_utf8_at(data) or (line, column)
    return InvalidDataError(f"invalid JSON: {message}", Location(path=path, line=line, column=column))


def read(path: str) -> Animation:
    """Read a quatanim JSON file."""
    try:
        with open(path, "rb") as handle:
            # Handed over in a list that the parser empties, so the bytes are freed once parsed.
            return _load([handle.read()], path)
    except OSError as exc:
        raise InvalidDataError(f"cannot read: {exc.strerror or exc}", Location(path=path)) from None


def _array(values: np.ndarray) -> bytes:
    return orjson.dumps(np.ascontiguousarray(values, dtype=np.float64), option=_NUMPY)


def _checked(values: np.ndarray, offset: int, track: str, field: str) -> np.ndarray:
    # orjson writes NaN and infinity as null: refuse them instead of writing a file that cannot be read.
    error = nonfinite_error(values, offset, track, field)
    if error is not None:
        raise error
    return values


def _streamed(blocks: Iterable[np.ndarray], track: str, field: str,
              convert: Callable[[np.ndarray], np.ndarray] | None = None) -> Iterator[bytes | memoryview]:
    """One JSON array from consecutive blocks of rows, byte-identical to `_array` of their concatenation."""
    yield b"["
    offset = 0
    for block in blocks:
        _checked(block, offset, track, field)
        # Serialized BLOCK rows at a time, however large the evaluated block: the text stays small.
        for low in range(0, block.shape[0], BLOCK):
            values = block[low:low + BLOCK]
            body = memoryview(_array(values if convert is None else convert(values)))
            if offset:
                yield b","
            yield body[1:-1]  # the rows without their brackets, not copied
            offset += values.shape[0]
    yield b"]"


def _whole(values: np.ndarray, track: str, field: str, convert: Callable[[np.ndarray], np.ndarray] | None,
           written: dict[int, tuple[np.ndarray, bytes]]) -> Iterable[bytes | memoryview]:
    """One array held whole (a :class:`~quatanim.model.Track`'s field), as :func:`_streamed` writes it.

    An array of at most :data:`~quatanim.resampled.BLOCK` rows is one block, serialized at once; an
    array already serialized in this document (the grid that every resampled track shares as its
    times) is written again from its text, kept in `written` (by identity, beside the array itself).
    """
    if values.shape[0] > BLOCK:
        return _streamed([values], track, field, convert)
    if convert is None:
        known = written.get(id(values))
        if known is not None and known[0] is values:
            return [known[1]]
    checked = _checked(values, 0, track, field)
    text = _array(checked if convert is None else convert(checked))
    if convert is None:
        written[id(values)] = (values, text)
    return [text]


def _euler_body(rotations: np.ndarray, rotation_format: str) -> bytes:
    from .. import euler

    seq, degrees = euler.parse_rotation_format(rotation_format)
    angles = euler.unwrap(euler.to_euler(rotations, seq, degrees=degrees, warn=False), seq, degrees=degrees)
    return b'{"order": %s, "degrees": %s, "angles": %s}' % (
        orjson.dumps(seq), b"true" if degrees else b"false", _array(angles))


def _reorder(order: str) -> Callable[[np.ndarray], np.ndarray] | None:
    return (lambda rotations: rotations[:, _XYZW_FROM_WXYZ]) if order == "xyzw" else None


def _track_fields(track: Track | ResampledTrack, order: str, rotation_format: str | None,
                  angular_velocities: Mapping[str, np.ndarray] | None = None,
                  written: dict[int, tuple[np.ndarray, bytes]] | None = None,
                  ) -> list[tuple[str, Iterable[bytes | memoryview]]]:
    """The fields of one track, each as pieces of bytes produced when iterated.

    A :class:`ResampledTrack` is evaluated block by block as its fields are
    written, so no field is ever held whole, in arrays or in text. `written`
    holds the arrays of this document serialized so far (see :func:`_whole`).
    """
    channels = track.channels if isinstance(track, ResampledTrack) else [
        c for c in ("rotations", *Track.VECTOR_CHANNELS) if getattr(track, c) is not None]

    Convert = Callable[[np.ndarray], np.ndarray]

    def field(name: str, convert: Convert | None = None) -> Iterable[bytes | memoryview]:
        if isinstance(track, ResampledTrack):
            return _streamed(track.blocks(name), track.name, name, convert)
        return _whole(getattr(track, name), track.name, name, convert, {} if written is None else written)

    fields: list[tuple[str, Iterable[bytes | memoryview]]] = [
        ("name", [orjson.dumps(track.name)]), ("times", field("times"))]
    if "rotations" in channels:
        if rotation_format is not None:
            # Unwrapping is sequential over the whole curve: this one field is built in memory.
            rotations = (np.concatenate(list(track.blocks("rotations"))) if isinstance(track, ResampledTrack)
                         else np.asarray(track.rotations))
            fields.append(("euler", [_euler_body(_checked(rotations, 0, track.name, "rotations"), rotation_format)]))
        else:
            fields.append(("rotations", field("rotations", _reorder(order))))
    fields += [(name, field(name)) for name in Track.VECTOR_CHANNELS if name in channels]
    if angular_velocities and track.name in angular_velocities:
        fields.append(("angular_velocities", _streamed([angular_velocities[track.name]], track.name,
                                                       "angular_velocities")))
    if track.source.get("interpolation") in INTERPOLATIONS:
        fields.append(("interpolation", [orjson.dumps(track.source["interpolation"])]))
    if track.metadata:
        fields.append(("metadata", [orjson.dumps(track.metadata)]))
    return fields


def _chunks(animation: Animation | ResampledAnimation, rotation_format: str | None,
            angular_velocities: Mapping[str, np.ndarray] | None = None) -> Iterator[bytes | memoryview]:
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
    tracks: tuple[Track | ResampledTrack, ...] = animation.tracks
    written: dict[int, tuple[np.ndarray, bytes]] = {}
    for index, track in enumerate(tracks):
        yield b"    {\n"
        fields = _track_fields(track, order, rotation_format, angular_velocities, written)
        for number, (key, pieces) in enumerate(fields):
            yield b'      "%s": ' % key.encode()
            yield from pieces
            yield b",\n" if number < len(fields) - 1 else b"\n"
        yield b"    },\n" if index < len(animation.tracks) - 1 else b"    }\n"
    yield b"  ]\n}\n"


def dumps(animation: Animation | ResampledAnimation, rotation_format: str | None = None,
          angular_velocities: Mapping[str, np.ndarray] | None = None) -> bytes:
    """Serialize to a quatanim JSON document (bytes, UTF-8, ending in a newline).

    The layout is one field per line and one array per line: readable in a
    diff, compact for large curves. Floats are written with the shortest digits
    that round-trip exactly, so the output is byte-identical for equal input.
    The quaternion order is the one the animation was read with (``wxyz`` by
    default). With `rotation_format` such as ``'euler:XYZ'`` (or
    ``'euler:XYZ:radians'``), rotations are written as unwrapped Euler angles.
    With `angular_velocities` (track name -> (M, 3) rad/s, as from
    :meth:`Animation.angular_velocities`), those tracks get an
    ``"angular_velocities"`` field, one vector per sample.
    """
    return b"".join(_chunks(animation, rotation_format, angular_velocities))


def write(animation: Animation | ResampledAnimation, path: str, rotation_format: str | None = None,
          angular_velocities: Mapping[str, np.ndarray] | None = None) -> None:
    """Write a quatanim JSON file at `path`.

    `animation` may be a :class:`~quatanim.resampled.ResampledAnimation`: it is
    then evaluated and written block by block, so memory does not grow with the
    number of samples. The bytes are the same either way.
    """
    with open(path, "wb") as handle:
        # Piece by piece as produced, gathered into writes of about _WRITE_BYTES: no field is ever held
        # whole, in arrays or in text, and a small document is one system call, not one per array.
        pending: list[bytes | memoryview] = []
        size = 0
        for chunk in _chunks(animation, rotation_format, angular_velocities):
            pending.append(chunk)
            size += len(chunk)
            if size >= _WRITE_BYTES:
                handle.write(b"".join(pending))
                pending, size = [], 0
        handle.write(b"".join(pending))
