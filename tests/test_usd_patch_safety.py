"""What the crate patcher and its fallback must never do: write values the stored type cannot hold, lose a
job to a patcher bug, miss a wrong value, write an attribute's samples twice, or change a file it refuses.

Each test fails against the writer before the review's fixes (see changes/fixusd.md).
"""

import contextlib
import os
import warnings

import numpy as np
import pytest

pxr = pytest.importorskip("pxr")
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt  # noqa: E402

import quatanim  # noqa: E402
from quatanim.errors import InvalidDataError, OutputError  # noqa: E402
from quatanim.io.usd import QuatanimWarning, crate, writing  # noqa: E402
from quatanim.model import Animation, Hierarchy, Joint, Track  # noqa: E402

from helpers import random_quats  # noqa: E402
from test_usd_crate import (  # noqa: E402
    DECLINED, PATCHED, _attribute_file, assert_same_as_usd, make_shot, write_patched, write_reference, writer_log)

HALF_MAX = "half's largest value 65504"
FLOAT_MAX = "float's largest value 3.40282e+38"


@pytest.fixture(autouse=True)
def _in_process(monkeypatch):
    # The stand-ins below live in this process; and numpy's overflow warning must not reach the user.
    monkeypatch.setenv("QUATANIM_USD_ISOLATION", "0")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        yield


def _declined(monkeypatch):
    def decline(*args):
        raise crate.CrateUnsupported("declined by the test")

    monkeypatch.setattr(crate, "patch", decline)


def _with(track, **channels):
    values = {c: getattr(track, c) for c in ("rotations", "translations", "scales")} | channels
    return Track(track.name, track.times, values["rotations"], values["translations"], track.metadata,
                 track.source, values["scales"])


# --- 1. values beyond the stored precision ------------------------------------------------------------


def _new_skeleton():
    times = np.arange(4.0)
    scales = np.ones((4, 3))
    scales[2, 1] = 1e5
    hip = Track("hip", times, np.tile([1.0, 0, 0, 0], (4, 1)), np.zeros((4, 3)))
    knee = Track("knee", times, np.tile([1.0, 0, 0, 0], (4, 1)), np.zeros((4, 3)), scales=scales)
    hierarchy = Hierarchy((Joint("hip", -1, track="hip"), Joint("knee", 0, (0, 1, 0), track="knee")))
    return Animation([hip, knee], 24, source={"hierarchy": hierarchy})


