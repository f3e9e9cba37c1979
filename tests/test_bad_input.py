"""Every bad input gets one short error line naming the file and place, exit 1 (2 for flags),
no traceback, no output written, and the input left byte for byte as it was."""

import json
import os
import subprocess
import sys

import pytest
from click.testing import CliRunner

from quatanim.cli import main
from quatanim.errors import QuatanimError

GOOD_TRACK = {"name": "arm", "times": [0, 1], "rotations": [[1, 0, 0, 0], [0, 1, 0, 0]]}


def doc(**top):
    return json.dumps({"tracks": [GOOD_TRACK], **top}).encode()


def track(**fields):
    return json.dumps({"tracks": [{**GOOD_TRACK, **fields}]}).encode()


def without(key):
    t = dict(GOOD_TRACK)
    del t[key]
    return json.dumps({"tracks": [t]}).encode()


# (case id, file bytes, fragment the message must contain)
JSON_CASES = [
    ("empty", b"", "invalid JSON: the file is empty"),
    ("whitespace", b"  \n\t ", "invalid JSON: the file is empty"),
    ("not-utf8", b'{"tracks": [{"name": "\xff\xfe"}]}', ":1:23: invalid JSON: the file is not valid UTF-8 text"),
    ("not-utf8-line-3", b'{\n "tracks": [\n  {"name": "caf\xe9"}]}', ":3:16: invalid JSON: the file is not valid UTF-8"),
    ("deep-nesting", b"[" * 100_000 + b"]" * 100_000, "invalid JSON"),
    ("syntax-line-col", b'{"tracks": [\n  {"name": "a",}\n]}', ":2:"),
    ("truncated", b'{"tracks": [{"name": "a", "times": [0, 1', "invalid JSON: unexpected end"),
    ("root-array", b"[]", "expected the document to be a JSON object, got an array"),
    ("root-string", b'"tracks"', "got a string"),
    ("tracks-missing", b'{"format": "quatanim"}', "missing the required key 'tracks'"),
    ("tracks-object", b'{"tracks": {"arm": {}}}', "`tracks`: expected an array, got an object"),
    ("track-number", b'{"tracks": [3]}', "`tracks[0]`: expected a track object, got a number"),
    ("name-missing", without("name"), "`tracks[0]`: expected a non-empty string `name`, got no name"),
    ("name-number", track(name=7), "got a number"),
    ("name-empty", track(name=""), "got an empty name"),
    ("name-duplicate", json.dumps({"tracks": [GOOD_TRACK, GOOD_TRACK]}).encode(), 'track "arm": duplicate track name (track 1)'),
    ("times-missing", without("times"), "missing the required key 'times'"),
    ("times-empty", track(times=[], rotations=[]), "at least one key"),
    ("times-not-array", track(times=5), "`times`: expected an array, got a number"),
    ("times-string", track(times=[0, "1"]), 'key 1, `times`: expected a number, got a string'),
    ("times-bool", track(times=[0, True]), "key 1, `times`: expected a number, got true"),
    ("times-null", track(times=[None, 1]), "key 0, `times`: expected a number, got null"),
    ("times-decreasing", track(times=[1, 0]), "key 1, `times`: expected `times` to be strictly increasing"),
    ("times-duplicate", track(times=[1, 1]), "strictly increasing, got 1 after 1"),
    ("times-nested", track(times=[[0], [1]]), "key 0, `times`: expected a number, got an array"),
    ("rotation-short", track(rotations=[[1, 0, 0, 0], [0, 1, 0]]), "key 1, `rotations`: expected an array of 4 numbers, got 3 entries"),
    ("rotation-too-deep", track(rotations=[[[1, 0, 0, 0]], [[0, 1, 0, 0]]]), "key 0, `rotations`: expected an array of 4 numbers, got 1 entries"),
    ("rotation-string", track(rotations=[[1, 0, 0, 0], ["0", 1, 0, 0]]), "key 1, `rotations`: expected a number, got a string"),
    ("rotation-bool", track(rotations=[[1, 0, 0, 0], [False, 1, 0, 0]]), "key 1, `rotations`: expected a number, got false"),
    ("rotation-not-array", track(rotations=[[1, 0, 0, 0], 1]), "key 1, `rotations`: expected an array of 4 numbers, got a number"),
    ("rotation-count", track(rotations=[[1, 0, 0, 0]]), "one entry of `rotations` per key time (2), got 1"),
    ("rotation-zero", track(rotations=[[1, 0, 0, 0], [0, 0, 0, 0]]), "key 1, `rotations`: expected a nonzero quaternion, got norm 0"),
    ("rotation-tiny-norm", track(rotations=[[1, 0, 0, 0], [1e-300, 0, 0, 0]]), "too small to normalize"),
    ("nan-literal", b'{"tracks": [{"name": "a", "times": [0, NaN], "translations": [[0,0,0],[0,0,0]]}]}', "invalid JSON"),
    ("infinity-literal", b'{"tracks": [{"name": "a", "times": [0, 1], "translations": [[0,0,0],[Infinity,0,0]]}]}', "invalid JSON"),
    ("overflowing-number", b'{"tracks": [{"name": "a", "times": [0, 1e400], "translations": [[0,0,0],[0,0,0]]}]}', "number is infinity"),
    ("overflowing-negative", b'{"tracks": [{"name": "a", "times": [-1e400, 0], "translations": [[0,0,0],[0,0,0]]}]}', "invalid JSON"),
    ("huge-integer", b'{"tracks": [{"name": "a", "times": [0, 1' + b"0" * 400 + b'], "translations": [[0,0,0],[0,0,0]]}]}', "invalid JSON"),
    ("translation-width", track(translations=[[0, 0], [0, 0]]), "key 0, `translations`: expected an array of 3 numbers, got 2 entries"),
    ("no-channels", json.dumps({"tracks": [{"name": "arm", "times": [0]}]}).encode(), "`rotations`, `translations` or `scales`"),
    ("tcps-zero", doc(time_codes_per_second=0), "`time_codes_per_second`: expected a number > 0, got 0"),
    ("tcps-negative", doc(time_codes_per_second=-24), "expected a number > 0, got -24"),
    ("tcps-string", doc(time_codes_per_second="24"), "expected a number > 0, got a string"),
    ("tcps-bool", doc(time_codes_per_second=True), "expected a number > 0, got true"),
    ("wrong-format", doc(format="otio"), """unsupported format "otio"; this reader handles 'quatanim'"""),
    ("newer-version", doc(version=2), "version 2 is newer than this quatanim reads (up to 1)"),
    ("version-zero", doc(version=0), "unknown version 0"),
    ("version-string", doc(version="1"), "`version`: expected an integer version, got a string"),
    ("quaternion-order", doc(quaternion_order="zyxw"), "expected 'wxyz' or 'xyzw', got 'zyxw'"),
    ("unknown-top-key", doc(trakcs=[]), "unknown key 'trakcs' (expected one of: format, version"),
    ("unknown-track-key", track(rotation=[[1, 0, 0, 0]]), "unknown key 'rotation'"),
    ("metadata-not-object", doc(metadata=[1]), "`metadata`: expected an object, got an array"),
    ("euler-bad-order", json.dumps({"tracks": [{"name": "a", "times": [0], "euler": {"order": "XXY", "angles": [[0, 0, 0]]}}]}).encode(), "`euler.order`: expected an axis order"),
    ("euler-and-rotations", track(euler={"order": "XYZ", "angles": [[0, 0, 0], [0, 0, 0]]}), "either 'rotations' or 'euler'"),
    ("euler-degrees-string", json.dumps({"tracks": [{"name": "a", "times": [0], "euler": {"order": "XYZ", "degrees": "yes", "angles": [[0, 0, 0]]}}]}).encode(), "`euler.degrees`: expected true or false"),
    ("multiline-name", track(name="a\nb", times=[0, 0]), 'track "a\\nb", key 1'),
    ("duplicate-key-in-track", b'{"tracks": [{"name": "arm", "times": [0, 1], "times": [0], "rotations": [[1,0,0,0]]}]}',
     'track "arm": the key \'times\' appears twice in one object'),
    ("duplicate-top-key", b'{"tracks": [], "time_codes_per_second": 24, "time_codes_per_second": 30}',
     "the key 'time_codes_per_second' appears twice"),
    ("version-float", doc(version=1.5), "`version`: expected an integer version, got 1.5"),
]


