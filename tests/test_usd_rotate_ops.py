"""USD rotate ops (rotateX/Y/Z, rotateXYZ ... rotateZYX) resampled as USD evaluates them.

USD interpolates an op's angles linearly between time samples and only then
builds the rotation, so a turntable keyed 0 -> 360 turns once, 0 -> 270 turns
+270 degrees, and rotateXYZ (0,0,0) -> (30,40,50) is not the slerp of its ends.
The reference is pxr itself: ``UsdGeom.Xformable.GetLocalTransformation(t)``
of the input, at every output time.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from click.testing import CliRunner

pxr = pytest.importorskip("pxr")
from pxr import Gf, Sdf, Usd, UsdGeom  # noqa: E402

import quatanim  # noqa: E402
from quatanim import io as qio  # noqa: E402
from quatanim.cli import main  # noqa: E402
from quatanim.io import usd as qusd  # noqa: E402
from quatanim.reduction import AuthoredCurveKeptWarning, reduce  # noqa: E402

from helpers import rotation_angle_between  # noqa: E402

AXIS_OPS = ("X", "Y", "Z")
EULER_OPS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
PRECISIONS = {"float": UsdGeom.XformOp.PrecisionFloat, "double": UsdGeom.XformOp.PrecisionDouble,
              "half": UsdGeom.XformOp.PrecisionHalf}
VEC3 = {"float": Gf.Vec3f, "double": Gf.Vec3d, "half": Gf.Vec3h}
#: Radians: pxr composes in double from the op's value, quatanim from the same value in float64.
TOLERANCE = 1e-9
#: Radians: between grid times a float op interpolates the float-rounded grid angles (up to ~2000 degrees).
FLOAT_ANGLES = 5e-6


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def local_matrices(path, prim, times):
    """pxr's local transformation of `prim` at `times`, (M, 4, 4) row-vector matrices."""
    stage = Usd.Stage.Open(str(path))
    xformable = UsdGeom.Xformable(stage.GetPrimAtPath(prim))
    return np.array([np.array(xformable.GetLocalTransformation(float(t)), dtype=np.float64) for t in times])


def matrix_quats(matrices):
    """Unit quaternions (w, x, y, z) of the rotation part of row-vector matrices, by Gf."""
    out = []
    for m in matrices:
        q = Gf.Matrix4d(m.tolist()).ExtractRotationQuat()
        out.append([q.GetReal(), *q.GetImaginary()])
    return np.array(out)


def add_rotate(xformable, op, precision, suffix=""):
    kind = getattr(UsdGeom.XformOp, f"TypeRotate{op}")
    return xformable.AddXformOp(kind, PRECISIONS[precision], suffix)


def key_values(rng, op, n):
    """Angles with multi-turn steps (up to 400 degrees between keys), degrees."""
    steps = rng.uniform(-400, 400, size=(n, 3) if len(op) == 3 else n)
    return np.cumsum(steps, axis=0)


def rotate_stage(tmp_path, op, precision, suffix="", n=4, seed=0):
    """One prim animating one rotate op; keys at 0, 10, 30, ... with big, multi-turn steps."""
    rng = np.random.default_rng(seed)
    path = tmp_path / f"rot_{op}_{precision}.usda"
    stage = Usd.Stage.CreateNew(str(path))
    xf = UsdGeom.Xform.Define(stage, "/Root/Obj")
    rotate = add_rotate(xf, op, precision, suffix)
    values = key_values(rng, op, n)
    times = np.concatenate([[0.0], np.cumsum(rng.choice([10.0, 20.0, 30.0], size=n - 1))])
    for t, v in zip(times, values, strict=True):
        rotate.Set(VEC3[precision](*map(float, v)) if len(op) == 3 else float(v), float(t))
    stage.GetRootLayer().Save()
    return path, times


def resampled_json(tmp_path, source, *flags):
    out = tmp_path / "out.json"
    result = run("resample", source, "-o", out, *flags)
    assert result.exit_code == 0, result.output
    return quatanim.load(str(out))


