"""Hostile USD: crashes inside USD, hangs through composition, wrongly typed or blocked attributes, bad names.

Every case runs the CLI in a subprocess with a timeout, so a crash or a hang fails the test instead of
killing or stalling the suite.
"""

import json
import os
import pickle
import subprocess
import sys

import numpy as np
import pytest

pxr = pytest.importorskip("pxr")
from pxr import Sdf, Tf, Usd  # noqa: E402

import quatanim  # noqa: E402
from quatanim.errors import InvalidDataError, UnsupportedFormatError  # noqa: E402

TIMEOUT = 60


def cli(*args, cwd=None, env=None):
    return subprocess.run([sys.executable, "-m", "quatanim", *map(str, args)], capture_output=True, text=True,
                          timeout=TIMEOUT, cwd=cwd, env=None if env is None else {**os.environ, **env})


#: The reader's thread gets a small stack, so that 10^5 nested prims overflow it: a real crash inside USD.
SMALL_STACK = {"QUATANIM_USD_STACK_MB": "8"}


def nested_xforms(path, depth=100_000):
    """10^5 nested `def Xform` blocks: USD's recursive parser overflows an 8 MiB stack (SIGSEGV)."""
    path.write_text("#usda 1.0\n" + "".join(f'def Xform "x{i}" {{\n' for i in range(depth)) + "}\n" * depth)
    return path


def good_usda(path, tcps=24):
    path.write_text(f"""#usda 1.0
(
    timeCodesPerSecond = {tcps}
)
def Xform "a"
{{
    double3 xformOp:translate.timeSamples = {{ 0: (0, 0, 0), 10: (1, 2, 3) }}
    uniform token[] xformOpOrder = ["xformOp:translate"]
}}
""")
    return path


def one_prim(path, body, order):
    path.write_text(f'#usda 1.0\ndef Xform "a"\n{{\n    {body}\n    uniform token[] xformOpOrder = ["{order}"]\n}}\n')
    return path


def assert_refused(proc, message, outputs=()):
    assert proc.returncode == 1, proc.stderr
    assert proc.stderr.splitlines() == [f"quatanim: error: {message}"]
    for output in outputs:
        assert not os.path.exists(output)


# --- a crash inside USD --------------------------------------------------------------------------


def test_crash_in_usd_is_one_line_and_exit_1(tmp_path):
    bad = nested_xforms(tmp_path / "deep.usda")
    proc = cli("resample", bad, "-o", tmp_path / "out.json", env=SMALL_STACK)
    assert_refused(proc, f"{bad}: USD crashed while reading this file", [tmp_path / "out.json"])
    assert [p.name for p in tmp_path.iterdir()] == ["deep.usda"]


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_crash_in_usd_in_a_batch_names_the_file_and_the_rest_go_on(tmp_path, jobs):
    bad = nested_xforms(tmp_path / "deep.usda")
    good = good_usda(tmp_path / "good.usda")
    out = tmp_path / "baked"
    out.mkdir()
    proc = cli("resample", bad, good, "--output-dir", out, "--format", "json", "--jobs", jobs, "-q",
               env=SMALL_STACK)
    assert proc.returncode == 1
    assert f"quatanim: error: {bad}: USD crashed while reading this file" in proc.stderr.splitlines()
    assert "Traceback" not in proc.stderr and "BrokenProcessPool" not in proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["good.json"]


def test_deep_static_nesting_is_read(tmp_path):
    # With the reader's large stack, USD opens 10^5 levels; asking each prim for its path string would then
    # cost O(depth^2) time. Nothing is animated, so the grid has no keys to span.
    deep = nested_xforms(tmp_path / "deep.usda")
    proc = cli("resample", deep, "-o", tmp_path / "out.json")
    assert proc.returncode == 1 and len(proc.stderr.splitlines()) == 1
    assert proc.stderr.startswith(f"quatanim: error: {deep}: ") and "no keys" in proc.stderr


def test_crash_in_usd_while_writing_is_one_line_and_leaves_nothing(tmp_path):
    # One animated prim above 10^5 static levels: read fine, but flattening it for the output crashes USD.
    body = '    double3 xformOp:translate.timeSamples = { 0: (0, 0, 0), 1: (1, 1, 1) }\n' \
           '    uniform token[] xformOpOrder = ["xformOp:translate"]\n'
    depth = 100_000
    path = tmp_path / "deep.usda"
    levels = "".join(f'def Xform "x{i}" {{\n' for i in range(depth))
    path.write_text("#usda 1.0\n" + f'def Xform "top" {{\n{body}' + levels + "}\n" * (depth + 1))
    out = tmp_path / "out.usdc"
    proc = cli("resample", path, "-o", out)
    if proc.returncode == 0:
        pytest.skip("this USD build flattens 10^5 nested prims without crashing")
    assert_refused(proc, f"{out}: USD crashed while writing this file", [out])
    assert [p.name for p in tmp_path.iterdir()] == ["deep.usda"]


