"""Reading a character asset's mandible and skull meshes (for retargeting onto it)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Usd, UsdGeom

from usdjaw.author.asset_space import AssetSpace, asset_space
from usdjaw.author.rig_prim import MANDIBLE, find_jaw_rigs
from usdjaw.author.skel_asset import all_prims, mesh_rest_points, start_time
from usdjaw.author.stage import open_stage
from usdjaw.solve.transforms import transform_points
from usdjaw.errors import MeshError
from usdjaw.io.mesh import MESH_SUFFIXES, load_mesh

__all__ = ["CharacterMeshes", "SimpleMesh", "read_character_meshes", "triangles"]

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


def triangles(mesh: UsdGeom.Mesh, where: str) -> np.ndarray:
    """``(F, 3)`` vertex indices of a Mesh's polygons, fan-triangulated."""
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], dtype=np.intp)
    indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], dtype=np.intp)
    if counts.size == 0 or counts.sum() != indices.size or counts.min() < 3:
        raise MeshError(f"{where}: faceVertexCounts and faceVertexIndices do not describe polygons")
    if (counts == 3).all():
        return indices.reshape(-1, 3)
    if (indices < 0).any():
        raise MeshError(f"{where}: faceVertexIndices has negative entries")
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    # Fan triangulation keeps every polygon's first vertex: exact for the convex faces of scanned
    # teeth and DCC quads. Vectorised: a 2M-vertex quad mesh is ~4M triangles.
    per_face = counts - 2
    first = np.repeat(starts, per_face)
    k = np.arange(per_face.sum()) - np.repeat(np.cumsum(per_face) - per_face, per_face)
    return indices[np.stack([first, first + k + 1, first + k + 2], axis=1)]


def _mesh(stage: Usd.Stage, prim: Usd.Prim, path: Path, space: AssetSpace, time: Usd.TimeCode) -> SimpleMesh:
    where = f"{path}:{prim.GetPath()}"
    points = transform_points(space.skull_from_world(), mesh_rest_points(stage, prim, str(path), time))
    return SimpleMesh(points, triangles(UsdGeom.Mesh(prim), where), where)


def _named(meshes: list[Usd.Prim], names: tuple[str, ...]) -> list[Usd.Prim]:
    return [p for p in meshes if any(n in p.GetName().lower() for n in names)]


def read_character_meshes(path: os.PathLike | str, units: str = "mm", time: float | None = None) -> CharacterMeshes:
    """The mandible (and skull, if any) of a character: a USD asset or a mandible mesh file.

    In USD the mandible is the target of a JawRig's ``jaw:mandible``, else the
    one Mesh named like ``*mandible*`` / ``*jaw*``; the skull a Mesh named
    ``*skull*`` / ``*maxilla*`` / ``*cranium*``. Points are converted to mm
    and to skull (world) space; a mesh file's coordinates are in ``units``
    ("mm", "cm" or "m", see :func:`usdjaw.io.mesh.load_mesh`). A USD asset's
    meshes are read through instance proxies, at their skinned rest or at
    ``time`` (default: the asset's start time), converted from its units and
    up axis into skull space (:mod:`usdjaw.author.asset_space`).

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
    space = asset_space(stage, str(path))
    when = start_time(stage) if time is None else Usd.TimeCode(time)
    meshes = [p for p in all_prims(stage) if p.IsA(UsdGeom.Mesh)]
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
    return CharacterMeshes(_mesh(stage, mandible, path, space, when),
                           _mesh(stage, skulls[0], path, space, when) if skulls else None)
