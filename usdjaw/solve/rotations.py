"""Rotations: the one place the project builds, converts and differentiates them.

Conventions: active rotations of column vectors, ``v' = R @ v``; matrices
are float64 ``(..., 3, 3)``; a compact axis-angle (rotation vector) is
``angle * unit_axis``, shape ``(..., 3)``; quaternions are scalar first,
``(w, x, y, z)``, shape ``(..., 4)`` (scipy's :class:`Rotation` wants
``(x, y, z, w)``; the conversion happens here only). Euler angles are the
intrinsic ``Rx(a) @ Ry(b) @ Rz(c)`` of paper Eq. 1. Names follow
pytransform3d: ``x_from_y`` converts a ``y`` into an ``x``.

Where scipy's :class:`~scipy.spatial.transform.Rotation` does the job (rotation
vectors, quaternion to rotation vector) it is used; the closed forms kept
here are the ones the solvers call per residual evaluation, where a scipy
object costs more than the arithmetic, or whose last bits the fitted rigs
and golden layers depend on.

Functions that are called once per Ceres residual evaluation
(:func:`matrix_from_quaternion`, :func:`quaternion_rotation_jacobian`,
:func:`cross_product_matrix` of one vector, :func:`cross_with_rows`) do not
validate their inputs: the cost functions hand them well-formed arrays and
a check would cost as much as the arithmetic.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

__all__ = [
    "check_matrix",
    "check_compact_axis_angle",
    "check_quaternion",
    "cross_product_matrix",
    "cross_with_rows",
    "matrix_from_angle",
    "matrix_from_euler_xyz",
    "euler_xyz_from_matrix",
    "matrix_and_derivatives_from_euler_xyz",
    "matrix_from_axis_angle",
    "matrix_from_vector_pair",
    "matrix_from_compact_axis_angle",
    "matrix_from_quaternion",
    "compact_axis_angle_from_quaternion",
    "quaternion_rotation_jacobian",
]


# --------------------------------------------------------------------------- validators
def _check_last_axes(value: ArrayLike, tail: tuple[int, ...], name: str, spelled: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim < len(tail) or arr.shape[arr.ndim - len(tail):] != tail:
        raise ValueError(f"{name} must have shape {spelled}, got {arr.shape}; pass an array of that shape")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite entries; pass finite numbers")
    return arr


def check_matrix(rotation: ArrayLike, name: str = "rotation", tolerance: float | None = None) -> np.ndarray:
    """Coerce to float64 and check the shape ``(..., 3, 3)``.

    Parameters
    ----------
    rotation : array-like, shape (..., 3, 3)
    name : str
        What the array is, for the error message.
    tolerance : float, optional
        When given, also require ``|R^T R - I| <= tolerance`` and
        ``|det R - 1| <= tolerance`` for every matrix.

    Returns
    -------
    rotation : ndarray, shape (..., 3, 3), float64

    Raises
    ------
    ValueError
        On a wrong shape, a non-finite entry, or (with ``tolerance``) a
        matrix that is not a proper rotation.
    """
    arr = _check_last_axes(rotation, (3, 3), name, "(..., 3, 3)")
    if tolerance is not None:
        gram = np.abs(np.swapaxes(arr, -1, -2) @ arr - np.eye(3)).max(initial=0.0)
        det = np.abs(np.linalg.det(arr) - 1.0).max(initial=0.0)
        if max(gram, det) > tolerance:
            raise ValueError(
                f"{name} of shape {arr.shape} is not a rotation: |R^T R - I| = {gram:.3g}, "
                f"|det R - 1| = {det:.3g} (tolerance {tolerance:.3g}); pass orthonormal matrices with det +1"
            )
    return arr


def check_compact_axis_angle(rotvec: ArrayLike, name: str = "rotvec") -> np.ndarray:
    """Coerce to float64 and check the shape ``(..., 3)`` of rotation vectors.

    Parameters
    ----------
    rotvec : array-like, shape (..., 3)
        ``angle * unit_axis``, radians.
    name : str

    Returns
    -------
    rotvec : ndarray, shape (..., 3), float64
    """
    return _check_last_axes(rotvec, (3,), name, "(..., 3)")


def check_quaternion(quaternion: ArrayLike, name: str = "quaternion") -> np.ndarray:
    """Coerce to float64 and check the shape ``(..., 4)`` and a nonzero norm.

    Parameters
    ----------
    quaternion : array-like, shape (..., 4)
        ``(w, x, y, z)``; need not be unit.
    name : str

    Returns
    -------
    quaternion : ndarray, shape (..., 4), float64
    """
    arr = _check_last_axes(quaternion, (4,), name, "(..., 4) as (w, x, y, z)")
    if np.any(np.linalg.norm(arr, axis=-1) == 0.0):
        raise ValueError(f"{name} of shape {arr.shape} has a zero quaternion; pass nonzero (w, x, y, z)")
    return arr


# --------------------------------------------------------------------------- cross products
def cross_product_matrix(v: ArrayLike) -> np.ndarray:
    """``[v]_x`` with ``[v]_x @ w == v x w``.

    Parameters
    ----------
    v : array-like, shape (..., 3)

    Returns
    -------
    matrix : ndarray, shape (..., 3, 3)
    """
    v = np.asarray(v, dtype=np.float64)
    if v.ndim == 1:
        # One vector, as the retarget cost functions ask per evaluation: a
        # literal is about 3x faster than filling a zeros array.
        return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    k = np.zeros(v.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return k


def cross_with_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b_i`` of one vector with every row of ``b``.

    Cheaper than ``np.cross`` on the tiny arrays of one residual evaluation.

    Parameters
    ----------
    a : ndarray, shape (3,)
    b : ndarray, shape (n, 3)

    Returns
    -------
    cross : ndarray, shape (n, 3)
    """
    return np.stack([a[1] * b[:, 2] - a[2] * b[:, 1], a[2] * b[:, 0] - a[0] * b[:, 2], a[0] * b[:, 1] - a[1] * b[:, 0]], 1)