def test_deep_animated_nesting_is_refused(tmp_path):
    depth = 1_200
    body = '    double3 xformOp:translate.timeSamples = { 0: (0, 0, 0), 1: (1, 1, 1) }\n' \
           '    uniform token[] xformOpOrder = ["xformOp:translate"]\n'
    path = tmp_path / "deep.usda"
    path.write_text("#usda 1.0\n" + "".join(f'def Xform "x{i}" {{\n{body}' for i in range(depth)) + "}\n" * depth)
    assert_refused(cli("resample", path, "-o", tmp_path / "out.json"),
                   f"{path}: an animated prim is nested 1001 levels deep; quatanim reads at most 1000 levels")


def test_crash_in_usd_from_python_raises(tmp_path, monkeypatch):
    monkeypatch.setenv("QUATANIM_USD_STACK_MB", "8")
    bad = nested_xforms(tmp_path / "deep.usda")
    with pytest.raises(InvalidDataError, match="USD crashed while reading this file"):
        quatanim.load(bad)


def test_errors_and_warnings_cross_the_process_boundary(tmp_path):
    # The child's QuatanimError comes back with its type, message and location.
    bad = one_prim(tmp_path / "b.usda", "double xformOp:transform.timeSamples = { 0: 1, 10: 2 }", "xformOp:transform")
    with pytest.raises(InvalidDataError) as info:
        quatanim.load(bad)
    assert info.value.location.path == str(bad) and "xformOp:transform" in info.value.message


# --- time metadata reached only through composition --------------------------------------------


def test_tcps_zero_behind_an_expression_variable_is_refused_not_hung(tmp_path):
    (tmp_path / "sub").mkdir()
    good_usda(tmp_path / "sub" / "zero.usda", tcps=0)
    root = tmp_path / "expr.usda"
    root.write_text("""#usda 1.0
(
    expressionVariables = { string SUB = "sub/zero" }
)
def Xform "w" (
    references = @`"${SUB}.usda"`@</a>
)
{
}
""")
    proc = cli("resample", root, "-o", tmp_path / "o.json")
    assert_refused(proc, f"{root}: layer @zero.usda@: timeCodesPerSecond is 0; it must be finite and > 0 "
                         "(USD cannot map time codes to seconds otherwise)", [tmp_path / "o.json"])


def test_tcps_zero_in_a_payload_is_refused(tmp_path):
    good_usda(tmp_path / "sub.usda", tcps=0)
    root = tmp_path / "root.usda"
    root.write_text('#usda 1.0\ndef Xform "w" (\n    payload = @./sub.usda@</a>\n)\n{\n}\n')
    proc = cli("resample", root, "-o", tmp_path / "o.json")
    assert_refused(proc, f"{root}: layer @sub.usda@: timeCodesPerSecond is 0; it must be finite and > 0 "
                         "(USD cannot map time codes to seconds otherwise)")


def test_tcps_zero_in_a_value_clip_is_refused_before_its_values_are_read(tmp_path):
    clip = tmp_path / "clip.usda"
    clip.write_text('#usda 1.0\n(\n    timeCodesPerSecond = 0\n)\ndef "a"\n{\n'
                    "    double3 xformOp:translate.timeSamples = { 0: (0, 0, 0), 10: (1, 2, 3) }\n}\n")
    root = tmp_path / "root.usda"
    root.write_text("""#usda 1.0
def Xform "a" (
    clips = {
        dictionary default = {
            asset[] assetPaths = [@./clip.usda@]
            string primPath = "/a"
            double2[] active = [(0, 0)]
            double2[] times = [(0, 0), (10, 10)]
        }
    }
)
{
    double3 xformOp:translate
    uniform token[] xformOpOrder = ["xformOp:translate"]
}
""")
    assert_refused(cli("resample", root, "-o", tmp_path / "o.json"),
                   f"{root}: layer @clip.usda@: timeCodesPerSecond is 0; it must be finite and > 0 "
                   "(USD cannot map time codes to seconds otherwise)")
    clip.write_text(clip.read_text().replace("timeCodesPerSecond = 0", "timeCodesPerSecond = 24"))
    assert cli("resample", root, "-o", tmp_path / "o.json").returncode == 0  # the clip's values are read


