"""Interpolation kernels against scipy, numpy-quaternion and their definitions."""

import numpy as np
import pytest
import quaternion as npq
from scipy.spatial.transform import Rotation, Slerp

from hypothesis import given, settings, strategies as st

from quatanim import interpolate, quat
from quatanim.errors import InvalidDataError
from quatanim.model import Track
from quatanim.interpolate import (
    EXTRAPOLATIONS, METHODS, OutOfRangeError, angular_velocities, locate, sample_rotations, sample_translations,
)

from helpers import random_quats, rotation_angle_between, wxyz_to_xyzw, xyzw_to_wxyz


def random_keys(rng, n, spread=1.0):
    """A wandering rotation path with random key signs and non-uniform times."""
    steps = quat.from_axis_angle(rng.normal(size=(n, 3)), rng.uniform(0.05, spread, n))
    path = [quat.identity()]
    for s in steps[1:]:
        path.append(quat.multiply(s, path[-1]))
    keys = np.array(path) * rng.choice([-1.0, 1.0], size=(n, 1))
    times = np.cumsum(rng.uniform(0.3, 4.0, n))
    return times, keys


def scipy_slerp(times, keys, grid):
    return xyzw_to_wxyz(Slerp(times, Rotation.from_quat(wxyz_to_xyzw(keys)))(grid).as_quat())


def assert_sign_continuous(q):
    assert np.all(np.sum(q[1:] * q[:-1], axis=1) >= 0)


def test_slerp_matches_scipy_on_random_signs_and_non_uniform_times(rng):
    times, keys = random_keys(rng, 200, spread=2.5)
    grid = np.linspace(times[0], times[-1], 20001)
    ours = sample_rotations(times, keys, grid, "slerp")
    assert rotation_angle_between(ours, scipy_slerp(times, keys, grid)).max() < 1e-9
    assert np.abs(np.linalg.norm(ours, axis=1) - 1).max() <= 1e-12
    assert_sign_continuous(ours)


def test_slerp_reproduces_keys_at_key_times(rng):
    times, keys = random_keys(rng, 50)
    ours = sample_rotations(times, keys, times, "slerp")
    continuous = quat.make_continuous(keys)
    np.testing.assert_array_equal(ours, continuous)


def test_slerp_near_opposite_and_equal_keys(rng):
    q = quat.from_axis_angle([0.2, 0.5, -1], 1.1)
    nearly_opposite = -quat.normalize(q + 1e-9 * rng.normal(size=4))  # same rotation, flipped sign
    half_turn = quat.multiply(quat.from_axis_angle([1, 0, 0], np.pi - 1e-7), q)  # almost 180 degrees away
    keys = np.stack([q, q, nearly_opposite, half_turn, half_turn])
    times = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    grid = np.linspace(0, 4, 4001)
    ours = sample_rotations(times, keys, grid, "slerp")
    assert np.all(np.isfinite(ours))
    assert rotation_angle_between(ours, scipy_slerp(times, keys, grid)).max() < 1e-9
    assert_sign_continuous(ours)


def test_hold_before_and_after_keys(rng):
    times, keys = random_keys(rng, 5)
    grid = np.array([times[0] - 100, times[0] - 1e-9, times[-1] + 1e-9, times[-1] + 1e6])
    ours = sample_rotations(times, keys, grid)
    cont = quat.make_continuous(keys)
    np.testing.assert_array_equal(ours[:2], [cont[0], cont[0]])
    np.testing.assert_array_equal(ours[2:], [cont[-1], cont[-1]])


def test_single_key_is_constant(rng):
    key = random_quats(rng, 1)
    out = sample_rotations(np.array([5.0]), key, np.linspace(0, 10, 11), "squad", "cycle")
    np.testing.assert_array_equal(out, np.repeat(key, 11, axis=0))


def test_translation_linear(rng):
    times = np.array([0.0, 2.0, 7.0])
    values = rng.normal(size=(3, 3))
    grid = np.linspace(-1, 8, 91)
    ours = sample_translations(times, values, grid)
    expected = np.stack([np.interp(grid, times, values[:, d]) for d in range(3)], axis=1)
    np.testing.assert_allclose(ours, expected, atol=1e-15)


