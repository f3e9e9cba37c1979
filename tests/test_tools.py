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

from quatanim import cli, quat
from quatanim.cli import main
from quatanim.inspection import report
from quatanim.model import Animation, Track

from helpers import SAMPLES, shared_asset


def run(*args, **kwargs):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False, **kwargs)


def write(path, tracks, **top):
    path.write_text(json.dumps({"tracks": tracks, **top}))
    return path


# --- inspect ---------------------------------------------------------------------------------


def codes(track_report):
    return [w["code"] for w in track_report["warnings"]]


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
    assert "stage" not in report  # JSON has no stage timing
    a, b = report["tracks"]
    assert a["keys"] == 5 and a["channels"] == ["rotations", "translations"]
    assert a["time_range"] == [0, 60] and a["seconds"] == [0, 5]
    assert a["hemisphere_flips"] == 2  # (1,0,0,0) -> (-2,0,0,0), and (-1,..) -> 175 degrees about z
    assert a["non_unit_keys"] == 1 and a["worst_norm_deviation"] == pytest.approx(1.0)
    assert a["largest_step"]["degrees"] == pytest.approx(175.0) and a["largest_step"]["keys"] == [1, 2]
    speed = a["highest_angular_speed"]
    assert speed["degrees_per_time_code"] == pytest.approx(175.0 / 12)
    assert speed["degrees_per_second"] == pytest.approx(175.0)
    assert a["translations_range"] == {"min": [0, 0, 0], "max": [2, 0, 0]}
    # Holds on both sides of the 175-degree step: squad's tangents are clamped to zero there, so it
    # follows the slerp arc and has nothing to warn of.
    assert codes(a) == ["large-step", "sign-flip", "non-unit", "hold", "hold"]
    large, flip, non_unit, hold01, hold23 = a["warnings"]
    assert large["keys"] == [1, 2] and large["degrees"] == pytest.approx(175.0)
    assert "175.0 degrees apart" in large["message"] and "add a key in between" in large["message"]
    assert flip["keys"] == [1, 2] and flip["count"] == 2 and flip["severity"] == "warning"
    assert non_unit["keys"] == [1, 1] and non_unit["count"] == 1
    # -2 is the identity too, so keys 0-1 are one pose; keys 3-4 differ by 5 degrees.
    assert hold01 == {"code": "hold", "severity": "note", "message": "keys 0\u20131 hold one pose (t 0 .. 12)",
                      "keys": [0, 1], "count": 2}
    assert hold23["keys"] == [2, 3]
    assert b["keys"] == 1 and b["channels"] == ["translations"] and b["warnings"] == []


def test_inspect_a_hold_is_one_note_not_a_line_per_key(tmp_path):
    # 55 keys turning 1 degree per key, except keys 3..52, which hold one pose.
    angles = np.concatenate([[0, 1, 2], np.full(50, 3.0), [4, 5]])
    rotations = quat.from_axis_angle([1, 0, 0], np.radians(angles))
    src = write(tmp_path / "hold.json", [{"name": "arm", "times": list(range(55)), "rotations": rotations.tolist()}])
    result = run("inspect", src, "--json")
    (arm,) = json.loads(result.stdout)["tracks"]
    assert arm["warnings"] == [{"code": "hold", "severity": "note",
                                "message": "keys 3\u201352 hold one pose (t 3 .. 52)", "keys": [3, 52], "count": 50}]
    text = run("inspect", src).stdout
    assert text.count("hold one pose") == 1 and "  note: keys 3\u201352 hold one pose (t 3 .. 52) [hold]" in text
    assert "duplicate" not in text


def test_inspect_a_static_track_says_so(tmp_path):
    jitter = [[1, 2, 3], [1 + 2e-16, 2, 3], [1, 2 - 4e-16, 3]]  # the last bit of a round trip, not motion
    src = write(tmp_path / "still.json", [{"name": "still", "times": [0, 1, 2], "translations": jitter,
                                           "scales": [[2, 2, 2]] * 3},
                                          {"name": "slow", "times": [0, 1], "translations": [[0, 0, 0], [1e-9, 0, 0]]}])
    still, slow = json.loads(run("inspect", src, "--json").stdout)["tracks"]
    assert [w["message"] for w in still["warnings"]] == ["all 3 keys hold one pose: the track is static"]
    assert slow["warnings"] == []


