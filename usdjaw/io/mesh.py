"""Meshes (OBJ / PLY / STL) through trimesh, in skull space at the neutral pose."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from usdjaw.errors import MeshError

__all__ = ["MESH_SUFFIXES", "load_mesh", "load_mesh_vertices"]

MESH_SUFFIXES = (".obj", ".ply", ".stl")


def load_mesh(path: os.PathLike | str):
    """Read a triangle mesh with trimesh, without processing that would reorder vertices.

    Returns
    -------
    trimesh.Trimesh

    Raises
    ------
    MeshError
    """
    import trimesh

    path = Path(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise MeshError(f"{path}: unsupported mesh format; use one of {', '.join(MESH_SUFFIXES)}")
    if not path.is_file():
        raise MeshError(f"{path}: mesh file not found")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for bad files
        raise MeshError(f"{path}: cannot read mesh ({exc})") from None
    if len(getattr(mesh, "vertices", ())) == 0:
        raise MeshError(f"{path}: the mesh has no vertices")
    if not np.isfinite(mesh.vertices).all():
        raise MeshError(f"{path}: the mesh has NaN or infinite vertex coordinates")
    return mesh


def load_mesh_vertices(path: os.PathLike | str) -> np.ndarray:
    """Vertices of a mesh file, shape (N, 3) float64."""
    return np.asarray(load_mesh(path).vertices, dtype=np.float64)
