"""quatanim.reduce: the error bound against independent evaluations, minimality, the command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

import quatanim
from quatanim import keysearch, quat
from quatanim.cli import main
from quatanim.errors import InvalidDataError, OptionError
from quatanim.io import jsonio
from quatanim.model import Animation, Track
from quatanim.reduction import reduce, reduce_animation, reduce_track

from helpers import rotation_angle_between, wxyz_to_xyzw


def wander(rng, n, speed=0.05, noise=0.02, spacing=(0.5, 1.5), translations=True, scales=False):
    """A smooth-ish random track: angular velocity and position drifting like mocap."""
    times = np.cumsum(rng.uniform(*spacing, size=n))
    omega = rng.normal(size=3) * speed + np.cumsum(rng.normal(size=(n, 3)) * noise, axis=0)
    rotvec = np.cumsum(omega, axis=0)
    keys = Rotation.from_rotvec(rotvec).as_quat()[:, [3, 0, 1, 2]] * rng.choice([-1.0, 1.0], size=(n, 1))
    trans = np.cumsum(rng.normal(size=(n, 3)) * 0.05, axis=0) if translations else None
    scl = 1 + np.cumsum(rng.normal(size=(n, 3)) * 0.01, axis=0) if scales else None
    return Track("t", times, keys, trans, scales=scl)


# --- independent evaluations --------------------------------------------------------------------


def scipy_slerp(times, keys, at):
    rot = Rotation.from_quat(wxyz_to_xyzw(keys))
    if len(times) == 1:
        return np.repeat(keys[:1], len(at), axis=0)
    return Slerp(times, rot)(np.clip(at, times[0], times[-1])).as_quat()[:, [3, 0, 1, 2]]


def held(times, values, at):
    return values[np.searchsorted(times, at, side="right") - 1]


def linear(times, values, at):
    if len(times) == 1:
        return np.repeat(values[:1], len(at), axis=0)
    return np.stack([np.interp(at, times, values[:, axis]) for axis in range(values.shape[1])], axis=1)


def errors(track, reduced, method):
    """Worst angle, distance and per-axis scale error at every input key, by references outside quatanim."""
    t, kt = track.times, reduced.times
    if method == "squad" and len(kt) > 2:
        import quaternion as npq

        got = npq.as_float_array(npq.squad(npq.as_quat_array(quat.make_continuous(reduced.rotations)), kt, t))
    elif method == "step":
        got = held(kt, reduced.rotations, t)
    else:
        got = scipy_slerp(kt, reduced.rotations, t)
    angle = rotation_angle_between(got, track.rotations).max()
    distance = scale = 0.0
    if track.translations is not None:
        distance = np.linalg.norm(linear(kt, reduced.translations, t) - track.translations, axis=1).max()
    if track.scales is not None:
        scale = np.abs(linear(kt, reduced.scales, t) - track.scales).max()
    return angle, distance, scale


def brute_force_count(track, max_angle, max_distance, method="slerp"):
    """Fewest keys by dynamic programming over every segment, each tested with scipy/numpy."""
    t, n = track.times, len(track)
    best = [0] + [n + 1] * (n - 1)
    for j in range(1, n):
        for i in range(j):
            if best[i] + 1 >= best[j]:
                continue
            k = np.arange(i, j + 1)
            sub = Track("s", t[[i, j]], track.rotations[[i, j]], track.translations[[i, j]])
            reduced_ok = errors(Track("s", t[k], track.rotations[k], track.translations[k]), sub, method)
            if reduced_ok[0] <= max_angle and reduced_ok[1] <= max_distance:
                best[j] = best[i] + 1
    return best[-1] + 1


# --- the bound ----------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["slerp", "step", "squad"])
@pytest.mark.parametrize("seed", range(4))
def test_bound_holds_under_independent_evaluation(method, seed):
    rng = np.random.default_rng(seed)
    track = wander(rng, 300 if method != "squad" else 100, speed=0.03, noise=0.002, scales=True)
    max_angle, max_distance, max_scale = math.radians(0.5), 0.1, 0.02
    reduced, report = reduce_track(track, max_angle=max_angle, max_distance=max_distance, max_scale=max_scale,
                                   method=method)
    angle, distance, scale = errors(track, reduced, method)
    slack = 1e-8 if method == "squad" else 1e-12  # numpy-quaternion's squad agrees with ours to ~1e-9 rad
    assert angle <= max_angle + slack
    assert distance <= max_distance + 1e-12
    assert scale <= max_scale + 1e-12
    if method != "step":  # holding keys cannot skip any of these rotations
        assert max(angle / max_angle, distance / max_distance, scale / max_scale) > 0.5  # the bound binds
        assert len(reduced) < 0.8 * len(track)
    assert report.keys_out == len(reduced)
    assert report.max_angle == pytest.approx(angle, abs=slack)


def test_report_names_the_worst_key():
    rng = np.random.default_rng(3)
    track = wander(rng, 200)
    reduced, report = reduce_track(track, max_angle=math.radians(1.0), max_distance=0.1)
    got = scipy_slerp(reduced.times, reduced.rotations, track.times)
    where = np.argmax(rotation_angle_between(got, track.rotations))
    assert report.max_angle_time == track.times[where]
    assert report.keys_in == 200
    assert report.ratio == len(reduced) / 200


def test_kept_keys_are_input_keys_unchanged_first_and_last_kept():
    rng = np.random.default_rng(5)
    track = wander(rng, 150, scales=True)
    reduced, _ = reduce_track(track, max_angle=math.radians(0.3), max_distance=0.05, max_scale=0.05)
    rows = np.searchsorted(track.times, reduced.times)
    np.testing.assert_array_equal(track.times[rows], reduced.times)
    signs = np.where(np.einsum("nd,nd->n", track.rotations[rows], reduced.rotations) < 0, -1.0, 1.0)
    np.testing.assert_array_equal(track.rotations[rows] * signs[:, None], reduced.rotations)  # q or -q, exactly
    np.testing.assert_array_equal(track.translations[rows], reduced.translations)
    np.testing.assert_array_equal(track.scales[rows], reduced.scales)
    assert rows[0] == 0 and rows[-1] == len(track) - 1


@pytest.mark.parametrize("method", ["slerp", "squad"])
def test_reduced_keys_are_sign_continuous(method):
    rng = np.random.default_rng(8)
    track = wander(rng, 300)
    flipped = Track("t", track.times, track.rotations * rng.choice([-1.0, 1.0], size=(300, 1)))
    reduced, _ = reduce_track(flipped, max_angle=math.radians(0.5), method=method)
    assert len(reduced) < 300
    assert (np.einsum("nd,nd->n", reduced.rotations[:-1], reduced.rotations[1:]) >= 0).all()


@pytest.mark.parametrize("method", ["slerp", "squad"])
@pytest.mark.parametrize("stored_sign", [1.0, -1.0])
def test_no_kept_segment_turns_by_half_a_turn(tmp_path, method, stored_sign):
    # A quarter turn per key (AnimatedTriangle): a segment over two keys turns 180 degrees, where the
    # shortest path is a tie that the stored signs decide. Every key must stay; read back independently.
    angles = np.radians([0.0, 90.0, 180.0, 270.0, 360.0])
    rotations = np.stack([np.cos(angles / 2), 0 * angles, 0 * angles, np.sin(angles / 2)], axis=1)
    rotations[-1] *= stored_sign  # the end as a file may store it: identity, either sign
    source = tmp_path / "spin.json"
    quatanim.save(Animation([Track("spin", np.arange(5) * 6.0, rotations)]), str(source))
    out = tmp_path / "keys.json"
    result = CliRunner().invoke(main, ["reduce", str(source), "-o", str(out), "--method", method, "--quiet"])
    assert result.exit_code == 0, result.output
    written = json.loads(out.read_text())["tracks"][0]
    assert written["times"] == [0.0, 6.0, 12.0, 18.0, 24.0]
    got = scipy_slerp(np.array(written["times"]), np.array(written["rotations"]), np.arange(25.0))
    expected = scipy_slerp(np.arange(5) * 6.0, rotations, np.arange(25.0))
    assert rotation_angle_between(got, expected).max() < 1e-9


def test_input_is_not_modified():
    track = wander(np.random.default_rng(6), 80)
    before = [np.array(a) for a in (track.times, track.rotations, track.translations)]
    reduce_track(track, max_angle=math.radians(1))
    for old, now in zip(before, (track.times, track.rotations, track.translations), strict=True):
        np.testing.assert_array_equal(old, now)


def test_constant_track_becomes_one_key():
    times = np.arange(50.0)
    keys = np.tile(quat.from_axis_angle([0, 0, 1], 0.3), (50, 1))
    keys[::2] *= -1  # the same rotation with either sign
    track = Track("still", times, keys, np.tile([1.0, 2.0, 3.0], (50, 1)))
    reduced, report = reduce_track(track)
    assert len(reduced) == 1 and report.keys_out == 1
    assert reduced.times[0] == 0.0
    np.testing.assert_array_equal(reduced.rotations[0], track.rotations[0])


def test_constant_rotation_with_moving_translation_keeps_the_translation_keys():
    times = np.arange(20.0)
    track = Track("slide", times, np.tile([1.0, 0, 0, 0], (20, 1)), np.stack([times ** 2, 0 * times, 0 * times], 1))
    reduced, _ = reduce_track(track, max_distance=1e-3)
    assert len(reduced) == 20  # a parabola sampled at integers: every key is needed at this bound


def test_exactly_linear_motion_keeps_first_and_last():
    times = np.arange(400.0)
    keys = quat.from_axis_angle(np.tile([0.0, 1.0, 0.0], (400, 1)), times * 0.003)
    track = Track("spin", times, keys, np.stack([times, 2 * times, -times], 1) * 0.01)
    for method in ("slerp", "squad"):
        reduced, _ = reduce_track(track, method=method, max_angle=1e-10, max_distance=1e-9)
        assert len(reduced) == 2, method


def test_each_channel_binds():
    """Loosening the bound of the channel that limits the reduction lets more keys go."""
    track = wander(np.random.default_rng(8), 200, scales=True)
    loose = {"max_angle": 1.0, "max_distance": 10.0, "max_scale": 10.0}
    base = len(reduce_track(track, **loose)[0])
    for name, tight in (("max_angle", math.radians(0.01)), ("max_distance", 1e-4), ("max_scale", 1e-4)):
        assert len(reduce_track(track, **{**loose, name: tight})[0]) > base, name


def test_interpolation_is_recorded_per_track():
    track = wander(np.random.default_rng(9), 40)
    for method in ("slerp", "squad", "step"):
        reduced, _ = reduce_track(track, method=method, max_angle=0.1, max_distance=1)
        assert reduced.source["interpolation"] == method
    assert "interpolation" not in track.source


# --- minimality ----------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["slerp", "step"])
@pytest.mark.parametrize("seed", range(12))
def test_slerp_and_step_counts_match_brute_force(method, seed):
    rng = np.random.default_rng(100 + seed)
    track = wander(rng, int(rng.integers(3, 28)), speed=0.1, noise=0.05)
    max_angle, max_distance = math.radians(float(rng.choice([0.5, 2.0, 6.0]))), float(rng.choice([0.05, 0.2]))
    reduced, _ = reduce_track(track, max_angle=max_angle, max_distance=max_distance, method=method)
    expected = brute_force_count(track, max_angle, max_distance, method)
    # A track within the bound of its first key is one key, which the segment count cannot express.
    assert len(reduced) == (1 if expected == 2 and len(reduced) == 1 else expected)


def test_minimal_beyond_the_exhaustive_span(monkeypatch):
    """Long segments are extended by galloping; the result stays within the bound."""
    monkeypatch.setattr(keysearch, "EXHAUSTIVE_SPAN", 3)
    track = wander(np.random.default_rng(11), 120, speed=0.02, noise=0.002)
    reduced, report = reduce_track(track, max_angle=math.radians(2), max_distance=1.0)
    assert errors(track, reduced, "slerp")[0] <= math.radians(2) + 1e-12
    assert not report.minimal
    assert len(reduced) < 30


def test_batch_of_tracks_equals_each_track_alone():
    rng = np.random.default_rng(12)
    tracks = [wander(rng, 60, translations=k % 2 == 0, scales=k % 3 == 0) for k in range(6)]
    tracks = [Track(f"t{k}", t.times, t.rotations, t.translations, scales=t.scales) for k, t in enumerate(tracks)]
    tracks.append(Track("moves", np.arange(30.0), translations=np.cumsum(rng.normal(size=(30, 3)), 0)))
    together = reduce(Animation(tracks), max_angle=math.radians(0.5), max_distance=0.05)
    for track, reduced in zip(tracks, together.tracks, strict=True):
        alone, _ = reduce_track(track, max_angle=math.radians(0.5), max_distance=0.05)
        np.testing.assert_array_equal(alone.times, reduced.times)


def _short_tracks(seed, count):
    rng = np.random.default_rng(seed)
    tracks = [wander(rng, int(rng.integers(3, 28)), speed=0.1, noise=0.05) for _ in range(count)]
    return [Track(f"t{k}", t.times, t.rotations, t.translations) for k, t in enumerate(tracks)]


@pytest.mark.parametrize("method", ["slerp", "step"])
def test_counts_match_brute_force_across_sweep_blocks_and_walk_rounds(monkeypatch, method):
    """Tiny sweep blocks, walk rounds over many tracks, a Python chase with refilled windows: still minimal."""
    monkeypatch.setattr(keysearch, "_SWEEP_BLOCK", 7)
    monkeypatch.setattr(keysearch, "_FEW_WALKS", 3)
    monkeypatch.setattr(keysearch, "_CHASE_WINDOW", 2)
    tracks = _short_tracks(31, 12)
    max_angle, max_distance = math.radians(2.0), 0.2
    together = reduce(Animation(tracks), max_angle=max_angle, max_distance=max_distance, method=method)
    for track, reduced in zip(tracks, together.tracks, strict=True):
        assert len(reduced) == brute_force_count(track, max_angle, max_distance, method), track.name
        angle, distance, _ = errors(track, reduced, method)
        assert angle <= max_angle + 1e-12 and distance <= max_distance + 1e-12


def test_walks_of_many_tracks_extend_open_keys_as_a_lone_walk_does(monkeypatch):
    """The walk rounds over many tracks, waiting at open keys, choose the keys a single track's chase chooses."""
    monkeypatch.setattr(keysearch, "EXHAUSTIVE_SPAN", 3)
    monkeypatch.setattr(keysearch, "_FEW_WALKS", 2)
    rng = np.random.default_rng(13)
    tracks = [Track(f"t{k}", t.times, t.rotations, t.translations)
              for k, t in enumerate(wander(rng, int(rng.integers(40, 90)), speed=0.02, noise=0.002) for _ in range(8))]
    together = reduce(Animation(tracks), max_angle=math.radians(2), max_distance=1.0)
    for track, reduced in zip(tracks, together.tracks, strict=True):
        alone, _ = reduce_track(track, max_angle=math.radians(2), max_distance=1.0)
        np.testing.assert_array_equal(alone.times, reduced.times)
        assert errors(track, reduced, "slerp")[0] <= math.radians(2) + 1e-12
        assert len(reduced) < len(track) / 3  # the open keys were extended past the span cap


