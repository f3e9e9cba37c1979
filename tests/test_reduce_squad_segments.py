"""quatanim.squadsegments: SQUAD segments tested by parts, against numpy-quaternion and the kernel on their own keys."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quatanim import interpolate, squadsegments
from quatanim.keysearch import Batch, Bounds, rotation_errors
from quatanim.model import Animation, Track
from quatanim.reduction import reduce

from helpers import rotation_angle_between

npq = pytest.importorskip("quaternion", reason="numpy-quaternion is the independent SQUAD reference")


def from_rotvec(rotvecs):
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(rotvecs).as_quat()[:, [3, 0, 1, 2]]


def wandering(rng, n, holds=()):
    """A track of `n` keys at uneven times that turns, moves and scales; keys `holds` repeat their predecessor."""
    times = np.cumsum(rng.uniform(0.5, 2.0, n))
    rotvecs = np.cumsum(rng.normal(size=(n, 3)) * 0.08, axis=0)
    translations = np.cumsum(rng.normal(size=(n, 3)) * 0.05, axis=0)
    scales = 1 + np.cumsum(rng.normal(size=(n, 3)) * 0.01, axis=0)
    for key in holds:
        rotvecs[key], translations[key], scales[key] = rotvecs[key - 1], translations[key - 1], scales[key - 1]
    q = from_rotvec(rotvecs)
    q *= rng.choice([-1.0, 1.0], size=(n, 1))  # any signs: the batch makes them continuous
    return Batch.of([(times, q, translations, scales)])


def runs(n, span):
    """Every run a, b, c, d of keys 0..n-1 with b..c at most `span` apart and a, d at most `span` beyond (-1: none)."""
    out = []
    for b in range(n - 1):
        for c in range(b + 1, min(b + span, n - 1) + 1):
            befores = [-1] if b == 0 else range(max(b - span, 0), b)
            afters = [-1] if c == n - 1 else range(c + 1, min(c + span, n - 1) + 1)
            out += [(a, b, c, d) for a in befores for d in afters]
    return tuple(np.array(column, dtype=np.intp) for column in zip(*out, strict=True))


def reference_ratios(batch, bounds, a, b, c, d):
    """Per run: the worst error over its bound at the keys [b, c] skips, by numpy-quaternion's SQUAD through a..d."""
    t, q = batch.times, batch.rotations
    out = np.zeros(b.size)
    for m in range(b.size):
        inside = np.arange(b[m] + 1, c[m])
        if inside.size == 0:
            continue
        keys = [a[m], b[m], c[m], d[m]]
        got = npq.as_float_array(npq.squad(npq.as_quat_array(q[keys]), t[keys], t[inside]))
        worst = rotation_angle_between(got, q[inside]).max() / bounds.angle
        for values, bound, per_axis in ((batch.translations, bounds.distance, False), (batch.scales, bounds.scale,
                                                                                       True)):
            lerp = np.stack([np.interp(t[inside], t[[b[m], c[m]]], values[[b[m], c[m]], axis]) for axis in range(3)],
                            axis=1)
            error = np.abs(lerp - values[inside]).max(axis=1) if per_axis else np.linalg.norm(lerp - values[inside],
                                                                                               axis=1)
            worst = max(worst, error.max() / bound)
        out[m] = worst
    return out


@pytest.mark.parametrize("seed", range(3))
def test_every_run_is_judged_as_numpy_quaternion_evaluates_it(seed):
    rng = np.random.default_rng(seed)
    batch = wandering(rng, 16)
    bounds = Bounds(math.radians(6.0), 0.08, 0.02)
    a, b, c, d = runs(16, 4)
    inner = (a >= 0) & (d >= 0)  # numpy-quaternion's own end rule differs from the secant one at a track's ends
    a, b, c, d = a[inner], b[inner], c[inner], d[inner]
    expected = reference_ratios(batch, bounds, a, b, c, d)
    verdicts = squadsegments.verdicts(batch, bounds, squadsegments.factor(batch, a, b, c, d))
    # numpy-quaternion and quatanim agree to about 1e-9 rad.
    np.testing.assert_allclose(verdicts.score, expected, rtol=0, atol=1e-8 / bounds.angle)
    clear = np.abs(expected - 1) > 1e-6
    assert 0.2 < expected[b + 1 < c].__le__(1).mean() < 0.8  # both verdicts occur
    np.testing.assert_array_equal(verdicts.holds[clear], expected[clear] <= 1)


