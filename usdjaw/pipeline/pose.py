"""Poses for slider or chin curves: what ``usdjaw pose`` does, and the evaluation ``usdjaw bake`` shares.

See ``docs/architecture.md``.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from usdjaw.io.atomic import atomic_outputs, check_outputs
from usdjaw.io.curves import read_curves

__all__ = ["POSE_COLUMNS", "CurveEvaluation", "PoseRun", "evaluate_curves", "pose_file"]

#: Columns of the CSV :func:`pose_file` writes (J row-major, column-vector convention).
POSE_COLUMNS = ("frame", "sx", "sy", "sz", "x", "y", "z", "inside") + tuple(
    f"m{i}{j}" for i in range(4) for j in range(4)
)


@dataclass
class CurveEvaluation:
    """A rig evaluated on curves.

    Attributes
    ----------
    sliders, chin : ndarray, shape (F, 3)
        Sliders in [0, 1] and chin points on the envelope (skull space, mm).
    inside : ndarray, shape (F,) bool
        False where a chin point lay outside the envelope and was projected onto it.
    poses : ndarray, shape (F, 4, 4)
    """

    sliders: np.ndarray
    chin: np.ndarray
    inside: np.ndarray
    poses: np.ndarray

    @property
    def outside(self) -> int:
        """How many chin points were projected onto the envelope."""
        return int((~self.inside).sum())


@dataclass
class PoseRun:
    """What :func:`pose_file` wrote: the CSV and the evaluation in it (``frames`` (F,))."""

    path: Path
    frames: np.ndarray
    evaluation: CurveEvaluation


def evaluate_curves(rig, kind: str, values: np.ndarray) -> CurveEvaluation:
    """Evaluate an ``EmpiricalJawRig`` on curves of ``kind`` ("sliders" or "chin"), values (F, 3)."""
    if kind == "sliders":
        sliders = np.clip(values, 0.0, 1.0)
        poses = rig.pose_from_sliders(values)
        chin = rig.chin_from_sliders(sliders)
        inside = np.ones(len(values), dtype=bool)
    else:
        poses, inside = rig.pose_from_chin(values)
        chin = rig.envelope.project(values)[0]
        sliders = rig.sliders_from_chin(chin)
    return CurveEvaluation(sliders, chin, inside, poses)


def pose_file(rig_path: Path, curves_path: Path, kind: str, output: Path, *, prim: str | None = None,
              force: bool = False) -> PoseRun:
    """Write the rig's poses for a curves CSV as CSV :data:`POSE_COLUMNS`.

    Parameters
    ----------
    rig_path : Path
        USD file with a JawRig prim (``prim`` picks one when it holds several).
    curves_path : Path
        CSV ``frame,sx,sy,sz`` (``kind="sliders"``) or ``frame,x,y,z`` (``kind="chin"``).
    output : Path
    force : bool

    Returns
    -------
    PoseRun
    """
    from usdjaw.author.rig_files import load_rig

    check_outputs([output], force, inputs=[rig_path, curves_path], suffixes=(".csv",))
    frames, values = read_curves(curves_path, kind)
    rig = load_rig(rig_path, prim)
    ev = evaluate_curves(rig, kind, values)
    with atomic_outputs([output], force=force) as (tmp,):
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh, lineterminator="\n")
            writer.writerow(POSE_COLUMNS)
            for f, s, p, ok, m in zip(frames, ev.sliders, ev.chin, ev.inside, ev.poses):
                frame = str(int(f)) if float(f).is_integer() else repr(float(f))
                writer.writerow([frame, *map(repr, map(float, s)), *map(repr, map(float, p)), int(ok),
                                 *map(repr, map(float, m.ravel()))])
    return PoseRun(Path(output), frames, ev)
