"""The envelope's interpolating spline: the basis along one axis and the tensor map as polynomial cells.

:func:`spline_basis` is the dense cardinal basis along one axis;
:class:`PiecewiseVolume` holds the tensor-product map of a node grid as one
polynomial per cell and evaluates it and its partial derivatives, inside
the unit cube and, to first order, outside it
(:meth:`PiecewiseVolume.extended`); :func:`outside_cube` and
:func:`in_cube` test coordinates against the cube.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.interpolate import make_interp_spline

__all__ = [
    "FEW_POINTS",
    "FIRST_ORDERS",
    "MIXED_ORDERS",
    "PiecewiseVolume",
    "in_cube",
    "outside_cube",
    "spline_basis",
]

_INSIDE_EPS = 1e-9  # slack on the cube's faces: s within it counts as inside (round-off of the inverse)
_POINTS_PER_CELL_LOOP = 512  # above this many points per cell on average, evaluate cell by cell
#: Up to this many points, evaluate one by one without per-array numpy overhead.
FEW_POINTS = 4
_GATHER_CHUNK = 8192  # points per chunk when gathering cell coefficients (bounds memory)

_VALUE = (0, 0, 0)
#: Derivative orders ``(ox, oy, oz)`` of the Jacobian's columns d/dsx, d/dsy, d/dsz.
FIRST_ORDERS = ((1, 0, 0), (0, 1, 0), (0, 0, 1))
#: Derivative orders of the mixed second derivatives, keyed by their pair of axes.
MIXED_ORDERS = {(0, 1): (1, 1, 0), (0, 2): (1, 0, 1), (1, 2): (0, 1, 1)}


@dataclass(frozen=True)
class _Axis:
    """The interpolating spline along one axis of the grid, as polynomial pieces.

    The spline through ``intervals + 1`` uniform nodes has degree
    ``min(3, intervals)``: the C2 cubic with not-a-knot ends, or the
    interpolating polynomial for fewer nodes. It is one polynomial per
    knot interval (a piece); on piece ``p``, with ``tau = (t - breaks[p]) /
    width[p]`` in [0, 1], the spline through node values ``g`` is
    ``sum_a tau**a * (coefficients[p, a] @ g)``.
    """

    intervals: int
    breaks: np.ndarray  # (P + 1,)
    node_piece: np.ndarray  # (intervals,) the piece holding each node interval
    coefficients: np.ndarray  # (P, degree + 1, intervals + 1)
    node_start: np.ndarray  # (intervals,) start of each node interval's piece
    node_scale: np.ndarray  # (intervals,) 1 / width of each node interval's piece

    @property
    def degree(self) -> int:
        return self.coefficients.shape[1] - 1

    @property
    def pieces(self) -> int:
        return len(self.coefficients)

    def node_interval(self, t: np.ndarray) -> np.ndarray:
        """Node interval (N,) of coordinates ``t`` in [0, 1]."""
        return np.minimum((t * self.intervals).astype(np.intp), self.intervals - 1)  # t >= 0: truncation is floor

    def locate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Piece (N,), local coordinate (N,) and ``d tau / d t`` (N,) of coordinates ``t`` in [0, 1]."""
        k = self.node_interval(t)
        scale = self.node_scale[k]
        return self.node_piece[k], (t - self.node_start[k]) * scale, scale


@functools.lru_cache(maxsize=None)
def _axis(intervals: int) -> _Axis:
    nodes = np.linspace(0.0, 1.0, intervals + 1)
    spline = make_interp_spline(nodes, np.eye(intervals + 1), k=min(3, intervals))
    breaks = np.unique(spline.t)
    width = np.diff(breaks)
    coefficients = np.stack(
        [spline.derivative(a)(breaks[:-1]) * (width**a / math.factorial(a))[:, None] for a in range(spline.k + 1)],
        axis=1,
    )
    node_piece = np.searchsorted(breaks, nodes[:-1], side="right") - 1
    return _Axis(intervals, breaks, node_piece, coefficients, breaks[node_piece], 1.0 / width[node_piece])