def test_a_track_over_the_bound_between_the_probed_keys_is_not_constant():
    times = np.arange(41.0)
    keys = np.tile(quat.from_axis_angle([0, 0, 1], 0.3), (41, 1))
    still = Track("still", times, keys * np.where(times % 3 == 0, -1.0, 1.0)[:, None])
    bumped = keys.copy()
    bumped[7] = quat.from_axis_angle([0, 0, 1], 0.3 + math.radians(0.02))  # key 7 is not one of the probes
    nearly = Track("nearly", times, quat.from_axis_angle(np.tile([0.0, 0, 1], (41, 1)),
                                                         0.3 + math.radians(0.009) * np.sin(times)))
    tracks = (still, Track("bump", times, bumped), nearly)
    result = reduce_animation(Animation(tracks))
    assert [len(t) for t in result.animation.tracks] == [1, 5, 1]
    # The bump is twice the bound, so its neighbours are needed too (a wrong "constant" verdict,
    # repaired by the final check alone, would not choose these keys).
    np.testing.assert_array_equal(result.animation.tracks[1].times, [0.0, 6.0, 7.0, 8.0, 40.0])
    for track, reduced in zip(tracks, result.animation.tracks, strict=True):
        assert errors(track, reduced, "slerp")[0] <= math.radians(0.01)


