"""USD failure modes a user's trial found: bytes that are not UTF-8, hostile package assets, a swapped or
NaN stage range, and .usdz output that depended on where the input was.

Every failure is one line ``quatanim: error: FILE: ...``, exit 1, no traceback, no output, no temporary.
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import time
import zipfile

import pytest

pytest.importorskip("pxr")

from helpers import shared_asset

ROTATING = """#usda 1.0
(
{meta}
)
def Xform "T"
{{
{extra}
    float xformOp:rotateY.timeSamples = {{ 0: 0, 10: 30 }}
    uniform token[] xformOpOrder = ["xformOp:rotateY"]
}}
"""


def quatanim(*args, env=None, **kwargs):
    return subprocess.run([sys.executable, "-m", "quatanim", *map(str, args)], capture_output=True, text=True,
                          timeout=300, env={**os.environ, **(env or {})}, **kwargs)


def one_error_line(proc, path=None):
    """The single line of a file error (warnings apart), after checking the exit status and the form."""
    assert proc.returncode == 1, (proc.returncode, proc.stderr)
    lines = [line for line in proc.stderr.splitlines() if not line.startswith("quatanim: warning:")]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"quatanim: error: {path}: " if path else "quatanim: error: "), lines[0]
    assert "internal error" not in lines[0] and "Traceback" not in proc.stderr
    return lines[0]


# --- 2. bytes that are not UTF-8 ---------------------------------------------------------------------------


@pytest.mark.parametrize("isolation", ["1", "0"])
@pytest.mark.parametrize("command", ["inspect", "resample"])
def test_a_byte_that_is_not_utf8_is_a_one_line_error(tmp_path, isolation, command):
    path = tmp_path / "cafe.usda"
    path.write_bytes(ROTATING.format(meta='    doc = "caf\xe9"', extra="").encode("latin-1"))
    out = tmp_path / "out.json"
    args = [command, path] + (["-o", out] if command == "resample" else [])
    line = one_error_line(quatanim(*args, env={"QUATANIM_USD_ISOLATION": isolation}), path)
    assert line.startswith(f"quatanim: error: {path}: not a readable USD file: ")
    assert "\\xe9" in line and "not UTF-8" in line
    assert "pegtl" not in line  # the parser's grammar rule is noise
    assert not out.exists()


def test_usd_diagnostics_with_bytes_that_are_not_utf8_are_read():
    """A Tf diagnostic whose text is not UTF-8 (pxr raises while decoding it) still gives its text."""
    from quatanim.io.usd.diagnostics import commentary

    class Undecodable:
        @property
        def commentary(self):
            return b"caf\xe9".decode("utf-8")

    assert commentary(Undecodable()) == "caf\\xe9"


def _mutants(source, count, seed):
    data = source.read_bytes()
    rng = random.Random(seed)
    for number in range(count):
        mutant = bytearray(data)
        for _ in range(rng.choice([1, 2, 5, 20])):
            mutant[rng.randrange(len(mutant))] = rng.randrange(256)
        yield number, bytes(mutant)


@pytest.mark.parametrize("asset", ["skinnedArm.usda", "BoxAnimated.usdz"])
def test_bytewise_corruption_is_read_or_a_one_line_error(tmp_path, asset):
    """Random bytes replaced in real assets: every run either succeeds or fails with one line, exit 1."""
    source = shared_asset(asset)
    for number, data in _mutants(source, 12, seed=len(asset)):
        path = tmp_path / f"m{number}{source.suffix}"
        path.write_bytes(data)
        out = tmp_path / f"m{number}.json"
        for args in (("inspect", path), ("resample", path, "-o", out)):
            proc = quatanim(*args)
            if proc.returncode != 0:
                one_error_line(proc, path)
                assert not out.exists()


def test_bytewise_corruption_of_a_non_utf8_doc_names_it(tmp_path):
    """The trial's case: a byte >= 0x80 in a string of skinnedArm.usda."""
    source = shared_asset("skinnedArm.usda")
    text = source.read_bytes()
    quote = text.index(b'"') + 1
    path = tmp_path / "arm.usda"
    path.write_bytes(text[:quote] + b"\xff" + text[quote:])
    assert "not UTF-8" in one_error_line(quatanim("inspect", path), path)


