"""quatanim.reduce under squad: recovery of sparse keys, the bound against numpy-quaternion, the search's parts."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from quatanim import interpolate, quat, squadsearch
from quatanim.keysearch import Batch, Bounds, rotation_errors
from quatanim.model import Animation, Track
from quatanim.reduction import reduce, reduce_track

from helpers import rotation_angle_between, xyzw_to_wxyz

npq = pytest.importorskip("quaternion", reason="numpy-quaternion is the independent SQUAD reference")

BOUND = math.radians(0.01)
# numpy-quaternion's squad and quatanim's agree to about 1e-9 rad (both Boyle's non-uniform controls).
REFERENCE_SLACK = 1e-8


def from_rotvec(rotvecs):
    from scipy.spatial.transform import Rotation

    return xyzw_to_wxyz(Rotation.from_rotvec(rotvecs).as_quat())


def sparse_keys(rng, count, low, high):
    """Key frames `low` to `high` frames apart (integers), and keys turning 0.2-0.8 rad about random axes."""
    gaps = rng.integers(low, high + 1, size=count - 1) if high > low else np.full(count - 1, low)
    times = np.concatenate([[0], np.cumsum(gaps)]).astype(np.float64)
    axes = rng.normal(size=(count, 3))
    steps = quat.from_axis_angle(axes / np.linalg.norm(axes, axis=1, keepdims=True), rng.uniform(0.2, 0.8, count))
    keys = [np.array([1.0, 0.0, 0.0, 0.0])]
    for step in steps[1:]:
        keys.append(quat.multiply(keys[-1], step))
    return times, quat.make_continuous(np.asarray(keys))


def reference_squad(key_times, keys, at):
    """numpy-quaternion's SQUAD through the keys at times `at` (sign-continuous keys), (M, 4)."""
    if len(key_times) == 2:  # numpy-quaternion needs three keys; two keys are a slerp under SQUAD
        u = ((at - key_times[0]) / (key_times[1] - key_times[0]))[:, None]
        theta = np.arccos(np.clip(np.dot(keys[0], keys[1]), -1, 1))
        if theta < 1e-12:
            return np.repeat(keys[:1], len(at), axis=0)
        return (np.sin((1 - u) * theta) * keys[0] + np.sin(u * theta) * keys[1]) / np.sin(theta)
    return npq.as_float_array(npq.squad(npq.as_quat_array(quat.make_continuous(keys)), key_times, at))


def baked_independently(times, keys, translations=None, scales=None, name="t"):
    """The keys baked at every frame by numpy-quaternion's SQUAD (translations and scales by np.interp)."""
    frames = np.arange(times[0], times[-1] + 1)

    def lerp(values):
        if values is None:
            return None
        return np.stack([np.interp(frames, times, values[:, axis]) for axis in range(values.shape[1])], axis=1)

    return Track(name, frames, reference_squad(times, keys, frames), lerp(translations), scales=lerp(scales))


def worst_errors(track, reduced):
    """Worst rotation angle, translation distance and per-axis scale error at every input key, by references."""
    angle = rotation_angle_between(reference_squad(reduced.times, reduced.rotations, track.times),
                                   track.rotations).max() if track.rotations is not None else 0.0
    out = [angle]
    for name in ("translations", "scales"):
        values, kept = getattr(track, name), getattr(reduced, name)
        if values is None:
            out.append(0.0)
            continue
        got = np.stack([np.interp(track.times, reduced.times, kept[:, a]) for a in range(3)], axis=1)
        out.append(np.abs(got - values).max() if name == "scales" else np.linalg.norm(got - values, axis=1).max())
    return tuple(out)


def assert_subset_within_bound(track, reduced, max_angle, max_distance=1e-4, max_scale=1e-4):
    rows = np.searchsorted(track.times, reduced.times)
    np.testing.assert_array_equal(track.times[rows], reduced.times)
    assert rows[0] == 0 and rows[-1] == len(track) - 1
    np.testing.assert_array_equal(reduced.rotations, track.rotations[rows])
    angle, distance, scale = worst_errors(track, reduced)
    assert angle <= max_angle + REFERENCE_SLACK
    assert distance <= max_distance + 1e-12
    assert scale <= max_scale + 1e-12


# --- recovering the keys of smooth curves --------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_recovers_the_keys_of_an_unevenly_keyed_curve(seed):
    rng = np.random.default_rng(seed)
    times, keys = sparse_keys(rng, 12, 8, 40)
    translations = np.cumsum(rng.normal(size=(12, 3)), axis=0)
    baked = baked_independently(times, keys, translations)
    reduced, report = reduce_track(baked, method="squad")
    np.testing.assert_array_equal(reduced.times, times)
    assert report.keys_out == 12
    assert_subset_within_bound(baked, reduced, BOUND)