def run(args, input=None):
    return CliRunner().invoke(main, [str(a) for a in args], input=input, catch_exceptions=False)


def assert_clean_failure(result, path, fragment, exit_code=1):
    assert result.exit_code == exit_code, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.output
    assert lines[0].startswith(f"quatanim: error: {path}"), lines[0]
    assert fragment in lines[0], lines[0]
    assert len(lines[0]) < 400
    assert result.stdout == ""


@pytest.mark.parametrize("case, content, fragment", JSON_CASES, ids=[c[0] for c in JSON_CASES])
def test_bad_json(tmp_path, case, content, fragment):
    src = tmp_path / "in.json"
    src.write_bytes(content)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    result = run(["resample", src, "-o", out_dir / "out.json"])
    assert_clean_failure(result, src, fragment)
    assert list(out_dir.iterdir()) == []  # no output, no temporary left behind
    assert src.read_bytes() == content


def test_existing_output_survives_a_failed_run(tmp_path):
    src = tmp_path / "in.json"
    src.write_bytes(track(times=[1, 0]))
    out = tmp_path / "out.json"
    out.write_bytes(b"precious")
    result = run(["resample", src, "-o", out])
    assert result.exit_code == 1
    assert out.read_bytes() == b"precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.json", "out.json"]


GOOD = json.dumps({"tracks": [GOOD_TRACK]}).encode()

