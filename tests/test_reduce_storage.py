"""quatanim reduce checks the curve as the output file holds it: glTF float32, USD per attribute type.

Every test writes the reduced file, reads it back with an independent evaluator (pygltflib's
buffers with scipy's ``Slerp`` and numpy for glTF; pxr's own value resolution ``attr.Get(time)``
for USD) and measures every input key time against the input.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from quatanim import io as qio
from quatanim.cli import main
from quatanim.errors import OutputError
from quatanim.model import Animation, Track
from quatanim.reduction import (
    DEFAULT_MAX_ANGLE, DEFAULT_MAX_DISTANCE, AuthoredCurveKeptWarning, reduce, reduce_animation, reduce_file,
)

from helpers import gltf_channels, gltf_evaluate, rotation_angle_between, shared_asset, xyzw_to_wxyz

# The independent readers interpolate as well as we do, but their last rounding is their own:
# scipy's slerp of the float32 keys stays in float64 (we measure the float32 a runtime hands out),
# and pxr's GfSlerp takes its angle and sines in float (we model them in double, then round), so
# now and then a component differs by one ulp of the type. These slacks are that rounding, far
# below what the tests catch (float32 times at 333 s are 3e-5 s apart: 1e-4 rad at 3 rad/s).
FLOAT32_SLACK = 4e-7  # radians, a few float32 ulps of a unit quaternion
HALF_SLACK = 1e-3  # radians, two half-precision ulps (2**-11) of a unit quaternion


def fast_long_track(n=20000, fps=60.0, name="fast"):
    """A rotation turning ~3 rad/s for 333 s, wobbling so that not every key is redundant, and a drift."""
    frames = np.arange(n, dtype=np.float64)
    rotvec = np.zeros((n, 3))
    rotvec[:, 2] = 0.05 * frames + 0.02 * np.sin(frames / 7)
    rotvec[:, 0] = 0.01 * np.sin(frames / 13)
    keys = Rotation.from_rotvec(rotvec).as_quat()[:, [3, 0, 1, 2]]
    translations = np.stack([0.01 * frames, 0.5 * np.sin(frames / 500), np.zeros(n)], axis=1)
    return Track(name, frames, keys, translations), fps


def write_json_input(tmp_path, track, fps):
    path = tmp_path / "in.json"
    qio.save(Animation([track], fps), str(path))
    return path


# --- glTF: an independent reading (pygltflib for the bytes, scipy and numpy for the curve) --------------


def gltf_errors(path, track, time_codes_per_second, node=None):
    """Worst rotation angle and translation distance of the file's curve for `track` at its key times."""
    channels = gltf_channels(path)
    node = track.name if node is None else node
    seconds = np.asarray(track.times) / time_codes_per_second
    worst = {}
    for gltf_path, attribute in (("rotation", "rotations"), ("translation", "translations")):
        if getattr(track, attribute) is None:
            continue
        interpolation, times, values = channels[(node, gltf_path)]
        got = gltf_evaluate(interpolation, times, values, seconds, gltf_path == "rotation")
        reference = np.asarray(getattr(track, attribute))
        errors = (rotation_angle_between(got, reference) if attribute == "rotations"
                  else np.linalg.norm(got - reference, axis=1))
        worst[attribute] = float(errors.max())
    return worst


@pytest.mark.parametrize("suffix", [".gltf", ".glb"])
def test_gltf_slerp_holds_the_bound_on_float32_times_of_a_long_fast_track(tmp_path, suffix):
    track, fps = fast_long_track()
    output = tmp_path / f"out{suffix}"
    result = reduce_file(str(write_json_input(tmp_path, track, fps)), str(output))
    worst = gltf_errors(output, track, fps)
    assert worst["rotations"] <= DEFAULT_MAX_ANGLE + FLOAT32_SLACK
    assert worst["translations"] <= DEFAULT_MAX_DISTANCE
    assert result.tracks[0].keys_out < len(track) / 1.5  # still a reduction
    assert result.tracks[0].max_angle <= DEFAULT_MAX_ANGLE


def test_the_float64_reduction_written_to_gltf_breaks_the_bound(tmp_path):
    """Why the check is needed: the float64 keys, stored as float32 seconds, overshoot by far more than the slack."""
    track, fps = fast_long_track()
    output = tmp_path / "float64.gltf"
    qio.save(reduce(Animation([track], fps)), str(output))
    assert gltf_errors(output, track, fps)["rotations"] > DEFAULT_MAX_ANGLE + 10 * FLOAT32_SLACK


