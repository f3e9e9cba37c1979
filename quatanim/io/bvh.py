"""BVH (Biovision Hierarchy) motion capture, read and written.

::

    HIERARCHY
    ROOT Hips
    {
        OFFSET 0 0 0
        CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
        JOINT Spine
        {
            OFFSET 0 9.9 -1.2
            CHANNELS 3 Zrotation Yrotation Xrotation
            End Site
            {
                OFFSET 0 11.6 -1.4
            }
        }
    }
    MOTION
    Frames: 2
    Frame Time: 0.033333
    0 90 0 10 20 30 1 2 3
    0 91 0 11 21 31 1 2 3

Reading
-------
* Each ``ROOT``/``JOINT`` becomes one :class:`~quatanim.model.Track` named
  after the joint (names must be unique). ``CHANNELS`` lists 3 rotations,
  3 positions or all six, in any order.
* The rotation is the product of the rotation channels in the order listed,
  ``R = R_c1 · R_c2 · R_c3``, acting on column vectors (Biovision's, Blender's
  and MotionBuilder's convention): the intrinsic sequence of those axes in
  :mod:`quatanim.euler`, e.g. ``"ZYX"`` for ``Zrotation Yrotation Xrotation``.
  Angles are in degrees. A joint without rotation channels has no rotations.
  The quaternions are made sign-continuous from frame to frame.
* The translation is the joint's ``OFFSET``, except that an axis with a
  position channel takes that channel's value instead (not the sum: some
  exporters store absolute positions in 6-channel joints).
* Frame ``k`` is at time code ``k``; ``time_codes_per_second`` is
  ``1 / Frame Time``, read as exactly ``n`` when ``Frame Time`` is within
  1e-4 (relative) of ``1/n`` for a whole number ``n`` (``0.016667`` is 60).
* ``animation.source`` holds ``"format": "bvh"``, ``"frames_per_second"``,
  ``"hierarchy"``, a :class:`~quatanim.model.Hierarchy` (parents, OFFSETs as
  ``Joint.offset``, ``Joint.track`` = the joint's name) for the writers of
  other formats, and ``"bvh"``, a :class:`BvhLayout`: the channel list and
  End Sites of every joint and the Frame Time as written, so that BVH → BVH
  keeps the file's layout.

The MOTION numbers are parsed without Python work per value (see
:func:`parse_numbers`).

Writing
-------
BVH needs ``source["hierarchy"]`` and one uniform time grid shared by every
track (resample first; a grid that ends with the end pose as one more, closer
sample, ``keep_end``, is refused with that remedy named). ``quatanim resample``
into BVH therefore ends on the last whole frame; when the clip ends between two
frames it warns (:class:`EndPoseLeftOutWarning`, naming the file and the `end`
that adds one more frame holding the end pose), since BVH's one Frame Time
cannot place a frame at the end itself. Each joint's rotation channels are computed from its
quaternions in the joint's own channel order and unwrapped
(:func:`quatanim.euler.unwrap`) so that no channel jumps by 360°; with a
:class:`BvhLayout` the first frame starts from the Euler triple nearest the
angles the file was read with, so angles beyond ±180° come back as they
were. Numbers are written with the shortest digits that round-trip exactly.
``Frame Time`` is the grid step in seconds (the file's own text when the
rate is unchanged). BVH has no start time: its first frame is at 0, so an
animation whose first frame is elsewhere (a USD clip keyed from time code 1)
is written from frame 0, with a :class:`MovedToFrameZeroWarning` saying where
it started.

Without ``source["bvh"]`` (a skeleton from USD or glTF) the layout is:
roots get ``Xposition Yposition Zposition Zrotation Xrotation Yrotation``;
other joints ``Zrotation Xrotation Yrotation``, with the three positions
first when their translation moves away from their offset; and every leaf
gets an ``End Site`` at its own offset (a last bone as long as the one before).
Joints are written depth-first (each joint followed by its subtree, as the
HIERARCHY text nests them, so the MOTION columns line up with it) whatever
order the hierarchy lists them in, and each joint's channels come from the
track named by its ``Joint.track``. Joint names are the last component of the
hierarchy's path (``/RL_BoneRoot/CC_Base_Hip`` becomes ``CC_Base_Hip``) when
that is unique among the joints, else the whole path without its leading
``/``; whitespace becomes ``_`` (a BVH name is one word), and a name still
taken gets a ``_2``, ``_3``... suffix.

A joint whose track moves in a way its channels cannot express (a
translation away from the OFFSET without position channels, a rotation
without rotation channels, or a scale other than 1) is refused rather than
silently dropped. Scales within ``SCALE_TOLERANCE`` (1e-5) of 1 on every axis
count as 1: that is float32 rounding left by exporters (glTF stores 0.99999988
for 1, RiggedFigure.glb 1.07e-6 off), not a scale. A joint's rest rotation
(``Joint.rotation``) has no place in BVH's HIERARCHY, so a joint without a
rotation track holds it in its rotation channels on every frame; its rest
scale must be 1 like an animated one.
"""

from __future__ import annotations

import math
import re
import warnings
from functools import lru_cache
from dataclasses import dataclass, replace
from collections.abc import Iterator
from typing import Any, NamedTuple

import numpy as np
import orjson
from numpy.typing import NDArray

from ..errors import InvalidDataError, Location, OutputError, QuatanimError, QuatanimWarning
from ..model import Animation, Hierarchy, Joint, Track
from .restpose import has_rest_rotation

__all__ = ["SUFFIXES", "BvhJoint", "BvhLayout", "MovedToFrameZeroWarning", "check_structure", "dumps", "loads",
           "parse_numbers",
           "read", "write"]

SUFFIXES = (".bvh",)

Vector = tuple[float, float, float]

_AXES = "XYZ"
_CHANNEL_NAMES = tuple(f"{axis}{kind}" for kind in ("position", "rotation") for axis in _AXES)
_CHANNEL_SET = frozenset(_CHANNEL_NAMES)
#: Relative distance from 1/n within which a Frame Time means exactly n frames per second.
FRAME_TIME_SNAP = 1e-4
#: Motion blocks are parsed in pieces of about this many bytes: memory stays bounded, and the
#: per-token working arrays stay in the CPU's L2 cache (64 KiB: twice as fast as 256 KiB here).
CHUNK_BYTES = 1 << 16
_DEFAULT_ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
_DEFAULT_ROTATION_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")
_DEFAULT_POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
#: How far from 1 a scale may be and still be written (dropped) as 1: float32 noise, not a scale. Exporters
#: that bake matrices into TRS leave a few dozen float32 steps (6e-8 each) on unscaled joints (RiggedFigure.glb
#: has 1.07e-6); 1e-5 moves a 1 m bone's tip by 10 µm, far below what a skeleton shows, and any real scale
#: (a 1.001 squash or more) is still refused.
SCALE_TOLERANCE = 1e-5
# How far a written channel may drift from what the hierarchy can express (relative to the skeleton's size).
_WRITE_TOLERANCE = 1e-9


@dataclass(frozen=True)
class BvhJoint:
    """One joint's layout in a BVH file (a plain, picklable record).

    Attributes
    ----------
    name : str
        The joint's name, also its track's name.
    channels : tuple of str
        Its CHANNELS in file order, such as ``("Zrotation", "Yrotation", "Xrotation")``.
    end_sites : tuple of (float, float, float)
        OFFSETs of its End Sites (written after its child joints).
    reference_angles : tuple of float
        Its rotation channels in the first frame read, in degrees (empty without
        rotation channels): the writer starts its unwrapping from the Euler triple
        nearest these, so angles beyond ±180° are written back as they were read.
    """

    name: str
    channels: tuple[str, ...]
    end_sites: tuple[Vector, ...] = ()
    reference_angles: tuple[float, ...] = ()

    @property
    def rotation_order(self) -> str:
        """The intrinsic sequence of the rotation channels, e.g. ``"ZYX"`` (empty without rotations)."""
        return "".join(c[0] for c in self.channels if c.endswith("rotation"))


@dataclass(frozen=True)
class BvhLayout:
    """What a BVH file says beyond the tracks, kept in ``Animation.source["bvh"]``.

    Attributes
    ----------
    joints : tuple of BvhJoint
        In the order of ``source["hierarchy"].joints`` (the file's order).
    frame_time : float
        The ``Frame Time`` as written, in seconds (``0.016667``, not 1/60).
    """

    joints: tuple[BvhJoint, ...]
    frame_time: float


class MovedToFrameZeroWarning(QuatanimWarning):
    """The animation's first frame is not at time 0, and BVH frames always start there."""


class EndPoseLeftOutWarning(QuatanimWarning):
    """The clip ends between two frames: BVH's one Frame Time holds whole frames, so its end pose is left out."""


# --------------------------------------------------------------------------- numbers