def _skel_input(path):
    """A USD SkelAnimation (half3[] scales, UsdSkel's schema type) and its loaded animation."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdSkel.Root.Define(stage, "/Root")
    skeleton = UsdSkel.Skeleton.Define(stage, "/Root/Skel")
    anim = UsdSkel.Animation.Define(stage, "/Root/Skel/Anim")
    for prim in (skeleton, anim):
        prim.GetJointsAttr().Set(["a", "a/b"])
    skeleton.GetRestTransformsAttr().Set(Vt.Matrix4dArray([Gf.Matrix4d(1)] * 2))
    UsdSkel.BindingAPI.Apply(skeleton.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    for t in (0.0, 10.0):
        anim.GetRotationsAttr().Set(Vt.QuatfArray([Gf.Quatf(1)] * 2), t)
        anim.GetTranslationsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(0)] * 2), t)
        anim.GetScalesAttr().Set(Vt.Vec3hArray([Gf.Vec3h(1)] * 2), t)
    stage.GetRootLayer().Save()
    loaded = quatanim.load(path)
    tracks = list(loaded.tracks)
    big = np.ones((len(tracks[1].times), 3))
    big[1, 2] = -7e4
    tracks[1] = _with(tracks[1], scales=big)
    return loaded.replace_tracks(tracks), f'track "{tracks[1].name}", key 1, `scales`: -70000 exceeds {HALF_MAX}' \
        " (half3[] /Root/Skel/Anim.scales)"


def _xform_input(path, channel):
    """A USD prim with a float3 translate and a half3 scale op, and its loaded animation."""
    stage = Usd.Stage.CreateNew(str(path))
    xf = UsdGeom.Xform.Define(stage, "/W")
    translate = xf.AddTranslateOp(UsdGeom.XformOp.PrecisionFloat)
    scale = xf.AddScaleOp(UsdGeom.XformOp.PrecisionHalf)
    for t in (0.0, 10.0):
        translate.Set(Gf.Vec3f(0, 1, 2), t)
        scale.Set(Gf.Vec3h(1, 1, 1), t)
    stage.GetRootLayer().Save()
    loaded = quatanim.load(path).resample(step=5)
    track = loaded.tracks[0]
    if channel == "translations":
        big = np.zeros((3, 3))
        big[2, 0] = 1e39
        return loaded.replace_tracks([_with(track, translations=big)]), \
            f'track "{track.name}", key 2, `translations`: 1e+39 exceeds {FLOAT_MAX} (float3 /W.xformOp:translate)'
    big = np.ones((3, 3))
    big[0, 1] = 65520.0  # the first value that rounds to infinity in half (65519 rounds to 65504)
    return loaded.replace_tracks([_with(track, scales=big)]), \
        f'track "{track.name}", key 0, `scales`: 65520 exceeds {HALF_MAX} (half3 /W.xformOp:scale)'


@pytest.mark.parametrize("path", ["patch", "fallback"])
@pytest.mark.parametrize("suffix", [".usdc", ".usda", ".usdz", ".usd"])
@pytest.mark.parametrize("scene", ["new skeleton", "skel input", "float3 translate", "half3 scale"])
def test_values_beyond_the_stored_precision_are_refused_before_anything_is_written(
        tmp_path, monkeypatch, scene, suffix, path):
    source = tmp_path / "in" / "in.usda"
    source.parent.mkdir()
    if scene == "new skeleton":
        animation = _new_skeleton()
        where = f'track "knee", key 2, `scales`: 100000 exceeds {HALF_MAX} (half3[] /Root/Skeleton/Animation.scales)'
    elif scene == "skel input":
        animation, where = _skel_input(source)
    else:
        animation, where = _xform_input(source, "translations" if scene == "float3 translate" else "scales")
    if path == "fallback":
        _declined(monkeypatch)
    target = tmp_path / "out" / f"o{suffix}"
    target.parent.mkdir()
    with pytest.raises(InvalidDataError) as raised:
        quatanim.save(animation, target)
    assert str(raised.value) == f"{target}: {where}; nothing was written"
    assert list(target.parent.iterdir()) == []


def test_values_that_round_to_the_largest_half_are_written(tmp_path):
    animation = _new_skeleton()
    knee = animation.tracks[1]
    scales = knee.scales.copy()
    scales[2, 1] = 65519.0
    write_patched(animation.replace_tracks([animation.tracks[0], _with(knee, scales=scales)]), tmp_path / "o.usdc")
    stage = Usd.Stage.Open(str(tmp_path / "o.usdc"))
    stored = UsdSkel.Animation(stage.GetPrimAtPath("/Root/Skeleton/Animation")).GetScalesAttr().Get(2)
    assert np.asarray(stored)[1, 1] == 65504.0


def test_the_patcher_itself_refuses_values_beyond_the_type_unchanged(tmp_path):
    path = _attribute_file(tmp_path / "a.usdc", Sdf.ValueTypeNames.Half3)
    before = path.read_bytes()
    with pytest.raises(crate.CrateUnsupported, match=r"/A\.q: values that are not finite as half3"):
        crate.patch(path, [crate.Samples("/A.q", "half3", np.arange(2.0), np.array([[1.0, 1, 1], [1, 1e5, 1]]))])
    assert path.read_bytes() == before


# --- 2. and 3. a wrong patch: caught by the check (also a middle or held value), then the fallback ---------


def _broken(monkeypatch, name, replacement):
    real = getattr(crate, name)
    monkeypatch.setattr(crate, name, lambda *args: replacement(real, *args))


def _wrong_first(real, out, kind, values, is_array):  # every value rep points one value further
    return np.roll(real(out, kind, values, is_array), -1)


def _wrong_middle(real, out, kind, values, is_array):  # only the middle sample reads the first one's value
    reps = real(out, kind, values, is_array)
    reps[len(reps) // 2] = reps[0]
    return reps


def _wrong_held(real, rows):  # a repeated row points at the next run's value: a wrong de-duplication
    unique, run = real(rows)
    if len(unique) == len(rows):
        return unique, run
    held = np.flatnonzero(np.diff(run) == 0)[0] + 1
    run = run.copy()
    run[held] += 1
    return unique, run


def _held_animation():
    # A held value at keys 1-2, away from the first, middle (3) and last keys.
    rows = np.array([[0.0, 0, 0], [1, 1, 1], [1, 1, 1], [2, 2, 2], [3, 3, 3], [4, 4, 4], [5, 5, 5]])
    return Animation([Track("t", np.arange(7.0), translations=rows)], 24)


@pytest.mark.parametrize("flaw", ["first", "middle", "held"])
def test_a_wrong_patch_falls_back_to_usd_with_one_warning(tmp_path, monkeypatch, flaw):
    if flaw == "held":
        animation = _held_animation()
        _broken(monkeypatch, "_runs", _wrong_held)
    else:
        animation = quatanim.load(make_shot(tmp_path / "shot.usdc")).resample()
        _broken(monkeypatch, "_value_reps", _wrong_first if flaw == "first" else _wrong_middle)
    target = tmp_path / "out" / "o.usdc"
    target.parent.mkdir()
    with pytest.warns(QuatanimWarning) as caught, writer_log() as messages:
        quatanim.save(animation, target)
    lines = [str(w.message) for w in caught if issubclass(w.category, QuatanimWarning)]
    assert len(lines) == 1 and "\n" not in lines[0], lines
    assert lines[0].startswith(f"{target}: the crate patcher wrote a wrong file (")
    assert lines[0].endswith("reads back another value at time "
                             f"{ {'first': 1.0, 'middle': 41.0, 'held': 2.0}[flaw]}); "
                             "wrote it through USD's own authoring instead")
    assert not any(PATCHED in m for m in messages)
    monkeypatch.undo()
    assert os.listdir(target.parent) == ["o.usdc"]
    assert_same_as_usd(target, write_reference(animation, tmp_path / "ref.usdc"))


def test_usd_diagnostics_on_reopening_fall_back_too(tmp_path, monkeypatch):
    animation = _held_animation()
    real = writing.usd_diagnostics

    patched = []

    @contextlib.contextmanager
    def complaining():  # USD complains while the patched file is reopened, not while anything is exported
        with real() as said:
            yield said
        if patched and patched.pop():
            said.append("a USD complaint")

    _broken(monkeypatch, "patch", lambda real_patch, *args: (real_patch(*args), patched.append(True))[0])
    monkeypatch.setattr(writing, "usd_diagnostics", complaining)
    target = tmp_path / "o.usdc"
    with pytest.warns(QuatanimWarning, match=r"USD cannot read it back: a USD complaint\); wrote it through USD"):
        writing.write(animation, str(target))
    monkeypatch.undo()
    assert_same_as_usd(target, write_reference(animation, tmp_path / "ref.usdc"))


def test_a_wrong_patch_whose_fallback_fails_too_is_an_output_error(tmp_path, monkeypatch):
    _broken(monkeypatch, "_value_reps", _wrong_first)
    exports = []
    real = writing._export_layer

    def second_fails(layer, path, display):
        exports.append(path)
        if len(exports) == 2:
            raise OutputError("cannot write: disk full (the test)", writing.Location(path=display))
        return real(layer, path, display)

    monkeypatch.setattr(writing, "_export_layer", second_fails)
    target = tmp_path / "out" / "o.usdc"
    target.parent.mkdir()
    with pytest.warns(QuatanimWarning, match="wrong file"), \
            pytest.raises(OutputError, match=r"disk full \(the test\)"):
        quatanim.save(_held_animation(), target)
    assert len(exports) == 2 and os.listdir(target.parent) == []


def test_the_cli_prints_the_fallback_warning_on_one_line(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from quatanim.cli import main

    source = tmp_path / "in.json"
    quatanim.save(_held_animation(), source)
    _broken(monkeypatch, "_runs", _wrong_held)
    target = tmp_path / "o.usdc"
    result = CliRunner().invoke(main, ["resample", str(source), "-o", str(target)])
    assert result.exit_code == 0, result.output
    lines = [line for line in result.stderr.splitlines() if "crate patcher" in line]
    assert len(lines) == 1 and str(target) in lines[0], result.stderr
    assert target.exists()


# --- 4. an attribute authored twice: the last samples win, on both paths ---------------------------------


@pytest.mark.parametrize("path", ["patch", "fallback", "usda"])
def test_an_attribute_written_twice_holds_the_last_samples(tmp_path, monkeypatch, path):
    rng = np.random.default_rng(4)
    loaded = quatanim.load(make_shot(tmp_path / "shot.usdc", prims=2, keys=4))
    first = loaded.tracks[0]
    times = first.times[::2] + 0.5
    # A second track on the same prim (the same USD record), on other times: the file holds it alone.
    again = Track(first.name + "_again", times, random_quats(rng, len(times)), rng.normal(size=(len(times), 3)),
                  source=first.source)
    animation = loaded.replace_tracks([first, *loaded.tracks[1:], again])
    if path == "fallback":
        _declined(monkeypatch)
    suffix = ".usda" if path == "usda" else ".usdc"
    with writer_log() as messages:
        quatanim.save(animation, tmp_path / f"o{suffix}")
    assert path != "patch" or any(PATCHED in m for m in messages), messages
    assert path != "fallback" or any(DECLINED in m for m in messages), messages
    layer = Sdf.Layer.FindOrOpen(str(tmp_path / f"o{suffix}"))
    prim = first.source["usd"].prim
    for op in ("xformOp:orient", "xformOp:translate"):
        assert layer.ListTimeSamplesForPath(f"{prim}.{op}") == times.tolist()
    stored = np.array(layer.QueryTimeSample(f"{prim}.xformOp:translate", float(times[1])))
    assert stored.tolist() == again.translations[1].tolist()


# --- 5. and 6. the patcher's own refusals and paths ----------------------------------------------------


def test_a_section_refused_after_the_values_leaves_the_file_unchanged(tmp_path, monkeypatch):
    # Sections that need more LZ4 chunks than a buffer counts are refused, and they are known only once the
    # new fields are laid out: still before the file is cut.
    layer = Sdf.Layer.CreateAnonymous(".usdc")
    for index in range(20):  # enough tokens for a TOKENS section of more than 127 bytes
        prim = Sdf.CreatePrimInLayer(layer, f"/A{index}_with_a_long_name")
        prim.specifier = Sdf.SpecifierDef
        Sdf.AttributeSpec(prim, "q", Sdf.ValueTypeNames.Quatf)
    path = tmp_path / "a.usdc"
    layer.Export(str(path))
    before = path.read_bytes()
    monkeypatch.setattr(crate, "_LZ4_MAX_INPUT", 1)
    with pytest.raises(crate.CrateUnsupported, match="over 127 LZ4 chunks"):
        crate.patch(path, [crate.Samples("/A0_with_a_long_name.q", "quatf", np.arange(3.0),
                                         np.tile([0.0, 0, 0, 1], (3, 1)))])
    assert path.read_bytes() == before


@pytest.mark.parametrize(("parent", "token", "expected"), [
    ("/A", "B", "/A/B"),
    ("/", "A", "/A"),
    ("/A.rel", "[/B]", "/A.rel[/B]"),
    ("/A", "{v=x}", "/A{v=x}"),
    ("/A{v=x}", "B", "/A{v=x}B"),
    ("/A.attr", ".expression", "/A.attr.expression"),
    ("/A.attr[/B]", ".mapper[/C]", "/A.attr[/B].mapper[/C]"),
    ("/A", "", "/A/"),  # not a variant or a target (an empty token starts with neither)
])
def test_path_elements_are_joined_as_sdf_spells_them(parent, token, expected):
    assert crate._child(parent, 1, ["x", token]) == expected
