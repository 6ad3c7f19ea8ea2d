"""The spatial outlier test: a frame against its neighbours in chin space (docs/design-notes.md#outlier-frames).

The temporal test (:mod:`usdjaw.solve.outliers`) compares a frame with the
frames just before and after it. This one compares it with the frames whose
chin points are nearest, wherever they are in time: on a jaw that the rig
can follow, the condyles are (nearly) a function of the chin point, so a
frame whose condyles are far from what its chin-space neighbours predict
is off the jaw's manifold. Off-manifold behaviour of real jaws (hysteresis,
condylar seating) spreads clean frames too, so the distance is judged
against the spread of all frames (MAD-scaled), not against a fixed figure.

1. For every frame, the :data:`SPACE_NEIGHBOURS` nearest kept frames in chin
   space, leaving out the frame and its :data:`TIME_GAP` neighbours in time
   on each side (they would vote for a slow glitch's own trajectory).
2. A local-linear fit of the condyle points (6 coordinates) on the chin
   point over them, tricube-weighted by chin distance, predicts the frame's
   condyles; the residual is the larger condyle distance (mm).
3. The scale is the median plus :data:`SPACE_FACTOR` times the MAD-based
   standard deviation (1.4826 MAD) of all residuals.

Pure numpy and scipy.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["SPACE_NEIGHBOURS", "TIME_GAP", "SPACE_FACTOR", "spatial_residuals", "spatial_limit"]

#: Chin-space neighbours that predict a frame's condyles.
SPACE_NEIGHBOURS = 16
#: Frames this close in time to the tested one do not vote.
TIME_GAP = 2
#: Robust standard deviations above the median residual at which a frame is off the manifold.
SPACE_FACTOR = 6.0


def spatial_residuals(x: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """Distance (mm) of every frame's condyles to their prediction from its chin-space neighbours, (F,).

    Parameters
    ----------
    x : ndarray, shape (F, 9)
        Chin, left and right condyle per frame (mm), in that order.
    kept : ndarray of bool, shape (F,)
        Frames that may predict others.

    Returns
    -------
    residuals : ndarray, shape (F,)
    """
    chin, condyles = x[:, :3], x[:, 3:9]
    index = np.flatnonzero(kept)
    k = min(len(index), SPACE_NEIGHBOURS + 2 * TIME_GAP + 1)
    out = np.zeros(len(x))
    if k < SPACE_NEIGHBOURS:
        return out
    dist, nb = cKDTree(chin[index]).query(chin, k=k)
    nb = index[nb]
    away = np.abs(nb - np.arange(len(x))[:, None]) > TIME_GAP
    # The first SPACE_NEIGHBOURS of each row that are away in time (rows keep their distance order).
    rank = np.cumsum(away, axis=1)
    use = away & (rank <= SPACE_NEIGHBOURS)
    radius = np.max(np.where(use, dist, 0.0), axis=1, keepdims=True) * 1.0001 + 1e-9
    w = np.where(use, (1.0 - np.minimum(dist / radius, 1.0) ** 3) ** 3, 0.0)
    sw = np.sqrt(w)
    design = np.concatenate([np.ones(nb.shape + (1,)), chin[nb] - chin[:, None, :]], axis=2) * sw[..., None]
    normal = np.einsum("fki,fkj->fij", design, design)
    normal += np.diag([0.0, 1.0, 1.0, 1.0]) * (1e-6 * radius[:, :, None] ** 2 * w.sum(axis=1)[:, None, None] + 1e-12)
    rhs = np.einsum("fki,fkc->fic", design, condyles[nb] * sw[..., None])
    pred = np.linalg.solve(normal, rhs)[:, 0, :]
    diff = (condyles - pred).reshape(len(x), 2, 3)
    return np.linalg.norm(diff, axis=2).max(axis=1)


def spatial_limit(residuals: np.ndarray, kept: np.ndarray) -> float:
    """Median plus :data:`SPACE_FACTOR` robust standard deviations of the kept residuals (mm)."""
    r = residuals[kept]
    median = float(np.median(r))
    return median + SPACE_FACTOR * 1.4826 * float(np.median(np.abs(r - median)))