# Plain decimals (``-12.5``, ``3``, ``.5``) of up to 15 digits are converted in SWAR style
# ("SIMD within a register", as in simdjson's parse_eight_digits): the last 16 bytes of each token
# are read as two little-endian 64-bit words, and a dozen whole-array integer operations on those
# words check, clean and sum the digits of every token at once. Up to 15 digits the mantissa is
# below 2**53, so mantissa / 10**k is one correctly rounded division: exactly float(text)
# (Clinger's fast path).
_WINDOW = 16  # bytes read per token: 15 digits and a dot (a sign may lie before them)
_FAST_DIGITS = 15
_DIGIT, _DOT, _MINUS, _PLUS = 48, 46, 45, 43
_U64 = np.uint64
_ALL_BYTES = 0xFFFFFFFFFFFFFFFF
_ZEROS = _U64(0x3030303030303030)  # eight '0'
_DOTS = _U64(0x2E2E2E2E2E2E2E2E)
_LOW7 = _U64(0x7F7F7F7F7F7F7F7F)
_HIGH_NIBBLES = _U64(0xF0F0F0F0F0F0F0F0)
# Row k: the masks that keep bytes k..15 of a window and turn bytes 0..k-1 into '0' (leading zeros).
_KEEP_FROM = np.array([[(_ALL_BYTES << (8 * min(k, 8))) & _ALL_BYTES, (_ALL_BYTES << (8 * max(k - 8, 0))) & _ALL_BYTES]
                       for k in range(_WINDOW + 1)], dtype=np.uint64)
_ZERO_BEFORE = ~_KEEP_FROM & _ZEROS
_KEEP_FROM_ROWS = _KEEP_FROM.view("V16").ravel()  # one 16-byte item per row: gathered in one pass
_ZERO_BEFORE_ROWS = _ZERO_BEFORE.view("V16").ravel()
# By the float64 exponent of the dot's marker bit (bit 8k + 7 of either word): 1 + the digits after
# the dot (the dot at byte k of the first word has 15 - k, at byte k of the second 7 - k); 0 without one.
_AFTER_DOT = np.zeros((2, 2048), dtype=np.intp)
for _byte in range(8):
    _AFTER_DOT[0, 1023 + 8 * _byte + 7] = 16 - _byte
    _AFTER_DOT[1, 1023 + 8 * _byte + 7] = 8 - _byte
# Indexed by that code (up to 24 when a token has two dots; such tokens are not plain): with f digits
# after the dot, the digits read with the dot as a 0 are integer * 10**(f+1) + rest, and the
# mantissa is that minus integer * 9 * 10**f. Without a dot the divisor exceeds any 16 digits.
_DOT_CODES = 2 * _WINDOW + 1
_DIVISOR = np.array([2**63] + [10 ** (f + 1) for f in range(_WINDOW)] + [1] * (_DOT_CODES - _WINDOW - 1),
                    dtype=np.uint64)
_NINES = np.array([0] + [9 * 10**f for f in range(_WINDOW)] + [0] * (_DOT_CODES - _WINDOW - 1), dtype=np.uint64)
# 10**f, then -10**f for negative tokens (x / -p is exactly -(x / p), -0.0 included).
_SCALE = np.concatenate([[1.0], 10.0 ** np.arange(_WINDOW), np.ones(_DOT_CODES - _WINDOW - 1)])
_SIGNED_SCALE = np.concatenate([_SCALE, -_SCALE])
_NUMBER = re.compile(rb"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")


