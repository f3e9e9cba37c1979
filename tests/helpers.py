"""Reference helpers and paths shared by the tests (fixtures live in conftest.py)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = ROOT / "samples"
DATA = Path(__file__).resolve().parent / "data"
#: The shared test assets (USD, glTF, BVH): $QUATANIM_TEST_ASSETS, else ../shared/assets beside the clone.
SHARED_ASSETS = Path(os.environ.get("QUATANIM_TEST_ASSETS") or ROOT.parent / "shared" / "assets")


def random_quats(rng, n, signs=True):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    if signs:
        q *= rng.choice([-1.0, 1.0], size=(n, 1))
    return q


def rotation_angle_between(p, q):
    """Sign-indifferent rotation angle between unit quaternion arrays (independent formula)."""
    dots = np.abs(np.sum(np.asarray(p) * np.asarray(q), axis=-1))
    # 2*acos(|p.q|) loses precision near 0, so use the chordal form: |p -+ q| with the better sign.
    chord = np.minimum(np.linalg.norm(p - q, axis=-1), np.linalg.norm(p + q, axis=-1))
    return np.where(dots < 0.9, 2 * np.arccos(np.clip(dots, -1, 1)), 4 * np.arcsin(np.clip(chord / 2, 0, 1)))


def wxyz_to_xyzw(q):
    return np.asarray(q)[..., [1, 2, 3, 0]]


def xyzw_to_wxyz(q):
    return np.asarray(q)[..., [3, 0, 1, 2]]


def shared_asset(*parts) -> Path:
    """A file of the shared assets, or a skip when they are absent (as in a user's clone)."""
    path = SHARED_ASSETS.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"shared test asset {path} is absent (set QUATANIM_TEST_ASSETS to the assets folder)")
    return path


# --- glTF: an independent reading (pygltflib for the bytes, scipy and numpy for the curve) --------------


def gltf_channels(path, clip=None):
    """{(node name, path): (interpolation, times (N,), values (N, k))}, float32 as stored, as float64.

    Of every clip (a later clip's channel replaces an earlier one's), or of the clip at index `clip`.
    """
    from pygltflib import GLTF2

    doc = GLTF2().load(str(path))
    blob = doc.binary_blob() if str(path).endswith(".glb") else doc.get_data_from_buffer_uri(doc.buffers[0].uri)

    def accessor(index):
        spec = doc.accessors[index]
        view = doc.bufferViews[spec.bufferView]
        width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[spec.type]
        assert spec.componentType == 5126 and view.byteStride is None  # float32, tightly packed
        start = (view.byteOffset or 0) + (spec.byteOffset or 0)
        return np.frombuffer(blob, "<f4", spec.count * width, start).reshape(spec.count, width).astype(np.float64)

    out = {}
    for number, animation in enumerate(doc.animations):
        if clip is not None and number != clip:
            continue
        for channel in animation.channels:
            sampler = animation.samplers[channel.sampler]
            curve = (sampler.interpolation, accessor(sampler.input)[:, 0], accessor(sampler.output))
            out[(doc.nodes[channel.target.node].name, channel.target.path)] = curve
            out[(channel.target.node, channel.target.path)] = curve  # unnamed nodes: by index
    return out


def gltf_evaluate(interpolation, times, values, at, rotation):
    """The glTF 2.0 LINEAR or STEP sampler at `at` seconds: end keys held, rotations slerped (w first)."""
    from scipy.spatial.transform import Rotation, Slerp

    clamped = np.clip(at, times[0], times[-1])
    if interpolation == "STEP" or times.size == 1:
        got = values[np.searchsorted(times, clamped, side="right") - 1]
    elif rotation:
        got = Slerp(times, Rotation.from_quat(values))(clamped).as_quat()
    else:
        got = np.stack([np.interp(clamped, times, values[:, axis]) for axis in range(values.shape[1])], axis=1)
    if rotation:
        got = xyzw_to_wxyz(got / np.linalg.norm(got, axis=1, keepdims=True))
    return got


# --- the command line ---------------------------------------------------------------------------------


def cli(*args):
    """``quatanim ARGS`` in-process (click's runner), stdout and stderr apart; arguments may be paths or numbers."""
    from click.testing import CliRunner

    from quatanim.cli import main

    return CliRunner().invoke(main, list(map(str, args)), catch_exceptions=False)


def reduce_with_report(source, out, max_angle, max_distance, max_scale, *extra):
    """``quatanim reduce SOURCE -o OUT`` with the three tolerances; the result and its --report document."""
    import json

    report = Path(out).with_name("report.json")
    result = cli("reduce", source, "-o", out, "--max-angle", max_angle, "--max-distance", max_distance,
                 "--max-scale", max_scale, "--report", report, *extra)
    assert result.exit_code == 0, result.output
    return result, json.loads(report.read_text())
