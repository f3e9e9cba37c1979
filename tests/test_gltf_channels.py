"""glTF samplers are per channel: each channel is written with the interpolation its curve has.

Every test reads the written file with an independent reader (pygltflib for the bytes, scipy's
``Slerp`` and numpy for the curve, :func:`helpers.gltf_channels` / :func:`helpers.gltf_evaluate`)
and compares with the input: the input's own keys (JSON), or the source asset read the same way.
"""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from quatanim import io as qio
from quatanim.io import gltf
from quatanim.model import Animation, Track

from helpers import cli as run, gltf_channels, gltf_evaluate, rotation_angle_between, shared_asset

FLOAT32_SLACK = 4e-7  # radians: a few float32 ulps of a unit quaternion (scipy's slerp stays in float64)


def moving_track(name, n, spacing, seed):
    """Keys `spacing` (low, high) time codes apart (coarse or dense): rotations held, then turning in jumps,
    with a little noise; translations moving piecewise linearly, with a little noise."""
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(*spacing, size=n))
    times -= times[0]
    jumps = np.where(rng.uniform(size=(n, 1)) < 0.2, rng.normal(size=(n, 3)) * 0.2, 0.0)
    rotvec = np.cumsum(jumps, axis=0) + rng.normal(size=(n, 3)) * 1e-4
    bends = np.where(rng.uniform(size=(n, 1)) < 0.1, rng.normal(size=(n, 3)) * 0.05, 0.0)
    translations = np.cumsum(np.cumsum(bends, axis=0), axis=0) + rng.normal(size=(n, 3)) * 1e-4
    return Track(name, times, Rotation.from_rotvec(rotvec).as_quat()[:, [3, 0, 1, 2]], translations)


GRIDS = {"coarse": (40, (4.0, 12.0)), "dense": (2000, (1.0, 1.0))}


def curve_errors(path, node, times, track):
    """Worst angle and distance of the file's `node` curves against `track`'s keys, at `times` seconds."""
    channels = gltf_channels(path)
    worst = {}
    for gltf_path, attribute, measure in (
            ("rotation", "rotations", rotation_angle_between),
            ("translation", "translations", lambda a, b: np.linalg.norm(a - b, axis=1))):
        interpolation, key_times, values = channels[(node, gltf_path)]
        got = gltf_evaluate(interpolation, key_times, values, times, gltf_path == "rotation")
        worst[attribute] = float(measure(got, np.asarray(getattr(track, attribute))).max())
    return worst


# --- reduce --method step: STEP rotations, LINEAR translations -------------------------------------


@pytest.mark.parametrize("grid", sorted(GRIDS))
@pytest.mark.parametrize("suffix", [".gltf", ".glb"])
def test_step_reduction_with_translations_writes_step_rotations_and_linear_translations(tmp_path, grid, suffix):
    n, spacing = GRIDS[grid]
    tracks = [moving_track(f"j{k}", n, spacing, seed=k) for k in range(2)]
    source = tmp_path / "in.json"
    qio.save(Animation(tracks, 30.0), str(source))
    out = tmp_path / f"keys{suffix}"
    report = tmp_path / "report.json"
    max_angle, max_distance = 1.0, 0.02
    result = run("reduce", source, "-o", out, "--method", "step", "--max-angle", max_angle,
                 "--max-distance", max_distance, "--report", report)
    assert result.exit_code == 0, result.output
    channels = gltf_channels(out)
    reported = {t["name"]: t["keys_out"] for t in json.loads(report.read_text())["tracks"]}
    for track in tracks:
        assert channels[(track.name, "rotation")][0] == "STEP"
        assert channels[(track.name, "translation")][0] == "LINEAR"
        # One time accessor per track: the report's count is what the file holds.
        assert channels[(track.name, "rotation")][1].size == reported[track.name]
        np.testing.assert_array_equal(channels[(track.name, "rotation")][1], channels[(track.name, "translation")][1])
        worst = curve_errors(out, track.name, np.asarray(track.times) / 30.0, track)
        assert worst["rotations"] <= math.radians(max_angle) + FLOAT32_SLACK
        assert worst["translations"] <= max_distance
        assert reported[track.name] < 0.8 * len(track)  # a reduction, not every key