def _token_bounds(b: NDArray[np.uint8]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Starts and (exclusive) ends of the whitespace-separated tokens of `b`."""
    blank = np.empty(b.size + 2, dtype=bool)
    blank[0] = blank[-1] = True
    np.less_equal(b, 32, out=blank[1:-1])
    edges = np.flatnonzero(blank[1:] != blank[:-1])
    return edges[0::2], edges[1::2]


def _eight_digits(x: NDArray[np.uint64]) -> NDArray[np.uint64]:
    """The value of the eight ASCII digits in each word, the first in its lowest byte."""
    x = x - _ZEROS
    x = x * _U64(10) + (x >> _U64(8))  # pairs of digits
    return ((x & _U64(0x000000FF000000FF)) * _U64(100 + (1000000 << 32))
            + ((x >> _U64(16)) & _U64(0x000000FF000000FF)) * _U64(1 + (10000 << 32))) >> _U64(32)


def _windows(b: NDArray[np.uint8], ends: NDArray[np.intp], outside: NDArray[np.intp]) -> NDArray[np.uint64]:
    """Each token's last 16 bytes as two 64-bit words (T, 2), its first `outside` bytes made ``'0'``.

    `outside` (T,) in 0..16 counts the bytes before the token's digits (its
    sign, blanks, the token before). `b` must hold at least 16 bytes before
    the first token.
    """
    windows = np.ndarray((b.size - _WINDOW + 1,), dtype="V16", buffer=b, strides=(1,))
    x = windows[ends - _WINDOW].view("<u8").reshape(-1, 2)
    x &= _KEEP_FROM_ROWS[outside].view("<u8").reshape(-1, 2)
    x |= _ZERO_BEFORE_ROWS[outside].view("<u8").reshape(-1, 2)
    return x


def _all_digits(x: NDArray[np.uint64]) -> NDArray[np.bool_]:
    """Whether each word of `x` holds eight ASCII digits."""
    return ((x & _HIGH_NIBBLES) | (((x + _U64(0x0606060606060606)) & _HIGH_NIBBLES) >> _U64(4))
            ) == _U64(0x3333333333333333)


def _sixteen_digits(x: NDArray[np.uint64]) -> NDArray[np.uint64]:
    """The value of the 16 ASCII digits of each row of `x` (T, 2)."""
    halves = _eight_digits(x)
    return halves[:, 0] * _U64(100000000) + halves[:, 1]


def _fast_decimals(b: NDArray[np.uint8], starts: NDArray[np.intp], ends: NDArray[np.intp],
                   out: NDArray[np.float64] | None = None):
    """Values of the tokens that are plain decimals (``-12.5``, ``3``, ``.5``) and a mask of those.

    The values go to `out` (shape (T,)) when given. `b` must hold at least 16
    bytes before the first token. Every token's last 16 bytes become two
    64-bit words (:func:`_windows`); its dot becomes ``'0'`` (its place is
    kept apart), so that the words hold 16 digits exactly when the token is a
    plain decimal.
    """
    lead = b[starts]
    negative = lead == _MINUS
    body = ends - starts - (negative | (lead == _PLUS))  # the token without its sign
    x = _windows(b, ends, np.clip(_WINDOW - body, 0, _WINDOW))
    t = x ^ _DOTS
    dot = ~(((t & _LOW7) + _LOW7) | t | _LOW7)  # 0x80 exactly in the bytes that are '.'
    x ^= (dot >> _U64(7)) * _U64(_DOT ^ _DIGIT)
    digit_bytes = _all_digits(x)
    whole = _sixteen_digits(x)  # all digits, the dot read as a 0
    dots_in = np.bitwise_count(dot)
    dots = dots_in[:, 0] + dots_in[:, 1]
    exponent = dot.astype(np.float64).view(np.int64) >> 52
    code = _AFTER_DOT[0][exponent[:, 0]] + _AFTER_DOT[1][exponent[:, 1]]
    count = body - dots
    plain = (digit_bytes[:, 0] & digit_bytes[:, 1] & (body <= _WINDOW) & (dots <= 1) & (count >= 1)
             & (count <= _FAST_DIGITS))
    mantissa = whole - (whole // _DIVISOR[code]) * _NINES[code]
    code += negative.view(np.uint8) * _DOT_CODES
    return np.divide(mantissa.astype(np.float64), _SIGNED_SCALE[code], out=out), plain




def _fixed_point(data: bytes, b: NDArray[np.uint8], starts: NDArray[np.intp], ends: NDArray[np.intp],
                 out: NDArray[np.float64] | None = None) -> NDArray[np.float64] | None:
    """:func:`_fast_decimals` for tokens that all have the first one's digits after the dot, else None.

    Mocap exporters print every number with one format (``%f``: six places).
    With the dot's place known, the work on it is a few constants: no search
    for it, and the division that takes it out is by one number (which numpy
    turns into a multiplication) instead of one per token.
    """
    first = data[starts[0]:ends[0]]
    places = len(first) - 1 - first.find(b".")
    if not (0 < places <= _FAST_DIGITS and first.count(b".") == 1):
        return None
    negative = b[starts] == _MINUS  # a "+" stays in the token, fails the digit test, takes the general path
    body = ends - starts
    body -= negative
    # Long enough that the dot is the token's own (not a neighbour's), short enough for the window.
    if body.min() <= places or body.max() > _WINDOW or not (b[ends - (places + 1)] == _DOT).all():
        return None
    x = _windows(b, ends, _WINDOW - body)
    at = _WINDOW - 1 - places  # the dot's byte in the window
    x[:, at // 8] ^= _U64((_DOT ^ _DIGIT) << (8 * (at % 8)))  # one word, by a scalar: a single inner loop
    if not _all_digits(x).all():
        return None  # another dot, a letter, a sign inside: the general path
    whole = _sixteen_digits(x)  # the dot read as a 0: integer part * 10**(places + 1) + fraction
    mantissa = whole - (whole // _U64(10 ** (places + 1))) * _U64(9 * 10**places)
    values = np.divide(mantissa, 10.0**places, out=out, dtype=np.float64)  # exact: below 2**53
    return np.negative(values, out=values, where=negative)  # x / -p is exactly -(x / p), -0.0 included


def _slow_numbers(data: bytes, starts: NDArray[np.intp], ends: NDArray[np.intp],
                  plain: NDArray[np.bool_], values: NDArray[np.float64]) -> int | None:
    """Fill in the tokens the fast path left (exponents, long mantissas); the index of a bad one, else None."""
    for index in np.flatnonzero(~plain).tolist():
        text = data[starts[index]:ends[index]]
        if not _NUMBER.fullmatch(text):
            return index
        values[index] = float(text)
    return None


# Above this many slow-path tokens in a piece (files written with 17 significant digits, as
# quatanim writes them), converting the whole piece in one call beats one token at a time.
_BULK_AFTER = 64
_NUMBER_BYTES = np.zeros(256, dtype=bool)
_NUMBER_BYTES[[*range(_DIGIT, _DIGIT + 10), _DOT, _MINUS, _PLUS, ord("e"), ord("E"), *range(33)]] = True


def _bulk_numbers(chunk: bytes, b: NDArray[np.uint8], count: int) -> NDArray[np.float64] | None:
    """Every token of `chunk` through ``float`` at once, or None if one is not a number.

    Only digits, signs, dots and exponents may occur, so that ``float``'s extras
    (``nan``, ``inf``, ``1_0``) are refused as the regular expression refuses them.
    """
    if not _NUMBER_BYTES[b].all():
        return None
    try:
        values = np.array(chunk.split(), dtype=np.float64)
    except ValueError:
        return None
    return values if values.size == count else None


def _piece(data: bytes, b: NDArray[np.uint8], offset: int, stop: int, out: NDArray[np.float64] | None = None,
           filled: int = 0) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """The numbers of ``data[offset:stop]`` and their starts (offsets into `data`).

    The numbers are written to ``out[filled:]`` when they fit there (the
    returned values are then that view), else to a new array.
    """
    starts, ends = _token_bounds(b[offset:stop])
    starts += offset
    ends += offset
    fits = out is not None and filled + starts.size <= out.size
    dest = out[filled:filled + starts.size] if fits and out is not None else None
    fixed = _fixed_point(data, b, starts, ends, dest) if starts.size else None
    if fixed is not None:
        return fixed, starts
    values, plain = _fast_decimals(b, starts, ends, dest)
    if not plain.all():
        bad = None
        bulk = None
        if np.count_nonzero(~plain) > _BULK_AFTER:
            bulk = _bulk_numbers(data[offset:stop], b[offset:stop], starts.size)
        if bulk is not None:
            values[...] = bulk
        else:  # few slow tokens, or a bad one to find
            bad = _slow_numbers(data, starts, ends, plain, values)
        if bad is None and not np.isfinite(values).all():
            bad = int(np.flatnonzero(~np.isfinite(values))[0])
        if bad is not None:
            text = data[starts[bad]:ends[bad]].decode("utf-8", "replace")
            raise ValueError(text, int(starts[bad]))
    return values, starts


def _padded(data: bytes, start: int) -> tuple[bytes, int]:
    """`data` and `start`, with 16 bytes before `start` (every token is read with the 16 bytes before its end)."""
    if start < _WINDOW:
        return b" " * _WINDOW + data[start:], _WINDOW
    return data, start


def _pieces(data: bytes, start: int) -> Iterator[tuple[int, int]]:
    """``(offset, stop)`` of the pieces of ``data[start:]``: about :data:`CHUNK_BYTES` each, cut after line ends."""
    offset = start
    while offset < len(data):
        stop = len(data) if len(data) - offset <= CHUNK_BYTES else data.find(b"\n", offset + CHUNK_BYTES) + 1
        if stop <= 0:
            stop = len(data)
        yield offset, stop
        offset = stop


def parse_numbers(data: bytes, start: int = 0) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """All whitespace-separated numbers of ``data[start:]``, and where each starts.

    Plain decimals of up to 15 digits are converted by whole-array integer
    arithmetic, exactly as ``float`` would; others (exponents, more digits) by
    ``float``. A piece whose numbers all have the first one's count of places
    (as ``%f`` writes them) skips the search for each number's dot. The text
    is processed in pieces of about :data:`CHUNK_BYTES`, cut at line ends, so
    the working memory stays a small multiple of one piece.

    Parameters
    ----------
    data : bytes
    start : int
        Where the numbers begin (the rest of `data` is not copied, unless
        `start` is within 16 bytes of its beginning).

    Returns
    -------
    values : ndarray, shape (T,)
    starts : ndarray, shape (T,)
        Byte offset of each number from `start`.

    Raises
    ------
    ValueError
        With ``args[1]`` the byte offset of the first token that is not a
        finite decimal number (``nan``, ``inf``, ``1_0`` and the like are refused).
    """
    data, start = _padded(data, start)
    b = np.frombuffer(data, dtype=np.uint8)
    all_values, all_starts = [], []
    try:
        for offset, stop in _pieces(data, start):
            values, starts = _piece(data, b, offset, stop)
            all_values.append(values)
            all_starts.append(starts - start)
    except ValueError as exc:
        raise ValueError(exc.args[0], exc.args[1] - start) from None
    if not all_values:
        return np.empty(0), np.empty(0, dtype=np.intp)
    return np.concatenate(all_values), np.concatenate(all_starts)

# --------------------------------------------------------------------------- hierarchy


@dataclass
class _JointDraft:
    name: str
    parent: int
    offset: Vector | None = None
    channels: tuple[str, ...] | None = None
    end_sites: tuple[Vector, ...] = ()


@lru_cache(maxsize=64)  # a skeleton repeats a few CHANNELS lines over and over
def _channel_list(words: tuple[str, ...]) -> tuple[str, ...] | None:
    """A ``CHANNELS`` line's channel names, canonical, if the line is valid as a whole, else None."""
    if words[1] not in ("3", "6") or len(words) != 2 + int(words[1]):
        return None
    names = tuple(name[:1].upper() + name[1:].lower() for name in words[2:])
    if len(set(names)) != len(names) or not _CHANNEL_SET.issuperset(names):
        return None
    rotations = sum(n.endswith("rotation") for n in names)
    return names if len(names) == 6 or rotations in (0, 3) else None


class _Roles(NamedTuple):
    """What each channel of a CHANNELS list is, by index within the list."""

    order: str  # the intrinsic sequence of the rotation channels ("" without them)
    rotations: tuple[int, ...]
    positions: tuple[int, ...]
    axes: tuple[int, ...]  # the axis (0, 1, 2) of each position channel


@lru_cache(maxsize=64)  # a few distinct lists per skeleton: worked out once, not once per joint
def _roles(channels: tuple[str, ...]) -> _Roles:
    rotations = tuple(k for k, name in enumerate(channels) if name.endswith("rotation"))
    positions = tuple(k for k, name in enumerate(channels) if name.endswith("position"))
    return _Roles("".join(channels[k][0] for k in rotations), rotations, positions,
                  tuple(_AXES.index(channels[k][0]) for k in positions))


_EOL = r"[ \t]*\r?\n"
# float() reads exactly the strings of these characters that the number pattern (_NUMBER) accepts.
_THREE = rf"[ \t]+([-+.\deE]+)[ \t]+([-+.\deE]+)[ \t]+([-+.\deE]+){_EOL}"
# One match per joint head (its keyword line, "{", OFFSET and CHANNELS, as exporters write them), per
# End Site, per "}" and per blank line; from the first place where none of these fits, the last group
# takes the rest of the text, which then goes to the line parser. findall so covers the whole text with
# no Python work per line, and in linear time: no two neighbouring repeats can take the same character
# (a name and a channel list start with a non-blank), so no line is scanned more than a few times.
_STATEMENTS = re.compile(
    rf"[ \t]*(?:"
    rf"(ROOT|JOINT)[ \t]+([^\s{{}}][^\r\n{{}}]*)\r?\n[ \t]*\{{{_EOL}"
    rf"[ \t]*OFFSET{_THREE}[ \t]*CHANNELS[ \t]+(\S[^\r\n]*)\r?\n"
    rf"|End[ \t]+Site{_EOL}[ \t]*\{{{_EOL}[ \t]*OFFSET{_THREE}[ \t]*\}}{_EOL}"
    rf"|(\}}){_EOL}|\r?\n|(.+))",
    re.DOTALL,
)
_HIERARCHY_LINE = re.compile(rf"(?:{_EOL})*[ \t]*HIERARCHY{_EOL}")
# What str.split() and str.splitlines() see as blanks and line breaks besides " ", tab, CR and LF.
_PLAIN = bytes(range(0x20, 0x7F)) + b"\t\r\n"


@lru_cache(maxsize=64)
def _channels_text(text: str) -> tuple[str, ...] | None:
    """:func:`_channel_list` of the text after ``CHANNELS`` on its line."""
    return _channel_list(("CHANNELS", *text.split()))


