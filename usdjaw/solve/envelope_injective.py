"""Bending the envelope onto a new character without folding it (issue 14, retargeting that never folds).

:func:`usdjaw.solve.envelope_deform.deform_envelope` is the least-bending
deformation with the extremal points as hard constraints: linear, exact, and
blind to orientation, so a target far from the (pre-aligned) reference shape
can turn cells of the unit-cube map inside out. :func:`injective_deformation`
keeps that solution whenever it passes the guard, and otherwise minimises ::

    |L D|^2 + w_c sum_k |p_D(s_k) - y_k|^2 + w_b sum_g phi(rho_g)^2,
    rho_g = det J_D(s_g) / det J_0(s_g),    phi(rho) = max(0, tau / rho - 1)

over the node displacements ``D`` (the same lattice Laplacian ``L``), where
``J_0`` is the Jacobian of the pre-aligned envelope (injective: an affine map
with a positive determinant of an injective one) and ``s_g`` samples the cube.
The barrier ``phi`` is zero while a sample keeps at least ``tau`` of its
pre-aligned volume and infinite when it would collapse, and the damped
Gauss-Newton solve starts from an injective state and refuses every step that
makes some ``rho_g <= 0``: it slides along the barrier instead of through it.
Where the targets cannot be met without a fold, the constraints give way (the
returned ``reached`` points differ from the targets), the smaller the more
the targets allow.

The guard is :meth:`Envelope.bijectivity_check` on a grid finer than the
barrier samples; a failing grid point joins the samples and the solve runs
again. If it still fails, the displacement is shortened (bisection toward the
pre-aligned envelope, which passes), so the envelope returned always passes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike
from scipy.sparse.linalg import spsolve

from usdjaw.errors import FitError
from usdjaw.solve.envelope import Envelope
from usdjaw.solve.envelope_deform import _from_sheets, _lattice_laplacian, _reduction, envelope_basis
from usdjaw.solve.transforms import check_points

__all__ = ["GUARD_SUBDIVISION", "MIN_VOLUME_RATIO", "Deformation", "guard_grid", "injective_deformation", "volume_ratios"]

#: Least share of its pre-aligned volume a sample of the cube may keep before the barrier acts.
MIN_VOLUME_RATIO = 0.1
#: The guard samples every polynomial piece of the map this many times per axis (corners included).
GUARD_SUBDIVISION = 4
_BARRIER_GRID = 10  # barrier samples per axis (cell centres); the guard adds the points it catches
_CONSTRAINT_WEIGHT = 1e4  # per constrained point, against the Laplacian over all nodes
_BARRIER_WEIGHT = 1.0
_ADDED_SAMPLES = 500  # guard points added to the barrier's per round, the closest to folding
_STEP = 1e-4  # finite difference of the (polynomial) basis; its error is ~1e-9 of the derivative


@dataclass
class Deformation:
    """A deformed envelope and how closely it met its constraints.

    Attributes
    ----------
    envelope : Envelope
    reached : ndarray, shape (K, 3)
        ``envelope.points(sliders)``.
    misfit_mm : ndarray, shape (K,)
        Distance of each reached point from its target.
    min_volume_ratio : float
        Smallest ``det J / det J_0`` over the guard grid.
    method : {"linear", "barrier", "shortened"}
        The exact least-bending solution, the barrier solve, or a barrier
        solve shortened toward the pre-aligned envelope.
    notes : list of str
        What was given up, in words (empty when the constraints hold).
    """

    envelope: Envelope
    reached: np.ndarray
    misfit_mm: np.ndarray
    min_volume_ratio: float
    method: str
    notes: list[str] = field(default_factory=list)


def guard_grid(envelope: Envelope, per_piece: int = GUARD_SUBDIVISION) -> np.ndarray:
    """Unit-cube points (G, 3) of the guard.

    Every polynomial piece of the map cut ``per_piece`` times per axis, plus
    the grid of :meth:`Envelope.bijectivity_check`; ``sy <= 0.95`` as there
    (the bottom face collapses by design).
    """
    axes = []
    for axis in envelope._volume.axes:
        b = axis.breaks
        cuts = (b[:-1, None] + np.diff(b)[:, None] * np.arange(per_piece) / per_piece).ravel()
        axes.append(np.unique(np.append(cuts, 1.0)))
    sx, sy, sz = axes
    sy = np.unique(np.append(sy[sy < 0.95], 0.95))
    side = np.linspace(0.0, 1.0, 20)
    return np.vstack([np.stack(np.meshgrid(sx, sy, sz, indexing="ij"), axis=-1).reshape(-1, 3),
                      np.stack(np.meshgrid(side, np.linspace(0.0, 0.95, 20), side, indexing="ij"), -1).reshape(-1, 3)])


def volume_ratios(envelope: Envelope, reference: Envelope) -> np.ndarray:
    """``det J / det J_ref`` (G,) on the guard grid, at the points where the reference does not fold."""
    grid = guard_grid(reference)
    det0 = np.linalg.det(reference._jacobian_inside(grid))
    keep = det0 > 0.0
    return np.linalg.det(envelope._jacobian_inside(grid[keep])) / det0[keep]


class _Model:
    """Node displacements -> constrained points and Jacobian determinants at samples (both through the basis)."""

    def __init__(self, envelope: Envelope, sliders: np.ndarray) -> None:
        self.shape = envelope.sheets.shape[:3]
        self.nodes = envelope.sheets.reshape(-1, 3)
        self.reduce = _reduction(self.shape)
        self.constraint = envelope_basis(self.shape, sliders) @ self.reduce  # (K, n), dense
        self.lap = _lattice_laplacian(self.shape)
        self.n = self.lap.shape[0]

    def gradients(self, s: np.ndarray) -> np.ndarray:
        """Derivative bases (3, G, n): ``d p / d s_a`` at ``s`` is ``gradients[a] @ reduced nodes``."""
        out = []
        for a in range(3):
            step = np.zeros(3)
            step[a] = _STEP
            hi, lo = np.clip(s + step, 0.0, 1.0), np.clip(s - step, 0.0, 1.0)
            width = (hi - lo)[:, a:a + 1]
            out.append(((envelope_basis(self.shape, hi) - envelope_basis(self.shape, lo)) / width) @ self.reduce)
        return np.stack(out)

    def full(self, displacement: np.ndarray) -> np.ndarray:
        return self.nodes + self.reduce @ displacement

    def base(self) -> np.ndarray:
        """Reduced node positions of the undeformed envelope (n, 3)."""
        return np.asarray(self.reduce.T @ self.nodes) / np.asarray(self.reduce.sum(axis=0)).ravel()[:, None]


def _determinants(grads: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``det J`` (G,) at the samples of ``grads`` for reduced nodes ``x`` (n, 3), and J's columns (3, G, 3)."""
    cols = np.einsum("agn,nc->agc", grads, x)
    return np.einsum("gc,gc->g", cols[0], np.cross(cols[1], cols[2])), cols


