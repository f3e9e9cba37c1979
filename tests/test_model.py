"""Track and Animation: validation at the boundary, immutability, resampling."""

import numpy as np
import pytest

import quatanim
from quatanim import Animation, InvalidDataError, Track, quat

from helpers import SAMPLES


def test_track_normalizes_and_copies():
    rotations = np.array([[2.0, 0, 0, 0], [0, 0, 3.0, 0]])
    track = Track("a", [0, 1], rotations)
    np.testing.assert_array_equal(track.rotations, [[1, 0, 0, 0], [0, 0, 1, 0]])
    assert rotations[0, 0] == 2.0  # the caller's array is untouched
    with pytest.raises(ValueError):
        track.rotations[0, 0] = 5  # read-only


def test_sample_returns_new_track_and_keeps_name_and_metadata():
    track = Track("a", [0, 10], [[1, 0, 0, 0], [0, 1, 0, 0]], [[0, 0, 0], [10, 0, 0]], metadata={"k": 1})
    out = track.sample(np.arange(11.0))
    assert out is not track and out.name == "a" and out.metadata == {"k": 1}
    np.testing.assert_allclose(out.translations[:, 0], np.arange(11.0))
    assert len(out) == 11 and len(track) == 2


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(times=[0, 1, 1], translations=np.zeros((3, 3))), r"strictly increasing, got 1 after 1"),
        (dict(times=[0, 2, 1], translations=np.zeros((3, 3))), r"strictly increasing, got 1 after 2"),
        (dict(times=[0, np.nan], translations=np.zeros((2, 3))), r"`times` to be finite, got nan"),
        (dict(times=[], translations=np.zeros((0, 3))), r"at least one key"),
        (dict(times=[[0, 1]], translations=np.zeros((2, 3))), r"shape \(N,\)"),
        (dict(times=[0, 1], translations=np.zeros((3, 3))), r"one entry of `translations` per key time \(2\), got 3"),
        (dict(times=[0, 1], rotations=np.ones((2, 3))), r"`rotations` to have shape \(N, 4\)"),
        (dict(times=[0, 1], rotations=[[1, 0, 0, 0], [0, 0, 0, 0]]), r"nonzero quaternion, got norm 0"),
        (dict(times=[0, 1], rotations=[[1, 0, 0, 0], [1e-300, 0, 0, 0]]), r"too small to normalize"),
        (dict(times=[0, 1], rotations=[[1, 0, 0, 0], [np.inf, 0, 0, 0]]), r"`rotations` to be finite, got inf"),
        (dict(times=["a", "b"], translations=np.zeros((2, 3))), r"`times` to hold numbers"),
        (dict(times=[True, False], translations=np.zeros((2, 3))), r"`times` to hold numbers"),
        (dict(times=[0, 1]), r"`rotations`, `translations` or `scales`"),
    ],
)
def test_track_validation(kwargs, message):
    with pytest.raises(InvalidDataError, match=message):
        Track("arm", **kwargs)


def test_validation_error_names_track_and_key():
    with pytest.raises(InvalidDataError) as info:
        Track("arm", [0, 1, 2, 3], [[1, 0, 0, 0]] * 3 + [[0, 0, 0, 0]])
    assert str(info.value).startswith('track "arm", key 3, `rotations`: ')


def test_animation_validation():
    a = Track("a", [0], translations=[[0, 0, 0]])
    with pytest.raises(InvalidDataError, match="unique track names"):
        Animation([a, a])
    for bad in (0, -1, float("nan"), float("inf"), "24", True):
        with pytest.raises(InvalidDataError, match="time_codes_per_second"):
            Animation([a], bad)


def test_animation_grid_and_fps():
    anim = Animation([Track("a", [0, 48], translations=[[0, 0, 0], [1, 0, 0]])], time_codes_per_second=48)
    np.testing.assert_array_equal(anim.grid(fps=24), np.arange(0, 49, 2.0))
    np.testing.assert_array_equal(anim.grid(), np.arange(0, 49, 1.0))
    np.testing.assert_array_equal(anim.grid(step=10, start=5), [5, 15, 25, 35, 45, 48])  # the end pose is kept
    np.testing.assert_array_equal(anim.grid(step=10, start=5, keep_end=False), [5, 15, 25, 35, 45])


def test_grid_is_multiplied_not_accumulated():
    from quatanim.timegrid import make_grid

    grid = make_grid(0.0, 1000.0, 0.1)
    assert grid.shape == (10001,)
    np.testing.assert_array_equal(grid, np.arange(10001) * 0.1)
    assert grid[-1] == 10000 * 0.1


