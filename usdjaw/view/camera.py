"""The viewer's camera and the projection of scene points to pixels.

viser reports each client's camera (position, orientation, vertical field
of view, aspect) in the OpenCV convention: the camera looks along its +z, y
points down the image. :func:`project` maps scene points to CSS pixels of
the canvas with it, which is how a test finds the chin handle's arrows on
screen without reading the three.js scene.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usdjaw.solve.rotations import matrix_from_quaternion

__all__ = ["SCENE_PER_MM", "CameraView", "side_view", "project"]

#: Scene units per millimetre. viser's camera clips at 0.01 and 1000 scene units and its grid and
#: gizmo defaults are sized for metres-to-decimetres scenes, so 1 unit = 100 mm puts a 150 mm skull
#: well inside both.
SCENE_PER_MM = 0.01


@dataclass(frozen=True)
class CameraView:
    """A camera placement in skull space, mm: where it is, what it looks at, which way is up."""

    position: np.ndarray
    look_at: np.ndarray
    up: np.ndarray


def side_view(points: np.ndarray, distance_mm: float = 240.0) -> CameraView:
    """A view of ``points`` (N, 3) from the subject's left (+x), a little above and in front.

    Opening, protrusion and lateral motion all show from there: the chin moves
    down and back in the image plane.
    """
    centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
    direction = np.array([1.0, 0.15, 0.35])
    direction /= np.linalg.norm(direction)
    return CameraView(centre + distance_mm * direction, centre, np.array([0.0, 1.0, 0.0]))


def project(points_mm: np.ndarray, wxyz, position, fov: float, width: float, height: float) -> np.ndarray:
    """Pixel coordinates (N, 2) of skull-space points (N, 3, mm) for a viser camera.

    Parameters
    ----------
    points_mm : ndarray, shape (N, 3)
    wxyz, position : the camera's orientation (4,) and position (3,) in scene units, as viser reports them
    fov : float
        Vertical field of view, radians.
    width, height : float
        Canvas size in CSS pixels.
    """
    rotation = matrix_from_quaternion(np.asarray(wxyz, dtype=np.float64))
    scene = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3) * SCENE_PER_MM
    camera = (scene - np.asarray(position, dtype=np.float64)) @ rotation
    focal = 0.5 * height / np.tan(0.5 * fov)
    return np.column_stack([0.5 * width + focal * camera[:, 0] / camera[:, 2],
                            0.5 * height + focal * camera[:, 1] / camera[:, 2]])