def _statement_hierarchy(header: bytes, text: str) -> list[_JointDraft] | None:  # noqa: C901 - one flat loop
    """The joints of a HIERARCHY in the usual layout, or None: the fast path of :func:`_line_hierarchy`.

    It accepts a subset of what that accepts (printable ASCII; each joint's
    "{", OFFSET and CHANNELS lines right after its name; names without
    braces), and gives the same joints; anything else is left to it by
    returning None. `text` is `header` decoded.
    """
    head = _HIERARCHY_LINE.match(text)
    if head is None or header.translate(None, _PLAIN):
        return None
    joints: list[_JointDraft] = []
    seen: set[str] = set()
    stack: list[int] = []
    numbers: list[float] = []
    try:
        for keyword, name, x, y, z, channel_text, sx, sy, sz, close, other in _STATEMENTS.findall(text, head.end()):
            if keyword:
                name = " ".join(name.split())
                channels = _channels_text(channel_text)
                if (keyword == "ROOT") != (not stack) or name in seen or not name or channels is None:
                    return None
                offset = (float(x), float(y), float(z))
                numbers += offset
                seen.add(name)
                joints.append(_JointDraft(name, stack[-1] if stack else -1, offset, channels))
                stack.append(len(joints) - 1)
            elif sx:
                if not stack:
                    return None
                site = (float(sx), float(sy), float(sz))
                numbers += site
                joints[stack[-1]].end_sites += (site,)
            elif close:
                if not stack:
                    return None
                stack.pop()
            elif other and not other.isspace():  # blanks after the last line are fine
                return None
    except ValueError:  # not a number: the line parser words it
        return None
    if stack or not joints or not np.isfinite(numbers).all():
        return None
    return joints


def _line_hierarchy(text: str) -> list[_JointDraft] | None:  # noqa: C901 - one flat state machine, as parse()
    """The joints of a HIERARCHY written one statement per line (as every exporter writes it), or None.

    The fast path of :class:`_HierarchyParser`: a line per keyword means a
    split per line instead of Python work per token. Whatever it does not
    accept whole (another layout, or any error) it leaves to the token parser,
    by returning None: that one reads every layout and words every error, and
    for the files accepted here it gives the same joints.
    """
    joints: list[_JointDraft] = []
    seen: set[str] = set()
    stack: list[int] = []
    expect_brace = False  # after a ROOT or JOINT line without its "{"
    site: list[str] = []  # the End Site being read: the lines still expected
    lines = (line.split() for line in text.splitlines())
    if next((words for words in lines if words), None) != ["HIERARCHY"]:
        return None
    for words in lines:
        if not words:
            continue
        key = words[0]
        if expect_brace:
            if words != ["{"]:
                return None
            expect_brace = False
            continue
        if site:
            if site[0] == "OFFSET":
                site_offset = _offset(words) if key == "OFFSET" and len(words) == 4 else None
                if site_offset is None:
                    return None
                joints[stack[-1]].end_sites += (site_offset,)
            elif words != [site[0]]:
                return None
            site.pop(0)
            continue
        top = stack[-1] if stack else None
        if key in ("ROOT", "JOINT"):
            rest = words[1:]
            brace = bool(rest) and rest[-1] == "{"
            name = " ".join(rest[:-1] if brace else rest)
            if (key == "ROOT") != (top is None) or not name or name in seen:
                return None
            seen.add(name)
            joints.append(_JointDraft(name, -1 if top is None else top))
            stack.append(len(joints) - 1)
            expect_brace = not brace
        elif top is None:
            return None
        elif words == ["End", "Site"] or words == ["End", "Site", "{"]:
            site = ["OFFSET", "}"] if len(words) == 3 else ["{", "OFFSET", "}"]
        elif key == "OFFSET":
            if len(words) != 4 or joints[top].offset is not None:
                return None
            joints[top].offset = _offset(words)
            if joints[top].offset is None:
                return None
        elif key == "CHANNELS":
            if len(words) < 2 or joints[top].channels is not None:
                return None
            joints[top].channels = _channel_list(tuple(words))
            if joints[top].channels is None:
                return None
        elif words == ["}"]:
            if joints[top].offset is None or joints[top].channels is None:
                return None
            stack.pop()
        else:
            return None
    return joints if joints and not stack and not expect_brace and not site else None


_THREE_NUMBERS = re.compile(rb"(?:[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)? ){3}")


def _offset(words: list[str]) -> Vector | None:
    """An ``OFFSET x y z`` line's numbers, if all three are finite decimals (as the token parser reads them)."""
    if not _THREE_NUMBERS.fullmatch(" ".join(words[1:4]).encode() + b" "):
        return None
    x, y, z = float(words[1]), float(words[2]), float(words[3])
    return (x, y, z) if math.isfinite(x) and math.isfinite(y) and math.isfinite(z) else None


class _HierarchyParser:
    """Reads the HIERARCHY section token by token; errors name the line."""

    def __init__(self, text: str, path: str):
        self.path = path
        # (token, line number, index of its line in self.lines, index within that line)
        self.tokens: list[tuple[str, int, int, int]] = []
        self.lines: list[list[str]] = []
        for number, line in enumerate(text.splitlines(), 1):
            words = line.split()
            self.tokens.extend((word, number, len(self.lines), k) for k, word in enumerate(words))
            self.lines.append(words)
        self.position = 0
        self.last_line = max(1, len(self.lines))

    def error(self, message: str, line: int | None = None) -> InvalidDataError:
        return InvalidDataError(message, Location(path=self.path, line=line))

    def take(self, what: str) -> tuple[str, int]:
        if self.position >= len(self.tokens):
            raise self.error(f"the file ends inside HIERARCHY, where {what} should follow", self.last_line)
        token, line, _, _ = self.tokens[self.position]
        self.position += 1
        return token, line

    def expect(self, keyword: str) -> int:
        token, line = self.take(repr(keyword))
        if token != keyword:
            raise self.error(f"expected {keyword!r}, got {token!r}", line)
        return line

    def name(self, keyword: str, line: int) -> str:
        """The rest of the keyword's line (names may hold spaces), without a trailing ``{``."""
        _, _, index, word = self.tokens[self.position - 1]
        words = self.lines[index][word + 1:]
        if words and words[-1] == "{":
            words = words[:-1]
        self.position += len(words)
        if not words:
            raise self.error(f"{keyword} without a name", line)
        return " ".join(words)

    def number(self, what: str) -> float:
        token, line = self.take(what)
        try:
            value = float(token)
        except ValueError:
            value = math.nan
        if not math.isfinite(value) or not _NUMBER.fullmatch(token.encode()):
            raise self.error(f"expected a number for {what}, got {token!r}", line)
        return value

    def offset(self) -> Vector:
        return (self.number("OFFSET x"), self.number("OFFSET y"), self.number("OFFSET z"))

    def channels(self) -> tuple[str, ...]:
        token, line = self.take("the channel count")
        if token not in ("3", "6"):
            raise self.error(f"expected CHANNELS 3 or CHANNELS 6, got CHANNELS {token!r}", line)
        names = []
        for _ in range(int(token)):
            name, where = self.take("a channel name")
            canonical = name[:1].upper() + name[1:].lower()
            if canonical not in _CHANNEL_NAMES:
                raise self.error(f"unknown channel {name!r} (expected one of: {', '.join(_CHANNEL_NAMES)})", where)
            if canonical in names:
                raise self.error(f"channel {canonical} is listed twice", where)
            names.append(canonical)
        rotations = sum(n.endswith("rotation") for n in names)
        if len(names) == 3 and rotations not in (0, 3):
            raise self.error("expected 3 rotation channels or 3 position channels, got a mix of both", line)
        return tuple(names)

    def parse(self, complete: bool) -> list[_JointDraft]:  # noqa: C901 - one flat state machine reads best as one function
        self.expect("HIERARCHY")
        joints: list[_JointDraft] = []
        seen: dict[str, int] = {}
        stack: list[int] = []  # the open joints, innermost last (an End Site is read whole)
        opened: list[int] = []  # the line of each open joint
        while self.position < len(self.tokens):
            token, line = self.take("a keyword")
            top = stack[-1] if stack else None
            if token in ("ROOT", "JOINT"):
                if (token == "ROOT") != (top is None):
                    raise self.error(f"unexpected {token} {'at the top level' if top is None else 'in a joint'}", line)
                name = self.name(token, line)
                if name in seen:
                    raise self.error(f"joint name {name!r} repeats the one on line {seen[name]} "
                                     "(track names must be unique)", line)
                seen[name] = line
                joints.append(_JointDraft(name, -1 if top is None else top))
                self.expect("{")
                stack.append(len(joints) - 1)
                opened.append(line)
            elif top is None:
                if token == "}":
                    raise self.error("unbalanced braces: this '}' closes no block", line)
                if token == "MOTION":
                    raise self.error("MOTION must stand alone on its line", line)
                raise self.error(f"expected ROOT, got {token!r}", line)
            elif token == "End":
                self.expect("Site")
                self.expect("{")
                self.expect("OFFSET")
                site = self.offset()
                self.expect("}")
                joints[top].end_sites += (site,)
            elif token == "OFFSET":
                if joints[top].offset is not None:
                    raise self.error(f"joint {joints[top].name!r} has a second OFFSET", line)
                joints[top].offset = self.offset()
            elif token == "CHANNELS":
                if joints[top].channels is not None:
                    raise self.error(f"joint {joints[top].name!r} has a second CHANNELS", line)
                joints[top].channels = self.channels()
            elif token == "}":
                joint = joints[top]
                for part, value in (("OFFSET", joint.offset), ("CHANNELS", joint.channels)):
                    if value is None:
                        raise self.error(f"joint {joint.name!r} has no {part}", line)
                stack.pop()
                opened.pop()
            else:
                raise self.error(f"unexpected {token!r} in joint {joints[top].name!r}", line)
        if stack:
            where = "at MOTION" if complete else "at the end of the file (is it truncated?)"
            raise self.error(f"unbalanced braces: {len(stack)} block(s) still open {where}; the innermost "
                             f"opened on line {opened[-1]}", self.last_line)
        if not joints:
            raise self.error("HIERARCHY has no ROOT", self.last_line)
        return joints


