"""glTF 2.0 reading and writing, checked against the spec's formulas, three.js and Khronos' glTF-Validator."""

from __future__ import annotations

import base64
import json
import os
import pickle
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from helpers import rotation_angle_between, xyzw_to_wxyz
from gltf_builder import Builder
from gltf_node import issue_codes, three_sample, validate

from quatanim import io as qio
from quatanim.errors import InvalidDataError
from quatanim.io import gltf
from quatanim.model import Animation, Hierarchy, Joint, Track

ROOT = Path(__file__).resolve().parent.parent
ASSETS = Path(os.environ.get("QUATANIM_TEST_ASSETS", ROOT.parent / "shared" / "assets"))


def asset(*parts: str) -> Path:
    path = ASSETS.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"shared test assets not present ({path}); set QUATANIM_TEST_ASSETS")
    return path


def dense_times(clip: Animation, count: int = 157) -> np.ndarray:
    first, last = min(t.times[0] for t in clip), max(t.times[-1] for t in clip)
    inside = np.linspace(first, last, count)
    keys = np.concatenate([t.times for t in clip])
    return np.unique(np.concatenate([inside, keys, [first - 0.25, last + 0.25]]))


def assert_matches_three(clip: Animation, three_clip: dict, times: np.ndarray, rotation_tol: float,
                         vector_tol: float) -> int:
    """quatanim's glTF evaluation vs three.js's, channel by channel; returns the channels compared."""
    ours = gltf.resample(clip, times=times)
    by_target = {}
    for track in ours:
        for channel in track.source["gltf"].channels:
            by_target[(track.source["gltf"].node, channel.path)] = track
    compared = 0
    for channel in three_clip["channels"]:
        track = by_target.pop((channel["node"], channel["path"]))
        theirs = np.array(channel["values"], dtype=np.float64)
        if channel["path"] == "rotation":
            theirs = xyzw_to_wxyz(theirs / np.linalg.norm(theirs, axis=1, keepdims=True))
            angles = rotation_angle_between(track.rotations, theirs)
            assert angles.max() <= rotation_tol, (track.name, float(angles.max()))
        else:
            values = track.translations if channel["path"] == "translation" else track.scales
            scale = max(1.0, float(np.abs(theirs).max()))
            np.testing.assert_allclose(values, theirs, rtol=0, atol=vector_tol * scale, err_msg=track.name)
        compared += 1
    assert not by_target, f"channels three.js did not report: {sorted(by_target)}"
    return compared


# three.js evaluates in float32: a unit quaternion's components round by 6e-8, an angle by about 2.4e-7;
# its NLERP shortcut for segments under about 3.6 degrees departs from slerp by up to 1.01e-6 rad.
ROTATION_TOL = 1.01e-6 + 5e-7
VECTOR_TOL = 2e-7


# --- reading -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["InterpolationTest.glb", "InterpolationTest.from-glb.gltf", "BoxAnimated.gltf",
                                  "RiggedSimple.gltf", "RiggedFigure.glb", "RiggedFigure.from-glb.gltf"])
def test_sampling_matches_three_js(node_tools, tmp_path, name):
    path = asset("gltf", name)
    clips = gltf.read_clips(str(path))
    times = {c.source["gltf"].clip_index: dense_times(c) for c in clips if c.tracks}
    report = three_sample(node_tools, path, times, tmp_path)
    compared = 0
    for three_clip in report["clips"]:
        clip = next(c for c in clips if c.source["gltf"].clip_index == three_clip["index"])
        compared += assert_matches_three(clip, three_clip, times[three_clip["index"]], ROTATION_TOL, VECTOR_TOL)
    assert compared == sum(len(t.source["gltf"].channels) for c in clips for t in c)


def test_interpolation_test_covers_every_sampler_kind():
    clips = gltf.read_clips(str(asset("gltf", "InterpolationTest.glb")))
    kinds = {(c.interpolation, c.path) for clip in clips for t in clip for c in t.source["gltf"].channels}
    assert kinds == {(i, p) for i in ("STEP", "LINEAR", "CUBICSPLINE") for p in ("rotation", "translation", "scale")}


def test_keys_are_the_stored_float32_values(tmp_path):
    b = Builder()
    node = b.node("arm")
    times = np.array([0.041666, 0.5, 1.0], dtype=np.float32)
    rotations = np.array([[0, 0, 0, 1], [0, 0.6, 0, 0.8], [0.6, 0, 0, 0.8]], dtype=np.float32)
    b.channel(b.animation("walk"), node, "rotation", times, rotations)
    clip = gltf.read(str(b.write_gltf(tmp_path / "a.gltf")))
    track = clip["/arm"]
    assert clip.time_codes_per_second == 1.0
    np.testing.assert_array_equal(track.times, times.astype(np.float64))
    assert track.times[0] == float(np.float32(0.041666)) != 0.041666
    expected = xyzw_to_wxyz(rotations.astype(np.float64))
    np.testing.assert_allclose(track.rotations, expected / np.linalg.norm(expected, axis=1, keepdims=True),
                               rtol=0, atol=1e-15)
    assert clip.source["clip"] == "walk" and clip.source["frames_per_second"] == 30


def test_default_grid_is_30_fps_from_the_first_key(tmp_path):
    b = Builder()
    node = b.node("arm")
    b.channel(b.animation(), node, "translation", [0.041666, 1.0], np.array([[0, 0, 0], [1, 0, 0]], np.float32))
    clip = gltf.read(str(b.write_gltf(tmp_path / "a.gltf")))
    grid = clip.grid()
    start = float(np.float32(0.041666))
    np.testing.assert_allclose(grid[:-1], start + np.arange(len(grid) - 1) / 30.0, rtol=0, atol=1e-15)
    assert grid[-1] == float(np.float32(1.0))  # the off-grid last key is kept as one last sample
    assert grid[-2] < 1.0 < grid[-2] + 1 / 30
    strict = clip.grid(keep_end=False)
    np.testing.assert_array_equal(strict, grid[:-1])


