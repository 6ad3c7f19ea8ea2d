"""Fit of Posselt's envelope of motion to captured chin points (paper §3.4, docs/design-notes.md#envelope-fit).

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

This module holds :func:`fit_envelope` and its input checks; the steps live
in :mod:`usdjaw.solve.envelope_shield` (working coordinates, extremal points,
the structured model), :mod:`usdjaw.solve.envelope_bounds` (the one-sided
envelope splines) and :mod:`usdjaw.solve.envelope_contain` (containment).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from usdjaw.errors import FitError
from usdjaw.progress import Progress, as_progress
from usdjaw.solve.blas import deterministic_blas
from usdjaw.solve.envelope import MIN_INTERVALS, Envelope
from usdjaw.solve.envelope_contain import CONTAIN_TOL_MM, check_one_to_one, inflate
from usdjaw.solve.envelope_shield import ShieldModel, cylindrical, extremal_points
from usdjaw.solve.transforms import RIGID_TOLERANCE, invert_rigid, rigidity_error, transform_points

__all__ = ["fit_envelope", "MIN_POINTS", "SHEETS", "CONTAIN_TOL_MM"]

#: Fewest chin points that can outline a shield.
MIN_POINTS = 50
#: Sheets of the fitted envelope back to front (posterior, three middle, anterior).
SHEETS = 5

_MIN_SPREAD = 0.04  # thinnest / widest principal spread of a cloud that still spans a volume


@deterministic_blas
def fit_envelope(
    chin_points: ArrayLike,
    frame: ArrayLike,
    resolution: tuple[int, int] = (12, 12),
    *,
    max_outside: int = 0,
    outside: list | None = None,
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
    max_outside : int
        Robust fit: up to this many points may stay outside instead of failing the fit; lone points
        (:func:`lone_points`) are left out of the fit and points far outside the structured model do
        not pull it (:func:`.envelope_contain.inflate`), so one glitch does not inflate it.
    outside : list, optional
        Receives ``(index, distance_mm)`` of every point left outside by more than
        :data:`CONTAIN_TOL_MM`.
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
    lone = lone_points(q) if max_outside > 0 else np.zeros(len(q), dtype=bool)
    if lone.sum() > max_outside:
        lone[:] = False  # not a few glitches: fit everything (and fail if it cannot be contained)
    used = np.flatnonzero(~lone)
    with as_progress(progress).task("fit envelope", total=4, unit="stage") as stage:
        cyl = cylindrical(q[used])
        extremes = extremal_points(*cyl)
        stage.advance()
        model = ShieldModel(nx, ny, SHEETS, extremes)
        s = model.fit(*cyl)
        stage.advance()
        grid = model.nodes()
        check_one_to_one(grid)
        stage.advance()
        grid, left_out, gaps = inflate(grid, q[used], s, model.anchor_nodes(), int(max_outside - lone.sum()))
        stage.advance()
    skull = transform_points(c, grid.reshape(-1, 3)).reshape(grid.shape)
    envelope = Envelope(skull[0], skull[-1], skull[1:-1])
    if outside is not None:
        found = {int(used[i]): float(g) for i, g in zip(left_out, gaps)}
        if lone.any():
            projected, _ = envelope.project(points[lone])
            found.update({int(i): float(g) for i, g in zip(np.flatnonzero(lone),
                                                          np.linalg.norm(projected - points[lone], axis=1))})
        outside.extend((i, g) for i, g in sorted(found.items()) if g > CONTAIN_TOL_MM)
    return envelope


#: Chin-space neighbours of the lone-point test.
LONE_NEIGHBOURS = 4
#: A point is lone when its distance to its LONE_NEIGHBOURS-th neighbour exceeds this many times the
#: median of its neighbours' own such distances ...
LONE_FACTOR = 5.0
#: ... and this distance (mm).
LONE_MM = 1.0


def lone_points(q: np.ndarray) -> np.ndarray:
    """Points far from the cloud where their neighbours are not (a local outlier factor), (N,) bool.

    A real frame, however fast, lies among frames as sparse as itself (its
    neighbours in time); a glitch off a densely traced border does not.
    """
    dist, idx = cKDTree(q).query(q, k=LONE_NEIGHBOURS + 1)
    reach = dist[:, -1]
    local = np.median(reach[idx[:, 1:]], axis=1)
    return (reach > LONE_FACTOR * local) & (reach > LONE_MM)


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
