"""Where the RBF centres go and how many: farthest-point sampling of the
envelope's volume and the choice of the count by held-out pose error.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from usdjaw.errors import FitError
from usdjaw.solve.manifold_fit import (
    MIN_POINTS_PER_CENTER,
    check_corpus,
    check_enough_points,
    Corpus,
    default_rotation_scale,
    fit_manifold,
)
from usdjaw.solve.manifold_rbf import check_frame
from usdjaw.solve.transforms import check_points

__all__ = ["CENTER_COUNTS", "CHOICE_TOLERANCE_MM", "uniform_centers", "choose_center_count"]

#: Default candidates of :func:`choose_center_count`.
CENTER_COUNTS = (32, 48, 64, 96, 128, 192)

#: :func:`choose_center_count` takes the fewest centres whose held-out error
#: exceeds the best candidate's by at most this, in quadrature (mm).
CHOICE_TOLERANCE_MM = 0.03

# Farthest-point sampling runs on at most this many sample points (O(n * pool)).
_FPS_POOL = 20000


def uniform_centers(sample_points: ArrayLike, n: int, rng) -> np.ndarray:
    """n centres spread uniformly over a volume, by farthest-point sampling.

    Farthest-point sampling of a dense uniform sample gives near-uniform
    spacing and, unlike k-means, puts centres right on the volume's border,
    where the border movements put much of the corpus (k-means centroids sit
    half a spacing inside; on the synthetic subjects that doubles the
    held-out error).

    Parameters
    ----------
    sample_points : array-like, shape (S, 3)
        A dense sample, uniform over the volume (e.g. the envelope).
    n : int
        Number of centres, 1 <= n <= S.
    rng : numpy.random.Generator or int
        Picks the start point (and the subsample of a very large sample).

    Returns
    -------
    centers : ndarray, shape (n, 3)
    """
    try:
        pts = check_points(sample_points, "sample_points")
    except ValueError as exc:
        raise FitError(str(exc)) from None
    if pts.ndim != 2:
        raise FitError(f"sample_points must have shape (S, 3), got {pts.shape}")
    if not 1 <= n <= len(pts):
        raise FitError(f"cannot pick {n} centres from {len(pts)} sample points")
    gen = np.random.default_rng(rng)
    if len(pts) > _FPS_POOL:
        pts = pts[np.sort(gen.choice(len(pts), _FPS_POOL, replace=False))]
    chosen = np.empty(n, dtype=np.intp)
    chosen[0] = gen.integers(len(pts))
    dist = np.full(len(pts), np.inf)
    for k in range(1, n):
        step = pts - pts[chosen[k - 1]]
        np.minimum(dist, np.einsum("ij,ij->i", step, step), out=dist)
        chosen[k] = np.argmax(dist)
    return pts[chosen].copy()


def choose_center_count(
    points: ArrayLike,
    params: ArrayLike,
    frame: ArrayLike,
    sample_points: ArrayLike,
    candidates: tuple[int, ...] = CENTER_COUNTS,
    *,
    rng,
    holdout: float = 0.2,
    refine: bool = False,
    rotation_scale: float | None = None,
    block: int = 1,
) -> tuple[int, dict[int, float]]:
    """Pick the number of centres by held-out pose error.

    A random ``holdout`` fraction of the frames is held out; each candidate
    is fitted on the rest (centres from :func:`uniform_centers`) and scored
    by the RMS over held-out frames of the Eq. 6 residual norm ``|r_f|`` (mm:
    the error of the condyle midpoint and of points ``rotation_scale`` away).
    Single frames, not whole segments, are held out: the map's resolution
    (widths of several mm) is far coarser than the chin's travel between
    frames, so a held-out frame gains nothing from its neighbours in time,
    while holding out segments removes whole border movements and turns the
    score into a seed-dependent extrapolation test.

    The error falls with N and flattens at the capture noise, which both the
    best and every other candidate carry; in quadrature the noise cancels, so
    the choice is the fewest centres whose excess over the best,
    ``sqrt(e_N^2 - e_best^2)``, is at most :data:`CHOICE_TOLERANCE_MM`. More
    centres would buy less accuracy than that at a cost linear (evaluation)
    and quadratic (refinement) in N.

    Parameters
    ----------
    points, params, frame
        As in :func:`fit_manifold`.
    sample_points : array-like, shape (S, 3)
        Uniform sample of the envelope, for :func:`uniform_centers`.
    candidates : tuple of int
    rng : numpy.random.Generator or int
        Chooses the held-out frames and seeds the centres.
    holdout : float
        Fraction of frames held out, in (0, 1).
    refine : bool
        Refine each candidate as well: seconds per candidate instead of
        tens of milliseconds.
    rotation_scale : float, optional
    block : int
        Frames held out together (consecutive in the corpus). 1 holds out single frames, as argued
        above; longer blocks keep frames that share a slow disturbance the chin does not show (a
        condylar seating, docs/design-notes.md#realism) from scoring each other.

    Returns
    -------
    choice : int
    errors : dict of int to float
        Held-out RMS pose error (mm) per candidate.
    """
    p, theta = check_corpus(points, params)
    c = check_frame(frame)
    if not 0.0 < holdout < 1.0:
        raise FitError(f"holdout must be a fraction in (0, 1), got {holdout}")
    counts = sorted({int(k) for k in candidates})
    if not counts or counts[0] < 2:
        raise FitError(f"candidates must be centre counts >= 2, got {candidates}")
    gen = np.random.default_rng(rng)
    held = np.zeros(len(p), dtype=bool)
    blocks = -(-len(p) // block)
    chosen = gen.permutation(blocks)[: max(1, round(holdout * blocks))]
    held[(chosen[:, None] * block + np.arange(block)).ravel().clip(0, len(p) - 1)] = True
    # A short corpus cannot support the larger counts: they are not candidates, not failures.
    check_enough_points(int((~held).sum()), counts[0])
    counts = [n for n in counts if MIN_POINTS_PER_CENTER * n <= (~held).sum()]
    scale = default_rotation_scale(p, c) if rotation_scale is None else float(rotation_scale)
    test = Corpus(p[held], theta[held], scale)
    errors = {}
    for n in counts:
        centers = uniform_centers(sample_points, n, gen)
        fit = fit_manifold(p[~held], theta[~held], c, centers, refine=refine, rotation_scale=scale)
        res, _ = test.residuals(fit.params(test.points), False)
        errors[n] = float(np.sqrt(np.mean(np.einsum("fi,fi->f", res, res))))
    best = min(errors.values())
    choice = next(n for n in counts if errors[n] ** 2 - best**2 <= CHOICE_TOLERANCE_MM**2)
    return choice, errors
