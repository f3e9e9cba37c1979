"""Track and Animation: validation at the boundary, immutability, resampling."""

import numpy as np
import pytest

import quatanim
from quatanim import Animation, InvalidDataError, Track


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
    np.testing.assert_array_equal(anim.grid(step=10, start=5), [5, 15, 25, 35, 45])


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
