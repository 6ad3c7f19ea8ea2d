"""Multi-camera calibration from ChArUco board views (docs/design-notes.md#camera-calibration).

1. ChArUco corners per image (``cv2.aruco.CharucoDetector``).
2. Intrinsics per camera (``cv2.calibrateCamera``; radial k1, k2; p1, p2, k3 fixed at 0).
3. Initial extrinsics by chaining board poses over co-visible views, breadth
   first from the first camera; the views must connect every camera.
4. One Ceres bundle adjustment of all cameras (pose, intrinsics, distortion)
   and board poses, per-point Huber loss, then rejection of outlying corners
   and a second solve.

Gauge: the world frame is the first camera's (sorted by name); its pose is
held fixed in the adjustment, the board's known square size fixes the scale.
"""

from __future__ import annotations

import os
from collections import deque
from dataclasses import dataclass, field

import cv2
import numpy as np
import pyceres

from usdjaw.capture.geometry import (
    camera_block,
    camera_from_block,
    matrix_from_block,
    object_point_jacobian,
    pose_block,
    project_with_camera_jacobian,
    robustify,
)
from usdjaw.capture.images import read_grey, scan_images
from usdjaw.capture.markers import BoardSpec
from usdjaw.capture.rig_layout import Camera
from usdjaw.errors import CaptureError
from usdjaw.progress import Progress, as_progress
from usdjaw.solve.ceres import run_solver
from usdjaw.solve.procrustes import kabsch

__all__ = ["BoardViews", "Calibration", "detect_board", "detect_views", "calibrate", "calibrate_views",
           "compare_cameras"]

#: Fewest ChArUco corners for a view to count (a homography plus redundancy).
MIN_CORNERS = 8
#: Fewest usable views for a camera's intrinsics.
MIN_VIEWS = 4


@dataclass
class Calibration:
    """Result of :func:`calibrate`.

    Attributes
    ----------
    cameras : list of Camera
        World = the first camera's frame.
    board_poses : dict of int -> ndarray, shape (4, 4)
        Board-to-world per view.
    rms : dict of str -> float
        RMS reprojection error per camera (pixels, inlier corners).
    corners : dict of str -> int
        Inlier corners per camera.
    rejected : int
        Corners rejected as outliers.
    problems : list of str
        Images that could not be used, and why.
    """

    cameras: list[Camera]
    board_poses: dict[int, np.ndarray]
    rms: dict[str, float]
    corners: dict[str, int]
    rejected: int
    problems: list[str] = field(default_factory=list)


