"""The spatially weighted vertex error of paper §6.1.

Weight map: a vertex's weight grows with how far forward it sits on the jaw,
because errors at the front of the mandible (teeth, chin) are the ones a viewer
sees. With ``u`` the vertex's position along the jaw frame's z-axis, measured
from the condyle axis (u = 0) to the reference point (u = 1) and clipped to
[0, 1], the weight is ``1 + 4 u^2``: 1 at the condyles and rami, 5 at the chin
and incisors. Weights are normalised to sum to 1, so the error is a weighted
mean distance in millimetres.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from usdjaw.solve.transforms import check_points

__all__ = ["FRONT_WEIGHT", "vertex_weights", "weighted_vertex_error"]

#: Weight at the reference point relative to the condyles.
FRONT_WEIGHT = 5.0

#: Largest (frames, vertices) block of squared distances formed at once: 2**23 float64 = 64 MB, so the
#: error's temporaries stay near 64 MB whatever the mesh and corpus sizes (a 1M-vertex mandible included).
_BLOCK_ELEMENTS = 1 << 23

#: Most frames per block (meshes up to 8192 vertices use this many, as before the vertex blocks).
_FRAME_BLOCK = 1024

#: Vertices per block: meshes up to this size are one block, each frame's sum over all vertices one dot product.
_VERTEX_BLOCK = 1 << 16


def vertex_weights(vertices: ArrayLike, frame: ArrayLike, reference_point: ArrayLike) -> np.ndarray:
    """The front-weighted weight map, normalised to sum 1.

    Parameters
    ----------
    vertices : array-like, shape (N, 3)
        Mandible vertices at the neutral pose, skull space.
    frame : array-like, shape (4, 4)
        The jaw frame C (its origin sits between the condyles).
    reference_point : array-like, shape (3,)

    Returns
    -------
    weights : ndarray, shape (N,)
    """
    v = check_points(vertices, "vertices").reshape(-1, 3)
    c = np.asarray(frame, dtype=np.float64)
    z, origin = c[:3, 2], c[:3, 3]
    reach = (check_points(reference_point, "reference_point") - origin) @ z
    u = np.clip(((v - origin) @ z) / reach, 0.0, 1.0)
    w = 1.0 + (FRONT_WEIGHT - 1.0) * u**2
    return w / w.sum()


def weighted_vertex_error(
    poses_a: ArrayLike, poses_b: ArrayLike, vertices: ArrayLike, weights: ArrayLike
) -> np.ndarray:
    """Per-frame weighted mean distance between the mandible under two poses.

    Parameters
    ----------
    poses_a, poses_b : array-like, shape (F, 4, 4)
    vertices : array-like, shape (N, 3)
    weights : array-like, shape (N,), summing to 1

    Returns
    -------
    errors : ndarray, shape (F,)
        Millimetres.
    """
    a = np.asarray(poses_a, dtype=np.float64)
    b = np.asarray(poses_b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 3 or a.shape[1:] != (4, 4):
        raise ValueError(f"poses must both have shape (F, 4, 4), got {a.shape} and {b.shape}")
    v = check_points(vertices, "vertices").reshape(-1, 3)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (len(v),):
        raise ValueError(f"weights must have shape ({len(v)},), got {w.shape}")
    # |D v + t|^2 = v^T (D^T D) v + 2 (D^T t) . v + |t|^2 is linear in the ten
    # monomials of v, so all squared distances come from one (F, 10) x (10, N)
    # product instead of forming every moved vertex.
    d = (a - b)[:, :3, :3]
    t = (a - b)[:, :3, 3]
    m = np.swapaxes(d, 1, 2) @ d
    bt = np.einsum("fki,fk->fi", d, t)
    coeff = np.stack(
        [m[:, 0, 0], m[:, 1, 1], m[:, 2, 2], 2 * m[:, 0, 1], 2 * m[:, 0, 2], 2 * m[:, 1, 2],
         2 * bt[:, 0], 2 * bt[:, 1], 2 * bt[:, 2], np.einsum("fk,fk->f", t, t)],
        axis=1,
    )
    out = np.zeros(len(a))
    # Vertex blocks outside, frame blocks inside: the (10, n) monomials and the (frames, n) squared
    # distances are bounded by _VERTEX_BLOCK and _BLOCK_ELEMENTS, not by N or F.
    for vs in range(0, len(v), _VERTEX_BLOCK):
        x, y, z = v[vs : vs + _VERTEX_BLOCK].T
        monomials = np.stack([x * x, y * y, z * z, x * y, x * z, y * z, x, y, z, np.ones_like(x)])
        wb = w[vs : vs + _VERTEX_BLOCK]
        step = max(1, min(_FRAME_BLOCK, _BLOCK_ELEMENTS // len(wb)))
        for start in range(0, len(a), step):
            sq = coeff[start : start + step] @ monomials
            np.maximum(sq, 0.0, out=sq)  # rounding can dip just below zero
            out[start : start + step] += np.sqrt(sq, out=sq) @ wb
    return out
