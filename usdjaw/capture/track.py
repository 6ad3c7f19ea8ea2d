"""Marker-cube tracking: tag corners, multi-view cube poses, photometric refinement, bones (paper §4.3-4.4).

Per frame and cube:

1. ArUco tags in every view (``cv2.aruco.ArucoDetector``, sub-pixel corners);
   after the first frame only in regions around the cubes' previous poses,
   with the whole image searched again in a view whenever the regions may
   have missed a tag (``Tracker.detect``).
2. An initial pose from single-view PnP candidates, then one least-squares pose
   over all of the cube's tag corners in all views (Ceres, per-corner Huber
   loss, analytic Jacobians); tags that still disagree are dropped and the pose
   re-solved.
3. Photometric refinement (Eq. 4): points sampled densely on the cube's tags
   with their expected colours are projected into every view that saw the tag,
   and the image samples are matched. Unknown per-face, per-view gain and bias
   (lighting, vignetting) are eliminated in closed form (variable projection),
   so only the six pose parameters are solved. It starts from whichever of the
   frame's corner pose and the previous frame's refined pose matches the
   images better.

Bones (paper §4.4): at the neutral frame the offsets ``O_c = M^-1 C_c`` of
every cube are measured, with ``M`` the skull's world pose at that frame (from
the skull cubes' ``pose_in_bone`` registration when the cube file has it, else
the identity: the world is then taken as skull space at the neutral frame).
Then per frame each bone is the average of ``C_c O_c^-1`` over its cubes seen,
and ``J = S^-1 J_world`` (Eq. 5). A frame where a bone has no cube is reported
and left out.
"""

from __future__ import annotations

import csv
import multiprocessing as mp
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np
import pyceres

from usdjaw.capture.geometry import (
    average_poses,
    camera_block,
    matrix_from_block,
    object_point_jacobian,
    pose_block,
    pose_difference,
    project_object,
    project_points,
    robustify,
)
from usdjaw.capture.images import read_grey, scan_images
from usdjaw.capture.render import BLACK, TEXTURE_PPM, WHITE, face_texture
from usdjaw.capture.rig_layout import Camera, CubeLayout, face_corners, face_frame
from usdjaw.errors import CaptureError
from usdjaw.io.atomic import atomic_outputs, check_outputs
from usdjaw.solve.transforms import invert_rigid

__all__ = ["TrackOptions", "CubeObservation", "FrameResult", "Tracker", "TrackResult", "track", "write_track_outputs"]


@dataclass
class TrackOptions:
    """Tracking settings.

    Attributes
    ----------
    huber_px : float
        Per-corner Huber threshold, pixels.
    reject_px : float
        A tag whose worst corner is farther than this after the first solve is dropped.
    photometric : bool
        Run the photometric refinement.
    sample_mm : float
        Spacing of the photometric sample grid on a face, mm.
    huber_grey : float
        Per-sample Huber threshold of the photometric residual, grey levels.
    min_cos : float
        A face is used photometrically in a view only when it faces the camera
        at least this much (cosine of the viewing angle).
    psf_px : float
        Standard deviation of the optics' point spread (defocus, pixel area),
        output pixels; the expected tag colours are blurred by it.
    max_rms_px : float
        A corner pose whose reprojection RMS exceeds this is not trusted: the
        cube counts as unseen in that frame.
    min_views : int
        A cube seen in fewer cameras than this is not trusted either.
    max_refine_mm, max_refine_deg : float
        A photometric result farther than this from the corner pose is
        rejected (the corner pose is kept and the frame's log says so).
    roi : bool
        Detect tags only in regions of interest predicted from the previous
        frame's cube poses (see ``Tracker.detect``). The corners of a tag
        found are full-image detection's, bit for bit; a view falls back to
        full-image detection whenever the regions may have missed a tag. (A
        tag seen at a very grazing angle, a sliver a few pixels wide, can
        still be decoded in one and not the other: the detector's bit
        sampling depends on absolute pixel coordinates.)
    roi_pad : float
        Padding of a cube's predicted image box on every side, in units of
        the box's larger side: room for motion between frames before a view
        falls back to full-image detection.
    """

    huber_px: float = 1.0
    reject_px: float = 1.5
    photometric: bool = True
    sample_mm: float = 0.25
    huber_grey: float = 12.0
    min_cos: float = 0.35
    psf_px: float = 0.8
    max_rms_px: float = 2.0
    min_views: int = 2
    max_refine_mm: float = 0.5
    max_refine_deg: float = 1.0
    roi: bool = True
    roi_pad: float = 1.5


@dataclass
class CubeObservation:
    """One cube in one frame.

    Attributes
    ----------
    pose : ndarray, shape (4, 4) or None
        Cube-to-world, after photometric refinement when it ran.
    corner_pose : ndarray, shape (4, 4) or None
        From tag corners alone.
    tags : int
        Tag observations used (over all views).
    views : int
        Cameras that saw the cube.
    rms_px : float
        Corner reprojection RMS of ``corner_pose``.
    photo_rms : float
        RMS photometric residual after refinement, grey levels (NaN if not run).
    """

    pose: np.ndarray | None = None
    corner_pose: np.ndarray | None = None
    tags: int = 0
    views: int = 0
    rms_px: float = float("nan")
    photo_rms: float = float("nan")


