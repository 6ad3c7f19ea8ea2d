"""The image folder of a capture: ``DIR/<camera>/<frame:06d>.png``, 8-bit grey (docs/file-formats.md#capture-images)."""

from __future__ import annotations

import os
import re
from pathlib import Path

import cv2
import numpy as np

from usdjaw.errors import CaptureError

__all__ = ["scan_images", "read_grey"]

_FRAME = re.compile(r"^(\d{6})\.png$")


def scan_images(root: os.PathLike | str) -> dict[str, dict[int, Path]]:
    """Index an image folder.

    Returns
    -------
    index : dict of camera name -> {frame: path}
        Cameras sorted by name; a camera folder without frames is kept (empty).

    Raises
    ------
    CaptureError
        If the folder does not exist or holds no camera folder with images.
    """
    root = Path(root)
    if root.is_file():
        raise CaptureError(f"{root}: is a file, not an image folder; give the folder holding <camera>/<frame:06d>.png")
    if not root.is_dir():
        raise CaptureError(f"{root}: image folder not found; expected {root}/<camera>/<frame:06d>.png")
    index: dict[str, dict[int, Path]] = {}
    for sub in sorted(p for p in root.iterdir() if p.is_dir()):
        index[sub.name] = {int(m.group(1)): p for p in sorted(sub.iterdir()) if (m := _FRAME.match(p.name))}
    if not any(index.values()):
        raise CaptureError(f"{root}: no images; expected {root}/<camera>/<frame:06d>.png")
    return index


def read_grey(path: Path | None) -> tuple[np.ndarray | None, str | None]:
    """Read an 8-bit grey image; a missing or unreadable file is reported, not raised.

    Returns
    -------
    image : ndarray, shape (H, W), uint8, or None
    problem : str or None
        Why the image could not be used.
    """
    if path is None:
        return None, "missing image"
    if Path(path).is_dir():
        return None, f"{path} is a folder, not an image"
    if not Path(path).is_file():
        return None, f"missing image {path}"
    try:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    except cv2.error:
        img = None
    if img is None or img.size == 0:
        return None, f"unreadable image {path} (corrupt, truncated or not a PNG)"
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if img.dtype != np.uint8:
        return None, f"{path}: expected 8-bit grey, got {img.dtype}"
    return img, None