PATH_CASES = [
    ("unknown-input-suffix", "in.txt", "out.json", "unknown file type (suffix '.txt'); known suffixes: .json, .usd, .usda, .usdc, .usdz, .gltf, .glb, .bvh"),
    ("missing-input", "missing.json", "out.json", "missing.json: no such file"),
    ("input-is-directory", "indir.json", "out.json", "is a directory, not a file"),
    ("missing-output-directory", "in.json", "nowhere/out.json", "the output folder does not exist"),
    ("output-is-directory", "in.json", "outdir.json", "is a directory; give a file name"),
    ("output-is-input", "in.json", "in.json", "the output is the input file"),
    ("unknown-output-suffix", "in.json", "out.fbx", "unknown file type (suffix '.fbx')"),
    ("no-output-suffix", "in.json", "out", "unknown file type (no suffix)"),
    ("unwritable-output", "in.json", "/proc/quatanim-out.json", "cannot write in /proc"),
    ("output-trailing-slash", "in.json", "new.json/", "the output path ends in a slash, which names a folder"),
    ("output-dir-trailing-slash", "in.json", "outdir.json/", "the output path ends in a slash"),
    ("output-through-a-file", "in.json", "in.txt/out.json", "in.txt is a file, not a folder"),
    ("output-directory-no-suffix", "in.json", "plain", "plain: is a directory; give a file name"),
    ("empty-output-path", "in.json", "", "the output path is empty; give a file name"),
    ("empty-input-path", "", "out.json", "the path is empty; give a file name"),
]


@pytest.mark.parametrize("case, source, target, fragment", PATH_CASES, ids=[c[0] for c in PATH_CASES])
def test_bad_paths(tmp_path, monkeypatch, case, source, target, fragment):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "in.json").write_bytes(GOOD)
    (tmp_path / "in.txt").write_bytes(GOOD)
    (tmp_path / "indir.json").mkdir()
    (tmp_path / "outdir.json").mkdir()
    (tmp_path / "plain").mkdir()
    before = {p.name for p in tmp_path.iterdir()}
    result = run(["resample", source, "-o", target])
    reported = target if "output" in case and case != "unknown-input-suffix" else source
    assert_clean_failure(result, reported, fragment)
    assert {p.name for p in tmp_path.iterdir()} == before
    assert (tmp_path / "in.json").read_bytes() == GOOD


