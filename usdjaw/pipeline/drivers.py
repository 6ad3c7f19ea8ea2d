"""Driving the rig from what animators have: face-capture takes, motion patterns, control layers of another rig.

What ``usdjaw bake --arkit``, ``usdjaw bake --controls`` and ``usdjaw pattern``
do. Every driver ends in unit-cube sliders, so every baked pose is inside the
rig's envelope. See docs/driving.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from usdjaw.errors import InputError
from usdjaw.io.arkit import ArkitTake, read_arkit_take
from usdjaw.io.atomic import USD_SUFFIXES, check_outputs
from usdjaw.pipeline.pose import CurveEvaluation, evaluate_curves
from usdjaw.solve.arkit_map import MOVEMENTS, ArkitCalibration, calibrate, sliders_from_fractions

__all__ = ["ArkitBakeRun", "PatternRun", "bake_arkit_file", "bake_controls_file", "neutral_sliders", "pattern_file"]


@dataclass
class ArkitBakeRun:
    """What :func:`bake_arkit_file` wrote and found.

    Attributes
    ----------
    path : Path
    take : ArkitTake
        The take (its ``duplicates`` and ``dropped`` frames are the report).
    calibration : ArkitCalibration
    times : ndarray, shape (F,)
    sliders : ndarray, shape (F, 3)
    evaluation : CurveEvaluation
    """

    path: Path
    take: ArkitTake
    calibration: ArkitCalibration
    times: np.ndarray
    sliders: np.ndarray
    evaluation: CurveEvaluation


@dataclass
class PatternRun:
    """What :func:`pattern_file` wrote: the control layer, its keys and the sliders sampled per frame."""

    path: Path
    keys: object
    times: np.ndarray
    sliders: np.ndarray
    notes: list = field(default_factory=list)


def neutral_sliders(rig) -> np.ndarray:
    """Sliders ``(3,)`` of a rig's neutral pose (its reference point, teeth in contact)."""
    return rig.sliders_from_chin(rig.reference_point)[0]


def _segments_from_ranges(ranges: dict[str, tuple[float, float]] | None, take: ArkitTake) -> dict[str, tuple[int, int]]:
    """Frame ranges (time codes counted from the take's first frame) -> row indices of the take."""
    out = {}
    times = take.times()
    for movement, (first, last) in (ranges or {}).items():
        if movement not in MOVEMENTS:
            raise InputError(f"{take.path}: unknown ROM movement {movement!r}; name one of {', '.join(MOVEMENTS)}")
        if not (times[0] <= first < last <= times[-1]):
            raise InputError(f"{take.path}: the '{movement}' range {first:g}-{last:g} is not inside the take's "
                             f"frames {times[0]:g}-{times[-1]:g}")
        out[movement] = (int(np.searchsorted(times, first)), int(np.searchsorted(times, last, side="right") - 1))
    return out


def bake_arkit_file(rig_path: Path, take_path: Path, output: Path, *, calibration_path: Path | None = None,
                    ranges: dict[str, tuple[float, float]] | None = None, fps: float | None = None,
                    prim: str | None = None, force: bool = False) -> ArkitBakeRun:
    """Bake a Live Link Face take onto the rig through a calibrated monotone map.

    Parameters
    ----------
    rig_path : Path
        Character asset with a JawRig.
    take_path : Path
        Live Link Face CSV of the performance.
    output : Path
        Animation layer (.usda); the sliders are kept on it as the rig's control curves.
    calibration_path : Path, optional
        Live Link Face CSV of a range-of-motion take; by default the performance take is its own.
    ranges : dict, optional
        Movement (``open``, ``forward``, ``left``, ``right``) -> (first, last) frame of its sweep in the
        calibration take, counted from its first frame; movements not given are detected.
    fps : float, optional
        Frame rate of the takes; by default inferred from their timecodes.
    prim : str, optional
    force : bool

    Returns
    -------
    ArkitBakeRun
    """
    from usdjaw.author.bake import write_animation
    from usdjaw.author.controls import ControlCurves
    from usdjaw.author.rig_files import open_rig

    check_outputs([output], force, inputs=[rig_path, take_path, calibration_path], suffixes=USD_SUFFIXES)
    take = read_arkit_take(take_path, fps)
    rom = take if calibration_path is None else read_arkit_take(calibration_path, fps or take.fps)
    if rom.fps != take.fps:
        raise InputError(f"{calibration_path}: recorded at {rom.fps:g} fps, the take {take_path} at {take.fps:g}; "
                         "give --fps if one of them was inferred wrongly")
    try:
        calibration = calibrate(rom.jaw(), _segments_from_ranges(ranges, rom))
    except ValueError as exc:
        raise InputError(f"{rom.path}: calibration: {exc}") from None
    _, _, rig = open_rig(rig_path, prim)
    sliders = sliders_from_fractions(calibration.fractions(take.jaw()), neutral_sliders(rig))
    ev = evaluate_curves(rig, "sliders", sliders, fps=take.fps)  # fps: a hysteresis rig's h from the motion
    times = take.times()
    comment = (f"usdjaw bake --arkit: {len(times)} frames of {take_path.name} from {take.start_timecode} at "
               f"{take.fps:g} fps, calibrated on {rom.path.name}")
    write_animation(output, rig_path, times, ev.poses, rig.frame, controls=ControlCurves(times, sliders, "sliders"),
                    force=force, fps=take.fps, comment=comment)
    return ArkitBakeRun(Path(output), take, calibration, times, sliders, ev)


