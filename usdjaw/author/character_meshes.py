"""Reading a character asset's mandible and skull meshes (for retargeting onto it)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Usd, UsdGeom

from usdjaw.author.asset_space import AssetSpace, asset_space
from usdjaw.author.rig_prim import MANDIBLE, find_jaw_rigs
from usdjaw.author.skel_asset import find_jaw_joint, find_mesh, mesh_rest_points, start_time
from usdjaw.author.stage import open_stage
from usdjaw.errors import InputError, MeshError
from usdjaw.io.mesh import MESH_SUFFIXES, load_mesh

__all__ = ["MANDIBLE_NAMES", "SKULL_NAMES", "CharacterMeshes", "SimpleMesh", "read_character_meshes", "triangles"]

MANDIBLE_NAMES = ("mandible", "jaw")
SKULL_NAMES = ("skull", "maxilla", "cranium", "head")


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
    points = space.skull_points(mesh_rest_points(stage, prim, str(path), time))
    return SimpleMesh(points, triangles(UsdGeom.Mesh(prim), where), where)


def read_character_meshes(path: os.PathLike | str, units: str = "mm", time: float | None = None, *,
                          jaw_joint: str | None = None, mandible_prim: str | None = None,
                          skull_prim: str | None = None) -> CharacterMeshes:
    """The mandible (and skull, if any) of a character: a USD asset or a mandible mesh file.

    In USD the mandible is ``mandible_prim``, else the target of a JawRig's
    ``jaw:mandible``, else the Mesh skinned mostly to the jaw joint
    (``jaw_joint`` or the joint named like a jaw), else the one Mesh named
    like ``*mandible*`` / ``*jaw*``; the skull ``skull_prim`` or a Mesh named
    ``*skull*`` / ``*maxilla*`` / ``*cranium*`` / ``*head*``. A USD asset's
    meshes are read through instance proxies, at their skinned rest or at
    ``time`` (default: the asset's start time), converted from its units and
    up axis into skull space (:mod:`usdjaw.author.asset_space`). A mesh
    file's coordinates are in ``units`` ("mm", "cm" or "m", see
    :func:`usdjaw.io.mesh.load_mesh`).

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
    mandible = None
    if mandible_prim is None:
        for rig in find_jaw_rigs(stage):
            targets = rig.GetRelationship(MANDIBLE).GetTargets()
            if targets:
                mandible = stage.GetPrimAtPath(targets[0])
    if mandible is None:
        try:
            joint = find_jaw_joint(stage, str(path), jaw_joint, when)
        except InputError:
            if jaw_joint is not None:
                raise
            joint = None  # a skeleton without a jaw-like joint: find the mandible by its name
        mandible = find_mesh(stage, str(path), mandible_prim, MANDIBLE_NAMES, "mandible", joint)
    skull = find_mesh(stage, str(path), skull_prim, SKULL_NAMES, "skull", exclude=mandible, required=False)
    return CharacterMeshes(_mesh(stage, mandible, path, space, when),
                           _mesh(stage, skull, path, space, when) if skull is not None else None)
