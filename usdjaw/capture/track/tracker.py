"""One frame of tracking: tags, then per cube a corner pose and its photometric refinement.

:class:`Tracker` strings the stages together (:mod:`.detect`,
:mod:`.corner_pose`, :mod:`.photometric`) and carries what one frame hands
to the next: the cubes' poses (detection regions, solve starts) and the
expected colors. A run over many frames is :func:`usdjaw.capture.track.track`.
"""

from __future__ import annotations

import time

import numpy as np

from usdjaw.capture.geometry import camera_block, matrix_from_block, pose_difference
from usdjaw.capture.rig_layout import Camera, CubeLayout
from usdjaw.capture.track.corner_pose import CornerPoseSolver
from usdjaw.capture.track.detect import EXPECT_COS, TagDetector
from usdjaw.capture.track.faces import CubeFaces
from usdjaw.capture.track.options import TrackOptions
from usdjaw.capture.track.photometric import PhotometricRefiner
from usdjaw.capture.track.results import CubeObservation, FrameResult, TagSighting

__all__ = ["Tracker"]


class Tracker:
    """Per-frame cube tracking for one rig and cube layout.

    Parameters
    ----------
    cameras : list of Camera
    layout : CubeLayout
    options : TrackOptions, optional

    Attributes
    ----------
    blocks : list of ndarray, shape (15,)
        The cameras' parameter blocks.
    faces : CubeFaces
        Every tag's corners, photometric samples and textures.
    detector : TagDetector
    corner_poses : CornerPoseSolver
    photometric : PhotometricRefiner
    """

    def __init__(self, cameras: list[Camera], layout: CubeLayout, options: TrackOptions | None = None) -> None:
        self.cameras = cameras
        self.layout = layout
        self.options = options or TrackOptions()
        self.blocks = [camera_block(c.K, c.dist, c.R, c.t) for c in cameras]
        stacked = np.array(self.blocks).reshape(-1, 15)
        self.faces = CubeFaces(layout, self.options.sample_mm)
        self.detector = TagDetector(cameras, self.blocks, layout, self.faces, self.options)
        self.corner_poses = CornerPoseSolver(cameras, stacked, self.faces, self.options)
        self.photometric = PhotometricRefiner(cameras, self.blocks, stacked, self.faces, self.options)
        # Pose [rvec, t] of each cube tracked in the previous frame.
        self._previous: dict[str, np.ndarray] = {}

    @property
    def detect_counts(self) -> dict[str, int]:
        """Views detected per case, see :attr:`TagDetector.counts`."""
        return self.detector.counts

    def reset(self) -> None:
        """Forget the previous frame (before a frame that does not follow the last one tracked)."""
        self._previous.clear()
        self.detector.reset()
        self.photometric.reset()

    def detect(self, images: dict[str, np.ndarray | None]) -> dict[int, list[TagSighting]]:
        """Tag corners per cube: cube index -> [(camera index, tag id, corners (4, 2))] (:meth:`TagDetector.detect`)."""
        return self.detector.detect(images, self._previous)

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
        prepared = self.photometric.prepare(images, found) if self.options.photometric else {}
        seconds["photometric"] += clock() - t1
        cubes = {}
        for i, cube in enumerate(self.layout.cubes):
            obs = found.get(i, [])
            if not obs:
                cubes[cube.name] = CubeObservation()
                self._previous.pop(cube.name, None)
                continue
            ta = clock()
            pose, used, rms = self.corner_poses.solve(obs, self._previous.get(cube.name))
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
            # Tags left out of the pose are kept in the results (the quality log's <cube>_left_out, the
            # take's notes), with the quarter turn under which their corners would fit, if any.
            left_out = [o for o in obs if not any(o is u for u in used)]
            # Sightings at grazing angles are poor on any cube; only those facing the camera count.
            result.seen_tags = sorted((ci, tag) for ci, tag, _ in obs if self.faces.facing(
                self.cameras[ci].center, result.corner_pose, tag) >= EXPECT_COS)
            result.rejected = [(ci, tag, turns) for (ci, tag, _), (turns, _)
                               in zip(left_out, self.corner_poses.explain_rejected(pose, left_out))]
            if self.options.photometric:
                refined, photo = self.photometric.refine(pose, used, prepared[i], self._previous.get(cube.name))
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