@dataclass
class FrameResult:
    """One frame's cube poses.

    Attributes
    ----------
    frame : int
    cubes : dict of cube name -> CubeObservation
    problems : list of str
        Missing or unreadable images, untrusted or rejected poses.
    seconds : dict of str -> float
        Time spent in detection, corner pose solve and photometric refinement.
    """

    frame: int
    cubes: dict[str, CubeObservation]
    problems: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)


class _CornerCost(pyceres.CostFunction):
    """All tag corners of one cube in one camera; block: cube pose (6)."""

    def __init__(self, cam: np.ndarray, local: np.ndarray, observed: np.ndarray, k: float) -> None:
        super().__init__()
        self.cam, self.local, self.observed, self.k = cam, local, observed, k
        self.set_num_residuals(2 * len(local))
        self.set_parameter_block_sizes([6])

    def Evaluate(self, parameters, residuals, jacobians) -> bool:
        world, d_pose = object_point_jacobian(parameters[0], self.local)
        if jacobians is None or jacobians[0] is None:
            residuals[:] = robustify(project_points(world, self.cam) - self.observed, None, self.k)[0].ravel()
            return True
        uv, d_pts = project_points(world, self.cam, jacobian=True)
        e, J = robustify(uv - self.observed, d_pts @ d_pose, self.k)
        residuals[:] = e.ravel()
        jacobians[0][:] = J.reshape(-1)
        return True


class _PhotoCost(pyceres.CostFunction):
    """Eq. 4 for one cube in one camera, with per-face gain and bias projected out.

    Residual ``(I - P_f) s_f`` per face ``f``, where ``s_f`` are the image
    samples and ``P_f`` projects onto span{colour, 1}: the least-squares
    affine colour fit is eliminated (variable projection, Kaufman's Jacobian).
    """

    def __init__(self, cam: np.ndarray, roi: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
                 local: np.ndarray, colours: np.ndarray, groups: np.ndarray, k: float) -> None:
        super().__init__()
        self.cam = cam
        self.image, self.gx, self.gy, self.offset = roi
        self.local, self.groups, self.k = local, groups, k
        h, w = self.image.shape
        self.limit = np.array([w - 2.0, h - 2.0])
        # Orthonormal basis of span{colour, 1} per face group, for the projection.
        self.bases = []
        for g in np.unique(groups):
            idx = np.flatnonzero(groups == g)
            A = np.stack([colours[idx], np.ones(len(idx))], 1)
            q, _ = np.linalg.qr(A)
            self.bases.append((idx, q))
        self.set_num_residuals(len(local))
        self.set_parameter_block_sizes([6])

    def _project_out(self, x: np.ndarray) -> np.ndarray:
        """``(I - P_f) x`` per face group, for samples (N,) or Jacobian columns (N, k)."""
        out = x.copy()
        for idx, q in self.bases:
            out[idx] -= q @ (q.T @ x[idx])
        return out

    def samples(self, pose: np.ndarray, jacobian: bool):
        view = project_object(pose, self.local, self.cam)
        uv = view.uv - self.offset
        inside = np.all((uv >= 1.0) & (uv <= self.limit), axis=1)
        m = uv.astype(np.float32).reshape(-1, 1, 2)
        s = cv2.remap(self.image, m, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).ravel()
        s = np.where(inside, s, 0.0)
        if not jacobian:
            return s, None
        gx = cv2.remap(self.gx, m, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).ravel()
        gy = cv2.remap(self.gy, m, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).ravel()
        return s, view.pull(np.stack([gx, gy], 1) * inside[:, None])

    def residual(self, pose: np.ndarray) -> np.ndarray:
        return self._project_out(self.samples(pose, False)[0].astype(np.float64))

    def Evaluate(self, parameters, residuals, jacobians) -> bool:
        want = jacobians is not None and jacobians[0] is not None
        s, J = self.samples(parameters[0], want)
        r = self._project_out(s.astype(np.float64))
        if not want:
            residuals[:] = robustify(r[:, None], None, self.k)[0].ravel()
            return True
        J = self._project_out(J)
        e, Jr = robustify(r[:, None], J[:, None, :], self.k)
        residuals[:] = e.ravel()
        jacobians[0][:] = Jr.reshape(-1)
        return True


#: A tag seen in the previous frame facing a camera at least this much (cosine of the viewing angle) is
#: expected in that camera's regions of interest; when it is missing the view is detected again in full.
_EXPECT_COS = 0.5
#: Room between a tag and the edge of its detection region, pixels, beyond the adaptive threshold's
#: largest window (23 px by default) and the corner refinement window.
_ROI_EDGE_PX = 16.0


def _solve(problem: pyceres.Problem, iterations: int, function_tolerance: float) -> pyceres.SolverSummary:
    options = pyceres.SolverOptions()
    options.linear_solver_type = pyceres.LinearSolverType.DENSE_QR
    options.max_num_iterations = iterations
    options.function_tolerance = function_tolerance
    # Relative to |[rvec, t]| ~ 100 mm: steps below ~1e-6 mm stop the solve.
    options.parameter_tolerance = 1e-8
    options.num_threads = 1
    summary = pyceres.SolverSummary()
    pyceres.solve(options, problem, summary)
    return summary


