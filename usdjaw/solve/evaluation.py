"""Fitting a rig to a corpus and measuring it with the weighted vertex error."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from usdjaw.progress import Progress
from usdjaw.solve.frame import jaw_frame
from usdjaw.solve.traditional import TraditionalFit, fit_traditional
from usdjaw.solve.transforms import transform_points
from usdjaw.solve.vertex_error import vertex_weights, weighted_vertex_error

__all__ = [
    "ErrorStats",
    "error_stats",
    "proxy_mandible_points",
    "RigEvaluation",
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


def proxy_mandible_points(landmarks: dict[str, np.ndarray], per_edge: int = 16) -> np.ndarray:
    """Stand-in for a mandible mesh when none is given: the landmark triangle's edges.

    Points along condyle-to-condyle and each condyle-to-chin edge, so the
    error still weighs the back and the front of the jaw.

    Returns
    -------
    points : ndarray, shape (3 * per_edge, 3)
    """
    left, right, chin = (np.asarray(landmarks[k], float) for k in ("condyle_left", "condyle_right", "chin"))
    u = np.linspace(0.0, 1.0, per_edge, endpoint=False)[:, None]
    return np.concatenate([left + u * (right - left), right + u * (chin - right), chin + u * (left - chin)])


@dataclass
class RigEvaluation:
    """A fitted traditional rig and its per-frame weighted vertex error."""

    fit: TraditionalFit
    errors: np.ndarray
    stats: ErrorStats


def fit_and_evaluate(
    poses: ArrayLike,
    landmarks: dict[str, np.ndarray],
    rig: str,
    vertices: ArrayLike | None = None,
    progress: Progress | None = None,
) -> RigEvaluation:
    """Fit a traditional rig (paper Eq. 8) and measure it (paper §6.1).

    Parameters
    ----------
    poses : array-like, shape (F, 4, 4)
    landmarks : dict
        ``condyle_left``, ``condyle_right``, ``chin`` (3,) in mm.
    rig : {"1dof", "3dof", "5dof", "6dof"}
    vertices : array-like, shape (N, 3), optional
        Mandible vertices at neutral; the landmark proxy when omitted.
    progress : Progress, optional
        Receives the fit's steps (``usdjaw.progress``); None reports nothing.

    Returns
    -------
    RigEvaluation
    """
    frame = jaw_frame(landmarks["condyle_left"], landmarks["condyle_right"], landmarks["chin"])
    reach = float(np.linalg.norm(landmarks["chin"] - frame[:3, 3]))
    fit = fit_traditional(poses, frame, rig, rotation_scale=reach, progress=progress)
    points = proxy_mandible_points(landmarks) if vertices is None else np.asarray(vertices, float)
    weights = vertex_weights(points, frame, landmarks["chin"])
    errors = weighted_vertex_error(fit.poses, np.asarray(poses, float), points, weights)
    return RigEvaluation(fit=fit, errors=errors, stats=error_stats(errors))


def held_out_errors(
    corpus_poses: ArrayLike,
    take_poses: ArrayLike,
    landmarks: dict[str, np.ndarray],
    vertices: ArrayLike,
    rigs: tuple[str, ...] = ("1dof", "3dof", "5dof"),
    empirical=None,
) -> dict[str, np.ndarray]:
    """Per-frame weighted error of rigs fitted on a corpus, on a held-out take.

    A traditional rig keeps the origin it got from the corpus and takes its
    best parameters for each take frame; the empirical rig is driven by the
    take's chin points alone (direct manipulation).

    Parameters
    ----------
    corpus_poses : array-like, shape (F, 4, 4)
    take_poses : array-like, shape (T, 4, 4)
        Ground truth of the take.
    landmarks : dict
    vertices : array-like, shape (N, 3)
        Mandible at neutral.
    rigs : tuple of str
        Traditional rigs to evaluate.
    empirical : EmpiricalJawRig, optional

    Returns
    -------
    errors : dict of name -> ndarray, shape (T,)
    """
    take = np.asarray(take_poses, dtype=np.float64)
    v = np.asarray(vertices, dtype=np.float64)
    frame0 = jaw_frame(landmarks["condyle_left"], landmarks["condyle_right"], landmarks["chin"])
    reach = float(np.linalg.norm(landmarks["chin"] - frame0[:3, 3]))
    weights = vertex_weights(v, frame0, landmarks["chin"])
    out = {}
    for rig in rigs:
        corpus_fit = fit_traditional(corpus_poses, frame0, rig, rotation_scale=reach)
        take_fit = fit_traditional(take, corpus_fit.frame, rig, fit_origin=False, rotation_scale=reach)
        out[rig] = weighted_vertex_error(take_fit.poses, take, v, weights)
    if empirical is not None:
        chin = transform_points(take, landmarks["chin"])
        poses, _ = empirical.pose_from_chin(chin)
        out["empirical"] = weighted_vertex_error(poses, take, v, weights)
    return out


def evaluate_empirical(rig, poses: ArrayLike, landmarks: dict[str, np.ndarray], vertices: ArrayLike | None = None) -> RigEvaluation:
    """The empirical rig driven by a corpus's own chin points, as a :class:`RigEvaluation`.

    ``fit.params`` are Phi(p_f) and ``fit.poses`` the rig's poses; the cost is
    the Eq. 9 value ``1/2 sum |r|^2`` of the rig fit's residual.
    """
    target = np.asarray(poses, dtype=np.float64)
    frame0 = jaw_frame(landmarks["condyle_left"], landmarks["condyle_right"], landmarks["chin"])
    chin = transform_points(target, landmarks["chin"])
    rig_poses, _ = rig.pose_from_chin(chin)
    points = proxy_mandible_points(landmarks) if vertices is None else np.asarray(vertices, float)
    weights = vertex_weights(points, frame0, landmarks["chin"])
    errors = weighted_vertex_error(rig_poses, target, points, weights)
    fit = TraditionalFit(
        rig="empirical",
        frame=rig.frame,
        origin_init=frame0[:3, 3].copy(),
        params=rig.manifold.params(rig.envelope.project(chin)[0]),
        poses=rig_poses,
        cost=float("nan"),
        iterations=0,
        report=f"RBF manifold, {len(rig.manifold.centers)} centres",
    )
    return RigEvaluation(fit=fit, errors=errors, stats=error_stats(errors))