# --- 3. packaging: assets that are not regular files; no temporary on failure or signal ---------------------


def _textured(tmp_path, asset):
    path = tmp_path / "in.usda"
    path.write_text(ROTATING.format(meta="", extra=f"    asset tex = @{asset}@"))
    return path


def _leftovers(folder):
    return sorted(name for name in os.listdir(folder))


@pytest.mark.parametrize("kind", ["fifo", "device", "missing", "folder"])
@pytest.mark.parametrize("where", ["absolute", "relative"])
def test_a_package_asset_that_is_not_a_regular_file_is_refused_naming_it(tmp_path, kind, where):
    target = tmp_path / "tex.png"
    if kind == "fifo":
        os.mkfifo(target)
    elif kind == "device":
        target.symlink_to("/dev/urandom")
    elif kind == "folder":
        target.mkdir()
    source = _textured(tmp_path, target if where == "absolute" else "./tex.png")
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    out = out_dir / "y.usdz"
    proc = quatanim("resample", source, "-o", out, env={"TMPDIR": str(scratch)})
    line = one_error_line(proc, out)
    what = {"fifo": "it is a FIFO", "device": "it is a device", "missing": "no such file",
            "folder": "it is a directory"}[kind]
    assert line == (f"quatanim: error: {out}: cannot package {target}: {what}"
                    + (" (a package holds every file its layer names)" if kind == "missing" else
                       ", not a regular file"))
    assert _leftovers(out_dir) == [] and _leftovers(scratch) == []


@pytest.mark.parametrize("where", ["absolute", "relative"])
def test_udim_tiles_are_packaged_and_each_must_be_a_regular_file(tmp_path, where):
    import zipfile

    (tmp_path / "t.1001.png").write_bytes(b"a")
    (tmp_path / "t.1002.png").write_bytes(b"b")
    pattern = tmp_path / "t.<UDIM>.png" if where == "absolute" else "./t.<UDIM>.png"
    source = _textured(tmp_path, pattern)
    out = tmp_path / "y.usdz"
    proc = quatanim("resample", source, "-o", out)
    assert proc.returncode == 0, proc.stderr
    with zipfile.ZipFile(out) as package:
        tiles = sorted(name for name in package.namelist() if name.endswith(".png"))
        assert [package.read(name) for name in tiles] == [b"a", b"b"]
    out.unlink()
    (tmp_path / "t.1002.png").unlink()
    os.mkfifo(tmp_path / "t.1002.png")
    line = one_error_line(quatanim("resample", source, "-o", out), out)
    assert line == f"quatanim: error: {out}: cannot package {tmp_path / 't.1002.png'}: it is a FIFO, not a regular file"
    assert not out.exists()


def _big_stage(path, prims=60):
    body = "".join(f'def Xform "P{n}"\n{{\n float xformOp:rotateY.timeSamples = {{ 0: 0, 100: {n} }}\n'
                   ' uniform token[] xformOpOrder = ["xformOp:rotateY"]\n}\n' for n in range(prims))
    path.write_text("#usda 1.0\n" + body)


@pytest.mark.parametrize("stage", ["scratch", "layer", "package"])
def test_sigterm_while_packaging_leaves_no_temporary(tmp_path, stage):
    """SIGTERM once the packaging has reached `stage` (its private folder, the layer, the package):
    nothing is left, neither beside the output nor in the temporary folder."""
    source = tmp_path / "big.usda"
    _big_stage(source)
    out_dir, scratch = tmp_path / "out", tmp_path / "scratch"
    out_dir.mkdir()
    scratch.mkdir()
    out = out_dir / "y.usdz"
    proc = subprocess.Popen([sys.executable, "-m", "quatanim", "resample", source, "-o", out, "--step", "0.002"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "TMPDIR": str(scratch)})

    def reached():
        for folder in scratch.glob("quatanim-usdz-*"):
            if stage == "scratch" or ((folder / "layer").exists() and (
                    stage == "layer" or any(folder.glob("*.usdz*")))):
                return True
        return False

    while proc.poll() is None and not reached():
        time.sleep(0.005)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    if proc.returncode == 0:  # it finished first (possible once the package is being written): all of it
        assert stage == "package", stderr
        assert _leftovers(out_dir) == ["y.usdz"] and zipfile.is_zipfile(out)
    else:
        assert proc.returncode == 128 + signal.SIGTERM, stderr
        assert _leftovers(out_dir) == []
    assert _leftovers(scratch) == []


