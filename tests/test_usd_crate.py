"""The crate patcher (quatanim.io.usd.crate) against USD's own reading of the files it writes.

Each output of the patch is compared with the output of USD's own authoring
(``SetTimeSample`` then ``Export``, the writer's fallback), through pxr: the
layers' text, every time sample bit for bit, ``Usd.Attribute.Get`` at and
between the samples, and what USD's checkers and its own re-export make of it.
"""

import contextlib
import logging
import os
import re
import struct
import sys
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pxr = pytest.importorskip("pxr")
from pxr import Gf, Sdf, Usd, UsdGeom  # noqa: E402

import quatanim  # noqa: E402
from quatanim.errors import OutputError  # noqa: E402
from quatanim.io.usd import crate, writing  # noqa: E402
from quatanim.model import Animation, Track  # noqa: E402

from helpers import random_quats, shared_asset  # noqa: E402
from test_usd import build_stage, validation_errors  # noqa: E402  (the broad scene: every op type, UsdSkel...)

PATCHED = "crate patch wrote"
DECLINED = "crate patch declined"


# --- writing both ways -----------------------------------------------------------------------------


class _Log(logging.Handler):
    """The writer's log records (its debug line says whether the patch was taken)."""

    def __init__(self):
        super().__init__(logging.DEBUG)
        self.messages = []

    def emit(self, record):
        self.messages.append(record.getMessage())


@contextlib.contextmanager
def writer_log():
    log, logger = _Log(), logging.getLogger("quatanim.io.usd.writing")
    level = logger.level
    logger.addHandler(log)
    logger.setLevel(logging.DEBUG)
    try:
        yield log.messages
    finally:
        logger.removeHandler(log)
        logger.setLevel(level)


@contextlib.contextmanager
def patch_replaced(replacement):
    real = crate.patch
    crate.patch = replacement
    try:
        yield real
    finally:
        crate.patch = real


def write_patched(animation, path, **options):
    """Write through the patch; the log proves it was taken (not the fallback), and the file holds exactly
    the values the writer handed to the patch, bit for bit in each attribute's precision."""
    handed = []

    def recording(target, samples):
        samples = list(samples)
        handed.extend(samples)
        return real(target, samples)

    with writer_log() as messages, patch_replaced(recording) as real:
        writing.write(animation, str(path), **options)
    assert any(PATCHED in m for m in messages) and not any(DECLINED in m for m in messages), messages
    if path.suffix != ".usdz":
        assert_holds(path, handed)
    return path


def write_reference(animation, path, **options):
    """Write through USD's own authoring: the patch declines, as it does for what it does not handle."""
    def decline(*args):
        raise crate.CrateUnsupported("declined by the test")

    with patch_replaced(decline):
        writing.write(animation, str(path), **options)
    return path


def assert_holds(path, samples):
    layer = Sdf.Layer.OpenAsAnonymous(str(path))
    assert samples
    for item in samples:
        assert layer.ListTimeSamplesForPath(item.path) == item.times.tolist()
        stored = np.array([as_array(layer.QueryTimeSample(item.path, t)) for t in item.times.tolist()])
        expected = item.values.astype(crate.TYPES[item.type_name].dtype).astype(np.float64)
        assert stored.reshape(expected.shape).tobytes() == expected.tobytes(), item.path


def as_array(value):
    """A Gf or Vt value as float64 (exact for half, float and double), quaternions x, y, z, w."""
    if hasattr(value, "GetReal"):
        value = [*value.GetImaginary(), value.GetReal()]
    elif hasattr(value, "__len__") and len(value) and hasattr(value[0], "GetReal"):
        value = [[*v.GetImaginary(), v.GetReal()] for v in value]
    return np.asarray(value, dtype=np.float64)


def as_bits(value):
    """The value's bits, but 0.0 for -0.0: USD's crate writer keeps one of values that compare equal
    (its de-duplication table merges (-1, -0, 0, 0) into an earlier (-1, -0, -0, -0)), so the sign of a
    zero in USD's own output depends on what came first. The patch's exact bits are checked by
    :func:`assert_holds`."""
    return (as_array(value) + 0.0).tobytes()


_NEGATIVE_ZERO = re.compile(r"(?<![\w.])-0(?=[,)\]\s])")


