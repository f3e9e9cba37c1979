"""USD in and out, against USD's own value resolution (which slerps orient along the shortest path)."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

pxr = pytest.importorskip("pxr")
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, UsdValidation, Vt  # noqa: E402

import quatanim  # noqa: E402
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
        translate = xf.AddTranslateOp(UsdGeom.XformOp.PrecisionFloat if precision != UsdGeom.XformOp.PrecisionDouble else UsdGeom.XformOp.PrecisionDouble)
        orient = xf.AddOrientOp(precision)
        gf = {UsdGeom.XformOp.PrecisionFloat: Gf.Quatf, UsdGeom.XformOp.PrecisionDouble: Gf.Quatd, UsdGeom.XformOp.PrecisionHalf: Gf.Quath}[precision]
        for t, q, p in zip(key_times, keys, rng.normal(size=(5, 3))):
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
    for t, q in zip(key_times, random_quats(rng, 5)):
        m = np.eye(4)
        m[:3, :3] = quat.to_matrix(q).T
        m[3, :3] = rng.normal(size=3)
        matrix_op.Set(Gf.Matrix4d(m.tolist()), t)
    skel = UsdSkel.Animation.Define(stage, "/World/Skel/Anim")
    skel.GetJointsAttr().Set(["hip", "hip/knee", "hip/knee/ankle"])
    for t in key_times:
        skel.GetRotationsAttr().Set(Vt.QuatfArray.FromNumpy(random_quats(rng, 3)[:, [1, 2, 3, 0]].astype(np.float32)), t)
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
        for t, q in zip(track.times, track.rotations):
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
    for t, q, p in zip(track.times, track.rotations, track.translations):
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
        for t, q in zip(anim[name].times, anim[name].rotations):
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
            assert UsdGeom.Xformable(prim).GetXformOpOrderAttr().Get() == UsdGeom.Xformable(src).GetXformOpOrderAttr().Get()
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
        {"name": "arm L", "times": [0, 10], "rotations": [[1, 0, 0, 0], [0, 0, 1, 0]], "translations": [[0, 0, 0], [1, 2, 3]]},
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
    for t, q in zip(baked["arm L"].times, baked["arm L"].rotations):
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
        orient = stage.GetPrimAtPath(track.source["prim"]).GetAttribute("xformOp:orient")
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
            translate = stage.GetPrimAtPath(track.source["prim"]).GetAttribute("xformOp:translate")
            np.testing.assert_allclose(track.translations, [translate.Get(t) for t in grid], atol=1e-6)
            checked += 1
    assert checked >= 1
    out = tmp_path / "baked.usdc"
    assert run("resample", path, "-o", out).exit_code == 0
    assert Usd.Stage.Open(str(out)).GetPrimAtPath(baked.tracks[0].source["prim"])


@pytest.mark.parametrize("parts", [("RiggedSimple.usdz",), ("skinnedArm.usda",), ("testUsdSkelRoot", "root.usda")])
def test_public_skel_assets(tmp_path, parts):
    path = shared_asset(*parts)
    anim = quatanim.load(path)
    assert anim.tracks and all("[" in t.name for t in anim)
    stage = Usd.Stage.Open(str(path))
    grid = anim.grid(step=0.5)
    baked = anim.resample(times=grid)
    for track in baked:
        attr = stage.GetPrimAtPath(track.source["prim"]).GetAttribute("rotations")
        j = track.source["joint_index"]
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
    out_attr = out_stage.GetPrimAtPath(baked.tracks[0].source["prim"]).GetAttribute("rotations")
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
