"""Fit of Posselt's envelope of motion to captured chin points (paper §3.4, DESIGN §6).

How, and why
------------
1. **Working coordinates.** In the jaw frame C, cylindrical coordinates about
   its x axis: lateral ``x``, opening angle ``theta = atan2(-y, z)`` and
   radius ``r``. Opening is a rotation about (nearly) that axis, so slices
   of the shield at one opening are close to ``theta = const`` and, seen
   from above, each slice is a rhombus in ``(x, r)``: retruded at the back,
   the lateral corners, protruded at the front (the top one is the gothic
   arch).
2. **Extremal points.** The retruded (back) and protruded (front) contact
   positions and the far lateral ones are the points that extremise simple
   linear functionals of ``(x, r, r theta)``; B is the widest opening, moved
   out a little so that the tip covers the noisy frames around it. They pin
   the semantic nodes ``(0.5, 0, 0)``, ``(0.5, 0, 1)``, the tops of the
   corner columns and the bottom row.
3. **Structured shield model**, ``s -> (x, theta, r)``::

       x     = lateral extents per slice, piecewise linear in sx through the midline
       r     = R_post(sx, sy) + sz (R_ant(sx, sy) - R_post(sx, sy))
       theta = (1 - sy) T(sx, sz) + sy theta_B

   The slices are the top face ``T`` blended into the point B; within a slice
   the back-to-front chords run at constant ``x``. With ``x`` monotone in
   sx, ``R_ant > R_post`` and ``T < theta_B`` it is one-to-one; minimum
   widths (lateral half-widths, the corner columns' chords) keep it so where
   the data are thin. Every function is a smooth *envelope* of the data: an
   asymmetric penalised least-squares spline (points outside weigh 1, points
   just inside a little, deeper ones nothing) whose second-difference penalty
   is Huber-weighted so that the shield's real creases (the V of the gothic
   arch, the hinge point Q) stay sharp, followed by a squeeze that weighs the
   points still outside ever more. The model is refitted a few times,
   because the slice coordinates of the points depend on the top face and
   vice versa.
4. **Grid.** The model sampled at the nodes gives the sheets (skull space
   after the frame transform). It uses the grid's own interpolating splines,
   so the grid reproduces it to a few hundredths of a millimetre.
   :data:`SHEETS` sheets (back-to-front curves cubic in two pieces, see
   :mod:`usdjaw.solve.envelope`) let the top face follow the ridge of the
   intercuspal position and the incisal guidance.
5. **Containment.** A few damped least-squares steps move the grid until
   every chin point is inside or within :data:`_INFLATE_AIM` of it: each
   point outside pulls its closest envelope point onto itself, the step is
   smoothed over the grid and halved while it would fold the map; the
   contact nodes stay put and B moves as one point.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from usdjaw.errors import FitError
from usdjaw.progress import Progress, as_progress
from usdjaw.solve.envelope import MIN_INTERVALS, Envelope, spline_basis
from usdjaw.solve.transforms import RIGID_TOLERANCE, invert_rigid, rigidity_error, transform_points

__all__ = ["fit_envelope", "MIN_POINTS", "SHEETS", "CONTAIN_TOL_MM"]

#: Fewest chin points that can outline a shield.
MIN_POINTS = 50
#: Sheets of the fitted envelope back to front (posterior, three middle, anterior).
SHEETS = 5
#: Training points may end up at most this far outside the fitted envelope (mm).
CONTAIN_TOL_MM = 0.05

_MIN_SPREAD = 0.04  # thinnest / widest principal spread of a cloud that still spans a volume
_TIP_RADIUS = 0.01  # neighbourhood of the widest opening covered by the tip (relative to the size)
_TIP_HALF_ANGLE = np.radians(30.0)

# the structured model
_MODEL_ROUNDS = 2  # fits of the model (the points' slice coordinates depend on the top face)
_FIXED_POINT_STEPS = 5  # per-point slice-coordinate iterations per round
_TOP_LEVELS = 0.35  # points above this sy outline the top face
_MIN_HALF_WIDTH = 0.3  # least lateral half-width of a slice, relative to the top's, tapering to 0 at B
_CORNER_WIDTH = 0.08  # back-to-front width of a lateral corner column, relative to the midline's

# the envelope splines (sizes relative to the shield's, x range + r range)
_BAND = 0.02  # depth within which inside points still pull an envelope in
_KINK = 0.01  # second difference above which a crease is not smoothed further
_SMOOTH = 1.0  # weight of the second differences against the data
_TOP_BAND = np.radians(0.5)  # the same three for the top face, in radians
_TOP_KINK = np.radians(0.1)
_TOP_SMOOTH = 1.0
_INSIDE_PULL = 0.02  # weight of a point just inside an envelope, against 1 for a point outside
_PULL_DEPTH = 5.0  # bands: deeper points weigh < 1 % of that and are left out of the solve
_ENVELOPE_ITERATIONS = 30
_ENVELOPE_MIN_ITERATIONS = 8
_PUSHES = (10.0, 30.0, 100.0, 300.0, 1000.0, 1000.0)  # outside-point weights of the squeeze, in turn
_ENVELOPE_SLACK = 0.01  # the squeeze stops when no point is out by more than this fraction of the band
_GUIDE_WEIGHT = 1.0  # pull of a softened guide node to its guide value, against 1 per outside point

# containment of the grid
_INFLATE_STEPS = 12
_INFLATE_AIM = 0.01  # mm: points further out than this are pulled in, to this far beyond them
_INFLATE_PROGRESS = 0.98  # a step must shrink the largest gap at least this much, or the growth stops
_INFLATE_DAMPING = 1e-3
_INFLATE_SMOOTH = 1e-2
_BACKTRACKS = 4  # halvings of a containment step that would fold the map
_FOLD_CHECK = 24  # grid points per axis of the fold check (before and after each step)


def fit_envelope(
    chin_points: ArrayLike,
    frame: ArrayLike,
    resolution: tuple[int, int] = (12, 12),
    *,
    progress: Progress | None = None,
) -> Envelope:
    """Fit Posselt's envelope to captured chin points.

    Parameters
    ----------
    chin_points : array_like, shape (F, 3)
        The reference point p of every captured frame, skull space, mm. They
        must trace the border movements and fill the interior.
    frame : array_like, shape (4, 4)
        The jaw frame C (origin between the condyles, x to the left condyle,
        z towards p).
    resolution : (int, int)
        Grid intervals ``(ny, nx)``; both at least 3, nx even (the midline is
        the middle column).
    progress : Progress, optional
        Receives the fit's steps (``usdjaw.progress``); None reports nothing.

    Returns
    -------
    Envelope
        With :data:`SHEETS` sheets; every chin point inside or within
        :data:`CONTAIN_TOL_MM` of it (typically within 0.01 mm).

    Raises
    ------
    FitError
        On NaN or too few points, a bad frame or resolution, a corpus that
        does not span a volume (e.g. only opening and closing), or a fit that
        cannot be made one-to-one.
    """
    points, c = _check_inputs(chin_points, frame)
    ny, nx = _check_resolution(resolution)
    q = transform_points(invert_rigid(c), points)
    _check_spread(q)
    with as_progress(progress).task("fit envelope", total=4, unit="stage") as stage:
        cyl = _cylindrical(q)
        extremes = _extremes(*cyl)
        stage.advance()
        model = _ShieldModel(nx, ny, SHEETS, extremes)
        s = model.fit(*cyl)
        stage.advance()
        grid = model.nodes()
        _check_one_to_one(grid)
        stage.advance()
        grid = _inflate(grid, q, s, model.anchor_nodes())
        stage.advance()
    skull = transform_points(c, grid.reshape(-1, 3)).reshape(grid.shape)
    return Envelope(skull[0], skull[-1], skull[1:-1])


# ---------------------------------------------------------------------- checks
def _check_inputs(chin_points: ArrayLike, frame: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    points = np.asarray(chin_points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise FitError(f"fit_envelope: chin_points must have shape (F, 3); got {points.shape}")
    if not np.all(np.isfinite(points)):
        bad = int(np.flatnonzero(~np.isfinite(points).all(axis=1))[0])
        raise FitError(f"fit_envelope: chin point {bad} is not finite ({points[bad].tolist()}); drop such frames first")
    if len(points) < MIN_POINTS:
        raise FitError(
            f"fit_envelope: {len(points)} chin points cannot outline the envelope; capture at least {MIN_POINTS} "
            "frames covering the border movements"
        )
    c = np.asarray(frame, dtype=np.float64)
    if c.shape != (4, 4) or not np.all(np.isfinite(c)) or rigidity_error(c) > RIGID_TOLERANCE:
        raise FitError("fit_envelope: frame must be a finite rigid 4x4 matrix (the jaw frame C, see jaw_frame)")
    return points, c


def _check_resolution(resolution: Sequence[int]) -> tuple[int, int]:
    try:
        ny, nx = (int(v) for v in resolution)
    except (TypeError, ValueError):
        raise FitError(f"fit_envelope: resolution must be two integers (ny, nx); got {resolution!r}") from None
    if min(ny, nx) < MIN_INTERVALS or nx % 2:
        raise FitError(f"fit_envelope: resolution needs ny, nx >= {MIN_INTERVALS} and an even nx; got {(ny, nx)}")
    return ny, nx


def _check_spread(q: np.ndarray) -> None:
    """FitError unless the cloud has thickness in all three directions."""
    spread = np.sqrt(np.maximum(np.linalg.eigvalsh(np.cov(q.T)), 0.0))  # ascending
    if spread[1] < _MIN_SPREAD * spread[2]:
        shape = "a curve"
    elif spread[0] < _MIN_SPREAD * spread[2]:
        shape = "a surface"
    else:
        return
    raise FitError(
        f"fit_envelope: the chin points lie on {shape} (principal spreads {np.round(spread[::-1], 3).tolist()} mm), "
        "so they do not span a volume; the corpus needs protrusion, lateral excursions and opening, not only "
        "an opening and closing movement"
    )


def _check_one_to_one(grid: np.ndarray) -> None:
    if _envelope_of(grid).bijectivity_check(_FOLD_CHECK) <= 0.0:
        raise FitError(
            "fit_envelope: the fitted envelope folds over itself; the corpus probably covers the border "
            "movements too unevenly (retrace the lateral and protrusive borders) or try a coarser resolution"
        )


# ---------------------------------------------------------------------- working coordinates
def _cylindrical(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Jaw-frame points (N, 3) -> lateral x, opening angle theta (rad), radius r about the frame's x axis."""
    return q[:, 0], np.arctan2(-q[:, 1], q[:, 2]), np.hypot(q[:, 1], q[:, 2])