def spline_basis(t: ArrayLike, intervals: int) -> np.ndarray:
    """Dense cardinal basis of the envelope's interpolating spline along one axis.

    Parameters
    ----------
    t : array_like, shape (N,)
        Coordinates, clamped into [0, 1].
    intervals : int
        Number of node intervals (``nodes = intervals + 1``).

    Returns
    -------
    basis : ndarray, shape (N, intervals + 1)
        ``basis @ g`` is the spline through node values ``g`` at ``t``; rows sum to 1.
    """
    axis = _axis(intervals)
    piece, tau, _ = axis.locate(np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0))
    return np.einsum("na,naj->nj", _monomials(tau, axis.degree, 0, 1.0), axis.coefficients[piece])


def _monomials(tau: np.ndarray, degree: int, order: int, scale) -> np.ndarray:
    """``d^order / dt^order`` of ``tau**a``, a = 0..degree, where ``d tau / dt = scale``; (N, degree + 1).

    ``scale`` is a number or one per point (N,).
    """
    powers = np.zeros((len(tau), degree + 1))
    if order <= degree:
        powers[:, order] = 1.0
    for a in range(order + 1, degree + 1):
        powers[:, a] = powers[:, a - 1] * tau
    factor = np.asarray(scale, dtype=np.float64) ** order
    for a in range(order, degree + 1):
        powers[:, a] *= math.perm(a, order) * factor
    return powers


def _scalar_monomials(tau: float, scale: float, degree: int, order: int) -> list[float]:
    """:func:`_monomials` of one coordinate, in Python floats."""
    if order == 0:
        return [tau**a for a in range(degree + 1)]
    factor = scale**order
    return [math.perm(a, order) * tau ** (a - order) * factor if a >= order else 0.0 for a in range(degree + 1)]


