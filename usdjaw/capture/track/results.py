"""What tracking produces: per-cube and per-frame observations, the tracked sequence, and its bone poses.

:func:`assemble` turns per-frame cube poses into bone poses through the
pure-math :func:`usdjaw.solve.bones.assemble_bones` (offsets measured at the
neutral frame, paper §4.4).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdjaw.capture.rig_layout import CubeLayout
from usdjaw.solve.bones import assemble_bones

__all__ = ["TagSighting", "CubeObservation", "FrameResult", "TrackResult", "assemble"]

#: One tag seen in one view: (camera index, tag id, its corners (4, 2) in pixels, OpenCV order).
TagSighting = tuple[int, int, np.ndarray]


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


def assemble(results: list[FrameResult], layout: CubeLayout, neutral: int) -> TrackResult:
    """Bone and jaw poses from per-frame cube poses (offsets measured at ``neutral``).

    Parameters
    ----------
    results : list of FrameResult
        Every tracked frame, in frame order.
    layout : CubeLayout
        Which bone each cube is on, and the skull cubes' ``pose_in_bone`` registration.
    neutral : int
        The frame with the teeth together, every cube seen.

    Returns
    -------
    TrackResult

    Raises
    ------
    CaptureError
        A cube not seen at the neutral frame.
    """
    all_frames = np.array([r.frame for r in results])
    cube_poses = {c.name: np.full((len(results), 4, 4), np.nan) for c in layout.cubes}
    for k, r in enumerate(results):
        for c in layout.cubes:
            pose = r.cubes[c.name].pose
            if pose is not None:
                cube_poses[c.name][k] = pose
    bones = assemble_bones(all_frames, cube_poses, {c.name: c.bone for c in layout.cubes}, neutral,
                           {c.name: c.pose_in_bone for c in layout.cubes})
    return TrackResult(bones.frames, bones.skull, bones.jaw_world, bones.jaw, cube_poses, all_frames, results,
                       bones.left_out)
