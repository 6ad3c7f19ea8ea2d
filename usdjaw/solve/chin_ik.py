"""A traditional rig driven by a chin point: the parameters that put its chin there (for comparisons).

A traditional rig (paper Eq. 1, ``J = C Rx Ry Rz T(t) C^-1`` with some of
Theta fixed at zero) has no chin control of its own. To compare it with the
empirical rig under the same direct manipulation, :func:`traditional_pose_for_chin`
solves for the rig's free parameters that move the neutral chin point onto
the requested one, least squares. The 3-DOF rig has as many unknowns as the
chin has coordinates; the 5- and 6-DOF rigs have more, so a small pull
towards the previous solution picks one (the motion that changes least).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from usdjaw.solve.traditional import ROTATION_SCALE_MM, rig_dofs
from usdjaw.solve.transforms import matrix_from_rig_params

__all__ = ["traditional_pose_for_chin"]

#: Weight of the pull towards the previous parameters, per mm (translations) or per
#: ROTATION_SCALE_MM mm of arc (rotations), for rigs with more unknowns than 3. Small enough that the
#: chin still lands within about a micrometre when the rig can reach it.
PULL = 1e-4


def traditional_pose_for_chin(rig: str, frame: np.ndarray, reference_point: np.ndarray, chin: np.ndarray,
                              guess: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """The pose of a traditional rig whose chin is nearest ``chin``.

    Parameters
    ----------
    rig : str
        ``"1dof"``, ``"3dof"``, ``"5dof"`` or ``"6dof"``.
    frame : ndarray, shape (4, 4)
        The rig's fitted jaw frame C(o).
    reference_point : ndarray, shape (3,)
        The neutral chin point, skull space, mm.
    chin : ndarray, shape (3,)
        The chin point asked for.
    guess : ndarray, shape (6,), optional
        Start (and, for more than 3 unknowns, the parameters to stay near): the previous solution.

    Returns
    -------
    params : ndarray, shape (6,)
        Theta, zero outside the rig's DOF.
    pose : ndarray, shape (4, 4)
    miss_mm : float
        Distance from the rig's chin to ``chin`` (0 up to rounding where the rig reaches it).
    """
    dofs = np.array(rig_dofs(rig))
    c = np.asarray(frame, dtype=np.float64)
    p0 = np.asarray(reference_point, dtype=np.float64)
    target = np.asarray(chin, dtype=np.float64).reshape(3)
    start = np.zeros(6) if guess is None else np.asarray(guess, dtype=np.float64).copy()
    scale = np.where(dofs < 3, ROTATION_SCALE_MM, 1.0)
    pull = PULL if len(dofs) > 3 else 0.0

    def full(x):
        theta = np.zeros(6)
        theta[dofs] = x
        return theta

    def residual(x):
        pose = matrix_from_rig_params(full(x), c)
        miss = pose[:3, :3] @ p0 + pose[:3, 3] - target
        return np.concatenate([miss, pull * scale * (x - start[dofs])]) if pull else miss

    x = least_squares(residual, start[dofs], method="trf" if len(dofs) < 3 else "lm", xtol=1e-14, ftol=1e-14,
                      gtol=1e-14).x
    theta = full(x)
    pose = matrix_from_rig_params(theta, c)
    return theta, pose, float(np.linalg.norm(pose[:3, :3] @ p0 + pose[:3, 3] - target))
