"""Stage 3 of tracking: photometric refinement of a cube pose (paper Eq. 4).

Points sampled on the cube's tags near their black/white edges, with their
expected colors (the tag texture blurred by the optics' spread pulled back
onto the face), are projected into every view that saw the tag, and the
image samples are matched. Unknown per-face, per-view gain and bias
(lighting, vignetting) are eliminated in closed form (variable projection),
so only the six pose parameters are solved, in one residual block per cube
over all views. It starts from the previous frame's refined pose when the
cube has not moved (the corner pose is within its own noise of it), else
from the corner pose.
"""

from __future__ import annotations

import numpy as np
import pyceres

from usdjaw.capture.geometry import (
    ViewPoints,
    matrix_from_block,
    pose_difference,
    project_with_point_jacobian,
    project_with_pose_jacobian,
    robustify,
)
from usdjaw.capture.markers import BLACK, TEXTURE_PPM, WHITE, texture_ppm
from usdjaw.capture.rig_layout import Camera
from usdjaw.capture.track.blur import bilinear, blurred_colors
from usdjaw.capture.track.corner_pose import solve_cube_pose
from usdjaw.capture.track.faces import CubeFaces
from usdjaw.capture.track.options import TrackOptions
from usdjaw.capture.track.results import TagSighting

__all__ = ["COLOR_REUSE", "GRADIENT_TAPS", "STILL_DEG", "STILL_MM", "ExpectedColors", "PhotoCost",
           "PhotometricRefiner"]

#: Offsets of the photometric reads, pixels: the sample and its neighbors for central differences.
GRADIENT_TAPS = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]], np.float32)[:, None, :]
#: Expected tag colors are recomputed when the pulled-back point spread moved this far (relative,
#: Frobenius) from the one they were computed for.
COLOR_REUSE = 0.1
#: A corner pose this close to the previous frame's refined pose (a few times the corner poses'
#: frame-to-frame jitter) means the cube has not moved: its photometric refinement starts there.
STILL_MM, STILL_DEG = 0.02, 0.2


