"""Joint hierarchies across glTF, USD skeletons and BVH: every joint's world transform survives each direction.

References: glTF by pygltflib + scipy (node TRS or matrix, LINEAR/STEP samplers), USD by UsdSkel's own
``ComputeJointSkelTransforms``, BVH by forward kinematics of the file's text (scipy's intrinsic Euler).
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from helpers import cli, gltf_channels, shared_asset
from hierarchy_worlds import bvh_worlds, gltf_worlds, usd_worlds

GLTF = [("gltf", "RiggedSimple.gltf"), ("gltf", "RiggedFigure.glb"), ("gltf", "BoxAnimated.gltf")]
USD = [("skinnedArm.usda",), ("testUsdSkelRoot", "root.usda"), ("RiggedSimple.usdz",)]
BVH = [("bvh", name) for name in ("bvhtoolbox_test_freebvh.bvh", "bvhtools_test3.bvh", "cmu_002_01.bvh",
                                   "cmu_002_02.bvh", "cmu_003_01.bvh")]
SOURCES = [*GLTF, *USD, *BVH]


def _kind(path) -> str:
    suffix = str(path).rsplit(".", 1)[-1]
    return {"glb": "gltf", "usda": "usd", "usdc": "usd", "usdz": "usd"}.get(suffix, suffix)


def _usd_seconds(path) -> tuple[np.ndarray, float]:
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(str(path))
    anim = next(p for p in stage.Traverse() if p.IsA(UsdSkel.Animation))
    times = sorted({t for a in anim.GetAttributes() for t in a.GetTimeSamples()})
    tcps = stage.GetTimeCodesPerSecond()
    return np.asarray(times, dtype=np.float64) / tcps, tcps


def _first_second(path, clip=None) -> float:
    kind = _kind(path)
    if kind == "gltf":
        return min(float(times[0]) for _, times, _ in gltf_channels(path, clip).values())
    if kind == "usd":
        return float(_usd_seconds(path)[0][0])
    return 0.0


def worlds(path, seconds=None, clip=None):
    """(seconds, {key: (T, 4, 4)}) of a file: at its own sample times, or at `seconds` (of glTF clip `clip`)."""
    kind = _kind(path)
    if kind == "bvh":
        times, found = bvh_worlds(path)
        if seconds is None:
            return times, found
        # A Frame Time printed to 6 digits (0.008333) means a whole rate (120 fps): frame i is at i / 120 s.
        rate = 1.0 / (times[1] - times[0])
        rate = round(rate) if abs(rate - round(rate)) <= 1e-3 * rate else rate
        return seconds, bvh_worlds(path, seconds * rate)[1]
    as_source = seconds is not None
    if seconds is None:
        if kind == "gltf":
            seconds = np.unique(np.concatenate([times for _, times, _ in gltf_channels(path, clip).values()]))
        else:
            seconds = _usd_seconds(path)[0]
    if kind == "gltf":
        # As a source, the nodes the clip moves and their ancestors (meshes and cameras beside them are no joints).
        return seconds, gltf_worlds(path, seconds, clip, moved_only=as_source)
    return seconds, usd_worlds(path, seconds * _usd_seconds(path)[1])


def assert_same_worlds(source, output, tolerance=1e-4, through_bvh=False, clip=None):
    """`output`'s joints at its own times are `source`'s at the same seconds (or, when a BVH was written on
    the way, the same times from the source's first key: BVH frames start at 0)."""
    seconds, got = worlds(output)
    if through_bvh or _kind(output) == "bvh":
        seconds = seconds + _first_second(source, clip)
    _, want = worlds(source, seconds, clip)
    assert got, "no joints written"
    missing = set(got) - set(want)
    assert not missing, f"joints not in the source: {sorted(missing)[:5]}"
    assert set(got) == set(want)
    size = 1.0 + max(float(np.abs(w[:, :3, 3]).max()) for w in want.values() if w is not None)
    compared = [key for key, matrices in got.items() if matrices is not None and want[key] is not None]
    assert len(compared) == len(got), f"only {len(compared)} of {len(got)} joints tell apart"
    for key in compared:
        off = np.abs(got[key] - want[key])
        assert off[:, :3, :3].max() <= tolerance, (key, off[:, :3, :3].max())
        assert off[:, :3, 3].max() <= tolerance * size, (key, off[:, :3, 3].max())


@pytest.mark.parametrize("target", ["gltf", "usda", "bvh"])
@pytest.mark.parametrize("parts", SOURCES, ids=lambda p: p[-1])
def test_world_transforms_survive_every_direction(tmp_path, parts, target):
    source = shared_asset(*parts)
    if _kind(source) == _kind(f"x.{target}"):
        pytest.skip("same format: the file is rewritten in place, not rebuilt from its hierarchy")
    out = tmp_path / f"out.{target}"
    result = cli("resample", source, "-o", out)
    assert result.exit_code == 0, result.output
    assert_same_worlds(source, out)


@pytest.mark.parametrize("parts", SOURCES, ids=lambda p: p[-1])
def test_world_transforms_survive_two_hops(tmp_path, parts):
    """Through both other formats and back to the first one's kind: a rest pose lost on the way shows."""
    source = shared_asset(*parts)
    kinds = {"gltf": ["usda", "bvh", "gltf"], "usd": ["bvh", "gltf", "usda"], "bvh": ["gltf", "usda", "bvh"]}
    current = source
    for number, target in enumerate(kinds[_kind(source)]):
        out = tmp_path / f"hop{number}.{target}"
        result = cli("resample", current, "-o", out)
        assert result.exit_code == 0, result.output
        current = out
    assert_same_worlds(source, current, through_bvh=True)


@pytest.mark.parametrize("target", ["usda", "bvh"])
@pytest.mark.parametrize("clip", [0, 1, 3, 5, 6, 8])
def test_world_transforms_survive_each_linear_and_step_clip(tmp_path, clip, target):
    """InterpolationTest: nine cubes placed by their rest translations, each moved by one clip. (Its
    CUBICSPLINE clips are baked by the spec's cubic, tested in test_gltf against the spec's formula.)"""
    source = shared_asset("gltf", "InterpolationTest.glb")
    out = tmp_path / f"out.{target}"
    result = cli("resample", source, "--animation", clip, "-o", out)
    if clip in (0, 1) and target == "bvh":  # the scale clips: BVH has no scale channels
        assert result.exit_code == 1
        assert "BVH has no scale channels, and the track scales its joint" in result.stderr
        return
    assert result.exit_code == 0, result.output
    # A new USD skeleton stores scales as half3 (11 significant bits): 1.7 comes back 1.7002.
    assert_same_worlds(source, out, tolerance=1e-3 if clip in (0, 1) else 1e-4, clip=clip)


def _edited(tmp_path, asset, old, new, name):
    """A copy of the shared `asset` named `name` with its one `old` text replaced by `new`."""
    text = shared_asset(asset).read_text()
    assert text.count(old) == 1
    path = tmp_path / name
    path.write_text(text.replace(old, new))
    return path


def _resampled_with_the_same_worlds(source, out):
    """`out`, resampled from `source` by the CLI, after checking that every joint's world transforms match."""
    result = cli("resample", source, "-o", out)
    assert result.exit_code == 0, result.output
    assert_same_worlds(source, out)
    return out


def _rotated_hand(tmp_path):
    """skinnedArm.usda with Hand's rest rotated 90 degrees about Z (the trial's repro)."""
    return _edited(tmp_path, "skinnedArm.usda", "((1,0,0,0),(0,1,0,0),(0,0,1,0),(0,0,2,1))\n        ]",
                   "((0,1,0,0),(-1,0,0,0),(0,0,1,0),(0,0,2,1))\n        ]", "arm.usda")


@pytest.mark.parametrize("target", ["gltf", "bvh"])
def test_usd_rest_rotation_of_an_unanimated_joint_reaches_the_output(tmp_path, target):
    source = _rotated_hand(tmp_path)
    out = _resampled_with_the_same_worlds(source, tmp_path / f"out.{target}")
    _, hand = worlds(out)
    assert not np.allclose(hand[("Shoulder", "Elbow", "Hand")][0, :3, :3], np.eye(3), atol=0.1)


def test_gltf_matrix_root_goes_into_the_bvh_root_channels(tmp_path):
    """RiggedSimple's node 0 has a matrix of -90 degrees about X: the BVH root turns by it on every frame."""
    out = tmp_path / "rs.bvh"
    assert cli("resample", shared_asset("gltf", "RiggedSimple.gltf"), "-o", out).exit_code == 0
    _, found = bvh_worlds(out)
    from scipy.spatial.transform import Rotation

    want = Rotation.from_euler("x", -90, degrees=True).as_matrix()
    (root,) = [world for key, world in found.items() if len(key) == 1]
    np.testing.assert_allclose(root[:, :3, :3], np.broadcast_to(want, (len(root), 3, 3)), atol=1e-12)


def _write_gltf(path, nodes, times, rotations):
    import base64
    import json

    t = np.asarray(times, dtype="<f4")
    q = np.asarray(rotations, dtype="<f4")
    blob = t.tobytes() + q.tobytes()
    doc = {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": nodes,
        "buffers": [{"byteLength": len(blob),
                     "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": t.nbytes},
                        {"buffer": 0, "byteOffset": t.nbytes, "byteLength": q.nbytes}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": t.size, "type": "SCALAR",
                       "min": [float(t.min())], "max": [float(t.max())]},
                      {"bufferView": 1, "componentType": 5126, "count": len(q), "type": "VEC4"}],
        "animations": [{"channels": [{"sampler": 0, "target": {"node": 1, "path": "rotation"}}],
                        "samplers": [{"input": 0, "output": 1}]}],
    }
    path.write_text(json.dumps(doc))
    return path


