"""A synthetic capture session end to end: film jaw poses, calibrate the rig, track the cubes (docs/design-notes.md#capture).

The pieces are :mod:`usdjaw.capture.render`, :mod:`usdjaw.capture.calibrate`
and :mod:`usdjaw.capture.track`; this module strings them together the way
``usdjaw capture render``, ``usdjaw demo --capture`` and the capture
benchmarks use them, so they all film the same head sway and board views for
the same seed.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from usdjaw.capture.calibrate import Calibration, calibrate
from usdjaw.capture.markers import BoardSpec, load_board
from usdjaw.capture.render import (
    Renderer,
    board_target,
    calibration_board_poses,
    calibration_files,
    default_session,
    head_motion,
    render_calibration,
    render_sequence,
    sequence_files,
)
from usdjaw.capture.rig_layout import Camera, default_rig, save_cameras
from usdjaw.capture.track import TrackResult, track, write_track_outputs
from usdjaw.errors import CaptureError
from usdjaw.io.atomic import check_outputs
from usdjaw.progress import Progress
from usdjaw.solve.empirical import EmpiricalJawRig
from usdjaw.solve.empirical_fit import fit_empirical_rig
from usdjaw.solve.evaluation import held_out_errors
from usdjaw.solve.landmarks import Landmarks, check_landmarks
from usdjaw.solve.transforms import transform_points
from usdjaw.solve.vertex_error import weighted_vertex_error

__all__ = [
    "CAPTURE_FILES",
    "CapturedCorpus",
    "RigComparison",
    "capture_corpus",
    "capture_files",
    "compare_fitted_rigs",
    "render_session",
]

#: What :func:`capture_corpus` writes besides the rendered session, by role.
CAPTURE_FILES = {
    "cameras_calibrated": "cameras_calibrated.json",
    "corpus": "corpus_tracked.npz",
    "log": "corpus_tracked_quality.csv",
}


def render_session(
    out_dir: os.PathLike | str,
    landmarks: dict[str, np.ndarray],
    jaw: np.ndarray,
    *,
    scale: float = 1.0,
    seed: int = 0,
    calib_views: int = 0,
    static: bool = False,
    force: bool = False,
    progress: Progress | bool | None = None,
) -> tuple[Renderer, dict[str, Path]]:
    """Film jaw poses through the paper's 8-camera rig under a slow head sway, and ChArUco board views.

    Parameters
    ----------
    out_dir : path
        Receives what :func:`~usdjaw.capture.render.render_sequence` and, with
        ``calib_views``, :func:`~usdjaw.capture.render.render_calibration` write.
    landmarks : dict
        The subject's landmarks (place the cameras and cubes).
    jaw : ndarray, shape (F, 4, 4)
        Jaw poses relative to the skull; frame 0 must be the neutral pose (the
        tracker measures the cube offsets there).
    scale : float
        Image scale; 1 gives 1920x1200.
    seed : int
        Seeds the head sway, the board poses and the sensor noise.
    calib_views : int
        ChArUco board views to render; 0 for none.
    static : bool
        Hold the head still (jitter studies).
    force : bool
        Overwrite existing outputs.
    progress : Progress, optional
        Told of the frames and board views rendered. A bool (the former
        "draw bars" switch) means no listener: the library draws no bars,
        the caller passes one (e.g. ``usdjaw.cli.terminal.TerminalProgress``).

    Returns
    -------
    renderer : Renderer
        With the true cameras and the cube layout.
    paths : dict of role -> Path
        ``cameras``, ``cubes``, ``images``, ``truth``; with board views also
        ``board``, ``calib_images``, ``calib_truth``, ``cameras_truth``.
    """
    progress = _listener(progress)
    renderer = default_session(landmarks, scale=scale, seed=seed)
    rng = np.random.default_rng([seed, 7])
    skull = head_motion(len(jaw), rng, static=static)
    paths = render_sequence(out_dir, renderer, skull, jaw, force=force, progress=progress)
    if calib_views:
        spec = BoardSpec()
        poses = calibration_board_poses(renderer.cameras, board_target(landmarks), spec, calib_views, rng)
        views = render_calibration(out_dir, renderer, spec, poses, force=force, progress=progress)
        paths.update(board=views["board"], calib_images=views["images"], calib_truth=views["truth"],
                     cameras_truth=views["cameras_truth"])
    return renderer, paths


def _listener(progress: Progress | bool | None) -> Progress | None:
    """``progress``, or None for a bool: ``progress=True`` asked for bars the library no longer draws."""
    return None if isinstance(progress, bool) else progress


@dataclass
class CapturedCorpus:
    """A rendered, calibrated and tracked session.

    Attributes
    ----------
    renderer : Renderer
        The true cameras and cube layout (the ground truth of the session).
    paths : dict of role -> Path
        The rendered files (see :func:`render_session`) plus ``corpus`` and
        ``log`` (the tracked corpus and its quality CSV) and, when calibrated,
        ``cameras_calibrated``.
    calibration : Calibration or None
        None when the session was tracked with the true cameras.
    tracked : TrackResult
    seconds : dict of str -> float
        Wall clock of ``render``, ``calibrate`` and ``track``.
    """

    renderer: Renderer
    paths: dict[str, Path]
    calibration: Calibration | None
    tracked: TrackResult
    seconds: dict[str, float]


def capture_files(out_dir: os.PathLike | str, cameras: list[Camera], frames: int, calib_views: int) -> list[Path]:
    """Every file :func:`capture_corpus` writes, so a caller can refuse existing outputs before any work."""
    out = Path(out_dir)
    files = sequence_files(out, cameras, frames) + [out / CAPTURE_FILES[r] for r in ("corpus", "log")]
    if calib_views:
        files += calibration_files(out, cameras, calib_views) + [out / CAPTURE_FILES["cameras_calibrated"]]
    return files


def capture_corpus(
    out_dir: os.PathLike | str,
    landmarks: dict[str, np.ndarray],
    jaw: np.ndarray,
    *,
    scale: float = 1.0,
    seed: int = 0,
    calib_views: int = 0,
    workers: int = 1,
    force: bool = False,
    progress: Progress | bool | None = None,
) -> CapturedCorpus:
    """Render a session, calibrate the cameras from its board views, and track it into a corpus.

    Parameters
    ----------
    out_dir : path
        Receives the rendered session (:func:`render_session`) and
        :data:`CAPTURE_FILES`.
    landmarks, jaw, scale, seed
        As in :func:`render_session`.
    calib_views : int
        ChArUco views to render and calibrate from; 0 tracks with the
        renderer's true cameras (no calibration error in the corpus).
    workers : int
        Tracking processes.
    force : bool
        Overwrite existing outputs; without it every output is checked
        before anything is rendered.
    progress : Progress, optional
        Told of rendering, calibration and tracking; a bool means no
        listener, as in :func:`render_session`.

    Returns
    -------
    CapturedCorpus

    Raises
    ------
    CaptureError
        No frame with both bones tracked, a calibration that does not
        connect all cameras, or a cube unseen at the neutral frame 0.
    """
    progress = _listener(progress)
    out = Path(out_dir)
    if len(jaw) < 1 or workers < 1 or calib_views < 0:
        raise CaptureError(f"{out}: need at least one frame, workers >= 1 and calib_views >= 0 "
                           f"(got {len(jaw)}, {workers}, {calib_views})")
    check_outputs(capture_files(out, default_rig(landmarks, scale), len(jaw), calib_views), force)
    seconds = {}
    t = time.perf_counter()
    renderer, paths = render_session(out, landmarks, jaw, scale=scale, seed=seed, calib_views=calib_views,
                                     force=force, progress=progress)
    seconds["render"] = time.perf_counter() - t
    cameras, calibration = renderer.cameras, None
    if calib_views:
        t = time.perf_counter()
        calibration = calibrate(paths["calib_images"], load_board(paths["board"]), progress=progress)
        seconds["calibrate"] = time.perf_counter() - t
        cameras = calibration.cameras
        paths["cameras_calibrated"] = save_cameras(out / CAPTURE_FILES["cameras_calibrated"], cameras, force=force)
    t = time.perf_counter()
    tracked = track(paths["images"], cameras, renderer.layout, 0, workers=workers, progress=progress)
    paths["corpus"], paths["log"] = out / CAPTURE_FILES["corpus"], out / CAPTURE_FILES["log"]
    write_track_outputs(tracked, renderer.layout, paths["corpus"], paths["log"], force=force)
    seconds["track"] = time.perf_counter() - t
    return CapturedCorpus(renderer, paths, calibration, tracked, seconds)


@dataclass
class RigComparison:
    """Empirical rigs fitted on a tracked corpus and on the true poses of the same frames, on a held-out take.

    Attributes
    ----------
    tracked_rig, true_rig : EmpiricalJawRig
    tracked_errors, true_errors : ndarray, shape (T,)
        Per-frame weighted vertex error of each rig's poses against the
        take's ground truth, both rigs driven by the take's chin points.
    between : ndarray, shape (T,)
        Per-frame weighted vertex distance between the two rigs' poses.
    """

    tracked_rig: EmpiricalJawRig
    true_rig: EmpiricalJawRig
    tracked_errors: np.ndarray
    true_errors: np.ndarray
    between: np.ndarray

    @property
    def difference_mm(self) -> float:
        """Mean take error of the tracked rig minus that of the true rig, mm."""
        return float(self.tracked_errors.mean() - self.true_errors.mean())


def compare_fitted_rigs(
    tracked_poses: np.ndarray,
    true_poses: np.ndarray,
    take_poses: np.ndarray,
    landmarks: Landmarks | dict[str, np.ndarray],
    vertices: np.ndarray,
    **fit_options,
) -> RigComparison:
    """Fit :func:`~usdjaw.solve.empirical_fit.fit_empirical_rig` on both corpora and evaluate them on a take.

    Parameters
    ----------
    tracked_poses, true_poses : ndarray, shape (F, 4, 4)
        Jaw poses relative to the skull: as tracked, and the truth of the same frames.
    take_poses : ndarray, shape (T, 4, 4)
        The subject's held-out take (ground truth).
    landmarks : Landmarks or mapping
    vertices : ndarray, shape (N, 3)
        Mandible at neutral, for the weighted vertex error (paper §6.1).
    **fit_options
        Passed to ``fit_empirical_rig`` for both fits alike.

    Returns
    -------
    RigComparison
    """
    take = np.asarray(take_poses, dtype=np.float64)
    landmarks = check_landmarks(landmarks)
    weights = landmarks.vertex_weights(vertices)
    chin = transform_points(take, landmarks.chin)
    rigs, errors, predicted = [], [], []
    for poses in (tracked_poses, true_poses):
        rig = fit_empirical_rig(poses, landmarks, **fit_options)
        rigs.append(rig)
        errors.append(held_out_errors(poses, take, landmarks, vertices, rigs=(), empirical=rig)["empirical"])
        predicted.append(rig.pose_from_chin(chin)[0])
    between = weighted_vertex_error(predicted[0], predicted[1], vertices, weights)
    return RigComparison(rigs[0], rigs[1], errors[0], errors[1], between)
