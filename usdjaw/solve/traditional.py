"""Traditional jaw rigs (paper §3.2) and their fit to captured poses (Eq. 6-8).

A rig is a mask over ``Theta = [phi_x, phi_y, phi_z, t_x, t_y, t_z]``. The fit
finds per-frame parameters and one shared origin of the jaw frame C(o)
minimising ``sum_f |J_f - J(Theta_f, C(o))|^2 + lambda soft-L1(o_init - o)``.

How it is solved, and why: the problem is separable. For a fixed origin every
frame's parameters are an independent 1-6 unknown least-squares problem, which
numpy solves for all frames at once (batched Gauss-Newton). pyceres then
minimises over the origin alone, each residual block covering thousands of
frames with the frames' parameters eliminated (variable projection, Kaufman's
Jacobian ``(I - J_t J_t^+) J_o``). That is the Schur complement Ceres would
form itself, but without one GIL-holding Python call per frame and without
Ceres multiplying the zeros of a batched block-diagonal Jacobian.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyceres
from numpy.typing import ArrayLike

from usdjaw.errors import FitError
from usdjaw.progress import Progress
from usdjaw.solve.blas import deterministic_blas
from usdjaw.solve.ceres import OriginPrior, run_solver
from usdjaw.solve.frame import frame_with_origin
from usdjaw.solve.rotations import matrix_and_derivatives_from_euler_xyz
from usdjaw.solve.transforms import (
    check_transforms,
    invert_rigid,
    matrix_from_rig_params,
    rig_params_from_matrix,
    transform_points,
)

__all__ = [
    "ORIGIN_PRIOR_WEIGHT",
    "RIG_DOFS",
    "ROTATION_SCALE_MM",
    "TRADITIONAL_RIGS",
    "TraditionalFit",
    "fit_rig_params",
    "fit_traditional",
    "min_frames",
    "rig_dofs",
    "rig_residuals",
]

#: Which entries of Theta each traditional rig drives (paper §3.2, §6.1).
RIG_DOFS: dict[str, tuple[int, ...]] = {
    "1dof": (0,),
    "3dof": (0, 1, 5),
    "5dof": (0, 1, 3, 4, 5),
    "6dof": (0, 1, 2, 3, 4, 5),
}
TRADITIONAL_RIGS = tuple(RIG_DOFS)

#: lambda of paper Eq. 8.
ORIGIN_PRIOR_WEIGHT = 0.1

#: Default weight of rotation residuals: a human condyle-to-incisor distance.
ROTATION_SCALE_MM = 100.0

# Frames per residual block: enough to amortise the Python call, few enough
# to bound the (frames, 12, 6) temporaries.
_CHUNK_FRAMES = 4096
_MAX_FRAME_ITERATIONS = 50
_MAX_BACKTRACKS = 12
_RELATIVE_DECREASE = 1e-13


def rig_dofs(rig: str) -> tuple[int, ...]:
    """The Theta indices a traditional rig drives; ``FitError`` on an unknown name."""
    try:
        return RIG_DOFS[rig]
    except KeyError:
        raise FitError(f"unknown rig {rig!r}; choose one of {', '.join(TRADITIONAL_RIGS)}") from None


def min_frames(rig: str) -> int:
    """Fewest frames a fit of ``rig`` accepts: its per-frame DOF plus the 3 of the origin."""
    return len(rig_dofs(rig)) + 3


@dataclass
class TraditionalFit:
    """Result of :func:`fit_traditional`.

    Attributes
    ----------
    rig : str
    frame : ndarray, shape (4, 4)
        C(o) with the fitted origin.
    origin_init : ndarray, shape (3,)
    params : ndarray, shape (F, 6)
        Full Theta per frame, zeros where the rig has no DOF.
    poses : ndarray, shape (F, 4, 4)
        The rig's pose per frame.
    cost : float
        Final value of the objective (Ceres' ``1/2 sum r^2`` convention).
    iterations : int
    report : str
    rejected_frames : list of dict
        Corpus frames the fit left out as tracking glitches (``frame``,
        ``distance_mm``, ``reason``); the traditional fits use every frame.
    """

    rig: str
    frame: np.ndarray
    origin_init: np.ndarray
    params: np.ndarray
    poses: np.ndarray
    cost: float
    iterations: int
    report: str = field(repr=False, default="")
    rejected_frames: list = field(repr=False, default_factory=list)

    @property
    def origin(self) -> np.ndarray:
        """Fitted origin o, shape (3,)."""
        return self.frame[:3, 3].copy()


def rig_residuals(
    target: np.ndarray, params: np.ndarray, origin: np.ndarray, rotation_scale: float, want_jacobian: bool
):
    """Residuals of Eq. 6 in the jaw frame, and their Jacobians.

    Everything is expressed in the initial jaw frame C(o_init) (axes = I), so
    the translation residual is the error at the condyle midpoint and the
    rotation residual, scaled by ``rotation_scale`` (mm), the error of points
    that far away. The skull-space Frobenius norm would instead measure the
    error at the skull origin, wherever the capture put it, and let a wrong
    pivot hide behind a slightly wrong angle.

    Parameters
    ----------
    target : ndarray, shape (B, 4, 4)
        ``C^-1 J_f C`` of the captured poses.
    params : ndarray, shape (B, 6)
    origin : ndarray, shape (3,)
        The rig's origin in the initial jaw frame.
    rotation_scale : float
    want_jacobian : bool

    Returns
    -------
    residuals : ndarray, shape (B, 12)
        ``rotation_scale * (R_target - R)`` row-major, then ``t_target - t``.
    d_params : ndarray, shape (B, 12, 6) or None
    d_origin : ndarray, shape (B, 12, 3) or None
    """
    n = len(params)
    rot, drot = matrix_and_derivatives_from_euler_xyz(params[:, :3])
    t = params[:, 3:]
    # J = T(o) [A | A t] T(-o): rotation A, translation (I - A) o + A t.
    trans = origin - rot @ origin + (rot @ t[:, :, None])[:, :, 0]
    res = np.concatenate(
        [rotation_scale * (target[:, :3, :3] - rot).reshape(n, 9), target[:, :3, 3] - trans], axis=1
    )
    if not want_jacobian:
        return res, None, None
    d_params = np.zeros((n, 12, 6))
    for i, da in enumerate(drot):
        d_params[:, :9, i] = -rotation_scale * da.reshape(n, 9)
        d_params[:, 9:, i] = (da @ (origin - t)[:, :, None])[:, :, 0]
    d_params[:, 9:, 3:] = -rot
    d_origin = np.zeros((n, 12, 3))
    d_origin[:, 9:, :] = rot - np.eye(3)
    return res, d_params, d_origin


def _solve_frames(
    target: np.ndarray, params: np.ndarray, dofs: np.ndarray, origin: np.ndarray, rotation_scale: float
) -> np.ndarray:
    """Best Theta per frame for a fixed origin: batched Gauss-Newton with backtracking.

    Parameters
    ----------
    target : ndarray, shape (F, 4, 4)
    params : ndarray, shape (F, 6)
        Start values; entries outside ``dofs`` stay as they are (zero).
    dofs : ndarray of int, shape (k,)
    origin : ndarray, shape (3,)
    rotation_scale : float

    Returns
    -------
    params : ndarray, shape (F, 6)
    """

    def evaluate(idx, theta):
        res, jac, _ = rig_residuals(target[idx], theta, origin, rotation_scale, True)
        return res, jac[:, :, dofs], np.einsum("fi,fi->f", res, res)

    theta = params.copy()
    everyone = np.arange(len(theta))
    res, jac, cost = evaluate(everyone, theta)
    active = everyone
    damping = 1e-12 * np.eye(len(dofs))
    for _ in range(_MAX_FRAME_ITERATIONS):
        jt = np.swapaxes(jac[active], 1, 2)
        step = -np.linalg.solve(jt @ jac[active] + damping, jt @ res[active][:, :, None])[:, :, 0]
        # Gauss-Newton predicts a decrease of |J step|^2; below rounding of
        # the cost a frame is at its optimum.
        predicted = np.sum((jac[active] @ step[:, :, None]) ** 2, axis=(1, 2))
        moving = predicted > _RELATIVE_DECREASE * cost[active] + 1e-28
        idx, trial_step = active[moving], step[moving]
        improved = []
        for _ in range(_MAX_BACKTRACKS):
            if len(idx) == 0:
                break
            trial = theta[idx].copy()
            trial[:, dofs] += trial_step
            t_res, t_jac, t_cost = evaluate(idx, trial)
            better = t_cost < cost[idx]
            keep = idx[better]
            theta[keep], res[keep], jac[keep], cost[keep] = trial[better], t_res[better], t_jac[better], t_cost[better]
            improved.append(keep)
            # Frames whose step overshot retry with half of it; those that
            # cannot improve at all are at their optimum to rounding.
            idx, trial_step = idx[~better], 0.5 * trial_step[~better]
        active = np.concatenate(improved) if improved else idx[:0]
        if len(active) == 0:
            break
    return theta


class _ProjectedCost(pyceres.CostFunction):
    """Eq. 6 for a chunk of frames as a function of the origin alone.

    The chunk's per-frame parameters are re-solved at every evaluation (warm
    started), so the residuals are those of the optimal Theta(o).
    """

    def __init__(self, target: np.ndarray, init: np.ndarray, dofs: tuple[int, ...], rotation_scale: float):
        pyceres.CostFunction.__init__(self)
        self.target = target
        self.params = init
        self._dofs = np.asarray(dofs)
        self._scale = rotation_scale
        self.set_num_residuals(12 * len(target))
        self.set_parameter_block_sizes([3])

    def solve_at(self, origin: np.ndarray) -> np.ndarray:
        self.params = _solve_frames(self.target, self.params, self._dofs, origin, self._scale)
        return self.params

    def Evaluate(self, parameters, residuals, jacobians):
        origin = parameters[0]
        theta = self.solve_at(origin)
        want = jacobians is not None and jacobians[0] is not None
        res, d_params, d_origin = rig_residuals(self.target, theta, origin, self._scale, want)
        residuals[:] = res.ravel()
        if want:
            j = d_params[:, :, self._dofs]
            jt = np.swapaxes(j, 1, 2)
            # Project out what the frames' own parameters can absorb.
            absorbed = j @ np.linalg.solve(jt @ j + 1e-12 * np.eye(len(self._dofs)), jt @ d_origin)
            jacobians[0][:] = (d_origin - absorbed).ravel()
        return True


def _check_corpus(poses: ArrayLike, rig: str) -> np.ndarray:
    try:
        arr = check_transforms(poses, "poses")
    except ValueError as exc:
        raise FitError(str(exc)) from None
    if arr.ndim != 3:
        raise FitError(f"poses must have shape (F, 4, 4), got {arr.shape}")
    if len(arr) < min_frames(rig):
        raise FitError(
            f"the {rig} rig has {min_frames(rig)} unknowns to pin (per-frame DOF + origin) "
            f"but the corpus has only {len(arr)} frames; capture more frames"
        )
    return arr


def _initial_params(local: np.ndarray, dofs: tuple[int, ...]) -> np.ndarray:
    # The exact 6-DOF decomposition is the least-squares optimum for the 6-DOF
    # rig and a close start for the masked ones.
    full = rig_params_from_matrix(local, np.eye(4))
    out = np.zeros_like(full)
    out[:, list(dofs)] = full[:, list(dofs)]
    return out


@deterministic_blas
def fit_traditional(
    poses: ArrayLike,
    frame: ArrayLike,
    rig: str = "3dof",
    *,
    fit_origin: bool = True,
    origin_weight: float = ORIGIN_PRIOR_WEIGHT,
    rotation_scale: float = ROTATION_SCALE_MM,
    max_iterations: int = 100,
    progress: Progress | None = None,
) -> TraditionalFit:
    """Fit a traditional rig to a corpus (paper Eq. 8).

    Parameters
    ----------
    poses : array-like, shape (F, 4, 4)
        Captured jaw poses relative to the skull.
    frame : array-like, shape (4, 4)
        Initial jaw frame C(o_init) from the landmarks (§3.1).
    rig : {"1dof", "3dof", "5dof", "6dof"}
    fit_origin : bool
        False keeps the frame's origin (to evaluate a fitted rig on new poses).
    origin_weight : float
        lambda of Eq. 8.
    rotation_scale : float
        Length (mm) that weighs rotation against translation in the residual;
        about the jaw's size, see :func:`rig_residuals`.
    max_iterations : int
    progress : Progress, optional
        Receives the fit's steps (``usdjaw.progress``); None reports nothing.

    Returns
    -------
    TraditionalFit

    Raises
    ------
    FitError
        On a malformed corpus, too few frames, or a failed solve.
    KeyboardInterrupt
        After a Ctrl-C, once the solver has stopped cleanly.
    """
    dofs = rig_dofs(rig)
    target = _check_corpus(poses, rig)
    c_init = check_transforms(frame, "frame")
    local = invert_rigid(c_init) @ target @ c_init
    origin = np.zeros(3)
    init = _initial_params(local, dofs)

    chunks = [
        _ProjectedCost(local[s : s + _CHUNK_FRAMES], init[s : s + _CHUNK_FRAMES], dofs, rotation_scale)
        for s in range(0, len(local), _CHUNK_FRAMES)
    ]
    report, iterations = "origin fixed", 0
    if fit_origin:
        report, iterations = _solve_origin(chunks, origin, origin_weight, max_iterations, progress, rig)
    params = np.concatenate([chunk.solve_at(origin) for chunk in chunks])
    fitted = frame_with_origin(c_init, transform_points(c_init, origin))
    res, _, _ = rig_residuals(local, params, origin, rotation_scale, False)
    prior = origin_weight * (np.sqrt(1.0 + origin @ origin) - 1.0) if fit_origin else 0.0
    return TraditionalFit(
        rig=rig,
        frame=fitted,
        origin_init=c_init[:3, 3].copy(),
        params=params,
        poses=matrix_from_rig_params(params, fitted),
        cost=float(0.5 * np.sum(res * res) + prior),
        iterations=iterations,
        report=report,
    )


def _solve_origin(
    chunks: list[_ProjectedCost],
    origin: np.ndarray,
    origin_weight: float,
    max_iterations: int,
    progress: Progress | None,
    rig: str,
) -> tuple[str, int]:
    """Minimise over the origin (in place) with pyceres; the frames are eliminated."""
    problem = pyceres.Problem()
    for chunk in chunks:
        problem.add_residual_block(chunk, None, [origin])
    prior = OriginPrior(np.zeros(3), origin_weight)
    problem.add_residual_block(prior, pyceres.SoftLOneLoss(float(np.sqrt(origin_weight))), [origin])

    options = pyceres.SolverOptions()
    options.linear_solver_type = pyceres.LinearSolverType.DENSE_QR
    options.max_num_iterations = max_iterations
    # The eliminated frames are solved to ~1e-13 relative cost, so tighter
    # outer tolerances only chase that rounding.
    options.function_tolerance = 1e-12
    options.gradient_tolerance = 1e-14
    options.parameter_tolerance = 1e-10
    options.num_threads = 1
    options.logging_type = pyceres.LoggingType.SILENT
    summary = run_solver(problem, options, f"fit of the {rig} rig", progress)
    return summary.BriefReport(), int(summary.num_successful_steps + summary.num_unsuccessful_steps)


@deterministic_blas
def fit_rig_params(poses: ArrayLike, frame: ArrayLike, rig: str, **kwargs) -> TraditionalFit:
    """Best per-frame parameters of a rig whose frame (origin included) is fixed.

    This is how a fitted rig is evaluated on a held-out take.
    """
    return fit_traditional(poses, frame, rig, fit_origin=False, **kwargs)