def test_inspect_shows_scales_as_a_channel(tmp_path):
    src = write(tmp_path / "s.json", [{"name": "s", "times": [0, 1, 2, 3],
                                       "scales": [[1, 1, 1], [2, 0.5, 1], [-1, 1, 1], [1, 0, 3]]}])
    result = run("inspect", src, "--json")
    (s,) = json.loads(result.stdout)["tracks"]
    assert s["channels"] == ["scales"]
    assert s["scales_range"] == {"min": [-1, 0, 1], "max": [2, 1, 3]}
    (bad,) = s["warnings"]
    assert bad["code"] == "non-positive-scale" and bad["keys"] == [2, 3] and bad["count"] == 2
    assert "s: 4 keys, scales, t 0 .. 3" in run("inspect", src).stdout
    assert "  scales: min (-1, 0, 1), max (2, 1, 3)" in run("inspect", src).stdout


def test_inspect_squad_control_flags_the_key_where_squad_swings_wide(tmp_path):
    """Very uneven spacing while turning fast puts a control point past 90° from its key:
    squad then swings far off the slerp path in that segment, and only there."""
    times = np.array([0.0, 0.05, 0.1, 5.1])
    keys = quat.from_axis_angle([0, 0, 1], np.radians([0, 56.9, 103.4, 172.8]))
    samples = np.linspace(0, 5.1, 5101)
    squad = Track("t", times, keys).sample(samples, method="squad").rotations
    slerp = Track("t", times, keys).sample(samples, method="slerp").rotations
    off = np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(squad * slerp, axis=1)), 0, 1)))
    segment = np.minimum(np.searchsorted(times, samples, "right") - 1, 2)
    assert off[segment == 2].max() > 90 and off[segment < 2].max() < 5
    src = write(tmp_path / "fast.json", [{"name": "t", "times": times.tolist(), "rotations": keys.tolist()}])
    (track,) = json.loads(run("inspect", src, "--json").stdout)["tracks"]
    (control,) = [w for w in track["warnings"] if w["code"] == "squad-control"]
    assert control["key_indices"] == [2] and "(2)" in control["message"]


def test_inspect_step_baked_holds_are_not_squad_warnings(tmp_path):
    """Hold + one-frame jump (InterpolationTest's Cube_003): squad holds exactly, nothing to warn of."""
    times = np.array([0, 9, 10, 20, 21, 29, 30, 40, 41.0])
    keys = quat.from_axis_angle([0, 0, 1], np.radians([0, 0, 45, 45, 90, 90, 135, 135, 180]))
    src = write(tmp_path / "step.json", [{"name": "cube", "times": times.tolist(), "rotations": keys.tolist()}])
    (cube,) = json.loads(run("inspect", src, "--json").stdout)["tracks"]
    assert [w for w in cube["warnings"] if w["code"] == "squad-control"] == []
    held = Track("c", times, keys).sample(np.linspace(10, 20, 101), method="squad").rotations
    assert np.abs(np.abs(held @ keys[2]) - 1).max() <= 1e-12


def test_inspect_usd_stage_timing_and_keys_outside_its_range():
    pytest.importorskip("pxr")
    path = shared_asset("usdwg_test_assets", "foundation", "stage_configuration",
                        "framesPerSecond_timeCodesPerSecond_mixed", "24_48.usda")
    report = json.loads(run("inspect", path, "--json").stdout)
    assert report["stage"] == {"start_time_code": 0, "end_time_code": 100, "frames_per_second": 24,
                               "time_codes_per_second": 48}
    (cube,) = report["tracks"]
    (outside,) = [w for w in cube["warnings"] if w["code"] == "outside-stage-range"]
    assert outside["keys"] == [1, 1] and outside["count"] == 1
    assert "the stage's range 0 .. 100" in outside["message"] and "give --start/--end" in outside["message"]
    # the library names parameters; they are the ones the CLI shows as flags
    assert "give --start/--end" in cli._as_flags(outside["message"], cli._GRID_PARAMETERS)
    text = run("inspect", path).stdout
    assert text.splitlines()[1] == "stage: start 0, end 100, 24 frames per second, 48 time codes per second"


def test_report_reads_stage_timing_defensively():
    track = Track("a", [-5, 0, 5, 10, 20], translations=np.zeros((5, 3)) + np.arange(5)[:, None])
    data = report(Animation([track], 24, source={"time_range": (0, 10)}))
    assert data["stage"] == {"start_time_code": 0, "end_time_code": 10, "time_codes_per_second": 24}
    (outside,) = data["tracks"][0]["warnings"]
    assert outside["keys"] == [0, 4] and outside["count"] == 2
    assert outside["message"].startswith("2 of 5 keys (t -5 .. 20) lie outside the stage's range 0 .. 10")
    assert "stage" not in report(Animation([track], 24, source={"frames_per_second": None, "time_range": None}))