# --- NLERP and STEP against their definitions ------------------------------------------------


def test_nlerp_is_normalized_lerp_after_hemisphere_correction(rng):
    times, keys = random_keys(rng, 30)
    grid = np.linspace(times[0], times[-1], 3001)
    ours = sample_rotations(times, keys, grid, "nlerp")
    cont = quat.make_continuous(keys)
    i = np.clip(np.searchsorted(times, grid, side="right") - 1, 0, len(times) - 2)
    u = ((grid - times[i]) / (times[i + 1] - times[i]))[:, None]
    lerp = (1 - u) * cont[i] + u * cont[i + 1]
    np.testing.assert_allclose(ours, lerp / np.linalg.norm(lerp, axis=1, keepdims=True), atol=1e-15)
    assert_sign_continuous(ours)


def test_step_takes_last_key_at_or_before(rng):
    times, keys = random_keys(rng, 10)
    grid = np.concatenate([[times[0] - 5], times, times[:-1] + 0.1, [times[-1] + 5]])
    grid.sort()
    ours = sample_rotations(times, keys, grid, "step")
    cont = quat.make_continuous(keys)
    for t, q in zip(grid, ours, strict=True):
        at_or_before = np.flatnonzero(times <= t)
        expected = cont[at_or_before[-1]] if at_or_before.size else cont[0]
        np.testing.assert_array_equal(q, expected)


# --- SQUAD ---------------------------------------------------------------------------------


def test_squad_matches_numpy_quaternion_on_non_uniform_keys(rng):
    times, keys = random_keys(rng, 60, spread=1.2)
    grid = np.linspace(times[0], times[-1], 6001)
    ours = sample_rotations(times, keys, grid, "squad")
    cont = quat.make_continuous(keys)
    ref = npq.as_float_array(npq.squad(npq.as_quat_array(cont), times, grid))
    assert rotation_angle_between(ours, ref).max() < 1e-8
    assert np.abs(np.linalg.norm(ours, axis=1) - 1).max() <= 1e-12
    assert_sign_continuous(ours)


def test_squad_passes_through_keys(rng):
    times, keys = random_keys(rng, 20)
    ours = sample_rotations(times, keys, times, "squad")
    assert rotation_angle_between(ours, keys).max() < 1e-14


def angular_velocity(q0, q1, h):
    """Body angular velocity between two nearby unit quaternions (independent of quatanim)."""
    r0 = Rotation.from_quat(wxyz_to_xyzw(q0))
    r1 = Rotation.from_quat(wxyz_to_xyzw(q1))
    return (r1 * r0.inv()).as_rotvec() / h


def test_squad_angular_velocity_is_continuous_at_interior_keys(rng):
    times, keys = random_keys(rng, 12, spread=1.0)
    h = 1e-5
    for method, expect_continuous in (("squad", True), ("slerp", False)):
        jumps = []
        for t in times[1:-1]:
            q = sample_rotations(times, keys, np.array([t - 2 * h, t - h, t, t + h, t + 2 * h]), method)
            left = angular_velocity(q[1], q[2], h)
            right = angular_velocity(q[2], q[3], h)
            scale = np.linalg.norm(left) + np.linalg.norm(right)
            jumps.append(np.linalg.norm(left - right) / scale)
        if expect_continuous:
            assert max(jumps) < 1e-3, jumps
        else:
            assert max(jumps) > 1e-2  # piecewise SLERP does kink: the test can tell the difference


def test_squad_equals_slerp_on_a_great_circle_at_uniform_speed():
    axis = np.array([0.3, -0.4, 0.866])
    times = np.array([0.0, 1.0, 3.0, 4.5, 7.0])
    keys = quat.from_axis_angle(np.tile(axis, (5, 1)), 0.35 * times)
    grid = np.linspace(0, 7, 1401)
    squad = sample_rotations(times, keys, grid, "squad")
    slerp = sample_rotations(times, keys, grid, "slerp")
    exact = quat.from_axis_angle(np.tile(axis, (len(grid), 1)), 0.35 * grid)
    assert rotation_angle_between(squad, slerp).max() < 1e-12
    assert rotation_angle_between(squad, exact).max() < 1e-12


