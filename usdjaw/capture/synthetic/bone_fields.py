"""Implicit-surface machinery of the synthetic bone meshes.

Field algebra (polynomial smooth min and max), the primitives (ellipsoids,
rounded boxes, capsules, extruded polygons), blending operations evaluated on
a mirrored half grid, and polygonisation by marching cubes with Taubin
smoothing. Everything is in jaw-frame millimetres; see
:mod:`usdjaw.capture.synthetic.meshes` for how the meshes are made.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import trimesh
from skimage.measure import marching_cubes

from usdjaw.errors import InputError

if TYPE_CHECKING:  # only annotated here; bone_anatomy builds its primitives from this module
    from usdjaw.capture.synthetic.bone_anatomy import BoneFrame

__all__ = [
    "FieldFn",
    "Op",
    "bounds",
    "box_of",
    "capsules",
    "ellipsoid",
    "evaluate",
    "local_coords",
    "polygon_sdf",
    "polygonize",
    "round_box",
    "smax",
    "smin",
]

# A field function takes broadcastable coordinate arrays X (nx,1,1),
# Y (1,ny,1), Z (1,1,nz) in jaw-frame mm and returns values (nx,ny,nz),
# negative inside.
FieldFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]

_TAUBIN_ITERATIONS = 6
_MAX_NODES = 10_000_000  # half-grid samples: 80 MB per float64 work array
_FAR = 1.0e3  # field value of empty space (mm); any large positive number


# ---------------------------------------------------------------------------
# Field algebra and primitives (all in jaw-frame mm)
# ---------------------------------------------------------------------------


def smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum (smooth union); blends over a band of width k."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def smax(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth maximum (smooth intersection / subtraction)."""
    return -smin(-a, -b, k)


def local_coords(X, Y, Z, center: np.ndarray, axes: np.ndarray | None):
    """Coordinates of grid points in a primitive's own frame.

    ``axes`` holds the primitive's unit axes as columns (jaw frame); None
    means axis-aligned.
    """
    d = (X - center[0], Y - center[1], Z - center[2])
    if axes is None:
        return d
    return tuple(d[0] * axes[0, i] + d[1] * axes[1, i] + d[2] * axes[2, i] for i in range(3))


def ellipsoid(center, semi, axes=None) -> FieldFn:
    """Ellipsoid with semi-axes ``semi`` (3,), approximately a distance field."""
    center, semi = np.asarray(center, float), np.asarray(semi, float)

    def fn(X, Y, Z):
        q = local_coords(X, Y, Z, center, axes)
        k0 = np.sqrt(sum((qi / r) ** 2 for qi, r in zip(q, semi)))
        k1 = np.sqrt(sum((qi / r**2) ** 2 for qi, r in zip(q, semi)))
        return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)

    return fn


def round_box(center, half, radius, axes=None) -> FieldFn:
    """Box of half-extents ``half`` (3,) with edges rounded by ``radius``."""
    center, half = np.asarray(center, float), np.asarray(half, float)

    def fn(X, Y, Z):
        q = [np.abs(qi) - h + radius for qi, h in
             zip(local_coords(X, Y, Z, center, axes), half)]
        outside = np.sqrt(sum(np.maximum(qi, 0.0) ** 2 for qi in q))
        return outside + np.minimum(np.maximum(np.maximum(q[0], q[1]), q[2]), 0.0) - radius

    return fn


def capsules(points, radii) -> FieldFn:
    """Chain of capsules through ``points`` (n, 3), radius varying (n,)."""
    points, radii = np.asarray(points, float), np.asarray(radii, float)

    def fn(X, Y, Z):
        best = None
        for a, b, ra, rb in zip(points[:-1], points[1:], radii[:-1], radii[1:]):
            ab = b - a
            pa = (X - a[0], Y - a[1], Z - a[2])
            t = np.clip(sum(p * c for p, c in zip(pa, ab)) / ab.dot(ab), 0.0, 1.0)
            d = np.sqrt(sum((p - t * c) ** 2 for p, c in zip(pa, ab))) - (ra + t * (rb - ra))
            best = d if best is None else np.minimum(best, d)
        return best

    return fn


