"""A glTF clip whose float32 end lies just *after* a whole frame ends on that frame: no end pose is left out.

float32(3088 / 24) = 128.666671753 s, 5.1e-6 s after frame 3088 at 24 fps and below what float32 can tell
apart there (its spacing at 128 s is 1.5e-5 s). A BVH at 24 fps then holds every frame up to the end, and
must not warn that the end pose is left out.
"""

from __future__ import annotations

import json
import warnings

import numpy as np

import quatanim

from helpers import cli as run, rotation_angle_between, shared_asset


def clip(path, last_frame):
    half = np.sqrt(0.5)
    path.write_text(json.dumps({"time_codes_per_second": 24, "tracks": [
        {"name": "hips", "times": [0, last_frame / 2, last_frame],
         "rotations": [[1, 0, 0, 0], [half, half, 0, 0], [0, 1, 0, 0]], "translations": [[0, 0, 0]] * 3}]}))
    return path


def test_float32_end_just_after_a_whole_frame_keeps_the_end_and_does_not_warn(tmp_path):
    assert float(np.float32(3088 / 24)) > 3088 / 24  # the premise: float32 rounds this end up, past the frame
    glb, back = tmp_path / "clip.glb", tmp_path / "back.bvh"
    assert run("resample", clip(tmp_path / "c.json", 3088), "-o", glb).exit_code == 0
    result = run("resample", glb, "-o", back, "--fps", 24)
    assert result.exit_code == 0, result.output
    assert "warning" not in result.output
    assert int(back.read_text().split("Frames:")[1].split()[0]) == 3089
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        source, written = quatanim.load(str(glb)), quatanim.load(str(back))
    hips = next(t for t in written.tracks if t.rotations is not None)
    assert rotation_angle_between(hips.rotations[-1], source.tracks[0].rotations[-1]) < 1e-5


def test_an_end_a_whole_float32_step_after_the_frame_is_still_warned_about(tmp_path):
    # Two float32 steps past the frame are a real gap the file can tell apart: the end pose is left out, warned.
    glb, back = tmp_path / "clip.glb", tmp_path / "back.bvh"
    assert run("resample", clip(tmp_path / "c.json", 3088.001), "-o", glb).exit_code == 0
    result = run("resample", glb, "-o", back, "--fps", 24)
    assert result.exit_code == 0, result.output
    assert "the end pose is not written" in result.output


def test_bvhtools_test3_through_glb_back_to_bvh_at_24_fps_is_silent(tmp_path):
    source = shared_asset("bvh", "bvhtools_test3.bvh")
    glb, back = tmp_path / "clip.glb", tmp_path / "back.bvh"
    assert run("resample", source, "-o", glb).exit_code == 0
    result = run("resample", glb, "-o", back, "--fps", 24)
    assert result.exit_code == 0, result.output
    assert "warning" not in result.output
    frames = int(source.read_text().split("Frames:")[1].split()[0])
    assert int(back.read_text().split("Frames:")[1].split()[0]) == frames


