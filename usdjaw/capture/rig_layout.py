"""Camera rig and marker-cube layout: the data model and JSON files of docs/file-formats.md#capture-files.

Cameras follow OpenCV: ``x_cam = R x_world + t``, pixels from ``K`` and the
distortion ``dist``; world lengths are millimetres. A marker cube carries one
ArUco tag (with a white border) on each of its six faces; the 3D corners of a
face's tag are in OpenCV's order (top-left, top-right, bottom-right,
bottom-left as seen from outside the cube).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from usdjaw.errors import CaptureError
from usdjaw.io.atomic import atomic_outputs
from usdjaw.solve.landmarks import check_landmarks

__all__ = [
    "FACE_NAMES",
    "Camera",
    "CubeLayout",
    "Cube",
    "TagFrame",
    "look_at_camera",
    "default_rig",
    "default_cubes",
    "mouth_point",
    "rig_target",
    "face_frame",
    "face_corners",
    "save_cameras",
    "load_cameras",
    "save_cubes",
    "load_cubes",
    "json_number",
    "json_array",
    "aruco_dictionary",
]

#: The six faces of a cube, by outward normal in the cube's frame.
FACE_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z")

_NORMALS = {
    "+x": (0, 1.0),
    "-x": (0, -1.0),
    "+y": (1, 1.0),
    "-y": (1, -1.0),
    "+z": (2, 1.0),
    "-z": (2, -1.0),
}


@dataclass
class Camera:
    """A calibrated pinhole camera with OpenCV distortion.

    Attributes
    ----------
    name : str
    width, height : int
        Pixels.
    K : ndarray, shape (3, 3)
    dist : ndarray, shape (5,) or (8,)
    R : ndarray, shape (3, 3)
        World to camera rotation.
    t : ndarray, shape (3,)
        World to camera translation, mm.
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray

    @property
    def center(self) -> np.ndarray:
        """Camera center in world coordinates, shape (3,), mm."""
        return -self.R.T @ self.t

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "width": int(self.width),
            "height": int(self.height),
            "K": np.asarray(self.K, float).tolist(),
            "dist": np.asarray(self.dist, float).ravel().tolist(),
            "R": np.asarray(self.R, float).tolist(),
            "t": np.asarray(self.t, float).ravel().tolist(),
        }


@dataclass
class Cube:
    """One marker cube.

    Attributes
    ----------
    name : str
    bone : str
        ``"skull"`` or ``"jaw"``.
    faces : dict of str -> int
        Face name (:data:`FACE_NAMES`) to ArUco id.
    pose_in_bone : ndarray, shape (4, 4), optional
        Cube frame in its bone's frame (skull space at the neutral pose), as a
        face-scan registration would give it. Only the renderer needs it; the
        tracker uses the skull cubes' one, when present, to express the
        world in skull space.
    size_mm : float, optional
        This cube's edge, mm; None for the layout's ``cube_size_mm``.
    tag_corners : dict of str -> ndarray, shape (4, 3)
        Faces whose tag is not glued by the built-in convention: the tag's
        corners in the cube frame, mm, OpenCV order (top-left, top-right,
        bottom-right, bottom-left as the printed tag reads from outside).
        Faces not listed carry a centered tag of ``tag_size_mm`` upright in
        :func:`face_frame`'s axes.
    """

    name: str
    bone: str
    faces: dict[str, int]
    pose_in_bone: np.ndarray | None = None
    size_mm: float | None = None
    tag_corners: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class TagFrame:
    """Where a tag sits on its cube, cube frame, mm.

    Attributes
    ----------
    corners : ndarray, shape (4, 3)
        OpenCV order.
    center : ndarray, shape (3,)
    u, v : ndarray, shape (3,)
        Unit vectors along the printed tag's rows (right) and columns (down).
    edge : float
        The black tag's edge.
    """

    corners: np.ndarray
    center: np.ndarray
    u: np.ndarray
    v: np.ndarray
    edge: float


