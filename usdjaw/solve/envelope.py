"""Posselt's envelope of motion as a smooth bijective map from the unit cube (paper §3.4).

The envelope is stored as sheets of nodes on an ``(sx, sy)`` grid, in skull
space (mm): ``posterior`` (``sz = 0``) and ``anterior`` (``sz = 1``), each of
shape ``(ny + 1, nx + 1, 3)``. Row ``i`` holds the nodes at ``sy = i / ny``,
column ``j`` those at ``sx = j / nx``; the rows are the left-to-right curves
and the first and last columns the four corner curves of paper Fig. 4. The
last row of every sheet is the bottom point B (widest opening): the bottom
face of the cube collapses onto it.

The map is the tensor-product interpolating spline through the nodes::

    p(s) = sum_k Z_k(sz) S_k(sx, sy),     S_k(sx, sy) = sum_ij Y_i(sy) X_j(sx) G[k, i, j]

where ``X_j``, ``Y_i`` are the cardinal functions of the C2 cubic spline with
not-a-knot ends through uniform nodes (a grid node *is* a point of the
envelope, and a boundary curve depends only on its own row or column), and
``Z_k`` those of the interpolating spline through the K sheets at
``sz = k / (K - 1)`` (degree ``min(3, K - 1)``, the same rule). With the two
sheets alone (``K = 2``) this is the ruled volume of the paper,
``p = (1 - sz) P(sx, sy) + sz A(sx, sy)``.

Extension: optional ``middle`` sheets make the back-to-front curves cubic
instead of straight (the fit uses three: two cubic pieces). A straight
ruling cannot hug the top face: the teeth surface rises from the retruded
contact P to a ridge at the intercuspal position about 1 mm ahead of it and
then drops along the incisal guidance, so the chord from P to the protruded
contact passes ~0.8 mm below the neutral chin point, which every corpus
visits; containing it with straight chords would move the back or front
contact node off its position or add a slab of volume over the whole top.

Outside the cube the map is continued to first order from the nearest point
of the cube, ``p(s) = p(c) + J(c) (s - c)`` with ``c = clip(s, 0, 1)``: C1,
invertible near the envelope and linear far from it, so :meth:`Envelope.sliders`
returns unclamped coordinates for points outside (``s`` outside
``[0, 1]^3``) and ``points(sliders(q)) == q`` wherever the inverse exists.

Inside tests are what direct manipulation pays for, so once an envelope has
been asked about many points it builds a grid of cells over its bounding box
(:meth:`Envelope._voxels`): cells that the surface provably does not cross are
wholly inside or outside, and points in the thin band of cells along the
surface are decided by Newton steps whose convergence the Newton-Kantorovich
theorem certifies. Only points near the surface within the certificate's
margin, and outside points (which need the projection anyway), take the exact
inverse, so :meth:`Envelope.project` and :meth:`Envelope.contains` return
what the inverse alone would.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy import ndimage
from scipy.interpolate import make_interp_spline
from scipy.spatial import cKDTree

from usdjaw.errors import InputError

__all__ = ["Envelope", "MIN_INTERVALS", "spline_basis"]

#: Fewest grid intervals along sx and sy: the cubic spline needs four nodes.
MIN_INTERVALS = 3

_INSIDE_EPS = 1e-9  # slack on the cube's faces: s within it counts as inside (round-off of the inverse)
_PIN_TOL = 1e-9  # relative: how far the bottom-row nodes may differ from one another
_GAUSS_POINTS = 5  # per cell and axis: exact for det J of a tricubic cell (degree <= 9 per axis)
_NEWTON_ITERATIONS = 40
_CONVERGED = 1e-9  # relative to the envelope's size: residual of a converged inverse
_RETRIES = 3  # further starting samples for points whose inverse (or closest point) search fails
_RETRY_DISTANCE = 1e-3  # relative to the size: a closest point this near needs no second search
_POINTS_PER_CELL_LOOP = 512  # above this many points per cell on average, evaluate cell by cell
_FEW_POINTS = 4  # up to this many points, evaluate one by one without per-array numpy overhead
_GATHER_CHUNK = 8192  # points per chunk when gathering cell coefficients (bounds memory)
_PROJECT_ITERATIONS = 40
_MAX_STEP = 0.25  # largest Newton step in s per iteration (trust region)
_DAMPING_FLOOR = 1e-9  # relative to the largest diagonal entry of J^T J
_VOXELS = 2**22  # cells of the inside/outside grid over the bounding box: ~20 MB of slots, ~10 MB of band models
_VOXEL_AFTER = 200_000  # points asked about after which the grid is built: it costs about as many inverses
_SAFETY = 1.5  # factor on derivative bounds estimated from dense samples (the spline varies slowly between them)
_FACE_COARSE = 65  # samples per side of each face for its derivative bound (about 6 per spline piece)
_CERTIFY_STEPS = 8  # Newton steps a band point may take before the exact inverse decides it
_REPRESENTATIVES = 16  # voxels per connected region classified by the exact inverse
_CURVATURE_SAMPLES = 4  # per spline piece and axis, for the bound on the second derivatives
_INSIDE_SLOT, _UNKNOWN_SLOT = -1, -2  # grid cells certainly inside / to be decided by the exact inverse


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


class _PiecewiseVolume:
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
        if len(s) <= _FEW_POINTS:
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


_VALUE = (0, 0, 0)
_FIRST = ((1, 0, 0), (0, 1, 0), (0, 0, 1))
_MIXED = {(0, 1): (1, 1, 0), (0, 2): (1, 0, 1), (1, 2): (0, 1, 1)}


def _as_sheet(array: ArrayLike, name: str) -> np.ndarray:
    arr = np.array(array, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise InputError(f"Envelope {name} must have shape (ny + 1, nx + 1, 3); got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"Envelope {name} contains NaN or infinite nodes; refit the envelope")
    return arr


def _as_vectors(values: ArrayLike, name: str) -> tuple[np.ndarray, tuple[int, ...]]:
    """Coerce ``(..., 3)`` input to finite (N, 3) float64; also return the leading shape."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise InputError(f"{name} must have shape (..., 3); got {arr.shape}")
    flat = arr.reshape(-1, 3)
    if not np.all(np.isfinite(flat)):
        bad = int(np.flatnonzero(~np.isfinite(flat).all(axis=1))[0])
        raise InputError(f"{name} entry {bad} is not finite: {flat[bad].tolist()}; pass finite values")
    return flat, arr.shape[:-1]