def test_squad_with_two_keys_is_slerp(rng):
    times = np.array([1.0, 4.0])
    keys = random_quats(rng, 2)
    grid = np.linspace(1, 4, 301)
    np.testing.assert_array_equal(sample_rotations(times, keys, grid, "squad"), sample_rotations(times, keys, grid, "slerp"))


def test_squad_equal_keys_give_no_nan(rng):
    q = random_quats(rng, 1)[0]
    keys = np.stack([q, q, -q, q, quat.from_axis_angle([0, 1, 0], 0.3)])
    out = sample_rotations(np.arange(5.0), keys, np.linspace(-1, 5, 601), "squad")
    assert np.all(np.isfinite(out))
    assert_sign_continuous(out)
    assert rotation_angle_between(out[100:300], np.tile(q, (200, 1))).max() < 1e-12


def test_squad_before_first_key_holds_instead_of_wrapping(rng):
    times, keys = random_keys(rng, 6)
    out = sample_rotations(times, keys, np.array([times[0] - 3.0]), "squad")
    assert rotation_angle_between(out[0], keys[0]) < 1e-15


# --- extrapolation -------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["slerp", "squad", "nlerp", "step"])
def test_cycle_is_periodic_and_sign_continuous(rng, method):
    times, keys = random_keys(rng, 7)
    period = times[-1] - times[0]
    grid = np.linspace(times[0] - 2 * period, times[-1] + 2 * period, 5001)
    out = sample_rotations(times, keys, grid, method, "cycle")
    # Times inside the key range are untouched (t_N gives the last key); outside, they wrap.
    outside = (grid < times[0]) | (grid > times[-1])
    wrapped = np.where(outside, times[0] + np.mod(grid - times[0], period), grid)
    inside = sample_rotations(times, keys, wrapped, method)
    assert rotation_angle_between(out, inside).max() < 1e-12
    assert_sign_continuous(out)
    phase = np.mod(grid - times[0], period)
    away_from_seams = outside & (np.minimum(phase, period - phase) > 1e-6)
    later = sample_rotations(times, keys, grid[away_from_seams] + period, method, "cycle")
    assert rotation_angle_between(later, out[away_from_seams]).max() < 1e-9  # f(t + P) = f(t)


def test_cycle_squad_closed_loop_is_c1_across_the_seam(rng):
    times, keys = random_keys(rng, 6, spread=0.8)
    keys[-1] = -keys[0]  # closed loop, stored on the other hemisphere
    period = times[-1] - times[0]
    h = 1e-5
    seam = times[-1]
    q = sample_rotations(times, keys, np.array([seam - h, seam, seam + h]), "squad", "cycle")
    left, right = angular_velocity(q[0], q[1], h), angular_velocity(q[1], q[2], h)
    assert np.linalg.norm(left - right) / np.linalg.norm(left) < 1e-3
    assert period > 0


def test_cycle_translation_cubic_closed_loop_is_c1(rng):
    times = np.array([0.0, 1.0, 2.5, 4.0])
    values = rng.normal(size=(4, 3))
    values[-1] = values[0]
    h = 1e-6
    p = sample_translations(times, values, np.array([4 - h, 4.0, 4 + h]), "cubic", "cycle")
    np.testing.assert_allclose((p[1] - p[0]) / h, (p[2] - p[1]) / h, rtol=1e-4, atol=1e-4)


def test_error_extrapolation_refuses_outside_range():
    with pytest.raises(OutOfRangeError, match=r"sample times \[-1, 5\] leave the key range \[0, 4\]"):
        locate(np.array([0.0, 4.0]), np.array([-1.0, 5.0]), "error")
    inside = locate(np.array([0.0, 4.0]), np.array([0.0, 1.0, 4.0]), "error")
    # The last key falls in the virtual segment that holds it.
    assert inside.segment.tolist() == [0, 0, 1] and inside.u.tolist() == [0.0, 0.25, 0.0]


def test_unknown_method_is_refused():
    with pytest.raises(ValueError, match="Expected `method` to be one of 'slerp', 'squad', 'spline', 'nlerp', 'step', got 'cubic'"):
        sample_rotations(np.array([0.0, 1.0]), np.eye(4)[:2], np.array([0.5]), "cubic")


