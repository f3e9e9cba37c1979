"""BVH in and out, against forward kinematics computed independently with scipy.

The reference side never touches quatanim.io.bvh: `naive_bvh` below parses a
file token by token in plain Python, and `scipy_fk` turns its channel values
into global joint positions with scipy's Rotation (uppercase = intrinsic, the
BVH convention R = R_c1 R_c2 R_c3).
"""

from __future__ import annotations

import os
import pickle
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from quatanim import io
from quatanim.cli import main
from quatanim.errors import InvalidDataError, OutputError, QuatanimWarning
from quatanim.io import bvh, jsonio
from quatanim.model import Animation, Hierarchy, Joint, Track

from helpers import DATA, ROOT

ASSETS = Path(os.environ.get("QUATANIM_TEST_ASSETS", ROOT.parent / "shared" / "assets"))
SHARED_CLIPS = ["cmu_002_01.bvh", "cmu_002_02.bvh", "cmu_003_01.bvh", "bvhtools_test3.bvh",
                "bvhtoolbox_test_freebvh.bvh"]
ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]
LOCAL_FILES = [f"order_{o}.bvh" for o in ORDERS] + ["positions6.bvh", "walk120.bvh", "crlf_tabs.bvh"]


def shared_clip(name: str) -> Path:
    path = ASSETS / "bvh" / name
    if not path.exists():
        pytest.skip(f"shared BVH clips not present ({ASSETS / 'bvh'} is absent; set QUATANIM_TEST_ASSETS)")
    return path


def clip_path(name: str) -> Path:
    return DATA / name if (DATA / name).exists() else shared_clip(name)


# --------------------------------------------------------------------------- independent reference


def naive_bvh(text: str):
    """Plain-Python BVH parser: joints as dicts (name, parent, offset, channels) and the frames."""
    tokens = text.split()
    joints, stack, i = [], [], 0
    assert tokens[0] == "HIERARCHY"
    i = 1
    while tokens[i] != "MOTION":
        tok = tokens[i]
        if tok in ("ROOT", "JOINT"):
            joints.append({"name": tokens[i + 1], "parent": stack[-1] if stack else -1})
            stack.append(len(joints) - 1)
            i += 3  # name, "{"
        elif tok == "End":
            stack.append(None)
            i += 3  # "Site", "{"
        elif tok == "OFFSET":
            offset = [float(v) for v in tokens[i + 1:i + 4]]
            if stack[-1] is not None:
                joints[stack[-1]]["offset"] = offset
            i += 4
        elif tok == "CHANNELS":
            n = int(tokens[i + 1])
            joints[stack[-1]]["channels"] = tokens[i + 2:i + 2 + n]
            i += 2 + n
        elif tok == "}":
            stack.pop()
            i += 1
        else:
            raise AssertionError(tok)
    assert tokens[i + 1] == "Frames:" and tokens[i + 3] == "Frame"
    frames, frame_time = int(tokens[i + 2]), float(tokens[i + 5])
    values = [float(v) for v in tokens[i + 6:]]
    width = sum(len(j["channels"]) for j in joints)
    assert len(values) == frames * width
    return joints, np.array(values).reshape(frames, width), frame_time


def scipy_fk(joints, frames):
    """Global joint positions (frames, joints, 3) straight from the channel values."""
    count = frames.shape[0]
    rotations, positions = [], []
    column = 0
    for joint in joints:
        translation = np.tile(joint["offset"], (count, 1))
        order, angles = "", []
        for name in joint["channels"]:
            if name.endswith("position"):
                translation[:, "XYZ".index(name[0])] = frames[:, column]
            else:
                order += name[0]
                angles.append(frames[:, column])
            column += 1
        local = Rotation.from_euler(order, np.column_stack(angles), degrees=True) if order else Rotation.identity(count)
        if joint["parent"] < 0:
            rotations.append(local)
            positions.append(translation)
        else:
            parent_rot, parent_pos = rotations[joint["parent"]], positions[joint["parent"]]
            rotations.append(parent_rot * local)
            positions.append(parent_pos + parent_rot.apply(translation))
    return np.stack(positions, axis=1)


def quatanim_fk(animation: Animation) -> np.ndarray:
    """Global joint positions from the tracks and source["hierarchy"] (quaternions -> matrices by hand)."""
    hierarchy = animation.source["hierarchy"]
    matrices, positions = [], []
    for joint in hierarchy.joints:
        track = animation[joint.track]
        count = len(track)
        if track.rotations is None:
            local = np.broadcast_to(np.eye(3), (count, 3, 3))
        else:
            w, x, y, z = track.rotations.T
            local = np.stack([
                np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
            ], -2)
        translation = track.translations if track.translations is not None else np.tile(joint.offset, (count, 1))
        if joint.parent < 0:
            matrices.append(local)
            positions.append(translation)
        else:
            parent_m, parent_p = matrices[joint.parent], positions[joint.parent]
            matrices.append(parent_m @ local)
            positions.append(parent_p + np.einsum("nij,nj->ni", parent_m, translation))
    return np.stack(positions, axis=1)


def relative_error(a, b) -> float:
    return float(np.abs(a - b).max() / max(1.0, np.abs(b).max()))


# --------------------------------------------------------------------------- reading


@pytest.mark.parametrize("name", LOCAL_FILES + SHARED_CLIPS)
def test_forward_kinematics_matches_scipy(name):
    path = clip_path(name)
    joints, frames, _ = naive_bvh(path.read_text())
    animation = bvh.read(str(path))
    assert [t.name for t in animation.tracks] == [j["name"] for j in joints]
    assert relative_error(quatanim_fk(animation), scipy_fk(joints, frames)) <= 1e-9


def test_read_rotations_are_sign_continuous_across_wrapped_angles():
    angles = np.zeros((6, 1, 3))
    angles[:, 0, 0] = [170, 179, -179, -170, 175, -175]  # wrapped at ±180: the quaternions' signs flip
    animation = bvh.loads(chain_text(["ZXY"], angles, np.zeros((6, 1, 3))).encode())
    q = animation.tracks[0].rotations
    assert (np.sum(q[1:] * q[:-1], axis=1) > 0).all()
    expected = Rotation.from_euler("ZXY", angles[:, 0], degrees=True)
    assert (Rotation.from_quat(q[:, [1, 2, 3, 0]]).inv() * expected).magnitude().max() < 1e-12


@pytest.mark.parametrize("order", ORDERS)
def test_local_rotation_is_the_channel_product(order):
    """R = R_c1 R_c2 R_c3 on column vectors, checked per joint against scipy's matrices."""
    path = DATA / f"order_{order}.bvh"
    _, frames, _ = naive_bvh(path.read_text())
    animation = bvh.read(str(path))
    spine = animation["Spine"]
    column = 6 + 0  # the root has 6 channels; Spine comes next
    angles = np.radians(frames[:, column:column + 3])
    elementary = {"X": lambda a: Rotation.from_rotvec(np.outer(a, [1, 0, 0])),
                  "Y": lambda a: Rotation.from_rotvec(np.outer(a, [0, 1, 0])),
                  "Z": lambda a: Rotation.from_rotvec(np.outer(a, [0, 0, 1]))}
    first, second, third = (elementary[axis](angles[:, k]) for k, axis in enumerate(order))
    product = first * second * third
    got = Rotation.from_quat(spine.rotations[:, [1, 2, 3, 0]])
    assert np.abs((got.inv() * product).magnitude()).max() < 1e-12


def test_position_channels_replace_the_offset():
    _, frames, _ = naive_bvh((DATA / "positions6.bvh").read_text())
    animation = bvh.read(str(DATA / "positions6.bvh"))
    # Joint b: CHANNELS 6 Zposition Xposition Yposition ...; its columns start after root (6) and a (6).
    b = animation["b"]
    np.testing.assert_array_equal(b.translations, frames[:, [13, 14, 12]])
    # Joint e: rotations only, so its translation is its OFFSET.
    np.testing.assert_array_equal(animation["e"].translations, np.tile([-3.0, 1.0, 0.0], (9, 1)))
    assert animation["c"].rotations is None  # positions only