def test_gltf_step_holds_the_bound_at_float32_key_times(tmp_path):
    """Times that float32 holds exactly (a glTF input's), so STEP reaches every key at its own time."""
    track, fps = fast_long_track(n=12000)
    seconds = (np.asarray(track.times) / fps).astype(np.float32).astype(np.float64)
    stepped = Track("stepped", seconds, track.rotations)
    output = tmp_path / "out.glb"
    max_angle = math.radians(0.5)
    reduce_file(str(write_json_input(tmp_path, stepped, 1.0)), str(output), method="step", max_angle=max_angle)
    assert gltf_channels(output)[("stepped", "rotation")][0] == "STEP"
    assert gltf_errors(output, stepped, 1.0)["rotations"] <= max_angle + FLOAT32_SLACK


def test_gltf_step_keys_at_sixtieths_of_a_second_hold_the_bound(tmp_path):
    """float32(1/60) > 1/60: STEP times are stored rounded down, so each key shows from its own time on."""
    track, fps = fast_long_track(n=100)
    stepped = Track("stepped", track.times, track.rotations)
    assert float(np.float32(1 / fps)) > 1 / fps
    output = tmp_path / "out.glb"
    max_angle = math.radians(0.5)
    reduce_file(str(write_json_input(tmp_path, stepped, fps)), str(output), method="step", max_angle=max_angle)
    assert gltf_errors(output, stepped, fps)["rotations"] <= max_angle + FLOAT32_SLACK
    interpolation, times, _ = gltf_channels(output)[("stepped", "rotation")]
    exact = np.round(times * fps) / fps  # the kept keys' own times
    assert interpolation == "STEP"
    assert (times <= exact).all() and (exact - times <= np.spacing(exact.astype(np.float32))).all()  # 1 ulp


def test_gltf_storage_costs_keys_only_where_rounding_needs_them():
    track, fps = fast_long_track()
    short = Track("short", track.times[:600], track.rotations[:600], track.translations[:600])
    exact, stored = (reduce_animation(Animation([t], fps), format=f) for t, f in ((track, None), (track, "gltf")))
    assert stored.keys_out > exact.keys_out  # float32 seconds at 333 s do need more keys
    # Near t = 0 float32 seconds are fine-grained: the same keys as in float64.
    assert reduce_animation(Animation([short], fps), format="glb").keys_out == reduce_animation(
        Animation([short], fps)).keys_out
    assert reduce_animation(Animation([track], fps), format="json").keys_out == exact.keys_out


def test_a_bound_finer_than_float32_seconds_is_refused_naming_the_key(tmp_path):
    track, fps = fast_long_track()
    source = write_json_input(tmp_path, track, fps)
    output = tmp_path / "out.gltf"
    result = CliRunner().invoke(main, ["reduce", str(source), "-o", str(output), "--max-angle", "0.0001"])
    assert result.exit_code == 1
    message = result.output.strip()
    assert message.startswith(f'quatanim: error: {source}: track "fast", key ')
    assert "glTF stores float32 values and seconds (float32 times near " in message
    assert "this key itself is" in message and "use a larger tolerance" in message
    assert len(message.splitlines()) == 1 and not output.exists()


def test_library_reduce_takes_the_target_format():
    track, fps = fast_long_track(n=20000)
    with pytest.raises(OutputError, match="this key itself is"):
        reduce(Animation([track], fps), max_angle=math.radians(1e-4), format="gltf")
    reduced = reduce(Animation([track], fps), max_angle=math.radians(1e-4))  # float64: holds
    assert len(reduced.tracks[0]) < len(track)
    with pytest.raises(Exception, match="format"):
        reduce(Animation([track], fps), format="nosuch")


def test_cmu_clips_reduced_to_gltf_hold_the_bound(tmp_path):
    clip = shared_asset("bvh", "cmu_002_01.bvh")
    animation = qio.load(str(clip))
    output = tmp_path / "cmu.glb"
    reduce_file(str(clip), str(output))
    channels = gltf_channels(output)
    nodes = {name for name, _ in channels}
    checked = 0
    for track in animation.tracks:
        node = track.name if track.name in nodes else track.name.rsplit("/", 1)[-1]
        worst = gltf_errors(output, track, animation.time_codes_per_second, node)
        assert worst["rotations"] <= DEFAULT_MAX_ANGLE + FLOAT32_SLACK, track.name
        assert worst.get("translations", 0.0) <= DEFAULT_MAX_DISTANCE, track.name
        checked += 1
    assert checked == len(animation.tracks) > 10


# --- USD: pxr resolves the values --------------------------------------------------------------------


