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
    rejected : list of (camera index, tag id, turns)
        Tags seen but left out of the pose because their corners disagree
        with it: ``turns`` is the quarter turns (1-3) under which they fit
        (a tag glued turned from the cube JSON), None when none does.
    seen_tags : list of (camera index, tag id)
        Every sighting of the cube's tags (kept or left out) facing its camera clearly
        (``detect.EXPECT_COS``), sorted.
    """

    pose: np.ndarray | None = None
    corner_pose: np.ndarray | None = None
    tags: int = 0
    views: int = 0
    rms_px: float = float("nan")
    photo_rms: float = float("nan")
    rejected: list[tuple[int, int, int | None]] = field(default_factory=list)
    seen_tags: list[tuple[int, int]] = field(default_factory=list)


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
        Findings about the whole sequence (e.g. image folders of unknown cameras, faces whose corners
        fit no hypothesis).
    rejected_tags : dict of tag id -> dict
        Per tag seen: ``{"seen": sightings, "left_out": {turns: count}, "cameras": {camera index}}`` over all
        views and frames (``cameras``: where sightings were left out, present when some were), the
        sightings left out of the cube's pose by the quarter turns under which their corners fit (None:
        none). Tags left out in at least ``REPORT_SHARE`` of their sightings get a note.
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
    rejected_tags: dict[int, dict] = field(default_factory=dict)


def assemble(results: list[FrameResult], layout: CubeLayout, neutral: int, cameras: list[str] | None = None
             ) -> TrackResult:
    """Bone and jaw poses from per-frame cube poses (offsets measured at ``neutral``).

    Parameters
    ----------
    results : list of FrameResult
        Every tracked frame, in frame order.
    layout : CubeLayout
        Which bone each cube is on, and the skull cubes' ``pose_in_bone`` registration.
    neutral : int
        The frame with the teeth together, every cube seen.
    cameras : list of str, optional
        The cameras' names by index, to name them in the notes.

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
    out = TrackResult(bones.frames, bones.skull, bones.jaw_world, bones.jaw, cube_poses, all_frames, results,
                      bones.left_out)
    out.rejected_tags, out.notes = _rejections(results, layout, cameras)
    return out


#: A tag left out of its cube's pose in at least this share of its sightings that face the camera
#: clearly is reported (a note and a warning): a face glued otherwise than the cube JSON says, or
#: damaged. Grazing or partly hidden sightings are left out now and then on every cube (about one in
#: six in the test session), and are only counted.
REPORT_SHARE = 0.5
#: ... and in at least this many: one odd sighting is no finding.
REPORT_MIN = 3


def _rejections(results: list[FrameResult], layout: CubeLayout, cameras_named: list[str] | None
                ) -> tuple[dict, list[str]]:
    """Per tag seen clearly, its sightings and those left out by quarter turns; a note per tag mostly left out."""
    stats: dict[int, dict] = {}
    for r in results:
        for obs in r.cubes.values():
            for _, tag in obs.seen_tags:
                stats.setdefault(tag, {"seen": 0, "left_out": {}})["seen"] += 1
            clear = set(obs.seen_tags)
            for ci, tag, turns in obs.rejected:
                if (ci, tag) in clear:  # (a grazing sighting left out is expected)
                    by_turn = stats[tag]["left_out"]
                    by_turn[turns] = by_turn.get(turns, 0) + 1
                    stats[tag].setdefault("cameras", set()).add(ci)
    where = layout.tag_index()
    notes = []
    for tag in sorted(stats):
        seen, by_turn = stats[tag]["seen"], stats[tag]["left_out"]
        total = sum(by_turn.values())
        if total < max(REPORT_MIN, REPORT_SHARE * seen):
            continue
        cube, face = layout.cubes[where[tag][0]].name, where[tag][1]
        turns, most = max(by_turn.items(), key=lambda kv: (kv[1], kv[0] is not None))
        why = ("its corners fit no pose hypothesis (not where the cube JSON puts it, damaged, or partly hidden "
               "there)" if turns is None
               else f"its corners fit the pose turned by {90 * turns} deg ({most} times): the tag is glued turned; "
               "give its corners_mm in the cube JSON (docs/file-formats.md#marker-cubes-json)")
        cameras = ", ".join(cameras_named[i] for i in sorted(stats[tag]["cameras"])) if cameras_named else "?"
        notes.append(f"cube {cube} face {face} (tag {tag}): left out of the pose in {total} of {seen} clear sightings "
                     f"(camera(s) {cameras}); {why}")
    return stats, notes
