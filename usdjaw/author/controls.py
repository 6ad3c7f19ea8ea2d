"""The rig's animatable controls: slider (``jaw:sx/sy/sz``) or chin (``jaw:chin``) curves.

The controls are the animator's source of truth: a bake keeps them, as time
samples on the JawRig prim, beside the SkelAnimation computed from them.
Animators may instead author Ts splines on the sliders (USD splines hold
scalars, so ``jaw:chin`` is time samples only); :func:`read_control_curves`
evaluates both the same way, through ``UsdAttribute.Get(time)``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike
from pxr import Gf, Sdf, Usd

from usdjaw.author.rig_prim import REFERENCE_POINT, is_jaw_rig
from usdjaw.author.stage import millimetres_per_unit
from usdjaw.errors import InputError

__all__ = [
    "animated_controls",
    "CONTROL_MODES",
    "SLIDER_ATTRIBUTES",
    "CHIN_ATTRIBUTE",
    "MODE_ATTRIBUTE",
    "ControlCurves",
    "check_control_curves",
    "write_control_curves",
    "read_control_curves",
    "authored_hysteresis",
    "HYSTERESIS_ATTRIBUTE",
]

#: Allowed values of ``jaw:controlMode``.
CONTROL_MODES = ("sliders", "chin")

SLIDER_ATTRIBUTES = ("jaw:sx", "jaw:sy", "jaw:sz")
CHIN_ATTRIBUTE = "jaw:chin"
MODE_ATTRIBUTE = "jaw:controlMode"
#: The hysteresis state control of a schema version 2 rig (``usdjaw.solve.hysteresis_rig``).
HYSTERESIS_ATTRIBUTE = "jaw:hysteresis"


class ControlCurves(NamedTuple):
    """Control values over time; unpacks as ``times, values, mode``.

    Attributes
    ----------
    times : ndarray, shape (T,)
        Time codes (frames), strictly increasing.
    values : ndarray, shape (T, 3)
        ``[sx, sy, sz]`` per time (mode ``sliders``) or the chin point in
        skull space, mm (mode ``chin``).
    mode : str
        ``"sliders"`` or ``"chin"``.
    """

    times: np.ndarray
    values: np.ndarray
    mode: str


def check_control_curves(times: ArrayLike, values: ArrayLike, mode: str) -> ControlCurves:
    """Coerce and check control curves.

    Raises
    ------
    InputError
        On a wrong shape, non-finite values, times not strictly increasing or an unknown mode.
    """
    if mode not in CONTROL_MODES:
        raise InputError(f"control mode must be one of {', '.join(CONTROL_MODES)}, got {mode!r}")
    t = np.asarray(times, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    if t.ndim != 1 or len(t) == 0 or v.shape != (len(t), 3):
        raise InputError(f"control curves need times (T,) and values (T, 3) with T >= 1; got {t.shape} and {v.shape}")
    if not (np.isfinite(t).all() and np.isfinite(v).all()):
        raise InputError("control curves contain NaN or infinite times or values")
    if np.any(np.diff(t) <= 0):
        bad = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise InputError(f"control times must be strictly increasing; time {t[bad + 1]:g} follows {t[bad]:g}")
    return ControlCurves(t, v, mode)


def write_control_curves(layer: Sdf.Layer, rig_path: Sdf.Path | str, controls: ControlCurves) -> None:
    """Author ``controls`` as time samples on the JawRig at ``rig_path`` in ``layer`` (mm layer).

    Only opinions are added (an ``over`` unless the prim is defined in
    ``layer``): ``jaw:controlMode`` and either the three sliders or
    ``jaw:chin``. Uses the Sdf API; call it inside an ``Sdf.ChangeBlock``
    when authoring more.
    """
    controls = check_control_curves(*controls)
    prim_spec = Sdf.CreatePrimInLayer(layer, Sdf.Path(str(rig_path)))
    mode_spec = Sdf.AttributeSpec(prim_spec, MODE_ATTRIBUTE, Sdf.ValueTypeNames.Token, Sdf.VariabilityUniform)
    mode_spec.default = controls.mode
    times = controls.times.tolist()
    if controls.mode == "sliders":
        for column, name in enumerate(SLIDER_ATTRIBUTES):
            spec = Sdf.AttributeSpec(prim_spec, name, Sdf.ValueTypeNames.Double)
            for time, value in zip(times, controls.values[:, column].tolist()):
                layer.SetTimeSample(spec.path, time, value)
    else:
        spec = Sdf.AttributeSpec(prim_spec, CHIN_ATTRIBUTE, Sdf.ValueTypeNames.Point3d)
        for time, value in zip(times, controls.values.tolist()):
            layer.SetTimeSample(spec.path, time, Gf.Vec3d(*value))


def _animated_times(attribute: Usd.Attribute) -> np.ndarray:
    """Times at which ``attribute`` is authored: its time samples, or for a spline
    its knots and every whole frame between the first and the last."""
    if attribute.HasSpline():
        knots = np.array(sorted(attribute.GetSpline().GetKnots().keys()), dtype=np.float64)
        if len(knots) == 0:
            return knots
        frames = np.arange(math.floor(knots[0]), math.ceil(knots[-1]) + 1, dtype=np.float64)
        return np.union1d(knots, frames)
    return np.array(attribute.GetTimeSamples(), dtype=np.float64)


def animated_controls(rig_prim: Usd.Prim) -> list[str]:
    """The names of the rig's controls (for its ``jaw:controlMode``) that carry time samples or a spline."""
    mode = rig_prim.GetAttribute(MODE_ATTRIBUTE).Get()
    names = SLIDER_ATTRIBUTES if mode == "sliders" else (CHIN_ATTRIBUTE,)
    return [n for n in names if len(_animated_times(rig_prim.GetAttribute(n)))]