FLAG_CASES = [
    (["--fps", "0"], "invalid value for --fps: expected --fps to be > 0, got 0"),
    (["--fps", "-24"], "invalid value for --fps: expected --fps to be > 0, got -24"),
    (["--step", "-1"], "invalid value for --step: expected --step to be > 0, got -1"),
    (["--step", "nan"], "invalid value for --step: expected --step to be finite, got nan"),
    (["--fps", "24", "--step", "1"], "--fps and --step are mutually exclusive"),
    (["--start", "10", "--end", "0"], "invalid value for --end: expected --end (0) to be at or after --start (10)"),
    (["--step", "1e-12"], "invalid value for --step: the grid from 0 to 1 every 1e-12 would have more than the limit"),
    (["--fps", "1e15"], "invalid value for --fps: the grid from 0 to 1 every 2.4e-14 would have more than the limit"),
    # The file's own step with a far end the caller gave: the flag's fault (exit 2), not the file's.
    (["--end", "1e12"], "invalid value for --end: the grid from 0 to 1e+12 every 1 would have more than the limit"),
    (["--start", "-1e12"], "invalid value for --start: the grid from -1e+12 to 1 every 1 would have more than the"),
    (["--method", "bezier"], "invalid value for '--method': 'bezier' is not one of"),
    (["--extrapolate", "mirror"], "invalid value for '--extrapolate'"),
    (["--rotation-format", "euler:XXZ"], "invalid value for '--rotation-format': expected --rotation-format to be "
                                         "'quat' or 'euler:ORDER[:degrees|radians]'"),
    (["--rotation-format", "euler:XYZ:grads"], "expected the unit in --rotation-format to be 'degrees' or 'radians'"),
    (["--fps", "fast"], "invalid value for '--fps'"),
    (["--animation", "walk"], "in.json: invalid value for --animation: JSON files hold one animation, so "
                              "--animation ('walk') cannot select clips"),
]


@pytest.mark.parametrize("flags, fragment", FLAG_CASES, ids=[" ".join(f) for f, _ in FLAG_CASES])
def test_bad_flags_exit_2(tmp_path, flags, fragment):
    src = tmp_path / "in.json"
    src.write_bytes(GOOD)
    result = run(["resample", src, "-o", tmp_path / "out.json", *flags])
    assert result.exit_code == 2, result.output
    assert result.stderr.startswith("quatanim: error: ") and len(result.stderr.splitlines()) == 1, result.stderr
    assert fragment in result.stderr
    assert "Traceback" not in result.output
    assert not (tmp_path / "out.json").exists()


def test_missing_output_flag_is_a_usage_error(tmp_path):
    result = run(["resample", tmp_path / "in.json"])
    assert result.exit_code == 2 and "give exactly one of -o/--output and --output-dir" in result.stderr
    result = run(["resample", tmp_path / "a.json", tmp_path / "b.json", "-o", tmp_path / "o.json"])
    assert result.exit_code == 2 and "several inputs need --output-dir, not -o" in result.stderr


def test_extrapolate_error_names_the_track(tmp_path):
    src = tmp_path / "in.json"
    src.write_bytes(GOOD)
    result = run(["resample", src, "-o", tmp_path / "o.json", "--extrapolate", "error", "--end", "5"])
    assert_clean_failure(result, src, 'track "arm": sample times [0, 5] leave the key range [0, 1]')
    assert not (tmp_path / "o.json").exists()


def test_no_traceback_in_a_real_process(tmp_path):
    import subprocess
    import sys

    src = tmp_path / "in.json"
    src.write_bytes(b"[" * 5000)
    proc = subprocess.run([sys.executable, "-m", "quatanim", "resample", str(src), "-o", str(tmp_path / "o.json")],
                          capture_output=True, text=True)
    assert proc.returncode == 1
    assert proc.stderr.startswith(f"quatanim: error: {src}:1:") and "Traceback" not in proc.stderr
    assert proc.stdout == ""


def _valid_usdc_bytes(tmp_path):
    from pxr import Gf, Usd, UsdGeom

    path = tmp_path / "valid.usdc"
    stage = Usd.Stage.CreateNew(str(path))
    op = UsdGeom.Xform.Define(stage, "/A").AddOrientOp()
    op.Set(Gf.Quatf(1, 0, 0, 0), 0)
    op.Set(Gf.Quatf(0, 1, 0, 0), 10)
    stage.Save()
    data = path.read_bytes()
    path.unlink()
    return data


