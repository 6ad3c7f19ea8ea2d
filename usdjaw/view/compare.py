"""A traditional rig beside the empirical one, driven by the same chin point (paper Fig. 8's comparison).

The traditional rig comes from ``usdjaw fit CORPUS --rig 3dof --out DIR``:
its ``fit.json`` names the rig kind and holds the fitted jaw frame C(o).
For each chin point the viewer shows, :func:`usdjaw.solve.chin_ik.traditional_pose_for_chin`
finds the rig's parameters that put its chin there, and the viewer draws a
second mandible with that pose, so the difference between the rigs shows.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from usdjaw.errors import InputError
from usdjaw.solve.chin_ik import traditional_pose_for_chin
from usdjaw.solve.traditional import TRADITIONAL_RIGS
from usdjaw.solve.transforms import transform_points
from usdjaw.view.scene import RigScene

__all__ = ["TraditionalRig", "load_traditional", "AXIS_MISMATCH"]

#: Largest angle (radians) between the jaw frame axes of the traditional fit and the empirical rig. Both
#: take their axes from the same landmarks (only the origin is fitted), so a larger one is another subject.
AXIS_MISMATCH = 1e-6


@dataclass
class TraditionalRig:
    """A fitted traditional rig: its kind, jaw frame and the last parameters solved for."""

    source: Path
    rig: str
    frame: np.ndarray
    reference_point: np.ndarray
    last: np.ndarray = field(default_factory=lambda: np.zeros(6))

    def pose_for_chin(self, chin: np.ndarray) -> tuple[np.ndarray, float]:
        """The rig's pose (4, 4) whose chin is nearest ``chin``, and how far it misses (mm)."""
        self.last, pose, miss = traditional_pose_for_chin(self.rig, self.frame, self.reference_point, chin, self.last)
        return pose, miss

    def difference_mm(self, pose: np.ndarray, other: np.ndarray, vertices: np.ndarray) -> float:
        """Largest distance between the mandible posed by this rig and by the empirical one."""
        return float(np.linalg.norm(transform_points(pose, vertices) - transform_points(other, vertices), axis=1).max())


def load_traditional(path: os.PathLike | str, scene: RigScene) -> TraditionalRig:
    """Read a traditional rig's ``fit.json`` (or the folder holding it) fitted on the scene rig's subject.

    Raises
    ------
    InputError
        When the file is not a fit.json, the rig is not a traditional one, or its jaw frame's axes are not
        those of the scene's rig (fitted on another subject).
    """
    path = Path(path)
    if path.is_dir():
        path = path / "fit.json"
    try:
        summary = json.loads(path.read_text())
        rig, frame = summary["rig"], np.array(summary["frame"], dtype=np.float64)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{path}: not a fit.json of 'usdjaw fit --rig 3dof --out DIR' ({exc})") from None
    if rig not in TRADITIONAL_RIGS:
        raise InputError(f"{path}: rig {rig!r} is not a traditional rig ({', '.join(TRADITIONAL_RIGS)}); "
                         "compare with one fitted by 'usdjaw fit CORPUS --rig 3dof --out DIR'")
    if frame.shape != (4, 4) or not np.isfinite(frame).all():
        raise InputError(f"{path}: 'frame' must be a finite 4x4 matrix")
    cosines = np.clip(np.einsum("ij,ij->j", frame[:3, :3], scene.rig.frame[:3, :3]), -1.0, 1.0)
    angle = float(np.arccos(cosines).max())
    if angle > AXIS_MISMATCH:
        raise InputError(f"{path}: its jaw frame's axes differ from those of {scene.path} by {np.degrees(angle):.3g} "
                         "degrees; it was fitted on another subject's landmarks")
    return TraditionalRig(path, rig, frame, np.asarray(scene.rig.reference_point, dtype=np.float64))
