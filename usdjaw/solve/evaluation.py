"""Measuring fitted rigs with the weighted vertex error (paper §6.1), on their corpus or a held-out take.

The rigs come from the registry of :mod:`usdjaw.solve.rigs`. See ``docs/architecture.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from usdjaw.progress import Progress
from usdjaw.solve.landmarks import Landmarks, check_landmarks
from usdjaw.solve.rigs import EmpiricalRig, FittedRig, get_rig
from usdjaw.solve.traditional import TraditionalFit
from usdjaw.solve.vertex_error import weighted_vertex_error

__all__ = [
    "ErrorStats",
    "error_stats",
    "proxy_mandible_points",
    "RigEvaluation",
    "evaluate_fitted",
    "fit_and_evaluate",
    "held_out_errors",
    "evaluate_empirical",
]


@dataclass(frozen=True)
class ErrorStats:
    """Summary of per-frame errors, millimetres."""

    mean_mm: float
    p95_mm: float
    max_mm: float

    def to_dict(self) -> dict[str, float]:
        return {"mean_mm": self.mean_mm, "p95_mm": self.p95_mm, "max_mm": self.max_mm}


def error_stats(errors: ArrayLike) -> ErrorStats:
    """Mean, 95th percentile and max of per-frame errors (F,)."""
    e = np.asarray(errors, dtype=np.float64)
    return ErrorStats(float(e.mean()), float(np.percentile(e, 95)), float(e.max()))


def proxy_mandible_points(landmarks: Landmarks | dict[str, np.ndarray], per_edge: int = 16) -> np.ndarray:
    """Stand-in for a mandible mesh when none is given: the landmark triangle's edges.

    Points along condyle-to-condyle and each condyle-to-chin edge, so the
    error still weighs the back and the front of the jaw.

    Returns
    -------
    points : ndarray, shape (3 * per_edge, 3)
    """
    landmarks = check_landmarks(landmarks)
    left, right, chin = landmarks.condyle_left, landmarks.condyle_right, landmarks.chin
    u = np.linspace(0.0, 1.0, per_edge, endpoint=False)[:, None]
    return np.concatenate([left + u * (right - left), right + u * (chin - right), chin + u * (left - chin)])


@dataclass
class RigEvaluation:
    """A fitted rig's record on its corpus and its per-frame weighted vertex error.

    Attributes
    ----------
    fit : TraditionalFit
        What ``fit.json`` / ``fit.npz`` store (:meth:`FittedRig.corpus_fit`).
    errors : ndarray, shape (F,)
    stats : ErrorStats
    """

    fit: TraditionalFit
    errors: np.ndarray
    stats: ErrorStats


def _error_points(landmarks: Landmarks, vertices: ArrayLike | None) -> tuple[np.ndarray, np.ndarray]:
    """The error metric's points (N, 3) (the landmark proxy without a mesh) and their weights (N,)."""
    points = proxy_mandible_points(landmarks) if vertices is None else np.asarray(vertices, float)
    return points, landmarks.vertex_weights(points)


def evaluate_fitted(
    fitted: FittedRig, poses: ArrayLike, landmarks: Landmarks | dict[str, np.ndarray], vertices: ArrayLike | None = None
) -> RigEvaluation:
    """Measure a fitted rig on the corpus ``poses`` (F, 4, 4) it was fitted to (paper §6.1).

    Parameters
    ----------
    fitted : FittedRig
    poses : array-like, shape (F, 4, 4)
    landmarks : Landmarks or mapping
    vertices : array-like, shape (N, 3), optional
        Mandible vertices at neutral; the landmark proxy when omitted.

    Returns
    -------
    RigEvaluation
    """
    landmarks = check_landmarks(landmarks)
    fit = fitted.corpus_fit()
    points, weights = _error_points(landmarks, vertices)
    errors = weighted_vertex_error(fit.poses, np.asarray(poses, float), points, weights)
    return RigEvaluation(fit=fit, errors=errors, stats=error_stats(errors))


def fit_and_evaluate(
    poses: ArrayLike,
    landmarks: Landmarks | dict[str, np.ndarray],
    rig: str,
    vertices: ArrayLike | None = None,
    progress: Progress | None = None,
) -> RigEvaluation:
    """Fit a rig of the registry (paper Eq. 8 for the traditional ones) and measure it (paper §6.1).

    Parameters
    ----------
    poses : array-like, shape (F, 4, 4)
    landmarks : Landmarks or mapping
        ``condyle_left``, ``condyle_right``, ``chin`` (3,) in mm.
    rig : str
        A name of :data:`usdjaw.solve.rigs.RIGS`, e.g. ``"3dof"``.
    vertices : array-like, shape (N, 3), optional
        Mandible vertices at neutral; the landmark proxy when omitted.
    progress : Progress, optional
        Receives the fit's steps (``usdjaw.progress``); None reports nothing.

    Returns
    -------
    RigEvaluation
    """
    landmarks = check_landmarks(landmarks)
    return evaluate_fitted(get_rig(rig).fit(poses, landmarks, progress=progress), poses, landmarks, vertices)


def held_out_errors(
    corpus_poses: ArrayLike,
    take_poses: ArrayLike,
    landmarks: Landmarks | dict[str, np.ndarray],
    vertices: ArrayLike,
    rigs: tuple[str, ...] = ("1dof", "3dof", "5dof"),
    empirical=None,
) -> dict[str, np.ndarray]:
    """Per-frame weighted error of rigs fitted on a corpus, on a held-out take.

    Each rig reproduces the take with what it got from the corpus
    (:meth:`FittedRig.reproduce`): a traditional rig keeps its origin and
    takes its best parameters for each take frame; the empirical rig is
    driven by the take's chin points alone (direct manipulation).

    Parameters
    ----------
    corpus_poses : array-like, shape (F, 4, 4)
    take_poses : array-like, shape (T, 4, 4)
        Ground truth of the take.
    landmarks : Landmarks or mapping
    vertices : array-like, shape (N, 3)
        Mandible at neutral.
    rigs : tuple of str
        Registry names of the rigs to fit on the corpus and evaluate.
    empirical : EmpiricalJawRig, optional
        An empirical rig already fitted on the corpus, evaluated as ``"empirical"``.

    Returns
    -------
    errors : dict of name -> ndarray, shape (T,)
    """
    landmarks = check_landmarks(landmarks)
    take = np.asarray(take_poses, dtype=np.float64)
    v = np.asarray(vertices, dtype=np.float64)
    _, weights = _error_points(landmarks, v)
    fitted = {name: get_rig(name).fit(corpus_poses, landmarks) for name in rigs}
    if empirical is not None:
        fitted["empirical"] = EmpiricalRig.wrap(empirical, corpus_poses, landmarks)
    return {name: weighted_vertex_error(rig.reproduce(take), take, v, weights) for name, rig in fitted.items()}


def evaluate_empirical(
    rig, poses: ArrayLike, landmarks: Landmarks | dict[str, np.ndarray], vertices: ArrayLike | None = None
) -> RigEvaluation:
    """The empirical rig driven by a corpus's own chin points, as a :class:`RigEvaluation`.

    ``fit.params`` are Phi(p_f) and ``fit.poses`` the rig's poses; the cost is
    NaN (see :meth:`FittedEmpiricalRig.corpus_fit`).
    """
    landmarks = check_landmarks(landmarks)
    return evaluate_fitted(EmpiricalRig.wrap(rig, poses, landmarks), poses, landmarks, vertices)