def test_rotation_errors_of_long_lists_match_an_independent_measure():
    rng = np.random.default_rng(14)
    a = rng.normal(size=(3 * keysearch._BLOCK + 5, 4))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = a + rng.normal(size=a.shape) * np.geomspace(1e-9, 1.0, a.shape[0])[:, None]
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    np.testing.assert_allclose(keysearch.rotation_errors(a, b), rotation_angle_between(a, b), rtol=1e-9, atol=1e-15)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 40), degrees=st.floats(0.0, 20.0),
       method=st.sampled_from(["slerp", "squad", "step"]))
def test_bound_holds_for_any_input(seed, n, degrees, method):
    rng = np.random.default_rng(seed)
    n = min(n, 15) if method == "squad" else n
    times = np.cumsum(rng.uniform(0.01, 3, size=n))
    keys = rng.normal(size=(n, 4))
    keys = np.where(rng.uniform(size=(n, 1)) < 0.7, np.cumsum(keys * 0.1, axis=0) + np.array([3.0, 0, 0, 0]), keys)
    track = Track("h", times, keys, np.cumsum(rng.normal(size=(n, 3)), axis=0))
    max_angle = math.radians(degrees)
    reduced, report = reduce_track(track, max_angle=max_angle, max_distance=0.5, method=method)
    ours = track.sample(track.times, method=method)  # sanity: the kernels reproduce every key
    assert rotation_angle_between(ours.rotations, track.rotations).max() < 1e-12
    got = reduced.sample(track.times, method=method)
    assert rotation_angle_between(got.rotations, track.rotations).max() <= max_angle
    assert np.linalg.norm(got.translations - track.translations, axis=1).max() <= 0.5
    if method != "squad":
        assert errors(track, reduced, method)[0] <= max_angle + 1e-10
    assert report.keys_out == len(reduced) <= n