USD_CASES = [
    ("truncated-usdc", "in.usdc", lambda tmp: _valid_usdc_bytes(tmp)[:200], "not a readable USD file"),
    ("garbage-usda", "in.usda", lambda tmp: b"#usda 1.0\n( garbage ]]]\n", "not a readable USD file"),
    ("empty-usda", "in.usda", lambda tmp: b"", "not a readable USD file"),
    ("fake-usdz", "in.usdz", lambda tmp: b"PK\x03\x04 this is not a zip", "not a readable USD file"),
    ("binary-junk-usd", "in.usd", lambda tmp: bytes(range(256)) * 4, "not a readable USD file"),
    ("tcps-zero-usda", "in.usda", lambda tmp: b'#usda 1.0\n(\n    timeCodesPerSecond = 0\n)\ndef Xform "A" {\n double3 xformOp:translate.timeSamples = { 0: (0,0,0), 1: (1,0,0) }\n uniform token[] xformOpOrder = ["xformOp:translate"]\n}\n', "timeCodesPerSecond is 0"),
    ("tcps-negative-usda", "in.usda", lambda tmp: b'#usda 1.0\n(\n    timeCodesPerSecond = -1\n)\n', "timeCodesPerSecond is -1"),
    ("tcps-nan-usda", "in.usda", lambda tmp: b'#usda 1.0\n(\n    timeCodesPerSecond = nan\n)\n', "timeCodesPerSecond is nan"),
    ("missing-sublayer", "in.usda", lambda tmp: b'#usda 1.0\n(\n    subLayers = [@nowhere.usda@]\n)\n', "composition error"),
]


@pytest.mark.parametrize("case, name, make, fragment", USD_CASES, ids=[c[0] for c in USD_CASES])
def test_bad_usd(tmp_path, case, name, make, fragment):
    pytest.importorskip("pxr")
    content = make(tmp_path)
    src = tmp_path / name
    src.write_bytes(content)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    for target in ("out.json", "out.usda"):
        result = run(["resample", src, "-o", out_dir / target])
        assert_clean_failure(result, src, fragment)
    assert list(out_dir.iterdir()) == []
    assert src.read_bytes() == content


# What JSON Schema cannot say: relations between values (order, counts, uniqueness, norms) and
# things below the JSON data model (syntax, encoding, repeated keys, number range).
BEYOND_THE_SCHEMA = {
    "times-decreasing", "times-duplicate", "rotation-count", "rotation-zero", "rotation-tiny-norm",
    "name-duplicate", "multiline-name", "duplicate-key-in-track", "duplicate-top-key", "huge-integer",
    "overflowing-number", "overflowing-negative",
}


