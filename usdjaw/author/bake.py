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
import warnings
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike
from pxr import Sdf, Usd, UsdGeom, UsdSkel, Vt

from usdjaw.author.controls import ControlCurves, write_control_curves
from usdjaw.author.convert import joint_components, numpy_matrix, numpy_matrix_array
from usdjaw.author.rig_prim import FRAME, JOINT, find_jaw_rigs, read_rig_skeleton
from usdjaw.author.placement import is_attached, joint_rest_offset_mm
from usdjaw.author.skel_asset import instance_root
from usdjaw.author.stage import create_layer, millimetres_per_unit, open_stage, write_layer
from usdjaw.errors import InputError, UsdjawWarning
from usdjaw.io.atomic import check_outputs
from usdjaw.solve.transforms import RIGID_TOLERANCE, check_transforms, rigidity_error

__all__ = ["ANIMATION_NAME", "FRAME_TOLERANCE_MM", "animation_site", "asset_reference", "define_skel_animation", "write_animation"]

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


def asset_reference(asset: Path, out: Path) -> str:
    """``asset`` relative to ``out``'s folder, anchored (``./`` or ``../``), with forward slashes."""
    relative = Path(os.path.relpath(asset.resolve(), out.resolve().parent)).as_posix()
    return relative if relative.startswith("../") else f"./{relative}"


def animation_site(skeleton: Usd.Prim) -> tuple[Sdf.Path, Sdf.Path]:
    """Where the SkelAnimation goes and which prim binds it: beside the skeleton, bound on it; for a
    skeleton inside an instance, beside the instance, bound on the instance prim (``skel:animationSource``
    is inherited, so each instance can play its own animation)."""
    owner = instance_root(skeleton)
    if owner is None:
        return skeleton.GetPath().GetParentPath().AppendChild(ANIMATION_NAME), skeleton.GetPath()
    return owner.GetPath().GetParentPath().AppendChild(f"{owner.GetName()}_{ANIMATION_NAME}"), owner.GetPath()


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
    rig_prim: str | None = None,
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
    rig_prim : str, optional
        The JawRig's path when the asset holds several (e.g. a shot with instanced characters).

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
    mm = millimetres_per_unit(asset)
    rigs = find_jaw_rigs(asset)
    if rig_prim is not None:
        rigs = [r for r in rigs if str(r.GetPath()) == str(rig_prim)]
        if not rigs:
            raise InputError(f"{asset_file}: no JawRig prim at {rig_prim}")
    if len(rigs) != 1:
        raise InputError(f"{asset_file}: needs exactly one JawRig prim to bake, found {len(rigs)}; name one")
    rig = rigs[0]
    skeleton = read_rig_skeleton(rig)
    joints = list(skeleton.GetJointsAttr().Get() or [])
    joint = rig.GetAttribute(JOINT).Get()
    parent = joint.rpartition("/")[0]
    if joint not in joints or (parent and parent not in joints):
        raise InputError(
            f"{asset_file}: skeleton {skeleton.GetPath()} must hold the rig's joint {joint!r} and its parent "
            f"{parent!r}; its joints are {joints}"
        )
    rest = numpy_matrix_array(skeleton.GetRestTransformsAttr().Get() or [])
    if len(rest) != len(joints):
        raise InputError(f"{asset_file}: skeleton {skeleton.GetPath()} has {len(rest)} rest transforms for {len(joints)} joints")
    at_rest = rest[joints.index(joint)]
    # usdjaw's own characters: C must be the jaw joint's rest (the old check); attached rigs: the
    # rest must be the one recorded at attach time, and C the rig's frame.
    reference_c = numpy_matrix(rig.GetAttribute(FRAME).Get())
    reference_c[:3, 3] *= mm
    off = max(joint_rest_offset_mm(rig, at_rest), float(np.abs(reference_c - c).max()))
    if off > FRAME_TOLERANCE_MM:
        raise InputError(
            f"the frame C differs from the rest transform of joint {joint!r} in {asset_file} (or from the one the "
            f"rig was attached to) by up to {off:.3g} mm; bake with the rig the asset was written with"
        )
    anim_path, bound_at = animation_site(skeleton.GetPrim())
    if asset.GetPrimAtPath(anim_path):
        raise InputError(f"{asset_file}: already has a prim at {anim_path}, where the animation would go")
    source_rel = UsdSkel.BindingAPI(asset.GetPrimAtPath(bound_at)).GetAnimationSourceRel()
    if source_rel and source_rel.GetTargets():
        raise InputError(f"{asset_file}: {bound_at} already binds the animation {source_rel.GetTargets()[0]}; a "
                         "skeleton plays one animation: bake over a layer without it")

    reference = asset_reference(asset_file, out)
    if comment is None:
        comment = f"usdjaw bake: {len(t)} frames ({t[0]:g} to {t[-1]:g}) of jaw animation over {reference}"
    layer = create_layer(asset.GetRootLayer().defaultPrim, comment, fps or asset.GetTimeCodesPerSecond(),
                         mm / 1000.0, str(UsdGeom.GetStageUpAxis(asset)))
    layer.subLayerPaths.append(reference)
    layer.startTimeCode, layer.endTimeCode = float(t[0]), float(t[-1])
    # The rig's poses J act in the jaw joint's parent space (mm); the joint's local
    # transform is J (in stage units) times its rest transform.
    jaw_units = jaw.copy()
    if mm != 1.0:
        jaw_units[:, :3, 3] /= mm
    # usdjaw's characters animate [skull, skull/jaw] (the skull at rest); on someone else's skeleton
    # (an attached rig) only the jaw joint is animated: UsdSkel keeps every other joint at rest.
    names = [parent, joint] if parent and not is_attached(rig) else [joint]
    local = np.empty((len(t), len(names), 4, 4))
    if len(names) == 2:
        local[:, 0] = rest[joints.index(parent)]
    local[:, -1] = jaw_units @ rest[joints.index(joint)]
    with Sdf.ChangeBlock():
        define_skel_animation(layer, anim_path, names, t, local)
        skel_spec = Sdf.CreatePrimInLayer(layer, bound_at)
        skel_spec.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=["SkelBindingAPI"]))
        source = Sdf.RelationshipSpec(skel_spec, UsdSkel.Tokens.skelAnimationSource, custom=False)
        source.targetPathList.explicitItems = [anim_path]
        if controls is not None and not rig.IsInstanceProxy():
            write_control_curves(layer, rig.GetPath(), controls)
    if controls is not None and rig.IsInstanceProxy():
        # Opinions inside an instance are ignored: say so rather than write curves nobody sees.
        warnings.warn(f"{asset_file}: the rig {rig.GetPath()} is inside an instance, so the curves are not kept on "
                      "its controls (the poses are baked); make the instance non-instanceable to keep them",
                      UsdjawWarning, stacklevel=2)
    return write_layer(layer, out, force=force)
