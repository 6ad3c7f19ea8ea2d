"""Procedural mandible and skull meshes for the synthetic subject.

The synthetic subject (DESIGN.md section 7) needs bone meshes that look like a
mandible and a skull, built from nothing but the three neutral landmarks of
section 4: the two condyle centres and the reference point ``chin`` (the
labial foot of the lower incisor crowns). Every measurement is derived from
those landmarks, so the same code gives a human jaw (intercondylar distance
~100 mm, condyle-to-chin ~100 mm) and a long creature jaw.

How the meshes are made
-----------------------
Each bone is an implicit surface: a field that is negative inside, built as a
smooth union (polynomial smooth-min) of anatomical primitives -- ellipsoids,
capsules, rounded boxes for the teeth, a side-view outline extruded into the
ramus plate, and generalised cylinders whose cross-section varies along the
horizontal dental arch (mandibular body, maxilla). The field is sampled on a
grid (uniform for the mandible; for the skull fine around the teeth and face,
coarser on the braincase), polygonised by scikit-image's marching cubes
(in grid-index units, then mapped onto the non-uniform axes), and lightly
Taubin-smoothed. The default steps keep the mandible near 5,500 vertices and
the skull under 15,000 at any jaw size: the rig's error metric averages over
the mandible's vertices in every frame.

The anatomy is modelled in a *jaw frame*: origin halfway between the
condyles, +x towards the left condyle, +y skull-up made orthogonal to x,
+z = x cross y (forward). The model is mirror-symmetric in that frame, so the
field is evaluated on the x >= 0 half only and mirrored. A chin that sits off
the mid-plane is honoured by a shear ``x += shear * z`` applied to the final
vertices (condyles stay fixed, the chin lands exactly on its landmark).

Reference numbers in comments are adult human values in millimetres for the
reference jaw (intercondylar distance 100, chin 77 mm ahead of and 40 mm
below the condyle midpoint); the code scales them with the landmarks.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.interpolate import PchipInterpolator
from skimage.measure import marching_cubes

from usdjaw.errors import InputError, LandmarkError
from usdjaw.solve.frame import axes_from_x_and_hint
from usdjaw.solve.rotations import matrix_from_angle

__all__ = ["mandible_mesh", "skull_mesh"]

# A field function takes broadcastable coordinate arrays X (nx,1,1),
# Y (1,ny,1), Z (1,1,nz) in jaw-frame mm and returns values (nx,ny,nz),
# negative inside.
FieldFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]

_TAUBIN_ITERATIONS = 6
_MAX_NODES = 10_000_000  # half-grid samples: 80 MB per float64 work array
_FAR = 1.0e3  # field value of empty space (mm); any large positive number
_UP = np.array([0.0, 1.0, 0.0])  # skull up


# ---------------------------------------------------------------------------
# Field algebra and primitives (all in jaw-frame mm)
# ---------------------------------------------------------------------------


def _smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum (smooth union); blends over a band of width k."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def _smax(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth maximum (smooth intersection / subtraction)."""
    return -_smin(-a, -b, k)


def _local_coords(X, Y, Z, center: np.ndarray, axes: np.ndarray | None):
    """Coordinates of grid points in a primitive's own frame.

    ``axes`` holds the primitive's unit axes as columns (jaw frame); None
    means axis-aligned.
    """
    d = (X - center[0], Y - center[1], Z - center[2])
    if axes is None:
        return d
    return tuple(d[0] * axes[0, i] + d[1] * axes[1, i] + d[2] * axes[2, i] for i in range(3))


def _ellipsoid(center, semi, axes=None) -> FieldFn:
    """Ellipsoid with semi-axes ``semi`` (3,), approximately a distance field."""
    center, semi = np.asarray(center, float), np.asarray(semi, float)

    def fn(X, Y, Z):
        q = _local_coords(X, Y, Z, center, axes)
        k0 = np.sqrt(sum((qi / r) ** 2 for qi, r in zip(q, semi)))
        k1 = np.sqrt(sum((qi / r**2) ** 2 for qi, r in zip(q, semi)))
        return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)

    return fn


def _round_box(center, half, radius, axes=None) -> FieldFn:
    """Box of half-extents ``half`` (3,) with edges rounded by ``radius``."""
    center, half = np.asarray(center, float), np.asarray(half, float)

    def fn(X, Y, Z):
        q = [np.abs(qi) - h + radius for qi, h in
             zip(_local_coords(X, Y, Z, center, axes), half)]
        outside = np.sqrt(sum(np.maximum(qi, 0.0) ** 2 for qi in q))
        return outside + np.minimum(np.maximum(np.maximum(q[0], q[1]), q[2]), 0.0) - radius

    return fn


def _capsules(points, radii) -> FieldFn:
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


def _polygon_sdf(u: np.ndarray, v: np.ndarray, poly: np.ndarray) -> np.ndarray:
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
class _Op:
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


def _box_of(center, semi) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box around ``center`` reaching ``semi`` (3,) either way."""
    center, semi = np.asarray(center, float), np.broadcast_to(np.asarray(semi, float), (3,))
    return center - semi, center + semi


def _evaluate(ops: list[_Op], xs: np.ndarray, ys: np.ndarray, zs: np.ndarray) -> np.ndarray:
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
                field[sl] = _smax(field[sl], -value, op.blend)
            else:
                field[sl] = _smin(field[sl], value, op.blend)
    return field


def _bounds(ops: list[_Op]) -> tuple[np.ndarray, np.ndarray]:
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


def _polygonise(ops: list[_Op], frame: _Frame, fine: float, coarse: float | None = None,
                focus: tuple[np.ndarray, np.ndarray] | None = None) -> trimesh.Trimesh:
    """Mesh a shape: sample, marching cubes, Taubin smoothing, to skull space.

    Parameters
    ----------
    ops : list of _Op
        The shape.
    frame : _Frame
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
    lo, hi = _bounds(ops)
    pad = 3.0 * coarse
    lo, hi = lo - pad, hi + pad
    f_lo, f_hi = focus if focus is not None else (lo, hi)
    xs = _axis(0.0, hi[0], 0.0, f_hi[0], fine, coarse)
    ys = _axis(lo[1], hi[1], f_lo[1], f_hi[1], fine, coarse)
    zs = _axis(lo[2], hi[2], f_lo[2], f_hi[2], fine, coarse)
    if len(xs) * len(ys) * len(zs) > _MAX_NODES:
        raise InputError(f"grid step {fine:.3g} mm is too fine for this jaw "
                         f"({len(xs) * len(ys) * len(zs)} half-grid nodes)")
    half = _evaluate(ops, xs, ys, zs)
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