# --------------------------------------------------------------------------- reading

# Searched from the keyword, not from the line start: a leading `[ \t]*` would rescan deep
# indentation at every line and turn a deeply nested HIERARCHY quadratic.
_MOTION = re.compile(rb"MOTION[ \t]*\r?$", re.MULTILINE)
_FRAMES = re.compile(r"\s*Frames\s*:\s*(\S*)\s*", re.IGNORECASE)
_FRAME_TIME = re.compile(r"\s*Frame\s+Time\s*:\s*(\S*)\s*", re.IGNORECASE)


def _find_motion(data: bytes) -> re.Match[bytes] | None:
    """The line that holds only ``MOTION`` (maybe indented), or None."""
    for match in _MOTION.finditer(data):
        start = match.start()
        while start > 0 and data[start - 1] in (32, 9):
            start -= 1
        if start == 0 or data[start - 1] == 10:
            return match
    return None


def frame_rate(frame_time: float, location: Location | None = None) -> float:
    """``1 / frame_time``, snapped to a whole number n when within :data:`FRAME_TIME_SNAP` of ``1/n``.

    Raises InvalidDataError at `location` when the rate is not a finite float64
    (a Frame Time so small that its reciprocal overflows).
    """
    with np.errstate(over="ignore", divide="ignore"):
        rate = float(np.float64(1.0) / np.float64(frame_time))
    if not (math.isfinite(rate) and rate > 0):
        raise InvalidDataError(
            f"expected Frame Time to be at least {1.0 / float(np.finfo(np.float64).max):g} seconds "
            f"(its reciprocal, the frame rate, must be finite), got {frame_time!r}",
            location,
        )
    whole = round(rate)
    if whole >= 1 and abs(frame_time * whole - 1.0) <= FRAME_TIME_SNAP:
        return float(whole)
    return rate


def _decode(data: bytes, path: str) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise InvalidDataError("the file is not valid UTF-8 text", Location(path=path, line=line)) from None


def _motion_header(data: bytes, start: int, line: int, path: str) -> tuple[int, float, int, int, int]:
    """Parse the lines after MOTION: (frames, frame time, offset of the data, Frames line, Frame Time line)."""
    found: list[tuple[str, int]] = []
    position = start
    while len(found) < 2:
        if position >= len(data):
            what = "Frames:" if not found else "Frame Time:"
            raise InvalidDataError(f"the file ends before the {what} line of MOTION; is it truncated?",
                                   Location(path=path, line=line))
        stop = data.find(b"\n", position)
        stop = len(data) if stop < 0 else stop + 1
        text = _decode(data[position:stop], path).strip()
        line += 1
        position = stop
        if text:
            found.append((text, line))
    (frames_text, frames_line), (time_text, time_line) = found
    match = _FRAMES.fullmatch(frames_text)
    if not match:
        raise InvalidDataError(f"expected 'Frames: N' after MOTION, got {frames_text!r}",
                               Location(path=path, line=frames_line))
    if not match.group(1).isdigit() or int(match.group(1)) < 1:
        raise InvalidDataError(f"expected Frames to be a whole number >= 1, got {match.group(1)!r}",
                               Location(path=path, line=frames_line))
    match_time = _FRAME_TIME.fullmatch(time_text)
    if not match_time:
        raise InvalidDataError(f"expected 'Frame Time: SECONDS' after Frames, got {time_text!r}",
                               Location(path=path, line=time_line))
    try:
        frame_time = float(match_time.group(1))
    except ValueError:
        frame_time = math.nan
    if not (math.isfinite(frame_time) and frame_time > 0) or not _NUMBER.fullmatch(match_time.group(1).encode()):
        raise InvalidDataError(f"expected Frame Time to be a number of seconds > 0, got {match_time.group(1)!r}",
                               Location(path=path, line=time_line))
    return int(match.group(1)), frame_time, position, frames_line, time_line


def _newlines(data: bytes, start: int) -> NDArray[np.intp]:
    """Offsets from `start` of the line feeds in ``data[start:]``, found piece by piece (no file-sized mask)."""
    found = []
    for offset in range(start, len(data), CHUNK_BYTES):
        piece = np.frombuffer(data, dtype=np.uint8, count=min(CHUNK_BYTES, len(data) - offset), offset=offset)
        found.append(np.flatnonzero(piece == 10) + (offset - start))
    return np.concatenate(found) if found else np.empty(0, dtype=np.intp)


def _whole_lines(b: NDArray[np.uint8], offset: int, stop: int, starts: NDArray[np.intp], width: int) -> bool:
    """Whether every line of ``b[offset:stop]`` holds `width` tokens (those starting at `starts`), or none."""
    newlines = np.flatnonzero(b[offset:stop] == 10)
    newlines += offset
    ends = np.searchsorted(starts, newlines)  # tokens before each line end
    rest = starts.size - (int(ends[-1]) if ends.size else 0)  # on a last line without a line end
    if rest not in (0, width):
        return False
    if ends.size and ends[-1] == width * ends.size:  # no blank line: then each line must end `width` further
        return bool(np.array_equal(ends, np.arange(width, width * (ends.size + 1), width)))
    per_line = np.diff(ends, prepend=0)
    return not ((per_line != width) & (per_line != 0)).any()


def _most_values(data: bytes, start: int) -> int:
    """The most numbers ``data[start:]`` can hold: each takes a character, and all but the last a separator."""
    return (len(data) - start + 1) // 2


def _motion_values(data: bytes, start: int, frames: int, width: int, first_line: int, frames_line: int,
                   path: str) -> NDArray[np.float64]:
    """The MOTION numbers from ``data[start:]`` as a (frames, width) array, every line checked for its count.

    Piece by piece into one array, with no array of the whole text's token
    starts: fresh pages cost a quarter of a read on a VM. On anything wrong it
    hands over to :func:`_checked_motion_values`, which finds and words the
    first error exactly as a whole-text parse would.
    """
    if frames * width > _most_values(data, start) or (width == 0 and frames > data.count(b"\n", start) + 1):
        # `Frames` promises more than the bytes can hold: count what is there (memory in proportion to the
        # file, not to the claim) and say so, rather than allocate for it.
        return _checked_motion_values(data, start, frames, width, first_line, frames_line, path)
    data, start = _padded(data, start)
    b = np.frombuffer(data, dtype=np.uint8)
    motion = np.empty(frames * width)
    filled = 0
    for offset, stop in _pieces(data, start):
        try:
            values, starts = _piece(data, b, offset, stop, motion, filled)
        except ValueError:
            break
        if filled + values.size > motion.size or not _whole_lines(b, offset, stop, starts, width):
            break
        filled += values.size
    else:
        if filled == motion.size:
            return motion.reshape(frames, width)
    return _checked_motion_values(data, start, frames, width, first_line, frames_line, path)


def _checked_motion_values(data: bytes, start: int, frames: int, width: int, first_line: int, frames_line: int,
                           path: str) -> NDArray[np.float64]:
    """:func:`_motion_values` over the whole text at once: the first bad number, then the first bad line."""
    try:
        values, starts = parse_numbers(data, start)
    except ValueError as exc:
        text, offset = exc.args
        offset += start
        line_start = data.rfind(b"\n", start, offset) + 1 or start
        line = first_line + data.count(b"\n", start, offset)
        raise InvalidDataError(f"expected a number, got {text!r}",
                               Location(path=path, line=line, column=offset - line_start + 1)) from None
    newlines = _newlines(data, start)
    per_line = np.diff(np.searchsorted(starts, newlines), prepend=0, append=starts.size)
    wrong = np.flatnonzero((per_line != width) & (per_line != 0))
    if wrong.size:
        index = int(wrong[0])
        raise InvalidDataError(
            f"a frame has {per_line[index]} values, expected {width} (one per channel in HIERARCHY)",
            Location(path=path, line=first_line + index))
    lines = int(np.count_nonzero(per_line))
    if lines != frames:
        raise InvalidDataError(f"Frames says {frames}, but {lines} frame line(s) follow",
                               Location(path=path, line=frames_line))
    return values.reshape(frames, width)


