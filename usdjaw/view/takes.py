"""Takes to play: a baked SkelAnimation layer or a ground-truth take, and the rig's error against it.

A ground-truth take (``--take``, a corpus-format ``.npz`` such as a
synthetic subject's ``test_gt.npz``) is played as the rig reproduces it:
each frame's chin point (the true pose applied to the rig's neutral chin)
drives :meth:`EmpiricalJawRig.pose_from_chin`, and the per-vertex distance
to the true mandible is the heat map (paper Fig. 9). An animation layer
(``--anim``, what ``usdjaw bake`` writes) is played as baked.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from usdjaw.errors import InputError
from usdjaw.solve.transforms import invert_rigid, transform_points
from usdjaw.view.scene import RigScene

__all__ = ["Take", "TAKE_MISMATCH_MM", "FRAME_MISMATCH_MM", "load_truth_take", "load_animation", "vertex_errors"]

#: A take is refused as made for another rig when the rig, driven by the take's chin points, misses the
#: take's mandible by more than this at the 95th percentile of frames x vertices. Measured with the
#: 64-centre rig of the synthetic human_a: its own held-out take 0.023 mm, human_b's take 0.52 mm,
#: the creature's 23 mm (the relative jaw motions of two humans are alike, so the margin is a factor
#: of 10 on each side, not more).
TAKE_MISMATCH_MM = 0.25

#: Largest difference between any stored array of an animation layer's JawRig and the viewed rig's
#: (a layer baked over the same file composes the same doubles, so any difference is another rig).
FRAME_MISMATCH_MM = 1e-6


@dataclass(frozen=True)
class Take:
    """Frames to play.

    Attributes
    ----------
    source : Path
    times : ndarray, shape (T,)
        Time codes (frames).
    poses : ndarray, shape (T, 4, 4)
        Jaw poses shown.
    truth : ndarray, shape (T, 4, 4) or None
        Ground-truth poses, for the error heat map; None for an animation layer.
    fps : float
    """

    source: Path
    times: np.ndarray
    poses: np.ndarray
    truth: np.ndarray | None
    fps: float


def vertex_errors(pose: np.ndarray, truth: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Per-vertex distance (V,) in mm between the mandible posed by ``pose`` and by ``truth`` (4, 4)."""
    return np.linalg.norm(transform_points(pose, vertices) - transform_points(truth, vertices), axis=-1)


def load_truth_take(path: os.PathLike | str, scene: RigScene, fps: float = 24.0) -> Take:
    """Read a ground-truth take and pose it with the scene's rig.

    Raises
    ------
    InputError
        When the file is not a take, or when it is not this rig's subject:
        the rig then misses its chin points by more than :data:`TAKE_MISMATCH_MM`.
    """
    from usdjaw.io.corpus import load_corpus

    path = Path(path)
    corpus = load_corpus(path)
    truth = np.asarray(corpus.poses, dtype=np.float64)
    rig = scene.rig
    chin = transform_points(truth, rig.reference_point)
    poses, _ = rig.pose_from_chin(chin)
    # Judge by the whole mandible where there is one: the chin alone always matches (it drives the pose).
    probe = scene.mandible.vertices if scene.mandible is not None else rig.manifold.centers
    miss = np.linalg.norm(transform_points(poses, probe) - transform_points(truth, probe), axis=-1)
    p95 = float(np.percentile(miss, 95))
    if p95 > TAKE_MISMATCH_MM:
        raise InputError(
            f"{path}: this take is not of the subject the rig {scene.path} was fitted on: posed by the rig, "
            f"the mandible misses the take's by {p95:.2f} mm (95th percentile over frames and vertices; takes of "
            f"its own subject miss by under {TAKE_MISMATCH_MM:g} mm); open it with the rig fitted on that subject"
        )
    return Take(path, np.asarray(corpus.times, dtype=np.float64), poses, truth, fps)


def _differences(a, b) -> list[str]:
    """Names of the stored rig arrays in which rigs ``a`` and ``b`` differ (beyond :data:`FRAME_MISMATCH_MM`)."""
    pairs = {
        "jaw frame": (a.frame, b.frame),
        "reference point": (a.reference_point, b.reference_point),
        "envelope": (a.envelope.sheets, b.envelope.sheets),
        "RBF centres": (a.manifold.centers, b.manifold.centers),
        "RBF weights": (a.manifold.weights, b.manifold.weights),
    }
    out = []
    for name, (x, y) in pairs.items():
        x, y = np.asarray(x), np.asarray(y)
        if x.shape != y.shape or float(np.abs(x - y).max(initial=0.0)) > FRAME_MISMATCH_MM:
            out.append(name)
    return out


def load_animation(path: os.PathLike | str, scene: RigScene) -> Take:
    """Read the jaw poses of an animation layer written by ``usdjaw bake`` over the scene's rig.

    The jaw joint's local transform is ``J_t C`` (:mod:`usdjaw.author.bake`), so ``J_t`` is that times ``C^-1``.

    Raises
    ------
    InputError
        When the layer has no JawRig or SkelAnimation, or its rig's jaw frame is not the scene's.
    """
    from pxr import Usd, UsdSkel

    from usdjaw.author.convert import numpy_matrix_array
    from usdjaw.author.rig_files import open_rig

    path = Path(path)
    stage, prim, rig = open_rig(path)
    differs = _differences(rig, scene.rig)
    if differs:
        raise InputError(
            f"{path}: this animation was baked for another rig (its JawRig's {', '.join(differs)} differ from "
            f"{scene.path}'s); open it with the rig it was baked over"
        )
    animations = [p for p in stage.Traverse() if p.IsA(UsdSkel.Animation)]
    if not animations:
        raise InputError(f"{path}: no SkelAnimation; bake one with 'usdjaw bake RIG.usda ... -o {path.name}'")
    animation = UsdSkel.Animation(animations[0])
    joints = list(animation.GetJointsAttr().Get() or [])
    joint = prim.GetAttribute("jaw:joint").Get()
    if joint not in joints:
        raise InputError(f"{path}: the SkelAnimation {animations[0].GetPath()} does not animate the rig's joint {joint!r}")
    times = np.array(animation.GetTranslationsAttr().GetTimeSamples(), dtype=np.float64)
    if len(times) == 0:
        raise InputError(f"{path}: the SkelAnimation {animations[0].GetPath()} has no time samples")
    index = joints.index(joint)
    local = np.array([numpy_matrix_array(animation.GetTransforms(Usd.TimeCode(t)))[index] for t in times.tolist()])
    poses = local @ invert_rigid(rig.frame)
    return Take(path, times, poses, None, float(stage.GetTimeCodesPerSecond()))