@pytest.mark.parametrize("precision", ["float", "double", "half"])
@pytest.mark.parametrize("op", AXIS_OPS + EULER_OPS)
@pytest.mark.parametrize("step", ["7", "0.5"])
def test_resampled_rotate_op_is_usds_curve_at_every_grid_time(tmp_path, op, precision, step):
    source, times = rotate_stage(tmp_path, op, precision)
    baked = resampled_json(tmp_path, source, "--step", step)
    track = baked.tracks[0]
    assert (track.times[0], track.times[-1]) == (times[0], times[-1])
    reference = matrix_quats(local_matrices(source, "/Root/Obj", track.times))
    assert rotation_angle_between(track.rotations, reference).max() <= TOLERANCE
    assert (np.einsum("ij,ij->i", track.rotations[1:], track.rotations[:-1]) >= 0).all()  # sign-continuous


@pytest.mark.parametrize("op", ["Y", "XYZ", "ZXY"])
def test_usd_output_evaluates_as_the_input_at_and_between_grid_times(tmp_path, op):
    """The angles are written on the op (not recomputed from quaternions): past half a turn per sample survives."""
    source, times = rotate_stage(tmp_path, op, "float", suffix="tilt")
    out = tmp_path / "out.usda"
    assert run("resample", source, "-o", out, "--step", "10").exit_code == 0
    grid = np.arange(times[0], times[-1] + 1e-9, 10.0)  # every key time is on it
    dense = np.linspace(times[0], times[-1], 301)
    for at in (grid, dense):
        ours = local_matrices(out, "/Root/Obj", at)
        theirs = local_matrices(source, "/Root/Obj", at)
        assert rotation_angle_between(matrix_quats(ours), matrix_quats(theirs)).max() <= FLOAT_ANGLES


def test_turntable_turns_once_and_270_turns_the_authored_way(tmp_path):
    for end, step in ((360, "25"), (270, "25"), (720, "50")):
        path = tmp_path / f"tt{end}.usda"
        path.write_text("#usda 1.0\n(\n startTimeCode = 0\n endTimeCode = 100\n)\n"
                        f'def Xform "T"\n{{\n float xformOp:rotateY.timeSamples = {{ 0: 0, 100: {end} }}\n'
                        ' uniform token[] xformOpOrder = ["xformOp:rotateY"]\n}\n')
        track = resampled_json(tmp_path, path, "--step", step).tracks[0]
        expected = end * track.times / 100  # degrees about +y, independent closed form
        half = np.radians(expected) / 2
        closed = np.stack([np.cos(half), 0 * half, np.sin(half), 0 * half], axis=1)
        assert rotation_angle_between(track.rotations, closed).max() <= 1e-6
        out = tmp_path / f"tt{end}_out.usda"
        assert run("resample", path, "-o", out, "--step", step).exit_code == 0
        stage = Usd.Stage.Open(str(out))
        written = stage.GetAttributeAtPath("/T.xformOp:rotateY")
        np.testing.assert_allclose([written.Get(float(t)) for t in track.times], expected, atol=1e-4)


