"""Face-capture takes as Live Link Face writes them: ARKit blend-shape curves in CSV.

Layout (one header line, one line per captured frame)::

    Timecode,BlendShapeCount,EyeBlinkLeft,...,TongueOut,HeadYaw,HeadPitch,HeadRoll,LeftEyeYaw,...,RightEyeRoll
    14:02:51:03.280,61,0.0512,...

- ``Timecode`` is ``HH:MM:SS:FF.mmm``: hours, minutes, seconds, the frame
  within the second and a sub-frame fraction in thousandths. The absolute
  frame is ``((HH * 60 + MM) * 60 + SS) * fps + FF + mmm / 1000``.
- ``BlendShapeCount`` is the number of curves that follow (61: the 52
  coefficients in [0, 1] and 9 head and eye rotations).
- The 52 coefficient names are ARKit's ``ARFaceAnchor.BlendShapeLocation``
  names with a capital first letter (``JawOpen``, ``MouthClose``).

The reader needs the header's ``Timecode``, ``BlendShapeCount`` and the
four jaw coefficients; other curves are read when present. See
docs/file-formats.md#live-link-face-csv.
"""

from __future__ import annotations

import csv
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from usdjaw.errors import CurveError
from usdjaw.io.curves import DECIMAL

__all__ = [
    "ARKIT_BLENDSHAPES",
    "HEAD_EYE_CURVES",
    "JAW_CURVES",
    "LIVE_LINK_FACE_COLUMNS",
    "STANDARD_RATES",
    "ArkitTake",
    "frame_from_timecode",
    "read_arkit_take",
    "timecode_from_frame",
    "write_arkit_take",
]

#: ARKit's 52 blend-shape coefficients, in the order Live Link Face writes them.
ARKIT_BLENDSHAPES = (
    "EyeBlinkLeft", "EyeLookDownLeft", "EyeLookInLeft", "EyeLookOutLeft", "EyeLookUpLeft", "EyeSquintLeft",
    "EyeWideLeft", "EyeBlinkRight", "EyeLookDownRight", "EyeLookInRight", "EyeLookOutRight", "EyeLookUpRight",
    "EyeSquintRight", "EyeWideRight", "JawForward", "JawRight", "JawLeft", "JawOpen", "MouthClose", "MouthFunnel",
    "MouthPucker", "MouthRight", "MouthLeft", "MouthSmileLeft", "MouthSmileRight", "MouthFrownLeft",
    "MouthFrownRight", "MouthDimpleLeft", "MouthDimpleRight", "MouthStretchLeft", "MouthStretchRight",
    "MouthRollLower", "MouthRollUpper", "MouthShrugLower", "MouthShrugUpper", "MouthPressLeft", "MouthPressRight",
    "MouthLowerDownLeft", "MouthLowerDownRight", "MouthUpperUpLeft", "MouthUpperUpRight", "BrowDownLeft",
    "BrowDownRight", "BrowInnerUp", "BrowOuterUpLeft", "BrowOuterUpRight", "CheekPuff", "CheekSquintLeft",
    "CheekSquintRight", "NoseSneerLeft", "NoseSneerRight", "TongueOut",
)

#: Head and eye rotations after the coefficients.
HEAD_EYE_CURVES = (
    "HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll",
    "RightEyeYaw", "RightEyePitch", "RightEyeRoll",
)

LIVE_LINK_FACE_COLUMNS = ("Timecode", "BlendShapeCount") + ARKIT_BLENDSHAPES + HEAD_EYE_CURVES

#: The curves the jaw mapping reads (usdjaw.solve.arkit_map); a take without them cannot drive the jaw.
JAW_CURVES = ("JawOpen", "JawForward", "JawLeft", "JawRight", "MouthClose")
_REQUIRED = ("Timecode", "BlendShapeCount", "JawOpen", "JawForward", "JawLeft", "JawRight")

#: Frame rates a take may be recorded at; the rate is inferred from the largest FF when not given.
STANDARD_RATES = (24.0, 25.0, 30.0, 48.0, 50.0, 60.0)

_TIMECODE = re.compile(r"^(\d{2}):(\d{2}):(\d{2})[:;](\d{2,3})(?:\.(\d{1,3}))?$")


