"""``--extrapolate cycle`` on a glTF clip repeats the whole clip, on one clock.

BoxAnimated's rotation is keyed from 1.25 s to 2.5 s and its translation from 0 s to 3.708 s; inside the clip
the rotation holds its end keys (the specification's clamping), so cycling must repeat that whole 3.708 s
period, not spin the rotation on its own 1.25 s one. The reference is pygltflib + scipy evaluating the source
file's samplers (tests/helpers.py) at the times folded into the clip's range.
"""

from __future__ import annotations

import numpy as np
import pytest

from helpers import cli as run, gltf_channels, gltf_evaluate, rotation_angle_between, shared_asset


@pytest.mark.parametrize("fps", [3, 24])  # coarse and dense
def test_a_cycled_gltf_clip_repeats_the_whole_clip(tmp_path, fps):
    source = shared_asset("gltf", "BoxAnimated.gltf")
    out = tmp_path / "cycled.gltf"
    result = run("resample", source, "-o", out, "--end", 12, "--fps", fps, "--extrapolate", "cycle")
    assert result.exit_code == 0, result.output
    authored, written = gltf_channels(source), gltf_channels(out)
    first = min(times[0] for _, times, _ in authored.values())
    last = max(times[-1] for _, times, _ in authored.values())
    checked = 0
    for key, (kind, times, values) in authored.items():
        if key not in written or not isinstance(key[0], int):
            continue
        _, at, got = written[key]
        folded = np.where((at < first) | (at > last), first + np.mod(at - first, last - first), at)
        expected = gltf_evaluate(kind, times, values, folded, key[1] == "rotation")
        if key[1] == "rotation":
            got = got[:, [3, 0, 1, 2]] / np.linalg.norm(got, axis=1, keepdims=True)
            assert rotation_angle_between(got, expected).max() < 1e-6, key
            # the continuity of every output stream: consecutive samples on one hemisphere
            assert (np.sum(got[1:] * got[:-1], axis=1) >= 0).all()
        else:
            np.testing.assert_allclose(got, expected, atol=1e-5)
        checked += 1
    assert checked == 2  # the rotation and the translation


def test_inside_the_clip_cycle_and_hold_write_the_same_samples(tmp_path):
    source = shared_asset("gltf", "BoxAnimated.gltf")
    outs = {}
    for mode in ("cycle", "hold"):
        outs[mode] = tmp_path / f"{mode}.gltf"
        assert run("resample", source, "-o", outs[mode], "--fps", 24, "--extrapolate", mode).exit_code == 0
    cycled, held = gltf_channels(outs["cycle"]), gltf_channels(outs["hold"])
    assert cycled.keys() == held.keys()
    for key in cycled:
        np.testing.assert_array_equal(cycled[key][1], held[key][1])
        np.testing.assert_array_equal(cycled[key][2], held[key][2])


def test_the_library_cycles_a_gltf_clip_as_the_command_does(tmp_path):
    import quatanim

    source = shared_asset("gltf", "BoxAnimated.gltf")
    out = tmp_path / "cycled.gltf"
    assert run("resample", source, "-o", out, "--end", 12, "--fps", 24, "--extrapolate", "cycle").exit_code == 0
    clip = quatanim.load(str(source))
    grid = clip.grid(fps=24, end=12)
    cycled = clip.resample(times=grid, extrapolate="cycle")
    written = quatanim.load(str(out))
    for mine, theirs in zip(cycled.tracks, written.tracks, strict=True):
        for field in ("rotations", "translations"):
            a, b = getattr(mine, field), getattr(theirs, field)
            if a is not None:
                np.testing.assert_allclose(a, b, atol=1e-6)  # b went through float32
