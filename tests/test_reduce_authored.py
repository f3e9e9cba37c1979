"""Reducing glTF STEP and CUBICSPLINE channels: the written curve keeps the bound between keys too.

The reference is independent of quatanim: pygltflib reads the files (helpers.gltf_channels) and
scipy's Slerp / numpy evaluate the STEP and LINEAR samplers densely (helpers.gltf_evaluate).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gltf_builder import Builder
from helpers import cli, gltf_channels, gltf_evaluate, rotation_angle_between, shared_asset, xyzw_to_wxyz

MAX_ANGLE = 0.5  # degrees


def held_rotations(count, hold, seed):
    """`count` xyzw keys changing every `hold` keys: a step curve with keys a step reduction can drop."""
    rng = np.random.default_rng(seed)
    distinct = Rotation.from_rotvec(rng.normal(size=(math.ceil(count / hold), 3))).as_quat()
    return np.repeat(distinct, hold, axis=0)[:count].astype(np.float32)


def source_file(tmp_path):
    """One clip: STEP rotation (held keys), CUBICSPLINE rotation, STEP translation, LINEAR rotation (a geodesic)."""
    b = Builder()
    times = np.arange(24, dtype=np.float32) / 8
    rng = np.random.default_rng(7)
    clip = b.animation("clip")
    b.channel(clip, b.node("stepped"), "rotation", times, held_rotations(24, 4, 1), "STEP")
    cubic = Rotation.from_rotvec(np.cumsum(rng.normal(scale=0.05, size=(24, 3)), axis=0)).as_quat()
    tangents = rng.normal(scale=0.3, size=(24, 4))
    triples = np.stack([tangents, cubic, -tangents], axis=1).reshape(-1, 4).astype(np.float32)
    b.channel(clip, b.node("cubic"), "rotation", times, triples, "CUBICSPLINE")
    steps = np.repeat(rng.normal(size=(6, 3)), 4, axis=0).astype(np.float32)
    b.channel(clip, b.node("held"), "translation", times, steps, "STEP")
    geodesic = Rotation.from_rotvec(np.outer(np.linspace(0, 1, 24), [0.3, 0.2, 0.1])).as_quat().astype(np.float32)
    b.channel(clip, b.node("linear"), "rotation", times, geodesic, "LINEAR")
    return b.write_glb(tmp_path / "in.glb")


def dense(times):
    return np.linspace(times[0], times[-1], 4001)


@pytest.mark.parametrize("method", ["slerp", "cubicspline"])
def test_a_step_rotation_is_reduced_as_a_step_curve_and_written_step(tmp_path, method):
    source = source_file(tmp_path)
    out = tmp_path / "out.glb"
    result = cli("reduce", source, "-o", out, "--method", method, "--max-angle", MAX_ANGLE)
    assert result.exit_code == 0, result.output
    before, after = gltf_channels(source)[("stepped", "rotation")], gltf_channels(out)[("stepped", "rotation")]
    assert after[0] == "STEP"
    assert after[1].size == 7 < before[1].size  # one key per held value and the last: the repeats dropped
    at = dense(before[1])
    want = gltf_evaluate("STEP", before[1], before[2], at, rotation=True)
    got = gltf_evaluate("STEP", after[1], after[2], at, rotation=True)
    assert np.degrees(rotation_angle_between(want, got)).max() <= MAX_ANGLE
    assert 'track "/stepped": 24 -> 7 keys (29.2%), worst 0 deg, reduced with step (its authored curve)' in \
        result.output


@pytest.mark.parametrize("method", ["slerp", "step", "cubicspline"])
def test_cubicspline_and_step_translations_are_kept_as_authored(tmp_path, method):
    source = source_file(tmp_path)
    out = tmp_path / "out.glb"
    result = cli("reduce", source, "-o", out, "--method", method, "--max-angle", MAX_ANGLE)
    assert result.exit_code == 0, result.output
    before, after = gltf_channels(source), gltf_channels(out)
    for key in [("cubic", "rotation"), ("held", "translation")]:
        assert after[key][0] == before[key][0]
        assert np.array_equal(after[key][1], before[key][1]) and np.array_equal(after[key][2], before[key][2])
    warnings = [line for line in result.output.splitlines() if line.startswith("quatanim: warning:")]
    assert warnings == ["quatanim: warning: 2 track(s) not reduced, their curve between keys is not one quatanim "
                        "measures a reduction against: /cubic kept as authored: CUBICSPLINE rotation; /held kept "
                        "as authored: STEP translation"]
    assert 'track "/cubic": 24 keys, kept as authored: CUBICSPLINE rotation' in result.output
    assert 'track "/held": 24 keys, kept as authored: STEP translation' in result.output


def test_the_report_document_says_kept_as_authored(tmp_path):
    import json

    source = source_file(tmp_path)
    report = tmp_path / "report.json"
    result = cli("reduce", source, "-o", tmp_path / "out.glb", "--report", report)
    assert result.exit_code == 0, result.output
    tracks = {t["name"]: t for t in json.loads(report.read_text())["tracks"]}
    assert tracks["/cubic"]["kept_as_authored"] == "as authored: CUBICSPLINE rotation"
    assert tracks["/cubic"]["keys_out"] == tracks["/cubic"]["keys_in"] == 24
    assert tracks["/stepped"]["method"] == "step" and "kept_as_authored" not in tracks["/stepped"]
    assert "method" not in tracks["/linear"] and tracks["/linear"]["keys_out"] == 2


def test_a_linear_track_beside_them_is_reduced_as_before(tmp_path):
    source = source_file(tmp_path)
    out = tmp_path / "out.glb"
    assert cli("reduce", source, "-o", out, "--max-angle", MAX_ANGLE).exit_code == 0
    before, after = gltf_channels(source)[("linear", "rotation")], gltf_channels(out)[("linear", "rotation")]
    assert after[0] == "LINEAR" and after[1].size == 2
    at = dense(before[1])
    want = gltf_evaluate("LINEAR", before[1], before[2], at, rotation=True)
    got = gltf_evaluate("LINEAR", after[1], after[2], at, rotation=True)
    assert np.degrees(rotation_angle_between(want, got)).max() <= MAX_ANGLE


@pytest.mark.parametrize("selection", [("--track", "/Cube.00[34]"), ("--animation", "Step Rotation")])
def test_interpolation_test_asset_reduces_to_curves_that_match_its_own(tmp_path, selection):
    source = shared_asset("gltf", "InterpolationTest.glb")
    out = tmp_path / "out.glb"
    result = cli("reduce", source, "-o", out, *selection)
    assert result.exit_code == 0, result.output
    before, after = gltf_channels(source), gltf_channels(out)
    for key in [("Cube.003", "rotation"), ("Cube.004", "rotation")]:
        if key[0] == "Cube.004" and selection[0] == "--animation":
            continue
        assert after[key][0] == before[key][0]
        assert np.array_equal(after[key][1], before[key][1]) and np.array_equal(after[key][2], before[key][2])


def test_step_rotations_to_usd_are_kept_with_every_key(tmp_path):
    pytest.importorskip("pxr")
    source = source_file(tmp_path)
    result = cli("reduce", source, "-o", tmp_path / "out.usda", "--track", "/stepped")
    assert result.exit_code == 0, result.output
    assert 'track "/stepped": 24 keys, kept with every key: step rotations, which usd output cannot hold' in \
        result.output


def test_a_json_step_track_is_reduced_as_step(tmp_path):
    import json

    keys = xyzw_to_wxyz(held_rotations(12, 3, 2).astype(np.float64))
    doc = {"version": 1, "tracks": [{"name": "a", "interpolation": "step", "times": list(range(12)),
                                     "rotations": keys.tolist()}]}
    source = tmp_path / "in.json"
    source.write_text(json.dumps(doc))
    out = tmp_path / "out.json"
    result = cli("reduce", source, "-o", out, "--max-angle", MAX_ANGLE)
    assert result.exit_code == 0, result.output
    track = json.loads(out.read_text())["tracks"][0]
    assert track["interpolation"] == "step" and track["times"] == [0, 3, 6, 9, 11]  # the last key is always kept
