"""Slider and chin curves: CSV ``frame,sx,sy,sz`` or ``frame,x,y,z``.

These are animation curves (one value per frame) for ``usdjaw pose`` and
``usdjaw bake``; optical *tracking* of marker cubes is ``usdjaw.capture.track``.
"""

from __future__ import annotations

import csv
import os
import re
from pathlib import Path

import numpy as np

from usdjaw.errors import CurveError

__all__ = ["CURVE_COLUMNS", "DECIMAL", "read_curves", "write_curves"]

# Python's float() also reads "1_0" (as 10), " 1", "infinity" and "nan": a CSV
# cell must be a plain decimal (non-finite values are named separately below).
# ASCII digits only: \d would also take "\u0661" or a full-width "\uff11", which float() reads.
DECIMAL = re.compile(r"^[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?$|^[+-]?(nan|inf|infinity)$", re.I)

#: No chin point lies farther from the skull origin than this (10 m).
MAX_CHIN_MM = 1e4

CURVE_COLUMNS = {"sliders": ("sx", "sy", "sz"), "chin": ("x", "y", "z")}


def read_curves(path: os.PathLike | str, kind: str, contiguous: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Read a slider or chin curves CSV.

    Parameters
    ----------
    path : path-like
    kind : {"sliders", "chin"}
    contiguous : bool
        Require whole, consecutive frame numbers (a bake must not silently
        interpolate over a hole in the curves).

    Returns
    -------
    frames : ndarray, shape (F,)
        Strictly increasing frame numbers (time codes).
    values : ndarray, shape (F, 3)

    Raises
    ------
    CurveError
        Naming the file, the line and the column.
    """
    columns = CURVE_COLUMNS[kind]
    path = Path(path)
    header = ("frame",) + columns
    try:
        text = path.read_text(encoding="utf-8-sig")  # a BOM (spreadsheet exports) is not part of the header
    except FileNotFoundError:
        raise CurveError(f"{path}: curves file not found") from None
    except IsADirectoryError:
        raise CurveError(f"{path}: is a folder, not a curves file; give the CSV file's path") from None
    except UnicodeDecodeError:
        raise CurveError(f"{path}: not a text CSV file") from None
    try:
        rows = list(csv.reader(text.splitlines()))
    except csv.Error as exc:  # a field beyond csv's size limit (an unclosed quote swallowing the file)
        raise CurveError(f"{path}: not a readable CSV file ({exc}); check for an unclosed quote") from None
    if not rows or tuple(c.strip() for c in rows[0]) != header:
        got = ",".join(rows[0]) if rows else "an empty file"
        raise CurveError(f"{path}: the header must be '{','.join(header)}', got {got!r}")
    frames, values = [], []
    for line, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise CurveError(f"{path}: line {line} has {len(row)} fields, expected {len(header)}")
        bad = [c for c in row if not DECIMAL.match(c.strip())]
        if bad:
            raise CurveError(f"{path}: line {line} has a non-numeric value {bad[0]!r} "
                             f"(in {','.join(row)!r}); write decimals like 0.25 or 1e-3")
        numbers = [float(c) for c in row]
        if not np.isfinite(numbers).all():
            name = header[int(np.flatnonzero(~np.isfinite(numbers))[0])]
            raise CurveError(f"{path}: line {line} column '{name}' is not finite")
        if kind == "chin" and max(abs(v) for v in numbers[1:]) > MAX_CHIN_MM:
            raise CurveError(f"{path}: line {line} puts the chin {max(abs(v) for v in numbers[1:]):.3g} mm from the "
                             f"skull origin (more than {MAX_CHIN_MM:g}); chin curves are in mm, skull space")
        frames.append(numbers[0])
        values.append(numbers[1:])
    if not frames:
        raise CurveError(f"{path}: the curves file has no rows")
    frames_arr = np.asarray(frames)
    if np.any(np.diff(frames_arr) <= 0):
        line = int(np.flatnonzero(np.diff(frames_arr) <= 0)[0]) + 3
        raise CurveError(f"{path}: frames must increase strictly; line {line} does not")
    if contiguous:
        if not np.all(frames_arr == np.round(frames_arr)):
            raise CurveError(f"{path}: frame numbers must be whole numbers")
        gaps = np.flatnonzero(np.diff(frames_arr) != 1)
        if len(gaps):
            first = int(frames_arr[gaps[0]]) + 1
            raise CurveError(
                f"{path}: frames {first}..{int(frames_arr[gaps[0] + 1]) - 1} are missing "
                f"({len(gaps)} gap(s)); give every frame"
            )
    return frames_arr, np.asarray(values, dtype=np.float64)


def write_curves(path: os.PathLike | str, kind: str, frames: np.ndarray, values: np.ndarray) -> None:
    """Write a slider or chin curves CSV at exactly ``path`` (17 significant digits: lossless)."""
    columns = CURVE_COLUMNS[kind]
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(("frame",) + columns)
        for f, v in zip(frames, values):
            writer.writerow([_fmt_frame(f)] + [repr(float(x)) for x in v])


def _fmt_frame(frame: float) -> str:
    return str(int(frame)) if float(frame).is_integer() else repr(float(frame))
