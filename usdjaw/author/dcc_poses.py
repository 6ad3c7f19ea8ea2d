"""Extremal poses an artist posed in a DCC: the jaw joint's (or the mandible's) animation in a USD layer.

Paper §6.2's creature workflow: rather than measuring five poses, an artist
poses the character's jaw at its limits and saves the shot. Each pose is a
time code of that layer, named by ``--pose-frames front=10,back=20,...`` or
by a ``customData`` dictionary ``usdjaw:poseFrames`` (name -> time code) on
the SkelAnimation, the animated prim or the layer's default prim.

- With a jaw joint: the pose is the joint's local motion away from its rest
  transform, ``D = L(t) L_rest^-1`` in its parent's rest space, carried into
  the character's skull space (:mod:`usdjaw.author.asset_space`).
- Without one: the mandible prim's world motion away from its placement at
  the rest time (``neutral`` in the pose frames, else ``--time``, else the
  start time).

The chin of every pose is the rest chin moved by that pose: the given
landmarks' chin, else the mandible's most anterior rest vertex (largest
skull-space z), which for a jaw is the chin or the incisors' tip.
"""

from __future__ import annotations

import hashlib
import math
import os
from pathlib import Path

import numpy as np
from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

from usdjaw.author.asset_space import asset_space
from usdjaw.author.character_meshes import MANDIBLE_NAMES
from usdjaw.author.convert import numpy_matrix, numpy_matrix_array
from usdjaw.author.skel_asset import find_jaw_joint, find_mesh, mesh_rest_points, start_time
from usdjaw.author.stage import open_stage
from usdjaw.errors import InputError
from usdjaw.io.target_poses import TargetPoses
from usdjaw.solve.retarget import EXTREMAL_SLIDERS, TargetPose
from usdjaw.solve.transforms import transform_points

__all__ = ["POSE_FRAMES_KEY", "parse_pose_frames", "read_dcc_poses"]

#: customData key naming the pose frames in a layer.
POSE_FRAMES_KEY = "usdjaw:poseFrames"


def parse_pose_frames(text: str) -> dict[str, float]:
    """``"front=10,back=20"`` -> ``{"front": 10.0, "back": 20.0}``.

    Raises
    ------
    InputError
        For an entry that is not ``name=time``, a repeated name or a time that is not a finite number.
    """
    frames: dict[str, float] = {}
    for entry in filter(None, (e.strip() for e in text.split(","))):
        name, sep, value = entry.partition("=")
        try:
            time = float(value)
        except ValueError:
            time = math.nan
        if not sep or not name.strip() or not math.isfinite(time):
            raise InputError(f"--pose-frames: {entry!r} is not NAME=TIME (e.g. front=10,back=20,left=30,right=40,"
                             "down=50)")
        if name.strip() in frames:
            raise InputError(f"--pose-frames: {name.strip()!r} is given twice")
        frames[name.strip()] = time
    return frames


def _frames_from_custom_data(prims: list[Usd.Prim]) -> dict[str, float] | None:
    for prim in prims:
        value = prim.GetCustomDataByKey(POSE_FRAMES_KEY) if prim else None
        if value:
            return {str(k): float(v) for k, v in dict(value).items()}
    return None


def _check_frames(frames: dict[str, float], source: str) -> None:
    known = set(EXTREMAL_SLIDERS) | {"neutral"}
    unknown = sorted(set(frames) - known)
    if unknown:
        raise InputError(f"{source}: pose frame names {', '.join(unknown)} are not poses usdjaw places on the unit "
                         f"cube; use {', '.join(sorted(known))}")
    if len(set(frames) - {"neutral"}) < 4:
        raise InputError(f"{source}: {len(set(frames) - {'neutral'})} pose frames given; retargeting needs at least "
                         "4 of front, back, left, right, down")


