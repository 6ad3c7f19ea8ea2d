"""The files of a tracked take: the corpus of world jaw and skull poses, and the per-frame quality log.

Written together or not at all (:func:`usdjaw.io.atomic.atomic_outputs`).
Takes the tracker's result by duck type, so this module loads no OpenCV.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Iterable
from typing import TYPE_CHECKING

import numpy as np

from usdjaw.errors import CaptureError
from usdjaw.io.atomic import atomic_outputs, check_outputs

if TYPE_CHECKING:
    from usdjaw.capture.rig_layout import CubeLayout
    from usdjaw.capture.track import TrackResult

__all__ = ["CORPUS_SUFFIXES", "LOG_SUFFIXES", "check_track_outputs", "write_track_outputs"]


#: The file endings of the two outputs.
CORPUS_SUFFIXES, LOG_SUFFIXES = (".npz",), (".csv",)


def check_track_outputs(corpus_path: os.PathLike | str, log_path: os.PathLike | str, force: bool = False,
                        inputs: Iterable[os.PathLike | str | None] = ()) -> None:
    """Refuse, before any work, a corpus not ending in .npz, a log not ending in .csv, an output that is an
    input, a folder or the other output, or (without ``force``) exists (:func:`usdjaw.io.atomic.check_outputs`)."""
    inputs = list(inputs)
    check_outputs([corpus_path, log_path], force, inputs=inputs)
    check_outputs([corpus_path], True, suffixes=CORPUS_SUFFIXES)
    check_outputs([log_path], True, suffixes=LOG_SUFFIXES)


def write_track_outputs(result: TrackResult, layout: CubeLayout, corpus_path: os.PathLike | str,
                        log_path: os.PathLike | str, force: bool = False,
                        inputs: Iterable[os.PathLike | str | None] = ()) -> None:
    """Write the corpus and the quality log CSV of a tracked take.

    The corpus holds the world jaw poses ``poses`` (F, 4, 4), the world
    skull poses ``skull`` (F, 4, 4) and ``times`` (F,) = the frame numbers.
    The log has one row per frame: ``frame, status, reason``, then per cube
    ``<cube>_tags, <cube>_views, <cube>_rms_px, <cube>_photo_rms, <cube>_left_out`` (tag
    sightings whose corners disagreed with the pose), then
    ``problems`` (missing or unreadable images, skipped views).

    Parameters
    ----------
    result : TrackResult
    layout : CubeLayout
        Names the cubes (the log's columns, in layout order).
    corpus_path, log_path : path
        Ending in ``.npz`` and ``.csv``.
    force : bool
        Overwrite existing files.
    inputs : iterable of path, optional
        The take's input files, never overwritten.

    Raises
    ------
    CaptureError
        When no frame could be kept.
    OutputExistsError
        When an output exists and ``force`` is False.
    OutputError
        For a wrong suffix, an output that is an input or a folder, or one path for both.
    """
    if not len(result.frames):
        raise CaptureError(f"no frame has both bones tracked; nothing written to {corpus_path}")
    inputs = list(inputs)
    check_track_outputs(corpus_path, log_path, force, inputs)
    with atomic_outputs([corpus_path, log_path], force=force, inputs=inputs) as (tmp_corpus, tmp_log):
        # Through an open file: np.savez given a name appends ".npz" to one that lacks it (in any case).
        with open(tmp_corpus, "wb") as fh:
            np.savez(fh, poses=result.jaw_world, skull=result.skull, times=result.frames.astype(np.float64))
        with open(tmp_log, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh)
            header = ["frame", "status", "reason"]
            for c in layout.cubes:
                header += [f"{c.name}_tags", f"{c.name}_views", f"{c.name}_rms_px", f"{c.name}_photo_rms",
                           f"{c.name}_left_out"]
            writer.writerow(header + ["problems"])
            for r in result.results:
                status = "left_out" if r.frame in result.left_out else "ok"
                row = [r.frame, status, result.left_out.get(r.frame, "")]
                for c in layout.cubes:
                    o = r.cubes[c.name]
                    row += [o.tags, o.views, f"{o.rms_px:.4f}", f"{o.photo_rms:.3f}", len(getattr(o, "rejected", ()))]
                writer.writerow(row + ["; ".join(r.problems)])