def test_recovers_evenly_keyed_curves_baked_by_quatanim():
    rng = np.random.default_rng(11)
    times, keys = sparse_keys(rng, 10, 20, 20)
    baked = Track("even", times, keys).sample(np.arange(times[-1] + 1), method="squad")
    reduced, _ = reduce_track(baked, method="squad")
    np.testing.assert_array_equal(reduced.times, times)
    assert len(reduce_track(baked, method="slerp")[0]) > 5 * len(times)  # squad is what finds them


def test_recovers_every_track_of_an_animation_at_once():
    rng = np.random.default_rng(3)
    layouts = [sparse_keys(rng, count, low, high) for count, low, high in ((6, 8, 12), (9, 20, 40), (4, 30, 30))]
    tracks = [baked_independently(t, k, name=f"j{number}") for number, (t, k) in enumerate(layouts)]
    still = Track("still", np.arange(50.0), np.tile([0.0, 0.0, 1.0, 0.0], (50, 1)))
    two = Track("two", [0.0, 9.0], quat.from_axis_angle([[0, 0, 1], [0, 0, 1]], [0.0, 1.0]))
    # A curve SQUAD does not reproduce takes the search over every key; the others must keep theirs.
    times, keys = sparse_keys(rng, 5, 10, 20)
    spline = Track("spline", times, keys).sample(np.arange(times[-1] + 1), method="spline")
    animation = Animation([*tracks, still, two, spline], 60.0)
    out = reduce(animation, method="squad")
    for (times, _), track in zip(layouts, out.tracks[:3], strict=True):
        np.testing.assert_array_equal(track.times, times)
    assert len(out.tracks[3]) == 1
    assert out.tracks[4].times.tolist() == [0.0, 9.0]
    assert_subset_within_bound(spline, out.tracks[5], BOUND)


def test_translations_and_scales_are_kept_within_their_bounds():
    rng = np.random.default_rng(8)
    times, keys = sparse_keys(rng, 10, 8, 40)
    translations = np.cumsum(rng.normal(size=(10, 3)), axis=0)
    scales = 1 + np.cumsum(rng.normal(size=(10, 3)) * 0.05, axis=0)
    baked = baked_independently(times, keys, translations, scales)
    # Noise on the vectors only: their keys must then be chosen for the vectors' own bounds.
    noisy = Track("t", baked.times, baked.rotations, baked.translations + rng.normal(size=baked.translations.shape)
                  * 0.002, scales=baked.scales + rng.normal(size=baked.scales.shape) * 0.0005)
    reduced, report = reduce_track(noisy, method="squad", max_distance=0.004, max_scale=0.001)
    assert_subset_within_bound(noisy, reduced, BOUND, 0.004, 0.001)
    assert max(report.max_distance / 0.004, report.max_scale / 0.001) > 0.5  # the vector bounds bind
    assert len(reduced) < len(noisy)


# --- the bound on curves that SQUAD does not reproduce ------------------------------------------


@pytest.mark.parametrize("seed", range(3))
def test_spline_baked_curves_hold_the_bound(seed):
    rng = np.random.default_rng(seed)
    times, keys = sparse_keys(rng, 8, 8, 40)
    baked = Track("s", times, keys).sample(np.arange(times[-1] + 1), method="spline")
    for degrees in (0.01, 0.2):
        reduced, report = reduce_track(baked, method="squad", max_angle=math.radians(degrees))
        assert_subset_within_bound(baked, reduced, math.radians(degrees))
        assert report.max_angle > 0.5 * math.radians(degrees)  # the bound binds: keys were dropped


@pytest.mark.parametrize("seed", range(2))
def test_noisy_tracks_hold_the_bound_and_keep_no_more_keys_than_the_greedy_search(seed):
    rng = np.random.default_rng(seed)
    n = 70  # the greedy search is slow: a kernel call per trial
    rotvecs = np.cumsum(np.cumsum(rng.normal(size=(n, 3)) * 0.003, axis=0), axis=0) + rng.normal(size=(n, 3)) * 1e-3
    walk = np.cumsum(np.cumsum(rng.normal(size=(n, 3)) * 0.05, axis=0), axis=0)
    track = Track("noisy", np.arange(float(n)), from_rotvec(rotvecs), walk)
    bound = math.radians(0.5)
    reduced, _ = reduce_track(track, method="squad", max_angle=bound, max_distance=0.5)
    assert_subset_within_bound(track, reduced, bound, 0.5)
    batch = Batch.of([(np.asarray(track.times), track.rotations, track.translations, None)])
    assert len(reduced) <= squadsearch.greedy(batch, Bounds(bound, 0.5, 1e-4)).size


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 60), degrees=st.floats(0.001, 10.0))
def test_bound_holds_for_any_smooth_input(seed, n, degrees):
    rng = np.random.default_rng(seed)
    rotvecs = np.cumsum(rng.normal(size=(n, 3)) * 0.1, axis=0)
    track = Track("h", np.cumsum(rng.uniform(0.5, 2.0, size=n)), from_rotvec(rotvecs),
                  np.cumsum(rng.normal(size=(n, 3)) * 0.1, axis=0))
    reduced, _ = reduce_track(track, method="squad", max_angle=math.radians(degrees), max_distance=0.05)
    assert_subset_within_bound(track, reduced, math.radians(degrees), 0.05)