def detect_board(detector: cv2.aruco.CharucoDetector, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ChArUco corners of one image.

    Returns
    -------
    ids : ndarray, shape (M,), int
    corners : ndarray, shape (M, 2), float64 pixels
    """
    corners, ids, _, _ = detector.detectBoard(image)
    if ids is None or len(ids) == 0:
        return np.zeros(0, int), np.zeros((0, 2))
    return ids.ravel().astype(int), corners.reshape(-1, 2).astype(np.float64)


class _BoardCost(pyceres.CostFunction):
    """Reprojection of one board view's corners into one camera: blocks (camera 15, board pose 6)."""

    def __init__(self, local: np.ndarray, observed: np.ndarray, huber_px: float) -> None:
        super().__init__()
        self.local = np.ascontiguousarray(local, np.float64)
        self.observed = observed
        self.k = huber_px
        self.set_num_residuals(2 * len(local))
        self.set_parameter_block_sizes([15, 6])

    def Evaluate(self, parameters, residuals, jacobians) -> bool:
        cam, pose = parameters
        want = jacobians is not None
        world, d_pose = object_point_jacobian(pose, self.local)
        if not want:
            e = project_with_camera_jacobian(world, cam) - self.observed
            residuals[:] = robustify(e, None, self.k)[0].ravel()
            return True
        uv, d_cam, d_pts = project_with_camera_jacobian(world, cam, jacobian=True)
        J = np.concatenate([d_cam, d_pts @ d_pose], axis=2)
        e, J = robustify(uv - self.observed, J, self.k)
        residuals[:] = e.ravel()
        if jacobians[0] is not None:
            jacobians[0][:] = J[:, :, :15].reshape(-1)
        if jacobians[1] is not None:
            jacobians[1][:] = J[:, :, 15:].reshape(-1)
        return True


@dataclass
class BoardViews:
    """ChArUco corners found in a folder of board views: what :func:`calibrate_views` calibrates from.

    Attributes
    ----------
    detections : dict of camera name -> dict of view -> (ids (M,), corners (M, 2) px)
        Views with at least :data:`MIN_CORNERS` corners; every camera of the folder has an entry.
    sizes : dict of camera name -> (width, height)
    problems : list of str
        Images that could not be used, and why.
    source : str
        The folder, for messages.
    """

    detections: dict[str, dict[int, tuple[np.ndarray, np.ndarray]]]
    sizes: dict[str, tuple[int, int]]
    problems: list[str]
    source: str

    def first(self, views: int) -> "BoardViews":
        """The same detections restricted to the ``views`` lowest view numbers (a smaller session)."""
        keep = set(sorted({v for d in self.detections.values() for v in d})[:views])
        cut = {c: {v: d for v, d in det.items() if v in keep} for c, det in self.detections.items()}
        return BoardViews(cut, dict(self.sizes), list(self.problems), self.source)


def detect_views(images: os.PathLike | str, spec: BoardSpec, progress: Progress | None = None) -> BoardViews:
    """Board corners of every image of ``DIR/<camera>/<view:06d>.png`` (task ``detect boards``)."""
    detections, sizes, problems = _detect_all(images, spec, progress)
    return BoardViews(detections, sizes, problems, str(images))


def _detect_all(images: os.PathLike | str, spec: BoardSpec, progress: Progress | None):
    """Board corners of every image: by camera and view, the image sizes, and the images skipped."""
    index = scan_images(images)
    detector = cv2.aruco.CharucoDetector(spec.board())
    detections: dict[str, dict[int, tuple[np.ndarray, np.ndarray]]] = {}
    sizes: dict[str, tuple[int, int]] = {}
    problems: list[str] = []
    jobs = [(cam, view, path) for cam, views in index.items() for view, path in views.items()]
    with as_progress(progress).task("detect boards", total=len(jobs), unit="image") as task:
        for cam, view, path in jobs:
            task.advance()
            img, problem = read_grey(path)
            if img is None:
                problems.append(f"camera {cam}, view {view}: {problem}; skipped")
                continue
            size = (img.shape[1], img.shape[0])
            if sizes.setdefault(cam, size) != size:
                problems.append(f"camera {cam}, view {view}: image size {size} differs from {sizes[cam]}; skipped")
                continue
            ids, pts = detect_board(detector, img)
            if len(ids) >= MIN_CORNERS:
                detections.setdefault(cam, {})[view] = (ids, pts)
    for cam in index:
        detections.setdefault(cam, {})
    return detections, sizes, problems


def _connect(names: list[str], views: dict[str, dict]) -> list[tuple[str, str, int]]:
    """Breadth-first spanning tree over co-visible views: (known camera, new camera, shared view)."""
    tree = []
    seen = {names[0]}
    queue = deque([names[0]])
    while queue:
        a = queue.popleft()
        for b in names:
            if b in seen:
                continue
            shared = set(views[a]) & set(views[b])
            if shared:
                # The view both see best gives the most reliable relative pose.
                v = max(shared, key=lambda s: min(len(views[a][s][0]), len(views[b][s][0])))
                tree.append((a, b, v))
                seen.add(b)
                queue.append(b)
    missing = [n for n in names if n not in seen]
    if missing:
        raise CaptureError(
            f"calibration views do not connect all cameras: {', '.join(missing)} share no board view "
            f"(>= {MIN_CORNERS} corners) with {names[0]}'s group; record views where the board is seen "
            "by one of these cameras and a connected one at the same time"
        )
    return tree


def calibrate(
    images: os.PathLike | str,
    spec: BoardSpec,
    *,
    huber_px: float = 1.0,
    reject_sigma: float = 5.0,
    progress: Progress | None = None,
) -> Calibration:
    """Calibrate every camera of an image folder of ChArUco views.

    Parameters
    ----------
    images : path
        ``DIR/<camera>/<view:06d>.png``; view numbers are shared: the same
        number in two cameras is the same board pose.
    spec : BoardSpec
    huber_px : float
        Huber threshold of the per-corner robust loss, pixels.
    reject_sigma : float
        After the first adjustment, corners farther than this many robust
        standard deviations (and at least 0.5 px) are dropped before the second.
    progress : Progress, optional
        Told of every image searched for the board (task ``detect boards``)
        and of every iteration of the bundle adjustments (``bundle
        adjustment``); a cancel stops the calibration as a Ctrl-C does.

    Returns
    -------
    Calibration

    Raises
    ------
    CaptureError
        A camera with too few usable views, or views that do not connect all cameras.
    FitError
        When Ceres finds no usable solution.
    KeyboardInterrupt
        After a Ctrl-C or a cancel, once the solver has stopped.
    """
    return calibrate_views(detect_views(images, spec, progress), spec, huber_px=huber_px,
                           reject_sigma=reject_sigma, progress=progress)


def calibrate_views(
    views: BoardViews,
    spec: BoardSpec,
    *,
    huber_px: float = 1.0,
    reject_sigma: float = 5.0,
    progress: Progress | None = None,
) -> Calibration:
    """Calibrate from board corners already found (:func:`detect_views`); options as :func:`calibrate`.

    Returns
    -------
    Calibration
    """
    detections, sizes, problems, images = views.detections, views.sizes, list(views.problems), views.source
    names = sorted(detections)
    board = spec.board()
    chess = board.getChessboardCorners().astype(np.float64)
    # Radial k1, k2 only: tangential terms trade off against the principal
    # point and are negligible for machine-vision lenses.
    flags = cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    intrinsics, local_poses = {}, {}
    for cam in names:
        views = detections[cam]
        if len(views) < MIN_VIEWS:
            raise CaptureError(
                f"camera {cam}: {len(views)} board views with >= {MIN_CORNERS} corners in {images}/{cam}; "
                f"need at least {MIN_VIEWS} — record more views where this camera sees the board"
            )
        order = sorted(views)
        obj = [chess[views[v][0]].astype(np.float32) for v in order]
        img = [views[v][1].astype(np.float32) for v in order]
        _, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, sizes[cam], None, None, flags=flags, criteria=criteria)
        intrinsics[cam] = (K, dist.ravel()[:5])
        local_poses[cam] = {v: matrix_from_block(np.r_[r.ravel(), t.ravel()]) for v, r, t in zip(order, rvecs, tvecs)}

    # Initial extrinsics: world = first camera; T_b = T_bv T_av^-1 T_a along the spanning tree.
    world_to_cam = {names[0]: np.eye(4)}
    for a, b, v in _connect(names, detections):
        world_to_cam[b] = local_poses[b][v] @ np.linalg.inv(local_poses[a][v]) @ world_to_cam[a]
    board_world = {}
    for v in sorted({v for cam in names for v in detections[cam]}):
        best = max((c for c in names if v in detections[c]), key=lambda c: len(detections[c][v][0]))
        board_world[v] = np.linalg.inv(world_to_cam[best]) @ local_poses[best][v]

    cam_blocks = {
        c: camera_block(intrinsics[c][0], intrinsics[c][1], world_to_cam[c][:3, :3], world_to_cam[c][:3, 3])
        for c in names
    }
    board_blocks = {v: pose_block(T) for v, T in board_world.items()}
    masks = {(c, v): np.ones(len(detections[c][v][0]), bool) for c in names for v in detections[c]}

    def adjust(what: str) -> None:
        problem = pyceres.Problem()
        for (c, v), keep in masks.items():
            ids, pts = detections[c][v]
            if keep.sum() < 4:
                continue
            cost = _BoardCost(chess[ids[keep]], pts[keep], huber_px)
            problem.add_residual_block(cost, None, [cam_blocks[c], board_blocks[v]])
        for i, c in enumerate(names):
            # p1, p2, k3 stay 0 (indices 12-14); the first camera's pose is the gauge.
            fixed = [0, 1, 2, 3, 4, 5, 12, 13, 14] if i == 0 else [12, 13, 14]
            problem.set_manifold(cam_blocks[c], pyceres.SubsetManifold(15, fixed))
        options = pyceres.SolverOptions()
        options.linear_solver_type = pyceres.LinearSolverType.DENSE_SCHUR
        options.max_num_iterations = 100
        options.function_tolerance = 1e-14
        options.parameter_tolerance = 1e-14
        options.gradient_tolerance = 1e-16
        run_solver(problem, options, what, progress)

    def errors() -> dict[tuple[str, int], np.ndarray]:
        out = {}
        for c, v in masks:
            ids, pts = detections[c][v]
            world = chess[ids] @ matrix_from_block(board_blocks[v])[:3, :3].T + board_blocks[v][3:]
            out[(c, v)] = np.linalg.norm(project_with_camera_jacobian(world, cam_blocks[c]) - pts, axis=1)
        return out

    adjust("bundle adjustment")
    err = errors()
    inlier = np.concatenate([e[masks[k]] for k, e in err.items()])
    sigma = 1.4826 * np.median(inlier)
    threshold = max(reject_sigma * sigma, 0.5)
    rejected = 0
    for k, e in err.items():
        masks[k] = e <= threshold
        rejected += int((~masks[k]).sum())
    if rejected:
        adjust("bundle adjustment without outliers")
        err = errors()

    cameras, rms, corners = [], {}, {}
    for c in names:
        K, dist, R, t = camera_from_block(cam_blocks[c])
        cameras.append(Camera(c, sizes[c][0], sizes[c][1], K, dist, R, t))
        e = np.concatenate([err[k][masks[k]] for k in masks if k[0] == c])
        rms[c] = float(np.sqrt(np.mean(e**2)))
        corners[c] = int(len(e))
    poses = {v: matrix_from_block(b) for v, b in board_blocks.items()}
    return Calibration(cameras, poses, rms, corners, rejected, problems)


