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
    """

    name: str
    bone: str
    faces: dict[str, int]
    pose_in_bone: np.ndarray | None = None


@dataclass
class CubeLayout:
    """The marker cubes of a session.

    Attributes
    ----------
    dictionary : str
        A ``cv2.aruco`` predefined dictionary name, e.g. ``"DICT_4X4_50"``.
    cube_size_mm, tag_size_mm : float
        Cube edge and black tag edge; the rest of each face is white border.
    cubes : list of Cube
    """

    dictionary: str
    cube_size_mm: float
    tag_size_mm: float
    cubes: list[Cube] = field(default_factory=list)

    def tag_index(self) -> dict[int, tuple[int, str]]:
        """ArUco id -> (cube index, face name)."""
        return {tag: (i, face) for i, cube in enumerate(self.cubes) for face, tag in cube.faces.items()}

    def to_json(self) -> dict:
        cubes = []
        for c in self.cubes:
            item = {"name": c.name, "bone": c.bone, "faces": {k: int(v) for k, v in c.faces.items()}}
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


def _write_json(path: os.PathLike | str, doc, force: bool) -> Path:
    with atomic_outputs([path], force=force) as (tmp,):
        tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return Path(path)


def _read_json(path: os.PathLike | str, what: str):
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CaptureError(f"{path}: {what} file not found; check the path") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CaptureError(f"{path}: cannot read {what} JSON ({exc}); write it as docs/file-formats.md#capture-files describes") from None


def save_cameras(path: os.PathLike | str, cameras: list[Camera], force: bool = False) -> Path:
    """Write a cameras JSON (docs/file-formats.md#cameras-json), atomically."""
    return _write_json(path, [c.to_json() for c in cameras], force)


def load_cameras(path: os.PathLike | str) -> list[Camera]:
    """Read and check a cameras JSON (docs/file-formats.md#cameras-json).

    Raises
    ------
    CaptureError
        Naming the file and the camera at fault.
    """
    doc = _read_json(path, "cameras")
    if not isinstance(doc, list) or not doc:
        raise CaptureError(f"{path}: expected a non-empty JSON list of cameras")
    cams = []
    for i, item in enumerate(doc):
        label = item.get("name", f"#{i}") if isinstance(item, dict) else f"#{i}"
        try:
            K = np.asarray(item["K"], float)
            dist = np.asarray(item["dist"], float).ravel()
            R = np.asarray(item["R"], float)
            t = np.asarray(item["t"], float).ravel()
            cam = Camera(str(item["name"]), int(item["width"]), int(item["height"]), K, dist, R, t)
        except (KeyError, TypeError, ValueError) as exc:
            raise CaptureError(f"{path}: camera {label}: missing or malformed field ({exc})") from None
        if K.shape != (3, 3) or dist.shape not in ((4,), (5,), (8,)) or R.shape != (3, 3) or t.shape != (3,):
            raise CaptureError(f"{path}: camera {label}: K must be 3x3, dist 4/5/8 values, R 3x3, t 3 values")
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            raise CaptureError(f"{path}: camera {label}: non-finite values")
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise CaptureError(f"{path}: camera {label}: R is not a rotation")
        cams.append(cam)
    names = [c.name for c in cams]
    if len(set(names)) != len(names):
        raise CaptureError(f"{path}: camera names repeat: {names}")
    return cams


def save_cubes(path: os.PathLike | str, layout: CubeLayout, force: bool = False) -> Path:
    """Write a marker-cube JSON (docs/file-formats.md#marker-cubes-json), atomically."""
    return _write_json(path, layout.to_json(), force)


def load_cubes(path: os.PathLike | str) -> CubeLayout:
    """Read and check a marker-cube JSON (docs/file-formats.md#marker-cubes-json).

    Raises
    ------
    CaptureError
        Naming the file and the cube at fault.
    """
    doc = _read_json(path, "cubes")
    try:
        dictionary = str(doc["dictionary"])
        layout = CubeLayout(dictionary, float(doc["cube_size_mm"]), float(doc["tag_size_mm"]))
        items = list(doc["cubes"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CaptureError(f"{path}: missing or malformed field ({exc})") from None
    if not hasattr(cv2.aruco, dictionary):
        raise CaptureError(f"{path}: unknown ArUco dictionary {dictionary!r}; use e.g. DICT_4X4_50")
    if not 0 < layout.tag_size_mm <= layout.cube_size_mm:
        raise CaptureError(f"{path}: need 0 < tag_size_mm <= cube_size_mm")
    for i, item in enumerate(items):
        try:
            name, bone = str(item["name"]), str(item["bone"])
            faces = {str(k): int(v) for k, v in item["faces"].items()}
            pose = np.asarray(item["pose_in_bone"], float) if "pose_in_bone" in item else None
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise CaptureError(f"{path}: cube #{i}: missing or malformed field ({exc})") from None
        if bone not in ("skull", "jaw"):
            raise CaptureError(f"{path}: cube {name}: bone must be 'skull' or 'jaw', got {bone!r}")
        if not faces or set(faces) - set(FACE_NAMES):
            raise CaptureError(f"{path}: cube {name}: faces must be a subset of {FACE_NAMES}")
        if pose is not None and pose.shape != (4, 4):
            raise CaptureError(f"{path}: cube {name}: pose_in_bone must be 4x4")
        layout.cubes.append(Cube(name, bone, faces, pose))
    ids = [t for c in layout.cubes for t in c.faces.values()]
    if len(set(ids)) != len(ids):
        raise CaptureError(f"{path}: a tag id is used twice; every face needs its own id")
    for bone in ("skull", "jaw"):
        if not any(c.bone == bone for c in layout.cubes):
            raise CaptureError(f"{path}: no cube on the {bone}; tracking needs at least one per bone")
    return layout
