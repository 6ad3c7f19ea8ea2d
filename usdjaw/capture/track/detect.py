"""Stage 1 of tracking: ArUco tags in every view, after the first frame only in regions around the cubes.

After the first frame tags are searched only in regions around the cubes'
previous poses (re-centered once on the cubes' motion when they moved too
far), with the whole image searched again in a view whenever the regions may
have missed a tag (:meth:`TagDetector.detect`). Corners found in a region
are full-image detection's, bit for bit.
"""

from __future__ import annotations

import cv2
import numpy as np

from usdjaw.capture.geometry import matrix_from_block, project_with_point_jacobian
from usdjaw.capture.rig_layout import Camera, CubeLayout
from usdjaw.capture.track.faces import CubeFaces
from usdjaw.capture.track.options import TrackOptions
from usdjaw.capture.track.results import TagSighting

__all__ = ["EXPECT_COS", "ROI_EDGE_PX", "TagDetector"]

#: A tag seen in the previous frame facing a camera at least this much (cosine of the viewing angle) is
#: expected in that camera's regions of interest; when it is missing the view is detected again in full.
EXPECT_COS = 0.5
#: Room between a tag and the edge of its detection region, pixels, beyond the adaptive threshold's
#: largest window (23 px by default) and the corner refinement window.
ROI_EDGE_PX = 16.0


