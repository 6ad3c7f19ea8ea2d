"""The floor of a take: the error of the best possible function of the chin point (docs/design-notes.md#the-floor).

Any rig driven by the chin point alone (the empirical rig in direct
manipulation) gives one pose per chin point. When the truth also depends on
something else (off-manifold hysteresis, condylar seating, see
:mod:`.realism`), no such rig can follow it: its error on a take is at least
that of the best function ``g(chin)``, the floor. It is estimated with what
only the simulator knows:

1. A true pose is its three-DOF pose ``M_f`` turned by a small rotation
   ``w_f`` about its own chin point (:func:`.realism.apply_turns`). ``M_f``
   is a function of the chin point (the joint model's chin is one-to-one in
   its controls), so the best function of the chin is ``M(c)`` turned by the
   best turn for that chin point, ``E[w | c]``: near that optimum a pose
   that moved the chin would only add error where the weights are largest.
2. ``E[w | c]`` is estimated by a dense nonparametric regression: a
   local-linear fit in chin space over the :data:`NEIGHBOURS` nearest frames
   of a training take, tricube-weighted by distance. The training take is an
   independent, :data:`TRAINING_FACTOR` times longer draw of the same take
   motion and realism (other random streams), so the estimate is
   cross-validated: the take's own frames (and their slow seating) never
   vote on themselves.
3. Each take frame's floor error is the weighted vertex error
   (:func:`usdjaw.solve.vertex_error.weighted_vertex_error`, the held-out
   error's weights) between its true pose and ``M_f`` turned by the
   estimate; the floor is their mean (and p95).

Why this is a lower bound estimate: the regression sees the truth with no
noise and no glitches (those are only in the measured corpus), the take's
own distribution of motion and a dense sample of it, and only the part of
the pose a chin function cannot know is left to estimate; a rig fitted on a
measured corpus has none of this, and any rig that is a function of the
chin has at least the true floor. With realism off the estimate is exactly
zero. Its own estimation error (the noise of a mean over the neighbours)
raises it slightly: doubling the training take changed the floor of random
humans 0-2 (3000 frames) by -0.0009 to +0.0002 mm. It is the expected error
over the motion: on one short take a rig can fall below it by chance
(-0.013 mm on a 375-frame take, tests/test_report.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from usdjaw.errors import InputError
from usdjaw.solve.landmarks import Landmarks, check_landmarks
from usdjaw.solve.transforms import transform_points
from usdjaw.solve.vertex_error import weighted_vertex_error

__all__ = ["NEIGHBOURS", "TRAINING_FACTOR", "Floor", "chin_floor", "local_linear"]

#: Training frames that estimate the best turn at each chin point.
NEIGHBOURS = 48
#: The training take is this many times longer than the take.
TRAINING_FACTOR = 10


@dataclass(frozen=True)
class Floor:
    """The floor of one take.

    Attributes
    ----------
    mean_mm, p95_mm : float
        Of the per-frame weighted vertex error of the best chin function.
    errors : ndarray, shape (T,)
    """

    mean_mm: float
    p95_mm: float
    errors: np.ndarray

    def to_dict(self) -> dict:
        return {"mean_mm": self.mean_mm, "p95_mm": self.p95_mm, "method": "best turn about the chin by local-linear "
                f"k-NN ({NEIGHBOURS}) over an independent take {TRAINING_FACTOR}x longer"}


def chin_floor(
    true_poses: ArrayLike,
    turns: ArrayLike,
    training_chin: ArrayLike,
    training_turns: ArrayLike,
    landmarks: Landmarks | dict[str, np.ndarray],
    vertices: ArrayLike,
) -> Floor:
    """Estimate the floor of a take (module docstring).

    Parameters
    ----------
    true_poses : array_like, shape (T, 4, 4)
        True poses of the take (three-DOF poses turned by ``turns``).
    turns : array_like, shape (T, 3)
        Their turns about the chin point (rotation vectors, rad).
    training_chin, training_turns : array_like, shape (N, 3)
        Chin points and turns of the independent training take.
    landmarks : Landmarks or mapping
    vertices : array_like, shape (N, 3)
        Mandible at neutral (the error's vertices, weighted as in the held-out error).

    Returns
    -------
    Floor
    """
    lm = check_landmarks(landmarks)
    poses = np.asarray(true_poses, dtype=np.float64)
    w = np.asarray(turns, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or w.shape != (len(poses), 3):
        raise InputError(f"chin_floor: poses (T, 4, 4) and turns (T, 3) needed; got {poses.shape}, {w.shape}")
    train_c = np.asarray(training_chin, dtype=np.float64)
    train_w = np.asarray(training_turns, dtype=np.float64)
    if train_c.shape != train_w.shape or len(train_c) < 4 * NEIGHBOURS:
        raise InputError(f"chin_floor: the training take needs >= {4 * NEIGHBOURS} chin points and as many turns")
    chin = transform_points(poses, lm.chin)
    best = local_linear(train_c, train_w, chin, NEIGHBOURS)
    # Undo the true turn (about the chin, which it keeps) and apply the best one instead.
    rot_true = Rotation.from_rotvec(w).as_matrix()
    rot_best = Rotation.from_rotvec(best).as_matrix()
    change = np.einsum("fij,fkj->fik", rot_best, rot_true)  # R_best R_true^T
    moved = np.zeros_like(poses)
    moved[:, :3, :3] = change
    moved[:, :3, 3] = chin - np.einsum("fij,fj->fi", change, chin)
    moved[:, 3, 3] = 1.0
    v = np.asarray(vertices, dtype=np.float64)
    errors = weighted_vertex_error(moved @ poses, poses, v, lm.vertex_weights(v))
    return Floor(float(errors.mean()), float(np.percentile(errors, 95)), errors)


def local_linear(points: np.ndarray, values: np.ndarray, queries: np.ndarray, neighbours: int) -> np.ndarray:
    """Tricube-weighted local-linear regression of ``values`` (N, D) on ``points`` (N, 3) at ``queries`` (Q, 3)."""
    dist, idx = cKDTree(points).query(queries, k=neighbours)
    radius = np.maximum(dist[:, -1:], 1e-9) * 1.0001
    wt = np.sqrt((1.0 - (dist / radius) ** 3) ** 3)  # (Q, k)
    design = np.concatenate([np.ones(idx.shape + (1,)), points[idx] - queries[:, None, :]], axis=2) * wt[..., None]
    # A small ridge on the slope keeps degenerate neighbourhoods (a straight path) well posed.
    ridge = np.diag([0.0, 1.0, 1.0, 1.0]) * 1e-6 * (radius[:, 0, None, None] ** 2) * neighbours
    normal = np.einsum("qki,qkj->qij", design, design) + ridge
    rhs = np.einsum("qki,qkd->qid", design, values[idx] * wt[..., None])
    return np.linalg.solve(normal, rhs)[:, 0, :]