def test_hierarchy_and_layout_are_kept_and_picklable():
    animation = bvh.read(str(DATA / "positions6.bvh"))
    hierarchy = animation.source["hierarchy"]
    assert [(j.name, j.parent, j.offset, j.track) for j in hierarchy.joints][:3] == [
        ("root", -1, (1.0, 2.0, 3.0), "root"), ("a", 0, (0.0, 5.0, 0.0), "a"), ("b", 1, (0.0, 4.0, 1.0), "b")]
    assert [j.parent for j in hierarchy.joints] == [-1, 0, 1, 2, 3, 0]
    layout = animation.source["bvh"]
    assert layout.joints[4].channels == ("Yrotation", "Xposition", "Zrotation", "Zposition", "Xrotation", "Yposition")
    assert layout.joints[4].rotation_order == "YZX"
    assert layout.joints[4].end_sites == ((1.0, 1.0, 1.0),)
    assert layout.frame_time == 0.041667
    again = pickle.loads(pickle.dumps(animation.source))
    assert again["hierarchy"] == hierarchy and again["bvh"] == layout


@pytest.mark.parametrize(("frame_time", "rate"), [
    ("0.016667", 60.0), ("0.0333333", 30.0), ("0.041667", 24.0), ("0.008333", 120.0), ("0.04", 25.0),
    ("1", 1.0), ("0.0123", 1 / 0.0123), ("2.5", 0.4), ("0.0166", 1 / 0.0166),
])
def test_frame_time_snaps_to_whole_rates(frame_time, rate):
    text = (DATA / "walk120.bvh").read_text().replace("Frame Time: 0.008333", f"Frame Time: {frame_time}")
    animation = bvh.loads(text.encode())
    assert animation.time_codes_per_second == rate
    np.testing.assert_array_equal(animation.tracks[0].times, np.arange(41.0))


def test_crlf_and_tabs_are_accepted():
    path = DATA / "crlf_tabs.bvh"
    assert b"\r\n" in path.read_bytes() and b"\t" in path.read_bytes()
    animation = bvh.read(str(path))
    unix = bvh.loads(path.read_bytes().replace(b"\r\n", b"\n").replace(b"\t", b" "))
    for a, b in zip(animation.tracks, unix.tracks, strict=True):
        np.testing.assert_array_equal(a.rotations, b.rotations)
        np.testing.assert_array_equal(a.translations, b.translations)
    assert animation.time_codes_per_second == 30.0


def test_joint_names_may_hold_spaces_and_colons():
    text = (DATA / "walk120.bvh").read_text().replace("JOINT thigh", "JOINT mixamorig:Left Up Leg")
    animation = bvh.loads(text.encode())
    assert [t.name for t in animation.tracks] == ["pelvis", "mixamorig:Left Up Leg", "shin"]


def test_bvh_to_json_writes_one_track_per_joint():
    animation = bvh.read(str(DATA / "positions6.bvh"))
    doc = jsonio.loads(jsonio.dumps(animation))
    assert [t.name for t in doc.tracks] == ["root", "a", "b", "c", "d", "e"]
    np.testing.assert_allclose(doc["d"].rotations, animation["d"].rotations, rtol=0, atol=1e-15)  # renormalized
    np.testing.assert_array_equal(doc["d"].translations, animation["d"].translations)


# --------------------------------------------------------------------------- numbers


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.decimals(allow_nan=False, allow_infinity=False, places=6).map(str),
    st.integers(-10**20, 10**20).map(str),
    st.builds(lambda s, a, b: f"{s}{a}.{b}", st.sampled_from(["", "-", "+"]),
              st.text("0123456789", max_size=12), st.text("0123456789", min_size=1, max_size=12)),
), min_size=1, max_size=40), st.sampled_from([" ", "\t", "\n", "\r\n", "  \t "]))
def test_parse_numbers_equals_float(words, separator):
    data = (separator.join(words) + separator).encode()
    values, starts = bvh.parse_numbers(data)
    expected = np.array([float(w) for w in words])
    np.testing.assert_array_equal(values, expected)
    np.testing.assert_array_equal(np.signbit(values), np.signbit(expected))
    assert [data[s:s + len(w)].decode() for s, w in zip(starts.tolist(), words, strict=True)] == words


def test_parse_numbers_across_pieces(monkeypatch):
    monkeypatch.setattr(bvh, "CHUNK_BYTES", 64)
    rng = np.random.default_rng(5)
    rows = rng.uniform(-200, 200, size=(50, 7)).round(6)
    data = "\n".join(" ".join(f"{v:.6f}" for v in row) for row in rows).encode()
    values, _ = bvh.parse_numbers(data)
    np.testing.assert_array_equal(values, rows.ravel())


BAD_WORDS = ["nan", "inf", "-Infinity", "1_0", "1e999", "1.2.3", "--1", "12a", "0x10", ".", "1e", "e5", "1-2"]


@pytest.mark.parametrize("word", BAD_WORDS)
def test_parse_numbers_refuses(word):
    with pytest.raises(ValueError) as caught:
        bvh.parse_numbers(f"1 2 {word} 4".encode())
    assert caught.value.args == (word, 4)


def test_parse_numbers_in_bulk_equals_float():
    """Many 17-digit numbers (as quatanim writes them) take the one-call path; same values."""
    rng = np.random.default_rng(7)
    words = [repr(v) for v in rng.normal(0, 100, 500).tolist()] + ["1e-300", "-2.5E+10", "7"]
    data = " ".join(words).encode()
    values, _ = bvh.parse_numbers(data)
    np.testing.assert_array_equal(values, [float(w) for w in words])


@pytest.mark.parametrize("word", BAD_WORDS)
def test_parse_numbers_in_bulk_refuses(word):
    words = [repr(v) for v in np.random.default_rng(8).normal(0, 100, 300).tolist()]
    words[200] = word
    data = " ".join(words).encode()
    with pytest.raises(ValueError) as caught:
        bvh.parse_numbers(data)
    assert caught.value.args == (word, len(" ".join(words[:200])) + 1)


def general_path_refused(*args, **kwargs):
    raise RuntimeError("the general number path was used")


FIXED_WORDS = st.integers(1, 15).flatmap(lambda places: st.lists(st.builds(
    lambda sign, whole, fraction: f"{sign}{whole}.{fraction}",
    st.sampled_from(["", "-"]), st.text("0123456789", max_size=15 - places),
    st.text("0123456789", min_size=places, max_size=places)), min_size=1, max_size=60))


@settings(max_examples=300, deadline=None)
@given(FIXED_WORDS, st.sampled_from([" ", "\t", "\n", "\r\n", " \n"]))
def test_fixed_point_numbers_equal_float(words, separator):
    """Numbers that all have one count of places (as %f writes them) take their own path, to the same values."""
    data = (separator.join(words) + separator).encode()
    values, _ = bvh.parse_numbers(data)
    expected = np.array([float(w) for w in words])
    np.testing.assert_array_equal(values, expected)
    np.testing.assert_array_equal(np.signbit(values), np.signbit(expected))  # "-0.000" is -0.0


def test_fixed_point_numbers_do_not_use_the_general_path(monkeypatch):
    monkeypatch.setattr(bvh, "_fast_decimals", general_path_refused)
    words = ["-0.000002", "179.923309", "-170.432465", ".500000", "-.250000", "0.000000", "-0.000000"]
    values, _ = bvh.parse_numbers(" ".join(words).encode())
    np.testing.assert_array_equal(values, [float(w) for w in words])


