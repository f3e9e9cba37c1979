"""BVH output holds whole frames of one Frame Time: a clip ending between two frames is never cut silently.

The reference is the BVH text itself: ``Frames:``, ``Frame Time:`` and the MOTION lines.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from helpers import cli as run, shared_asset


def motion(path):
    """(frame count, frame time, frames as an (F, C) array) from the BVH text."""
    lines = path.read_text().splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith("Frames:"))
    count = int(lines[at].split()[1])
    frame_time = float(lines[at + 1].split(":")[1])
    frames = np.array([[float(v) for v in line.split()] for line in lines[at + 2:] if line.strip()])
    assert frames.shape[0] == count
    return count, frame_time, frames


@pytest.fixture
def clip():
    return shared_asset("bvh", "cmu_002_01.bvh")


@pytest.mark.parametrize("fps", [7, 50])  # coarse and dense: neither divides the clip's length
def test_an_end_between_frames_is_warned_about_with_the_end_to_give(clip, tmp_path, fps):
    count, frame_time, frames = motion(clip)
    rate = round(1 / frame_time)  # 0.016667 is read as 60 frames per second
    length = (count - 1) / rate  # seconds
    out = tmp_path / "out.bvh"
    result = run("resample", clip, "-o", out, "--fps", fps)
    assert result.exit_code == 0, result.output
    whole = math.floor(length * fps + 1e-9)
    assert motion(out)[0] == whole + 1  # frames 0 .. whole
    next_frame = (whole + 1) * rate / fps  # time codes (frames of the input)
    warning = (f"quatanim: warning: {clip}: the clip ends at time code {count - 1}, "
               f"{length - whole / fps:.6g} s after its last whole frame; a fixed frame time holds whole frames "
               f"only, so the end pose is not written: give --end {next_frame:.12g} for one more frame (the end "
               "pose, held), or a --step or --fps that divides the clip's length\n")
    assert result.stderr == warning
    # The remedy it names: one more frame, holding the input's last pose.
    again = run("resample", clip, "-o", out, "--fps", fps, "--end", f"{next_frame:.12g}")
    assert again.exit_code == 0 and again.stderr == ""
    written = motion(out)
    assert written[0] == whole + 2
    np.testing.assert_allclose(written[2][-1], frames[-1], rtol=0, atol=1e-9)


def test_a_rate_that_divides_the_length_ends_on_the_last_pose_without_a_warning(clip, tmp_path):
    count, _, frames = motion(clip)
    out = tmp_path / "out.bvh"
    result = run("resample", clip, "-o", out, "--fps", 30)  # 170 frames at 60 fps: 85 at 30
    assert result.exit_code == 0 and result.stderr == ""
    written = motion(out)
    assert written[0] == (count - 1) // 2 + 1
    np.testing.assert_allclose(written[2][-1], frames[-1], rtol=0, atol=1e-9)


def test_no_keep_end_asks_for_whole_frames_and_gets_no_warning(clip, tmp_path):
    result = run("resample", clip, "-o", tmp_path / "out.bvh", "--fps", 7, "--no-keep-end")
    assert result.exit_code == 0 and result.stderr == ""
    refused = run("resample", clip, "-o", tmp_path / "keep.bvh", "--fps", 7, "--keep-end")
    assert refused.exit_code == 1 and "the last sample is off the frame grid" in refused.stderr
    assert not (tmp_path / "keep.bvh").exists()