def test_inspect_lists_ten_near_half_turns_then_sums_up_the_rest(tmp_path):
    angles = np.radians(175.0 * np.arange(25))  # every step 175 degrees
    keys = quat.from_axis_angle([0, 1, 0], angles)
    src = write(tmp_path / "spin.json", [{"name": "spin", "times": list(range(25)), "rotations": keys.tolist()}])
    (spin,) = json.loads(run("inspect", src, "--json").stdout)["tracks"]
    large = [w for w in spin["warnings"] if w["code"] == "large-step"]
    assert [w["keys"] for w in large[:10]] == [[k, k + 1] for k in range(10)]
    assert all(w["degrees"] == pytest.approx(175.0) for w in large[:10])
    assert large[10]["count"] == 14 and large[10]["keys"] == [10, 24] and len(large) == 11
    assert large[10]["message"].startswith("14 more pair(s) of keys are over 170 degrees apart")


def test_every_code_is_documented():
    import quatanim.inspection as inspection

    assert all(f"``{code}``" in inspection.__doc__ for code in inspection.CODES)


# --- track selection -------------------------------------------------------------------------


def test_exact_name_with_glob_characters_selects_itself():
    names = ["/Anim[Bone]", "/AnimB", "/Anim[Bone/Tip]", "arm_L"]
    animation = Animation([Track(n, [0], translations=[[0, 0, 0]]) for n in names])
    assert [t.name for t in animation.select(["/Anim[Bone]"])] == ["/Anim[Bone]"]  # not /AnimB
    assert [t.name for t in animation.select(["/Anim[[]Bone*"])] == ["/Anim[Bone]", "/Anim[Bone/Tip]"]
    assert [t.name for t in animation.select(["arm_L", "/Anim[Bone/Tip]"])] == ["/Anim[Bone/Tip]", "arm_L"]
    assert [t.name for t in animation.select(["/Anim?"])] == ["/AnimB"]
    with pytest.raises(TypeError, match="sequence of strings"):
        animation.select("arm_L")


def test_rigged_simple_track_names_as_inspect_prints_them(tmp_path):
    pytest.importorskip("pxr")
    path = shared_asset("RiggedSimple.usdz")
    names = [t["name"] for t in json.loads(run("inspect", path, "--json").stdout)["tracks"]]
    assert names == ["/RiggedSimple/Animations/skelAnim_0[Bone]", "/RiggedSimple/Animations/skelAnim_0[Bone/Bone_001]"]
    for name in names:
        picked = json.loads(run("inspect", path, "--json", "--track", name).stdout)["tracks"]
        assert [t["name"] for t in picked] == [name]
        out = tmp_path / "one.json"
        result = run("resample", path, "-o", out, "--track", name)
        assert result.exit_code == 0, result.output
        assert [t["name"] for t in json.loads(out.read_text())["tracks"]] == [name]
    both = json.loads(run("inspect", path, "--json", "--track", "*skelAnim_0*").stdout)["tracks"]
    assert [t["name"] for t in both] == names


def test_inspect_refuses_a_track_pattern_that_matches_nothing_like_resample(tmp_path):
    inspected = run("inspect", SAMPLES / "arm.json", "--track", "nope", "--track", "x*")
    resampled = run("resample", SAMPLES / "arm.json", "-o", tmp_path / "o.json", "--track", "nope", "--track", "x*")
    assert inspected.exit_code == resampled.exit_code == 1 and inspected.stdout == ""
    expected = f"quatanim: error: {SAMPLES / 'arm.json'}: no track matches 'nope', 'x*'\n"
    assert inspected.stderr == resampled.stderr == expected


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
    image = pytest.importorskip("matplotlib.image")
    out = tmp_path / "plot.png"
    result = run("plot", SAMPLES / "arm.json", "-o", out, "--method", "slerp", "--method", "squad")
    assert result.exit_code == 0, result.output
    assert result.stderr == ""
    assert [p.name for p in tmp_path.iterdir()] == ["plot.png"]
    assert out.stat().st_size > 20_000  # a drawn figure, not an empty canvas
    assert png_size(out) == (1400, 900)
    pixels = image.imread(out)
    assert pixels.shape[:2] == (900, 1400)
    # Curves in several colours on a white background.
    colours = {tuple(np.round(p, 1)) for p in pixels[::7, ::7, :3].reshape(-1, 3)}
    assert len(colours) > 20 and pixels[..., :3].min() < 0.3


