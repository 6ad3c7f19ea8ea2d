"""Jaw motion of an existing shot: the animated joint of a SkelAnimation, or an animated Xform.

Legacy jaw rigs (a hinge plus a slide) animate one joint. Its motion, as a
jaw pose J_t relative to the skull (docs/conventions.md#jaw-poses), is

- for a joint of a SkelAnimation (``--from-joint skull/jaw``): the joint's
  skeleton-space transform at t times the inverse of its skeleton-space rest
  transform, both from the Skeleton that the animation drives
  (``skel:animationSource``). Skeleton space is taken as skull space: the
  skull (the joint's parent) does not move in the shot;
- for an Xform (``--from-joint /Shot/Jaw``): its local-to-world transform at
  t times the inverse of the one at rest, the Xform's default (unanimated)
  value, or its first time sample when it has none.

Translations are converted to millimetres from the stage's ``metersPerUnit``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from pxr import Usd, UsdGeom, UsdSkel

from usdjaw.author.convert import numpy_matrix, numpy_matrix_array
from usdjaw.author.stage import millimetres_per_unit, open_stage
from usdjaw.errors import InputError
from usdjaw.solve.transforms import invert_rigid

__all__ = ["read_joint_motion"]


def _to_mm(poses: np.ndarray, scale: float) -> np.ndarray:
    out = poses.copy()
    out[:, :3, 3] *= scale
    return out


def _skel_motion(stage: Usd.Stage, path: Path, joint: str) -> tuple[np.ndarray, np.ndarray]:
    animations = [p for p in stage.Traverse() if p.IsA(UsdSkel.Animation)
                  and joint in list(UsdSkel.Animation(p).GetJointsAttr().Get() or [])]
    if len(animations) != 1:
        raise InputError(f"{path}: joint {joint!r} is animated by {len(animations)} SkelAnimation prims; "
                         "give a file with exactly one (or an Xform prim path starting with '/')")
    anim = animations[0]
    skeletons = [UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton)
                 and anim.GetPath() in UsdSkel.BindingAPI(p).GetAnimationSourceRel().GetForwardedTargets()]
    if len(skeletons) != 1:
        raise InputError(f"{path}: {anim.GetPath()} drives {len(skeletons)} Skeleton(s); the rest pose of "
                         f"{joint!r} comes from the one Skeleton whose skel:animationSource is the animation")
    cache = UsdSkel.Cache()
    query = cache.GetSkelQuery(skeletons[0])
    joints = [str(j) for j in query.GetJointOrder()]
    if joint not in joints:
        raise InputError(f"{path}: skeleton {skeletons[0].GetPath()} has no joint {joint!r}; its joints are {joints}")
    index = joints.index(joint)
    times = np.array(query.GetAnimQuery().GetJointTransformTimeSamples(), dtype=np.float64)
    if len(times) == 0:
        raise InputError(f"{path}: {anim.GetPath()} has no time samples; there is no motion to convert")
    rest = numpy_matrix_array(query.ComputeJointSkelTransforms(Usd.TimeCode.Default(), True))[index]
    posed = np.stack([numpy_matrix_array(query.ComputeJointSkelTransforms(Usd.TimeCode(t)))[index]
                      for t in times.tolist()])
    return times, posed @ invert_rigid(rest)


def _xform_motion(stage: Usd.Stage, path: Path, prim_path: str) -> tuple[np.ndarray, np.ndarray]:
    prim = stage.GetPrimAtPath(prim_path)
    if not prim or not prim.IsA(UsdGeom.Xformable):
        raise InputError(f"{path}: no Xformable prim at {prim_path}; give the animated jaw Xform's path")
    xformable = UsdGeom.Xformable(prim)
    times = np.array(xformable.GetTimeSamples(), dtype=np.float64)
    if len(times) == 0:
        raise InputError(f"{path}: {prim_path} has no time samples on its xformOps; there is no motion to convert")
    ops = xformable.GetOrderedXformOps()
    at_rest = Usd.TimeCode.Default() if all(op.GetAttr().HasAuthoredValue() and op.GetAttr().Get() is not None
                                            for op in ops) else Usd.TimeCode(times[0])
    cache = UsdGeom.XformCache(at_rest)
    rest = numpy_matrix(cache.GetLocalToWorldTransform(prim))
    posed = []
    for t in times.tolist():
        cache.SetTime(Usd.TimeCode(t))
        posed.append(numpy_matrix(cache.GetLocalToWorldTransform(prim)))
    return times, np.stack(posed) @ np.linalg.inv(rest)


def read_joint_motion(path: os.PathLike | str, joint: str) -> tuple[np.ndarray, np.ndarray]:
    """The jaw poses a legacy animation gives its joint (see the module docstring).

    Parameters
    ----------
    path : path-like
        The shot's layer.
    joint : str
        A joint of a SkelAnimation (``skull/jaw``), or an Xform prim path (``/Shot/Jaw``).

    Returns
    -------
    times : ndarray, shape (T,)
    poses : ndarray, shape (T, 4, 4)
        Jaw poses relative to the skull, mm, column-vector.

    Raises
    ------
    InputError
    """
    path = Path(path)
    stage = open_stage(path)
    scale = millimetres_per_unit(stage)
    times, poses = _xform_motion(stage, path, joint) if joint.startswith("/") else _skel_motion(stage, path, joint)
    return times, _to_mm(poses, scale)