# --- bad arguments -------------------------------------------------------------------------------


@pytest.mark.parametrize(("name", "value", "message"), [
    ("max_angle", -1.0, "Expected `max_angle` to be a finite number >= 0, got -1.0."),
    ("max_distance", float("nan"), "Expected `max_distance` to be a finite number >= 0, got nan."),
    ("max_scale", float("inf"), "Expected `max_scale` to be a finite number >= 0, got inf."),
    ("max_angle", "1", "Expected `max_angle` to be a number, got '1'."),
    ("method", "nlerp", "Expected `method` to be one of 'slerp', 'squad', 'step', 'cubicspline', got 'nlerp'."),
])
def test_bad_arguments_name_the_parameter(name, value, message):
    track = wander(np.random.default_rng(0), 5)
    with pytest.raises(OptionError) as info:
        reduce_track(track, **{name: value})
    assert info.value.message == message
    assert info.value.parameter == name


# --- the command ---------------------------------------------------------------------------------


def run(*args, input=None):
    return CliRunner().invoke(main, list(map(str, args)), input=input, catch_exceptions=False)


@pytest.fixture
def baked(tmp_path):
    rng = np.random.default_rng(21)
    tracks = [Track(f"j{k}", wander(rng, 120).times, wander(rng, 120).rotations, wander(rng, 120).translations)
              for k in range(2)]
    path = tmp_path / "baked.json"
    path.write_bytes(jsonio.dumps(Animation(tracks, 30.0)))
    return path


