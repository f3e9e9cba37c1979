"""The CLI end to end, against scipy's Slerp as the reference."""

import json
import subprocess
import sys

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
    np.testing.assert_array_equal(grid, start + np.arange(int(np.floor((end - start) / step + 1e-9)) + 1) * step)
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
