"""Evaluating the RBF manifold of paper Eq. 3: :class:`RBFManifold` and its speed paths.

Normalised Gaussian kernels over the centres, the exponents as one matrix
product of a few features, chunked and threaded evaluation, single queries
in Python floats, and :class:`_RigFrame`, Eq. 1 for batches. The model and
its fit are described in :mod:`usdjaw.solve.manifold`.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numpy.typing import ArrayLike

from usdjaw.errors import FitError, InputError
from usdjaw.solve.transforms import RIGID_TOLERANCE, check_points, check_transforms, rigidity_error

__all__ = ["RBFManifold", "check_centers", "check_frame", "exponent_basis", "exponents", "serial_matmul"]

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
        self.centers = _frozen(check_centers(centers))
        n = len(self.centers)
        self.sigmas = _frozen(np.asarray(sigmas, dtype=np.float64))
        self.weights = _frozen(np.asarray(weights, dtype=np.float64))
        if self.sigmas.shape != (n,) or not np.all(np.isfinite(self.sigmas)) or np.any(self.sigmas <= 0):
            raise FitError(f"sigmas must be {n} finite widths > 0, got shape {self.sigmas.shape}")
        if self.weights.shape != (n, 6) or not np.all(np.isfinite(self.weights)):
            raise FitError(f"weights must be finite with shape ({n}, 6), got {self.weights.shape}")
        self._offset, self._basis = exponent_basis(self.centers, self.sigmas)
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
            self._rig = _RigFrame(check_frame(c).copy())
        return self._rig

    def _params_chunk(self, points: np.ndarray) -> np.ndarray:
        """Eq. 3 for one chunk, (B, 3) -> (B, 6)."""
        g = exponents(points, self._offset, self._basis)
        np.exp(g, out=g)
        acc = serial_matmul(g, self._values)
        lost = acc[:, 6] < _UNDERFLOW
        if lost.any():
            # Far outside the envelope every Gaussian underflows; shifting the
            # exponents by their maximum leaves the ratio unchanged.
            e = exponents(points[lost], self._offset, self._basis)
            e -= e.max(axis=1, keepdims=True)
            acc[lost] = np.exp(e) @ self._values
        return acc[:, :6] / acc[:, 6:]


def _map_chunks(fn, rows: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """``fn`` over chunks of ``rows``, on :data:`_EVAL_THREADS` threads when there are several.

    numpy releases the GIL in exp, trigonometry and matrix products, so the
    threads run in parallel; :func:`serial_matmul` keeps BLAS from adding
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


def serial_matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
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


def check_centers(centers: ArrayLike) -> np.ndarray:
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


def check_frame(frame: ArrayLike) -> np.ndarray:
    try:
        c = check_transforms(frame, "frame")
    except ValueError as exc:
        raise FitError(str(exc)) from None
    if c.shape != (4, 4) or rigidity_error(c) > RIGID_TOLERANCE:
        raise FitError("frame must be one rigid 4x4 transform (the rig frame C)")
    return c


def exponent_basis(centers: np.ndarray, sigmas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


def exponents(points: np.ndarray, offset: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """``-|p - mu_i|^2 / (2 sigma_i^2)`` for every pair, shape (M, N)."""
    q = points - offset
    if 0 < len(q) <= _FEW_POINTS:  # a single query pays per numpy call: the features in Python floats
        return np.array([[x, y, z, x * x + y * y + z * z, 1.0] for x, y, z in q.tolist()]) @ basis
    feats = np.empty((len(q), 5))
    feats[:, :3] = q
    feats[:, 3] = np.einsum("ij,ij->i", q, q)
    feats[:, 4] = 1.0
    return serial_matmul(feats, basis)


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
