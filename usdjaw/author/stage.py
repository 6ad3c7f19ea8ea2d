"""Stages and layers as usdjaw writes and reads them (docs/usd-layout.md#layer-metadata).

Every layer usdjaw writes is built in memory and exported once, atomically:
millimetres (``metersPerUnit = 0.001``), ``upAxis = "Y"``, a ``defaultPrim``,
``timeCodesPerSecond`` (and ``framesPerSecond``) of the source, a comment
saying what made it and ``customLayerData["creator"] = "usdjaw <version>"``.
Nothing in it depends on the time or the output's absolute path, so the same
inputs give byte-identical files.

Readers go through :func:`open_stage` and :func:`millimetres_per_unit`, so an
input authored in other units is converted rather than misread.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

from pxr import Sdf, Usd, UsdGeom

import usdjaw
from usdjaw.errors import InputError
from usdjaw.io.atomic import OutputError, atomic_outputs
from usdjaw.schema import require_schema

__all__ = [
    "usd_error_text",
    "METERS_PER_UNIT",
    "UP_AXIS",
    "DEFAULT_FPS",
    "creator",
    "create_layer",
    "create_stage",
    "write_layer",
    "open_stage",
    "millimetres_per_unit",
]

#: Linear unit of every layer usdjaw writes: millimetres.
METERS_PER_UNIT = 0.001

#: Skull space is +Y up (docs/conventions.md#skull-space).
UP_AXIS = UsdGeom.Tokens.y

#: Time codes (frames) per second when the source does not say.
DEFAULT_FPS = 24.0


def creator() -> str:
    """The ``customLayerData["creator"]`` value: ``"usdjaw <version>"``."""
    return f"usdjaw {usdjaw.__version__}"


def create_layer(default_prim: str, comment: str, fps: float = DEFAULT_FPS, meters_per_unit: float = METERS_PER_UNIT,
                 up_axis: str = UP_AXIS) -> Sdf.Layer:
    """An anonymous ``.usda`` layer carrying usdjaw's layer metadata.

    Parameters
    ----------
    default_prim : str
        Name of the root prim that referencing the layer brings in.
    comment : str
        What made the layer (the command or function and its main inputs);
        written at the top of the file.
    fps : float
        ``timeCodesPerSecond`` and ``framesPerSecond`` (time code = frame).
    meters_per_unit, up_axis : float, str
        Stage metadata: millimetres and +Y for usdjaw's own assets; a layer
        over someone else's asset takes the asset's (docs/usd-layout.md#attach-layers).

    Returns
    -------
    Sdf.Layer
    """
    if not fps > 0:
        raise InputError(f"frames per second must be > 0, got {fps}")
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.comment = comment
    layer.customLayerData = {"creator": creator()}
    layer.defaultPrim = default_prim
    layer.timeCodesPerSecond = float(fps)
    layer.framesPerSecond = float(fps)
    # metersPerUnit and upAxis are stage metadata on the root layer's pseudo-root.
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, float(meters_per_unit))
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.upAxis, up_axis)
    return layer


def create_stage(default_prim: str, comment: str, fps: float = DEFAULT_FPS) -> Usd.Stage:
    """An in-memory stage on a :func:`create_layer` root layer (no session layer).

    Raises
    ------
    UsdjawError
        When the JawRig schema is not registered (see :func:`usdjaw.schema.require_schema`).
    """
    require_schema()
    return Usd.Stage.Open(create_layer(default_prim, comment, fps))


def write_layer(layer: Sdf.Layer, path: os.PathLike | str, force: bool = False) -> Path:
    """Export ``layer`` to ``path`` atomically (temporary file beside it, then rename).

    Asset paths in the layer (sublayers, references) should be relative to
    ``path``'s folder; the temporary file sits in the same folder, so they
    resolve the same way during and after the write.

    Raises
    ------
    OutputExistsError
        When ``path`` exists and ``force`` is False.
    """
    with atomic_outputs([path], force=force) as (temp,):
        try:
            written = layer.Export(str(temp))
        except Exception as exc:  # Tf.ErrorException: a full disk, a format USD cannot write
            text = usd_error_text(exc)
            if "No space left" in text:
                raise OutputError(f"{path}: no space left on the device; free some space or write elsewhere") from None
            raise OutputError(f"{path}: USD could not write the layer ({text})") from None
        if not written:
            raise OutputError(f"{path}: USD could not write the layer")
    return Path(path)


_TF_MESSAGE = re.compile(r"Error in '[^']*' at line \d+ in file [^:]* : '(.*?)'\s*(?=\n\s*Error in|$)", re.S)


def usd_error_text(exc: BaseException) -> str:
    """The messages of a ``Tf.ErrorException`` without USD's C++ function names and source lines."""
    text = str(exc)
    messages = [m.strip() for m in _TF_MESSAGE.findall(text)]
    # "Failed to open layer @x@" only repeats what the caller says already.
    unique = list(dict.fromkeys(m for m in messages if m and not m.startswith("Failed to open layer")))
    return "; ".join(unique) if unique else text.strip()


def open_stage(path: os.PathLike | str) -> Usd.Stage:
    """Open a USD file for reading, with a clear error when that is impossible.

    Raises
    ------
    InputError
        When the file is missing or USD cannot read it.
    UsdjawError
        When the JawRig schema is not registered.
    """
    require_schema()
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not a USD file; give the layer's path")
    if not path.is_file():
        raise InputError(f"{path}: USD file not found")
    try:
        stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)
    except Exception as exc:  # pxr raises Tf.ErrorException for unreadable layers
        raise InputError(f"{path}: USD cannot open it ({usd_error_text(exc)}); is it a .usda/.usdc/.usdz "
                         "layer?") from None
    if stage is None:
        raise InputError(f"{path}: USD cannot open it")
    return stage


def millimetres_per_unit(stage: Usd.Stage) -> float:
    """Millimetres per stage unit (1 for usdjaw's own layers; USD's fallback is centimetres).

    Raises
    ------
    InputError
        When the stage's ``metersPerUnit`` is not a positive finite number.
    """
    meters = UsdGeom.GetStageMetersPerUnit(stage)
    if not (isinstance(meters, (int, float)) and math.isfinite(meters) and meters > 0):
        layer = stage.GetRootLayer()
        raise InputError(f"{layer.realPath or layer.identifier}: metersPerUnit is {meters!r}; it must be a positive "
                         "number (0.001 for millimetres, 0.01 for centimetres, 1 for metres)")
    return meters * 1000.0
