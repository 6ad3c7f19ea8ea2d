"""The hysteresis part of ``usdjaw report --hysteresis``: the plain vs the hysteresis-aware rig on a take.

Writes :data:`HYSTERESIS_FILES` beside the rig comparison: per-frame condyle
and weighted vertex errors of both rigs (the same corpus, the same chin track,
h from the track's own motion) and the plot of the condyle paths opening vs
closing with both rigs' reproductions.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from usdjaw.io.atomic import atomic_outputs
from usdjaw.solve.evaluation import error_stats
from usdjaw.solve.hysteresis_rig import CORPUS_FPS, hysteresis_take_errors
from usdjaw.solve.transforms import transform_points

__all__ = ["HYSTERESIS_FILES", "write_hysteresis_report", "hysteresis_table"]

HYSTERESIS_FILES = ("hysteresis.json", "hysteresis.png")

_SERIES = ("condyle_plain", "condyle_hysteresis", "vertex_plain", "vertex_hysteresis", "h")


def write_hysteresis_report(out: Path, rig, take, landmarks, vertices, force: bool = False,
                            fps: float = CORPUS_FPS) -> dict:
    """Measure both rigs on ``take`` and write :data:`HYSTERESIS_FILES` into ``out``; returns the JSON content.

    Parameters
    ----------
    out : Path
    rig : HysteresisJawRig
        Fitted on the report's corpus (its plain part is the report's empirical rig).
    take : Corpus
        Ground truth (T, 4, 4).
    landmarks : Landmarks
    vertices : ndarray, shape (N, 3)
    force : bool
    fps : float
        The take's frame rate (h is filtered in seconds).
    """
    from usdjaw.plot.hysteresis import plot_hysteresis

    errors = hysteresis_take_errors(rig, take.poses, landmarks, vertices, fps)
    details = {
        **{name: error_stats(errors[name]).to_dict() for name in _SERIES[:4]},
        "condyle_ratio": float(errors["condyle_hysteresis"].mean() / max(errors["condyle_plain"].mean(), 1e-300)),
        "take_frames": len(take.poses),
        "fps": fps,
        "hysteresis_fit": rig.stats.get("hysteresis", {}),
        "per_frame": {name: errors[name].tolist() for name in _SERIES},
        "inputs": {"take": take.source},
    }
    mid = 0.5 * (landmarks.condyle_left + landmarks.condyle_right)
    heights = {name: transform_points(poses, mid)[:, 1] for name, poses in
               (("truth", take.poses), ("plain", errors["poses_plain"]), ("hysteresis", errors["poses_hysteresis"]))}
    chin = transform_points(take.poses, landmarks.chin)
    opening = np.degrees(rig.opening(rig.envelope.project(chin)[0]))
    # The branch drawn is the take's own direction (the truth's opening velocity), not the rig's h.
    closing = np.gradient(opening) < 0
    with atomic_outputs([out / name for name in HYSTERESIS_FILES], force=force) as (tj, tp):
        tj.write_text(json.dumps(details, indent=2) + "\n", encoding="utf-8")
        plot_hysteresis(errors, opening, heights, closing, tp,
                        f"hysteresis-aware rig on the held-out take ({len(take.poses)} frames)")
    return details


def hysteresis_table(details: dict) -> list[str]:
    """The table ``usdjaw report --hysteresis`` prints (lines of text)."""
    lines = [f"plain vs hysteresis-aware rig on the held-out take ({details['take_frames']} frames, mm)",
             f"  {'error':<22} {'plain':>9} {'hysteresis':>11}"]
    for what in ("condyle", "vertex"):
        label = "condyle point" if what == "condyle" else "weighted vertex"
        lines.append(f"  {label + ' mean':<22} {details[what + '_plain']['mean_mm']:9.4f} "
                     f"{details[what + '_hysteresis']['mean_mm']:11.4f}")
    lines.append(f"  condyle error ratio    {details['condyle_ratio']:.2f}x")
    return lines
