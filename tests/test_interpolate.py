"""Interpolation kernels against scipy, numpy-quaternion and their definitions."""

import numpy as np
import pytest
import quaternion as npq
from scipy.spatial.transform import Rotation, Slerp

from quatanim import quat
from quatanim.interpolate import OutOfRangeError, locate, sample_rotations, sample_translations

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
    for t, q in zip(grid, ours):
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
    with pytest.raises(ValueError, match="Expected `method` to be one of 'slerp', 'squad', 'nlerp', 'step', got 'cubic'"):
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


def test_squad_matches_numpy_quaternion_even_on_wild_keys(rng):
    # Fully random rotations at very uneven times: steps up to 180 degrees and spacing ratios
    # up to ~50. SQUAD composes shortest-path slerps, exactly as numpy-quaternion does.
    for trial in range(40):
        n = int(rng.integers(3, 25))
        keys = random_quats(rng, n)
        times = np.cumsum(rng.uniform(0.1, 5.0, n))
        grid = np.linspace(times[0], times[-1], 3001)
        ours = sample_rotations(times, keys, grid, "squad")
        ref = npq.as_float_array(npq.squad(npq.as_quat_array(quat.make_continuous(keys)), times, grid))
        assert rotation_angle_between(ours, ref).max() < 1e-8, trial
        assert np.abs(np.linalg.norm(ours, axis=1) - 1).max() <= 1e-12
        assert_sign_continuous(ours)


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
