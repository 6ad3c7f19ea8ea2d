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


def _nearest_faces(point: np.ndarray, vertices: np.ndarray, faces: np.ndarray, count: int) -> np.ndarray:
    """Indices of the faces around the ``count`` vertices nearest ``point`` (brute force over the vertices)."""
    d2 = np.einsum("ij,ij->i", vertices - point, vertices - point)
    near = np.argpartition(d2, min(count, len(d2) - 1))[:count]
    mask = np.zeros(len(vertices), dtype=bool)
    mask[near] = True
    return np.flatnonzero(mask[faces].any(axis=1))


def _exhaustive(point: np.ndarray, vertices: np.ndarray, faces: np.ndarray, block: int = 1 << 18) -> float:
    """The exact distance: every face that can be closer than the nearest vertex, measured."""
    bound = float(np.sqrt(np.einsum("ij,ij->i", vertices - point, vertices - point).min()))
    best = bound
    for start in range(0, len(faces), block):
        tri = vertices[faces[start:start + block]]
        centre = tri.mean(axis=1)
        radius = np.linalg.norm(tri - centre[:, None], axis=2).max(axis=1)
        # A face lies within its centroid's ball of that radius: farther than the bound, it cannot win.
        near = np.linalg.norm(centre - point, axis=1) - radius <= best
        if near.any():
            best = min(best, float(point_triangle_distances(point, tri[near]).min()))
    return best


def distances_to_surface(points: ArrayLike, vertices: ArrayLike, faces: ArrayLike,
                         within: float | None = None) -> np.ndarray:
    """Distances ``(P,)`` from ``points (P, 3)`` to the surface of ``vertices (V, 3)``, ``faces (F, 3)``.

    Parameters
    ----------
    within : float, optional
        When given, a point whose distance to the faces around its 64 nearest
        vertices is at most ``within`` gets that distance without the
        exhaustive search: an upper bound of the true distance (and equal to
        it on any reasonable mesh), enough to show the point lies within
        ``within``. About 0.1 s on a 3M-vertex mesh instead of seconds.
    """
    q = np.atleast_2d(np.asarray(points, dtype=np.float64))
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.intp)
    out = np.empty(len(q))
    for k, point in enumerate(q):
        if within is not None:
            local = _nearest_faces(point, v, f, 64)
            if len(local):
                out[k] = float(point_triangle_distances(point, v[f[local]]).min())
                if out[k] <= within:
                    continue
        out[k] = _exhaustive(point, v, f)
    return out
