"""What the tracker knows of each tag before it sees an image: corners, sample points, textures, facing.

:class:`CubeFaces` is built once per cube layout and read by every stage:
detection (which tag is on which cube, which tags should be in view),
the corner pose (the tags' corners in the cube frame) and the photometric
refinement (its sample grid and the face textures).
"""

from __future__ import annotations

import numpy as np

from usdjaw.capture.markers import TEXTURE_PPM, face_texture, texture_ppm
from usdjaw.capture.rig_layout import CubeLayout, face_frame
from usdjaw.capture.track.blur import blurred_colors

__all__ = ["EDGE_BAND", "CubeFaces", "face_samples"]

#: A photometric sample is an edge sample when its tag color, blurred by 0.25 mm, lies between this and
#: 1 - this: within ~0.3 mm of a black/white edge, where the image gradient carries the pose.
EDGE_BAND = 0.1


def face_samples(layout: CubeLayout, face: str, tag: int, step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Photometric sample points of one face.

    The grid, along the tag's own rows and columns, covers the tag and half
    of the white border between it and the nearest edge of the face (the
    cube's edges, where a neighboring face or another cube may show, are
    left out). Only samples near a black/white edge carry pose information;
    those within ~0.3 mm (``EDGE_BAND``) are all kept, and one in four of
    the rest, which only anchor the per-face gain and bias.

    Returns
    -------
    points : ndarray, shape (N, 3)
        Cube frame, mm.
    face_mm : ndarray, shape (N, 2)
        The points from the face's top-left corner along ``u`` and ``v``, mm.
    normal : ndarray, shape (3,)
        Outward, cube frame.
    """
    cube = layout.cubes[layout.tag_index()[tag][0]]
    size = layout.size_of(cube)
    c, u, v = face_frame(face, size)
    t = layout.tag_frame(cube, face)
    origin = c - 0.5 * size * (u + v)
    # The tag's axes and corners in face coordinates (mm from the face's top-left corner).
    axes = np.array([[t.u @ u, t.u @ v], [t.v @ u, t.v @ v]])
    q = np.stack([(t.corners - origin) @ u, (t.corners - origin) @ v], 1)
    border = max(0.0, float(np.minimum(q, size - q).min()))
    # Half the border, shrunk for a tag turned off the face's axes so the grid's corners stay on the face.
    half = 0.5 * t.edge + 0.5 * border / np.abs(axes).sum(0).max()
    # A grid offset by half a step never lands on a cell boundary.
    g = np.arange(-half + 0.5 * step, half, step)
    a, b = (x.reshape(-1) for x in np.meshgrid(g, g))
    face_mm = ((t.center - origin) @ np.stack([u, v], 1)) + a[:, None] * axes[0] + b[:, None] * axes[1]
    ppm = 24.0
    texture = face_texture(layout, tag, ppm)
    soft = blurred_colors(texture, texture_ppm(texture, size), face_mm, np.eye(2) * 0.25**2)
    keep = ((soft > EDGE_BAND) & (soft < 1.0 - EDGE_BAND)) | (np.arange(len(a)) % 4 == 0)
    pts = t.center + a[keep, None] * t.u + b[keep, None] * t.v
    return pts, face_mm[keep], np.cross(v, u)


class CubeFaces:
    """Every tag of a cube layout, in the cube frame.

    Parameters
    ----------
    layout : CubeLayout
    sample_mm : float
        Spacing of the photometric sample grid (``TrackOptions.sample_mm``).

    Attributes
    ----------
    tag_index : dict of tag id -> (cube index, face)
    corners : dict of tag id -> ndarray, shape (4, 3)
        The tag's corners, OpenCV order, mm: the cube JSON's, else the built-in convention's.
    sizes : dict of tag id -> float
        The edge of the tag's cube, mm.
    samples : dict of tag id -> (points (N, 3), face_mm (N, 2), normal (3,))
        See :func:`face_samples`.
    probes : dict of tag id -> ndarray, shape (3, 3)
        The samples' center and 1 mm steps from it along the face's ``u`` and ``v``.
    textures : dict of tag id -> dict of ppm -> ndarray
        The face texture at each of :data:`~usdjaw.capture.markers.TEXTURE_PPM` (nominal; the exact
        resolution is ``texture_ppm(texture, sizes[tag])``).
    """

    def __init__(self, layout: CubeLayout, sample_mm: float) -> None:
        self.layout = layout
        self.tag_index = layout.tag_index()
        self.corners: dict[int, np.ndarray] = {}
        self.samples: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.probes: dict[int, np.ndarray] = {}
        self.textures: dict[int, dict[float, np.ndarray]] = {}
        self.sizes: dict[int, float] = {}
        for cube in layout.cubes:
            for face, tag in cube.faces.items():
                self.sizes[tag] = layout.size_of(cube)
                self.corners[tag] = layout.tag_frame(cube, face).corners
                self.samples[tag] = face_samples(layout, face, tag, sample_mm)
                center = self.samples[tag][0].mean(0)
                _, u, v = face_frame(face, self.sizes[tag])
                self.probes[tag] = np.stack([center, center + u, center + v])
                self.textures[tag] = {p: face_texture(layout, tag, p) for p in TEXTURE_PPM}

    def facing(self, camera_center: np.ndarray, T: np.ndarray, tag: int) -> float:
        """Cosine between a tag's outward normal and its line of sight to a camera, cube at ``T`` (4, 4)."""
        sight = camera_center - (T[:3, :3] @ self.probes[tag][0] + T[:3, 3])
        return float((T[:3, :3] @ self.samples[tag][2]) @ sight / np.linalg.norm(sight))
