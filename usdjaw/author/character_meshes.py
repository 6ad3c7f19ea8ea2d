"""Reading a character asset's mandible and skull meshes (for retargeting onto it)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Usd, UsdGeom

from usdjaw.author.rig_prim import MANDIBLE, find_jaw_rigs
from usdjaw.author.stage import millimetres_per_unit, open_stage
from usdjaw.errors import MeshError
from usdjaw.io.mesh import MESH_SUFFIXES, load_mesh

__all__ = ["CharacterMeshes", "SimpleMesh", "read_character_meshes"]

_MANDIBLE_NAMES = ("mandible", "jaw")
_SKULL_NAMES = ("skull", "maxilla", "cranium")


@dataclass(frozen=True)
class SimpleMesh:
    vertices: np.ndarray  # (V, 3) mm, skull space
    faces: np.ndarray  # (F, 3)
    source: str  # file, and prim path for USD


@dataclass(frozen=True)
class CharacterMeshes:
    mandible: SimpleMesh
    skull: SimpleMesh | None


def _triangles(mesh: UsdGeom.Mesh, where: str) -> np.ndarray:
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], dtype=np.intp)
    indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], dtype=np.intp)
    if counts.size == 0 or counts.sum() != indices.size or counts.min() < 3:
        raise MeshError(f"{where}: faceVertexCounts and faceVertexIndices do not describe polygons")
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    # Fan triangulation keeps every polygon's first vertex: exact for the convex faces of scanned teeth.
    tris = [np.stack([np.full(c - 2, s), s + np.arange(1, c - 1), s + np.arange(2, c)], axis=1) for s, c in zip(starts, counts)]
    return indices[np.concatenate(tris)]


def _mesh(prim: Usd.Prim, path: Path, scale: float) -> SimpleMesh:
    where = f"{path}:{prim.GetPath()}"
    mesh = UsdGeom.Mesh(prim)
    points = np.asarray(mesh.GetPointsAttr().Get() or [], dtype=np.float64)
    if points.ndim != 2 or len(points) < 3 or not np.isfinite(points).all():
        raise MeshError(f"{where}: the mesh has no (finite) points")
    world = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default())).T
    points = (points @ world[:3, :3].T + world[:3, 3]) * scale
    return SimpleMesh(points, _triangles(mesh, where), where)


def _named(meshes: list[Usd.Prim], names: tuple[str, ...]) -> list[Usd.Prim]:
    return [p for p in meshes if any(n in p.GetName().lower() for n in names)]


def read_character_meshes(path: os.PathLike | str, units: str = "mm") -> CharacterMeshes:
    """The mandible (and skull, if any) of a character: a USD asset or a mandible mesh file.

    In USD the mandible is the target of a JawRig's ``jaw:mandible``, else the
    one Mesh named like ``*mandible*`` / ``*jaw*``; the skull a Mesh named
    ``*skull*`` / ``*maxilla*`` / ``*cranium*``. Points are converted to mm
    and to skull (world) space; a mesh file's coordinates are in ``units``
    ("mm", "cm" or "m", see :func:`usdjaw.io.mesh.load_mesh`).

    Raises
    ------
    MeshError, InputError
        When the file does not open, or the mandible cannot be told apart.
    """
    path = Path(path)
    if path.suffix.lower() in MESH_SUFFIXES:
        mesh = load_mesh(path, units)
        return CharacterMeshes(SimpleMesh(np.asarray(mesh.vertices, float), np.asarray(mesh.faces), str(path)), None)
    stage = open_stage(path)
    scale = millimetres_per_unit(stage)
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    mandible = None
    for rig in find_jaw_rigs(stage):
        targets = rig.GetRelationship(MANDIBLE).GetTargets()
        if targets:
            mandible = stage.GetPrimAtPath(targets[0])
    if mandible is None:
        found = _named(meshes, _MANDIBLE_NAMES)
        if len(found) != 1:
            listed = ", ".join(str(p.GetPath()) for p in (found or meshes)) or "none"
            raise MeshError(
                f"{path}: cannot tell which Mesh is the mandible (candidates: {listed}); name it '*mandible*' "
                "or pass the mandible as an OBJ/PLY/STL"
            )
        mandible = found[0]
    skulls = [p for p in _named(meshes, _SKULL_NAMES) if p != mandible]
    return CharacterMeshes(_mesh(mandible, path, scale), _mesh(skulls[0], path, scale) if skulls else None)