@dataclass
class ArkitTake:
    """A face-capture take: frames on a regular grid of the take's rate.

    Attributes
    ----------
    path : Path
    fps : float
        Frames per second of the take (given, or inferred from the timecodes).
    frames : ndarray, shape (F,)
        Absolute frame numbers of the timecodes, strictly increasing, after
        duplicates were dropped.
    curves : dict of str to ndarray, shape (F,)
        Every curve of the header but ``Timecode`` and ``BlendShapeCount``.
    duplicates : list of int
        File rows (1-based lines) dropped because they repeat the previous timecode.
    dropped : list of tuple(int, int)
        Gaps: (last frame before, frames missing) wherever frames were skipped.
    """

    path: Path
    fps: float
    frames: np.ndarray
    curves: dict[str, np.ndarray]
    duplicates: list[int] = field(default_factory=list)
    dropped: list[tuple[int, int]] = field(default_factory=list)

    @property
    def start_timecode(self) -> str:
        return timecode_from_frame(self.frames[0], self.fps)

    def times(self) -> np.ndarray:
        """Time codes of the frames, counted from the take's first frame (frame 0)."""
        return self.frames - self.frames[0]

    def jaw(self) -> np.ndarray:
        """``(F, 4)`` of JawOpen, JawForward, JawLeft, JawRight."""
        return np.column_stack([self.curves[name] for name in JAW_CURVES[:4]])


def frame_from_timecode(text: str, fps: float | None = None) -> tuple[int, int, int, int, float]:
    """Parse ``HH:MM:SS:FF.mmm`` into (hours, minutes, seconds, frame, fraction); ValueError when malformed."""
    match = _TIMECODE.match(text.strip())
    if not match:
        raise ValueError(f"timecode {text!r} is not HH:MM:SS:FF.mmm")
    hh, mm, ss, ff = (int(match[i]) for i in range(1, 5))
    fraction = int(match[5].ljust(3, "0")) / 1000.0 if match[5] else 0.0
    if mm > 59 or ss > 59 or (fps is not None and ff >= fps):
        raise ValueError(f"timecode {text!r} is out of range" + (f" for {fps:g} fps" if fps else ""))
    return hh, mm, ss, ff, fraction


def timecode_from_frame(frame: float, fps: float) -> str:
    """``HH:MM:SS:FF.mmm`` of an absolute frame number at ``fps``."""
    whole = int(np.floor(frame + 1e-9))
    fraction = int(round((frame - whole) * 1000))
    rate = int(round(fps))
    seconds, ff = divmod(whole, rate)
    minutes, ss = divmod(seconds, 60)
    hh, mm = divmod(minutes, 60)
    return f"{hh:02d}:{mm:02d}:{ss:02d}:{ff:02d}.{min(fraction, 999):03d}"


def _infer_rate(max_ff: int, path: Path) -> float:
    for rate in STANDARD_RATES:
        if max_ff < rate:
            return rate
    raise CurveError(f"{path}: frame numbers in the timecodes reach {max_ff}, beyond any standard rate; give --fps")


