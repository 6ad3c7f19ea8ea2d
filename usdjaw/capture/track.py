"""Marker-cube tracking: tag corners, multi-view cube poses, photometric refinement, bones (paper §4.3-4.4).

Per frame and cube:

1. ArUco tags in every view (``cv2.aruco.ArucoDetector``, sub-pixel corners);
   after the first frame only in regions around the cubes' previous poses
   (re-centred once on the cubes' motion when they moved too far), with the
   whole image searched again in a view whenever the regions may have missed
   a tag (``Tracker.detect``).
2. A start pose (the previous frame's when the corners still fit it, else
   the best single-view PnP candidate), then one least-squares pose over all
   of the cube's tag corners in all views (Ceres, one residual block per
   cube, per-corner Huber loss, analytic Jacobians); tags that still disagree
   are dropped and the pose re-solved.
3. Photometric refinement (Eq. 4): points sampled on the cube's tags near
   their black/white edges, with their expected colours (the tag texture
   blurred by the optics' spread pulled back onto the face), are projected
   into every view that saw the tag, and the image samples are matched.
   Unknown per-face, per-view gain and bias (lighting, vignetting) are
   eliminated in closed form (variable projection), so only the six pose
   parameters are solved, in one residual block per cube over all views. It
   starts from the previous frame's refined pose when the cube has not moved
   (the corner pose is within its own noise of it), else from the corner pose.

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
import signal
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np
import pyceres

from usdjaw.capture.geometry import (
    average_poses,
    camera_block,
    matrix_from_block,
    pose_block,
    pose_difference,
    project_object,
    project_points,
    robustify,
    ViewPoints,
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
    chunk_frames : int
        ``track`` runs the frames in chunks of this many, each from a fresh
        start and in any worker: long enough that the first frame's
        whole-image detection is rare, short enough to share a take among a
        few workers.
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
    roi_pad: float = 1.0
    chunk_frames: int = 12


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
    """All tag corners of one cube in all views; block: cube pose (6)."""

    def __init__(self, views: ViewPoints, local: np.ndarray, observed: np.ndarray, k: float) -> None:
        super().__init__()
        self.views, self.local, self.observed, self.k = views, local, observed, k
        self.set_num_residuals(2 * len(local))
        self.set_parameter_block_sizes([6])

    def Evaluate(self, parameters, residuals, jacobians) -> bool:
        want = jacobians is not None and jacobians[0] is not None
        proj = project_object(parameters[0], self.local, self.views, want)
        if not want:
            residuals[:] = robustify(proj.uv - self.observed, None, self.k)[0].ravel()
            return True
        e, J = robustify(proj.uv - self.observed, proj.jacobian(), self.k)
        residuals[:] = e.ravel()
        jacobians[0][:] = J.reshape(-1)
        return True


class _PhotoCost(pyceres.CostFunction):
    """Eq. 4 for one cube in all views, with per-face, per-view gain and bias projected out.

    Residual ``(I - P_f) s_f`` per face and view ``f``, where ``s_f`` are the
    image samples and ``P_f`` projects onto span{colour, 1}: the
    least-squares affine colour fit is eliminated (variable projection,
    Kaufman's Jacobian). The samples of all views are read from one atlas of
    image crops, so an evaluation is one projection and one ``cv2.remap``;
    with the Jacobian, that remap also reads one pixel either side of each
    sample for its image gradient (central differences of the bilinear
    image, only where needed instead of filtering whole crops).
    """

    def __init__(self, views: ViewPoints, atlas: np.ndarray, place: np.ndarray, local: np.ndarray,
                 colours: np.ndarray, counts: np.ndarray, k: float) -> None:
        super().__init__()
        dtype = views.dtype
        self.views, self.atlas, self.local, self.k = views, atlas, local.astype(dtype), k
        # Per point: atlas position = image position + shift; inside the crop for lo <= . <= hi.
        place = place.astype(dtype)
        self.shift, self.lo, self.hi = place[:, 0:2], place[:, 2:4], place[:, 4:6]
        self.counts = counts
        self.inv_counts = (1.0 / counts).astype(dtype)
        self.starts = np.r_[0, np.cumsum(counts)[:-1]]
        # span{colour, 1} per group has the orthonormal basis {1/sqrt(n), q}, q the unit centred colours.
        centred = colours - np.repeat(np.add.reduceat(colours, self.starts) / counts, counts)
        norm = np.sqrt(np.add.reduceat(centred**2, self.starts))
        self.q = (centred / np.repeat(np.where(norm > 0, norm, 1.0), counts)).astype(dtype)
        self.set_num_residuals(len(local))
        self.set_parameter_block_sizes([6])

    def _project_out(self, x: np.ndarray) -> np.ndarray:
        """``(I - P_f) x`` per group, for samples (N,) or Jacobian columns (N, k)."""
        q, inv = (self.q, self.inv_counts) if x.ndim == 1 else (self.q[:, None], self.inv_counts[:, None])
        mean = np.add.reduceat(x, self.starts, axis=0) * inv
        along = np.add.reduceat(q * x, self.starts, axis=0)
        return x - np.repeat(mean, self.counts, axis=0) - q * np.repeat(along, self.counts, axis=0)

    def samples(self, pose: np.ndarray, jacobian: bool):
        """Image samples (N,) and their derivative by the pose (N, 6) or None; 0 outside the crops."""
        proj = project_object(pose, self.local, self.views, jacobian)
        c = proj.uv + self.shift
        ok = (c >= self.lo) & (c <= self.hi)
        inside = ok[:, 0] & ok[:, 1]
        m = c.astype(np.float32)
        if jacobian:
            m = m[None] + _GRADIENT_TAPS  # the sample, then one pixel left, right, up, down
        v = _bilinear(self.atlas, m.reshape(-1, 2)).reshape(-1, len(c))
        s = np.where(inside, v[0], 0.0)
        if not jacobian:
            return s, None
        gradient = 0.5 * np.stack([v[2] - v[1], v[4] - v[3]], 1) * inside[:, None]
        return s, proj.pull(gradient)

    def Evaluate(self, parameters, residuals, jacobians) -> bool:
        want = jacobians is not None and jacobians[0] is not None
        s, J = self.samples(parameters[0], want)
        r = self._project_out(s)
        if not want:
            residuals[:] = robustify(r[:, None], None, self.k)[0].ravel()
            return True
        e, Jr = robustify(r[:, None], self._project_out(J)[:, None, :], self.k)
        residuals[:] = e.ravel()
        jacobians[0][:] = Jr.reshape(-1)
        return True


#: Offsets of the photometric reads, pixels: the sample and its neighbours for central differences.
_GRADIENT_TAPS = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]], np.float32)[:, None, :]
#: A tag seen in the previous frame facing a camera at least this much (cosine of the viewing angle) is
#: expected in that camera's regions of interest; when it is missing the view is detected again in full.
_EXPECT_COS = 0.5
#: A cube's previous pose starts this frame's corner solve (no PnP) when the corners' median distance
#: from it is at most this, pixels.
_KEEP_PREVIOUS_PX = 3.0
#: Expected tag colours are recomputed when the pulled-back point spread moved this far (relative,
#: Frobenius) from the one they were computed for.
_COLOUR_REUSE = 0.1
#: The expected colours' blur kernels reach this many standard deviations (and are renormalised).
_BLUR_SIGMAS = 3.0
#: A photometric sample is an edge sample when its tag colour, blurred by 0.25 mm, lies between this and
#: 1 - this: within ~0.3 mm of a black/white edge, where the image gradient carries the pose.
_EDGE_BAND = 0.1
#: A corner pose this close to the previous frame's refined pose (a few times the corner poses'
#: frame-to-frame jitter) means the cube has not moved: its photometric refinement starts there.
_STILL_MM, _STILL_DEG = 0.02, 0.2
#: Room between a tag and the edge of its detection region, pixels, beyond the adaptive threshold's
#: largest window (23 px by default) and the corner refinement window.
_ROI_EDGE_PX = 16.0


def _solve(problem: pyceres.Problem, iterations: int, function_tolerance: float,
           parameter_tolerance: float) -> pyceres.SolverSummary:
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
        self._blocks = np.array(self.blocks).reshape(-1, 15)
        self._colour_cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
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
        self._raw_params = raw
        self._raw_detector = cv2.aruco.ArucoDetector(dictionary, raw)
        self._params = params
        self._modules = 4.0 * (dictionary.markerSize + 2 * params.markerBorderBits)
        h = 0.5 * layout.cube_size_mm
        self._cube_box = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)])
        self.tag_index = layout.tag_index()
        self.tag_corners = {}
        self.samples = {}
        # Per tag: its samples' centre and 1 mm steps along the face's u and v (cube frame).
        self._probes: dict[int, np.ndarray] = {}
        self.textures = {}
        for cube in layout.cubes:
            for face, tag in cube.faces.items():
                self.tag_corners[tag] = _face_corners(layout, face)
                self.samples[tag] = _face_samples(layout, face, tag, self.options.sample_mm)
                centre = self.samples[tag][0].mean(0)
                _, u, v = face_frame(face, layout.cube_size_mm)
                self._probes[tag] = np.stack([centre, centre + u, centre + v])
                self.textures[tag] = {p: face_texture(layout, tag, p) for p in TEXTURE_PPM}
        self._previous: dict[str, np.ndarray] = {}
        # Tags each camera saw in the previous frame (None: no previous frame).
        self._seen: dict[int, set[int]] | None = None
        #: Views detected on the whole image ("full": no prediction), in predicted regions ("roi"), in
        #: regions re-centred on the cubes' motion ("recentred"), or on the whole image after the regions
        #: missed or may have cut off a tag ("fallback").
        self.detect_counts = {"full": 0, "roi": 0, "recentred": 0, "fallback": 0}

    def reset(self) -> None:
        """Forget the previous frame (before a frame that does not follow the last one tracked)."""
        self._previous.clear()
        self._seen = None
        self._colour_cache.clear()

    # -- detection -------------------------------------------------------------
    def detect(self, images: dict[str, np.ndarray | None]) -> dict[int, list[tuple[int, np.ndarray]]]:
        """Tag corners per cube: cube index -> [(camera index, tag id, corners (4, 2))], sorted by camera and tag.

        When every cube was tracked in the previous frame (and ``TrackOptions.roi``),
        each view is searched only around the cubes' previous poses, and
        falls back to the whole image when the regions may have missed a tag
        (``_detect_roi``) — unless the cubes' tags were all found but moved
        too far for their regions, then it first searches once more in
        regions re-centred by that motion. The first frame, the frame after
        ``reset`` and any frame after a cube was lost use the whole images; so
        does every view with ``roi=False``. ``detect_counts`` tallies the four
        cases.
        """
        predict = (self.options.roi and self._seen is not None
                   and all(c.name in self._previous for c in self.layout.cubes))
        found: dict[int, list] = {}
        seen: dict[int, set[int]] = {}
        for ci, cam in enumerate(self.cameras):
            img = images.get(cam.name)
            if img is None:
                continue
            tags, moved = self._detect_roi(ci, img) if predict else (None, None)
            if tags is None and moved:
                # The cubes moved farther than the regions allow: once more around where they were found.
                tags, _ = self._detect_roi(ci, img, moved)
                if tags is not None:
                    self.detect_counts["recentred"] += 1
            elif tags is not None:
                self.detect_counts["roi"] += 1
            if tags is None:
                self.detect_counts["fallback" if predict else "full"] += 1
                tags = self._detect_full(img)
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

    def _predicted_boxes(self, ci: int, shape: tuple[int, int], shift: dict[int, np.ndarray] | None = None
                         ) -> tuple[dict[int, np.ndarray], list[np.ndarray]]:
        """Where the cubes should be in camera ``ci``, from their previous poses (moved by ``shift``, pixels).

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
            uv = project_points(world, self.blocks[ci]) + (shift or {}).get(k, 0.0)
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

    def _detect_roi(self, ci: int, img: np.ndarray, shift: dict[int, np.ndarray] | None = None
                    ) -> tuple[list[tuple[int, np.ndarray]] | None, dict[int, np.ndarray] | None]:
        """Tags of view ``ci`` from its predicted regions (cube boxes moved by ``shift``, pixels).

        Returns the tags, or None when the view needs another search, with
        then the motion of every cube found (median of its corners' image
        motion) when only that motion made the regions unsafe (None otherwise).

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
        shift = shift or {}
        cubes, regions = self._predicted_boxes(ci, (h, w), shift)
        out, where = [], {}
        for r, (x0, y0, x1, y1) in enumerate(b.astype(int) for b in regions):
            # The detector's perimeter limits are fractions of the image's larger side: rescaled so a
            # region accepts the contours the whole image would (no smaller candidates to decode).
            scale = max(h, w) / max(x1 - x0, y1 - y0)
            self._raw_params.minMarkerPerimeterRate = self._params.minMarkerPerimeterRate * scale
            self._raw_params.maxMarkerPerimeterRate = self._params.maxMarkerPerimeterRate * scale
            self._raw_detector.setDetectorParameters(self._raw_params)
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
        motion, outside = {}, False
        for k, items in by_cube.items():
            if k not in cubes or len({where[n] for n in items}) > 1:
                return None, None  # found where no box was predicted, or split over regions
            T = matrix_from_block(self._previous[self.layout.cubes[k].name])
            found = np.concatenate([out[n][1] for n in items])
            local = np.concatenate([self.tag_corners[out[n][0]] for n in items])
            moved = found - project_points(local @ T[:3, :3].T + T[:3, 3], self.blocks[ci]) - shift.get(k, 0.0)
            motion[k] = shift.get(k, 0.0) + np.median(moved, axis=0)
            box = cubes[k]
            slack = 0.25 * float((box[2:] - box[:2]).max()) + _ROI_EDGE_PX
            lo, hi = box[:2] + moved.min(0) - slack, box[2:] + moved.max(0) + slack
            x0, y0, x1, y1 = regions[where[items[0]]]
            outside |= bool((x0 > 0 and lo[0] < x0) or (y0 > 0 and lo[1] < y0)
                            or (x1 < w and hi[0] > x1) or (y1 < h and hi[1] > y1))
        if any(self.tag_index[t][0] not in by_cube for t in self._expected(ci)):
            return None, None  # a cube seen clearly in the previous frame has no tag here: it may have jumped out
        if outside:
            return None, motion  # a cube may reach out of its region
        return out, None

    def _expected(self, ci: int) -> set[int]:
        """Tags camera ``ci`` saw in the previous frame that face it clearly at their cube's previous pose.

        Tags seen at grazing angles come and go from frame to frame without any motion; missing one
        does not mean the regions were wrong.
        """
        def previous(tag: int) -> np.ndarray:
            return matrix_from_block(self._previous[self.layout.cubes[self.tag_index[tag][0]].name])

        return {tag for tag in self._seen.get(ci, ()) if self._facing(ci, previous(tag), tag) >= _EXPECT_COS}

    def _facing(self, ci: int, T: np.ndarray, tag: int) -> float:
        """Cosine between a tag's outward normal and its line of sight to camera ``ci``, cube at ``T``."""
        sight = self.cameras[ci].centre - (T[:3, :3] @ self._probes[tag][0] + T[:3, 3])
        return float((T[:3, :3] @ self.samples[tag][2]) @ sight / np.linalg.norm(sight))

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
    def _corner_points(self, obs) -> tuple[np.ndarray, np.ndarray, ViewPoints]:
        """Cube-frame corners (4 M, 3), their image points (4 M, 2) and cameras of observations ``obs``."""
        local = np.concatenate([self.tag_corners[tag] for _, tag, _ in obs])
        uv = np.concatenate([o[2] for o in obs])
        return local, uv, ViewPoints(self._blocks, np.repeat([o[0] for o in obs], 4))

    def _initial_pose(self, obs: list[tuple[int, int, np.ndarray]], previous: np.ndarray | None) -> np.ndarray:
        """The previous frame's pose when the corners still fit it, else the best single-view PnP candidate.

        Returns the block ``[rvec, t]``.
        """
        corners_local, corners_uv, views = self._corner_points(obs)

        def median_error(p: np.ndarray) -> float:
            uv_p = project_object(p, corners_local, views, False).uv
            return float(np.median(np.linalg.norm(uv_p - corners_uv, axis=1)))

        if previous is not None and median_error(previous) <= _KEEP_PREVIOUS_PX:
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
            obj = np.concatenate([self.tag_corners[t] for t, _ in items])
            img = np.concatenate([uv for _, uv in items])
            method = cv2.SOLVEPNP_IPPE if len(items) == 1 else cv2.SOLVEPNP_SQPNP
            n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, cam.K, cam.dist, flags=method)
            for r, t in zip(rvecs[:n], tvecs[:n]):
                T = np.linalg.inv(_extrinsic(cam)) @ matrix_from_block(np.r_[r.ravel(), t.ravel()])
                candidates.append(pose_block(T))
        return min(candidates, key=median_error)

    def corner_pose(self, obs: list[tuple[int, int, np.ndarray]],
                    previous: np.ndarray | None = None) -> tuple[np.ndarray, list, float]:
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
        used : list
            The observations kept.
        rms : float
            Corner RMS, pixels.
        """
        pose = self._initial_pose(obs, previous)
        used = list(obs)
        for attempt in range(2):
            problem = pyceres.Problem()
            local, uv, views = self._corner_points(used)
            problem.add_residual_block(_CornerCost(views, local, uv, self.options.huber_px), None, [pose])
            # Steps below ~1e-5 mm stop it: far below the corners' noise, and refined photometrically.
            _solve(problem, 50, 1e-6, 1e-7)
            err = np.linalg.norm(project_object(pose, local, views, False).uv - uv, axis=1)
            bad = err.reshape(-1, 4).max(1) > self.options.reject_px
            if attempt or not bad.any() or bad.all():
                break
            used = [o for o, b in zip(used, bad) if not b]
        return pose, used, float(np.sqrt(np.mean(err**2)))

    # -- photometric refinement -----------------------------------------------
    def _photo_cost(self, pose: np.ndarray, used, prepared) -> _PhotoCost | None:
        """The cube's photometric cost over the tags each view saw, or None when no face is usable."""
        T = matrix_from_block(pose)
        atlas, places = prepared
        pts, cols, counts, view, place = [], [], [], [], []
        for ci, tag, _ in used:  # by camera, then tag
            if self._facing(ci, T, tag) < self.options.min_cos:
                continue  # grazing: samples blur together and corners lie
            local = self.samples[tag][0]
            pts.append(local)
            cols.append(self._colours(ci, T, tag))
            counts.append(len(local))
            view.append(np.full(len(local), ci))
            place.append(np.broadcast_to(places[ci], (len(local), 6)))
        if not pts:
            return None
        return _PhotoCost(ViewPoints(self._blocks, np.concatenate(view), dtype=np.float32), atlas,
                          np.concatenate(place), np.concatenate(pts), np.concatenate(cols), np.array(counts),
                          self.options.huber_grey)

    def _colours(self, ci: int, T: np.ndarray, tag: int) -> np.ndarray:
        """Expected grey levels of a tag's samples in camera ``ci`` with the cube at ``T``.

        They depend on the pose only through the point spread pulled back onto
        the face; the last ones computed for this camera and tag are reused
        while that spread stays within ``_COLOUR_REUSE`` of theirs (from frame
        to frame it barely changes, so most frames skip the blur).
        """
        uv = project_points(self._probes[tag] @ T[:3, :3].T + T[:3, 3], self.blocks[ci])
        A = np.stack([uv[1] - uv[0], uv[2] - uv[0]], 1)  # pixels per mm along u and v
        Ainv = np.linalg.inv(A)
        cov = self.options.psf_px**2 * Ainv @ Ainv.T
        cached = self._colour_cache.get((ci, tag))
        if cached is not None and np.linalg.norm(cached[0] - cov) <= _COLOUR_REUSE * np.linalg.norm(cached[0]):
            return cached[1]
        # The coarsest texture resolving the spread by a texel keeps the filter small.
        sigma_min = np.sqrt(np.linalg.eigvalsh(cov).min())
        ppm = min((p for p in TEXTURE_PPM if p * sigma_min >= 1.0), default=max(TEXTURE_PPM))
        face_mm = self.samples[tag][1]
        colours = BLACK + (WHITE - BLACK) * _blurred_colours(self.textures[tag][ppm], ppm, face_mm, cov)
        self._colour_cache[(ci, tag)] = (cov, colours)
        return colours

    def photometric(
        self, pose: np.ndarray, used, prepared, start: np.ndarray | None = None
    ) -> tuple[np.ndarray, float]:
        """Refine a cube pose by Eq. 4.

        Parameters
        ----------
        pose : ndarray, shape (6,)
            The corner pose of this frame.
        used : list
            Its tag observations (which tags each view saw), sorted by camera.
        prepared : tuple
            The cube's image atlas and, per camera index, where its crop sits
            in it (from ``_prepare``).
        start : ndarray, shape (6,), optional
            The previous frame's refined pose: the start when this frame's
            corner pose is within its own uncertainty of it (the cube has not
            moved, so the refinement carries on from where it was).

        Returns
        -------
        pose : ndarray, shape (6,)
        rms : float
            RMS photometric residual, grey levels.
        """
        cost = self._photo_cost(pose, used, prepared)
        if cost is None:
            return pose, float("nan")

        x = pose.copy()
        if start is not None:
            dt, dr = pose_difference(matrix_from_block(start), matrix_from_block(pose))
            if dt <= _STILL_MM and dr <= _STILL_DEG:
                x = start.copy()
        problem = pyceres.Problem()
        problem.add_residual_block(cost, None, [x])
        # Image samples are float32 and cv2.remap places them to 1/32 pixel: below ~1e-6 relative the
        # cost, and below ~1e-5 mm (rad) the step, is noise, not signal (Gauss-Newton steps that small
        # fail and would only shrink the trust region).
        summary = _solve(problem, 30, 1e-6, 1e-7)
        # Ceres' cost is half the sum of the robustified squares, i.e. half the energy.
        return x, float(np.sqrt(2.0 * summary.final_cost / max(cost.num_residuals(), 1)))

    def _prepare(self, images: dict[str, np.ndarray | None], found: dict) -> dict[int, tuple]:
        """Per cube, an atlas of float crops around its tags in every view.

        Returns
        -------
        dict of cube index -> (atlas, places)
            ``atlas`` (H, W) float32 stacks the crops; ``places[ci]`` is
            ``[shift (2), lo (2), hi (2)]``: a pixel ``p`` of camera ``ci`` is
            at ``p + shift`` in the atlas, inside its crop for
            ``lo <= p + shift <= hi`` (two pixels in from the edge, so bilinear
            reads and their gradient neighbours never reach another crop).
        """
        prepared = {}
        for k, obs in found.items():
            by_cam: dict[int, list[np.ndarray]] = {}
            for ci, _, uv in obs:
                by_cam.setdefault(ci, []).append(uv)
            boxes, row = [], 0
            for ci, corners in by_cam.items():
                h, w = images[self.cameras[ci].name].shape
                pts = np.concatenate(corners)
                lo, hi = pts.min(0), pts.max(0)
                # Samples reach a little past the tags (into the white border).
                margin = 0.3 * (hi - lo).max() + 8.0
                x0, y0 = np.maximum(np.floor(lo - margin), 0).astype(int)
                x1, y1 = np.minimum(np.ceil(hi + margin), [w, h]).astype(int)
                boxes.append((ci, row, x0, y0, x1, y1))
                row += y1 - y0
            atlas = np.zeros((row, max(b[4] - b[2] for b in boxes)), np.float32)
            places = {}
            for ci, r, x0, y0, x1, y1 in boxes:
                atlas[r : r + y1 - y0, : x1 - x0] = images[self.cameras[ci].name][y0:y1, x0:x1]
                places[ci] = np.array([-x0, r - y0, 2.0, r + 2.0, x1 - x0 - 3.0, r + y1 - y0 - 3.0])
            prepared[k] = (atlas, places)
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
            pose, used, rms = self.corner_pose(obs, self._previous.get(cube.name))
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
                refined, photo = self.photometric(pose, used, prepared[i], self._previous.get(cube.name))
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


