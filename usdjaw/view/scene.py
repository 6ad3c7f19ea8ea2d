"""What the viewer shows, read from a rig's character layer.

Everything is in skull space, millimetres: the skull and the mandible at
the neutral pose, the envelope as a surface (the unit cube's boundary
mapped through the envelope) and as the guide curves the layer stores, the
RBF centres, and the Eq. 15 measure of the corpus chin points, carried onto
the envelope surface as a colour.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from usdjaw.errors import InputError
from usdjaw.solve.empirical import EmpiricalJawRig
from usdjaw.solve.envelope import Envelope

__all__ = ["Mesh", "RigScene", "envelope_surface", "load_scene", "blue_to_red"]

#: Samples per edge of each face of the unit cube for the envelope surface: 24 gives 6 x 2 x 24^2 = 6912
#: triangles, smooth to the eye at the viewer's distance and sent once.
SURFACE_SAMPLES = 24

#: Corpus samples averaged (inverse distance) for the Eq. 15 colour of one surface vertex.
_NEIGHBOURS = 8


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh: vertices (V, 3) float64 mm, faces (F, 3) int32."""

    vertices: np.ndarray
    faces: np.ndarray


@dataclass(frozen=True)
class RigScene:
    """The rig and everything drawn around it.

    Attributes
    ----------
    path : Path
        The layer it was read from.
    prim_path : str
        The JawRig prim.
    rig : EmpiricalJawRig
    mandible : Mesh or None
        Neutral pose, skull space; None for a standalone rig.
    skull : Mesh or None
    surface : Mesh
        The envelope's boundary surface.
    surface_measure : ndarray, shape (V,) or None
        Eq. 15 at each surface vertex (from the nearest corpus samples); None
        when the layer stores no measure.
    curves : list of ndarray (K, 3)
        The envelope guide polylines.
    centers : ndarray, shape (M, 3)
        RBF centres.
    """

    path: Path
    prim_path: str
    rig: EmpiricalJawRig
    mandible: Mesh | None
    skull: Mesh | None
    surface: Mesh
    surface_measure: np.ndarray | None
    curves: list[np.ndarray]
    centers: np.ndarray

    def fingerprint(self) -> np.ndarray:
        """The rig's jaw frame and neutral chin, (19,): what a take or an animation must agree with."""
        return np.concatenate([self.rig.frame.reshape(-1)[:16], self.rig.reference_point])


def envelope_surface(envelope: Envelope, samples: int = SURFACE_SAMPLES) -> Mesh:
    """The envelope's boundary: each face of the unit cube, sampled ``samples`` x ``samples``, mapped to mm.

    Returns
    -------
    Mesh
        ``6 (samples + 1)^2`` vertices (shared edges are duplicated, so each
        face keeps its own normals) and ``12 samples^2`` triangles.
    """
    u = np.linspace(0.0, 1.0, samples + 1)
    a, b = np.meshgrid(u, u, indexing="ij")
    a, b = a.reshape(-1), b.reshape(-1)
    n = samples + 1
    quads = np.array([[i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1]
                      for i in range(samples) for j in range(samples)], dtype=np.int32)
    grid_faces = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    points, faces = [], []
    for axis in range(3):
        for side in (0.0, 1.0):
            s = np.empty((len(a), 3))
            others = [k for k in range(3) if k != axis]
            s[:, axis], s[:, others[0]], s[:, others[1]] = side, a, b
            faces.append(grid_faces + len(points) * len(a))
            points.append(envelope.points(s))
    return Mesh(np.concatenate(points), np.concatenate(faces).astype(np.int32))


def blue_to_red(values: np.ndarray, top: float | None = None) -> np.ndarray:
    """Colours (N, 3) uint8 from blue (0) to red (``top``, by default the largest value)."""
    v = np.asarray(values, dtype=np.float64)
    top = float(v.max(initial=0.0)) if top is None else float(top)
    u = np.clip(v / top, 0.0, 1.0) if top > 0 else np.zeros_like(v)
    return (np.stack([u, 0.2 + 0.0 * u, 1.0 - u], axis=1) * 255).astype(np.uint8)


def _spread(points: np.ndarray, values: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Inverse-distance average of the nearest samples' values at each target point."""
    k = min(_NEIGHBOURS, len(points))
    dist, idx = cKDTree(points).query(targets, k=k)
    dist, idx = dist.reshape(len(targets), k), idx.reshape(len(targets), k)
    w = 1.0 / np.maximum(dist, 1e-6)
    return (w * values[idx]).sum(axis=1) / w.sum(axis=1)


def load_scene(path: os.PathLike | str, prim_path: str | None = None) -> RigScene:
    """Read the rig, its meshes and guides from a character layer (or a layer over one).

    Raises
    ------
    InputError
        When the layer does not open or holds no JawRig (the message says how to make one).
    """
    from pxr import UsdGeom

    from usdjaw.author.character_meshes import read_character_meshes
    from usdjaw.author.rig_files import open_rig
    from usdjaw.author.stage import millimetres_per_unit
    from usdjaw.errors import MeshError

    path = Path(path)
    stage, prim, rig = open_rig(path, prim_path)
    try:
        meshes = read_character_meshes(path)
        mandible = Mesh(meshes.mandible.vertices, np.asarray(meshes.mandible.faces, dtype=np.int32))
        skull = None if meshes.skull is None else Mesh(meshes.skull.vertices, np.asarray(meshes.skull.faces, np.int32))
    except MeshError:
        mandible = skull = None  # a standalone rig: the guides and the chin still show the motion
    scale = millimetres_per_unit(stage)
    curves = []
    guide = UsdGeom.BasisCurves(prim.GetChild("Envelope"))
    if guide:
        points = np.asarray(guide.GetPointsAttr().Get() or [], dtype=np.float64) * scale
        counts = np.asarray(guide.GetCurveVertexCountsAttr().Get() or [], dtype=np.intp)
        curves = np.split(points, np.cumsum(counts)[:-1]) if counts.size else []
    surface = envelope_surface(rig.envelope)
    measure = None
    samples = UsdGeom.Points(prim.GetChild("Bijectivity"))
    if samples:
        where = np.asarray(samples.GetPointsAttr().Get() or [], dtype=np.float64) * scale
        values = UsdGeom.PrimvarsAPI(samples.GetPrim()).GetPrimvar("jaw:bijectivity").Get()
        if values is not None and len(values) == len(where) and len(where):
            measure = _spread(where, np.asarray(values, dtype=np.float64), surface.vertices)
    if not len(rig.manifold.centers):
        raise InputError(f"{path}: the JawRig at {prim.GetPath()} has no RBF centres")
    return RigScene(path, str(prim.GetPath()), rig, mandible, skull, surface, measure, curves,
                    np.asarray(rig.manifold.centers, dtype=np.float64))