def injective_deformation(envelope: Envelope, sliders: ArrayLike, targets: ArrayLike, *,
                          max_iterations: int = 60, rounds: int = 5) -> Deformation:
    """Least-bending deformation with ``points(sliders) == targets`` where that keeps the map injective.

    Parameters
    ----------
    envelope : Envelope
        Pre-aligned with the targets; it must itself pass the guard.
    sliders : array_like, shape (K, 3)
        Unit-cube coordinates of the constrained points.
    targets : array_like, shape (K, 3)
        Where they should go (mm).
    max_iterations : int
        Gauss-Newton iterations per round of the barrier solve.
    rounds : int
        Barrier solves, each with the guard points the last one came closest to folding at.

    Returns
    -------
    Deformation

    Raises
    ------
    FitError
        If the pre-aligned envelope folds already, or constraints share their coordinates.
    """
    s = np.asarray(sliders, dtype=np.float64).reshape(-1, 3)
    goal = check_points(targets, "targets").reshape(-1, 3)
    if envelope.bijectivity_check() <= 0.0:
        raise FitError("the pre-aligned reference envelope folds over itself already; refit the reference rig")
    model = _Model(envelope, s)
    if np.linalg.matrix_rank(model.constraint) < len(s):
        raise FitError("deform_envelope: two constrained points share their unit-cube coordinates; give distinct poses")
    grid = guard_grid(envelope)
    x0 = model.base()
    det0 = np.linalg.det(envelope._jacobian_inside(grid))
    notes = []
    if np.any(det0 <= 0.0):  # a fit's small fold between the check's samples: not the deformation's to mend
        where = grid[np.argmin(det0)].round(2).tolist()
        notes.append(f"the reference envelope folds slightly already at {np.sum(det0 <= 0.0)} of {len(grid)} guard "
                     f"points (worst at unit-cube {where}); the deformation is only kept from folding elsewhere")
        grid, det0 = grid[det0 > 0.0], det0[det0 > 0.0]

    def ratio(x: np.ndarray) -> np.ndarray:
        moved = _from_sheets(model.full(x - x0).reshape(tuple(model.shape) + (3,)))
        return np.linalg.det(moved._jacobian_inside(grid)) / det0

    linear = _linear(model, goal - envelope.points(s))
    if ratio(x0 + linear).min() > 0.0:
        return _result(model, x0, linear, s, goal, ratio, "linear", notes)

    centres = (np.arange(_BARRIER_GRID) + 0.5) / _BARRIER_GRID
    samples = np.stack(np.meshgrid(centres, 0.95 * centres, centres, indexing="ij"), axis=-1).reshape(-1, 3)
    grads = model.gradients(samples)
    displacement = _largest_feasible(linear, lambda d: ratio(x0 + d).min() > 2.0 * MIN_VOLUME_RATIO)
    move = goal - envelope.points(s)

    def misfit(d: np.ndarray) -> float:
        return float(np.abs(model.constraint @ d - move).max())

    feasible = [displacement]  # states every guard point accepts; the closest to the targets is the fallback
    for _ in range(rounds):
        # Guard points near the barrier join its samples, so the solve sees the narrow folds the coarse samples miss.
        rho = ratio(x0 + displacement)
        near = np.argsort(rho)[:_ADDED_SAMPLES]
        near = near[rho[near] < MIN_VOLUME_RATIO]
        if near.size:
            grads = np.concatenate([grads, model.gradients(grid[near])], axis=1)
        displacement = _barrier_solve(model, x0, grads, displacement, move, max_iterations)
        if ratio(x0 + displacement).min() > 0.0:
            return _result(model, x0, displacement, s, goal, ratio, "barrier", notes)
        # Back to a state every guard point accepts before the caught points join the barrier.
        displacement = _largest_feasible(displacement, lambda d: ratio(x0 + d).min() > 0.5 * MIN_VOLUME_RATIO)
        feasible.append(displacement)
    best = min(feasible, key=misfit)
    return _result(model, x0, best, s, goal, ratio, "shortened", notes)


