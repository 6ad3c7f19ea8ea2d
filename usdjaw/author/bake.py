"""Baking jaw poses into a SkelAnimation layer over a character asset.

The animation layer (``ANIM.usda``) sublayers the asset through a path
relative to itself and only adds opinions; the asset is never edited:

- ``def SkelAnimation "JawAnimation"`` beside the skeleton, joints
  ``[skull, skull/jaw]``; per time code the skull joint's rest transform
  (identity) and the jaw joint's local transform ``J_t C``, as
  ``translations`` (float3), ``rotations`` (quatf) and constant ``scales``
  (half3, ones);
- ``over`` the Skeleton: ``SkelBindingAPI`` and ``skel:animationSource``;
- ``over`` the JawRig, when control curves are given: ``jaw:controlMode`` and
  the time samples of ``jaw:sx/sy/sz`` or ``jaw:chin``, the animator's source
  of truth the poses were computed from.

Time samples are authored with the Sdf API inside one ``Sdf.ChangeBlock``
from per-frame Vt arrays converted from numpy in bulk (``benchmarks/bake.py``
compares it with the bare Sdf calls).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike
from pxr import Sdf, UsdSkel, Vt

from usdjaw.author.controls import ControlCurves, write_control_curves
from usdjaw.author.convert import joint_components, numpy_matrix_array
from usdjaw.author.rig_prim import JOINT, find_jaw_rigs, read_rig_skeleton
from usdjaw.author.stage import create_layer, millimetres_per_unit, open_stage, write_layer
from usdjaw.errors import InputError
from usdjaw.io.atomic import check_outputs
from usdjaw.solve.transforms import RIGID_TOLERANCE, check_transforms, rigidity_error

__all__ = ["ANIMATION_NAME", "FRAME_TOLERANCE_MM", "define_skel_animation", "write_animation"]

#: Name of the SkelAnimation prim, a sibling of the Skeleton.
ANIMATION_NAME = "JawAnimation"

#: How far the given jaw frame C may be from the jaw joint's rest transform in
#: the asset (mm, per matrix entry): a different C would skin the mandible wrongly.
FRAME_TOLERANCE_MM = 1e-6


def _check_times(times: ArrayLike, count: int) -> np.ndarray:
    t = np.asarray(times, dtype=np.float64)
    if t.shape != (count,):
        raise InputError(f"times must have shape ({count},) to match the poses, got {t.shape}")
    if not np.isfinite(t).all():
        raise InputError("times contain NaN or infinite values")
    if np.any(np.diff(t) <= 0):
        bad = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise InputError(f"times must be strictly increasing; time {t[bad + 1]:g} follows {t[bad]:g}")
    return t


def _asset_reference(asset: Path, out: Path) -> str:
    """``asset`` relative to ``out``'s folder, anchored (``./`` or ``../``), with forward slashes."""
    relative = Path(os.path.relpath(asset.resolve(), out.resolve().parent)).as_posix()
    return relative if relative.startswith("../") else f"./{relative}"


#: Public name for layers of other modules that sublayer an asset (``usdjaw view``'s keys layer).
asset_reference = _asset_reference


def define_skel_animation(
    layer: Sdf.Layer,
    path: Sdf.Path,
    joints: list[str],
    times: np.ndarray,
    local_transforms: np.ndarray,
) -> Sdf.PrimSpec:
    """Author a SkelAnimation spec with time-sampled joint-local transforms (Sdf API).

    Parameters
    ----------
    layer : Sdf.Layer
    path : Sdf.Path
    joints : list of str
        Joint paths the animation drives, in the order of ``local_transforms``.
    times : ndarray, shape (T,)
    local_transforms : ndarray, shape (T, len(joints), 4, 4)
        Rigid, column-vector, joint-local.

    Returns
    -------
    Sdf.PrimSpec
    """
    translations, rotations = joint_components(local_transforms)
    spec = Sdf.CreatePrimInLayer(layer, path)
    spec.specifier = Sdf.SpecifierDef
    spec.typeName = "SkelAnimation"
    joints_spec = Sdf.AttributeSpec(spec, UsdSkel.Tokens.joints, Sdf.ValueTypeNames.TokenArray, Sdf.VariabilityUniform)
    joints_spec.default = Vt.TokenArray(joints)
    scales = Sdf.AttributeSpec(spec, UsdSkel.Tokens.scales, Sdf.ValueTypeNames.Half3Array)
    scales.default = Vt.Vec3hArray.FromNumpy(np.ones((len(joints), 3), dtype=np.float16))
    # Python floats and prebuilt Vt arrays: the per-sample call is then the only Python overhead.
    time_list = times.tolist()
    for name, type_name, values in (
        (UsdSkel.Tokens.translations, Sdf.ValueTypeNames.Float3Array, [Vt.Vec3fArray.FromNumpy(v) for v in translations]),
        (UsdSkel.Tokens.rotations, Sdf.ValueTypeNames.QuatfArray, [Vt.QuatfArray.FromNumpy(v) for v in rotations]),
    ):
        attr_path = Sdf.AttributeSpec(spec, name, type_name).path
        for time, value in zip(time_list, values):
            layer.SetTimeSample(attr_path, time, value)
    return spec


