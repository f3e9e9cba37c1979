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
