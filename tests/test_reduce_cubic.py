"""quatanim reduce --method cubicspline: glTF CUBICSPLINE keys, checked on the written file by the spec's formula."""

from __future__ import annotations

import base64
import json
import math
import struct
import tempfile
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from quatanim import io as qio
from quatanim import hermitesearch, keysearch
from quatanim.cli import main
from quatanim.errors import OutputError
from quatanim.io import gltf
from quatanim.model import Animation, Track
from quatanim.reduction import reduce_animation

from helpers import rotation_angle_between, shared_asset, xyzw_to_wxyz
from gltf_node import issue_codes, three_sample, validate

FPS = 60.0


def wander(rng, n, speed=0.05, noise=0.002, translations=True, scales=False, name="t"):
    """A random track keyed every frame: angular velocity and position drifting like mocap."""
    times = np.arange(n, dtype=np.float64)
    omega = rng.normal(size=3) * speed + np.cumsum(rng.normal(size=(n, 3)) * noise, axis=0)
    keys = Rotation.from_rotvec(np.cumsum(omega, axis=0)).as_quat()[:, [3, 0, 1, 2]]
    keys *= rng.choice([-1.0, 1.0], size=(n, 1))  # the search must not depend on the input's signs
    trans = np.cumsum(np.cumsum(rng.normal(size=(n, 3)) * 0.002, axis=0), axis=0) if translations else None
    scl = 1 + np.cumsum(rng.normal(size=(n, 3)) * 0.001, axis=0) if scales else None
    return Track(name, times, keys, trans, scales=scl)


def smooth(rng, sparse=9, every=20, name="s"):
    """Sparse random keys baked every frame by quatanim's C2 spline: a smooth curve with `sparse` keys."""
    key_times = np.arange(sparse, dtype=np.float64) * every
    keys = rng.normal(size=(sparse, 4)) * 0.4 + [1, 0, 0, 0]
    sparse_track = Track(name, key_times, keys / np.linalg.norm(keys, axis=1, keepdims=True),
                         rng.normal(size=(sparse, 3)))
    return sparse_track.sample(np.arange(key_times[-1] + 1), "spline", translation="cubic")


# --- an independent reading and evaluation of the file ------------------------------------------------


def file_channels(path):
    """{(node name, path): (interpolation, times (N,), outputs (M, k))}, read with json and numpy only."""
    raw = path.read_bytes()
    if raw[:4] == b"glTF":
        json_length = struct.unpack_from("<I", raw, 12)[0]
        tree = json.loads(raw[20:20 + json_length])
        blob = raw[20 + json_length + 8:]
    else:
        tree = json.loads(raw)
        blob = base64.b64decode(tree["buffers"][0]["uri"].split(",", 1)[1])

    def accessor(index):
        spec = tree["accessors"][index]
        view = tree["bufferViews"][spec["bufferView"]]
        width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[spec["type"]]
        assert spec["componentType"] == 5126 and "byteStride" not in view
        start = view.get("byteOffset", 0) + spec.get("byteOffset", 0)
        return np.frombuffer(blob, "<f4", spec["count"] * width, start).reshape(spec["count"], width)

    out = {}
    for clip in tree["animations"]:
        for channel in clip["channels"]:
            sampler = clip["samplers"][channel["sampler"]]
            name = tree["nodes"][channel["target"]["node"]].get("name")
            out[(name, channel["target"]["path"])] = (sampler["interpolation"], accessor(sampler["input"])[:, 0],
                                                       accessor(sampler["output"]))
    return out


def spec_value(interpolation, times, outputs, t):
    """glTF 2.0 Appendix C at one time t, written out per sample (float64 arithmetic on the stored float32)."""
    times = times.astype(np.float64)
    outputs = outputs.astype(np.float64)
    cubic = interpolation == "CUBICSPLINE"
    value = (lambda k: outputs[3 * k + 1]) if cubic else (lambda k: outputs[k])
    if t <= times[0]:
        return value(0)
    if t >= times[-1]:
        return value(len(times) - 1)
    k = int(np.flatnonzero(times <= t)[-1])
    td = times[k + 1] - times[k]
    s = (t - times[k]) / td
    if interpolation == "STEP":
        return value(k)
    if not cubic:
        raise AssertionError("the cubic reduction writes CUBICSPLINE (or one-key LINEAR) samplers only")
    out_tangent, in_tangent = outputs[3 * k + 2], outputs[3 * (k + 1)]
    return ((2 * s**3 - 3 * s**2 + 1) * value(k) + td * (s**3 - 2 * s**2 + s) * out_tangent
            + (-2 * s**3 + 3 * s**2) * value(k + 1) + td * (s**3 - s**2) * in_tangent)