def samples_of(layer):
    """Every attribute's time samples: path -> (times, [value bits])."""
    out = {}

    def visit(path):
        if path.IsPropertyPath() and layer.GetNumTimeSamplesForPath(path):
            times = layer.ListTimeSamplesForPath(path)
            out[str(path)] = (times, [as_bits(layer.QueryTimeSample(path, t)) for t in times])

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    return out


def assert_same_as_usd(fast, reference, contents=None):
    """`fast` (patched) holds what `reference` (USD-authored) holds, as pxr reads them."""
    fast_layer, ref_layer = Sdf.Layer.OpenAsAnonymous(str(fast)), Sdf.Layer.OpenAsAnonymous(str(reference))
    assert fast_layer is not None and ref_layer is not None
    # The text has every spec, every field and every value at full precision, and the layer metadata.
    assert _NEGATIVE_ZERO.sub("0", fast_layer.ExportToString()) == _NEGATIVE_ZERO.sub("0", ref_layer.ExportToString())
    assert fast_layer.pseudoRoot.ListInfoKeys() == ref_layer.pseudoRoot.ListInfoKeys()  # their values: in the text
    fast_samples, ref_samples = samples_of(fast_layer), samples_of(ref_layer)
    assert fast_samples == ref_samples
    assert fast_samples, "nothing animated: the comparison would prove nothing"
    # USD's value resolution, at the samples and between them.
    fast_stage, ref_stage = Usd.Stage.Open(fast_layer), Usd.Stage.Open(ref_layer)
    for path, (times, _) in fast_samples.items():
        probes = [*times, *(np.add(times[:-1], times[1:]) / 2).tolist(), times[0] - 1, times[-1] + 1]
        fast_attr, ref_attr = fast_stage.GetAttributeAtPath(path), ref_stage.GetAttributeAtPath(path)
        assert [as_bits(fast_attr.Get(t)) for t in probes] == [as_bits(ref_attr.Get(t)) for t in probes], path
    if contents is not None:
        assert set(fast_samples) >= contents
    return fast_samples


def compliance(path):
    """USD's validators' errors (usdchecker's successor in this USD: UsdValidation)."""
    return {(name, message.replace(str(path), "FILE")) for name, message in validation_errors(Usd.Stage.Open(str(path)))}


# --- the format's pieces against their specifications ---------------------------------------------


def test_integer_coding_matches_usds_documented_example():
    # integerCoding.cpp's own worked example: deltas [123, 1, 1, 100000, 0, 1, 0], most common 1.
    encoded = crate.encode_integers(np.array([123, 124, 125, 100125, 100125, 100126, 100126]))
    codes = [0b01, 0b00, 0b00, 0b11, 0b01, 0b00, 0b01]
    packed = bytes([codes[0] | codes[1] << 2 | codes[2] << 4 | codes[3] << 6, codes[4] | codes[5] << 2 | codes[6] << 4])
    assert encoded == struct.pack("<i", 1) + packed + struct.pack("<bibb", 123, 100000, 0, 0)
    assert crate.decode_integers(encoded, 7).tolist() == [123, 124, 125, 100125, 100125, 100126, 100126]


def test_integer_coding_takes_the_largest_common_delta_on_a_tie():
    assert crate.encode_integers(np.array([5, 5, 7]))[:4] == struct.pack("<i", 5)  # deltas 5, 0, 2
    assert crate.encode_integers(np.array([1, 1, 2, 2]))[:4] == struct.pack("<i", 1)  # deltas 1, 0, 1, 0
    assert crate.encode_integers(np.array([-4, -8, -8, -12]))[:4] == struct.pack("<i", -4)  # -4, -4, 0, -4


@given(st.lists(st.integers(-2**31, 2**31 - 1), max_size=300))
def test_integer_coding_round_trips_int32(values):
    encoded = crate.encode_integers(np.array(values, dtype=np.int64))
    decoded = crate.decode_integers(encoded, len(values)).astype(np.uint32).view(np.int32)
    assert decoded.tolist() == values


@given(st.lists(st.integers(0, 2**32 - 1), max_size=300))
def test_integer_coding_round_trips_uint32(values):
    assert crate.decode_integers(crate.encode_integers(np.array(values)), len(values)).tolist() == values


def test_lz4_decodes_matches_and_overlapping_matches():
    # LZ4 block format: token (literals << 4 | match - 4), literals, 2-byte offset; the last sequence literals only.
    block = bytes([0x35]) + b"abc" + b"\x03\x00" + bytes([0x50]) + b"12345"
    assert crate.lz4_decompress(b"\0" + block, 17) == b"abc" * 4 + b"12345"
    long_match = bytes([0x1F]) + b"z" + b"\x01\x00" + bytes([255, 10]) + bytes([0x10]) + b"!"
    assert crate.lz4_decompress(b"\0" + long_match, 1 + 15 + 4 + 265 + 1) == b"z" * 285 + b"!"


