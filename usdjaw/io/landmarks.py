"""Landmarks JSON: ``{"units": "mm", "condyle_left", "condyle_right", "chin"}``."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from usdjaw.errors import LandmarkError
from usdjaw.solve.frame import jaw_axes

__all__ = ["LANDMARK_KEYS", "UNITS_TO_MM", "load_landmarks", "save_landmarks", "check_landmarks"]

LANDMARK_KEYS = ("condyle_left", "condyle_right", "chin")

#: Accepted length units and their size in millimetres.
UNITS_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


def check_landmarks(data: object, source: str) -> dict[str, np.ndarray]:
    """Validate a landmarks mapping; return points in millimetres.

    Raises
    ------
    LandmarkError
        Naming the source, the key and the fix.
    """
    if not isinstance(data, dict):
        raise LandmarkError(f"{source}: landmarks must be a JSON object with keys {', '.join(LANDMARK_KEYS)}")
    units = data.get("units", "mm")
    if units not in UNITS_TO_MM:
        raise LandmarkError(f"{source}: 'units' is {units!r}; use one of {', '.join(UNITS_TO_MM)}")
    missing = [k for k in LANDMARK_KEYS if k not in data]
    if missing:
        raise LandmarkError(f"{source}: missing landmark key(s) {', '.join(missing)}; each is [x, y, z]")
    out = {}
    for key in LANDMARK_KEYS:
        value = data[key]
        try:
            point = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise LandmarkError(f"{source}: '{key}' must be three numbers [x, y, z], got {value!r}") from None
        if point.shape != (3,) or not np.isfinite(point).all():
            raise LandmarkError(f"{source}: '{key}' must be three finite numbers [x, y, z], got {value!r}")
        out[key] = point * UNITS_TO_MM[units]
    try:
        jaw_axes(out["condyle_left"], out["condyle_right"], out["chin"])
    except ValueError as exc:
        raise LandmarkError(f"{source}: degenerate landmarks: {exc}") from None
    return out


def load_landmarks(path: os.PathLike | str) -> dict[str, np.ndarray]:
    """Read and validate a landmarks file; points in millimetres, shape (3,)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise LandmarkError(f"{path}: landmarks file not found") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LandmarkError(f"{path}: not valid JSON ({exc})") from None
    return check_landmarks(data, str(path))


def save_landmarks(path: os.PathLike | str, landmarks: dict[str, np.ndarray]) -> None:
    """Write landmarks (mm) at exactly ``path``."""
    data = {"units": "mm"}
    data.update({k: [float(v) for v in landmarks[k]] for k in LANDMARK_KEYS})
    Path(path).write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