@pytest.mark.parametrize("odd", ["7", "+1.500000", "1.25", "1.500000e3", "5", "1.5.00000", "-", "12345678901234.567890"])
def test_a_number_off_the_fixed_format_takes_the_general_path(monkeypatch, odd):
    """One number that is not like the first ("5" after "1.000000" even has a dot 7 bytes before its end)."""
    words = ["1.000000", "-2.500000", odd, "3.000000"]
    data = " ".join(words).encode()
    monkeypatch.setattr(bvh, "_fast_decimals", general_path_refused)
    with pytest.raises(RuntimeError, match="general number path"):
        bvh.parse_numbers(data)
    monkeypatch.undo()
    try:
        expected = [float(w) for w in words]
    except ValueError:
        with pytest.raises(ValueError):
            bvh.parse_numbers(data)
    else:
        np.testing.assert_array_equal(bvh.parse_numbers(data)[0], expected)


def test_errors_are_found_in_file_order_across_pieces(tmp_path, monkeypatch):
    """A short line early and a non-number later: the non-number is reported, as a whole-text parse finds it."""
    monkeypatch.setattr(bvh, "CHUNK_BYTES", 256)
    lines = list(GOOD_LINES)
    lines[MOTION_LINE + 3] += " 1.5"  # a frame with one value too many, in an early piece
    words = lines[MOTION_LINE + 30].split(" ")
    words[2] = "x1"
    lines[MOTION_LINE + 30] = " ".join(words)
    error = bad("\n".join(lines) + "\n", tmp_path)
    assert (error.location.line, error.message) == (MOTION_LINE + 31, "expected a number, got 'x1'")


@pytest.mark.parametrize("chunk", [256, bvh.CHUNK_BYTES])
def test_a_long_and_a_short_frame_are_refused_though_the_count_adds_up(tmp_path, monkeypatch, chunk):
    monkeypatch.setattr(bvh, "CHUNK_BYTES", chunk)
    lines = list(GOOD_LINES)
    lines[MOTION_LINE + 3] += " 1.5"
    lines[MOTION_LINE + 30] = lines[MOTION_LINE + 30].rsplit(" ", 1)[0]
    error = bad("\n".join(lines) + "\n", tmp_path)
    assert (error.location.line, error.message) == (
        MOTION_LINE + 4, "a frame has 13 values, expected 12 (one per channel in HIERARCHY)")


@pytest.mark.parametrize("name", LOCAL_FILES + SHARED_CLIPS)
@pytest.mark.parametrize("block", [1, bvh.BLOCK_QUATERNIONS])
def test_rotations_are_one_conversion_of_every_frame(name, block, monkeypatch):
    """Steady joints converted once and the others in blocks give what one conversion of everything gives."""
    from quatanim.euler import from_euler
    from quatanim.quat import make_continuous, scaled_unit

    monkeypatch.setattr(bvh, "BLOCK_QUATERNIONS", block)
    path = clip_path(name)
    joints, frames, _ = naive_bvh(path.read_text())
    animation = bvh.read(str(path))
    column = 0
    for joint in joints:
        rotation = [column + k for k, c in enumerate(joint["channels"]) if c.endswith("rotation")]
        order = "".join(joint["channels"][k - column][0] for k in rotation)
        column += len(joint["channels"])
        track = animation[joint["name"]]
        if not order:
            assert track.rotations is None
            continue
        unit, norms = scaled_unit(make_continuous(from_euler(frames[:, rotation], order, degrees=True)))
        np.testing.assert_array_equal(track.rotations, unit)
        np.testing.assert_array_equal(track.rotation_norms, norms)


def test_a_channel_of_zeros_and_minus_zeros_gives_each_frame_its_rotation():
    """0.0 and -0.0 compare equal; the steady-joint test compares bits, so each frame gets its own conversion."""
    from quatanim.euler import from_euler
    from quatanim.quat import scaled_unit

    text = ("HIERARCHY\nROOT a\n{\n OFFSET 0 0 0\n CHANNELS 3 Zrotation Yrotation Xrotation\n End Site\n {\n"
            "  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 4\nFrame Time: 0.1\n"
            "0.0 -0.0 0.0\n-0.0 -0.0 0.0\n0.0 0.0 -0.0\n-0.0 0.0 0.0\n")
    track = bvh.loads(text.encode())["a"]
    angles = np.array([[0.0, -0.0, 0.0], [-0.0, -0.0, 0.0], [0.0, 0.0, -0.0], [-0.0, 0.0, 0.0]])
    expected, _ = scaled_unit(from_euler(angles, "ZYX", degrees=True))
    np.testing.assert_array_equal(track.rotations, expected)
    np.testing.assert_array_equal(np.signbit(track.rotations), np.signbit(expected))


# --------------------------------------------------------------------------- the HIERARCHY fast path


def header_of(text: str) -> str:
    return text[:text.index("MOTION")]


def hierarchy_paths(text: str):
    """(statement parser, line parser, token parser) joints of a HIERARCHY text."""
    header = header_of(text)
    return (bvh._statement_hierarchy(header.encode(), header), bvh._line_hierarchy(header),
            bvh._HierarchyParser(header, "x.bvh").parse(complete=True))


@pytest.mark.parametrize("name", [*LOCAL_FILES, "branches.bvh", *SHARED_CLIPS])
def test_statement_hierarchy_reads_the_usual_layout_as_the_token_parser(name):
    fast, lines, tokens = hierarchy_paths(clip_path(name).read_text())
    assert fast is not None
    assert fast == lines == tokens


SMALL = ("HIERARCHY\nROOT hips\n{\n\tOFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation "
         "Yrotation\n\tJOINT spine\n\t{\n\t\tOFFSET 0 9.5 -1e-2\n\t\tCHANNELS 3 zrotation XROTATION Yrotation\n"
         "\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 0 1 0\n\t\t}\n\t}\n\tJOINT leg\n\t{\n\t\tOFFSET 1 -2 .5\n"
         "\t\tCHANNELS 3 Xrotation Yrotation Zrotation\n\t}\n}\nMOTION\n")


@pytest.mark.parametrize(("old", "new", "fast"), [
    ("", "", True),
    ("\n", "\r\n", True),
    ("\t", "    ", True),
    ("JOINT spine\n", "JOINT spine   \n\n", False),  # a blank line between a name and its "{"
    ("JOINT spine\n\t{", "JOINT spine {", False),  # "{" on the name's line
    ("ROOT hips", "ROOT  my  hips", True),  # a name with spaces, read as "my hips"
    ("ROOT hips", "ROOT H\u00fcfte", False),  # not ASCII
    ("ROOT hips", "ROOT a\u00a0b", False),  # a blank that str.split() knows
    ("}\n}\nMOTION", "}\n}\n\n\nMOTION", True),
    ("\t\tEnd Site\n", "\n\t\tEnd   Site\n", True),
    ("OFFSET 1 -2 .5\n\t\tCHANNELS 3 Xrotation Yrotation Zrotation",
     "CHANNELS 3 Xrotation Yrotation Zrotation\n\t\tOFFSET 1 -2 .5", False),  # CHANNELS before OFFSET
    ("OFFSET 1 -2 .5", "OFFSET +1. -2E0 .5e+0", True),
])
def test_statement_hierarchy_takes_what_it_can_and_leaves_the_rest(old, new, fast):
    text = SMALL.replace(old, new, 1)
    statement, lines, tokens = hierarchy_paths(text)
    assert (statement is not None) == fast
    assert (statement or lines) == tokens