@dataclass
class CubeLayout:
    """The marker cubes of a session.

    Attributes
    ----------
    dictionary : str
        A ``cv2.aruco`` predefined dictionary name, e.g. ``"DICT_4X4_50"``.
    cube_size_mm, tag_size_mm : float
        Cube edge and black tag edge; the rest of each face is white border.
        A cube's own ``size_mm`` and a face's ``tag_corners`` take precedence
        (:meth:`size_of`, :meth:`tag_frame`).
    cubes : list of Cube
    """

    dictionary: str
    cube_size_mm: float
    tag_size_mm: float
    cubes: list[Cube] = field(default_factory=list)

    def tag_index(self) -> dict[int, tuple[int, str]]:
        """ArUco id -> (cube index, face name)."""
        return {tag: (i, face) for i, cube in enumerate(self.cubes) for face, tag in cube.faces.items()}

    def size_of(self, cube: Cube) -> float:
        """A cube's edge, mm: its own ``size_mm``, else the layout's ``cube_size_mm``."""
        return float(self.cube_size_mm if cube.size_mm is None else cube.size_mm)

    def tag_frame(self, cube: Cube, face: str) -> TagFrame:
        """The tag on ``face`` of ``cube``: as the cube JSON gives it, else by the built-in convention."""
        size = self.size_of(cube)
        c, u, v = face_frame(face, size)
        if face not in cube.tag_corners:
            return TagFrame(face_corners(face, size, self.tag_size_mm), c, u, v, float(self.tag_size_mm))
        q = np.asarray(cube.tag_corners[face], float)
        right = (q[1] - q[0]) + (q[2] - q[3])
        down = (q[3] - q[0]) + (q[2] - q[1])
        right /= np.linalg.norm(right)
        down -= (down @ right) * right
        down /= np.linalg.norm(down)
        edge = float(np.mean(np.linalg.norm(q - np.roll(q, -1, axis=0), axis=1)))
        return TagFrame(q, q.mean(0), right, down, edge)

    def to_json(self) -> dict:
        cubes = []
        for c in self.cubes:
            faces = {}
            for k, tag in c.faces.items():
                faces[k] = int(tag) if k not in c.tag_corners else {
                    "tag": int(tag), "corners_mm": np.asarray(c.tag_corners[k], float).tolist()}
            item = {"name": c.name, "bone": c.bone, "faces": faces}
            if c.size_mm is not None:
                item["size_mm"] = float(c.size_mm)
            if c.pose_in_bone is not None:
                item["pose_in_bone"] = np.asarray(c.pose_in_bone, float).tolist()
            cubes.append(item)
        return {
            "dictionary": self.dictionary,
            "cube_size_mm": float(self.cube_size_mm),
            "tag_size_mm": float(self.tag_size_mm),
            "cubes": cubes,
        }


