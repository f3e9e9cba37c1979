"""Joint names across glTF, USD skeletons and BVH: nodes named by the last path element, round trips exact;
and what BVH output cannot hold refused before any resampling."""

from __future__ import annotations

import json

import pytest
from pygltflib import GLTF2

from helpers import cli, shared_asset


def gltf_node_names(path):
    return [node.name for node in GLTF2().load(str(path)).nodes]


def bvh_joint_names(path):
    return [line.split(None, 1)[1].strip() for line in open(path) if line.split()[:1] in (["ROOT"], ["JOINT"])]


def usd_joints(path):
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(str(path))
    skeleton = next(p for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    return [str(j) for j in UsdSkel.Skeleton(skeleton).GetJointsAttr().Get()]


def test_usd_joint_paths_name_gltf_nodes_by_their_last_element(tmp_path):
    out = tmp_path / "root.glb"
    assert cli("resample", shared_asset("testUsdSkelRoot", "root.usda"), "-o", out).exit_code == 0
    assert gltf_node_names(out) == ["joint1", "joint2", "joint3"]
    result = cli("resample", out, "-o", "-")
    assert result.exit_code == 0, result.output
    assert [t["name"] for t in json.loads(result.stdout)["tracks"]] == [
        "/joint1", "/joint1/joint2", "/joint1/joint2/joint3"]


def test_usd_to_gltf_to_usd_keeps_the_joint_paths(tmp_path):
    source = shared_asset("testUsdSkelRoot", "root.usda")
    assert cli("resample", source, "-o", tmp_path / "a.gltf").exit_code == 0
    assert cli("resample", tmp_path / "a.gltf", "-o", tmp_path / "b.usda").exit_code == 0
    assert usd_joints(tmp_path / "b.usda") == usd_joints(source)


@pytest.mark.parametrize("target", ["bvh", "gltf"])
def test_bvh_names_survive_a_usd_skeleton(tmp_path, target):
    """``mixamorig:Hips`` is no USD identifier: the joint path says ``mixamorig_Hips``, the stored name says it all."""
    source = shared_asset("bvh", "bvhtoolbox_test_freebvh.bvh")
    assert cli("resample", source, "-o", tmp_path / "f.usda").exit_code == 0
    assert usd_joints(tmp_path / "f.usda")[0] == "mixamorig_Hips"
    out = tmp_path / f"f.{target}"
    assert cli("resample", tmp_path / "f.usda", "-o", out).exit_code == 0
    names = bvh_joint_names(out) if target == "bvh" else gltf_node_names(out)
    assert names == bvh_joint_names(source)
    assert names[0] == "mixamorig:Hips"


def test_gltf_names_survive_usd_and_bvh(tmp_path):
    source = shared_asset("gltf", "RiggedSimple.gltf")
    doc = json.loads(source.read_text())
    for node, name in zip(doc["nodes"], ["Armature", "Body", "Root Bone", "Tip:Bone", "Skeleton Base"], strict=False):
        node["name"] = name
    named = tmp_path / "named.gltf"
    named.write_text(json.dumps(doc))
    want = [doc["nodes"][i]["name"] for i in (0, 4, 2, 3)]  # the chain the clip moves, parent first
    assert cli("resample", named, "-o", tmp_path / "a.usda").exit_code == 0
    assert cli("resample", tmp_path / "a.usda", "-o", tmp_path / "b.gltf").exit_code == 0
    assert gltf_node_names(tmp_path / "b.gltf") == want
    assert cli("resample", tmp_path / "a.usda", "-o", tmp_path / "c.bvh").exit_code == 0
    assert bvh_joint_names(tmp_path / "c.bvh") == [name.replace(" ", "_") for name in want]  # BVH names are words


def test_bvh_without_a_hierarchy_is_refused_before_resampling(tmp_path, monkeypatch):
    from quatanim import pipeline

    def no_work(*args, **kwargs):
        raise AssertionError("resampled before refusing")

    monkeypatch.setattr(pipeline, "_resample_to", no_work)
    source = shared_asset("usdwg_test_assets", "_common", "animated_cube_translation.usda")
    out = tmp_path / "cube.bvh"
    result = cli("resample", source, "-o", out)
    assert (result.exit_code, result.stderr) == (1, (
        f"quatanim: error: {out}: BVH needs a joint hierarchy, and this animation has none (read it from a BVH, "
        "a USD skeleton or glTF nodes to keep one)\n"))
    assert not out.exists()
    result = cli("resample", source, "-o", "-", "--format", "bvh")
    assert result.stderr.startswith(f"quatanim: error: {source}: BVH needs a joint hierarchy")


def test_bvh_rest_scale_is_refused_before_resampling(tmp_path, monkeypatch):
    from quatanim import pipeline

    monkeypatch.setattr(pipeline, "_resample_to", lambda *a, **k: pytest.fail("resampled before refusing"))
    doc = json.loads(shared_asset("gltf", "RiggedSimple.gltf").read_text())
    doc["nodes"][4]["scale"] = [1.0, 1.5, 1.0]
    source = tmp_path / "scaled.gltf"
    source.write_text(json.dumps(doc))
    out = tmp_path / "out.bvh"
    result = cli("resample", source, "-o", out)
    assert (result.exit_code, result.stderr) == (1, (
        f"quatanim: error: {out}: joint '#4' has a rest scale of 1 1.5 1, and BVH has no scale "
        "(only scales within 1e-05 of 1 are written as 1)\n"))


def test_json_track_names_with_a_slash_stay_whole_as_new_gltf_nodes(tmp_path):
    # Only a joint's USD path gives its last element (the node sits under its parent); flat tracks keep theirs.
    source = tmp_path / "lr.json"
    source.write_text(json.dumps({"tracks": [
        {"name": "L/hand", "times": [0, 1], "rotations": [[1, 0, 0, 0], [0, 1, 0, 0]]},
        {"name": "R/hand", "times": [0, 1], "rotations": [[1, 0, 0, 0], [0, 0, 1, 0]]}]}))
    out = tmp_path / "lr.gltf"
    assert cli("resample", source, "-o", out, "--fps", 4).exit_code == 0
    assert [n.get("name") for n in json.loads(out.read_text())["nodes"]] == ["L/hand", "R/hand"]
