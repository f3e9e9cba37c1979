"""inspect, plot, batch and shell completion."""

import builtins
import json
import os
import struct
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from quatanim import quat
from quatanim.cli import main

from helpers import SAMPLES


def run(*args, **kwargs):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False, **kwargs)


def write(path, tracks, **top):
    path.write_text(json.dumps({"tracks": tracks, **top}))
    return path


# --- inspect ---------------------------------------------------------------------------------


def test_inspect_json_report(tmp_path):
    half_turn_ish = quat.from_axis_angle([0, 0, 1], np.radians(175.0)).tolist()
    src = write(tmp_path / "in.json", [
        {"name": "a", "times": [0, 12, 24, 48, 60],
         "rotations": [[1, 0, 0, 0], [-2, 0, 0, 0], half_turn_ish, half_turn_ish,
                       quat.from_axis_angle([0, 0, 1], np.radians(170.0)).tolist()],
         "translations": [[0, 0, 0], [0, 0, 0], [1, 0, 0], [1, 0, 0], [2, 0, 0]]},
        {"name": "b", "times": [5], "translations": [[0, 0, 0]]},
    ], time_codes_per_second=12)
    result = run("inspect", src, "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    a, b = report["tracks"]
    assert a["keys"] == 5 and a["channels"] == ["rotations", "translations"]
    assert a["time_range"] == [0, 60] and a["seconds"] == [0, 5]
    assert a["hemisphere_flips"] == 2  # (1,0,0,0) -> (-2,0,0,0), and (-1,..) -> 175 degrees about z
    assert a["non_unit_keys"] == 1 and a["worst_norm_deviation"] == pytest.approx(1.0)
    assert a["largest_step"]["degrees"] == pytest.approx(175.0) and a["largest_step"]["keys"] == [1, 2]
    speed = a["highest_angular_speed"]
    assert speed["degrees_per_time_code"] == pytest.approx(175.0 / 12) and speed["degrees_per_second"] == pytest.approx(175.0)
    assert any("175.0 degrees apart" in w and "add a key in between" in w for w in a["warnings"])
    assert any("keys 2 and 3 are duplicates" in w for w in a["warnings"])
    assert any("keys 0 and 1 are duplicates" in w for w in a["warnings"])  # -2 is the identity too
    assert not any("keys 3 and 4" in w for w in a["warnings"])
    assert b["keys"] == 1 and b["channels"] == ["translations"]


def test_inspect_text_report():
    result = run("inspect", SAMPLES / "top.json")
    assert result.exit_code == 0
    assert result.stdout.splitlines()[0] == f"{SAMPLES / 'top.json'}: 1 track(s), 24 time codes per second"
    assert "top: 9 keys, rotations, t 0 .. 48 (0 s .. 2 s)" in result.stdout
    assert "hemisphere flips: 8" in result.stdout


def test_inspect_usd(tmp_path):
    pytest.importorskip("pxr")
    result = run("inspect", SAMPLES / "arm.usda", "--json")
    names = [t["name"] for t in json.loads(result.stdout)["tracks"]]
    assert names == ["shoulder", "elbow"]


def test_inspect_bad_file_is_one_line(tmp_path):
    src = tmp_path / "bad.json"
    src.write_text("{")
    result = run("inspect", src)
    assert result.exit_code == 1 and result.stderr.startswith(f"quatanim: error: {src}:1:")


# --- plot ------------------------------------------------------------------------------------


def png_size(path):
    header = path.read_bytes()[:24]
    assert header[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", header[16:24])


def test_plot_compares_methods_at_default_size(tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "plot.png"
    result = run("plot", SAMPLES / "arm.json", "-o", out, "--method", "slerp", "--method", "squad")
    assert result.exit_code == 0, result.output
    width, height = png_size(out)
    assert width >= 1200 and height >= 800
    assert [p.name for p in tmp_path.iterdir()] == ["plot.png"]


def test_plot_one_track_and_size(tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "elbow.png"
    assert run("plot", SAMPLES / "arm.json", "-o", out, "--track", "elbow", "--width", "1600", "--height", "1000").exit_code == 0
    assert png_size(out) == (1600, 1000)
    result = run("plot", SAMPLES / "arm.json", "-o", out, "--width", "800")
    assert result.exit_code == 2


def test_plot_without_matplotlib_says_how_to_get_it(tmp_path, monkeypatch):
    real_import = builtins.__import__

    def no_matplotlib(name, *args, **kwargs):
        if name == "matplotlib" or name.startswith("matplotlib."):
            raise ImportError("No module named 'matplotlib'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_matplotlib)
    out = tmp_path / "p.png"
    result = run("plot", SAMPLES / "arm.json", "-o", out)
    assert result.exit_code == 1
    assert result.stderr.strip() == "quatanim: error: plotting needs matplotlib: pip install 'quatanim[plot]'"
    assert not out.exists()


def test_plot_refuses_unknown_image_type(tmp_path):
    result = run("plot", SAMPLES / "arm.json", "-o", tmp_path / "p.gif")
    assert result.exit_code == 2 and "must end in .png, .svg or .pdf" in result.stderr


# --- batch -----------------------------------------------------------------------------------


@pytest.fixture
def inputs(tmp_path):
    folder = tmp_path / "in"
    folder.mkdir()
    good = [write(folder / f"shot{k}.json", [{"name": "a", "times": [0, 4 + k], "rotations": [[1, 0, 0, 0], [0, 1, 0, 0]]}])
            for k in range(3)]
    bad = folder / "broken.json"
    bad.write_text('{"tracks": [{"name": "a", "times": [1, 0], "translations": [[0,0,0],[0,0,0]]}]}')
    return good, bad


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_batch_writes_each_input_and_reports_failures(tmp_path, inputs, jobs):
    good, bad = inputs
    out = tmp_path / "out"
    out.mkdir()
    result = run("resample", good[0], bad, good[1], good[2], "--output-dir", out, "--jobs", jobs)
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert lines[0].startswith(f"quatanim: error: {bad}: track \"a\", key 1")
    assert lines[-1] == "quatanim: 1 of 4 inputs failed"
    assert sorted(p.name for p in out.iterdir()) == ["shot0.json", "shot1.json", "shot2.json"]
    for k in range(3):
        doc = json.loads((out / f"shot{k}.json").read_text())
        assert doc["tracks"][0]["times"] == [float(t) for t in range(5 + k)]
    assert "resampling" not in result.stderr  # no progress bar when stderr is not a terminal


def test_batch_all_good_exits_0_and_format_converts(tmp_path, inputs):
    pytest.importorskip("pxr")
    good, _ = inputs
    out = tmp_path / "out"
    out.mkdir()
    result = run("resample", *good, "--output-dir", out, "--format", "usda", "--quiet")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == ["shot0.usda", "shot1.usda", "shot2.usda"]
    assert (out / "shot0.usda").read_text().startswith("#usda 1.0")


def test_batch_refuses_name_clashes_and_missing_folder(tmp_path, inputs):
    good, _ = inputs
    other = tmp_path / "other"
    other.mkdir()
    clash = write(other / "shot0.json", [{"name": "a", "times": [0], "translations": [[0, 0, 0]]}])
    out = tmp_path / "out"
    out.mkdir()
    result = run("resample", good[0], clash, "--output-dir", out)
    assert result.exit_code == 1 and f"both {good[0]} and {clash} would be written here" in result.stderr
    assert list(out.iterdir()) == []
    result = run("resample", good[0], "--output-dir", tmp_path / "missing")
    assert result.exit_code in (1, 2) and "does not exist" in result.stderr


def test_progress_bar_shows_on_a_terminal(tmp_path, inputs):
    pty = pytest.importorskip("pty")
    good, _ = inputs
    out = tmp_path / "out"
    out.mkdir()
    leader, follower = pty.openpty()
    proc = subprocess.run([sys.executable, "-m", "quatanim", "resample", *map(str, good), "--output-dir", str(out)],
                          stderr=follower, stdout=subprocess.DEVNULL, timeout=120)
    os.close(follower)
    seen = b""
    try:
        while chunk := os.read(leader, 4096):
            seen += chunk
    except OSError:
        pass
    os.close(leader)
    assert proc.returncode == 0 and b"resampling" in seen


# --- shell completion ------------------------------------------------------------------------


def test_click_shell_completion_script():
    env = {**os.environ, "_QUATANIM_COMPLETE": "bash_source"}
    script = subprocess.run([sys.executable, "-c", "from quatanim.cli import main; main(prog_name='quatanim')"],
                            env=env, capture_output=True, text=True).stdout
    assert "_quatanim_completion" in script and "complete -o nosort -F" in script
