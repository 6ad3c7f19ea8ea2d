"""Smooth one-sided bounds of scattered values: the upper and lower envelope splines of the envelope fit.

:func:`smooth_envelope` is an asymmetric penalised least-squares spline on
the envelope grid's own interpolating basis (:func:`basis2` in two
parameters) with Huber-weighted second differences
(:func:`second_differences`), so that creases stay sharp; see
:mod:`usdjaw.solve.envelope_fit`, step 3.
"""

from __future__ import annotations

import numpy as np

from usdjaw.solve.envelope_spline import spline_basis

__all__ = ["basis2", "second_differences", "smooth_envelope"]
_INSIDE_PULL = 0.02  # weight of a point just inside an envelope, against 1 for a point outside
_PULL_DEPTH = 5.0  # bands: deeper points weigh < 1 % of that and are left out of the solve
_ENVELOPE_ITERATIONS = 30
_ENVELOPE_MIN_ITERATIONS = 8
_PUSHES = (10.0, 30.0, 100.0, 300.0, 1000.0, 1000.0)  # outside-point weights of the squeeze, in turn
_ENVELOPE_SLACK = 0.01  # the squeeze stops when no point is out by more than this fraction of the band
_GUIDE_WEIGHT = 1.0  # pull of a softened guide node to its guide value, against 1 per outside point


def basis2(u: np.ndarray, nu: int, v: np.ndarray, nv: int) -> np.ndarray:
    """Tensor basis rows (N, (nu + 1) (nv + 1)) of the grid's spline, node index ``iu * (nv + 1) + iv``.

    The model uses the same interpolating splines as the grid, so a node of a
    model function is its value there (pinning a node pins the shape) and a
    crease at a node stays local.
    """
    a, b = spline_basis(u, nu), spline_basis(v, nv)
    return (a[:, :, None] * b[:, None, :]).reshape(len(a), -1)


def second_differences(shape: tuple[int, ...]) -> np.ndarray:
    """Second differences along every axis of a node grid: (M, prod(shape)), rows ``[1, -2, 1]``."""
    index = np.arange(int(np.prod(shape))).reshape(shape)
    triples = []
    for axis in range(len(shape)):
        if shape[axis] >= 3:
            a = np.moveaxis(index, axis, 0)
            triples.append(np.stack([a[:-2].ravel(), a[1:-1].ravel(), a[2:].ravel()], axis=1))
    rows = np.concatenate(triples)
    out = np.zeros((len(rows), index.size))
    np.put_along_axis(out, rows, np.tile([1.0, -2.0, 1.0], (len(rows), 1)), axis=1)
    return out