def test_several_ops_on_one_prim_with_inverse_pivot_match_usd(tmp_path):
    """translate, pivot, rotateX:tilt, rotateZYX, orient:aim, scale, !invert!pivot: the whole local matrix."""
    path = tmp_path / "mixed.usda"
    stage = Usd.Stage.CreateNew(str(path))
    xf = UsdGeom.Xform.Define(stage, "/Root/Rig")
    translate = xf.AddTranslateOp()
    pivot = xf.AddTranslateOp(UsdGeom.XformOp.PrecisionFloat, "pivot")
    tilt = xf.AddRotateXOp(UsdGeom.XformOp.PrecisionFloat, "tilt")
    zyx = xf.AddRotateZYXOp(UsdGeom.XformOp.PrecisionDouble)
    orient = xf.AddOrientOp(UsdGeom.XformOp.PrecisionFloat, "aim")
    scale = xf.AddScaleOp()
    xf.AddTranslateOp(UsdGeom.XformOp.PrecisionFloat, "pivot", isInverseOp=True)
    rng = np.random.default_rng(3)
    for t in (0.0, 12.0, 30.0, 48.0):
        translate.Set(Gf.Vec3d(*rng.normal(size=3)), t)
        zyx.Set(Gf.Vec3d(*rng.uniform(-500, 500, 3)), t)
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        orient.Set(Gf.Quatf(*map(float, q)), t)
        scale.Set(Gf.Vec3f(*rng.uniform(0.5, 2, 3)), t)
    for t in (0.0, 20.0, 48.0):
        tilt.Set(float(rng.uniform(-720, 720)), t)
        pivot.Set(Gf.Vec3f(*map(float, rng.normal(size=3))), t)
    stage.GetRootLayer().Save()
    grid = np.arange(0.0, 48.0 + 1e-9, 0.75)
    for suffix in (".usda", ".usdc"):
        out = tmp_path / f"mixed_out{suffix}"
        assert run("resample", path, "-o", out, "--step", "0.75").exit_code == 0
        ours, theirs = local_matrices(out, "/Root/Rig", grid), local_matrices(path, "/Root/Rig", grid)
        np.testing.assert_allclose(ours, theirs, atol=2e-5)
    # and each track by itself, in memory, against the op's own transform
    baked = resampled_json(tmp_path, path, "--step", "0.75")
    source = Usd.Stage.Open(str(path))
    for name, attr in (("/Root/Rig:tilt", "xformOp:rotateX:tilt"), ("/Root/Rig", "xformOp:rotateZYX"),
                       ("/Root/Rig:aim", "xformOp:orient:aim")):
        op = UsdGeom.XformOp(source.GetPrimAtPath("/Root/Rig").GetAttribute(attr))
        reference = matrix_quats(np.array([np.array(op.GetOpTransform(float(t))) for t in grid]))
        tolerance = 2e-6 if "orient" in attr else TOLERANCE  # quatf slerp is float arithmetic in pxr
        assert rotation_angle_between(baked[name].rotations, reference).max() <= tolerance, name


def test_override_layer_evaluates_as_the_input(tmp_path):
    source, times = rotate_stage(tmp_path, "YZX", "float", n=5, seed=5)
    out = tmp_path / "over.usda"
    assert run("resample", source, "-o", out, "--override", "--step", "2.5").exit_code == 0
    grid = np.arange(times[0], times[-1] + 1e-9, 2.5)
    ours, theirs = local_matrices(out, "/Root/Obj", grid), local_matrices(source, "/Root/Obj", grid)
    assert rotation_angle_between(matrix_quats(ours), matrix_quats(theirs)).max() <= FLOAT_ANGLES


@pytest.mark.parametrize("extrapolate", ["hold", "cycle"])
def test_grid_past_the_keys(tmp_path, extrapolate):
    source, times = rotate_stage(tmp_path, "Z", "double", n=3, seed=7)
    span = times[-1] - times[0]
    baked = resampled_json(tmp_path, source, "--step", "2", "--start", times[0] - span / 2,
                           "--end", times[-1] + span / 2, "--extrapolate", extrapolate)
    track = baked.tracks[0]
    at = track.times
    if extrapolate == "cycle":
        at = times[0] + np.mod(at - times[0], span)
        at[track.times == times[-1]] = times[-1]
    reference = matrix_quats(local_matrices(source, "/Root/Obj", at))  # USD itself holds its end keys
    assert rotation_angle_between(track.rotations, reference).max() <= TOLERANCE


def test_keys_of_other_ops_split_the_angle_curve_where_usd_does(tmp_path):
    """rotateY keyed at 0 and 100, translate at 0, 50, 100: USD's angle at 50 is 360, and 180 at 25."""
    path = tmp_path / "union.usda"
    path.write_text('#usda 1.0\ndef Xform "T"\n{\n float xformOp:rotateY.timeSamples = { 0: 0, 100: 720 }\n'
                    ' double3 xformOp:translate.timeSamples = { 0: (0, 0, 0), 50: (1, 0, 0), 100: (0, 0, 0) }\n'
                    ' uniform token[] xformOpOrder = ["xformOp:translate", "xformOp:rotateY"]\n}\n')
    track = resampled_json(tmp_path, path, "--step", "5").tracks[0]
    reference = matrix_quats(local_matrices(path, "/T", track.times))
    assert rotation_angle_between(track.rotations, reference).max() <= TOLERANCE