def _armature(tmp_path, scale=(1.0, 1.0, 1.0)):
    from scipy.spatial.transform import Rotation

    q = Rotation.from_euler("z", np.array([[0.0], [40.0], [80.0]]), degrees=True).as_quat()
    root = {"name": "Armature", "rotation": [0.7071067811865476, 0, 0, 0.7071067811865476], "scale": list(scale),
            "translation": [0.5, 0, 0], "children": [1]}
    hips = {"name": "Hips", "translation": [0, 1, 0], "rotation": [0, 0.3826834323650898, 0, 0.9238795325112867],
            "scale": [1, 1, 1], "children": [2]}
    knee = {"name": "Knee", "translation": [0, 0.5, 0], "rotation": [0, 0, 0.3826834323650898, 0.9238795325112867]}
    return _write_gltf(tmp_path / "armature.gltf", [root, hips, knee], [0.0, 0.5, 1.0], q)


@pytest.mark.parametrize("target", ["usda", "bvh"])
def test_static_node_rotation_reaches_every_format(tmp_path, target):
    _resampled_with_the_same_worlds(_armature(tmp_path), tmp_path / f"out.{target}")


def test_static_node_scale_reaches_usd(tmp_path):
    source = _armature(tmp_path, scale=(2.0, 2.0, 2.0))
    out = tmp_path / "out.usda"
    assert cli("resample", source, "-o", out).exit_code == 0
    assert_same_worlds(source, out)
    shutil.copy(out, tmp_path / "again.usda")
    back = tmp_path / "back.gltf"
    assert cli("resample", tmp_path / "again.usda", "-o", back).exit_code == 0
    assert_same_worlds(source, back)