class Tracker:
    """Per-frame cube tracking for one rig and cube layout.

    Parameters
    ----------
    cameras : list of Camera
    layout : CubeLayout
    options : TrackOptions, optional
    """

    def __init__(self, cameras: list[Camera], layout: CubeLayout, options: TrackOptions | None = None) -> None:
        self.cameras = cameras
        self.layout = layout
        self.options = options or TrackOptions()
        self.blocks = [camera_block(c.K, c.dist, c.R, c.t) for c in cameras]
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, layout.dictionary))
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.cornerRefinementMaxIterations = 50
        params.cornerRefinementMinAccuracy = 0.005
        self.detector = cv2.aruco.ArucoDetector(dictionary, params)
        # The region-of-interest pass finds the tags without refinement and refines them on the whole
        # image exactly as the detector does, so its corners equal full-image detection's.
        raw = cv2.aruco.DetectorParameters()
        raw.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE
        self._raw_detector = cv2.aruco.ArucoDetector(dictionary, raw)
        self._params = params
        self._modules = 4.0 * (dictionary.markerSize + 2 * params.markerBorderBits)
        h = 0.5 * layout.cube_size_mm
        self._cube_box = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)])
        self.tag_index = layout.tag_index()
        self.tag_corners = {}
        self.samples = {}
        self.textures = {}
        for cube in layout.cubes:
            for face, tag in cube.faces.items():
                self.tag_corners[tag] = _face_corners(layout, face)
                self.samples[tag] = _face_samples(layout, face, tag, self.options.sample_mm)
                self.textures[tag] = {p: face_texture(layout, tag, p) for p in TEXTURE_PPM}
        self._previous: dict[str, np.ndarray] = {}
        # Tags each camera saw in the previous frame (None: no previous frame).
        self._seen: dict[int, set[int]] | None = None
        #: Views detected on the whole image ("full": no prediction), in predicted regions ("roi"), or
        #: on the whole image after the regions missed or may have cut off a tag ("fallback").
        self.detect_counts = {"full": 0, "roi": 0, "fallback": 0}

    def reset(self) -> None:
        """Forget the previous frame (before a frame that does not follow the last one tracked)."""
        self._previous.clear()
        self._seen = None

    # -- detection -------------------------------------------------------------
    def detect(self, images: dict[str, np.ndarray | None]) -> dict[int, list[tuple[int, np.ndarray]]]:
        """Tag corners per cube: cube index -> [(camera index, tag id, corners (4, 2))], sorted by camera and tag.

        When every cube was tracked in the previous frame (and ``TrackOptions.roi``),
        each view is searched only around the cubes' previous poses, and
        falls back to the whole image when the regions may have missed a tag
        (``_detect_roi``). The first frame, the frame after ``reset`` and any
        frame after a cube was lost use the whole images; so does every view
        with ``roi=False``. ``detect_counts`` tallies the three cases.
        """
        predict = (self.options.roi and self._seen is not None
                   and all(c.name in self._previous for c in self.layout.cubes))
        found: dict[int, list] = {}
        seen: dict[int, set[int]] = {}
        for ci, cam in enumerate(self.cameras):
            img = images.get(cam.name)
            if img is None:
                continue
            tags = self._detect_roi(ci, img) if predict else None
            if tags is None:
                self.detect_counts["fallback" if predict else "full"] += 1
                tags = self._detect_full(img)
            else:
                self.detect_counts["roi"] += 1
            seen[ci] = {t for t, _ in tags}
            for tag, c in tags:
                cube, _ = self.tag_index[tag]
                found.setdefault(cube, []).append((ci, tag, c.astype(np.float64)))
        self._seen = seen
        for obs in found.values():  # the same order however the tags were found
            obs.sort(key=lambda o: (o[0], o[1], o[2][0, 0], o[2][0, 1]))
        return found

    def _detect_full(self, img: np.ndarray) -> list[tuple[int, np.ndarray]]:
        corners, ids, _ = self.detector.detectMarkers(img)
        if ids is None:
            return []
        return [(int(t), c.reshape(4, 2)) for c, t in zip(corners, ids.ravel()) if int(t) in self.tag_index]

    def _predicted_boxes(self, ci: int, shape: tuple[int, int]) -> tuple[dict[int, np.ndarray], list[np.ndarray]]:
        """Where the cubes should be in camera ``ci``, from their previous poses.

        Returns
        -------
        cubes : dict of cube index -> ndarray [x0, y0, x1, y1]
            The image box of each cube in front of the camera (unpadded, unclipped).
        regions : list of ndarray [x0, y0, x1, y1]
            The boxes padded by ``TrackOptions.roi_pad``, clipped to the image, overlapping ones merged.
        """
        cam = self.cameras[ci]
        h, w = shape
        cubes, regions = {}, []
        for k, cube in enumerate(self.layout.cubes):
            T = matrix_from_block(self._previous[cube.name])
            world = self._cube_box @ T[:3, :3].T + T[:3, 3]
            if np.any(world @ cam.R[2] + cam.t[2] <= 1.0):
                continue  # (partly) behind the camera
            uv = project_points(world, self.blocks[ci])
            box = np.r_[uv.min(0), uv.max(0)]
            cubes[k] = box
            pad = self.options.roi_pad * float((box[2:] - box[:2]).max())
            region = np.clip(np.r_[np.floor(box[:2] - pad), np.ceil(box[2:] + pad)], 0, [w, h, w, h])
            if region[2] - region[0] >= 8 and region[3] - region[1] >= 8:
                regions.append(region)
        merged = True
        while merged:
            merged = False
            for i in range(len(regions)):
                for j in range(i + 1, len(regions)):
                    a, b = regions[i], regions[j]
                    if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
                        regions[i] = np.r_[np.minimum(a[:2], b[:2]), np.maximum(a[2:], b[2:])]
                        del regions[j]
                        merged = True
                        break
                if merged:
                    break
        return cubes, regions

    def _detect_roi(self, ci: int, img: np.ndarray) -> list[tuple[int, np.ndarray]] | None:
        """Tags of view ``ci`` from its predicted regions, or None when the view needs full-image detection.

        Inside a region the tags and corners are those of full-image detection
        (the detector's thresholds are local; the corners are refined on the
        whole image). A tag can only be missed when it lies outside the
        regions or near their edges, so the view falls back to the whole image
        when

        * a cube's box, moved by how far its found tags moved from their
          predicted places (plus a slack for rotation and for the detector's
          thresholding window), reaches out of its region (edges of the image
          excepted), or
        * no tag is found of a cube that had a tag facing the camera clearly
          (``_EXPECT_COS``) in the previous frame: it may have jumped out.

        A tag missing from a cube whose other tags were found (occluded, or
        at a grazing angle) needs no fallback: the check above already puts
        the whole cube inside its region.
        """
        h, w = img.shape[:2]
        cubes, regions = self._predicted_boxes(ci, (h, w))
        out, where = [], {}
        for r, (x0, y0, x1, y1) in enumerate(b.astype(int) for b in regions):
            corners, ids, _ = self._raw_detector.detectMarkers(img[y0:y1, x0:x1])
            if ids is None:
                continue
            offset = np.array([x0, y0], np.float32)
            for c, t in zip(corners, ids.ravel()):
                if int(t) in self.tag_index:
                    out.append((int(t), self._refine_corners(img, c.reshape(4, 2) + offset)))
                    where[len(out) - 1] = r
        by_cube: dict[int, list[int]] = {}
        for n, (t, _) in enumerate(out):
            by_cube.setdefault(self.tag_index[t][0], []).append(n)
        for k, items in by_cube.items():
            if k not in cubes or len({where[n] for n in items}) > 1:
                return None  # found where no box was predicted, or split over regions
            T = matrix_from_block(self._previous[self.layout.cubes[k].name])
            found = np.concatenate([out[n][1] for n in items])
            local = np.concatenate([self.tag_corners[out[n][0]] for n in items])
            moved = found - project_points(local @ T[:3, :3].T + T[:3, 3], self.blocks[ci])
            box = cubes[k]
            slack = 0.25 * float((box[2:] - box[:2]).max()) + _ROI_EDGE_PX
            lo, hi = box[:2] + moved.min(0) - slack, box[2:] + moved.max(0) + slack
            x0, y0, x1, y1 = regions[where[items[0]]]
            if ((x0 > 0 and lo[0] < x0) or (y0 > 0 and lo[1] < y0)
                    or (x1 < w and hi[0] > x1) or (y1 < h and hi[1] > y1)):
                return None  # the cube may reach out of its region
        if any(self.tag_index[t][0] not in by_cube for t in self._expected(ci)):
            return None  # a cube seen clearly in the previous frame has no tag here: it may have jumped out
        return out

    def _expected(self, ci: int) -> set[int]:
        """Tags camera ``ci`` saw in the previous frame that face it clearly at their cube's previous pose.

        Tags seen at grazing angles come and go from frame to frame without any motion; missing one
        does not mean the regions were wrong.
        """
        out = set()
        centre = self.cameras[ci].centre
        for tag in self._seen.get(ci, ()):
            T = matrix_from_block(self._previous[self.layout.cubes[self.tag_index[tag][0]].name])
            local, _, normal = self.samples[tag]
            view = centre - (T[:3, :3] @ local.mean(0) + T[:3, 3])
            if (T[:3, :3] @ normal) @ view >= _EXPECT_COS * np.linalg.norm(view):
                out.add(tag)
        return out

    def _refine_corners(self, img: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Sub-pixel corners exactly as ``ArucoDetector`` refines them (``CORNER_REFINE_SUBPIX``, not Aruco3)."""
        p = self._params
        perimeter = np.float32(0.0)
        for e in q - np.roll(q, -1, axis=0):  # OpenCV's float32 sum, in its order
            perimeter = np.float32(perimeter + np.sqrt(np.float32(e @ e)))
        module = np.float32(perimeter / np.float32(self._modules))
        win = min(p.cornerRefinementWinSize, max(1, int(np.rint(p.relativeCornerRefinmentWinSize * module))))
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, p.cornerRefinementMaxIterations,
                    p.cornerRefinementMinAccuracy)
        return cv2.cornerSubPix(img, q.astype(np.float32).reshape(-1, 1, 2), (win, win), (-1, -1),
                                criteria).reshape(4, 2)

    # -- corner pose -----------------------------------------------------------
    def _initial_pose(self, obs: list[tuple[int, int, np.ndarray]]) -> np.ndarray:
        """Best single-view PnP candidate over all observations of the cube (block [rvec, t])."""
        by_cam: dict[int, list] = {}
        for ci, tag, uv in obs:
            by_cam.setdefault(ci, []).append((tag, uv))
        candidates = []
        # The views with the most tags give the best-conditioned PnP; two of them break ties between
        # the mirror solutions a single planar tag allows.
        best = sorted(by_cam, key=lambda c: -len(by_cam[c]))[:2]
        for ci, items in ((c, by_cam[c]) for c in best):
            cam = self.cameras[ci]
            obj = np.concatenate([self.tag_corners[t] for t, _ in items])
            img = np.concatenate([uv for _, uv in items])
            method = cv2.SOLVEPNP_IPPE if len(items) == 1 else cv2.SOLVEPNP_SQPNP
            n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, cam.K, cam.dist, flags=method)
            for r, t in zip(rvecs[:n], tvecs[:n]):
                T = np.linalg.inv(_extrinsic(cam)) @ matrix_from_block(np.r_[r.ravel(), t.ravel()])
                candidates.append(pose_block(T))
        return min(candidates, key=lambda p: np.median(self._corner_errors(p, obs)))

    def _corner_errors(self, pose: np.ndarray, obs) -> np.ndarray:
        """Reprojection distance of every corner of ``obs``, in their order, shape (4 len(obs),)."""
        T = matrix_from_block(pose)
        out = np.empty((len(obs), 4))
        for ci in {o[0] for o in obs}:
            rows = [k for k, o in enumerate(obs) if o[0] == ci]
            local = np.concatenate([self.tag_corners[obs[k][1]] for k in rows])
            uv = np.concatenate([obs[k][2] for k in rows])
            world = local @ T[:3, :3].T + T[:3, 3]
            out[rows] = np.linalg.norm(project_points(world, self.blocks[ci]) - uv, axis=1).reshape(-1, 4)
        return out.ravel()

    def corner_pose(self, obs: list[tuple[int, int, np.ndarray]]) -> tuple[np.ndarray, list, float]:
        """Least-squares cube pose over all tag corners in all views.

        Returns
        -------
        pose : ndarray, shape (6,)
            ``[rvec, t]`` cube-to-world.
        used : list
            The observations kept.
        rms : float
            Corner RMS, pixels.
        """
        pose = self._initial_pose(obs)
        used = list(obs)
        for attempt in range(2):
            problem = pyceres.Problem()
            by_cam: dict[int, list] = {}
            for ci, tag, uv in used:
                by_cam.setdefault(ci, []).append((tag, uv))
            for ci, items in by_cam.items():
                local = np.concatenate([self.tag_corners[t] for t, _ in items])
                uv = np.concatenate([u for _, u in items])
                problem.add_residual_block(_CornerCost(self.blocks[ci], local, uv, self.options.huber_px), None, [pose])
            _solve(problem, 50, 1e-9)
            err = self._corner_errors(pose, used).reshape(-1, 4)
            bad = err.max(1) > self.options.reject_px
            if attempt or not bad.any() or bad.all():
                break
            used = [o for o, b in zip(used, bad) if not b]
        err = self._corner_errors(pose, used)
        return pose, used, float(np.sqrt(np.mean(err**2)))

    # -- photometric refinement -----------------------------------------------
    def _photo_costs(self, pose: np.ndarray, used, prepared) -> list[_PhotoCost]:
        T = matrix_from_block(pose)
        by_cam: dict[int, list[int]] = {}
        for ci, tag, _ in used:
            by_cam.setdefault(ci, []).append(tag)
        costs = []
        for ci, tags in by_cam.items():
            centre = self.cameras[ci].centre
            pts, cols, groups = [], [], []
            for tag in tags:
                local, face_mm, normal = self.samples[tag]
                n_world = T[:3, :3] @ normal
                mid = T[:3, :3] @ local.mean(0) + T[:3, 3]
                view = centre - mid
                if n_world @ view / np.linalg.norm(view) < self.options.min_cos:
                    continue  # grazing: samples blur together and corners lie
                colours = self._colours(ci, T, tag)
                pts.append(local)
                cols.append(colours)
                groups.append(np.full(len(local), tag))
            if pts:
                costs.append(_PhotoCost(self.blocks[ci], prepared[ci], np.concatenate(pts), np.concatenate(cols),
                                        np.concatenate(groups), self.options.huber_grey))
        return costs

    def _colours(self, ci: int, T: np.ndarray, tag: int) -> np.ndarray:
        """Expected grey levels of a tag's samples in camera ``ci`` with the cube at ``T``."""
        local, face_mm, _ = self.samples[tag]
        centre = local.mean(0)
        _, u, v = face_frame(self.tag_index[tag][1], self.layout.cube_size_mm)
        probe = np.stack([centre, centre + u, centre + v]) @ T[:3, :3].T + T[:3, 3]
        uv = project_points(probe, self.blocks[ci])
        A = np.stack([uv[1] - uv[0], uv[2] - uv[0]], 1)  # pixels per mm along u and v
        Ainv = np.linalg.inv(A)
        cov = self.options.psf_px**2 * Ainv @ Ainv.T
        # The coarsest texture resolving the spread by a texel keeps the filter small.
        sigma_min = np.sqrt(np.linalg.eigvalsh(cov).min())
        ppm = min((p for p in TEXTURE_PPM if p * sigma_min >= 1.0), default=max(TEXTURE_PPM))
        return BLACK + (WHITE - BLACK) * _blurred_colours(self.textures[tag][ppm], ppm, face_mm, cov)

    def photometric(
        self, pose: np.ndarray, used, prepared, start: np.ndarray | None = None
    ) -> tuple[np.ndarray, float]:
        """Refine a cube pose by Eq. 4.

        Parameters
        ----------
        pose : ndarray, shape (6,)
            The corner pose of this frame.
        used : list
            Its tag observations (which tags each view saw).
        prepared : dict
            Camera index -> (image, gradient x, gradient y, offset): float32
            crops around the detected tags and the crop's top-left pixel.
        start : ndarray, shape (6,), optional
            The previous frame's refined pose: used as the start when it fits better.

        Returns
        -------
        pose : ndarray, shape (6,)
        rms : float
            RMS photometric residual, grey levels.
        """
        costs = self._photo_costs(pose, used, prepared)
        if not costs:
            return pose, float("nan")

        def energy(p):
            return sum(float(np.sum(robustify(c.residual(p)[:, None], None, self.options.huber_grey)[0] ** 2))
                       for c in costs)

        x = pose.copy()
        if start is not None and energy(start) < energy(x):
            x = start.copy()
        problem = pyceres.Problem()
        for c in costs:
            problem.add_residual_block(c, None, [x])
        # Image samples are float32: below ~1e-6 relative the cost is noise, not signal.
        summary = _solve(problem, 30, 1e-6)
        n = sum(c.num_residuals() for c in costs)
        # Ceres' cost is half the sum of the robustified squares, i.e. half the energy.
        return x, float(np.sqrt(2.0 * summary.final_cost / max(n, 1)))

    def _prepare(self, images: dict[str, np.ndarray | None], found: dict) -> dict[int, tuple]:
        """Float crops and gradients of each view around its detected tags (the photometric step's images)."""
        boxes: dict[int, list[np.ndarray]] = {}
        for obs in found.values():
            for ci, _, uv in obs:
                boxes.setdefault(ci, []).append(uv)
        prepared = {}
        for ci, corners in boxes.items():
            img = images[self.cameras[ci].name]
            pts = np.concatenate(corners)
            lo, hi = pts.min(0), pts.max(0)
            # Samples reach a little past the tags (into the white border).
            margin = 0.3 * (hi - lo).max() + 8.0
            x0, y0 = np.maximum(np.floor(lo - margin), 0).astype(int)
            x1, y1 = np.minimum(np.ceil(hi + margin), [img.shape[1], img.shape[0]]).astype(int)
            crop = img[y0:y1, x0:x1].astype(np.float32)
            gx = cv2.Sobel(crop, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
            gy = cv2.Sobel(crop, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
            prepared[ci] = (crop, gx, gy, np.array([x0, y0], float))
        return prepared

    # -- one frame -------------------------------------------------------------
    def track_frame(self, frame: int, images: dict[str, np.ndarray | None],
                    problems: list[str] | None = None) -> FrameResult:
        """Cube poses of one frame from its images (camera name -> image or None).

        ``FrameResult.seconds`` splits the time into detection, corner pose
        solve and photometric refinement.
        """
        clock = time.perf_counter
        problems = list(problems or [])
        seconds = {"detect": 0.0, "pose": 0.0, "photometric": 0.0}
        t0 = clock()
        found = self.detect(images)
        t1 = clock()
        seconds["detect"] = t1 - t0
        prepared = self._prepare(images, found) if self.options.photometric else {}
        seconds["photometric"] += clock() - t1
        cubes = {}
        for i, cube in enumerate(self.layout.cubes):
            obs = found.get(i, [])
            if not obs:
                cubes[cube.name] = CubeObservation()
                self._previous.pop(cube.name, None)
                continue
            ta = clock()
            pose, used, rms = self.corner_pose(obs)
            tb = clock()
            seconds["pose"] += tb - ta
            views = len({o[0] for o in used})
            result = CubeObservation(tags=len(used), views=views, rms_px=rms)
            # In one view a 1 cm cube's depth and tilt are barely constrained (one tag is even
            # mirror-ambiguous; two tags still land millimetres off); a large RMS means misdetections.
            if views < self.options.min_views or rms > self.options.max_rms_px:
                problems.append(f"cube {cube.name}: {len(used)} tag(s) in {views} view(s), corner RMS "
                                f"{rms:.2f} px; pose not trusted, cube counted as unseen")
                cubes[cube.name] = result
                self._previous.pop(cube.name, None)
                continue
            result.corner_pose = matrix_from_block(pose)
            if self.options.photometric:
                refined, photo = self.photometric(pose, used, prepared, self._previous.get(cube.name))
                seconds["photometric"] += clock() - tb
                dt, dr = pose_difference(matrix_from_block(refined), result.corner_pose)
                if dt <= self.options.max_refine_mm and dr <= self.options.max_refine_deg:
                    result.photo_rms = photo
                    pose = refined
                else:
                    problems.append(f"cube {cube.name}: photometric refinement moved {dt:.2f} mm / {dr:.2f} deg "
                                    "from the corner pose; rejected, corner pose kept")
            result.pose = matrix_from_block(pose)
            self._previous[cube.name] = pose
            cubes[cube.name] = result
        return FrameResult(frame, cubes, problems, seconds)


def _extrinsic(cam: Camera) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = cam.R, cam.t
    return T


def _face_corners(layout: CubeLayout, face: str) -> np.ndarray:
    """The tag's corners on a face, OpenCV order, cube frame (mm), shape (4, 3)."""
    return face_corners(face, layout.cube_size_mm, layout.tag_size_mm)


def _blurred_colours(texture: np.ndarray, ppm: float, face_mm: np.ndarray, cov_mm: np.ndarray) -> np.ndarray:
    """The face texture seen through a Gaussian point spread, sampled at ``face_mm``.

    The image's point spread, pulled back onto the face through the face's
    local affine map to the image, is an anisotropic Gaussian of covariance
    ``cov_mm``; the texture is filtered with it (``cv2.filter2D``) and sampled
    bilinearly.

    Parameters
    ----------
    texture : ndarray, shape (T, T), float32 in [0, 1]
    ppm : float
        Texture pixels per mm.
    face_mm : ndarray, shape (N, 2)
        Positions along ``u`` and ``v`` from the face's top-left corner, mm.
    cov_mm : ndarray, shape (2, 2)

    Returns
    -------
    colours : ndarray, shape (N,), in [0, 1]
    """
    cov = cov_mm * ppm**2
    r = int(np.ceil(2.5 * np.sqrt(np.linalg.eigvalsh(cov).max())))
    y, x = np.mgrid[-r : r + 1, -r : r + 1].astype(np.float64)
    d = np.stack([x.ravel(), y.ravel()], 1)
    k = np.exp(-0.5 * np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d)).reshape(2 * r + 1, -1)
    blurred = cv2.filter2D(texture, cv2.CV_32F, (k / k.sum()).astype(np.float32), borderType=cv2.BORDER_REPLICATE)
    m = (face_mm * ppm - 0.5).astype(np.float32).reshape(-1, 1, 2)
    return cv2.remap(blurred, m, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).ravel().astype(np.float64)


def _face_samples(layout: CubeLayout, face: str, tag: int, step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Photometric sample points of one face.

    The grid covers the tag and half of its white border (the cube's edges,
    where a neighbouring face or another cube may show, are left out). Only
    samples within about half a millimetre of a black/white edge carry pose
    information; they are all kept, and one in four of the rest, which only
    anchor the per-face gain and bias.

    Returns
    -------
    points : ndarray, shape (N, 3)
        Cube frame, mm.
    face_mm : ndarray, shape (N, 2)
        The points from the face's top-left corner along ``u`` and ``v``, mm.
    normal : ndarray, shape (3,)
        Outward, cube frame.
    """
    c, u, v = face_frame(face, layout.cube_size_mm)
    half = 0.5 * layout.tag_size_mm + 0.25 * (layout.cube_size_mm - layout.tag_size_mm)
    # A grid offset by half a step never lands on a cell boundary.
    g = np.arange(-half + 0.5 * step, half, step)
    a, b = (x.reshape(-1) for x in np.meshgrid(g, g))
    face_mm = np.stack([a, b], 1) + 0.5 * layout.cube_size_mm
    ppm = 24.0
    soft = _blurred_colours(face_texture(layout, tag, ppm), ppm, face_mm, np.eye(2) * 0.25**2)
    keep = ((soft > 0.02) & (soft < 0.98)) | (np.arange(len(a)) % 4 == 0)
    pts = c + a[keep, None] * u + b[keep, None] * v
    return pts, face_mm[keep], np.cross(v, u)


# -- whole sequences -----------------------------------------------------------

_WORKER: dict = {}


def _init_worker(cameras, layout, options, index) -> None:
    cv2.setNumThreads(1)
    _WORKER["tracker"] = Tracker(cameras, layout, options)
    _WORKER["index"] = index


def _run_chunk(frames: list[int]) -> list[FrameResult]:
    tracker: Tracker = _WORKER["tracker"]
    index = _WORKER["index"]
    tracker.reset()  # chunks reach a worker in any order
    out = []
    for f in frames:
        images, problems = {}, []
        for cam in tracker.cameras:
            img, problem = read_grey(index.get(cam.name, {}).get(f))
            if problem is not None:
                problems.append(f"camera {cam.name}: {problem}")
            elif img.shape != (cam.height, cam.width):
                problems.append(f"camera {cam.name}: image is {img.shape[1]}x{img.shape[0]}, "
                                f"calibrated {cam.width}x{cam.height}; view skipped")
                img = None
            images[cam.name] = img
        out.append(tracker.track_frame(f, images, problems))
    return out


@dataclass
class TrackResult:
    """A tracked sequence.

    Attributes
    ----------
    frames : ndarray, shape (F,)
        Frames kept (both bones seen).
    skull, jaw_world, jaw : ndarray, shape (F, 4, 4)
        World skull S, world jaw J_world, and J = S^-1 J_world (Eq. 5).
    cube_poses : dict of str -> ndarray, shape (A, 4, 4)
        Every frame's cube pose (NaN where the cube was not seen), over all frames.
    all_frames : ndarray, shape (A,)
    results : list of FrameResult
    left_out : dict of int -> str
        Frames left out and why.
    notes : list of str
        Findings about the whole sequence (e.g. image folders of unknown cameras).
    """

    frames: np.ndarray
    skull: np.ndarray
    jaw_world: np.ndarray
    jaw: np.ndarray
    cube_poses: dict[str, np.ndarray]
    all_frames: np.ndarray
    results: list[FrameResult]
    left_out: dict[int, str]
    notes: list[str] = field(default_factory=list)


def track(
    images: os.PathLike | str,
    cameras: list[Camera],
    layout: CubeLayout,
    neutral: int,
    *,
    options: TrackOptions | None = None,
    workers: int = 1,
    progress: bool = False,
) -> TrackResult:
    """Track every frame of an image folder and derive the jaw poses.

    Parameters
    ----------
    images : path
        ``DIR/<camera>/<frame:06d>.png``.
    cameras : list of Camera
    layout : CubeLayout
    neutral : int
        A frame with the teeth together (J = I), where every cube is seen.
    options : TrackOptions, optional
    workers : int
        Processes; frames are split into contiguous chunks (so each chunk's
        photometric refinement can start from its previous frame).
    progress : bool

    Returns
    -------
    TrackResult

    Raises
    ------
    CaptureError
        No image of a calibrated camera, or a cube not seen at the neutral frame.
    """
    from tqdm import tqdm

    index = scan_images(images)
    unknown = sorted(set(index) - {c.name for c in cameras})
    if not any(index.get(c.name) for c in cameras):
        raise CaptureError(f"{images}: no images for any calibrated camera ({', '.join(c.name for c in cameras)})")
    all_frames = sorted({f for c in cameras for f in index.get(c.name, {})})
    if neutral not in all_frames:
        raise CaptureError(f"{images}: neutral frame {neutral} has no images; pass --neutral with a frame in "
                           f"{all_frames[0]}..{all_frames[-1]}")
    options = options or TrackOptions()
    workers = max(1, min(int(workers), len(all_frames)))
    chunk = max(1, min(16, int(np.ceil(len(all_frames) / workers))))
    chunks = [all_frames[i : i + chunk] for i in range(0, len(all_frames), chunk)]
    results: list[FrameResult] = []
    bar = tqdm(total=len(all_frames), desc="track", unit="frame", disable=not progress)
    if workers == 1:
        _init_worker(cameras, layout, options, index)
        for c in chunks:
            results.extend(_run_chunk(c))
            bar.update(len(c))
    else:
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker,
                                 initargs=(cameras, layout, options, index)) as pool:
            for res in pool.map(_run_chunk, chunks):
                results.extend(res)
                bar.update(len(res))
    bar.close()
    out = assemble(results, layout, neutral)
    if unknown:
        out.notes.append(f"{images}: image folders without a calibrated camera ignored: {', '.join(unknown)}")
    return out


def assemble(results: list[FrameResult], layout: CubeLayout, neutral: int) -> TrackResult:
    """Bone and jaw poses from per-frame cube poses (offsets measured at ``neutral``).

    Raises
    ------
    CaptureError
        A cube not seen at the neutral frame.
    """
    by_frame = {r.frame: r for r in results}
    ref = by_frame[neutral]
    missing = [c.name for c in layout.cubes if ref.cubes[c.name].pose is None]
    if missing:
        raise CaptureError(f"neutral frame {neutral}: cube(s) {', '.join(missing)} not seen; the bone offsets "
                           "need every cube — pass --neutral with a frame where all cubes are visible")
    skull_cubes = [c for c in layout.cubes if c.bone == "skull"]
    if all(c.pose_in_bone is not None for c in skull_cubes):
        M = average_poses(np.stack([ref.cubes[c.name].pose @ invert_rigid(c.pose_in_bone) for c in skull_cubes]))
    else:
        M = np.eye(4)
    offsets = {c.name: invert_rigid(M) @ ref.cubes[c.name].pose for c in layout.cubes}
    all_frames = np.array([r.frame for r in results])
    cube_poses = {c.name: np.full((len(results), 4, 4), np.nan) for c in layout.cubes}
    kept, skull, jaw_world, left_out = [], [], [], {}
    for k, r in enumerate(results):
        bones = {}
        for bone in ("skull", "jaw"):
            seen = []
            for c in layout.cubes:
                pose = r.cubes[c.name].pose
                if pose is not None:
                    cube_poses[c.name][k] = pose
                    if c.bone == bone:
                        seen.append(pose @ invert_rigid(offsets[c.name]))
            if seen:
                bones[bone] = average_poses(np.stack(seen))
        if len(bones) < 2:
            lost = [b for b in ("skull", "jaw") if b not in bones]
            left_out[r.frame] = f"{' and '.join(lost)} not seen (no cube of the bone tracked)"
            continue
        kept.append(r.frame)
        skull.append(bones["skull"])
        jaw_world.append(bones["jaw"])
    skull_a = np.array(skull).reshape(-1, 4, 4)
    jaw_w = np.array(jaw_world).reshape(-1, 4, 4)
    return TrackResult(np.array(kept, int), skull_a, jaw_w, invert_rigid(skull_a) @ jaw_w if len(kept) else jaw_w,
                       cube_poses, all_frames, results, left_out)


def write_track_outputs(result: TrackResult, layout: CubeLayout, corpus_path: os.PathLike | str,
                        log_path: os.PathLike | str, force: bool = False) -> None:
    """Write the corpus (DESIGN §4: world jaw ``poses``, ``skull``, ``times`` = frame numbers) and the quality log CSV.

    The log has one row per frame: ``frame, status, reason``, then per cube
    ``<cube>_tags, <cube>_views, <cube>_rms_px, <cube>_photo_rms``, then
    ``problems`` (missing or unreadable images, skipped views).

    Raises
    ------
    CaptureError
        When no frame could be kept.
    """
    if not len(result.frames):
        raise CaptureError(f"no frame has both bones tracked; nothing written to {corpus_path}")
    check_outputs([corpus_path, log_path], force)
    with atomic_outputs([corpus_path, log_path], force=force) as (tmp_corpus, tmp_log):
        np.savez(tmp_corpus, poses=result.jaw_world, skull=result.skull, times=result.frames.astype(np.float64))
        with open(tmp_log, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh)
            header = ["frame", "status", "reason"]
            for c in layout.cubes:
                header += [f"{c.name}_tags", f"{c.name}_views", f"{c.name}_rms_px", f"{c.name}_photo_rms"]
            writer.writerow(header + ["problems"])
            for r in result.results:
                status = "left_out" if r.frame in result.left_out else "ok"
                row = [r.frame, status, result.left_out.get(r.frame, "")]
                for c in layout.cubes:
                    o = r.cubes[c.name]
                    row += [o.tags, o.views, f"{o.rms_px:.4f}", f"{o.photo_rms:.3f}"]
                writer.writerow(row + ["; ".join(r.problems)])
