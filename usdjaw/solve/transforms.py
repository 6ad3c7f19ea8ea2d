"""Rigid transforms and the traditional jaw rig of paper Eq. 1.

Rotations themselves (axis angles, Euler XYZ, quaternions) are in
:mod:`usdjaw.solve.rotations`.

Conventions (docs/conventions.md#matrices): 4x4 float64 matrices, column vectors,
``p' = J @ [p, 1]``; rig parameters ``Theta = [phi_x, phi_y, phi_z, t_x, t_y,
t_z]`` in radians and millimetres with ``J = C Rx Ry Rz T(t) C^-1``.
Every function accepts a single matrix or a stack ``(..., 4, 4)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from usdjaw.solve.rotations import euler_xyz_from_matrix, matrix_from_euler_xyz

__all__ = [
    "RIGID_TOLERANCE",
    "check_transforms",
    "check_points",
    "rigidity_error",
    "rigid_from_rotation_translation",
    "invert_rigid",
    "transform_points",
    "matrix_from_rig_params",
    "rig_params_from_matrix",
]

#: Largest deviation of ``R^T R`` from identity, or of the bottom row from
#: ``[0, 0, 0, 1]``, that still counts as rigid. Capture noise is far below it;
#: a scale or shear that a rig cannot represent is far above it.
RIGID_TOLERANCE = 1e-5


def check_transforms(transforms: ArrayLike, name: str = "transforms") -> np.ndarray:
    """Coerce to float64 and check the shape ``(4, 4)`` or ``(F, 4, 4)``.

    Parameters
    ----------
    transforms : array-like, shape (4, 4) or (F, 4, 4)
    name : str
        What the array is, for the error message.

    Returns
    -------
    transforms : ndarray, shape (4, 4) or (F, 4, 4), float64

    Raises
    ------
    ValueError
        On a wrong shape or a non-finite entry.
    """
    arr = np.asarray(transforms, dtype=np.float64)
    if arr.ndim not in (2, 3) or arr.shape[-2:] != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4) or (F, 4, 4), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite entries")
    return arr


def check_points(points: ArrayLike, name: str = "points") -> np.ndarray:
    """Coerce to float64 and check the shape ``(3,)`` or ``(N, 3)``.

    Parameters
    ----------
    points : array-like, shape (3,) or (N, 3)
    name : str

    Returns
    -------
    points : ndarray, shape (3,) or (N, 3), float64
    """
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim not in (1, 2) or arr.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (3,) or (N, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite entries")
    return arr


def rigidity_error(transforms: ArrayLike) -> np.ndarray:
    """How far each matrix is from a proper rigid transform.

    Parameters
    ----------
    transforms : array-like, shape (4, 4) or (F, 4, 4)

    Returns
    -------
    error : ndarray, shape () or (F,)
        Max of ``|R^T R - I|``, ``|det R - 1|`` and the bottom row's deviation
        from ``[0, 0, 0, 1]``.
    """
    arr = np.asarray(transforms, dtype=np.float64)
    rot = arr[..., :3, :3]
    gram = np.swapaxes(rot, -1, -2) @ rot - np.eye(3)
    ortho = np.abs(gram).max(axis=(-1, -2))
    det = np.abs(np.linalg.det(rot) - 1.0)
    bottom = np.abs(arr[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=-1)
    return np.maximum(np.maximum(ortho, det), bottom)


def rigid_from_rotation_translation(rotation: ArrayLike, translation: ArrayLike) -> np.ndarray:
    """Assemble ``[[R, t], [0, 1]]``.

    Parameters
    ----------
    rotation : array-like, shape (..., 3, 3)
    translation : array-like, shape (..., 3)

    Returns
    -------
    transform : ndarray, shape (..., 4, 4)
    """
    r = np.asarray(rotation, dtype=np.float64)
    t = np.asarray(translation, dtype=np.float64)
    shape = np.broadcast_shapes(r.shape[:-2], t.shape[:-1])
    out = np.zeros(shape + (4, 4))
    out[..., :3, :3] = r
    out[..., :3, 3] = t
    out[..., 3, 3] = 1.0
    return out


def invert_rigid(transforms: ArrayLike) -> np.ndarray:
    """Inverse of rigid transforms, ``[[R^T, -R^T t], [0, 1]]``.

    Parameters
    ----------
    transforms : array-like, shape (..., 4, 4)

    Returns
    -------
    inverse : ndarray, shape (..., 4, 4)
    """
    arr = np.asarray(transforms, dtype=np.float64)
    rt = np.swapaxes(arr[..., :3, :3], -1, -2)
    t = -(rt @ arr[..., :3, 3, None])[..., 0]
    return rigid_from_rotation_translation(rt, t)


def transform_points(transforms: ArrayLike, points: ArrayLike) -> np.ndarray:
    """Apply transforms to points, ``p' = R p + t``.

    Parameters
    ----------
    transforms : array-like, shape (4, 4) or (F, 4, 4)
    points : array-like, shape (3,) or (N, 3)

    Returns
    -------
    moved : ndarray
        Shape ``transforms.shape[:-2] + points.shape``.
    """
    arr = np.asarray(transforms, dtype=np.float64)
    pts = np.asarray(points, dtype=np.float64)
    flat = pts.reshape(-1, 3)
    moved = np.einsum("...ij,nj->...ni", arr[..., :3, :3], flat) + arr[..., None, :3, 3]
    return moved.reshape(arr.shape[:-2] + pts.shape)


def matrix_from_rig_params(params: ArrayLike, frame: ArrayLike) -> np.ndarray:
    """Paper Eq. 1: ``J = C Rx(phi_x) Ry(phi_y) Rz(phi_z) T(t) C^-1``.

    Parameters
    ----------
    params : array-like, shape (6,) or (F, 6)
        ``[phi_x, phi_y, phi_z, t_x, t_y, t_z]``, radians and mm.
    frame : array-like, shape (4, 4)
        The jaw frame C in skull space.

    Returns
    -------
    poses : ndarray, shape (4, 4) or (F, 4, 4)
    """
    theta = np.asarray(params, dtype=np.float64)
    if theta.shape[-1] != 6 or theta.ndim > 2:
        raise ValueError(f"params must have shape (6,) or (F, 6), got {theta.shape}")
    c = np.asarray(frame, dtype=np.float64)
    rot = matrix_from_euler_xyz(theta[..., :3])
    local = rigid_from_rotation_translation(rot, (rot @ theta[..., 3:, None])[..., 0])
    return c @ local @ invert_rigid(c)


def rig_params_from_matrix(poses: ArrayLike, frame: ArrayLike) -> np.ndarray:
    """Exact inverse of :func:`matrix_from_rig_params` (the 6-DOF rig).

    Parameters
    ----------
    poses : array-like, shape (4, 4) or (F, 4, 4)
    frame : array-like, shape (4, 4)

    Returns
    -------
    params : ndarray, shape (6,) or (F, 6)
    """
    c = np.asarray(frame, dtype=np.float64)
    local = invert_rigid(c) @ np.asarray(poses, dtype=np.float64) @ c
    rot = local[..., :3, :3]
    angles = euler_xyz_from_matrix(rot)
    # The local translation is R t, so t = R^T b.
    t = (np.swapaxes(rot, -1, -2) @ local[..., :3, 3, None])[..., 0]
    return np.concatenate([angles, t], axis=-1)