def _parsed(content):
    try:
        return json.loads(content.decode("utf-8"), parse_constant=lambda name: pytest.fail(f"{name} parsed"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        return None


@pytest.mark.parametrize("case, content, fragment", JSON_CASES, ids=[c[0] for c in JSON_CASES])
def test_schema_agrees_with_the_reader(case, content, fragment):
    """The reader refuses every case; the shipped schema refuses each one it can express."""
    import jsonschema

    from quatanim.io import jsonio

    validator = jsonschema.Draft202012Validator(json.loads(jsonio.schema()))
    with pytest.raises(QuatanimError):
        jsonio.loads(content, "in.json")
    document = None if case in ("nan-literal", "infinity-literal") else _parsed(content)
    if document is None:
        return  # not JSON at all (syntax, encoding, NaN literals, depth): no schema applies
    assert validator.is_valid(document) == (case in BEYOND_THE_SCHEMA), case


# --- inputs that are not regular files, faults while writing, names a format cannot store --------------------

SAMPLE = os.path.join(os.path.dirname(__file__), "..", "samples", "arm.json")


def quatanim_process(*args, timeout=20, **kwargs):
    """The CLI in a real process: a hang fails the test (a timeout) instead of hanging it."""
    if "stdout" not in kwargs:
        kwargs["capture_output"] = True
    return subprocess.run([sys.executable, "-m", "quatanim", *map(str, args)], text=True, timeout=timeout, **kwargs)


def assert_one_line(proc, start, fragment, status=1):
    assert proc.returncode == status, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"quatanim: error: {start}"), proc.stderr
    assert fragment in lines[0], lines[0]


def test_fifo_input_is_refused_at_once(tmp_path):
    fifo = tmp_path / "pipe.json"
    os.mkfifo(fifo)
    proc = quatanim_process("resample", fifo, "-o", tmp_path / "out.json")
    assert_one_line(proc, fifo, "is a named pipe (FIFO), not a regular file")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pipe.json"]


def test_device_linked_as_json_is_refused_before_reading(tmp_path):
    if not os.path.exists("/dev/zero"):
        pytest.skip("no /dev/zero")
    link = tmp_path / "zero.json"
    link.symlink_to("/dev/zero")
    proc = quatanim_process("resample", link, "-o", tmp_path / "out.json")
    assert_one_line(proc, link, "is a character device, not a regular file")


def test_socket_input_is_refused(tmp_path, monkeypatch):
    import socket

    monkeypatch.chdir(tmp_path)  # a socket path must be short
    with socket.socket(socket.AF_UNIX) as server:
        server.bind("sock.json")
        result = run(["resample", "sock.json", "-o", "out.json"])
    assert_clean_failure(result, "sock.json", "is a socket, not a regular file")


def test_input_larger_than_memory_is_refused_before_reading(tmp_path, monkeypatch):
    import quatanim.io

    src = tmp_path / "in.json"
    src.write_bytes(GOOD)
    opened = []
    monkeypatch.setattr(quatanim.io, "available_memory", lambda: 100)
    from quatanim.io import jsonio

    monkeypatch.setattr(jsonio, "read", lambda *a, **k: opened.append(a))
    result = run(["resample", src, "-o", tmp_path / "out.json"])
    assert_clean_failure(result, src, "GiB of memory, more than the 0.0 GiB available")
    assert opened == []


def test_stdin_larger_than_memory_is_refused(tmp_path, monkeypatch):
    import quatanim.io

    monkeypatch.setattr(quatanim.io, "available_memory", lambda: 4 * 1024)
    result = run(["resample", "-", "-o", tmp_path / "out.json"], input=b" " * (2 << 20) + GOOD)
    assert_clean_failure(result, "<stdin>", "standard input holds more than")


@pytest.mark.parametrize("fmt", ["json", "usda"])
def test_stdout_on_a_full_device(fmt):
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full")
    if fmt != "json":
        pytest.importorskip("pxr")
    with open("/dev/full", "w") as full:
        proc = quatanim_process("resample", SAMPLE, "-o", "-", "--format", fmt, stdout=full, stderr=subprocess.PIPE)
    assert_one_line(proc, "<stdout>", "cannot write: No space left on device")


def _limit_file_size():
    import resource

    resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))


@pytest.mark.parametrize("suffix", [".json", ".usda", ".usdc", ".usdz"])
def test_file_size_limit_while_writing(tmp_path, suffix):
    if suffix != ".json":
        pytest.importorskip("pxr")
    out = tmp_path / f"out{suffix}"
    out.write_bytes(b"precious")
    proc = quatanim_process("resample", SAMPLE, "-o", out, "--fps", "500", preexec_fn=_limit_file_size)
    assert_one_line(proc, out, "cannot write")
    assert "File too large" in proc.stderr
    assert out.read_bytes() == b"precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]  # no temporary left behind


SLOW_WRITE = """
import sys, threading, time
from quatanim.io import jsonio

# A helper thread for the kernel to pick, whether or not numpy's BLAS starts one here (Dask sets
# OPENBLAS_NUM_THREADS=1 in the environment of the process that imports it).
threading.Thread(target=time.sleep, args=(600,), daemon=True).start()

write = jsonio.write

def slow(animation, path, **options):
    write(animation, path, **options)
    print("writing", flush=True)  # the temporary file exists now
    # A slow writer returns to Python often, as a real one does (one 60 s sleep would not: a signal that the
    # kernel hands to another thread, such as OpenBLAS's, leaves the main thread asleep and the handler unrun).
    for _ in range(1200):
        time.sleep(0.05)

jsonio.write = slow
from quatanim.cli import main
main(["resample", sys.argv[1], "-o", sys.argv[2]], prog_name="quatanim")
"""


def _other_threads(pid):
    return [int(tid) for tid in os.listdir(f"/proc/{pid}/task") if int(tid) != pid]


def _send_to_thread(pid, tid, signum):
    """The signal to one thread of `pid`, as the kernel may pick any thread that does not block it."""
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    if libc.tgkill(pid, tid, signum) != 0:
        raise OSError(ctypes.get_errno(), "tgkill failed")