def test_cli_reduces_and_reports(baked, tmp_path):
    out = tmp_path / "keys.json"
    result = run("reduce", baked, "-o", out, "--max-angle", 2, "--max-distance", 0.5)
    assert result.exit_code == 0, result.output
    reduced = jsonio.read(str(out))
    source = jsonio.read(str(baked))
    lines = result.stderr.splitlines()
    assert len(lines) == 3
    for line, track, orig in zip(lines, reduced.tracks, source.tracks, strict=False):
        _, report = reduce_track(orig, max_angle=math.radians(2), max_distance=0.5)
        assert line == (f'track "{track.name}": 120 -> {len(track)} keys ({100 * len(track) / 120:.1f}%), '
                        f"worst {math.degrees(report.max_angle):.3g} deg at t={report.max_angle_time:g}, "
                        f"distance {report.max_distance:.3g} at t={report.max_distance_time:g}"
                        + ("" if report.minimal else " (not proven minimal)"))
        assert errors(orig, track, "slerp")[0] <= math.radians(2) + 1e-12
    total = sum(len(t) for t in reduced.tracks)
    assert lines[-1] == f"total: 240 -> {total} keys ({100 * total / 240:.1f}%) with slerp"


def test_cli_quiet_and_json_report(baked, tmp_path):
    out, report = tmp_path / "keys.json", tmp_path / "report.json"
    result = run("reduce", baked, "-o", out, "--quiet", "--report", report, "--max-angle", 1, "--method", "step")
    assert result.exit_code == 0 and result.stderr == ""
    data = json.loads(report.read_text())
    reduced = jsonio.read(str(out))
    assert data["method"] == "step"
    assert data["max_angle"] == math.radians(1)
    assert [t["keys_out"] for t in data["tracks"]] == [len(t) for t in reduced.tracks]
    assert data["keys_in"] == 240


def test_cli_writes_json_to_stdout(baked):
    result = run("reduce", baked, "-o", "-", "-q", "--max-angle", 5, "--max-distance", 1)
    assert result.exit_code == 0
    assert len(jsonio.loads(result.stdout_bytes).tracks) == 2


@pytest.mark.parametrize(("flag", "value"), [("--max-angle", "nan"), ("--max-distance", "-1"),
                                             ("--max-scale", "inf")])