def usd_source(tmp_path, orient_type, translate_type="float3", n=400, speed=0.05, name="src.usda"):
    """A prim with orient and translate samples of the given precisions, one per time code at 60 per second."""
    from pxr import Gf, Usd, UsdGeom

    track, _ = fast_long_track(n=n)
    path = tmp_path / name
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(60)
    xform = UsdGeom.Xform.Define(stage, "/Root/Arm")
    orient = xform.AddOrientOp(UsdGeom.XformOp.PrecisionFloat if orient_type == "quatf"
                               else UsdGeom.XformOp.PrecisionHalf)
    translate = xform.AddTranslateOp(UsdGeom.XformOp.PrecisionFloat if translate_type == "float3"
                                     else UsdGeom.XformOp.PrecisionDouble)
    quat_type = Gf.Quatf if orient_type == "quatf" else Gf.Quath
    rotations = Rotation.from_rotvec(Rotation.from_quat(track.rotations[:, [1, 2, 3, 0]]).as_rotvec()
                                     * speed / 0.05).as_quat()
    for frame, (q, t) in enumerate(zip(rotations, track.translations, strict=True)):
        orient.Set(quat_type(float(q[3]), float(q[0]), float(q[1]), float(q[2])), frame)
        translate.Set(Gf.Vec3d(*map(float, t)) if translate_type == "double3" else Gf.Vec3f(*map(float, t)), frame)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(n - 1)
    stage.GetRootLayer().Save()
    assert str(orient.GetAttr().GetTypeName()) == orient_type
    return path, n


def usd_values(path, prim, attr, times):
    """Values resolved by pxr at `times` (time codes): quaternions w first, as float64."""
    from pxr import Usd

    stage = Usd.Stage.Open(str(path))  # held: a prim of a collected stage has expired
    attribute = stage.GetPrimAtPath(prim).GetAttribute(attr)
    values = [attribute.Get(float(t)) for t in times]
    if hasattr(values[0], "GetReal"):
        return np.array([[q.GetReal(), *q.GetImaginary()] for q in values], dtype=np.float64)
    return np.array([list(v) for v in values], dtype=np.float64)


def usd_errors(source, output, n):
    times = np.arange(n, dtype=np.float64)
    got, want = (usd_values(p, "/Root/Arm", "xformOp:orient", times) for p in (output, source))
    got /= np.linalg.norm(got, axis=1, keepdims=True)
    want /= np.linalg.norm(want, axis=1, keepdims=True)
    moved = (usd_values(p, "/Root/Arm", "xformOp:translate", times) for p in (output, source))
    return float(rotation_angle_between(got, want).max()), float(np.linalg.norm(np.subtract(*moved), axis=1).max())


@pytest.mark.parametrize("suffix", [".usda", ".usdc"])
def test_usd_quatf_and_float3_hold_the_bound_as_pxr_resolves_them(tmp_path, suffix):
    source, n = usd_source(tmp_path, "quatf")
    output = tmp_path / f"out{suffix}"
    result = reduce_file(str(source), str(output))
    angle, distance = usd_errors(source, output, n)
    assert angle <= DEFAULT_MAX_ANGLE + FLOAT32_SLACK
    assert distance <= DEFAULT_MAX_DISTANCE
    assert result.keys_out < result.keys_in
    assert usd_values(output, "/Root/Arm", "xformOp:orient", [0.0]).shape == (1, 4)


def test_usd_quath_is_refused_at_a_bound_finer_than_half_precision(tmp_path):
    source, _ = usd_source(tmp_path, "quath", "double3")
    output = tmp_path / "out.usda"
    result = CliRunner().invoke(main, ["reduce", str(source), "-o", str(output)])
    assert result.exit_code == 1
    message = result.output.strip()
    assert message.startswith(f"quatanim: error: {source}: track ")
    assert "USD stores rotations as quath and times as double time codes: this key itself is " in message
    assert "use a larger tolerance" in message and len(message.splitlines()) == 1 and not output.exists()


def test_usd_quath_at_a_coarse_bound_holds_it(tmp_path):
    source, n = usd_source(tmp_path, "quath", "double3", speed=0.01)
    output = tmp_path / "out.usdc"
    max_angle = math.radians(1.0)
    result = reduce_file(str(source), str(output), max_angle=max_angle)
    angle, distance = usd_errors(source, output, n)
    assert angle <= max_angle + HALF_SLACK
    assert distance <= DEFAULT_MAX_DISTANCE
    assert result.keys_out < result.keys_in