@pytest.mark.parametrize(("old", "new"), [
    ("OFFSET 0 9.5 -1e-2", "OFFSET 0 9.5 -1e999"),  # not finite
    ("OFFSET 0 9.5 -1e-2", "OFFSET 0 9.5 1-2"),
    ("OFFSET 0 9.5 -1e-2", "OFFSET 0 9.5 e5"),
    ("CHANNELS 3 Xrotation Yrotation Zrotation", "CHANNELS 3 Xrotation Yrotation Wrotation"),
    ("JOINT leg", "JOINT spine"),  # a repeated name
    ("ROOT hips", "ROOT a\x0bb"),  # a line break that str.splitlines() knows, inside a name
    ("JOINT leg", "ROOT leg"),  # a ROOT inside a joint
    ("\t}\n}\nMOTION", "\t}\n}\n}\nMOTION"),  # one "}" too many
    ("\t}\n}\nMOTION", "\t}\nMOTION"),  # one "}" missing
    ("\t\tEnd Site", "\t\tEnd Site\n\t\t}\n\t\t}\n\t\tEnd Site"),
])
def test_statement_hierarchy_leaves_every_error_to_the_token_parser(old, new):
    text = SMALL.replace(old, new, 1)
    assert text != SMALL
    header = header_of(text)
    assert bvh._statement_hierarchy(header.encode(), header) is None
    with pytest.raises(InvalidDataError):
        bvh.loads(text.encode() + b"Frames: 1\nFrame Time: 1\n" + b"0 " * 12 + b"\n")


@pytest.mark.parametrize("text", [
    SMALL.replace("JOINT leg", "JOINT leg " + "JOINT a " * 50000, 1),  # a keyword line that goes on and on
    SMALL.replace("JOINT leg", "JOINT leg " + "JOINT a " * 50000 + "{", 1),  # ... and ends with its "{"
    SMALL.replace("ROOT hips", "ROOT" + " " * 400000 + "hips {", 1),
    SMALL.replace("CHANNELS 3 Xrotation Yrotation Zrotation", "CHANNELS" + " " * 400000 + "}", 1),
])
def test_statement_hierarchy_reads_long_odd_lines_in_one_pass(text):
    """Lines built to make a backtracking pattern rescan them once per keyword (a hang would show)."""
    header = header_of(text)
    statement = bvh._statement_hierarchy(header.encode(), header)
    try:
        tokens = bvh._HierarchyParser(header, "x.bvh").parse(complete=True)
    except InvalidDataError:
        assert statement is None
        return
    assert (statement or bvh._line_hierarchy(header)) == tokens

# --------------------------------------------------------------------------- writing


def write_and_parse(animation):
    return naive_bvh(bvh.dumps(animation).decode())


@pytest.mark.parametrize("name", LOCAL_FILES + SHARED_CLIPS)
def test_bvh_round_trip_keeps_channels_to_1e9_degrees(name):
    path = clip_path(name)
    joints, frames, frame_time = naive_bvh(path.read_text())
    animation = bvh.read(str(path))
    out_joints, out_frames, out_time = write_and_parse(animation)
    assert [(j["name"], j["parent"], j["channels"]) for j in out_joints] == [
        (j["name"], j["parent"], j["channels"]) for j in joints]
    np.testing.assert_array_equal([j["offset"] for j in out_joints], [j["offset"] for j in joints])
    assert out_time == frame_time  # the rate is unchanged: the file's own Frame Time
    assert np.abs(out_frames - frames).max() <= 1e-9
    # And the text reads back to the same animation.
    again = bvh.loads(bvh.dumps(animation))
    assert relative_error(quatanim_fk(again), scipy_fk(joints, frames)) <= 1e-9


def test_end_sites_are_written_back():
    text = bvh.dumps(bvh.read(str(DATA / "positions6.bvh"))).decode()
    sites = re.findall(r"End Site\s*\{\s*OFFSET ([^\n]*)", text)
    assert sites == ["1.0 1.0 1.0", "0.0 -2.0 0.0"]


@pytest.mark.parametrize(("name", "fps", "every"), [("walk120.bvh", 30, 4), ("walk120.bvh", 60, 2),
                                                   ("cmu_002_01.bvh", 30, 2), ("bvhtools_test3.bvh", 12, 2)])
def test_downsampling_keeps_every_nth_frame(name, fps, every):
    path = clip_path(name)
    _, frames, _ = naive_bvh(path.read_text())
    animation = bvh.read(str(path))
    resampled = animation.resample(fps=fps)
    _, out_frames, out_time = write_and_parse(resampled)
    kept = frames[::every]
    assert out_frames.shape == kept.shape
    assert np.abs(out_frames - kept).max() <= 1e-9
    assert out_time == pytest.approx(1 / fps, rel=1e-15)
    assert bvh.loads(bvh.dumps(resampled)).time_codes_per_second == fps


def test_cli_resample_bvh_to_30_fps(tmp_path):
    path = shared_clip("cmu_002_01.bvh")
    out = tmp_path / "take30.bvh"
    result = CliRunner().invoke(main, ["resample", str(path), "-o", str(out), "--fps", "30"],
                                catch_exceptions=False)
    assert result.exit_code == 0, result.output
    _, frames, _ = naive_bvh(path.read_text())
    _, out_frames, out_time = naive_bvh(out.read_text())
    assert out_frames.shape[0] == 86 and out_time == 1 / 30
    assert np.abs(out_frames - frames[::2]).max() <= 1e-9


def spinning_animation(turns: float, order: str = "ZXY") -> Animation:
    """A root spinning `turns` times about Y, written with a default layout (no source["bvh"])."""
    times = np.arange(0.0, 73.0)
    angle = np.radians(times * 360.0 * turns / 72)
    rotations = np.column_stack([np.cos(angle / 2), 0 * angle, np.sin(angle / 2), 0 * angle])
    translations = np.column_stack([times, np.zeros_like(times), np.zeros_like(times)])
    nod = Rotation.from_euler("x", 30 * np.sin(times)[:, None], degrees=True).as_quat()[:, [3, 0, 1, 2]]
    child = Track("arm", times, nod, np.tile([0.0, 1.0, 0.0], (73, 1)))
    hierarchy = Hierarchy((Joint("hips", -1, (0.0, 0.0, 0.0), "hips"), Joint("arm", 0, (0.0, 1.0, 0.0), "arm")))
    return Animation([Track("hips", times, rotations, translations), child], 24,
                     source={"format": "json", "hierarchy": hierarchy})


def test_written_angles_are_unwrapped_past_360_degrees():
    joints, frames, frame_time = write_and_parse(spinning_animation(2.0))
    assert joints[0]["channels"] == ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"]
    assert joints[1]["channels"] == ["Zrotation", "Xrotation", "Yrotation"]
    yaw = frames[:, 5]
    assert np.abs(np.diff(frames, axis=0)).max() < 180
    np.testing.assert_allclose(yaw, np.arange(73) * 10.0, atol=1e-9)  # 0 .. 720 degrees, no wrap
    assert frame_time == 1 / 24


def test_default_layout_round_trips_forward_kinematics():
    animation = spinning_animation(1.5)
    again = bvh.loads(bvh.dumps(animation))
    assert relative_error(quatanim_fk(again), quatanim_fk(animation)) <= 1e-12
    text = bvh.dumps(animation).decode()
    assert "End Site" in text  # the leaf gets one, at its own offset


def test_default_layout_adds_positions_to_a_moving_joint():
    animation = spinning_animation(1.0)
    arm = animation["arm"]
    moved = Track("arm", arm.times, arm.rotations, np.add(arm.translations, [0.0, 0.0, 0.5]))
    animation = animation.replace_tracks([animation["hips"], moved])
    joints, _, _ = write_and_parse(animation)
    assert joints[1]["channels"] == ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"]
    assert relative_error(quatanim_fk(bvh.loads(bvh.dumps(animation))), quatanim_fk(animation)) <= 1e-12