class TagDetector:
    """The tags of a cube layout in the images of calibrated cameras, one frame after the other.

    Parameters
    ----------
    cameras : list of Camera
    blocks : list of ndarray, shape (15,)
        The cameras' parameter blocks (``geometry.camera_block``).
    layout : CubeLayout
    faces : CubeFaces
    options : TrackOptions

    Attributes
    ----------
    aruco : cv2.aruco.ArucoDetector
        Full-image detection with sub-pixel corners.
    counts : dict of str -> int
        Views detected on the whole image ("full": no prediction), in predicted regions ("roi"), in
        regions re-centered on the cubes' motion ("recentred"), or on the whole image after the regions
        missed or may have cut off a tag ("fallback").
    """

    def __init__(self, cameras: list[Camera], blocks: list[np.ndarray], layout: CubeLayout, faces: CubeFaces,
                 options: TrackOptions) -> None:
        self.cameras, self.blocks, self.layout, self.faces, self.options = cameras, blocks, layout, faces, options
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, layout.dictionary))
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.cornerRefinementMaxIterations = 50
        params.cornerRefinementMinAccuracy = 0.005
        self.aruco = cv2.aruco.ArucoDetector(dictionary, params)
        # The region-of-interest pass finds the tags without refinement and refines them on the whole
        # image exactly as the detector does, so its corners equal full-image detection's.
        raw = cv2.aruco.DetectorParameters()
        raw.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE
        self._raw_params = raw
        self._raw_detector = cv2.aruco.ArucoDetector(dictionary, raw)
        self._params = params
        self._modules = 4.0 * (dictionary.markerSize + 2 * params.markerBorderBits)
        # Each cube's corners in its frame (cubes may differ in size).
        self._cube_boxes = [np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)])
                            for h in (0.5 * layout.size_of(c) for c in layout.cubes)]
        self._previous: dict[str, np.ndarray] = {}
        # Tags each camera saw in the previous frame (None: no previous frame).
        self._seen: dict[int, set[int]] | None = None
        self.counts = {"full": 0, "roi": 0, "recentred": 0, "fallback": 0}

    def reset(self) -> None:
        """Forget the previous frame: the next one is searched on the whole images."""
        self._seen = None
        self._previous = {}

    def detect(self, images: dict[str, np.ndarray | None], previous: dict[str, np.ndarray]
               ) -> dict[int, list[TagSighting]]:
        """Tag corners per cube: cube index -> [(camera index, tag id, corners (4, 2))], sorted by camera and tag.

        ``images`` maps camera names to images (or None); ``previous`` maps
        the names of the cubes tracked in the previous frame to their poses
        ``[rvec, t]`` (6,).

        When every cube was tracked in the previous frame (and ``TrackOptions.roi``),
        each view is searched only around the cubes' previous poses, and
        falls back to the whole image when the regions may have missed a tag
        (``_detect_roi``) — unless the cubes' tags were all found but moved
        too far for their regions, then it first searches once more in
        regions re-centered by that motion. The first frame, the frame after
        ``reset`` and any frame after a cube was lost use the whole images; so
        does every view with ``roi=False``. ``counts`` tallies the four
        cases.
        """
        predict = (self.options.roi and self._seen is not None
                   and all(c.name in previous for c in self.layout.cubes))
        self._previous = previous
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
                    self.counts["recentred"] += 1
            elif tags is not None:
                self.counts["roi"] += 1
            if tags is None:
                self.counts["fallback" if predict else "full"] += 1
                tags = self._detect_full(img)
            seen[ci] = {t for t, _ in tags}
            for tag, c in tags:
                cube, _ = self.faces.tag_index[tag]
                found.setdefault(cube, []).append((ci, tag, c.astype(np.float64)))
        self._seen = seen
        for obs in found.values():  # the same order however the tags were found
            obs.sort(key=lambda o: (o[0], o[1], o[2][0, 0], o[2][0, 1]))
        return found

    def _detect_full(self, img: np.ndarray) -> list[tuple[int, np.ndarray]]:
        corners, ids, _ = self.aruco.detectMarkers(img)
        if ids is None:
            return []
        return [(int(t), c.reshape(4, 2)) for c, t in zip(corners, ids.ravel()) if int(t) in self.faces.tag_index]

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
            world = self._cube_boxes[k] @ T[:3, :3].T + T[:3, 3]
            if np.any(world @ cam.R[2] + cam.t[2] <= 1.0):
                continue  # (partly) behind the camera
            uv = project_with_point_jacobian(world, self.blocks[ci]) + (shift or {}).get(k, 0.0)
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
          (``EXPECT_COS``) in the previous frame: it may have jumped out.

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
                if int(t) in self.faces.tag_index:
                    out.append((int(t), self._refine_corners(img, c.reshape(4, 2) + offset)))
                    where[len(out) - 1] = r
        by_cube: dict[int, list[int]] = {}
        for n, (t, _) in enumerate(out):
            by_cube.setdefault(self.faces.tag_index[t][0], []).append(n)
        motion, outside = {}, False
        for k, items in by_cube.items():
            if k not in cubes or len({where[n] for n in items}) > 1:
                return None, None  # found where no box was predicted, or split over regions
            T = matrix_from_block(self._previous[self.layout.cubes[k].name])
            found = np.concatenate([out[n][1] for n in items])
            local = np.concatenate([self.faces.corners[out[n][0]] for n in items])
            moved = found - project_with_point_jacobian(local @ T[:3, :3].T + T[:3, 3], self.blocks[ci]) - shift.get(k, 0.0)
            motion[k] = shift.get(k, 0.0) + np.median(moved, axis=0)
            box = cubes[k]
            slack = 0.25 * float((box[2:] - box[:2]).max()) + ROI_EDGE_PX
            lo, hi = box[:2] + moved.min(0) - slack, box[2:] + moved.max(0) + slack
            x0, y0, x1, y1 = regions[where[items[0]]]
            outside |= bool((x0 > 0 and lo[0] < x0) or (y0 > 0 and lo[1] < y0)
                            or (x1 < w and hi[0] > x1) or (y1 < h and hi[1] > y1))
        if any(self.faces.tag_index[t][0] not in by_cube for t in self._expected(ci)):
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
            return matrix_from_block(self._previous[self.layout.cubes[self.faces.tag_index[tag][0]].name])

        center = self.cameras[ci].center
        return {tag for tag in self._seen.get(ci, ()) if self.faces.facing(center, previous(tag), tag) >= EXPECT_COS}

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
