"""Rest poses of joints as 4x4 matrices and back: shared by the glTF, USD skeleton and BVH adapters.

A :class:`~quatanim.model.Joint` keeps its rest pose as translation, rotation and
scale (``T R S``, the order glTF and UsdSkel compose). Files store it as matrices
(a glTF node's ``matrix``, a Skeleton's ``restTransforms``); these helpers turn one
into the other. Matrices here act on column vectors (USD's row-vector matrices are
their transposes).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InvalidDataError, QuatanimWarning
from ..model import Joint
from ..quat import MATRIX_TOLERANCE, from_matrix, to_matrix

__all__ = ["Rest", "RestPoseWarning", "as_tuples", "compose", "decompose", "has_rest_rotation", "rest_parts"]

IDENTITY = (1.0, 0.0, 0.0, 0.0)


class RestPoseWarning(QuatanimWarning):
    """A rest pose is no joint pose (a rest transform or a glTF node's ``matrix`` shears, a skeleton's
    unanimated channel is malformed): the tracks are read, their hierarchy is not kept."""


def compose(offsets: ArrayLike, rotations: ArrayLike, scales: ArrayLike) -> NDArray[np.float64]:
    """Column-vector matrices ``T R S``, shape (J, 4, 4), of offsets (J, 3), rotations (J, 4) w-first, scales (J, 3)."""
    offsets = np.asarray(offsets, dtype=np.float64).reshape(-1, 3)
    matrices = np.tile(np.eye(4), (offsets.shape[0], 1, 1))
    matrices[:, :3, :3] = to_matrix(np.asarray(rotations, dtype=np.float64).reshape(-1, 4)) \
        * np.asarray(scales, dtype=np.float64).reshape(-1, 1, 3)
    matrices[:, :3, 3] = offsets
    return matrices


def decompose(matrices: ArrayLike, names: list[str]) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                                NDArray[np.float64]]:
    """Translations (J, 3), unit rotations (J, 4) w-first and scales (J, 3) with ``M = T R S``.

    Parameters
    ----------
    matrices : array_like, shape (J, 4, 4)
        Column-vector affine matrices (bottom row ``0 0 0 1``).
    names : list of str
        The joints' names, for messages.

    Raises
    ------
    InvalidDataError
        If a matrix is not finite, not affine, has a zero scale, or shears (its columns, once
        divided by their lengths, are not orthonormal within :data:`quatanim.quat.MATRIX_TOLERANCE`):
        translation, rotation and scale cannot hold it.

    Notes
    -----
    A mirroring matrix (determinant < 0) gets negative scales on all three axes and the
    rotation that remains, which composes back to the same matrix.
    """
    m = np.asarray(matrices, dtype=np.float64).reshape(-1, 4, 4)
    finite = np.isfinite(m).all(axis=(1, 2))
    affine = np.all(np.abs(m[:, 3] - [0, 0, 0, 1]) <= 1e-9, axis=1)
    linear = m[:, :3, :3]
    scales = np.linalg.norm(linear, axis=1)  # the lengths of the columns: T R S scales column j by s_j
    sign = np.where(np.linalg.det(linear) < 0, -1.0, 1.0)
    scales = scales * sign[:, None]
    nonzero = np.all(np.abs(scales) > 0, axis=1)
    rotation = linear / np.where(nonzero[:, None], scales, 1.0)[:, None, :]
    gram = np.abs(np.einsum("jik,jil->jkl", rotation, rotation) - np.eye(3)).max(axis=(1, 2))
    checks: list[tuple[NDArray[np.bool_], str]] = [
        (np.asarray(finite, dtype=bool), "is not finite"),
        (np.asarray(affine, dtype=bool), "is not affine (bottom row is not 0 0 0 1)"),
        (np.asarray(nonzero, dtype=bool), "has a zero scale"),
        (np.asarray(gram <= MATRIX_TOLERANCE, dtype=bool), "shears (columns off orthogonal by {:.3g})"),
    ]
    for passed, what in checks:
        if not passed.all():
            index = int(np.flatnonzero(~passed)[0])
            raise InvalidDataError(f"the rest transform of joint {names[index]!r} {what.format(gram[index])}; "
                                   "a joint's translation, rotation and scale cannot hold it")
    return m[:, :3, 3].copy(), from_matrix(rotation), scales


def rest_parts(joints: tuple[Joint, ...]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The joints' rest offsets (J, 3), rotations (J, 4) w-first and scales (J, 3) as arrays."""
    count = len(joints)
    return (np.array([j.offset for j in joints], dtype=np.float64).reshape(count, 3),
            np.array([j.rotation for j in joints], dtype=np.float64).reshape(count, 4),
            np.array([j.scale for j in joints], dtype=np.float64).reshape(count, 3))


def has_rest_rotation(joint: Joint) -> bool:
    """Whether `joint`'s rest rotation is not the identity (either sign of it)."""
    return abs(abs(joint.rotation[0]) - 1.0) > 1e-12 or any(joint.rotation[1:])


Rest = tuple[tuple[float, float, float], tuple[float, float, float, float], tuple[float, float, float]]


def as_tuples(offset: ArrayLike, rotation: ArrayLike, scale: ArrayLike) -> Rest:
    """One joint's rest ``(offset, rotation, scale)`` as plain float tuples, as :class:`~quatanim.model.Joint` holds."""
    x, y, z = (float(v) for v in np.asarray(offset, dtype=np.float64))
    w, i, j, k = (float(v) for v in np.asarray(rotation, dtype=np.float64))
    sx, sy, sz = (float(v) for v in np.asarray(scale, dtype=np.float64))
    return (x, y, z), (w, i, j, k), (sx, sy, sz)