def kernel_ratios(batch, bounds, a, b, c, d):
    """Per interior run: the worst rotation error over its bound, by quatanim's kernel on the keys a, b, c, d alone."""
    t, q = batch.times, batch.rotations
    out = np.zeros(b.size)
    for m in range(b.size):
        inside = np.arange(b[m] + 1, c[m])
        if inside.size:
            keys = [a[m], b[m], c[m], d[m]]
            got = interpolate.sample_rotations(t[keys], q[keys], t[inside], "squad")
            out[m] = rotation_errors(got, q[inside]).max() / bounds.angle
    return out


def test_the_factored_parts_are_the_kernel_on_the_runs_own_keys_holds_included():
    rng = np.random.default_rng(7)
    batch = wandering(rng, 18, holds=(4, 5, 11))
    bounds = Bounds(math.radians(0.6), 10.0, 10.0)  # the rotations decide
    a, b, c, d = runs(18, 4)
    inner = (a >= 0) & (d >= 0)
    a, b, c, d = a[inner], b[inner], c[inner], d[inner]
    verdicts = squadsegments.verdicts(batch, bounds, squadsegments.factor(batch, a, b, c, d))
    np.testing.assert_allclose(verdicts.score, kernel_ratios(batch, bounds, a, b, c, d), rtol=1e-12, atol=0)


@pytest.mark.parametrize(("seed", "degrees"), [(1, 0.3), (2, 1.0), (3, 3.0)])
def test_holds_stops_early_but_agrees_with_the_full_test_of_every_run(seed, degrees):
    rng = np.random.default_rng(seed)
    batch = wandering(rng, 30, holds=(7, 8, 20))
    bounds = Bounds(math.radians(degrees), 0.05, 0.01)
    a, b, c, d = runs(30, 5)
    segments = squadsegments.factor(batch, a, b, c, d)
    full = squadsegments.verdicts(batch, bounds, segments)
    assert 0 < full.holds[b + 1 < c].mean() < 1
    np.testing.assert_array_equal(squadsegments.holds(batch, bounds, segments), full.holds)
    # Rotations alone (the linear channels settle no run first).
    alone = Batch(batch.times, batch.rotations, None, None, batch.last, batch.firsts)
    segments = squadsegments.factor(alone, a, b, c, d)
    np.testing.assert_array_equal(squadsegments.holds(alone, bounds, segments),
                                  squadsegments.verdicts(alone, bounds, segments).holds)


def test_runs_without_rotations_are_judged_by_their_linear_channels():
    rng = np.random.default_rng(4)
    batch = wandering(rng, 20)
    linear = Batch(batch.times, None, batch.translations, batch.scales, batch.last, batch.firsts)
    bounds = Bounds(1.0, 0.03, 0.004)
    a, b, c, d = runs(20, 4)
    segments = squadsegments.factor(linear, a, b, c, d)
    full = squadsegments.verdicts(linear, bounds, segments)
    t = linear.times
    for m in range(b.size):
        inside = np.arange(b[m] + 1, c[m])
        ok = True
        for values, bound, per_axis in ((linear.translations, 0.03, False), (linear.scales, 0.004, True)):
            lerp = np.stack([np.interp(t[inside], t[[b[m], c[m]]], values[[b[m], c[m]], axis]) for axis in range(3)],
                            axis=1)
            diff = lerp - values[inside]
            error = np.abs(diff).max(axis=1) if per_axis else np.linalg.norm(diff, axis=1)
            ok &= bool((error <= bound + 1e-12).all())
        assert full.holds[m] == ok
    np.testing.assert_array_equal(squadsegments.holds(linear, bounds, segments), full.holds)


def test_tracks_reduced_together_keep_the_keys_each_keeps_alone():
    rng = np.random.default_rng(12)
    tracks = []
    for number, n in enumerate((90, 41, 130, 7)):
        rotvecs = np.cumsum(np.cumsum(rng.normal(size=(n, 3)) * 0.004, axis=0), axis=0) + rng.normal(size=(n, 3)) * 3e-5
        tracks.append(Track(f"j{number}", np.arange(float(n)), from_rotvec(rotvecs),
                            np.cumsum(np.cumsum(rng.normal(size=(n, 3)) * 0.001, axis=0), axis=0)))
    together = reduce(Animation(tracks, 30.0), method="squad", max_angle=math.radians(0.2), max_distance=0.01)
    for track, reduced in zip(tracks, together.tracks, strict=True):
        alone = reduce(Animation([track], 30.0), method="squad", max_angle=math.radians(0.2), max_distance=0.01)
        np.testing.assert_array_equal(reduced.times, alone.tracks[0].times)
        assert len(track) < 10 or 2 < len(reduced) < 0.8 * len(track)  # keys were dropped: the search ran