def test_a_joint_without_track_is_written_at_rest():
    animation = spinning_animation(1.0)
    joints = animation.source["hierarchy"].joints
    tip = Joint("tip", 1, (0.0, 0.5, 0.25), None)
    source = {**animation.source, "hierarchy": Hierarchy((*joints, tip))}
    text = bvh.dumps(Animation(animation.tracks, 24, source=source))
    joints_read, frames, _ = naive_bvh(text.decode())
    assert joints_read[2]["name"] == "tip" and joints_read[2]["offset"] == [0.0, 0.5, 0.25]
    np.testing.assert_array_equal(frames[:, -3:], 0.0)  # its rotation channels: the rest pose
    again = bvh.loads(text)
    np.testing.assert_array_equal(again["tip"].translations, np.tile([0.0, 0.5, 0.25], (73, 1)))


def test_write_refuses_a_track_that_animates_no_joint():
    animation = spinning_animation(1.0)
    extra = Track("prop", animation["hips"].times, animation["hips"].rotations)
    with pytest.raises(OutputError, match="animates no joint of the hierarchy") as caught:
        bvh.dumps(animation.replace_tracks([*animation.tracks, extra]))
    assert caught.value.location.track == "prop"


def test_options_are_refused_by_name():
    animation = bvh.read(str(DATA / "walk120.bvh"))
    with pytest.raises(OutputError, match="BVH output takes no writer options, got rotation_format"):
        bvh.dumps(animation, rotation_format="euler:XYZ", override=False)
    assert bvh.dumps(animation, rotation_format=None) == bvh.dumps(animation)
    with pytest.raises(InvalidDataError, match="BVH input takes no reader options, got animations"):
        bvh.read(str(DATA / "walk120.bvh"), animations=("0",))


def test_write_refuses_an_animation_without_hierarchy():
    animation = Animation([Track("a", [0, 1], [[1, 0, 0, 0], [1, 0, 0, 0]])])
    with pytest.raises(OutputError, match="BVH needs a joint hierarchy, and this animation has none"):
        bvh.dumps(animation)


def test_write_refuses_a_non_uniform_grid():
    animation = bvh.read(str(DATA / "walk120.bvh"))
    resampled = animation.resample(times=[0, 1, 2, 4, 5])
    with pytest.raises(OutputError, match=r"sample times are not evenly spaced \(sample 3 is 2 after"):
        bvh.dumps(resampled)


def test_write_refuses_tracks_on_different_grids():
    animation = bvh.read(str(DATA / "walk120.bvh"))
    shin = animation["shin"].sample([0, 2, 4])
    with pytest.raises(OutputError, match="other key times than 'pelvis'"):
        bvh.dumps(animation.replace_tracks([animation["pelvis"], animation["thigh"], shin]))


def test_write_refuses_a_missing_joint_track():
    animation = bvh.read(str(DATA / "walk120.bvh")).select(["pelvis", "thigh"])
    with pytest.raises(OutputError, match="BVH writes every joint") as caught:
        bvh.dumps(animation)
    assert caught.value.location.track == "shin"


def test_write_refuses_a_translation_without_position_channels():
    animation = bvh.read(str(DATA / "walk120.bvh"))
    shin = animation["shin"]
    moved = Track("shin", shin.times, shin.rotations, shin.translations + 0.25)
    with pytest.raises(OutputError, match="away from its OFFSET on an axis without a position channel"):
        bvh.dumps(animation.replace_tracks([animation["pelvis"], animation["thigh"], moved]))


def test_write_refuses_scales():
    animation = bvh.read(str(DATA / "walk120.bvh"))
    shin = animation["shin"]
    scaled = Track("shin", shin.times, shin.rotations, shin.translations, scales=np.full((41, 3), 2.0))
    with pytest.raises(OutputError, match="BVH has no scale channels"):
        bvh.dumps(animation.replace_tracks([animation["pelvis"], animation["thigh"], scaled]))


def test_cli_refuses_json_to_bvh_with_one_line(tmp_path):
    source = tmp_path / "a.json"
    source.write_bytes(jsonio.dumps(Animation([Track("a", [0, 1], [[1, 0, 0, 0], [1, 0, 0, 0]])])))
    result = CliRunner().invoke(main, ["resample", str(source), "-o", str(tmp_path / "a.bvh")])
    assert result.exit_code == 1
    assert result.output.count("\n") == 1 and "BVH needs a joint hierarchy" in result.output
    assert not (tmp_path / "a.bvh").exists()


# --------------------------------------------------------------------------- bad input

GOOD = (DATA / "walk120.bvh").read_text()
GOOD_LINES = GOOD.splitlines()
MOTION_LINE = GOOD_LINES.index("MOTION") + 1  # 1-based


def bad(text: str, tmp_path: Path) -> InvalidDataError:
    path = tmp_path / "bad.bvh"
    path.write_bytes(text.encode() if isinstance(text, str) else text)
    with pytest.raises(InvalidDataError) as caught:
        io.load(str(path))
    assert caught.value.location.path == str(path)
    return caught.value


def with_line(line: int, new: str) -> str:
    lines = list(GOOD_LINES)
    lines[line - 1] = new
    return "\n".join(lines) + "\n"


def test_missing_motion(tmp_path):
    error = bad(GOOD[:GOOD.index("MOTION")], tmp_path)
    assert error.message == "there is no MOTION section after HIERARCHY"


def test_frame_with_the_wrong_count(tmp_path):
    line = MOTION_LINE + 5
    error = bad(with_line(line, GOOD_LINES[line - 1] + " 1.5"), tmp_path)
    assert (error.location.line, error.message) == (
        line, "a frame has 13 values, expected 12 (one per channel in HIERARCHY)")


def test_non_number_in_motion(tmp_path):
    line = MOTION_LINE + 4
    words = GOOD_LINES[line - 1].split(" ")
    words[3] = "12,5"
    error = bad(with_line(line, " ".join(words)), tmp_path)
    assert error.message == "expected a number, got '12,5'"
    assert (error.location.line, error.location.column) == (line, len(" ".join(words[:3])) + 2)


def test_nan_in_motion(tmp_path):
    line = MOTION_LINE + 3
    error = bad(with_line(line, "nan " + GOOD_LINES[line - 1].split(" ", 1)[1]), tmp_path)
    assert (error.location.line, error.location.column, error.message) == (line, 1, "expected a number, got 'nan'")


def test_non_number_in_offset(tmp_path):
    error = bad(GOOD.replace("OFFSET 0.100000", "OFFSET zero"), tmp_path)
    assert error.message == "expected a number for OFFSET x, got 'zero'"
    assert error.location.line == 8


@pytest.mark.parametrize("frames", ["40", "42"])
def test_frames_count_disagrees_with_the_lines(tmp_path, frames):
    error = bad(GOOD.replace("Frames: 41", f"Frames: {frames}"), tmp_path)
    assert (error.location.line, error.message) == (
        MOTION_LINE + 1, f"Frames says {frames}, but 41 frame line(s) follow")


@pytest.mark.parametrize("frames", ["100000000", "999999999999", "99999999999999999999999999"])
def test_frames_beyond_the_bytes_is_the_count_error_within_bounded_memory(tmp_path, frames):
    """A Frames claim is not trusted for allocation: under a 2 GB address-space limit the answer is the
    usual count error naming the file and line (not "out of memory", nor an internal error)."""
    import resource

    path = tmp_path / "claim.bvh"
    path.write_text(GOOD.replace("Frames: 41", f"Frames: {frames}"))

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (2_000_000_000, 2_000_000_000))

    result = subprocess.run([sys.executable, "-m", "quatanim", "resample", str(path), "-o", str(tmp_path / "o.json")],
                            capture_output=True, text=True, preexec_fn=limit, timeout=120)
    assert (result.returncode, result.stderr) == (
        1, f"quatanim: error: {path}:{MOTION_LINE + 1}: Frames says {frames}, but 41 frame line(s) follow\n")
    assert not (tmp_path / "o.json").exists()