def test_library_resample_of_the_adapter(tmp_path):
    source, times = rotate_stage(tmp_path, "XZY", "half", seed=11)
    animation = qio.load(str(source))
    grid = np.linspace(times[0], times[-1], 97)
    track = qusd.resample(animation, times=grid).tracks[0]
    reference = matrix_quats(local_matrices(source, "/Root/Obj", grid))
    assert rotation_angle_between(track.rotations, reference).max() <= TOLERANCE
    assert qusd.resamples(animation) and not qusd.resamples(animation.resample(times=grid))


def test_inspect_calls_a_turntable_a_turn_not_static(tmp_path):
    path = tmp_path / "tt.usda"
    path.write_text('#usda 1.0\ndef Xform "T"\n{\n float xformOp:rotateY.timeSamples = { 0: 0, 100: 360 }\n'
                    ' uniform token[] xformOpOrder = ["xformOp:rotateY"]\n}\n')
    result = run("inspect", path, "--json")
    assert result.exit_code == 0, result.output
    track = json.loads(result.output)["tracks"][0]
    assert track["rotation_curve"] == "USD xformOp:rotateY angles, interpolated linearly"
    assert track["largest_step"]["degrees"] == pytest.approx(360.0, abs=1e-6)
    assert [w["code"] for w in track["warnings"]] == []  # no hold, no sign flip, no ambiguous half turn
    text = run("inspect", path).output
    assert "static" not in text and "rotation curve: USD xformOp:rotateY" in text


def test_inspect_sees_a_hold_of_the_angles(tmp_path):
    path = tmp_path / "hold.usda"
    path.write_text('#usda 1.0\ndef Xform "T"\n{\n float xformOp:rotateX.timeSamples = { 0: 10, 5: 10, 9: 370 }\n'
                    ' uniform token[] xformOpOrder = ["xformOp:rotateX"]\n}\n')
    track = json.loads(run("inspect", path, "--json").output)["tracks"][0]
    assert [(w["code"], w["keys"]) for w in track["warnings"]] == [("hold", [0, 1])]


@pytest.mark.parametrize("suffix", [".usda", ".json"])
def test_reduce_keeps_a_rotate_op_as_authored(tmp_path, suffix):
    source, times = rotate_stage(tmp_path, "XYZ", "float", n=6, seed=13)
    out = tmp_path / f"red{suffix}"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = run("reduce", source, "-o", out)
    assert result.exit_code == 0, result.output
    assert "kept" in result.output and "xformOp:rotateXYZ angles" in result.output
    if suffix == ".usda":
        dense = np.linspace(times[0], times[-1], 211)
        ours, theirs = local_matrices(out, "/Root/Obj", dense), local_matrices(source, "/Root/Obj", dense)
        assert rotation_angle_between(matrix_quats(ours), matrix_quats(theirs)).max() <= FLOAT_ANGLES
    else:
        np.testing.assert_array_equal(quatanim.load(str(out)).tracks[0].times, times)
    with pytest.warns(AuthoredCurveKeptWarning, match="rotateXYZ"):
        kept = reduce(qio.load(str(source)))
    assert len(kept.tracks[0]) == len(times)
    del caught


def test_rotate_op_track_pickles(tmp_path):
    import pickle

    source, _ = rotate_stage(tmp_path, "Y", "float")
    animation = qio.load(str(source))
    again = pickle.loads(pickle.dumps(animation))
    assert again.tracks[0].source["usd_angles"].describes(again.tracks[0])
    np.testing.assert_array_equal(again.tracks[0].source["usd_angles"].values,
                                  animation.tracks[0].source["usd_angles"].values)


def test_sdf_value_types_are_the_ops_own(tmp_path):
    """The written op keeps the input's value type (half stays half)."""
    source, _ = rotate_stage(tmp_path, "ZYX", "half")
    out = tmp_path / "out.usda"
    assert run("resample", source, "-o", out, "--step", "5").exit_code == 0
    layer = Sdf.Layer.FindOrOpen(str(out))
    attr = layer.GetAttributeAtPath("/Root/Obj.xformOp:rotateZYX")
    assert str(attr.typeName) == "half3"