def file_errors(path, animation):
    """Worst rotation, translation and scale error of the file's curves at every input key time."""
    channels = file_channels(path)
    worst = {"rotation": 0.0, "translation": 0.0, "scale": 0.0}
    for track in animation:
        seconds = np.asarray(track.times) / animation.time_codes_per_second
        for path_name, values in (("rotation", track.rotations), ("translation", track.translations),
                                  ("scale", track.scales)):
            if values is None:
                continue
            interpolation, times, outputs = channels[(track.name, path_name)]
            got = np.array([spec_value(interpolation, times, outputs, t) for t in seconds])
            if path_name == "rotation":
                got = xyzw_to_wxyz(got / np.linalg.norm(got, axis=1, keepdims=True))
                error = rotation_angle_between(got, values)
            elif path_name == "translation":
                error = np.linalg.norm(got - values, axis=1)
            else:
                error = np.abs(got - values).max(axis=1)
            worst[path_name] = max(worst[path_name], float(error.max()))
    return worst


def reduce_to(tmp_path, animation, name="keys.gltf", *flags):
    source = tmp_path / "in.json"
    qio.save(animation, str(source))
    out = tmp_path / name
    result = CliRunner().invoke(main, ["reduce", str(source), "-o", str(out), "--method", "cubicspline", "--quiet",
                                       *flags])
    assert result.exit_code == 0, result.output
    return out


# --- the formula and the tangents, against closed forms ----------------------------------------------


def test_hermite_reproduces_a_cubic_from_its_end_values_and_derivatives(rng):
    c = rng.normal(size=(4, 3))  # p(t) = c0 + c1 t + c2 t^2 + c3 t^3 per component
    t0, t1 = 0.3, 1.7
    p = lambda t: c[0] + c[1] * t + c[2] * t**2 + c[3] * t**3  # noqa: E731
    dp = lambda t: c[1] + 2 * c[2] * t + 3 * c[3] * t**2  # noqa: E731
    t = np.linspace(t0, t1, 11)
    got = hermitesearch.hermite(p(t0), dp(t0), p(t1), dp(t1), np.array([t1 - t0]), ((t - t0) / (t1 - t0))[:, None])
    np.testing.assert_allclose(got, np.array([p(x) for x in t]), rtol=0, atol=1e-12)


def test_tangents_are_exact_for_quadratics_on_uneven_times(rng):
    times = np.cumsum(rng.uniform(0.2, 2.0, size=7))
    c = rng.normal(size=(3, 2))
    values = c[0] + c[1] * times[:, None] + c[2] * times[:, None] ** 2
    got = hermitesearch.tangents(times, values, np.zeros(7, dtype=np.intp), np.full(7, 6))
    np.testing.assert_allclose(got, c[1] + 2 * c[2] * times[:, None], rtol=0, atol=1e-10)
    two = hermitesearch.tangents(times[:2], values[:2], np.zeros(2, dtype=np.intp), np.ones(2, dtype=np.intp))
    np.testing.assert_allclose(two, np.repeat((values[1:2] - values[:1]) / (times[1] - times[0]), 2, axis=0))


def test_the_glTF_reader_uses_the_same_formula(rng, tmp_path):
    animation = Animation([smooth(rng)], time_codes_per_second=FPS)
    out = reduce_to(tmp_path, animation)
    (clip,) = gltf.read_clips(str(out))
    (track,) = clip.tracks
    times = np.linspace(0, float(np.asarray(animation.tracks[0].times)[-1]) / FPS, 97)
    ours = gltf.sample_track(track, times)
    interpolation, key_times, outputs = file_channels(out)[("s", "rotation")]
    theirs = np.array([spec_value(interpolation, key_times, outputs, t) for t in times])
    theirs = xyzw_to_wxyz(theirs / np.linalg.norm(theirs, axis=1, keepdims=True))
    assert rotation_angle_between(ours.rotations, theirs).max() <= 1e-12