@pytest.mark.parametrize("frames", ["0", "-3", "4.5", "many", ""])
def test_frames_not_a_count(tmp_path, frames):
    error = bad(GOOD.replace("Frames: 41", f"Frames: {frames}"), tmp_path)
    assert error.message == f"expected Frames to be a whole number >= 1, got {frames!r}"


@pytest.mark.parametrize("value", ["0", "-0.008333", "nan", "inf", "fast"])
def test_frame_time_not_positive(tmp_path, value):
    error = bad(GOOD.replace("Frame Time: 0.008333", f"Frame Time: {value}"), tmp_path)
    assert (error.location.line, error.message) == (
        MOTION_LINE + 2, f"expected Frame Time to be a number of seconds > 0, got {value!r}")


def test_unknown_channel_name(tmp_path):
    error = bad(GOOD.replace("CHANNELS 3 Zrotation Yrotation Xrotation", "CHANNELS 3 Zrotation Wrotation Xrotation", 1),
                tmp_path)
    assert error.message.startswith("unknown channel 'Wrotation' (expected one of: Xposition,")
    assert error.location.line == 9


@pytest.mark.parametrize(("channels", "message"), [
    ("CHANNELS 4 Zrotation Yrotation Xrotation Xposition", "expected CHANNELS 3 or CHANNELS 6, got CHANNELS '4'"),
    ("CHANNELS 3 Zrotation Zrotation Xrotation", "channel Zrotation is listed twice"),
    ("CHANNELS 3 Zrotation Yposition Xrotation", "expected 3 rotation channels or 3 position channels, got a mix"),
])
def test_bad_channel_lists(tmp_path, channels, message):
    error = bad(GOOD.replace("CHANNELS 3 Zrotation Yrotation Xrotation", channels, 1), tmp_path)
    assert error.message.startswith(message)


def test_repeated_joint_names(tmp_path):
    error = bad(GOOD.replace("JOINT shin", "JOINT thigh"), tmp_path)
    assert (error.location.line, error.message) == (
        10, "joint name 'thigh' repeats the one on line 6 (track names must be unique)")


def test_unbalanced_braces_extra_close(tmp_path):
    text = GOOD.replace("MOTION", "}\nMOTION")
    error = bad(text, tmp_path)
    assert error.message == "unbalanced braces: this '}' closes no block"


def test_unbalanced_braces_missing_close(tmp_path):
    lines = list(GOOD_LINES)
    del lines[MOTION_LINE - 2]  # the root's closing brace
    error = bad("\n".join(lines) + "\n", tmp_path)
    assert error.message == "unbalanced braces: 1 block(s) still open at MOTION; the innermost opened on line 2"


def test_motion_not_alone_on_its_line(tmp_path):
    error = bad(GOOD.replace("}\nMOTION\n", "} MOTION\n"), tmp_path)
    assert (error.location.line, error.message) == (20, "MOTION must stand alone on its line")


def test_joint_outside_a_root(tmp_path):
    error = bad(GOOD.replace("ROOT pelvis", "JOINT pelvis"), tmp_path)
    assert (error.location.line, error.message) == (2, "unexpected JOINT at the top level")


def test_truncated_in_the_hierarchy(tmp_path):
    error = bad(GOOD[:GOOD.index("End Site") + 3], tmp_path)
    assert (error.location.line, error.message) == (14, "the file ends inside HIERARCHY, where 'Site' should follow")
    error = bad(GOOD[:GOOD.index("End Site")], tmp_path)
    assert error.message == (
        "unbalanced braces: 3 block(s) still open at the end of the file (is it truncated?); "
        "the innermost opened on line 10")


def test_truncated_in_the_motion(tmp_path):
    data = GOOD.encode()
    error = bad(data[:len(data) - 30], tmp_path)
    assert error.location.line == len(GOOD_LINES)
    assert error.message.startswith("a frame has ")


def test_truncated_after_motion(tmp_path):
    error = bad(GOOD[:GOOD.index("Frames")], tmp_path)
    assert error.message == "the file ends before the Frames: line of MOTION; is it truncated?"


def test_not_utf8(tmp_path):
    error = bad(GOOD.replace("JOINT shin", "JOINT sh\xffin").encode("latin-1"), tmp_path)
    assert (error.location.line, error.message) == (10, "the file is not valid UTF-8 text")


def test_empty_file(tmp_path):
    error = bad("", tmp_path)
    assert error.message == "the file ends inside HIERARCHY, where 'HIERARCHY' should follow"


def test_cli_reports_bad_bvh_on_one_line(tmp_path):
    path = tmp_path / "bad.bvh"
    path.write_text(GOOD.replace("Frames: 41", "Frames: 40"))
    result = CliRunner().invoke(main, ["resample", str(path), "-o", str(tmp_path / "out.bvh")])
    assert result.exit_code == 1
    assert result.output == f"quatanim: error: {path}:{MOTION_LINE + 1}: Frames says 40, but 41 frame line(s) follow\n"


# --------------------------------------------------------------------------- properties


def chain_text(orders, angles, positions=None, frame_time="0.0333333"):
    """A chain of joints, one per order, each with 6 channels: positions, then rotations in its order.

    `angles` and `positions` have shape (frames, joints, 3); without `positions`, 3 rotation channels each.
    """
    lines, depth = ["HIERARCHY"], 0
    moves = "" if positions is None else "6 Xposition Yposition Zposition"
    for index, order in enumerate(orders):
        pad = "\t" * depth
        lines += [f"{pad}{'ROOT' if index == 0 else 'JOINT'} j{index}", pad + "{", f"{pad}\tOFFSET 0 1 0",
                  f"{pad}\tCHANNELS {moves or '3'} {' '.join(a + 'rotation' for a in order)}"]
        depth += 1
    pad = "\t" * depth
    lines += [f"{pad}End Site", pad + "{", f"{pad}\tOFFSET 0 1 0", pad + "}"]
    lines += ["\t" * d + "}" for d in reversed(range(depth))]
    channels = angles if positions is None else np.concatenate([positions, angles], axis=2)
    frames = channels.reshape(channels.shape[0], -1)
    lines += ["MOTION", f"Frames: {frames.shape[0]}", f"Frame Time: {frame_time}"]
    lines += [" ".join(repr(float(v)) for v in row) for row in frames]
    return "\n".join(lines) + "\n"


@settings(max_examples=40, deadline=None)
@given(st.lists(st.sampled_from(ORDERS), min_size=1, max_size=4), st.integers(2, 12), st.integers(0, 2**32 - 1))
def test_written_rotations_read_back_to_the_same_rotations(orders, frames, seed):
    rng = np.random.default_rng(seed)
    steps = rng.normal(0, 40, size=(frames, len(orders), 3))
    angles = rng.uniform(-400, 400, size=(1, len(orders), 3)) + np.cumsum(steps, axis=0)
    positions = rng.normal(size=(frames, len(orders), 3))
    animation = bvh.loads(chain_text(orders, angles, positions).encode())
    _, written, _ = naive_bvh(bvh.dumps(animation).decode())
    again = bvh.loads(bvh.dumps(animation))
    for before, after in zip(animation.tracks, again.tracks, strict=True):
        dots = np.abs(np.sum(before.rotations * after.rotations, axis=1))
        assert np.all(dots > 1 - 1e-15)
        np.testing.assert_array_equal(before.translations, after.translations)
    rotation_columns = written.reshape(frames, len(orders), 6)[:, :, 3:]
    assert np.abs(np.diff(rotation_columns, axis=0)).max(initial=0) <= 180 + 1e-9  # unwrapped: no 360° jumps
    # The first frame starts from the angles read, even far beyond ±180°.
    np.testing.assert_allclose(rotation_columns[0], angles[0], rtol=0, atol=1e-9)


