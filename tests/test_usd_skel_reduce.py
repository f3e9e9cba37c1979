"""Reducing into UsdSkel: the joints of one SkelAnimation share its time samples, so they are reduced on
shared times, the kept samples are the input's own keys, and the report counts what the file holds.

Checked with pxr itself: the written SkelAnimation's time samples and values, against the input stage's.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from helpers import cli as run, reduce_with_report, rotation_angle_between, shared_asset

FLOAT32_SLACK = 4e-7  # radians: pxr's GfSlerp of quatf, a few float ulps


def skel_animation(path):
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(str(path))
    return stage, next(UsdSkel.Animation(p) for p in stage.Traverse() if p.IsA(UsdSkel.Animation))


def values(attr, time):
    value = attr.Get(float(time))
    if str(attr.GetTypeName()).startswith("quat"):
        return np.array([[q.GetReal(), *q.GetImaginary()] for q in value], dtype=np.float64)
    return np.array(value, dtype=np.float64)


def channels(anim):
    return {"rotations": anim.GetRotationsAttr(), "translations": anim.GetTranslationsAttr(),
            "scales": anim.GetScalesAttr()}


@pytest.fixture(params=["coarse", "dense"])
def skel_input(request, tmp_path):
    """A SkelAnimation keyed every 4 frames (coarse, written by quatanim from testUsdSkelRoot) or every frame."""
    if request.param == "dense":
        return shared_asset("RiggedSimple.usdz")
    coarse = tmp_path / "coarse.usda"
    made = run("resample", shared_asset("testUsdSkelRoot", "root.usda"), "-o", coarse, "--step", 4)
    assert made.exit_code == 0, made.output
    return coarse


def test_the_joints_of_a_skel_animation_are_reduced_on_shared_times(skel_input, tmp_path):
    out = tmp_path / "keys.usda"
    max_angle, max_distance, max_scale = 0.5, 1e-3, 1e-3
    result, document = reduce_with_report(skel_input, out, max_angle, max_distance, max_scale)
    _stage_in, before = skel_animation(skel_input)  # the stages must outlive their prims
    _stage_out, after = skel_animation(out)
    input_times = before.GetRotationsAttr().GetTimeSamples()
    written = {name: attr.GetTimeSamples() for name, attr in channels(after).items() if attr.GetNumTimeSamples()}
    times = written["rotations"]
    assert all(t == times for t in written.values())  # one set of samples
    tracks = document["tracks"]
    assert len(tracks) == len(before.GetJointsAttr().Get())
    assert {t["keys_out"] for t in tracks} == {len(times)}  # what the file holds, for every joint
    assert {t["keys_in"] for t in tracks} == {len(input_times)}
    assert len(times) < len(input_times)
    assert set(times) <= set(input_times)
    for name in written:
        attr_in, attr_out = channels(before)[name], channels(after)[name]
        for t in times:  # the kept samples are the input's own keys (as quatanim stores them: unit, to an ulp)
            got, expected = values(attr_out, t), values(attr_in, t)
            if name == "rotations":
                got *= np.where(np.sum(got * expected, axis=1) < 0, -1.0, 1.0)[:, None]  # q and -q: one rotation
            np.testing.assert_allclose(got, expected, rtol=2**-22, atol=2**-24)
        for t in input_times:  # and the bound holds at every input key, as pxr interpolates
            got, expected = values(attr_out, t), values(attr_in, t)
            if name == "rotations":
                norm = np.linalg.norm
                error = rotation_angle_between(got / norm(got, axis=1, keepdims=True),
                                               expected / norm(expected, axis=1, keepdims=True)).max()
                assert error <= math.radians(max_angle) + FLOAT32_SLACK
            elif name == "translations":
                assert np.linalg.norm(got - expected, axis=1).max() <= max_distance
            else:
                assert np.abs(got - expected).max() <= max_scale
    lines = result.stderr.splitlines()
    assert lines[-1] == (f"total: {len(tracks) * len(input_times)} -> {len(tracks) * len(times)} keys "
                         f"({100 * len(times) / len(input_times):.1f}%) with slerp")


def test_json_output_keeps_each_joint_its_own_keys(tmp_path):
    """Only a format that shares times makes the joints share them."""
    source = shared_asset("RiggedSimple.usdz")
    report = tmp_path / "report.json"
    result = run("reduce", source, "-o", tmp_path / "keys.json", "--max-angle", 0.5, "--max-distance", 1e-3,
                 "--max-scale", 1e-3, "--report", report, "--quiet")
    assert result.exit_code == 0, result.output
    written = json.loads((tmp_path / "keys.json").read_text())["tracks"]
    counts = [t["keys_out"] for t in json.loads(report.read_text())["tracks"]]
    assert counts == [len(t["times"]) for t in written]
    assert len(set(counts)) > 1  # the joints need different keys


def test_a_new_skeleton_shares_fewer_times_than_the_union_of_each_joints_own_keys(tmp_path):
    """CMU mocap into a new SkelAnimation: the joints searched together, checked by pxr at every frame."""
    from quatanim import io as qio

    clip = shared_asset("bvh", "cmu_002_01.bvh")
    max_angle, max_distance = 2.0, 0.5
    flags = ["--max-angle", max_angle, "--max-distance", max_distance, "--quiet"]
    assert run("reduce", clip, "-o", tmp_path / "own.json", *flags).exit_code == 0
    own = json.loads((tmp_path / "own.json").read_text())["tracks"]
    union = {t for track in own for t in track["times"]}
    out = tmp_path / "keys.usda"
    assert run("reduce", clip, "-o", out, *flags).exit_code == 0
    _stage, anim = skel_animation(out)
    times = anim.GetRotationsAttr().GetTimeSamples()
    assert len(times) < 0.8 * len(union)
    animation = qio.load(str(clip))
    column = {name: index for index, name in enumerate(anim.GetPrim().GetCustomData()["quatanim:trackNames"])}
    frames = np.asarray(animation.tracks[0].times)
    got_rotations = np.stack([values(anim.GetRotationsAttr(), t) for t in frames])
    got_translations = np.stack([values(anim.GetTranslationsAttr(), t) for t in frames])
    for track in animation.tracks:
        got = got_rotations[:, column[track.name]]
        got /= np.linalg.norm(got, axis=1, keepdims=True)
        assert rotation_angle_between(got, track.rotations).max() <= math.radians(max_angle) + FLOAT32_SLACK
        if track.translations is not None:
            distance = np.linalg.norm(got_translations[:, column[track.name]] - track.translations, axis=1)
            assert distance.max() <= max_distance