def test_step_reduction_of_a_rigged_asset_holds_the_bound_against_the_source_file(tmp_path):
    source = shared_asset("gltf", "RiggedFigure.glb")
    out = tmp_path / "keys.glb"
    max_angle, max_distance = 0.5, 1e-3
    result = run("reduce", source, "-o", out, "--method", "step", "--max-angle", max_angle,
                 "--max-distance", max_distance, "--quiet")
    assert result.exit_code == 0, result.output
    before, after = gltf_channels(source), gltf_channels(out)
    kinds = set()
    for key, (interpolation, times, values) in before.items():
        if not isinstance(key[0], int) or key[1] not in ("rotation", "translation"):
            continue  # each channel once, by node index
        assert interpolation == "LINEAR"
        written, stored_times, stored_values = after[key]
        kinds.add((key[1], written))
        got = gltf_evaluate(written, stored_times, stored_values, times, key[1] == "rotation")
        if key[1] == "rotation":
            reference = gltf_evaluate("LINEAR", times, values, times, True)  # normalized as a runtime reads it
            assert rotation_angle_between(got, reference).max() <= math.radians(max_angle) + FLOAT32_SLACK
        else:
            assert np.linalg.norm(got - values, axis=1).max() <= max_distance
    assert kinds == {("rotation", "STEP"), ("translation", "LINEAR")}


# --- resample: a STEP source stays STEP -------------------------------------------------------------


def _clip_index(path, name):
    return next(i for i, a in enumerate(json.loads(gltf_tree(path))["animations"]) if a.get("name") == name)


def gltf_tree(path):
    from pygltflib import GLTF2

    return GLTF2().load(str(path)).to_json()


@pytest.mark.parametrize("fps", [30, 7])  # dense and coarse against InterpolationTest's 1 s keys
@pytest.mark.parametrize("method", [None, "slerp"])
def test_resampled_step_channels_stay_step(tmp_path, fps, method):
    source = shared_asset("gltf", "InterpolationTest.glb")
    out = tmp_path / "out.glb"
    extra = ["--method", method] if method else []
    result = run("resample", source, "-o", out, "--fps", fps, *extra)
    assert result.exit_code == 0, result.output
    node_paths = {"Step Rotation": "rotation", "Step Translation": "translation", "Step Scale": "scale",
                  "Linear Rotation": "rotation", "Linear Translation": "translation"}
    held = 0
    for name, path in node_paths.items():
        clip = _clip_index(source, name)
        (authored,) = [v for k, v in gltf_channels(source, clip).items() if isinstance(k[0], int)]
        (written,) = [v for k, v in gltf_channels(out, clip).items() if isinstance(k[0], int)]
        kind = authored[0]
        assert written[0] == kind, name
        grid = written[1]
        # STEP: halfway between the written keys the value is the source's at the grid time before (held);
        # LINEAR: the source's at the grid times.
        at = (grid[:-1] + grid[1:]) / 2 if kind == "STEP" else grid
        rotation = path == "rotation"
        got = gltf_evaluate(written[0], grid, written[2], at, rotation)
        expected = gltf_evaluate(kind, authored[1], authored[2], grid[:-1] if kind == "STEP" else grid, rotation)
        measure = rotation_angle_between(got, expected) if rotation else np.abs(got - expected).max(axis=1)
        assert measure.max() <= 1e-6, name
        if kind == "STEP":
            held += int((np.abs(np.diff(written[2], axis=0)) > 1e-3).any(axis=1).sum())
    assert held > 0  # the stepped values do change, so a LINEAR sampler would differ at the midpoints


def test_a_step_rotation_track_has_step_as_its_own_method(tmp_path):
    source = shared_asset("gltf", "InterpolationTest.glb")
    clip = gltf.read(str(source), ["Step Rotation"])
    assert clip.tracks[0].source["interpolation"] == "step"
    assert "interpolation" not in gltf.read(str(source), ["Linear Rotation"]).tracks[0].source
    out = tmp_path / "out.json"
    result = run("resample", source, "-o", out, "--animation", "Step Rotation", "--fps", 10)
    assert result.exit_code == 0, result.output
    (track,) = json.loads(out.read_text())["tracks"]
    assert track["interpolation"] == "step"  # resampling the JSON again keeps stepping
    again = qio.load(str(out)).resample(fps=40)
    assert again.tracks[0].source["interpolation"] == "step"
    seconds = np.asarray(again.tracks[0].times) / again.time_codes_per_second
    _, times, values = next(v for k, v in gltf_channels(source, _clip_index(source, "Step Rotation")).items()
                            if isinstance(k[0], int))
    reference = gltf_evaluate("STEP", times, values, np.floor(seconds * 10 + 1e-9) / 10, True)
    assert rotation_angle_between(again.tracks[0].rotations, reference).max() <= FLOAT32_SLACK