# --- cubic translation ---------------------------------------------------------------------


def test_cubic_translation_passes_keys_and_is_c1(rng):
    times = np.cumsum(rng.uniform(0.5, 3, 8))
    values = rng.normal(size=(8, 3))
    np.testing.assert_allclose(sample_translations(times, values, times, "cubic"), values, atol=1e-14)
    h = 1e-6
    for t in times[1:-1]:
        p = sample_translations(times, values, np.array([t - h, t, t + h]), "cubic")
        np.testing.assert_allclose((p[1] - p[0]) / h, (p[2] - p[1]) / h, rtol=1e-4, atol=1e-4)


def test_cubic_translation_reproduces_straight_uniform_motion():
    times = np.array([0.0, 1.0, 4.0, 6.0])
    values = np.outer(times, [1.0, -2.0, 0.5])
    grid = np.linspace(0, 6, 61)
    np.testing.assert_allclose(sample_translations(times, values, grid, "cubic"), np.outer(grid, [1.0, -2.0, 0.5]), atol=1e-13)


def test_cubic_tangents_match_squad_controls_in_the_flat_limit(rng):
    # Euclidean SQUAD's tangent at a key is the mean of the adjacent secant slopes;
    # cubic translation uses the same time weighting: check against the closed form.
    times = np.array([0.0, 1.0, 4.0])
    values = np.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 3.0, 0]])
    h = 1e-7
    p = sample_translations(times, values, np.array([1.0, 1.0 + h]), "cubic")
    expected = 0.5 * ((values[1] - values[0]) / 1.0 + (values[2] - values[1]) / 3.0)
    np.testing.assert_allclose((p[1] - p[0]) / h, expected, rtol=1e-5, atol=1e-6)


def step_angles(q):
    return rotation_angle_between(q[1:], q[:-1])


def test_squad_is_continuous_on_wild_keys_where_numpy_quaternion_tears(rng):
    # Fully random rotations at very uneven times. numpy-quaternion's shortest-path slerps switch
    # sides mid-segment (a tear: a jump that does not shrink when the grid is refined); quatanim's
    # follow the arcs as given. Where numpy-quaternion is continuous, the two agree.
    torn = agreed = 0
    for trial in range(40):
        n = int(rng.integers(3, 25))
        keys = random_quats(rng, n)
        times = np.cumsum(rng.uniform(0.1, 5.0, n))
        grid = np.linspace(times[0], times[-1], 3001)
        fine = np.linspace(times[0], times[-1], 30001)
        ours = sample_rotations(times, keys, grid, "squad")
        ref = npq.as_float_array(npq.squad(npq.as_quat_array(quat.make_continuous(keys)), times, grid))
        ref_fine = npq.as_float_array(npq.squad(npq.as_quat_array(quat.make_continuous(keys)), times, fine))
        # Refining the grid tenfold divides a continuous curve's largest step by about ten.
        ours_fine = sample_rotations(times, keys, fine, "squad")
        assert step_angles(ours_fine).max() < 0.2 * step_angles(ours).max() + 1e-12, trial
        if step_angles(ref_fine).max() > 0.5 * step_angles(ref).max():
            torn += 1
        else:
            assert rotation_angle_between(ours, ref).max() < 1e-8, trial
            agreed += 1
        assert np.abs(np.linalg.norm(ours, axis=1) - 1).max() <= 1e-12
        assert_sign_continuous(ours)
    assert torn > 10 and agreed > 0  # both kinds of key sets were met


def test_squad_keys_that_tear_numpy_quaternion_synthetic():
    # Three keys about z with a short first segment and a long, fast second one: Boyle's control
    # b_0 is pulled far round, and numpy-quaternion's outer shortest-path slerp flips mid-segment.
    times = np.array([0.0, 0.1, 5.1])
    keys = quat.from_axis_angle(np.tile([0.0, 0.0, 1.0], (3, 1)), np.radians([0.0, 20.0, 100.0]))
    coarse = np.linspace(0, 5.1, 3001)
    fine = np.linspace(0, 5.1, 30001)
    cont = npq.as_quat_array(quat.make_continuous(keys))
    ref = [npq.as_float_array(npq.squad(cont, times, g)) for g in (coarse, fine)]
    assert step_angles(ref[1]).max() > 0.5 * step_angles(ref[0]).max() > 0.05  # numpy-quaternion tears
    ours = [sample_rotations(times, keys, g, "squad") for g in (coarse, fine)]
    assert step_angles(ours[1]).max() < 0.2 * step_angles(ours[0]).max()
    assert rotation_angle_between(sample_rotations(times, keys, times, "squad"), keys).max() < 1e-12


