"""Projection with analytic Jacobians, per-point robust residuals, and pose helpers.

The Ceres problems of calibration and tracking use one Python cost function
per observed object (calibration: per camera and board; tracking: per cube,
over all cameras, see :class:`ViewPoints`) that evaluates all of its points in
one vectorized call: pyceres calls a Python cost function once per residual
block with the GIL held, so per-point blocks would cost a Python call per
corner, and per-camera blocks a call per view.
The price is that a Ceres loss function would act on the whole block; the
robust loss is therefore applied per point inside the block
(:func:`robustify`), with its exact Jacobian.

:func:`average_poses` is :func:`usdjaw.solve.bones.average_poses`, re-exported.

Jacobians come from ``cv2.projectPoints`` (camera pose, intrinsics,
distortion) and ``cv2.Rodrigues`` (object rotation).
"""

from __future__ import annotations

import cv2
import numpy as np

from usdjaw.solve.bones import average_poses

__all__ = [
    "CAMERA_BLOCK",
    "camera_block",
    "camera_from_block",
    "pose_block",
    "matrix_from_block",
    "project_with_camera_jacobian",
    "project_with_point_jacobian",
    "project_with_pose_jacobian",
    "ObjectProjection",
    "ViewPoints",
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


def project_with_camera_jacobian(points: np.ndarray, cam: np.ndarray, jacobian: bool = False):
    """Project world points through a camera block, with the derivatives by the camera and by the points.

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


def project_with_point_jacobian(points: np.ndarray, cam: np.ndarray, jacobian: bool = False):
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
    uv, (duu, duv, dvu, dvv) = _distort(x, y, cam[6:15], jacobian)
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


def _distort(x: np.ndarray, y: np.ndarray, intrinsics, jacobian: bool):
    """Pixels (N, 2) of normalized image points (pinhole, k1, k2, p1, p2, k3), and ``d (u, v) / d (x, y)``.

    ``intrinsics`` are ``fx, fy, cx, cy, k1, k2, p1, p2, k3``, each a scalar
    or one value per point. The derivative comes as its four entries
    ``(du/dx, du/dy, dv/dx, dv/dy)``, each (N,), or Nones.
    """
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = intrinsics
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    uv = np.stack([fx * xd + cx, fy * yd + cy], 1)
    if not jacobian:
        return uv, (None,) * 4
    d_radial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
    b = 2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y
    return uv, (
        fx * (radial + 2.0 * x * x * d_radial + 2.0 * p1 * y + 6.0 * p2 * x),
        fx * b,
        fy * b,
        fy * (radial + 2.0 * y * y * d_radial + 6.0 * p1 * y + 2.0 * p2 * x),
    )


class ViewPoints:
    """Points seen through fixed cameras: which camera sees each point.

    Multi-view residuals evaluate all of an object's points in all cameras in
    one call; the points come grouped by camera (contiguous runs), so the
    rigid part is one matrix product per camera and the lens model runs once
    over all points with per-point intrinsics.

    Parameters
    ----------
    cams : ndarray, shape (V, 15) or (15,)
        Camera blocks.
    view : ndarray of int, shape (N,), optional
        Camera of each point, non-decreasing; all points in camera 0 when omitted.
    n : int, optional
        Number of points when ``view`` is omitted.
    dtype : numpy dtype, optional
        Precision of the per-point arithmetic (points given in another are
        converted). float32 halves the memory traffic where thousands of
        points are projected, and is exact to ~1e-4 pixel and ~3e-5 mm at
        capture distances.
    """

    def __init__(self, cams: np.ndarray, view: np.ndarray | None = None, n: int | None = None,
                 dtype: type = np.float64) -> None:
        cams = np.atleast_2d(np.asarray(cams, np.float64))
        self.dtype = np.dtype(dtype)
        view = np.zeros(n, int) if view is None else np.asarray(view, int)
        if len(view) and np.any(np.diff(view) < 0):
            raise ValueError("ViewPoints: points must be grouped by camera (non-decreasing view indices)")
        edges = np.flatnonzero(np.diff(view)) + 1
        starts, stops = np.r_[0, edges], np.r_[edges, len(view)]
        self.runs = [(slice(int(a), int(b)), cv2.Rodrigues(cams[view[a], :3])[0], cams[view[a], 3:6])
                     for a, b in zip(starts, stops) if b > a]
        used = np.unique(view)
        if len(used) == 1:  # scalars broadcast
            self.intrinsics = tuple(cams[used[0], 6:15].astype(self.dtype))
        else:  # one value per point
            self.intrinsics = tuple(cams[view, 6:15].T.astype(self.dtype))

    def camera_points(self, rot: np.ndarray, t: np.ndarray, local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Object points ``local`` (N, 3) at rotation ``rot``, translation ``t``, in their cameras' frames.

        Returns the camera-frame points (N, 3) and the same without the translations, ``R_cam rot local``.
        """
        local = np.asarray(local, self.dtype)
        xc, rotated = np.empty((len(local), 3), self.dtype), np.empty((len(local), 3), self.dtype)
        for run, r_cam, t_cam in self.runs:
            rotated[run] = local[run] @ (r_cam @ rot).T.astype(self.dtype)
            xc[run] = rotated[run] + (r_cam @ t + t_cam).astype(self.dtype)
        return xc, rotated

    def project(self, world: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of world points (N, 3), each in its own camera."""
        xc = self.camera_points(np.eye(3), np.zeros(3), world)[0]
        iz = 1.0 / xc[:, 2]
        return _distort(xc[:, 0] * iz, xc[:, 1] * iz, self.intrinsics, False)[0]


class ObjectProjection:
    """Image points of an object's points at a pose, and the pull-back of image gradients onto the pose.

    What the photometric and corner costs need: ``g @ d uv / d pose`` for one
    image gradient ``g`` per point, without (N, 2, 3) and (N, 3, 6) Jacobian
    tensors (the chain is contracted from the image side, point by point).
    """

    def __init__(self, pose: np.ndarray, local: np.ndarray, views: ViewPoints, derivatives: bool = True) -> None:
        rot, d_rot = cv2.Rodrigues(np.asarray(pose[:3], np.float64))
        # d (rot l) / d r_k = [j_k]x rot l for every l, with j_k = vee(dR_k rot^T): the rotation vector's
        # Jacobian, read off cv2.Rodrigues' derivative. Then g . d (rot l) / d r = ((rot l) x g) . j.
        skew = d_rot.reshape(3, 3, 3) @ rot.T
        self._jac_rot = np.stack([skew[:, 2, 1], skew[:, 0, 2], skew[:, 1, 0]], 1)  # row k = j_k
        self._views = views
        xc, self._rotated = views.camera_points(rot, np.asarray(pose[3:6], np.float64), local)
        self._iz = 1.0 / xc[:, 2]
        x, y = xc[:, 0] * self._iz, xc[:, 1] * self._iz
        # Without derivatives only ``uv`` is there (pull and jacobian need them).
        self.uv, (self._duu, self._duv, self._dvu, self._dvv) = _distort(x, y, views.intrinsics, derivatives)
        self._x, self._y = x, y

    def pull(self, gradient: np.ndarray) -> np.ndarray:
        """``gradient @ d uv / d pose`` (N, 6) for image gradients (N, 2); pose = [rvec, t] as in pose_block."""
        gu, gv = gradient[:, 0], gradient[:, 1]
        gx, gy = gu * self._duu + gv * self._dvu, gu * self._duv + gv * self._dvv
        return self._pull(gx[:, None], gy[:, None])[:, 0]

    def jacobian(self) -> np.ndarray:
        """``d uv / d pose``, shape (N, 2, 6)."""
        return self._pull(np.stack([self._duu, self._dvu], 1), np.stack([self._duv, self._dvv], 1))

    def _pull(self, gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
        """(N, m, 6) for m gradients per point by the normalized image point, ``gx``, ``gy`` (N, m)."""
        iz, x, y = self._iz[:, None], self._x[:, None], self._y[:, None]
        # The gradient by the camera-frame point, and (R_cam rot l) x it: both taken back to the world
        # by R_cam (cross products commute with rotations).
        hx, hy, hz = gx * iz, gy * iz, -(gx * x + gy * y) * iz
        wx, wy, wz = (self._rotated[:, i : i + 1] for i in range(3))
        both = np.stack([wy * hz - wz * hy, wz * hx - wx * hz, wx * hy - wy * hx, hx, hy, hz], 2)
        dtype = self._views.dtype
        out = np.empty(both.shape, dtype)
        for run, r_cam, _ in self._views.runs:
            # As 2-D (rows, 6) views: one matrix product per camera, not one per point.
            src, dst = both[run].reshape(-1, 6), out[run].reshape(-1, 6)
            dst[:, :3] = src[:, :3] @ (r_cam @ self._jac_rot.T).astype(dtype)
            dst[:, 3:] = src[:, 3:] @ r_cam.astype(dtype)
        return out


def project_with_pose_jacobian(pose: np.ndarray, local: np.ndarray, cam: np.ndarray | ViewPoints,
                               derivatives: bool = True) -> ObjectProjection:
    """:class:`ObjectProjection` (image points and their derivative by the object's pose) of points ``local`` (N, 3) of an object at ``pose`` through ``cam``.

    ``cam`` is one camera block (15,) or a :class:`ViewPoints` naming each point's camera;
    ``derivatives=False`` when only the image points are wanted.
    """
    views = cam if isinstance(cam, ViewPoints) else ViewPoints(cam, n=len(local))
    return ObjectProjection(pose, local, views, derivatives)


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
    s = np.sum(e * e, axis=1)
    out = np.flatnonzero(s > k * k)
    if not len(out):
        return e, J
    # Only the outliers change (usually few): w and the Jacobian are computed for those rows alone.
    so, eo = s[out], e[out]
    root = np.sqrt(so)
    rho = 2.0 * k * root - k * k
    w = np.sqrt(rho / so)
    er = e.copy()
    er[out] = eo * w[:, None]
    if J is None:
        return er, None
    # d w / d s = (rho' s - rho) / (2 s^2 w), rho' = k / sqrt(s).
    dw_ds = (k * root - rho) / (2.0 * so * so * w)
    Jo = J[out]
    grad_s = 2.0 * np.sum(eo[:, :, None] * Jo, axis=1)
    Jr = J.copy()
    Jr[out] = Jo * w[:, None, None] + eo[:, :, None] * (dw_ds[:, None] * grad_s)[:, None, :]
    return er, Jr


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
