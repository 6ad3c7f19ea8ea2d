"""Least-squares alignment of point sets (Kabsch / Procrustes)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from usdjaw.solve.transforms import check_points, rigid_from_rotation_translation

__all__ = ["kabsch", "procrustes"]


def _weighted_centred(src: np.ndarray, dst: np.ndarray, weights: ArrayLike | None):
    if src.ndim != 2 or src.shape != dst.shape:
        raise ValueError(f"source and target must both have shape (N, 3), got {src.shape} and {dst.shape}")
    if len(src) < 3:
        raise ValueError(f"at least 3 point pairs are needed, got {len(src)}")
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (len(src),) or np.any(w < 0) or w.sum() <= 0:
        raise ValueError(f"weights must be non-negative with shape ({len(src)},), got {w.shape}")
    w = w / w.sum()
    mu_s, mu_d = w @ src, w @ dst
    return src - mu_s, dst - mu_d, mu_s, mu_d, w


def _rotation(cs: np.ndarray, cd: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cov = (cd * w[:, None]).T @ cs
    u, sing, vt = np.linalg.svd(cov)
    # A reflection fits mirrored points better but is not a rigid motion.
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    fix = np.diag([1.0, 1.0, d])
    return u @ fix @ vt, sing * np.diag(fix)


def _align(source: ArrayLike, target: ArrayLike, weights: ArrayLike | None, with_scale: bool):
    src = check_points(source, "source")
    dst = check_points(target, "target")
    cs, cd, mu_s, mu_d, w = _weighted_centred(src, dst, weights)
    rot, signed_sing = _rotation(cs, cd, w)
    scale = 1.0
    if with_scale:
        var = w @ np.sum(cs * cs, axis=1)
        if var <= 0:
            raise ValueError("source points coincide; a scale cannot be estimated")
        scale = float(signed_sing.sum() / var)
    return rigid_from_rotation_translation(scale * rot, mu_d - scale * rot @ mu_s), scale


def kabsch(source: ArrayLike, target: ArrayLike, weights: ArrayLike | None = None) -> np.ndarray:
    """Rigid transform T minimising ``sum w_i |T s_i - d_i|^2``.

    Parameters
    ----------
    source, target : array-like, shape (N, 3), N >= 3
    weights : array-like, shape (N,), optional

    Returns
    -------
    transform : ndarray, shape (4, 4)
        Proper rotation (det +1) and translation.
    """
    return _align(source, target, weights, with_scale=False)[0]


def procrustes(
    source: ArrayLike, target: ArrayLike, weights: ArrayLike | None = None
) -> tuple[np.ndarray, float]:
    """Similarity transform ``s R p + t`` minimising the weighted squared error.

    Parameters
    ----------
    source, target : array-like, shape (N, 3), N >= 3
    weights : array-like, shape (N,), optional

    Returns
    -------
    transform : ndarray, shape (4, 4)
        ``[[s R, t], [0, 1]]``.
    scale : float
        The uniform scale s.
    """
    return _align(source, target, weights, with_scale=True)