def test_interpolation_test_asset_cube_003_squad_is_continuous_and_holds():
    from quatanim import io

    from helpers import shared_asset

    animation = io.load(str(shared_asset("InterpolationTest.usdz"))).select(["*Cube_003"])
    track = animation.tracks[0]
    assert quat.angle(track.rotations[2], track.rotations[3]) < 1e-12  # t = 10 and t = 20: one rotation
    for method in ("squad", "spline"):
        out = animation.resample(step=0.05, method=method).tracks[0]
        q, t = out.rotations, out.times
        # No tear: no step larger than the fastest key-to-key motion allows (45 degrees in one
        # time code, 1.5x at the peak of a clamped segment, over 0.05).
        assert step_angles(q).max() < 1.5 * np.radians(45) * 0.05 + 1e-9, method
        for low, high in ((10, 20), (30, 40)):
            held = (t >= low) & (t <= high)
            key = track.rotations[np.searchsorted(track.times, low)]
            assert np.abs(q[held] - key).max() <= 1e-12, (method, low)
        assert t[-1] == 41.0


def test_squad_control_warnings_flag_far_controls_only(rng):
    from quatanim.interpolate import squad_control_warnings

    times, keys = random_keys(rng, 10, spread=0.5)
    assert squad_control_warnings(times, keys).size == 0
    # A tiny segment next to long fast ones pushes the controls beside it past 90 degrees.
    times = np.array([0.0, 10.0, 10.01, 20.0])
    keys = quat.from_axis_angle(np.tile([0.0, 0.0, 1.0], (4, 1)), np.radians([0.0, 100.0, 101.0, 200.0]))
    flagged = squad_control_warnings(times, keys)
    assert flagged.size and set(flagged.tolist()) <= {1, 2}
    # Continuous all the same, and still C1 at the flagged keys: their controls' logs are below pi.
    fine = np.linspace(0, 20, 40001)
    q = sample_rotations(times, keys, fine, "squad")
    assert step_angles(q).max() < 0.2 * step_angles(sample_rotations(times, keys, fine[::10], "squad")).max()
    h = 1e-9
    for t in times[1:3]:
        w = angular_velocities(times, keys, np.array([t - h, t]), "squad")
        assert np.linalg.norm(w[0] - w[1]) <= 1e-5 * np.linalg.norm(w[1]), t


# --- holds ---------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["slerp", "squad", "spline", "nlerp", "step"])
def test_holds_are_exact_either_sign_and_do_not_overshoot(rng, method):
    q0, q1 = random_quats(rng, 2, signs=False)
    # Step-baked data: hold, one-frame jump, hold (the second hold stored with the other sign).
    times = np.array([0.0, 10.0, 11.0, 20.0])
    keys = np.stack([q0, q0, q1, -q1])
    grid = np.linspace(0, 20, 2001)
    out = sample_rotations(times, keys, grid, method)
    first, second = grid <= 10, grid >= 11
    assert rotation_angle_between(out[first], np.tile(q0, (first.sum(), 1))).max() <= 1e-12
    assert rotation_angle_between(out[second], np.tile(q1, (second.sum(), 1))).max() <= 1e-12
    jump = (grid > 10) & (grid < 11)
    # No overshoot: the jump stays on the arc between the two held rotations.
    between = rotation_angle_between(out[jump], np.tile(q0, (jump.sum(), 1))) + \
        rotation_angle_between(out[jump], np.tile(q1, (jump.sum(), 1)))
    assert between.max() <= rotation_angle_between(q0, q1) + 1e-9