def test_cmu_clip_reduced_to_a_usd_skeleton_holds_the_bound(tmp_path):
    """BVH into a new SkelAnimation: quatf[] and float3[] on the union of every joint's kept times."""
    from pxr import Usd, UsdSkel

    clip = shared_asset("bvh", "cmu_002_01.bvh")
    animation = qio.load(str(clip))
    output = tmp_path / "cmu.usda"
    reduce_file(str(clip), str(output))
    stage = Usd.Stage.Open(str(output))
    anim = next(UsdSkel.Animation(p) for p in stage.Traverse() if p.IsA(UsdSkel.Animation))
    names = list(anim.GetPrim().GetCustomData()["quatanim:trackNames"])
    column = {name: index for index, name in enumerate(names)}
    rotations = anim.GetRotationsAttr()
    translations = anim.GetTranslationsAttr()
    times = np.asarray(animation.tracks[0].times)
    got_rotations = np.array([[[q.GetReal(), *q.GetImaginary()] for q in rotations.Get(float(t))] for t in times])
    got_translations = np.array([np.array(translations.Get(float(t)), dtype=np.float64) for t in times])
    for track in animation.tracks:
        assert np.array_equal(track.times, times)
        got = got_rotations[:, column[track.name]]
        got /= np.linalg.norm(got, axis=1, keepdims=True)
        assert rotation_angle_between(got, track.rotations).max() <= DEFAULT_MAX_ANGLE + FLOAT32_SLACK, track.name
        if track.translations is not None:
            distance = np.linalg.norm(got_translations[:, column[track.name]] - track.translations, axis=1)
            assert distance.max() <= DEFAULT_MAX_DISTANCE, track.name


def skeleton_with_scales(n=2000):
    """One joint whose scales wander in [0.7, 1.3]: a new SkelAnimation stores them as half3[]."""
    from quatanim.model import Hierarchy, Joint

    frames = np.arange(n, dtype=np.float64)
    scales = 1.0 + np.stack([0.3 * np.sin(frames / 150), 0.2 * np.cos(frames / 90), 0.1 * np.sin(frames / 40)], axis=1)
    track = Track("root", frames, np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)), scales=scales)
    return Animation([track], 60.0, source={"hierarchy": Hierarchy((Joint("root", -1, track="root"),))})


def skeleton_scale_error(path, track):
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(str(path))
    anim = next(UsdSkel.Animation(p) for p in stage.Traverse() if p.IsA(UsdSkel.Animation))
    assert str(anim.GetScalesAttr().GetTypeName()) == "half3[]"
    got = np.array([np.array(anim.GetScalesAttr().Get(float(t)), dtype=np.float64)[0] for t in track.times])
    return float(np.abs(got - track.scales).max())


@pytest.mark.parametrize("target", [None, "usd"])
def test_half_scales_of_a_new_skeleton_hold_the_bound_only_when_checked_as_stored(tmp_path, target):
    """pxr resolves half3 by GfLerp in half precision: the float64 keys overshoot by half an ulp and more."""
    animation = skeleton_with_scales()
    max_scale = 2e-3
    output = tmp_path / "skel.usda"
    qio.save(reduce(animation, max_scale=max_scale, format=target), str(output))
    error = skeleton_scale_error(output, animation.tracks[0])
    if target is None:
        assert error > 1.2 * max_scale  # what an independent check finds without the stored curve
    else:
        assert error <= max_scale


