"""Landmarks JSON: ``{"units": "mm", "condyle_left", "condyle_right", "chin"}``."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from usdjaw.errors import LandmarkError
from usdjaw.solve.frame import jaw_axes
from usdjaw.solve.landmarks import Landmarks

__all__ = ["LANDMARK_KEYS", "UNITS_TO_MM", "Landmarks", "load_landmarks", "save_landmarks", "check_landmarks",
           "check_point", "likely_units"]

LANDMARK_KEYS = ("condyle_left", "condyle_right", "chin")

#: Accepted length units and their size in millimetres.
UNITS_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


def check_landmarks(data: object, source: str) -> Landmarks:
    """Validate a landmarks mapping (the JSON object); return the points in millimetres as :class:`Landmarks`.

    Raises
    ------
    LandmarkError
        Naming the source, the key and the fix.
    """
    if not isinstance(data, dict):
        raise LandmarkError(f"{source}: landmarks must be a JSON object with keys {', '.join(LANDMARK_KEYS)}")
    units = data.get("units", "mm")
    if not isinstance(units, str) or units not in UNITS_TO_MM:
        raise LandmarkError(f"{source}: 'units' is {units!r}; use one of {', '.join(UNITS_TO_MM)}")
    missing = [k for k in LANDMARK_KEYS if k not in data]
    if missing:
        raise LandmarkError(f"{source}: missing landmark key(s) {', '.join(missing)}; each is [x, y, z]")
    out = {key: check_point(data[key], source, key) * UNITS_TO_MM[units] for key in LANDMARK_KEYS}
    try:
        axes = jaw_axes(out["condyle_left"], out["condyle_right"], out["chin"])
    except ValueError as exc:
        raise LandmarkError(f"{source}: degenerate landmarks: {exc}") from None
    if axes[1, 1] < 0.0:
        # y = z x x points down: the subject's left condyle is on -X. Fitting
        # would go on and mirror every slider.
        raise LandmarkError(
            f"{source}: condyle_left is on the subject's right (the jaw frame's y axis points down); the condyles "
            "are probably swapped: skull space has +X to the subject's left and +Y up (docs/conventions.md)"
        )
    width = float(np.linalg.norm(out["condyle_left"] - out["condyle_right"]))
    if not MIN_CONDYLE_WIDTH_MM <= width <= MAX_CONDYLE_WIDTH_MM:
        likely = likely_units(width / UNITS_TO_MM[units], TYPICAL_CONDYLE_WIDTH_MM)
        raise LandmarkError(
            f"{source}: the condyles are {width:.4g} mm apart (declared units {units!r}); a jaw's are "
            f"{MIN_CONDYLE_WIDTH_MM:g}-{MAX_CONDYLE_WIDTH_MM:g} mm apart (human ~{TYPICAL_CONDYLE_WIDTH_MM:g})"
            + (f"; the values look like {likely}: set \"units\": \"{likely}\"" if likely and likely != units else "")
        )
    far = [key for key in LANDMARK_KEYS if np.abs(out[key]).max() > MAX_COORDINATE_MM]
    if far:  # in cm or m the raw bound checked per point is not yet 10 m
        raise LandmarkError(f"{source}: '{far[0]}' lies {np.abs(out[far[0]]).max():.4g} mm from the origin (declared "
                            f"units {units!r}; more than {MAX_COORDINATE_MM:g} mm); check the units")
    return Landmarks(**out)


#: Plausible intercondylar distances: small creatures to 3x-scaled ones and more (human ~100 mm).
MIN_CONDYLE_WIDTH_MM, MAX_CONDYLE_WIDTH_MM, TYPICAL_CONDYLE_WIDTH_MM = 10.0, 600.0, 100.0


def likely_units(raw: float, typical_mm: float) -> str | None:
    """The unit ("mm", "cm" or "m") in which the number ``raw`` is a length closest to ``typical_mm``."""
    if not (np.isfinite(raw) and raw > 0):
        return None
    return min(UNITS_TO_MM, key=lambda u: abs(np.log(raw * UNITS_TO_MM[u] / typical_mm)))


def check_point(value: object, source: str, key: str) -> np.ndarray:
    """Three finite JSON numbers (not booleans, not strings) as a float64 (3,) array.

    Raises
    ------
    LandmarkError
        Naming the source and the key.
    """
    if (not isinstance(value, (list, tuple)) or len(value) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        raise LandmarkError(f"{source}: '{key}' must be three numbers [x, y, z], got {value!r}")
    try:
        point = np.asarray(value, dtype=np.float64)
    except OverflowError:  # a JSON integer beyond float64
        point = np.full(3, np.inf)
    if not np.isfinite(point).all() or np.abs(point).max() > MAX_COORDINATE_MM:
        raise LandmarkError(f"{source}: '{key}' must be three finite numbers within {MAX_COORDINATE_MM:g} mm of the "
                            f"origin, got {value!r}")
    return point


#: No landmark lies farther from the skull-space origin than this (10 m).
MAX_COORDINATE_MM = 1e4


def load_landmarks(path: os.PathLike | str) -> Landmarks:
    """Read and validate a landmarks file; points in millimetres, shape (3,)."""
    path = Path(path)
    if path.is_dir():
        raise LandmarkError(f"{path}: is a folder, not a landmarks file; give the JSON file's path")
    try:
        data = json.loads(path.read_text(encoding="utf-8-sig"))
    except FileNotFoundError:
        raise LandmarkError(f"{path}: landmarks file not found") from None
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        # ValueError: json's own errors, and integers of more than 4300 digits; RecursionError: deep nesting.
        raise LandmarkError(f"{path}: not valid JSON ({str(exc)[:200]})") from None
    return check_landmarks(data, str(path))


def save_landmarks(path: os.PathLike | str, landmarks: Landmarks | Mapping[str, ArrayLike]) -> None:
    """Write landmarks (mm), a :class:`Landmarks` or a mapping of the three names, at exactly ``path``."""
    data = {"units": "mm"}
    data.update({k: [float(v) for v in landmarks[k]] for k in LANDMARK_KEYS})
    Path(path).write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