def _solve3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched ``a^-1 b`` for (N, 3, 3) and (N, 3), by the adjugate.

    Elementwise numpy, not one LAPACK call per matrix: faster for 3 x 3, and
    free of BLAS threading (which thrashes on a loaded machine).
    """
    c0 = np.cross(a[:, :, 1], a[:, :, 2])
    c1 = np.cross(a[:, :, 2], a[:, :, 0])
    c2 = np.cross(a[:, :, 0], a[:, :, 1])
    det = np.einsum("ni,ni->n", a[:, :, 0], c0)
    return np.stack([np.einsum("ni,ni->n", c, b) for c in (c0, c1, c2)], axis=-1) / det[:, None]


def _cyclic_entries(rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Flat indices (9,) into a row-major 3 x 3 matrix of the entries ``[rows[i], cols[j]]``."""
    return (3 * rows[:, None] + cols).ravel()


# Cofactor (i, j) of a 3 x 3 matrix is a[i+1, j+1] a[i+2, j+2] - a[i+2, j+1] a[i+1, j+2] (indices mod 3).
_NEXT, _AFTER = np.array([1, 2, 0]), np.array([2, 0, 1])
_COFACTOR_TERMS = tuple(
    _cyclic_entries(r, c) for r, c in ((_NEXT, _NEXT), (_AFTER, _AFTER), (_AFTER, _NEXT), (_NEXT, _AFTER))
)