def smooth_envelope(
    design: np.ndarray,
    values: np.ndarray,
    upper: bool,
    pins: dict[int, float],
    guides: dict[int, float],
    scales: tuple[float, float, float],
    shape: tuple[int, ...],
    start: np.ndarray | None = None,
) -> np.ndarray:
    """Node values of a smooth upper (or lower) envelope of scattered values.

    Asymmetric penalised least squares: minimise ``sum_i w_i (f(u_i) - y_i)^2
    + weight * sum_k v_k (D f)_k^2`` with ``w_i = 1`` for points outside the
    envelope and ``0.02 exp(-depth / band)`` inside (the outermost points pull
    it in, the interior does not), and Huber weights ``v_k`` that let second
    differences beyond ``kink`` (creases) cost linearly. Iterated from the
    plain least-squares fit (or ``start``) until the set of outside points
    settles; then the guide nodes turn soft and the points still outside are
    weighed ever more (creases frozen) until they are within
    ``_ENVELOPE_SLACK * band``.

    Parameters
    ----------
    design : ndarray, shape (N, n)
        Basis rows of the points.
    values : ndarray, shape (N,)
    upper : bool
    pins : dict
        Node index -> value held throughout (B, the contact positions).
    guides : dict
        Node index -> value held while the shape is found (the corner
        columns, whose sparse data would let them flare), then only pulled
        towards, so that they yield to the points outside and no further.
    scales : (float, float, float)
        ``(band, kink, weight)``.
    shape : tuple of int
        The node grid's shape (``prod(shape) == n``), for the second differences.
    start : ndarray, optional
        Nodes of an earlier fit to start from (warm start), shape ``shape``.

    Returns
    -------
    nodes : ndarray, shape (n,)
    """
    band, kink, weight = scales
    smooth = second_differences(shape)
    nodes = np.zeros(design.shape[1]) if start is None else start.ravel().copy()
    for index, value in {**guides, **pins}.items():
        nodes[index] = value
    held = np.zeros(len(nodes), dtype=bool)
    held[list(pins) + list(guides)] = True
    guide_idx = np.fromiter(guides, dtype=np.intp, count=len(guides))
    guide_val = np.fromiter(guides.values(), dtype=np.float64, count=len(guides))
    soft = np.zeros(len(nodes))  # pull of softened guides towards their values
    sign = 1.0 if upper else -1.0
    if start is None:  # the first pass is the plain least-squares fit
        w, rows, penalty = np.ones(len(values)), np.arange(len(values)), weight * smooth.T @ smooth
    else:  # warm: weigh the points by the start's depth
        w, rows = _depth_weights(sign * (design @ nodes - values), band, 1.0)
        penalty = _huber_penalty(smooth, nodes, kink, weight)

    def solve() -> np.ndarray:
        a = design[rows]
        normal = a.T @ (w[rows, None] * a) + penalty
        normal[np.diag_indices_from(normal)] += soft
        rhs = a.T @ (w[rows] * values[rows])
        rhs[guide_idx] += soft[guide_idx] * guide_val
        return _solve_held(normal, rhs, nodes, held)

    previous = None
    for it in range(_ENVELOPE_ITERATIONS):  # the shape: asymmetric weights, creases found
        nodes = solve()
        depth = sign * (design @ nodes - values)  # > 0 inside
        if previous is not None and it >= _ENVELOPE_MIN_ITERATIONS and np.array_equal(depth < 0.0, previous):
            break
        previous = depth < 0.0
        w, rows = _depth_weights(depth, band, 1.0)
        penalty = _huber_penalty(smooth, nodes, kink, weight)
    # The squeeze: guides turn soft (they yield to the points outside, no further), creases stay, and the
    # points still outside weigh ever more.
    held[guide_idx] = False
    soft[guide_idx] = _GUIDE_WEIGHT
    for push in _PUSHES:
        if -depth.min() <= _ENVELOPE_SLACK * band:
            break
        w, rows = _depth_weights(depth, band, push)
        nodes = solve()
        depth = sign * (design @ nodes - values)
    return nodes


def _depth_weights(depth: np.ndarray, band: float, push: float) -> tuple[np.ndarray, np.ndarray]:
    """Point weights (N,) of an envelope fit, and the rows (M,) that weigh anything.

    ``push`` outside (depth < 0); inside, a pull decaying with the depth.
    """
    w = np.where(depth < 0.0, push, _INSIDE_PULL * np.exp(-np.maximum(depth, 0.0) / band))
    return w, np.flatnonzero(depth < _PULL_DEPTH * band)


def _huber_penalty(smooth: np.ndarray, nodes: np.ndarray, kink: float, weight: float) -> np.ndarray:
    """``weight * D^T V D`` with Huber weights ``V``: second differences beyond ``kink`` cost linearly."""
    curvature = np.abs(smooth @ nodes)
    v = np.where(curvature > kink, kink / np.maximum(curvature, 1e-300), 1.0)
    return weight * smooth.T @ (v[:, None] * smooth)


def _solve_held(normal: np.ndarray, rhs: np.ndarray, nodes: np.ndarray, held: np.ndarray) -> np.ndarray:
    """Solve the normal equations ``normal f = rhs`` for the nodes not ``held`` (the rest keep their values)."""
    free = ~held
    out = nodes.copy()
    out[free] = np.linalg.solve(normal[np.ix_(free, free)], rhs[free] - normal[np.ix_(free, held)] @ nodes[held])
    return out
