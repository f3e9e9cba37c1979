"""The --end that the BVH end-pose warning suggests: from the real grid's step, and it adds the end pose.

The reference is the BVH text itself (frame count and MOTION lines), as in test_bvh_end_pose.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from helpers import cli as run, shared_asset
from test_bvh_end_pose import motion

SUGGESTED = re.compile(r"give --end (\S+) for one more frame")


@pytest.mark.parametrize("grid, clip_end, frames", [
    (("--fps", "7"), 170, 20),  # 60 fps input (170 time codes, 2.83 s): frames 0 .. 19 of 1/7 s
    (("--step", "7"), 170, 25),  # time codes: 0, 7, .. 168
    (("--step", "0.7"), 170, 243),  # a step that is not a whole number of time codes
    (("--start", "0.5"), 170, 170),  # neither: the input's 60 fps, from 0.5 to 169.5
    (("--start", "0.5", "--end", "0.75"), 0.75, 1),  # one frame: the step is the grid's rule, not its spacing
])
def test_the_suggested_end_adds_the_end_pose(tmp_path, grid, clip_end, frames):
    clip = shared_asset("bvh", "cmu_002_01.bvh")
    source = motion(clip)
    out = tmp_path / "out.bvh"
    result = run("resample", clip, "-o", out, *grid)
    assert result.exit_code == 0, result.output
    assert f"the clip ends at time code {clip_end:.12g}," in result.stderr
    assert motion(out)[0] == frames
    end = SUGGESTED.search(result.stderr).group(1)
    again = run("resample", clip, "-o", out, *[v for v in grid if v != "--end"][:2], "--end", end)
    assert again.exit_code == 0, again.output
    assert "end pose" not in again.stderr  # no warning any more: the end is on the grid
    written = motion(out)
    assert written[0] == frames + 1
    if clip_end == 170:  # past the input's last key: its last pose, held
        np.testing.assert_allclose(written[2][-1], source[2][-1], rtol=0, atol=1e-9)


def test_the_warning_does_not_build_a_second_full_grid(tmp_path, monkeypatch):
    # A second full grid doubled the memory of the largest allowed grid, without the budget check, and one
    # sample more than the limit failed a run whose real grid was within it.
    from quatanim import timegrid

    sizes = []
    real = timegrid.make_grid

    def recording(*args, **kwargs):
        grid = real(*args, **kwargs)
        sizes.append(grid.size)
        return grid

    monkeypatch.setattr(timegrid, "make_grid", recording)
    result = run("resample", shared_asset("bvh", "cmu_002_01.bvh"), "-o", tmp_path / "out.bvh", "--step", "0.7")
    assert result.exit_code == 0 and "give --end" in result.stderr
    assert sizes[0] == 243 and all(size <= 3 for size in sizes[1:]), sizes