@pytest.mark.parametrize("kind", ["FIFO", "device"])
def test_a_dependency_that_is_not_a_regular_file_is_refused_not_read(tmp_path, kind):
    if kind == "FIFO":
        target = tmp_path / "pipe.usda"
        os.mkfifo(target)  # USD would block forever opening it
        asset, shown, what = "./pipe.usda", str(target), "a FIFO"
    else:
        asset = shown = "/dev/zero"
        what = "a device"
    sub = tmp_path / "sub.usda"
    sub.write_text(f'#usda 1.0\ndef Xform "a" (\n    references = @{asset}@\n)\n{{\n}}\n')
    root = tmp_path / "root.usda"
    root.write_text('#usda 1.0\n(\n    expressionVariables = { string S = "sub" }\n'
                    '    subLayers = [@`"${S}.usda"`@]\n)\n')
    assert_refused(cli("resample", root, "-o", tmp_path / "o.json"),
                   f"{root}: layer @sub.usda@ names @{shown}@, which is {what}, not a USD file")


# --- wrongly typed and blocked attributes ------------------------------------------------------


@pytest.mark.parametrize("body, order, message", [
    ("float3 xformOp:orient.timeSamples = { 0: (0, 0, 0), 10: (1, 1, 1) }", "xformOp:orient",
     "/a.xformOp:orient has values of type float3; an op of this kind holds quatd, quatf, quath"),
    ("double3 xformOp:rotateX.timeSamples = { 0: (0, 0, 0), 10: (1, 1, 1) }", "xformOp:rotateX",
     "/a.xformOp:rotateX has values of type double3; an op of this kind holds double, float, half"),
    ("double xformOp:transform.timeSamples = { 0: 1, 10: 2 }", "xformOp:transform",
     "/a.xformOp:transform has values of type double; an op of this kind holds matrix4d"),
    ("quatf xformOp:scale.timeSamples = { 0: (1, 0, 0, 0), 10: (1, 0, 0, 0) }", "xformOp:scale",
     "/a.xformOp:scale has values of type quatf; an op of this kind holds double3, float3, half3, point3d, "
     "point3f, point3h, vector3d, vector3f, vector3h"),
])
def test_wrongly_typed_ops_are_refused_naming_the_attribute(tmp_path, body, order, message):
    path = one_prim(tmp_path / "typed.usda", body, order)
    assert_refused(cli("resample", path, "-o", tmp_path / "o.json"), f"{path}: {message}", [tmp_path / "o.json"])


@pytest.mark.parametrize("body, order, attr", [
    ("quatf xformOp:orient.timeSamples = { 0: (1, 0, 0, 0), 5: None, 10: (0, 1, 0, 0) }", "xformOp:orient",
     "/a.xformOp:orient"),
    ("double3 xformOp:translate.timeSamples = { 0: None, 10: (1, 2, 3) }", "xformOp:translate",
     "/a.xformOp:translate"),
])
def test_value_blocks_are_refused_naming_the_attribute_and_time(tmp_path, body, order, attr):
    path = one_prim(tmp_path / "blocked.usda", body, order)
    time = "5" if "5: None" in body else "0"
    assert_refused(cli("resample", path, "-o", tmp_path / "o.json"),
                   f"{path}: {attr} is blocked (no value) at time {time}; quatanim cannot resample a blocked "
                   "interval: remove the value block or author a value there")


def test_skel_channel_of_the_wrong_type_is_refused(tmp_path):
    path = tmp_path / "skel.usda"
    path.write_text("""#usda 1.0
def SkelAnimation "anim"
{
    uniform token[] joints = ["a"]
    float3[] rotations.timeSamples = { 0: [(0, 0, 0)], 1: [(1, 0, 0)] }
}
""")
    assert_refused(cli("resample", path, "-o", tmp_path / "o.json"),
                   f"{path}: /anim.rotations has values of type float3[]; a SkelAnimation's rotations are "
                   "quatd[], quatf[], quath[]")


# --- names USD cannot store --------------------------------------------------------------------


@pytest.mark.parametrize("suffix", ["usda", "usdc", "usdz"])
def test_track_name_with_nul_is_refused_at_write_time(tmp_path, suffix):
    src = tmp_path / "in.json"
    src.write_text(json.dumps({"tracks": [
        {"name": "arm\u0000L", "times": [0, 1], "translations": [[0, 0, 0], [1, 1, 1]]},
        {"name": "arm", "times": [0, 1], "translations": [[0, 0, 0], [1, 1, 1]]},
    ]}))
    out = tmp_path / f"o.{suffix}"
    proc = cli("resample", src, "-o", out)
    assert_refused(proc, f'{out}: track "arm\\u0000L": USD strings cannot hold a NUL character (USD would cut '
                         "the track name there); rename the track", [out])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.json"]


