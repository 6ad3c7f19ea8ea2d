"""Marker-cube tracking (paper §4.3-4.4): tag corners, multi-view cube poses, photometric refinement, bones.

Per frame and cube, by stage:

1. :mod:`.detect` — ArUco tags in every view, after the first frame only
   in regions around the cubes' previous poses.
2. :mod:`.corner_pose` — a least-squares pose over all of the cube's tag
   corners in all views (Ceres, per-corner Huber loss, analytic Jacobians).
3. :mod:`.photometric` — refinement against the images (Eq. 4), with the
   expected tag colors of :mod:`.blur` and the per-tag model of :mod:`.faces`.

:mod:`.tracker` strings the stages together for one frame; :mod:`.runner`
runs a take in chunks of frames on any ``concurrent.futures.Executor``; the
bone poses come from :func:`usdjaw.solve.bones.assemble_bones`
(:func:`assemble`). The corpus and quality log are written by
:func:`usdjaw.io.tracking_files.write_track_outputs` (re-exported here).
"""

from usdjaw.capture.track.options import TrackOptions
from usdjaw.capture.track.results import CubeObservation, FrameResult, TagSighting, TrackResult, assemble
from usdjaw.capture.track.runner import TrackContext, run_chunk, track
from usdjaw.capture.track.tracker import Tracker
from usdjaw.io.tracking_files import write_track_outputs

__all__ = [
    "TrackOptions",
    "CubeObservation",
    "FrameResult",
    "TagSighting",
    "Tracker",
    "TrackResult",
    "TrackContext",
    "assemble",
    "run_chunk",
    "track",
    "write_track_outputs",
]
