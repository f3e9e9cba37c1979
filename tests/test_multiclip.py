"""Files with several clips (glTF): resample, reduce and inspect all process every clip, or the selected ones.

Into a multi-clip output (glTF) every clip is written; into a single-clip format each command refuses
with the same one line, listing the clips and naming --animation. Checked against pygltflib's reading
of the files (:func:`helpers.gltf_channels`).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from helpers import cli as run, gltf_channels, gltf_evaluate, reduce_with_report, rotation_angle_between, shared_asset

FLOAT32_SLACK = 4e-7


def clip_names(path):
    from pygltflib import GLTF2

    return [a.name for a in GLTF2().load(str(path)).animations]


def node_channels(path, clip):
    return {k: v for k, v in gltf_channels(path, clip).items() if isinstance(k[0], int)}


@pytest.fixture
def multi():
    return shared_asset("gltf", "InterpolationTest.glb")


def test_reduce_into_gltf_reduces_and_writes_every_clip(multi, tmp_path):
    out = tmp_path / "keys.glb"
    max_angle, max_distance, max_scale = 0.5, 1e-3, 1e-3
    result, document = reduce_with_report(multi, out, max_angle, max_distance, max_scale)
    names = clip_names(multi)
    assert clip_names(out) == names
    tracks = document["tracks"]
    assert [t["clip"] for t in tracks] == names  # one track per clip in this asset
    warning, *lines = result.stderr.splitlines()  # the STEP and CUBICSPLINE tracks kept as authored, in one line
    assert warning.startswith("quatanim: warning: 5 track(s) not reduced")
    assert [line.split(",")[0] for line in lines[:-1]] == [f"clip {name!r}" for name in names]
    for number, entry in enumerate(tracks):
        ((node, path), (kind, times, values)), = node_channels(multi, number).items()
        written = node_channels(out, number)[(node, path)]
        assert written[1].size == entry["keys_out"] and times.size == entry["keys_in"]
        # The bound holds at the source's key times, for the curve the output holds (a CUBICSPLINE source
        # is measured at its keys, its values the middle of each triple).
        reference = values.reshape(times.size, 3, values.shape[1])[:, 1] if kind == "CUBICSPLINE" else values
        if written[0] == "CUBICSPLINE":  # every key kept: the authored sampler stays, exact at its keys
            np.testing.assert_array_equal(written[1], times)
            np.testing.assert_array_equal(written[2], values)
            continue
        got = gltf_evaluate(written[0], written[1], written[2], times, path == "rotation")
        if path == "rotation":
            reference = reference / np.linalg.norm(reference, axis=1, keepdims=True)
            assert rotation_angle_between(got, reference[:, [3, 0, 1, 2]]).max() <= math.radians(max_angle) + 4e-7
        else:
            bound = max_distance if path == "translation" else max_scale
            error = np.linalg.norm(got - reference, axis=1) if path == "translation" else np.abs(got - reference)
            assert error.max() <= bound


def test_reduce_of_selected_clips_leaves_the_others_as_authored(multi, tmp_path):
    out = tmp_path / "keys.glb"
    result = run("reduce", multi, "-o", out, "--animation", "Linear Rotation", "--max-angle", 1, "--quiet")
    assert result.exit_code == 0, result.output
    assert result.stderr == ""
    names = clip_names(multi)
    for number, name in enumerate(names):
        before, after = node_channels(multi, number), node_channels(out, number)
        assert before.keys() == after.keys()
        for key, (kind, times, values) in before.items():
            if name == "Linear Rotation":
                assert after[key][1].size < times.size
            else:
                assert after[key][0] == kind
                np.testing.assert_array_equal(after[key][1], times)
                np.testing.assert_array_equal(after[key][2], values)


@pytest.mark.parametrize("command", ["resample", "reduce"])
def test_a_single_clip_output_needs_a_clip_and_says_which_flag(multi, tmp_path, command):
    out = tmp_path / "out.json"
    result = run(command, multi, "-o", out)
    assert result.exit_code == 1
    listed = ", ".join(f"{i} {name!r}" for i, name in enumerate(clip_names(multi)))
    assert result.stderr == (f"quatanim: error: {multi}: the file has 9 animations; choose one with --animation "
                             f"(animations: {listed})\n")
    assert not out.exists()
    assert run(command, multi, "-o", out, "--animation", "Step Rotation").exit_code == 0


def test_inspect_reports_every_clip(multi):
    result = run("inspect", multi, "--json")
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    names = clip_names(multi)
    assert data["file"] == str(multi)
    assert [clip["clip"] for clip in data["clips"]] == names
    for number, clip in enumerate(data["clips"]):
        ((_, path), (_, times, _)), = node_channels(multi, number).items()
        (track,) = clip["tracks"]
        assert track["keys"] == times.size
        assert track["channels"] == [{"rotation": "rotations", "translation": "translations",
                                      "scale": "scales"}[path]]
    text = run("inspect", multi).stdout
    heads = [line for line in text.splitlines() if line.startswith(str(multi))]
    assert heads == [f"{multi}, clip {name!r}: 1 track(s), 1 time codes per second" for name in names]


def test_inspect_of_selected_clips_and_tracks(multi):
    result = run("inspect", multi, "--json", "--animation", "Step Rotation")
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["clip"] == "Step Rotation" and len(data["tracks"]) == 1
    two = json.loads(run("inspect", multi, "--json", "--animation", "3", "--animation", "Linear Rotation").stdout)
    assert [clip["clip"] for clip in two["clips"]] == ["Step Rotation", "Linear Rotation"]
    missing = run("inspect", multi, "--track", "/nothing")
    assert missing.exit_code == 1
    assert missing.stderr == f"quatanim: error: {multi}: no track matches '/nothing'\n"
    unknown = run("inspect", multi, "--animation", "Walk")
    assert unknown.exit_code == 1
    assert unknown.stderr.startswith(f"quatanim: error: {multi}: no animation 'Walk' in the file (animations: 0 ")


@pytest.mark.parametrize("command", ["reduce", "inspect"])
def test_a_gltf_without_animations_is_refused_in_one_line(tmp_path, command):
    import json as json_module

    tree = json_module.loads(shared_asset("gltf", "BoxAnimated.gltf").read_text())
    tree.pop("animations")
    source = tmp_path / "static.gltf"
    source.write_text(json_module.dumps(tree))
    out = tmp_path / "out.gltf"
    result = run(command, source, *(["-o", out] if command == "reduce" else []))
    assert result.exit_code == 1
    assert result.stderr == f"quatanim: error: {source}: the file has no animations\n"
    assert not out.exists()
