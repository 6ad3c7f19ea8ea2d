"""usdjaw's calibration held against a peer: OpenCV 5's multi-view calibration on the same ChArUco corners.

``benchmarks/calibration.py`` and the tests use it (docs/design-notes.md#camera-calibration).
:func:`opencv_multiview` hands the corners :func:`usdjaw.capture.calibrate.detect_views`
found to ``cv2.calibrateMultiview``, with the same lens model as usdjaw's
(radial k1, k2; tangential and k3 fixed at 0). It is given the views in which
a camera found the whole board: the tutorial's way of passing a partial
ChArUco view (the missing corners at (-1, -1)) makes OpenCV 5.1 take those
points as observations (its intrinsics step warns of an RMSE over 15 px and
the rig comes out hundreds of mm off), while on whole-board views it is at
its best. On the synthetic views about 90 % of the camera-view pairs show the
whole board. :func:`rig_reprojection_rms` scores any set of
cameras the same way: each board view's pose fitted to all the cameras that
saw it, with the cameras held fixed, and the RMS of every corner's
reprojection error, so neither calibrator is scored by its own residual.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.optimize import least_squares

from usdjaw.capture.calibrate import BoardViews
from usdjaw.capture.markers import BoardSpec
from usdjaw.capture.rig_layout import Camera
from usdjaw.errors import CaptureError

__all__ = ["opencv_multiview", "rig_reprojection_rms"]


def opencv_multiview(views: BoardViews, spec: BoardSpec) -> list[Camera]:
    """Calibrate every camera with ``cv2.calibrateMultiview`` (OpenCV >= 5) from usdjaw's board corners.

    Returns
    -------
    cameras : list of Camera
        Sorted by name; world = the first camera's frame, as usdjaw's.

    Raises
    ------
    CaptureError
        OpenCV without the multi-view calibration, or its failure (with OpenCV's message).
    """
    if not hasattr(cv2, "calibrateMultiview"):
        raise CaptureError(f"OpenCV {cv2.__version__} has no calibrateMultiview (OpenCV 5 has it)")
    chess = spec.board().getChessboardCorners().astype(np.float32)
    names = sorted(views.detections)
    frames = sorted({v for d in views.detections.values() for v in d})
    image_points, mask = [], np.zeros((len(names), len(frames)), np.uint8)
    for i, cam in enumerate(names):
        per_frame = []
        for j, v in enumerate(frames):
            pts = np.full((len(chess), 2), -1.0, np.float32)
            ids, corners = views.detections[cam].get(v, (np.zeros(0, int), None))
            if len(ids) == len(chess):
                pts[ids] = corners
                mask[i, j] = 1
            per_frame.append(pts)
        image_points.append(per_frame)
    sizes = [tuple(int(s) for s in views.sizes[c]) for c in names]
    flags = np.full((len(names), 1), cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST, np.int32)
    # calibrateMultiview normalises the board by its squared size (OpenCV 5.1), so a board in millimetres
    # shrinks below its collinearity guard ("Pattern points are collinear!"): it gets metres, and the
    # translations come back in metres.
    try:
        _, Ks, dists, Rs, Ts = cv2.calibrateMultiview(
            [chess / 1000.0] * len(frames), image_points, sizes, mask, np.zeros((len(names), 1), np.uint8),
            None, None, None, None, flagsForIntrinsics=flags)
    except cv2.error as exc:
        raise CaptureError(f"{views.source}: cv2.calibrateMultiview failed: {str(exc).strip()}") from None
    cams = []
    for cam, size, K, dist, R, t in zip(names, sizes, Ks, dists, Rs, Ts):
        R = np.asarray(R, float)
        if R.shape != (3, 3):
            R = cv2.Rodrigues(R)[0]
        d = np.zeros(5)
        d[: min(5, np.size(dist))] = np.asarray(dist, float).ravel()[:5]
        cams.append(Camera(cam, size[0], size[1], np.asarray(K, float), d, R, 1000.0 * np.asarray(t, float).ravel()))
    return cams


def rig_reprojection_rms(cameras: list[Camera], views: BoardViews, spec: BoardSpec) -> float:
    """RMS reprojection (px) of every board corner, each view's board pose fitted with the cameras held.

    Parameters
    ----------
    cameras : list of Camera
    views : BoardViews
    spec : BoardSpec

    Returns
    -------
    rms : float
        Over every corner of every view seen by at least one of ``cameras``.
    """
    chess = spec.board().getChessboardCorners().astype(np.float64)
    by_name = {c.name: c for c in cameras}
    frames = sorted({v for d in views.detections.values() for v in d})
    squared, count = 0.0, 0
    for v in frames:
        seen = [(by_name[c], *d[v]) for c, d in views.detections.items() if v in d and c in by_name]
        if not seen:
            continue
        best = max(seen, key=lambda s: len(s[1]))
        ok, rvec, tvec = cv2.solvePnP(chess[best[1]], best[2], best[0].K, best[0].dist)
        R0 = cv2.Rodrigues(rvec)[0]
        # Board pose in the world from the best camera's view: world = R_c^T (x_cam - t_c).
        R = best[0].R.T @ R0
        t = best[0].R.T @ (tvec.ravel() - best[0].t)

        def residuals(x, seen=seen):
            Rb = cv2.Rodrigues(x[:3])[0]
            out = []
            for cam, ids, pts in seen:
                world = chess[ids] @ Rb.T + x[3:]
                rc, _ = cv2.Rodrigues(cam.R)
                uv, _ = cv2.projectPoints(world, rc, cam.t, cam.K, cam.dist)
                out.append((uv.reshape(-1, 2) - pts).ravel())
            return np.concatenate(out)

        fit = least_squares(residuals, np.r_[cv2.Rodrigues(R)[0].ravel(), t], method="lm")
        squared += float(fit.fun @ fit.fun)
        count += len(fit.fun) // 2
    return float(np.sqrt(squared / max(count, 1)))
