"""Baking jaw poses into a SkelAnimation layer over the rig asset: what ``usdjaw bake`` does.

The poses come from slider or chin curves (CSV) or from the control curves
authored on the rig. See ``docs/architecture.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from usdjaw.errors import InputError
from usdjaw.io.atomic import USD_SUFFIXES, check_outputs
from usdjaw.io.curves import read_curves
from usdjaw.pipeline.pose import CurveEvaluation, evaluate_curves

__all__ = ["BakeRun", "bake_file"]


@dataclass
class BakeRun:
    """What :func:`bake_file` wrote.

    Attributes
    ----------
    path : Path
        The animation layer.
    kind : str
        "sliders" or "chin".
    frames : int
    evaluation : CurveEvaluation
    """

    path: Path
    kind: str
    frames: int
    evaluation: CurveEvaluation


def bake_file(rig_path: Path, output: Path, *, curves: Path | None = None, kind: str | None = None,
              prim: str | None = None, force: bool = False) -> BakeRun:
    """Bake poses into ``output``, a layer that sublayers ``rig_path`` and only adds opinions.

    Parameters
    ----------
    rig_path : Path
        Character asset, or a curve layer over it, with a JawRig.
    output : Path
    curves : Path, optional
        Curves CSV of ``kind`` ("sliders" or "chin"), every frame given; the
        curves are also authored on the layer. Without it the control curves
        authored on the rig are baked (and stay in the sublayered input).
    prim : str, optional
        JawRig prim path when the file holds several.
    force : bool

    Returns
    -------
    BakeRun
    """
    from usdjaw.author.bake import write_animation
    from usdjaw.author.controls import ControlCurves, animated_controls, authored_hysteresis, read_control_curves
    from usdjaw.author.rig_files import open_rig

    check_outputs([output], force, inputs=[rig_path, curves], suffixes=USD_SUFFIXES)
    stage, rig_prim, rig = open_rig(rig_path, prim)
    if curves is None:
        if not animated_controls(rig_prim):
            raise InputError(
                f"{rig_path}: {rig_prim.GetPath()} has no control curves (no time samples or splines on its "
                "jaw:sx/sy/sz or jaw:chin); author curves in a layer over the rig, or bake --sliders/--chin CSV"
            )
        times, values, kind = read_control_curves(stage, rig_prim)
        controls = None  # the curves stay in the sublayered input, the source of truth
        hysteresis = authored_hysteresis(rig_prim, times)
    else:
        times, values = read_curves(curves, kind, contiguous=True)
        controls = ControlCurves(times, values, kind)
        hysteresis = None
    ev = evaluate_curves(rig, kind, values, fps=stage.GetTimeCodesPerSecond(), hysteresis=hysteresis)
    write_animation(output, rig_path, times, ev.poses, rig.frame, controls=controls, force=force,
                    rig_prim=str(rig_prim.GetPath()))
    return BakeRun(Path(output), kind, len(times), ev)