def write_animation(
    path: os.PathLike | str,
    asset_path: os.PathLike | str,
    times: ArrayLike,
    poses: ArrayLike,
    frame: ArrayLike,
    controls: ControlCurves | None = None,
    force: bool = False,
    fps: float | None = None,
    comment: str | None = None,
) -> Path:
    """Bake jaw poses into an animation layer over a character asset.

    Parameters
    ----------
    path : path-like
        Output layer (``.usda``); refused when it exists unless ``force``.
    asset_path : path-like
        Character asset (:func:`usdjaw.author.character.write_character`):
        one JawRig whose ``jaw:skeleton`` holds its ``jaw:joint`` and that
        joint's parent. Read only.
    times : array-like, shape (T,)
        Time codes (frames), strictly increasing.
    poses : array-like, shape (T, 4, 4)
        Jaw poses J_t relative to the skull, mm, column-vector.
    frame : array-like, shape (4, 4)
        Jaw frame C of the rig; must be the jaw joint's rest transform in the asset.
    controls : ControlCurves, optional
        Control curves the poses came from, kept on the rig.
    force : bool
    fps : float, optional
        ``timeCodesPerSecond``; by default the asset's.
    comment : str, optional
        Layer comment; a description by default.

    Returns
    -------
    Path

    Raises
    ------
    InputError
        On malformed poses or times, an asset that is not a usdjaw character
        in mm, or a frame that does not match the asset.
    OutputExistsError
    """
    out = Path(path)
    check_outputs([out], force)
    asset_file = Path(asset_path)
    if asset_file.exists() and out.exists() and out.resolve() == asset_file.resolve():
        raise InputError(f"{out}: the animation layer cannot replace the asset it sublayers; choose another output")
    try:
        jaw = check_transforms(poses, "poses")
    except ValueError as exc:
        raise InputError(str(exc)) from None
    jaw = jaw.reshape(-1, 4, 4)
    t = _check_times(times, len(jaw))
    if np.any(rigidity_error(jaw) > RIGID_TOLERANCE):
        bad = int(np.flatnonzero(rigidity_error(jaw) > RIGID_TOLERANCE)[0])
        raise InputError(f"pose {bad} (time {t[bad]:g}) is not a rigid transform")
    c = np.asarray(frame, dtype=np.float64)
    if c.shape != (4, 4):
        raise InputError(f"frame must have shape (4, 4), got {c.shape}")

    asset = open_stage(asset_file)
    if millimetres_per_unit(asset) != 1.0:
        raise InputError(
            f"{asset_file}: metersPerUnit is {millimetres_per_unit(asset) / 1000:g}; an animation layer over it "
            "would have to be in those units too; bake over a usdjaw character (millimetres)"
        )
    rigs = find_jaw_rigs(asset)
    if len(rigs) != 1:
        raise InputError(f"{asset_file}: needs exactly one JawRig prim to bake, found {len(rigs)}")
    rig = rigs[0]
    skeleton = read_rig_skeleton(rig)
    joints = list(skeleton.GetJointsAttr().Get() or [])
    joint = rig.GetAttribute(JOINT).Get()
    parent = joint.rpartition("/")[0]
    if joint not in joints or parent not in joints:
        raise InputError(
            f"{asset_file}: skeleton {skeleton.GetPath()} must hold the rig's joint {joint!r} and its parent "
            f"{parent!r}; its joints are {joints}"
        )
    rest = numpy_matrix_array(skeleton.GetRestTransformsAttr().Get())
    if len(rest) != len(joints):
        raise InputError(f"{asset_file}: skeleton {skeleton.GetPath()} has {len(rest)} rest transforms for {len(joints)} joints")
    off = float(np.abs(rest[joints.index(joint)] - c).max())
    if off > FRAME_TOLERANCE_MM:
        raise InputError(
            f"the frame C differs from the rest transform of joint {joint!r} in {asset_file} by up to {off:.3g} mm; "
            "bake with the rig the asset was written with"
        )
    anim_path = skeleton.GetPath().GetParentPath().AppendChild(ANIMATION_NAME)
    if asset.GetPrimAtPath(anim_path):
        raise InputError(f"{asset_file}: already has a prim at {anim_path}, where the animation would go")

    reference = _asset_reference(asset_file, out)
    if comment is None:
        comment = f"usdjaw bake: {len(t)} frames ({t[0]:g} to {t[-1]:g}) of jaw animation over {reference}"
    layer = create_layer(asset.GetRootLayer().defaultPrim, comment, fps or asset.GetTimeCodesPerSecond())
    layer.subLayerPaths.append(reference)
    layer.startTimeCode, layer.endTimeCode = float(t[0]), float(t[-1])
    local = np.empty((len(t), 2, 4, 4))
    local[:, 0] = rest[joints.index(parent)]
    local[:, 1] = jaw @ c
    with Sdf.ChangeBlock():
        define_skel_animation(layer, anim_path, [parent, joint], t, local)
        skel_spec = Sdf.CreatePrimInLayer(layer, skeleton.GetPath())
        skel_spec.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=["SkelBindingAPI"]))
        source = Sdf.RelationshipSpec(skel_spec, UsdSkel.Tokens.skelAnimationSource, custom=False)
        source.targetPathList.explicitItems = [anim_path]
        if controls is not None:
            write_control_curves(layer, rig.GetPath(), controls)
    return write_layer(layer, out, force=force)
