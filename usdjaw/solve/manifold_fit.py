"""Fitting the RBF manifold (paper §5.1, Eq. 9): linear weights for given centres
and widths, and the joint refinement of the widths with pyceres.

See :mod:`usdjaw.solve.manifold` for the formulation.
"""

from __future__ import annotations

import numpy as np
import pyceres
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from usdjaw.errors import FitError
from usdjaw.progress import Progress
from usdjaw.solve.blas import deterministic_blas
from usdjaw.solve.ceres import run_solver
from usdjaw.solve.manifold_rbf import (
    RBFManifold,
    check_centers,
    check_frame,
    exponent_basis,
    exponents,
    serial_matmul,
)
from usdjaw.solve.traditional import rig_residuals
from usdjaw.solve.transforms import check_points, matrix_from_rig_params

__all__ = [
    "DEFAULT_WIDTH_FACTOR",
    "RIDGE",
    "WIDTH_RANGE",
    "MIN_POINTS_PER_CENTER",
    "fit_manifold",
    "regression_cost",
    "Corpus",
    "check_corpus",
    "check_enough_points",
    "default_rotation_scale",
]

#: Initial width = this times the median distance of a centre to its nearest neighbour.
DEFAULT_WIDTH_FACTOR = 1.5

#: Ridge weight relative to the mean diagonal of ``W^T W`` (module docstring).
RIDGE = 1e-6

#: The refinement keeps each width within these factors of its start value.
WIDTH_RANGE = (0.5, 2.0)

#: Fewest corpus frames per centre: below it Gaussians go without data and
#: their weights are set by the ridge alone.
MIN_POINTS_PER_CENTER = 4

# Frames per chunk of the normal-equation assembly: bounds the (chunk, N, 6)
# temporaries near 10 MB.
_FIT_CHUNK = 2048

_MAX_ITERATIONS = 12
_FUNCTION_TOLERANCE = 2e-3
# Relative diagonal jitter that keeps the Cholesky of H defined when wide
# Gaussians make columns nearly dependent; it only damps the step slightly.
_JITTER = 1e-12


# --------------------------------------------------------------------------- fitting


class Corpus:
    """What Eq. 9 compares against: chin points and rig poses in the jaw frame.

    Parameters
    ----------
    points : ndarray, shape (F, 3)
    params : ndarray, shape (F, 6)
    rotation_scale : float
    """

    def __init__(self, points: np.ndarray, params: np.ndarray, rotation_scale: float) -> None:
        self.points = points
        self.params = params
        # The rig frame C is the fitted one, so C^-1 J_f C is Eq. 1 at C = I
        # and the rig's origin sits at zero.
        self.targets = matrix_from_rig_params(params, np.eye(4))
        self.scale = rotation_scale

    def residuals(self, theta: np.ndarray, want_jacobian: bool):
        """Eq. 6 residuals of Phi's parameters, (F, 12), and d/dTheta, (F, 12, 6) or None."""
        res, d_params, _ = rig_residuals(self.targets, theta, np.zeros(3), self.scale, want_jacobian)
        return res, d_params


