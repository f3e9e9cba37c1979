"""The JSON format: schema, round trips, orders, determinism."""

import json

import jsonschema
import orjson
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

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
    doc = {"quaternion_order": "xyzw",
           "tracks": [{"name": "a", "times": [0, 1], "rotations": [[0, 0, 0, 1], [1, 0, 0, 0]]}]}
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
    anim = jsonio.loads(
        b'{"tracks": [{"name": "a", "times": [0, 1.5, 3], "rotations": [[1,0,0,0],[1,0,0,0.0],[0,1,0,0]]}]}')
    assert anim["a"].times.dtype == np.float64


def test_schema_words_inside_strings_and_metadata_are_not_duplicates():
    doc = {"metadata": {"note": '"times": are fine inside strings', "times": 3, "tracks": {"name": 1}},
           "tracks": [{"name": "times", "times": [0], "translations": [[0, 0, 0]], "metadata": {"rotations": []}}]}
    anim = jsonio.loads(json.dumps(doc).encode())
    assert anim["times"].metadata == {"rotations": []}


# --- large arrays parsed from the bytes (quatanim.io.jsonarrays) -------------------------------

BIG = 20_000  # keys: every key array is well above jsonarrays.MIN_BYTES


def big_doc(rng, n=BIG, **track_fields):
    times = np.cumsum(rng.uniform(0.001, 1, n))
    q = rng.normal(size=(n, 4))
    track = {"name": "big", "times": times.tolist(), "rotations": q.tolist(),
             "translations": (rng.normal(size=(n, 3)) * 1e7).tolist(), **track_fields}
    return {"metadata": {"shot": "sq010"}, "tracks": [track]}


def reference_arrays(doc):
    """The document's arrays as Python's own float parsing gives them (an independent, correctly rounded parser)."""
    track = doc["tracks"][0]
    fields = ("times", "rotations", "translations")
    return {k: np.array(json.loads(json.dumps(track[k])), dtype=np.float64) for k in fields}


@pytest.mark.parametrize("indent", [None, 2], ids=["compact", "pretty"])
def test_large_arrays_are_parsed_exactly(rng, indent):
    doc = big_doc(rng)
    data = json.dumps(doc, indent=indent).encode()
    split = jsonio.jsonarrays.split(data)
    assert split is not None and [c.field for c in split[1]] == ["times", "rotations", "translations"]
    ref = reference_arrays(doc)
    for cut in split[1]:
        np.testing.assert_array_equal(cut.values, ref[cut.field])  # bit for bit
    anim = jsonio.loads(data)
    np.testing.assert_array_equal(anim["big"].times, ref["times"])
    np.testing.assert_array_equal(anim["big"].translations, ref["translations"])
    assert anim.metadata == {"shot": "sq010"}


def test_large_arrays_with_integers_euler_and_xyzw(rng):
    n = BIG
    times = list(range(n))  # integers only
    angles = rng.uniform(-3, 3, size=(n, 3))
    doc = {"quaternion_order": "xyzw", "tracks": [
        {"name": "e", "times": times, "euler": {"order": "XYZ", "angles": angles.tolist()}},
        {"name": "q", "times": times, "rotations": [[0, 0, 0, 1]] * n, "scales": [[1, 2, 3]] * n}]}
    anim = jsonio.loads(json.dumps(doc).encode())
    from scipy.spatial.transform import Rotation

    expected = Rotation.from_euler("XYZ", angles).as_quat()[:, [3, 0, 1, 2]]
    dots = np.abs(np.sum(anim["e"].rotations * expected, axis=1))
    np.testing.assert_allclose(dots, 1, atol=1e-12)
    np.testing.assert_array_equal(anim["q"].rotations, np.tile([1.0, 0, 0, 0], (n, 1)))
    np.testing.assert_array_equal(anim["q"].scales, np.tile([1.0, 2, 3], (n, 1)))
    np.testing.assert_array_equal(anim["q"].times, np.arange(n, dtype=float))


def _big_with(rng, field, key, value_text):
    """A large document whose `field` has `value_text` spliced in as entry `key`."""
    doc = big_doc(rng)
    marker = 1234567.25
    rows = doc["tracks"][0][field]
    rows[key] = marker if field == "times" else [marker] * len(rows[key])
    text = json.dumps(doc)
    old = json.dumps(rows[key])
    assert text.count(old) == 1
    return text.replace(old, value_text).encode()


