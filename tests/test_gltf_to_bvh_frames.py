"""glTF's float32 seconds must not cost a fixed-rate output (BVH) its last frame.

A clip baked at 30 fps and stored in glTF ends at float32(68/30), 1.6e-8 s before frame 68. The reference
is the source BVH: its frame count and, read with quatanim's BVH reader, its last pose.
"""

from __future__ import annotations

import warnings

import pytest

import quatanim

from helpers import cli as run, rotation_angle_between, shared_asset


@pytest.mark.parametrize("name", ["bvhtoolbox_test_freebvh.bvh", "cmu_002_01.bvh"])
def test_bvh_through_gltf_back_to_bvh_keeps_every_frame(tmp_path, name):
    source = shared_asset("bvh", name)
    glb, back = tmp_path / "clip.glb", tmp_path / "back.bvh"
    assert run("resample", source, "-o", glb, "--fps", 30).exit_code == 0
    result = run("resample", glb, "-o", back)
    assert result.exit_code == 0, result.output
    assert "warning" not in result.output  # nothing is left out, so nothing is warned about
    baked = quatanim.load(str(tmp_path / "clip.glb"))
    frames = back.read_text().split("Frames:")[1].split()[0]
    expected = round(max(float(t.times[-1]) for t in baked.tracks) * 30) + 1
    assert int(frames) == expected
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        first, last = quatanim.load(str(glb)), quatanim.load(str(back))
    ends = {t.name: t for t in first.tracks}
    for track in last.tracks:
        if track.rotations is None or track.name not in ends or ends[track.name].rotations is None:
            continue
        # The added frame holds the end pose (float32 rounding aside).
        assert rotation_angle_between(track.rotations[-1], ends[track.name].rotations[-1]) < 1e-5


def test_a_real_gap_before_the_end_is_still_warned_about(tmp_path):
    # 7 fps does not divide the clip: the end lies well after the last whole frame, not within float32 of it.
    source = shared_asset("bvh", "cmu_002_01.bvh")
    glb, back = tmp_path / "clip.glb", tmp_path / "back.bvh"
    assert run("resample", source, "-o", glb).exit_code == 0
    result = run("resample", glb, "-o", back, "--fps", 7)
    assert result.exit_code == 0
    assert "the end pose is not written" in result.output


def test_extrapolate_error_adds_no_frame_past_the_keys(tmp_path):
    # Under 'error' no sample may lie past the keys, not even by float32's rounding: the frame stays out, warned.
    source = shared_asset("bvh", "bvhtoolbox_test_freebvh.bvh")
    glb, back = tmp_path / "clip.glb", tmp_path / "back.bvh"
    assert run("resample", source, "-o", glb, "--fps", 30).exit_code == 0
    result = run("resample", glb, "-o", back, "--extrapolate", "error")
    assert result.exit_code == 0, result.output
    kept = int(back.read_text().split("Frames:")[1].split()[0])
    assert kept == int(source.read_text().split("Frames:")[1].split()[0]) - 1
    assert "the end pose is not written" in result.output