# --- the bound, on the file ------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("suffix", [".gltf", ".glb"])
def test_bound_holds_on_the_written_file(tmp_path, seed, suffix):
    rng = np.random.default_rng(seed)
    animation = Animation([wander(rng, 240, scales=seed % 2 == 0, name="a"), smooth(rng, name="b")],
                          time_codes_per_second=FPS)
    max_angle = [0.01, 0.05, 0.5][seed % 3]
    out = reduce_to(tmp_path, animation, "keys" + suffix, "--max-angle", str(max_angle), "--max-distance", "1e-3",
                    "--max-scale", "1e-3")
    worst = file_errors(out, animation)
    assert worst["rotation"] <= math.radians(max_angle)
    assert worst["translation"] <= 1e-3
    assert worst["scale"] <= 1e-3
    counts = {name: len(outputs) // 3 for (name, _), (_, _, outputs) in file_channels(out).items()}
    assert counts["a"] < 240 and counts["b"] < len(animation.tracks[1])  # it did reduce


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 60), degrees=st.sampled_from([0.0, 0.001, 0.05, 2.0, 30.0]),
       uneven=st.booleans(), rate=st.sampled_from([24.0, 60.0, 1.0]))
def test_bound_holds_on_the_file_for_any_input(seed, n, degrees, uneven, rate):
    rng = np.random.default_rng(seed)
    track = wander(rng, n, speed=rng.uniform(0, 0.3), noise=rng.uniform(0, 0.05), scales=True)
    if uneven:
        track = Track("t", np.cumsum(rng.uniform(0.3, 3.0, n)), track.rotations, track.translations,
                      scales=track.scales)
    animation = Animation([track], time_codes_per_second=rate)
    distance = math.radians(degrees)  # the same number in file units, to vary the vector bounds as well
    try:
        result = reduce_animation(animation, max_angle=math.radians(degrees), max_distance=distance,
                                  max_scale=distance, method="cubicspline")
    except OutputError as exc:
        # Only a bound below what float32 holds at a key may be refused, and then loudly.
        assert "glTF stores float32" in exc.message and degrees <= 0.001
        return
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder, "keys.glb")
        gltf.write(result.animation, str(out), interpolation="CUBICSPLINE")
        worst = file_errors(out, animation)
    assert worst["rotation"] <= math.radians(degrees)
    assert worst["translation"] <= distance and worst["scale"] <= distance


@pytest.mark.parametrize("degrees", [0.01, 0.2, 3.0])
def test_the_final_curve_is_the_one_the_search_accepted(rng, degrees):
    # Every segment the walk accepts, with the tangent pair it accepted it with, is the final
    # curve's: the final measure finds nothing to put back.
    tracks = [wander(rng, 150, noise=0.01, scales=True, name="a"), smooth(rng, name="b"),
              Track("c", np.arange(30.0), translations=np.cumsum(rng.normal(size=(30, 3)), axis=0))]
    batch = keysearch.Batch.of([(np.asarray(t.times), t.rotations, t.translations, t.scales) for t in tracks])
    bounds = keysearch.Bounds(math.radians(degrees), 1e-3 * degrees, 1e-3 * degrees)
    result = hermitesearch.search(batch, bounds, FPS, [t.name for t in tracks])
    assert result.restored == 0
    assert all((result.errors[name] <= bound).all() for name, bound in (
        ("rotations", bounds.angle), ("translations", bounds.distance), ("scales", bounds.scale)))


def test_report_is_the_error_of_the_file(rng, tmp_path):
    animation = Animation([wander(rng, 300)], time_codes_per_second=FPS)
    result = reduce_animation(animation, max_angle=math.radians(0.05), max_distance=1e-3, method="cubicspline")
    out = tmp_path / "keys.gltf"
    gltf.write(result.animation, str(out), interpolation="CUBICSPLINE")
    worst = file_errors(out, animation)
    assert result.tracks[0].max_angle == pytest.approx(worst["rotation"], rel=1e-9, abs=1e-15)
    assert result.tracks[0].max_distance == pytest.approx(worst["translation"], rel=1e-9, abs=1e-15)
    assert not result.tracks[0].minimal