def read_arkit_take(path: os.PathLike | str, fps: float | None = None) -> ArkitTake:
    """Read a Live Link Face CSV.

    Parameters
    ----------
    path : path-like
    fps : float, optional
        The take's frame rate; by default the smallest standard rate above the
        largest FF of its timecodes (a take shorter than a second may need it given).

    Returns
    -------
    ArkitTake

    Raises
    ------
    CurveError
        Naming the file and the row (its line number) or the missing column:
        a header from another app, missing jaw curves, a malformed or
        backwards timecode, a NaN, empty or non-numeric value.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise CurveError(f"{path}: face-capture CSV not found") from None
    except (IsADirectoryError, UnicodeDecodeError) as exc:
        raise CurveError(f"{path}: not a text CSV ({type(exc).__name__}); give a Live Link Face CSV export") from None
    try:
        rows = list(csv.reader(text.splitlines()))
    except csv.Error as exc:  # a NUL byte, or a field beyond csv's size limit (an unclosed quote)
        raise CurveError(f"{path}: not a readable CSV file ({exc}); give a Live Link Face CSV export") from None
    if not rows or not rows[0]:
        raise CurveError(f"{path}: empty file; give a Live Link Face CSV export")
    header = [name.strip() for name in rows[0]]
    if header[0] != "Timecode" or "BlendShapeCount" not in header:
        raise CurveError(
            f"{path}: line 1: header starts {','.join(header[:3])!r}, not 'Timecode,BlendShapeCount,...'; "
            "this is not a Live Link Face CSV (export the take from the Live Link Face app)"
        )
    missing = [name for name in _REQUIRED if name not in header]
    if missing:
        raise CurveError(f"{path}: line 1: missing column(s) {', '.join(missing)}; the jaw mapping needs "
                         f"{', '.join(_REQUIRED[2:])} (re-export the take with all blend shapes)")
    if len(set(header)) != len(header):
        twice = sorted({n for n in header if header.count(n) > 1})
        raise CurveError(f"{path}: line 1: column(s) {', '.join(twice)} appear twice; fix the header")
    if len(rows) < 2:
        raise CurveError(f"{path}: no frames after the header")

    stamps, values = [], np.empty((len(rows) - 1, len(header) - 1))
    for i, row in enumerate(rows[1:]):
        line = i + 2
        if len(row) != len(header):
            raise CurveError(f"{path}: line {line}: {len(row)} fields for {len(header)} columns; "
                             "the row is cut or has extra fields")
        try:
            stamps.append(frame_from_timecode(row[0]))
        except ValueError as exc:
            raise CurveError(f"{path}: line {line}: {exc}; fix or drop the row") from None
        for j, cell in enumerate(row[1:], start=1):
            # The curves reader's rule: plain decimals only (float() would also read "1_0" as 10).
            if not DECIMAL.match(cell.strip()):
                raise CurveError(f"{path}: line {line}, column {header[j]}: {cell!r} is not a number")
            value = float(cell)
            if not np.isfinite(value):
                raise CurveError(f"{path}: line {line}, column {header[j]}: {cell.strip()!r} is not a finite "
                                 "number (tracking lost?); drop the row or fill it")
            values[i, j - 1] = value
    rate = float(fps) if fps else _infer_rate(max(s[3] for s in stamps), path)
    frames = np.empty(len(stamps))
    for i, (hh, mm, ss, ff, fraction) in enumerate(stamps):
        if ff >= rate:
            raise CurveError(f"{path}: line {i + 2}: frame {ff} of timecode {rows[i + 1][0]!r} does not exist at "
                             f"{rate:g} fps; give the take's --fps")
        frames[i] = ((hh * 60 + mm) * 60 + ss) * rate + ff + fraction
    step = np.diff(frames)
    if np.any(step < 0):
        bad = int(np.flatnonzero(step < 0)[0])
        raise CurveError(f"{path}: line {bad + 3}: timecode {rows[bad + 2][0]!r} goes back in time from "
                         f"{rows[bad + 1][0]!r}; the take is out of order or two takes are joined")
    keep = np.concatenate([[True], step > 1e-6])
    duplicates = [int(i) + 2 for i in np.flatnonzero(~keep)]
    frames, values = frames[keep], values[keep]
    gaps = np.diff(frames)
    dropped = [(int(round(frames[i])), int(round(gaps[i])) - 1) for i in np.flatnonzero(gaps > 1.5)]
    curves = {name: values[:, j].copy() for j, name in enumerate(header[1:]) if name != "BlendShapeCount"}
    return ArkitTake(path, rate, frames, curves, duplicates, dropped)


def write_arkit_take(path: os.PathLike | str, frames: np.ndarray, fps: float, curves: dict[str, np.ndarray]) -> Path:
    """Write a take in the Live Link Face layout (every column; curves not given are 0).

    Parameters
    ----------
    path : path-like
    frames : ndarray, shape (F,)
        Absolute frame numbers (whole frames).
    fps : float
    curves : dict of str to ndarray, shape (F,)
        Values by column name of :data:`LIVE_LINK_FACE_COLUMNS`.
    """
    unknown = set(curves) - set(LIVE_LINK_FACE_COLUMNS)
    if unknown:
        raise ValueError(f"unknown Live Link Face column(s): {', '.join(sorted(unknown))}")
    names = LIVE_LINK_FACE_COLUMNS[2:]
    count = len(names)
    path = Path(path)
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(LIVE_LINK_FACE_COLUMNS)
        for i, frame in enumerate(np.asarray(frames, dtype=np.float64)):
            row = [timecode_from_frame(frame, fps), count]
            row += [repr(float(curves[n][i])) if n in curves else "0.0" for n in names]
            writer.writerow(row)
    return path
