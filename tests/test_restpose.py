"""Rest poses as matrices and back (quatanim.io.restpose), against scipy's rotations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from quatanim.errors import InvalidDataError
from quatanim.io.restpose import compose, decompose


def scipy_trs(t, q_wxyz, s):
    m = np.tile(np.eye(4), (len(t), 1, 1))
    m[:, :3, :3] = Rotation.from_quat(q_wxyz[:, [1, 2, 3, 0]]).as_matrix() @ np.apply_along_axis(np.diag, 1, s)
    m[:, :3, 3] = t
    return m


def test_compose_is_t_r_s():
    rng = np.random.default_rng(3)
    t, q, s = rng.normal(size=(20, 3)), Rotation.random(20, random_state=4).as_quat()[:, [3, 0, 1, 2]], \
        rng.uniform(0.2, 3, size=(20, 3))
    np.testing.assert_allclose(compose(t, q, s), scipy_trs(t, q, s), atol=1e-12)


@pytest.mark.parametrize("mirror", [False, True])
def test_decompose_composes_back(mirror):
    rng = np.random.default_rng(5)
    t, q = rng.normal(size=(20, 3)), Rotation.random(20, random_state=6).as_quat()[:, [3, 0, 1, 2]]
    s = rng.uniform(0.2, 3, size=(20, 3)) * ([-1.0, 1.0, 1.0] if mirror else 1.0)
    matrices = scipy_trs(t, q, s)
    offsets, rotations, scales = decompose(matrices, [f"j{i}" for i in range(20)])
    np.testing.assert_allclose(offsets, t, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(rotations, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(scipy_trs(offsets, rotations, scales), matrices, atol=1e-12)
    if not mirror:
        np.testing.assert_allclose(scales, s, atol=1e-12)
        assert (Rotation.from_quat(rotations[:, [1, 2, 3, 0]]).inv() * Rotation.from_quat(q[:, [1, 2, 3, 0]])
                ).magnitude().max() < 1e-10


@pytest.mark.parametrize(("change", "what"), [
    # cos of the angle between the columns (1, 0, 0) and (0.5, 1, 0): 0.5 / sqrt(1.25)
    (lambda m: m.__setitem__((0, 1), 0.5), "shears (columns off orthogonal by 0.447)"),
    (lambda m: m.__setitem__((3, 0), 1.0), "is not affine (bottom row is not 0 0 0 1)"),
    (lambda m: m.__setitem__((slice(0, 3), 2), 0.0), "has a zero scale"),
    (lambda m: m.__setitem__((1, 3), np.nan), "is not finite"),
])
def test_decompose_refuses_what_no_joint_pose_holds(change, what):
    matrices = np.tile(np.eye(4), (2, 1, 1))
    change(matrices[1])
    with pytest.raises(InvalidDataError) as caught:
        decompose(matrices, ["hip", "knee"])
    assert caught.value.message == (f"the rest transform of joint 'knee' {what}; a joint's translation, rotation "
                                    "and scale cannot hold it")


def test_decompose_leaves_its_input_alone():
    matrices = np.tile(np.eye(4), (1, 1, 1))
    matrices[0, :3, :3] *= -2
    before = matrices.copy()
    decompose(matrices, ["a"])
    np.testing.assert_array_equal(matrices, before)