def test_kept_keys_are_input_keys_unchanged_first_and_last_kept(rng):
    track = wander(rng, 200)
    result = reduce_animation(Animation([track], time_codes_per_second=FPS), max_angle=math.radians(0.1),
                              max_distance=1e-3, method="cubicspline")
    (reduced,) = result.animation.tracks
    rows = np.searchsorted(track.times, reduced.times)
    assert np.array_equal(track.times[rows], reduced.times)
    assert rows[0] == 0 and rows[-1] == len(track) - 1 and len(reduced) < len(track)
    np.testing.assert_array_equal(reduced.rotations, track.rotations[rows])
    np.testing.assert_array_equal(reduced.translations, track.translations[rows])
    assert reduced.source["interpolation"] == "cubicspline"
    record = reduced.source["cubicspline"]
    signs = np.sign(np.sum(record.values["rotations"] * track.rotations[rows], axis=1))
    np.testing.assert_array_equal(record.values["rotations"], track.rotations[rows] * signs[:, None])


def test_input_is_not_modified(rng):
    track = wander(rng, 120)
    before = [np.array(a) for a in (track.times, track.rotations, track.translations)]
    reduce_animation(Animation([track]), method="cubicspline")
    for old, new in zip(before, (track.times, track.rotations, track.translations), strict=True):
        np.testing.assert_array_equal(old, new)


def test_smooth_curves_need_far_fewer_keys_than_slerp(rng):
    tracks = [smooth(rng, sparse=9, every=30, name=f"s{number}") for number in range(4)]
    animation = Animation([Track(t.name, t.times, t.rotations) for t in tracks], time_codes_per_second=FPS)
    cubic = reduce_animation(animation, method="cubicspline").keys_out
    slerp = reduce_animation(animation, method="slerp").keys_out
    assert cubic * 4 < slerp


def test_keys_of_a_baked_hermite_curve_are_found_again(rng):
    # Translations baked by quatanim's C1 Hermite are cubic between the sparse keys, whose second
    # derivative jumps there: the one-sided tangents fit both sides, so the sparse keys suffice.
    tracks = [smooth(rng, sparse=9, every=30, name=f"s{number}") for number in range(3)]
    animation = Animation([Track(t.name, t.times, translations=t.translations) for t in tracks],
                          time_codes_per_second=FPS)
    result = reduce_animation(animation, max_distance=1e-4, method="cubicspline")
    for track in result.animation.tracks:
        np.testing.assert_array_equal(track.times, np.arange(9) * 30.0)


def test_a_turn_beyond_half_a_circle_in_one_segment(tmp_path):
    # A constant spin of 1 degree per frame: with tangents a few keys cover more than 180 degrees,
    # where a re-signed key would reverse the segment.
    n = 400
    angles = np.radians(np.arange(n, dtype=np.float64))
    keys = np.stack([np.cos(angles / 2), np.zeros(n), np.sin(angles / 2), np.zeros(n)], axis=1)
    animation = Animation([Track("spin", np.arange(n, dtype=np.float64), keys)], time_codes_per_second=FPS)
    out = reduce_to(tmp_path, animation, "keys.gltf", "--max-angle", "0.5")
    assert file_errors(out, animation)["rotation"] <= math.radians(0.5)
    _, _, outputs = file_channels(out)[("spin", "rotation")]
    assert len(outputs) // 3 < 20


def test_constant_track_is_one_linear_key_and_two_keys_stay_cubic(tmp_path):
    still = Track("still", [0.0, 10.0, 20.0], [[1, 0, 0, 0]] * 3, [[1, 2, 3]] * 3)
    pair = Track("pair", [0.0, 30.0], [[1, 0, 0, 0], [0, 1, 0, 0]])
    animation = Animation([still, pair], time_codes_per_second=FPS)
    out = reduce_to(tmp_path, animation)
    channels = file_channels(out)
    assert channels[("still", "rotation")][0] == "LINEAR" and len(channels[("still", "rotation")][2]) == 1
    assert channels[("pair", "rotation")][0] == "CUBICSPLINE" and len(channels[("pair", "rotation")][2]) == 6
    assert max(file_errors(out, animation).values()) <= 1e-6


# --- glTF in, glTF out, and the validator ------------------------------------------------------------------


