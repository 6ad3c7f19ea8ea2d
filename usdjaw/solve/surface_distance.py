"""Distance from a few points to a triangle mesh, exact, without building a spatial index over the faces.

Used to check that a rig sits on its character's mandible (its chin point and
pose landmarks within a few millimetres of the surface). A million-vertex
mesh is a common scan; an R-tree over its faces costs seconds, so instead:
the nearest vertex gives an upper bound ``d``; every face that can be closer
than ``d`` has a vertex within ``d + e`` of the point, ``e`` the longest edge;
only those faces are measured exactly.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["point_triangle_distances", "distances_to_surface"]


def point_triangle_distances(point: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Distances ``(F,)`` from ``point (3,)`` to each triangle ``(F, 3, 3)``.

    The closest point is found by region (Ericson, Real-Time Collision
    Detection, 5.1.5), vectorised over the triangles.
    """
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    ab, ac, ap = b - a, c - a, point - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = point - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = point - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v_in, w_in = vb / denom, vc / denom
        closest = a + ab * v_in[:, None] + ac * w_in[:, None]
        # Edges, then vertices: later assignments win, as the regions are tested in that order.
        t_ab = d1 / (d1 - d3)
        on = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        closest[on] = (a + ab * t_ab[:, None])[on]
        t_ac = d2 / (d2 - d6)
        on = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        closest[on] = (a + ac * t_ac[:, None])[on]
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        on = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        closest[on] = (b + (c - b) * t_bc[:, None])[on]
    for region, corner in (((d1 <= 0) & (d2 <= 0), a), ((d3 >= 0) & (d4 <= d3), b), ((d6 >= 0) & (d5 <= d6), c)):
        closest[region] = corner[region]
    degenerate = ~np.isfinite(closest).all(axis=1)
    closest[degenerate] = a[degenerate]
    return np.linalg.norm(closest - point, axis=1)


def distances_to_surface(points: ArrayLike, vertices: ArrayLike, faces: ArrayLike) -> np.ndarray:
    """Distances ``(P,)`` from ``points (P, 3)`` to the surface of ``vertices (V, 3)``, ``faces (F, 3)``."""
    from scipy.spatial import cKDTree

    q = np.atleast_2d(np.asarray(points, dtype=np.float64))
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.intp)
    tri = v[f]
    edge = float(np.sqrt(max(((tri[:, 0] - tri[:, 1]) ** 2).sum(1).max(), ((tri[:, 1] - tri[:, 2]) ** 2).sum(1).max(),
                             ((tri[:, 2] - tri[:, 0]) ** 2).sum(1).max())))
    tree = cKDTree(v)
    nearest, _ = tree.query(q)
    out = np.empty(len(q))
    for k, (point, bound) in enumerate(zip(q, nearest)):
        near = np.zeros(len(v), dtype=bool)
        near[tree.query_ball_point(point, bound + edge)] = True
        candidates = np.flatnonzero(near[f].any(axis=1))
        out[k] = point_triangle_distances(point, tri[candidates]).min() if len(candidates) else bound
    return out
