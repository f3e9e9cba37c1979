"""The JSON format: schema, round trips, orders, determinism."""

import json

import jsonschema
import numpy as np
import pytest

import quatanim
from quatanim.io import jsonio

from helpers import SAMPLES


@pytest.fixture(scope="module")
def validator():
    return jsonschema.Draft202012Validator(json.loads(jsonio.schema()))


@pytest.mark.parametrize("sample", sorted(SAMPLES.glob("*.json")), ids=lambda p: p.name)
def test_samples_and_their_resampled_outputs_follow_the_schema(sample, validator, tmp_path):
    validator.validate(json.loads(sample.read_text()))
    for method in ("slerp", "squad"):
        out = quatanim.load(sample).resample(fps=30, method=method)
        doc = json.loads(jsonio.dumps(out))
        validator.validate(doc)
        assert doc["format"] == "quatanim" and doc["version"] == 1


def test_schema_rejects_what_the_reader_rejects(validator):
    bad = {"tracks": [{"name": "a", "times": [0], "rotation": [[1, 0, 0, 0]]}]}
    assert not validator.is_valid(bad)
    with pytest.raises(quatanim.InvalidDataError, match="unknown key 'rotation'"):
        jsonio.loads(json.dumps(bad).encode())


def test_floats_round_trip_exactly(rng):
    times = np.cumsum(rng.uniform(0.001, 1, 100))
    q = rng.normal(size=(100, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    anim = quatanim.Animation([quatanim.Track("a", times, q, rng.normal(size=(100, 3)) * 1e7)], 23.976)
    back = jsonio.loads(jsonio.dumps(anim))
    np.testing.assert_array_equal(back["a"].times, times)
    np.testing.assert_array_equal(back["a"].translations, anim["a"].translations)
    # Stored rotations are already unit; renormalizing them on reading may move the last bit only.
    np.testing.assert_allclose(back["a"].rotations, anim["a"].rotations, rtol=0, atol=2.3e-16)
    assert back.time_codes_per_second == 23.976


def test_xyzw_order_is_read_and_written_back():
    doc = {"quaternion_order": "xyzw", "tracks": [{"name": "a", "times": [0, 1], "rotations": [[0, 0, 0, 1], [1, 0, 0, 0]]}]}
    anim = jsonio.loads(json.dumps(doc).encode())
    np.testing.assert_array_equal(anim["a"].rotations, [[1, 0, 0, 0], [0, 1, 0, 0]])
    out = json.loads(jsonio.dumps(anim))
    assert out["quaternion_order"] == "xyzw"
    assert out["tracks"][0]["rotations"] == [[0, 0, 0, 1], [1, 0, 0, 0]]


def test_defaults_and_metadata_round_trip():
    doc = {"metadata": {"shot": "sq010", "n": [1, 2]}, "tracks": [
        {"name": "a", "times": [0], "translations": [[1, 2, 3]], "metadata": {"rig": "x"}}]}
    anim = jsonio.loads(json.dumps(doc).encode())
    assert anim.time_codes_per_second == 24
    out = json.loads(jsonio.dumps(anim))
    assert out["metadata"] == doc["metadata"] and out["tracks"][0]["metadata"] == {"rig": "x"}
    assert out["time_codes_per_second"] == 24 and out["quaternion_order"] == "wxyz"


def test_output_is_deterministic():
    anim = quatanim.load(SAMPLES / "top.json").resample(fps=60, method="squad")
    assert jsonio.dumps(anim) == jsonio.dumps(quatanim.load(SAMPLES / "top.json").resample(fps=60, method="squad"))


def test_byte_order_mark_is_accepted():
    anim = jsonio.loads(b'\xef\xbb\xbf{"tracks": [{"name": "a", "times": [0], "translations": [[0,0,0]]}]}')
    assert len(anim) == 1


def test_integers_and_floats_mix():
    anim = jsonio.loads(b'{"tracks": [{"name": "a", "times": [0, 1.5, 3], "rotations": [[1,0,0,0],[1,0,0,0.0],[0,1,0,0]]}]}')
    assert anim["a"].times.dtype == np.float64


def test_schema_words_inside_strings_and_metadata_are_not_duplicates():
    doc = {"metadata": {"note": '"times": are fine inside strings', "times": 3, "tracks": {"name": 1}},
           "tracks": [{"name": "times", "times": [0], "translations": [[0, 0, 0]], "metadata": {"rotations": []}}]}
    anim = jsonio.loads(json.dumps(doc).encode())
    assert anim["times"].metadata == {"rotations": []}
