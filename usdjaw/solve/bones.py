"""Bone poses from marker-cube poses: offsets at a neutral frame, per-frame averages, the jaw in skull space.

Paper §4.4. At the neutral frame the offsets ``O_c = M^-1 C_c`` of every
cube are measured, with ``M`` the skull's world pose at that frame (from the
skull cubes' ``pose_in_bone`` registration when every skull cube has one,
else the identity: the world is then taken as skull space at the neutral
frame). Then per frame each bone is the average of ``C_c O_c^-1`` over its
cubes seen, and ``J = S^-1 J_world`` (Eq. 5). A frame where a bone has no
cube is left out, with the reason.

Pure math on arrays (numpy, scipy): the capture code gathers the cube poses
and calls :func:`assemble_bones`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from usdjaw.errors import CaptureError
from usdjaw.solve.transforms import invert_rigid

__all__ = ["BONES", "BonePoses", "assemble_bones", "average_poses"]

#: The bones a cube can be on, in the order their absence is reported.
BONES = ("skull", "jaw")


def average_poses(poses: np.ndarray) -> np.ndarray:
    """Mean of rigid transforms: chordal mean rotation (scipy) and mean translation.

    Parameters
    ----------
    poses : ndarray, shape (M, 4, 4)

    Returns
    -------
    mean : ndarray, shape (4, 4)
    """
    out = np.eye(4)
    out[:3, :3] = Rotation.from_matrix(poses[:, :3, :3]).mean().as_matrix()
    out[:3, 3] = poses[:, :3, 3].mean(0)
    return out


@dataclass
class BonePoses:
    """Skull and jaw poses of the frames where both bones were seen.

    Attributes
    ----------
    frames : ndarray of int, shape (F,)
        Frames kept.
    skull, jaw_world, jaw : ndarray, shape (F, 4, 4)
        World skull S, world jaw J_world, and J = S^-1 J_world (Eq. 5).
    left_out : dict of int -> str
        Frames left out and why.
    """

    frames: np.ndarray
    skull: np.ndarray
    jaw_world: np.ndarray
    jaw: np.ndarray
    left_out: dict[int, str]


def assemble_bones(
    frames: np.ndarray,
    cube_poses: dict[str, np.ndarray],
    cube_bones: dict[str, str],
    neutral: int,
    pose_in_bone: dict[str, np.ndarray | None] | None = None,
) -> BonePoses:
    """Bone and jaw poses from per-frame cube poses, offsets measured at ``neutral``.

    Parameters
    ----------
    frames : ndarray of int, shape (A,)
        Frame number of each row of ``cube_poses``.
    cube_poses : dict of cube name -> ndarray, shape (A, 4, 4)
        Cube-to-world per frame, NaN where the cube was not seen. The dict's
        order is the order cubes are averaged in.
    cube_bones : dict of cube name -> str
        The bone each cube is on (one of :data:`BONES`).
    neutral : int
        A frame number in ``frames`` with the teeth together (J = I) where every cube is seen.
    pose_in_bone : dict of cube name -> ndarray, shape (4, 4), or None, optional
        Cube-to-bone registrations; when every skull cube has one, the skull
        is placed in the world at the neutral frame through them.

    Returns
    -------
    BonePoses

    Raises
    ------
    CaptureError
        ``neutral`` not among ``frames``, or a cube not seen at it.
    """
    frames = np.asarray(frames)
    names = list(cube_poses)
    pose_in_bone = pose_in_bone or {}
    rows = np.flatnonzero(frames == neutral)
    if not len(rows):
        raise CaptureError(f"neutral frame {neutral} is not among the tracked frames; "
                           "pass --neutral with a tracked frame")
    ref = {n: cube_poses[n][rows[0]] for n in names}
    seen = {n: ~np.isnan(cube_poses[n][:, 0, 0]) for n in names}
    missing = [n for n in names if not seen[n][rows[0]]]
    if missing:
        raise CaptureError(f"neutral frame {neutral}: cube(s) {', '.join(missing)} not seen; the bone offsets "
                           "need every cube — pass --neutral with a frame where all cubes are visible")
    skull_cubes = [n for n in names if cube_bones[n] == "skull"]
    if all(pose_in_bone.get(n) is not None for n in skull_cubes):
        M = average_poses(np.stack([ref[n] @ invert_rigid(pose_in_bone[n]) for n in skull_cubes]))
    else:
        M = np.eye(4)
    offsets = {n: invert_rigid(M) @ ref[n] for n in names}
    kept, skull, jaw_world, left_out = [], [], [], {}
    for k, frame in enumerate(frames.tolist()):
        bones = {}
        for bone in BONES:
            on_bone = [cube_poses[n][k] @ invert_rigid(offsets[n]) for n in names
                       if cube_bones[n] == bone and seen[n][k]]
            if on_bone:
                bones[bone] = average_poses(np.stack(on_bone))
        if len(bones) < len(BONES):
            lost = [b for b in BONES if b not in bones]
            left_out[frame] = f"{' and '.join(lost)} not seen (no cube of the bone tracked)"
            continue
        kept.append(frame)
        skull.append(bones["skull"])
        jaw_world.append(bones["jaw"])
    skull_a = np.array(skull).reshape(-1, 4, 4)
    jaw_w = np.array(jaw_world).reshape(-1, 4, 4)
    jaw = invert_rigid(skull_a) @ jaw_w if len(kept) else jaw_w
    return BonePoses(np.array(kept, int), skull_a, jaw_w, jaw, left_out)