# --- the parts of the search --------------------------------------------------------------------


def test_candidates_include_every_key_of_a_baked_curve():
    rng = np.random.default_rng(5)
    for method in ("squad", "spline"):
        times, keys = sparse_keys(rng, 12, 8, 40)
        baked = Track("c", times, keys).sample(np.arange(times[-1] + 1), method=method)
        found = squadsearch.candidates(Batch.of([(np.asarray(baked.times), baked.rotations, None, None)]))
        assert set(times.astype(int)) <= set(np.flatnonzero(found).tolist())
        assert found.sum() <= 3 * len(times)


def test_segment_evaluation_matches_the_kernel_on_the_whole_track():
    rng = np.random.default_rng(2)
    n = 120
    track = Track("k", np.cumsum(rng.uniform(0.5, 1.5, n)), from_rotvec(np.cumsum(rng.normal(size=(n, 3))
                                                                                        * 0.05, axis=0)))
    batch = Batch.of([(np.asarray(track.times), track.rotations, None, None)])
    kept = np.unique(np.concatenate([[0, n - 1], rng.choice(n, 15, replace=False)]))
    mask = np.zeros(n, dtype=bool)
    mask[kept] = True
    state = squadsearch._Kept(batch, mask)
    positions = np.arange(kept.size - 1)
    bound = math.radians(0.3)
    verdicts = squadsearch._evaluate(batch, Bounds(bound, 1.0, 1.0), *state.segments(positions))
    whole = interpolate.sample_rotations(batch.times[kept], batch.rotations[kept], batch.times, "squad")
    errors = rotation_errors(whole, batch.rotations)
    segment = np.searchsorted(kept, np.arange(n), side="right") - 1
    for p in positions:
        inside = (segment == p) & ~mask
        expected = errors[inside].max() / bound if inside.any() else 0.0
        assert verdicts.score[p] == pytest.approx(expected, rel=1e-9, abs=1e-12)
        assert verdicts.holds[p] == (not inside.any() or errors[inside].max() <= bound)
        if inside.any():
            assert errors[verdicts.worst[p]] == errors[inside].max()


@pytest.mark.parametrize("case", ["huge translations", "tiny spacing", "huge times"])
def test_keys_at_the_edge_of_float64_raise_no_numpy_warning(case):
    import warnings

    rng = np.random.default_rng(0)
    n = 40
    times = {"tiny spacing": np.cumsum(np.full(n, 1e-300)), "huge times": np.arange(n) * 1e300}.get(case,
                                                                                                      np.arange(40.0))
    translations = rng.normal(size=(n, 3)) * (1e307 if case == "huge translations" else 1.0)
    track = Track("h", times, from_rotvec(np.cumsum(rng.normal(size=(n, 3)) * 0.1, axis=0)), translations)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        reduced, _ = reduce_track(track, method="squad")
    assert reduced.times[0] == times[0] and reduced.times[-1] == times[-1]
    assert set(reduced.times.tolist()) <= set(times.tolist())


@pytest.mark.parametrize("window", [40, 97])
def test_a_track_longer_than_a_window_is_searched_in_windows_and_holds_the_bound(monkeypatch, window):
    rng = np.random.default_rng(window)
    n = 600
    rotvecs = np.cumsum(np.cumsum(rng.normal(size=(n, 3)) * 0.002, axis=0), axis=0)
    track = Track("long", np.arange(float(n)), from_rotvec(rotvecs), np.cumsum(rng.normal(size=(n, 3)), axis=0))
    bound = math.radians(0.2)
    whole, _ = reduce_track(track, method="squad", max_angle=bound, max_distance=0.5)
    monkeypatch.setattr(squadsearch, "WINDOW", window)
    windowed, _ = reduce_track(track, method="squad", max_angle=bound, max_distance=0.5)
    assert_subset_within_bound(track, windowed, bound, 0.5)
    assert len(windowed) <= 1.1 * len(whole)  # the windows' ends cost a few keys at most