def bake_controls_file(rig_path: Path, controls_path: Path, output: Path, *, prim: str | None = None,
                       force: bool = False):
    """Bake the slider splines of a control layer (written over any rig) onto the rig in ``rig_path``.

    The splines are read from ``controls_path`` alone, not from what it
    sublayers, and evaluated on ``rig_path``'s rig; the output keeps them as
    time samples of the rig's controls.

    Returns
    -------
    usdjaw.pipeline.bake.BakeRun
    """
    from usdjaw.author.bake import write_animation
    from usdjaw.author.controls import read_control_curves
    from usdjaw.author.patterns import copy_control_splines
    from usdjaw.author.rig_files import open_rig
    from usdjaw.pipeline.bake import BakeRun

    check_outputs([output], force, inputs=[rig_path, controls_path], suffixes=USD_SUFFIXES)
    stage, rig_prim, rig = open_rig(rig_path, prim)
    stage.SetEditTarget(stage.GetSessionLayer())
    copy_control_splines(controls_path, rig_prim)
    controls = read_control_curves(stage, rig_prim)
    ev = evaluate_curves(rig, "sliders", controls.values, fps=stage.GetTimeCodesPerSecond())
    write_animation(output, rig_path, controls.times, ev.poses, rig.frame, controls=controls, force=force,
                    comment=f"usdjaw bake --controls {Path(controls_path).name}: {len(controls.times)} frames over "
                    f"{Path(rig_path).name}")
    return BakeRun(Path(output), "sliders", len(controls.times), ev)


def pattern_file(rig_path: Path, output: Path, pattern: str, *, prim: str | None = None, fps: float | None = None,
                 force: bool = False, **options) -> PatternRun:
    """Write a control layer over the rig with a chewing or speech pattern as slider splines.

    Parameters
    ----------
    rig_path : Path
    output : Path
        The control layer (.usda); ``usdjaw bake OUTPUT --from-controls`` bakes it.
    pattern : {"chew", "speech"}
    fps : float, optional
        Frames per second; by default the rig asset's.
    options
        ``chew``: ``side``, ``rate``, ``amplitude``, ``cycles``, ``switch_every``, ``start``;
        ``speech``: ``visemes`` (Path of a ``time,viseme`` CSV), ``strength``.

    Returns
    -------
    PatternRun
    """
    from usdjaw.author.patterns import write_control_layer
    from usdjaw.author.rig_files import open_rig
    from usdjaw.io.visemes import read_visemes
    from usdjaw.solve.patterns import VISEMES, chew_keys, speech_keys, viseme_of

    visemes_path = options.get("visemes")
    check_outputs([output], force, inputs=[rig_path, visemes_path], suffixes=USD_SUFFIXES)
    stage, rig_prim, rig = open_rig(rig_path, prim)
    rate = float(fps or stage.GetTimeCodesPerSecond())
    s0 = neutral_sliders(rig)
    try:
        if pattern == "chew":
            keys = chew_keys(s0, fps=rate, **{k: v for k, v in options.items() if v is not None})
        elif pattern == "speech":
            if visemes_path is None:
                raise InputError("pattern speech needs --visemes VISEMES.csv")
            times_s, names = read_visemes(visemes_path, viseme_of,
                                          f"one of {', '.join(VISEMES)} or an ARPAbet phoneme (AH0, M, ...)")
            keys = speech_keys(s0, times_s, names, fps=rate, strength=options.get("strength") or 1.0)
        else:
            raise InputError(f"unknown pattern {pattern!r}; use chew or speech")
    except ValueError as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"pattern {pattern}: {exc}") from None
    default_prim = stage.GetDefaultPrim().GetName() if stage.GetDefaultPrim() else rig_prim.GetPath().GetPrefixes()[0].name
    comment = f"usdjaw pattern: {keys.description}, over {Path(rig_path).name}"
    path = write_control_layer(output, rig_path, rig_prim.GetPath(), str(default_prim), keys.keys, fps=rate,
                               comment=comment, force=force)
    first, last = keys.span()
    times = np.arange(np.ceil(first), np.floor(last) + 1)
    return PatternRun(path, keys, times, keys.sample(times))