def read_dcc_poses(path: os.PathLike | str, pose_frames: dict[str, float] | None = None, *,
                   jaw_joint: str | None = None, mandible_prim: str | None = None, time: float | None = None,
                   chin: np.ndarray | None = None) -> TargetPoses:
    """The extremal poses animated in a USD layer, in the character's skull space (mm).

    Parameters
    ----------
    path : path-like
        A layer holding (or layered over) the posed character.
    pose_frames : dict, optional
        Pose name -> time code; else read from ``customData["usdjaw:poseFrames"]``.
    jaw_joint, mandible_prim : str, optional
        As for ``usdjaw attach``.
    time : float, optional
        Rest time of an unskinned mandible (default: the ``neutral`` frame, else the start time).
    chin : ndarray, shape (3,), optional
        The rest chin point, skull space, mm (e.g. from landmarks); else the most anterior mandible vertex.

    Returns
    -------
    TargetPoses
        Whole poses (``transform``) for the full adaptation.

    Raises
    ------
    InputError, MeshError
    """
    path = Path(path)
    source = str(path)
    stage = open_stage(path)
    space = asset_space(stage, source)
    rest_time = start_time(stage) if time is None else Usd.TimeCode(time)
    joint = find_jaw_joint(stage, source, jaw_joint, rest_time)
    mandible = find_mesh(stage, source, mandible_prim, MANDIBLE_NAMES, "mandible", joint)
    animation = None
    if joint is not None:
        binding = UsdSkel.BindingAPI(joint.skeleton.GetPrim())
        source_rel = binding.GetAnimationSourceRel()
        targets = source_rel.GetTargets() if source_rel else []
        animation = stage.GetPrimAtPath(targets[0]) if targets else None
    frames = pose_frames or _frames_from_custom_data([animation, mandible, mandible.GetParent(),
                                                      stage.GetDefaultPrim()])
    if not frames:
        raise InputError(f"{source}: which time codes are the poses? give --pose-frames front=F,back=F,left=F,"
                         f"right=F,down=F or author customData {POSE_FRAMES_KEY} on the animation")
    _check_frames(frames, source)
    if time is None and "neutral" in frames:
        rest_time = Usd.TimeCode(frames["neutral"])

    skull_from_world = space.skull_from_world()
    if joint is not None:
        if animation is None or not animation.IsA(UsdSkel.Animation):
            raise InputError(f"{source}: skeleton {joint.skeleton.GetPath()} has no SkelAnimation bound "
                             "(skel:animationSource); pose the jaw joint in a SkelAnimation")
        anim = UsdSkel.Animation(animation)
        names = [str(j) for j in anim.GetJointsAttr().Get() or []]
        if joint.name not in names:
            raise InputError(f"{source}: the animation {animation.GetPath()} does not drive joint {joint.name!r} "
                             f"(it drives {', '.join(names) or 'no joints'})")
        k = names.index(joint.name)
        to_skull = skull_from_world @ joint.parent_to_world()

        def motion(t: float) -> np.ndarray:
            local = numpy_matrix_array(_anim_local(anim, t, source))[k]
            return to_skull @ local @ np.linalg.inv(joint.rest_local) @ np.linalg.inv(to_skull)
    else:
        xformable = UsdGeom.Xformable(mandible)
        rest_world = numpy_matrix(xformable.ComputeLocalToWorldTransform(rest_time))
        to_skull = skull_from_world

        def motion(t: float) -> np.ndarray:
            world = numpy_matrix(xformable.ComputeLocalToWorldTransform(Usd.TimeCode(t)))
            return to_skull @ world @ np.linalg.inv(rest_world) @ np.linalg.inv(to_skull)

    if chin is None:
        rest = space.skull_points(mesh_rest_points(stage, mandible, source, rest_time))
        chin = rest[int(np.argmax(rest[:, 2]))]
    chin = np.asarray(chin, dtype=np.float64)
    poses = []
    for name, t in sorted(frames.items(), key=lambda item: item[1]):
        if name == "neutral":
            continue
        pose = motion(t)
        pose[:3, :3] = _orthonormal(pose[:3, :3])  # float32 quaternions: re-orthonormalise to 1e-7
        poses.append(TargetPose(name=name, chin=transform_points(pose, chin[None])[0], transform=pose))
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    return TargetPoses(poses=poses, landmarks=None, source=source, sha256=digest)


def _anim_local(anim: UsdSkel.Animation, time: float, source: str):
    """The animation's joint-local transforms at ``time`` (translations, rotations, scales composed)."""
    translations = anim.GetTranslationsAttr().Get(time)
    rotations = anim.GetRotationsAttr().Get(time)
    if translations is None or rotations is None or len(translations) != len(rotations):
        raise InputError(f"{source}: {anim.GetPath()} has no translations and rotations per joint at time {time:g}")
    scales = anim.GetScalesAttr().Get(time) or Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)] * len(translations))
    return UsdSkel.MakeTransforms(translations, rotations, scales)


def _orthonormal(rotation: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(rotation)
    return u @ vt
