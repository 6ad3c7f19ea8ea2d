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
(:func:`usdjaw.solve.manifold_rbf.serial_matmul`), since its own threads, fighting the chunk threads
or a loaded machine, made a batch up to 10x slower. Eq. 1 is assembled from
13 products of the angles' sines and cosines and one constant 13x9 matrix
(:class:`_RigFrame`), the few numpy calls a single query can afford.

This module names the model; its parts live in :mod:`usdjaw.solve.manifold_rbf`
(evaluation), :mod:`usdjaw.solve.manifold_fit` (weights and widths) and
:mod:`usdjaw.solve.manifold_centers` (centre placement and count), and are
re-exported here.
"""

from __future__ import annotations


from usdjaw.solve.manifold_centers import (  # noqa: F401  re-exported: importable from here as before
    CENTER_COUNTS,
    CHOICE_TOLERANCE_MM,
    choose_center_count,
    uniform_centers,
)
from usdjaw.solve.manifold_fit import (  # noqa: F401  re-exported: importable from here as before
    DEFAULT_WIDTH_FACTOR,
    MIN_POINTS_PER_CENTER,
    RIDGE,
    WIDTH_RANGE,
    fit_manifold,
    regression_cost,
)
from usdjaw.solve.manifold_rbf import (  # noqa: F401  re-exported: importable from here as before
    RBFManifold,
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