def test_hold_tangents_are_zero_so_squad_is_c1_into_a_hold():
    times = np.array([0.0, 1.0, 3.0, 4.0])
    keys = quat.from_axis_angle(np.tile([0.0, 1.0, 0.0], (4, 1)), np.array([0.0, 0.6, 0.6, 1.5]))
    h = 1e-6
    for t in (1.0, 3.0):
        q = sample_rotations(times, keys, np.array([t - h, t, t + h]), "squad")
        assert rotation_angle_between(q[0], q[1]) / h < 1e-5 and rotation_angle_between(q[1], q[2]) / h < 1e-5


def test_cubic_holds_equal_translations_and_scales_exactly():
    times = np.array([0.0, 1.0, 5.0, 6.0])
    values = np.array([[0.1, 0.2, 0.3], [1.7, -2.3, 0.9], [1.7, -2.3, 0.9], [4.0, 0.0, 0.0]])
    grid = np.linspace(0, 6, 601)
    out = sample_translations(times, values, grid, "cubic")
    held = (grid >= 1) & (grid <= 5)
    assert np.all(out[held] == values[1])  # bit for bit
    # Zero tangents at both ends of the hold: no overshoot before or after it.
    assert np.all(out[grid < 1, 0] <= 1.7) and np.all(out[grid > 5, 0] >= 1.7)
    h = 1e-7
    p = sample_translations(times, values, np.array([1 - h, 1.0, 5.0, 5 + h]), "cubic")
    np.testing.assert_allclose((p[1] - p[0]) / h, 0, atol=1e-5)
    np.testing.assert_allclose((p[3] - p[2]) / h, 0, atol=1e-5)


# --- sign continuity on any grid -----------------------------------------------------------


def test_coarse_grid_is_sign_continuous_for_every_method():
    # Keys at 0, 160 and 320 degrees about z sampled every 2: the samples are the keys 0 and 2,
    # whose continuous-key dot product is -0.94.
    keys = quat.from_axis_angle(np.tile([0.0, 0.0, 1.0], (3, 1)), np.radians([0.0, 160.0, 320.0]))
    for method in METHODS:
        out = sample_rotations(np.array([0.0, 1.0, 2.0]), keys, np.array([0.0, 2.0]), method)
        assert np.dot(out[0], out[1]) >= 0, method
        assert rotation_angle_between(out, keys[[0, 2]]).max() < 1e-12


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(METHODS), st.sampled_from(EXTRAPOLATIONS[:2]),
       st.floats(0.05, 40.0))
def test_every_stream_is_sign_continuous_on_random_grids(seed, method, extrapolate, step):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 12))
    keys = random_quats(rng, n)
    times = np.cumsum(rng.uniform(0.05, 5.0, n))
    start = times[0] - rng.uniform(0, 20)
    grid = start + np.arange(int((times[-1] + 20 - start) / step) + 1) * step
    out = sample_rotations(times, keys, grid, method, extrapolate)
    assert np.all(np.isfinite(out))
    assert_sign_continuous(out)


# --- spline --------------------------------------------------------------------------------


def scipy_spline(times, keys):
    from scipy.spatial.transform import RotationSpline

    return RotationSpline(times, Rotation.from_quat(wxyz_to_xyzw(keys)))


@pytest.mark.parametrize("n", [2, 3, 7, 40])
def test_spline_matches_scipy_rotation_spline(rng, n):
    keys = random_quats(rng, n)
    times = np.cumsum(rng.uniform(0.1, 4.0, n))
    grid = np.linspace(times[0], times[-1], 4001)
    ours = sample_rotations(times, keys, grid, "spline")
    ref = xyzw_to_wxyz(scipy_spline(times, keys)(grid).as_quat())
    assert rotation_angle_between(ours, ref).max() <= 1e-9
    assert rotation_angle_between(sample_rotations(times, keys, times, "spline"), keys).max() < 1e-12


def test_spline_angular_velocity_matches_rotation_spline(rng):
    keys = random_quats(rng, 9)
    times = np.cumsum(rng.uniform(0.2, 3.0, 9))
    grid = np.linspace(times[0], times[-1], 997)[:-1]
    spline = scipy_spline(times, keys)
    # scipy's rate is in the body frame; quatanim's is in the parent frame.
    expected = spline(grid).apply(spline(grid, 1))
    np.testing.assert_allclose(angular_velocities(times, keys, grid, "spline"), expected, atol=1e-9, rtol=1e-9)