def test_grid_refusals():
    from quatanim.timegrid import GridError, make_grid, resolve_step

    with pytest.raises(GridError, match="`step` to be > 0"):
        make_grid(0, 1, 0)
    with pytest.raises(GridError, match=r"`end` \(0\) to be at or after `start` \(1\)"):
        make_grid(1, 0, 1)
    with pytest.raises(GridError, match="more than the limit"):
        make_grid(0, 1e9, 1e-3)
    with pytest.raises(GridError, match="`fps` to be > 0"):
        resolve_step(24, fps=0)
    with pytest.raises(GridError, match="finite"):
        resolve_step(24, step=float("nan"))


def test_select_globs():
    tracks = [Track(n, [0], translations=[[0, 0, 0]]) for n in ("arm_L", "arm_R", "leg_L")]
    assert [t.name for t in Animation(tracks).select(["arm_*"])] == ["arm_L", "arm_R"]
    assert [t.name for t in Animation(tracks).select(["*_L", "arm_R"])] == ["arm_L", "arm_R", "leg_L"]


def test_public_api_round_trip(tmp_path):
    anim = Animation([Track("a", [0, 4], [[1, 0, 0, 0], [0, 0, 0, 1]])], 30)
    quatanim.save(anim.resample(step=1), tmp_path / "out.json")
    back = quatanim.load(tmp_path / "out.json")
    assert back.time_codes_per_second == 30 and len(back["a"]) == 5


# --- the grid: end pose, exact times, numbers at the edges ---------------------------------------


def test_keep_end_adds_the_end_when_it_is_off_the_grid():
    from quatanim.timegrid import make_grid

    np.testing.assert_array_equal(make_grid(0.0, 29.0, 0.8), np.append(np.arange(37) * 0.8, 29.0))
    np.testing.assert_array_equal(make_grid(0.0, 29.0, 0.8, keep_end=False), np.arange(37) * 0.8)
    # On the grid (within 1e-9 of a step) the last time is the end exactly, with no extra sample.
    grid = make_grid(0.0, 0.3, 0.1)
    assert grid.shape == (4,) and grid[-1] == 0.3 and 3 * 0.1 != 0.3
    assert make_grid(0.0, 0.3, 0.1, keep_end=False)[-1] == 0.3  # never past the end
    np.testing.assert_array_equal(make_grid(2.0, 2.0, 1.0), [2.0])


def test_fps_times_are_exact_multiples_of_the_frame_time():
    from quatanim.timegrid import make_grid

    grid = make_grid(0.0, 48.0, fps=30, time_codes_per_second=24)
    assert grid[1] == 0.8 and grid[2] == 1.6 and grid[3] == 2.4 and grid[51] == 40.8
    assert 2 * (24 / 30) + 24 / 30 != 2.4  # the accumulating step would not give these
    np.testing.assert_array_equal(grid, [(k * 24) / 30 for k in range(61)])
    anim = Animation([Track("a", [0, 48], translations=[[0, 0, 0], [1, 0, 0]])], time_codes_per_second=24)
    np.testing.assert_array_equal(anim.grid(fps=30), grid)
    shifted = make_grid(1.5, 3.0, fps=30, time_codes_per_second=24)
    np.testing.assert_array_equal(shifted, [1.5, 1.5 + 0.8, 3.0])


def test_arm_sample_keeps_its_last_180_degree_key_at_30_fps():
    anim = quatanim.load(SAMPLES / "arm.json")
    out = anim.resample(fps=30)
    last_key = max(t.times[-1] for t in anim.tracks)
    for before, after in zip(anim.tracks, out.tracks, strict=True):
        assert after.times[-1] == last_key
        if before.times[-1] == last_key:
            assert quat.angle(after.rotations[-1], before.rotations[-1]) < 1e-12


def test_a_huge_range_is_counted_without_overflow():
    from quatanim.timegrid import make_grid

    grid = make_grid(-1e308, 1e308, 1e306)
    assert grid.shape == (201,) and grid[0] == -1e308 and grid[-1] == 1e308 and np.all(np.isfinite(grid))
    assert grid[100] == 0.0 and np.all(np.diff(grid) > 0)
    track = Track("a", [-1.0, 1.0], [[1, 0, 0, 0], [0, 1, 0, 0]])
    out = track.sample(grid, method="squad")
    assert np.all(np.isfinite(out.rotations))


def test_keys_whose_span_overflows_are_a_data_error():
    with pytest.raises(InvalidDataError, match="span a finite range"):
        Track("a", [-1e308, 1e308], translations=np.zeros((2, 3)))
    anim = Animation([Track("a", [-1e308, 0], translations=np.zeros((2, 3))),
                      Track("b", [0, 1e308], translations=np.zeros((2, 3)))])
    with pytest.raises(InvalidDataError, match="too large for float64") as info:
        anim.grid()
    assert "--" not in str(info.value)  # a library message names no flag


