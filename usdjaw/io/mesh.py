"""Meshes (OBJ / PLY / STL) through trimesh, in skull space at the neutral pose."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from usdjaw.errors import MeshError, OutOfMemoryError
from usdjaw.io.landmarks import UNITS_TO_MM

__all__ = ["MESH_SUFFIXES", "MESH_UNITS", "load_mesh", "load_mesh_vertices", "mesh_memory"]

MESH_SUFFIXES = (".obj", ".ply", ".stl")

#: No vertex of a skull-space mesh lies farther from the origin than this (100 m).
MAX_COORDINATE_MM = 1e5

#: Units a mesh file's coordinates may be in (``--units``); meshes are converted to mm on reading.
MESH_UNITS = tuple(UNITS_TO_MM)


@contextmanager
def mesh_memory(source: object, n_vertices: int | None, doing: str) -> Iterator[None]:
    """Turn a :class:`MemoryError` inside the block into an :class:`~usdjaw.errors.OutOfMemoryError` naming the mesh.

    Parameters
    ----------
    source : path or str
        The mesh file, for the message.
    n_vertices : int, optional
        Its vertex count (unknown while it is being read).
    doing : str
        What ran out of memory, e.g. ``"fitting"``.
    """
    try:
        yield
    except MemoryError as exc:
        if isinstance(exc, OutOfMemoryError):
            raise
        size = f" ({n_vertices:,} vertices)" if n_vertices is not None else ""
        raise OutOfMemoryError(
            f"{source}{size}: out of memory {doing}; decimate the mesh or use a machine with more memory"
        ) from None


def load_mesh(path: os.PathLike | str, units: str = "mm"):
    """Read a triangle mesh with trimesh, without processing that would reorder vertices.

    Parameters
    ----------
    path : path-like
        An OBJ, PLY or STL file.
    units : {"mm", "cm", "m"}
        The unit of the file's coordinates; the returned vertices are in mm.

    Returns
    -------
    trimesh.Trimesh
        Vertices in mm.

    Raises
    ------
    MeshError
    OutOfMemoryError
        When the file is too large to read here.
    """
    import trimesh

    path = Path(path)
    if units not in UNITS_TO_MM:
        raise MeshError(f"{path}: unknown mesh units {units!r}; use one of {', '.join(MESH_UNITS)}")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise MeshError(f"{path}: unsupported mesh format; use one of {', '.join(MESH_SUFFIXES)}")
    if path.is_dir():
        raise MeshError(f"{path}: is a folder, not a mesh file; give the {path.suffix or 'OBJ'} file's path")
    if not path.is_file():
        raise MeshError(f"{path}: mesh file not found")
    try:
        with mesh_memory(path, None, f"reading it ({path.stat().st_size / 2**20:.0f} MB)"):
            mesh = trimesh.load(path, force="mesh", process=False)
    except OutOfMemoryError:
        raise
    except ImportError:
        # trimesh reaches for optional decoders (charset_normalizer, ...) on bytes it cannot read as text.
        raise MeshError(f"{path}: cannot read it as a {path.suffix[1:].upper()} mesh (not text or a known "
                        "binary layout); export it again as OBJ, PLY or STL") from None
    except Exception as exc:  # trimesh raises many types for bad files
        raise MeshError(f"{path}: cannot read it as a {path.suffix[1:].upper()} mesh ({exc})") from None
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))))
    if len(vertices) == 0:
        raise MeshError(f"{path}: the mesh has no vertices")
    if len(getattr(mesh, "faces", ())) == 0:
        raise MeshError(f"{path}: the mesh has no faces (a point cloud?); usdjaw needs a triangle mesh")
    faces = np.asarray(mesh.faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        # trimesh reads a short "v 1 2" line by regrouping every vertex's numbers.
        raise MeshError(f"{path}: the vertices (shape {vertices.shape}) or triangles (shape {faces.shape}) do not "
                        "have 3 entries each; a vertex line with fewer than 3 coordinates?")
    if faces.min() < 0 or faces.max() >= len(vertices):
        bad = int(np.flatnonzero((faces < 0).any(axis=1) | (faces >= len(vertices)).any(axis=1))[0])
        raise MeshError(f"{path}: face {bad} refers to vertex {faces[bad].tolist()} but the mesh has {len(vertices)} "
                        "vertices (numbered from 1 in OBJ, from 0 in PLY); export the mesh again")
    if units != "mm":
        vertices = vertices * UNITS_TO_MM[units]
        mesh.vertices = vertices
    finite = np.isfinite(vertices).all(axis=1)
    if not finite.all():
        raise MeshError(f"{path}: vertex {int(np.flatnonzero(~finite)[0])} has NaN or infinite coordinates")
    far = np.abs(vertices).max(axis=1) > MAX_COORDINATE_MM
    if far.any():
        i = int(np.flatnonzero(far)[0])
        raise MeshError(f"{path}: vertex {i} lies {np.abs(vertices[i]).max():.3g} mm from the origin (more than "
                        f"{MAX_COORDINATE_MM:g}); a stray vertex, or a mesh in other units than {units} (see --units)")
    return mesh


def load_mesh_vertices(path: os.PathLike | str, units: str = "mm") -> np.ndarray:
    """Vertices of a mesh file in mm, shape (N, 3) float64; ``units`` as for :func:`load_mesh`."""
    return np.asarray(load_mesh(path, units).vertices, dtype=np.float64)
