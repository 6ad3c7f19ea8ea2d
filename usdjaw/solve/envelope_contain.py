"""Containment of the envelope fit: moving the node grid until every chin point is inside, without folds.

:func:`inflate` takes damped, smoothed least-squares steps of the grid
that pull each point outside onto its closest envelope point, halving a
step while it would fold the map; :func:`check_one_to_one` rejects a
folded grid; see :mod:`usdjaw.solve.envelope_fit`, step 5.
"""

from __future__ import annotations

import numpy as np

from usdjaw.errors import FitError
from usdjaw.solve.envelope import Envelope, spline_basis
from usdjaw.solve.envelope_bounds import second_differences

__all__ = ["CONTAIN_TOL_MM", "OUTLIER_GAP_MM", "OUTLIER_FACTOR", "check_one_to_one", "inflate"]
#: Training points may end up at most this far outside the fitted envelope (mm).
CONTAIN_TOL_MM = 0.05

# containment of the grid
_INFLATE_STEPS = 12
_INFLATE_AIM = 0.01  # mm: points further out than this are pulled in, to this far beyond them
_INFLATE_PROGRESS = 0.98  # a step must shrink the largest gap at least this much, or the growth stops
_INFLATE_DAMPING = 1e-3
_INFLATE_SMOOTH = 1e-2
_BACKTRACKS = 4  # halvings of a containment step that would fold the map
_FOLD_CHECK = 24  # grid points per axis of the fold check (before and after each step)

#: Robust containment: a point this far outside the structured model (mm) ...
OUTLIER_GAP_MM = 1.0
#: ... and this many times the 99th percentile of all points' gaps does not pull the grid.
OUTLIER_FACTOR = 4.0


def check_one_to_one(grid: np.ndarray) -> None:
    """FitError if the map of node grid ``grid`` (K, ny + 1, nx + 1, 3) folds (``det J <= 0`` somewhere sampled)."""
    if _envelope_of(grid).bijectivity_check(_FOLD_CHECK) <= 0.0:
        raise FitError(
            "fit_envelope: the fitted envelope folds over itself; the corpus probably covers the border "
            "movements too unevenly (retrace the lateral and protrusive borders) or try a coarser resolution"
        )


def _envelope_of(grid: np.ndarray) -> Envelope:
    return Envelope(grid[0], grid[-1], grid[1:-1] if len(grid) > 2 else None)


def _design(s: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    """Dense basis rows (N, K (ny + 1) (nx + 1)) of the grid at unit-cube coordinates ``s`` (N, 3)."""
    k, rows, cols = shape
    bx, by, bz = spline_basis(s[:, 0], cols - 1), spline_basis(s[:, 1], rows - 1), spline_basis(s[:, 2], k - 1)
    return (bz[:, :, None, None] * by[:, None, :, None] * bx[:, None, None, :]).reshape(len(s), -1)


def _unfolded_step(grid: np.ndarray, step: np.ndarray) -> np.ndarray:
    """``grid + step``, or the largest of step / 2, / 4, ... that keeps the map one-to-one."""
    for _ in range(_BACKTRACKS):
        trial = grid + step
        if _envelope_of(trial).bijectivity_check(_FOLD_CHECK) > 0.0:
            return trial
        step = 0.5 * step
    return grid


def _move_groups(shape: tuple[int, int, int], anchors: list[int]) -> np.ndarray:
    """Which nodes one containment unknown moves: (nodes, unknowns) of 0/1.

    Every node moves on its own, except: the anchors stay put, and the
    bottom row moves as one point (B may move out a little to take in the
    noisy points around the widest opening).
    """
    k, rows, cols = shape
    group = np.arange(k * rows * cols).reshape(shape)
    group[:, -1] = group[0, -1, 0]
    flat = group.ravel()
    flat[anchors] = -1
    keys = np.unique(flat[flat >= 0])
    moves = np.zeros((flat.size, keys.size))
    held = flat >= 0
    moves[np.flatnonzero(held), np.searchsorted(keys, flat[held])] = 1.0
    return moves


def inflate(
    grid: np.ndarray, q: np.ndarray, s: np.ndarray, anchors: list[int], max_outside: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Move the grid (K, ny + 1, nx + 1, 3) until every point q (N, 3) is inside or within tolerance.

    Each step: the closest envelope point of every point still outside by
    more than :data:`_INFLATE_AIM` should move onto it (and that much beyond);
    the grid change solving this in least squares, damped and smoothed, is
    applied; see :func:`_move_groups` for what moves together.

    With ``max_outside`` > 0 the fit is robust: points further outside the
    structured model than :data:`OUTLIER_GAP_MM` and :data:`OUTLIER_FACTOR`
    times the 99th percentile of all gaps do not pull the grid (one far point
    would inflate it), and up to ``max_outside`` points may stay outside at
    the end instead of failing the fit.

    Returns
    -------
    grid : ndarray
    outside : ndarray of int
        Points left outside by more than :data:`CONTAIN_TOL_MM` (empty unless ``max_outside``).
    gaps : ndarray of float
        Their distances to the envelope (mm).
    """
    shape = grid.shape[:3]
    moves = _move_groups(shape, anchors)
    smooth = second_differences(shape) @ moves
    regular = _INFLATE_SMOOTH * smooth.T @ smooth + _INFLATE_DAMPING * np.eye(moves.shape[1])
    worst = np.inf
    ignored = np.zeros(len(q), dtype=bool)
    if max_outside > 0:
        gap0 = np.linalg.norm(_envelope_of(grid).closest_sliders(q, guess=s)[1] - q, axis=1)
        far = gap0 > max(OUTLIER_GAP_MM, OUTLIER_FACTOR * float(np.percentile(gap0, 99)))
        if far.sum() <= max_outside:
            ignored = far
    for _ in range(_INFLATE_STEPS):
        s, closest, _ = _envelope_of(grid).closest_sliders(q, guess=s)
        gap = np.linalg.norm(closest - q, axis=1)
        pulled = np.where(ignored, 0.0, gap)
        out = np.flatnonzero(pulled > _INFLATE_AIM)
        if out.size == 0 or pulled.max() > _INFLATE_PROGRESS * worst:
            break  # all in, or stalled (points at the tip of B, steps that would fold)
        worst = pulled.max()
        target = q[out] + _INFLATE_AIM * (q[out] - closest[out]) / gap[out, None]
        design = _design(s[out], shape)
        flat = grid.reshape(-1, 3)
        a = design @ moves
        step = moves @ np.linalg.solve(a.T @ a + regular, a.T @ (target - design @ flat))
        grid = _unfolded_step(grid, step.reshape(grid.shape))
    else:
        gap = np.linalg.norm(_envelope_of(grid).closest_sliders(q, guess=s)[1] - q, axis=1)
    outside = np.flatnonzero(gap > CONTAIN_TOL_MM)
    if len(outside) > max_outside:
        raise FitError(
            f"fit_envelope: {len(outside)} chin points stay up to {gap.max():.3f} mm outside "
            f"the envelope (tolerance {CONTAIN_TOL_MM} mm); the corpus may contain outliers far from the shield: "
            "remove frames with tracking errors"
        )
    return grid, outside, gap[outside]