def test_a_step_below_the_time_resolution_says_so():
    anim = Animation([Track("a", [1e16, 1e16 + 2, 1e16 + 4], translations=np.zeros((3, 3)))])
    with pytest.raises(InvalidDataError, match=r"the step 1 is below the time resolution at 1e\+16") as info:
        anim.resample()
    assert "strictly increasing" not in str(info.value)
    np.testing.assert_array_equal(anim.grid(step=2), [1e16, 1e16 + 2, 1e16 + 4])


def test_subnormal_times_never_give_nan():
    track = Track("a", [5e-324, 1e-323], [[1, 0, 0, 0], [0, 1, 0, 0]], translations=[[0, 0, 0], [1, 2, 3]])
    with pytest.raises(InvalidDataError, match="too close to interpolate"):
        track.sample([5e-324, 1e-323])
    anim = Animation([track])
    with pytest.raises(InvalidDataError, match="too close to interpolate"):
        anim.resample(step=5e-324)  # the grid itself is fine: two subnormal times


def test_error_extrapolation_tolerates_grid_rounding_at_the_end():
    anim = Animation([Track("a", [0, 0.1, 0.3], [[1, 0, 0, 0], [0.9, 0.1, 0, 0], [0, 1, 0, 0]])])
    for keep_end in (True, False):
        out = anim.resample(step=0.1, extrapolate="error", keep_end=keep_end)
        assert out.tracks[0].times[-1] == 0.3
    with pytest.raises(InvalidDataError, match="extrapolation is 'error'"):
        anim.resample(step=0.1, end=0.4, extrapolate="error")


# --- scales, holds and angular velocity on tracks --------------------------------------------------


def test_scales_follow_the_grid_holds_and_cubic_like_translations():
    scales = [[1, 1, 1], [2, 2, 2], [2, 2, 2], [1, 0.5, 1]]
    track = Track("s", [0, 1, 3, 4.5], scales=scales, translations=scales)
    anim = Animation([track])
    out = anim.resample(step=0.25, translation="cubic").tracks[0]
    np.testing.assert_array_equal(out.scales, out.translations)
    held = (out.times >= 1) & (out.times <= 3)
    assert np.all(out.scales[held] == 2.0)
    assert out.times[-1] == 4.5 and np.all(out.scales[-1] == [1, 0.5, 1])
    assert np.all(out.scales[out.times < 1] <= 2.0)  # clamped into the hold: no overshoot


def test_track_angular_velocity_is_in_radians_per_second_in_the_parent_frame():
    # 90 degrees about z in 12 time codes at 24 per second: pi/2 per half second = pi rad/s.
    base = quat.from_axis_angle([1.0, 0.0, 0.0], 0.7)  # a parent-frame z turn applied on top of a tilt
    spin = quat.from_axis_angle([[0, 0, 1.0], [0, 0, 1.0]], [0.0, np.pi / 2])
    track = Track("a", [0, 12], quat.multiply(spin, base))
    omega = track.angular_velocity([0, 3, 6], method="slerp", time_codes_per_second=24)
    np.testing.assert_allclose(omega, np.tile([0, 0, np.pi], (3, 1)), atol=1e-12)
    anim = Animation([track, Track("t", [0, 1], translations=np.zeros((2, 3)))], time_codes_per_second=48)
    both = anim.angular_velocities([0, 3], method="squad")
    assert list(both) == ["a"]
    np.testing.assert_allclose(both["a"], np.tile([0, 0, 2 * np.pi], (2, 1)), atol=1e-9)
    with pytest.raises(ValueError, match="time_codes_per_second"):
        track.angular_velocity([0], time_codes_per_second=0)


def test_json_writer_adds_angular_velocities_per_track():
    import json

    from quatanim.io import jsonio

    track = Track("a", [0, 12], quat.from_axis_angle([[0, 0, 1.0], [0, 0, 1.0]], [0.0, np.pi / 2]))
    anim = Animation([track], 24).resample(step=6)
    omega = anim.angular_velocities(anim.tracks[0].times)
    doc = json.loads(jsonio.dumps(anim, angular_velocities=omega))
    np.testing.assert_allclose(doc["tracks"][0]["angular_velocities"], [[0, 0, np.pi]] * 3, atol=1e-12)
    assert "angular_velocities" not in json.loads(jsonio.dumps(anim))["tracks"][0]
    jsonio.loads(jsonio.dumps(anim, angular_velocities=omega))  # the field reads back (and is ignored)