def _cartesian(x: np.ndarray, theta: np.ndarray, r: np.ndarray) -> np.ndarray:
    return np.stack([x, -r * np.sin(theta), r * np.cos(theta)], axis=-1)


def _extremes(x: np.ndarray, theta: np.ndarray, r: np.ndarray) -> dict[str, np.ndarray]:
    """Cylindrical coordinates (3,) of the extremal chin points.

    Each is the minimiser of a linear functional of ``(x, r, h = r theta)``
    (h: mm of opening along the arc), i.e. a vertex of the cloud's hull:
    back = least radius, preferring closed (the hinge arc below P has the
    same radius); front = greatest radius, strongly preferring closed (B
    lies even further out); far left/right = extreme x, preferring closed;
    down = widest opening B, see :func:`_bottom`.
    """
    h = r * theta
    picks = {
        "back": np.argmin(r + 0.3 * h),
        "front": np.argmax(r - 0.2 * h),
        "left": np.argmax(x - 0.1 * h),
        "right": np.argmin(x + 0.1 * h),
    }
    out = {name: np.array([x[i], theta[i], r[i]]) for name, i in picks.items()}
    out["down"] = _bottom(x, theta, r)
    return out


def _bottom(x: np.ndarray, theta: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The bottom point B (cylindrical, (3,)): the widest opening, moved out to cover its neighbours.

    The envelope ends in a cone-like tip at B. The frames around the widest
    opening scatter about it by the capture noise, so the tip is put just
    beyond the most open one, far enough along the opening direction that
    its neighbours within :data:`_TIP_RADIUS` of the size fall inside a
    cone of half-angle :data:`_TIP_HALF_ANGLE` about it.
    """
    q = _cartesian(x, theta, r)
    i = int(np.argmax(theta))
    out_dir = np.array([0.0, -np.cos(theta[i]), -np.sin(theta[i])])  # d q / d theta: further opening
    offset = q - q[i]
    near = np.linalg.norm(offset, axis=1) < _TIP_RADIUS * (np.ptp(x) + np.ptp(r))
    along = offset[near] @ out_dir  # <= 0: behind the tip
    across = np.linalg.norm(offset[near] - along[:, None] * out_dir, axis=1)
    shift = max(0.0, float(np.max(across / np.tan(_TIP_HALF_ANGLE) + along)))
    return np.array(_cylindrical((q[i] + shift * out_dir)[None])).ravel()


# ---------------------------------------------------------------------- envelope splines
def _basis2(u: np.ndarray, nu: int, v: np.ndarray, nv: int) -> np.ndarray:
    """Tensor basis rows (N, (nu + 1) (nv + 1)) of the grid's spline, node index ``iu * (nv + 1) + iv``.

    The model uses the same interpolating splines as the grid, so a node of a
    model function is its value there (pinning a node pins the shape) and a
    crease at a node stays local.
    """
    a, b = spline_basis(u, nu), spline_basis(v, nv)
    return (a[:, :, None] * b[:, None, :]).reshape(len(a), -1)


def _second_differences(shape: tuple[int, ...]) -> np.ndarray:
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


def _envelope(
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
    smooth = _second_differences(shape)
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


# ---------------------------------------------------------------------- structured model
class _ShieldModel:
    """The shield in cylindrical coordinates; see the module docstring, step 3.

    Node values: ``x_left``, ``x_right`` (ny + 1,) lateral extents over sy
    (sx = 0 is +X); ``r_post``, ``r_ant`` (ny + 1, nx + 1) back and front
    radius over (sy, sx); ``top`` (nx + 1, K) the top face's opening angle
    over (sx, sz).
    """

    def __init__(self, nx: int, ny: int, sheets: int, extremes: dict[str, np.ndarray]) -> None:
        self.nx, self.ny, self.sheets = nx, ny, sheets
        self.ex = extremes
        self.x_b, self.theta_b, self.r_b = extremes["down"]
        left, back, right = extremes["left"][0], extremes["back"][0], extremes["right"][0]
        back_r = extremes["back"][2]
        depth = extremes["front"][2] - back_r
        if depth <= 0.0 or not right < back < left:
            raise FitError(
                "fit_envelope: the chin points show no protrusion or no lateral excursion to both sides; "
                "the corpus must trace the horizontal border movements (gothic arch)"
            )
        self.x_left, self.x_right = np.full(ny + 1, left), np.full(ny + 1, right)
        self.r_post = np.full((ny + 1, nx + 1), back_r)
        self.r_ant = np.full((ny + 1, nx + 1), extremes["front"][2])
        self.top = np.full((nx + 1, sheets), min(v[1] for k, v in extremes.items() if k != "down"))
        self.width = depth * np.linspace(1.0, 0.0, ny + 1)  # midline back-to-front width per row
        self.fitted = False  # later rounds start each envelope from the previous one

    # --- coordinates
    def midline(self, sy: np.ndarray, sz: np.ndarray) -> np.ndarray:
        """x of sx = 0.5: from the back/front contact positions at the top to B at the bottom."""
        sy, sz = np.clip(sy, 0.0, 1.0), np.clip(sz, 0.0, 1.0)
        top = (1.0 - sz) * self.ex["back"][0] + sz * self.ex["front"][0]
        return (1.0 - sy) * top + sy * self.x_b

    def lateral(self, sy: np.ndarray, sz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x of the left extent, the midline and the right extent, (N,) each."""
        basis = spline_basis(sy, self.ny)
        return basis @ self.x_left, self.midline(sy, sz), basis @ self.x_right

    def sx_of(self, x: np.ndarray, sy: np.ndarray, sz: np.ndarray) -> np.ndarray:
        left, mid, right = self.lateral(sy, sz)
        on_left = 0.5 * (left - x) / np.maximum(left - mid, 1e-12)
        on_right = 0.5 + 0.5 * (mid - x) / np.maximum(mid - right, 1e-12)
        return np.where(x >= mid, on_left, on_right)

    def x_of(self, sx: np.ndarray, sy: np.ndarray, sz: np.ndarray) -> np.ndarray:
        left, mid, right = self.lateral(sy, sz)
        return np.where(sx <= 0.5, left + (mid - left) * 2.0 * sx, mid + (right - mid) * (2.0 * sx - 1.0))

    def radii(self, sx: np.ndarray, sy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        basis = _basis2(sy, self.ny, sx, self.nx)
        return basis @ self.r_post.ravel(), basis @ self.r_ant.ravel()

    def top_angle(self, sx: np.ndarray, sz: np.ndarray) -> np.ndarray:
        return _basis2(sx, self.nx, sz, self.sheets - 1) @ self.top.ravel()

    def coordinates(self, x, theta, r, sx, sy, sz) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fixed-point iteration for the unit-cube coordinates of points (N,) each, from a guess."""
        for _ in range(_FIXED_POINT_STEPS):
            t = self.top_angle(sx, sz)
            sy = (theta - t) / (self.theta_b - t)
            sx = self.sx_of(x, sy, sz)
            post, ant = self.radii(sx, sy)
            sz = (r - post) / np.maximum(ant - post, 1e-12)
        return sx, sy, sz

    def map(self, s: np.ndarray) -> np.ndarray:
        """Jaw-frame points (N, 3) of unit-cube coordinates (N, 3) inside the cube."""
        sx, sy, sz = s.T
        post, ant = self.radii(sx, sy)
        theta = (1.0 - sy) * self.top_angle(sx, sz) + sy * self.theta_b
        return _cartesian(self.x_of(sx, sy, sz), theta, post + sz * (ant - post))

    def nodes(self) -> np.ndarray:
        """The model at the grid nodes: (K, ny + 1, nx + 1, 3), jaw frame; the last row is B."""
        axes = (np.linspace(0.0, 1.0, n) for n in (self.sheets, self.ny + 1, self.nx + 1))
        k, i, j = np.meshgrid(*axes, indexing="ij")
        grid = self.map(np.stack([j, i, k], axis=-1).reshape(-1, 3)).reshape(k.shape + (3,))
        grid[:, -1] = _cartesian(*(np.array([v]) for v in self.ex["down"]))[0]
        return grid

    def anchor_nodes(self) -> list[int]:
        """Flat grid indices of the back and front contact nodes (sx = 0.5, sy = 0, sz = 0 / 1)."""
        per_sheet = (self.ny + 1) * (self.nx + 1)
        return [self.nx // 2, (self.sheets - 1) * per_sheet + self.nx // 2]

    # --- fit
    def fit(self, x: np.ndarray, theta: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Fit every function to the points; return their unit-cube coordinates (N, 3)."""
        size = np.ptp(x) + np.ptp(r)
        band, kink = _BAND * size, _KINK * size
        sx, sz = np.full(len(x), 0.5), np.full(len(x), 0.5)
        sy = (theta - self.top.min()) / (self.theta_b - self.top.min())
        for _ in range(_MODEL_ROUNDS):
            corners = self._fit_lateral(x, r, sy, band, kink)
            sx = self.sx_of(x, sy, sz)
            self._fit_radii(sx, sy, r, corners, band, kink)
            post, ant = self.radii(sx, sy)
            sz = (r - post) / np.maximum(ant - post, 1e-12)
            self._fit_top(sx, sy, sz, theta)
            sx, sy, sz = self.coordinates(x, theta, r, sx, sy, sz)
            self.fitted = True
        return np.stack([sx, sy, sz], axis=-1)

    def _fit_lateral(self, x, r, sy, band, kink) -> tuple[np.ndarray, np.ndarray]:
        """Lateral extents over sy; returns the radius (ny + 1,) of the left and right corner."""
        ny = self.ny
        basis, smooth = spline_basis(sy, ny), _second_differences((ny + 1,))
        corners = []
        for name, upper, sign in (("left", True, 1.0), ("right", False, -1.0)):
            pins = {0: self.ex[name][0], ny: self.x_b}
            start = getattr(self, f"x_{name}") if self.fitted else None
            extent = _envelope(basis, x, upper, pins, {}, (band, kink, _SMOOTH), (ny + 1,), start)
            # The corner's radius: a smooth mean over the points that support the extent.
            w = np.exp(-np.maximum(sign * (basis @ extent - x), 0.0) / (0.25 * band))
            lhs = basis.T @ (w[:, None] * basis) + _SMOOTH * smooth.T @ smooth
            corner = np.linalg.solve(lhs, basis.T @ (w * r))
            corner[0], corner[-1] = self.ex[name][2], self.r_b
            corners.append(corner)
            setattr(self, f"x_{name}", extent)
        # Where a side is barely covered its extent would collapse onto the midline, and the x spline of the
        # grid would overshoot: keep each half at least a fraction of the top's half-width, tapering to B.
        levels = np.linspace(0.0, 1.0, ny + 1)
        mid = self.midline(levels, np.full(ny + 1, 0.5))
        least = _MIN_HALF_WIDTH * (1.0 - levels) * 0.5 * (self.ex["left"][0] - self.ex["right"][0])
        self.x_left = np.maximum(self.x_left, mid + least)
        self.x_right = np.minimum(self.x_right, mid - least)
        return corners[0], corners[1]

    def _fit_radii(self, sx, sy, r, corners, band, kink) -> None:
        """Back and front radius over (sy, sx), with B, the contact positions and the corner columns pinned."""
        nx, ny, mid = self.nx, self.ny, self.nx // 2
        design = _basis2(sy, ny, sx, nx)
        half = 0.5 * _CORNER_WIDTH * self.width
        fits = []
        for upper, sign, contact in ((False, -1.0, "back"), (True, 1.0, "front")):
            pins = {ny * (nx + 1) + j: self.r_b for j in range(nx + 1)}
            pins[mid] = self.ex[contact][2]
            guides = {}
            for i in range(ny):
                guides[i * (nx + 1)] = corners[0][i] + sign * half[i]
                guides[i * (nx + 1) + nx] = corners[1][i] + sign * half[i]
            start = (self.r_ant if upper else self.r_post) if self.fitted else None
            nodes = _envelope(design, r, upper, pins, guides, (band, kink, _SMOOTH), (ny + 1, nx + 1), start)
            fits.append(nodes.reshape(ny + 1, nx + 1))
        post, ant = fits
        # Keep every chord open: a minimum width at every node, split evenly about the chord's centre.
        centre, width = 0.5 * (post + ant), np.maximum(ant - post, _CORNER_WIDTH * self.width[:, None])
        self.r_post, self.r_ant = centre - 0.5 * width, centre + 0.5 * width
        self.width = width[:, mid]

    def _fit_top(self, sx, sy, sz, theta) -> None:
        """The top face: lower envelope of the opening angle over (sx, sz) of the points near the top."""
        near = sy < _TOP_LEVELS
        nx, k, mid = self.nx, self.sheets, self.nx // 2
        design = _basis2(sx[near], nx, sz[near], k - 1)
        pins = {mid * k: self.ex["back"][1], mid * k + k - 1: self.ex["front"][1]}
        # The lateral corner columns are short chords at the far lateral contact positions: a tilt along them
        # would fold the slices, so they start level at those positions' opening.
        guides = {c: self.ex["left"][1] for c in range(k)}
        guides.update({nx * k + c: self.ex["right"][1] for c in range(k)})
        scales = (_TOP_BAND, _TOP_KINK, _TOP_SMOOTH)
        top = _envelope(design, theta[near], False, pins, guides, scales, (nx + 1, k), self.top if self.fitted else None)
        self.top = top.reshape(nx + 1, k)


# ---------------------------------------------------------------------- containment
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


def _inflate(grid: np.ndarray, q: np.ndarray, s: np.ndarray, anchors: list[int]) -> np.ndarray:
    """Move the grid (K, ny + 1, nx + 1, 3) until every point q (N, 3) is inside or within tolerance.

    Each step: the closest envelope point of every point still outside by
    more than :data:`_INFLATE_AIM` should move onto it (and that much beyond);
    the grid change solving this in least squares, damped and smoothed, is
    applied; see :func:`_move_groups` for what moves together.
    """
    shape = grid.shape[:3]
    moves = _move_groups(shape, anchors)
    smooth = _second_differences(shape) @ moves
    regular = _INFLATE_SMOOTH * smooth.T @ smooth + _INFLATE_DAMPING * np.eye(moves.shape[1])
    worst = np.inf
    for _ in range(_INFLATE_STEPS):
        s, closest, _ = _envelope_of(grid).closest_sliders(q, guess=s)
        gap = np.linalg.norm(closest - q, axis=1)
        out = np.flatnonzero(gap > _INFLATE_AIM)
        if out.size == 0 or gap.max() > _INFLATE_PROGRESS * worst:
            break  # all in, or stalled (points at the tip of B, steps that would fold)
        worst = gap.max()
        target = q[out] + _INFLATE_AIM * (q[out] - closest[out]) / gap[out, None]
        design = _design(s[out], shape)
        flat = grid.reshape(-1, 3)
        a = design @ moves
        step = moves @ np.linalg.solve(a.T @ a + regular, a.T @ (target - design @ flat))
        grid = _unfolded_step(grid, step.reshape(grid.shape))
    else:
        gap = np.linalg.norm(_envelope_of(grid).closest_sliders(q, guess=s)[1] - q, axis=1)
    if gap.max() > CONTAIN_TOL_MM:
        raise FitError(
            f"fit_envelope: {int(np.sum(gap > CONTAIN_TOL_MM))} chin points stay up to {gap.max():.3f} mm outside "
            f"the envelope (tolerance {CONTAIN_TOL_MM} mm); the corpus may contain outliers far from the shield: "
            "remove frames with tracking errors"
        )
    return grid