class PhotoCost(pyceres.CostFunction):
    """Eq. 4 for one cube in all views, with per-face, per-view gain and bias projected out.

    Residual ``(I - P_f) s_f`` per face and view ``f``, where ``s_f`` are the
    image samples and ``P_f`` projects onto span{color, 1}: the
    least-squares affine color fit is eliminated (variable projection,
    Kaufman's Jacobian). The samples of all views are read from one atlas of
    image crops, so an evaluation is one projection and one ``cv2.remap``;
    with the Jacobian, that remap also reads one pixel either side of each
    sample for its image gradient (central differences of the bilinear
    image, only where needed instead of filtering whole crops).
    """

    def __init__(self, views: ViewPoints, atlas: np.ndarray, place: np.ndarray, local: np.ndarray,
                 colors: np.ndarray, counts: np.ndarray, k: float) -> None:
        super().__init__()
        dtype = views.dtype
        self.views, self.atlas, self.local, self.k = views, atlas, local.astype(dtype), k
        # Per point: atlas position = image position + shift; inside the crop for lo <= . <= hi.
        place = place.astype(dtype)
        self.shift, self.lo, self.hi = place[:, 0:2], place[:, 2:4], place[:, 4:6]
        self.counts = counts
        self.inv_counts = (1.0 / counts).astype(dtype)
        self.starts = np.r_[0, np.cumsum(counts)[:-1]]
        # span{color, 1} per group has the orthonormal basis {1/sqrt(n), q}, q the unit centered colors.
        centered = colors - np.repeat(np.add.reduceat(colors, self.starts) / counts, counts)
        norm = np.sqrt(np.add.reduceat(centered**2, self.starts))
        self.q = (centered / np.repeat(np.where(norm > 0, norm, 1.0), counts)).astype(dtype)
        self.set_num_residuals(len(local))
        self.set_parameter_block_sizes([6])

    def _project_out(self, x: np.ndarray) -> np.ndarray:
        """``(I - P_f) x`` per group, for samples (N,) or Jacobian columns (N, k)."""
        q, inv = (self.q, self.inv_counts) if x.ndim == 1 else (self.q[:, None], self.inv_counts[:, None])
        mean = np.add.reduceat(x, self.starts, axis=0) * inv
        along = np.add.reduceat(q * x, self.starts, axis=0)
        return x - np.repeat(mean, self.counts, axis=0) - q * np.repeat(along, self.counts, axis=0)

    def samples(self, pose: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Image samples (N,) and their derivative by the pose (N, 6) or None; 0 outside the crops."""
        proj = project_with_pose_jacobian(pose, self.local, self.views, jacobian)
        c = proj.uv + self.shift
        ok = (c >= self.lo) & (c <= self.hi)
        inside = ok[:, 0] & ok[:, 1]
        m = c.astype(np.float32)
        if jacobian:
            m = m[None] + GRADIENT_TAPS  # the sample, then one pixel left, right, up, down
        v = bilinear(self.atlas, m.reshape(-1, 2)).reshape(-1, len(c))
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


class ExpectedColors:
    """Expected grey levels of the tags' photometric samples, per camera, reused from frame to frame.

    Parameters
    ----------
    blocks : list of ndarray, shape (15,)
        The cameras' parameter blocks.
    faces : CubeFaces
    psf_px : float
        Standard deviation of the optics' point spread, pixels (``TrackOptions.psf_px``).
    """

    def __init__(self, blocks: list[np.ndarray], faces: CubeFaces, psf_px: float) -> None:
        self.blocks, self.faces, self.psf_px = blocks, faces, psf_px
        self._cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}

    def reset(self) -> None:
        """Forget the colors computed so far (a new chunk starts as afresh)."""
        self._cache.clear()

    def expected(self, ci: int, T: np.ndarray, tag: int) -> np.ndarray:
        """Expected grey levels (N,) of a tag's samples in camera ``ci`` with the cube at ``T`` (4, 4).

        They depend on the pose only through the point spread pulled back onto
        the face; the last ones computed for this camera and tag are reused
        while that spread stays within ``COLOR_REUSE`` of theirs (from frame
        to frame it barely changes, so most frames skip the blur).
        """
        uv = project_with_point_jacobian(self.faces.probes[tag] @ T[:3, :3].T + T[:3, 3], self.blocks[ci])
        A = np.stack([uv[1] - uv[0], uv[2] - uv[0]], 1)  # pixels per mm along u and v
        Ainv = np.linalg.inv(A)
        cov = self.psf_px**2 * Ainv @ Ainv.T
        cached = self._cache.get((ci, tag))
        if cached is not None and np.linalg.norm(cached[0] - cov) <= COLOR_REUSE * np.linalg.norm(cached[0]):
            return cached[1]
        # The coarsest texture resolving the spread by a texel keeps the filter small.
        sigma_min = np.sqrt(np.linalg.eigvalsh(cov).min())
        ppm = min((p for p in TEXTURE_PPM if p * sigma_min >= 1.0), default=max(TEXTURE_PPM))
        face_mm = self.faces.samples[tag][1]
        texture = self.faces.textures[tag][ppm]
        colors = BLACK + (WHITE - BLACK) * blurred_colors(texture, texture_ppm(texture, self.faces.sizes[tag]),
                                                          face_mm, cov)
        self._cache[(ci, tag)] = (cov, colors)
        return colors


class PhotometricRefiner:
    """Cube poses refined against the images by Eq. 4.

    Parameters
    ----------
    cameras : list of Camera
    blocks : list of ndarray, shape (15,)
    stacked_blocks : ndarray, shape (V, 15)
        The same blocks stacked.
    faces : CubeFaces
    options : TrackOptions
    """

    def __init__(self, cameras: list[Camera], blocks: list[np.ndarray], stacked_blocks: np.ndarray,
                 faces: CubeFaces, options: TrackOptions) -> None:
        self.cameras, self.stacked_blocks, self.faces, self.options = cameras, stacked_blocks, faces, options
        self.colors = ExpectedColors(blocks, faces, options.psf_px)

    def reset(self) -> None:
        """Forget the previous frames (the expected colors reused from them)."""
        self.colors.reset()

    def _photo_cost(self, pose: np.ndarray, used: list[TagSighting], prepared: tuple) -> PhotoCost | None:
        """The cube's photometric cost over the tags each view saw, or None when no face is usable."""
        T = matrix_from_block(pose)
        atlas, places = prepared
        pts, cols, counts, view, place = [], [], [], [], []
        for ci, tag, _ in used:  # by camera, then tag
            if self.faces.facing(self.cameras[ci].center, T, tag) < self.options.min_cos:
                continue  # grazing: samples blur together and corners lie
            local = self.faces.samples[tag][0]
            pts.append(local)
            cols.append(self.colors.expected(ci, T, tag))
            counts.append(len(local))
            view.append(np.full(len(local), ci))
            place.append(np.broadcast_to(places[ci], (len(local), 6)))
        if not pts:
            return None
        return PhotoCost(ViewPoints(self.stacked_blocks, np.concatenate(view), dtype=np.float32), atlas,
                          np.concatenate(place), np.concatenate(pts), np.concatenate(cols), np.array(counts),
                          self.options.huber_grey)

    def refine(
        self, pose: np.ndarray, used: list[TagSighting], prepared: tuple, start: np.ndarray | None = None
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
            in it (from :meth:`prepare`).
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
            if dt <= STILL_MM and dr <= STILL_DEG:
                x = start.copy()
        problem = pyceres.Problem()
        problem.add_residual_block(cost, None, [x])
        # Image samples are float32 and cv2.remap places them to 1/32 pixel: below ~1e-6 relative the
        # cost, and below ~1e-5 mm (rad) the step, is noise, not signal (Gauss-Newton steps that small
        # fail and would only shrink the trust region).
        summary = solve_cube_pose(problem, 30, 1e-6, 1e-7)
        # Ceres' cost is half the sum of the robustified squares, i.e. half the energy.
        return x, float(np.sqrt(2.0 * summary.final_cost / max(cost.num_residuals(), 1)))

    def prepare(self, images: dict[str, np.ndarray | None], found: dict[int, list[TagSighting]]) -> dict[int, tuple]:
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