def face_frame(face: str, cube_size: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Center and in-plane axes of a face in the cube frame.

    The axes ``u`` (tag image right) and ``v`` (tag image down) satisfy
    ``u x v = -n``: seen from outside, looking along ``-n``, they are a
    camera's x and y, so the tag reads unmirrored.

    Returns
    -------
    center, u, v : ndarray, shape (3,)
    """
    axis, sign = _NORMALS[face]
    n = np.zeros(3)
    n[axis] = sign
    # Any fixed "down" direction not parallel to n works; pick one per face.
    down = np.array([0.0, -1.0, 0.0]) if axis != 1 else np.array([0.0, 0.0, 1.0 * sign])
    u = np.cross(down, n)
    u /= np.linalg.norm(u)
    v = np.cross(-n, u)
    return 0.5 * cube_size * n, u, v


def face_corners(face: str, cube_size: float, size: float) -> np.ndarray:
    """The corners of a centered square of edge ``size`` on a face, OpenCV order.

    Returns
    -------
    corners : ndarray, shape (4, 3)
        Top-left, top-right, bottom-right, bottom-left, cube frame, mm.
    """
    c, u, v = face_frame(face, cube_size)
    h = 0.5 * size
    return np.stack([c - h * u - h * v, c + h * u - h * v, c + h * u + h * v, c - h * u + h * v])


def look_at_camera(
    name: str, center: np.ndarray, target: np.ndarray, width: int, height: int, focal: float
) -> Camera:
    """A distortion-free camera at ``center`` looking at ``target`` with image "down" along world -Y."""
    z = np.asarray(target, float) - np.asarray(center, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, -1.0, 0.0])
    if np.linalg.norm(x) < 1e-6:  # looking straight up or down: pick world -Z as "down"
        x = np.cross(z, [0.0, 0.0, -1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    K = np.array([[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    return Camera(name, int(width), int(height), K, np.zeros(5), R, -R @ np.asarray(center, float))


def mouth_point(landmarks: dict[str, np.ndarray]) -> np.ndarray:
    """Where the incisal edges meet: a little above and in front of the reference point (mm)."""
    return check_landmarks(landmarks).chin + np.array([0.0, 18.0, 5.0])


def rig_target(landmarks: dict[str, np.ndarray]) -> np.ndarray:
    """Where the cameras aim: in front of the mouth and below it, mid-way through the jaw cubes' travel.

    Aimed at the mouth itself, the jaw cubes leave the top of most images at
    the widest openings (about 50 mm down), and the corpus would lose the
    bottom of the envelope; 30 mm lower keeps the skull cubes and the jaw
    cubes in every view from teeth together to the widest opening.
    """
    return mouth_point(landmarks) + np.array([0.0, -30.0, 14.0])


def default_rig(landmarks: dict[str, np.ndarray], scale: float = 1.0, distance: float = 320.0) -> list[Camera]:
    """Eight cameras in pairs (left, right, front, below) looking at the mouth, as in the paper.

    Parameters
    ----------
    landmarks : dict
        The subject's landmarks (for the mouth position).
    scale : float
        Image size and focal length factor; 1 gives 1920x1200 at f = 3200 px.
    distance : float
        Camera to mouth distance, mm.

    Returns
    -------
    cameras : list of Camera
    """
    target = rig_target(landmarks)
    w, h, f = round(1920 * scale), round(1200 * scale), 3200.0 * scale
    # (name, azimuth about +Y from +Z towards +X, elevation), degrees; the
    # distance varies a little per camera so the rig is not symmetric.
    layout = [
        ("left_a", 58.0, 12.0),
        ("left_b", 78.0, -8.0),
        ("right_a", -58.0, 12.0),
        ("right_b", -78.0, -8.0),
        ("front_a", 10.0, 6.0),
        ("front_b", -10.0, -4.0),
        ("below_a", 16.0, -48.0),
        ("below_b", -16.0, -52.0),
    ]
    cams = []
    for i, (name, az, el) in enumerate(layout):
        a, e = np.radians(az), np.radians(el)
        d = distance * (1.0 + 0.06 * ((i % 3) - 1))
        direction = np.array([np.sin(a) * np.cos(e), np.sin(e), np.cos(a) * np.cos(e)])
        cams.append(look_at_camera(name, target + d * direction, target, w, h, f))
    return cams


def _rotation(rx: float, ry: float, rz: float) -> np.ndarray:
    return Rotation.from_euler("xyz", [rx, ry, rz], degrees=True).as_matrix()


def default_cubes(landmarks: dict[str, np.ndarray], cube_size: float = 10.0, tag_size: float = 8.0) -> CubeLayout:
    """Two cubes on pins in front of the upper incisors (skull), two in front of the lower (jaw).

    The cubes are tilted so most cameras see two or three faces at a usable
    angle. Tag ids 0-23 of DICT_4X4_50, six per cube.
    """
    m = mouth_point(landmarks)
    specs = [
        ("skull_left", "skull", (11.0, 8.5, 15.0), (-25.0, 35.0, 10.0)),
        ("skull_right", "skull", (-11.0, 8.5, 15.0), (-25.0, -35.0, -10.0)),
        ("jaw_left", "jaw", (11.0, -8.5, 15.0), (25.0, 40.0, -10.0)),
        ("jaw_right", "jaw", (-11.0, -8.5, 15.0), (25.0, -40.0, 10.0)),
    ]
    cubes = []
    for i, (name, bone, offset, euler) in enumerate(specs):
        pose = np.eye(4)
        pose[:3, :3] = _rotation(*euler)
        pose[:3, 3] = m + np.asarray(offset)
        faces = {f: 6 * i + k for k, f in enumerate(FACE_NAMES)}
        cubes.append(Cube(name, bone, faces, pose))
    return CubeLayout("DICT_4X4_50", cube_size, tag_size, cubes)


def _write_json(path: os.PathLike | str, doc, force: bool, inputs=()) -> Path:
    with atomic_outputs([path], force=force, inputs=inputs) as (tmp,):
        tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return Path(path)


_FORMAT = "see docs/file-formats.md#capture-files"


def _read_json(path: os.PathLike | str, what: str):
    path = Path(path)
    if path.is_dir():
        raise CaptureError(f"{path}: is a folder, not a {what} JSON file; give the file's path")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CaptureError(f"{path}: {what} file not found; check the path") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise CaptureError(f"{path}: cannot read {what} JSON ({exc}); write it as {_FORMAT} describes") from None


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def json_number(value, where: str, *, positive: bool = False, integer: bool = False) -> float:
    """A JSON number (not a string or boolean), finite; else a CaptureError naming ``where`` ("FILE: item: key")."""
    kind = "a whole number" if integer else "a number"
    if not _is_number(value) or (integer and not float(value).is_integer()):
        raise CaptureError(f"{where} must be {kind}, got {json.dumps(value)[:40]}; {_FORMAT}")
    if not np.isfinite(value):
        raise CaptureError(f"{where} must be finite, got {value}; {_FORMAT}")
    if positive and value <= 0:
        raise CaptureError(f"{where} must be > 0, got {value}; {_FORMAT}")
    return int(value) if integer else float(value)


def json_array(value, shape: tuple[int, ...] | tuple[tuple[int, ...], ...], where: str) -> np.ndarray:
    """A JSON array of finite numbers of ``shape`` (or one of several shapes); else a CaptureError naming ``where``."""
    shapes = shape if shape and isinstance(shape[0], tuple) else (shape,)
    wanted = " or ".join("x".join(map(str, s)) for s in shapes)

    def numbers(v) -> bool:
        return all(numbers(x) for x in v) if isinstance(v, list) else _is_number(v)

    if not isinstance(value, list) or not numbers(value):
        raise CaptureError(f"{where} must be a list of {wanted} numbers, got {json.dumps(value)[:60]}; {_FORMAT}")
    try:
        arr = np.asarray(value, float)
    except (ValueError, TypeError):  # ragged
        arr = None
    if arr is None or arr.shape not in shapes:
        got = "ragged" if arr is None else "x".join(map(str, arr.shape)) or "a scalar"
        raise CaptureError(f"{where} must be {wanted} numbers, got {got}; {_FORMAT}")
    if not np.all(np.isfinite(arr)):
        raise CaptureError(f"{where} has NaN or infinite values; {_FORMAT}")
    return arr


def aruco_dictionary(name, where: str):
    """The predefined ``cv2.aruco`` dictionary called ``name``; else a CaptureError naming ``where``."""
    ident = getattr(cv2.aruco, name, None) if isinstance(name, str) and name.startswith("DICT_") else None
    if not isinstance(ident, int):
        raise CaptureError(f"{where}: unknown ArUco dictionary {json.dumps(name)[:40]}; use a cv2.aruco predefined "
                           "dictionary such as DICT_4X4_50")
    return cv2.aruco.getPredefinedDictionary(ident)


def _rotation_problem(R: np.ndarray) -> str | None:
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        return "is not a rotation (orthonormal, determinant +1): the pose must be rigid"
    return None


def save_cameras(path: os.PathLike | str, cameras: list[Camera], force: bool = False, inputs=()) -> Path:
    """Write a cameras JSON (docs/file-formats.md#cameras-json), atomically; never onto one of ``inputs``."""
    return _write_json(path, [c.to_json() for c in cameras], force, inputs)


def _camera(path: Path, i: int, item) -> Camera:
    if not isinstance(item, dict):
        raise CaptureError(f"{path}: camera #{i} must be a JSON object with name, width, height, K, dist, R, t; "
                           f"{_FORMAT}")
    name = item.get("name")
    if not isinstance(name, str) or not name.strip() or "/" in name:
        raise CaptureError(f"{path}: camera #{i}: name must be a non-empty string (its image folder's name), "
                           f"got {json.dumps(name)[:40]}")
    missing = [k for k in ("width", "height", "K", "dist", "R", "t") if k not in item]
    if missing:
        raise CaptureError(f"{path}: camera {name}: missing {', '.join(missing)}; {_FORMAT}")
    at = f"{path}: camera {name}:"
    width = json_number(item["width"], f"{at} width", positive=True, integer=True)
    height = json_number(item["height"], f"{at} height", positive=True, integer=True)
    K = json_array(item["K"], (3, 3), f"{at} K")
    dist = json_array(item["dist"], ((4,), (5,), (8,)), f"{at} dist")
    R = json_array(item["R"], (3, 3), f"{at} R")
    t = json_array(item["t"], (3,), f"{at} t")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CaptureError(f"{at} K's focal lengths (K[0][0], K[1][1]) must be > 0 pixels, got "
                           f"{K[0, 0]:g}, {K[1, 1]:g}; recalibrate or fix the file")
    if np.abs(K[2] - [0.0, 0.0, 1.0]).max() > 1e-9:
        raise CaptureError(f"{at} K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    problem = _rotation_problem(R)
    if problem:
        raise CaptureError(f"{at} R {problem}; recalibrate or fix the file")
    if np.linalg.norm(t) > 1e5:
        raise CaptureError(f"{at} t is {np.linalg.norm(t):.3g} mm from the world origin; lengths are millimetres")
    return Camera(name, width, height, K, dist.ravel(), R, t)


def load_cameras(path: os.PathLike | str) -> list[Camera]:
    """Read and check a cameras JSON (docs/file-formats.md#cameras-json).

    Raises
    ------
    CaptureError
        Naming the file, the camera and the field at fault.
    """
    path = Path(path)
    doc = _read_json(path, "cameras")
    if not isinstance(doc, list) or not doc:
        raise CaptureError(f"{path}: expected a non-empty JSON list of cameras; {_FORMAT}")
    cams = [_camera(path, i, item) for i, item in enumerate(doc)]
    names = [c.name for c in cams]
    if len(set(names)) != len(names):
        raise CaptureError(f"{path}: camera names repeat ({', '.join(sorted({n for n in names if names.count(n) > 1}))})"
                           "; give every camera its own name")
    return cams


def save_cubes(path: os.PathLike | str, layout: CubeLayout, force: bool = False) -> Path:
    """Write a marker-cube JSON: :func:`usdjaw.capture.cube_json.save_cubes` (kept here for existing imports)."""
    from usdjaw.capture.cube_json import save_cubes as save

    return save(path, layout, force)


def load_cubes(path: os.PathLike | str) -> CubeLayout:
    """Read and check a marker-cube JSON: :func:`usdjaw.capture.cube_json.load_cubes` (kept here for existing
    imports; the reader and its checks of cubes as built have their own module)."""
    from usdjaw.capture.cube_json import load_cubes as load

    return load(path)