@given(st.binary(max_size=5000))
def test_lz4_literal_blocks_round_trip(data):
    assert crate.lz4_decompress(crate.lz4_compress(data), len(data)) == data


@pytest.mark.parametrize("data", [b"", b"\0", b"\0\xf0", b"\0\x35abc\x09\x00"])
def test_lz4_refuses_corrupt_blocks(data):
    with pytest.raises(crate.CrateUnsupported):
        crate.lz4_decompress(data, 100)


# --- the benchmark's scene and the broad test scene ----------------------------------------------


def make_shot(path, prims=20, keys=8, seed=3):
    """Prims with quatf orient and double3 translate keys, a static mesh, stage metadata."""
    rng = np.random.default_rng(seed)
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(24)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(keys * 10)
    root = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(root.GetPrim())
    UsdGeom.Mesh.Define(stage, "/World/Static").GetPointsAttr().Set([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    for i in range(prims):
        xf = UsdGeom.Xform.Define(stage, f"/World/p{i}")
        translate, orient = xf.AddTranslateOp(), xf.AddOrientOp()
        for k, (q, p) in enumerate(zip(random_quats(rng, keys), rng.normal(size=(keys, 3)), strict=True)):
            orient.Set(Gf.Quatf(*map(float, q)), 1 + 10 * k)
            translate.Set(Gf.Vec3d(*map(float, p)), 1 + 10 * k)
    stage.GetRootLayer().Save()
    return path


@pytest.fixture
def shot(tmp_path):
    return make_shot(tmp_path / "shot.usdc")


def benchmark_scene(path, **size):
    """The scene of benchmarks/usd_end_to_end.py (its generator, benchmarks/end_to_end.make_usd)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    try:
        from end_to_end import make_usd
    finally:
        sys.path.pop(0)
    make_usd(str(path), **size)
    return path


def test_the_benchmarks_workload_takes_the_patch(tmp_path):
    # 200 prims x 4,000 frames, 1.6M samples: the patch is taken, the writer's own check passed, and three
    # attributes hold every sample of the resampled tracks bit for bit.
    baked = quatanim.load(benchmark_scene(tmp_path / "shot.usdc")).resample()
    handed = []

    def recording(target, samples):
        handed.extend(samples)
        return real(target, handed)

    with writer_log() as messages, patch_replaced(recording) as real:
        writing.write(baked, str(tmp_path / "out.usdc"))
    assert any(PATCHED in m for m in messages), messages
    assert len(handed) == 400 and sum(len(item.times) for item in handed) == 1_600_000
    assert_holds(tmp_path / "out.usdc", [handed[0], handed[201], handed[-1]])


def test_the_benchmarks_scene_in_small_matches_usd(tmp_path):
    baked = quatanim.load(benchmark_scene(tmp_path / "shot.usdc", prims=10, frames=300, keys=12)).resample()
    assert_same_as_usd(write_patched(baked, tmp_path / "fast.usdc"), write_reference(baked, tmp_path / "ref.usdc"))


@pytest.mark.parametrize("suffix", [".usdc", ".usd"])
def test_a_shot_with_static_content_takes_the_patch_and_matches_usd(shot, tmp_path, suffix):
    baked = quatanim.load(shot).resample()
    fast = write_patched(baked, tmp_path / f"fast{suffix}")
    reference = write_reference(baked, tmp_path / f"ref{suffix}")
    assert fast.read_bytes()[:8] == b"PXR-USDC"
    samples = assert_same_as_usd(fast, reference, {f"/World/p{i}.xformOp:orient" for i in range(20)})
    assert len(samples) == 40 and all(times == baked.tracks[0].times.tolist() for times, _ in samples.values())


def test_broad_scene_matches_usd(tmp_path, rng):
    # half, float and double quaternions, Euler float3, rotateX double, matrix4d, UsdSkel quatf[] / float3[],
    # a sublayer with an offset and scale, static content and layer metadata.
    scene = build_stage(tmp_path, rng)
    baked = quatanim.load(scene).resample(step=0.5)
    fast = write_patched(baked, tmp_path / "fast.usdc")
    reference = write_reference(baked, tmp_path / "ref.usdc")
    assert_same_as_usd(fast, reference, {"/World/H.xformOp:orient", "/World/M.xformOp:transform",
                                         "/World/E/Spin.xformOp:rotateX", "/World/Skel/Anim.rotations"})


def test_override_layer_matches_usd(tmp_path, rng):
    scene = build_stage(tmp_path, rng)
    baked = quatanim.load(scene).resample(step=0.5)
    fast = write_patched(baked, tmp_path / "fast.usdc", override=True)
    reference = write_reference(baked, tmp_path / "ref.usdc", override=True)
    assert_same_as_usd(fast, reference)


def test_new_stage_and_new_skeleton_match_usd(tmp_path):
    # A BVH input: a new skeleton (quatf[], float3[], half3[]) on the patch.
    bvh = shared_asset("bvh")
    clip = sorted(p for p in bvh.rglob("*.bvh"))[0]
    baked = quatanim.load(clip).resample()
    fast = write_patched(baked, tmp_path / "fast.usdc")
    reference = write_reference(baked, tmp_path / "ref.usdc")
    samples = assert_same_as_usd(fast, reference)
    assert {p.rsplit(".", 1)[1] for p in samples} == {"rotations", "translations", "scales"}


def test_new_stage_of_xforms_matches_usd(tmp_path, rng):
    times = np.arange(30.0)
    tracks = [Track(f"t{i}", times, random_quats(rng, 30), rng.normal(size=(30, 3)), scales=rng.uniform(1, 2, (30, 3)))
              for i in range(4)]
    animation = Animation(tracks, 24)
    fast = write_patched(animation, tmp_path / "fast.usdc")
    reference = write_reference(animation, tmp_path / "ref.usdc")
    assert_same_as_usd(fast, reference)


def test_usdz_holds_a_patched_usdc(shot, tmp_path):
    baked = quatanim.load(shot).resample()
    fast = write_patched(baked, tmp_path / "fast.usdz")
    reference = write_reference(baked, tmp_path / "ref.usdz")
    for package in (fast, reference):
        with zipfile.ZipFile(package) as archive:
            archive.extractall(tmp_path / package.stem)
    assert_same_as_usd(tmp_path / "fast" / "fast.usdc", tmp_path / "ref" / "ref.usdc")
    assert Usd.Stage.Open(str(fast)).GetAttributeAtPath("/World/p0.xformOp:orient").GetNumTimeSamples() == len(baked.tracks[0].times)


# --- the shared assets ---------------------------------------------------------------------------


_STAGE_CONFIG = ("usdwg_test_assets", "foundation", "stage_configuration")


@pytest.mark.parametrize("parts", [
    ("AnimatedTriangle.usdz",), ("BoxAnimated.usdz",), ("InterpolationTest.usdz",), ("RiggedSimple.usdz",),
    ("skinnedArm.usda",), ("testUsdSkelRoot", "root.usda"),
    ("usdwg_test_assets", "_common", "animated_cube_translation.usda"),
    (*_STAGE_CONFIG, "framesPerSecond_timeCodesPerSecond_mixed", "24_48.usda"),
    (*_STAGE_CONFIG, "framesPerSecond_timeCodesPerSecond_mixed", "48_24.usda"),
    (*_STAGE_CONFIG, "start_end_timeCode", "missing_start_end_timeCodes.usda"),
    (*_STAGE_CONFIG, "start_end_timeCode", "start_end_timeCodes_swapped.usda"),
    (*_STAGE_CONFIG, "timeCodesPerSecond", "timeCodesPerSecond_48.usda"),
])
def test_shared_assets_take_the_patch_and_match_usd(tmp_path, parts):
    # Every shared asset quatanim resamples (axis.usda has no animation; tcps 0 and -1 are refused on reading).
    path = shared_asset(*parts)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", quatanim.io.usd.QuatanimWarning)  # keys outside the stage's range
        animation = quatanim.load(path)
    start = min(t.times[0] for t in animation.tracks)
    end = max(t.times[-1] for t in animation.tracks)
    baked = animation.resample(times=np.arange(start, end + 0.25, 0.5))  # the keys' range, whatever the stage says
    fast = write_patched(baked, tmp_path / "fast.usdc")
    reference = write_reference(baked, tmp_path / "ref.usdc")
    assert_same_as_usd(fast, reference)
    assert compliance(fast) == compliance(reference)


# --- what USD makes of the file ------------------------------------------------------------------


def test_usd_checkers_and_reexport_accept_the_patched_file(shot, tmp_path):
    baked = quatanim.load(shot).resample()
    fast = write_patched(baked, tmp_path / "fast.usdc")
    reference = write_reference(baked, tmp_path / "ref.usdc")
    errors = compliance(fast)
    assert errors == compliance(reference) and not errors
    layer = Sdf.Layer.FindOrOpen(str(fast))
    assert layer.Export(str(tmp_path / "again.usdc"))
    assert_same_as_usd(tmp_path / "again.usdc", reference)


def test_patched_bytes_are_deterministic(shot, tmp_path):
    baked = quatanim.load(shot).resample()
    first = write_patched(baked, tmp_path / "a.usdc").read_bytes()
    assert write_patched(baked, tmp_path / "b.usdc").read_bytes() == first


def test_the_cli_takes_the_patch_in_a_child_process(shot, tmp_path):
    # The default run (USD isolated in a child process) writes the very bytes of the in-process patch, which
    # differ from USD's own authoring: the child took the patch too.
    from click.testing import CliRunner

    from quatanim.cli import main

    result = CliRunner().invoke(main, ["resample", str(shot), "-o", str(tmp_path / "cli.usdc")])
    assert result.exit_code == 0, result.output
    baked = quatanim.load(shot).resample()
    patched = write_patched(baked, tmp_path / "fast.usdc").read_bytes()
    reference = write_reference(baked, tmp_path / "ref.usdc")
    assert (tmp_path / "cli.usdc").read_bytes() == patched != reference.read_bytes()
    assert_same_as_usd(tmp_path / "cli.usdc", reference)


_TYPES = {"quatf": Gf.Quatf, "quatd": Gf.Quatd, "quath": Gf.Quath}
_VECTORS = {"float3": Gf.Vec3f, "double3": Gf.Vec3d, "half3": Gf.Vec3h}


@settings(max_examples=15, deadline=None)
@given(st.data())
def test_any_tracks_and_types_match_usd(tmp_path_factory, data):
    folder = tmp_path_factory.mktemp("crate")
    prims = data.draw(st.integers(1, 4))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    stage = Usd.Stage.CreateNew(str(folder / "in.usda"))
    for i in range(prims):
        keys = data.draw(st.integers(1, 12))
        xf = UsdGeom.Xform.Define(stage, f"/W/p{i}")
        orient_type = data.draw(st.sampled_from(sorted(_TYPES)))
        vector_type = data.draw(st.sampled_from(sorted(_VECTORS)))
        precision = {"quatf": UsdGeom.XformOp.PrecisionFloat, "quatd": UsdGeom.XformOp.PrecisionDouble,
                     "quath": UsdGeom.XformOp.PrecisionHalf}
        orient = xf.AddOrientOp(precision[orient_type])
        translate = xf.AddTranslateOp(precision[{"float3": "quatf", "double3": "quatd", "half3": "quath"}[vector_type]])
        key_times = np.sort(rng.choice(200, keys, replace=False)).astype(float)
        for t, q, p in zip(key_times, random_quats(rng, keys), rng.normal(size=(keys, 3)), strict=True):
            orient.Set(_TYPES[orient_type](*map(float, q)), float(t))
            translate.Set(_VECTORS[vector_type](*map(float, p)), float(t))
    stage.GetRootLayer().Save()
    step = data.draw(st.sampled_from([0.25, 1.0, 7.0]))
    baked = quatanim.load(folder / "in.usda").resample(step=step)

    write_patched(baked, folder / "fast.usdc")
    write_reference(baked, folder / "ref.usdc")
    assert_same_as_usd(folder / "fast.usdc", folder / "ref.usdc")


# --- hostile and edge cases ----------------------------------------------------------------------


def test_one_sample_tracks_and_an_animation_without_tracks(tmp_path, rng):
    one = Animation([Track("still", np.array([5.0]), random_quats(rng, 1), rng.normal(size=(1, 3)))], 24)
    assert_same_as_usd(write_patched(one, tmp_path / "one.usdc"),
                       write_reference(one, tmp_path / "one_ref.usdc"))
    writing.write(Animation([], 24), str(tmp_path / "empty.usdc"))  # nothing to patch: USD's export alone
    assert Sdf.Layer.OpenAsAnonymous(str(tmp_path / "empty.usdc")).GetPrimAtPath("/Root")


@pytest.mark.parametrize("suffix", [".usdc", ".usd", ".usdz"])
def test_non_finite_samples_never_reach_a_crate_file(tmp_path, suffix):
    track = Track("t", [0, 1], translations=[[0, 0, 0], [1, 1, 1]])
    bad = track._trusted(np.array([0.0, 1.0]), None, np.array([[0, 0, 0], [np.nan, 1, 1]]))  # as a kernel might
    with pytest.raises(OutputError, match="non-finite translations; nothing was written"):
        quatanim.save(Animation([bad]), tmp_path / f"o{suffix}")
    assert list(tmp_path.iterdir()) == []


def _samples(path="/A.q", type_name="quatf", count=3):
    return crate.Samples(path, type_name, np.arange(float(count)), np.tile([0.0, 0.0, 0.0, 1.0], (count, 1)))


def _attribute_file(path, type_name=None, with_samples=False):
    type_name = type_name or Sdf.ValueTypeNames.Quatf
    layer = Sdf.Layer.CreateAnonymous(".usdc")
    prim = Sdf.CreatePrimInLayer(layer, "/A")
    prim.specifier = Sdf.SpecifierDef
    attr = Sdf.AttributeSpec(prim, "q", type_name)
    if with_samples:
        layer.SetTimeSample(attr.path, 0.0, Gf.Quatf(1, 0, 0, 0))
    layer.Export(str(path))
    return path


@pytest.mark.parametrize(("case", "message"), [
    ("usda", "not a crate file"),
    ("version", "crate version 0.99.0"),
    ("missing", "no attribute spec"),
    ("has samples", "already has time samples"),
    ("other type", "value type"),
    ("unknown type", "not one this writer encodes"),
    ("twice", "given twice"),
    ("not increasing", "strictly increasing"),
    ("empty", "one float value per time"),
])
def test_refusals_leave_the_file_unchanged(tmp_path, case, message):
    path = _attribute_file(tmp_path / "a.usdc", with_samples=case == "has samples")
    samples = [_samples()]
    if case == "usda":
        path.write_text("#usda 1.0\n")
    elif case == "version":
        data = bytearray(path.read_bytes())
        data[9] = 99
        path.write_bytes(bytes(data))
    elif case == "missing":
        samples = [_samples("/B.q")]
    elif case == "other type":
        samples = [crate.Samples("/A.q", "quatd", np.arange(3.0), np.zeros((3, 4)))]
    elif case == "unknown type":
        samples = [crate.Samples("/A.q", "string", np.arange(3.0), np.zeros((3, 1)))]
    elif case == "twice":
        samples = [_samples(), _samples()]
    elif case == "not increasing":
        samples = [crate.Samples("/A.q", "quatf", np.array([0.0, 2.0, 1.0]), np.zeros((3, 4)))]
    elif case == "empty":
        samples = [_samples(count=0)]
    before = path.read_bytes()
    with pytest.raises(crate.CrateUnsupported, match=message):
        crate.patch(path, samples)
    assert path.read_bytes() == before


def test_a_file_past_the_format_offsets_falls_back_to_usd(shot, tmp_path, monkeypatch):
    monkeypatch.setattr(crate, "_PAYLOAD_LIMIT", 1000)  # as if the values ran past 2**48 bytes
    baked = quatanim.load(shot).resample()
    with writer_log() as messages:
        writing.write(baked, str(tmp_path / "big.usdc"))
    assert any("2**48" in m and DECLINED in m for m in messages), messages
    monkeypatch.undo()
    assert_same_as_usd(tmp_path / "big.usdc", write_reference(baked, tmp_path / "ref.usdc"))


def test_a_refusal_inside_the_file_falls_back_to_usd(shot, tmp_path, monkeypatch):
    # The spec check happens before the file changes: a refusal there leaves USD's export, then the fallback.
    monkeypatch.setattr(crate, "_NEWEST", (0, 7, 0))  # pretend 0.8.0 is unknown
    baked = quatanim.load(shot).resample()
    with writer_log() as messages:
        writing.write(baked, str(tmp_path / "v.usdc"))
    assert any(DECLINED in m and "0.8.0" in m for m in messages), messages
    monkeypatch.undo()
    assert_same_as_usd(tmp_path / "v.usdc", write_reference(baked, tmp_path / "ref.usdc"))


def test_the_offset_limit_is_checked_before_the_file_changes(tmp_path, monkeypatch):
    path = _attribute_file(tmp_path / "a.usdc")
    before = path.read_bytes()
    monkeypatch.setattr(crate, "_PAYLOAD_LIMIT", len(before) + 100)  # as if the values ran past 2**48 bytes
    with pytest.raises(crate.CrateUnsupported, match="2\\*\\*48"):
        crate.patch(path, [_samples(count=100)])
    assert path.read_bytes() == before
    crate.patch(path, [_samples(count=1)])  # what fits is written
    assert Sdf.Layer.OpenAsAnonymous(str(path)).GetNumTimeSamplesForPath("/A.q") == 1


@pytest.mark.parametrize("elements", [0, 1, 5])
def test_arrays_of_any_length_read_back_as_usd_reads_them(tmp_path, rng, elements):
    # UsdSkel arrays: one array per time; an empty one is inlined (payload 0), as USD writes it.
    path = _attribute_file(tmp_path / "a.usdc", Sdf.ValueTypeNames.QuatfArray)
    values = rng.normal(size=(4, elements, 4))
    crate.patch(path, [crate.Samples("/A.q", "quatf[]", np.array([0.0, 1.0, 2.5, 4.0]), values)])
    layer = Sdf.Layer.OpenAsAnonymous(str(path))
    assert layer.ListTimeSamplesForPath("/A.q") == [0.0, 1.0, 2.5, 4.0]
    for t, expected in zip([0.0, 1.0, 2.5, 4.0], values, strict=True):
        read = layer.QueryTimeSample("/A.q", t)
        assert len(read) == elements
        assert as_array(read).reshape(elements, 4).tobytes() == expected.astype(np.float32).astype(float).tobytes()


def test_a_scene_of_many_alike_prims_takes_the_patch(tmp_path):
    # Thousands of alike specs make structural sections that LZ4 shrinks far below 2 bits per index.
    layer = Sdf.Layer.CreateNew(str(tmp_path / "many.usdc"))
    with Sdf.ChangeBlock():
        Sdf.PrimSpec(layer, "W", Sdf.SpecifierDef, "Xform")
        for i in range(3000):
            prim = Sdf.CreatePrimInLayer(layer, f"/W/p{i}")
            prim.specifier, prim.typeName = Sdf.SpecifierDef, "Xform"
            attr = Sdf.AttributeSpec(prim, "xformOp:translate", Sdf.ValueTypeNames.Double3)
            attr.default = Gf.Vec3d(1, 2, 3)
            order = Sdf.AttributeSpec(prim, "xformOpOrder", Sdf.ValueTypeNames.TokenArray,
                                      variability=Sdf.VariabilityUniform)
            order.default = ["xformOp:translate"]
        for i in range(0, 3000, 500):
            layer.SetTimeSample(f"/W/p{i}.xformOp:translate", 0.0, Gf.Vec3d(0, 0, 0))
            layer.SetTimeSample(f"/W/p{i}.xformOp:translate", 10.0, Gf.Vec3d(i, 1, 0))
    layer.Save()
    baked = quatanim.load(tmp_path / "many.usdc").resample()
    assert_same_as_usd(write_patched(baked, tmp_path / "fast.usdc"), write_reference(baked, tmp_path / "ref.usdc"))


@pytest.mark.parametrize("cut", [100, 20, -4, -40])
def test_a_truncated_crate_file_is_refused_unchanged(tmp_path, cut):
    path = _attribute_file(tmp_path / "a.usdc")
    data = path.read_bytes()
    # Cut: the table of contents gone, or the header itself; negative: the header points near the end.
    data = data[:cut] if cut > 0 else data[:16] + struct.pack("<q", len(data) + cut) + data[24:]
    path.write_bytes(data)
    with pytest.raises(crate.CrateUnsupported):
        crate.patch(path, [_samples()])
    assert path.read_bytes() == data


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_corrupt_structural_sections_are_refused_or_patched_never_crash(tmp_path_factory, data):
    # A byte flipped anywhere in the structural sections or the table of contents: the patcher refuses
    # (CrateUnsupported, nothing else) or writes a file; the writer's reopening check judges the latter.
    folder = tmp_path_factory.mktemp("corrupt")
    path = _attribute_file(folder / "a.usdc")
    raw = bytearray(path.read_bytes())
    (toc,) = struct.unpack_from("<q", raw, 16)
    (count,) = struct.unpack_from("<Q", raw, toc)
    first = min(struct.unpack_from("<q", raw, toc + 8 + 32 * i + 16)[0] for i in range(count))
    at = data.draw(st.integers(first, len(raw) - 1))
    raw[at] ^= data.draw(st.integers(1, 255))
    path.write_bytes(bytes(raw))
    try:
        crate.patch(path, [_samples()])
    except crate.CrateUnsupported:
        assert path.read_bytes() == raw


def test_held_values_are_written_once_and_zero_signs_are_kept(tmp_path):
    held = _attribute_file(tmp_path / "held.usdc")
    varied = _attribute_file(tmp_path / "varied.usdc")
    times = np.arange(1000.0)
    values = np.tile([0.0, 0.0, 0.0, 1.0], (1000, 1))
    values[500:, 0] = -0.0  # a run of (-0, 0, 0, 1) after one of (0, 0, 0, 1): equal as numbers, not as bits
    crate.patch(held, [crate.Samples("/A.q", "quatf", times, values)])
    distinct = values.copy()
    distinct[:, 1] = np.arange(1000)
    crate.patch(varied, [crate.Samples("/A.q", "quatf", times, distinct)])
    assert held.stat().st_size <= varied.stat().st_size - 998 * 16  # two quaternions written, not 1000
    layer = Sdf.Layer.OpenAsAnonymous(str(held))
    signs = [np.signbit(as_array(layer.QueryTimeSample("/A.q", t))[0]) for t in (0.0, 499.0, 500.0, 999.0)]
    assert signs == [False, False, True, True]


@settings(max_examples=10, deadline=None)
@given(st.data())
def test_any_skel_animations_and_single_axis_ops_match_usd(tmp_path_factory, data):
    # UsdSkel arrays of any joint count (quatf[], float3[], half3[]) and rotateX ops of every precision.
    from pxr import UsdSkel, Vt

    folder = tmp_path_factory.mktemp("skel")
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    stage = Usd.Stage.CreateNew(str(folder / "in.usda"))
    joints = data.draw(st.integers(1, 6))
    anim = UsdSkel.Animation.Define(stage, "/W/Skel/Anim")
    anim.GetJointsAttr().Set(["j0", *(f"j0/j{i}" for i in range(1, joints))])
    keys = np.sort(rng.choice(100, data.draw(st.integers(1, 8)), replace=False)).astype(float)
    scales = data.draw(st.booleans())
    for t in keys.tolist():
        anim.GetRotationsAttr().Set(Vt.QuatfArray.FromNumpy(random_quats(rng, joints)[:, [1, 2, 3, 0]].astype("f4")), t)
        anim.GetTranslationsAttr().Set(Vt.Vec3fArray.FromNumpy(rng.normal(size=(joints, 3)).astype("f4")), t)
        if scales:
            anim.GetScalesAttr().Set(Vt.Vec3hArray.FromNumpy(rng.uniform(0.5, 2, (joints, 3)).astype("f2")), t)
    precision = data.draw(st.sampled_from([UsdGeom.XformOp.PrecisionFloat, UsdGeom.XformOp.PrecisionDouble,
                                           UsdGeom.XformOp.PrecisionHalf]))
    spin = UsdGeom.Xform.Define(stage, "/W/Spin").AddRotateXOp(precision)
    for t in keys.tolist():
        spin.Set(float(rng.uniform(-90, 90)), t)
    stage.GetRootLayer().Save()
    baked = quatanim.load(folder / "in.usda").resample(step=data.draw(st.sampled_from([0.5, 1.0, 3.0])))
    samples = assert_same_as_usd(write_patched(baked, folder / "fast.usdc"), write_reference(baked, folder / "ref.usdc"))
    assert {"/W/Skel/Anim.rotations", "/W/Spin.xformOp:rotateX"} <= set(samples)


def test_a_usd_file_that_usd_writes_as_text_falls_back(shot, tmp_path):
    # USD_DEFAULT_FILE_FORMAT=usda makes USD write .usd as text: the patch declines it ("not a crate file").
    import subprocess

    env = {**os.environ, "USD_DEFAULT_FILE_FORMAT": "usda"}
    out = tmp_path / "text.usd"
    proc = subprocess.run([sys.executable, "-m", "quatanim", "resample", str(shot), "-o", str(out)], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert out.read_bytes().startswith(b"#usda")
    reference = write_reference(quatanim.load(shot).resample(), tmp_path / "ref.usdc")
    assert_same_as_usd(out, reference)