# --------------------------------------------------------------------------- angles about axes, Euler XYZ
def matrix_from_angle(basis: int, angle: ArrayLike) -> np.ndarray:
    """Right-handed rotation about coordinate axis ``basis`` (0 x, 1 y, 2 z).

    Parameters
    ----------
    basis : {0, 1, 2}
    angle : array-like, shape (...,)
        Radians.

    Returns
    -------
    rotation : ndarray, shape (..., 3, 3)
    """
    if basis not in (0, 1, 2):
        raise ValueError(f"basis must be 0 (x), 1 (y) or 2 (z), got {basis!r}")
    i, j = ((1, 2), (2, 0), (0, 1))[basis]
    a = np.asarray(angle, dtype=np.float64)
    out = np.zeros(a.shape + (3, 3))
    c, s = np.cos(a), np.sin(a)
    out[..., basis, basis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


def matrix_from_euler_xyz(angles: ArrayLike) -> np.ndarray:
    """``Rx(a) @ Ry(b) @ Rz(c)``, the rotation order of paper Eq. 1.

    Parameters
    ----------
    angles : array-like, shape (..., 3)
        ``[phi_x, phi_y, phi_z]`` in radians.

    Returns
    -------
    rotation : ndarray, shape (..., 3, 3)
    """
    a = np.asarray(angles, dtype=np.float64)
    return matrix_from_angle(0, a[..., 0]) @ matrix_from_angle(1, a[..., 1]) @ matrix_from_angle(2, a[..., 2])


def euler_xyz_from_matrix(rotation: ArrayLike) -> np.ndarray:
    """Inverse of :func:`matrix_from_euler_xyz`, with ``phi_y`` in [-pi/2, pi/2].

    Parameters
    ----------
    rotation : array-like, shape (..., 3, 3)

    Returns
    -------
    angles : ndarray, shape (..., 3)
    """
    r = np.asarray(rotation, dtype=np.float64)
    phi_y = np.arcsin(np.clip(r[..., 0, 2], -1.0, 1.0))
    phi_x = np.arctan2(-r[..., 1, 2], r[..., 2, 2])
    phi_z = np.arctan2(-r[..., 0, 1], r[..., 0, 0])
    return np.stack([phi_x, phi_y, phi_z], axis=-1)


def matrix_and_derivatives_from_euler_xyz(angles: np.ndarray):
    """``A = Rx Ry Rz`` and its partial derivatives, in closed form.

    Written out entry by entry because numpy's batched 3x3 matmul is several
    times slower than elementwise arithmetic on (B,) arrays.

    Parameters
    ----------
    angles : ndarray, shape (B, 3)

    Returns
    -------
    rot : ndarray, shape (B, 3, 3)
    derivatives : tuple of three ndarrays, shape (B, 3, 3)
        d/dphi_x, d/dphi_y, d/dphi_z.
    """
    ca, cb, cc = np.cos(angles).T
    sa, sb, sc = np.sin(angles).T
    zero = np.zeros_like(ca)
    sbcc, sbsc = sb * cc, sb * sc

    def mat(*rows):
        out = np.empty((len(ca), 3, 3))
        for i, row in enumerate(rows):
            for j, entry in enumerate(row):
                out[:, i, j] = entry
        return out

    rot = mat(
        (cb * cc, -cb * sc, sb),
        (ca * sc + sa * sbcc, ca * cc - sa * sbsc, -sa * cb),
        (sa * sc - ca * sbcc, sa * cc + ca * sbsc, ca * cb),
    )
    d_x = mat(
        (zero, zero, zero),
        (-sa * sc + ca * sbcc, -sa * cc - ca * sbsc, -ca * cb),
        (ca * sc + sa * sbcc, ca * cc - sa * sbsc, -sa * cb),
    )
    d_y = mat(
        (-sbcc, sbsc, cb),
        (sa * cb * cc, -sa * cb * sc, sa * sb),
        (-ca * cb * cc, ca * cb * sc, -ca * sb),
    )
    d_z = mat(
        (-cb * sc, -cb * cc, zero),
        (ca * cc - sa * sbsc, -ca * sc - sa * sbcc, zero),
        (sa * cc + ca * sbsc, -sa * sc + ca * sbcc, zero),
    )
    return rot, (d_x, d_y, d_z)


# --------------------------------------------------------------------------- axis-angle
def matrix_from_axis_angle(axis: ArrayLike, angle: ArrayLike) -> np.ndarray:
    """Rodrigues' formula ``I + sin(a) K + (1 - cos(a)) K^2`` about one unit axis.

    Parameters
    ----------
    axis : array-like, shape (3,)
        Unit rotation axis (not normalised here).
    angle : array-like, shape (...,)
        Radians.

    Returns
    -------
    rotation : ndarray, shape (..., 3, 3)
    """
    k = cross_product_matrix(_check_last_axes(axis, (3,), "axis", "(3,)"))
    a = np.asarray(angle, dtype=np.float64)
    s, c = np.sin(a)[..., None, None], np.cos(a)[..., None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def matrix_from_vector_pair(start: ArrayLike, end: ArrayLike) -> np.ndarray:
    """The smallest rotation taking unit ``start`` onto unit ``end``.

    Rodrigues' form without trigonometry, ``I + K + K^2 / (1 + end . start)``
    with ``K = [start x end]_x``; undefined for opposite vectors.

    Parameters
    ----------
    start : array-like, shape (3,)
    end : array-like, shape (..., 3)

    Returns
    -------
    rotation : ndarray, shape (..., 3, 3)
    """
    a = _check_last_axes(start, (3,), "start", "(3,)")
    b = np.asarray(end, dtype=np.float64)
    k = cross_product_matrix(np.cross(a, b))
    return np.eye(3) + k + (k @ k) / (1.0 + b @ a)[..., None, None]


def matrix_from_compact_axis_angle(rotvec: ArrayLike) -> np.ndarray:
    """Rotation matrices from rotation vectors (scipy's :class:`Rotation`).

    Parameters
    ----------
    rotvec : array-like, shape (3,) or (N, 3)

    Returns
    -------
    rotation : ndarray, shape (3, 3) or (N, 3, 3)
    """
    return Rotation.from_rotvec(check_compact_axis_angle(rotvec)).as_matrix()


# --------------------------------------------------------------------------- quaternions (w, x, y, z)
def matrix_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of one quaternion, normalised first.

    Parameters
    ----------
    q : ndarray, shape (4,)
        ``(w, x, y, z)``, nonzero.

    Returns
    -------
    rotation : ndarray, shape (3, 3)
    """
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def compact_axis_angle_from_quaternion(q: ArrayLike) -> np.ndarray:
    """Rotation vectors of quaternions (scipy's :class:`Rotation`).

    Parameters
    ----------
    q : array-like, shape (4,) or (N, 4)
        ``(w, x, y, z)``, nonzero; normalised by scipy.

    Returns
    -------
    rotvec : ndarray, shape (3,) or (N, 3)
    """
    q = check_quaternion(q)
    return Rotation.from_quat(q[..., [1, 2, 3, 0]]).as_rotvec()


def quaternion_rotation_jacobian(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``d (R(q) v) / dq`` at a unit quaternion, from ``R v = v + 2w u x v + 2 u x (u x v)``.

    Parameters
    ----------
    q : ndarray, shape (4,)
        Unit ``(w, x, y, z)``.
    v : ndarray, shape (3,)

    Returns
    -------
    jacobian : ndarray, shape (3, 4)
    """
    w, u = q[0], q[1:]
    out = np.empty((3, 4))
    out[:, 0] = 2.0 * cross_with_rows(u, v[None])[0]
    out[:, 1:] = -2.0 * w * cross_product_matrix(v) + 2.0 * ((u @ v) * np.eye(3) + np.outer(u, v) - 2.0 * np.outer(v, u))
    return out