def test_slerp_angular_velocity_is_the_closed_form():
    axis = np.array([0.0, 0.6, 0.8])
    times = np.array([0.0, 2.0, 2.5])
    keys = quat.from_axis_angle(np.tile(axis, (3, 1)), np.array([0.0, 1.0, 0.4]))
    grid = np.array([-1.0, 0.0, 1.3, 2.0, 2.2, 2.5, 3.0])
    omega = angular_velocities(times, keys, grid, "slerp")
    # 1 rad in 2, then -0.6 in 0.5; still before and after the keys, arriving at the last key.
    expected = np.array([0, 0.5, 0.5, -1.2, -1.2, -1.2, 0])[:, None] * axis
    np.testing.assert_allclose(omega, expected, atol=1e-14)


@pytest.mark.parametrize("method", ["squad", "nlerp", "spline"])
def test_angular_velocity_matches_finite_differences(rng, method):
    times, keys = random_keys(rng, 8, spread=1.0)
    grid = np.linspace(times[0] + 0.01, times[-1] - 0.01, 301)
    grid = grid[np.min(np.abs(grid[:, None] - times[None, :]), axis=1) > 1e-3]
    h = 1e-6
    ahead = sample_rotations(times, keys, grid + h, method)
    behind = sample_rotations(times, keys, grid - h, method)
    # Independent reference: scipy's rotation vector of the small step, in the parent frame.
    reference = (Rotation.from_quat(wxyz_to_xyzw(ahead)) * Rotation.from_quat(wxyz_to_xyzw(behind)).inv()).as_rotvec()
    reference /= 2 * h
    omega = angular_velocities(times, keys, grid, method)
    assert np.abs(omega - reference).max() <= 1e-6 * np.abs(reference).max()


def test_turntable_closed_loop_is_c1_across_the_seam():
    # A 360 degree turntable: the last key is the first rotation, stored as -q0 by continuity.
    angles = np.radians([0.0, 90.0, 200.0, 270.0, 360.0])
    times = np.array([0.0, 6.0, 14.0, 18.0, 24.0])
    keys = quat.from_axis_angle(np.tile([0.0, 0.0, 1.0], (5, 1)), angles)
    assert np.dot(quat.make_continuous(keys)[-1], keys[0]) < 0
    h = 1e-6
    for method in ("squad", "spline"):
        w = angular_velocities(times, keys, np.array([24.0 - h, 24.0 + h]), method, "cycle")
        assert abs(w[0, 2] - w[1, 2]) <= 1e-5 * abs(w[0, 2]), (method, w)
    p = sample_translations(times, np.column_stack([np.cos(angles), np.sin(angles), times * 0]),
                            np.array([24 - h, 24.0, 24 + h]), "cubic", "cycle")
    np.testing.assert_allclose((p[1] - p[0]) / h, (p[2] - p[1]) / h, rtol=1e-4, atol=1e-4)


def test_spline_closed_loop_is_c2_across_the_seam(rng):
    keys = random_quats(rng, 7)
    keys[-1] = -keys[0]
    times = np.cumsum(rng.uniform(0.5, 3.0, 7))
    seam, h = times[-1], 1e-4
    w = angular_velocities(times, keys, seam + np.array([-2 * h, -h, 0.0, h, 2 * h]), "spline", "cycle")
    # Angular velocity continuous, and its slope (the angular acceleration) too.
    assert np.linalg.norm(w[1] - w[3]) <= 1e-3 * np.linalg.norm(w[2])
    left, right = (w[1] - w[0]) / h, (w[4] - w[3]) / h
    assert np.linalg.norm(left - right) <= 1e-2 * np.linalg.norm(left) + 1e-6
    # Inside the loop it still passes through every key; without cycle it is scipy's spline again.
    assert rotation_angle_between(sample_rotations(times, keys, times, "spline", "cycle"), keys).max() < 1e-12
    grid = np.linspace(times[0], times[-1], 999)
    ref = xyzw_to_wxyz(scipy_spline(times, keys)(grid).as_quat())
    assert rotation_angle_between(sample_rotations(times, keys, grid, "spline"), ref).max() <= 1e-9