def test_bvh_refuses_a_rest_scale_naming_the_joint(tmp_path):
    source = _armature(tmp_path, scale=(2.0, 2.0, 2.0))
    result = cli("resample", source, "-o", tmp_path / "out.bvh")
    assert (result.exit_code, result.stderr) == (1, (
        f"quatanim: error: {tmp_path / 'out.bvh'}: joint 'Armature' has a rest scale of 2 2 2, and BVH has no scale "
        "(only scales within 1e-05 of 1 are written as 1)\n"))
    assert not (tmp_path / "out.bvh").exists()


def test_a_sheared_usd_rest_transform_leaves_the_skeleton_out_with_a_warning(tmp_path):
    source = _edited(tmp_path, "skinnedArm.usda", "((1,0,0,0),(0,1,0,0),(0,0,1,0),(0,0,2,1))\n        ]",
                     "((1,0.5,0,0),(0,1,0,0),(0,0,1,0),(0,0,2,1))\n        ]", "sheared.usda")
    result = cli("resample", source, "-o", tmp_path / "out.bvh")
    assert result.exit_code == 1
    assert (f"quatanim: warning: {source}: /Model/Skel.restTransforms: the rest transform of joint "
            "'Shoulder/Elbow/Hand' shears (columns off orthogonal by 0.447); a joint's translation, rotation and "
            "scale cannot hold it, so the skeleton is not kept for BVH, glTF or new USD skeleton output") \
        in result.stderr
    assert result.stderr.endswith(f"quatanim: error: {tmp_path / 'out.bvh'}: BVH needs a joint hierarchy, and this "
                                  "animation has none (read it from a BVH, a USD skeleton or glTF nodes to keep one)\n")
    assert cli("resample", source, "-o", tmp_path / "out.json").exit_code == 0  # the tracks still resample