def read_control_curves(stage: Usd.Stage, rig_prim: Usd.Prim, times: ArrayLike | None = None) -> ControlCurves:
    """Read the controls of a JawRig as authored: time samples or Ts splines.

    Parameters
    ----------
    stage : Usd.Stage
        The stage the rig is on (its ``metersPerUnit`` converts the chin to mm).
    rig_prim : Usd.Prim
        A JawRig prim.
    times : array-like, shape (T,), optional
        Times to evaluate at. None: the union of the driving attributes'
        time samples, knots and the whole frames a spline spans; when no
        control is animated, the stage's start time code alone.

    Returns
    -------
    ControlCurves
        Sliders as authored (unauthored ones at their fallback); a chin that
        is not authored is ``jaw:referencePoint``, the neutral pose.

    Raises
    ------
    InputError
        When ``rig_prim`` is not a JawRig or ``jaw:controlMode`` is not a known mode.
    """
    if not is_jaw_rig(rig_prim):
        raise InputError(f"{rig_prim.GetPath() if rig_prim else 'an invalid prim'} is not a JawRig prim")
    mode = rig_prim.GetAttribute(MODE_ATTRIBUTE).Get()
    if mode not in CONTROL_MODES:
        raise InputError(f"{rig_prim.GetPath()}: {MODE_ATTRIBUTE} is {mode!r}; it must be one of {', '.join(CONTROL_MODES)}")
    names = SLIDER_ATTRIBUTES if mode == "sliders" else (CHIN_ATTRIBUTE,)
    attributes = [rig_prim.GetAttribute(name) for name in names]
    if times is None:
        t = np.unique(np.concatenate([_animated_times(a) for a in attributes]))
        if len(t) == 0:
            t = np.array([stage.GetStartTimeCode()], dtype=np.float64)
    else:
        t = np.asarray(times, dtype=np.float64).reshape(-1)
    codes = [Usd.TimeCode(time) for time in t.tolist()]
    if mode == "sliders":
        values = np.array([[a.Get(code) for a in attributes] for code in codes], dtype=np.float64)
    else:
        scale = millimetres_per_unit(stage)
        chin = attributes[0]
        if chin.HasAuthoredValue():
            values = np.array([chin.Get(code) for code in codes], dtype=np.float64) * scale
        else:
            neutral = np.array(rig_prim.GetAttribute(REFERENCE_POINT).Get(), dtype=np.float64) * scale
            values = np.tile(neutral, (len(t), 1))
    return check_control_curves(t, values.reshape(len(t), 3), mode)


def authored_hysteresis(rig_prim: Usd.Prim, times: ArrayLike) -> np.ndarray | None:
    """``jaw:hysteresis`` at ``times`` (T,) when authored (a value, time samples or a spline), clamped to [0, 1].

    None when it is not authored: the rig then derives h from the motion of its controls.

    Raises
    ------
    InputError
        When an authored value is not a finite number.
    """
    attribute = rig_prim.GetAttribute(HYSTERESIS_ATTRIBUTE)
    if not attribute or not (attribute.HasAuthoredValue() or attribute.HasSpline()):
        return None
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    values = [attribute.Get(Usd.TimeCode(time)) for time in t.tolist()]
    if any(v is None for v in values) or not np.isfinite(np.array(values, dtype=np.float64)).all():
        raise InputError(f"{rig_prim.GetPath()}: {HYSTERESIS_ATTRIBUTE} is authored but not a finite number at "
                         "every time; author numbers in [0, 1] or remove it")
    return np.clip(np.array(values, dtype=np.float64), 0.0, 1.0)
