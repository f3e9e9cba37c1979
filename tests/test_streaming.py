"""Streaming resample: ResampledAnimation block by block, the JSON writer, and the memory estimate."""

import json
import os
import resource
import subprocess
import sys

import numpy as np
import pytest

import quatanim
from quatanim import budget
from quatanim.io import jsonio
from quatanim.resampled import ResampledAnimation

from helpers import random_quats


def _animation(rng, n=40):
    times = np.cumsum(rng.uniform(0.2, 2.0, n))
    q = random_quats(rng, n)  # random signs: the kernels must make them continuous
    return quatanim.Animation([
        quatanim.Track("rot", times, q, rng.normal(size=(n, 3)), {"rig": "a"}),
        quatanim.Track("scl", times * 0.7 + 3, q[::-1], scales=rng.uniform(0.5, 2, (n, 3))),
        quatanim.Track("pos", times, translations=rng.normal(size=(n, 3))),
    ], 30, {"shot": "x"})


@pytest.mark.parametrize("method", ["slerp", "squad", "nlerp", "step"])
@pytest.mark.parametrize("extrapolate", ["hold", "cycle"])
@pytest.mark.parametrize("block, per_key", [(3, 0), (3, 4), (1000, 0), (65536, 4)])
def test_blocks_write_the_same_bytes_as_a_whole_resample(rng, method, extrapolate, block, per_key):
    anim = _animation(rng)
    grid = anim.grid(step=0.05, start=-20, end=110)
    whole = anim.resample(times=grid, method=method, extrapolate=extrapolate, translation="cubic")
    lazy = ResampledAnimation(anim, grid, method, extrapolate, "cubic", block=block, block_per_key=per_key)
    assert jsonio.dumps(lazy) == jsonio.dumps(whole)
    assert jsonio.dumps(lazy, rotation_format="euler:zyx") == jsonio.dumps(whole, rotation_format="euler:zyx")


def test_tracks_with_many_keys_get_larger_blocks(rng):
    anim = _animation(rng, n=40)
    lazy = ResampledAnimation(anim, anim.grid(step=0.01), block=3, block_per_key=4)
    sizes = [block.shape[0] for block in lazy.tracks[0].blocks("translations")]
    assert sizes[:-1] == [160] * (len(sizes) - 1) and 0 < sizes[-1] <= 160


def test_rotation_blocks_are_sign_continuous_across_boundaries(rng):
    anim = _animation(rng)
    lazy = ResampledAnimation(anim, anim.grid(step=0.01, start=-50, end=200), "squad", "cycle", block=97,
                             block_per_key=0)
    rotations = np.concatenate(list(lazy.tracks[0].blocks("rotations")))
    assert (np.einsum("ij,ij->i", rotations[1:], rotations[:-1]) >= 0).all()
    # and every block is what the kernels give there, up to sign (an independent per-sample check)
    whole = anim["rot"].sample(lazy.grid, "squad", "cycle")
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", rotations, whole.rotations)), 1, atol=1e-12)


def test_write_streams_to_a_file(rng, tmp_path):
    anim = _animation(rng)
    grid = anim.grid(step=0.01)
    jsonio.write(ResampledAnimation(anim, grid, block=333, block_per_key=0), str(tmp_path / "o.json"))
    assert (tmp_path / "o.json").read_bytes() == jsonio.dumps(anim.resample(times=grid))
    back = quatanim.load(tmp_path / "o.json")
    assert len(back["rot"]) == grid.shape[0] and back.metadata == {"shot": "x"}


def test_refusal_comes_before_any_output(rng):
    anim = _animation(rng)
    with pytest.raises(quatanim.InvalidDataError, match="extrapolation is 'error'") as info:
        ResampledAnimation(anim, anim.grid(step=0.5, start=-5, end=20), extrapolate="error", block=4)
    assert info.value.location.track == "rot"


def test_non_finite_samples_are_refused_not_written_as_null(rng, monkeypatch):
    # orjson would write NaN as null; whatever a kernel gives, the writer must refuse it.
    from quatanim import resampled

    evaluate = resampled.ResampledTrack._evaluate

    def broken(self, channel, low, high):
        values = evaluate(self, channel, low, high).copy()
        if channel == "translations" and low <= 25 < high:
            values[25 - low, 1] = np.nan
        return values

    monkeypatch.setattr(resampled.ResampledTrack, "_evaluate", broken)
    anim = _animation(rng)
    lazy = ResampledAnimation(anim, anim.grid(step=0.5), block=10, block_per_key=0)
    with pytest.raises(quatanim.InvalidDataError, match="non-finite value at sample 25") as info:
        jsonio.dumps(lazy)
    assert info.value.location.track == "rot" and info.value.location.field == "translations"


def test_the_caller_grid_is_not_modified(rng):
    anim = _animation(rng)
    grid = anim.grid(step=0.5)
    ResampledAnimation(anim, grid)
    assert grid.flags.writeable
    grid[0] = -1.0  # still the caller's own array


def test_materialize_equals_resample(rng):
    anim = _animation(rng)
    grid = anim.grid(step=0.3)
    lazy = ResampledAnimation(anim, grid, "squad").materialize()
    whole = anim.resample(times=grid, method="squad")
    for a, b in zip(lazy, whole, strict=True):
        np.testing.assert_array_equal(a.rotations if a.rotations is not None else a.translations,
                                      b.rotations if b.rotations is not None else b.translations)


# --- memory estimate ---------------------------------------------------------------------------

def test_estimate_counts_channels_and_streaming():
    track = quatanim.Track("a", [0, 1], [[1, 0, 0, 0]] * 2, [[0, 0, 0]] * 2)
    streamed = budget.estimate([track], 10_000_000, streaming=True)
    whole = budget.estimate([track], 10_000_000, streaming=False)
    assert streamed.memory < 400 << 20 < 1 << 30 < whole.memory  # issue 18: 10M samples in <= 400 MiB
    # 8 numbers a sample (time, 4 + 3 components): the floor is 4 bytes a number
    assert streamed.output_floor == 10_000_000 * 8 * 4
    assert budget.estimate([track], 10_000_000, streaming=True, to_memory=True).memory > 2 * streamed.output
    # a writer that holds more per number (USD's time samples) raises the estimate by exactly that
    heavy = budget.estimate([track], 10_000_000, streaming=False, writer_bytes=64)
    assert heavy.memory - whole.memory == (64 - budget.DEFAULT_WRITER_BYTES) * 10_000_000 * 7


def _limited(limit_bytes):
    def apply():
        resource.setrlimit(resource.RLIMIT_AS, (limit_bytes, limit_bytes))
    return apply


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS semantics")
def test_work_that_cannot_fit_is_refused_naming_file_count_and_estimate(tmp_path):
    src = tmp_path / "arm.json"
    src.write_text(json.dumps({"tracks": [{"name": "arm", "times": [0, 100], "rotations": [[1, 0, 0, 0], [0, 1, 0, 0]],
                                           "translations": [[0, 0, 0], [1, 1, 1]]}]}))
    out = tmp_path / "out.usda"
    proc = subprocess.run([sys.executable, "-m", "quatanim", "resample", str(src), "-o", str(out), "--step", "2e-6"],
                          capture_output=True, text=True, timeout=60, preexec_fn=_limited(2 << 30),
                          env={**os.environ})
    assert proc.returncode == 1, proc.stderr
    line = proc.stderr.strip()
    expected = f"quatanim: error: {src}: resampling to 50,000,001 samples per track would need about "
    assert line.startswith(expected), line
    assert "available" in line and "\n" not in line
    assert not out.exists()
