"""Legacy hinge-plus-slide jaw animation -> the empirical rig: what ``usdjaw convert`` does.

Each frame's chin point (the old pose applied to the rig's reference point)
is projected onto the rig's envelope where the old animation left it, and
re-expressed by the rig (sliders -> Phi -> pose). The result is a bake over
the rig with the sliders as its control curves, and a report of how far each
frame moved and which frames were impossible. See docs/driving.md.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from usdjaw.io.atomic import USD_SUFFIXES, atomic_outputs, check_outputs, one_unit
from usdjaw.pipeline.pose import CurveEvaluation, evaluate_curves
from usdjaw.solve.transforms import transform_points
from usdjaw.solve.vertex_error import vertex_weights, weighted_vertex_error

__all__ = ["ConvertRun", "convert_file", "proxy_points"]


@dataclass
class ConvertRun:
    """What :func:`convert_file` wrote and measured.

    Attributes
    ----------
    path : Path
        The animation layer over the rig.
    times : ndarray, shape (F,)
    legacy_poses, poses : ndarray, shape (F, 4, 4)
        The old animation's jaw poses and the converted ones.
    chin_moved_mm : ndarray, shape (F,)
        How far each frame's chin point moved (0 where it was inside the envelope).
    moved_mm : ndarray, shape (F,)
        Weighted vertex distance between the old and the new pose on :func:`proxy_points` (mm).
    outside : ndarray, shape (F,) bool
        Frames whose chin point was outside the envelope: impossible for the subject.
    evaluation : CurveEvaluation
    report : Path or None
    """

    path: Path
    times: np.ndarray
    legacy_poses: np.ndarray
    poses: np.ndarray
    chin_moved_mm: np.ndarray
    moved_mm: np.ndarray
    outside: np.ndarray
    evaluation: CurveEvaluation
    report: Path | None = None

    def summary(self) -> dict:
        outside = np.flatnonzero(self.outside)
        return {
            "frames": int(len(self.times)),
            "moved_mm": {"mean": float(self.moved_mm.mean()), "p95": float(np.percentile(self.moved_mm, 95)),
                         "max": float(self.moved_mm.max())},
            "outside_envelope": {"count": int(len(outside)), "times": self.times[outside].tolist(),
                                 "chin_moved_mm_max": float(self.chin_moved_mm.max())},
        }


def proxy_points(rig) -> np.ndarray:
    """Points that stand in for the mandible of a rig without its mesh: the landmark triangle, 48 points.

    The condyles are placed on the jaw frame's x axis at +-0.45 of the reach
    (a human's condyle width is about 0.9 of its condyle-to-chin distance).
    """
    origin, x = rig.frame[:3, 3], rig.frame[:3, 0]
    reach = float(np.linalg.norm(rig.reference_point - origin))
    left, right, chin = origin + 0.45 * reach * x, origin - 0.45 * reach * x, rig.reference_point
    u = np.linspace(0.0, 1.0, 16, endpoint=False)[:, None]
    return np.concatenate([left + u * (right - left), right + u * (chin - right), chin + u * (left - chin)])


def convert_file(anim_path: Path, joint: str, rig_path: Path, output: Path, *, report: Path | None = None,
                 prim: str | None = None, force: bool = False) -> ConvertRun:
    """Convert a legacy jaw animation to the empirical rig.

    Parameters
    ----------
    anim_path : Path
        The shot's layer holding the old animation.
    joint : str
        Joint of its SkelAnimation (``skull/jaw``) or an Xform prim path (``/Shot/Jaw``).
    rig_path : Path
        Character asset with the JawRig.
    output : Path
        Animation layer over the rig (.usda).
    report : Path, optional
        JSON report: per frame how far it moved, and the frames outside the envelope.
    prim : str, optional
    force : bool

    Returns
    -------
    ConvertRun
    """
    from usdjaw.author.bake import write_animation
    from usdjaw.author.controls import ControlCurves
    from usdjaw.author.legacy import read_joint_motion
    from usdjaw.author.rig_files import open_rig

    outputs = [output] + ([report] if report is not None else [])
    check_outputs(outputs, force, inputs=[anim_path, rig_path])
    check_outputs([output], force, inputs=[anim_path, rig_path], suffixes=USD_SUFFIXES)
    times, legacy = read_joint_motion(anim_path, joint)
    _, _, rig = open_rig(rig_path, prim)
    chin = transform_points(legacy, rig.reference_point)
    ev = evaluate_curves(rig, "chin", chin)
    points = proxy_points(rig)
    moved = weighted_vertex_error(legacy, ev.poses, points, vertex_weights(points, rig.frame, rig.reference_point))
    run = ConvertRun(Path(output), times, legacy, ev.poses, np.linalg.norm(ev.chin - chin, axis=1), moved,
                     ~ev.inside, ev, Path(report) if report is not None else None)
    comment = (f"usdjaw convert: {len(times)} frames of {joint} in {Path(anim_path).name} re-expressed with the "
               f"rig ({int(run.outside.sum())} frame(s) outside its envelope projected onto it)")
    with one_unit():
        write_animation(output, rig_path, times, ev.poses, rig.frame,
                        controls=ControlCurves(times, ev.sliders, "sliders"), force=force, comment=comment)
        if report is not None:
            document = {**run.summary(), "input": {"animation": str(anim_path), "joint": joint, "rig": str(rig_path)},
                        "per_frame": [{"time": float(t), "moved_mm": float(m), "chin_moved_mm": float(c),
                                       "outside": bool(o)} for t, m, c, o in
                                      zip(times, moved, run.chin_moved_mm, run.outside)]}
            with atomic_outputs([report], force=force) as (tmp,):
                tmp.write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
    return run
