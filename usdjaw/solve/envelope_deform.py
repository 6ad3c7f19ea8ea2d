"""Deforming Posselt's envelope onto a new character's extremal chin points (paper §5.2).

The reference envelope is first moved by the similarity ``T_C`` that best
aligns its extremal points with the target's (Procrustes), then deformed so
that its points at the extremal poses' unit-cube coordinates land exactly on
the target's measured ones, with the least bending.

The envelope is a lattice of spline nodes (sheets x rows x columns), so the
bending energy is the squared lattice Laplacian of the node displacements,
``|L (X - T_C X*)|^2``, with the extremal points as hard linear constraints
(the map is linear in the nodes). Writing it on the displacement is the same
as matching ``L X`` to the reference's Laplacian coordinates pre-transformed
by ``T_C``: the Laplacian is linear and blind to translation. The deformed
nodes keep their place in the lattice, so the new envelope keeps the unit-cube
parameterization and both envelopes are sampled jointly through the cube.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike
from scipy.sparse.linalg import spsolve

from usdjaw.errors import FitError
from usdjaw.solve.envelope import Envelope, spline_basis
from usdjaw.solve.transforms import check_points, transform_points

__all__ = ["deform_envelope", "envelope_basis", "transform_envelope"]


def transform_envelope(envelope: Envelope, transform: ArrayLike) -> Envelope:
    """The envelope moved by a similarity transform (4, 4) (every node mapped)."""
    moved = transform_points(np.asarray(transform, dtype=np.float64), envelope.sheets)
    return _from_sheets(moved)


def _from_sheets(sheets: np.ndarray) -> Envelope:
    middle = sheets[1:-1] if len(sheets) > 2 else None
    return Envelope(sheets[0], sheets[-1], middle)


def envelope_basis(shape: tuple[int, int, int], sliders: ArrayLike) -> np.ndarray:
    """Weights of every lattice node in the envelope's points at ``sliders``.

    Parameters
    ----------
    shape : (int, int, int)
        Lattice shape ``(sheets, rows, columns)`` of :attr:`Envelope.sheets`.
    sliders : array_like, shape (N, 3)
        Unit-cube coordinates in ``[0, 1]^3``.

    Returns
    -------
    basis : ndarray, shape (N, sheets * rows * columns)
        ``basis @ sheets.reshape(-1, 3)`` are the envelope's points.
    """
    k, rows, cols = shape
    s = np.asarray(sliders, dtype=np.float64).reshape(-1, 3)
    bx, by, bz = spline_basis(s[:, 0], cols - 1), spline_basis(s[:, 1], rows - 1), spline_basis(s[:, 2], k - 1)
    return np.einsum("nk,ni,nj->nkij", bz, by, bx).reshape(len(s), -1)


def _lattice_laplacian(shape: tuple[int, int, int]) -> sp.csr_matrix:
    """Graph Laplacian of the node lattice, 6-neighbour, with the collapsed bottom rows as one node.

    Returns the Laplacian over the reduced nodes; see :func:`_reduction`.
    """
    reduce = _reduction(shape)
    index = np.arange(np.prod(shape)).reshape(shape)
    pairs = [
        np.stack([index[:-1].ravel(), index[1:].ravel()]),
        np.stack([index[:, :-1].ravel(), index[:, 1:].ravel()]),
        np.stack([index[:, :, :-1].ravel(), index[:, :, 1:].ravel()]),
    ]
    a, b = reduce.indices[np.concatenate(pairs, axis=1)]
    keep = a != b  # edges inside the collapsed bottom point
    a, b = a[keep], b[keep]
    n = reduce.shape[1]
    adjacency = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n)).tocsr()
    adjacency = ((adjacency + adjacency.T) > 0).astype(np.float64)
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    # Normalised rows: every node's displacement is compared with its neighbours' mean.
    return (sp.identity(n) - sp.diags(1.0 / degree) @ adjacency).tocsr()


def _reduction(shape: tuple[int, int, int]) -> sp.csr_matrix:
    """Map (all nodes x reduced nodes): every node of the last row of every sheet is the one point B."""
    k, rows, cols = shape
    free = np.arange(k * rows * cols).reshape(shape)[:, :-1].ravel()
    column = np.full(k * rows * cols, len(free))
    column[free] = np.arange(len(free))
    return sp.csr_matrix((np.ones(len(column)), (np.arange(len(column)), column)), shape=(len(column), len(free) + 1))


def deform_envelope(envelope: Envelope, sliders: ArrayLike, targets: ArrayLike) -> Envelope:
    """Least-bending deformation of the envelope so that ``points(sliders) == targets``.

    Parameters
    ----------
    envelope : Envelope
        Already aligned with the targets (:func:`transform_envelope` by ``T_C``).
    sliders : array_like, shape (K, 3)
        Unit-cube coordinates of the constrained points, in ``[0, 1]^3``.
    targets : array_like, shape (K, 3)
        Where those points must go (mm, target skull space).

    Returns
    -------
    Envelope
        Same lattice, deformed nodes.

    Raises
    ------
    FitError
        When constraints coincide in the cube, or the deformation folds the
        envelope (the points are too far from what the envelope can bend to).
    """
    s = np.asarray(sliders, dtype=np.float64).reshape(-1, 3)
    goal = check_points(targets, "targets").reshape(-1, 3)
    if len(s) != len(goal):
        raise FitError(f"deform_envelope: {len(s)} slider coordinates but {len(goal)} targets")
    shape = envelope.sheets.shape[:3]
    nodes = envelope.sheets.reshape(-1, 3)
    reduce = _reduction(shape)
    lap = _lattice_laplacian(shape)
    constraint = sp.csr_matrix(envelope_basis(shape, s)) @ reduce
    n, m = lap.shape[0], len(s)
    kkt = sp.bmat([[lap.T @ lap, constraint.T], [constraint, None]]).tocsc()
    rhs = np.zeros((n + m, 3))
    rhs[n:] = goal - envelope.points(s)
    if np.linalg.matrix_rank(constraint.toarray()) < m:
        raise FitError("deform_envelope: two constrained points share their unit-cube coordinates; give distinct poses")
    displacement = spsolve(kkt, rhs)[:n]
    deformed = _from_sheets((nodes + reduce @ displacement).reshape(envelope.sheets.shape))
    if deformed.bijectivity_check() <= 0.0:
        raise FitError(
            "the deformed envelope folds over itself: the target's extremal poses are too far from the "
            "reference's shape; check the poses' names and units, or retarget from a closer reference rig"
        )
    return deformed
