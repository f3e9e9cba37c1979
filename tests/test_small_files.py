"""Small inputs of a batch: the JSON reader's one-pass checks of every track agree with Track's own, track by
track; the memory budget is looked up only for work that could exceed it."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from quatanim.errors import QuatanimError
from quatanim.io import jsonio
from quatanim.model import Track

from helpers import random_quats


def one_by_one(monkeypatch):
    """Make the reader build every track with Track(...), as it does for large documents."""
    monkeypatch.setattr(jsonio, "_AT_ONCE_KEYS", -1)


def document(rng, tracks=6, order="wxyz"):
    entries = []
    for k in range(tracks):
        n = int(rng.integers(1, 40))
        entry = {"name": f"j{k}", "times": np.cumsum(rng.uniform(0.1, 3.0, n)).tolist()}
        if k % 3 != 2:
            q = random_quats(rng, n) * rng.uniform(0.5, 2.0, (n, 1))  # unnormalized, as files may be
            entry["rotations"] = (q[:, [1, 2, 3, 0]] if order == "xyzw" else q).tolist()
        if k % 3 != 0:
            entry["translations"] = rng.normal(size=(n, 3)).tolist()
        if k == 1:
            entry["scales"] = rng.uniform(0.5, 2, (n, 3)).tolist()
            entry["metadata"] = {"note": "x"}
            entry["interpolation"] = "squad"
        entries.append(entry)
    return {"quaternion_order": order, "tracks": entries}


def same_tracks(a, b):
    assert [t.name for t in a.tracks] == [t.name for t in b.tracks]
    for s, t in zip(a.tracks, b.tracks, strict=True):
        for field in ("times", "rotations", "translations", "scales", "rotation_norms"):
            x, y = getattr(s, field), getattr(t, field)
            assert (x is None) == (y is None), field
            if x is not None:
                assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), field  # bit for bit
                assert not x.flags.writeable
        assert s.metadata == t.metadata and s.source == t.source


@pytest.mark.parametrize("order", ["wxyz", "xyzw"])
@pytest.mark.parametrize("seed", range(4))
def test_tracks_checked_at_once_equal_tracks_built_one_by_one(monkeypatch, seed, order):
    doc = document(np.random.default_rng(seed), order=order)
    data = json.dumps(doc).encode()
    results = []
    checked = jsonio._validated_at_once
    monkeypatch.setattr(jsonio, "_validated_at_once", lambda parsed: results.append(checked(parsed)) or results[-1])
    at_once = jsonio.loads(data)
    assert results and results[0] is not None  # the one-pass checks built these tracks
    one_by_one(monkeypatch)
    same_tracks(at_once, jsonio.loads(data))
    # And both equal Tracks built straight from the document's lists (the independent reference).
    for entry, track in zip(doc["tracks"], at_once.tracks, strict=True):
        rotations = entry.get("rotations")
        if rotations is not None and order == "xyzw":
            rotations = np.asarray(rotations)[:, [3, 0, 1, 2]]
        reference = Track(entry["name"], entry["times"], rotations, entry.get("translations"),
                          scales=entry.get("scales"))
        for field in ("times", "rotations", "translations", "scales", "rotation_norms"):
            expected = getattr(reference, field)
            if expected is not None:
                assert getattr(track, field).tobytes() == expected.tobytes()


def test_tracks_of_one_animation_do_not_share_writable_memory():
    animation = jsonio.loads(json.dumps(document(np.random.default_rng(9))).encode())
    for track in animation.tracks:
        with pytest.raises(ValueError, match="read-only"):
            track.times[0] = 0.0


GOOD = {"name": "ok", "times": [0, 1], "rotations": [[1, 0, 0, 0], [0, 1, 0, 0]]}


@pytest.mark.parametrize(("bad", "fragment"), [
    ({"name": "a", "times": [0, 2, 1], "rotations": [[1, 0, 0, 0]] * 3}, "strictly increasing"),
    ({"name": "a", "times": [0, 1], "rotations": [[1, 0, 0, 0], [0, 0, 0, 0]]}, "nonzero quaternion"),
    ({"name": "a", "times": [0, 1], "rotations": [[1, 0, 0, 0]]}, "one entry of `rotations` per key"),
    ({"name": "a", "times": [], "translations": []}, "at least one key"),
    ({"name": "a", "times": [0, 1], "translations": [[-1e308, 0, 0], [1e308, 0, 0]]}, "overflows"),
    ({"name": "a", "times": [-1e308, 1e308], "translations": [[0, 0, 0], [1, 0, 0]]}, "finite range"),
    ({"name": "a", "times": [0, 1]}, "got none of them"),
])
@pytest.mark.parametrize("position", [0, 1])
def test_a_faulty_track_is_named_exactly_as_one_by_one(monkeypatch, bad, fragment, position):
    tracks = [GOOD, bad] if position else [bad, GOOD]
    data = json.dumps({"tracks": tracks}).encode()
    with pytest.raises(QuatanimError) as at_once:
        jsonio.loads(data, "f.json")
    one_by_one(monkeypatch)
    with pytest.raises(QuatanimError) as reference:
        jsonio.loads(data, "f.json")
    assert str(at_once.value) == str(reference.value)
    assert fragment in str(at_once.value) and "f.json" in str(at_once.value)


@pytest.mark.parametrize("later", [
    {"name": "b", "times": [0], "rotations": [[1, 0, 0, 0]], "colour": 1},  # an unknown key
    {"name": "a", "times": [0], "rotations": [[1, 0, 0, 0]]},  # a duplicate name
    "not a track",
])
def test_an_earlier_tracks_fault_comes_before_a_later_structural_one(later):
    bad = {"name": "a", "times": [1, 0], "rotations": [[1, 0, 0, 0]] * 2}
    data = json.dumps({"tracks": [GOOD, bad, later]}).encode()
    with pytest.raises(QuatanimError, match="strictly increasing") as info:
        jsonio.loads(data, "f.json")
    assert info.value.location.track == "a"


@given(st.text(alphabet="tuefals0123[], \"", max_size=60), st.sampled_from([b"true", b"false"]))
def test_word_search_by_its_rare_letter_agrees_with_a_plain_search(text, word):
    data = text.encode()
    rare = 2 if word == b"true" else 0
    assert jsonio._spells(data, word, rare) == (word in data)
    assert jsonio._spells(data, word, rare, tries=1) == (word in data)


def test_booleans_in_small_key_arrays_are_refused():
    for row in ([True, 0, 0, 0], [0, False, 0, 0]):
        data = json.dumps({"tracks": [{"name": "u", "times": [0, 1], "rotations": [[1, 0, 0, 0], row]}]})
        with pytest.raises(QuatanimError, match=r"expected a number, got (true|false)"):
            jsonio.loads(data.encode())


def test_the_memory_budget_is_looked_up_only_above_small_work(tmp_path, monkeypatch):
    from quatanim import budget, pipeline

    looked_up = []
    check = budget.check

    def spy(*args, **kwargs):
        looked_up.append(True)
        return check(*args, **kwargs)

    monkeypatch.setattr(budget, "check", spy)
    monkeypatch.setattr(budget, "available_memory", lambda: 1 << 20)  # 1 MiB: more than the small work needs
    source = tmp_path / "a.json"
    source.write_text(json.dumps({"tracks": [{"name": "a", "times": [0, 10], "translations": [[0, 0, 0], [1, 0, 0]]}]}))
    pipeline.resample_file(str(source), str(tmp_path / "small.json"), pipeline.Settings())
    assert looked_up == [] and (tmp_path / "small.json").exists()
    step = 10 / pipeline.SMALL_WORK  # one sample more than SMALL_WORK
    with pytest.raises(QuatanimError, match=r"would need about .* of memory") as info:
        pipeline.resample_file(str(source), str(tmp_path / "big.json"), pipeline.Settings(step=step))
    assert looked_up and str(source) in str(info.value) and not (tmp_path / "big.json").exists()


@pytest.mark.parametrize("order", ["wxyz", "xyzw"])
def test_small_fields_and_the_shared_grid_are_written_as_the_block_stream_writes_them(order):
    from quatanim.resampled import ResampledAnimation

    animation = jsonio.loads(json.dumps(document(np.random.default_rng(3), order=order)).encode())
    grid = animation.grid(step=0.25)
    whole = animation.resample(times=grid)
    assert len({id(t.times) for t in whole.tracks}) == 1  # one grid shared: written once, from its text
    streamed = ResampledAnimation(animation, whole.tracks[0].times, block=7, block_per_key=0)
    # Each track with its own copy of the times: nothing to reuse.
    apart = whole.replace_tracks(t._trusted(t.times.copy(), t.rotations, t.translations, t.scales)
                                 for t in whole.tracks)
    assert jsonio.dumps(whole) == jsonio.dumps(streamed) == jsonio.dumps(apart)


def test_a_non_finite_field_is_refused_even_beside_an_equal_one_written_already():
    times = np.arange(4.0)
    good = Track._from_validated("good", times.copy(), translations=np.zeros((4, 3)))
    bad_times = times.copy()
    bad_times[2] = np.nan
    bad = Track._from_validated("bad", bad_times, translations=np.zeros((4, 3)))
    with pytest.raises(QuatanimError, match="non-finite value at sample 2") as info:
        jsonio.dumps(jsonio.Animation([good, bad]))
    assert (info.value.location.track, info.value.location.field) == ("bad", "times")
