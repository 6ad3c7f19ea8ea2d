"""Projection with analytic Jacobians, per-point robust residuals, and pose helpers.

The Ceres problems of calibration and tracking use one Python cost function
per (camera, object) observation that evaluates all of its points in one
vectorized call: pyceres calls a Python cost function once per residual block
with the GIL held, so per-point blocks would cost a Python call per corner.
The price is that a Ceres loss function would act on the whole block; the
robust loss is therefore applied per point inside the block
(:func:`robustify`), with its exact Jacobian.

Jacobians come from ``cv2.projectPoints`` (camera pose, intrinsics,
distortion) and ``cv2.Rodrigues`` (object rotation).
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "CAMERA_BLOCK",
    "camera_block",
    "camera_from_block",
    "pose_block",
    "matrix_from_block",
    "project",
    "project_points",
    "project_object",
    "ObjectProjection",
    "object_point_jacobian",
    "robustify",
    "average_poses",
    "pose_difference",
]

#: Camera parameter block layout: rvec (3), t (3), fx, fy, cx, cy, k1, k2, p1, p2, k3 —
#: the column order of ``cv2.projectPoints``' Jacobian.
CAMERA_BLOCK = 15


def camera_block(K: np.ndarray, dist: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Pack a camera into a parameter block, shape (15,)."""
    d = np.zeros(5)
    dd = np.asarray(dist, float).ravel()[:5]
    d[: len(dd)] = dd
    rvec = cv2.Rodrigues(np.asarray(R, float))[0].ravel()
    return np.concatenate([rvec, np.asarray(t, float).ravel(), [K[0, 0], K[1, 1], K[0, 2], K[1, 2]], d])