# --- 4. the stage's range -------------------------------------------------------------------------------


def test_a_start_after_the_end_is_the_error_alone(tmp_path):
    source = tmp_path / "swapped.usda"
    source.write_text(ROTATING.format(meta="    startTimeCode = 100\n    endTimeCode = 0", extra=""))
    proc = quatanim("resample", source, "-o", tmp_path / "o.json")
    assert proc.stderr.splitlines() == [
        f"quatanim: error: {source}: the file's start time (100) is after its end time (0); give --start and --end"]
    assert proc.returncode == 1
    assert quatanim("resample", source, "-o", tmp_path / "o.json", "--start", "0", "--end", "10").returncode == 0
    report = quatanim("inspect", source)
    assert report.returncode == 0 and "outside" not in report.stdout and report.stderr == ""


def test_the_usdwg_swapped_asset_is_the_error_alone(tmp_path):
    source = shared_asset("usdwg_test_assets", "foundation", "stage_configuration", "start_end_timeCode",
                          "start_end_timeCodes_swapped.usda")
    proc = quatanim("resample", source, "-o", tmp_path / "o.json")
    assert proc.stderr.splitlines() == [
        f"quatanim: error: {source}: the file's start time (100) is after its end time (0); give --start and --end"]


@pytest.mark.parametrize("meta", ["startTimeCode = nan", "endTimeCode = nan", "startTimeCode = inf",
                                  "startTimeCode = nan\n    endTimeCode = 10"])
def test_a_non_finite_start_or_end_is_the_files_error(tmp_path, meta):
    source = tmp_path / "nan.usda"
    source.write_text(ROTATING.format(meta=f"    {meta}", extra=""))
    out = tmp_path / "o.json"
    line = one_error_line(quatanim("resample", source, "-o", out), source)
    assert "give --start and --end" in line and not out.exists()
    assert quatanim("resample", source, "-o", out, "--start", "0", "--end", "10").returncode == 0


def test_one_finite_start_alone_is_still_no_range(tmp_path):
    source = tmp_path / "start.usda"
    source.write_text(ROTATING.format(meta="    startTimeCode = 5", extra=""))
    out = tmp_path / "o.json"
    assert quatanim("resample", source, "-o", out, "--step", "5").returncode == 0
    import json

    assert json.loads(out.read_text())["tracks"][0]["times"] == [0.0, 5.0, 10.0]


# --- 5. .usdz output does not depend on where the input is ------------------------------------------------


def test_usdz_output_bytes_do_not_depend_on_the_inputs_folder(tmp_path):
    source = shared_asset("InterpolationTest.usdz")
    copy = tmp_path / "elsewhere" / "deeper" / source.name
    copy.parent.mkdir(parents=True)
    shutil.copyfile(source, copy)
    outputs = []
    for number, given in enumerate((source, copy)):
        out = tmp_path / f"d{number}" / "y.usdz"
        out.parent.mkdir()
        assert quatanim("resample", given, "-o", out).returncode == 0
        outputs.append(out.read_bytes())
    assert outputs[0] == outputs[1]
    with zipfile.ZipFile(tmp_path / "d0" / "y.usdz") as archive:
        for name in archive.namelist():
            data = archive.read(name)
            for local in (str(source.parent), str(tmp_path), os.path.expanduser("~")):
                assert local.encode() not in data, (name, local)


def test_usdz_of_an_absolute_texture_holds_no_local_path(tmp_path):
    texture = tmp_path / "textures" / "skin.png"
    texture.parent.mkdir()
    texture.write_bytes(b"\x89PNG not really")
    source = _textured(tmp_path, texture)
    out = tmp_path / "out" / "arm.usdz"
    out.parent.mkdir()
    assert quatanim("resample", source, "-o", out).returncode == 0
    with zipfile.ZipFile(out) as archive:
        assert archive.namelist() == ["arm.usdc", "skin.png"]
        assert str(tmp_path).encode() not in archive.read("arm.usdc")
