"""The marker-cube JSON (docs/file-formats.md#marker-cubes-json): cubes as built, read and checked, and written.

A cube may give its own edge (``size_mm``), and a face may give its tag's
four corners in the cube frame (``{"tag": id, "corners_mm": [...]}``) for a
tag glued turned, smaller, larger or off centre; faces given as a bare tag
id follow the built-in convention (:func:`usdjaw.capture.rig_layout.face_corners`).
The data model is :class:`usdjaw.capture.rig_layout.CubeLayout`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from usdjaw.capture.rig_layout import (
    _FORMAT,
    FACE_NAMES,
    Cube,
    CubeLayout,
    _read_json,
    _rotation_problem,
    _write_json,
    aruco_dictionary,
    face_frame,
    json_array,
    json_number,
)
from usdjaw.errors import CaptureError

__all__ = ["CORNER_TOLERANCE_MM", "layout_from_json", "load_cubes", "save_cubes", "tag_corner_problem"]

#: How far given tag corners may be from a square lying on its face, mm: a printed tag's corners measured
#: to a few hundredths of a millimetre; farther is a typing or measuring mistake, and would bias the poses
#: by about as much.
CORNER_TOLERANCE_MM = 0.05

_FIX = "list the printed tag's corners top-left, top-right, bottom-right, bottom-left as seen from outside"


def save_cubes(path: os.PathLike | str, layout: CubeLayout, force: bool = False) -> Path:
    """Write a marker-cube JSON (docs/file-formats.md#marker-cubes-json), atomically."""
    return _write_json(path, layout.to_json(), force)


def tag_corner_problem(corners: np.ndarray, face: str, size: float) -> str | None:
    """Why four tag corners cannot be a tag printed on ``face`` of a cube of edge ``size``, or None.

    Checked in this order, each within :data:`CORNER_TOLERANCE_MM`: the
    corners lie in one plane, they form a square, the square lies on the
    face's plane and inside the face, and it reads unmirrored from outside.

    Parameters
    ----------
    corners : ndarray, shape (4, 3)
        Cube frame, mm, OpenCV order.
    face : str
        One of :data:`~usdjaw.capture.rig_layout.FACE_NAMES`.
    size : float
        Cube edge, mm.
    """
    tol = CORNER_TOLERANCE_MM
    q = np.asarray(corners, float)
    mid = q.mean(0)
    normal = np.linalg.svd(q - mid)[2][2]
    off = np.abs((q - mid) @ normal)
    if off.max() > tol:
        return (f"are not planar (corner {int(off.argmax())} is {off.max():.3g} mm off the plane of the others); "
                f"{_FIX}")
    edges = np.linalg.norm(q - np.roll(q, -1, axis=0), axis=1)
    edge = edges.mean()
    if edge < 10 * tol:
        return f"span {edge:.3g} mm: too small for a tag (or repeated); {_FIX}"
    diagonals = np.linalg.norm(q[[2, 3]] - q[[0, 1]], axis=1)
    worst = max(np.abs(edges - edge).max(), np.abs(diagonals - edge * np.sqrt(2.0)).max() / np.sqrt(2.0))
    if worst > tol:
        return (f"are not a square (edges {', '.join(f'{e:.3g}' for e in edges)} mm, diagonals "
                f"{', '.join(f'{d:.3g}' for d in diagonals)} mm); {_FIX}")
    c, u, v = face_frame(face, size)
    n = np.cross(v, u)
    height = (q - c) @ n
    if np.abs(height).max() > tol:
        k = int(np.abs(height).argmax())
        return (f"are not on face {face} of a {size:g} mm cube (corner {k} is {height[k]:+.3g} mm off the face's "
                "plane); give cube-frame coordinates, origin at the cube's centre")
    inside = np.abs(np.stack([(q - c) @ u, (q - c) @ v], 1)).max()
    if inside > 0.5 * size + tol:
        return f"reach {inside - 0.5 * size:.3g} mm past the edge of face {face}; a tag lies within its face"
    if np.cross(q[1] - q[0], q[3] - q[0]) @ n > 0:
        return f"go the wrong way round (the tag would read mirrored from outside); {_FIX}"
    return None


def _face(path: Path, name: str, face: str, value, size: float, n_tags: int) -> tuple[int, np.ndarray | None]:
    """A face's tag id and, when given, its corners (4, 3)."""
    at = f"{path}: cube {name}: face {face}"
    corners = None
    if isinstance(value, dict):
        unknown = sorted(set(value) - {"tag", "corners_mm"})
        if unknown or "tag" not in value or "corners_mm" not in value:
            raise CaptureError(f"{at}: a face is a tag id or an object {{\"tag\": id, \"corners_mm\": [[x, y, z] x 4]}}"
                               f", got keys {', '.join(sorted(value)) or 'none'}; {_FORMAT}")
        corners = json_array(value["corners_mm"], (4, 3), f"{at}: corners_mm")
        problem = tag_corner_problem(corners, face, size)
        if problem:
            raise CaptureError(f"{at}: corners_mm {problem}")
        value = value["tag"]
    tag = json_number(value, f"{at}: tag id", integer=True)
    if not 0 <= tag < n_tags:
        raise CaptureError(f"{at}: tag id {tag} is not in the dictionary (ids 0..{n_tags - 1}); use a printed tag's "
                           "id, or a larger dictionary")
    return tag, corners


def _cube(path: Path, i: int, item, n_tags: int, cube_size: float, tag_size: float) -> Cube:
    if not isinstance(item, dict):
        raise CaptureError(f"{path}: cube #{i} must be a JSON object with name, bone, faces; {_FORMAT}")
    name = item.get("name")
    if not isinstance(name, str) or not name.strip():
        raise CaptureError(f"{path}: cube #{i}: name must be a non-empty string, got {json.dumps(name)[:40]}")
    bone = item.get("bone")
    if bone not in ("skull", "jaw"):
        raise CaptureError(f"{path}: cube {name}: bone must be 'skull' or 'jaw', got {json.dumps(bone)[:40]}")
    faces = item.get("faces")
    if not isinstance(faces, dict) or not faces:
        raise CaptureError(f"{path}: cube {name}: faces must be an object of face -> tag id, faces among "
                           f"{', '.join(FACE_NAMES)}")
    size = None
    if item.get("size_mm") is not None:
        size = json_number(item["size_mm"], f"{path}: cube {name}: size_mm", positive=True)
    edge = cube_size if size is None else size
    out, corners = {}, {}
    for face, value in faces.items():
        if face not in FACE_NAMES:
            raise CaptureError(f"{path}: cube {name}: unknown face {face!r}; faces are {', '.join(FACE_NAMES)}")
        out[face], given = _face(path, name, face, value, edge, n_tags)
        if given is not None:
            corners[face] = given
        elif tag_size > edge:
            raise CaptureError(f"{path}: cube {name}: face {face}: tag_size_mm {tag_size:g} is larger than the cube "
                               f"({edge:g} mm); give the face's corners_mm, or a smaller tag_size_mm")
    pose = None
    if item.get("pose_in_bone") is not None:
        pose = json_array(item["pose_in_bone"], (4, 4), f"{path}: cube {name}: pose_in_bone")
        problem = _rotation_problem(pose[:3, :3])
        if problem or np.abs(pose[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-9:
            raise CaptureError(f"{path}: cube {name}: pose_in_bone {problem or 'must end in the row 0 0 0 1'}")
    return Cube(name, bone, out, pose, size, corners)


def load_cubes(path: os.PathLike | str) -> CubeLayout:
    """Read and check a marker-cube JSON (docs/file-formats.md#marker-cubes-json).

    Raises
    ------
    CaptureError
        Naming the file, the cube, the face or key at fault.
    """
    path = Path(path)
    return layout_from_json(_read_json(path, "cubes"), path)


def layout_from_json(doc, path: os.PathLike | str) -> CubeLayout:
    """Check a parsed marker-cube JSON document; ``path`` names where it came from in the messages.

    Raises
    ------
    CaptureError
        As :func:`load_cubes`.
    """
    if not isinstance(doc, dict):
        raise CaptureError(f"{path}: expected a JSON object with dictionary, cube_size_mm, tag_size_mm, cubes; "
                           f"{_FORMAT}")
    missing = [k for k in ("dictionary", "cube_size_mm", "tag_size_mm", "cubes") if k not in doc]
    if missing:
        raise CaptureError(f"{path}: missing {', '.join(missing)}; {_FORMAT}")
    dictionary = aruco_dictionary(doc["dictionary"], f"{path}: dictionary")
    n_tags = int(dictionary.bytesList.shape[0])
    cube_size = json_number(doc["cube_size_mm"], f"{path}: cube_size_mm", positive=True)
    tag_size = json_number(doc["tag_size_mm"], f"{path}: tag_size_mm", positive=True)
    if not isinstance(doc["cubes"], list) or not doc["cubes"]:
        raise CaptureError(f"{path}: cubes must be a non-empty list; {_FORMAT}")
    layout = CubeLayout(doc["dictionary"], cube_size, tag_size)
    layout.cubes = [_cube(path, i, item, n_tags, cube_size, tag_size) for i, item in enumerate(doc["cubes"])]
    names = [c.name for c in layout.cubes]
    if len(set(names)) != len(names):
        raise CaptureError(f"{path}: cube names repeat ({', '.join(sorted({n for n in names if names.count(n) > 1}))})"
                           "; give every cube its own name")
    owner: dict[int, str] = {}
    for c in layout.cubes:
        for face, tag in c.faces.items():
            if tag in owner:
                raise CaptureError(f"{path}: tag id is used twice: {tag} on {owner[tag]} and cube {c.name} face {face}; "
                                   "every face needs its own id")
            owner[tag] = f"cube {c.name} face {face}"
    for bone in ("skull", "jaw"):
        if not any(c.bone == bone for c in layout.cubes):
            raise CaptureError(f"{path}: no cube on the {bone}; tracking needs at least one per bone")
    return layout