def test_cli_refuses_bad_tolerances(baked, tmp_path, flag, value):
    out = tmp_path / "keys.json"
    result = run("reduce", baked, "-o", out, flag, value)
    assert result.exit_code == 2
    assert f"invalid value for '{flag}': expected a finite number >= 0, got {float(value)}" in result.stderr
    assert not out.exists()


@pytest.mark.parametrize(("output", "method", "why"), [
    ("keys.usda", "squad", "usd output cannot represent 'squad' keys: USD interpolates quaternion time samples "
                           "by slerp only; use method 'slerp'"),
    ("keys.usd", "step", "usd output cannot represent 'step' keys"),
    ("keys.gltf", "squad", "gltf output cannot represent 'squad' keys: glTF samplers are LINEAR (slerp), STEP or "
                           "CUBICSPLINE (cubicspline, with quatanim's tangents), none of them squad; use method "
                           "'slerp' or 'step' or 'cubicspline'"),
    ("keys.bvh", "slerp", "bvh output cannot represent 'slerp' keys: BVH stores every frame at one frame time"),
])
def test_cli_refuses_a_method_the_output_cannot_represent(baked, tmp_path, output, method, why):
    result = run("reduce", baked, "-o", tmp_path / output, "--method", method)
    assert result.exit_code == 2
    assert f"invalid value for --method: {why}" in result.stderr
    assert not (tmp_path / output).exists()


def test_cli_reduces_to_usd(baked, tmp_path):
    pytest.importorskip("pxr")
    from quatanim import io

    out = tmp_path / "keys.usda"
    assert run("reduce", baked, "-o", out, "-q", "--max-angle", 1, "--max-distance", 0.5).exit_code == 0
    back = io.load(str(out))
    source = jsonio.read(str(baked))
    for orig, track in zip(source.tracks, back.tracks, strict=True):
        assert len(track) < len(orig)
        got = track.sample(orig.times)
        assert rotation_angle_between(got.rotations, orig.rotations).max() <= math.radians(1) + 1e-6


def test_cli_selected_tracks_only(baked, tmp_path):
    out = tmp_path / "keys.json"
    assert run("reduce", baked, "-o", out, "-q", "--track", "j1").exit_code == 0
    assert [t.name for t in jsonio.read(str(out)).tracks] == ["j1"]
    result = run("reduce", baked, "-o", out, "--track", "nope")
    assert result.exit_code == 1
    assert result.stderr == f"quatanim: error: {baked}: no track matches 'nope'\n"


def test_cli_bad_input_leaves_no_output(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"tracks": [{"name": "a", "times": [0, 0], "rotations": [[1,0,0,0],[1,0,0,0]]}]}')
    out = tmp_path / "keys.json"
    result = run("reduce", bad, "-o", out)
    assert result.exit_code == 1
    assert result.stderr.startswith(f"quatanim: error: {bad}: ")
    assert "strictly increasing" in result.stderr
    assert not out.exists()


def test_cli_missing_report_folder_is_refused_before_writing(baked, tmp_path):
    out = tmp_path / "keys.json"
    result = run("reduce", baked, "-o", out, "--report", tmp_path / "no" / "r.json")
    assert result.exit_code == 1
    assert result.stderr == f"quatanim: error: {tmp_path / 'no' / 'r.json'}: the folder for this file does not exist\n"
    assert not out.exists()


# --- the JSON "interpolation" of a track -------------------------------------------------------


def test_json_records_interpolation_and_resample_uses_it(baked, tmp_path):
    keys = tmp_path / "keys.json"
    result = run("reduce", baked, "-o", keys, "-q", "--method", "squad", "--max-angle", 5, "--max-distance", 1)
    assert result.exit_code == 0
    doc = json.loads(keys.read_text())
    assert [t["interpolation"] for t in doc["tracks"]] == ["squad", "squad"]
    outputs = {}
    for name, extra in (("default", ()), ("squad", ("--method", "squad")), ("slerp", ("--method", "slerp"))):
        outputs[name] = tmp_path / f"{name}.json"
        assert run("resample", keys, "-o", outputs[name], "--step", 0.25, *extra).exit_code == 0
    assert outputs["default"].read_bytes() == outputs["squad"].read_bytes()
    assert outputs["default"].read_bytes() != outputs["slerp"].read_bytes()


