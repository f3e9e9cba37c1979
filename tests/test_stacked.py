"""Tracks sampled as one stack (quatanim.stacked) give exactly the samples, and the errors, of track by track."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quatanim import model, quat, stacked
from quatanim.errors import InvalidDataError
from quatanim.model import Animation, Track

CHANNELS = ("times", "rotations", "translations", "scales")


def counted(monkeypatch):
    """Counts the stacks that were sampled (not declined), so that a test knows the stack ran."""
    calls = {"sampled": 0, "declined": 0}
    original = stacked.sample_stacked

    def counting(*args, **kwargs):
        result = original(*args, **kwargs)
        calls["declined" if result is None else "sampled"] += 1
        return result

    monkeypatch.setattr(stacked, "sample_stacked", counting)
    return calls


@pytest.fixture
def stack_calls(monkeypatch):
    return counted(monkeypatch)


def bits(values):
    return None if values is None else (values.shape, values.tobytes())


def assert_same_tracks(got, want):
    assert [t.name for t in got] == [t.name for t in want]
    for a, b in zip(got, want, strict=True):
        for field in CHANNELS:
            assert bits(getattr(a, field)) == bits(getattr(b, field)), (a.name, field)


def one_by_one(animation, times, method, extrapolate="hold", translation="linear"):
    """The independent path: Track.sample on each track, which never stacks."""
    return [t.sample(times, t.method_or_own(method), extrapolate, translation) for t in animation.tracks]


@st.composite
def track_specs(draw, index):
    keys = draw(st.sampled_from([1, 2, 3, 4, 7, 30]))
    spans = draw(st.lists(st.floats(1e-3, 50.0), min_size=keys, max_size=keys))
    start = draw(st.floats(-100.0, 100.0))
    times = start + np.cumsum(spans)
    if draw(st.booleans()):
        times = np.unique(np.round(times))  # whole time codes, as most files
    n = times.shape[0]
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    channels = draw(st.sampled_from(["r", "t", "s", "rt", "rs", "ts", "rts"]))
    rotations = translations = scales = None
    if "r" in channels:
        rotations = rng.normal(size=(n, 4)) * rng.choice([-1.0, 1.0], size=(n, 1))
        if n > 1 and draw(st.booleans()):
            rotations[1] = -rotations[0] * 3.0  # a hold, of the other sign and another norm
        if draw(st.booleans()):
            rotations[:, draw(st.integers(0, 3))] = -0.0  # signed zeros must come out as track by track
    if "t" in channels:
        translations = rng.normal(size=(n, 3)) * 10.0 ** draw(st.integers(-3, 3))
        if draw(st.booleans()):
            translations[-1] = -0.0  # signed zeros must come out as track by track
    if "s" in channels:
        scales = rng.uniform(0.5, 2.0, size=(n, 3))
    own = draw(st.sampled_from([None, "slerp", "nlerp", "step", "squad"]))
    return Track(f"track{index}", times, rotations, translations,
                 source={} if own is None else {"interpolation": own}, scales=scales)


@st.composite
def animations(draw):
    count = draw(st.integers(2, 6))
    tracks = [draw(track_specs(index)) for index in range(count)]
    animation = Animation(tracks)
    low = min(t.times[0] for t in tracks)
    high = max(t.times[-1] for t in tracks)
    kind = draw(st.sampled_from(["inside", "beyond", "keys", "one"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if kind == "one":
        times = np.array([draw(st.floats(low - 5.0, high + 5.0))])
    else:
        margin = 0.0 if kind == "inside" else 10.0
        times = rng.uniform(low - margin, high + margin, size=int(rng.integers(1, 200)))
        if kind == "keys":  # samples exactly on every key, where segments meet
            times = np.concatenate([times, *[t.times for t in tracks]])
        times = np.unique(times)
    return animation, times


@settings(max_examples=250, deadline=None)
@given(animations(), st.sampled_from([None, "slerp", "nlerp", "step"]), st.sampled_from(["linear", "cubic"]))
def test_stack_equals_track_by_track(case, method, translation):
    animation, times = case
    with pytest.MonkeyPatch.context() as patch:
        calls = counted(patch)
        got = animation.resample(times=times, method=method, translation=translation)
    assert_same_tracks(got.tracks, one_by_one(animation, times, method, translation=translation))
    stackable = [t for t in animation.tracks if model._stackable(t, t.method_or_own(method), translation)]
    assert calls == ({"sampled": 1, "declined": 0} if len(stackable) > 1 else {"sampled": 0, "declined": 0})


@settings(max_examples=100, deadline=None)
@given(animations(), st.sampled_from([None, "slerp", "nlerp"]))
def test_stack_under_extrapolate_error_equals_track_by_track(case, method):
    animation, times = case
    try:
        want = one_by_one(animation, times, method, "error")
    except InvalidDataError as exc:
        with pytest.raises(InvalidDataError) as caught:
            animation.resample(times=times, method=method, extrapolate="error")
        assert (str(caught.value), caught.value.location) == (str(exc), exc.location)
        return
    assert_same_tracks(animation.resample(times=times, method=method, extrapolate="error").tracks, want)


def small_animation(rng, tracks=10, keys=100, methods=("slerp",)):
    made = []
    for index in range(tracks):
        q = rng.normal(size=(keys, 4))
        made.append(Track(f"joint{index}", np.arange(keys, dtype=float), q, rng.normal(size=(keys, 3)),
                          source={"interpolation": methods[index % len(methods)]}))
    return Animation(made)


def test_a_batch_file_is_sampled_as_one_stack(stack_calls):
    animation = small_animation(np.random.default_rng(0))
    times = np.linspace(-3.0, 102.0, 400)
    assert_same_tracks(animation.resample(times=times).tracks, one_by_one(animation, times, None))
    assert stack_calls == {"sampled": 1, "declined": 0}


def test_mixed_methods_share_one_stack_and_curved_ones_go_track_by_track(stack_calls):
    animation = small_animation(np.random.default_rng(1), tracks=8, keys=12,
                                methods=("slerp", "nlerp", "step", "squad"))
    times = np.linspace(0.0, 11.0, 97)
    assert_same_tracks(animation.resample(times=times).tracks, one_by_one(animation, times, None))
    assert stack_calls["sampled"] == 1


def test_keys_too_close_are_refused_as_track_by_track(stack_calls):
    tracks = [Track("a", [0.0, 1.0], [[1, 0, 0, 0], [0, 1, 0, 0]]),
              Track("b", [0.0, 5e-324], [[1, 0, 0, 0], [0, 1, 0, 0]])]
    with pytest.raises(InvalidDataError) as stacked_error:
        Animation(tracks).resample(times=[0.0, 0.5])
    with pytest.raises(InvalidDataError) as alone:
        tracks[1].sample([0.0, 0.5])
    assert (str(stacked_error.value), stacked_error.value.location) == (str(alone.value), alone.value.location)
    assert "too close to interpolate" in str(alone.value)
    assert stack_calls == {"sampled": 0, "declined": 1}


def test_overflowing_slopes_are_refused_as_track_by_track(stack_calls):
    big = np.finfo(np.float64).max
    tracks = [Track("calm", [0.0, 1.0], translations=[[0, 0, 0], [1, 1, 1]]),
              Track("wild", [0.0, 1e-300], translations=[[-big / 2, 0, 0], [big / 2, 0, 0]])]
    with pytest.raises(InvalidDataError) as caught:
        Animation(tracks).resample(times=[0.0, 5e-301, 1.0])
    assert caught.value.location.track == "wild"
    assert "non-finite" in str(caught.value)
    assert stack_calls == {"sampled": 0, "declined": 1}


def test_large_grids_and_cycles_are_not_stacked(stack_calls):
    animation = small_animation(np.random.default_rng(2), tracks=3, keys=5)
    animation.resample(times=np.linspace(0.0, 4.0, stacked.MAX_SAMPLES))  # 3 x that: over the stack's bound
    animation.resample(times=[0.0, 9.0], extrapolate="cycle")
    animation.resample(times=[0.0, 2.0], method="squad")
    assert stack_calls == {"sampled": 0, "declined": 2}  # squad tracks are never offered to the stack


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(1, 6), min_size=1, max_size=6), st.integers(0, 2**32 - 1))
def test_continuous_runs_is_make_continuous_on_each_run(lengths, seed):
    rng = np.random.default_rng(seed)
    lengths = np.array(lengths, dtype=np.intp)
    q = rng.normal(size=(int(lengths.sum()), 4))
    starts = np.cumsum(lengths) - lengths
    want = np.concatenate([quat.make_continuous(q[s:s + n]) for s, n in zip(starts, lengths, strict=True)])
    got = stacked._continuous_runs(q.copy(), starts, lengths)
    assert got.tobytes() == want.tobytes()