# --- numbers at the edges -------------------------------------------------------------------


def test_subnormal_key_spacing_is_refused_not_nan():
    from quatanim.interpolate import KeySpacingError

    with pytest.raises(KeySpacingError, match=r"keys 0 and 1 are 4\.94066e-324 apart"):
        locate(np.array([5e-324, 1e-323]), np.array([5e-324]))


def test_error_extrapolation_tolerates_the_last_samples_rounding():
    grid = np.arange(4) * 0.1
    assert grid[-1] > 0.3
    lookup = locate(np.array([0.0, 0.1, 0.3]), grid, "error")
    assert lookup.segment[-1] == 2 and lookup.offset[-1] == 0.0
    with pytest.raises(OutOfRangeError):
        locate(np.array([0.0, 0.1, 0.3]), np.array([0.3 + 1e-12]), "error")


def test_cycle_closed_loop_with_tiny_and_large_spacing_stays_finite():
    # t_1 + period rounds to t_N here; the seam's spacings must come from the keys, not shifted times.
    times = np.array([0.0, 1e-12, 1.0, 16384.0])
    keys = np.array([[0, 0, 0, 1.0], [0.5, 0.5, 0.5, 0.5], [0, 1, 0, 0], [0, 0, 0, 1.0]])
    grid = np.linspace(-20000, 40000, 3001)
    rotations = sample_rotations(times, keys, grid, "squad", "cycle")
    assert np.all(np.isfinite(rotations)) and np.abs(np.linalg.norm(rotations, axis=1) - 1).max() <= 1e-12
    assert_sign_continuous(rotations)
    values = np.column_stack([times, -times, np.ones(4)])
    values[-1] = values[0]
    assert np.all(np.isfinite(sample_translations(times, values, grid, "cubic", "cycle")))


# Keys 1e-300 apart beside a span near the float64 limit: the slopes overflow. The kernels give
# non-finite samples (which Track refuses as data) without a numpy warning reaching the user.
_HUGE_TIMES = np.array([0.0, 1e-300, 1.7e308])


@pytest.mark.filterwarnings("error")
def test_translation_slopes_beyond_float64_give_nonfinite_samples_without_warnings():
    values = np.array([[0.0, 0, 0], [1e308, 0, 0], [0, 0, 0]])
    for mode in ("linear", "cubic"):
        out = interpolate.sample_translations(_HUGE_TIMES, values, np.array([5e-301, 1e307]), mode)
        assert not np.isfinite(out).all()


@pytest.mark.filterwarnings("error")
def test_squad_controls_beyond_float64_are_nonfinite_without_warnings():
    keys = np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [1, 0, 0, 0]])
    a, b = interpolate.squad_controls(_HUGE_TIMES, keys)
    assert not (np.isfinite(a).all() and np.isfinite(b).all())


def test_track_refuses_the_nonfinite_samples_as_data():
    track = Track("arm", _HUGE_TIMES, translations=[[0, 0, 0], [1e308, 0, 0], [0, 0, 0]])
    with pytest.raises(InvalidDataError, match="non-finite"):
        track.sample([5e-301])


@pytest.mark.parametrize("method", ["squad", "spline"])
@pytest.mark.parametrize("extrapolate", ["hold", "cycle"])
def test_curved_methods_stay_unit_on_extreme_spacing(method, extrapolate):
    """A half turn in 1e-12 time codes beside a segment 2e9 times longer (found by hypothesis): the
    controls run away, and the samples must still be finite unit quaternions, sign-continuous."""
    from quatanim.model import Track

    times = np.array([0.0, 1e-12, 1.953125e-03])
    keys = np.array([[1e-150, 0, 0, 0], [0, 0, 0, 1e-150], [1e-150, 0, 0, 0]])
    span = times[-1] - times[0]
    grid = np.unique(np.concatenate([times, np.linspace(times[0] - span, times[-1] + span, 50)]))
    q = Track("t", times, keys).sample(grid, method=method, extrapolate=extrapolate).rotations
    assert np.all(np.isfinite(q))
    assert np.abs(np.linalg.norm(q, axis=1) - 1).max() <= 1e-12
    assert np.all(np.sum(q[1:] * q[:-1], axis=1) >= 0)