# ---------------------------------------------------------------------------
# Arch curves: horizontal polylines with profiles along them
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class _Arch:
    """A symmetric horizontal curve in the jaw frame's (x, z) plane.

    Attributes
    ----------
    xz : numpy.ndarray
        (m, 2) points from the right end (x < 0) through the mid-plane to the
        left end, roughly uniform in arc length.
    u : numpy.ndarray
        (m,) parameter, -1 at the right end, 0 on the mid-plane, +1 at the
        left end; proportional to arc length.
    """

    xz: np.ndarray
    u: np.ndarray

    @staticmethod
    def from_half(half_xz: np.ndarray, samples: int = 48) -> "_Arch":
        """Mirror a left half-curve (starting on the mid-plane) into an arch."""
        seg = np.linalg.norm(np.diff(half_xz, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)]) / seg.sum()
        t = np.linspace(0.0, 1.0, samples)
        half = np.stack([np.interp(t, s, half_xz[:, 0]), np.interp(t, s, half_xz[:, 1])], 1)
        half[0, 0] = 0.0
        xz = np.concatenate([half[:0:-1] * [-1.0, 1.0], half])
        return _Arch(xz, np.concatenate([-t[:0:-1], t]))

    @property
    def length(self) -> float:
        """Arc length of one half (mid-plane to an end), mm."""
        return float(np.linalg.norm(np.diff(self.xz, axis=0), axis=1).sum()) / 2

    def normals(self) -> np.ndarray:
        """(m, 2) unit normals pointing out of the arch (labial / buccal)."""
        d = np.gradient(self.xz, axis=0)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return np.stack([-d[:, 1], d[:, 0]], axis=1)

    def at(self, u: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Point, unit tangent (towards +u) and outward normal at parameter u.

        Returns three arrays of shape (..., 2) in (x, z).
        """
        u = np.asarray(u, float)
        p = np.stack([np.interp(u, self.u, self.xz[:, i]) for i in range(2)], -1)
        n = self.normals()
        n = np.stack([np.interp(u, self.u, n[:, i]) for i in range(2)], -1)
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        return p, np.stack([n[..., 1], -n[..., 0]], -1), n

    def offset(self, distance: Callable[[np.ndarray], np.ndarray]) -> "_Arch":
        """The curve moved outwards by ``distance(u)`` mm along its normals."""
        xz = self.xz + self.normals() * distance(self.u)[:, None]
        return _Arch.from_half(xz[len(xz) // 2 :], samples=len(xz) // 2 + 1)

    def _half_arc(self) -> tuple[np.ndarray, np.ndarray]:
        """Parameters u >= 0 and arc lengths (mm) from the mid-plane."""
        half = self.xz[len(self.xz) // 2 :]
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(half, axis=0), axis=1))])
        return self.u[len(self.u) // 2 :], s

    def arc_to_u(self, arc: np.ndarray) -> np.ndarray:
        """Parameter u >= 0 at arc length ``arc`` (mm) from the mid-plane."""
        u, s = self._half_arc()
        return np.interp(arc, s, u)

    def u_to_arc(self, u: np.ndarray) -> np.ndarray:
        """Arc length (mm) from the mid-plane at parameter u >= 0."""
        uu, s = self._half_arc()
        return np.interp(u, uu, s)

    def u_at_z(self, z: float) -> float:
        """Parameter u >= 0 where the left half passes depth z (it runs backwards)."""
        uu, _ = self._half_arc()
        zz = self.xz[len(self.xz) // 2 :, 1]
        return float(np.interp(-z, -zz, uu))

    def project(self, X: np.ndarray, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest-point parameter and signed offset of grid columns.

        Parameters
        ----------
        X, Z : numpy.ndarray
            (nx, 1, 1) and (1, 1, nz) coordinates.

        Returns
        -------
        u : numpy.ndarray
            (nx, 1, nz) parameter of the nearest curve point.
        offset : numpy.ndarray
            (nx, 1, nz) distance to the curve, positive on the outer side.
        """
        a, b = self.xz[:-1], self.xz[1:]
        d = b - a
        px = X[:, 0, 0][:, None, None] - a[:, 0]  # (nx, 1, K)
        pz = Z[0, 0, :][None, :, None] - a[:, 1]  # (1, nz, K)
        t = np.clip((px * d[:, 0] + pz * d[:, 1]) / (d**2).sum(1), 0.0, 1.0)
        rx, rz = px - t * d[:, 0], pz - t * d[:, 1]
        dist2 = rx**2 + rz**2
        k = np.argmin(dist2, axis=-1)[..., None]
        t_k = np.take_along_axis(t, k, -1)[..., 0]
        side = np.take_along_axis(rz * d[:, 0] - rx * d[:, 1], k, -1)[..., 0]
        dist = np.sqrt(np.take_along_axis(dist2, k, -1)[..., 0])
        u = self.u[k[..., 0]] + t_k * np.diff(self.u)[k[..., 0]]
        offset = np.where(side >= 0, dist, -dist)
        return u[:, None, :], offset[:, None, :]


def _profile(knots_u, values) -> Callable[[np.ndarray], np.ndarray]:
    """Smooth (C1, no overshoot) profile of |u| through the given knots."""
    spline = PchipInterpolator(np.asarray(knots_u, float), np.asarray(values, float))
    return lambda u: spline(np.clip(np.abs(u), 0.0, 1.0))


# ---------------------------------------------------------------------------
# Landmarks -> jaw frame -> anatomy
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class _Frame:
    """The jaw frame the anatomy is modelled in (see the module docstring).

    Attributes
    ----------
    origin : numpy.ndarray
        (3,) midpoint of the condyles, skull space.
    axes : numpy.ndarray
        (3, 3) jaw-frame unit axes as columns, in skull space.
    shear : float
        Lateral chin offset per mm forward, applied to vertices.
    width : float
        Intercondylar distance, mm.
    chin : numpy.ndarray
        (3,) chin in the jaw frame with its lateral offset removed (x = 0).
    """

    origin: np.ndarray
    axes: np.ndarray
    shear: float
    width: float
    chin: np.ndarray

    @staticmethod
    def from_landmarks(condyle_left, condyle_right, chin) -> "_Frame":
        """Build the frame, rejecting degenerate landmark sets.

        Raises
        ------
        LandmarkError
            If a landmark is not a finite 3-vector, the condyles coincide or
            lie on a vertical line, or the chin is not in front of them.
        """
        pts = []
        for name, p in (("condyle_left", condyle_left), ("condyle_right", condyle_right),
                        ("chin", chin)):
            p = np.asarray(p, dtype=float)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                raise LandmarkError(f"landmark {name!r} must be 3 finite numbers, got {p!r}")
            pts.append(p)
        left, right, p = pts
        across = left - right
        width = float(np.linalg.norm(across))
        if width < 1e-6:
            raise LandmarkError("condyle_left and condyle_right coincide")
        # Skull-up made orthogonal to x is y (the anatomy is modelled upright);
        # the rig's jaw frame takes the chin direction as z instead.
        axes, upright = axes_from_x_and_hint(across / width, _UP, along="y")
        if upright < 0.3:
            raise LandmarkError("the condyles must be side by side, not stacked along +Y")
        origin = (left + right) / 2
        local = axes.T @ (p - origin)
        if local[2] < 0.2 * width:
            raise LandmarkError(
                f"chin must lie in front (+Z) of the condyles; it is {local[2]:.1f} mm ahead"
            )
        return _Frame(origin, axes, float(local[0] / local[2]), width,
                      np.array([0.0, local[1], local[2]]))

    def to_skull(self, v: np.ndarray) -> np.ndarray:
        """Map (n, 3) jaw-frame points to skull space (shear, rotate, move)."""
        v = v.copy()
        v[:, 0] += self.shear * v[:, 2]
        return self.origin + v @ self.axes.T


# Permanent teeth from the mid-plane back: mesio-distal width, bucco-lingual
# width, crown height (mm), labial tilt (deg), number of cusps (0 = incisal
# edge). Standard adult crown dimensions.
_LOWER_TEETH = np.array([
    [5.4, 6.0, 9.0, 18.0, 0],     # central incisor
    [5.9, 6.4, 9.5, 15.0, 0],     # lateral incisor
    [6.9, 7.5, 11.0, 8.0, 1],     # canine
    [7.0, 7.7, 8.5, 2.0, 2],      # first premolar
    [7.2, 8.0, 8.0, 0.0, 2],      # second premolar
    [11.2, 10.5, 7.5, -3.0, 4],   # first molar
    [10.5, 10.0, 7.0, -4.0, 4],   # second molar
])
_UPPER_TEETH = np.array([
    [8.6, 7.0, 10.5, 24.0, 0],
    [6.6, 6.2, 9.0, 20.0, 0],
    [7.6, 8.0, 10.0, 10.0, 1],
    [7.1, 9.0, 8.5, 3.0, 2],
    [6.6, 8.9, 7.8, 0.0, 2],
    [10.4, 11.0, 7.5, -3.0, 4],
    [9.8, 11.0, 7.0, -4.0, 4],
])


@dataclass(frozen=True)
class _Tooth:
    """One crown, in its own frame.

    Attributes
    ----------
    center : numpy.ndarray
        (3,) cervical point (where crown meets bone), jaw frame.
    axes : numpy.ndarray
        (3, 3) unit axes as columns: mesial, occlusal (root to tip), buccal.
    size : numpy.ndarray
        (3,) mesio-distal width, crown height, bucco-lingual width, mm.
    cusps : int
        0 (incisal edge), 1 (canine), 2 (premolar) or 4 (molar).
    """

    center: np.ndarray
    axes: np.ndarray
    size: np.ndarray
    cusps: int

    @property
    def tip(self) -> np.ndarray:
        """(3,) the occlusal end of the crown, jaw frame."""
        return self.center + self.axes[:, 1] * self.size[1]

    def op(self, blend: float) -> _Op:
        """The crown as a field: a rounded box topped by its cusps."""
        half_md, height, half_bl = self.size[0] / 2, self.size[1], self.size[2] / 2
        # The box starts a quarter height inside the bone so the crown grows
        # out of it; cusps (spheres) make up the top quarter.
        top = height if self.cusps == 0 else 0.8 * height
        box_c = np.array([0.0, (top - 0.25 * height) / 2, 0.0])
        box_half = np.array([half_md, (top + 0.25 * height) / 2, half_bl])
        box = _round_box(box_c, box_half, 0.8 * min(half_md, half_bl))
        r = {0: 0.0, 1: 0.6 * half_md, 2: 0.55 * half_bl,
             4: 0.5 * min(half_md, half_bl)}[self.cusps]
        spots = {0: [], 1: [(0, 0)], 2: [(0, 0.45), (0, -0.45)],
                 4: [(0.45, 0.45), (0.45, -0.45), (-0.45, 0.45), (-0.45, -0.45)]}[self.cusps]
        cusps = [_ellipsoid([m * half_md, height - r, b * half_bl], [r, r, r]) for m, b in spots]
        center, axes = self.center, self.axes

        def fn(X, Y, Z):
            q = _local_coords(X, Y, Z, center, axes)
            d = box(*q)
            for cusp in cusps:
                d = _smin(d, cusp(*q), 0.3 * r)
            return d

        reach = np.abs(axes) @ np.array([half_md, height, half_bl])
        return _Op(fn, center - reach, center + reach, blend)


class _Anatomy:
    """All measurements of the synthetic jaw and skull, in the jaw frame.

    Scales: ``sw`` lateral (intercondylar / 100), ``sl`` forward (chin
    depth / 77), ``s`` bone size (their geometric mean), ``sv`` ramus
    height, ``sr`` ramus length, ``sb`` braincase.

    Attributes
    ----------
    spine : _Arch
        Basal arch of the mandibular body, gonion to gonion.
    y_bottom, y_crest, half_bottom, half_top, lean, chin_bulge : callable
        Body-section profiles along ``spine`` (functions of u, mm).
    lower_arch, upper_arch : _Arch
        Crest line of the lower teeth; the upper arch outside it.
    lower_teeth, upper_teeth : list of _Tooth
        One side's crowns, mid-plane to second molar (mirrored in use).
    y_occlusal, y_upper_crest : callable
        Lower cusp-tip height and upper cervical height along the arches.
    """

    def __init__(self, frame: _Frame):
        self.frame = frame
        w, cy, cz = frame.width, float(frame.chin[1]), float(frame.chin[2])
        self.w, self.cy, self.cz = w, cy, cz
        self.sw, self.sl = w / 100.0, cz / 77.0
        self.s = float(np.sqrt(self.sw * self.sl))
        self.sb = self.sw**0.6  # a long jaw means a long snout, not a huge brain
        self.gonion = np.array([0.475 * w, cy - 18.0 * self.s, 3.0 * self.sl])
        self.sv = -self.gonion[1] / 58.0
        self.sr = float(np.sqrt(self.sl * self.sv))
        self.z_retro = 38.0 * self.sr  # behind the last molar, where the ramus starts
        self._build_body()
        self.lower_arch = self.spine.offset(self.lean)
        arc_end = float(self.lower_arch.u_to_arc(self.lower_arch.u_at_z(self.z_retro)))
        self.lower_teeth, u_lower = self._teeth_along(
            self.lower_arch, _LOWER_TEETH, arc_end, self.y_crest, up=1.0)
        tips = [t.tip[1] for t in self.lower_teeth]
        self.y_occlusal = _profile(np.concatenate([[0.0], u_lower[1:], [1.0]]),
                                   np.concatenate([tips, [tips[-1]]]))
        self._build_upper(arc_end)

    def _build_body(self) -> None:
        """Basal arch (the spine of the body) and the section profiles along it."""
        s, cy, cz = self.s, self.cy, self.cz
        # The symphysis leans forward; its labial crest is the chin landmark.
        lean0, top_half0 = 2.5 * s, 3.6 * s
        z_front = cz - lean0 - top_half0
        xg, zg = self.gonion[0], self.gonion[2]
        x = np.linspace(0.0, xg, 200)
        # U from the symphysis to the gonion; an exponent above 2 squares
        # the front off like a human chin.
        self.spine = _Arch.from_half(
            np.stack([x, z_front - (z_front - zg) * (x / xg) ** 2.3], axis=1))
        ur = self.u_retro = self.spine.u_at_z(self.z_retro)
        rise = 0.14 * abs(cy)  # curve of Spee: the crest climbs towards the molars
        # Long jaws get relatively slender bodies (the depth grows slower
        # than the bone size).
        crest0, menton, gy = cy + 1.0 * s, cy - 32.0 * s**0.75, self.gonion[1]
        self.y_bottom = _profile([0, 0.2 * ur, 0.6 * ur, ur, 1], [
            menton, menton + 0.05 * (gy - menton), menton + 0.3 * (gy - menton),
            menton + 0.6 * (gy - menton), gy])
        self.y_crest = _profile([0, 0.5 * ur, ur, 0.5 * (ur + 1), 1], [
            crest0, crest0 + 0.45 * rise, crest0 + rise, crest0 + 0.4 * rise, gy + 13.0 * s])
        self.half_bottom = _profile([0, 0.5 * ur, ur, 1], [6.0 * s, 6.5 * s, 7.0 * s, 4.5 * s])
        self.half_top = _profile([0, 0.5 * ur, ur, 1], [top_half0, 4.8 * s, 5.5 * s, 3.5 * s])
        self.lean = _profile([0, 0.25 * ur, ur, 1], [lean0, 0.0, -7.0 * s, -5.0 * s])
        chin_width = 15.0 * s / self.spine.length  # mental protuberance, in u
        self.chin_bulge = lambda u: 4.5 * s * np.exp(-((np.abs(u) / chin_width) ** 2))

    def _teeth_along(self, arch: _Arch, table: np.ndarray, arc_end: float,
                     anchor_y: Callable, up: float) -> tuple[list[_Tooth], np.ndarray]:
        """One side's crowns along ``arch``, widths scaled to end at ``arc_end``.

        Parameters
        ----------
        anchor_y : callable
            u -> height of the cervical line (lower teeth, ``up`` = +1) or of
            the cusp tips (upper teeth, ``up`` = -1, crowns hang down).

        Returns
        -------
        teeth : list of _Tooth
        u : numpy.ndarray
            (n,) arch parameter of each crown centre.
        """
        md_scale = arc_end / table[:, 0].sum()
        size = float(np.sqrt(md_scale * self.s))  # crowns grow with the arch and the bone
        edges = np.concatenate([[0.0], np.cumsum(table[:, 0])]) * md_scale
        us = arch.arc_to_u((edges[:-1] + edges[1:]) / 2)
        teeth = []
        for (md, bl, height, tilt, cusps), u in zip(table, us):
            (px, pz), (tx, tz), (nx, nz) = arch.at(u)
            mesial, buccal = np.array([-tx, 0.0, -tz]), np.array([nx, 0.0, nz])
            # Labial tilt moves the cusp tip outwards, for both jaws.
            occlusal = (np.cos(np.radians(tilt)) * np.array([0.0, up, 0.0])
                        + np.sin(np.radians(tilt)) * buccal)
            buccal = np.cross(occlusal, mesial) * up
            crown = np.array([md * md_scale, height * size, bl * size])
            cervical = np.array([px, anchor_y(u), pz])
            if up < 0:  # anchored at the tip: move up to the cervical line
                cervical = cervical - occlusal * crown[1]
            teeth.append(_Tooth(cervical, np.stack([mesial, occlusal, buccal], axis=1),
                                crown, int(cusps)))
        return teeth, us

    def _build_upper(self, lower_arc_end: float) -> None:
        """Upper arch outside the lower one: overjet in front, buccal overlap behind."""
        s, ur = self.s, self.u_retro
        overjet = _profile([0, 0.3 * ur, ur, 1], [7.5 * s, 5.0 * s, 2.3 * s, 2.3 * s])
        self.upper_arch = self.lower_arch.offset(overjet)
        # Upper crowns overlap the lower ones vertically (overbite): in front
        # of the incisors, outside the buccal cusps. Carving the mandible out
        # of the skull then seats them on the lower teeth.
        overbite = _profile([0, 0.3 * ur, 0.45 * ur, 1], [2.5 * s, 1.5 * s, 1.0 * s, 1.0 * s])
        arc_end = 1.05 * lower_arc_end
        self.upper_teeth, u_upper = self._teeth_along(
            self.upper_arch, _UPPER_TEETH, arc_end,
            lambda u: self.y_occlusal(u) - overbite(u), up=-1.0)
        cervical = [t.center[1] for t in self.upper_teeth]
        self.y_upper_crest = _profile(np.concatenate([[0.0], u_upper[1:], [1.0]]),
                                      np.concatenate([cervical, [cervical[-1]]]))
        self.u_upper_end = float(self.upper_arch.arc_to_u(arc_end))


# ---------------------------------------------------------------------------
# The mandible
# ---------------------------------------------------------------------------


def _body_op(a: _Anatomy) -> _Op:
    """Mandibular body: a section swept along the basal arch, gonion to gonion.

    The section, in the vertical plane across the arch, runs from the lower
    border up to the alveolar crest; it widens towards the base, leans
    lingually at the molars and labially at the symphysis, and bulges
    forward low on the symphysis (the mental protuberance).
    """
    s = a.s

    def fn(X, Y, Z):
        u, n = a.spine.project(X, Z)
        yb, yt = a.y_bottom(u), a.y_crest(u)
        f = np.clip((Y - yb) / (yt - yb), 0.0, 1.0)
        centre = a.lean(u) * f
        half = a.half_bottom(u) + (a.half_top(u) - a.half_bottom(u)) * f
        bulge = a.chin_bulge(u) * np.exp(-(((f - 0.25) / 0.2) ** 2))
        side = np.where(n > centre, n - centre - half - bulge, centre - n - half)
        return _smax(_smax(side, yb - Y, 4.0 * s), Y - yt, 1.5 * s)

    xz = a.spine.xz
    lo = np.array([xz[:, 0].min() - 10 * s, float(a.y_bottom(np.array(0.0))) - 2 * s,
                   xz[:, 1].min() - 8 * s])
    hi = np.array([xz[:, 0].max() + 10 * s, float(a.y_crest(np.array(a.u_retro))) + 2 * s,
                   xz[:, 1].max() + 10 * s])
    return _Op(fn, lo, hi, 0.0, mirrored=False)


def _ramus_outline(a: _Anatomy) -> np.ndarray:
    """Side view (z, y) of the ramus and coronoid process, (m, 2) mm.

    Counter-clockwise from the back of the condylar neck: posterior border,
    gonial angle, lower border (hidden in the body), anterior border,
    coronoid tip, mandibular (sigmoid) notch.
    """
    human = np.array([
        [-3.5, -8], [-4.5, -20], [-3.5, -36], [-2.0, -47], [0.5, -54], [4.5, -58.5],
        [10, -60], [20, -57.5], [32, -48], [42, -37], [41, -30], [37, -21], [33.5, -12],
        [31.0, -4.5], [29.5, -2.5], [27.5, -3.5], [25, -7], [20, -12.5], [14, -15],
        [8, -13.5], [4, -9.5], [2.5, -6],
    ])
    return human * [a.sr, a.sv]


def _ramus_ops(a: _Anatomy) -> list[_Op]:
    """Ramus plate, thickened posterior border, condylar neck and condyle."""
    s, w = a.s, a.w
    outline = _ramus_outline(a)
    plate_half = 3.0 * s

    def plane_x(Z, Y):
        # The rami converge slightly towards the coronoids, and more so low
        # down, where the plate meets the body along the oblique line.
        low = np.clip((-Y / a.sv - 20.0) / 35.0, 0.0, 1.0)
        return 0.48 * w - (0.1 + 0.13 * low) * Z * a.sw / a.sr

    def plate(X, Y, Z):
        # The outline shrunk by the half thickness, then every point within
        # that distance of it: a plate with fully rounded edges.
        inner = np.maximum(_polygon_sdf(Z, Y, outline) + plate_half, 0.0)
        return np.sqrt(inner**2 + (X - plane_x(Z, Y)) ** 2) - plate_half

    (z_lo, y_lo), (z_hi, y_hi) = outline.min(axis=0), outline.max(axis=0)
    x_lo, x_hi = float(plane_x(z_hi, y_lo)), float(plane_x(z_lo, y_hi))
    ops = [_Op(plate, np.array([x_lo - plate_half, y_lo, z_lo]),
               np.array([x_hi + plate_half, y_hi, z_hi]), 3.0 * s)]
    # Posterior border, thicker than the plate, from the neck round the angle.
    border = outline[1:8]
    rim = np.stack([plane_x(border[:, 0], border[:, 1]), border[:, 1], border[:, 0]], axis=1)
    rim_r = np.array([3.3, 3.2, 3.2, 3.4, 3.6, 3.5, 3.2]) * s
    ops.append(_Op(_capsules(rim, rim_r), rim.min(0) - rim_r.max(), rim.max(0) + rim_r.max(),
                   3.0 * s))
    # Condylar neck: flattened front to back, flaring up into the condyle.
    neck_c = np.array([0.487 * w, -8.0 * a.sv, 0.3 * a.sr])
    neck_semi = np.array([6.5 * a.sw, 9.0 * a.sv, 4.2 * s])
    ops.append(_Op(_ellipsoid(neck_c, neck_semi), *_box_of(neck_c, neck_semi), 2.5 * s))
    # Condyle: wider medio-laterally, its long axis turned so the lateral
    # pole points forward (about 15 degrees), centred on the landmark.
    axes = matrix_from_angle(1, -np.radians(15.0))
    semi = np.array([10.0 * a.sw, 5.5 * s, 5.0 * s])
    condyle = np.array([w / 2, 0.0, 0.0])
    ops.append(_Op(_ellipsoid(condyle, semi, axes), *_box_of(condyle, semi.max()), 2.0 * s))
    return ops


def _mandible_ops(a: _Anatomy) -> list[_Op]:
    """Every primitive of the mandible, in blending order."""
    return [_body_op(a), *_ramus_ops(a), *(t.op(0.6 * a.s) for t in a.lower_teeth)]


# ---------------------------------------------------------------------------
# The skull
# ---------------------------------------------------------------------------


def _snout_ops(a: _Anatomy) -> list[_Op]:
    """Maxilla and nose: a block over the upper arch, and the alveolar ridge.

    In top view the block is the upper arch's outline closed behind the
    tuberosities; it rises from the palate to a top that climbs from the
    snout tip to the nasion (flat for a human face, sloping for a long
    snout). The alveolar ridge hangs below the palate along the arch and
    holds the upper teeth, which leaves the palate vaulted between them.
    """
    s, sb = a.s, a.sb
    arch, u_end = a.upper_arch, a.u_upper_end
    rim_out = _profile([0, 0.3 * a.u_retro, u_end, 1], [5.5 * s, 6.5 * s, 8.0 * s, 8.0 * s])
    rim = arch.offset(rim_out)
    keep = np.abs(rim.u) <= u_end
    # Behind the tuberosities the block runs back into the mid-face, however
    # short the tooth row, so snout and braincase always join.
    z_back = min(float(rim.xz[keep][:, 1].min()) - 3.0 * s, 65.0 * sb)
    outline = np.concatenate([rim.xz[keep], [[rim.xz[keep][-1, 0], z_back],
                                             [rim.xz[keep][0, 0], z_back]]])
    z_front = float(outline[:, 1].max())
    y_palate = float(a.y_upper_crest(np.array(0.0))) + 5.0 * s
    y_nasion, z_nasion = max(40.0 * sb, y_palate + 30.0 * s), 72.0 * sb
    snout = max(z_front - z_nasion, 1.0)
    y_tip = max(y_nasion - 0.3 * snout, y_palate + 18.0 * s)
    nose_round = 15.0 * s
    half_width = float(outline[:, 0].max())

    def y_top(X, Z):
        top = y_nasion + (y_tip - y_nasion) * np.clip((Z - z_nasion) / snout, 0.0, 1.0)
        # Round the top off over the tip, and dome it across.
        top = top - 0.5 * np.maximum(Z - z_front + nose_round, 0.0) ** 2 / nose_round
        return top - 0.25 * (top - y_palate) * (X / half_width) ** 2

    def block(X, Y, Z):
        top = y_top(X, Z)
        # The sides lean in as they rise: a broad maxilla, a narrow nasal
        # bridge between the orbits.
        rise = np.clip((Y - y_palate) / (top - y_palate), 0.0, 1.0)
        d = _polygon_sdf(X / (1.0 - 0.45 * rise), Z, outline) * (1.0 - 0.45 * rise)
        return _smax(_smax(d, y_palate - Y, 3.0 * s), Y - top, 6.0 * s)

    lo = np.array([outline[:, 0].min(), y_palate, z_back])
    hi = np.array([outline[:, 0].max(), max(y_nasion, y_tip), z_front])
    ops = [_Op(block, lo, hi, 0.0, mirrored=False)]

    ridge_half = _profile([0, 0.3 * a.u_retro, u_end, 1], [4.5 * s, 5.0 * s, 6.0 * s, 6.0 * s])
    arc_end = float(arch.u_to_arc(u_end))

    def ridge(X, Y, Z):
        u, n = arch.project(X, Z)
        yb = a.y_upper_crest(u) - 1.0 * s
        side = np.abs(n) - ridge_half(u)
        beyond = (arch.u_to_arc(np.abs(u)) - arc_end - 2.0 * s)  # round off behind the molars
        d = _smax(_smax(side, yb - Y, 2.5 * s), Y - y_palate - 4.0 * s, 2.0 * s)
        return _smax(d, beyond, 4.0 * s)

    ops.append(_Op(ridge, np.array([outline[:, 0].min(), y_palate - 20 * s, z_back]),
                   np.array([outline[:, 0].max(), y_palate + 6 * s, z_front]), 3.0 * s,
                   mirrored=False))
    y_front = float(y_top(np.array(0.0), np.array(z_front)))
    nasal_h = 0.3 * (y_front - y_palate)
    nasal_c = np.array([0.0, y_palate + 0.45 * (y_front - y_palate), z_front - 1.0 * s])
    nasal_semi = np.array([0.1 * a.w, nasal_h, 10.0 * s])
    ops.append(_Op(_ellipsoid(nasal_c, nasal_semi), *_box_of(nasal_c, nasal_semi), 2.0 * s,
                   subtract=True, mirrored=False))
    return ops


def _cranium_ops(a: _Anatomy) -> list[_Op]:
    """Braincase, mid-face, cheek bones, zygomatic arches, orbits, brows."""
    s, sb, w = a.s, a.sb, a.w
    vault_c, vault_semi = np.array([0.0, 46.0, -16.0]) * sb, np.array([68.0, 70.0, 92.0]) * sb
    vault = _ellipsoid(vault_c, vault_semi)
    floor_y = 4.0 * s

    def braincase(X, Y, Z):
        # The skull base: cut just above the condyles, lowest in the
        # mid-line and dropping towards the back where the occiput curls under.
        floor = floor_y + 0.25 * np.minimum(Z, 0.0) + 0.004 * X**2 / sb
        return _smax(vault(X, Y, Z), floor - Y, 8.0 * s)

    ops = [_Op(braincase, *_box_of(vault_c, vault_semi), 0.0, mirrored=False)]
    face_c, face_semi = np.array([0.0, 16.0 * sb, 33.0 * sb]), np.array([0.5 * w, 30 * sb, 45 * sb])
    ops.append(_Op(_ellipsoid(face_c, face_semi), *_box_of(face_c, face_semi), 8.0 * s,
                   mirrored=False))
    z_cheek = 56.0 * sb
    cheek_c = np.array([0.48 * w, 8.0 * sb, z_cheek])
    cheek_semi = np.array([9 * a.sw, 12 * sb, 10 * sb])
    ops.append(_Op(_ellipsoid(cheek_c, cheek_semi), *_box_of(cheek_c, cheek_semi), 5.0 * s))
    # Zygomatic arch: from the root above the articular eminence, outside
    # the coronoid process, forward to the cheek bone; two stacked rods
    # give its flat, tall section.
    for dy in (0.0, 3.0 * s):
        arch = np.array([[0.56 * w, 6.0 * s + dy, 2.0 * s], [0.66 * w, 5.0 * s + dy, 18.0 * s],
                         [0.6 * w, 6.0 * s + dy, z_cheek]])
        r = np.array([3.2, 2.8, 3.5]) * s
        ops.append(_Op(_capsules(arch, r), arch.min(0) - r.max(), arch.max(0) + r.max(), 3.0 * s))
    orbit_c = np.array([0.31 * w, 25.0 * sb, 62.0 * sb])
    orbit_semi = np.array([18.0, 16.5, 20.0]) * sb
    # Orbital margin: a ring round each opening, its lateral side set back,
    # thick above (the brow ridge).
    angle = np.linspace(0.0, 2.0 * np.pi, 17)
    ring = np.stack([orbit_c[0] + 19.0 * sb * np.cos(angle),
                     orbit_c[1] + 17.5 * sb * np.sin(angle),
                     (68.0 - 7.0 * np.cos(angle)) * sb], axis=1)
    ring_r = (2.6 + 1.6 * np.maximum(np.sin(angle), 0.0)) * sb
    ops.append(_Op(_capsules(ring, ring_r), ring.min(0) - ring_r.max(), ring.max(0) + ring_r.max(),
                   5.0 * s))
    glabella = np.array([[0.0, 41.0 * sb, 79.0 * sb], [0.12 * w, 41.0 * sb, 77.0 * sb]])
    ops.append(_Op(_capsules(glabella, np.array([5.0, 4.5]) * sb), glabella.min(0) - 5 * sb,
                   glabella.max(0) + 5 * sb, 5.0 * s))
    ops.append(_Op(_ellipsoid(orbit_c, orbit_semi), *_box_of(orbit_c, orbit_semi), 2.0 * s,
                   subtract=True))
    return ops


def _temporal_ops(a: _Anatomy) -> list[_Op]:
    """Temporal bone around each joint: fossa roof, eminence, mastoid, ear."""
    s, w = a.s, a.w

    def blob(center, semi, blend):
        center, semi = np.asarray(center, float), np.asarray(semi, float)
        return _Op(_ellipsoid(center, semi), *_box_of(center, semi), blend)

    ops = [
        blob([0.55 * w, 11.0 * s, -6.0 * s], [13.0 * a.sw, 9.0 * s, 18.0 * s], 6.0 * s),
        # Articular eminence: the ridge in front of the fossa the condyle
        # slides down when the mouth opens.
        blob([0.5 * w, 1.5 * s, 10.5 * s], [11.0 * a.sw, 5.0 * s, 6.0 * s], 4.0 * s),
        blob([0.52 * w, 2.5 * s, -7.5 * s], [8.0 * a.sw, 5.0 * s, 3.0 * s], 3.0 * s),  # postglenoid
        blob([0.5 * w, -6.0 * s, -22.0 * s], [7.0 * a.sw, 12.0 * s, 8.0 * s], 5.0 * s),  # mastoid
    ]
    ear = np.array([[0.56 * w, 6.0 * s, -15.0 * s], [0.75 * w, 6.0 * s, -15.0 * s]])
    ops.append(_Op(_capsules(ear, np.array([3.5, 3.5]) * s), ear.min(0) - 4 * s,
                   ear.max(0) + 4 * s, 1.5 * s, subtract=True))
    base = np.array([[0.0, 3.0 * s, -35.0 * a.sb], [0.0, 3.0 * s, 15.0 * a.sb]])
    ops.append(_Op(_capsules(base, np.array([9.0, 7.0]) * s), base.min(0) - 9 * s,
                   base.max(0) + 9 * s, 6.0 * s, mirrored=False))
    return ops


def _skull_ops(a: _Anatomy) -> list[_Op]:
    """Every primitive of the skull, ending with the mandible carved out.

    Carving the mandible, grown by a joint-space gap, out of the skull makes
    the glenoid fossae fit the condyles and guarantees the two bones do not
    interpenetrate at the neutral pose.
    """
    bone = [*_cranium_ops(a), *_temporal_ops(a), *_snout_ops(a)]
    teeth = [t.op(0.6 * a.s) for t in a.upper_teeth]
    mandible = _mandible_ops(a)
    lo, hi = _bounds(mandible)
    gap = 1.0 * a.s

    def jaw(X, Y, Z):
        return _evaluate(mandible, X[:, 0, 0], Y[0, :, 0], Z[0, 0, :]) - gap

    # Carve orbits, nose and ears only after every bump is in place.
    return [*(op for op in bone if not op.subtract), *teeth, *(op for op in bone if op.subtract),
            _Op(jaw, lo, hi, 0.0, subtract=True, mirrored=False)]


def _skull_focus(a: _Anatomy) -> tuple[np.ndarray, np.ndarray]:
    """Jaw-frame box (lo, hi) of the upper teeth and the face in front of
    the molars: the skull's fine grid goes there, the braincase is coarse."""
    s = a.s
    lo = np.array([0.0, min(t.tip[1] for t in a.lower_teeth) - 3.0 * s, a.z_retro - 12.0 * s])
    hi = np.array([0.45 * a.w, max(t.center[1] for t in a.upper_teeth) + 6.0 * s,
                   a.cz + 20.0 * s])
    return lo, hi


# ---------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------


def _step_scale(a: _Anatomy) -> float:
    """Grid-step scale that keeps vertex counts roughly constant across jaws.

    Surface area grows like length x (width + height); the step grows with
    its square root.
    """
    return float(np.sqrt(a.sl * (a.sw + a.sv) / 2.0))


def _checked_resolution(resolution: float | None) -> float | None:
    if resolution is None:
        return None
    value = float(resolution)
    if not np.isfinite(value) or value <= 0.0:
        raise InputError(f"resolution must be a positive grid step in mm, got {resolution!r}")
    return value


def mandible_mesh(condyle_left, condyle_right, chin, *,
                  resolution: float | None = None) -> trimesh.Trimesh:
    """Procedural mandible for a jaw given by its three neutral landmarks.

    Condyles (ellipsoidal, centred on the landmarks) on their necks, rami
    with coronoid processes and gonial angles, a body following a U-shaped
    arch to the symphysis and chin, and a row of lower teeth whose incisors
    rise from the reference point.

    Parameters
    ----------
    condyle_left, condyle_right : array_like
        (3,) condyle centres, skull space mm (+X is the subject's left).
    chin : array_like
        (3,) the reference point p: labial foot of the lower incisor crowns.
    resolution : float, optional
        Marching-cubes grid step in mm. By default about 2.4 mm for a human
        jaw, scaled with the jaw so any jaw gets some 5,000-6,000 vertices.

    Returns
    -------
    trimesh.Trimesh
        Closed, 2-manifold, outward-wound mesh; float64 vertices (V, 3) in
        skull space mm at the neutral pose. Deterministic.

    Raises
    ------
    LandmarkError
        If the landmarks are degenerate (see the jaw frame).
    InputError
        If ``resolution`` is not a positive number or is too fine.
    """
    frame = _Frame.from_landmarks(condyle_left, condyle_right, chin)
    anatomy = _Anatomy(frame)
    step = _checked_resolution(resolution) or 2.4 * _step_scale(anatomy)
    return _polygonise(_mandible_ops(anatomy), frame, step)


def skull_mesh(condyle_left, condyle_right, chin, *,
               resolution: float | None = None) -> trimesh.Trimesh:
    """Procedural skull matching :func:`mandible_mesh` for the same landmarks.

    Braincase, face with orbits and nasal opening, cheek bones and
    zygomatic arches, temporal bones with glenoid fossae, articular
    eminences and mastoids, and an upper dental arch in occlusion with the
    lower one (upper incisors in front of and overlapping the lower ones).
    The mandible, grown by a joint-space gap of about 1 mm, is carved out,
    so the two bones never interpenetrate at the neutral pose.

    Parameters
    ----------
    condyle_left, condyle_right, chin : array_like
        (3,) neutral landmarks, skull space mm, as for :func:`mandible_mesh`.
    resolution : float, optional
        Grid step in mm around the teeth and the face; the braincase uses
        1.8 times that. By default about 2.3 mm for a human, scaled with the
        jaw (some 7,000-15,000 vertices).

    Returns
    -------
    trimesh.Trimesh
        Closed, 2-manifold, outward-wound mesh; float64 vertices (V, 3) in
        skull space mm. Deterministic.

    Raises
    ------
    LandmarkError
        If the landmarks are degenerate.
    InputError
        If ``resolution`` is not a positive number or is too fine.
    """
    frame = _Frame.from_landmarks(condyle_left, condyle_right, chin)
    anatomy = _Anatomy(frame)
    fine = _checked_resolution(resolution) or 2.3 * _step_scale(anatomy)
    return _polygonise(_skull_ops(anatomy), frame, fine, 1.8 * fine, _skull_focus(anatomy))
