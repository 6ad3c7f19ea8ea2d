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
    hysteresis : ndarray, shape (F,), optional
        The hysteresis state h that posed each frame; None for a rig without a hysteresis term.
    """

    sliders: np.ndarray
    chin: np.ndarray
    inside: np.ndarray
    poses: np.ndarray
    hysteresis: np.ndarray | None = None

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


def evaluate_curves(rig, kind: str, values: np.ndarray, *, fps: float = 24.0,
                    hysteresis: np.ndarray | None = None) -> CurveEvaluation:
    """Evaluate an ``EmpiricalJawRig`` on curves of ``kind`` ("sliders" or "chin"), values (F, 3).

    A rig with an active hysteresis term (:class:`~usdjaw.solve.hysteresis_rig.HysteresisJawRig`) takes h
    per frame from ``hysteresis`` (F,) when given (e.g. an authored ``jaw:hysteresis``), else from the
    curves' own motion, sampled at ``fps`` (zero-phase filter); any other rig ignores both.
    """
    if getattr(rig, "delta", None) is not None:
        return _evaluate_hysteresis(rig, kind, values, fps, hysteresis)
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


def _evaluate_hysteresis(rig, kind, values, fps, hysteresis) -> CurveEvaluation:
    if kind == "sliders":
        sliders = np.clip(values, 0.0, 1.0)
        chin = rig.chin_from_sliders(sliders)
        inside = np.ones(len(values), dtype=bool)
        h = rig.hysteresis_from_sliders(sliders, fps) if hysteresis is None else hysteresis
        poses = rig.pose_from_sliders(values, h)
    else:
        chin, inside = rig.envelope.project(values)
        h = rig.hysteresis_from_chin(chin, fps) if hysteresis is None else hysteresis
        poses = rig.pose_from_chin(chin, h)[0]
        sliders = rig.sliders_from_chin(chin)
    return CurveEvaluation(sliders, chin, inside, poses, np.asarray(h, dtype=np.float64))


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
    from usdjaw.author.rig_files import open_rig

    check_outputs([output], force, inputs=[rig_path, curves_path], suffixes=(".csv",))
    frames, values = read_curves(curves_path, kind)
    stage, _, rig = open_rig(rig_path, prim)
    ev = evaluate_curves(rig, kind, values, fps=stage.GetTimeCodesPerSecond())
    # A hysteresis rig's CSV adds the state h that posed each frame as a last column.
    extra = [] if ev.hysteresis is None else [[repr(float(h))] for h in ev.hysteresis]
    with atomic_outputs([output], force=force) as (tmp,):
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh, lineterminator="\n")
            writer.writerow(POSE_COLUMNS + (("h",) if extra else ()))
            for i, (f, s, p, ok, m) in enumerate(zip(frames, ev.sliders, ev.chin, ev.inside, ev.poses)):
                frame = str(int(f)) if float(f).is_integer() else repr(float(f))
                writer.writerow([frame, *map(repr, map(float, s)), *map(repr, map(float, p)), int(ok),
                                 *map(repr, map(float, m.ravel())), *(extra[i] if extra else [])])
    return PoseRun(Path(output), frames, ev)