def test_gimbal_lock_channels_are_written_back_as_read():
    """Y at -90° throughout, Z held at 0, X turning: the layout iClone writes for eye joints."""
    count = 30
    angles = np.zeros((count, 1, 3))
    angles[:, 0, 1] = -90.0
    angles[:, 0, 2] = 170 + np.arange(count) * 1.5
    text = chain_text(["ZYX"], angles, np.zeros((count, 1, 3)))
    _, written, _ = naive_bvh(bvh.dumps(bvh.loads(text.encode())).decode())
    np.testing.assert_allclose(written[:, 3:], angles[:, 0], rtol=0, atol=1e-9)


def test_a_deep_chain_reads_and_writes_without_recursion():
    depth = 3000  # deeper than Python's default recursion limit
    orders = ["ZXY"] * depth
    angles = np.zeros((2, depth, 3))
    angles[1] = 1.0
    text = chain_text(orders, angles, np.zeros((2, depth, 3)))
    animation = bvh.loads(text.encode())
    assert len(animation.tracks) == depth and animation.source["hierarchy"].joints[-1].parent == depth - 2
    assert bvh.dumps(animation).count(b"JOINT") == depth - 1


@pytest.mark.parametrize("name", ["positions6.bvh", "order_YZX.bvh", "cmu_002_01.bvh"])
def test_bvhio_reads_what_quatanim_writes(tmp_path, name):
    """Another reader (bvhio, float32) sees the same joints and rotations in the written file as in the source."""
    bvhio = pytest.importorskip("bvhio", reason="bvhio (bench extra) is not installed")
    source = clip_path(name)
    written = tmp_path / "out.bvh"
    written.write_bytes(bvh.dumps(bvh.read(str(source))))

    def joints(path):
        return bvhio.readAsBvh(str(path)).Root.layout()

    for (original, *_), (ours, *_) in zip(joints(source), joints(written), strict=True):
        assert ours.Name == original.Name and ours.Channels == original.Channels
        q0 = np.array([list(k.Rotation) for k in original.Keyframes])
        q1 = np.array([list(k.Rotation) for k in ours.Keyframes])
        assert np.abs(np.abs(np.sum(q0 * q1, axis=1)) - 1).max() < 1e-6


# --------------------------------------------------------------------------- skeletons from other formats


def rotation_degrees(p, q):
    """Angle between rotations (N, 4) wxyz, in degrees, with scipy as the reference."""
    turn = Rotation.from_quat(np.asarray(p)[:, [1, 2, 3, 0]]).inv() * Rotation.from_quat(np.asarray(q)[:, [1, 2, 3, 0]])
    return np.degrees(turn.magnitude())


def through_gltf(path, tmp_path):
    """`path` read, written as glb, read back and resampled on its own exact frame grid (seconds)."""
    source = bvh.read(str(path))
    io.save(source, str(tmp_path / "x.glb"))
    glb = io.load(str(tmp_path / "x.glb"))
    seconds = np.asarray(source.tracks[0].times) / source.time_codes_per_second
    return source, glb, glb.resample(times=seconds, method="slerp")


@pytest.mark.parametrize("name", ["branches.bvh", *SHARED_CLIPS])
def test_bvh_through_gltf_keeps_every_joint_by_name(name, tmp_path):
    # glTF lists a skeleton breadth-first, BVH's MOTION columns follow its depth-first HIERARCHY text:
    # every joint must get its own motion back, frame by frame, compared by name.
    source, glb, resampled = through_gltf(clip_path(name), tmp_path)
    back = bvh.loads(bvh.dumps(resampled))
    names = {j.track: j.name.rsplit("/", 1)[-1] for j in glb.source["hierarchy"].joints}
    assert sorted(t.name for t in back.tracks) == sorted(t.name for t in source.tracks)
    for track in resampled.tracks:
        written = back[names[track.name]]
        original = source[names[track.name]]
        if track.rotations is not None:
            # Against what glTF stored (the same samples): only BVH's decimal text and Euler angles in between.
            assert rotation_degrees(written.rotations, track.rotations).max() <= 1e-6, track.name
            # Against the source: glTF's float32 quaternions and key times (a few microseconds off late in a
            # long clip) stay far below a joint carrying another joint's motion (tens of degrees).
            assert rotation_degrees(written.rotations, original.rotations).max() <= 1e-3, track.name
        np.testing.assert_allclose(written.translations, original.translations, rtol=0, atol=1e-5 * (
            1 + np.abs(original.translations).max()), err_msg=track.name)


def test_hierarchy_is_written_depth_first_with_renumbered_parents(tmp_path):
    _, glb, resampled = through_gltf(DATA / "branches.bvh", tmp_path)
    assert [j.name for j in glb.source["hierarchy"].joints] == [
        "/hips", "/hips/spine", "/hips/leg", "/hips/spine/head", "/hips/spine/arm", "/hips/leg/foot"]
    joints, _, _ = naive_bvh(bvh.dumps(resampled).decode())
    assert [(j["name"], j["parent"]) for j in joints] == [
        ("hips", -1), ("spine", 0), ("head", 1), ("arm", 1), ("leg", 0), ("foot", 4)]


def hierarchy_named(*paths):
    index = {path: i for i, path in enumerate(paths)}
    joints = tuple(Joint(p, index.get(p.rsplit("/", 1)[0], -1), (0.0, 1.0, 0.0), f"t{i}") for i, p in enumerate(paths))
    tracks = [Track(f"t{i}", [0, 1], [[1, 0, 0, 0], [1, 0, 0, 0]], [[0, 1, 0], [0, 1, 0]]) for i in range(len(paths))]
    return Animation(tracks, source={"hierarchy": Hierarchy(joints)})


def test_joint_names_are_the_last_path_component_when_unique():
    animation = hierarchy_named("/root", "/root/a", "/root/a/Hand", "/root/b", "/root/b/Hand", "/root/b/my toe")
    joints, _, _ = naive_bvh(bvh.dumps(animation).decode())
    assert [j["name"] for j in joints] == ["root", "a", "root/a/Hand", "b", "root/b/Hand", "my_toe"]


def scaled_shin(scale):
    """walk120 with a shin track as given (unscaled) and the same one scaled by `scale`."""
    animation = bvh.read(str(DATA / "walk120.bvh"))
    shin = animation["shin"]
    plain = Track("shin", shin.times, shin.rotations, shin.translations)
    scaled = Track("shin", shin.times, shin.rotations, shin.translations, scales=np.full((41, 3), scale))
    return (animation.replace_tracks([animation["pelvis"], animation["thigh"], plain]),
            animation.replace_tracks([animation["pelvis"], animation["thigh"], scaled]))


@pytest.mark.parametrize("scale", [np.float32(1) - np.float32(2**-24), np.float32(1) + np.float32(2**-23), 1 - 9e-7,
                                   1 + 1.07e-6, 1 - 9e-6])  # 1.07e-6: RiggedFigure.glb's exporter noise
def test_scales_within_float32_noise_of_one_are_written_as_one(scale):
    animation, noisy = scaled_shin(float(scale))
    assert bvh.dumps(noisy) == bvh.dumps(animation)


@pytest.mark.parametrize("scale", [1 + 1.1e-5, 1 - 1.1e-5, 1.001, 2.0])
def test_scales_beyond_the_tolerance_are_refused(scale):
    _, scaled = scaled_shin(scale)
    with pytest.raises(OutputError, match=r"BVH has no scale channels, and the track scales its joint \(by up to"):
        bvh.dumps(scaled)


