"""Projection onto the envelope: the closest envelope point of a chin point outside.

:func:`closest` is a bound-constrained Gauss-Newton (Levenberg-Marquardt)
on ``|p(s) - q|^2`` over ``s`` in the unit cube, started from the clamped
inverse and, for points it leaves far off, from the nearest samples of
:func:`inside_table`.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from usdjaw.solve.envelope_inverse import RETRIES, lm_step
from usdjaw.solve.envelope_spline import PiecewiseVolume, in_cube

__all__ = ["closest", "inside_table"]

_PROJECT_ITERATIONS = 40
_RETRY_DISTANCE = 1e-3  # relative to the size: a closest point this near needs no second search


def inside_table(start_table: tuple[cKDTree, np.ndarray]) -> tuple[cKDTree, np.ndarray]:
    """The samples of a start table (:func:`usdjaw.solve.envelope_inverse.start_table`) inside the cube.

    Starting guesses for closest points: a tree over their points (M, 3) and
    their coordinates (M, 3).
    """
    tree, s = start_table
    inside = in_cube(s)
    return cKDTree(tree.data[inside]), s[inside]


def closest(
    volume: PiecewiseVolume,
    table: tuple[cKDTree, np.ndarray],
    scale: float,
    q: np.ndarray,
    s_guess: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Closest envelope points of (N, 3) ``q`` outside: their s and points, (N, 3) each.

    A local search from the clamped inverse; for points it leaves more
    than a small distance away, also from the nearest few samples inside
    the cube, the best kept (near the collapsed bottom face the inverse
    of an outside point can be far off).

    Parameters
    ----------
    volume : PiecewiseVolume
    table : (cKDTree, ndarray)
        :func:`inside_table` of ``volume``.
    scale : float
        The envelope's size (mm).
    q : ndarray, shape (N, 3)
    s_guess : ndarray, shape (N, 3)
        Their (unclamped) inverse.

    Returns
    -------
    s : ndarray, shape (N, 3)
        In the cube.
    p : ndarray, shape (N, 3)
        The closest points, mm.
    """
    best_s, best_p = _closest_from(volume, q, np.clip(s_guess, 0.0, 1.0))
    far = np.flatnonzero(np.linalg.norm(best_p - q, axis=1) > _RETRY_DISTANCE * scale)
    if far.size:
        tree, samples = table
        # One restart at a time: batching them (one pass of Python overhead, ~30 % faster per point) changes
        # the iteration count of the batch and so results in the 8th digit; poses stay byte-identical.
        for column in tree.query(q[far], k=RETRIES)[1].T:
            s, p = _closest_from(volume, q[far], samples[column])
            gain = np.linalg.norm(p - q[far], axis=1) < np.linalg.norm(best_p[far] - q[far], axis=1)
            best_s[far[gain]], best_p[far[gain]] = s[gain], p[gain]
    return best_s, best_p


def _closest_from(volume: PiecewiseVolume, q: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local minimiser of ``|p(s) - q|`` over the cube for (N, 3) ``q`` from ``s`` (N, 3) in the cube."""
    s = s.copy()
    p, jac = volume.extended(s, jacobian=True)
    r = p - q
    cost = np.einsum("ni,ni->n", r, r)
    damping = np.full(len(q), 1e-4)
    done = np.zeros(len(q), dtype=bool)
    for _ in range(_PROJECT_ITERATIONS):
        act = np.flatnonzero(~done)
        if act.size == 0:
            break
        j, sa = jac[act], s[act]
        grad = np.einsum("nki,nk->ni", j, r[act])
        # Coordinates held on a face by a gradient pushing out of the cube are fixed (active set).
        fixed = ((sa <= 0.0) & (grad > 0.0)) | ((sa >= 1.0) & (grad < 0.0))
        step = lm_step(j, r[act], damping[act], fixed)
        trial = np.clip(sa + step, 0.0, 1.0)
        p_try, j_try = volume.extended(trial, jacobian=True)
        r_try = p_try - q[act]
        c_try = np.einsum("ni,ni->n", r_try, r_try)
        good = c_try < cost[act]
        idx = act[good]
        moved = np.abs(trial[good] - sa[good]).max(axis=1)
        s[idx], r[idx], jac[idx], cost[idx] = trial[good], r_try[good], j_try[good], c_try[good]
        damping[idx] = np.maximum(damping[idx] * 0.1, 1e-12)
        damping[act[~good]] *= 8.0
        done[idx[moved < 1e-13]] = True
        done[act[damping[act] > 1e8]] = True
    return s, volume.extended(s, jacobian=False)[0]