#: Joint-frames converted per pass from Euler angles: the working arrays (a few times 8 bytes times four
#: per joint-frame) stay in the CPU cache and are reused by the allocator, instead of fresh pages per array.
BLOCK_QUATERNIONS = 4096


def _columns(drafts: list[_JointDraft]) -> tuple[dict[str, tuple[list[int], list[int]]], list[list[int]]]:
    """Where each joint's channels are in MOTION.

    Returns, by rotation order, the joints with that order and the columns of
    their rotation channels (three per joint, one flat list); and the
    (joint, axis, column) of every position channel.
    """
    groups: dict[str, tuple[list[int], list[int]]] = {}
    positions: list[list[int]] = [[], [], []]
    column = 0
    for index, draft in enumerate(drafts):
        channels = draft.channels or ()
        roles = _roles(channels)
        if roles.order:
            joints, columns = groups.setdefault(roles.order, ([], []))
            joints.append(index)
            first, second, third = roles.rotations
            columns += (column + first, column + second, column + third)
        for k, axis in zip(roles.positions, roles.axes, strict=True):
            positions[0].append(index)
            positions[1].append(axis)
            positions[2].append(column + k)
        column += len(channels)
    return groups, positions


def _joint_quaternions(motion: NDArray[np.float64], steady: NDArray[np.bool_], joints: list[int],
                       columns: list[int], order: str, rotations: NDArray[np.float64],
                       norms: NDArray[np.float64]) -> list[int]:
    """Unit quaternions and their norms for `joints` of one order, into `rotations` (J, F, 4) and `norms` (J, F).

    `columns` are the joints' rotation channels in `motion` (F, C), three per joint, and
    `steady` (C,) tells the channels that hold one value in every frame.
    Joints whose rotation never changes (a fifth of a retargeted CMU skeleton)
    are converted once; the others in blocks of :data:`BLOCK_QUATERNIONS`
    joint-frames. Every step is elementwise per joint and frame, so the values
    are those of one conversion of all joints at once. Returns the joints in
    the order their rows were written.
    """
    from ..euler import from_euler
    from ..quat import MIN_NORM, make_continuous_in_place, scaled_unit

    frames = motion.shape[0]
    table = np.array(columns, dtype=np.intp).reshape(-1, 3)
    still = steady[table].all(axis=1)
    moving, held = table[~still], table[still]
    step = max(1, BLOCK_QUATERNIONS // frames)
    for first in range(0, len(moving), step):
        last = min(first + step, len(moving))
        # Joint-major (joints, frames, 4), as each track's rotations are one contiguous block.
        quats = from_euler(motion[:, moving[first:last]].transpose(1, 0, 2), order, degrees=True)
        # Angles past ±180° flip a quaternion's sign; every stream quatanim hands out is sign-continuous.
        make_continuous_in_place(quats.transpose(1, 0, 2))
        # What Track() would do per track, once for the block: the same normalization.
        rotations[first:last], norms[first:last] = scaled_unit(quats)
    if len(held):
        unit, norm = scaled_unit(from_euler(motion[0, held], order, degrees=True))
        rotations[len(moving):] = unit[:, None]
        norms[len(moving):] = norm[:, None]
    if not (norms >= MIN_NORM).all():  # finite angles give unit quaternions: a broken invariant, not bad input
        raise InvalidDataError("the rotation channels gave a quaternion that is not unit")
    order_written = np.concatenate([np.flatnonzero(~still), np.flatnonzero(still)])
    return [joints[k] for k in order_written.tolist()]


def _tracks(drafts: list[_JointDraft], motion: NDArray[np.float64]) -> list[Track]:
    """One track per joint, the rotations of all joints with one channel order converted together."""
    frames = motion.shape[0]
    offsets = np.array([d.offset for d in drafts], dtype=np.float64)
    # Joint-major blocks: each track's arrays are contiguous views of one block (as a copy per track would be).
    groups, (position_joint, position_axis, position_column) = _columns(drafts)
    count = sum(len(joints) for joints, _ in groups.values())
    # One allocation for every output array: one large block the allocator keeps reusing from read to read,
    # rather than three that it may hand back to the system and fault in again.
    block = np.empty(len(drafts) * frames * 3 + count * frames * 5)
    translations = block[:len(drafts) * frames * 3].reshape(len(drafts), frames, 3)
    rotations = block[translations.size:translations.size + count * frames * 4].reshape(count, frames, 4)
    norms = block[translations.size + rotations.size:].reshape(count, frames)
    translations[...] = offsets[:, None]
    translations[position_joint, :, position_axis] = motion[:, position_column].T
    # Compared as bits: -0.0 and 0.0 are not one value here (they differ in the sign of a zero component).
    bits = motion.view(np.int64)
    steady = (bits == bits[0]).all(axis=0)
    slot: dict[int, int] = {}
    for order, (joints, columns) in groups.items():
        first = len(slot)
        written = _joint_quaternions(motion, steady, joints, columns, order, rotations[first:first + len(joints)],
                                     norms[first:first + len(joints)])
        slot.update((joint, first + k) for k, joint in enumerate(written))
    # parse_numbers refuses non-finite numbers, and the times are 0, 1, 2, ...: the per-track checks of Track()
    # (finite, increasing, shapes) hold for the whole block, so the tracks are built without repeating them.
    times = np.arange(frames, dtype=np.float64)
    times.flags.writeable = False
    return [Track._from_validated(d.name, times, None if i not in slot else rotations[slot[i]], translations[i],
                                  None if i not in slot else norms[slot[i]])
            for i, d in enumerate(drafts)]


def _layout(drafts: list[_JointDraft], motion: NDArray[np.float64], frame_time: float) -> BvhLayout:
    joints, column = [], 0
    first_frame = motion[0].tolist()  # one conversion, not one numpy slice per joint
    for draft in drafts:
        channels = draft.channels or ()
        reference = tuple(first_frame[column + k] for k in _roles(channels).rotations)
        joints.append(BvhJoint(draft.name, channels, draft.end_sites, reference))
        column += len(channels)
    return BvhLayout(tuple(joints), frame_time)


def loads(data: bytes, path: str = "<string>") -> Animation:
    """Parse the bytes of a BVH file (see the module docstring).

    Raises
    ------
    InvalidDataError
        Naming `path`, the line and what is wrong.
    """
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    motion_at = _find_motion(data)
    header = data[:motion_at.start()] if motion_at else data
    text = _decode(header, path)
    drafts = (_statement_hierarchy(header, text) or _line_hierarchy(text)) if motion_at is not None else None
    if drafts is None:
        drafts = _HierarchyParser(text, path).parse(complete=motion_at is not None)
    if motion_at is None:
        raise InvalidDataError("there is no MOTION section after HIERARCHY",
                               Location(path=path, line=header.count(b"\n") + 1))
    motion_line = header.count(b"\n") + 1
    frames, frame_time, start, frames_line, time_line = _motion_header(data, motion_at.end() + 1, motion_line, path)
    width = sum(len(d.channels or ()) for d in drafts)
    motion = _motion_values(data, start, frames, width, time_line + 1, frames_line, path)
    tracks = _tracks(drafts, motion)
    rate = frame_rate(frame_time, Location(path=path, line=time_line))
    hierarchy = Hierarchy(tuple(Joint(d.name, d.parent, d.offset or (0.0, 0.0, 0.0), d.name) for d in drafts))
    source = {"format": "bvh", "frames_per_second": rate, "hierarchy": hierarchy,
              "bvh": _layout(drafts, motion, frame_time)}
    return Animation(tracks, rate, source=source)


def read(path: str, **options: Any) -> Animation:
    """Read a BVH file (BVH has no reader options; any that is set is refused)."""
    given = sorted(name for name, value in options.items() if value not in (None, False, ()))
    if given:
        raise InvalidDataError(f"BVH input takes no reader options, got {', '.join(given)}", Location(path=path))
    try:
        with open(path, "rb") as handle:
            data = handle.read()
    except OSError as exc:
        raise InvalidDataError(f"cannot read: {exc.strerror or exc}", Location(path=path)) from None
    return loads(data, path)


# --------------------------------------------------------------------------- writing


def _refuse(message: str, track: str | None = None) -> OutputError:
    return OutputError(message, Location(track=track))


def _default_layout(hierarchy: Hierarchy, tracks: dict[str, Track], frame_time: float) -> BvhLayout:
    has_child = {j.parent for j in hierarchy.joints}
    joints = []
    for index, joint in enumerate(hierarchy.joints):
        channels: tuple[str, ...]
        if joint.parent < 0:
            channels = _DEFAULT_ROOT_CHANNELS
        else:
            track = tracks.get(joint.track) if joint.track is not None else None
            moves = track is not None and track.translations is not None and not np.allclose(
                track.translations, joint.offset, rtol=0, atol=_WRITE_TOLERANCE * (1 + max(map(abs, joint.offset))))
            channels = (_DEFAULT_POSITION_CHANNELS if moves else ()) + _DEFAULT_ROTATION_CHANNELS
        end_sites: tuple[Vector, ...] = () if index in has_child else (joint.offset,)
        joints.append(BvhJoint(joint.name, channels, end_sites))
    return BvhLayout(tuple(joints), frame_time)


def _depth_first(hierarchy: Hierarchy) -> Hierarchy:
    """`hierarchy` in the order a BVH file lists its joints: each joint followed by its subtree.

    The MOTION columns follow the order of the HIERARCHY text, which is depth-first;
    glTF and USD list joints in other parent-before-child orders (breadth-first),
    so joints are reordered (parents renumbered) before anything is written.
    """
    joints = hierarchy.joints
    children: dict[int, list[int]] = {}
    for index, joint in enumerate(joints):
        children.setdefault(joint.parent, []).append(index)
    order: list[int] = []
    stack = list(reversed(children.get(-1, [])))  # explicit stack: deep chains must not hit the recursion limit
    while stack:
        index = stack.pop()
        order.append(index)
        stack.extend(reversed(children.get(index, [])))
    if order == list(range(len(joints))):
        return hierarchy
    position = {old: new for new, old in enumerate(order)}
    return Hierarchy(tuple(replace(joints[old], parent=position.get(joints[old].parent, -1)) for old in order))


_WHITESPACE = re.compile(r"\s+")


def _bvh_names(names: list[str]) -> list[str]:
    """Joint names for a BVH file: the last path component when unique, else a unique whitespace-free path."""
    leaves = [_WHITESPACE.sub("_", name.rstrip("/").rsplit("/", 1)[-1]) or "joint" for name in names]
    counts: dict[str, int] = {}
    for leaf in leaves:
        counts[leaf] = counts.get(leaf, 0) + 1
    out: list[str] = []
    taken: set[str] = set()
    for name, leaf in zip(names, leaves, strict=True):
        base = leaf if counts[leaf] == 1 else _WHITESPACE.sub("_", name.strip("/")) or "joint"
        unique, number = base, 1
        while unique in taken:
            number += 1
            unique = f"{base}_{number}"
        taken.add(unique)
        out.append(unique)
    return out


def _writable_layout(animation: Animation, hierarchy: Hierarchy, tracks: dict[str, Track],
                     frame_time: float) -> tuple[Hierarchy, BvhLayout]:
    """The hierarchy as written (depth-first, with BVH names) and its channel layout."""
    layout = animation.source.get("bvh")
    if isinstance(layout, BvhLayout) and [j.name for j in layout.joints] == [j.name for j in hierarchy.joints]:
        return hierarchy, layout  # read from BVH: already depth-first, names as the file had them
    hierarchy = _depth_first(hierarchy)
    names = _bvh_names([j.name for j in hierarchy.joints])
    hierarchy = Hierarchy(tuple(replace(j, name=name) for name, j in zip(names, hierarchy.joints, strict=True)))
    return hierarchy, _default_layout(hierarchy, tracks, frame_time)


def _joint_tracks(animation: Animation, hierarchy: Hierarchy) -> dict[str, Track]:
    tracks = {t.name: t for t in animation.tracks}
    wanted = {j.track for j in hierarchy.joints if j.track is not None}
    for joint in hierarchy.joints:
        if joint.track is not None and joint.track not in tracks:
            raise _refuse(f"joint {joint.name!r} is animated by a track that is not in the animation; "
                          "BVH writes every joint of the hierarchy", joint.track)
    for name in tracks:
        if name not in wanted:
            raise _refuse("the track animates no joint of the hierarchy, and BVH has nowhere to put it", name)
    return tracks


def _frame_grid(tracks: dict[str, Track]) -> NDArray[np.float64]:
    """The key times every track shares, checked to be evenly spaced."""
    if not tracks:
        raise _refuse("no joint has a track: there is no motion to write")
    first, *others = tracks.values()
    times: NDArray[np.float64] = np.asarray(first.times)
    for track in others:
        if not np.array_equal(np.asarray(track.times), times):
            raise _refuse(f"the track has other key times than {first.name!r}; BVH stores every joint on one "
                          "frame grid: resample first (with a step or fps)", track.name)
    if times.size > 2:
        _check_uniform(times, first.name)
    return times


def _check_uniform(times: NDArray[np.float64], track: str) -> None:
    steps = np.diff(times)
    step = (times[-1] - times[0]) / (times.size - 1)
    error = np.abs(steps - step)
    if error.max() <= 1e-9 * step:
        return
    if times.size > 3:
        # A grid that stops short of the end gets the end pose as one more, closer sample (`keep_end`):
        # the frames are fine up to there, and the remedy is to leave that sample out, not another step.
        inner = (times[-2] - times[0]) / (times.size - 2)
        if np.abs(steps[:-1] - inner).max() <= 1e-9 * inner and steps[-1] < inner:
            raise _refuse(f"the last sample is off the frame grid ({steps[-1]:.12g} after the one before, the "
                          f"step is {inner:.12g}: the end pose added after the last whole frame); BVH stores one "
                          "frame per Frame Time: resample without `keep_end`, or with an end on the grid", track)
    sample = int(np.argmax(error)) + 1
    raise _refuse(f"the sample times are not evenly spaced (sample {sample} is {steps[sample - 1]:.17g} after the "
                  f"one before, the average step is {step:.17g}); BVH stores one frame per Frame Time: resample "
                  "on a uniform grid first (with a step or fps)", track)


def _frame_time(animation: Animation, times: NDArray[np.float64]) -> float:
    layout = animation.source.get("bvh")
    tcps = animation.time_codes_per_second
    step = (times[-1] - times[0]) / (times.size - 1) if times.size > 1 else 1.0
    frame_time = step / tcps
    if isinstance(layout, BvhLayout) and (
        times.size == 1 or abs(frame_time * frame_rate(layout.frame_time) - 1.0) <= 1e-12
    ):
        return layout.frame_time  # unchanged rate: keep the file's own spelling (0.016667, not 1/60)
    return frame_time


def _warn_start(animation: Animation, times: NDArray[np.float64]) -> None:
    if times[0] != 0:
        seconds = times[0] / animation.time_codes_per_second
        warnings.warn(f"the first frame is at time code {times[0]:.17g} ({seconds:.10g} s), and BVH frames start "
                      "at 0: the motion is written from frame 0, earlier by that much",
                      MovedToFrameZeroWarning, stacklevel=3)


def _rotation_columns(track: Track | None, rest: Joint, joint: BvhJoint, frames: int) -> NDArray[np.float64]:
    """The joint's rotation channels (frames, 3), in degrees, unwrapped from its reference angles.

    Without a rotation track the joint holds its rest rotation: BVH's HIERARCHY has no place for it.
    """
    from ..euler import to_euler, unwrap

    order = joint.rotation_order
    if track is None or track.rotations is None:
        if not has_rest_rotation(rest):
            return np.zeros((frames, 3))
        held = to_euler(np.asarray(rest.rotation, dtype=np.float64), order, degrees=True, warn=False)
        return np.broadcast_to(held, (frames, 3))
    angles = to_euler(track.rotations, order, degrees=True, warn=False)
    if len(joint.reference_angles) == 3:
        anchored = unwrap(np.vstack([joint.reference_angles, angles]), order, degrees=True)
        return _hold_through_gimbal_lock(anchored, track.rotations, order, anchored[0, 0])[1:]
    return _hold_through_gimbal_lock(unwrap(angles, order, degrees=True), track.rotations, order, None)


def _hold_through_gimbal_lock(angles: NDArray[np.float64], rotations: NDArray[np.float64], order: str,
                              reference: float | None) -> NDArray[np.float64]:
    """At gimbal lock keep the first angle where it was and let the third carry the turn.

    There only a combination of the first and third angles is defined. Holding
    the first is what mocap exporters do (iClone's eye joints sit at Y = -90°
    with Z = 0 throughout), so BVH -> BVH writes such channels back as read.
    `angles` (N, 3) in degrees may start with the reference row (then
    `rotations` has one row less). A frame is changed only where the held
    triple is the same rotation to 1e-12 radians.
    """
    from ..euler import from_euler
    from ..quat import angle, conjugate, multiply

    offset = angles.shape[0] - rotations.shape[0]
    locked = np.abs(np.cos(np.radians(angles[offset:, 1]))) <= 1e-7
    if not locked.any():
        return angles
    index = np.arange(locked.size)
    free_before = np.maximum.accumulate(np.where(locked, -1, index))
    first = angles[offset:, 0]
    held = np.where(free_before >= 0, first[np.maximum(free_before, 0)],
                    first[0] if reference is None else reference)
    rows = np.flatnonzero(locked)
    q = rotations[rows]
    start = from_euler(np.column_stack([held[rows], angles[offset + rows, 1], np.zeros(rows.size)]), order,
                       degrees=True)
    rest = multiply(conjugate(start), q)  # a turn about the third axis only, where the lock is exact
    axis = 1 + _AXES.index(order[2])
    third = np.degrees(2 * np.arctan2(rest[:, axis], rest[:, 0]))
    current = angles[offset + rows, 2]
    third += 360.0 * np.round((current - third) / 360.0)
    triple = np.column_stack([held[rows], angles[offset + rows, 1], third])
    same = angle(from_euler(triple, order, degrees=True), q) <= 1e-12
    out = angles.copy()
    out[offset + rows[same]] = triple[same]
    return out


def _check_rest(joint: Joint, bvh_joint: BvhJoint, track: Track | None) -> None:
    """Refuse a rest pose BVH cannot hold: a scale, or a rotation on a joint without rotation channels."""
    if track is None or track.scales is None:
        off = max(abs(s - 1.0) for s in joint.scale)
        if off > SCALE_TOLERANCE:
            raise _refuse(f"joint {joint.name!r} has a rest scale of {' '.join(f'{s:.6g}' for s in joint.scale)}, "
                          f"and BVH has no scale (only scales within {SCALE_TOLERANCE:g} of 1 are written as 1)",
                          joint.track)
    if not bvh_joint.rotation_order and (track is None or track.rotations is None) and has_rest_rotation(joint):
        raise _refuse(f"joint {joint.name!r} has a rest rotation, and its BVH joint has no rotation channels to "
                      "hold it (BVH's HIERARCHY keeps only an OFFSET)", joint.track)


def _check_expressible(track: Track | None, joint: Joint, bvh_joint: BvhJoint, scale: float) -> None:
    _check_rest(joint, bvh_joint, track)
    if track is None:
        return
    if track.scales is not None:
        off = float(np.abs(track.scales - 1.0).max())
        if off > SCALE_TOLERANCE:
            raise _refuse(f"BVH has no scale channels, and the track scales its joint (by up to {off:.6g} away "
                          f"from 1, more than the {SCALE_TOLERANCE:g} accepted)", track.name)
    positions = {c[0] for c in bvh_joint.channels if c.endswith("position")}
    fixed = [_AXES.index(a) for a in _AXES if a not in positions]
    if track.translations is not None and fixed:
        drift = np.abs(track.translations[:, fixed] - np.asarray(joint.offset)[fixed]).max()
        if drift > _WRITE_TOLERANCE * scale:
            raise _refuse(f"the track moves joint {joint.name!r} {drift:.6g} away from its OFFSET on an axis "
                          "without a position channel", track.name)
    if not bvh_joint.rotation_order and track.rotations is not None:
        turned = np.linalg.norm(track.rotations[:, 1:], axis=1).max()  # sin of half the angle
        if turned > _WRITE_TOLERANCE:
            raise _refuse(f"the track rotates joint {joint.name!r}, which has no rotation channels", track.name)


def _motion(hierarchy: Hierarchy, layout: BvhLayout, tracks: dict[str, Track], frames: int) -> NDArray[np.float64]:
    scale = 1.0 + max((abs(c) for j in hierarchy.joints for c in j.offset), default=0.0)
    columns = []
    for joint, bvh_joint in zip(hierarchy.joints, layout.joints, strict=True):
        track = tracks.get(joint.track) if joint.track is not None else None
        _check_expressible(track, joint, bvh_joint, scale)
        rotation = iter(_rotation_columns(track, joint, bvh_joint, frames).T) if bvh_joint.rotation_order else iter(())
        for name in bvh_joint.channels:
            if name.endswith("rotation"):
                columns.append(next(rotation))
            elif track is None or track.translations is None:
                columns.append(np.full(frames, joint.offset[_AXES.index(name[0])]))
            else:
                columns.append(track.translations[:, _AXES.index(name[0])])
    return np.column_stack(columns) if columns else np.empty((frames, 0))


def _number(value: float) -> str:
    return orjson.dumps(float(value)).decode()


def _header_lines(hierarchy: Hierarchy, layout: BvhLayout) -> Iterator[str]:
    children: dict[int, list[int]] = {}
    for index, joint in enumerate(hierarchy.joints):
        children.setdefault(joint.parent, []).append(index)
    yield "HIERARCHY"
    # Depth-first with an explicit stack: a deep chain must not hit Python's recursion limit.
    stack: list[tuple[Any, int]] = [(index, 0) for index in reversed(children.get(-1, []))]
    while stack:
        item, depth = stack.pop()
        pad = "\t" * depth
        if isinstance(item, str):
            yield pad + item
            continue
        joint, bvh_joint = hierarchy.joints[item], layout.joints[item]
        if "\n" in joint.name or "\r" in joint.name or "{" in joint.name or "}" in joint.name:
            raise _refuse(f"joint name {joint.name!r} cannot be written in BVH (line breaks or braces)")
        yield f"{pad}{'ROOT' if joint.parent < 0 else 'JOINT'} {joint.name}"
        yield pad + "{"
        yield f"{pad}\tOFFSET {' '.join(map(_number, joint.offset))}"
        yield f"{pad}\tCHANNELS {len(bvh_joint.channels)} {' '.join(bvh_joint.channels)}"
        later: list[tuple[Any, int]] = [(pad + "}", 0)]
        for site in reversed(bvh_joint.end_sites):
            later.append((f"{pad}\t}}", 0))
            later.append((f"{pad}\t\tOFFSET {' '.join(map(_number, site))}", 0))
            later.append((f"{pad}\t{{", 0))
            later.append((f"{pad}\tEnd Site", 0))
        later.extend((child, depth + 1) for child in reversed(children.get(item, [])))
        stack.extend(later)


_COMMA_TO_SPACE = bytes.maketrans(b",", b" ")


def _motion_text(values: NDArray[np.float64]) -> bytes:
    # orjson writes every float with its shortest round-trip digits, in C; rows become lines.
    text = orjson.dumps(np.ascontiguousarray(values), option=orjson.OPT_SERIALIZE_NUMPY)
    return text[2:-2].replace(b"],[", b"\n").translate(_COMMA_TO_SPACE) + b"\n"


def _hierarchy_of(animation: Animation) -> Hierarchy:
    hierarchy = animation.source.get("hierarchy")
    if not isinstance(hierarchy, Hierarchy):
        raise _refuse("BVH needs a joint hierarchy, and this animation has none (read it from a BVH, a USD "
                      "skeleton or glTF nodes to keep one)")
    return hierarchy


def check_structure(animation: Animation, path: str) -> None:
    """Refuse, before any resampling, an animation no grid can make writable as BVH.

    What resampling keeps decides it: a hierarchy, every track animating one of its joints (and
    every joint's track present), rest scales of 1, rotation channels where a rest rotation must go.
    Sample values (scales, drift from an OFFSET) and the grid are checked by :func:`dumps` on what
    is written.

    Raises
    ------
    OutputError
        As :func:`dumps` would for the same reason, naming `path`.
    """
    try:
        hierarchy = _hierarchy_of(animation)
        tracks = _joint_tracks(animation, hierarchy)
        # The joints and channels as written (the frame time does not change them), so that the refusal
        # names the joint as dumps would.
        hierarchy, layout = _writable_layout(animation, hierarchy, tracks, 1.0)
        for joint, bvh_joint in zip(hierarchy.joints, layout.joints, strict=True):
            _check_rest(joint, bvh_joint, tracks.get(joint.track) if joint.track is not None else None)
    except QuatanimError as exc:
        raise exc.at(path=path) from None


def _no_options(options: dict[str, Any]) -> None:
    given = sorted(name for name, value in options.items() if value not in (None, False))
    if given:
        raise OutputError(f"BVH output takes no writer options, got {', '.join(given)}")


def dumps(animation: Animation, **options: Any) -> bytes:
    """The BVH file for `animation` (see the module docstring), as bytes.

    `options` are accepted for the common writer interface; BVH has none, so
    any that is set (not None or False) is refused.

    Raises
    ------
    OutputError
        If the animation has no hierarchy, its tracks are not on one uniform
        grid, or they move in ways the BVH channels cannot express.
    """
    _no_options(options)
    hierarchy = _hierarchy_of(animation)
    tracks = _joint_tracks(animation, hierarchy)
    times = _frame_grid(tracks)
    frame_time = _frame_time(animation, times)
    _warn_start(animation, times)
    hierarchy, layout = _writable_layout(animation, hierarchy, tracks, frame_time)
    values = _motion(hierarchy, layout, tracks, times.size)
    header = "\n".join(_header_lines(hierarchy, layout))
    motion = f"\nMOTION\nFrames: {times.size}\nFrame Time: {_number(frame_time)}\n".encode()
    return header.encode() + motion + (_motion_text(values) if values.shape[1] else b"\n" * times.size)


def write(animation: Animation, path: str, **options: Any) -> None:
    """Write a BVH file at `path` (see :func:`dumps`)."""
    data = dumps(animation, **options)
    with open(path, "wb") as handle:
        handle.write(data)