def test_written_files_pass_the_validator_and_match_three_js(node_tools, rng, tmp_path):
    animation = Animation([wander(rng, 240, scales=True, name="a"), smooth(rng, name="b")],
                          time_codes_per_second=FPS)
    for suffix in (".gltf", ".glb"):
        out = reduce_to(tmp_path, animation, "keys" + suffix, "--max-angle", "0.05", "--max-distance", "1e-3")
        report = validate(node_tools, out)
        assert report["numErrors"] == 0 and not {c for c, severity in issue_codes(report) if severity == 0}
        assert {code for code, _ in issue_codes(report)} <= {"NODE_EMPTY"}
    times = np.asarray(animation.tracks[0].times) / FPS
    clip = three_sample(node_tools, out, {0: times}, tmp_path)["clips"][0]
    theirs = next(c for c in clip["channels"] if c["path"] == "rotation" and c["target"] == "a")
    got = xyzw_to_wxyz(np.array(theirs["values"]))
    got /= np.linalg.norm(got, axis=1, keepdims=True)
    # three.js evaluates in float32 (about 2.4e-7 rad per rotation).
    assert rotation_angle_between(got, animation.tracks[0].rotations).max() <= math.radians(0.05) + 1e-6


def test_gltf_asset_reduces_into_its_own_asset(node_tools, tmp_path):
    source = shared_asset("gltf", "RiggedFigure.glb")
    out = tmp_path / "keys.glb"
    result = CliRunner().invoke(main, ["reduce", str(source), "-o", str(out), "--method", "cubicspline",
                                       "--max-angle", "0.05", "--quiet"])
    assert result.exit_code == 0, result.output
    # The asset's own mesh issues (weights not normalized) stay; the animation adds none.
    report = validate(node_tools, out)
    assert issue_codes(report) <= issue_codes(validate(node_tools, source))
    assert not [m for m in report["messages"] if m["severity"] <= 1 and m.get("pointer", "").startswith("/anim")]
    before = qio.load(str(source))
    after = gltf.read(str(out))
    by_name = {t.name: t for t in after}
    for track in before:
        sampled = gltf.sample_track(by_name[track.name], track.times)
        if track.rotations is not None:
            assert rotation_angle_between(sampled.rotations, track.rotations).max() <= math.radians(0.05)
        if track.translations is not None:
            assert np.linalg.norm(sampled.translations - track.translations, axis=1).max() <= 1e-4


def test_batch_writes_cubic_keys_for_each_input(rng, tmp_path):
    animations = {name: Animation([wander(rng, 120, name="arm")], time_codes_per_second=FPS) for name in "ab"}
    for name, animation in animations.items():
        qio.save(animation, str(tmp_path / f"{name}.json"))
    result = CliRunner().invoke(main, ["reduce", str(tmp_path / "a.json"), str(tmp_path / "b.json"), "--output-dir",
                                       str(tmp_path / "out"), "--format", "glb", "--method", "cubicspline",
                                       "--max-angle", "0.05", "--max-distance", "1e-3", "--quiet"])
    assert result.exit_code == 0, result.output
    for name, animation in animations.items():
        out = tmp_path / "out" / f"{name}.glb"
        worst = file_errors(out, animation)
        assert worst["rotation"] <= math.radians(0.05) and worst["translation"] <= 1e-3
        assert file_channels(out)[("arm", "rotation")][0] == "CUBICSPLINE"


# --- refusals ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("output", "why"), [
    ("keys.json", "json output cannot represent 'cubicspline' keys: quatanim JSON records each track's "
                  "interpolation but has no tangents; use method 'slerp' or 'squad' or 'step'"),
    ("keys.usda", "usd output cannot represent 'cubicspline' keys: USD interpolates quaternion time samples by "
                  "slerp only; use method 'slerp'"),
    ("keys.bvh", "bvh output cannot represent 'cubicspline' keys: BVH stores every frame at one frame time, so it "
                 "cannot hold reduced keys"),
])
def test_other_formats_refuse_cubicspline(rng, tmp_path, output, why):
    source = tmp_path / "in.json"
    qio.save(Animation([wander(rng, 20)]), str(source))
    result = CliRunner().invoke(main, ["reduce", str(source), "-o", str(tmp_path / output), "--method",
                                       "cubicspline"])
    assert result.exit_code == 2
    assert result.output == f"quatanim: error: invalid value for --method: {why} (see 'main reduce --help')\n"
    assert "Traceback" not in result.output and not (tmp_path / output).exists()