def test_names_usd_can_store_round_trip(tmp_path):
    names = ["a\nb", "tab\tx", 'q"uote', "back\\slash", "\x01", "uni€", "emoji😀", '"""triple"""']
    anim = quatanim.Animation([quatanim.Track(n, [0, 1], translations=[[0, 0, 0], [1, 1, 1]]) for n in names])
    for suffix in ("usda", "usdc"):
        quatanim.save(anim, tmp_path / f"o.{suffix}")
        assert [t.name for t in quatanim.load(tmp_path / f"o.{suffix}")] == names


def test_nul_name_refused_from_python_too(tmp_path):
    anim = quatanim.Animation([quatanim.Track("a\0b", [0, 1], translations=[[0, 0, 0], [1, 1, 1]])])
    with pytest.raises(UnsupportedFormatError, match="NUL"):
        quatanim.save(anim, tmp_path / "o.usda")
    assert list(tmp_path.iterdir()) == []


def test_non_finite_samples_never_reach_a_usd_file(tmp_path):
    track = quatanim.Track("t", [0, 1], translations=[[0, 0, 0], [1, 1, 1]])
    bad = track._trusted(np.array([0.0, 1.0]), None, np.array([[0, 0, 0], [np.nan, 1, 1]]))  # as a kernel might
    with pytest.raises(InvalidDataError, match="`translations` is not finite") as info:
        quatanim.save(quatanim.Animation([bad]), tmp_path / "o.usda")
    assert info.value.location.key == 1 and list(tmp_path.iterdir()) == []


# --- provenance is picklable -------------------------------------------------------------------


def test_animation_read_from_usd_pickles_and_writes_the_same(tmp_path):
    src = good_usda(tmp_path / "in.usda")
    anim = quatanim.load(src)
    clone = pickle.loads(pickle.dumps(anim))
    quatanim.save(anim.resample(step=0.5), tmp_path / "a.usda")
    quatanim.save(clone.resample(step=0.5), tmp_path / "b.usda")
    assert (tmp_path / "a.usda").read_bytes() == (tmp_path / "b.usda").read_bytes()


def test_writer_refuses_an_input_that_changed_since_it_was_read(tmp_path):
    src = good_usda(tmp_path / "in.usda")
    anim = quatanim.load(src)
    src.write_text(src.read_text().replace("(1, 2, 3)", "(4, 5, 6)  "))
    with pytest.raises(InvalidDataError, match="changed since it was read"):
        quatanim.save(anim, tmp_path / "o.usda")


# --- diagnostics -------------------------------------------------------------------------------


def test_usd_diagnostics_are_collected_not_printed(capfd):
    from quatanim.io.usd.diagnostics import UsdWarning, report_usd_warnings, usd_diagnostics

    with usd_diagnostics() as said:
        Tf.Warn("first thing USD said")
        Tf.Warn("second thing")
    assert said == ["first thing USD said", "second thing"]
    assert capfd.readouterr().err == ""
    with pytest.warns(UsdWarning) as caught:
        report_usd_warnings(said, "x.usda")
    assert [str(w.message) for w in caught] == ["x.usda: USD: first thing USD said (and 1 more)"]


def test_scaled_matrix_op_warns_on_the_cli(tmp_path):
    path = tmp_path / "scaled.usda"
    path.write_text("""#usda 1.0
def Xform "a"
{
    matrix4d xformOp:transform.timeSamples = {
        0: ( (2, 0, 0, 0), (0, 1, 0, 0), (0, 0, 1, 0), (0, 0, 0, 1) ),
        10: ( (1, 0.5, 0, 0), (0, 1, 0, 0), (0, 0, 1, 0), (0, 0, 0, 1) ),
    }
    uniform token[] xformOpOrder = ["xformOp:transform"]
}
def Xform "b"
{
    double3 xformOp:translate.timeSamples = { 0: (0, 0, 0), 10: (1, 1, 1) }
    uniform token[] xformOpOrder = ["xformOp:translate"]
}
""")
    proc = cli("resample", path, "-o", tmp_path / "out.json")
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines() == [
        f"quatanim: warning: {path}: /a.xformOp:transform has scale, shear or projection; it is left as it is, "
        "not resampled"]
    assert [t["name"] for t in json.loads((tmp_path / "out.json").read_text())["tracks"]] == ["/b"]


def test_stage_opened_by_usd_itself_agrees(tmp_path):
    # Sanity: the files above are what USD says they are (so the refusals are about content, not syntax).
    path = one_prim(tmp_path / "t.usda", "float3 xformOp:orient.timeSamples = { 0: (0, 0, 0) }", "xformOp:orient")
    assert Usd.Stage.Open(str(path)).GetAttributeAtPath("/a.xformOp:orient").GetTypeName() == Sdf.ValueTypeNames.Float3