def _can_send_to_thread():
    import ctypes

    return sys.platform.startswith("linux") and hasattr(ctypes.CDLL(None), "tgkill")


@pytest.mark.parametrize("receiver", ["process", "other thread"])
@pytest.mark.parametrize("signame, status", [("SIGTERM", 143), ("SIGHUP", 129), ("SIGINT", 130)])
def test_signal_during_a_write_leaves_no_temporary(tmp_path, signame, status, receiver):
    import signal

    if receiver == "other thread" and not _can_send_to_thread():
        pytest.skip("needs Linux's tgkill to pick the receiving thread")
    out = tmp_path / "out.json"
    def default_disposition():  # as from a shell; an inherited SIG_IGN (nohup) is rightly left alone
        signal.signal(getattr(signal, signame), signal.SIG_DFL)

    proc = subprocess.Popen([sys.executable, "-c", SLOW_WRITE, SAMPLE, str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=default_disposition)
    try:
        assert proc.stdout.readline() == "writing\n"
        assert [p.name for p in tmp_path.iterdir() if ".tmp" in p.name]  # the temporary exists
        if receiver == "process":
            proc.send_signal(getattr(signal, signame))
        else:  # what a kill(1) of the process occasionally amounts to: the kernel chose a helper thread
            threads = _other_threads(proc.pid)
            _send_to_thread(proc.pid, threads[0], getattr(signal, signame))
        _, stderr = proc.communicate(timeout=20)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == status, stderr
    assert len(stderr.splitlines()) == 1 and "Traceback" not in stderr, stderr
    assert list(tmp_path.iterdir()) == []


def test_nul_in_a_track_name_is_refused_for_usd_and_kept_by_json(tmp_path):
    pytest.importorskip("pxr")
    src = tmp_path / "in.json"
    src.write_bytes(track(name="arm\u0000left"))
    result = run(["resample", src, "-o", tmp_path / "out.usda"])
    assert_clean_failure(result, tmp_path / "out.usda",
                         'track "arm\\u0000left": USD cannot store the character U+0000 in a track name')
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.json"]
    result = run(["resample", src, "-o", tmp_path / "out.json"])
    assert result.exit_code == 0
    assert json.loads((tmp_path / "out.json").read_text())["tracks"][0]["name"] == "arm\u0000left"


@pytest.mark.parametrize("times, fragment", [
    ([-1e308, 1e308], "expected `times` to span a finite range"),
    ([0, 1e308], "would have more than the limit of 100,000,000 samples"),
])
def test_a_file_whose_span_cannot_be_gridded_is_a_data_error(tmp_path, times, fragment):
    src = tmp_path / "in.json"
    src.write_bytes(track(times=times))
    result = run(["resample", src, "-o", tmp_path / "out.json"])
    assert result.exit_code == 1, result.stderr
    assert result.stderr.startswith(f"quatanim: error: {src}: ") and fragment in result.stderr
    assert "invalid value for" not in result.stderr  # no flag was given, so none is blamed


def test_nan_start_time_code_is_a_data_error_naming_start_and_end(tmp_path):
    pytest.importorskip("pxr")
    src = tmp_path / "in.usda"
    src.write_text('#usda 1.0\n(\n    startTimeCode = nan\n    endTimeCode = 10\n)\ndef Xform "A" {\n'
                   '    double3 xformOp:translate.timeSamples = { 0: (0, 0, 0), 1: (1, 0, 0) }\n'
                   '    uniform token[] xformOpOrder = ["xformOp:translate"]\n}\n')
    result = run(["resample", src, "-o", tmp_path / "out.json"])
    assert_clean_failure(result, src, "the file's own time range and rate give no usable grid "
                                      "(expected start to be finite, got nan); give --start and --end")
    assert run(["resample", src, "-o", tmp_path / "out.json", "--start", "0", "--end", "1"]).exit_code == 0


@pytest.mark.parametrize("suffix", [".json", ".usda"])
def test_a_lone_surrogate_in_a_track_name_is_refused_by_every_writer(tmp_path, suffix):
    import quatanim
    from quatanim.errors import OutputError

    if suffix != ".json":
        pytest.importorskip("pxr")
    anim = quatanim.Animation([quatanim.Track("arm\ud800", [0, 1], [[1, 0, 0, 0], [0, 1, 0, 0]])])
    with pytest.raises(OutputError, match=r"holds U\+D800, a lone surrogate that is not valid Unicode text"):
        quatanim.save(anim, tmp_path / f"out{suffix}")
    with pytest.raises(OutputError, match="lone surrogate"):
        quatanim.save(anim, "-", format=suffix[1:])
    assert list(tmp_path.iterdir()) == []


def test_output_that_is_a_device_or_a_fifo_is_never_replaced(tmp_path):
    fifo = tmp_path / "pipe.json"
    os.mkfifo(fifo)
    proc = quatanim_process("resample", SAMPLE, "-o", fifo)
    assert_one_line(proc, fifo, "is a named pipe (FIFO), not a regular file; give a file name")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pipe.json"]
    if os.path.exists("/dev/null"):
        proc = quatanim_process("resample", SAMPLE, "-o", "/dev/null", "--format", "json")
        assert_one_line(proc, "/dev/null", "is a character device, not a regular file")
        assert not os.path.isfile("/dev/null")


def test_output_through_a_symbolic_link_replaces_its_target_and_keeps_the_link(tmp_path):
    target = tmp_path / "real.json"
    target.write_text("{}")
    link = tmp_path / "link.json"
    link.symlink_to("real.json")
    result = run(["resample", SAMPLE, "-o", link])
    assert result.exit_code == 0, result.stderr
    assert link.is_symlink() and os.readlink(link) == "real.json"
    assert json.loads(target.read_text())["format"] == "quatanim"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.json", "real.json"]


def test_path_too_long_is_one_line(tmp_path):
    out = tmp_path / ("a" * 300 + ".json")
    result = run(["resample", SAMPLE, "-o", out])
    assert result.exit_code == 1
    assert result.stderr == f"quatanim: error: {out}: cannot write: File name too long\n"


def test_closed_stdout_is_one_line():
    proc = quatanim_process("resample", SAMPLE, "-o", "-", stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            preexec_fn=lambda: os.close(1))
    assert_one_line(proc, "<stdout>", "standard output is closed")


def _limit_address_space():
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (3 << 29, 3 << 29))  # 1.5 GiB, as `ulimit -v` would