def test_a_bound_below_float32_storage_is_refused_naming_the_key(tmp_path):
    # 1/3 s is not a float32: the stored key time is off by 1e-8 s, at 1 rad/s a few 1e-9 rad.
    n = 30
    angles = np.arange(n) / 3.0
    keys = np.stack([np.cos(angles / 2), np.sin(angles / 2), np.zeros(n), np.zeros(n)], axis=1)
    animation = Animation([Track("arm", np.arange(n, dtype=np.float64) / 3.0, keys)], time_codes_per_second=1.0)
    with pytest.raises(OutputError, match=r"glTF stores float32 values and seconds \(float32 times near .* s are "
                                          r".* s apart\): this key itself is .* from the input in rotations, over "
                                          r"the bound of 1e-12") as caught:
        reduce_animation(animation, max_angle=1e-12, method="cubicspline")
    assert caught.value.location.track == "arm"
    source = tmp_path / "in.json"
    qio.save(animation, str(source))
    result = CliRunner().invoke(main, ["reduce", str(source), "-o", str(tmp_path / "k.gltf"), "--method",
                                       "cubicspline", "--max-angle", "1e-10"])
    assert result.exit_code == 1 and result.output.startswith("quatanim: error: ")
    assert "this key itself is" in result.output and not (tmp_path / "k.gltf").exists()


def test_times_colliding_as_float32_seconds_are_refused(tmp_path):
    times = np.array([0.0, 1.0, 1.0 + 1e-9, 2.0])
    keys = Rotation.from_rotvec(np.outer(times, [0, 0, 1])).as_quat()[:, [3, 0, 1, 2]]
    with pytest.raises(OutputError, match="key times collide when stored as float32 seconds") as caught:
        reduce_animation(Animation([Track("arm", times, keys)], time_codes_per_second=1.0), method="cubicspline")
    assert caught.value.location.key == 2


def central_differences(values, step):
    """Derivative of the parabola through neighbours on an even grid, one-sided at the ends (closed form)."""
    out = np.empty_like(values)
    out[1:-1] = (values[2:] - values[:-2]) / (2 * step)
    out[0] = (-3 * values[0] + 4 * values[1] - values[2]) / (2 * step)
    out[-1] = (3 * values[-1] - 4 * values[-2] + values[-3]) / (2 * step)
    return out


def test_writer_makes_tangents_for_tracks_without_a_record(rng, tmp_path):
    track = smooth(rng, sparse=5, every=4)
    animation = Animation([track], time_codes_per_second=FPS)
    out = tmp_path / "plain.gltf"
    gltf.write(animation, str(out), interpolation="CUBICSPLINE")
    interpolation, times, outputs = file_channels(out)[("s", "translation")]
    assert interpolation == "CUBICSPLINE" and len(outputs) == 3 * len(track)
    np.testing.assert_array_equal(times, (np.asarray(track.times) / FPS).astype(np.float32))
    np.testing.assert_array_equal(outputs[1::3], np.asarray(track.translations, dtype=np.float32))
    expected = central_differences(np.asarray(track.translations), 1 / FPS)
    np.testing.assert_allclose(outputs[0::3], expected, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(outputs[0::3], outputs[2::3])  # in == out: C1


def test_a_record_that_no_longer_describes_the_track_is_not_used(rng):
    reduced = reduce_animation(Animation([smooth(rng)], time_codes_per_second=FPS), method="cubicspline")
    (track,) = reduced.animation.tracks
    assert "cubicspline" in track.source
    shifted = track.sample(np.arange(0.0, 40.0), "slerp", translation="linear")  # carries the source along
    values, ins, outs = hermitesearch.keys_of(shifted, "translations", FPS)
    np.testing.assert_array_equal(values, shifted.translations)
    np.testing.assert_allclose(ins, central_differences(np.asarray(shifted.translations), 1 / FPS), atol=1e-9)
    np.testing.assert_array_equal(ins, outs)
    record_ins = hermitesearch.keys_of(track, "translations", FPS)[1]
    assert record_ins is track.source["cubicspline"].in_tangents["translations"]