def camera_from_block(block: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Unpack a camera block into ``K (3,3), dist (5,), R (3,3), t (3,)``."""
    K = np.array([[block[6], 0.0, block[8]], [0.0, block[7], block[9]], [0.0, 0.0, 1.0]])
    return K, block[10:15].copy(), cv2.Rodrigues(block[:3])[0], block[3:6].copy()


def pose_block(T: np.ndarray) -> np.ndarray:
    """Pack a rigid 4x4 into ``[rvec, t]``, shape (6,)."""
    return np.concatenate([cv2.Rodrigues(np.asarray(T[:3, :3], float))[0].ravel(), T[:3, 3]])


def matrix_from_block(block: np.ndarray) -> np.ndarray:
    """Unpack ``[rvec, t]`` into a 4x4."""
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(block[:3], float))[0]
    T[:3, 3] = block[3:6]
    return T


def project(points: np.ndarray, cam: np.ndarray, jacobian: bool = False):
    """Project world points through a camera block.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        World, mm.
    cam : ndarray, shape (15,)
    jacobian : bool

    Returns
    -------
    uv : ndarray, shape (N, 2)
    d_cam : ndarray, shape (N, 2, 15)
        Only with ``jacobian``: derivative by the camera block.
    d_points : ndarray, shape (N, 2, 3)
        Only with ``jacobian``: derivative by the world points.
    """
    K = np.array([[cam[6], 0.0, cam[8]], [0.0, cam[7], cam[9]], [0.0, 0.0, 1.0]])
    uv, jac = cv2.projectPoints(np.ascontiguousarray(points, np.float64), cam[:3], cam[3:6], K, cam[10:15])
    uv = uv.reshape(-1, 2)
    if not jacobian:
        return uv
    n = len(uv)
    d_cam = jac.reshape(n, 2, CAMERA_BLOCK)
    # x_cam = R x_world + t, so d uv / d x_world = (d uv / d t) R.
    d_points = d_cam[:, :, 3:6] @ cv2.Rodrigues(cam[:3])[0]
    return uv, d_cam, d_points


def project_points(points: np.ndarray, cam: np.ndarray, jacobian: bool = False):
    """Project world points through a fixed camera, with the derivative by the points only.

    The same model as ``cv2.projectPoints`` (pinhole, k1, k2, p1, p2, k3),
    written out so tracking, where cameras are fixed, does not pay for the
    15-column camera Jacobian.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    cam : ndarray, shape (15,)
    jacobian : bool

    Returns
    -------
    uv : ndarray, shape (N, 2)
    d_points : ndarray, shape (N, 2, 3)
        Only with ``jacobian``.
    """
    R = cv2.Rodrigues(cam[:3])[0]
    xc = points @ R.T + cam[3:6]
    iz = 1.0 / xc[:, 2]
    x, y = xc[:, 0] * iz, xc[:, 1] * iz
    uv, (duu, duv, dvu, dvv) = _distort(x, y, cam, jacobian)
    if not jacobian:
        return uv
    D = np.empty((len(x), 2, 2))
    D[:, 0, 0], D[:, 0, 1], D[:, 1, 0], D[:, 1, 1] = duu, duv, dvu, dvv
    # d (x, y) / d x_cam, then d x_cam / d x_world = R.
    P = np.zeros((len(x), 2, 3))
    P[:, 0, 0] = P[:, 1, 1] = iz
    P[:, 0, 2] = -x * iz
    P[:, 1, 2] = -y * iz
    return uv, D @ P @ R


def _distort(x: np.ndarray, y: np.ndarray, cam: np.ndarray, jacobian: bool):
    """Pixels (N, 2) of normalised image points (pinhole, k1, k2, p1, p2, k3), and ``d (u, v) / d (x, y)``.

    The derivative comes as its four entries ``(du/dx, du/dy, dv/dx, dv/dy)``, each (N,), or Nones.
    """
    k1, k2, p1, p2, k3 = cam[10:15]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    uv = np.stack([cam[6] * xd + cam[8], cam[7] * yd + cam[9]], 1)
    if not jacobian:
        return uv, (None,) * 4
    d_radial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
    b = 2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y
    return uv, (
        cam[6] * (radial + 2.0 * x * x * d_radial + 2.0 * p1 * y + 6.0 * p2 * x),
        cam[6] * b,
        cam[7] * b,
        cam[7] * (radial + 2.0 * y * y * d_radial + 6.0 * p1 * y + 2.0 * p2 * x),
    )


class ObjectProjection:
    """Image points of an object's points at a pose, and the pull-back of image gradients onto the pose.

    What the photometric cost needs: ``g @ d uv / d pose`` for one image
    gradient ``g`` per point, without the (N, 2, 3) and (N, 3, 6) Jacobian
    tensors (the chain is contracted from the image side, point by point).
    """

    def __init__(self, pose: np.ndarray, local: np.ndarray, cam: np.ndarray) -> None:
        rot, self._d_rot = cv2.Rodrigues(np.asarray(pose[:3], np.float64))
        self._local = local
        self._r_cam = cv2.Rodrigues(cam[:3])[0]
        # World to camera in one step: x_cam = (R_cam R) local + (R_cam t + t_cam).
        xc = local @ (self._r_cam @ rot).T + (self._r_cam @ pose[3:6] + cam[3:6])
        self._iz = 1.0 / xc[:, 2]
        x, y = xc[:, 0] * self._iz, xc[:, 1] * self._iz
        self.uv, (self._duu, self._duv, self._dvu, self._dvv) = _distort(x, y, cam, True)
        self._x, self._y = x, y

    def pull(self, gradient: np.ndarray) -> np.ndarray:
        """``gradient @ d uv / d pose`` (N, 6) for image gradients (N, 2); pose = [rvec, t] as in pose_block."""
        gu, gv = gradient[:, 0], gradient[:, 1]
        gx = gu * self._duu + gv * self._dvu
        gy = gu * self._duv + gv * self._dvv
        iz = self._iz
        h_cam = np.stack([gx * iz, gy * iz, -(gx * self._x + gy * self._y) * iz], 1)
        h = h_cam @ self._r_cam  # d / d world point
        out = np.empty((len(h), 6))
        # cv2.Rodrigues' Jacobian: dR[k, 3a + b] = d R_ab / d r_k, so d/dr_k = sum_ab h_a dR_kab local_b.
        out[:, :3] = (h[:, :, None] * self._local[:, None, :]).reshape(-1, 9) @ self._d_rot.T
        out[:, 3:] = h
        return out


def project_object(pose: np.ndarray, local: np.ndarray, cam: np.ndarray) -> ObjectProjection:
    """:class:`ObjectProjection` of points ``local`` (N, 3) of an object at ``pose`` through camera ``cam``."""
    return ObjectProjection(pose, local, cam)


def object_point_jacobian(pose: np.ndarray, local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points of an object at ``pose = [rvec, t]`` and their derivative by the pose.

    Parameters
    ----------
    pose : ndarray, shape (6,)
    local : ndarray, shape (N, 3)

    Returns
    -------
    world : ndarray, shape (N, 3)
    d_pose : ndarray, shape (N, 3, 6)
    """
    R, dR = cv2.Rodrigues(np.asarray(pose[:3], np.float64))
    world = local @ R.T + pose[3:6]
    # cv2.Rodrigues' Jacobian: dR[k, 3a + b] = d R_ab / d r_k.
    d_rot = np.einsum("kab,nb->nak", dR.reshape(3, 3, 3), local)
    d_pose = np.concatenate([d_rot, np.broadcast_to(np.eye(3), (len(local), 3, 3))], axis=2)
    return world, d_pose


def robustify(e: np.ndarray, J: np.ndarray | None, k: float) -> tuple[np.ndarray, np.ndarray | None]:
    """Per-point Huber loss as a rescaled residual, with its exact Jacobian.

    With ``s = |e_i|^2`` and Huber ``rho(s) = s`` (``s <= k^2``) or
    ``2 k sqrt(s) - k^2``, the point's residual becomes ``w e_i`` with
    ``w = sqrt(rho(s) / s)``, so its squared norm is ``rho(s)``.

    Parameters
    ----------
    e : ndarray, shape (N, D)
    J : ndarray, shape (N, D, P), optional
    k : float
        Huber threshold in residual units.

    Returns
    -------
    e_robust : ndarray, shape (N, D)
    J_robust : ndarray, shape (N, D, P) or None
    """
    s = np.einsum("nd,nd->n", e, e)
    out = s > k * k
    if not np.any(out):
        return e, J
    w = np.ones_like(s)
    dw_ds = np.zeros_like(s)
    so = s[out]
    root = np.sqrt(so)
    rho = 2.0 * k * root - k * k
    w[out] = np.sqrt(rho / so)
    # d w / d s = (rho' s - rho) / (2 s^2 w), rho' = k / sqrt(s).
    dw_ds[out] = (k * root - rho) / (2.0 * so * so * w[out])
    er = e * w[:, None]
    if J is None:
        return er, None
    grad_s = 2.0 * np.einsum("nd,ndp->np", e, J)
    Jr = J * w[:, None, None] + e[:, :, None] * (dw_ds[:, None] * grad_s)[:, None, :]
    return er, Jr


def average_poses(poses: np.ndarray) -> np.ndarray:
    """Mean of rigid transforms: chordal mean rotation (scipy) and mean translation.

    Parameters
    ----------
    poses : ndarray, shape (M, 4, 4)

    Returns
    -------
    mean : ndarray, shape (4, 4)
    """
    out = np.eye(4)
    out[:3, :3] = Rotation.from_matrix(poses[:, :3, :3]).mean().as_matrix()
    out[:3, 3] = poses[:, :3, 3].mean(0)
    return out


def pose_difference(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation (mm) and rotation (degrees) between stacks of rigid transforms.

    Parameters
    ----------
    a, b : ndarray, shape (..., 4, 4)

    Returns
    -------
    translation, rotation : ndarray, shape (...)
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    dt = np.linalg.norm(a[..., :3, 3] - b[..., :3, 3], axis=-1)
    dR = np.swapaxes(a[..., :3, :3], -1, -2) @ b[..., :3, :3]
    cos = np.clip((np.trace(dR, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    return dt, np.degrees(np.arccos(cos))