@pytest.mark.parametrize("type_name", ["half", "float", "double", "half3", "float3", "double3"])
def test_angle_interpolation_rounds_as_pxr(type_name):
    """gf_lerp (the model of USD's lerp in the value's own precision) against Usd.Attribute.Get, bit for bit."""
    from quatanim.io.usd.resolution import gf_lerp
    from quatanim.io.usd.vt import numpy_dtype

    rng = np.random.default_rng(17)
    dtype = numpy_dtype(type_name)
    stage = Usd.Stage.CreateInMemory()
    attr = stage.DefinePrim("/P").CreateAttribute("a", Sdf.ValueTypeNames.Find(type_name))
    vector = type_name.endswith("3")
    keys = np.cumsum(rng.choice([3.3, 7.0, 10.0, 20.0], 200))
    values = np.clip(np.cumsum(rng.uniform(-400, 400, (200, 3) if vector else 200), axis=0), -6e4, 6e4)
    values = values.astype(dtype).astype(np.float64)
    make = {"half3": Gf.Vec3h, "float3": Gf.Vec3f, "double3": Gf.Vec3d}.get(type_name, float)
    for t, v in zip(keys, values, strict=True):
        attr.Set(make(*map(float, v)) if vector else float(v), float(t))
    at = np.sort(rng.uniform(keys[0], keys[-1], 3000))
    got = np.array([list(attr.Get(float(t))) if vector else attr.Get(float(t)) for t in at], dtype=np.float64)
    lower = np.searchsorted(keys, at, side="right") - 1
    upper = np.minimum(lower + 1, len(keys) - 1)
    u = (at - keys[lower]) / (keys[upper] - keys[lower])
    ours = gf_lerp(values[lower], values[upper], u[:, None] if vector else u, dtype)
    np.testing.assert_array_equal(ours, got)


@pytest.mark.parametrize(("end", "expected"), [("(0, 0, 720)", 720.0), ("(30, 40, 50)", None), ("(400, -300, 90)", None)])
def test_inspect_measures_an_euler_ops_turn_along_its_curve(tmp_path, end, expected):
    """The step is the length of USD's curve: scipy's rotations of the lerped angles, 20000 parts."""
    from scipy.spatial.transform import Rotation

    path = tmp_path / "e.usda"
    path.write_text('#usda 1.0\ndef Xform "T"\n{\n double3 xformOp:rotateXYZ.timeSamples = '
                    f'{{ 0: (0, 0, 0), 10: {end} }}\n uniform token[] xformOpOrder = ["xformOp:rotateXYZ"]\n}}\n')
    track = json.loads(run("inspect", path, "--json").output)["tracks"][0]
    if expected is None:
        angles = np.linspace(0, 1, 20001)[:, None] * np.array(eval(end), dtype=float)
        path_rotations = Rotation.from_euler("xyz", angles, degrees=True)  # rotateXYZ: extrinsic x, then y, z
        expected = np.degrees((path_rotations[1:] * path_rotations[:-1].inv()).magnitude().sum())
    assert track["largest_step"]["degrees"] == pytest.approx(expected, rel=2e-3)


SPIN = ('#usda 1.0\ndef Xform "A"\n{\n float xformOp:rotateY.timeSamples = { 0: 0, 1: 900, 2: 1000 }\n'
        ' uniform token[] xformOpOrder = ["xformOp:rotateY"]\n}\n')


def written_angles(path):
    stage = Usd.Stage.Open(str(path))
    attribute = stage.GetPrimAtPath("/A").GetAttribute("xformOp:rotateY")
    return {t: attribute.Get(t) for t in attribute.GetTimeSamples()}


