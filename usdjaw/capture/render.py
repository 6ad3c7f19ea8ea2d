"""Synthetic multi-camera renderer: marker cubes and ChArUco boards, with ground truth.

The faces it paints (tag textures, ink and paper levels, boards) are
:mod:`usdjaw.capture.markers`', re-exported here for existing imports.

Every visible planar face (a cube face with its real ArUco bitmap and white
border, or a calibration board) is drawn by inverse-warping its texture with
the face-to-image homography (``cv2.warpPerspective``) into a supersampled
image; back faces are culled and faces are painted far to near, so cubes hide
each other. Each cube has its own size and each tag sits where the cube
layout puts it (``CubeLayout.size_of``, ``tag_frame``: the cube JSON's
corners, else the built-in convention), so cubes glued any way can be drawn. The image is then box-filtered down (anti-aliasing), distorted
with the camera's lens model, defocused, vignetted and given sensor noise.
This is the capture tests' ground truth (docs/design-notes.md#synthetic-renderer).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from usdjaw.capture.rig_layout import (
    FACE_NAMES,
    Camera,
    CubeLayout,
    default_cubes,
    default_rig,
    face_frame,
    rig_target,
    save_cameras,
    save_cubes,
)
from usdjaw.capture.markers import BLACK, TEXTURE_PPM, WHITE, BoardSpec, face_texture, load_board, save_board
from usdjaw.errors import CaptureError
from usdjaw.io.atomic import atomic_outputs, check_outputs
from usdjaw.progress import Progress, as_progress

__all__ = [
    "CALIBRATION_FILES",
    "SEQUENCE_FILES",
    "BoardSpec",
    "Renderer",
    "board_target",
    "calibration_board_poses",
    "calibration_files",
    "default_session",
    "face_texture",
    "head_motion",
    "image_path",
    "load_board",
    "render_calibration",
    "render_sequence",
    "save_board",
    "sequence_files",
]

#: What :func:`render_sequence` writes besides the images, by role.
SEQUENCE_FILES = {"cameras": "cameras.json", "cubes": "cubes.json", "truth": "truth.npz"}
#: What :func:`render_calibration` writes besides the images, by role.
CALIBRATION_FILES = {"board": "board.json", "truth": "calib_truth.npz", "cameras_truth": "cameras_truth.json"}


def image_path(root: os.PathLike | str, camera: str, frame: int) -> Path:
    """``DIR/<camera>/<frame:06d>.png`` (docs/file-formats.md#capture-images)."""
    return Path(root) / camera / f"{int(frame):06d}.png"


def sequence_files(out_dir: os.PathLike | str, cameras: list[Camera], frames: int) -> list[Path]:
    """Every file :func:`render_sequence` writes for ``frames`` frames into ``out_dir``."""
    out = Path(out_dir)
    images = [image_path(out / "images", c.name, f) for f in range(frames) for c in cameras]
    return [out / name for name in SEQUENCE_FILES.values()] + images


def calibration_files(out_dir: os.PathLike | str, cameras: list[Camera], views: int) -> list[Path]:
    """Every file :func:`render_calibration` writes for ``views`` board views into ``out_dir``."""
    out = Path(out_dir)
    images = [image_path(out / "calib", c.name, v) for v in range(views) for c in cameras]
    return [out / name for name in CALIBRATION_FILES.values()] + images


@dataclass
class _Plane:
    """A textured planar quad in world space, ready to paint."""

    corners: np.ndarray  # (4, 3) world, texture corners (TL, TR, BR, BL)
    textures: dict[float, np.ndarray]  # ppm -> texture covering exactly the quad
    size_mm: tuple[float, float]
    normal: np.ndarray  # (3,) outward, world
    shade: bool


class Renderer:
    """Renders 8-bit grey images of marker cubes or boards into calibrated cameras.

    Parameters
    ----------
    cameras : list of Camera
    layout : CubeLayout, optional
        Needed for :meth:`render_cubes`.
    supersample : int
        Rendering resolution factor before the anti-aliasing box filter.
    blur_sigma : float
        Defocus, Gaussian sigma in output pixels.
    noise_sigma : float
        Sensor noise, grey levels (plus a shot-noise term growing with intensity).
    vignetting : float
        Relative light loss at the image corners.
    seed : int
        Background texture and noise are drawn from ``(seed, camera, frame)``.
    """

    def __init__(
        self,
        cameras: list[Camera],
        layout: CubeLayout | None = None,
        *,
        supersample: int = 2,
        blur_sigma: float = 0.6,
        noise_sigma: float = 1.0,
        vignetting: float = 0.25,
        seed: int = 0,
    ) -> None:
        self.cameras = cameras
        self.layout = layout
        self.ss = int(supersample)
        self.blur_sigma = float(blur_sigma)
        self.noise_sigma = float(noise_sigma)
        self.vignetting = float(vignetting)
        self.seed = int(seed)
        self._backgrounds: dict[str, np.ndarray] = {}
        self._gains: dict[str, np.ndarray] = {}
        self._maps: dict[str, tuple[np.ndarray, np.ndarray] | None] = {}
        self._face_textures: dict[int, dict[float, np.ndarray]] = {}
        self._board: tuple[BoardSpec, dict[float, np.ndarray]] | None = None
        if layout is not None:
            for cube in layout.cubes:
                for tag in cube.faces.values():
                    self._face_textures[tag] = {p: face_texture(layout, tag, p) for p in TEXTURE_PPM}

    # -- per-camera constant images --------------------------------------------
    def _background(self, ci: int) -> np.ndarray:
        cam = self.cameras[ci]
        if cam.name not in self._backgrounds:
            rng = np.random.default_rng([self.seed, ci, 1])
            h, w = cam.height * self.ss, cam.width * self.ss
            # Smooth clutter at a few scales: a dim, textured backdrop (skin, lips, studio).
            bg = np.full((h, w), 70.0, np.float32)
            for cell, amp in ((64, 25.0), (16, 12.0), (4, 6.0)):
                small = rng.normal(0.0, amp, (max(h // cell, 2), max(w // cell, 2))).astype(np.float32)
                bg += cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
            self._backgrounds[cam.name] = bg
        return self._backgrounds[cam.name]

    def _gain(self, ci: int) -> np.ndarray:
        cam = self.cameras[ci]
        if cam.name not in self._gains:
            y, x = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float32)
            r2 = ((x - cam.K[0, 2]) ** 2 + (y - cam.K[1, 2]) ** 2) / (0.25 * (cam.width**2 + cam.height**2))
            self._gains[cam.name] = (1.0 - self.vignetting * r2).astype(np.float32)
        return self._gains[cam.name]

    def _distortion_map(self, ci: int) -> tuple[np.ndarray, np.ndarray] | None:
        """For each output pixel, where its undistorted ray lands in the ideal image (None if no distortion)."""
        cam = self.cameras[ci]
        if cam.name not in self._maps:
            if not np.any(cam.dist):
                self._maps[cam.name] = None
            else:
                y, x = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float64)
                pts = np.stack([x.ravel(), y.ravel()], 1).reshape(-1, 1, 2)
                criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-6)
                ideal = cv2.undistortPoints(pts, cam.K, cam.dist, R=None, P=cam.K, criteria=criteria)
                ideal = ideal.reshape(cam.height, cam.width, 2)
                self._maps[cam.name] = (ideal[..., 0].astype(np.float32), ideal[..., 1].astype(np.float32))
        return self._maps[cam.name]

    # -- painting --------------------------------------------------------------
    def _paint(self, ci: int, planes: list[_Plane], frame: int) -> np.ndarray:
        return self._finish(ci, self._draw(ci, planes), frame)

    def _draw(self, ci: int, planes: list[_Plane]) -> np.ndarray:
        """The supersampled, noise-free float image of ``planes`` over the background."""
        cam = self.cameras[ci]
        ss = self.ss
        # Supersampled pixel center j sits at output coordinate (j + 0.5) / ss - 0.5.
        Kss = np.diag([ss, ss, 1.0]) @ cam.K
        Kss[:2, 2] += 0.5 * (ss - 1)
        img = self._background(ci).copy()
        h, w = img.shape
        center = cam.center
        items = []
        for pl in planes:
            mid = pl.corners.mean(0)
            if pl.normal @ (center - mid) <= 0.0:
                continue  # back face
            xc = pl.corners @ cam.R.T + cam.t
            if np.any(xc[:, 2] <= 1.0):
                continue
            items.append((float((mid @ cam.R.T + cam.t)[2]), pl, xc))
        items.sort(key=lambda it: -it[0])  # far to near: nearer faces overwrite
        for _, pl, xc in items:
            uv = (xc / xc[:, 2:3]) @ Kss.T
            uv = uv[:, :2]
            x0, y0 = np.floor(uv.min(0)).astype(int) - 2
            x1, y1 = np.ceil(uv.max(0)).astype(int) + 3
            x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
            if x1 <= x0 or y1 <= y0:
                continue
            edge = max(np.linalg.norm(uv[1] - uv[0]), np.linalg.norm(uv[2] - uv[1])) / max(pl.size_mm)
            ppm = min((p for p in pl.textures if p >= edge), default=max(pl.textures))
            tex = pl.textures[ppm]
            th, tw = tex.shape
            src = np.array([[0, 0], [tw, 0], [tw, th], [0, th]], np.float32) - 0.5
            H = cv2.getPerspectiveTransform(src, (uv - [x0, y0]).astype(np.float32))
            size = (x1 - x0, y1 - y0)
            patch = cv2.warpPerspective(tex, H, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
            mask = cv2.warpPerspective(
                np.ones_like(tex), H, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
            )
            light = 1.0
            if pl.shade:
                # Lambertian-ish falloff towards grazing views (light near the cameras).
                view = center - pl.corners.mean(0)
                light = 0.6 + 0.4 * float(pl.normal @ view / np.linalg.norm(view))
            color = light * (BLACK + (WHITE - BLACK) * patch)
            roi = img[y0:y1, x0:x1]
            roi += mask * (color - roi)
        return img

    def _finish(self, ci: int, img: np.ndarray, frame: int) -> np.ndarray:
        cam = self.cameras[ci]
        if self.ss > 1:
            img = cv2.resize(img, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
        maps = self._distortion_map(ci)
        if maps is not None:
            img = cv2.remap(img, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if self.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.blur_sigma)
        img = img * self._gain(ci)
        rng = np.random.default_rng([self.seed, ci, 2, int(frame)])
        sigma = np.sqrt(self.noise_sigma**2 + 0.01 * np.maximum(img, 0.0))
        img = img + sigma * rng.standard_normal(img.shape, dtype=np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    # -- scenes ----------------------------------------------------------------
    def cube_planes(self, cube_poses: np.ndarray) -> list[_Plane]:
        """The textured faces of all cubes at world poses ``cube_poses`` (C, 4, 4)."""
        if self.layout is None:
            raise CaptureError("Renderer: render_cubes needs a cube layout")
        planes = []
        for cube, pose in zip(self.layout.cubes, cube_poses):
            s = self.layout.size_of(cube)  # each tag sits on its face's texture where the cube JSON puts it
            R, t = pose[:3, :3], pose[:3, 3]
            for face in FACE_NAMES:
                c, u, v = face_frame(face, s)
                h = 0.5 * s
                local = np.stack([c - h * u - h * v, c + h * u - h * v, c + h * u + h * v, c - h * u + h * v])
                normal = R @ np.cross(v, u)
                if face in cube.faces:
                    textures = self._face_textures[cube.faces[face]]
                else:  # a face without a tag is blank white plastic
                    textures = {6.0: np.ones((int(6 * s), int(6 * s)), np.float32)}
                planes.append(_Plane(local @ R.T + t, textures, (s, s), normal, True))
        return planes

    def render_cubes(self, cube_poses: np.ndarray, frame: int = 0) -> dict[str, np.ndarray]:
        """Images of the cubes in every camera.

        Parameters
        ----------
        cube_poses : ndarray, shape (C, 4, 4) or (S, C, 4, 4)
            World pose of each cube of the layout; with a leading axis, the
            poses at ``S`` instants of the exposure, averaged (motion blur).
        frame : int
            Seeds the noise.

        Returns
        -------
        images : dict of camera name -> ndarray, shape (height, width), uint8
        """
        poses = np.asarray(cube_poses, float)
        instants = [self.cube_planes(p) for p in (poses if poses.ndim == 4 else poses[None])]
        out = {}
        for i, cam in enumerate(self.cameras):
            img = np.mean([self._draw(i, planes) for planes in instants], axis=0)
            out[cam.name] = self._finish(i, img, frame)
        return out

    def render_board(self, spec: BoardSpec, pose: np.ndarray, view: int = 0) -> dict[str, np.ndarray]:
        """Images of a ChArUco board at world ``pose`` (4, 4) in every camera.

        The board frame is OpenCV's: origin at the board's top-left corner, x
        along the squares' rows, y down, z into the board (the printed side
        faces -z).
        """
        if self._board is None or self._board[0] != spec:
            bw, bh = spec.size_mm
            textures = {}
            for ppm in (24.0, 12.0, 6.0):
                img = spec.board().generateImage((int(round(bw * ppm)), int(round(bh * ppm))), marginSize=0)
                textures[ppm] = img.astype(np.float32) / 255.0
            self._board = (spec, textures)
        textures = self._board[1]
        bw, bh = spec.size_mm
        local = np.array([[0, 0, 0], [bw, 0, 0], [bw, bh, 0], [0, bh, 0]], float)
        pose = np.asarray(pose, float)
        plane = _Plane(local @ pose[:3, :3].T + pose[:3, 3], textures, (bw, bh), -pose[:3, 2], False)
        return {cam.name: self._paint(i, [plane], view) for i, cam in enumerate(self.cameras)}


def head_motion(frames: int, rng: np.random.Generator, static: bool = False) -> np.ndarray:
    """World skull poses: slow head sway of a few degrees and millimetres about skull space.

    Returns
    -------
    skull : ndarray, shape (F, 4, 4)
    """
    t = np.arange(frames)[:, None] / 24.0
    freq = rng.uniform(0.1, 0.4, (1, 6))
    phase = rng.uniform(0, 2 * np.pi, (1, 6))
    amp = np.array([[2.0, 3.0, 1.5, 2.0, 1.5, 2.0]])  # deg, deg, deg, mm, mm, mm
    wave = amp * np.sin(2 * np.pi * freq * (0 if static else t) + phase)
    wave = np.broadcast_to(wave, (frames, 6))
    out = np.tile(np.eye(4), (frames, 1, 1))
    out[:, :3, :3] = Rotation.from_euler("xyz", wave[:, :3], degrees=True).as_matrix()
    out[:, :3, 3] = wave[:, 3:]
    return out


def calibration_board_poses(
    cameras: list[Camera], target: np.ndarray, spec: BoardSpec, views: int, rng: np.random.Generator
) -> np.ndarray:
    """Board poses around ``target``, each facing between two cameras so neighbours see it together.

    Returns
    -------
    poses : ndarray, shape (views, 4, 4)
        Board-to-world.
    """
    dirs = np.array([c.center - target for c in cameras])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    # Neighbours by angle: pairing each camera with its nearest others links the rig.
    order = np.argsort(-(dirs @ dirs.T), axis=1)
    bw, bh = spec.size_mm
    poses = []
    for k in range(views):
        a = k % len(cameras)
        b = order[a, 1 + (k // len(cameras)) % 3]
        n = dirs[a] + rng.uniform(0.2, 1.0) * dirs[b]
        n /= np.linalg.norm(n)
        # Tilts of up to ~40 degrees and a range of depths pin down focal
        # length and principal point, which frontal views leave correlated.
        n = Rotation.from_rotvec(np.radians(rng.uniform(10, 40)) * _unit_orthogonal(n, rng)).apply(n)
        z = -n  # the printed side (-z) faces the cameras
        x = np.cross([0.0, 1.0, 0.0], z) if abs(z[1]) < 0.9 else np.cross([1.0, 0.0, 0.0], z)
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z], 1)
        R = R @ Rotation.from_euler("z", rng.uniform(-40, 40), degrees=True).as_matrix()
        pose = np.eye(4)
        pose[:3, :3] = R
        # Spread over the field of view too: the principal point needs corners near the image edges.
        center = target + rng.uniform(-30.0, 30.0, 3) + rng.uniform(-30, 30) * dirs[a]
        pose[:3, 3] = center - R @ np.array([bw / 2, bh / 2, 0.0])
        poses.append(pose)
    return np.array(poses)


def _unit_orthogonal(n: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A random unit vector orthogonal to ``n``."""
    v = np.cross(n, rng.normal(size=3))
    return v / np.linalg.norm(v)


def _write_images(root: Path, frame: int, images: dict[str, np.ndarray], force: bool) -> None:
    """One frame's images, ``root/<camera>/<frame:06d>.png``, each written to a temporary name and renamed."""
    names = list(images)
    with atomic_outputs([image_path(root, n, frame) for n in names], force=force) as temps:
        for name, tmp in zip(names, temps):
            if not cv2.imwrite(str(tmp), images[name]):
                raise CaptureError(f"{tmp}: cannot write the image of camera {name}, frame {frame}")


def render_sequence(
    out_dir: os.PathLike | str,
    renderer: Renderer,
    skull: np.ndarray,
    jaw: np.ndarray,
    *,
    force: bool = False,
    progress: Progress | None = None,
) -> dict[str, Path]:
    """Render a jaw sequence and write cameras, cubes, images and ground truth (docs/file-formats.md#rendered-session).

    Parameters
    ----------
    out_dir : path
        Receives ``cameras.json``, ``cubes.json``, ``images/<camera>/<frame:06d>.png``
        and ``truth.npz``.
    renderer : Renderer
        With cameras and cube layout (each cube's ``pose_in_bone`` set).
    skull : ndarray, shape (F, 4, 4)
        World skull poses S_t.
    jaw : ndarray, shape (F, 4, 4)
        Jaw poses relative to the skull J_t; the world jaw is ``S_t J_t``.
    force : bool
        Overwrite existing outputs.
    progress : Progress, optional
        Told of every frame rendered (task ``render``).

    Returns
    -------
    paths : dict with keys ``cameras``, ``cubes``, ``images``, ``truth``

    Notes
    -----
    ``truth.npz`` is a corpus (docs/file-formats.md#corpus-npz): ``poses`` = world jaw poses,
    ``skull`` = world skull poses, ``times``; plus ``cube_poses`` (F, C, 4, 4)
    world cube poses and ``cube_names``.
    """
    out = Path(out_dir)
    layout = renderer.layout
    skull, jaw = np.asarray(skull, float), np.asarray(jaw, float)
    if skull.shape != jaw.shape or skull.ndim != 3:
        raise CaptureError(f"render_sequence: skull {skull.shape} and jaw {jaw.shape} must both be (F, 4, 4)")
    if any(c.pose_in_bone is None for c in layout.cubes):
        raise CaptureError("render_sequence: every cube needs pose_in_bone to be rendered")
    paths = {role: out / name for role, name in SEQUENCE_FILES.items()}
    check_outputs(sequence_files(out, renderer.cameras, len(skull)), force)
    jaw_world = skull @ jaw
    bone = {"skull": skull, "jaw": jaw_world}
    cube_poses = np.stack([bone[c.bone] @ c.pose_in_bone for c in layout.cubes], axis=1)
    with as_progress(progress).task("render", total=len(skull), unit="frame") as task:
        for f in range(len(skull)):
            _write_images(out / "images", f, renderer.render_cubes(cube_poses[f], f), force)
            task.advance()
    save_cameras(paths["cameras"], renderer.cameras, force=force)
    save_cubes(paths["cubes"], layout, force=force)
    with atomic_outputs([paths["truth"]], force=force) as (tmp,):
        np.savez(
            tmp,
            poses=jaw_world,
            skull=skull,
            times=np.arange(len(skull), dtype=np.float64),
            cube_poses=cube_poses,
            cube_names=np.array([c.name for c in layout.cubes]),
        )
    paths["images"] = out / "images"
    return paths


def render_calibration(
    out_dir: os.PathLike | str,
    renderer: Renderer,
    spec: BoardSpec,
    poses: np.ndarray,
    *,
    force: bool = False,
    progress: Progress | None = None,
) -> dict[str, Path]:
    """Render ChArUco board views and write ``board.json``, ``calib/<camera>/<view:06d>.png``, ``calib_truth.npz``.

    ``calib_truth.npz`` holds the board poses (V, 4, 4) and the true cameras
    (``cameras.json`` written beside, as the truth to compare a calibration with).
    ``progress`` is told of every view rendered (task ``calibration views``).
    """
    out = Path(out_dir)
    paths = {role: out / name for role, name in CALIBRATION_FILES.items()}
    check_outputs(calibration_files(out, renderer.cameras, len(poses)), force)
    with as_progress(progress).task("calibration views", total=len(poses), unit="view") as task:
        for v, pose in enumerate(poses):
            _write_images(out / "calib", v, renderer.render_board(spec, pose, v), force)
            task.advance()
    save_board(paths["board"], spec, force=force)
    save_cameras(paths["cameras_truth"], renderer.cameras, force=force)
    with atomic_outputs([paths["truth"]], force=force) as (tmp,):
        np.savez(tmp, board_poses=np.asarray(poses, float))
    paths["images"] = out / "calib"
    return paths


def default_session(
    landmarks: dict[str, np.ndarray], scale: float = 1.0, seed: int = 0, **renderer_options
) -> Renderer:
    """The paper's setup: :func:`default_rig` cameras and :func:`default_cubes` around this subject's mouth."""
    return Renderer(default_rig(landmarks, scale), default_cubes(landmarks), seed=seed, **renderer_options)


def board_target(landmarks: dict[str, np.ndarray]) -> np.ndarray:
    """Where calibration boards are held: where the cameras aim, in the cubes' working volume."""
    return rig_target(landmarks)