def test_cubicspline_sources_are_baked_to_linear_samples_of_the_spec_curve(tmp_path):
    source = shared_asset("gltf", "InterpolationTest.glb")
    out = tmp_path / "out.glb"
    result = run("resample", source, "-o", out, "--fps", 24, "--animation", "CubicSpline Translation")
    assert result.exit_code == 0, result.output
    assert result.stderr == ("quatanim: warning: 1 CUBICSPLINE channel(s) are baked (/Cube.008 translation): the "
                             "spec's cubic at each grid time, interpolated linearly in between (quatanim has no "
                             "method that keeps glTF's authored tangents; resample only the other tracks to keep "
                             "these as authored)\n")
    clip = _clip_index(source, "CubicSpline Translation")
    assert _clip_index(out, "CubicSpline Translation") == clip  # every clip is written back, this one resampled
    (authored,) = [v for k, v in gltf_channels(source, clip).items() if isinstance(k[0], int)]
    (written,) = [v for k, v in gltf_channels(out, clip).items() if isinstance(k[0], int)]
    assert authored[0] == "CUBICSPLINE" and written[0] == "LINEAR"
    # The spec's Hermite (Appendix C), written out here from the triples (in-tangent, value, out-tangent).
    times, triples = authored[1], authored[2].reshape(-1, 3, 3)
    at = written[1]
    k = np.clip(np.searchsorted(times, at, side="right") - 1, 0, times.size - 2)
    td = times[k + 1] - times[k]
    s = np.clip((at - times[k]) / td, 0, 1)[:, None]
    p = ((2 * s**3 - 3 * s**2 + 1) * triples[k, 1] + td[:, None] * (s**3 - 2 * s**2 + s) * triples[k, 2]
         + (-2 * s**3 + 3 * s**2) * triples[k + 1, 1] + td[:, None] * (s**3 - s**2) * triples[k + 1, 0])
    np.testing.assert_allclose(written[2], p, rtol=0, atol=1e-5)


def test_a_reduced_copy_of_a_step_source_is_not_written_step(tmp_path):
    """Reduction measures translations as linear, so the STEP record of the source no longer applies."""
    source = shared_asset("gltf", "InterpolationTest.glb")
    resampled = gltf.resample(gltf.read(str(source), ["Step Translation"]), fps=30)
    assert gltf.channel_interpolations(resampled.tracks[0]) == {"translation": "STEP"}
    shorter = resampled.replace_tracks([Track(t.name, t.times[::2], translations=t.translations[::2],
                                              source=t.source) for t in resampled.tracks])
    assert gltf.channel_interpolations(shorter.tracks[0]) == {"translation": "LINEAR"}
    assert gltf.channel_interpolations(shorter.tracks[0], {"rotation": "STEP"}) == {"translation": "LINEAR"}
    assert gltf.channel_interpolations(shorter.tracks[0], "STEP") == {"translation": "STEP"}


def test_a_bad_per_channel_interpolation_is_refused(tmp_path):
    track = Track("t", [0.0, 1.0], translations=np.zeros((2, 3)))
    with pytest.raises(qio.InvalidDataError, match="a mapping from 'rotation', 'translation', 'scale'"):
        gltf.write(Animation([track]), str(tmp_path / "a.gltf"), interpolation={"weights": "STEP"})
    with pytest.raises(qio.InvalidDataError, match="`interpolation`"):
        gltf.write(Animation([track]), str(tmp_path / "a.gltf"), interpolation={"rotation": "CUBIC"})
    assert not (tmp_path / "a.gltf").exists()


def test_the_python_api_warns_about_baked_cubicsplines_too():
    source = shared_asset("gltf", "InterpolationTest.glb")
    with pytest.warns(gltf.CubicSplineBakedWarning, match=r"^3 CUBICSPLINE channel\(s\) are baked \(/Cube.002 scale, "):
        gltf.resample_clips(gltf.read_clips(str(source)), fps=10)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gltf.resample(gltf.read(str(source), ["Step Rotation"]), fps=10)  # nothing baked: no warning