def test_a_file_too_large_for_ulimit_v_is_refused_before_reading(tmp_path):
    big = tmp_path / "big.json"
    with open(big, "wb") as handle:
        handle.truncate(1 << 30)  # sparse: 1 GiB that costs no disk
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    proc = quatanim_process("resample", big, "-o", tmp_path / "out.json", preexec_fn=_limit_address_space, env=env)
    assert_one_line(proc, big, "the file is 1.0 GiB, and reading it would need about 4.0 GiB of memory, more than")


TINY_BVH = (b"HIERARCHY\nROOT a\n{\n OFFSET 0 0 0\n CHANNELS 3 Zrotation Xrotation Yrotation\n End Site\n {\n"
            b"  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 2\nFrame Time: 1e-320\n0 0 0\n10 0 0\n")


@pytest.mark.parametrize("name, content, fragment", [
    ("in.json", doc(time_codes_per_second=5e-324), "`time_codes_per_second`: expected a rate whose reciprocal"),
    ("in.bvh", TINY_BVH, ":13: expected Frame Time to be at least"),
], ids=["json-subnormal-tcps", "bvh-subnormal-frame-time"])
def test_rate_whose_reciprocal_overflows_is_a_data_error(tmp_path, name, content, fragment):
    src = tmp_path / name
    src.write_bytes(content)
    result = run(["resample", src, "-o", tmp_path / "out.json", "--fps", "30"])
    assert_clean_failure(result, src, fragment)
    assert not (tmp_path / "out.json").exists()


@pytest.mark.parametrize("fps", ["1e-320", "1e-310"])
def test_fps_whose_step_overflows_names_fps(tmp_path, fps):
    src = tmp_path / "in.json"
    src.write_bytes(GOOD)
    result = run(["resample", src, "-o", tmp_path / "out.json", "--fps", fps])
    assert result.exit_code == 2, result.output
    assert len(result.stderr.splitlines()) == 1 and "--fps" in result.stderr, result.stderr
    assert "internal error" not in result.stderr