def polygon_sdf(u: np.ndarray, v: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Signed distance to a closed 2-D polygon (negative inside).

    Parameters
    ----------
    u, v : numpy.ndarray
        Broadcastable point coordinates.
    poly : numpy.ndarray
        (m, 2) vertices in order; the last connects back to the first.
    """
    u, v = np.broadcast_arrays(u, v)
    dist2 = np.full(u.shape, np.inf)
    inside = np.zeros(u.shape, dtype=bool)
    for (au, av), (bu, bv) in zip(poly, np.roll(poly, -1, axis=0)):
        eu, ev = bu - au, bv - av
        wu, wv = u - au, v - av
        t = np.clip((wu * eu + wv * ev) / (eu * eu + ev * ev), 0.0, 1.0)
        dist2 = np.minimum(dist2, (wu - t * eu) ** 2 + (wv - t * ev) ** 2)
        # Even-odd rule: does the edge cross the horizontal ray to +u?
        crosses = (av > v) != (bv > v)
        with np.errstate(divide="ignore", invalid="ignore"):
            u_cross = au + (v - av) * eu / (bv - av)
        inside ^= crosses & (u < u_cross)
    return np.where(inside, -1.0, 1.0) * np.sqrt(dist2)


# ---------------------------------------------------------------------------
# Shapes: lists of blending operations, evaluated on a mirrored half grid
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Op:
    """One primitive blended into a shape.

    Attributes
    ----------
    fn : FieldFn
        The primitive's field (left side of the body, or symmetric).
    lo, hi : numpy.ndarray
        (3,) bounding box of the primitive's inside, jaw frame.
    blend : float
        Smooth-min / smooth-max band, mm (0 = sharp).
    subtract : bool
        Carve the primitive out instead of adding it.
    mirrored : bool
        The primitive describes the left side and its mirror image is part of
        the shape too; False for primitives already symmetric about x = 0.
    """

    fn: FieldFn
    lo: np.ndarray
    hi: np.ndarray
    blend: float
    subtract: bool = False
    mirrored: bool = True


def box_of(center, semi) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box around ``center`` reaching ``semi`` (3,) either way."""
    center, semi = np.asarray(center, float), np.broadcast_to(np.asarray(semi, float), (3,))
    return center - semi, center + semi


def evaluate(ops: list[Op], xs: np.ndarray, ys: np.ndarray, zs: np.ndarray) -> np.ndarray:
    """Sample a shape's field on the grid xs >= 0 (x) ys (x) zs.

    Each primitive is evaluated only inside its bounding box grown by its
    blend band and two grid steps: beyond that it cannot change the sign of
    the field, which is all marching cubes needs. Mirrored primitives are
    also evaluated at -x, which is their mirror image's value at x.

    Returns
    -------
    numpy.ndarray
        (len(xs), len(ys), len(zs)) field, negative inside.
    """
    field = np.full((len(xs), len(ys), len(zs)), _FAR)
    step = max(np.diff(a).max(initial=0.0) for a in (xs, ys, zs))
    for op in ops:
        margin = op.blend + 2.0 * step
        lo, hi = op.lo - margin, op.hi + margin
        sides = [(lo[0], hi[0], 1.0)]
        if op.mirrored:
            sides.append((-hi[0], -lo[0], -1.0))
        for x_lo, x_hi, sign in sides:
            box = [np.flatnonzero((a >= l) & (a <= h))
                   for a, l, h in ((xs, x_lo, x_hi), (ys, lo[1], hi[1]), (zs, lo[2], hi[2]))]
            if any(len(b) == 0 for b in box):
                continue
            sl = tuple(slice(b[0], b[-1] + 1) for b in box)
            value = op.fn(sign * xs[sl[0], None, None], ys[None, sl[1], None],
                          zs[None, None, sl[2]])
            value = np.broadcast_to(value, field[sl].shape)
            if op.subtract:
                field[sl] = smax(field[sl], -value, op.blend)
            else:
                field[sl] = smin(field[sl], value, op.blend)
    return field


def bounds(ops: list[Op]) -> tuple[np.ndarray, np.ndarray]:
    """Box (lo, hi) around every added primitive and its mirror image."""
    lo = np.min([op.lo for op in ops if not op.subtract], axis=0)
    hi = np.max([op.hi for op in ops if not op.subtract], axis=0)
    reach = max(abs(lo[0]), abs(hi[0]))
    return np.array([-reach, lo[1], lo[2]]), np.array([reach, hi[1], hi[2]])


def _largest_component(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Drop the specks a smooth union can leave where two surfaces nearly touch."""
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, len(mesh.faces))
    keep = labels == np.argmax(np.bincount(labels))
    if keep.all():
        return mesh
    used = np.unique(mesh.faces[keep])
    remap = np.full(len(mesh.vertices), -1)
    remap[used] = np.arange(len(used))
    return trimesh.Trimesh(mesh.vertices[used], remap[mesh.faces[keep]], process=False)


def _axis(lo: float, hi: float, focus_lo: float, focus_hi: float, fine: float,
          coarse: float) -> np.ndarray:
    """Grid nodes covering [lo, hi]: step ``fine`` on the focus interval,
    growing geometrically to ``coarse`` away from it.

    The first node is exactly ``focus_lo`` when ``lo == focus_lo`` (the
    mirror plane of a half grid).
    """
    focus_lo, focus_hi = max(focus_lo, lo), min(focus_hi, hi)
    nodes = list(np.arange(focus_lo, max(focus_hi, focus_lo) + 0.5 * fine, fine))
    for direction in (1.0, -1.0):
        step, end = fine, (hi if direction > 0 else lo)
        while (nodes[-1] < end) if direction > 0 else (nodes[0] > end):
            step = min(step * 1.25, coarse)
            if direction > 0:
                nodes.append(nodes[-1] + step)
            else:
                nodes.insert(0, nodes[0] - step)
    return np.asarray(nodes)


def polygonize(ops: list[Op], frame: BoneFrame, fine: float, coarse: float | None = None,
                focus: tuple[np.ndarray, np.ndarray] | None = None) -> trimesh.Trimesh:
    """Mesh a shape: sample, marching cubes, Taubin smoothing, to skull space.

    Parameters
    ----------
    ops : list of Op
        The shape.
    frame : BoneFrame
        Maps the jaw-frame result to skull space.
    fine : float
        Grid step, mm; inside ``focus`` when a coarser step is given.
    coarse : float, optional
        Grid step away from ``focus``; defaults to ``fine`` (uniform grid).
    focus : (lo, hi) arrays (3,), optional
        Jaw-frame box that gets the fine step; it always reaches the
        mid-plane (its lower x is ignored).

    Raises
    ------
    InputError
        If the grid would exceed ``_MAX_NODES`` samples.
    """
    coarse = fine if coarse is None else coarse
    lo, hi = bounds(ops)
    pad = 3.0 * coarse
    lo, hi = lo - pad, hi + pad
    f_lo, f_hi = focus if focus is not None else (lo, hi)
    xs = _axis(0.0, hi[0], 0.0, f_hi[0], fine, coarse)
    ys = _axis(lo[1], hi[1], f_lo[1], f_hi[1], fine, coarse)
    zs = _axis(lo[2], hi[2], f_lo[2], f_hi[2], fine, coarse)
    if len(xs) * len(ys) * len(zs) > _MAX_NODES:
        raise InputError(f"grid step {fine:.3g} mm is too fine for this jaw "
                         f"({len(xs) * len(ys) * len(zs)} half-grid nodes)")
    half = evaluate(ops, xs, ys, zs)
    field = np.concatenate([half[:0:-1], half], axis=0)
    field[[0, -1]] = field[:, [0, -1]] = field[:, :, [0, -1]] = _FAR  # closed surface
    # With the field negative inside, skimage's default orientation puts faces outward.
    index, faces, _, _ = marching_cubes(field, level=0.0, gradient_direction="descent", allow_degenerate=False)
    # Vertices lie on grid edges, so interpolating each index is exact.
    vertices = np.stack([np.interp(index[:, i], np.arange(len(ax)), ax)
                         for i, ax in enumerate((np.concatenate([-xs[:0:-1], xs]), ys, zs))], 1)
    mesh = _largest_component(trimesh.Trimesh(vertices, faces, process=False))
    trimesh.smoothing.filter_taubin(mesh, lamb=0.5, nu=0.53, iterations=_TAUBIN_ITERATIONS)
    return trimesh.Trimesh(frame.to_skull(np.asarray(mesh.vertices, dtype=np.float64)),
                           mesh.faces, process=False)
