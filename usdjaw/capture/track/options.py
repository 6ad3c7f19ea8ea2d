"""The tracker's settings, :class:`TrackOptions`, shared by every stage and sent with every chunk of frames."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["TrackOptions"]


@dataclass
class TrackOptions:
    """Tracking settings.

    Attributes
    ----------
    huber_px : float
        Per-corner Huber threshold, pixels.
    reject_px : float
        A tag whose worst corner is farther than this after the first solve is dropped.
    photometric : bool
        Run the photometric refinement.
    sample_mm : float
        Spacing of the photometric sample grid on a face, mm.
    huber_grey : float
        Per-sample Huber threshold of the photometric residual, grey levels.
    min_cos : float
        A face is used photometrically in a view only when it faces the camera
        at least this much (cosine of the viewing angle).
    psf_px : float
        Standard deviation of the optics' point spread (defocus, pixel area),
        output pixels; the expected tag colors are blurred by it.
    max_rms_px : float
        A corner pose whose reprojection RMS exceeds this is not trusted: the
        cube counts as unseen in that frame.
    min_views : int
        A cube seen in fewer cameras than this is not trusted either.
    max_refine_mm, max_refine_deg : float
        A photometric result farther than this from the corner pose is
        rejected (the corner pose is kept and the frame's log says so).
    roi : bool
        Detect tags only in regions of interest predicted from the previous
        frame's cube poses (see ``Tracker.detect``). The corners of a tag
        found are full-image detection's, bit for bit; a view falls back to
        full-image detection whenever the regions may have missed a tag. (A
        tag seen at a very grazing angle, a sliver a few pixels wide, can
        still be decoded in one and not the other: the detector's bit
        sampling depends on absolute pixel coordinates.)
    roi_pad : float
        Padding of a cube's predicted image box on every side, in units of
        the box's larger side: room for motion between frames before a view
        falls back to full-image detection.
    chunk_frames : int
        ``track`` runs the frames in chunks of this many, each from a fresh
        start and in any worker: long enough that the first frame's
        whole-image detection is rare, short enough to share a take among a
        few workers.
    """

    huber_px: float = 1.0
    reject_px: float = 1.5
    photometric: bool = True
    sample_mm: float = 0.25
    huber_grey: float = 12.0
    min_cos: float = 0.35
    psf_px: float = 0.8
    max_rms_px: float = 2.0
    min_views: int = 2
    max_refine_mm: float = 0.5
    max_refine_deg: float = 1.0
    roi: bool = True
    roi_pad: float = 1.0
    chunk_frames: int = 12