def test_cycle_inside_the_keys_writes_usds_own_angles_and_whole_turns_past_them(tmp_path):
    # Within the keys a cycled grid is the held one (900 degrees from t 0 to 1 stay 900, not 180); each repetition
    # past them adds the whole turns nearest to the span's change (1000 -> 1080), so the pose matches the folded
    # input at every grid time and the angles turn on across each wrap.
    source = tmp_path / "spin.usda"
    source.write_text(SPIN)
    held, cycled = tmp_path / "held.usda", tmp_path / "cycled.usda"
    assert run("resample", source, "-o", held, "--step", "0.5", "--extrapolate", "hold").exit_code == 0
    result = run("resample", source, "-o", cycled, "--step", "0.5", "--start", "-1", "--end", "5",
                 "--extrapolate", "cycle")
    assert result.exit_code == 0, result.output
    angles = written_angles(cycled)
    assert {t: angles[t] for t in written_angles(held)} == written_angles(held)
    assert written_angles(held) == {0.0: 0.0, 0.5: 450.0, 1.0: 900.0, 1.5: 950.0, 2.0: 1000.0}
    for t, angle in angles.items():
        folded = t if 0 <= t <= 2 else float(np.mod(t, 2.0))
        expected = written_angles(held)[folded] + 1080.0 * ((t - folded) / 2.0)
        assert angle == pytest.approx(expected, abs=1e-9)
    times = sorted(angles)
    reference = matrix_quats(local_matrices(source, "/A", [t if 0 <= t <= 2 else np.mod(t, 2.0) for t in times]))
    assert rotation_angle_between(matrix_quats(local_matrices(cycled, "/A", times)), reference).max() <= FLOAT_ANGLES


def test_the_angle_record_copies_the_grid_it_is_given(tmp_path):
    source = tmp_path / "spin.usda"
    source.write_text(SPIN)
    record = quatanim.load(str(source)).tracks[0].source["usd_angles"]
    grid = np.array([0.0, 0.5, 1.0])
    sampled = record.at(grid, "cycle")
    assert grid.flags.writeable and sampled.times is not grid
    grid[0] = 7.0
    assert sampled.times[0] == 0.0


def baked_turntable(path, step_degrees, keys=241):
    values = ", ".join(f"{t}: {t * step_degrees!r}" for t in range(keys))
    path.write_text(f'#usda 1.0\n(\n startTimeCode = 0\n endTimeCode = {keys - 1}\n)\ndef Xform "T"\n{{\n'
                    f' float xformOp:rotateY.timeSamples = {{ {values} }}\n'
                    ' uniform token[] xformOpOrder = ["xformOp:rotateY"]\n}\n')
    return path


@pytest.mark.parametrize("suffix", [".usda", ".json"])
def test_a_single_axis_op_under_half_a_turn_per_key_is_reduced_within_the_bound(tmp_path, suffix):
    # Turning about one axis, slerp between keys under half a turn apart is USD's angle lerp: a baked rotateY
    # (what resample writes) reduces like any slerp curve, and USD plays the reduced file within the bound.
    source = baked_turntable(tmp_path / "tt.usda", 1.5)
    out = tmp_path / f"red{suffix}"
    result = run("reduce", source, "-o", out, "--max-angle", "0.01")
    assert result.exit_code == 0, result.output
    assert "241 -> 5 keys" in result.output and "kept" not in result.output
    keys = np.arange(241.0)
    if suffix == ".usda":
        ours = matrix_quats(local_matrices(out, "/T", keys))
    else:
        track = quatanim.load(str(out)).tracks[0]
        ours = track.sample(keys).rotations
    theirs = matrix_quats(local_matrices(source, "/T", keys))
    assert rotation_angle_between(ours, theirs).max() <= np.radians(0.01)


def test_a_single_axis_op_with_a_step_of_half_a_turn_or_more_is_kept(tmp_path):
    source = baked_turntable(tmp_path / "fast.usda", 200.0, keys=6)
    result = run("reduce", source, "-o", tmp_path / "red.usda")
    assert result.exit_code == 0, result.output
    assert 'track "/T": 6 keys, kept as authored: USD xformOp:rotateY angles, interpolated linearly' in result.output


def test_reduce_into_gltf_says_it_keeps_a_rotate_op_with_every_key(tmp_path):
    source = tmp_path / "spin.usda"
    source.write_text(SPIN)
    result = run("reduce", source, "-o", tmp_path / "spin.glb")
    assert result.exit_code == 0, result.output
    assert "kept with every key, which gltf output interpolates: USD xformOp:rotateY angles" in result.output
    assert "kept as authored" not in result.output
