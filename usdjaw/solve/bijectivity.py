"""How close the chin-point parameterisation comes to a function: paper Eq. 15.

``d_i = max_{j in N_k(i)} G_sigma(|p_j - p_i|) * |J_j - J_i|``: a large value
means two nearby chin points carry very different jaw poses, so no map from
the chin point can reproduce both (paper §6.1, Fig. 10).

The pose difference is measured as the rig fit measures it (Eq. 6 as
implemented in :mod:`usdjaw.solve.traditional`): the Frobenius norm in the
jaw frame with the rotation part scaled by the jaw's size, so it reads as
millimetres of motion at the condyles and the chin rather than depending on
where the capture put its world origin.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from usdjaw.solve.transforms import check_points, check_transforms, invert_rigid

__all__ = ["BIJECTIVITY_NEIGHBOURS", "BIJECTIVITY_SIGMA_MM", "bijectivity_measure"]

BIJECTIVITY_NEIGHBOURS = 10
BIJECTIVITY_SIGMA_MM = 1.0


def bijectivity_measure(
    points: ArrayLike,
    poses: ArrayLike,
    frame: ArrayLike,
    rotation_scale: float,
    k: int = BIJECTIVITY_NEIGHBOURS,
    sigma: float = BIJECTIVITY_SIGMA_MM,
) -> np.ndarray:
    """Eq. 15 for every point.

    Parameters
    ----------
    points : array-like, shape (F, 3)
        Chin points p_f.
    poses : array-like, shape (F, 4, 4)
        Their jaw poses J_f.
    frame : array-like, shape (4, 4)
        Jaw frame C.
    rotation_scale : float
        Millimetres that one unit of rotation-matrix difference counts for.
    k : int
        Neighbours per point (paper: 10).
    sigma : float
        Gaussian falloff in mm (paper: 1 mm).

    Returns
    -------
    d : ndarray, shape (F,)
    """
    p = check_points(points, "points").reshape(-1, 3)
    j = check_transforms(poses, "poses").reshape(-1, 4, 4)
    if len(p) != len(j):
        raise ValueError(f"points and poses must have the same length, got {len(p)} and {len(j)}")
    k = min(k, len(p) - 1)
    if k < 1:
        return np.zeros(len(p))
    c = np.asarray(frame, dtype=np.float64)
    local = invert_rigid(c) @ j @ c
    features = np.concatenate(
        [rotation_scale * local[:, :3, :3].reshape(-1, 9), local[:, :3, 3]], axis=1
    )
    dist, idx = cKDTree(p).query(p, k=k + 1)
    dist, idx = dist[:, 1:], idx[:, 1:]  # drop each point itself
    diff = np.linalg.norm(features[idx] - features[:, None, :], axis=2)
    return np.max(np.exp(-0.5 * (dist / sigma) ** 2) * diff, axis=1)