def _bilinear(image: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Bilinear reads (M,) of a float32 image at pixel positions (M, 2) (``cv2.remap``, edges replicated)."""
    # cv2.remap takes maps of fewer than 2^15 rows and columns: the points go in rows of 4096.
    n = len(points)
    grid = np.zeros((-(-n // 4096) * 4096, 2), np.float32)
    grid[:n] = points
    out = cv2.remap(image, grid.reshape(-1, 4096, 2), None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1)[:n]


def _blurred_colours(texture: np.ndarray, ppm: float, face_mm: np.ndarray, cov_mm: np.ndarray) -> np.ndarray:
    """The face texture seen through a Gaussian point spread, sampled at ``face_mm``.

    The image's point spread, pulled back onto the face through the face's
    local affine map to the image, is an anisotropic Gaussian of covariance
    ``cov_mm``. It is applied as two 1-D Gaussians (the decomposition of
    Geusebroek et al., "Fast anisotropic Gauss filtering", 2003): one along
    the texture's rows over the whole texture (``cv2.sepFilter2D``), then
    one along the sheared direction ``(c / b, 1)`` evaluated only at the
    samples, from bilinear reads of the first (``cv2.remap``). With
    ``cov = [[a, c], [c, b]]``: ``b`` along the shear, ``a - c^2 / b`` along
    the rows. A full 2-D filter of the texture costs several times more and
    is only ever read at the samples.

    Parameters
    ----------
    texture : ndarray, shape (T, T), float32 in [0, 1]
    ppm : float
        Texture pixels per mm.
    face_mm : ndarray, shape (N, 2)
        Positions along ``u`` and ``v`` from the face's top-left corner, mm.
    cov_mm : ndarray, shape (2, 2)
        In texels at least one texel in every direction (``Tracker._colours`` picks ``ppm`` so).

    Returns
    -------
    colours : ndarray, shape (N,), in [0, 1]
    """
    (a, c), (_, b) = cov_mm * ppm**2
    shear, var_rows = c / b, a - c * c / b
    def taps(var):
        r = int(np.ceil(_BLUR_SIGMAS * np.sqrt(var)))
        k = np.arange(-r, r + 1.0)
        w = np.exp(-0.5 * k * k / var)
        return k, w / w.sum()
    _, w_rows = taps(var_rows)
    rows = cv2.sepFilter2D(texture, cv2.CV_32F, w_rows.astype(np.float32), np.ones(1, np.float32),
                           borderType=cv2.BORDER_REPLICATE)
    k, w = taps(b)
    p = face_mm * ppm - 0.5
    at = (p[:, None, :] + k[None, :, None] * np.array([shear, 1.0])).astype(np.float32)
    return _bilinear(rows, at.reshape(-1, 2)).reshape(len(p), -1).astype(np.float64) @ w


def _face_samples(layout: CubeLayout, face: str, tag: int, step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Photometric sample points of one face.

    The grid covers the tag and half of its white border (the cube's edges,
    where a neighbouring face or another cube may show, are left out). Only
    samples near a black/white edge carry pose information; those within
    ~0.3 mm (``_EDGE_BAND``) are all kept, and one in four of the rest, which
    only anchor the per-face gain and bias.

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
    keep = ((soft > _EDGE_BAND) & (soft < 1.0 - _EDGE_BAND)) | (np.arange(len(a)) % 4 == 0)
    pts = c + a[keep, None] * u + b[keep, None] * v
    return pts, face_mm[keep], np.cross(v, u)


# -- whole sequences -----------------------------------------------------------

_WORKER: dict = {}


def _init_worker(cameras, layout, options, index) -> None:
    _WORKER["tracker"] = Tracker(cameras, layout, options)
    _WORKER["index"] = index


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """End a pool's workers now: a Ctrl-C or an error must not wait for the chunks still queued."""
    if hasattr(pool, "terminate_workers"):  # Python >= 3.14
        pool.terminate_workers()
        return
    # Before 3.14 only the executor's private process table reaches them; the executor then finds its
    # pool broken and fails the queued chunks.
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        proc.terminate()


def _init_pool_worker(cameras, layout, options, index) -> None:
    # A terminal's Ctrl-C reaches the whole process group: the parent alone handles it, and ends the
    # workers with SIGTERM, which pyceres' glog would otherwise answer with a stack trace on stderr.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    # The processes share the cores; OpenCV's own threads would only compete with them. (Not done in
    # process with one worker: that would leave the caller's OpenCV single-threaded.)
    cv2.setNumThreads(1)
    _init_worker(cameras, layout, options, index)


def _read_frame(cameras: list[Camera], index: dict, frame: int) -> tuple[dict, list[str]]:
    """A frame's images by camera name (None where missing, unreadable or of the wrong size) and the problems."""
    images, problems = {}, []
    for cam in cameras:
        img, problem = read_grey(index.get(cam.name, {}).get(frame))
        if problem is not None:
            problems.append(f"camera {cam.name}: {problem}")
        elif img.shape != (cam.height, cam.width):
            problems.append(f"camera {cam.name}: image is {img.shape[1]}x{img.shape[0]}, "
                            f"calibrated {cam.width}x{cam.height}; view skipped")
            img = None
        images[cam.name] = img
    return images, problems


def _run_chunk(frames: list[int]) -> list[FrameResult]:
    tracker: Tracker = _WORKER["tracker"]
    index = _WORKER["index"]
    tracker.reset()  # chunks reach a worker in any order
    out = []
    # The next frame's PNGs are decoded while this one is tracked (OpenCV releases the GIL): decoding
    # costs about as much as tracking.
    with ThreadPoolExecutor(1) as reader:
        pending = reader.submit(_read_frame, tracker.cameras, index, frames[0])
        for i, f in enumerate(frames):
            images, problems = pending.result()
            if i + 1 < len(frames):
                pending = reader.submit(_read_frame, tracker.cameras, index, frames[i + 1])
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
        Processes. Frames are tracked in chunks of ``options.chunk_frames``
        contiguous frames, each from a fresh start (``Tracker.reset``), whatever the
        number of workers: within a chunk every frame starts from the previous
        one (detection regions, corner and photometric start, expected
        colours), so the poses depend on the chunking, which therefore does
        not depend on ``workers``.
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
    if options.chunk_frames < 1:
        raise CaptureError(f"TrackOptions.chunk_frames must be >= 1, got {options.chunk_frames}")
    workers = max(1, min(int(workers), len(all_frames)))
    n = options.chunk_frames
    chunks = [all_frames[i : i + n] for i in range(0, len(all_frames), n)]
    results: list[FrameResult] = []
    bar = tqdm(total=len(all_frames), desc="track", unit="frame", disable=not progress)
    if workers == 1:
        _init_worker(cameras, layout, options, index)
        for c in chunks:
            results.extend(_run_chunk(c))
            bar.update(len(c))
    else:
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init_pool_worker,
                                 initargs=(cameras, layout, options, index)) as pool:
            # Futures of our own rather than pool.map: map cancels the rest on an exception, which races
            # with the executor failing them once the workers are stopped (InvalidStateError on 3.11).
            futures = [pool.submit(_run_chunk, c) for c in chunks]
            try:
                for future in futures:
                    res = future.result()
                    results.extend(res)
                    bar.update(len(res))
            except BaseException:
                _stop_workers(pool)
                raise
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
