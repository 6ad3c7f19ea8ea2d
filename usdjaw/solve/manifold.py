"""The manifold map Phi: chin point p -> rig parameters Theta (paper §3.3, §5.1).

Phi is a normalized Gaussian RBF (Eq. 3)::

    Phi(p) = sum_i psi_i g_i(p) / sum_i g_i(p),   g_i(p) = exp(-|p - mu_i|^2 / (2 sigma_i^2))

with centres mu_i spread uniformly over the envelope, widths sigma_i and
weights psi_i in R^6; the pose is Eq. 1, ``J = J(Phi(p), C)`` (Eq. 2).

Fitting (§5.1)
--------------
1. Linear least squares for psi at the initial widths,
   ``min sum_f |Phi(p_f) - Theta_f|^2 + lambda sum_i |psi_i - m|^2``, m the
   corpus mean of Theta. The ridge, lambda = :data:`RIDGE` times the mean
   diagonal of ``W^T W`` (W the normalized kernel matrix), tames the
   ill-conditioning of overlapping Gaussians (it halves the largest |psi| at
   a cost of < 1e-3 mm of held-out error); it pulls towards m rather than
   zero because a normalized RBF reproduces constants. The six columns share
   W, so the solve does not depend on how radians weigh against millimetres.
2. pyceres refines the widths on Eq. 9, ``sum_f |J(Phi(p_f), C) - J_f|^2``
   with the rig fit's residual (:func:`usdjaw.solve.traditional.rig_residuals`:
   jaw frame, rotations weighted by ``rotation_scale``), plus the ridge in
   the corpus-mean pose metric. psi is eliminated (variable projection,
   Golub & Pereyra): for any widths it is the ridge solve of step 1, so the
   weights follow the widths and Ceres sees only the N log-widths, with the
   exact total derivative through psi(sigma). At fixed widths that solve is
   already the Eq. 9 optimum to 1e-4 of the cost, while a joint
   Levenberg-Marquardt over [psi_i, log sigma_i] blocks crawls along the
   psi-sigma valley (on human_a its 30 iterations gained less than 3 of
   these).
   Log-widths keep sigma > 0; Ceres bounds keep it within :data:`WIDTH_RANGE`
   of its start.

How Ceres sees the problem
--------------------------
No Jacobian row per residual (12 F x N), and no Python call per frame: the
one residual block hands Ceres the square-root information form of all
frames. From ``H = J^T J`` and ``g = J^T r`` (about 36 F N^2 flops in frame
chunks, all matrix products) it reports the Jacobian ``[R; 0]``, ``R^T R = H``
(Cholesky), and the residual ``[R^-T g; sqrt(|r|^2 - |R^-T g|^2)]``. That has
exactly the cost, gradient and Gauss-Newton matrix of the 12 F true
residuals, so Levenberg-Marquardt takes the same steps. A cost-only
evaluation (trial step) skips H and returns a vector of the right norm.

Why the kernels are not truncated
---------------------------------
A normalized RBF is only smooth when neighbouring Gaussians overlap: widths
at or below the centre spacing h give a staircase (0.1-0.3 mm held-out
error on the synthetic subjects), so the default start is
:data:`DEFAULT_WIDTH_FACTOR` h. Then a 4-sigma ball holds most of the
envelope: at 128 centres 70 % of all (frame, centre) pairs lie within
4 sigma (86 % at 64). Truncating would save at most a third of the pairs,
trade dense matrix products for index gathers that cost several times more
per pair, and put small jumps into the map. The kernels are therefore Eq. 3
exactly; a point so far outside the envelope that every Gaussian underflows
is evaluated with the exponents shifted by their maximum (the ratio is
unchanged), so it gets the nearest centre's weights instead of NaN.

Evaluation
----------
All (point, centre) exponents come from one small matrix product,
``[q, |q|^2, 1] @ B`` (q the point relative to the centres' centroid, so the
expanded square keeps float64 precision), then one exp and one product with
``[psi | 1]`` give numerator and denominator together. Large batches run in
chunks on two threads; the thin matrix products are issued as stacks of
blocks small enough that OpenBLAS keeps each on one thread
(:func:`_serial_matmul`), since its own threads, fighting the chunk threads
or a loaded machine, made a batch up to 10x slower. Eq. 1 is assembled from
13 products of the angles' sines and cosines and one constant 13x9 matrix
(:class:`_RigFrame`), the few numpy calls a single query can afford.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pyceres
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from usdjaw.errors import FitError, InputError
from usdjaw.progress import Progress
from usdjaw.solve.ceres import run_solver
from usdjaw.solve.traditional import rig_residuals
from usdjaw.solve.transforms import (
    RIGID_TOLERANCE,
    check_points,
    check_transforms,
    matrix_from_rig_params,
    rigidity_error,
)

__all__ = [
    "DEFAULT_WIDTH_FACTOR",
    "RIDGE",
    "WIDTH_RANGE",
    "MIN_POINTS_PER_CENTER",
    "CENTER_COUNTS",
    "CHOICE_TOLERANCE_MM",
    "RBFManifold",
    "fit_manifold",
    "regression_cost",
    "uniform_centers",
    "choose_center_count",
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

#: Default candidates of :func:`choose_center_count`.
CENTER_COUNTS = (32, 48, 64, 96, 128, 192)

#: :func:`choose_center_count` takes the fewest centres whose held-out error
#: exceeds the best candidate's by at most this, in quadrature (mm).
CHOICE_TOLERANCE_MM = 0.03

# Points per evaluation chunk and threads over chunks: the benchmark target
# is two cores; a chunk keeps the (chunk, N) kernel block to a few MB.
_EVAL_CHUNK = 2048
_EVAL_THREADS = 2
# OpenBLAS runs a matrix product single-threaded up to this many multiply-adds
# (its SMP_THRESHOLD_MIN 65536 times GEMM_MULTITHREAD_THRESHOLD 4).
_BLAS_SERIAL_MADDS = 4 * 65536
# Up to this many points the exponents' features are built in Python floats:
# a single query's latency is its count of numpy calls.
_FEW_POINTS = 4
# A denominator below this has underflowed (every centre > ~30 sigma away).
_UNDERFLOW = 1e-250

# Frames per chunk of the normal-equation assembly: bounds the (chunk, N, 6)
# temporaries near 10 MB.
_FIT_CHUNK = 2048

# Farthest-point sampling runs on at most this many sample points (O(n * pool)).
_FPS_POOL = 20000

_MAX_ITERATIONS = 12
_FUNCTION_TOLERANCE = 2e-3
# Relative diagonal jitter that keeps the Cholesky of H defined when wide
# Gaussians make columns nearly dependent; it only damps the step slightly.
_JITTER = 1e-12


class RBFManifold:
    """The map Phi of paper Eq. 3 and the pose J(Phi(p), C) of Eq. 2.

    Parameters
    ----------
    centers : array-like, shape (N, 3)
        mu_i, mm, skull space.
    sigmas : array-like, shape (N,)
        Widths, mm, > 0.
    weights : array-like, shape (N, 6)
        psi_i, ``[phi_x, phi_y, phi_z, t_x, t_y, t_z]`` (rad, mm).

    Attributes
    ----------
    centers, sigmas, weights : ndarray
        Read-only copies (the evaluation caches depend on them).
    """

    def __init__(self, centers: ArrayLike, sigmas: ArrayLike, weights: ArrayLike) -> None:
        self.centers = _frozen(_check_centers(centers))
        n = len(self.centers)
        self.sigmas = _frozen(np.asarray(sigmas, dtype=np.float64))
        self.weights = _frozen(np.asarray(weights, dtype=np.float64))
        if self.sigmas.shape != (n,) or not np.all(np.isfinite(self.sigmas)) or np.any(self.sigmas <= 0):
            raise FitError(f"sigmas must be {n} finite widths > 0, got shape {self.sigmas.shape}")
        if self.weights.shape != (n, 6) or not np.all(np.isfinite(self.weights)):
            raise FitError(f"weights must be finite with shape ({n}, 6), got {self.weights.shape}")
        self._offset, self._basis = _exponent_basis(self.centers, self.sigmas)
        self._values = np.concatenate([self.weights, np.ones((n, 1))], axis=1)
        self._rig: _RigFrame | None = None

    def __repr__(self) -> str:
        return f"RBFManifold({len(self.centers)} centres, sigma {self.sigmas.min():.3g}-{self.sigmas.max():.3g} mm)"

    def params(self, points: ArrayLike) -> np.ndarray:
        """Phi(p), paper Eq. 3.

        Parameters
        ----------
        points : array-like, shape (M, 3) or (3,)
            Chin points, mm, skull space.

        Returns
        -------
        params : ndarray, shape (M, 6) or (6,)
        """
        p = _query_points(points)
        out = _map_chunks(self._params_chunk, p.reshape(-1, 3), (6,))
        return out.reshape(p.shape[:-1] + (6,))

    def poses(self, points: ArrayLike, frame: ArrayLike) -> np.ndarray:
        """J(Phi(p), C), paper Eq. 2.

        Parameters
        ----------
        points : array-like, shape (M, 3) or (3,)
        frame : array-like, shape (4, 4)
            The rig frame C.

        Returns
        -------
        poses : ndarray, shape (M, 4, 4) or (4, 4)
        """
        p = _query_points(points)
        rig = self._rig_frame(frame)
        out = _map_chunks(lambda chunk: rig.poses(self._params_chunk(chunk)), p.reshape(-1, 3), (4, 4))
        return out.reshape(p.shape[:-1] + (4, 4))

    def _rig_frame(self, frame: ArrayLike) -> _RigFrame:
        # Checking C costs more than a single query, so the last one is kept.
        c = np.asarray(frame, dtype=np.float64)
        if self._rig is None or c.tobytes() != self._rig.frame.tobytes():
            self._rig = _RigFrame(_check_frame(c).copy())
        return self._rig

    def _params_chunk(self, points: np.ndarray) -> np.ndarray:
        """Eq. 3 for one chunk, (B, 3) -> (B, 6)."""
        g = _exponents(points, self._offset, self._basis)
        np.exp(g, out=g)
        acc = _serial_matmul(g, self._values)
        lost = acc[:, 6] < _UNDERFLOW
        if lost.any():
            # Far outside the envelope every Gaussian underflows; shifting the
            # exponents by their maximum leaves the ratio unchanged.
            e = _exponents(points[lost], self._offset, self._basis)
            e -= e.max(axis=1, keepdims=True)
            acc[lost] = np.exp(e) @ self._values
        return acc[:, :6] / acc[:, 6:]


def _map_chunks(fn, rows: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """``fn`` over chunks of ``rows``, on :data:`_EVAL_THREADS` threads when there are several.

    numpy releases the GIL in exp, trigonometry and matrix products, so the
    threads run in parallel; :func:`_serial_matmul` keeps BLAS from adding
    threads of its own.

    Parameters
    ----------
    fn : callable
        (B, 3) -> (B, *shape).
    rows : ndarray, shape (M, 3)
    shape : tuple of int

    Returns
    -------
    out : ndarray, shape (M, *shape)
    """
    if len(rows) <= _EVAL_CHUNK:
        return fn(rows)
    out = np.empty((len(rows),) + shape)

    def work(start: int) -> None:
        out[start : start + _EVAL_CHUNK] = fn(rows[start : start + _EVAL_CHUNK])

    with ThreadPoolExecutor(_EVAL_THREADS) as pool:
        list(pool.map(work, range(0, len(rows), _EVAL_CHUNK)))
    return out


def _serial_matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` for a tall, thin product, as a stack of row blocks BLAS runs on one thread each.

    OpenBLAS threads a product of more than :data:`_BLAS_SERIAL_MADDS`
    multiply-adds. For these memory-bound products that gains nothing, and
    when the caller runs threads itself, or the machine is loaded, the BLAS
    threads contend: evaluating 1e6 chin points took 7 s instead of 0.6 s on
    a busy two-core box. One stacked ``matmul`` call keeps the Python
    overhead of the blocks away.

    Parameters
    ----------
    a : ndarray, shape (M, K)
    b : ndarray, shape (K, P)

    Returns
    -------
    product : ndarray, shape (M, P)
    """
    block = max(1, _BLAS_SERIAL_MADDS // (a.shape[1] * b.shape[1]))
    if len(a) <= block:
        return a @ b
    whole = len(a) - len(a) % block
    out = np.empty((len(a), b.shape[1]))
    np.matmul(a[:whole].reshape(-1, block, a.shape[1]), b, out=out[:whole].reshape(-1, block, b.shape[1]))
    np.matmul(a[whole:], b, out=out[whole:])
    return out


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=np.float64)
    arr.setflags(write=False)
    return arr


