"""An asset's linear units and up axis, and the map from its world space to usdjaw's skull space.

usdjaw computes in skull space: millimetres, +X to the subject's left, +Y
up, +Z out of the face (docs/conventions.md#skull-space). An asset made in a
DCC says its own units (``metersPerUnit``) and up axis (``upAxis``); when it
does not, USD's fallbacks apply (centimetres, +Y) and usdjaw says so with a
warning, because a wrong guess scales or turns every result.

The conventions of the two up axes: a +Y-up character faces +Z with its left
at +X, as skull space does; a +Z-up character (Blender's export) faces -Y
with its left at +X, so skull space is ``(x, z, -y)`` of it.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from pxr import Usd, UsdGeom

from usdjaw.author.stage import millimetres_per_unit
from usdjaw.errors import InputError, UsdjawWarning
from usdjaw.solve.transforms import transform_points

__all__ = ["AssetSpace", "asset_space", "skull_rotation_from_up_axis"]

# Rows: skull-space axes in the asset's coordinates.
_SKULL_FROM_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def skull_rotation_from_up_axis(up_axis: str) -> np.ndarray:
    """The rotation ``(3, 3)`` taking an asset's axes (up axis "Y" or "Z") to skull space's."""
    if up_axis == "Y":
        return np.eye(3)
    if up_axis == "Z":
        return _SKULL_FROM_Z_UP.copy()
    raise InputError(f"upAxis {up_axis!r} is not 'Y' or 'Z'")


@dataclass(frozen=True)
class AssetSpace:
    """Units and up axis of an asset.

    Attributes
    ----------
    mm_per_unit : float
        Millimetres per stage unit.
    up_axis : str
        "Y" or "Z".
    """

    mm_per_unit: float
    up_axis: str

    @property
    def meters_per_unit(self) -> float:
        return self.mm_per_unit / 1000.0

    def skull_from_world(self) -> np.ndarray:
        """``(4, 4)`` similarity from the asset's world space (stage units) to skull space (mm)."""
        out = np.eye(4)
        out[:3, :3] = self.mm_per_unit * skull_rotation_from_up_axis(self.up_axis)
        return out

    def skull_points(self, points: np.ndarray) -> np.ndarray:
        """``(N, 3)`` world points (stage units) in skull space (mm)."""
        return transform_points(self.skull_from_world(), points)


def _from_layer_stack(stage: Usd.Stage, key: str):
    """``(value, layer)`` of the first layer under the root that authors stage metadata ``key``."""
    for layer in stage.GetLayerStack(includeSessionLayers=False)[1:]:
        if layer.pseudoRoot.HasInfo(key):
            return layer.pseudoRoot.GetInfo(key), layer
    return None, None


def asset_space(stage: Usd.Stage, source: str) -> AssetSpace:
    """Read ``metersPerUnit`` and ``upAxis`` of ``stage``; warn, naming the fallback, when unauthored.

    USD reads stage metadata from the root layer only. A layer over an asset
    (a DCC's shot or pose layer) often does not restate them; then the first
    sublayer that authors them is used, with a warning, because that is what
    the layer's author meant.

    Raises
    ------
    InputError
        When ``metersPerUnit`` is not a positive number or ``upAxis`` is not Y or Z.
    """
    mm = millimetres_per_unit(stage)
    if not UsdGeom.StageHasAuthoredMetersPerUnit(stage):
        value, layer = _from_layer_stack(stage, UsdGeom.Tokens.metersPerUnit)
        if layer is not None and isinstance(value, (int, float)) and value > 0:
            mm = float(value) * 1000.0
            warnings.warn(f"{source}: metersPerUnit is not authored on the root layer; using {value:g} from its "
                          f"sublayer {layer.identifier}", UsdjawWarning, stacklevel=2)
        else:
            warnings.warn(f"{source}: metersPerUnit is not authored; assuming USD's fallback, {mm / 1000:g} "
                          "(centimetres); author it on the asset if that is wrong", UsdjawWarning, stacklevel=2)
    up = str(UsdGeom.GetStageUpAxis(stage))
    if not stage.HasAuthoredMetadata(UsdGeom.Tokens.upAxis):
        value, layer = _from_layer_stack(stage, UsdGeom.Tokens.upAxis)
        if layer is not None:
            up = str(value)
            warnings.warn(f"{source}: upAxis is not authored on the root layer; using {up!r} from its sublayer "
                          f"{layer.identifier}", UsdjawWarning, stacklevel=2)
        else:
            warnings.warn(f"{source}: upAxis is not authored; assuming {up!r}; author it on the asset if that is "
                          "wrong", UsdjawWarning, stacklevel=2)
    if up not in ("Y", "Z"):
        raise InputError(f"{source}: upAxis is {up!r}; USD allows only 'Y' or 'Z'")
    return AssetSpace(mm, up)