def test_a_sheared_gltf_matrix_leaves_the_hierarchy_out_with_a_warning(tmp_path):
    # The spec requires matrices that split into T, R, S; as for a sheared USD rest transform, the tracks still
    # read and resample, and only outputs that need the hierarchy are refused.
    import json

    doc = json.loads(shared_asset("gltf", "RiggedSimple.gltf").read_text())
    doc["nodes"][0]["matrix"] = [1, 0, 0, 0, 0.5, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]
    source = tmp_path / "sheared.gltf"
    source.write_text(json.dumps(doc))
    warning = (f"quatanim: warning: {source}: nodes[0].matrix: the rest transform of joint '/#0' shears (columns "
               "off orthogonal by 0.447); a joint's translation, rotation and scale cannot hold it, so the node "
               "hierarchy is not kept for BVH or USD skeleton output\n")
    result = cli("resample", source, "-o", tmp_path / "out.json")
    assert (result.exit_code, result.stderr) == (0, warning)
    result = cli("resample", source, "-o", tmp_path / "out.bvh")
    assert result.exit_code == 1 and result.stderr.startswith(warning)
    assert "BVH needs a joint hierarchy, and this animation has none" in result.stderr
    assert not (tmp_path / "out.bvh").exists()


def test_a_malformed_unanimated_channel_leaves_the_skeleton_out_with_a_warning(tmp_path):
    source = _edited(tmp_path, "skinnedArm.usda", "float3[] translations = [(0,0,2)]",
                     "float3[] translations = [(0,0,2), (0,0,1)]", "held.usda")
    result = cli("resample", source, "-o", tmp_path / "out.gltf")
    assert f"quatanim: warning: {source}: /Model/Skel/Anim.translations has 2 entries for 1 joints, so the " \
        "skeleton is not kept for BVH, glTF or new USD skeleton output" in result.stderr


def test_an_unanimated_channel_of_the_skelanimation_poses_its_joints(tmp_path):
    """Elbow's translation is held by the SkelAnimation (not its rest transform): UsdSkel poses it there."""
    source = _edited(tmp_path, "skinnedArm.usda", "float3[] translations = [(0,0,2)]",
                     "float3[] translations = [(0,1,3)]", "held.usda")
    out = tmp_path / "out.bvh"
    assert cli("resample", source, "-o", out).exit_code == 0
    assert_same_worlds(source, out)


def test_a_zero_rotation_on_an_unanimated_gltf_node_leaves_the_hierarchy_out_with_a_warning(tmp_path):
    import json

    doc = json.loads(shared_asset("gltf", "BoxAnimated.gltf").read_text())
    doc["nodes"][1]["rotation"] = [0, 0, 0, 0]  # an unanimated ancestor of the animated nodes
    source = tmp_path / "box0.gltf"
    source.write_text(json.dumps(doc))
    result = cli("resample", source, "-o", tmp_path / "box0.json", "--fps", 10)
    assert result.exit_code == 0, result.output
    assert result.stderr == (f"quatanim: warning: {source}: nodes[1].rotation: expected a unit quaternion, got a zero "
                             "or non-finite one, so the node hierarchy is not kept for BVH or USD skeleton output\n")
    assert (tmp_path / "box0.json").exists()
