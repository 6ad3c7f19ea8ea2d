"""Stage 2 of tracking: one cube's pose from its tag corners in all views (Ceres, analytic Jacobians).

A start pose (the previous frame's when the corners still fit it, else the
best single-view PnP candidate), then one least-squares pose over all of the
cube's tag corners in all views: one residual block per cube, per-corner
Huber loss. Tags that still disagree are dropped and the pose re-solved.
"""

from __future__ import annotations

import cv2
import numpy as np
import pyceres

from usdjaw.capture.geometry import (
    ViewPoints,
    matrix_from_block,
    pose_block,
    project_with_pose_jacobian,
    robustify,
)
from usdjaw.capture.rig_layout import Camera
from usdjaw.capture.track.faces import CubeFaces
from usdjaw.capture.track.options import TrackOptions
from usdjaw.capture.track.results import TagSighting

__all__ = ["KEEP_PREVIOUS_PX", "CornerCost", "CornerPoseSolver", "solve_cube_pose"]

#: A cube's previous pose starts this frame's corner solve (no PnP) when the corners' median distance
#: from it is at most this, pixels.
KEEP_PREVIOUS_PX = 3.0


class CornerCost(pyceres.CostFunction):
    """All tag corners of one cube in all views; block: cube pose (6)."""

    def __init__(self, views: ViewPoints, local: np.ndarray, observed: np.ndarray, k: float) -> None:
        super().__init__()
        self.views, self.local, self.observed, self.k = views, local, observed, k
        self.set_num_residuals(2 * len(local))
        self.set_parameter_block_sizes([6])

    def Evaluate(self, parameters, residuals, jacobians) -> bool:
        want = jacobians is not None and jacobians[0] is not None
        proj = project_with_pose_jacobian(parameters[0], self.local, self.views, want)
        if not want:
            residuals[:] = robustify(proj.uv - self.observed, None, self.k)[0].ravel()
            return True
        e, J = robustify(proj.uv - self.observed, proj.jacobian(), self.k)
        residuals[:] = e.ravel()
        jacobians[0][:] = J.reshape(-1)
        return True


def solve_cube_pose(problem: pyceres.Problem, iterations: int, function_tolerance: float,
                    parameter_tolerance: float) -> pyceres.SolverSummary:
    """Solve a one-cube pose problem (6 unknowns) in this thread.

    Not :func:`usdjaw.solve.ceres.run_solver`: these solves take about a
    millisecond, thousands per take, and run inside worker processes; an
    interrupt reaches them through the frame loop instead, and an unusable
    result is caught by the callers' own checks (RMS, distance from the
    corner pose).
    """
    options = pyceres.SolverOptions()
    # Six unknowns and up to ~10^4 residuals: the normal equations are the cheap way (well conditioned here).
    options.linear_solver_type = pyceres.LinearSolverType.DENSE_NORMAL_CHOLESKY
    options.max_num_iterations = iterations
    options.function_tolerance = function_tolerance
    # Relative to |[rvec, t]| ~ 100 mm.
    options.parameter_tolerance = parameter_tolerance
    options.num_threads = 1
    summary = pyceres.SolverSummary()
    pyceres.solve(options, problem, summary)
    return summary