def test_plot_one_track_and_size(tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "elbow.png"
    result = run("plot", SAMPLES / "arm.json", "-o", out, "--track", "elbow", "--width", "1600", "--height", "1000")
    assert result.exit_code == 0, result.output
    assert png_size(out) == (1600, 1000)
    result = run("plot", SAMPLES / "arm.json", "-o", out, "--width", "800")
    assert result.exit_code == 2


def test_plot_svg_and_pdf(tmp_path):
    pytest.importorskip("matplotlib")
    for suffix, magic in ((".svg", b"<?xml"), (".pdf", b"%PDF")):
        out = tmp_path / f"p{suffix}"
        assert run("plot", SAMPLES / "top.json", "-o", out).exit_code == 0
        assert out.read_bytes().startswith(magic)


@pytest.fixture
def figure():
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    from quatanim.plotting import figure as make

    made = []

    def draw(*args, **kwargs):
        made.append(make(*args, **kwargs))
        return made[-1]

    yield draw
    for fig in made:
        plt.close(fig)


def panels(fig):
    """The main panels (not the seconds axes), as rows of columns by their position."""
    axes = [ax for ax in fig.axes if ax.get_subplotspec() is not None]
    rows = sorted({ax.get_subplotspec().rowspan.start for ax in axes})
    return [[ax for ax in axes if ax.get_subplotspec().rowspan.start == r] for r in rows]


def test_figure_title_seconds_axis_and_rows(figure):
    from quatanim.io import load

    animation = load(str(SAMPLES / "arm.json"))
    fig = figure(animation, title="arm.json")
    assert fig.get_suptitle() == "arm.json: slerp on 2 track(s), 24 time codes per second"
    grid = panels(fig)
    assert [ax.get_ylabel().split()[0] for ax in (row[0] for row in grid)] == ["quaternion", "angular", "translation"]
    shoulder, elbow = grid[0]
    assert (shoulder.get_title(), elbow.get_title()) == ("shoulder", "elbow")
    (seconds,) = shoulder.child_axes  # the secondary axis on top reads in seconds
    fig.canvas.draw()
    assert np.allclose(seconds.get_xlim(), np.array(shoulder.get_xlim()) / 24)
    assert seconds.xaxis.get_major_formatter()(0.5, 0) == "0.5 s"
    assert grid[-1][0].get_xlabel() == "time code"
    assert grid[2][1].texts[0].get_text() == "no translations"  # the elbow has rotations only


def test_figure_of_translations_only(figure, tmp_path):
    src = write(tmp_path / "slide.json", [{"name": "slide", "times": [0, 10, 30],
                                           "translations": [[0, 0, 0], [1, 2, 0], [3, 0, 1]]}])
    out = tmp_path / "slide.png"
    result = run("plot", src, "-o", out)
    assert result.exit_code == 0, result.output
    assert png_size(out) == (1400, 900)
    from quatanim.io import load

    fig = figure(load(str(src)), title="slide.json")
    ((ax,),) = panels(fig)
    assert ax.get_ylabel().startswith("translation")
    assert fig.get_suptitle() == "slide.json: 1 track(s), 24 time codes per second"
    y = ax.get_lines()[1]
    assert np.allclose(y.get_ydata(), np.interp(y.get_xdata(), [0, 10, 30], [0, 2, 0]))  # linear between the keys


def test_plot_more_than_six_tracks_names_those_left_out(figure, tmp_path):
    tracks = [{"name": f"/Root/j{k}", "times": [0, 10], "rotations": [[1, 0, 0, 0], [0.9, 0.1 * k, 0, 0]]}
              for k in range(1, 9)]
    tracks.insert(2, {"name": "/Root/still", "times": [0, 10], "translations": [[1, 1, 1], [1, 1, 1]]})
    src = write(tmp_path / "many.json", tracks)
    result = run("plot", src, "-o", tmp_path / "many.png")
    assert result.exit_code == 0
    hint = "choose tracks with --track NAME or --track 'GLOB' (repeatable)"
    # The static track goes first, then the last animated ones, in file order.
    assert result.stderr == (f"quatanim: warning: drew 6 of 9 tracks; left out '/Root/still', '/Root/j7', "
                             f"'/Root/j8'; {hint}\n")
    from quatanim.io import load

    fig = figure(load(str(src)), hint=hint)
    assert fig.get_supxlabel() == f"left out: /Root/still, /Root/j7, /Root/j8; {hint}"
    assert [ax.get_title() for ax in panels(fig)[0]] == [f"j{k}" for k in range(1, 7)]
    assert "6 of 9 tracks under /Root/" in fig.get_suptitle()
    chosen = json.loads(run("inspect", src, "--json", "--track", "/Root/j8").stdout)["tracks"]
    assert [t["name"] for t in chosen] == ["/Root/j8"]


def test_speed_limit_clips_a_spike_at_a_robust_percentile():
    from quatanim.plotting import speed_limit

    smooth = np.linspace(0.0, 100.0, 1001)
    assert speed_limit([smooth]) is None
    spiky = smooth.copy()
    spiky[500] = 1e5
    assert speed_limit([spiky]) == pytest.approx(1.25 * np.percentile(spiky, 98))
    assert speed_limit([np.zeros(10), np.r_[0.0, 1e4]]) is None  # only impulses: nothing to scale by
    # Step's jumps do not set the scale when a continuous method is drawn too.
    assert speed_limit([smooth, np.r_[np.zeros(900), np.full(101, 1e5)]], [smooth]) == pytest.approx(1.25 * 98)


def test_figure_clips_step_spikes_and_marks_them(figure):
    from quatanim.io import load

    animation = load(str(SAMPLES / "arm.json"))
    fig = figure(animation, methods=("slerp", "step"))
    shoulder_speed = panels(fig)[1][0]
    # Shoulder: 90 degrees in 12 time codes, then 90 in 18, at 24 per second: 180 and 120 deg/s by slerp.
    # Step jumps at keys 12 and 30, each a whole step in one sample.
    assert shoulder_speed.get_ylim() == pytest.approx((0, 1.25 * 180))
    (marks,) = [line for line in shoulder_speed.get_lines() if line.get_label() == "clipped"]
    assert np.allclose(marks.get_xdata(), [12, 30], atol=0.1)
    assert np.allclose(marks.get_ydata(), 0.97 * 225)
    assert "2 clipped" in shoulder_speed.texts[0].get_text()
    slerp_only = figure(animation)
    assert panels(slerp_only)[1][0].get_ylim()[1] < 200  # nothing to clip: matplotlib's own limit


def test_plot_rigged_simple_by_exact_track_name(figure, tmp_path):
    image = pytest.importorskip("matplotlib.image")
    pytest.importorskip("pxr")
    from quatanim.io import load

    path = shared_asset("RiggedSimple.usdz")
    out = tmp_path / "bone.png"
    result = run("plot", path, "-o", out, "--track", "/RiggedSimple/Animations/skelAnim_0[Bone]", "--method", "step")
    assert result.exit_code == 0, result.output
    assert png_size(out) == (1400, 900) and image.imread(out).shape == (900, 1400, 4)
    fig = figure(load(str(path)), title="RiggedSimple.usdz")
    assert fig.get_suptitle().startswith("RiggedSimple.usdz: slerp on 2 track(s) under /RiggedSimple/Animations/")
    grid = panels(fig)
    assert [ax.get_title() for ax in grid[0]] == ["skelAnim_0[Bone]", "skelAnim_0[Bone/Bone_001]"]
    # The root bone holds one pose (inspect says so too); its speed panel says so instead of a flat line.
    assert grid[1][0].texts[0].get_text() == "no rotation: one pose throughout"
    assert not grid[1][1].texts  # Bone_001 turns smoothly: nothing clipped, nothing to say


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
    assert result.stderr.strip() == ('quatanim: error: plotting needs matplotlib: pip install "quatanim[plot]" '
                                     '(from a clone: pip install ".[plot]")')
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_plot_refuses_a_file_without_tracks(tmp_path):
    src = write(tmp_path / "empty.json", [])
    result = run("plot", src, "-o", tmp_path / "p.png")
    assert result.exit_code == 1 and result.stderr == f"quatanim: error: {src}: the file has no track to plot\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.json"]


def test_plot_refuses_a_track_pattern_that_matches_nothing(tmp_path):
    result = run("plot", SAMPLES / "arm.json", "-o", tmp_path / "p.png", "--track", "nope")
    assert result.exit_code == 1
    assert result.stderr == f"quatanim: error: {SAMPLES / 'arm.json'}: no track matches 'nope'\n"


def test_plot_refuses_unknown_image_type(tmp_path):
    result = run("plot", SAMPLES / "arm.json", "-o", tmp_path / "p.gif")
    assert result.exit_code == 2 and "must end in .png, .svg or .pdf" in result.stderr


# --- batch -----------------------------------------------------------------------------------


@pytest.fixture
def inputs(tmp_path):
    folder = tmp_path / "in"
    folder.mkdir()
    good = [write(folder / f"shot{k}.json",
                  [{"name": "a", "times": [0, 4 + k], "rotations": [[1, 0, 0, 0], [0, 1, 0, 0]]}])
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
    result = run("resample", good[0], "--output-dir", tmp_path / "missing" / "deeper")
    assert result.exit_code == 0 and (tmp_path / "missing" / "deeper" / "shot0.json").is_file()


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
