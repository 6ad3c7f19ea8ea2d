"""numpy <-> Gf / Vt conversions: the one place where the matrix convention flips.

usdjaw's numpy matrices are column-vector (``p' = M @ [p, 1]``, docs/conventions.md#matrices);
Gf matrices are row-vector (``p' = [p, 1] * M``), so a Gf matrix is the numpy
matrix transposed. :func:`gf_matrix` and :func:`numpy_matrix` (and their
array forms) are the only functions that transpose; everything else in
:mod:`usdjaw.author` goes through them.

Quaternions: ``Vt.QuatfArray.FromNumpy`` reads GfQuatf's memory layout, the
imaginary part first and the real part last, ``[x, y, z, w]``; that is the
layout :func:`quaternions_from_rotations` returns.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from pxr import Gf, Vt

__all__ = [
    "gf_matrix",
    "numpy_matrix",
    "gf_matrix_array",
    "numpy_matrix_array",
    "vec3d_array",
    "vec3f_array",
    "numpy_points",
    "quaternions_from_rotations",
    "joint_components",
]


def gf_matrix(matrix: ArrayLike) -> Gf.Matrix4d:
    """Gf (row-vector) matrix of a numpy (column-vector) 4x4 matrix."""
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"a 4x4 matrix is needed, got shape {m.shape}")
    return Gf.Matrix4d(m.T.tolist())


def numpy_matrix(matrix: Gf.Matrix4d) -> np.ndarray:
    """numpy (column-vector) 4x4 float64 matrix of a Gf (row-vector) matrix."""
    return np.array(matrix, dtype=np.float64).T


def gf_matrix_array(matrices: ArrayLike) -> Vt.Matrix4dArray:
    """``Vt.Matrix4dArray`` of a ``(N, 4, 4)`` stack of numpy matrices."""
    m = np.asarray(matrices, dtype=np.float64)
    if m.ndim != 3 or m.shape[1:] != (4, 4):
        raise ValueError(f"a stack of 4x4 matrices is needed, got shape {m.shape}")
    return Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(m.transpose(0, 2, 1)))


def numpy_matrix_array(matrices: Vt.Matrix4dArray) -> np.ndarray:
    """``(N, 4, 4)`` numpy (column-vector) matrices of a ``Vt.Matrix4dArray``."""
    return np.array(matrices, dtype=np.float64).reshape(-1, 4, 4).transpose(0, 2, 1).copy()


def vec3d_array(points: ArrayLike) -> Vt.Vec3dArray:
    """``Vt.Vec3dArray`` (exact float64) of ``(..., 3)`` points, flattened in C order."""
    return Vt.Vec3dArray.FromNumpy(np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3)))


def vec3f_array(points: ArrayLike) -> Vt.Vec3fArray:
    """``Vt.Vec3fArray`` (float32, for geometry) of ``(..., 3)`` points, flattened in C order."""
    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(np.asarray(points, dtype=np.float32).reshape(-1, 3)))


def numpy_points(values) -> np.ndarray:
    """``(N, 3)`` float64 array of a Vt array of 3-vectors (an empty or missing value gives ``(0, 3)``)."""
    if values is None:
        return np.zeros((0, 3))
    return np.array(values, dtype=np.float64).reshape(-1, 3)


def quaternions_from_rotations(rotations: ArrayLike) -> np.ndarray:
    """Unit quaternions ``[x, y, z, w]`` (``w >= 0``) of column-vector rotation matrices.

    Vectorised Shepperd method: per matrix the largest of ``4 w^2, 4 x^2,
    4 y^2, 4 z^2`` (from the trace and the diagonal) is taken from the square
    root, the other components from off-diagonal sums, so no division is by a
    small number.

    Parameters
    ----------
    rotations : array-like, shape (..., 3, 3)

    Returns
    -------
    quaternions : ndarray, shape (..., 4), float64
    """
    r = np.asarray(rotations, dtype=np.float64)
    m00, m01, m02 = r[..., 0, 0], r[..., 0, 1], r[..., 0, 2]
    m10, m11, m12 = r[..., 1, 0], r[..., 1, 1], r[..., 1, 2]
    m20, m21, m22 = r[..., 2, 0], r[..., 2, 1], r[..., 2, 2]
    # Candidate (unnormalised) quaternions, each exact up to scale; candidate k
    # has the component 1 + (trace or diagonal term) on its largest entry.
    candidates = np.stack(
        [
            np.stack([m21 - m12, m02 - m20, m10 - m01, 1 + m00 + m11 + m22], axis=-1),
            np.stack([1 + m00 - m11 - m22, m01 + m10, m02 + m20, m21 - m12], axis=-1),
            np.stack([m01 + m10, 1 - m00 + m11 - m22, m12 + m21, m02 - m20], axis=-1),
            np.stack([m02 + m20, m12 + m21, 1 - m00 - m11 + m22, m10 - m01], axis=-1),
        ],
        axis=-2,
    )
    pivots = np.stack([m00 + m11 + m22, m00, m11, m22], axis=-1)
    best = np.argmax(pivots, axis=-1)[..., None, None]
    q = np.take_along_axis(candidates, best, axis=-2)[..., 0, :]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:] < 0, -q, q)


def joint_components(transforms: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Translations and rotations of rigid column-vector transforms, as UsdSkel stores them.

    Parameters
    ----------
    transforms : array-like, shape (..., 4, 4)
        Rigid transforms (no scale or shear).

    Returns
    -------
    translations : ndarray, shape (..., 3), float32
    rotations : ndarray, shape (..., 4), float32
        ``[x, y, z, w]``, the layout of ``Vt.QuatfArray.FromNumpy``.
    """
    m = np.asarray(transforms, dtype=np.float64)
    translations = m[..., :3, 3].astype(np.float32)
    rotations = quaternions_from_rotations(m[..., :3, :3]).astype(np.float32)
    return translations, rotations