def test_json_interpolation_round_trips_and_is_validated(tmp_path):
    track = Track("a", [0.0, 1.0], [[1, 0, 0, 0], [0, 1, 0, 0]], source={"interpolation": "step"})
    back = jsonio.loads(jsonio.dumps(Animation([track])))
    assert back.tracks[0].source["interpolation"] == "step"
    assert back.resample(times=[0.0, 0.5, 1.0]).tracks[0].rotations[1].tolist() == [1.0, 0.0, 0.0, 0.0]
    bad = b'{"tracks": [{"name": "a", "times": [0], "rotations": [[1,0,0,0]], "interpolation": "cubic"}]}'
    with pytest.raises(jsonio.InvalidDataError) as info:
        jsonio.loads(bad, "x.json")
    assert str(info.value) == ("x.json: track \"a\", `interpolation`: expected one of 'slerp', 'squad', 'step', "
                               "got 'cubic'")


@pytest.mark.parametrize("stack", [False, True], ids=["one track", "stacked tracks"])
def test_resampled_tracks_record_the_method_they_were_sampled_with(stack, tmp_path):
    # A step track resampled by slerp holds slerp samples: labelled "step" still, a second resample (or a
    # reader of the JSON) would treat them as a staircase.
    tracks = [Track(name, [0.0, 10.0], [[1, 0, 0, 0], [0, 1, 0, 0]], source={"interpolation": "step"})
              for name in ("a", "b")[: 1 + stack]]
    for method, label in (("slerp", None), (None, "step"), ("squad", "squad"), ("nlerp", "nlerp")):
        out = Animation(tracks).resample(step=1.0, method=method)
        assert [t.source.get("interpolation") for t in out.tracks] == [label] * len(tracks)
        doc = json.loads(jsonio.dumps(out))
        assert [t.get("interpolation") for t in doc["tracks"]] == [label if label != "nlerp" else None] * len(tracks)
    source = tmp_path / "step.json"
    source.write_bytes(jsonio.dumps(Animation(tracks)))
    twice = tmp_path / "twice.json"
    assert run("resample", source, "-o", twice, "--method", "slerp", "--step", 2).exit_code == 0
    assert all("interpolation" not in track for track in json.loads(twice.read_text())["tracks"])
    again = jsonio.loads(twice.read_bytes()).resample(times=[1.0])
    halfway = Track("x", [0.0, 10.0], [[1, 0, 0, 0], [0, 1, 0, 0]]).sample([1.0]).rotations
    np.testing.assert_allclose(again.tracks[0].rotations, halfway, atol=1e-15)


def test_squad_finds_the_keys_of_an_evenly_keyed_squad_curve():
    rng = np.random.default_rng(4)
    times = np.arange(8) * 20.0
    keys = quat.from_axis_angle(rng.normal(size=(8, 3)), rng.uniform(0.5, 1.5, size=8))
    keys = quat.make_continuous(keys)
    baked = Track("curve", times, keys).sample(np.arange(141.0), method="squad")
    reduced, _ = reduce_track(baked, method="squad")
    np.testing.assert_array_equal(reduced.times, times)
    assert len(reduce_track(baked, method="slerp")[0]) > 3 * len(times)


def test_constant_track_between_moving_ones(recwarn):
    rng = np.random.default_rng(13)
    still = Track("still", np.arange(10.0), np.tile([1.0, 0, 0, 0], (10, 1)))
    # Every track starts at 0: the still track's one key and the next track's first share a time.
    tracks = [wander(rng, 30), still, wander(rng, 30)]
    tracks = [Track(name, t.times - t.times[0], t.rotations) for name, t in zip("asb", tracks, strict=True)]
    out = reduce(Animation(tracks), max_angle=math.radians(1))
    assert [len(t) for t in out.tracks][1] == 1
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


# --- batch mode ---------------------------------------------------------------------------------


def dense_inputs(folder, rng, count=3):
    folder.mkdir()
    paths = []
    for index in range(count):
        track = wander(rng, 120, noise=0.0, translations=False)
        path = folder / f"take{index}.json"
        path.write_bytes(jsonio.dumps(Animation([track])))
        paths.append(path)
    return paths


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_batch_reduce_writes_each_input_with_a_line_per_input(tmp_path, jobs):
    rng = np.random.default_rng(17)
    inputs = dense_inputs(tmp_path / "in", rng)
    bad = tmp_path / "in" / "bad.json"
    bad.write_text('{"tracks": [{"name": "a", "times": [1, 0], "translations": [[0,0,0],[0,0,0]]}]}')
    report = tmp_path / "r.jsonl"
    result = CliRunner().invoke(main, ["reduce", *map(str, inputs), str(bad), "--output-dir", str(tmp_path / "out"),
                                       "--jobs", jobs, "--report", str(report), "--max-angle", "0.1"])
    assert result.exit_code == 1
    assert "quatanim: 1 of 4 inputs failed" in result.stderr
    lines = [json.loads(line) for line in report.read_text().splitlines()]
    assert [line["status"] for line in lines] == ["ok", "ok", "ok", "failed"]
    for path, line in zip(inputs, lines, strict=False):
        single = tmp_path / f"single-{path.name}"
        one = CliRunner().invoke(main, ["reduce", str(path), "-o", str(single), "--max-angle", "0.1", "--quiet"])
        assert one.exit_code == 0
        assert (tmp_path / "out" / path.name).read_bytes() == single.read_bytes()  # batch = single, byte for byte
        kept = jsonio.read(str(single)).tracks[0]
        assert line["keys"] == 120 and line["samples"] == len(kept) < 120