@pytest.mark.parametrize("field, key, text, fragment", [
    ("times", 15_000, "true", "key 15000, `times`: expected a number, got true"),
    ("rotations", 12_345, "[1, 0, false, 0]", "key 12345, `rotations`: expected a number, got false"),
    ("rotations", 19_000, "[1, 0, 0]", "key 19000, `rotations`: expected an array of 4 numbers, got 3 entries"),
    ("translations", 7, "[0, 0, 0, 0]", "key 7, `translations`: expected an array of 3 numbers, got 4 entries"),
    ("translations", 9_999, '[0, "0", 0]', "key 9999, `translations`: expected a number, got a string"),
    ("translations", 100, "[0, {}, 0]", "key 100, `translations`: expected a number, got an object"),
    ("translations", 101, "[0, null, 0]", "key 101, `translations`: expected a number, got null"),
    ("times", 30, "NaN", "invalid JSON"),
    ("times", 31, "Infinity", "invalid JSON"),
    ("times", 32, "1e400", "invalid JSON: number is infinity"),
    ("times", 33, "01", "invalid JSON"),
    ("times", 34, "1.", "invalid JSON"),
    ("times", 35, ".5", "invalid JSON"),
    ("times", 36, "+1", "invalid JSON"),
    ("times", 37, "1 2", "invalid JSON"),
    ("rotations", 38, "[1, 0, 0, 0]]", "invalid JSON"),
    ("rotations", 39, "[1, 0, 0, 0] 5", "invalid JSON"),
    ("rotations", 40, "[1, 0,, 0, 0]", "invalid JSON"),
])
def test_large_arrays_are_refused_like_small_ones(rng, field, key, text, fragment):
    data = _big_with(rng, field, key, text)
    with pytest.raises(quatanim.QuatanimError) as info:
        jsonio.loads(data, "big.json")
    message = str(info.value)
    assert fragment in message, message
    if "invalid JSON" in fragment:  # the position of the offending text, as orjson reports it
        with pytest.raises(orjson.JSONDecodeError) as reference:
            orjson.loads(data)
        assert message.startswith(f"big.json:{reference.value.lineno}:{reference.value.colno}: "), message


def test_a_large_array_outside_a_track_field_stays_a_list(rng):
    doc = big_doc(rng)
    doc["metadata"] = {"times": doc["tracks"][0]["times"], 'a"times': doc["tracks"][0]["times"]}
    anim = jsonio.loads(json.dumps(doc).encode())
    assert anim.metadata["times"] == doc["tracks"][0]["times"]
    assert isinstance(anim.metadata['a"times'], list)


def test_marker_lookalikes_in_the_document_are_user_data(rng):
    doc = big_doc(rng)
    doc["metadata"] = {"note": "\0quatanim:0"}
    data = json.dumps(doc).encode()
    assert jsonio.jsonarrays.split(data) is None  # a NUL in a string disables the cut
    assert jsonio.loads(data).metadata == {"note": "\0quatanim:0"}


# --- repeated keys anywhere in the document ---------------------------------------------------

def _position(data: bytes, needle: bytes, occurrence: int = 2) -> str:
    """line:column of the `occurrence`-th `needle`, counted independently of the reader."""
    index = -1
    for _ in range(occurrence):
        index = data.index(needle, index + 1)
    before = data[:index].decode()
    return f"{before.count(chr(10)) + 1}:{len(before) - (before.rfind(chr(10)) + 1) + 1}"


@pytest.mark.parametrize("data, needle", [
    (b'{"metadata": {"shot": "A", "shot": "B"}, "tracks": []}', b'"shot"'),
    (b'{"tracks": [], "metadata": {"deep": [1, {"x": {"k": 1,\n  "k": 2}}]}}', b'"k"'),
    (b'{"tracks": [{"name": "a", "times": [0], "translations": [[0,0,0]],\n '
     b'"metadata": {"\\u00e9": 1, "\xc3\xa9": 2}}]}',
     b'"\xc3\xa9"'),
], ids=["metadata", "nested-in-a-list", "escaped-spelling"])
def test_a_repeated_key_anywhere_is_refused_with_its_position(data, needle):
    with pytest.raises(quatanim.InvalidDataError, match="appears twice in one object") as info:
        jsonio.loads(data, "in.json")
    occurrence = 1 if needle == b'"\xc3\xa9"' else 2
    assert str(info.value).startswith(f"in.json:{_position(data, needle, occurrence)}: "), str(info.value)


def test_a_repeated_key_after_large_arrays_is_located_in_the_file(rng):
    doc = big_doc(rng)
    text = json.dumps(doc).replace('"name": "big"', '"name": "big", "metadata": {"a": 1, "a": 2}', 1)
    data = text.encode()
    assert jsonio.jsonarrays.split(data) is not None
    with pytest.raises(quatanim.InvalidDataError) as info:
        jsonio.loads(data, "in.json")
    where = _position(data, b'"a"')
    assert str(info.value).startswith(f"in.json:{where}: "), str(info.value)