def test_the_model_of_pxr_value_resolution_matches_pxr():
    """quatanim.io.usd.resolution against UsdAttribute::Get between samples: to an ulp of the type."""
    from pxr import Gf, Sdf, Usd

    from quatanim.io.usd.resolution import resolve

    rng = np.random.default_rng(3)
    n = 300
    stage = Usd.Stage.CreateInMemory()
    prim = stage.DefinePrim("/a")
    times = np.sort(rng.uniform(-1, n, 3000))
    for type_name, make, dtype, slack in (("quatf", Gf.Quatf, np.float32, 1e-7), ("quath", Gf.Quath, np.float16, 5e-4),
                                          ("quatd", Gf.Quatd, np.float64, 1e-15)):
        attr = prim.CreateAttribute(f"q_{type_name}", Sdf.ValueTypeNames.Find(type_name))
        steps = rng.normal(size=(n, 3)) * rng.choice([0.001, 0.05, 0.5], size=(n, 1))  # lerp, slerp, far apart
        raw = (Rotation.from_rotvec(np.cumsum(steps, axis=0)).as_quat() * rng.choice([-1, 1], size=(n, 1)))
        raw = raw.astype(dtype).astype(np.float64)
        for frame, q in enumerate(raw):
            attr.Set(make(float(q[3]), float(q[0]), float(q[1]), float(q[2])), float(frame))
        track = Track("t", np.arange(n, dtype=np.float64), xyzw_to_wxyz(raw),
                      source={"resolves": {"rotations": np.dtype(dtype).name}, "usd_values": {"rotations": raw}})
        mine = resolve(track, times)["rotations"]
        got = np.array([[q.GetReal(), *q.GetImaginary()] for q in (attr.Get(float(t)) for t in times)])
        got /= np.linalg.norm(got, axis=1, keepdims=True)
        assert np.minimum(np.abs(mine - got).max(axis=1), np.abs(mine + got).max(axis=1)).max() <= slack, type_name
    for type_name, make, dtype in (("half3", Gf.Vec3h, np.float16), ("float3", Gf.Vec3f, np.float32)):
        attr = prim.CreateAttribute(f"v_{type_name}", Sdf.ValueTypeNames.Find(type_name))
        raw = np.cumsum(rng.normal(size=(n, 3)), axis=0).astype(dtype).astype(np.float64)
        for frame, v in enumerate(raw):
            attr.Set(make(*map(float, v)), float(frame))
        track = Track("t", np.arange(n, dtype=np.float64), translations=raw,
                      source={"resolves": {"translations": np.dtype(dtype).name}, "usd_values": {"translations": raw}})
        got = np.array([list(attr.Get(float(t))) for t in times], dtype=np.float64)
        ulp = np.spacing(np.abs(got).astype(dtype)).astype(np.float64)
        assert (np.abs(resolve(track, times)["translations"] - got) <= ulp).all(), type_name


def euler_source(tmp_path, n=600):
    """A prim with xformOp:rotateXYZ (float3 degrees), turning fast about a wandering axis, one sample per frame."""
    from pxr import Gf, Usd, UsdGeom

    frames = np.arange(n, dtype=np.float64)
    angles = np.stack([40 * np.sin(frames / 37), 25 * np.sin(frames / 23 + 1), 3.0 * frames], axis=1)
    path = tmp_path / "euler.usda"
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(60)
    op = UsdGeom.Xform.Define(stage, "/Root/Arm").AddRotateXYZOp(UsdGeom.XformOp.PrecisionFloat)
    for frame, a in enumerate(angles):
        op.Set(Gf.Vec3f(*map(float, a)), float(frame))
    stage.GetRootLayer().Save()
    return path, frames


def local_rotations(path, times):
    """The prim's local rotation matrices as pxr computes them from its xformOps at `times` (scipy Rotations)."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    xform = UsdGeom.Xformable(stage.GetPrimAtPath("/Root/Arm"))
    matrices = np.array([np.array(xform.GetLocalTransformation(float(t)), dtype=np.float64)[:3, :3] for t in times])
    return Rotation.from_matrix(np.transpose(matrices, (0, 2, 1)))  # USD's row vectors


@pytest.mark.parametrize("checked", [False, True])
def test_an_euler_op_holds_the_bound_as_usd_interpolates_its_angles(tmp_path, checked):
    """USD interpolates rotateXYZ's angles linearly, not the rotation by slerp: such a track is kept as authored
    (every key, its angles written back), with or without the stored check."""
    source, frames = euler_source(tmp_path)
    output = tmp_path / "out.usda"
    max_angle = math.radians(0.05)
    with pytest.warns(AuthoredCurveKeptWarning, match="rotateXYZ"):
        if checked:
            reduce_file(str(source), str(output), max_angle=max_angle)
        else:
            qio.save(reduce(qio.load(str(source)), max_angle=max_angle), str(output))
    error = (local_rotations(output, frames) * local_rotations(source, frames).inv()).magnitude().max()
    assert error <= max_angle + FLOAT32_SLACK


@pytest.mark.parametrize("asset", ["RiggedFigure.glb", "RiggedSimple.gltf"])
def test_a_gltf_asset_reduced_into_itself_holds_the_bound(tmp_path, asset):
    """glTF into glTF: the asset is rewritten with new samplers; its float32 key times are checked exactly."""
    source = shared_asset("gltf", asset)
    animation = qio.load(str(source))
    output = tmp_path / f"out{source.suffix}"
    reduce_file(str(source), str(output), max_angle=math.radians(0.001))
    for track in animation.tracks:  # the rewrite keeps the asset's nodes: the reader's record names the node
        worst = gltf_errors(output, track, animation.time_codes_per_second, track.source["gltf"].node)
        assert worst.get("rotations", 0.0) <= math.radians(0.001) + FLOAT32_SLACK, track.name
        assert worst.get("translations", 0.0) <= DEFAULT_MAX_DISTANCE, track.name