def _inverse3(a: np.ndarray) -> np.ndarray:
    """Batched inverse of (N, 3, 3) matrices by the adjugate; singular ones give inf or NaN.

    The cofactors come from four gathers of the flattened matrices (``np.cross``
    costs dozens of numpy calls, which a single query notices); see
    :func:`_solve3` for why not LAPACK.
    """
    flat = a.reshape(len(a), 9)
    nn, aa, an, na = (np.take(flat, terms, axis=1) for terms in _COFACTOR_TERMS)
    cofactor = (nn * aa - an * na).reshape(-1, 3, 3)
    det = np.einsum("ni,ni->n", a[:, :, 0], cofactor[:, :, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        return cofactor.transpose(0, 2, 1) / det[:, None, None]


@dataclass(frozen=True)
class _VoxelGrid:
    """Axis-aligned cells over the envelope that answer "inside?" without the Newton inverse.

    Each cell holds a slot: :data:`_INSIDE_SLOT` when the whole cell lies in
    the envelope, :data:`_UNKNOWN_SLOT` when the exact inverse must decide
    (outside, or off the grid), or, for the cells the surface may cross (the
    band), the index of a linear model ``s ~ K q + b`` of the inverse about
    the cell's centre, from which a Newton step or two decide most points.
    """

    origin: np.ndarray  # (3,) corner of cell (0, 0, 0), mm
    size: float  # cell edge, mm
    shape: tuple[int, int, int]
    slots: np.ndarray  # (prod(shape),) int32, row-major over (x, y, z)
    inverse_jacobian: np.ndarray  # (M, 3, 3) float32, K of each band cell
    offset: np.ndarray  # (M, 3) float32, b of each band cell
    curvature: float  # bound on |d^2 p / ds^2| (mm), the Lipschitz constant of the Jacobian

    def slot(self, q: np.ndarray) -> np.ndarray:
        """Slot (N,) of points (N, 3); off the grid :data:`_UNKNOWN_SLOT`."""
        if len(q) <= _FEW_POINTS:  # a single query pays per numpy call: Python floats
            return np.array([self._slot_of(point) for point in q.tolist()], dtype=np.intp)
        ijk = np.floor((q - self.origin) * (1.0 / self.size)).astype(np.intp)
        nx, ny, nz = self.shape
        on_grid = (ijk >= 0).all(axis=1) & (ijk[:, 0] < nx) & (ijk[:, 1] < ny) & (ijk[:, 2] < nz)
        cell = np.where(on_grid, (ijk[:, 0] * ny + ijk[:, 1]) * nz + ijk[:, 2], 0)
        return np.where(on_grid, self.slots[cell], _UNKNOWN_SLOT)

    def _slot_of(self, point: list[float]) -> int:
        """:meth:`slot` of one point, in Python floats (the same arithmetic, so the same cell)."""
        cell, scale = 0, 1.0 / self.size
        for x, o, n in zip(point, self.origin.tolist(), self.shape):
            k = math.floor((x - o) * scale)
            if not 0 <= k < n:
                return _UNKNOWN_SLOT
            cell = cell * n + k
        return int(self.slots[cell])

    def guess(self, q: np.ndarray, slot: np.ndarray) -> np.ndarray:
        """Linear estimate (N, 3) of the inverse at points (N, 3) of band cells ``slot`` (N,)."""
        return np.einsum("nij,nj->ni", self.inverse_jacobian[slot], q) + self.offset[slot]


class Envelope:
    """Posselt's envelope of motion: a smooth bijective map from the unit cube to chin positions.

    Parameters
    ----------
    posterior, anterior : array_like, shape (ny + 1, nx + 1, 3)
        Nodes of the ``sz = 0`` (back) and ``sz = 1`` (front) sheets, skull
        space, mm; row ``i`` at ``sy = i / ny``, column ``j`` at ``sx = j / nx``
        (``sx = 0`` the subject's far left, +X). Every node of the last row
        of both sheets is the bottom point B. ``nx, ny >= 3``.
    middle : array_like, shape (M, ny + 1, nx + 1, 3), optional
        Interior sheets at ``sz = (m + 1) / (M + 1)`` (see the module
        docstring); their last rows are B too. None: the ruled volume.

    Raises
    ------
    InputError
        On a wrong shape, non-finite nodes or a bottom row that is not one point.
    """

    def __init__(self, posterior: ArrayLike, anterior: ArrayLike, middle: ArrayLike | None = None) -> None:
        post, ant = _as_sheet(posterior, "posterior"), _as_sheet(anterior, "anterior")
        sheets = [post]
        if middle is not None:
            mid = np.array(middle, dtype=np.float64)
            if mid.ndim != 4 or mid.shape[1:] != post.shape:
                raise InputError(f"Envelope middle must have shape (M, {', '.join(map(str, post.shape))}); got {mid.shape}")
            sheets.extend(_as_sheet(m, f"middle[{k}]") for k, m in enumerate(mid))
        if ant.shape != post.shape:
            raise InputError(f"Envelope anterior has shape {ant.shape} but posterior {post.shape}; they must match")
        sheets.append(ant)
        grid = np.stack(sheets)
        ny, nx = post.shape[0] - 1, post.shape[1] - 1
        if min(nx, ny) < MIN_INTERVALS:
            raise InputError(f"Envelope sheets need at least {MIN_INTERVALS + 1} rows and columns; got {post.shape[:2]}")
        bottom = grid[:, -1].reshape(-1, 3)
        spread = np.abs(bottom - bottom[0]).max()
        if spread > _PIN_TOL * max(1.0, np.abs(grid).max()):
            raise InputError(
                f"Envelope: the last row (sy = 1) of every sheet must be the single bottom point B; its nodes "
                f"differ by up to {spread:.3g} mm. Set them all to B"
            )
        grid[:, -1] = bottom[0]
        grid.setflags(write=False)
        self._grid = grid
        self._volume = _PiecewiseVolume(grid)
        self._scale = float(np.ptp(grid.reshape(-1, 3), axis=0).max())
        self._inverted = 0  # points asked about before the grid exists, see _certainly_inside

    # ------------------------------------------------------------------ data
    @property
    def posterior(self) -> np.ndarray:
        """Nodes of the back sheet (sz = 0), (ny + 1, nx + 1, 3), read-only."""
        return self._grid[0]

    @property
    def anterior(self) -> np.ndarray:
        """Nodes of the front sheet (sz = 1), (ny + 1, nx + 1, 3), read-only."""
        return self._grid[-1]

    @property
    def middle(self) -> np.ndarray | None:
        """Interior sheets (M, ny + 1, nx + 1, 3), or None for the ruled volume."""
        return self._grid[1:-1] if len(self._grid) > 2 else None

    @property
    def sheets(self) -> np.ndarray:
        """All sheets back to front, (K, ny + 1, nx + 1, 3), read-only."""
        return self._grid

    @property
    def resolution(self) -> tuple[int, int]:
        """Grid intervals ``(ny, nx)``."""
        return self._grid.shape[1] - 1, self._grid.shape[2] - 1

    @property
    def bottom(self) -> np.ndarray:
        """The bottom point B (3,), where the face sy = 1 collapses."""
        return self._grid[0, -1, 0].copy()

    # ------------------------------------------------------------------ forward map
    def points(self, s: ArrayLike) -> np.ndarray:
        """Chin positions of unit-cube coordinates.

        Parameters
        ----------
        s : array_like, shape (..., 3)
            ``[sx, sy, sz]``; outside the cube the first-order continuation
            is evaluated (the rig clamps controls, this map does not).

        Returns
        -------
        p : ndarray, shape (..., 3)
            Skull space, mm.
        """
        flat, shape = _as_vectors(s, "s")
        return self._extended(flat, jacobian=False)[0].reshape(shape + (3,))

    def jacobian(self, s: ArrayLike) -> np.ndarray:
        """``dp / ds``: columns ``d/dsx, d/dsy, d/dsz``.

        Parameters
        ----------
        s : array_like, shape (..., 3)

        Returns
        -------
        jacobian : ndarray, shape (..., 3, 3)
            mm per unit of s.
        """
        flat, shape = _as_vectors(s, "s")
        return self._extended(flat, jacobian=True)[1].reshape(shape + (3, 3))

    def _extended(self, s: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Value (N, 3) and optionally Jacobian (N, 3, 3) of the continued map at (N, 3) ``s``."""
        out = np.flatnonzero(_outside_cube(s))
        c = np.minimum(np.maximum(s, 0.0), 1.0) if out.size else s
        d = s - c
        if not jacobian:
            p = self._volume.evaluate(c, (_VALUE,))[0]
            if out.size:
                jac_out = np.stack(self._volume.evaluate(c[out], _FIRST), axis=-1)
                p[out] += np.einsum("nij,nj->ni", jac_out, d[out])
            return p, None
        values = self._volume.evaluate(c, (_VALUE,) + _FIRST)
        p, jac = values[0], np.stack(values[1:], axis=-1)
        if out.size:
            p[out] += np.einsum("nij,nj->ni", jac[out], d[out])
            mixed = self._volume.evaluate(c[out], tuple(_MIXED.values()))
            j_out = jac[out]
            for (a, b), h in zip(_MIXED, mixed):
                # Moving along an inside axis a changes the continued term J_b d_b (and vice versa).
                j_out[:, :, a] += h * (d[out, b] * (d[out, a] == 0.0))[:, None]
                j_out[:, :, b] += h * (d[out, a] * (d[out, b] == 0.0))[:, None]
            jac[out] = j_out
        return p, jac

    # ------------------------------------------------------------------ inverse
    @functools.cached_property
    def _start_table(self) -> tuple[cKDTree, np.ndarray]:
        """Dense (s, p) samples, a little beyond the cube, for Newton's starting guesses.

        Denser towards the bottom, where the slices shrink to B, but never on
        the collapsed face itself (there the Jacobian has no sx, sz columns
        and Newton could not move off it).
        """
        side = np.linspace(-0.1, 1.1, 25)
        sy = np.r_[np.linspace(-0.1, 0.9, 41), 1.0 - 0.1 * 0.6 ** np.arange(1, 9), 1.02, 1.05]
        s = np.stack(np.meshgrid(side, sy, side, indexing="ij"), axis=-1).reshape(-1, 3)
        p = self._extended(s, jacobian=False)[0]
        return cKDTree(p), s

    @functools.cached_property
    def _inside_table(self) -> tuple[cKDTree, np.ndarray]:
        """The samples of :attr:`_start_table` inside the cube: starting guesses for closest points."""
        tree, s = self._start_table
        inside = _in_cube(s)
        return cKDTree(tree.data[inside]), s[inside]

    def sliders(self, p: ArrayLike, guess: ArrayLike | None = None) -> np.ndarray:
        """Unit-cube coordinates of chin positions (the inverse map), not clamped.

        Damped Newton (Levenberg-Marquardt per point) with the analytic
        Jacobian, started from ``guess`` or the nearest sample of a dense table.

        Parameters
        ----------
        p : array_like, shape (..., 3)
            Skull space, mm.
        guess : array_like, shape (..., 3), optional
            Starting coordinates, e.g. the previous frame's (a warm start).

        Returns
        -------
        s : ndarray, shape (..., 3)
            Inside ``[0, 1]^3`` for points inside the envelope; outside it for
            points outside (first-order continuation). Near the bottom point B,
            where the cube's bottom face collapses, the coordinates of points
            outside are ill-conditioned (``sx``, ``sz`` move little there).
        """
        q, shape = _as_vectors(p, "p")
        return self._inverse(q, guess).reshape(shape + (3,))

    def _inverse(self, q: np.ndarray, guess: ArrayLike | None) -> np.ndarray:
        """The inverse of (N, 3) ``q``: Newton from ``guess`` or the nearest table sample.

        Points that do not converge are retried from the next-nearest table
        samples; near B, where every sx and sz meet, the nearest sample is
        often on the wrong side.
        """
        tree, table = self._start_table
        if guess is None:
            s = self._invert(q, table[tree.query(q)[1]])
        else:
            s0, _ = _as_vectors(guess, "guess")
            if s0.shape != q.shape:
                raise InputError(f"guess must have the shape of p, {q.shape}; got {s0.shape}")
            s = self._invert(q, s0)
        bad = np.flatnonzero(self._residual(q, s) > _CONVERGED * self._scale)
        if bad.size:
            candidates = tree.query(q[bad], k=_RETRIES)[1]
            for column in candidates.T:
                trial = self._invert(q[bad], table[column])
                better = self._residual(q[bad], trial) < self._residual(q[bad], s[bad])
                s[bad[better]] = trial[better]
        return s

    def _residual(self, q: np.ndarray, s: np.ndarray) -> np.ndarray:
        return np.linalg.norm(self._extended(s, jacobian=False)[0] - q, axis=1)

    def _invert(self, q: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Solve ``p(s) = q`` for (N, 3) ``q`` from the guess ``s`` (N, 3).

        Levenberg-Marquardt per point. The damping has a floor relative to
        the largest curvature, and steps are capped, because at the collapsed
        bottom face two columns of the Jacobian vanish: there the coordinates
        along them stay put instead of running away.
        """
        s = s.copy()
        p, jac = self._extended(s, jacobian=True)
        r = p - q
        cost = np.einsum("ni,ni->n", r, r)
        damping = np.full(len(q), 1e-6)
        tol = (1e-12 * self._scale) ** 2
        done = cost <= tol
        for _ in range(_NEWTON_ITERATIONS):
            act = np.flatnonzero(~done)
            if act.size == 0:
                break
            step = _lm_step(jac[act], r[act], damping[act], np.zeros((act.size, 3), dtype=bool))
            trial = s[act] + step
            p_try, j_try = self._extended(trial, jacobian=True)
            r_try = p_try - q[act]
            c_try = np.einsum("ni,ni->n", r_try, r_try)
            good = c_try < cost[act]
            idx = act[good]
            s[idx], r[idx], jac[idx], cost[idx] = trial[good], r_try[good], j_try[good], c_try[good]
            damping[idx] = np.maximum(damping[idx] * 0.1, 1e-12)
            damping[act[~good]] *= 8.0
            small = np.abs(step).max(axis=1) < 1e-13
            done[act] = (cost[act] <= tol) | (small & good) | (damping[act] > 1e8)
        return s

    # ------------------------------------------------------------------ inside/outside grid
    @functools.cached_property
    def _voxels(self) -> _VoxelGrid:
        """The inside/outside grid (:class:`_VoxelGrid`), built on first use.

        The envelope's surface is the image of the cube's faces. Each face is
        sampled so densely that every surface point lies within ``delta`` of a
        sample (from a bound on the face's derivatives), so a cell more than
        ``delta`` from every sample meets no surface and lies wholly inside or
        wholly outside. Those cells form connected regions, each classified by
        the exact inverse at a few of its cells; a region is trusted as inside
        only when they all agree. The band of cells near the samples gets a
        linear model of the inverse about its centre instead, a start for the
        certified Newton steps of :meth:`_certainly_inside`.
        """
        rates, corners = [], []
        for axis, side in _FACES:
            s, free = _face_samples(axis, side, _FACE_COARSE)
            p, jac = self._extended(s, jacobian=True)
            # mm per unit s along the face's two free axes: they bound the gap between samples.
            rates.append(_SAFETY * np.linalg.norm(jac[:, :, free], axis=1).max(axis=0).sum())
            corners.append(p)
        extent = np.ptp(np.concatenate(corners), axis=0)
        size = float(np.prod(extent) / _VOXELS) ** (1.0 / 3.0)
        samples, delta = [], 0.0
        for (axis, side), rate in zip(_FACES, rates):
            intervals = max(1, math.ceil(rate / (2.0 * size)))  # a gap of at most one cell
            samples.append(self._extended(_face_samples(axis, side, intervals + 1)[0], jacobian=False)[0])
            delta = max(delta, rate / (2.0 * intervals))
        surface = np.concatenate(samples)
        reach = math.ceil(delta / size)  # cells a sample's delta-ball can touch, per axis
        origin = surface.min(axis=0) - (reach + 1) * size
        shape = tuple(int(n) for n in np.floor((surface.max(axis=0) - origin) / size) + reach + 2)
        band = np.zeros(shape, dtype=bool)
        band[tuple(np.floor((surface - origin) / size).astype(np.intp).T)] = True
        band = ndimage.binary_dilation(band, np.ones((2 * reach + 1,) * 3, dtype=bool))
        slots = np.full(band.size, _UNKNOWN_SLOT, dtype=np.int32)
        self._classify_regions(slots, band, origin, size)
        cells = np.flatnonzero(band.ravel())
        centres = origin + (np.stack(np.unravel_index(cells, shape), axis=-1) + 0.5) * size
        s = self._inverse(centres, None)
        inverse = _inverse3(self._extended(s, jacobian=True)[1])
        # The model only starts Newton (the certificate checks the result), so where the
        # Jacobian is singular (at B) a constant guess will do.
        inverse[~np.isfinite(inverse).all(axis=(1, 2))] = 0.0
        slots[cells] = np.arange(len(cells))
        offset = s - np.einsum("nij,nj->ni", inverse, centres)
        # Single precision halves the models' memory; a start for Newton needs no more.
        models = inverse.astype(np.float32), offset.astype(np.float32)
        return _VoxelGrid(origin, size, shape, slots, *models, self._curvature_bound())

    def _classify_regions(self, slots: np.ndarray, band: np.ndarray, origin: np.ndarray, size: float) -> None:
        """Mark in ``slots`` the cells of the connected regions off the ``band`` that lie inside."""
        labels, count = ndimage.label(~band)
        flat = labels.ravel()
        cells = np.flatnonzero(flat)
        cells = cells[np.argsort(flat[cells], kind="stable")]
        bounds = np.searchsorted(flat[cells], np.arange(1, count + 2))
        picks = [
            cells[np.linspace(a, b - 1, min(_REPRESENTATIVES, b - a)).astype(np.intp)] for a, b in itertools.pairwise(bounds)
        ]
        centres = origin + (np.stack(np.unravel_index(np.concatenate(picks), band.shape), axis=-1) + 0.5) * size
        verdicts = np.split(_in_cube(self._inverse(centres, None)), np.cumsum([len(x) for x in picks])[:-1])
        for (a, b), inside in zip(itertools.pairwise(bounds), verdicts):
            if inside.all():
                slots[cells[a:b]] = _INSIDE_SLOT

    def _curvature_bound(self) -> float:
        """Bound (mm) on the norm of the second derivatives ``d^2 p / ds^2``, the Lipschitz constant of J.

        The Frobenius norm of the Hessian tensor, which bounds its operator
        norm, maximised over a few samples per polynomial cell and times
        :data:`_SAFETY`.
        """
        axes = []
        for axis in self._volume.axes:
            fractions = np.linspace(0.0, 1.0, _CURVATURE_SAMPLES + 1)[:-1]
            axes.append(np.r_[(axis.breaks[:-1, None] + np.diff(axis.breaks)[:, None] * fractions).ravel(), 1.0])
        s = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        pure = ((2, 0, 0), (0, 2, 0), (0, 0, 2))
        values = self._volume.evaluate(s, pure + tuple(_MIXED.values()))
        squares = [np.einsum("ni,ni->n", v, v) for v in values]
        return _SAFETY * float(np.sqrt(sum(squares[:3]) + 2.0 * sum(squares[3:])).max())

    def _certainly_inside(self, q: np.ndarray) -> np.ndarray:
        """Which of (N, 3) points the grid proves inside (a new array); False means "ask the exact inverse".

        Points in a band cell take Newton steps from the cell's linear model;
        by the Newton-Kantorovich theorem, once ``beta L eta <= 1/2``
        (``beta = |J^-1|``, ``eta`` the step, ``L`` the curvature bound) the
        true inverse lies within ``eta`` of the stepped point, so a point that
        far inside the cube is inside. (``L`` is sampled inside the cube; the
        theorem's ball may reach up to ``2 eta`` beyond it, where the
        continuation's curvature differs by third derivatives times that
        distance, well within :data:`_SAFETY`.)
        The grid is only built once the envelope has been asked about
        :data:`_VOXEL_AFTER` points, about its cost.
        """
        if "_voxels" not in self.__dict__:
            self._inverted += len(q)
            if self._inverted < _VOXEL_AFTER:
                return np.zeros(len(q), dtype=bool)
        grid = self._voxels
        slot = grid.slot(q)
        inside = slot == _INSIDE_SLOT
        band = np.flatnonzero(slot >= 0)
        if band.size == 0:
            return inside
        s = grid.guess(q[band], slot[band])
        for _ in range(_CERTIFY_STEPS):
            p, jac = self._extended(s, jacobian=True)
            inverse = _inverse3(jac)
            step = np.einsum("nij,nj->ni", inverse, q[band] - p)
            eta = np.sqrt(np.einsum("ni,ni->n", step, step))
            beta = np.sqrt(np.einsum("nij,nij->n", inverse, inverse))
            s += step
            with np.errstate(invalid="ignore"):
                proven = beta * grid.curvature * eta <= 0.5
            inside[band] = proven & ~_outside_cube(s, -eta)
            band, s = band[~proven], s[~proven]
            if band.size == 0:
                break
        return inside

    def prepare_queries(self) -> None:
        """Build the inside/outside grid now (a few seconds, ~30 MB) instead of after many queries.

        For interactive direct manipulation, where every query is a single
        chin point: with the grid, one :meth:`project` takes tens of
        microseconds instead of a Newton inverse's ~0.7 ms.
        """
        self._voxels  # noqa: B018 (building the cached property is the point)

    # ------------------------------------------------------------------ inside / projection
    def contains(self, p: ArrayLike, tol_mm: float = 0.0) -> np.ndarray:
        """Whether chin positions lie in the envelope (or within ``tol_mm`` of it).

        Parameters
        ----------
        p : array_like, shape (..., 3)
        tol_mm : float
            Distance (mm) outside the envelope still accepted.

        Returns
        -------
        inside : ndarray of bool, shape (...,)
        """
        if not (np.isfinite(tol_mm) and tol_mm >= 0.0):
            raise InputError(f"contains: tol_mm must be a finite number >= 0; got {tol_mm!r}")
        q, shape = _as_vectors(p, "p")
        if tol_mm == 0.0:
            inside = self._certainly_inside(q)
            rest = np.flatnonzero(~inside)
            inside[rest] = _in_cube(self._inverse(q[rest], None))
            return inside.reshape(shape)
        _, projected, _ = self.closest_sliders(q)
        return (np.linalg.norm(projected - q, axis=1) <= tol_mm).reshape(shape)

    def project(self, p: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Closest point of the envelope; inside points are returned unchanged.

        Outside points are projected by a bound-constrained Gauss-Newton
        (Levenberg-Marquardt) on ``|p(s) - q|^2`` over ``s`` in the cube,
        started from the clamped inverse and, unless that lands very close,
        from the nearest few samples inside the cube: a local closest point,
        which is the global one for points near the envelope. Points that the
        inside/outside grid proves inside skip the inverse (see the module
        docstring); the result is the same.

        Parameters
        ----------
        p : array_like, shape (..., 3)

        Returns
        -------
        projected : ndarray, shape (..., 3)
        was_inside : ndarray of bool, shape (...,)
        """
        q, shape = _as_vectors(p, "p")
        inside = self._certainly_inside(q)
        projected = q.copy()
        rest = np.flatnonzero(~inside)
        if rest.size:
            _, projected[rest], inside[rest] = self.closest_sliders(q[rest])
        return projected.reshape(shape + (3,)), inside.reshape(shape)

    def closest_sliders(self, p: ArrayLike, guess: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Coordinates in the cube of the closest envelope points (what the rig drives for a chin point).

        Parameters
        ----------
        p : array_like, shape (N, 3) or (3,)
            Skull space, mm.
        guess : array_like, shape like ``p``, optional
            Starting coordinates for the inverse (a warm start).

        Returns
        -------
        s : ndarray, shape (N, 3)
            In ``[0, 1]^3``; for inside points the exact inverse.
        projected : ndarray, shape (N, 3)
            ``points(s)``, except that inside points are returned unchanged.
        inside : ndarray of bool, shape (N,)
        """
        q, _ = _as_vectors(p, "p")
        s = self._inverse(q, guess)
        inside = _in_cube(s)
        projected = q.copy()
        out = np.flatnonzero(~inside)
        if out.size:
            s[out], projected[out] = self._closest(q[out], s[out])
        return np.clip(s, 0.0, 1.0), projected, inside

    def _closest(self, q: np.ndarray, s_guess: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest envelope points of (N, 3) ``q`` outside: their s and points, (N, 3) each.

        A local search from the clamped inverse; for points it leaves more
        than a small distance away, also from the nearest few samples inside
        the cube, the best kept (near the collapsed bottom face the inverse
        of an outside point can be far off).
        """
        best_s, best_p = self._closest_from(q, np.clip(s_guess, 0.0, 1.0))
        far = np.flatnonzero(np.linalg.norm(best_p - q, axis=1) > _RETRY_DISTANCE * self._scale)
        if far.size:
            tree, table = self._inside_table
            for column in tree.query(q[far], k=_RETRIES)[1].T:
                s, p = self._closest_from(q[far], table[column])
                gain = np.linalg.norm(p - q[far], axis=1) < np.linalg.norm(best_p[far] - q[far], axis=1)
                best_s[far[gain]], best_p[far[gain]] = s[gain], p[gain]
        return best_s, best_p

    def _closest_from(self, q: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Local minimiser of ``|p(s) - q|`` over the cube for (N, 3) ``q`` from ``s`` (N, 3) in the cube."""
        s = s.copy()
        p, jac = self._extended(s, jacobian=True)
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
            step = _lm_step(j, r[act], damping[act], fixed)
            trial = np.clip(sa + step, 0.0, 1.0)
            p_try, j_try = self._extended(trial, jacobian=True)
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
        return s, self._extended(s, jacobian=False)[0]

    # ------------------------------------------------------------------ measures
    def volume(self) -> float:
        """Volume (mm^3): Gauss-Legendre quadrature of ``|det J|`` over the cube, per polynomial cell.

        Five points per cell and axis integrate a cell's polynomial ``det J``
        (degree <= 8 per axis) exactly where it does not change sign.
        """
        nodes, weights = np.polynomial.legendre.leggauss(_GAUSS_POINTS)
        nodes, weights = 0.5 * (nodes + 1.0), 0.5 * weights
        axes, wts = [], []
        for axis in self._volume.axes:
            width = np.diff(axis.breaks)[:, None]
            axes.append((axis.breaks[:-1, None] + width * nodes).ravel())
            wts.append((width * weights).ravel())
        s = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        w = np.einsum("i,j,k->ijk", *wts).ravel()
        det = np.linalg.det(self._jacobian_inside(s))
        return float(np.abs(det) @ w)

    def bijectivity_check(self, n: int = 20) -> float:
        """Smallest ``det J`` (mm^3) over an ``n^3`` grid of the cube with ``sy <= 0.95``.

        Positive means the map preserves orientation everywhere sampled (no
        fold); the collapsed bottom face (sy = 1) is excluded by design.
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
            raise InputError(f"bijectivity_check: n must be an integer >= 2; got {n!r}")
        side = np.linspace(0.0, 1.0, n)
        s = np.stack(np.meshgrid(side, np.linspace(0.0, 0.95, n), side, indexing="ij"), axis=-1).reshape(-1, 3)
        return float(np.linalg.det(self._jacobian_inside(s)).min())

    def _jacobian_inside(self, s: np.ndarray) -> np.ndarray:
        return np.stack(self._volume.evaluate(s, _FIRST), axis=-1)

    def __repr__(self) -> str:
        ny, nx = self.resolution
        return f"Envelope(resolution=({ny}, {nx}), sheets={len(self._grid)}, bottom={np.round(self.bottom, 3).tolist()})"


def _lm_step(jac: np.ndarray, r: np.ndarray, damping: np.ndarray, fixed: np.ndarray) -> np.ndarray:
    """Levenberg-Marquardt steps ``-(J^T J + D)^-1 J^T r`` for (N, 3, 3) ``jac``, (N, 3) ``r``.

    ``D`` is the Marquardt diagonal scaled by ``damping`` (N,) with a floor, so
    a vanishing Jacobian column gives a zero step, not a huge one; coordinates
    flagged in ``fixed`` (N, 3) do not move; steps are capped at ``_MAX_STEP``.
    """
    free = ~fixed
    jtj = np.einsum("nki,nkj->nij", jac, jac) * (free[:, :, None] & free[:, None, :])
    grad = np.einsum("nki,nk->ni", jac, r) * free
    diag = np.einsum("nii->ni", jtj)
    floor = _DAMPING_FLOOR * diag.max(axis=1, keepdims=True) + 1e-300
    lhs = jtj + (damping[:, None] * diag + floor)[:, :, None] * np.eye(3) + fixed[:, :, None] * np.eye(3)
    step = -_solve3(lhs, grad)
    size = np.abs(step).max(axis=1, keepdims=True)
    return step * np.minimum(1.0, _MAX_STEP / np.maximum(size, 1e-300))


def _outside_cube(s: np.ndarray, eps: float | np.ndarray = 0.0) -> np.ndarray:
    """Whether each (N, 3) ``s`` lies outside ``[-eps, 1 + eps]^3`` (``eps`` a number or one per point).

    Column-wise, which is faster than axis reductions.
    """
    if len(s) <= _FEW_POINTS:  # a single query pays per numpy call: Python floats
        margins = eps.tolist() if isinstance(eps, np.ndarray) else [eps] * len(s)
        return np.array([min(p) < -e or max(p) > 1.0 + e for p, e in zip(s.tolist(), margins)], dtype=bool)
    lo, hi = -eps, 1.0 + eps
    return (s[:, 0] < lo) | (s[:, 0] > hi) | (s[:, 1] < lo) | (s[:, 1] > hi) | (s[:, 2] < lo) | (s[:, 2] > hi)


def _in_cube(s: np.ndarray) -> np.ndarray:
    """Whether each (N, 3) ``s`` lies in the cube, up to round-off of the inverse."""
    return ~_outside_cube(s, _INSIDE_EPS)


_FACES = tuple((axis, side) for axis in range(3) for side in (0.0, 1.0))


def _face_samples(axis: int, side: float, n: int) -> tuple[np.ndarray, list[int]]:
    """An ``n x n`` grid (n^2, 3) on the cube's face ``s[axis] = side``, and the face's two free axes."""
    free = [i for i in range(3) if i != axis]
    t = np.linspace(0.0, 1.0, n)
    s = np.empty((n * n, 3))
    s[:, axis] = side
    s[:, free[0]], s[:, free[1]] = (g.ravel() for g in np.meshgrid(t, t, indexing="ij"))
    return s, free