def test_colons_inside_strings_are_not_repeated_keys():
    doc = {"metadata": {"url": "http://x:80/a", "tc": "01:00:00:00", "k:": {"a:b": ":"}},
           "tracks": [{"name": "a:b", "times": [0], "translations": [[0, 0, 0]]}]}
    assert jsonio.loads(json.dumps(doc).encode()).metadata == doc["metadata"]


_MUTATIONS = ["true", "false", "null", '"x"', "{}", "[]", "[", "]", ",", " ", "\n", "NaN", "-Infinity", "1e400", "-",
              "01",
              "1.", ".5", "+1", "1e", "0x10", "]]", "] ]", ":", "1 2", "18446744073709551616", "9223372036854775808",
              "-0", "1E+2", "2.5e-3", '"times": [1]', "\\u0000", "\t"]


def _outcome(data: bytes):
    try:
        anim = jsonio.loads(data, "f.json")
    except quatanim.QuatanimError as exc:
        return ("error", type(exc).__name__, str(exc))
    return ("ok", anim.metadata, anim.source,
            [(t.name, t.times.tobytes(), *(None if getattr(t, c) is None else getattr(t, c).tobytes()
                                          for c in ("rotations", "translations", "scales"))) for t in anim])


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_cut_arrays_agree_with_the_whole_parse_on_mutated_documents(monkeypatch, data):
    """The byte-level parse and orjson's whole-document parse give the same result or the same error."""
    monkeypatch.setattr(jsonio.jsonarrays, "MIN_BYTES", 16)  # every key array is cut
    n = data.draw(st.integers(2, 6))
    doc = {"tracks": [{"name": "a", "times": list(range(n)), "rotations": [[1, 0, 0.5, -0.25]] * n,
                       "translations": [[0.1, -2e-3, 3e10]] * n, "euler": None}]}
    del doc["tracks"][0]["euler"]
    if data.draw(st.booleans()):
        doc["tracks"][0]["scales"] = [[1, 1, 2]] * n
    text = json.dumps(doc, indent=data.draw(st.sampled_from([None, 1])))
    first = text.index('"times"')
    for _ in range(data.draw(st.integers(0, 2))):
        at = data.draw(st.integers(first, len(text) - 3))
        cut = data.draw(st.integers(0, 2))
        text = text[:at] + data.draw(st.sampled_from(_MUTATIONS)) + text[at + cut:]
    raw = text.encode()
    fast = _outcome(raw)
    monkeypatch.setattr(jsonio.jsonarrays, "split", lambda _data: None)  # the whole-document parse only
    assert fast == _outcome(raw)


@pytest.mark.parametrize("repeat", [False, True])
def test_repeated_keys_are_found_at_any_depth_orjson_accepts(repeat):
    depth = 1000  # beyond Python's own json recursion limit, within orjson's 1024 levels
    inner = b'1, "x": 2' if repeat else b"1"
    data = b'{"metadata": {"a:b": ' + b'{"x": ' * depth + inner + b"}" * depth + b'}, "tracks": []}'
    if not repeat:
        assert jsonio.loads(data).metadata["a:b"]["x"]["x"]["x"]
        return
    with pytest.raises(quatanim.InvalidDataError, match="the key 'x' appears twice") as info:
        jsonio.loads(data, "deep.json")
    where = _position(data, b'"x": 2', 1)
    assert str(info.value).startswith(f"deep.json:{where}: ")


def test_a_repeated_key_after_many_small_arrays_is_located(rng):
    tracks = [{"name": f"j{i}", "times": [0, 1, 2], "rotations": rng.normal(size=(3, 4)).tolist(),
               "metadata": {"k": [[1, 2], {"x": [3]}]}} for i in range(50)]
    text = json.dumps({"tracks": tracks})
    text = text.replace('"name": "j42"', '"name": "j42", "times": [5]', 1)
    data = text.encode()
    with pytest.raises(quatanim.InvalidDataError, match="the key 'times' appears twice") as info:
        jsonio.loads(data, "in.json")
    index = data.index(b'"times"', data.index(b'"name": "j42"'))
    index = data.index(b'"times"', index + 1)  # the second one in that track is the repeat
    before = data[:index].decode()
    assert str(info.value).startswith(f"in.json:1:{len(before) + 1}: track \"j42\": "), str(info.value)
