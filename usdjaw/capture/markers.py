"""Markers and boards as printed: cube-face tag textures, their ink and paper levels, ChArUco boards.

What the synthetic renderer paints and the tracker expects to see are the
same faces, so both read them from here (the tracker does not depend on the
renderer). :class:`BoardSpec` and its JSON file describe the calibration
board for the renderer and for :func:`usdjaw.capture.calibrate.calibrate`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from usdjaw.capture.rig_layout import CubeLayout, _read_json, aruco_dictionary, face_frame, json_number
from usdjaw.errors import CaptureError
from usdjaw.io.atomic import atomic_outputs

__all__ = ["BLACK", "TEXTURE_PPM", "WHITE", "BoardSpec", "face_texture", "load_board", "save_board", "texture_ppm"]

#: Texture resolutions (pixels per mm) kept per face; the renderer uses the
#: coarsest one still finer than the supersampled image, so minification
#: never aliases.
TEXTURE_PPM = (48.0, 24.0, 12.0, 6.0)
#: Intensities of black ink and white paper under full light, 8-bit.
BLACK, WHITE = 25.0, 225.0


def face_texture(layout: CubeLayout, tag_id: int, ppm: float) -> np.ndarray:
    """A cube face as printed: white, with the ArUco tag (``cv2.aruco.generateImageMarker``) where it is glued.

    The tag sits where ``layout.tag_frame`` puts it (the cube JSON's corners,
    else centered and upright). A tag whose corners fall on texel corners
    with its edges along the texture's axes (the built-in convention, and
    tags turned by quarter turns) is copied texel for texel; any other is
    drawn from its cells with 4 x 4 samples per texel.

    Parameters
    ----------
    layout : CubeLayout
    tag_id : int
    ppm : float
        Texture pixels per mm, nominal: the texture has ``round(size * ppm)``
        texels across a face of edge ``size``, so its exact resolution is
        ``texture_ppm(texture, size)``.

    Returns
    -------
    texture : ndarray, shape (N, N), float32 in [0, 1]
        Pixel ``(x, y)`` covers face coordinates ``[x, x+1] / ppm`` from the
        face's top-left corner (``u`` right, ``v`` down).
    """
    index, face = layout.tag_index()[int(tag_id)]
    cube = layout.cubes[index]
    size = layout.size_of(cube)
    n = int(round(size * ppm))
    scale = n / size
    c, u, v = face_frame(face, size)
    tag = layout.tag_frame(cube, face)
    origin = c - 0.5 * size * (u + v)
    q = np.stack([(tag.corners - origin) @ u, (tag.corners - origin) @ v], 1) * scale  # texels, TL TR BR BL
    right, down = q[1] - q[0], q[3] - q[0]
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, layout.dictionary))
    aligned = (np.abs(q - np.rint(q)).max() < 1e-6 and min(np.abs(right).min(), np.abs(down).min()) < 1e-6)
    if aligned:
        side, samples = int(round(np.abs(right).max())), 1
    else:
        side, samples = dictionary.markerSize + 2, 4
    cells = dictionary.generateImageMarker(int(tag_id), side, borderBits=1).astype(np.float32) / 255.0
    # Each texel's samples in the tag's own coordinates (0..1 along its rows and columns).
    offsets = (np.arange(samples) + 0.5) / samples
    grid = np.arange(n)[:, None] + offsets[None, :]
    y, x = (g.reshape(-1) for g in np.meshgrid(grid.reshape(-1), grid.reshape(-1), indexing="ij"))
    rel = np.stack([x, y], 1) - q[0]
    a = rel @ (right / (right @ right))
    b = rel @ (down / (down @ down))
    inside = (a >= 0) & (a < 1) & (b >= 0) & (b < 1)
    values = np.ones(len(a), np.float32)
    col = np.minimum((a[inside] * side).astype(int), side - 1)
    row = np.minimum((b[inside] * side).astype(int), side - 1)
    values[inside] = cells[row, col]
    tex = values.reshape(n, samples, n, samples).mean(axis=(1, 3), dtype=np.float32)
    return tex.astype(np.float32)


def texture_ppm(texture: np.ndarray, size: float) -> float:
    """The exact texels per mm of a :func:`face_texture` of a face of edge ``size`` mm."""
    return texture.shape[1] / float(size)


@dataclass
class BoardSpec:
    """A ChArUco calibration board.

    Attributes
    ----------
    dictionary : str
    squares_x, squares_y : int
    square_mm, marker_mm : float
    """

    dictionary: str = "DICT_4X4_50"
    squares_x: int = 7
    squares_y: int = 5
    square_mm: float = 8.0
    marker_mm: float = 6.0

    def board(self) -> cv2.aruco.CharucoBoard:
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_mm, self.marker_mm, d)

    @property
    def size_mm(self) -> tuple[float, float]:
        return self.squares_x * self.square_mm, self.squares_y * self.square_mm

    def to_json(self) -> dict:
        return {
            "dictionary": self.dictionary,
            "squares_x": self.squares_x,
            "squares_y": self.squares_y,
            "square_mm": self.square_mm,
            "marker_mm": self.marker_mm,
        }


def save_board(path: os.PathLike | str, spec: BoardSpec, force: bool = False) -> Path:
    """Write a board JSON ``{dictionary, squares_x, squares_y, square_mm, marker_mm}``."""
    with atomic_outputs([path], force=force) as (tmp,):
        tmp.write_text(json.dumps(spec.to_json(), indent=2) + "\n", encoding="utf-8")
    return Path(path)


def load_board(path: os.PathLike | str) -> BoardSpec:
    """Read and check a board JSON written by :func:`save_board`.

    Raises
    ------
    CaptureError
        Naming the file, the key at fault and the fix.
    """
    path = Path(path)
    doc = _read_json(path, "board")
    keys = ("dictionary", "squares_x", "squares_y", "square_mm", "marker_mm")
    if not isinstance(doc, dict):
        raise CaptureError(f"{path}: expected a JSON object with {', '.join(keys)}")
    missing = [k for k in keys if k not in doc]
    if missing:
        raise CaptureError(f"{path}: missing {', '.join(missing)}; a board JSON has {', '.join(keys)}")
    dictionary = aruco_dictionary(doc["dictionary"], f"{path}: dictionary")
    sx = json_number(doc["squares_x"], f"{path}: squares_x", integer=True)
    sy = json_number(doc["squares_y"], f"{path}: squares_y", integer=True)
    if sx < 2 or sy < 2 or sx * sy > 10000:
        raise CaptureError(f"{path}: squares_x and squares_y must be 2 or more (a ChArUco board needs inner "
                           f"corners), got {sx} x {sy}")
    square = json_number(doc["square_mm"], f"{path}: square_mm", positive=True)
    marker = json_number(doc["marker_mm"], f"{path}: marker_mm", positive=True)
    if marker >= square:
        raise CaptureError(f"{path}: marker_mm {marker:g} must be smaller than square_mm {square:g} "
                           "(each marker sits inside a white square)")
    n_tags = int(dictionary.bytesList.shape[0])
    if sx * sy // 2 > n_tags:
        raise CaptureError(f"{path}: a {sx} x {sy} board needs {sx * sy // 2} markers, {doc['dictionary']} has "
                           f"{n_tags}; use a larger dictionary or fewer squares")
    return BoardSpec(doc["dictionary"], sx, sy, square, marker)