class PiecewiseVolume:
    """The tensor spline of a node grid as one polynomial per cell (a product of pieces), evaluated cell by cell.

    Sorting the points by cell turns the evaluation into one small matrix
    product per cell instead of gathering every point's 4 x 4 x 4 nodes,
    which is what makes a million evaluations cheap.
    """

    def __init__(self, grid: np.ndarray) -> None:
        k, rows, cols, _ = grid.shape
        self.axes = (_axis(cols - 1), _axis(rows - 1), _axis(k - 1))  # x, y, z
        px, py, pz = (a.coefficients for a in self.axes)
        # Per cell: x powers against (z power, y power, coordinate), so that a cell's values are
        # one BLAS product with its x powers followed by a short weighted sum.
        coef = np.einsum("zcl,lijd->zcijd", pz, grid)  # one axis at a time: the fused einsum is naive
        coef = np.einsum("ybi,zcijd->zcybjd", py, coef)
        coef = np.einsum("xaj,zcybjd->zyxacbd", px, coef)
        self.coef = np.ascontiguousarray(coef.reshape(len(pz) * len(py) * len(px), px.shape[1], -1))
        # Python copies of the axes' piece tables, z first, for the point-by-point path.
        self._locators = [
            (a.intervals, a.pieces, a.degree, a.node_piece.tolist(), a.node_start.tolist(), a.node_scale.tolist())
            for a in self.axes[::-1]
        ]

    def cells(self, s: np.ndarray) -> np.ndarray:
        """Cell (N,) of points ``s`` (N, 3) in the cube."""
        cell = np.zeros(len(s), dtype=np.intp)
        for i in (2, 1, 0):
            cell = cell * self.axes[i].pieces + self.axes[i].node_piece[self.axes[i].node_interval(s[:, i])]
        return cell

    def locate(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell (N,), local coordinates in [0, 1] (3, N) and their scales (3, N) of points ``s`` (N, 3) in the cube."""
        cell = np.zeros(len(s), dtype=np.intp)
        tau, scale = np.empty((3, len(s))), np.empty((3, len(s)))
        for i in (2, 1, 0):  # row-major cell index over (z, y, x)
            piece, tau[i], scale[i] = self.axes[i].locate(s[:, i])
            cell = cell * self.axes[i].pieces + piece
        return cell, tau, scale

    def evaluate(self, s: np.ndarray, orders: tuple[tuple[int, int, int], ...]) -> list[np.ndarray]:
        """Partial derivatives of the map at points ``s`` (N, 3) inside the cube.

        ``orders`` lists derivative orders ``(ox, oy, oz)``; returns one (N, 3)
        array per entry, ``(0, 0, 0)`` being the value. Many points per cell
        are evaluated cell by cell (one matrix product each); fewer, by
        gathering each point's cell coefficients (no per-cell Python loop);
        a handful, one by one in Python floats (a single query's latency is
        the count of numpy calls).
        """
        if len(s) <= FEW_POINTS:
            return self._evaluate_few(s, orders)
        if len(s) >= _POINTS_PER_CELL_LOOP * len(self.coef):
            return self._evaluate_by_cell(s, orders)
        out = [np.empty((len(s), 3)) for _ in orders]
        for start in range(0, len(s), _GATHER_CHUNK):
            chunk = slice(start, start + _GATHER_CHUNK)
            cell, tau, scale = self.locate(s[chunk])
            for target, values in zip(out, self._evaluate_cells(self.coef[cell], tau, scale, orders)):
                target[chunk] = values
        return out

    def _evaluate_few(self, s: np.ndarray, orders) -> list[np.ndarray]:
        """:meth:`evaluate` point by point: cell and monomials in Python floats, then one product."""
        rows = []
        for point in s.tolist():
            cell, local = 0, []
            for (intervals, pieces, degree, node_piece, node_start, node_scale), t in zip(self._locators, point[::-1]):
                k = min(int(t * intervals), intervals - 1)
                cell = cell * pieces + node_piece[k]  # row-major over (z, y, x)
                local.append(((t - node_start[k]) * node_scale[k], node_scale[k], degree))
            z, y, x = local
            u = [_scalar_monomials(*x, ox) for ox, _, _ in orders]
            zy = [[a * b for a in _scalar_monomials(*z, oz) for b in _scalar_monomials(*y, oy)] for _, oy, oz in orders]
            # The cell's coefficients are ordered (x, z, y): the tensor basis is u outer zy.
            basis = (np.array(u)[:, :, None] * np.array(zy)[:, None, :]).reshape(len(orders), -1)
            rows.append(basis @ self.coef[cell].reshape(-1, 3))
        return list(np.array(rows).reshape(len(s), len(orders), 3).transpose(1, 0, 2))

    def _evaluate_cells(self, coef: np.ndarray, tau: np.ndarray, scale, orders) -> list[np.ndarray]:
        """Values at points with local coordinates ``tau`` (3, n) and scales (3, n) or (3,).

        ``coef`` is one cell's coefficients (dx + 1, m) or each point's (n, dx + 1, m).
        """
        n = tau.shape[1]
        powers: dict[tuple[int, int], np.ndarray] = {}
        # Orders share their x and (y, z) factors (the value and d/dx share y and z): compute each once.
        along_x: dict[int, np.ndarray] = {}
        zy: dict[tuple[int, int], np.ndarray] = {}
        result = []
        for ox, oy, oz in orders:
            for i, o in enumerate((ox, oy, oz)):
                if (i, o) not in powers:
                    powers[i, o] = _monomials(tau[i], self.axes[i].degree, o, scale[i])
            if ox not in along_x:
                u = powers[0, ox]
                # Batched matmuls: several times faster than the equivalent einsums.
                along_x[ox] = ((u @ coef) if coef.ndim == 2 else np.matmul(u[:, None, :], coef)[:, 0]).reshape(n, -1, 3)
            if (oy, oz) not in zy:
                zy[oy, oz] = (powers[2, oz][:, :, None] * powers[1, oy][:, None, :]).reshape(n, 1, -1)
            result.append(np.matmul(zy[oy, oz], along_x[ox])[:, 0])
        return result

    def _evaluate_by_cell(self, s: np.ndarray, orders) -> list[np.ndarray]:
        cell = self.cells(s)
        # Few cells: a 16-bit key lets numpy's stable sort use radix sort.
        order = np.argsort(cell.astype(np.int16) if len(self.coef) < 2**15 else cell, kind="stable")
        cell, tau, scale = self.locate(np.take(s, order, axis=0))
        starts = np.flatnonzero(np.r_[True, cell[1:] != cell[:-1]])
        stops = np.r_[starts[1:], len(cell)]
        out = [np.empty((len(cell), 3)) for _ in orders]
        for a, b in zip(starts, stops):
            values = self._evaluate_cells(self.coef[cell[a]], tau[:, a:b], scale[:, a], orders)
            for target, v in zip(out, values):
                target[a:b] = v
        inverse = np.empty_like(order)
        inverse[order] = np.arange(len(order))
        return [np.take(values, inverse, axis=0) for values in out]

    def extended(self, s: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Value and optionally Jacobian of the map continued to first order outside the cube.

        Parameters
        ----------
        s : ndarray, shape (N, 3)
        jacobian : bool
            Whether to compute the Jacobian too.

        Returns
        -------
        p : ndarray, shape (N, 3)
        jac : ndarray, shape (N, 3, 3), or None
            Columns ``d/dsx, d/dsy, d/dsz``; None unless ``jacobian``.
        """
        out = np.flatnonzero(outside_cube(s))
        c = np.minimum(np.maximum(s, 0.0), 1.0) if out.size else s
        d = s - c
        if not jacobian:
            p = self.evaluate(c, (_VALUE,))[0]
            if out.size:
                jac_out = np.stack(self.evaluate(c[out], FIRST_ORDERS), axis=-1)
                p[out] += np.einsum("nij,nj->ni", jac_out, d[out])
            return p, None
        values = self.evaluate(c, (_VALUE,) + FIRST_ORDERS)
        p, jac = values[0], np.stack(values[1:], axis=-1)
        if out.size:
            p[out] += np.einsum("nij,nj->ni", jac[out], d[out])
            mixed = self.evaluate(c[out], tuple(MIXED_ORDERS.values()))
            j_out = jac[out]
            for (a, b), h in zip(MIXED_ORDERS, mixed):
                # Moving along an inside axis a changes the continued term J_b d_b (and vice versa).
                j_out[:, :, a] += h * (d[out, b] * (d[out, a] == 0.0))[:, None]
                j_out[:, :, b] += h * (d[out, a] * (d[out, b] == 0.0))[:, None]
            jac[out] = j_out
        return p, jac


def outside_cube(s: np.ndarray, eps: float | np.ndarray = 0.0) -> np.ndarray:
    """Whether each (N, 3) ``s`` lies outside ``[-eps, 1 + eps]^3`` (``eps`` a number or one per point).

    Column-wise, which is faster than axis reductions.
    """
    if len(s) <= FEW_POINTS:  # a single query pays per numpy call: Python floats
        margins = eps.tolist() if isinstance(eps, np.ndarray) else [eps] * len(s)
        return np.array([min(p) < -e or max(p) > 1.0 + e for p, e in zip(s.tolist(), margins)], dtype=bool)
    lo, hi = -eps, 1.0 + eps
    return (s[:, 0] < lo) | (s[:, 0] > hi) | (s[:, 1] < lo) | (s[:, 1] > hi) | (s[:, 2] < lo) | (s[:, 2] > hi)


def in_cube(s: np.ndarray) -> np.ndarray:
    """Whether each (N, 3) ``s`` lies in the cube, up to round-off of the inverse."""
    return ~outside_cube(s, _INSIDE_EPS)