@pytest.mark.parametrize(("times", "flags", "message"), [
    ([-1e308, 0.0, 1e308], [], "span a finite range"),
    ([1e16, 1e16 + 2, 1e16 + 4], [], "below the time resolution at 1e+16"),
    ([5e-324, 1e-323], ["--step", "5e-324"], "too close to interpolate"),
])
def test_numbers_at_the_edges_are_file_errors_on_the_command_line(tmp_path, times, flags, message):
    import json

    from click.testing import CliRunner

    from quatanim.cli import main

    source = tmp_path / "edge.json"
    rotations = [[1.0, 0.0, 0.0, 0.0]] * len(times)
    source.write_text(json.dumps({"format": "quatanim", "version": 1, "time_codes_per_second": 24,
                                  "tracks": [{"name": "a", "times": times, "rotations": rotations}]}))
    result = CliRunner().invoke(main, ["resample", str(source), "-o", str(tmp_path / "out.json"), *flags])
    assert result.exit_code == 1, result.output
    assert str(source) in result.output and message in result.output
    assert "--" not in result.output.split(str(source))[1]  # the message names no flag
    assert not (tmp_path / "out.json").exists()


def test_tolerated_rounding_and_huge_ranges_on_the_command_line(tmp_path):
    import json

    from click.testing import CliRunner

    from quatanim.cli import main

    source = tmp_path / "in.json"
    source.write_text(json.dumps({"format": "quatanim", "version": 1, "time_codes_per_second": 24, "tracks": [
        {"name": "a", "times": [0, 0.1, 0.3], "rotations": [[1, 0, 0, 0], [0.9, 0.1, 0, 0], [0, 1, 0, 0]]}]}))
    out = tmp_path / "out.json"
    result = CliRunner().invoke(main, ["resample", str(source), "-o", str(out), "--step", "0.1",
                                       "--extrapolate", "error"])
    assert result.exit_code == 0, result.output
    assert json.loads(out.read_text())["tracks"][0]["times"] == [0.0, 0.1, 0.2, 0.3]
    result = CliRunner().invoke(main, ["resample", str(source), "-o", str(out), "--start", "-1e308",
                                       "--end", "1e308", "--step", "1e306"])
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())["tracks"][0]
    assert len(doc["times"]) == 201 and doc["times"][-1] == 1e308
    assert np.all(np.isfinite(doc["rotations"]))


@pytest.mark.parametrize("tcps", [5e-324, 1e-310])
def test_animation_refuses_a_rate_whose_reciprocal_overflows(tcps):
    from quatanim.errors import InvalidDataError
    with pytest.raises(InvalidDataError, match="time_codes_per_second"):
        Animation([], time_codes_per_second=tcps)


def test_fps_underflowing_the_step_is_refused_naming_fps():
    from quatanim.timegrid import GridError, resolve_step
    with pytest.raises(GridError, match="fps") as info:
        resolve_step(1e-300, fps=1e300)
    assert info.value.parameter == "fps"


@pytest.mark.parametrize("options", [
    {"step": 1e12},
    {"fps": 30.0, "time_codes_per_second": 1e308},
], ids=["step", "fps"])
def test_a_step_far_beyond_the_span_keeps_the_start_and_the_end(options):
    from quatanim.timegrid import make_grid
    assert make_grid(0.0, 30.0, **options).tolist() == [0.0, 30.0]
    assert make_grid(0.0, 30.0, keep_end=False, **options).tolist() == [0.0]


def test_resample_with_a_huge_step_keeps_the_start_pose():
    anim = quatanim.load(str(SAMPLES / "arm.json"))
    out = anim.resample(step=1e12)
    assert out.tracks[0].times.tolist() == [0.0, 30.0]
    np.testing.assert_allclose(out.tracks[0].rotations[0], anim.tracks[0].sample([0.0]).rotations[0])


def test_library_option_errors_are_quatanim_errors_naming_the_parameter():
    from quatanim.errors import OptionError, QuatanimError
    anim = quatanim.load(str(SAMPLES / "arm.json"))
    cases = [
        (lambda: quatanim.reduce(anim, max_angle=-1), "max_angle"),
        (lambda: quatanim.reduce(anim, method="x"), "method"),
        (lambda: anim.tracks[0].angular_velocity([0.0], time_codes_per_second=0), "time_codes_per_second"),
        (lambda: anim.select("shoulder"), "patterns"),
    ]
    for call, parameter in cases:
        with pytest.raises(OptionError) as info:
            call()
        assert isinstance(info.value, QuatanimError)
        assert info.value.parameter == parameter
        assert f"`{parameter}`" in str(info.value)
    with pytest.raises(TypeError):  # a string for patterns stays a TypeError too
        anim.select("shoulder")


def test_key_spacing_error_is_invalid_data_naming_track_and_key():
    from quatanim.interpolate import KeySpacingError
    track = Track("arm", [0.0, 5e-324], translations=[[0, 0, 0], [1, 0, 0]])
    with pytest.raises(KeySpacingError) as info:
        track.sample([0.0, 5e-324])
    assert isinstance(info.value, InvalidDataError)
    assert (info.value.location.track, info.value.location.key, info.value.location.field) == ("arm", 1, "times")
    assert str(info.value).startswith('track "arm", key 1, `times`: keys 0 and 1 are')
    assert str(info.value).count("`times`") == 1