@pytest.mark.parametrize(("scale", "refused"), [((1.0, 1 + 9e-6, 1.0), False), ((1.0, 1.0, 1 - 1.1e-5), True)])
def test_rest_scales_obey_the_same_tolerance(scale, refused):
    animation = bvh.read(str(DATA / "walk120.bvh"))
    joints = animation.source["hierarchy"].joints
    hierarchy = Hierarchy((joints[0], Joint(**{**joints[1].__dict__, "scale": scale}), *joints[2:]))
    rescaled = Animation(animation.tracks, animation.time_codes_per_second,
                         source={**animation.source, "hierarchy": hierarchy})
    if refused:
        with pytest.raises(OutputError, match=rf"joint '{joints[1].name}' has a rest scale of 1 1 0\.999989, and BVH has "
                                              r"no scale \(only scales within 1e-05 of 1 are written as 1\)"):
            bvh.dumps(rescaled)
    else:
        assert bvh.dumps(rescaled) == bvh.dumps(animation)


def test_a_late_first_frame_warns_that_bvh_starts_at_zero():
    animation = bvh.read(str(DATA / "walk120.bvh"))
    late = animation.replace_tracks([t.sample(np.asarray(t.times)[5:]) for t in animation.tracks])
    with pytest.warns(bvh.MovedToFrameZeroWarning) as caught:
        back = bvh.loads(bvh.dumps(late))
    assert len(caught) == 1
    assert str(caught[0].message) == ("the first frame is at time code 5 (0.04166666667 s), and BVH frames start "
                                      "at 0: the motion is written from frame 0, earlier by that much")
    assert issubclass(bvh.MovedToFrameZeroWarning, QuatanimWarning)
    np.testing.assert_array_equal(back["shin"].times, np.arange(36))
    np.testing.assert_allclose(back["shin"].rotations, late["shin"].rotations, rtol=0, atol=1e-12)


def test_a_first_frame_at_zero_does_not_warn(recwarn):
    bvh.dumps(bvh.read(str(DATA / "walk120.bvh")))
    assert not [w for w in recwarn if issubclass(w.category, bvh.MovedToFrameZeroWarning)]


def test_cli_warns_once_when_usd_keys_start_after_zero(tmp_path):
    path = ASSETS / "testUsdSkelRoot" / "root.usda"
    if not path.exists():
        pytest.skip(f"shared USD asset not present ({path}; set QUATANIM_TEST_ASSETS)")
    proc = subprocess.run([sys.executable, "-m", "quatanim", "resample", str(path), "-o", str(tmp_path / "r.bvh")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines() == [
        "quatanim: warning: the first frame is at time code 1 (0.04166666667 s), and BVH frames start at 0: "
        "the motion is written from frame 0, earlier by that much"]
    assert bvh.read(str(tmp_path / "r.bvh")).tracks[0].times[0] == 0


def test_write_refuses_an_end_pose_off_the_grid_and_names_keep_end():
    animation = bvh.read(str(DATA / "walk120.bvh"))  # 41 frames at 120 fps: 0 to 40
    resampled = animation.resample(fps=50)  # frames every 2.4, then the end pose at 40
    assert resampled.tracks[0].times[-1] == 40
    with pytest.raises(OutputError) as caught:
        bvh.dumps(resampled)
    assert str(caught.value) == (
        'track "pelvis": the last sample is off the frame grid (1.6 after the one before, the step is 2.4: the end '
        "pose added after the last whole frame); BVH stores one frame per Frame Time: resample without "
        "`keep_end`, or with an end on the grid")
    bvh.dumps(animation.resample(fps=50, keep_end=False))  # the remedy the message names


def test_cli_names_no_keep_end_for_an_end_pose_off_the_grid(tmp_path):
    out = tmp_path / "out.bvh"
    # By default a BVH output's grid ends on its last whole frame: the off-grid end pose only when asked for.
    default = CliRunner().invoke(main, ["resample", str(DATA / "walk120.bvh"), "-o", str(out), "--fps", "50"])
    assert default.exit_code == 0, default.output
    out.unlink()
    result = CliRunner().invoke(main, ["resample", str(DATA / "walk120.bvh"), "-o", str(out), "--fps", "50",
                                       "--keep-end"])
    assert result.exit_code == 1
    assert "the last sample is off the frame grid" in result.output
    assert "resample without --keep-end" in result.output
    assert not out.exists()


@settings(max_examples=40, deadline=None)
@given(orders=st.lists(st.sampled_from(ORDERS), min_size=1, max_size=8), frames=st.integers(1, 12),
       seed=st.integers(0, 2**32 - 1), steady=st.booleans())
def test_block_conversion_is_the_generic_conversion_on_every_order(orders, frames, seed, steady):
    """The read's block kernels give what from_euler, make_continuous and normalize give joint by joint."""
    from quatanim import euler, quat

    rng = np.random.default_rng(seed)
    motion = rng.uniform(-400, 400, (frames, 3 * len(orders)))  # past ±180°: sign flips to undo
    if steady:  # every other joint holds one pose (the converted-once path), the others one channel
        held = np.arange(motion.shape[1]).reshape(-1, 3)[::2].ravel()
        motion[:, held] = motion[0, held]
        motion[:, 4::6] = motion[0, 4::6]
    animation = bvh.loads(chain_text(orders, motion.reshape(frames, len(orders), 3), frame_time="0.04").encode())
    for k, (order, track) in enumerate(zip(orders, animation.tracks, strict=True)):
        angles = motion[:, 3 * k:3 * k + 3]
        want = quat.normalize(quat.make_continuous(euler.from_euler(angles, order, degrees=True)))
        np.testing.assert_allclose(track.rotations, want, rtol=0, atol=1e-15)
        np.testing.assert_allclose(track.rotation_norms, quat.norm(euler.from_euler(angles, order, degrees=True)),
                                   rtol=0, atol=1e-15)
        assert (np.sum(track.rotations[1:] * track.rotations[:-1], axis=1) >= 0).all()


SLIDER = """HIERARCHY
ROOT hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT slider
\t{
\t\tOFFSET 0 1 0
\t\tCHANNELS 3 Xposition Yposition Zposition
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 1 0
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: 0.5
0 0 0 0 0 0 0 1 0
0 0 0 10 0 0 0.5 1 0
"""


def test_a_rest_rotation_on_a_joint_without_rotation_channels_is_refused_naming_it():
    animation = bvh.loads(SLIDER.encode())
    hips, slider = animation.source["hierarchy"].joints
    turned = Hierarchy((hips, Joint(**{**slider.__dict__, "rotation": (0.0, 0.0, 0.0, 1.0)})))
    with pytest.raises(OutputError) as caught:
        bvh.dumps(Animation(animation.tracks, animation.time_codes_per_second,
                            source={**animation.source, "hierarchy": turned}))
    assert caught.value.message == ("joint 'slider' has a rest rotation, and its BVH joint has no rotation channels "
                                    "to hold it (BVH's HIERARCHY keeps only an OFFSET)")


def test_a_rest_rotation_of_an_unrotated_track_fills_its_rotation_channels():
    """A joint whose track has only translations holds its rest rotation: the channels say it on every frame."""
    animation = bvh.loads(SLIDER.encode())
    hips, slider = animation.source["hierarchy"].joints
    quarter = Rotation.from_euler("x", 90, degrees=True).as_quat()  # x, y, z, w
    turned = Hierarchy((Joint(**{**hips.__dict__, "name": "/hips"}), Joint(**{
        **slider.__dict__, "name": "/hips/slider", "rotation": (quarter[3], *quarter[:3])})))
    tracks = [animation["hips"], Track("slider", animation["slider"].times,
                                       translations=animation["slider"].translations)]
    text = bvh.dumps(Animation(tracks, animation.time_codes_per_second,
                               source={"format": "json", "hierarchy": turned})).decode()
    joints, motion, _ = naive_bvh(text)
    assert joints[1]["name"] == "slider" and joints[1]["channels"][-3:] == ["Zrotation", "Xrotation", "Yrotation"]
    np.testing.assert_allclose(np.asarray(motion)[:, -3:], [[0, 90, 0], [0, 90, 0]], atol=1e-12)
