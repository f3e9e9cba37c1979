"""The fast paths of BVH reading give what the general paths give, bit for bit.

Each fast path (the line-by-line HIERARCHY reader, the SWAR number parser, the
closed-form Euler product, the component-wise normalization, tracks built
without re-validation) is checked against the general code it stands in for.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quatanim import euler, quat
from quatanim.io import bvh
from quatanim.model import Track

from helpers import DATA, SHARED_ASSETS

ASSETS = SHARED_ASSETS / "bvh"
FILES = sorted(DATA.glob("*.bvh")) + (sorted(ASSETS.glob("*.bvh")) if ASSETS.is_dir() else [])


def _header(path: Path) -> str:
    data = path.read_bytes()
    return data[:bvh._find_motion(data).start()].decode()


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_line_hierarchy_reads_every_file_as_the_token_parser(path):
    text = _header(path)
    fast = bvh._line_hierarchy(text)
    assert fast is not None  # every exporter writes one statement per line
    assert fast == bvh._HierarchyParser(text, str(path)).parse(complete=True)


_WORDS = ["{", "}", "ROOT", "JOINT", "End", "Site", "OFFSET", "CHANNELS", "3", "6", "1e5", "nan", "-0.5",
          "Xrotation", "yROTATION", "Zposition", "Wrotation", "HIERARCHY", "a b", ""]


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_line_hierarchy_accepts_only_what_the_token_parser_reads_the_same(data):
    lines = (DATA / "positions6.bvh").read_text().split("MOTION")[0].splitlines()
    for _ in range(data.draw(st.integers(1, 3))):
        at = data.draw(st.integers(0, len(lines) - 1))
        action = data.draw(st.sampled_from(["drop", "repeat", "word", "join"]))
        if action == "drop":
            del lines[at]
        elif action == "repeat":
            lines.insert(at, lines[at])
        elif action == "join" and at + 1 < len(lines):
            lines[at:at + 2] = [lines[at] + " " + lines[at + 1]]
        else:
            words = lines[at].split() or [""]
            words[data.draw(st.integers(0, len(words) - 1))] = data.draw(st.sampled_from(_WORDS))
            lines[at] = " ".join(words)
    text = "\n".join(lines) + "\n"
    fast = bvh._line_hierarchy(text)
    if fast is not None:  # else the token parser decides, and words any error
        assert fast == bvh._HierarchyParser(text, "x.bvh").parse(complete=True)


@pytest.mark.parametrize("seq", euler.SEQUENCES)
def test_from_euler_is_the_product_of_elementary_rotations_bit_for_bit(seq):
    rng = np.random.default_rng(3)
    angles = rng.uniform(-400, 400, (3000, 3))
    angles[:1000] = rng.choice([0.0, -0.0, 90.0, -180.0, 180.0, 360.0, 1e-300], (1000, 3))
    radians = np.deg2rad(angles)
    parts = []
    for n, axis in enumerate(seq.lower()):
        q = np.zeros((angles.shape[0], 4))
        q[:, 0] = np.cos(0.5 * radians[:, n])
        q[:, 1 + "xyz".index(axis)] = np.sin(0.5 * radians[:, n])
        parts.append(q)
    if seq.isupper():
        expected = quat.multiply(quat.multiply(parts[0], parts[1]), parts[2])
    else:
        expected = quat.multiply(parts[2], quat.multiply(parts[1], parts[0]))
    got = euler.from_euler(angles, seq, degrees=True)
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(np.signbit(got), np.signbit(expected))


def test_scaled_unit_equals_max_and_norm_bit_for_bit():
    rng = np.random.default_rng(4)
    q = rng.normal(size=(5000, 4)) * np.exp(rng.uniform(-600, 600, (5000, 1)))
    q[:500] = rng.choice([0.0, -0.0, 1.0, -1.0, 5e-324, 1e300], (500, 4))
    unit, norms = quat.scaled_unit(q)
    scale = np.max(np.abs(q), axis=-1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        scaled = q / scale
        length = np.linalg.norm(scaled, axis=-1, keepdims=True)
        np.testing.assert_array_equal(unit, scaled / length)
        np.testing.assert_array_equal(norms, np.where(scale == 0, 0.0, scale * length)[..., 0])


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_tracks_equal_validated_tracks(path):
    """Tracks built from the block validated once equal ``Track(...)`` built joint by joint."""
    animation = bvh.read(str(path))
    layout = animation.source["bvh"]
    data = path.read_bytes()
    values, _ = bvh.parse_numbers(data, data.index(b"\n", data.index(b"Frame Time")) + 1)
    motion = values.reshape(len(animation.tracks[0]), -1)
    column = 0
    for track, joint, skeleton in zip(animation.tracks, layout.joints, animation.source["hierarchy"].joints,
                                      strict=True):
        columns = {name: column + k for k, name in enumerate(joint.channels)}
        column += len(joint.channels)
        rotations = None
        if joint.rotation_order:
            angles = motion[:, [columns[f"{a}rotation"] for a in joint.rotation_order]]
            rotations = quat.make_continuous(euler.from_euler(angles, joint.rotation_order, degrees=True))
        translations = np.tile(skeleton.offset, (motion.shape[0], 1))
        for axis, letter in enumerate("XYZ"):
            if f"{letter}position" in columns:
                translations[:, axis] = motion[:, columns[f"{letter}position"]]
        expected = Track(track.name, np.arange(motion.shape[0], dtype=float), rotations, translations)
        for field in ("times", "rotations", "translations", "rotation_norms", "scales"):
            got, want = getattr(track, field), getattr(expected, field)
            assert (got is None) == (want is None), field
            if got is not None:
                np.testing.assert_array_equal(got, want)
                assert not got.flags.writeable and got.flags.c_contiguous, field


@given(st.lists(st.from_regex(r"[+-]?[0-9]{0,9}\.?[0-9]{0,9}", fullmatch=True).filter(
    lambda w: any(c.isdigit() for c in w)), min_size=1, max_size=30), st.integers(0, 40))
def test_parse_numbers_from_an_offset(words, start):
    """Numbers after `start` (padded or not: the SWAR reads 16 bytes before each token's end)."""
    data = b"x" * start + " ".join(words).encode()
    values, starts = bvh.parse_numbers(data, start)
    np.testing.assert_array_equal(values, [float(w) for w in words])
    np.testing.assert_array_equal(np.signbit(values), [float(w) < 0 or w.startswith("-") for w in words])
    assert [data[start + s:start + s + len(w)].decode() for s, w in zip(starts.tolist(), words, strict=True)] == words