def _check_centers(centers: ArrayLike) -> np.ndarray:
    try:
        c = check_points(centers, "centers")
    except ValueError as exc:
        raise FitError(str(exc)) from None
    if c.ndim != 2 or len(c) == 0:
        raise FitError(f"centers must have shape (N, 3) with N >= 1, got {c.shape}")
    return c


def _query_points(points: ArrayLike) -> np.ndarray:
    try:
        return check_points(points, "points")
    except ValueError as exc:
        raise InputError(str(exc)) from None


def _check_frame(frame: ArrayLike) -> np.ndarray:
    try:
        c = check_transforms(frame, "frame")
    except ValueError as exc:
        raise FitError(str(exc)) from None
    if c.shape != (4, 4) or rigidity_error(c) > RIGID_TOLERANCE:
        raise FitError("frame must be one rigid 4x4 transform (the rig frame C)")
    return c


def _exponent_basis(centers: np.ndarray, sigmas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Offset o and matrix B with ``[q, |q|^2, 1] @ B = -|p - mu|^2 / (2 sigma^2)``, q = p - o.

    Centring on the centroid keeps |q| near the envelope's size, so the
    expanded square loses no precision.

    Returns
    -------
    offset : ndarray, shape (3,)
    basis : ndarray, shape (5, N)
    """
    offset = centers.mean(axis=0)
    mu = centers - offset
    a = 0.5 / sigmas**2
    basis = np.concatenate([2.0 * a * mu.T, -a[None], -(a * np.einsum("ij,ij->i", mu, mu))[None]])
    return offset, basis


def _exponents(points: np.ndarray, offset: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """``-|p - mu_i|^2 / (2 sigma_i^2)`` for every pair, shape (M, N)."""
    q = points - offset
    if 0 < len(q) <= _FEW_POINTS:  # a single query pays per numpy call: the features in Python floats
        return np.array([[x, y, z, x * x + y * y + z * z, 1.0] for x, y, z in q.tolist()]) @ basis
    feats = np.empty((len(q), 5))
    feats[:, :3] = q
    feats[:, 3] = np.einsum("ij,ij->i", q, q)
    feats[:, 4] = 1.0
    return _serial_matmul(feats, basis)


class _RigFrame:
    """Eq. 1 for batches, equal to :func:`matrix_from_rig_params` but several times faster.

    ``J = C A T(t) C^-1`` has rotation ``Rc A Rc^T`` and translation
    ``o + J_rot (Rc t - o)``. The nine entries of ``A = Rx Ry Rz`` are sums of
    13 products of three of ``[1, cos, sin]`` of the angles; gathering those
    products and multiplying by one constant 13x9 matrix (signs, with the
    conjugation by Rc folded in) takes a handful of numpy calls where batched
    3x3 products take dozens, which is what a single query pays for.

    Parameters
    ----------
    frame : ndarray, shape (4, 4)
        The rig frame C.
    """

    # Columns of [1, cos a, cos b, cos c, sin a, sin b, sin c] and the entry
    # of row-major A = Rx(a) Ry(b) Rz(c) each product goes to.
    _ONE, _CA, _CB, _CC, _SA, _SB, _SC = range(7)
    _TERMS = (
        (0, +1, _CB, _CC, _ONE), (1, -1, _CB, _SC, _ONE), (2, +1, _SB, _ONE, _ONE),
        (3, +1, _CA, _SC, _ONE), (3, +1, _SA, _SB, _CC),
        (4, +1, _CA, _CC, _ONE), (4, -1, _SA, _SB, _SC), (5, -1, _SA, _CB, _ONE),
        (6, +1, _SA, _SC, _ONE), (6, -1, _CA, _SB, _CC),
        (7, +1, _SA, _CC, _ONE), (7, +1, _CA, _SB, _SC), (8, +1, _CA, _CB, _ONE),
    )  # fmt: skip
    _FACTORS = np.array([t[2:] for t in _TERMS]).T
    _FACTOR_ROWS = tuple(t[2:] for t in _TERMS)
    _SIGNS = np.zeros((len(_TERMS), 9))
    _SIGNS[np.arange(len(_TERMS)), [t[0] for t in _TERMS]] = [t[1] for t in _TERMS]

    def __init__(self, frame: np.ndarray) -> None:
        self.frame = frame
        rc = frame[:3, :3]
        self._origin = frame[:3, 3]
        self._rc_t = rc.T
        # conjugate[(i, j), (k, l)] = Rc[k, i] Rc[l, j]: a_flat @ conjugate = (Rc A Rc^T)_flat.
        conjugate = (rc.T[:, None, :, None] * rc.T[None, :, None, :]).reshape(9, 9)
        self._products_to_rotation = self._SIGNS @ conjugate

    def poses(self, theta: np.ndarray) -> np.ndarray:
        """(B, 6) -> (B, 4, 4)."""
        m = len(theta)
        if m <= _FEW_POINTS:
            return np.array([self._pose(row) for row in theta.tolist()]).reshape(m, 4, 4)
        trig = np.empty((m, 7))
        trig[:, 0] = 1.0
        np.cos(theta[:, :3], out=trig[:, 1:4])
        np.sin(theta[:, :3], out=trig[:, 4:7])
        products = trig[:, self._FACTORS].prod(axis=1)
        rot = (products @ self._products_to_rotation).reshape(m, 3, 3)
        u = theta[:, 3:] @ self._rc_t - self._origin
        out = np.empty((m, 4, 4))
        out[:, 3] = (0.0, 0.0, 0.0, 1.0)
        out[:, :3, :3] = rot
        out[:, :3, 3] = self._origin + (rot @ u[:, :, None])[:, :, 0]
        return out

    def _pose(self, theta: list[float]) -> np.ndarray:
        """:meth:`poses` of one parameter row in Python floats: a single query pays per numpy call."""
        a, b, c = theta[:3]
        trig = (1.0, math.cos(a), math.cos(b), math.cos(c), math.sin(a), math.sin(b), math.sin(c))
        products = [trig[i] * trig[j] * trig[k] for i, j, k in self._FACTOR_ROWS]
        rot = (np.array(products) @ self._products_to_rotation).reshape(3, 3)
        out = np.empty((4, 4))
        out[3] = (0.0, 0.0, 0.0, 1.0)
        out[:3, :3] = rot
        out[:3, 3] = self._origin + rot @ (np.array(theta[3:]) @ self._rc_t - self._origin)
        return out


# --------------------------------------------------------------------------- fitting


class _Corpus:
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
    offset, basis = _exponent_basis(centers, sigmas)
    e = _exponents(points, offset, basis)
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
    corpus : _Corpus
    centers : ndarray, shape (N, 3)
    ridge : float
        lambda, held fixed so the objective is one smooth function.
    ridge_metric : ndarray, shape (6, 6)
        Upper Cholesky factor L of the corpus-mean pose metric, ``|L d|^2 = d^T M d``.
    """

    def __init__(self, corpus: _Corpus, centers: np.ndarray, ridge: float, ridge_metric: np.ndarray) -> None:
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
        theta = _serial_matmul(w, psi)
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


def _check_corpus(points: ArrayLike, params: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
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


def _check_enough_points(frames: int, centers: int) -> None:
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


def _default_rotation_scale(points: np.ndarray, frame: np.ndarray) -> float:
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
    p, theta = _check_corpus(points, params)
    c = _check_frame(frame)
    scale = _default_rotation_scale(p, c) if rotation_scale is None else float(rotation_scale)
    res, _ = _Corpus(p, theta, scale).residuals(manifold.params(p), False)
    return float(np.einsum("fi,fi->", res, res))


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
    p, theta = _check_corpus(points, params)
    mu = _check_centers(centers)
    _check_enough_points(len(p), len(mu))
    c = _check_frame(frame)
    sigmas = _initial_sigmas(sigma, mu)
    scale = _default_rotation_scale(p, c) if rotation_scale is None else float(rotation_scale)
    if not np.isfinite(scale) or scale <= 0:
        raise FitError(f"rotation_scale must be a positive length in mm, got {rotation_scale!r}")
    w, _ = _kernels(p, mu, sigmas)
    ridge = _ridge_weight(w)
    psi = _LinearSolve(w, theta, ridge).psi
    if refine:
        psi, sigmas = _refine(_Corpus(p, theta, scale), mu, sigmas, ridge, progress)
    return RBFManifold(mu, sigmas, psi)


def _mean_metric(corpus: _Corpus) -> np.ndarray:
    """Upper Cholesky factor of the corpus-mean ``Jt^T Jt``, the pose metric on Theta."""
    _, d_theta = corpus.residuals(corpus.params, True)
    metric = np.einsum("fka,fkb->ab", d_theta, d_theta) / len(d_theta)
    return np.linalg.cholesky(metric).T


def _refine(corpus: _Corpus, centers: np.ndarray, sigmas: np.ndarray, ridge: float, progress: Progress | None):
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


def uniform_centers(sample_points: ArrayLike, n: int, rng) -> np.ndarray:
    """n centres spread uniformly over a volume, by farthest-point sampling.

    Farthest-point sampling of a dense uniform sample gives near-uniform
    spacing and, unlike k-means, puts centres right on the volume's border,
    where the border movements put much of the corpus (k-means centroids sit
    half a spacing inside; on the synthetic subjects that doubles the
    held-out error).

    Parameters
    ----------
    sample_points : array-like, shape (S, 3)
        A dense sample, uniform over the volume (e.g. the envelope).
    n : int
        Number of centres, 1 <= n <= S.
    rng : numpy.random.Generator or int
        Picks the start point (and the subsample of a very large sample).

    Returns
    -------
    centers : ndarray, shape (n, 3)
    """
    try:
        pts = check_points(sample_points, "sample_points")
    except ValueError as exc:
        raise FitError(str(exc)) from None
    if pts.ndim != 2:
        raise FitError(f"sample_points must have shape (S, 3), got {pts.shape}")
    if not 1 <= n <= len(pts):
        raise FitError(f"cannot pick {n} centres from {len(pts)} sample points")
    gen = np.random.default_rng(rng)
    if len(pts) > _FPS_POOL:
        pts = pts[np.sort(gen.choice(len(pts), _FPS_POOL, replace=False))]
    chosen = np.empty(n, dtype=np.intp)
    chosen[0] = gen.integers(len(pts))
    dist = np.full(len(pts), np.inf)
    for k in range(1, n):
        step = pts - pts[chosen[k - 1]]
        np.minimum(dist, np.einsum("ij,ij->i", step, step), out=dist)
        chosen[k] = np.argmax(dist)
    return pts[chosen].copy()


def choose_center_count(
    points: ArrayLike,
    params: ArrayLike,
    frame: ArrayLike,
    sample_points: ArrayLike,
    candidates: tuple[int, ...] = CENTER_COUNTS,
    *,
    rng,
    holdout: float = 0.2,
    refine: bool = False,
    rotation_scale: float | None = None,
) -> tuple[int, dict[int, float]]:
    """Pick the number of centres by held-out pose error.

    A random ``holdout`` fraction of the frames is held out; each candidate
    is fitted on the rest (centres from :func:`uniform_centers`) and scored
    by the RMS over held-out frames of the Eq. 6 residual norm ``|r_f|`` (mm:
    the error of the condyle midpoint and of points ``rotation_scale`` away).
    Single frames, not whole segments, are held out: the map's resolution
    (widths of several mm) is far coarser than the chin's travel between
    frames, so a held-out frame gains nothing from its neighbours in time,
    while holding out segments removes whole border movements and turns the
    score into a seed-dependent extrapolation test.

    The error falls with N and flattens at the capture noise, which both the
    best and every other candidate carry; in quadrature the noise cancels, so
    the choice is the fewest centres whose excess over the best,
    ``sqrt(e_N^2 - e_best^2)``, is at most :data:`CHOICE_TOLERANCE_MM`. More
    centres would buy less accuracy than that at a cost linear (evaluation)
    and quadratic (refinement) in N.

    Parameters
    ----------
    points, params, frame
        As in :func:`fit_manifold`.
    sample_points : array-like, shape (S, 3)
        Uniform sample of the envelope, for :func:`uniform_centers`.
    candidates : tuple of int
    rng : numpy.random.Generator or int
        Chooses the held-out frames and seeds the centres.
    holdout : float
        Fraction of frames held out, in (0, 1).
    refine : bool
        Refine each candidate as well: seconds per candidate instead of
        tens of milliseconds.
    rotation_scale : float, optional

    Returns
    -------
    choice : int
    errors : dict of int to float
        Held-out RMS pose error (mm) per candidate.
    """
    p, theta = _check_corpus(points, params)
    c = _check_frame(frame)
    if not 0.0 < holdout < 1.0:
        raise FitError(f"holdout must be a fraction in (0, 1), got {holdout}")
    counts = sorted({int(k) for k in candidates})
    if not counts or counts[0] < 2:
        raise FitError(f"candidates must be centre counts >= 2, got {candidates}")
    gen = np.random.default_rng(rng)
    held = np.zeros(len(p), dtype=bool)
    held[gen.permutation(len(p))[: max(1, round(holdout * len(p)))]] = True
    # A short corpus cannot support the larger counts: they are not candidates, not failures.
    _check_enough_points(int((~held).sum()), counts[0])
    counts = [n for n in counts if MIN_POINTS_PER_CENTER * n <= (~held).sum()]
    scale = _default_rotation_scale(p, c) if rotation_scale is None else float(rotation_scale)
    test = _Corpus(p[held], theta[held], scale)
    errors = {}
    for n in counts:
        centers = uniform_centers(sample_points, n, gen)
        fit = fit_manifold(p[~held], theta[~held], c, centers, refine=refine, rotation_scale=scale)
        res, _ = test.residuals(fit.params(test.points), False)
        errors[n] = float(np.sqrt(np.mean(np.einsum("fi,fi->f", res, res))))
    best = min(errors.values())
    choice = next(n for n in counts if errors[n] ** 2 - best**2 <= CHOICE_TOLERANCE_MM**2)
    return choice, errors
