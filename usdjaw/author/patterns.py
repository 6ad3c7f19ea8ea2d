"""Control layers: editable Ts splines on ``jaw:sx/sy/sz`` in a layer over a rig.

usd-core 26.11 authors splines on scalar attributes (``Sdf.AttributeSpec.SetSpline``,
``Usd.Attribute.SetSpline``), and ``UsdAttribute.Get(time)`` evaluates them, so a
pattern (``usdjaw.solve.patterns``) is written as splines, one knot per key:
Hermite curves with flat tangents, the curve :func:`usdjaw.solve.patterns.evaluate_keys`
evaluates. An animator edits knots in a DCC; ``usdjaw bake LAYER --from-controls``
bakes them. A layer holds only ``over`` opinions on the rig prim and sublayers the
rig asset by a path relative to itself.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from pxr import Sdf, Ts, Usd

from usdjaw.author.bake import asset_reference
from usdjaw.author.controls import MODE_ATTRIBUTE, SLIDER_ATTRIBUTES
from usdjaw.author.stage import create_layer, write_layer
from usdjaw.errors import InputError

__all__ = ["slider_spline", "spline_keys", "write_control_layer", "copy_control_splines"]


def slider_spline(times: np.ndarray, values: np.ndarray) -> Ts.Spline:
    """A Hermite ``Ts.Spline`` with flat tangents through ``(times, values)`` (K,), held outside the keys."""
    spline = Ts.Spline("double")
    spline.SetCurveType(Ts.CurveTypeHermite)
    for time, value in zip(np.asarray(times, dtype=np.float64).tolist(), np.asarray(values, dtype=np.float64).tolist()):
        knot = Ts.Knot("double")
        knot.SetTime(time)
        knot.SetValue(value)
        knot.SetNextInterpolation(Ts.InterpCurve)
        knot.SetPreTanSlope(0.0)
        knot.SetPostTanSlope(0.0)
        spline.SetKnot(knot)
    return spline


def spline_keys(spline: Ts.Spline) -> tuple[np.ndarray, np.ndarray]:
    """Knot times and values of a spline, ``(K,)`` each."""
    knots = spline.GetKnots()
    times = sorted(knots.keys())
    return np.array(times, dtype=np.float64), np.array([knots[t].GetValue() for t in times], dtype=np.float64)


def write_control_layer(path: os.PathLike | str, rig_asset: os.PathLike | str, rig_prim: Sdf.Path | str,
                        default_prim: str, keys: dict, *, fps: float, comment: str, force: bool = False) -> Path:
    """Write a layer over ``rig_asset`` with slider splines on the JawRig at ``rig_prim``.

    Parameters
    ----------
    path : path-like
        The control layer (``.usda``).
    rig_asset : path-like
        The rig layer it sublayers (relative path from ``path``'s folder).
    rig_prim : Sdf.Path or str
    default_prim : str
        The rig asset's default prim.
    keys : dict
        ``"jaw:sx"``... -> (times (K,), values (K,)), as :class:`usdjaw.solve.patterns.PatternKeys` holds.
    fps : float
        ``timeCodesPerSecond`` of the layer.
    comment : str
    force : bool

    Returns
    -------
    Path
    """
    out = Path(path)
    layer = create_layer(default_prim, comment, fps)
    layer.subLayerPaths.append(asset_reference(Path(rig_asset), out))
    first = min(float(t[0]) for t, _ in keys.values())
    last = max(float(t[-1]) for t, _ in keys.values())
    layer.startTimeCode, layer.endTimeCode = first, last
    with Sdf.ChangeBlock():
        prim_spec = Sdf.CreatePrimInLayer(layer, Sdf.Path(str(rig_prim)))
        mode = Sdf.AttributeSpec(prim_spec, MODE_ATTRIBUTE, Sdf.ValueTypeNames.Token, Sdf.VariabilityUniform)
        mode.default = "sliders"
        for name in SLIDER_ATTRIBUTES:
            times, values = keys[name]
            spec = Sdf.AttributeSpec(prim_spec, name, Sdf.ValueTypeNames.Double)
            spec.SetSpline(slider_spline(times, values))
    return write_layer(layer, out, force=force)


def copy_control_splines(source: os.PathLike | str, rig_prim: Usd.Prim) -> list[str]:
    """Author, on ``rig_prim``'s stage (its edit target), the slider splines of the first JawRig opinion in
    the layer ``source`` alone (not its sublayers): a control layer made over one rig, played on another.

    Returns
    -------
    list of str
        The slider attributes copied.

    Raises
    ------
    InputError
        When ``source`` cannot be read or holds no slider splines.
    """
    source = Path(source)
    layer = Sdf.Layer.FindOrOpen(str(source)) if source.is_file() else None
    if layer is None:
        raise InputError(f"{source}: control layer not found or not a USD layer")
    found: list[Sdf.PrimSpec] = []

    def visit(path: Sdf.Path) -> None:
        if path.IsPrimPath():
            spec = layer.GetPrimAtPath(path)
            if any(spec.attributes.get(n) is not None and spec.attributes[n].HasSpline() for n in SLIDER_ATTRIBUTES):
                found.append(spec)

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    if not found:
        raise InputError(f"{source}: no splines on jaw:sx/sy/sz in this layer; write one with 'usdjaw pattern'")
    spec = found[0]
    copied = []
    for name in SLIDER_ATTRIBUTES:
        attr = spec.attributes.get(name)
        if attr is not None and attr.HasSpline():
            rig_prim.GetAttribute(name).SetSpline(attr.GetSpline())
            copied.append(name)
    rig_prim.GetAttribute(MODE_ATTRIBUTE).Set("sliders")
    return copied