class CornerPoseSolver:
    """Cube poses from tag corners seen by fixed, calibrated cameras.

    Parameters
    ----------
    cameras : list of Camera
    stacked_blocks : ndarray, shape (V, 15)
        The cameras' parameter blocks.
    faces : CubeFaces
    options : TrackOptions
        ``huber_px`` and ``reject_px`` are used.
    """

    def __init__(self, cameras: list[Camera], stacked_blocks: np.ndarray, faces: CubeFaces,
                 options: TrackOptions) -> None:
        self.cameras, self.stacked_blocks, self.faces, self.options = cameras, stacked_blocks, faces, options

    def _corner_points(self, obs: list[TagSighting]) -> tuple[np.ndarray, np.ndarray, ViewPoints]:
        """Cube-frame corners (4 M, 3), their image points (4 M, 2) and cameras of observations ``obs``."""
        local = np.concatenate([self.faces.corners[tag] for _, tag, _ in obs])
        uv = np.concatenate([o[2] for o in obs])
        return local, uv, ViewPoints(self.stacked_blocks, np.repeat([o[0] for o in obs], 4))

    def _initial_pose(self, obs: list[TagSighting], previous: np.ndarray | None) -> np.ndarray:
        """The previous frame's pose when the corners still fit it, else the best single-view PnP candidate.

        Returns the block ``[rvec, t]``.
        """
        corners_local, corners_uv, views = self._corner_points(obs)

        def median_error(p: np.ndarray) -> float:
            uv_p = project_with_pose_jacobian(p, corners_local, views, False).uv
            return float(np.median(np.linalg.norm(uv_p - corners_uv, axis=1)))

        if previous is not None and median_error(previous) <= KEEP_PREVIOUS_PX:
            return previous.copy()
        by_cam: dict[int, list] = {}
        for ci, tag, uv in obs:
            by_cam.setdefault(ci, []).append((tag, uv))
        candidates = []
        # The views with the most tags give the best-conditioned PnP; two of them break ties between
        # the mirror solutions a single planar tag allows.
        best = sorted(by_cam, key=lambda c: -len(by_cam[c]))[:2]
        for ci, items in ((c, by_cam[c]) for c in best):
            cam = self.cameras[ci]
            obj = np.concatenate([self.faces.corners[t] for t, _ in items])
            img = np.concatenate([uv for _, uv in items])
            method = cv2.SOLVEPNP_IPPE if len(items) == 1 else cv2.SOLVEPNP_SQPNP
            n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, cam.K, cam.dist, flags=method)
            for r, t in zip(rvecs[:n], tvecs[:n]):
                T = np.linalg.inv(_extrinsic(cam)) @ matrix_from_block(np.r_[r.ravel(), t.ravel()])
                candidates.append(pose_block(T))
        return min(candidates, key=median_error)

    def solve(self, obs: list[TagSighting],
              previous: np.ndarray | None = None) -> tuple[np.ndarray, list[TagSighting], float]:
        """Least-squares cube pose over all tag corners in all views.

        Parameters
        ----------
        obs : list of (camera index, tag, corners (4, 2))
            Sorted by camera.
        previous : ndarray, shape (6,), optional
            The cube's pose in the previous frame: the start when the corners still fit it.

        Returns
        -------
        pose : ndarray, shape (6,)
            ``[rvec, t]`` cube-to-world.
        used : list of TagSighting
            The observations kept.
        rms : float
            Corner RMS, pixels.
        """
        pose = self._initial_pose(obs, previous)
        used = list(obs)
        for attempt in range(2):
            problem = pyceres.Problem()
            local, uv, views = self._corner_points(used)
            problem.add_residual_block(CornerCost(views, local, uv, self.options.huber_px), None, [pose])
            # Steps below ~1e-5 mm stop it: far below the corners' noise, and refined photometrically.
            solve_cube_pose(problem, 50, 1e-6, 1e-7)
            err = np.linalg.norm(project_with_pose_jacobian(pose, local, views, False).uv - uv, axis=1)
            bad = err.reshape(-1, 4).max(1) > self.options.reject_px
            if attempt or not bad.any() or bad.all():
                break
            used = [o for o, b in zip(used, bad) if not b]
        return pose, used, float(np.sqrt(np.mean(err**2)))

    def explain_rejected(self, pose: np.ndarray, rejected: list[TagSighting]) -> list[tuple[int | None, float]]:
        """Why each tag left out of a cube's pose disagrees with it: turned, or fitting no hypothesis.

        A tag glued turned from what the cube JSON says has its corners where
        the pose puts another of its corners: its corners fit the pose once
        listed from another one (a quarter, half or three-quarter turn).

        Parameters
        ----------
        pose : ndarray, shape (6,)
            The cube's pose from the tags kept.
        rejected : list of TagSighting
            The tags left out.

        Returns
        -------
        list of (turns, error_px)
            Per tag, the quarter turns (1-3) under which its corners fit within
            ``TrackOptions.reject_px``, or None when none does, and its worst
            corner's distance as described, pixels.
        """
        out = []
        for ci, tag, uv in rejected:
            views = ViewPoints(self.stacked_blocks, np.full(4, ci))
            local = self.faces.corners[tag]
            errors = [float(np.linalg.norm(project_with_pose_jacobian(pose, np.roll(local, -k, axis=0), views,
                                                                      False).uv - uv, axis=1).max())
                      for k in range(4)]
            k = int(np.argmin(errors[1:])) + 1
            out.append((k if errors[k] <= self.options.reject_px else None, errors[0]))
        return out


def _extrinsic(cam: Camera) -> np.ndarray:
    """World-to-camera 4x4 of ``cam``."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = cam.R, cam.t
    return T
