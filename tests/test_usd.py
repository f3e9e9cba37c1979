"""USD in and out, against USD's own value resolution (which slerps orient along the shortest path)."""

import json
import os
import pickle
import shutil
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

pxr = pytest.importorskip("pxr")
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, UsdValidation, Vt  # noqa: E402

import quatanim  # noqa: E402
import quatanim.io.usd  # noqa: E402
from quatanim import quat  # noqa: E402
from quatanim.cli import main  # noqa: E402

from helpers import SAMPLES, random_quats, rotation_angle_between, shared_asset  # noqa: E402

QUATF_TOLERANCE = 2e-6  # radians, what float32 quaternions can hold


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def gf_quat_to_wxyz(value):
    return np.array([value.GetReal(), *value.GetImaginary()], dtype=np.float64)


def build_stage(folder, rng, tcps=30.0):
    """A root layer that sublayers the animation with an offset and scale, plus static content."""
    anim_layer = Sdf.Layer.CreateNew(str(folder / "anim.usda"))
    stage = Usd.Stage.Open(anim_layer)
    stage.SetTimeCodesPerSecond(tcps)
    key_times = [0.0, 3.0, 4.0, 9.0, 10.0]
    keys = random_quats(rng, 5)  # random signs: consecutive dots of both signs
    for prim_path, precision in (("/World/F", UsdGeom.XformOp.PrecisionFloat),
                                 ("/World/D", UsdGeom.XformOp.PrecisionDouble),
                                 ("/World/H", UsdGeom.XformOp.PrecisionHalf)):
        xf = UsdGeom.Xform.Define(stage, prim_path)
        double = precision == UsdGeom.XformOp.PrecisionDouble
        translate = xf.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble if double else UsdGeom.XformOp.PrecisionFloat)
        orient = xf.AddOrientOp(precision)
        gf = {UsdGeom.XformOp.PrecisionFloat: Gf.Quatf, UsdGeom.XformOp.PrecisionDouble: Gf.Quatd,
              UsdGeom.XformOp.PrecisionHalf: Gf.Quath}[precision]
        for t, q, p in zip(key_times, keys, rng.normal(size=(5, 3)), strict=True):
            orient.Set(gf(float(q[0]), *map(float, q[1:])), t)
            translate.Set(tuple(map(float, p)), t)
    euler_prim = UsdGeom.Xform.Define(stage, "/World/E")
    rot_xyz = euler_prim.AddRotateXYZOp()
    rot_x = UsdGeom.Xform.Define(stage, "/World/E/Spin").AddRotateXOp(UsdGeom.XformOp.PrecisionDouble)
    zyx = UsdGeom.Xform.Define(stage, "/World/E/Pivoted").AddRotateZYXOp(UsdGeom.XformOp.PrecisionDouble, "pivot")
    for t in key_times:
        rot_xyz.Set(Gf.Vec3f(*map(float, rng.uniform(-170, 170, 3))), t)
        rot_x.Set(float(30 * t), t)  # steps under 180 degrees: the shortest path is the authored one
        zyx.Set(Gf.Vec3d(*map(float, rng.uniform(-60, 60, 3))), t)
    matrix_prim = UsdGeom.Xform.Define(stage, "/World/M")
    matrix_op = matrix_prim.AddTransformOp()
    for t, q in zip(key_times, random_quats(rng, 5), strict=True):
        m = np.eye(4)
        m[:3, :3] = quat.to_matrix(q).T
        m[3, :3] = rng.normal(size=3)
        matrix_op.Set(Gf.Matrix4d(m.tolist()), t)
    skel = UsdSkel.Animation.Define(stage, "/World/Skel/Anim")
    skel.GetJointsAttr().Set(["hip", "hip/knee", "hip/knee/ankle"])
    for t in key_times:
        rotations = random_quats(rng, 3)[:, [1, 2, 3, 0]].astype(np.float32)
        skel.GetRotationsAttr().Set(Vt.QuatfArray.FromNumpy(rotations), t)
        skel.GetTranslationsAttr().Set(Vt.Vec3fArray.FromNumpy(rng.normal(size=(3, 3)).astype(np.float32)), t)
    anim_layer.Save()

    root_layer = Sdf.Layer.CreateNew(str(folder / "shot.usda"))
    root_layer.subLayerPaths.append("anim.usda")
    root_layer.subLayerOffsets[0] = Sdf.LayerOffset(offset=12.0, scale=2.0)
    root = Usd.Stage.Open(root_layer)
    root.SetTimeCodesPerSecond(tcps)
    root.SetStartTimeCode(12.0)
    root.SetEndTimeCode(32.0)
    UsdGeom.SetStageUpAxis(root, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(root, 0.01)
    root.SetDefaultPrim(root.GetPrimAtPath("/World") or root.DefinePrim("/World"))
    mesh = UsdGeom.Mesh.Define(root, "/World/Static")
    mesh.GetPointsAttr().Set([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    root_layer.customLayerData = {"studio": "quatanim tests"}
    root_layer.Save()
    return folder / "shot.usda"


@pytest.fixture
def shot(tmp_path, rng):
    return build_stage(tmp_path, rng)


def unit(rows):
    rows = np.asarray(rows, dtype=np.float64)
    return rows / np.linalg.norm(rows, axis=-1, keepdims=True)


def gf_slerp_reference(key_times, key_values, grid):
    """Gf's own slerp of the normalized keys, held outside them: the exact rotation curve.

    USD's value resolution slerps keys as stored; public assets store keys such as
    (0.707, 0, 0, 0.707), so it strays from this curve by up to ~1e-4 rad between keys.
    """
    keys = [Gf.Quatd(v).GetNormalized() for v in key_values]
    out = []
    for t in grid:
        if len(keys) == 1:
            out.append(gf_quat_to_wxyz(keys[0]))
            continue
        k = int(np.clip(np.searchsorted(key_times, t, side="right") - 1, 0, len(keys) - 2))
        u = float(np.clip((t - key_times[k]) / (key_times[k + 1] - key_times[k]), 0, 1))
        out.append(gf_quat_to_wxyz(Gf.Slerp(u, keys[k], keys[k + 1])))
    return unit(out)  # Gf.Slerp lerps without normalizing when keys are within ~0.26 degrees


def resolved(stage, attr_path, times):
    attr = stage.GetAttributeAtPath(attr_path)
    return [attr.Get(t) for t in times]


def test_usd_to_json_matches_usd_value_resolution(shot, tmp_path):
    result = run("resample", shot, "-o", tmp_path / "out.json", "--step", "0.25")
    assert result.exit_code == 0, result.output
    doc = json.loads((tmp_path / "out.json").read_text())
    assert doc["time_codes_per_second"] == 30
    tracks = {t["name"]: t for t in doc["tracks"]}
    grid = np.array(tracks["/World/F"]["times"])
    np.testing.assert_array_equal(grid, 12 + 0.25 * np.arange(81))  # stage time range 12..32
    source = Usd.Stage.Open(str(shot))
    for prim in ("/World/F", "/World/D", "/World/H"):
        ref = np.array([gf_quat_to_wxyz(v) for v in resolved(source, f"{prim}.xformOp:orient", grid)])
        got = np.array(tracks[prim]["rotations"])
        tolerance = 2e-3 if prim == "/World/H" else QUATF_TOLERANCE  # half precision keys
        assert rotation_angle_between(got, ref / np.linalg.norm(ref, axis=1, keepdims=True)).max() <= tolerance
        ref_t = np.array(resolved(source, f"{prim}.xformOp:translate", grid), dtype=float)
        np.testing.assert_allclose(tracks[prim]["translations"], ref_t, atol=1e-5)


def test_layer_offset_and_scale_apply(shot, tmp_path):
    anim = quatanim.load(shot)
    # Keys authored at 0, 3, 4, 9, 10 in the sublayer sit at 12 + 2t on the stage.
    np.testing.assert_array_equal(anim["/World/D"].times, [12, 18, 20, 30, 32])


def test_euler_ops_read_with_usd_meaning_and_slerped_between(shot):
    source = Usd.Stage.Open(str(shot))
    anim = quatanim.load(shot)
    for name, attr in (("/World/E", "/World/E.xformOp:rotateXYZ"), ("/World/E/Spin", "/World/E/Spin.xformOp:rotateX"),
                       ("/World/E/Pivoted:pivot", "/World/E/Pivoted.xformOp:rotateZYX:pivot")):
        track = anim[name]
        op = UsdGeom.XformOp(source.GetAttributeAtPath(attr))
        for t, q in zip(track.times, track.rotations, strict=True):
            usd_matrix = np.array(op.GetOpTransform(t))[:3, :3].T  # USD: row vectors
            np.testing.assert_allclose(quat.to_matrix(q), usd_matrix, atol=1e-6)
    grid = np.linspace(12, 32, 41)
    sampled = anim["/World/E"].sample(grid)
    from scipy.spatial.transform import Rotation, Slerp

    keys = anim["/World/E"]
    ref = Slerp(keys.times, Rotation.from_quat(keys.rotations[:, [1, 2, 3, 0]]))(grid).as_quat()[:, [3, 0, 1, 2]]
    assert rotation_angle_between(sampled.rotations, ref).max() < 1e-9


def test_matrix_op_is_decomposed(shot):
    source = Usd.Stage.Open(str(shot))
    track = quatanim.load(shot)["/World/M"]
    for t, q, p in zip(track.times, track.rotations, track.translations, strict=True):
        m = np.array(source.GetAttributeAtPath("/World/M.xformOp:transform").Get(t))
        np.testing.assert_allclose(quat.to_matrix(q), m[:3, :3].T, atol=1e-12)
        np.testing.assert_allclose(p, m[3, :3], atol=1e-12)


def test_skel_animation_joints_become_tracks(shot):
    anim = quatanim.load(shot)
    names = [t.name for t in anim if t.name.startswith("/World/Skel")]
    assert names == ["/World/Skel/Anim[hip]", "/World/Skel/Anim[hip/knee]", "/World/Skel/Anim[hip/knee/ankle]"]
    source = Usd.Stage.Open(str(shot))
    rotations = source.GetAttributeAtPath("/World/Skel/Anim.rotations")
    for j, name in enumerate(names):
        for t, q in zip(anim[name].times, anim[name].rotations, strict=True):
            assert rotation_angle_between(q, gf_quat_to_wxyz(rotations.Get(t)[j])) < 1e-7


def test_usd_to_usd_keeps_everything_else_and_matches_usd(shot, tmp_path):
    out = tmp_path / "baked.usdc"
    result = run("resample", shot, "-o", out, "--step", "0.5")
    assert result.exit_code == 0, result.output
    source = Usd.Stage.Open(str(shot))
    baked = Usd.Stage.Open(str(out))
    assert baked.GetTimeCodesPerSecond() == 30
    assert UsdGeom.GetStageUpAxis(baked) == UsdGeom.Tokens.z and UsdGeom.GetStageMetersPerUnit(baked) == 0.01
    assert baked.GetRootLayer().customLayerData == {"studio": "quatanim tests"}
    assert (baked.GetStartTimeCode(), baked.GetEndTimeCode()) == (12, 32)
    assert baked.GetDefaultPrim().GetPath() == Sdf.Path("/World")
    assert list(baked.GetPrimAtPath("/World/Static").GetAttribute("points").Get()) == [(0, 0, 0), (1, 0, 0), (0, 1, 0)]
    for prim in baked.Traverse():
        src = source.GetPrimAtPath(prim.GetPath())
        assert src, prim.GetPath()
        for attr in prim.GetAttributes():
            assert str(attr.GetTypeName()) == str(src.GetAttribute(attr.GetName()).GetTypeName())
        if prim.IsA(UsdGeom.Xformable):
            order = UsdGeom.Xformable(prim).GetXformOpOrderAttr().Get()
            assert order == UsdGeom.Xformable(src).GetXformOpOrderAttr().Get()
    grid = 12 + 0.5 * np.arange(41)
    for prim, tolerance in (("/World/F", QUATF_TOLERANCE), ("/World/D", QUATF_TOLERANCE), ("/World/H", 2e-3)):
        attr = f"{prim}.xformOp:orient"
        times = baked.GetAttributeAtPath(attr).GetTimeSamples()
        np.testing.assert_array_equal(times, grid)
        ours = np.array([gf_quat_to_wxyz(v) for v in resolved(baked, attr, grid)])
        ref = np.array([gf_quat_to_wxyz(v) for v in resolved(source, attr, grid)])
        assert rotation_angle_between(ours / np.linalg.norm(ours, axis=1, keepdims=True),
                                      ref / np.linalg.norm(ref, axis=1, keepdims=True)).max() <= tolerance
        # between the new samples, USD's own interpolation of the baked curve stays on the source curve
        mid = grid[:-1] + 0.25
        ours_mid = np.array([gf_quat_to_wxyz(v) for v in resolved(baked, attr, mid)])
        ref_mid = np.array([gf_quat_to_wxyz(v) for v in resolved(source, attr, mid)])
        assert rotation_angle_between(ours_mid / np.linalg.norm(ours_mid, axis=1, keepdims=True),
                                      ref_mid / np.linalg.norm(ref_mid, axis=1, keepdims=True)).max() <= tolerance
    # Euler ops stay Euler ops, with unwrapped angles that give the same rotations.
    spin = np.array(resolved(baked, "/World/E/Spin.xformOp:rotateX", grid))
    np.testing.assert_allclose(spin, 30 * (grid - 12) / 2, atol=1e-9)  # 30 deg per source time code, scale 2
    xyz = np.array(resolved(baked, "/World/E.xformOp:rotateXYZ", grid), dtype=float)
    assert np.abs(np.diff(xyz, axis=0)).max() < 180


def test_override_layer_sublayers_the_input(shot, tmp_path):
    out = tmp_path / "over.usda"
    assert run("resample", shot, "-o", out, "--override", "--step", "0.5").exit_code == 0
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert list(layer.subLayerPaths) == ["shot.usda"]
    assert layer.timeCodesPerSecond == 30
    for prim in layer.rootPrims:
        assert prim.specifier == Sdf.SpecifierOver
    composed = Usd.Stage.Open(str(out))
    flat = tmp_path / "flat.usda"
    assert run("resample", shot, "-o", flat, "--step", "0.5").exit_code == 0
    flat_stage = Usd.Stage.Open(str(flat))
    grid = 12 + 0.5 * np.arange(41)
    for attr in ("/World/F.xformOp:orient", "/World/D.xformOp:translate", "/World/Skel/Anim.rotations"):
        assert composed.GetAttributeAtPath(attr).GetTimeSamples() == list(grid)
        for t in grid[::7]:
            assert composed.GetAttributeAtPath(attr).Get(t) == flat_stage.GetAttributeAtPath(attr).Get(t)
    assert composed.GetPrimAtPath("/World/Static")  # the input's content shows through


def validation_errors(stage):
    registry = UsdValidation.ValidationRegistry()
    context = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
    return {(e.GetName(), e.GetMessage()) for e in context.Validate(stage)
            if e.GetType() == UsdValidation.ValidationErrorType.Error}


def test_outputs_add_no_validation_errors(shot, tmp_path):
    before = validation_errors(Usd.Stage.Open(str(shot)))
    for name, extra in (("flat.usda", []), ("over.usda", ["--override"])):
        assert run("resample", shot, "-o", tmp_path / name, *extra).exit_code == 0
        after = validation_errors(Usd.Stage.Open(str(tmp_path / name)))
        assert after <= before, after - before


def test_json_to_usd_is_valid_and_exact(tmp_path):
    src = tmp_path / "in.json"
    src.write_text(json.dumps({"time_codes_per_second": 25, "tracks": [
        {"name": "arm L", "times": [0, 10], "rotations": [[1, 0, 0, 0], [0, 0, 1, 0]],
         "translations": [[0, 0, 0], [1, 2, 3]]},
        {"name": "arm-L", "times": [5, 6], "rotations": [[1, 0, 0, 0], [0.5, 0.5, 0.5, 0.5]]},
        {"name": "/rig/2hand", "times": [0], "translations": [[1, 1, 1]]},
    ]}))
    out = tmp_path / "out.usda"
    assert run("resample", src, "-o", out, "--step", "0.5").exit_code == 0
    stage = Usd.Stage.Open(str(out))
    assert validation_errors(stage) == set()
    assert stage.GetTimeCodesPerSecond() == 25 and stage.GetDefaultPrim().GetPath() == Sdf.Path("/Root")
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0, 10)
    assert UsdGeom.GetStageUpAxis(stage) == "Y" and UsdGeom.GetStageMetersPerUnit(stage) == 1
    paths = sorted(str(p.GetPath()) for p in stage.Traverse() if p.GetCustomData().get("quatanim:trackName"))
    assert paths == ["/Root/arm_L", "/Root/arm_L_2", "/Root/rig/_hand"]  # Tf.MakeValidIdentifier("2hand")
    baked = quatanim.load(src).resample(step=0.5)
    attr = stage.GetAttributeAtPath("/Root/arm_L.xformOp:orient")
    assert str(attr.GetTypeName()) == "quatd"
    for t, q in zip(baked["arm L"].times, baked["arm L"].rotations, strict=True):
        np.testing.assert_array_equal(gf_quat_to_wxyz(attr.Get(t)), q)  # double precision, bit for bit
    xf = UsdGeom.Xformable(stage.GetPrimAtPath("/Root/arm_L"))
    m = np.array(xf.ComputeLocalToWorldTransform(10.0))
    np.testing.assert_allclose(m[3, :3], [1, 2, 3])
    np.testing.assert_allclose(m[:3, :3].T, quat.to_matrix([0, 0, 1, 0]), atol=1e-15)
    back = quatanim.load(out)  # names come back from customData
    assert [t.name for t in back] == ["arm L", "arm-L", "/rig/2hand"]


def test_usda_output_is_deterministic(shot, tmp_path):
    for name in ("a.usda", "b.usda"):
        assert run("resample", shot, "-o", tmp_path / name, "--method", "squad").exit_code == 0
    assert (tmp_path / "a.usda").read_bytes() == (tmp_path / "b.usda").read_bytes()


def test_usda_to_stdout(shot):
    result = run("resample", shot, "-o", "-", "--format", "usda")
    assert result.exit_code == 0 and result.stdout.startswith("#usda 1.0")


def test_sample_usda_is_made_by_quatanim(tmp_path):
    fresh = tmp_path / "arm.usda"
    assert run("resample", SAMPLES / "arm.json", "-o", fresh, "--step", "6").exit_code == 0
    assert fresh.read_bytes() == (SAMPLES / "arm.usda").read_bytes()


# --- time metadata ---------------------------------------------------------------------------


@pytest.mark.parametrize("tcps", [0, -1])
def test_bad_time_codes_per_second_in_a_sublayer_is_refused_without_hanging(tmp_path, rng, tcps):
    shot = build_stage(tmp_path, rng)
    anim = Sdf.Layer.FindOrOpen(str(tmp_path / "anim.usda"))
    anim.timeCodesPerSecond = tcps
    anim.Save()
    proc = subprocess.run([sys.executable, "-m", "quatanim", "resample", str(shot), "-o", str(tmp_path / "o.json")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert proc.stderr.strip() == (f"quatanim: error: {shot}: layer @anim.usda@: timeCodesPerSecond is {tcps}; "
                                   "it must be finite and > 0 (USD cannot map time codes to seconds otherwise)")
    assert not (tmp_path / "o.json").exists()


STAGE_CONFIG = ("usdwg_test_assets", "foundation", "stage_configuration")


@pytest.mark.parametrize("name, tcps", [("timeCodesPerSecond_0.usda", 0), ("timeCodesPerSecond_-1.usda", -1)])
def test_usdwg_bad_tcps_assets_are_refused(tmp_path, name, tcps):
    path = shared_asset(*STAGE_CONFIG, "timeCodesPerSecond", name)
    proc = subprocess.run([sys.executable, "-m", "quatanim", "resample", str(path), "-o", str(tmp_path / "o.json")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and f"timeCodesPerSecond is {tcps}" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("folder, name, tcps, step", [
    ("timeCodesPerSecond", "timeCodesPerSecond_48.usda", 48, 1.0),
    ("framesPerSecond_timeCodesPerSecond_mixed", "24_48.usda", 48, 2.0),  # tcps 48, fps 24: one sample per frame
    ("framesPerSecond_timeCodesPerSecond_mixed", "48_24.usda", 24, 0.5),
    ("start_end_timeCode", "missing_start_end_timeCodes.usda", 24, 1.0),
])
@pytest.mark.filterwarnings("ignore::quatanim.io.usd.OutsideStageRangeWarning")  # keys to 200, end 100: tested below
def test_usdwg_time_configurations(tmp_path, folder, name, tcps, step):
    path = shared_asset(*STAGE_CONFIG, folder, name)
    anim = quatanim.load(path)
    assert anim.time_codes_per_second == tcps
    grid = anim.grid()
    assert grid[1] - grid[0] == step and grid[0] == 0 and grid[-1] == 100
    stage = Usd.Stage.Open(str(path))
    attr = stage.GetAttributeAtPath("/World/animatedCube.xformOp:translate")
    baked = anim.resample()["/World/animatedCube"]
    np.testing.assert_allclose(baked.translations, [attr.Get(t) for t in grid], atol=1e-9)


def test_usdwg_swapped_start_end_is_refused_unless_given(tmp_path):
    path = shared_asset(*STAGE_CONFIG, "start_end_timeCode", "start_end_timeCodes_swapped.usda")
    result = run("resample", path, "-o", tmp_path / "o.json")
    assert result.exit_code == 1 and "start time (100) is after its end time (0)" in result.stderr
    assert run("resample", path, "-o", tmp_path / "o.json", "--start", "0", "--end", "100").exit_code == 0


# --- the public assets -----------------------------------------------------------------------


@pytest.mark.parametrize("name", ["AnimatedTriangle.usdz", "BoxAnimated.usdz", "InterpolationTest.usdz"])
def test_public_assets_orient_matches_usd(tmp_path, name):
    path = shared_asset(name)
    anim = quatanim.load(path)
    stage = Usd.Stage.Open(str(path))
    grid = anim.grid(step=0.25)
    baked = anim.resample(times=grid)
    checked = 0
    for track in baked:
        orient = stage.GetPrimAtPath(track.source["usd"].prim).GetAttribute("xformOp:orient")
        if track.rotations is not None and orient:
            # Gf's own slerp of the normalized keys is the exact reference. USD's value resolution
            # slerps the keys as stored; these assets store keys such as (0.707, 0, 0, 0.707), so it
            # strays from the rotation curve by up to ~1e-4 rad between keys (and agrees at keys).
            key_times = orient.GetTimeSamples()
            ref = gf_slerp_reference(key_times, [orient.Get(t) for t in key_times], grid)
            assert rotation_angle_between(track.rotations, ref).max() <= QUATF_TOLERANCE
            usd = unit([gf_quat_to_wxyz(orient.Get(t)) for t in grid])
            assert rotation_angle_between(track.rotations, usd).max() <= 2e-4
            at_keys = np.isin(grid, key_times)
            assert rotation_angle_between(track.rotations[at_keys], usd[at_keys]).max() <= QUATF_TOLERANCE
            assert np.all(np.sum(track.rotations[1:] * track.rotations[:-1], axis=1) >= 0)
            checked += 1
        if track.translations is not None:
            translate = stage.GetPrimAtPath(track.source["usd"].prim).GetAttribute("xformOp:translate")
            np.testing.assert_allclose(track.translations, [translate.Get(t) for t in grid], atol=1e-6)
            checked += 1
    assert checked >= 1
    out = tmp_path / "baked.usdc"
    assert run("resample", path, "-o", out).exit_code == 0
    assert Usd.Stage.Open(str(out)).GetPrimAtPath(baked.tracks[0].source["usd"].prim)


@pytest.mark.parametrize("parts", [("RiggedSimple.usdz",), ("skinnedArm.usda",), ("testUsdSkelRoot", "root.usda")])
def test_public_skel_assets(tmp_path, parts):
    path = shared_asset(*parts)
    anim = quatanim.load(path)
    assert anim.tracks and all("[" in t.name for t in anim)
    stage = Usd.Stage.Open(str(path))
    grid = anim.grid(step=0.5)
    baked = anim.resample(times=grid)
    for track in baked:
        attr = stage.GetPrimAtPath(track.source["usd"].prim).GetAttribute("rotations")
        j = track.source["usd"].joint_index
        key_times = attr.GetTimeSamples()
        ref = gf_slerp_reference(key_times, [attr.Get(t)[j] for t in key_times], grid)
        assert rotation_angle_between(track.rotations, ref).max() <= QUATF_TOLERANCE
        usd = unit([gf_quat_to_wxyz(attr.Get(t)[j]) for t in grid])  # slerps the stored, non-unit keys
        assert rotation_angle_between(track.rotations, usd).max() <= 2e-4
    local = tmp_path / parts[-1]
    shutil.copy(path, local)
    out = tmp_path / "baked.usda"
    assert run("resample", local, "-o", out, "--step", "0.5").exit_code == 0
    out_stage = Usd.Stage.Open(str(out))
    out_attr = out_stage.GetPrimAtPath(baked.tracks[0].source["usd"].prim).GetAttribute("rotations")
    assert out_attr.GetTimeSamples() == list(grid) and str(out_attr.GetTypeName()) == "quatf[]"


def test_track_filter_keeps_other_joints_as_usd_resolves_them(shot, tmp_path):
    out = tmp_path / "o.usda"
    assert run("resample", shot, "-o", out, "--step", "0.5", "--track", "*[hip/knee]").exit_code == 0
    source = Usd.Stage.Open(str(shot))
    baked = Usd.Stage.Open(str(out))
    attr = "/World/Skel/Anim.rotations"
    for t in (12.5, 20.0, 31.5):
        ours, ref = baked.GetAttributeAtPath(attr).Get(t), source.GetAttributeAtPath(attr).Get(t)
        for j in range(3):
            assert rotation_angle_between(gf_quat_to_wxyz(ours[j]), gf_quat_to_wxyz(ref[j])) <= QUATF_TOLERANCE
    # Tracks that were not selected keep their original time samples.
    assert baked.GetAttributeAtPath("/World/F.xformOp:orient").GetTimeSamples() == [12, 18, 20, 30, 32]


def test_usdz_output_is_a_package_usd_reads(shot, tmp_path):
    out = tmp_path / "baked.usdz"
    assert run("resample", shot, "-o", out, "--step", "0.5").exit_code == 0
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("baked")) == ["baked.usdz"]
    packaged = Usd.Stage.Open(str(out))
    flat = tmp_path / "flat.usdc"
    assert run("resample", shot, "-o", flat, "--step", "0.5").exit_code == 0
    reference = Usd.Stage.Open(str(flat))
    for attr in ("/World/F.xformOp:orient", "/World/Skel/Anim.rotations", "/World/E.xformOp:rotateXYZ"):
        assert packaged.GetAttributeAtPath(attr).GetTimeSamples() == reference.GetAttributeAtPath(attr).GetTimeSamples()
        assert packaged.GetAttributeAtPath(attr).Get(20.0) == reference.GetAttributeAtPath(attr).Get(20.0)
    result = run("resample", shot, "-o", tmp_path / "over.usdz", "--override")
    assert result.exit_code == 2 and "cannot be packaged as .usdz" in result.stderr


# --- metadata follows the bake ---------------------------------------------------------------


def test_time_metadata_follows_the_written_grid(shot, tmp_path):
    for name, extra in (("flat.usda", []), ("over.usda", ["--override"])):
        out = tmp_path / name
        assert run("resample", shot, "-o", out, "--start", "20", "--end", "30", "--step", "0.5", *extra).exit_code == 0
        stage = Usd.Stage.Open(str(out))
        assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (20, 30)
        assert stage.GetTimeCodesPerSecond() == 30
        assert stage.GetAttributeAtPath("/World/D.xformOp:orient").GetTimeSamples() == list(20 + 0.5 * np.arange(21))


def test_frames_per_second_is_the_baked_rate_when_given(shot, tmp_path):
    baked = quatanim.load(shot).resample(fps=60)
    quatanim.save(baked, tmp_path / "o.usdc", frames_per_second=60)
    stage = Usd.Stage.Open(str(tmp_path / "o.usdc"))
    assert stage.GetFramesPerSecond() == 60 and stage.GetTimeCodesPerSecond() == 30
    times = stage.GetAttributeAtPath("/World/F.xformOp:orient").GetTimeSamples()
    np.testing.assert_allclose(np.diff(times), 0.5)  # 30 time codes per second / 60 samples per second
    assert stage.GetRootLayer().HasFramesPerSecond()
    quatanim.save(baked, tmp_path / "kept.usda")  # without the option, the input's framesPerSecond (none) stays
    assert not Sdf.Layer.FindOrOpen(str(tmp_path / "kept.usda")).HasFramesPerSecond()


def test_keys_outside_the_stage_range_warn_once_and_the_range_is_recorded(tmp_path):
    path = shared_asset(*STAGE_CONFIG, "framesPerSecond_timeCodesPerSecond_mixed", "24_48.usda")
    proc = subprocess.run([sys.executable, "-m", "quatanim", "resample", str(path), "-o", str(tmp_path / "o.json")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0
    assert proc.stderr.splitlines() == [
        f"quatanim: warning: {path}: 1 of 2 keys lie outside the stage's range 0 to 100 (startTimeCode, "
        "endTimeCode), so the default grid leaves them out; the keys run from 0 to 200: give --start 0 and "
        "--end 200 to include them"]
    with pytest.warns(quatanim.io.usd.OutsideStageRangeWarning, match="give `start` 0 and `end` 200 to"):
        anim = quatanim.load(path)
    stage = Usd.Stage.Open(str(path))
    record = anim.source["usd"]
    assert (record.start_time_code, record.end_time_code) == (stage.GetStartTimeCode(), stage.GetEndTimeCode())
    assert (record.frames_per_second, record.time_codes_per_second) == (24, 48)
    assert record.path == os.path.abspath(path)


def test_no_range_warning_when_keys_are_inside(shot, recwarn):
    quatanim.load(shot)
    assert not [w for w in recwarn if issubclass(w.category, quatanim.io.usd.QuatanimWarning)]


def test_usdz_is_byte_deterministic_and_its_root_layer_is_named_after_it(shot, tmp_path):
    import time
    import zipfile

    digests = []
    for _ in range(2):
        assert run("resample", shot, "-o", tmp_path / "arm.usdz", "--step", "0.5").exit_code == 0
        digests.append((tmp_path / "arm.usdz").read_bytes())
        time.sleep(1.1)  # zip time stamps have a resolution of 2 s: a second run must not differ by them
    assert digests[0] == digests[1]
    assert [info.filename for info in zipfile.ZipFile(tmp_path / "arm.usdz").infolist()] == ["arm.usdc"]


def test_flattened_doc_names_the_input_file_not_its_folder(shot, tmp_path):
    assert run("resample", shot, "-o", tmp_path / "o.usda").exit_code == 0
    doc = Sdf.Layer.FindOrOpen(str(tmp_path / "o.usda")).documentation
    assert doc == "Generated by quatanim from shot.usda" and str(tmp_path) not in (tmp_path / "o.usda").read_text()


# --- scales ----------------------------------------------------------------------------------


def test_xform_scale_ops_are_read_and_resampled_like_usd(tmp_path):
    path = shared_asset("InterpolationTest.usdz")
    stage = Usd.Stage.Open(str(path))
    anim = quatanim.load(path)
    scaled = [t for t in anim if t.scales is not None]
    assert len(scaled) >= 3  # Cube, Cube_001, Cube_002
    grid = anim.grid(step=0.25)
    baked = anim.resample(times=grid)
    for track in scaled:
        attr = stage.GetPrimAtPath(track.source["usd"].prim).GetAttribute("xformOp:scale")
        np.testing.assert_array_equal(track.times, attr.GetTimeSamples())
        usd = np.array([attr.Get(t) for t in grid], dtype=float)  # USD's linear interpolation, held at the ends
        np.testing.assert_allclose(baked[track.name].scales, usd, rtol=1e-6, atol=1e-6)
    out = tmp_path / "baked.usda"
    assert run("resample", path, "-o", out, "--step", "0.25").exit_code == 0
    written = Usd.Stage.Open(str(out))
    for track in scaled:
        attr = written.GetPrimAtPath(track.source["usd"].prim).GetAttribute("xformOp:scale")
        source_attr = stage.GetPrimAtPath(track.source["usd"].prim).GetAttribute("xformOp:scale")
        assert attr.GetTimeSamples() == list(grid) and attr.GetTypeName() == source_attr.GetTypeName()
        np.testing.assert_allclose([attr.Get(t) for t in grid], [source_attr.Get(t) for t in grid], atol=1e-6)


@pytest.mark.parametrize("parts", [("RiggedSimple.usdz",), ("testUsdSkelRoot", "root.usda")])
def test_skel_scales_are_read_and_written_back(tmp_path, parts):
    path = shared_asset(*parts)
    stage = Usd.Stage.Open(str(path))
    anim = quatanim.load(path)
    assert all(t.scales is not None for t in anim)
    prim = anim.tracks[0].source["usd"].prim
    attr = stage.GetPrimAtPath(prim).GetAttribute("scales")
    grid = anim.grid(step=0.5)
    baked = anim.resample(times=grid)
    usd = np.array([np.asarray(attr.Get(t), dtype=float) for t in grid])  # (T, J, 3)
    for track in baked:
        np.testing.assert_allclose(track.scales, usd[:, track.source["usd"].joint_index], atol=1e-6)
    local = tmp_path / parts[-1]
    shutil.copy(path, local)
    out = tmp_path / "baked.usda"
    assert run("resample", local, "-o", out, "--step", "0.5").exit_code == 0
    written_stage = Usd.Stage.Open(str(out))
    written = written_stage.GetPrimAtPath(prim).GetAttribute("scales")
    assert written.GetTimeSamples() == list(grid) and written.GetTypeName() == attr.GetTypeName()
    tolerance = 2e-3 if str(attr.GetTypeName()) == "half3[]" else 1e-6  # half precision holds ~3 digits
    np.testing.assert_allclose([np.asarray(written.Get(t), dtype=float) for t in grid], usd, atol=tolerance)


def test_new_stage_writes_scales_as_a_scale_op(tmp_path):
    anim = quatanim.Animation([quatanim.Track("s", [0, 2], rotations=[[1, 0, 0, 0], [0, 1, 0, 0]],
                                              translations=[[0, 0, 0], [1, 2, 3]], scales=[[1, 1, 1], [2, 3, 4]])])
    quatanim.save(anim.resample(step=1), tmp_path / "o.usda")
    stage = Usd.Stage.Open(str(tmp_path / "o.usda"))
    xf = UsdGeom.Xformable(stage.GetPrimAtPath("/Root/s"))
    assert list(xf.GetXformOpOrderAttr().Get()) == ["xformOp:translate", "xformOp:orient", "xformOp:scale"]
    assert stage.GetAttributeAtPath("/Root/s.xformOp:scale").Get(1) == Gf.Vec3d(1.5, 2, 2.5)
    m = np.array(xf.ComputeLocalToWorldTransform(2))  # USD composes scale, then orient, then translate
    np.testing.assert_allclose(m[:3, :3].T, quat.to_matrix([0, 1, 0, 0]) @ np.diag([2, 3, 4]), atol=1e-12)
    np.testing.assert_array_equal(quatanim.load(tmp_path / "o.usda")["s"].scales, [[1, 1, 1], [1.5, 2, 2.5], [2, 3, 4]])


# --- a Hierarchy becomes a UsdSkel skeleton ----------------------------------------------------


def skeleton_animation(rng, tcps=30.0):
    from quatanim.model import Hierarchy, Joint

    hierarchy = Hierarchy((
        Joint("Hips", -1, (0.0, 1.0, 0.0), "Hips"),
        Joint("Spine", 0, (0.0, 0.5, 0.0), "Spine"),
        Joint("Head", 1, (0.0, 0.3, 0.1), None),  # no track: holds its rest pose
        Joint("Left Leg", 0, (0.2, -0.1, 0.0), "LeftLeg"),
    ))
    times = np.arange(11.0)
    tracks = [
        quatanim.Track("Hips", times, random_quats(rng, 11, signs=False), rng.normal(size=(11, 3))),
        quatanim.Track("Spine", times, random_quats(rng, 11, signs=False)),
        quatanim.Track("LeftLeg", times, random_quats(rng, 11, signs=False), np.tile([0.2, -0.1, 0.0], (11, 1))),
    ]
    return quatanim.Animation(tracks, tcps, source={"format": "bvh", "hierarchy": hierarchy}), hierarchy


def local_matrices(rotation, translation):
    """Row-vector USD local transforms from (w, x, y, z) and a translation."""
    m = np.eye(4)
    m[:3, :3] = quat.to_matrix(rotation).T
    m[3, :3] = translation
    return m


def test_hierarchy_is_written_as_a_valid_usd_skeleton(tmp_path, rng):
    anim, hierarchy = skeleton_animation(rng)
    out = tmp_path / "skel.usda"
    quatanim.save(anim, out)
    stage = Usd.Stage.Open(str(out))
    assert validation_errors(stage) == set()
    assert stage.GetPrimAtPath("/Root").IsA(UsdSkel.Root)
    skeleton = UsdSkel.Skeleton(stage.GetPrimAtPath("/Root/Skeleton"))
    assert list(skeleton.GetJointsAttr().Get()) == ["Hips", "Hips/Spine", "Hips/Spine/Head", "Hips/Left_Leg"]
    rest = np.array(skeleton.GetRestTransformsAttr().Get())
    np.testing.assert_array_equal(rest[:, 3, :3], [j.offset for j in hierarchy.joints])
    bind = np.array(skeleton.GetBindTransformsAttr().Get())
    np.testing.assert_allclose(bind[:, 3, :3], [[0, 1, 0], [0, 1.5, 0], [0, 1.8, 0.1], [0.2, 0.9, 0]], atol=1e-15)
    # USD's own skeleton query evaluates the animation as quatanim meant it.
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath("/Root")), Usd.PrimDefaultPredicate)
    query = cache.GetSkelQuery(skeleton)
    assert query and query.GetAnimQuery()
    by_name = {t.name: t for t in anim}
    for t in (0.0, 4.0, 10.0):
        local = np.array(query.ComputeJointLocalTransforms(t))
        k = int(t)
        expected = [
            local_matrices(by_name["Hips"].rotations[k], by_name["Hips"].translations[k]),
            local_matrices(by_name["Spine"].rotations[k], hierarchy.joints[1].offset),
            local_matrices([1, 0, 0, 0], hierarchy.joints[2].offset),
            local_matrices(by_name["LeftLeg"].rotations[k], by_name["LeftLeg"].translations[k]),
        ]
        np.testing.assert_allclose(local, expected, atol=2e-6)  # quatf and float3, as the schema stores them


def test_hierarchy_skeleton_reads_back_with_the_same_values(tmp_path, rng):
    anim, _ = skeleton_animation(rng)
    quatanim.save(anim, tmp_path / "skel.usdc")
    back = quatanim.load(tmp_path / "skel.usdc")
    assert [t.name for t in back] == ["Hips", "Spine", "Head", "LeftLeg"]
    for track in anim:
        got = back[track.name]
        np.testing.assert_array_equal(got.times, track.times)
        assert rotation_angle_between(got.rotations, track.rotations).max() <= QUATF_TOLERANCE
    np.testing.assert_allclose(back["Hips"].translations, anim["Hips"].translations, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(back["Head"].translations, np.tile([0.0, 0.3, 0.1], (11, 1)), atol=1e-7)


def test_time_in_seconds_gets_integer_time_codes(tmp_path):
    # glTF keeps time in seconds (tcps = 1); a 30 fps grid starting at 1/24 s.
    grid = 1 / 24 + np.arange(31) / 30
    anim = quatanim.Animation([quatanim.Track("n", grid, translations=np.c_[grid, grid, grid])], 1.0)
    quatanim.save(anim, tmp_path / "o.usda")
    stage = Usd.Stage.Open(str(tmp_path / "o.usda"))
    assert stage.GetTimeCodesPerSecond() == 30 and stage.GetFramesPerSecond() == 30
    times = np.array(stage.GetAttributeAtPath("/Root/n.xformOp:translate").GetTimeSamples())
    np.testing.assert_allclose(times / 30, grid, rtol=0, atol=1e-15)  # seconds preserved
    np.testing.assert_array_equal(times[1:] - times[:-1], np.ones(30))
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (times[0], times[-1])
    on_frames = 2 + np.arange(10) / 30
    quatanim.save(quatanim.Animation([quatanim.Track("n", on_frames, translations=np.zeros((10, 3)))], 1.0),
                  tmp_path / "f.usda")
    frames_stage = Usd.Stage.Open(str(tmp_path / "f.usda"))
    frames = frames_stage.GetAttributeAtPath("/Root/n.xformOp:translate").GetTimeSamples()
    assert frames == list(range(60, 70))  # exactly integer


def test_time_in_seconds_off_a_uniform_grid_is_kept_as_is(tmp_path):
    anim = quatanim.Animation([quatanim.Track("n", [0, 0.5, 2], translations=np.zeros((3, 3)))], 1.0)
    quatanim.save(anim, tmp_path / "o.usda")
    stage = Usd.Stage.Open(str(tmp_path / "o.usda"))
    assert stage.GetTimeCodesPerSecond() == 1
    assert stage.GetAttributeAtPath("/Root/n.xformOp:translate").GetTimeSamples() == [0, 0.5, 2]


@pytest.mark.parametrize("parts", [("RiggedSimple.usdz",), ("testUsdSkelRoot", "root.usda"), ("skinnedArm.usda",)])
def test_usd_skeleton_is_read_as_a_hierarchy(parts):
    path = shared_asset(*parts)
    anim = quatanim.load(path)
    hierarchy = anim.source["hierarchy"]
    stage = Usd.Stage.Open(str(path))
    skeleton = next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    joints = [str(j) for j in skeleton.GetJointsAttr().Get()]
    assert [j.name for j in hierarchy.joints] == joints
    assert [j.parent for j in hierarchy.joints] == list(UsdSkel.Topology(joints).GetParentIndices())
    rest = np.array(skeleton.GetRestTransformsAttr().Get())
    np.testing.assert_array_equal([j.offset for j in hierarchy.joints], rest[:, 3, :3])
    names = {t.name for t in anim}
    assert {j.track for j in hierarchy.joints if j.track} <= names
    assert pickle.loads(pickle.dumps(anim)).source["hierarchy"] == hierarchy


def test_usd_skeleton_through_another_format_comes_back_as_usd_poses_it(tmp_path):
    path = shared_asset("RiggedSimple.usdz")
    anim = quatanim.load(path)
    # As if read from a format without USD provenance (glTF, BVH): only the hierarchy travels.
    foreign = quatanim.Animation([quatanim.Track(t.name, t.times, t.rotations, t.translations, scales=t.scales)
                                  for t in anim], anim.time_codes_per_second,
                                 source={"hierarchy": anim.source["hierarchy"]})
    quatanim.save(foreign, tmp_path / "rebuilt.usda")
    ours_stage, theirs_stage = Usd.Stage.Open(str(tmp_path / "rebuilt.usda")), Usd.Stage.Open(str(path))
    assert validation_errors(ours_stage) == set()

    def poses(stage, times):
        cache = UsdSkel.Cache()
        root = next(p for p in stage.Traverse() if p.IsA(UsdSkel.Root))
        cache.Populate(UsdSkel.Root(root), Usd.PrimDefaultPredicate)
        skel = next(p for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
        query = cache.GetSkelQuery(UsdSkel.Skeleton(skel))
        return [str(j) for j in query.GetJointOrder()], [np.array(query.ComputeJointLocalTransforms(t)) for t in times]

    times = [1.0, 13.5, 25.0, 50.0]
    ours_joints, ours = poses(ours_stage, times)
    theirs_joints, theirs = poses(theirs_stage, times)
    assert ours_joints == theirs_joints == ["Bone", "Bone/Bone_001"]
    np.testing.assert_allclose(ours, theirs, atol=1e-5)


def test_usdio_is_a_deprecated_alias_of_the_usd_package(monkeypatch):
    import importlib

    monkeypatch.delitem(sys.modules, "quatanim.io.usdio", raising=False)
    with pytest.warns(DeprecationWarning, match="import quatanim.io.usd instead"):
        usdio = importlib.import_module("quatanim.io.usdio")
    assert (usdio.read, usdio.write, usdio.dumps) == (quatanim.io.usd.read, quatanim.io.usd.write,
                                                      quatanim.io.usd.dumps)
    assert usdio.__all__ == quatanim.io.usd.__all__


def test_joint_paths_stay_unique_when_names_collide_as_identifiers():
    from quatanim.io.usd.skel import joint_paths
    from quatanim.model import Hierarchy, Joint

    hierarchy = Hierarchy((Joint("Hips", -1), Joint("Left Leg", 0), Joint("Left_Leg", 0), Joint("Left-Leg", 0),
                           Joint("knee", 1), Joint("a/knee", 2), Joint("x/Hips", -1)))
    # a joint-path name contributes its last element; each parent keeps its own namespace
    assert joint_paths(hierarchy) == ["Hips", "Hips/Left_Leg", "Hips/Left_Leg_2", "Hips/Left_Leg_3",
                                      "Hips/Left_Leg/knee", "Hips/Left_Leg_2/knee", "Hips_2"]


@pytest.mark.parametrize("type_name, width, dtype", [("quatf", 4, np.float32), ("quatd", 4, np.float64),
                                                     ("double3", 3, np.float64), ("half3", 3, np.float16)])
def test_set_samples_authors_each_value_at_its_time(type_name, width, dtype, rng):
    """The bulk authoring path against USD's own per-sample query, for every precision it writes."""
    from quatanim.io.usd.vt import set_samples, vt_array

    layer = Sdf.Layer.CreateAnonymous(".usdc")
    spec = Sdf.CreatePrimInLayer(layer, "/A")
    attr = Sdf.AttributeSpec(spec, "x", Sdf.ValueTypeNames.Find(type_name))
    times = np.sort(rng.uniform(-50, 50, 257))
    values = rng.normal(size=(257, width))
    before = values.copy()
    set_samples(layer, attr.path, times, vt_array(type_name, values))
    np.testing.assert_array_equal(values, before)  # the caller's array is left as it was
    assert layer.ListTimeSamplesForPath(attr.path) == times.tolist()
    stored = values.astype(dtype).astype(np.float64)  # exactly what the attribute's precision holds
    for t, expected in zip(times.tolist(), stored, strict=True):
        value = layer.QueryTimeSample(attr.path, t)
        got = [*value.GetImaginary(), value.GetReal()] if type_name.startswith("quat") else list(value)
        np.testing.assert_array_equal(np.asarray(got, dtype=np.float64), expected)


def test_set_samples_refuses_a_value_count_that_is_not_the_time_count():
    from quatanim.io.usd.vt import set_samples, vt_array

    layer = Sdf.Layer.CreateAnonymous(".usdc")
    attr = Sdf.AttributeSpec(Sdf.CreatePrimInLayer(layer, "/A"), "x", Sdf.ValueTypeNames.Double3)
    with pytest.raises(ValueError, match=r"^Expected one value per time \(3\), got 2\.$"):
        set_samples(layer, attr.path, np.arange(3.0), vt_array("double3", np.zeros((2, 3))))
    assert layer.GetNumTimeSamplesForPath(attr.path) == 0  # nothing authored