def _kernels(points: np.ndarray, centers: np.ndarray, sigmas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalized kernel matrix W and the scaled squared distances r^2 / sigma^2.

    Parameters
    ----------
    points : ndarray, shape (F, 3)
    centers : ndarray, shape (N, 3)
    sigmas : ndarray, shape (N,)

    Returns
    -------
    w : ndarray, shape (F, N)
        ``g_i(p_f) / sum_j g_j(p_f)``; rows sum to 1.
    q : ndarray, shape (F, N)
        ``|p_f - mu_i|^2 / sigma_i^2``, so ``d g_i / d log sigma_i = g_i q``.
    """
    offset, basis = exponent_basis(centers, sigmas)
    e = exponents(points, offset, basis)
    q = np.maximum(-2.0 * e, 0.0)
    e -= e.max(axis=1, keepdims=True)
    w = np.exp(e)
    w /= w.sum(axis=1, keepdims=True)
    return w, q


class _LinearSolve:
    """Stage 1 at given widths: the ridge solve for psi.

    ``psi = m + A^-1 W^T (Theta - m)``, ``A = W^T W + lambda I``, m the corpus
    mean of Theta. numpy's LAPACK, not scipy's: scipy links a second OpenBLAS
    whose threads fight numpy's spinning ones and made these small solves
    10-50 times slower inside the fit.

    Parameters
    ----------
    w : ndarray, shape (F, N)
    params : ndarray, shape (F, 6)
    ridge : float
        lambda.

    Attributes
    ----------
    psi : ndarray, shape (N, 6)
    """

    def __init__(self, w: np.ndarray, params: np.ndarray, ridge: float) -> None:
        mean = params.mean(axis=0)
        self._gram = w.T @ w
        self._gram[np.diag_indices_from(self._gram)] += ridge
        self.psi = mean + self.solve(w.T @ (params - mean))

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """``A^-1 rhs`` for rhs (N, K)."""
        try:
            return np.linalg.solve(self._gram, rhs)
        except np.linalg.LinAlgError:
            raise FitError("the linear RBF solve is singular; use fewer centres or narrower widths") from None


def _ridge_weight(w: np.ndarray) -> float:
    """lambda = RIDGE * mean diagonal of W^T W."""
    return RIDGE * float(np.einsum("fi,fi->", w, w)) / w.shape[1]


class _WidthCost(pyceres.CostFunction):
    """Eq. 9 plus the ridge as a function of the log-widths alone (variable projection).

    For any widths the weights are the ridge solve of :class:`_LinearSolve`,
    so one parameter block holds the N log-widths and the Jacobian is the
    total derivative through ``psi(sigma)``. The N + 1 residuals are the
    square-root information form of the 12 F true ones (module docstring).

    Parameters
    ----------
    corpus : Corpus
    centers : ndarray, shape (N, 3)
    ridge : float
        lambda, held fixed so the objective is one smooth function.
    ridge_metric : ndarray, shape (6, 6)
        Upper Cholesky factor L of the corpus-mean pose metric, ``|L d|^2 = d^T M d``.
    """

    def __init__(self, corpus: Corpus, centers: np.ndarray, ridge: float, ridge_metric: np.ndarray) -> None:
        pyceres.CostFunction.__init__(self)
        self._corpus = corpus
        self._centers = centers
        self._ridge = ridge
        self._mean = corpus.params.mean(axis=0)
        self._ridge_factor = np.sqrt(ridge) * ridge_metric
        self._n = len(centers)
        self.set_num_residuals(self._n + 1)
        self.set_parameter_block_sizes([self._n])

    def weights(self, log_sigmas: np.ndarray) -> np.ndarray:
        """psi at the given log-widths, (N, 6)."""
        w, _ = _kernels(self._corpus.points, self._centers, np.exp(log_sigmas))
        return _LinearSolve(w, self._corpus.params, self._ridge).psi

    def Evaluate(self, parameters, residuals, jacobians):  # noqa: N802 (pyceres API)
        want = jacobians is not None and jacobians[0] is not None
        total, normal, gradient = self._terms(parameters[0], want)
        residuals[:] = 0.0
        if not want:
            # A trial step only needs the cost; any vector of the right norm does.
            residuals[-1] = np.sqrt(total)
            return True
        normal[np.diag_indices_from(normal)] += _JITTER * np.max(np.diag(normal)) + np.finfo(float).tiny
        try:
            lower = np.linalg.cholesky(normal)
        except np.linalg.LinAlgError:
            return False
        projected = np.linalg.solve(lower, gradient)  # R^-T g with R = lower^T
        residuals[:-1] = projected
        residuals[-1] = np.sqrt(max(total - projected @ projected, 0.0))
        jacobians[0][:] = np.concatenate([lower.T, np.zeros((1, self._n))]).ravel()
        return True

    def _terms(self, log_sigmas: np.ndarray, want: bool):
        """Cost ``|r|^2 + |ridge|^2``; with ``want`` also ``H = J^T J`` (N, N) and ``g = J^T r`` (N,)."""
        corpus = self._corpus
        w, q = _kernels(corpus.points, self._centers, np.exp(log_sigmas))
        linear = _LinearSolve(w, corpus.params, self._ridge)
        psi = linear.psi
        theta = serial_matmul(w, psi)
        ridge_res = (psi - self._mean) @ self._ridge_factor.T
        res, d_theta = corpus.residuals(theta, want)
        total = float(np.einsum("fi,fi->", res, res) + np.einsum("ij,ij->", ridge_res, ridge_res))
        if not want:
            return total, None, None
        v = w * q
        d_psi = _weight_derivative(linear, w, v, corpus.params - theta, psi, theta)
        normal, gradient = _frame_normal_equations(w, v, psi, theta, d_psi, res, d_theta)
        n = self._n
        d_ridge = (self._ridge_factor @ d_psi.reshape(n, 6, n)).reshape(6 * n, n)  # [(i, b), k]
        normal += d_ridge.T @ d_ridge
        gradient += ridge_res.ravel() @ d_ridge
        return total, normal, gradient


# Derivatives below are laid out [frame or centre, component a, width k], so
# every product is a plain matrix product without copies.


def _weight_derivative(linear: _LinearSolve, w, v, error, psi, theta) -> np.ndarray:
    """d psi / d log sigma of the ridge solve.

    With Z = psi - m, ``A Z = W^T (Theta - m)`` and ``dW/ds_k = v_k e_k^T -
    diag(v_k) W`` (v = w q), differentiating gives
    ``A dZ_k = e_k v_k^T E - W^T (v_k * (E + psi_k - Phi))``, E = Theta - Phi.
    The right-hand side sums over frames in chunks.

    Parameters
    ----------
    linear : _LinearSolve
    w, v : ndarray, shape (F, N)
    error : ndarray, shape (F, 6)
        E.
    psi : ndarray, shape (N, 6)
    theta : ndarray, shape (F, 6)
        Phi at the corpus points.

    Returns
    -------
    d_psi : ndarray, shape (N, 6 N)
        ``[i, (a, k)] = d psi_ia / d log sigma_k``.
    """
    n = w.shape[1]
    rhs = np.zeros((n, 6 * n))
    for c in _frame_chunks(len(w)):
        scaled = v[c, None, :] * (error[c, :, None] + psi.T[None] - theta[c, :, None])
        rhs -= w[c].T @ scaled.reshape(len(scaled), -1)
    rhs = rhs.reshape(n, 6, n)
    diag = np.arange(n)
    rhs[diag, :, diag] += v.T @ error
    return linear.solve(rhs.reshape(n, 6 * n))


def _frame_normal_equations(w, v, psi, theta, d_psi, res, d_theta) -> tuple[np.ndarray, np.ndarray]:
    """``H = J^T J`` and ``g = J^T r`` of the frames' Eq. 9 residuals w.r.t. log sigma.

    ``dPhi_f/ds_k = v_fk (psi_k - Phi_f) + W_f dZ_k`` and ``dr_f = Jt_f dPhi_f``,
    so ``H = sum_f dPhi_f^T M_f dPhi_f`` with ``M_f = Jt_f^T Jt_f``.

    Parameters
    ----------
    w, v : ndarray, shape (F, N)
    psi : ndarray, shape (N, 6)
    theta : ndarray, shape (F, 6)
    d_psi : ndarray, shape (N, 6 N)
    res : ndarray, shape (F, 12)
    d_theta : ndarray, shape (F, 12, 6)
        Jt, the residuals' Jacobian w.r.t. Theta.

    Returns
    -------
    normal : ndarray, shape (N, N)
    gradient : ndarray, shape (N,)
    """
    n = w.shape[1]
    d_theta_t = d_theta.transpose(0, 2, 1)
    normal = np.zeros((n, n))
    gradient = np.zeros(n)
    for c in _frame_chunks(len(w)):
        b = len(w[c])
        d_phi = v[c, None, :] * (psi.T[None] - theta[c, :, None]) + (w[c] @ d_psi).reshape(b, 6, n)
        metric = d_theta_t[c] @ d_theta[c]
        pull = (d_theta_t[c] @ res[c, :, None])[:, :, 0]  # Jt^T r
        normal += d_phi.reshape(6 * b, n).T @ (metric @ d_phi).reshape(6 * b, n)
        gradient += pull.ravel() @ d_phi.reshape(6 * b, n)
    return normal, gradient


def _frame_chunks(frames: int) -> list[slice]:
    return [slice(s, s + _FIT_CHUNK) for s in range(0, frames, _FIT_CHUNK)]


def check_corpus(points: ArrayLike, params: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Validated float64 chin points (F, 3) and parameters (F, 6), or ``FitError``."""
    try:
        p = check_points(points, "points")
    except ValueError as exc:
        raise FitError(str(exc)) from None
    if p.ndim != 2:
        raise FitError(f"points must have shape (F, 3), got {p.shape}")
    theta = np.asarray(params, dtype=np.float64)
    if theta.shape != (len(p), 6):
        raise FitError(f"params must have shape ({len(p)}, 6) to match the points, got {theta.shape}")
    if not np.all(np.isfinite(theta)):
        raise FitError("params contains NaN or infinite entries")
    return p, theta


def check_enough_points(frames: int, centers: int) -> None:
    needed = MIN_POINTS_PER_CENTER * centers
    if frames < needed:
        raise FitError(
            f"{frames} chin points cannot fit {centers} centres: need at least {needed} "
            f"({MIN_POINTS_PER_CENTER} per centre); use fewer centres or a longer corpus"
        )


def _center_spacing(centers: np.ndarray) -> np.ndarray:
    """Distance of each centre to its nearest neighbour, (N,); ``FitError`` on duplicates."""
    if len(centers) < 2:
        raise FitError("need at least 2 centres to derive a default width; pass sigma")
    dist, _ = cKDTree(centers).query(centers, k=2)
    if np.any(dist[:, 1] <= 0):
        raise FitError("centers contains duplicate points; every centre must be distinct")
    return dist[:, 1]


def _initial_sigmas(sigma: ArrayLike | None, centers: np.ndarray) -> np.ndarray:
    """Start widths (N,): given (one or one per centre) or from the centre spacing."""
    n = len(centers)
    if sigma is None:
        return np.full(n, DEFAULT_WIDTH_FACTOR * float(np.median(_center_spacing(centers))))
    s = np.asarray(sigma, dtype=np.float64)
    if s.ndim == 0:
        s = np.full(n, float(s))
    if s.shape != (n,) or not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise FitError(f"sigma must be one positive width or {n} of them, got {np.shape(sigma)}")
    return s


def default_rotation_scale(points: np.ndarray, frame: np.ndarray) -> float:
    """Median distance of the chin points from the rig origin: the jaw's reach."""
    return float(np.median(np.linalg.norm(points - frame[:3, 3], axis=1)))


def regression_cost(
    manifold: RBFManifold, points: ArrayLike, params: ArrayLike, frame: ArrayLike, rotation_scale: float | None = None
) -> float:
    """Eq. 9, ``sum_f |J(Phi(p_f), C) - J_f|^2`` in the rig-fit metric (no ridge).

    Parameters
    ----------
    manifold : RBFManifold
    points : array-like, shape (F, 3)
    params : array-like, shape (F, 6)
        Theta_f, whose poses J(Theta_f, C) are the J_f.
    frame : array-like, shape (4, 4)
    rotation_scale : float, optional
        As in :func:`fit_manifold`.

    Returns
    -------
    cost : float
        mm^2.
    """
    p, theta = check_corpus(points, params)
    c = check_frame(frame)
    scale = default_rotation_scale(p, c) if rotation_scale is None else float(rotation_scale)
    res, _ = Corpus(p, theta, scale).residuals(manifold.params(p), False)
    return float(np.einsum("fi,fi->", res, res))


@deterministic_blas
def fit_manifold(
    points: ArrayLike,
    params: ArrayLike,
    frame: ArrayLike,
    centers: ArrayLike,
    *,
    sigma: ArrayLike | None = None,
    refine: bool = True,
    rotation_scale: float | None = None,
    progress: Progress | None = None,
) -> RBFManifold:
    """Regress the manifold map Phi (paper §5.1) from a fitted corpus.

    Parameters
    ----------
    points : array-like, shape (F, 3)
        Chin points p_f = J_f p, mm, skull space.
    params : array-like, shape (F, 6)
        Theta_f of the 6-DOF fit (:func:`usdjaw.solve.traditional.fit_traditional`).
    frame : array-like, shape (4, 4)
        The fitted rig frame C.
    centers : array-like, shape (N, 3)
        RBF centres, e.g. from :func:`uniform_centers`.
    sigma : float or array-like of shape (N,), optional
        Initial widths (mm); default :data:`DEFAULT_WIDTH_FACTOR` times the
        median nearest-centre spacing.
    refine : bool
        After the linear solve, refine the widths with pyceres on Eq. 9, the
        weights following them (variable projection, module docstring).
    rotation_scale : float, optional
        Length (mm) weighing rotation residuals against translation, as in the
        rig fit; default the median distance of the points from C's origin.
    progress : Progress, optional
        Receives the fit's steps (``usdjaw.progress``); None reports nothing.

    Returns
    -------
    RBFManifold

    Raises
    ------
    FitError
        On malformed input (shapes, NaN, duplicate centres, non-rigid frame),
        too few points for the centres, or a failed solve.
    """
    p, theta = check_corpus(points, params)
    mu = check_centers(centers)
    check_enough_points(len(p), len(mu))
    c = check_frame(frame)
    sigmas = _initial_sigmas(sigma, mu)
    scale = default_rotation_scale(p, c) if rotation_scale is None else float(rotation_scale)
    if not np.isfinite(scale) or scale <= 0:
        raise FitError(f"rotation_scale must be a positive length in mm, got {rotation_scale!r}")
    w, _ = _kernels(p, mu, sigmas)
    ridge = _ridge_weight(w)
    psi = _LinearSolve(w, theta, ridge).psi
    if refine:
        psi, sigmas = _refine(Corpus(p, theta, scale), mu, sigmas, ridge, progress)
    return RBFManifold(mu, sigmas, psi)


def _mean_metric(corpus: Corpus) -> np.ndarray:
    """Upper Cholesky factor of the corpus-mean ``Jt^T Jt``, the pose metric on Theta."""
    _, d_theta = corpus.residuals(corpus.params, True)
    metric = np.einsum("fka,fkb->ab", d_theta, d_theta) / len(d_theta)
    return np.linalg.cholesky(metric).T


def _refine(corpus: Corpus, centers: np.ndarray, sigmas: np.ndarray, ridge: float, progress: Progress | None):
    """Stage 2: pyceres on Eq. 9 + ridge over the log-widths.

    Returns
    -------
    psi : ndarray, shape (N, 6)
    sigmas : ndarray, shape (N,)
    """
    cost = _WidthCost(corpus, centers, ridge, _mean_metric(corpus))
    log_sigmas = np.log(sigmas)
    problem = pyceres.Problem()
    problem.add_residual_block(cost, None, [log_sigmas])
    low, high = np.log(WIDTH_RANGE)
    for i, s in enumerate(np.log(sigmas)):
        problem.set_parameter_lower_bound(log_sigmas, i, s + low)
        problem.set_parameter_upper_bound(log_sigmas, i, s + high)

    options = pyceres.SolverOptions()
    options.linear_solver_type = pyceres.LinearSolverType.DENSE_QR
    options.max_num_iterations = _MAX_ITERATIONS
    options.function_tolerance = _FUNCTION_TOLERANCE
    # With bounds Ceres would follow each step with a projected line search
    # that costs another Jacobian; the trust region alone takes the same steps.
    options.max_num_line_search_step_size_iterations = 0
    options.num_threads = 1
    options.logging_type = pyceres.LoggingType.SILENT
    run_solver(problem, options, "the manifold refinement", progress)
    return cost.weights(log_sigmas), np.exp(log_sigmas)