def compare_cameras(estimated: list[Camera], truth: list[Camera]) -> dict[str, dict[str, float]]:
    """Camera center and orientation errors after a rigid (Kabsch) alignment of the centers.

    The calibration's world frame (its first camera) is arbitrary, so the
    estimated rig is moved rigidly onto the true one (no scale: the board fixes it).

    Returns
    -------
    errors : dict of camera name -> {"center_mm", "rotation_deg", "focal_px", "principal_px"}
    """
    by_name = {c.name: c for c in truth}
    est = [c for c in estimated if c.name in by_name]
    tru = [by_name[c.name] for c in est]
    A = kabsch(np.array([c.center for c in est]), np.array([c.center for c in tru]))
    out = {}
    for e, t in zip(est, tru):
        R = e.R @ A[:3, :3].T  # the camera's rotation from the true world frame
        center = A[:3, :3] @ e.center + A[:3, 3]
        cos = np.clip((np.trace(R.T @ t.R) - 1.0) / 2.0, -1.0, 1.0)
        out[e.name] = {
            "center_mm": float(np.linalg.norm(center - t.center)),
            "rotation_deg": float(np.degrees(np.arccos(cos))),
            "focal_px": float(np.abs(np.diag(e.K)[:2] - np.diag(t.K)[:2]).max()),
            "principal_px": float(np.abs(e.K[:2, 2] - t.K[:2, 2]).max()),
        }
    return out
