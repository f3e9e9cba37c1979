"""The CLI end to end, against scipy's Slerp as the reference."""

import json
import subprocess
import sys

import click
import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial.transform import Rotation, Slerp

from quatanim import __version__
from quatanim.cli import main

from helpers import SAMPLES, random_quats, rotation_angle_between, wxyz_to_xyzw, xyzw_to_wxyz


def run(*args, input=None):
    return CliRunner().invoke(main, list(map(str, args)), input=input, catch_exceptions=False)


def write_doc(path, doc):
    path.write_text(json.dumps(doc))
    return path


def tricky_tracks(rng):
    """Random signs, non-uniform times, equal and nearly opposite keys, different ranges."""
    q = random_quats(rng, 40)
    q[5] = q[4]  # equal keys
    q[9] = -q[8] * (1 - 1e-12)  # the same rotation stored with the opposite sign
    q[15] = -q[14] + 1e-7 * rng.normal(size=4)  # nearly opposite quaternions: nearly the same rotation
    q[15] /= np.linalg.norm(q[15])
    times_a = np.cumsum(rng.uniform(0.2, 5, 40))
    times_b = 10 + np.cumsum(rng.uniform(0.5, 2, 12))
    return [
        {"name": "a", "times": times_a.tolist(), "rotations": q.tolist()},
        {"name": "b", "times": times_b.tolist(), "rotations": random_quats(rng, 12).tolist(),
         "translations": rng.normal(size=(12, 3)).tolist()},
    ]


def reference(track, grid, order="wxyz"):
    keys = np.array(track["rotations"])
    if order == "wxyz":
        keys = wxyz_to_xyzw(keys)
    times = np.array(track["times"])
    clipped = np.clip(grid, times[0], times[-1])  # hold outside the key range
    return xyzw_to_wxyz(Slerp(times, Rotation.from_quat(keys))(clipped).as_quat())


@pytest.mark.parametrize("order", ["wxyz", "xyzw"])
@pytest.mark.parametrize("grid_flags", [[], ["--fps", "60"], ["--step", "0.37"]])
def test_resample_matches_scipy(tmp_path, rng, order, grid_flags):
    tracks = tricky_tracks(rng)
    if order == "xyzw":
        for t in tracks:
            t["rotations"] = np.array(t["rotations"])[:, [1, 2, 3, 0]].tolist()
    src = write_doc(tmp_path / "in.json", {"time_codes_per_second": 30, "quaternion_order": order, "tracks": tracks})
    result = run("resample", src, "-o", tmp_path / "out.json", *grid_flags)
    assert result.exit_code == 0, result.output
    out = json.loads((tmp_path / "out.json").read_text())
    assert out["quaternion_order"] == order and out["time_codes_per_second"] == 30
    grid = np.array(out["tracks"][0]["times"])
    step = {"": 1.0, "--fps": 30 / 60, "--step": 0.37}[grid_flags[0] if grid_flags else ""]
    start = min(t["times"][0] for t in tracks)
    end = max(t["times"][-1] for t in tracks)
    k = np.arange(int(np.floor((end - start) / step + 1e-9)) + 1)
    uniform = start + (k * 30) / 60 if grid_flags[:1] == ["--fps"] else start + k * step  # exact times with fps
    expected = uniform if np.isclose(uniform[-1], end, rtol=0, atol=1e-9 * step) else np.append(uniform, end)
    np.testing.assert_array_equal(grid, expected)  # the end pose is kept
    for track_in, track_out in zip(tracks, out["tracks"], strict=True):
        assert track_out["times"] == out["tracks"][0]["times"]  # one grid for all tracks
        got = np.array(track_out["rotations"])
        if order == "xyzw":
            got = got[:, [3, 0, 1, 2]]
        assert rotation_angle_between(got, reference(track_in, grid, order)).max() <= 1e-9
        assert np.abs(np.linalg.norm(got, axis=1) - 1).max() <= 1e-12
        assert np.all(np.sum(got[1:] * got[:-1], axis=1) >= 0)
    b_in, b_out = tracks[1], out["tracks"][1]
    expected = np.stack([np.interp(grid, b_in["times"], np.array(b_in["translations"])[:, d]) for d in range(3)], 1)
    np.testing.assert_allclose(b_out["translations"], expected, atol=1e-12)


