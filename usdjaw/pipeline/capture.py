"""The demo's capture stage: film, calibrate and track part of the synthetic corpus.

The tracked poses replace the simulated measurements of the same frames in
the corpus every rig is fitted to. OpenCV (``usdjaw.capture``) loads only
when the stage runs. See ``docs/architecture.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from usdjaw.errors import CaptureError
from usdjaw.io.atomic import atomic_outputs
from usdjaw.io.corpus import Corpus, load_corpus, save_corpus
from usdjaw.progress import Progress
from usdjaw.solve.vertex_error import weighted_vertex_error

__all__ = ["FIT_CORPUS", "CaptureOptions", "CaptureStage", "capture_outputs", "capture_stage"]

#: The corpus the rigs are fitted to when the capture stage runs (in ``OUT/capture``).
FIT_CORPUS = "fit_corpus.npz"


@dataclass(frozen=True)
class CaptureOptions:
    """How many corpus frames to film (``frames``), at which image scale, from how many calibration views.

    ``calib_views`` 0 tracks with the renderer's true cameras; ``workers`` are tracking processes.
    """

    frames: int
    scale: float = 0.5
    calib_views: int = 40
    workers: int = 1


@dataclass
class CaptureStage:
    """What the capture stage did.

    Attributes
    ----------
    corpus : Corpus
        The fitted corpus, read back from ``capture/fit_corpus.npz``.
    filmed : ndarray, shape (N,) int
        Corpus frames filmed.
    kept : ndarray, shape (K,) int
        Corpus frames tracked (their poses replaced).
    left_out : dict of int -> str
        Filmed frame index -> why the tracker left it out.
    cameras, width, height : int
    calib_views : int
    rms_max_px : float or None
        Worst calibration RMS; None when tracked with the true cameras.
    tracked_err, simulated_err : ndarray, shape (K,)
        Weighted vertex error (mm) of the tracked poses and of the simulated capture against the truth.
    fit_path : Path
    corpus_frames : int
    """

    corpus: Corpus
    filmed: np.ndarray
    kept: np.ndarray
    left_out: dict
    cameras: int
    width: int
    height: int
    calib_views: int
    rms_max_px: float | None
    tracked_err: np.ndarray
    simulated_err: np.ndarray
    fit_path: Path
    corpus_frames: int = field(default=0)

    def summary(self) -> list[str]:
        """The stage's summary, as lines of text (the first is empty)."""
        filmed, kept = self.filmed, self.kept
        lines = ["", (f"capture ({len(filmed)} corpus frames x {self.cameras} cameras of "
                      f"{self.width}x{self.height}, frame 0 neutral)")]
        if self.rms_max_px is not None:
            lines.append(f"  calibration from {self.calib_views} ChArUco views: RMS max {self.rms_max_px:.4f} px")
        else:
            lines.append("  tracked with the renderer's true cameras (no calibration)")
        lines.append(f"  tracked {len(kept)} of {len(filmed)} frames; left out: "
                     + (", ".join(f"{filmed[f]} ({why})" for f, why in sorted(self.left_out.items())) or "none"))
        lines.append(f"  jaw vs ground truth, weighted vertex error mean / max: tracked {self.tracked_err.mean():.4f} / "
                     f"{self.tracked_err.max():.4f} mm, simulated capture noise {self.simulated_err.mean():.4f} / "
                     f"{self.simulated_err.max():.4f} mm")
        lines.append(f"  the {len(kept)} tracked poses replace their simulated measurements in the "
                     f"{self.corpus_frames}-frame corpus every rig below is fitted to ({self.fit_path}); "
                     f"{len(filmed)} frames alone cannot span the envelope")
        return lines


def capture_outputs(capture_dir: Path, subject: str, corpus_frames: int, options: CaptureOptions) -> list[Path]:
    """The capture stage's outputs (checked before any work), after validating ``options``.

    Raises
    ------
    CaptureError
        Naming the option to change.
    """
    from usdjaw.capture.rig_layout import default_rig
    from usdjaw.capture.session import capture_files
    from usdjaw.capture.synthetic.anatomy import get_anatomy
    from usdjaw.capture.synthetic.tmj import TMJModel

    if not 2 <= options.frames <= corpus_frames:
        raise CaptureError(f"--capture {options.frames}: film between 2 and --frames ({corpus_frames}) corpus frames")
    if options.calib_views < 0 or options.workers < 1 or not 0.1 <= options.scale <= 4:
        raise CaptureError("--capture-views must be >= 0, --workers >= 1 and --capture-scale in [0.1, 4]")
    cameras = default_rig(TMJModel(get_anatomy(subject)).landmarks(), options.scale)
    return capture_files(capture_dir, cameras, options.frames, options.calib_views) + [capture_dir / FIT_CORPUS]


def capture_stage(capture_dir: Path, subject, corpus: Corpus, vertices: np.ndarray, options: CaptureOptions, *,
                  seed: int = 0, force: bool = False, progress: Progress | None = None) -> CaptureStage:
    """Film, calibrate and track ``options.frames`` corpus frames; put the tracked poses into the fitted corpus.

    A few dozen frames cannot span Posselt's envelope on their own, so the
    tracked poses replace the simulated measurements of the same frames in
    the synthetic corpus (frames the tracker left out keep theirs).

    Parameters
    ----------
    capture_dir : Path
    subject : SyntheticSubject
        Its true corpus poses are filmed and measure the tracking.
    corpus : Corpus
        The simulated capture (F frames) the tracked poses go into.
    vertices : ndarray, shape (N, 3)
        Mandible at neutral, for the error metric.
    options : CaptureOptions
    seed, force, progress
        As for ``usdjaw.capture.session.capture_corpus``.

    Returns
    -------
    CaptureStage
    """
    from usdjaw.capture.session import capture_corpus

    lm = subject.landmarks
    frames = np.linspace(0, len(corpus) - 1, options.frames).round().astype(int)  # distinct: capture <= frames
    captured = capture_corpus(capture_dir, lm, subject.corpus.poses[frames], scale=options.scale, seed=seed,
                              calib_views=options.calib_views, workers=options.workers, force=force,
                              progress=progress)
    tracked = captured.tracked
    kept = frames[tracked.frames]
    poses = corpus.poses.copy()
    poses[kept] = tracked.jaw
    fit_path = capture_dir / FIT_CORPUS
    with atomic_outputs([fit_path], force=force) as (tmp,):
        save_corpus(tmp, poses, corpus.times)

    weights = lm.vertex_weights(vertices)
    truth = subject.corpus.poses[kept]
    cam = captured.renderer.cameras[0]
    calibration = captured.calibration
    return CaptureStage(
        corpus=load_corpus(fit_path), filmed=frames, kept=kept, left_out=dict(tracked.left_out),
        cameras=len(captured.renderer.cameras), width=cam.width, height=cam.height, calib_views=options.calib_views,
        rms_max_px=None if calibration is None else max(calibration.rms.values()),
        tracked_err=weighted_vertex_error(tracked.jaw, truth, vertices, weights),
        simulated_err=weighted_vertex_error(subject.corpus_poses[kept], truth, vertices, weights),
        fit_path=fit_path, corpus_frames=len(corpus),
    )
