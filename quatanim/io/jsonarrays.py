"""Large number arrays of a quatanim JSON document, read from the bytes into float64 arrays.

Parsing a whole document with orjson turns every number into a Python float
inside a Python list: about 32 bytes and 0.4 µs per number once the lists are
converted, and a peak of six times the file's size. Here the key arrays
(``times``, ``rotations``, ``translations``, ``scales``, ``euler.angles``) of
at least :data:`MIN_BYTES` bytes are cut out of the text and parsed a
megabyte at a time, straight into a preallocated float64 array; the rest of
the document, now small, goes to orjson with one marker string in place of
each array.

Nothing is accepted here that orjson would refuse: a piece is parsed only if
it holds nothing but JSON number characters, commas, brackets and whitespace,
its brackets and commas form exactly the expected rows, and orjson itself
parses its numbers (so NaN, Infinity, 1e400, leading zeros and booleans are
refused exactly as elsewhere). Anything else returns None and the caller
parses the whole document the ordinary way, which finds and reports the
problem with its line and column.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import orjson

__all__ = ["MIN_BYTES", "Cut", "split"]

#: Arrays shorter than this stay in the document: orjson handles them faster than a cut would.
MIN_BYTES = 1 << 16
#: Bytes of array text parsed at once (bounds the Python floats alive at any time).
_PIECE = 1 << 20

_FIELDS = {b"times": None, b"rotations": 4, b"translations": 3, b"scales": 3, b"angles": 3}
_FIELD = re.compile(rb'"(times|rotations|translations|scales|angles)"[ \t\r\n]*:[ \t\r\n]*\[')
_END_OF_ROWS = re.compile(rb"\][ \t\r\n]*\]")
_OTHER_VALUES = (b'"', b"{", b"t", b"f", b"n")
_NOT_STRUCTURE = bytes(sorted(set(range(256)) - set(b"[],")))
_BRACKETS_AS_SPACES = bytes.maketrans(b"[]", b"  ")
# A string holding a NUL can only be spelled \u0000 in JSON: a text without that spelling
# cannot contain a marker, so every marker found after parsing is one of ours.
_NUL = b"\\u0000"
_MARKER = b'"\\u0000quatanim:%d"'


@dataclass(frozen=True)
class Cut:
    """Where an array was cut out: its field, its byte span in the original text, and its values."""

    field: str
    start: int
    end: int
    values: np.ndarray
    index: int

    @property
    def marker(self) -> str:
        """The string that stands for this array in the parsed rest of the document."""
        return f"\0quatanim:{self.index}"

    @property
    def shrink(self) -> int:
        """How many bytes shorter the rest is than the original text, at this cut."""
        return (self.end - self.start) - len(_MARKER % self.index)


def _parsed_at(data: bytes, start: int, width: int | None) -> tuple[int, np.ndarray | None]:
    """The end of the array literal opening at `start`, and its numbers if it is large and certainly valid.

    Returns ``(end, None)`` for an array below :data:`MIN_BYTES` (left to orjson; `end`
    is then only a position where the search for the next field may resume, at or after
    the array's end if it holds numbers only), and ``(0, None)`` when the array is large
    but not certainly a valid number array.
    """
    # Numbers hold no quote, so a quote this close ends the array (or shows it is not numbers) before
    # MIN_BYTES: one memchr, where finding the end of rows would take a slower two-byte search.
    quote = data.find(b'"', start, start + MIN_BYTES)
    if quote >= 0:
        return quote, None
    if width is None:
        end = data.find(b"]", start) + 1
        if 0 < end - start < MIN_BYTES:
            return end, None
        return (end, _parse_times(data, start, end)) if end > 0 else (0, None)
    # A compact file first (a fast byte search); if that guess is wrong the structure check fails,
    # and the first "]" followed by "]" across whitespace is tried.
    compact = data.find(b"]]", start) + 2
    for end in _row_ends(data, start, compact):
        if end - start < MIN_BYTES:
            return end, None
        values = _parse_rows(data, start, end, width)
        if values is not None:
            return end, values
    return 0, None


def _row_ends(data: bytes, start: int, compact: int) -> Iterator[int]:
    """Candidate ends of an array of rows: the first "]]", then the first "]" and "]" across whitespace."""
    if compact > start:
        yield compact
    match = _END_OF_ROWS.search(data, start)
    if match is not None and match.end() != compact:
        yield match.end()


def _structure(rows: int, width: int) -> bytes:
    """The brackets and commas of `rows` rows of `width` numbers, in order."""
    row = b"[" + b"," * (width - 1) + b"]"
    return b"[" + (row + b",") * (rows - 1) + row + b"]"


def _numbers(piece: bytes) -> np.ndarray | None:
    """The numbers of a run of comma-separated numbers (brackets counting as spaces), or None."""
    # Besides numbers, JSON values start with one of these; brackets are blanked below.
    if any(c in piece for c in _OTHER_VALUES):
        return None
    try:
        values = np.array(orjson.loads(b"[" + piece.translate(_BRACKETS_AS_SPACES) + b"]"))
    except (orjson.JSONDecodeError, ValueError, OverflowError):
        return None  # not numbers, or numbers orjson refuses (1e400): the whole parse reports it
    return values if values.ndim == 1 and values.dtype.kind in "if" else None


def _pieces(data: bytes, start: int, end: int) -> Iterator[tuple[bytes, bool, bool]]:
    """``data[start:end]`` in pieces of about :data:`_PIECE` bytes, cut at commas (dropped); first/last flags."""
    low = start
    while low < end:
        high = data.find(b",", min(low + _PIECE, end), end)
        high = end if high < 0 else high
        yield data[low:high], low == start, high == end
        low = high + 1


def _parse_times(data: bytes, start: int, end: int) -> np.ndarray | None:
    """The numbers of the flat array literal ``data[start:end]``, shape (N,); None if unsure."""
    parts = []
    for piece, first, last in _pieces(data, start, end):
        # Only the literal's own brackets, at its two ends.
        if piece.count(b"[") != first or piece.count(b"]") != last:
            return None
        values = _numbers(piece)
        if values is None:
            return None
        parts.append(values)
    return np.concatenate(parts).astype(np.float64, copy=False)


def _parse_rows(data: bytes, start: int, end: int, width: int) -> np.ndarray | None:
    """The numbers of the array of rows ``data[start:end]``, shape (N, width); None if unsure."""
    rows = data.count(b"[", start, end) - 1
    if rows < 1:
        return None
    expected = _structure(rows, width)
    out = np.empty(rows * width)
    filled = seen = 0
    for piece, _, _ in _pieces(data, start, end):
        structure = piece.translate(None, _NOT_STRUCTURE)
        if structure != expected[seen:seen + len(structure)]:
            return None
        seen += len(structure) + 1  # and the comma the piece ends before
        values = _numbers(piece)
        if values is None or filled + values.shape[0] > out.shape[0]:
            return None
        out[filled:filled + values.shape[0]] = values
        filled += values.shape[0]
    return out.reshape(rows, width) if filled == out.shape[0] and seen == len(expected) + 1 else None


def split(data: bytes) -> tuple[bytes, list[Cut]] | None:
    """Cut the large key arrays out of `data`.

    Returns
    -------
    (rest, cuts) or None
        `rest` is `data` with each cut array replaced by the JSON string
        ``"\\u0000quatanim:<index>"``; None when there is nothing to cut or any
        candidate is not certainly a valid number array (then parse `data` as a whole).
    """
    if len(data) < MIN_BYTES:
        return None
    pieces: list[bytes] = []
    cuts: list[Cut] = []
    position = 0
    match = _FIELD.search(data)
    while match is not None:
        name = match.group(1)
        start = match.end() - 1
        end, values = _parsed_at(data, start, _FIELDS[name])
        if end == 0:
            return None
        if values is not None:
            pieces += [data[position:start], _MARKER % len(cuts)]
            cuts.append(Cut(name.decode(), start, end, values, len(cuts)))
            position = end
        match = _FIELD.search(data, end)
    if not cuts:
        return None
    pieces.append(data[position:])
    # The text between the cuts (numbers never hold a NUL) must not spell one: see _NUL.
    if any(_NUL in piece for piece in pieces[::2]):
        return None
    return b"".join(pieces), cuts