def test_fps_uses_time_codes_per_second(tmp_path):
    src = write_doc(tmp_path / "in.json", {"time_codes_per_second": 48, "tracks": [
        {"name": "a", "times": [0, 96], "translations": [[0, 0, 0], [2, 0, 0]]}]})
    assert run("resample", src, "-o", tmp_path / "o.json", "--fps", "24").exit_code == 0
    times = json.loads((tmp_path / "o.json").read_text())["tracks"][0]["times"]
    assert times == [2.0 * k for k in range(49)]  # 48 time codes per second / 24 fps = every 2 time codes


def test_start_end_and_stdout(tmp_path):
    result = run("resample", SAMPLES / "arm.json", "-o", "-", "--start", "-6", "--end", "36", "--step", "6")
    assert result.exit_code == 0
    doc = json.loads(result.stdout)
    assert doc["tracks"][0]["times"] == [-6.0, 0.0, 6.0, 12.0, 18.0, 24.0, 30.0, 36.0]


def test_stdin_input(tmp_path):
    text = (SAMPLES / "arm.json").read_text()
    result = run("resample", "-", "-o", "-", "--step", "10", input=text)
    assert result.exit_code == 0
    assert json.loads(result.stdout)["tracks"][0]["times"] == [0.0, 10.0, 20.0, 30.0]


def test_track_filter(tmp_path):
    result = run("resample", SAMPLES / "arm.json", "-o", "-", "--track", "elb*")
    assert [t["name"] for t in json.loads(result.stdout)["tracks"]] == ["elbow"]
    result = run("resample", SAMPLES / "arm.json", "-o", "-", "--track", "nope")
    assert result.exit_code == 1 and "no track matches 'nope'" in result.stderr


def test_existing_output_is_replaced_atomically(tmp_path):
    out = tmp_path / "o.json"
    out.write_text("old")
    assert run("resample", SAMPLES / "top.json", "-o", out).exit_code == 0
    assert json.loads(out.read_text())["format"] == "quatanim"
    assert [p.name for p in tmp_path.iterdir()] == ["o.json"]  # no temporary file left behind


def test_version_and_help():
    assert run("--version").output.strip() == f"quatanim {__version__}"
    assert "quatanim inspect samples/top.json" in run("--help").output
    help_text = run("resample", "--help").output
    assert "Examples:" in help_text and "quatanim resample samples/arm.json" in help_text


def test_schema_command_prints_the_shipped_schema():
    doc = json.loads(run("schema").output)
    assert doc["title"].startswith("quatanim keyframe document, version 1")


def test_python_dash_m_and_help_does_not_import_pxr():
    code = "import sys, runpy; sys.argv=['quatanim','--help']\ntry:\n runpy.run_module('quatanim', run_name='__main__')\nexcept SystemExit: pass\nprint('pxr' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "Commands:" in out and out.strip().endswith("False")