@pytest.mark.parametrize(("dtype", "divisor"), [(np.int8, 127.0), (np.int16, 32767.0)])
def test_normalized_signed_rotations_follow_the_spec(tmp_path, dtype, divisor):
    raw = np.array([[0, 0, 0, int(divisor)], [-int(divisor) - 1, 0, 0, 0], [int(divisor) // 2, 0, 0, 40]], dtype)
    b = Builder()
    node = b.node("n")
    b.channel(b.animation(), node, "rotation", [0, 1, 2], raw, normalized=True)
    track = gltf.read(str(b.write_gltf(tmp_path / "a.gltf")))["/n"]
    decoded = np.maximum(raw.astype(np.float64) / divisor, -1.0)  # spec 3.11: max(c / (2^(b-1) - 1), -1)
    expected = xyzw_to_wxyz(decoded / np.linalg.norm(decoded, axis=1, keepdims=True))
    np.testing.assert_allclose(track.rotations, expected, rtol=0, atol=1e-15)


def test_normalized_unsigned_and_strided_accessors(tmp_path):
    raw = np.array([[0, 255, 10], [128, 7, 255]], np.uint8)
    b = Builder()
    node = b.node("n")
    b.channel(b.animation(), node, "scale", [0, 1], raw, normalized=True, stride=8)
    track = gltf.read(str(b.write_gltf(tmp_path / "a.gltf")))["/n"]
    np.testing.assert_array_equal(track.scales, raw / 255.0)


def test_sparse_accessor_substitutes_values(tmp_path):
    b = Builder()
    node = b.node("n")
    base = np.zeros((4, 3), np.float32)
    clip = b.animation()
    b.channel(clip, node, "translation", [0, 1, 2, 3], base)
    output = b.tree["accessors"][clip["samplers"][0]["output"]]
    indices = b.view(np.array([1, 3], np.uint16).tobytes())
    values = b.view(np.array([[1, 2, 3], [4, 5, 6]], np.float32).tobytes())
    output["sparse"] = {"count": 2, "indices": {"bufferView": indices, "componentType": 5123},
                        "values": {"bufferView": values}}
    track = gltf.read(str(b.write_gltf(tmp_path / "a.gltf")))["/n"]
    np.testing.assert_array_equal(track.translations, [[0, 0, 0], [1, 2, 3], [0, 0, 0], [4, 5, 6]])


def test_external_bin_and_glb_give_the_same_keys(tmp_path):
    def build():
        b = Builder()
        node = b.node("n")
        b.channel(b.animation(), node, "translation", [0, 1], np.array([[0, 1, 2], [3, 4, 5]], np.float32))
        return b

    external = gltf.read(str(build().write_gltf(tmp_path / "a.gltf", bin_name="a data.bin")))
    binary = gltf.read(str(build().write_glb(tmp_path / "b.glb")))
    np.testing.assert_array_equal(external["/n"].translations, binary["/n"].translations)
    np.testing.assert_array_equal(binary["/n"].translations, [[0, 1, 2], [3, 4, 5]])


def _hermite_reference(times, values, a, b, t):
    """glTF Appendix C cubic spline, written out per sample for the test."""
    out = []
    for x in t:
        k = min(max(np.searchsorted(times, x, side="right") - 1, 0), len(times) - 1)
        if k == len(times) - 1 or x <= times[0]:
            out.append(values[k] if x >= times[0] else values[0])
            continue
        td = times[k + 1] - times[k]
        s = (x - times[k]) / td
        out.append((2 * s**3 - 3 * s**2 + 1) * values[k] + td * (s**3 - 2 * s**2 + s) * b[k]
                   + (-2 * s**3 + 3 * s**2) * values[k + 1] + td * (s**3 - s**2) * a[k + 1])
    return np.array(out)


def test_cubic_spline_matches_the_spec_formula(tmp_path, rng):
    times = np.array([0.0, 0.3, 1.1, 2.0], np.float32)
    triples = rng.normal(size=(4, 3, 4)).astype(np.float32)
    vectors = rng.normal(size=(4, 3, 3)).astype(np.float32)
    b = Builder()
    node = b.node("n")
    clip = b.animation()
    b.channel(clip, node, "rotation", times, triples.reshape(-1, 4), "CUBICSPLINE")
    b.channel(clip, node, "translation", times, vectors.reshape(-1, 3), "CUBICSPLINE")
    read = gltf.read(str(b.write_gltf(tmp_path / "a.gltf")))
    t = np.linspace(-0.5, 2.5, 301)
    track = gltf.resample(read, times=t)["/n"]
    tt = times.astype(np.float64)
    q = _hermite_reference(tt, *(triples[:, i].astype(np.float64) for i in (1, 0, 2)), t)
    q = xyzw_to_wxyz(q / np.linalg.norm(q, axis=1, keepdims=True))
    assert rotation_angle_between(track.rotations, q).max() < 1e-12
    assert (np.sum(track.rotations[1:] * track.rotations[:-1], axis=1) >= 0).all()
    v = _hermite_reference(tt, *(vectors[:, i].astype(np.float64) for i in (1, 0, 2)), t)
    np.testing.assert_allclose(track.translations, v, rtol=0, atol=1e-12)
    # Reading gives the key values exactly; Animation.resample would not follow the tangents.
    np.testing.assert_array_equal(read["/n"].translations, vectors[:, 1])


def test_step_holds_each_key_until_the_next(tmp_path):
    b = Builder()
    node = b.node("n")
    b.channel(b.animation(), node, "translation", [0, 1, 2], np.array([[0, 0, 0], [5, 0, 0], [9, 0, 0]], np.float32),
              "STEP")
    clip = gltf.read(str(b.write_gltf(tmp_path / "a.gltf")))
    track = gltf.resample(clip, times=[0, 0.5, 0.999, 1, 1.5, 2, 3])["/n"]
    np.testing.assert_array_equal(track.translations[:, 0], [0, 0, 0, 5, 5, 9, 9])


def test_resample_keeps_linear_slerp_equal_to_animation_resample():
    clip = gltf.read(str(asset("gltf", "RiggedSimple.gltf")))
    grid = clip.grid()
    ours, plain = gltf.resample(clip, times=grid), clip.resample(times=grid)
    for a, b in zip(ours, plain, strict=True):
        np.testing.assert_array_equal(a.rotations, b.rotations)
        np.testing.assert_array_equal(a.translations, b.translations)


# --- names and clips ---------------------------------------------------------------------------------


def test_track_names_are_node_paths_unique_for_unnamed_and_repeated(tmp_path):
    b = Builder()
    root = b.node("Armature")
    hips = b.node("Hips", root)
    twin_a, twin_b = b.node("Bone", hips), b.node("Bone", hips)
    unnamed = b.node(None, hips)
    slash = b.node("a/b", root)
    clip = b.animation()
    for node in (hips, twin_a, twin_b, unnamed, slash):
        b.channel(clip, node, "translation", [0, 1], np.zeros((2, 3), np.float32))
    names = {t.name for t in gltf.read(str(b.write_gltf(tmp_path / "a.gltf")))}
    assert names == {"/Armature/Hips", "/Armature/Hips/Bone#2", "/Armature/Hips/Bone#3", "/Armature/Hips/#4",
                     "/Armature/a_b"}


def test_channels_with_different_times_become_separate_tracks(tmp_path):
    b = Builder()
    node = b.node("n")
    clip = b.animation()
    b.channel(clip, node, "translation", [0, 1], np.zeros((2, 3), np.float32))
    b.channel(clip, node, "rotation", [0, 2], np.array([[0, 0, 0, 1]] * 2, np.float32))
    names = sorted(t.name for t in gltf.read(str(b.write_gltf(tmp_path / "a.gltf"))))
    assert names == ["/n:rotation", "/n:translation"]


def test_track_selection_uses_the_names():
    clip = gltf.read(str(asset("gltf", "BoxAnimated.gltf")))
    assert [t.name for t in clip.select(["/#0/*"])] == ["/#0/#1/#2"]


def test_read_refuses_several_clips_and_lists_them():
    path = str(asset("gltf", "InterpolationTest.glb"))
    with pytest.raises(InvalidDataError) as info:
        gltf.read(path)
    message = str(info.value)
    assert message.startswith(f"{path}: the file has 9 animations; choose one with `animations`")
    assert "0 'Step Scale'" in message and "8 'Linear Translation'" in message


def test_clips_by_name_or_index():
    path = str(asset("gltf", "InterpolationTest.glb"))
    by_name = gltf.read(path, animations=["CubicSpline Rotation"])
    by_index = gltf.read(path, animations=["4"])
    assert by_name.source["gltf"].clip_index == by_index.source["gltf"].clip_index == 4
    assert [c.source["clip"] for c in gltf.read_clips(path, ["8", "Step Scale"])] == ["Linear Translation",
                                                                                    "Step Scale"]
    with pytest.raises(InvalidDataError, match="no animation 'Run' in the file"):
        gltf.read_clips(path, ["Run"])


def test_source_records_are_picklable():
    clip = gltf.read(str(asset("gltf", "InterpolationTest.glb")), animations=["CubicSpline Rotation"])
    copy = pickle.loads(pickle.dumps(clip))
    assert copy.source["gltf"] == clip.source["gltf"]
    resampled = gltf.resample(copy, times=np.linspace(0, 3, 7))
    np.testing.assert_array_equal(resampled.tracks[0].rotations,
                                  gltf.resample(clip, times=np.linspace(0, 3, 7)).tracks[0].rotations)


def test_hierarchy_of_the_animated_nodes():
    clip = gltf.read(str(asset("gltf", "RiggedSimple.gltf")))
    joints = clip.source["hierarchy"].joints
    assert [j.name for j in joints] == ["/#0", "/#0/#4", "/#0/#4/#2", "/#0/#4/#2/#3"]
    assert [j.parent for j in joints] == [-1, 0, 1, 2]
    assert [j.track for j in joints] == [None, None, "/#0/#4/#2", "/#0/#4/#2/#3"]


def test_registry_routes_the_suffixes(tmp_path):
    for path in (_simple(tmp_path).write_gltf(tmp_path / "a.gltf"), _simple(tmp_path).write_glb(tmp_path / "B.GLB")):
        assert qio.load(str(path)).source["format"] == "gltf"


# --- writing -----------------------------------------------------------------------------------------


def _resampled_clips(path: Path) -> list[Animation]:
    return [gltf.resample(c) for c in gltf.read_clips(str(path))]


REWRITE_ASSETS = ["BoxAnimated.gltf", "InterpolationTest.glb", "InterpolationTest.from-glb.gltf", "RiggedSimple.gltf",
                  "RiggedFigure.glb", "AnimatedMorphCube/AnimatedMorphCube.gltf"]


@pytest.mark.parametrize("name", REWRITE_ASSETS)
@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_rewritten_files_add_no_validator_issues(node_tools, tmp_path, name, suffix):
    source = asset("gltf", *name.split("/"))
    out = tmp_path / f"out{suffix}"
    gltf.write(_resampled_clips(source), str(out))
    before, after = validate(node_tools, source), validate(node_tools, out)
    assert issue_codes(after) <= issue_codes(before)
    assert after["numErrors"] <= before["numErrors"] and after["numWarnings"] <= before["numWarnings"]


def _untouched_parts(tree: dict) -> dict:
    """Everything but the binary data, with accessor numbers (renumbered by the repacking) left out."""
    keep = json.loads(json.dumps(
        {k: v for k, v in tree.items() if k not in ("animations", "accessors", "bufferViews", "buffers", "images")}))
    for skin in keep.get("skins", []):
        skin.pop("inverseBindMatrices", None)
    for primitive in (p for m in keep.get("meshes", []) for p in m["primitives"]):
        primitive["attributes"] = sorted(primitive["attributes"])
        primitive.pop("indices", None)
        primitive["targets"] = [sorted(t) for t in primitive.get("targets", [])]
    return keep


def _load_tree(path: Path) -> dict:
    data = path.read_bytes()
    if data[:4] == b"glTF":
        length = struct.unpack_from("<I", data, 12)[0]
        return json.loads(data[20:20 + length])
    return json.loads(data)


@pytest.mark.parametrize("name", ["RiggedSimple.gltf", "RiggedFigure.glb", "InterpolationTest.glb"])
def test_rewrite_keeps_everything_the_resampling_did_not_change(tmp_path, name):
    source = asset("gltf", name)
    out = tmp_path / "out.glb"
    gltf.write(_resampled_clips(source), str(out))
    before, after = _load_tree(source), _load_tree(out)
    assert _untouched_parts(after) == _untouched_parts(before)
    doc_before, doc_after = gltf._document.load(str(source)), gltf._document.load(str(out))
    for mesh_before, mesh_after in zip(before.get("meshes", []), after["meshes"], strict=True):
        for prim_before, prim_after in zip(mesh_before["primitives"], mesh_after["primitives"], strict=True):
            for key, index in prim_before["attributes"].items():
                old, _ = gltf._accessors.read_accessor(doc_before, index, "")
                new, _ = gltf._accessors.read_accessor(doc_after, prim_after["attributes"][key], "")
                np.testing.assert_array_equal(old, new)
    for skin_before, skin_after in zip(before.get("skins", []), after.get("skins", []), strict=True):
        old, _ = gltf._accessors.read_accessor(doc_before, skin_before["inverseBindMatrices"], "")
        new, _ = gltf._accessors.read_accessor(doc_after, skin_after["inverseBindMatrices"], "")
        np.testing.assert_array_equal(old, new)


def test_rewrite_keeps_other_clips_and_weight_channels(tmp_path):
    source = asset("gltf", "InterpolationTest.glb")
    chosen = [gltf.resample(c) for c in gltf.read_clips(str(source), ["Linear Rotation"])]
    out = tmp_path / "out.gltf"
    gltf.write(chosen, str(out))
    before, after = gltf.read_clips(str(source)), gltf.read_clips(str(out))
    for old, new in zip(before, after, strict=True):
        if old.source["clip"] == "Linear Rotation":
            assert len(new.tracks[0]) == len(chosen[0].tracks[0]) != len(old.tracks[0])
            continue
        for a, b in zip(old, new, strict=True):  # untouched clips: same keys, same interpolation
            np.testing.assert_array_equal(a.times, b.times)
            assert [c.interpolation for c in a.source["gltf"].channels] == \
                [c.interpolation for c in b.source["gltf"].channels]
    morph = asset("gltf", "AnimatedMorphCube", "AnimatedMorphCube.gltf")
    gltf.write(gltf.read_clips(str(morph)), str(tmp_path / "morph.glb"))
    tree_before, tree_after = _load_tree(morph), _load_tree(tmp_path / "morph.glb")
    assert tree_after["animations"] == tree_before["animations"]


def test_buffers_are_repacked_without_orphans(tmp_path):
    source = asset("gltf", "RiggedFigure.glb")
    out = tmp_path / "out.glb"
    gltf.write(_resampled_clips(source), str(out))
    tree = _load_tree(out)
    views = sorted(tree["bufferViews"], key=lambda v: v["byteOffset"])
    assert len(tree["buffers"]) == 1
    end = 0
    for view in views:
        assert 0 <= view["byteOffset"] - end < 4  # only alignment padding between views
        end = view["byteOffset"] + view["byteLength"]
    assert tree["buffers"][0]["byteLength"] == end
    referenced = {a["bufferView"] for a in tree["accessors"] if "bufferView" in a}
    referenced |= {i["bufferView"] for i in tree.get("images", []) if "bufferView" in i}
    assert referenced == set(range(len(tree["bufferViews"])))
    used = {s[k] for a in tree["animations"] for s in a["samplers"] for k in ("input", "output")}
    used |= {v for m in tree["meshes"] for p in m["primitives"] for v in p["attributes"].values()}
    used |= {p["indices"] for m in tree["meshes"] for p in m["primitives"] if "indices" in p}
    used |= {s["inverseBindMatrices"] for s in tree.get("skins", [])}
    assert used == set(range(len(tree["accessors"])))
    for sampler in (s for a in tree["animations"] for s in a["samplers"]):
        accessor = tree["accessors"][sampler["input"]]
        assert "min" in accessor and "max" in accessor
        assert "byteStride" not in tree["bufferViews"][accessor["bufferView"]]


def _png() -> bytes:
    """A 1x1 grey PNG (built here so the test needs no image file)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", 1, 1, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"\0\x80")) + \
        chunk(b"IEND", b"")


def test_data_uri_images_move_into_the_glb_chunk(node_tools, tmp_path):
    b = _simple(tmp_path)
    b.tree["images"] = [{"uri": "data:image/png;base64," + base64.b64encode(_png()).decode()}]
    b.tree["textures"] = [{"source": 0}]
    b.tree["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
    source = b.write_gltf(tmp_path / "in.gltf")
    out = tmp_path / "out.glb"
    gltf.write(_resampled_clips(source), str(out))
    image = _load_tree(out)["images"][0]
    assert "uri" not in image and image["mimeType"] == "image/png"
    assert gltf._document.load(str(out)).glb_bin[_load_tree(out)["bufferViews"][image["bufferView"]]["byteOffset"]:][
        :len(_png())] == _png()
    assert "DATA_URI_GLB" not in {code for code, _ in issue_codes(validate(node_tools, out))}


def test_glb_output_is_byte_deterministic(tmp_path):
    source = asset("gltf", "RiggedSimple.gltf")
    gltf.write(_resampled_clips(source), str(tmp_path / "a.glb"))
    gltf.write(_resampled_clips(source), str(tmp_path / "b.glb"))
    assert (tmp_path / "a.glb").read_bytes() == (tmp_path / "b.glb").read_bytes()


@pytest.mark.parametrize("name", ["InterpolationTest.glb", "RiggedSimple.gltf", "BoxAnimated.gltf"])
def test_three_js_reads_our_samples_back(node_tools, tmp_path, name):
    clips = _resampled_clips(asset("gltf", name))
    out = tmp_path / "out.glb"
    gltf.write(clips, str(out))
    written = {c.source["gltf"].clip_index: c for c in gltf.read_clips(str(out))}
    keys = {i: c.tracks[0].times for i, c in written.items() if c.tracks}
    between = {i: (t[1:] + t[:-1]) / 2 for i, t in keys.items()}
    at_keys = three_sample(node_tools, out, keys, tmp_path)["clips"]
    at_midpoints = three_sample(node_tools, out, between, tmp_path)["clips"]
    for clip in clips:  # at the written keys three.js gives quatanim's samples, to float32 rounding
        three_clip = next(c for c in at_keys if c["index"] == clip.source["gltf"].clip_index)
        assert_matches_three(clip, three_clip, clip.tracks[0].times, 3e-7, VECTOR_TOL)
    for three_clip in at_midpoints:  # between them, both interpolate the written samplers alike
        index = three_clip["index"]
        assert_matches_three(written[index], three_clip, between[index], ROTATION_TOL, VECTOR_TOL)


def test_rewritten_rotations_are_unit_and_sign_continuous(tmp_path):
    out = tmp_path / "out.gltf"
    gltf.write(_resampled_clips(asset("gltf", "RiggedFigure.glb")), str(out))
    tree = _load_tree(out)
    blob = base64.b64decode(tree["buffers"][0]["uri"].split(",", 1)[1])
    rotations = [c["sampler"] for c in tree["animations"][0]["channels"] if c["target"]["path"] == "rotation"]
    assert rotations
    for sampler in rotations:
        q = _float_accessor(tree, blob, tree["animations"][0]["samplers"][sampler]["output"]).astype(np.float64)
        assert np.abs(np.linalg.norm(q, axis=1) - 1).max() < 2e-7
        assert (np.sum(q[1:] * q[:-1], axis=1) >= 0).all()


def _created_animation() -> Animation:
    angles = np.linspace(0, 3.0, 7)
    rotations = np.stack([np.cos(angles / 2), np.zeros(7), np.sin(angles / 2), np.zeros(7)], axis=1)
    rotations[3] *= -1  # a sign flip in the input: the file must still be sign-continuous
    hips = Track("hips", np.arange(7.0), rotations=rotations, translations=np.outer(np.arange(7.0), [1, 0, 0]))
    knee = Track("knee", np.arange(7.0), rotations=rotations[::-1].copy())
    loose = Track("prop", [0.0, 6.0], scales=[[1, 1, 1], [2, 2, 2]])
    hierarchy = Hierarchy((Joint("root", -1, (0, 1, 0)), Joint("hips", 0, (0, 0.5, 0), "hips"),
                           Joint("knee", 1, (0, -0.4, 0), "knee")))
    return Animation([hips, knee, loose], time_codes_per_second=24.0, source={"hierarchy": hierarchy})


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_created_file_is_valid_and_reads_back(node_tools, tmp_path, suffix):
    animation = _created_animation()
    out = tmp_path / f"new{suffix}"
    gltf.write(animation, str(out))
    report = validate(node_tools, out)
    assert report["numErrors"] == report["numWarnings"] == 0, report["messages"]
    back = gltf.read(str(out))
    assert sorted(t.name for t in back) == ["/prop", "/root/hips", "/root/hips/knee"]
    hips = back["/root/hips"]
    np.testing.assert_allclose(hips.times, np.arange(7.0) / 24.0, rtol=1e-7)  # seconds preserved
    assert rotation_angle_between(hips.rotations, animation["hips"].rotations).max() < 2e-7
    stored = hips.rotations * hips.rotation_norms[:, None]
    assert np.abs(hips.rotation_norms - 1).max() < 1e-7
    assert (np.sum(stored[1:] * stored[:-1], axis=1) >= 0).all()
    tree = _load_tree(out)
    assert tree["nodes"][0] == {"name": "root", "translation": [0.0, 1.0, 0.0], "children": [1]}


def test_step_interpolation_option(tmp_path):
    out = tmp_path / "step.gltf"
    gltf.write(_created_animation(), str(out), interpolation="STEP")
    assert {s["interpolation"] for s in _load_tree(out)["animations"][0]["samplers"]} == {"STEP"}
    with pytest.raises(InvalidDataError, match="`interpolation`"):
        gltf.write(_created_animation(), str(tmp_path / "x.gltf"), interpolation="CUBIC")


def test_dumps_is_the_gltf_text(tmp_path):
    animation = _created_animation()
    gltf.write(animation, str(tmp_path / "a.gltf"))
    assert gltf.dumps(animation) == (tmp_path / "a.gltf").read_bytes()


def test_unresampled_clip_is_written_back_unchanged(tmp_path):
    source = asset("gltf", "InterpolationTest.glb")
    out = tmp_path / "same.glb"
    gltf.write(gltf.read_clips(str(source)), str(out))
    assert _load_tree(out)["animations"] == _load_tree(source)["animations"]


# --- bad glTF ------------------------------------------------------------------------------------------


def _simple(tmp_path: Path, **change) -> Builder:
    b = Builder()
    node = b.node("n")
    b.channel(b.animation(), node, "translation", [0, 1, 2], np.zeros((3, 3), np.float32),
              change.get("interpolation", "LINEAR"))
    return b


def _expect(path: Path, pattern: str) -> None:
    with pytest.raises(InvalidDataError) as info:
        gltf.read(str(path))
    assert str(info.value).startswith(f"{path}: "), str(info.value)
    assert pattern in str(info.value), str(info.value)


def test_truncated_glb(tmp_path):
    path = _simple(tmp_path).write_glb(tmp_path / "a.glb")
    path.write_bytes(path.read_bytes()[:-10])
    _expect(path, "GLB header: truncated: the header declares")


def test_accessor_index_out_of_range(tmp_path):
    b = _simple(tmp_path)
    b.tree["animations"][0]["samplers"][0]["output"] = 99
    _expect(b.write_gltf(tmp_path / "a.gltf"), "animations[0].samplers[0].output: accessors index 99 is out of range")


def test_buffer_view_index_out_of_range(tmp_path):
    b = _simple(tmp_path)
    b.tree["accessors"][1]["bufferView"] = 7
    _expect(b.write_gltf(tmp_path / "a.gltf"), "accessors[1]: bufferViews index 7 is out of range (the file has 2)")


def test_byte_stride_overrun(tmp_path):
    b = _simple(tmp_path)
    b.tree["bufferViews"][1]["byteStride"] = 20
    _expect(b.write_gltf(tmp_path / "a.gltf"), "accessors[1]: 3 elements of 12 bytes (byteStride 20) from byteOffset "
                                               "0 need 52 bytes; bufferViews[1] has 36")


def test_input_and_output_counts_disagree(tmp_path):
    b = _simple(tmp_path)
    b.tree["accessors"][1]["count"] = 2
    _expect(b.write_gltf(tmp_path / "a.gltf"),
            "animations[0].samplers[0].output: LINEAR output has 2 elements, expected the same as the input's 3")


def test_cubic_spline_output_not_three_times_input(tmp_path):
    b = _simple(tmp_path, interpolation="CUBICSPLINE")
    _expect(b.write_gltf(tmp_path / "a.gltf"),
            "animations[0].samplers[0].output: CUBICSPLINE output has 3 elements, expected 3 x the input's 3")


def test_times_that_do_not_increase(tmp_path):
    b = Builder()
    node = b.node("n")
    b.channel(b.animation(), node, "translation", [0, 1, 1], np.zeros((3, 3), np.float32))
    _expect(b.write_gltf(tmp_path / "a.gltf"), "animations[0].samplers[0].input: times must increase, got 1 after 1")


def test_invalid_base64(tmp_path):
    path = _simple(tmp_path).write_gltf(tmp_path / "a.gltf")
    tree = json.loads(path.read_text())
    tree["buffers"][0]["uri"] = "data:application/octet-stream;base64,AAA*"
    path.write_text(json.dumps(tree))
    _expect(path, "buffers[0]: invalid base64 in the data URI")


def test_missing_bin(tmp_path):
    path = _simple(tmp_path).write_gltf(tmp_path / "a.gltf", bin_name="a.bin")
    (tmp_path / "a.bin").unlink()
    _expect(path, "buffers[0].uri: cannot read 'a.bin': no such file beside the asset")


def test_short_buffer(tmp_path):
    path = _simple(tmp_path).write_gltf(tmp_path / "a.gltf", bin_name="a.bin")
    (tmp_path / "a.bin").write_bytes(b"\0" * 8)
    _expect(path, "buffers[0]: byteLength is 48 but the data holds only 8 bytes")


def test_not_a_glb(tmp_path):
    path = tmp_path / "a.glb"
    path.write_bytes(b"GLTF" + bytes(20))
    _expect(path, "GLB header: expected the magic b'glTF'")


def test_invalid_json(tmp_path):
    path = tmp_path / "a.gltf"
    path.write_text('{"asset": {"version": "2.0"},')
    with pytest.raises(InvalidDataError, match="invalid JSON"):
        gltf.read(str(path))


def test_rotation_with_zero_norm_names_the_sampler(tmp_path):
    b = Builder()
    node = b.node("n")
    b.channel(b.animation(), node, "rotation", [0, 1], np.zeros((2, 4), np.float32))
    _expect(b.write_gltf(tmp_path / "a.gltf"),
            'track "/n", key 0: animations[0].samplers[0].output: Expected a nonzero quaternion')


def test_changed_source_is_refused_at_write(tmp_path):
    path = _simple(tmp_path).write_gltf(tmp_path / "a.gltf")
    clip = gltf.resample(gltf.read(str(path)), times=[0, 0.5, 1])
    path.write_text(path.read_text() + " ")
    with pytest.raises(OSError, match="changed since it was read"):
        gltf.write(clip, str(tmp_path / "b.gltf"))


def test_bad_input_is_not_base64_padding_tolerant():
    with pytest.raises(InvalidDataError):
        gltf._document.decode_data_uri("data:application/octet-stream;base64," + base64.b64encode(b"ab").decode()[:-1],
                                       "x.gltf", "buffers[0]")


def test_meshopt_files_are_refused_rather_than_broken(tmp_path):
    b = _simple(tmp_path)
    b.tree["extensionsUsed"] = ["EXT_meshopt_compression"]
    path = b.write_gltf(tmp_path / "a.gltf")
    clip = gltf.resample(gltf.read(str(path)), times=[0, 1])
    with pytest.raises(OSError, match="cannot rewrite a glTF that uses EXT_meshopt_compression"):
        gltf.write(clip, str(tmp_path / "b.gltf"))


def _float_accessor(tree: dict, blob: bytes, index: int) -> np.ndarray:
    """A tightly packed float accessor, decoded here with plain numpy (independently of quatanim)."""
    accessor = tree["accessors"][index]
    view = tree["bufferViews"][accessor["bufferView"]]
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[accessor["type"]]
    start = view.get("byteOffset", 0) + accessor.get("byteOffset", 0)
    return np.frombuffer(blob, "<f4", accessor["count"] * width, start).reshape(-1, width)


def test_non_unit_keys_match_three_js_once_normalized(node_tools, tmp_path):
    """AnimatedTriangle stores keys with |q| - 1 = 1.5e-4; three.js slerps them as stored, quatanim normalizes."""
    tree = json.loads(asset("AnimatedTriangle.gltf").read_text())
    blobs = [base64.b64decode(b["uri"].split(",", 1)[1]) for b in tree["buffers"]]
    sampler = tree["animations"][0]["samplers"][0]
    view_of = lambda i: tree["bufferViews"][tree["accessors"][i]["bufferView"]]["buffer"]  # noqa: E731
    times = _float_accessor(tree, blobs[view_of(sampler["input"])], sampler["input"])[:, 0]
    keys = _float_accessor(tree, blobs[view_of(sampler["output"])], sampler["output"]).astype(np.float64)
    assert np.abs(np.linalg.norm(keys, axis=1) - 1).max() > 1e-4
    b = Builder()
    node = b.node("triangle")
    b.channel(b.animation(), node, "rotation", times, (keys / np.linalg.norm(keys, axis=1, keepdims=True)).astype(
        np.float32))
    normalized = b.write_gltf(tmp_path / "normalized.gltf")
    clip = gltf.read(str(asset("AnimatedTriangle.gltf")))
    grid = dense_times(clip, 401)
    report = three_sample(node_tools, normalized, {0: grid}, tmp_path)
    theirs = np.array(report["clips"][0]["channels"][0]["values"])
    theirs = xyzw_to_wxyz(theirs / np.linalg.norm(theirs, axis=1, keepdims=True))
    assert rotation_angle_between(gltf.resample(clip, times=grid).tracks[0].rotations, theirs).max() < ROTATION_TOL


def test_external_images_keep_pointing_at_their_file(tmp_path):
    source_dir, out_dir = tmp_path / "src", tmp_path / "out"
    source_dir.mkdir()
    out_dir.mkdir()
    b = _simple(tmp_path)
    b.tree["images"] = [{"uri": "tex%20a.png"}]
    (source_dir / "tex a.png").write_bytes(_png())
    source = b.write_gltf(source_dir / "in.gltf", bin_name="in.bin")
    gltf.write(_resampled_clips(source), str(out_dir / "out.gltf"))
    tree = _load_tree(out_dir / "out.gltf")
    assert tree["images"] == [{"uri": "../src/tex%20a.png"}]
    assert tree["buffers"][0]["uri"].startswith("data:application/octet-stream;base64,")  # no file beside it


def test_several_input_buffers_are_merged_into_one(tmp_path):
    b = _simple(tmp_path)
    tree = b.finish()
    tree["buffers"][0]["uri"] = "in.bin"
    (tmp_path / "in.bin").write_bytes(bytes(b.blob))
    extra = np.arange(6, dtype=np.float32).reshape(2, 3)
    uri = "data:application/octet-stream;base64," + base64.b64encode(extra.tobytes()).decode()
    tree["buffers"].append({"byteLength": extra.nbytes, "uri": uri})
    tree["bufferViews"].append({"buffer": 1, "byteLength": extra.nbytes})
    tree["accessors"].append({"bufferView": len(tree["bufferViews"]) - 1, "componentType": 5126, "count": 2,
                              "type": "VEC3", "min": [0, 1, 2], "max": [3, 4, 5]})
    tree["meshes"] = [{"primitives": [{"attributes": {"POSITION": len(tree["accessors"]) - 1}, "mode": 0}]}]
    tree["nodes"][0]["mesh"] = 0
    source = tmp_path / "in.gltf"
    source.write_text(json.dumps(tree))
    out = tmp_path / "out.glb"
    gltf.write(_resampled_clips(source), str(out))
    after = _load_tree(out)
    assert len(after["buffers"]) == 1 and {v["buffer"] for v in after["bufferViews"]} == {0}
    doc = gltf._document.load(str(out))
    positions, _ = gltf._accessors.read_accessor(doc, after["meshes"][0]["primitives"][0]["attributes"]["POSITION"], "")
    np.testing.assert_array_equal(positions, extra)


def test_huge_implicit_accessor_is_refused_without_allocating(tmp_path):
    b = _simple(tmp_path)
    accessor = b.tree["accessors"][1]
    del accessor["bufferView"]
    accessor["count"] = 1 << 60
    _expect(b.write_gltf(tmp_path / "a.gltf"), "accessors[1]: count 1152921504606846976 without a bufferView is more")


def test_cli_reports_bad_gltf_in_one_line_and_writes_nothing(tmp_path):
    from click.testing import CliRunner

    from quatanim.cli import main

    path = _simple(tmp_path).write_gltf(tmp_path / "bad.gltf", bin_name="bad.bin")
    (tmp_path / "bad.bin").unlink()
    out = tmp_path / "out.glb"
    result = CliRunner().invoke(main, ["resample", str(path), "-o", str(out)], catch_exceptions=False)
    assert result.exit_code == 1
    assert result.output == (f"quatanim: error: {path}: buffers[0].uri: cannot read 'bad.bin': no such file beside "
                             "the asset\n")
    assert not out.exists()


def test_cli_converts_gltf_to_json_in_seconds(tmp_path):
    from click.testing import CliRunner

    from quatanim.cli import main

    out, source = tmp_path / "out.json", asset("gltf", "RiggedSimple.gltf")
    result = CliRunner().invoke(main, ["resample", str(source), "-o", str(out)],
                                catch_exceptions=False)
    assert result.exit_code == 0, result.output
    document = json.loads(out.read_text())
    assert document["time_codes_per_second"] == 1.0
    times = np.array(document["tracks"][0]["times"])
    np.testing.assert_allclose(np.diff(times[:-1]), 1 / 30, rtol=1e-12)  # the glTF default rate
    assert 0 < times[-1] - times[-2] <= 1 / 30  # and the last key's time, kept as the last sample
    first_key = json.loads(source.read_text())["accessors"][
        json.loads(source.read_text())["animations"][0]["samplers"][0]["input"]]["min"][0]
    assert times[0] == float(np.float32(first_key))  # the float32 key, exactly: the grid starts on it


def test_resample_clips_puts_each_clip_on_its_own_grid(tmp_path):
    b = Builder()
    arm, leg = b.node("arm"), b.node("leg")
    b.channel(b.animation("early"), arm, "translation", [0.5, 1.0], np.zeros((2, 3), np.float32))
    late = b.animation("late")
    b.channel(late, arm, "translation", [2.0, 3.0], np.zeros((2, 3), np.float32))
    b.channel(late, leg, "scale", [2.0, 2.5], np.ones((2, 3), np.float32))
    path = b.write_gltf(tmp_path / "a.gltf")
    early, late_clip = gltf.resample_clips(gltf.read_clips(str(path)), fps=10)
    np.testing.assert_allclose(early["/arm"].times, np.arange(6) / 10 + 0.5)
    np.testing.assert_allclose(late_clip["/leg"].times, np.arange(11) / 10 + 2.0)  # the clip's range, not the track's
    only_leg = gltf.resample_clips(gltf.read_clips(str(path)), tracks=["/leg"], fps=10)
    assert [len(c) for c in only_leg] == [0, 1]
    gltf.write(only_leg, str(tmp_path / "out.gltf"))
    back = gltf.read_clips(str(tmp_path / "out.gltf"))
    np.testing.assert_array_equal(back[1]["/arm"].times, [2.0, 3.0])  # not selected: kept as authored
    assert len(back[1]["/leg"]) == 11
    with pytest.raises(InvalidDataError, match="no track matches '/hand' in any animation"):
        gltf.resample_clips(gltf.read_clips(str(path)), tracks=["/hand"])


def test_gltf_names_survive_a_trip_through_json(tmp_path):
    b = Builder()
    root = b.node("Armature")
    hips = b.node("Hips", root)
    knee = b.node("Knee", hips)
    clip = b.animation()
    for node in (hips, knee):
        b.channel(clip, node, "rotation", [0, 1], np.array([[0, 0, 0, 1], [0, 0.6, 0, 0.8]], np.float32))
    read = gltf.resample(gltf.read(str(b.write_gltf(tmp_path / "a.gltf"))))
    qio.save(read, tmp_path / "a.json")
    from_json = qio.load(tmp_path / "a.json")
    with_hierarchy = Animation(from_json.tracks, 1.0, source={"hierarchy": read.source["hierarchy"]})
    gltf.write(with_hierarchy, str(tmp_path / "c.gltf"))
    assert [t.name for t in gltf.read(str(tmp_path / "c.gltf"))] == ["/Armature/Hips", "/Armature/Hips/Knee"]
    gltf.write(from_json, str(tmp_path / "flat.gltf"))  # no hierarchy in JSON: one root node per track
    assert _load_tree(tmp_path / "flat.gltf")["nodes"] == [{"name": "Hips"}, {"name": "Knee"}]
    unnamed = gltf.resample(gltf.read(str(asset("gltf", "RiggedSimple.gltf"))))
    gltf.write(Animation(unnamed.tracks, 1.0), str(tmp_path / "unnamed.gltf"))
    assert _load_tree(tmp_path / "unnamed.gltf")["nodes"] == [{}, {}]  # unnamed nodes stay unnamed


def test_extensions_extras_and_unknown_properties_are_kept(tmp_path):
    b = _simple(tmp_path)
    tree = b.tree
    tree["extensionsUsed"] = ["KHR_lights_punctual"]
    tree["extensions"] = {"KHR_lights_punctual": {"lights": [{"type": "point", "intensity": 2}]}}
    tree["extras"] = {"pipeline": {"shot": 42}}
    tree["x_custom"] = [1, 2, 3]
    tree["nodes"][0].update({"extensions": {"KHR_lights_punctual": {"light": 0}}, "extras": {"tag": "hero"},
                             "rotation": [0, 0, 0, 1]})
    tree["cameras"] = [{"type": "perspective", "perspective": {"yfov": 0.8, "znear": 0.01}}]
    tree["animations"][0].update({"name": "take 1", "extras": {"take": 1}})
    tree["animations"][0]["channels"][0]["extras"] = {"note": "kept"}
    source = b.write_gltf(tmp_path / "in.gltf")
    out = tmp_path / "out.gltf"
    gltf.write(_resampled_clips(source), str(out))
    before, after = _load_tree(source), _load_tree(out)
    for key in ("extensionsUsed", "extensions", "extras", "x_custom", "nodes", "cameras", "scenes", "asset"):
        assert after[key] == before[key], key
    assert after["animations"][0]["extras"] == {"take": 1} and after["animations"][0]["name"] == "take 1"
    assert after["animations"][0]["channels"][0]["extras"] == {"note": "kept"}


_INTEGER_KINDS = {np.int8: 127.0, np.uint8: 255.0, np.int16: 32767.0, np.uint16: 65535.0}


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_accessor_layout_decodes_per_the_spec(tmp_path, data):
    """Random component type, normalization, stride padding and sparse substitution vs the spec's formulas."""
    kind = data.draw(st.sampled_from([np.float32, *_INTEGER_KINDS]))
    count = data.draw(st.integers(1, 40))
    info = np.finfo(kind) if kind is np.float32 else np.iinfo(kind)
    low, high = (-1e6, 1e6) if kind is np.float32 else (info.min, info.max)
    raw = np.array(data.draw(st.lists(st.lists(st.floats(low, high, width=32) if kind is np.float32 else
                                               st.integers(low, high), min_size=3, max_size=3),
                                      min_size=count, max_size=count)), dtype=kind)
    element = raw.itemsize * 3
    stride = data.draw(st.sampled_from([None, element + (-element % 4) + 4 * data.draw(st.integers(0, 2))]))
    b = Builder()
    node = b.node("n")
    clip = b.animation()
    b.channel(clip, node, "scale", np.arange(count), raw, normalized=kind is not np.float32, stride=stride)
    expected = raw.astype(np.float64)
    if kind is not np.float32:
        expected = np.maximum(expected / _INTEGER_KINDS[kind], -1.0)
    if data.draw(st.booleans()):
        rows = sorted(data.draw(st.sets(st.integers(0, count - 1), min_size=1)))
        replacement = raw[::-1][: len(rows)].copy()
        output = b.tree["accessors"][clip["samplers"][0]["output"]]
        indices = b.view(np.array(rows, np.uint32).tobytes())
        output["sparse"] = {"count": len(rows), "indices": {"bufferView": indices, "componentType": 5125},
                            "values": {"bufferView": b.view(replacement.tobytes())}}
        substituted = replacement.astype(np.float64)
        if kind is not np.float32:
            substituted = np.maximum(substituted / _INTEGER_KINDS[kind], -1.0)
        expected[rows] = substituted
    folder = Path(tmp_path) / f"case{data.draw(st.integers(0, 10**9))}"
    folder.mkdir(exist_ok=True)
    track = gltf.read(str(b.write_glb(folder / "a.glb")))["/n"]
    np.testing.assert_array_equal(track.scales, expected)


def test_times_that_collide_in_float32_are_refused(tmp_path):
    track = Track("t", [1000.0, 1000.00001], translations=np.zeros((2, 3)))
    with pytest.raises(OSError, match='track "t": sample times collide when stored as float32 seconds'):
        gltf.write(Animation([track], 1.0), str(tmp_path / "a.glb"))


def test_non_finite_output_names_the_element(tmp_path):
    b = Builder()
    node = b.node("n")
    values = np.zeros((9, 3), np.float32)
    values[6, 0] = np.inf  # an in-tangent of the last key
    b.channel(b.animation(), node, "translation", [0, 1, 2], values, "CUBICSPLINE")
    _expect(b.write_gltf(tmp_path / "a.gltf"), "animations[0].samplers[0].output: element 6 is not finite")


def test_cubic_rotation_through_zero_is_reported_not_crashed(tmp_path):
    b = Builder()
    node = b.node("n")
    # values (0,0,0,1) and (0,0,0,-1) with zero tangents: the cubic crosses zero half-way
    triples = np.array([[0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, -1], [0, 0, 0, 0]],
                       np.float32)
    b.channel(b.animation(), node, "rotation", [0, 1], triples, "CUBICSPLINE")
    clip = gltf.read(str(b.write_gltf(tmp_path / "a.gltf")))
    with pytest.raises(InvalidDataError, match=r'track "/n": the CUBICSPLINE rotation of samplers\[0\] passes '
                                               r"through a zero quaternion at t = 0.5 s"):
        gltf.resample(clip, times=[0, 0.25, 0.5, 1])


def _json_paths(node, prefix=()):
    yield prefix
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for key, value in items:
        yield from _json_paths(value, (*prefix, key))


_ODD_VALUES = [None, -1, 0, 1, 2, 99, 1.5, "x", [], {}, [1], True, 10**20, "data:,"]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_damaged_documents_fail_only_with_quatanim_errors(tmp_path, data):
    """Any value anywhere replaced or removed: a clean error or a valid result, never a crash."""
    from quatanim.errors import QuatanimError

    b = Builder()
    root = b.node("root", translation=[0, 1, 0])
    child = b.node(None, root)
    clip = b.animation("a")
    b.channel(clip, child, "rotation", [0, 1], np.array([[0, 0, 0, 1], [0, 1, 0, 0]], np.float32))
    b.channel(clip, root, "scale", [0, 1, 2], np.ones((9, 3), np.float32), "CUBICSPLINE")
    tree = b.finish()
    tree["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(bytes(b.blob)).decode()
    paths = [p for p in _json_paths(tree) if p]
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(paths))
        parent = tree
        try:
            for key in path[:-1]:
                parent = parent[key]
            if isinstance(parent, dict) and data.draw(st.booleans()):
                parent.pop(path[-1], None)
            else:
                parent[path[-1]] = data.draw(st.sampled_from(_ODD_VALUES))
        except (KeyError, IndexError, TypeError):
            continue
    folder = Path(tmp_path) / f"case{data.draw(st.integers(0, 10**9))}"
    folder.mkdir(exist_ok=True)
    source = folder / "a.gltf"
    source.write_text(json.dumps(tree))
    try:
        clips = gltf.resample_clips(gltf.read_clips(str(source)), fps=4)
        gltf.write(clips, str(folder / "out.glb"))
    except QuatanimError:
        return
    assert gltf.read_clips(str(folder / "out.glb"))  # what was written reads back


@pytest.mark.parametrize("key", ["accessors", "bufferViews", "buffers", "images"])
def test_a_top_level_array_that_is_null_is_refused_by_the_rewrite(tmp_path, key):
    # Found by the fuzz above: a clip without channels reads (it animates nothing), and the rewrite, which drops
    # and renumbers the old animation data, met `"accessors": null` as an internal error.
    from quatanim.errors import InvalidDataError

    b = Builder()
    b.channel(b.animation("a"), b.node("n"), "rotation", [0, 1], np.array([[0, 0, 0, 1], [0, 1, 0, 0]], np.float32))
    tree = b.finish()
    tree["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(bytes(b.blob)).decode()
    tree["animations"][0].pop("channels")
    tree[key] = None
    source = tmp_path / "a.gltf"
    source.write_text(json.dumps(tree))
    clips = gltf.resample_clips(gltf.read_clips(str(source)), fps=4)
    with pytest.raises(InvalidDataError, match=f"{key}: expected an array, got NoneType"):
        gltf.write(clips, str(tmp_path / "out.glb"))
    assert not (tmp_path / "out.glb").exists()


def test_check_writable_refuses_before_any_work(tmp_path):
    path = _simple(tmp_path).write_gltf(tmp_path / "a.gltf")
    clip = gltf.read(str(path))
    gltf.check_writable(clip, str(tmp_path / "b.glb"))
    other = _simple(tmp_path).write_gltf(tmp_path / "other.gltf")
    with pytest.raises(OSError, match="cannot write clips from different files"):
        gltf.check_writable([clip, gltf.read(str(other))], str(tmp_path / "b.glb"))
    with pytest.raises(InvalidDataError, match="`interpolation`"):
        gltf.check_writable(clip, str(tmp_path / "b.glb"), interpolation="cubic")
    path.unlink()
    with pytest.raises(OSError, match="the glTF file the animation was read from is gone"):
        gltf.check_writable(clip, str(tmp_path / "b.glb"))


# --- the CLI with the glTF pipeline wiring (changes/h15-pipeline.patch) ------------------------------


def _cli(*args: str):
    from click.testing import CliRunner

    from quatanim.cli import main

    return CliRunner().invoke(main, ["resample", *map(str, args)], catch_exceptions=False)


@pytest.fixture
def wired() -> None:
    from quatanim import pipeline

    if not hasattr(pipeline, "_resample_clips"):
        pytest.skip("the pipeline's glTF wiring (changes/h15-pipeline.patch) is not merged yet")


def test_cli_gltf_to_gltf_resamples_every_clip_on_its_own_grid(wired, tmp_path):
    source = asset("gltf", "InterpolationTest.glb")
    result = _cli(source, "-o", tmp_path / "out.glb")
    assert result.exit_code == 0, result.output
    for old, new in zip(gltf.read_clips(str(source)), gltf.read_clips(str(tmp_path / "out.glb")), strict=True):
        first, last = old.tracks[0].times[0], old.tracks[0].times[-1]
        expected = gltf.resample(old, times=old.grid())
        authored = {c.interpolation for c in old.tracks[0].source["gltf"].channels}
        # A STEP channel stays STEP (its times stored rounded down, so each key shows from its own time on);
        # LINEAR stays LINEAR and CUBICSPLINE is baked to LINEAR samples of the spec's curve.
        kind = "STEP" if authored == {"STEP"} else "LINEAR"
        times = np.float32(expected.tracks[0].times)
        if kind == "STEP":
            late = times.astype(np.float64) > expected.tracks[0].times
            times[late] = np.nextafter(times[late], np.float32(-1))
        np.testing.assert_allclose(new.tracks[0].times, times, rtol=0, atol=0)
        assert new.tracks[0].times[0] == first and new.tracks[0].times[-1] <= last
        assert {c.interpolation for c in new.tracks[0].source["gltf"].channels} == {kind}


def test_cli_cubic_spline_to_json_follows_the_spec_curve(wired, tmp_path):
    source = asset("gltf", "InterpolationTest.glb")
    out = tmp_path / "out.json"
    result = _cli(source, "-o", out, "--animation", "CubicSpline Translation", "--fps", "60")
    assert result.exit_code == 0, result.output
    track = json.loads(out.read_text())["tracks"][0]
    clip = gltf.read(str(source), ["CubicSpline Translation"])
    exact = gltf.resample(clip, fps=60).tracks[0]
    np.testing.assert_allclose(track["translations"], exact.translations, rtol=0, atol=1e-12)
    # The Python API follows the sampler too (it used to fall back to the linear kernel).
    assert np.abs(clip.resample(fps=60).tracks[0].translations - exact.translations).max() <= 1e-12


def test_cli_step_method_writes_step_samplers(wired, tmp_path):
    result = _cli(asset("gltf", "RiggedSimple.gltf"), "-o", tmp_path / "out.gltf", "--method", "step")
    assert result.exit_code == 0, result.output
    samplers = _load_tree(tmp_path / "out.gltf")["animations"][0]["samplers"]
    assert {s["interpolation"] for s in samplers} == {"STEP"}


def test_negative_times_are_refused_for_gltf(tmp_path):
    track = Track("t", [-24.0, 0.0, 24.0], translations=np.zeros((3, 3)))
    with pytest.raises(OSError, match='track "t": glTF times must be at least 0 s, got -1 s'):
        gltf.write(Animation([track], 24.0), str(tmp_path / "a.glb"))
    shifted = Track("t", [-0.0, 24.0], translations=np.zeros((2, 3)))
    gltf.write(Animation([shifted], 24.0), str(tmp_path / "b.glb"))
    assert not np.signbit(gltf.read(str(tmp_path / "b.glb")).tracks[0].times[0])  # -0.0 is stored as 0


@pytest.mark.parametrize("seed", range(4))
def test_random_created_files_validate_and_three_js_agrees(node_tools, tmp_path, seed):
    rng = np.random.default_rng(seed)
    tracks = []
    for index in range(int(rng.integers(1, 6))):
        count = int(rng.integers(1, 30))
        times = np.cumsum(rng.uniform(0.5, 3.0, count))
        channels = {}
        if rng.random() < 0.8:
            q = rng.normal(size=(count, 4))
            channels["rotations"] = q * rng.choice([-1, 1], size=(count, 1))
        if rng.random() < 0.5 or not channels:
            channels["translations"] = rng.normal(size=(count, 3)) * 10
        if rng.random() < 0.3:
            channels["scales"] = rng.uniform(0.1, 3, size=(count, 3))
        tracks.append(Track(f"t{index}", times, **channels))
    animation = Animation(tracks, time_codes_per_second=float(rng.choice([1.0, 24.0, 30.0])))
    out = tmp_path / "random.glb"
    gltf.write(animation, str(out))
    report = validate(node_tools, out)
    assert report["numErrors"] == report["numWarnings"] == 0, report["messages"]
    back = gltf.read(str(out))
    for ours, written in zip(animation, sorted(back, key=lambda t: int(t.name[2:])), strict=True):
        np.testing.assert_allclose(written.times, ours.times / animation.time_codes_per_second, rtol=1e-7)
    grid = dense_times(back, 211)
    clip = three_sample(node_tools, out, {0: grid}, tmp_path)["clips"][0]
    assert_matches_three(back, clip, grid, ROTATION_TOL, 1e-6)


def test_deep_and_cyclic_hierarchies(tmp_path):
    b = Builder()
    parent = b.node("n0")
    for index in range(1, 20000):
        parent = b.node(f"n{index}", parent)
    b.channel(b.animation(), 999, "translation", [0, 1], np.zeros((2, 3), np.float32))
    path = b.write_gltf(tmp_path / "deep.gltf")
    assert gltf.read(str(path)).tracks[0].name.count("/") == 1000  # 20,000 nodes, only the animated ones named
    tree = json.loads(path.read_text())
    tree["animations"][0]["channels"][0]["target"]["node"] = 1000
    path.write_text(json.dumps(tree))
    _expect(path, "nodes[1000]: the node hierarchy is more than 1000 levels deep")
    tree["nodes"][5]["children"] = [2]
    tree["nodes"][1].pop("children")
    path.write_text(json.dumps(tree))
    _expect(path, "the node hierarchy has a cycle")


def test_unicode_digits_are_not_clip_indices(tmp_path):
    path = _simple(tmp_path).write_gltf(tmp_path / "a.gltf")
    with pytest.raises(InvalidDataError, match="no animation '²' in the file"):
        gltf.read(str(path), ["²"])
    assert gltf.read(str(path), ["0"]).source["clip"] == "0"


# --- external files: URIs resolved per the spec, inside the asset's folder, never blocking ---------------


def _asset_with_uri(folder: Path, uri: str, blob_at: Path | None = None) -> Path:
    """`folder`/bad.gltf whose buffer is the file `uri`; its bytes are written to `blob_at` if given."""
    folder.mkdir(parents=True, exist_ok=True)
    b = _simple(folder)
    tree = b.finish()
    tree["buffers"][0]["uri"] = uri
    if blob_at is not None:
        blob_at.parent.mkdir(parents=True, exist_ok=True)
        blob_at.write_bytes(bytes(b.blob))
    path = folder / "bad.gltf"
    path.write_text(json.dumps(tree))
    return path


def _cli_refuses(path: Path, out: Path, expected: str) -> None:
    """The CLI, in a subprocess that a hang cannot stall, exits 1 with one line and writes nothing."""
    result = subprocess.run([sys.executable, "-m", "quatanim", "resample", str(path), "-o", str(out)],
                            capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 1, result
    assert result.stderr.count("\n") == 1, result.stderr
    assert result.stderr.startswith(f"quatanim: error: {path}: "), result.stderr
    assert expected in result.stderr, result.stderr
    assert "Traceback" not in result.stderr
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.stem}.")]  # no temporary left


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="named pipes are POSIX")
def test_buffer_that_is_a_fifo_is_refused_without_blocking(tmp_path):
    path = _asset_with_uri(tmp_path, "buf.bin")
    os.mkfifo(tmp_path / "buf.bin")  # nobody writes: opening it for reading would block for ever
    _cli_refuses(path, tmp_path / "out.json",
                 "buffers[0].uri: cannot read 'buf.bin': it is a named pipe (FIFO), not a regular file\n")


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_buffer_linked_to_a_device_is_refused_before_reading(tmp_path):
    path = _asset_with_uri(tmp_path, "zero.bin")
    (tmp_path / "zero.bin").symlink_to("/dev/zero")  # endless: reading it all would exhaust memory
    _cli_refuses(path, tmp_path / "out.json",
                 "buffers[0].uri: cannot read 'zero.bin': it is a character device, not a regular file\n")


def test_absolute_buffer_path_is_refused(tmp_path):
    blob = tmp_path / "elsewhere" / "buf.bin"
    path = _asset_with_uri(tmp_path / "asset", str(blob), blob_at=blob)  # a real, valid file: still refused
    _cli_refuses(path, tmp_path / "out.json", f"buffers[0].uri: {str(blob)!r} is an absolute path")


@pytest.mark.parametrize("uri", ["../buf.bin", "sub/../../buf.bin", "%2E%2E/buf.bin"])
def test_buffer_outside_the_asset_folder_is_refused(tmp_path, uri):
    path = _asset_with_uri(tmp_path / "asset", uri, blob_at=tmp_path / "buf.bin")
    _cli_refuses(path, tmp_path / "out.json", f"buffers[0].uri: {uri!r} leads outside the asset's folder")


def test_dot_dot_to_etc_passwd_is_refused(tmp_path):
    uri = "../../../../../../../../etc/passwd"
    path = _asset_with_uri(tmp_path, uri)
    _cli_refuses(path, tmp_path / "out.json", f"buffers[0].uri: {uri!r} leads outside the asset's folder")


@pytest.mark.parametrize(("uri", "expected"), [
    ("file:///etc/passwd", "has the URI scheme 'file:'"),
    ("https://example.com/buf.bin", "has the URI scheme 'https:'"),
    ("//example.com/buf.bin", "names a host"),
])
def test_buffer_uri_with_a_scheme_or_host_is_refused(tmp_path, uri, expected):
    path = _asset_with_uri(tmp_path, uri)
    _cli_refuses(path, tmp_path / "out.json", f"buffers[0].uri: {uri!r} {expected}")


def test_buffer_file_shorter_than_byte_length_is_refused(tmp_path):
    path = _asset_with_uri(tmp_path, "buf.bin", blob_at=tmp_path / "buf.bin")
    (tmp_path / "buf.bin").write_bytes(b"\0" * 8)
    _cli_refuses(path, tmp_path / "out.json", "buffers[0]: byteLength is 48 but the data holds only 8 bytes\n")


def test_relative_percent_encoded_references_inside_the_folder_are_read(tmp_path):
    reference = _simple(tmp_path).write_gltf(tmp_path / "ref.gltf")  # the same data, embedded
    path = _asset_with_uri(tmp_path / "asset", "sub/../data/my%20buf.bin", blob_at=tmp_path / "asset/data/my buf.bin")
    [clip] = gltf.read_clips(str(path))
    [expected] = gltf.read_clips(str(reference))
    for got, want in zip(clip.tracks, expected.tracks, strict=True):
        np.testing.assert_array_equal(got.times, want.times)
        np.testing.assert_array_equal(got.translations, want.translations)


def test_only_byte_length_bytes_of_a_longer_file_are_kept(tmp_path):
    b = _simple(tmp_path)
    path = b.write_gltf(tmp_path / "a.gltf", bin_name="a.bin")
    with open(tmp_path / "a.bin", "ab") as handle:
        handle.write(b"\xff" * 4096)  # trailing bytes beyond byteLength are none of the asset's
    doc = gltf._document.load(str(path))
    assert doc.buffer(0, "") == bytes(b.blob)


@pytest.mark.parametrize(("uri", "expected"), [
    ("../tex.png", "leads outside the asset's folder"),
    ("https://example.com/tex.png", "has the URI scheme 'https:'"),
    ("/tmp/tex.png", "is an absolute path"),
])
def test_image_uris_follow_the_same_rules_when_rewriting(tmp_path, uri, expected):
    source_dir, out_dir = tmp_path / "src", tmp_path / "out"
    source_dir.mkdir()
    out_dir.mkdir()
    b = _simple(tmp_path)
    b.tree["images"] = [{"uri": uri}]
    (tmp_path / "tex.png").write_bytes(_png())
    source = b.write_gltf(source_dir / "in.gltf", bin_name="in.bin")
    _cli_refuses(source, out_dir / "out.gltf", f"images[0].uri: {uri!r} {expected}")


def _passed_through_channel(tmp_path: Path, damage) -> tuple[Path, bytes]:
    """A rotation channel quatanim reads and a weights channel it passes through, the latter damaged."""
    build = Builder()
    node = build.node("n")
    clip = build.animation("a")
    build.channel(clip, node, "rotation", [0.0, 1.0], np.array([[0, 0, 0, 1], [0, 0, 1, 0]], np.float32))
    build.channel(clip, node, "weights", [0.0, 1.0], np.array([0.0, 1.0], np.float32))
    damage(clip["channels"][1])
    path = build.write_gltf(tmp_path / "in.gltf")
    return path, path.read_bytes()


@pytest.mark.parametrize(("damage", "where", "what"), [
    (lambda c: c.pop("sampler"), "animations[0].channels[1]", "sampler index None is out of range (the animation has 2)"),
    (lambda c: c.update(sampler=7), "animations[0].channels[1]", "sampler index 7 is out of range (the animation has 2)"),
    (lambda c: c["target"].update(path=None), "animations[0].channels[1].target.path", "expected a string, got None"),
])
def test_a_passed_through_channel_is_checked_too(tmp_path, damage, where, what):
    from click.testing import CliRunner

    from quatanim.cli import main

    path, before = _passed_through_channel(tmp_path, damage)
    out = tmp_path / "out.gltf"
    result = CliRunner().invoke(main, ["resample", str(path), "-o", str(out)])
    assert (result.exit_code, result.output) == (1, f"quatanim: error: {path}: {where}: {what}\n")
    assert not out.exists() and path.read_bytes() == before


@pytest.mark.parametrize(("command", "named"), [(["resample"], "big.glb"), (["reduce", "--max-distance", "1"], "big.json")])
def test_values_beyond_float32_are_refused_not_written_as_infinities(tmp_path, command, named):
    from click.testing import CliRunner

    from quatanim.cli import main

    source = tmp_path / "big.json"
    qio.save(Animation([Track("big", [0.0, 1.0, 2.0], [[1, 0, 0, 0]] * 3, [[0, 0, 0], [1e39, 0, 0], [0, 0, 0]])]),
             str(source))
    out = tmp_path / "big.glb"
    result = CliRunner().invoke(main, [command[0], str(source), "-o", str(out), *command[1:]])
    assert result.exit_code == 1 and not out.exists(), result.output
    # resample names the output's sample; reduce checks before writing, naming the input's key
    assert result.output.startswith(f"quatanim: error: {tmp_path / named}: track \"big\", key 1: translations up to 1e+39")
    assert "do not fit glTF's float32 (at most 3.40282e+38)" in result.output and len(result.output.splitlines()) == 1


def test_a_gltf_byte_that_is_not_utf8_is_located(tmp_path):
    # orjson reports 1:1 for a bad byte anywhere; the error names its own line and column.
    source = tmp_path / "bad.gltf"
    source.write_bytes(b'{\n  "asset": {"version": "2.0",\n    "generator": "caf\xe9"}}')
    with pytest.raises(InvalidDataError) as caught:
        gltf.read(str(source))
    assert (caught.value.location.line, caught.value.location.column) == (3, 22)
    assert caught.value.message == "invalid JSON: the file is not valid UTF-8 text"
