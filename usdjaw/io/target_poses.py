"""Target poses for retargeting (docs/file-formats.md#target-poses-json): a new character's few extremal poses, JSON.

``{"units": "mm", "landmarks": {...} (optional), "poses": [{"name", "chin",
"transform" (optional), "landmarks": {"neutral", "posed"} (optional),
"sliders" (optional)}]}``. A pose needs ``chin`` or ``landmarks`` (whose first
point is then the chin); ``transform`` (4 x 4, row-major, column convention)
or ``landmarks`` make it a whole pose for the full adaptation; ``sliders``
places a pose with another name than front / back / left / right / down on
the unit cube.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from usdjaw.errors import InputError
from usdjaw.io.landmarks import MAX_COORDINATE_MM, UNITS_TO_MM, Landmarks, check_landmarks
from usdjaw.solve.procrustes import kabsch
from usdjaw.solve.retarget import TargetPose
from usdjaw.solve.transforms import rigidity_error, transform_points

__all__ = ["RIGID_TOLERANCE_MM", "TargetPoses", "load_target_poses", "check_poses_on_mesh"]

#: How far annotated points may sit from the best rigid motion of their neutral positions, or
#: a given chin from the given transform, before the pose is refused (clicks are ~0.1 mm apart).
RIGID_TOLERANCE_MM = 0.5


@dataclass(frozen=True)
class TargetPoses:
    """What a poses file holds, in millimetres."""

    poses: list[TargetPose]
    landmarks: Landmarks | None
    source: str
    sha256: str


def _numbers_only(value) -> bool:
    """Whether ``value`` is a JSON number or nested lists of them (not bools, not strings like "1.5")."""
    if isinstance(value, list):
        return all(_numbers_only(v) for v in value)
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _array(value, shape: tuple[int, ...], where: str, what: str, mm: float = 1.0) -> np.ndarray:
    """``value`` as an array of ``shape`` (-1: any length), times ``mm``; finite after the unit conversion."""
    if not _numbers_only(value):
        raise InputError(f"{where}: '{what}' must be numbers, got {str(value)[:200]}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: '{what}' must be numbers, got {str(value)[:200]}") from None
    except OverflowError:  # a JSON integer beyond float64
        raise InputError(f"{where}: '{what}' contains a number beyond floating point range") from None
    if shape == (4, 4) and arr.shape == (16,):
        arr = arr.reshape(4, 4)
    if arr.shape != shape and not (len(shape) == 2 and shape[0] == -1 and arr.ndim == 2 and arr.shape[1] == shape[1]):
        raise InputError(f"{where}: '{what}' must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise InputError(f"{where}: '{what}' contains NaN or infinite values")
    if mm != 1.0:
        with np.errstate(over="ignore"):
            arr = arr * mm
        if not np.isfinite(arr).all():
            raise InputError(f"{where}: '{what}' overflows when converted to mm")
    if what != "sliders" and what != "transform" and np.abs(arr).max(initial=0.0) > MAX_COORDINATE_MM:
        # Far points overflow the landmark fit (and LAPACK's SVD then never returns).
        raise InputError(f"{where}: '{what}' has a point {np.abs(arr).max():.3g} mm from the skull origin (more "
                         f"than {MAX_COORDINATE_MM:g}); check the units")
    return arr


def _pose_from_landmarks(entry: dict, where: str, mm: float) -> tuple[np.ndarray, np.ndarray]:
    marks = entry["landmarks"]
    if not isinstance(marks, dict) or "neutral" not in marks or "posed" not in marks:
        raise InputError(f"{where}: 'landmarks' must be {{\"neutral\": [[x, y, z], ...], \"posed\": [[x, y, z], ...]}}")
    neutral = _array(marks["neutral"], (-1, 3), where, "landmarks.neutral", mm)
    posed = _array(marks["posed"], (-1, 3), where, "landmarks.posed", mm)
    if len(neutral) != len(posed) or len(neutral) < 3:
        raise InputError(
            f"{where}: landmarks need at least 3 points, the same in 'neutral' and 'posed'; "
            f"got {len(neutral)} and {len(posed)}"
        )
    with np.errstate(all="ignore"):
        spread = np.linalg.svd(neutral - neutral.mean(axis=0), compute_uv=False)[1]
    if not spread >= 1.0:  # "not >=": NaN (coordinates near the float limit) is no spread either
        raise InputError(f"{where}: the landmarks lie on a line; click at least 3 points spread over the teeth")
    with np.errstate(all="ignore"):
        transform = kabsch(neutral, posed)
        off = np.linalg.norm(transform_points(transform, neutral) - posed, axis=1)
    off[~np.isfinite(off)] = np.inf
    worst = int(np.argmax(off))
    if not off[worst] <= RIGID_TOLERANCE_MM:
        raise InputError(
            f"{where}: the landmarks do not move rigidly: point {worst} is {off[worst]:.2f} mm from the best rigid "
            f"motion of the others (tolerance {RIGID_TOLERANCE_MM} mm); check its position in both poses"
        )
    return transform, neutral


def _pose(entry: object, index: int, source: str, mm: float, neutral_chin: np.ndarray | None) -> TargetPose:
    where = f"{source}: pose {index}"
    if not isinstance(entry, dict):
        raise InputError(f"{where} must be an object with 'name' and 'chin'")
    name = entry.get("name")
    if not isinstance(name, str) or not name:
        raise InputError(f"{where}: 'name' must be a non-empty string (front, back, left, right, down)")
    where = f"{source}: pose {name!r}"
    transform = None
    if "transform" in entry:
        transform = _array(entry["transform"], (4, 4), where, "transform")
        with np.errstate(over="ignore"):
            transform[:3, 3] *= mm
        if not np.isfinite(transform).all() or np.abs(transform[:3, 3]).max() > MAX_COORDINATE_MM:
            raise InputError(f"{where}: 'transform' moves the jaw more than {MAX_COORDINATE_MM:g} mm; check the "
                             "units (row-major 4x4, translation in the file's units)")
        if not rigidity_error(transform) <= 1e-4:
            raise InputError(f"{where}: 'transform' is not a rigid motion (row-major 4x4, column convention)")
    if "landmarks" in entry:
        from_marks, neutral = _pose_from_landmarks(entry, where, mm)
        if transform is not None:
            gap = np.linalg.norm(transform_points(transform, neutral) - transform_points(from_marks, neutral), axis=1).max()
            if not gap <= RIGID_TOLERANCE_MM:
                raise InputError(
                    f"{where}: 'transform' and 'landmarks' disagree by {gap:.2f} mm at the landmarks; keep one"
                )
        else:
            transform = from_marks
    if "chin" in entry:
        chin = _array(entry["chin"], (3,), where, "chin", mm)
    elif "landmarks" in entry:
        chin = np.asarray(entry["landmarks"]["posed"][0], dtype=np.float64) * mm
    else:
        raise InputError(f"{where}: give 'chin' (the front of the mandible in this pose) or 'landmarks'")
    if transform is not None and neutral_chin is not None:
        gap = float(np.linalg.norm(transform_points(transform, neutral_chin) - chin))
        if not gap <= RIGID_TOLERANCE_MM:
            raise InputError(
                f"{where}: 'chin' is {gap:.2f} mm from where 'transform' moves the neutral chin landmark "
                f"(tolerance {RIGID_TOLERANCE_MM} mm); the pose and its chin point disagree"
            )
    sliders = None
    if "sliders" in entry:
        sliders = _array(entry["sliders"], (3,), where, "sliders")
        if np.any(sliders < 0.0) or np.any(sliders > 1.0):
            raise InputError(f"{where}: 'sliders' must lie in [0, 1]; got {sliders.tolist()}")
    return TargetPose(name=name, chin=chin, transform=transform, sliders=sliders)


def _check_sides(poses: list[TargetPose], landmarks: Landmarks | None, source: str) -> None:
    """Refuse a mirrored pose set: skull space's +X is the subject's left (docs/conventions.md#skull-space)."""
    named = {p.name: p for p in poses}
    if "left" in named and "right" in named:
        left, right = named["left"].chin[0], named["right"].chin[0]
        if not left > right:
            raise InputError(
                f"{source}: the 'left' pose's chin (x = {left:.1f} mm) is not to the left (+x) of the 'right' pose's "
                f"(x = {right:.1f} mm): the pose set is mirrored; swap 'left' and 'right', or express the poses in "
                "skull space (+x to the subject's left, +y up, +z forward)")
    if landmarks is not None:
        left, right = landmarks.condyle_left[0], landmarks.condyle_right[0]
        if not left > right:
            raise InputError(f"{source}: landmarks: condyle_left (x = {left:.1f} mm) is not to the left (+x) of "
                             f"condyle_right (x = {right:.1f} mm): the landmarks are mirrored")


def check_poses_on_mesh(target: TargetPoses, vertices: np.ndarray, faces: np.ndarray, mesh_source: str,
                        tolerance_mm: float = 5.0) -> None:
    """Refuse poses that do not belong to the mesh: neutral landmarks off its surface, chins out of reach.

    Parameters
    ----------
    target : TargetPoses
    vertices, faces : ndarray, (V, 3) mm and (F, 3)
        The character's mandible at rest, in the poses' skull space.
    mesh_source : str
    tolerance_mm : float
        How far a neutral landmark (or a whole pose's chin moved back to rest) may lie from the surface.

    Raises
    ------
    InputError
        Naming the pose (or landmark), its distance and the fix.
    """
    from usdjaw.solve.surface_distance import distances_to_surface

    v = np.asarray(vertices, dtype=np.float64)
    reach = 0.5 * float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    checks = []  # (what, point, limit)
    if target.landmarks is not None:
        checks.append(("landmark 'chin'", target.landmarks.chin, tolerance_mm))
    for pose in target.poses:
        if pose.transform is not None:
            rest = transform_points(np.linalg.inv(pose.transform), pose.chin[None])[0]
            checks.append((f"pose {pose.name!r} (its chin moved back to rest)", rest, tolerance_mm))
        else:
            checks.append((f"pose {pose.name!r}", pose.chin, reach))
    if not checks:
        return
    distances = distances_to_surface(np.stack([c[1] for c in checks]), v, faces)
    for (what, _, limit), distance in zip(checks, distances):
        if distance > limit:
            raise InputError(
                f"{target.source}: {what} lies {distance:.1f} mm from the mandible {mesh_source} (more than "
                f"{limit:.0f} mm): the poses were measured on another character or in another space; measure them "
                "on this mesh, in its skull space (docs/file-formats.md#target-poses-json)")


def load_target_poses(path: os.PathLike | str) -> TargetPoses:
    """Read and validate a poses file.

    Raises
    ------
    InputError
        Naming the file, the pose and the fix.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: poses file not found") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, not a poses file; give the JSON file's path") from None
    try:
        data = json.loads(raw.decode("utf-8-sig"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        # ValueError: json's own errors, and integers of more than 4300 digits; RecursionError: deep nesting.
        raise InputError(f"{path}: not valid JSON ({str(exc)[:200]})") from None
    if not isinstance(data, dict) or not isinstance(data.get("poses"), list):
        raise InputError(f"{path}: expected {{\"units\": \"mm\", \"poses\": [...]}}")
    units = data.get("units")
    if not isinstance(units, str) or units not in UNITS_TO_MM:
        raise InputError(f"{path}: 'units' is {units!r}; declare one of {', '.join(UNITS_TO_MM)}")
    landmarks = None
    if "landmarks" in data:
        marks = data["landmarks"]
        if isinstance(marks, dict):
            marks = {"units": units, **{k: v for k, v in marks.items() if k != "units"}}
        landmarks = check_landmarks(marks, f"{path}: landmarks")
    neutral_chin = None if landmarks is None else landmarks.chin
    mm = UNITS_TO_MM[units]
    poses = [_pose(entry, i, str(path), mm, neutral_chin) for i, entry in enumerate(data["poses"])]
    _check_sides(poses, landmarks, str(path))
    return TargetPoses(poses=poses, landmarks=landmarks, source=str(path), sha256=hashlib.sha256(raw).hexdigest())