def test_json_resample_does_not_import_pxr(tmp_path):
    code = (
        "import sys; from quatanim.cli import main\n"
        f"try:\n main(['resample', {str(SAMPLES / 'arm.json')!r}, '-o', {str(tmp_path / 'o.json')!r}])\n"
        "except SystemExit: pass\nprint('pxr' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


@pytest.mark.parametrize("command", [["resample", str(SAMPLES / "arm.json"), "-o", "{out}.glb"],
                                     ["reduce", str(SAMPLES / "arm.json"), "-o", "{out}.json", "-q"]])
def test_json_to_gltf_and_reduce_load_no_usd_code(tmp_path, command):
    # Not pxr, and not quatanim's USD adapter either: the adapters share warnings and rest poses through
    # modules of their own, so a glTF or BVH run never loads the USD package.
    args = [a.format(out=tmp_path / "o") for a in command]
    code = ("import sys; from quatanim.cli import main\n"
            f"try:\n main({args!r})\nexcept SystemExit: pass\n"
            "print(sorted(m for m in sys.modules if m == 'pxr' or m.startswith('quatanim.io.usd')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


# --- start-up, the format registry, option rules in the library -------------------------------------------

HELP_PROBE = """
import sys
from quatanim.cli import main
try:
    main(sys.argv[1:], prog_name="quatanim")
except SystemExit:
    pass
heavy = sorted(name for name in ("numpy", "pxr", "scipy", "pygltflib") if name in sys.modules)
print("heavy:", ",".join(heavy))
"""


@pytest.mark.parametrize("args", [["--help"], ["resample", "--help"], ["--version"]])
def test_help_imports_neither_numpy_nor_pxr(args):
    proc = subprocess.run([sys.executable, "-c", HELP_PROBE, *args], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[-1] == "heavy: "


def test_import_quatanim_is_lazy_and_names_resolve():
    code = ("import sys, quatanim\nprint('numpy' in sys.modules)\n"
            "print(quatanim.Animation.__module__, quatanim.load.__module__, quatanim.OptionError.__mro__[1].__name__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.split() == ["False", "quatanim.model", "quatanim.io", "QuatanimError"]


def test_unknown_top_level_name_is_an_attribute_error():
    import quatanim

    with pytest.raises(AttributeError, match="has no attribute 'Animtion'"):
        quatanim.Animtion  # noqa: B018


@pytest.mark.parametrize("command", ["resample", "reduce"])
@pytest.mark.parametrize("fmt", ["usdc", "usdz", "glb"])
def test_binary_format_to_stdout_is_refused_before_any_work(tmp_path, fmt, command):
    missing = tmp_path / "not-read.json"  # never opened: the refusal comes first
    result = run(command, missing, "-o", "-", "--format", fmt)
    assert result.exit_code == 2
    assert result.stdout == ""
    assert result.stderr == (f"quatanim: error: {fmt} is a binary format and cannot be written to standard output; "
                             f"give -o FILE.{fmt} (see 'main {command} --help')\n")


def test_binary_format_to_stdout_is_refused_by_the_library():
    import quatanim
    from quatanim.errors import UnsupportedFormatError

    anim = quatanim.load(SAMPLES / "arm.json")
    with pytest.raises(UnsupportedFormatError, match="usdz is a binary format and cannot be written to standard"):
        quatanim.save(anim, "-", format="usdz")


def test_unknown_writer_option_is_an_unsupported_format_error(tmp_path):
    import quatanim
    from quatanim.errors import UnsupportedFormatError

    anim = quatanim.load(SAMPLES / "arm.json")
    with pytest.raises(UnsupportedFormatError, match=r"the JSON writer has no option 'override' \(its options: "
                                                     r"rotation_format, angular_velocities\)"):
        quatanim.save(anim, tmp_path / "o.json", override=True)
    assert list(tmp_path.iterdir()) == []


def test_registry_drives_suffixes_and_format_choices():
    from quatanim import io

    names = io.format_names()
    assert names == ("json", "usd", "gltf", "bvh", "usda", "usdc", "usdz", "glb")  # names, then other suffixes
    assert len({fmt.name for fmt in io.FORMATS}) == len(io.FORMATS)
    suffixes = [s for fmt in io.FORMATS for s in fmt.suffixes]
    assert len(suffixes) == len(set(suffixes))
    for fmt in io.FORMATS:
        for suffix in fmt.suffixes:
            assert io.find_format(f"shot{suffix.upper()}") == (fmt, suffix)
        assert io.find_format("-", fmt.name) == (fmt, fmt.suffixes[0])
        assert set(fmt.binary) <= set(fmt.suffixes)
    assert io.find_format("-")[0].name == io.STDIO_FORMAT
    help_text = run("resample", "--help").output
    assert "[json|usd|gltf|bvh|usda|usdc|usdz|glb]" in help_text


def test_every_writable_format_has_a_writer_taking_its_options():
    import inspect as pyinspect

    from quatanim import io

    for fmt in io.FORMATS:
        module = fmt.adapter()
        assert callable(module.read) == fmt.readable
        if fmt.writable:
            params = list(pyinspect.signature(module.write).parameters.values())[2:]  # after (animation, path)
            # Keyword-only parameters are Python-only switches (such as USD's `isolate`), not writer options.
            taken = {p.name for p in params if p.kind not in (p.VAR_KEYWORD, p.KEYWORD_ONLY)}
            assert taken == set(fmt.writer_options), fmt.name
        if len(fmt.binary) < len(fmt.suffixes):  # some suffix is text: it must go to stdout
            assert callable(module.dumps)


def test_batch_output_names_come_from_the_registry(tmp_path):
    from quatanim import pipeline

    pairs = pipeline.batch_outputs(["a/x.JSON", "b/y.usda"], str(tmp_path), "usd")
    assert pairs == [("a/x.JSON", str(tmp_path / "x.usd")), ("b/y.usda", str(tmp_path / "y.usd"))]
    pairs = pipeline.batch_outputs(["a/x.JSON", "b/y.usda"], str(tmp_path), None)
    assert [target for _, target in pairs] == [str(tmp_path / "x.json"), str(tmp_path / "y.usda")]


def test_json_holds_one_animation():
    import quatanim
    from quatanim.errors import OptionError

    clips = quatanim.load_clips(SAMPLES / "arm.json")
    assert len(clips) == 1 and [t.name for t in clips[0]] == [t.name for t in quatanim.load(SAMPLES / "arm.json")]
    with pytest.raises(OptionError, match=r"JSON files hold one animation, so `animations` \('walk'\) cannot") as info:
        quatanim.load(SAMPLES / "arm.json", animations=["walk"])
    assert info.value.parameter == "animations"
    with pytest.raises(OptionError):
        quatanim.load_clips(SAMPLES / "arm.json", animations=("0",))


SETTINGS_REFUSALS = [
    ({"step": 1, "fps": 24}, "OptionError", "fps", "Give either `step` or `fps`, not both."),
    ({"step": 0}, "GridError", "step", "Expected `step` to be > 0, got 0."),
    ({"fps": float("inf")}, "GridError", "fps", "Expected `fps` to be finite, got inf."),
    ({"start": 5, "end": 1}, "GridError", "end", "Expected `end` (1) to be at or after `start` (5)."),
    ({"start": float("nan")}, "GridError", "start", "Expected `start` to be finite, got nan."),
    ({"method": "cubic"}, "OptionError", "method", "Expected `method` to be one of"),
    ({"extrapolate": "mirror"}, "OptionError", "extrapolate", "Expected `extrapolate` to be one of 'hold', 'cycle'"),
    ({"translation": "bezier"}, "OptionError", "translation", "Expected `translation` to be one of 'linear'"),
    ({"writer_options": {"rotation_format": "euler:XXY"}}, "OptionError", "rotation_format",
     "Expected `rotation_format` to be 'quat' or 'euler:ORDER[:degrees|radians]'"),
    ({"tracks": "arm"}, "OptionError", "tracks", "Expected `tracks` to be a tuple of strings, got 'arm'."),
    ({"animations": (0,)}, "OptionError", "animations", "Expected `animations` to be a tuple of strings"),
    ({"output_format": "fbx"}, "UnsupportedFormatError", None, "Expected `output_format` to be one of json, usd"),
    ({"writer_options": {"compress": True}}, "UnsupportedFormatError", None, "no writer has the option 'compress'"),
]


@pytest.mark.parametrize("options, error, parameter, message", SETTINGS_REFUSALS,
                         ids=[" ".join(map(str, o)) for o, *_ in SETTINGS_REFUSALS])
def test_settings_refuse_bad_options_from_python(options, error, parameter, message):
    from quatanim import interpolate
    from quatanim.errors import QuatanimError
    from quatanim.pipeline import Settings

    with pytest.raises(QuatanimError) as info:
        Settings(**options)
    assert type(info.value).__name__ == error
    assert isinstance(info.value, ValueError)
    assert getattr(info.value, "parameter", None) == parameter
    assert str(info.value).startswith(message)
    if options.get("method"):
        assert str(info.value).endswith(f"{', '.join(map(repr, interpolate.METHODS))}, got 'cubic'.")


def test_settings_accept_and_normalise_good_options():
    import pickle

    from quatanim.pipeline import Settings

    settings = Settings(fps=60, tracks=["arm"], animations=["walk"], writer_options={"rotation_format": "quat"})
    assert settings.tracks == ("arm",) and settings.animations == ("walk",)
    assert settings.writer_options == {}  # quaternions are the default: nothing for the writer
    assert pickle.loads(pickle.dumps(settings)) == settings  # settings travel to worker processes


def test_cli_choices_are_the_library_tuples():
    from quatanim import cli, interpolate

    choices = {p.name: tuple(p.type.choices) for p in cli.resample.params if isinstance(p.type, click.Choice)}
    assert choices["method"] == interpolate.METHODS
    assert choices["extrapolate"] == interpolate.EXTRAPOLATIONS
    assert choices["translation"] == interpolate.TRANSLATION_MODES


def test_a_flag_is_blamed_only_when_given(tmp_path):
    src = write_doc(tmp_path / "in.json", {"tracks": [{"name": "a", "times": [0, 1e12], "translations": [[0] * 3] * 2}]})
    result = run("resample", src, "-o", tmp_path / "o.json")
    assert result.exit_code == 1
    assert result.stderr.startswith(f"quatanim: error: {src}: the file's own time range and rate give no usable grid")
    assert result.stderr.rstrip().endswith("; give --step or --fps")
    result = run("resample", src, "-o", tmp_path / "o.json", "--fps", "1e9")
    assert result.exit_code == 2
    assert result.stderr.startswith("quatanim: error: invalid value for --fps: the grid from 0 to 1e+12 every 2.4e-08")


def test_library_errors_pickle_with_their_location():
    import pickle

    from quatanim.errors import InvalidDataError, Location, OptionError
    from quatanim.interpolate import OutOfRangeError

    for error in (InvalidDataError("bad", Location(path="a.json", track="arm", key=3)),
                  OptionError("Expected `fps` to be > 0, got 0.", "fps", Location(path="a.json")),
                  OutOfRangeError(0, 1, -1, 2)):
        back = pickle.loads(pickle.dumps(error))
        assert type(back) is type(error) and str(back) == str(error) and back.location == error.location
        assert getattr(back, "parameter", None) == getattr(error, "parameter", None)


def test_messages_start_lower_case_after_the_prefix(tmp_path):
    src = write_doc(tmp_path / "in.json", {"tracks": [{"name": "a", "times": [1, 0], "translations": [[0] * 3] * 2}]})
    cases = [
        ["resample", src, "-o", tmp_path / "o.json"],
        ["resample", src, "-o", tmp_path / "o.json", "--step", "0"],
        ["resample", src, "-o", tmp_path / "o.json", "--bogus"],
        ["resample", src],
        ["resample", SAMPLES / "arm.json", "-o", tmp_path],
    ]
    for args in cases:
        result = run(*args)
        assert result.exit_code in (1, 2)
        line = result.stderr.rstrip("\n")
        assert "\n" not in line and line.startswith("quatanim: error: "), line
        message = line[len("quatanim: error: "):]
        for part in message.split(": ")[:3]:
            assert not part[:1].isupper() or part[1:2].isupper(), line
    assert run("resample", SAMPLES / "arm.json", "-o", tmp_path).stderr == (
        f"quatanim: error: {tmp_path}: is a directory; give a file name\n")


def test_a_file_name_keeps_its_case_in_messages(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write_doc(tmp_path / "Shot.json", {"tracks": [{"name": "a", "times": [1, 0], "translations": [[0] * 3] * 2}]})
    result = run("resample", "Shot.json", "-o", "Out.json")
    assert result.exit_code == 1
    assert result.stderr.startswith('quatanim: error: Shot.json: track "a", key 1, `times`: expected `times`')
    result = run("resample", "Shot.json", "-o", "Out.json", "--animation", "0")
    assert result.exit_code == 2
    assert result.stderr.startswith("quatanim: error: Shot.json: invalid value for --animation: JSON files hold")


class FakeClips:
    """A multi-clip adapter (clips of quatanim JSON in one JSON object), to test the registry's clip path."""

    @staticmethod
    def _clips(path):
        from quatanim import Animation
        from quatanim.io import jsonio

        with open(path, "rb") as handle:
            doc = json.load(handle)
        clips = [(name, jsonio.loads(json.dumps(body).encode(), path)) for name, body in doc.items()]
        return [Animation(anim.tracks, anim.time_codes_per_second, source={"clip": name}) for name, anim in clips]

    @classmethod
    def read_clips(cls, path, animations=()):
        clips = cls._clips(path)
        return [c for c in clips if not animations or c.source["clip"] in animations]

    @classmethod
    def read(cls, path, animations=()):
        clips = cls.read_clips(path, animations)
        if len(clips) != 1:
            from quatanim.errors import InvalidDataError

            raise InvalidDataError(f"{len(clips)} clips: choose one", None)
        return clips[0]

    @staticmethod
    def write(animations, path):
        from quatanim.io import jsonio

        body = {clip.source["clip"]: json.loads(jsonio.dumps(clip)) for clip in animations}
        with open(path, "w") as handle:
            json.dump(body, handle)


@pytest.fixture
def clips_format(monkeypatch):
    from quatanim import io

    monkeypatch.setitem(sys.modules, "fake_clips_adapter", FakeClips)
    row = io.Format("clips", (".clips",), "fake_clips_adapter", multi_clip=True, title="Clips")
    monkeypatch.setattr(io, "FORMATS", (*io.FORMATS, row))
    return row


def test_multi_clip_file_to_file_resamples_every_clip(tmp_path, clips_format):
    walk = {"tracks": [{"name": "hip", "times": [0, 4], "translations": [[0, 0, 0], [4, 0, 0]]}]}
    run_ = {"tracks": [{"name": "hip", "times": [10, 12], "translations": [[0, 0, 0], [2, 0, 0]]}]}
    src = write_doc(tmp_path / "in.clips", {"walk": walk, "run": run_})
    result = run("resample", src, "-o", tmp_path / "out.clips", "--step", "2")
    assert result.exit_code == 0, result.stderr
    out = json.loads((tmp_path / "out.clips").read_text())
    assert {name: clip["tracks"][0]["times"] for name, clip in out.items()} == {
        "walk": [0.0, 2.0, 4.0], "run": [10.0, 12.0]}  # each clip on its own grid
    result = run("resample", src, "-o", tmp_path / "run.json", "--animation", "run", "--step", "1")
    assert result.exit_code == 0, result.stderr
    assert json.loads((tmp_path / "run.json").read_text())["tracks"][0]["times"] == [10.0, 11.0, 12.0]
    result = run("resample", src, "-o", tmp_path / "one.clips", "--animation", "walk")
    assert list(json.loads((tmp_path / "one.clips").read_text())) == ["walk"]


def test_angular_velocity_flag_writes_the_closed_form_rate(tmp_path):
    half = np.sqrt(0.5)
    src = write_doc(tmp_path / "in.json", {"time_codes_per_second": 24, "tracks": [
        {"name": "spin", "times": [0, 24], "rotations": [[1, 0, 0, 0], [half, 0, 0, half]]}]})  # 90° about z in 1 s
    result = run("resample", src, "-o", tmp_path / "o.json", "--step", "6", "--angular-velocity")
    assert result.exit_code == 0, result.stderr
    rates = np.array(json.loads((tmp_path / "o.json").read_text())["tracks"][0]["angular_velocities"])
    np.testing.assert_allclose(rates, np.tile([0, 0, np.pi / 2], (5, 1)), atol=1e-12)
    result = run("resample", src, "-o", tmp_path / "o.usda", "--angular-velocity")
    assert result.exit_code == 2 and "--angular-velocity applies to JSON output only" in result.stderr


def test_keep_end_adds_the_end_pose_unless_told_not_to(tmp_path):
    src = write_doc(tmp_path / "in.json", {"tracks": [{"name": "a", "times": [0, 10], "translations": [[0] * 3] * 2}]})
    for flags, times in ((), [0.0, 4.0, 8.0, 10.0]), (("--no-keep-end",), [0.0, 4.0, 8.0]):
        assert run("resample", src, "-o", tmp_path / "o.json", "--step", "4", *flags).exit_code == 0
        assert json.loads((tmp_path / "o.json").read_text())["tracks"][0]["times"] == times