def _linear(model: _Model, rhs_points: np.ndarray) -> np.ndarray:
    """The exact least-bending displacement (n, 3) that moves the constrained points by ``rhs_points``."""
    lap, c = model.lap, sp.csr_matrix(model.constraint)
    kkt = sp.bmat([[lap.T @ lap, c.T], [c, None]]).tocsc()
    rhs = np.zeros((model.n + len(rhs_points), 3))
    rhs[model.n:] = rhs_points
    return spsolve(kkt, rhs)[: model.n]


def _largest_feasible(displacement: np.ndarray, ok, steps: int = 12) -> np.ndarray:
    """``alpha * displacement`` with the largest ``alpha`` in [0, 1] that ``ok`` accepts (bisection; 0 passes)."""
    if ok(displacement):
        return displacement
    lo, hi = 0.0, 1.0
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid * displacement) else (lo, mid)
    return lo * displacement


def _barrier_solve(model: _Model, x0: np.ndarray, grads: np.ndarray, start: np.ndarray, move: np.ndarray,
                   max_iterations: int) -> np.ndarray:
    """Damped Gauss-Newton on bending + soft constraints + barrier, from a state with every ``rho_g > 0``.

    Bending and constraints act on each coordinate alike, so their normal
    matrix is one (n, n) block per coordinate, diagonalised once; the
    active barrier rows (a few hundred) enter through the Woodbury identity.
    """
    n = model.n
    det0, _ = _determinants(grads, x0)
    lap = model.lap.toarray()
    c = model.constraint
    wc, wb, tau = np.sqrt(_CONSTRAINT_WEIGHT), np.sqrt(_BARRIER_WEIGHT), MIN_VOLUME_RATIO
    normal = lap.T @ lap + wc**2 * c.T @ c  # (n, n), per coordinate
    values, vectors = np.linalg.eigh(normal)  # once: every damping is then two products

    def solve(damping: float, rhs: np.ndarray) -> np.ndarray:
        return vectors @ ((vectors.T @ rhs) / (values + damping)[:, None])

    def evaluate(d: np.ndarray, jacobian: bool):
        det, cols = _determinants(grads, x0 + d)
        rho = det / det0
        if np.any(rho <= 0.0):
            return np.inf, None, None
        bend = lap @ d  # (n, 3)
        fit = wc * (c @ d - move)  # (K, 3)
        active = rho < tau
        phi = wb * (tau / rho[active] - 1.0)
        cost = float(np.sum(bend**2) + np.sum(fit**2) + np.sum(phi**2))
        if not jacobian:
            return cost, None, None
        # d det / d x_n = g0n (c1 x c2) + g1n (c2 x c0) + g2n (c0 x c1); phi' = -tau / rho^2 / det0.
        c0, c1, c2 = (cols[a][active] for a in range(3))
        g = grads[:, active]
        ddet = (g[0][:, :, None] * np.cross(c1, c2)[:, None] + g[1][:, :, None] * np.cross(c2, c0)[:, None]
                + g[2][:, :, None] * np.cross(c0, c1)[:, None])  # (A, n, 3)
        jb = (wb * -tau / rho[active] ** 2 / det0[active])[:, None, None] * ddet
        grad = lap.T @ bend + wc * c.T @ fit + np.einsum("anc,a->nc", jb, phi)
        return cost, grad, jb

    def step_of(grad: np.ndarray, jb: np.ndarray, damping: float) -> np.ndarray:
        inv_g = solve(damping, -grad)  # (n, 3)
        if len(jb) == 0:
            return inv_g
        inv_u = solve(damping, jb.transpose(1, 0, 2).reshape(n, -1)).reshape(n, len(jb), 3)  # K^-1 U^T
        small = np.eye(len(jb)) + np.einsum("anc,nbc->ab", jb, inv_u)
        return inv_g - np.einsum("nac,a->nc", inv_u, np.linalg.solve(small, np.einsum("anc,nc->a", jb, inv_g)))

    d = start.copy()
    cost, grad, jb = evaluate(d, True)
    damping = 1e-6 * values.mean()
    for _ in range(max_iterations):
        while True:
            step = step_of(grad, jb, damping)
            trial, _, _ = evaluate(d + step, False)
            if trial < cost:
                break
            damping *= 4.0
            if damping > 1e12 * values[-1]:
                return d
        d = d + step
        improvement = (cost - trial) / max(cost, 1e-300)
        cost, grad, jb = evaluate(d, True)
        damping = max(damping / 3.0, 1e-12)
        if improvement < 1e-7:
            break
    return d


def _result(model: _Model, x0, displacement, s, goal, ratio, method: str, notes: list[str]) -> Deformation:
    sheets = model.full(displacement).reshape(tuple(model.shape) + (3,))
    envelope = _from_sheets(sheets)
    reached = envelope.points(s)
    misfit = np.linalg.norm(reached - goal, axis=1)
    worst = float(ratio(x0 + displacement).min())
    if method != "linear":
        notes = notes + [
            f"the exact least-bending envelope would fold; the injective one meets the extremal chin points "
            f"within {misfit.max():.3g} mm (mean {misfit.mean():.3g} mm), keeping at least {worst:.2g} of the "
            f"pre-aligned envelope's local volume"
            + (" (shortened toward the pre-aligned envelope)" if method == "shortened" else "")
        ]
    if worst <= 0.0 or envelope.bijectivity_check() <= 0.0:  # the solve and the bisection above prevent it
        raise FitError("internal: the deformed envelope fails the injectivity guard; please report this")
    return Deformation(envelope, reached, misfit, worst, method, notes)