def test_batch_reduce_refuses_a_method_an_output_cannot_hold_before_any_work(tmp_path):
    inputs = dense_inputs(tmp_path / "in", np.random.default_rng(3), count=2)
    result = CliRunner().invoke(main, ["reduce", *map(str, inputs), "--output-dir", str(tmp_path / "out"),
                                       "--format", "usda", "--method", "squad"])
    assert result.exit_code == 2 and "usd output cannot represent 'squad' keys" in result.stderr
    assert not (tmp_path / "out").exists()


def test_reduce_needs_one_output(tmp_path):
    inputs = dense_inputs(tmp_path / "in", np.random.default_rng(4), count=2)
    result = CliRunner().invoke(main, ["reduce", *map(str, inputs), "-o", str(tmp_path / "o.json")])
    assert result.exit_code == 2 and "several inputs need --output-dir" in result.stderr


def _keys_file(tmp_path, translations):
    path = tmp_path / "big.json"
    path.write_text(json.dumps({"tracks": [{"name": "arm", "times": [0, 1, 2],
                                            "rotations": [[1, 0, 0, 0]] * 3, "translations": translations}]}))
    return path


@pytest.mark.parametrize("command", ["reduce", "resample", "inspect"])
def test_keys_whose_difference_overflows_are_a_data_error(tmp_path, command):
    path = _keys_file(tmp_path, [[1e308, 0, 0], [-1e308, 0, 0], [1e308, 0, 0]])
    args = [command, path] + ([] if command == "inspect" else ["-o", tmp_path / "out.json"])
    result = run(*args)
    assert result.exit_code == 1, result.output
    assert result.stderr.splitlines() == [
        f'quatanim: error: {path}: track "arm", key 1, `translations`: expected consecutive `translations` to '
        "differ by a finite amount, got (-1e+308, 0, 0) after (1e+308, 0, 0): their difference overflows float64."
    ]
    assert not (tmp_path / "out.json").exists()


def test_keys_near_the_float64_limit_reduce_without_warnings_or_nan(tmp_path):
    # Finite differences whose Euclidean length overflows: an infinite error is over any bound.
    path = _keys_file(tmp_path, [[0, 0, 0], [1.5e308, 1.5e308, 1.5e308], [0, 0, 0]])
    result = run("reduce", path, "-o", tmp_path / "out.json")
    assert result.exit_code == 0, result.output
    assert "warning" not in result.stderr and "nan" not in result.output, result.output
    out = jsonio.read(str(tmp_path / "out.json"))
    assert out.tracks[0].translations.tolist() == [[0, 0, 0], [1.5e308] * 3, [0, 0, 0]]


def test_a_nan_error_is_over_the_bound():
    from quatanim.reduction import Tolerances, _Errors, _over
    nan, zero = np.array([np.nan, 0.0]), np.zeros(2)
    tol = Tolerances(1.0, 1.0, 1.0)
    for errors in (_Errors(nan, zero, zero), _Errors(zero, nan, zero), _Errors(zero, zero, nan)):
        assert _over(errors, tol).tolist() == [True, False]


def test_an_unmeasurable_error_is_a_data_error_naming_the_key():
    from quatanim.reduction import _check_measurable, _Errors
    other = wander(np.random.default_rng(1), 2)
    tracks = (wander(np.random.default_rng(0), 3), Track("b", other.times, other.rotations, other.translations))
    batch = keysearch.Batch.of([(t.times, t.rotations, t.translations, t.scales) for t in tracks])
    distance = np.zeros(5)
    distance[4] = np.nan
    with pytest.raises(InvalidDataError) as info:
        _check_measurable(_Errors(np.zeros(5), distance, np.zeros(5)), batch, tracks)
    assert (info.value.location.track, info.value.location.key) == ("b", 1)
