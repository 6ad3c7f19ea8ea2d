"""Attaching a JawRig to a character usdjaw did not write, by reference (docs/usd-layout.md#attach-layers).

The output layer adds opinions over the asset and copies none of its
geometry; the asset's file is only read.

- Asset with a Skeleton: the layer sublayers the asset and defines a JawRig
  that drives the asset's own jaw joint. The rig's data are moved into the
  jaw joint's *parent* space (the rig's pose J then moves the mandible's
  rest points expressed there), so the bake sets the joint's local transform
  to ``J · rest_local`` and UsdSkel's skinning gives ``J`` applied to the
  mandible; other joints, skinning and blend shapes are untouched.
- Asset without a Skeleton: a ``SkelRoot`` named like the asset's default
  prim wraps a prim that references the asset; a two-joint Skeleton is added
  beside it and the mandible and skull are bound to it through
  ``SkelBindingAPI`` overs (their ``geomBindTransform`` is their world
  transform at the placement time); nothing is retyped.

Placement: the rig is in *its* skull space (mm, +Y up). The character's
skull space is its world space converted to mm and +Y up
(:mod:`usdjaw.author.asset_space`). When the rig's own layer holds its
mandible and the character's mandible has the same vertices, the two are
aligned rigidly (a rig fitted on a subject attaches to a character built from
that subject wherever it stands); otherwise the rig must already be in the
character's skull space (fitted or retargeted on it). Either way the rig's
chin point must lie on the character's mandible (within
:data:`PLACEMENT_TOLERANCE_MM`), so a rig made for another jaw is refused.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

from usdjaw.author.asset_space import AssetSpace, asset_space
from usdjaw.author.bake import asset_reference
from usdjaw.author.character import JOINTS, define_rig_guides
from usdjaw.author.character_meshes import MANDIBLE_NAMES, SKULL_NAMES, triangles
from usdjaw.author.convert import gf_matrix, gf_matrix_array, numpy_matrix
from usdjaw.author.placement import PLACEMENT_TOLERANCE_MM, chin_offset_mm, record_joint_rest
from usdjaw.author.rig_prim import DEFAULT_JOINT, MANDIBLE, RigData, define_jaw_rig
from usdjaw.author.skel_asset import (
    JawJoint, find_jaw_joint, find_mesh, instance_root, mesh_rest_points, start_time,
)
from usdjaw.author.stage import create_layer, open_stage, write_layer
from usdjaw.errors import InputError
from usdjaw.io.atomic import check_outputs
from usdjaw.solve.procrustes import procrustes
from usdjaw.solve.transforms import rigidity_error, transform_points

__all__ = [
    "PLACEMENT_TOLERANCE_MM",
    "ALIGN_TOLERANCE_MM",
    "ALIGNMENTS",
    "RIG_NAME",
    "Attachment",
    "placed_rig_data",
    "rig_mandible_points",
    "attach_rig",
]

#: RMS (mm) below which the rig's mandible and the character's are taken as the same mesh when aligning.
ALIGN_TOLERANCE_MM = 0.05

#: ``auto``: align on the mandible when both meshes have the same vertices, else none;
#: ``mandible``: align, and refuse when the meshes differ; ``none``: the rig is in the character's skull space.
ALIGNMENTS = ("auto", "mandible", "none")

#: Name of the JawRig prim the layer defines.
RIG_NAME = "JawRig"



@dataclass
class Attachment:
    """What :func:`attach_rig` wrote and how it placed the rig.

    Attributes
    ----------
    path : Path
    rig_path, skeleton_path, mandible_path : str
        Prim paths in the composed output.
    skull_path : str or None
    joint : str
    created_skeleton : bool
        True when the asset had no Skeleton and the layer added one.
    placement : ndarray, shape (4, 4)
        Rigid map (mm) from the rig's skull space to the jaw joint's parent space.
    alignment : str
        "mandible" or "none".
    alignment_rms_mm : float or None
    chin_offset_mm : float
        Distance of the placed chin point from the mandible surface.
    space : AssetSpace
    notes : list of str
        What was assumed (de-instanced prims, fallbacks).
    """

    path: Path
    rig_path: str
    skeleton_path: str
    mandible_path: str
    skull_path: str | None
    joint: str
    created_skeleton: bool
    placement: np.ndarray
    alignment: str
    alignment_rms_mm: float | None
    chin_offset_mm: float
    space: AssetSpace
    notes: list[str] = field(default_factory=list)


def placed_rig_data(data: RigData, placement: np.ndarray) -> RigData:
    """The rig moved rigidly by ``placement (4, 4)`` (mm): points move, the frame becomes ``placement · C``.

    The RBF map's outputs are joint-frame-relative (``J = C A T C^-1``), so
    its weights and widths stay as they are.
    """
    m = np.asarray(placement, dtype=np.float64)
    move = lambda p: transform_points(m, p.reshape(-1, 3)).reshape(p.shape)  # noqa: E731
    return replace(
        data, frame=m @ data.frame, reference_point=move(data.reference_point), posterior=move(data.posterior),
        anterior=move(data.anterior), centers=move(data.centers),
        middle=None if data.middle is None else move(data.middle),
    )


def rig_mandible_points(stage: Usd.Stage, rig_prim: Usd.Prim, source: str) -> np.ndarray | None:
    """The rig's own mandible (``jaw:mandible``) at rest in the rig's skull space (mm), or None."""
    targets = rig_prim.GetRelationship(MANDIBLE).GetForwardedTargets()
    prim = stage.GetPrimAtPath(targets[0]) if targets else None
    if not prim or not prim.IsA(UsdGeom.Mesh):
        return None
    space = asset_space(stage, source)
    return space.skull_points(mesh_rest_points(stage, prim, source))


def _align(rig_mandible, character_mandible, align: str, source: str) -> tuple[np.ndarray, float | None, str]:
    """Rigid map (mm) from the rig's skull space to the character's, its RMS and the mode used."""
    same = rig_mandible is not None and rig_mandible.shape == character_mandible.shape
    if align == "none" or (align == "auto" and not same):
        return np.eye(4), None, "none"
    if not same:
        have = "has no mandible" if rig_mandible is None else f"has {len(rig_mandible)} mandible vertices"
        raise InputError(f"--align mandible needs the rig's own mandible with the character's vertices: the rig "
                         f"{have}, {source}'s mandible {len(character_mandible)}; retarget the rig to the character "
                         "and attach with --align none")
    similarity, scale = procrustes(rig_mandible, character_mandible)
    if abs(scale - 1.0) > 0.02:
        raise InputError(f"{source}: the character's mandible is {scale:.4g} times the rig's; its metersPerUnit may "
                         "be wrong, or the rig was made for another jaw (retarget it first)")
    rigid = similarity.copy()
    rigid[:3, :3] /= scale
    rms = float(np.sqrt(np.mean(np.sum((transform_points(rigid, rig_mandible) - character_mandible) ** 2, axis=1))))
    if rms > ALIGN_TOLERANCE_MM and align == "mandible":
        raise InputError(f"{source}: the character's mandible differs from the rig's by {rms:.3g} mm RMS after "
                         "alignment; they are not the same mesh; retarget the rig and attach with --align none")
    if rms > ALIGN_TOLERANCE_MM:
        return np.eye(4), None, "none"
    return rigid, rms, "mandible"


def _rigid_mm(similarity: np.ndarray, mm_per_unit: float, what: str, source: str) -> np.ndarray:
    """``similarity`` (stage units -> skull mm) as a rigid map between millimetre spaces."""
    out = similarity.copy()
    out[:3, :3] /= mm_per_unit
    if rigidity_error(out[None])[0] > 1e-6:
        raise InputError(f"{source}: {what} scales or shears (beyond the stage's units); usdjaw needs the jaw "
                         "joint's parent space to be a rigid motion of the world")
    return out


def _chin_offset(chin: np.ndarray, points: np.ndarray, faces: np.ndarray, source: str, mesh: str) -> float:
    offset = chin_offset_mm(chin, points, faces)
    if offset > PLACEMENT_TOLERANCE_MM:
        raise InputError(
            f"{source}: the rig's chin point lies {offset:.1f} mm from the mandible {mesh} (more than "
            f"{PLACEMENT_TOLERANCE_MM:g} mm); the rig was made for another jaw or another placement: retarget it "
            "to this character, or attach the rig whose mandible this is (--align mandible)")
    return offset


def attach_rig(
    data: RigData,
    rig_mandible: np.ndarray | None,
    asset_path: os.PathLike | str,
    output: os.PathLike | str,
    *,
    jaw_joint: str | None = None,
    mandible_prim: str | None = None,
    skull_prim: str | None = None,
    time: float | None = None,
    align: str = "auto",
    force: bool = False,
    comment: str | None = None,
) -> Attachment:
    """Write a layer over ``asset_path`` whose JawRig drives the character's jaw (module docstring).

    Parameters
    ----------
    data : RigData
        The rig, in its skull space (mm).
    rig_mandible : ndarray, shape (V, 3), or None
        The rig's own mandible at rest, skull space, mm (for ``align``).
    asset_path, output : path-like
    jaw_joint : str, optional
        The jaw joint's path or name; else found by common names.
    mandible_prim, skull_prim : str, optional
        Mesh prim paths; else the mesh skinned mostly to the jaw joint, or named like a mandible / skull.
    time : float, optional
        Time code of the placement of unskinned meshes; the asset's start time by default.
    align : {"auto", "mandible", "none"}
    force : bool
    comment : str, optional

    Returns
    -------
    Attachment

    Raises
    ------
    InputError, MeshError, OutputExistsError
    """
    if align not in ALIGNMENTS:
        raise InputError(f"align must be one of {', '.join(ALIGNMENTS)}, got {align!r}")
    asset_file, out = Path(asset_path), Path(output)
    check_outputs([out], force)
    if out.exists() and asset_file.exists() and out.resolve() == asset_file.resolve():
        raise InputError(f"{out}: the output cannot replace the asset it layers over; choose another output")
    source = str(asset_file)
    stage = open_stage(asset_file)
    space = asset_space(stage, source)
    when = start_time(stage) if time is None else Usd.TimeCode(time)
    joint = find_jaw_joint(stage, source, jaw_joint, when)
    mandible = find_mesh(stage, source, mandible_prim, MANDIBLE_NAMES, "mandible", joint)
    skull = find_mesh(stage, source, skull_prim, SKULL_NAMES, "skull", exclude=mandible,
                      required=skull_prim is not None)
    where = f"{source}:{mandible.GetPath()}"
    world = mesh_rest_points(stage, mandible, source, when)
    faces = triangles(UsdGeom.Mesh(mandible), where)
    mandible_skull = space.skull_points(world)
    alignment, rms, used = _align(rig_mandible, mandible_skull, align, source)

    if joint is not None:
        layer, stage_out, paths = _over_skeleton(stage, asset_file, out, space, joint, mandible)
        parent_to_world = joint.parent_to_world()
    else:
        layer, stage_out, paths = _wrap(stage, asset_file, out, space, mandible, skull, when)
        parent_to_world = np.eye(4)
    skull_from_parent = _rigid_mm(space.skull_from_world() @ parent_to_world, space.mm_per_unit,
                                  "the jaw joint's parent transform", source)
    placement = np.linalg.inv(skull_from_parent) @ alignment
    placed = placed_rig_data(data, placement)
    parent_mm = transform_points(np.linalg.inv(skull_from_parent), mandible_skull)
    offset = _chin_offset(placed.reference_point, parent_mm, faces, source, str(mandible.GetPath()))

    placed.source = {**placed.source, "character": asset_reference(asset_file, out), "alignment": used,
                     "jaw_joint": paths["joint"]}
    if joint is None:
        _define_skeleton(stage_out, paths["skeleton"], placed.frame, space)
    rig = define_jaw_rig(stage_out, paths["rig"], placed, skeleton_path=paths["skeleton"], joint=paths["joint"],
                         mandible_path=paths["mandible"])
    if joint is not None:
        record_joint_rest(rig, joint.rest_local)
    define_rig_guides(stage_out, rig.GetPath(), placed)
    # Guides hold parent-space mm points; one transform per guide places them under the rig's parent.
    rig_parent = numpy_matrix(UsdGeom.Xformable(rig.GetParent()).ComputeLocalToWorldTransform(when)) \
        if rig.GetParent().IsA(UsdGeom.Xformable) else np.eye(4)
    to_units = np.diag([1 / space.mm_per_unit] * 3 + [1.0])
    local = np.linalg.inv(rig_parent) @ parent_to_world @ to_units
    for child in rig.GetChildren():
        UsdGeom.Xformable(child).AddTransformOp().Set(gf_matrix(local))
    if joint is None:
        _bind(stage_out, paths["mandible"], paths["skeleton"], 1, when)
        if paths["skull"]:
            _bind(stage_out, paths["skull"], paths["skeleton"], 0, when)
    # A copy, so that pointing the asset paths at the output's folder does not recompose the open stage.
    final = Sdf.Layer.CreateAnonymous(".usda")
    final.TransferContent(layer)
    final.comment = comment or (f"usdjaw attach: a JawRig driving joint {paths['joint']!r} of "
                                f"{asset_reference(asset_file, out)} (alignment {used})")
    final.subLayerPaths[:] = [asset_reference(asset_file, out) if p == str(asset_file.resolve()) else p
                              for p in final.subLayerPaths]
    _relative_references(final, asset_file, out)
    write_layer(final, out, force=force)
    return Attachment(out, paths["rig"], paths["skeleton"], paths["mandible"], paths["skull"], paths["joint"],
                      joint is None, placement, used, rms, offset, space, paths["notes"])


def _layer(stage: Usd.Stage, space: AssetSpace, default_prim: str) -> Sdf.Layer:
    return create_layer(default_prim, "", stage.GetTimeCodesPerSecond(), space.meters_per_unit, space.up_axis)


def _over_skeleton(stage, asset_file: Path, out: Path, space, joint: JawJoint, mandible):
    """Layer that sublayers the asset; the rig sits beside the skeleton (beside its instance when instanced)."""
    layer = _layer(stage, space, stage.GetRootLayer().defaultPrim)
    layer.subLayerPaths.append(str(asset_file.resolve()))
    stage_out = Usd.Stage.Open(layer)
    skeleton_path = joint.skeleton.GetPath()
    instance = instance_root(joint.skeleton.GetPrim())
    if instance is None:
        rig_path = skeleton_path.GetParentPath().AppendChild(RIG_NAME)
    else:
        rig_path = instance.GetPath().GetParentPath().AppendChild(f"{instance.GetName()}_{RIG_NAME}")
    if stage.GetPrimAtPath(rig_path):
        raise InputError(f"{asset_file}: already has a prim at {rig_path}, where the JawRig would go")
    paths = {"rig": rig_path, "skeleton": skeleton_path, "joint": joint.name, "mandible": mandible.GetPath(),
             "skull": None, "notes": []}
    return layer, stage_out, paths


def _wrap(stage, asset_file: Path, out: Path, space, mandible, skull, when):
    """Layer whose SkelRoot wraps a reference to the asset's default prim, plus a two-joint Skeleton."""
    root = stage.GetDefaultPrim()
    if not root:
        raise InputError(f"{asset_file}: has no defaultPrim; usdjaw wraps a character without a Skeleton in a "
                         "SkelRoot by reference and needs the prim to reference (set the asset's defaultPrim)")
    for prim in (mandible, skull):
        if prim is not None and not prim.GetPath().HasPrefix(root.GetPath()):
            raise InputError(f"{asset_file}: {prim.GetPath()} is not under the defaultPrim {root.GetPath()}")
    layer = _layer(stage, space, root.GetName())
    stage_out = Usd.Stage.Open(layer)
    wrapper = UsdSkel.Root.Define(stage_out, Sdf.Path.absoluteRootPath.AppendChild(root.GetName()))
    inner = stage_out.DefinePrim(wrapper.GetPath().AppendChild("asset"))
    inner.GetReferences().AddReference(str(asset_file.resolve()))
    moved = lambda p: p.ReplacePrefix(root.GetPath(), inner.GetPath()) if p is not None else None  # noqa: E731
    notes = []
    for prim in (mandible, skull):
        owner = instance_root(prim) if prim is not None else None
        if owner is not None:
            stage_out.OverridePrim(moved(owner.GetPath())).SetInstanceable(False)
            notes.append(f"{owner.GetPath()} made non-instanceable: UsdSkel bindings cannot be added inside an "
                         "instance")
    paths = {"rig": wrapper.GetPath().AppendChild(RIG_NAME), "skeleton": wrapper.GetPath().AppendChild("Skeleton"),
             "joint": DEFAULT_JOINT, "mandible": moved(mandible.GetPath()),
             "skull": moved(skull.GetPath()) if skull is not None else None, "notes": notes}
    return layer, stage_out, paths


def _define_skeleton(stage: Usd.Stage, path: Sdf.Path, frame_mm: np.ndarray, space: AssetSpace) -> None:
    """Skull (identity) and jaw joint (rest = bind = the placed frame, in stage units)."""
    frame = frame_mm.copy()
    frame[:3, 3] /= space.mm_per_unit
    skeleton = UsdSkel.Skeleton.Define(stage, path)
    skeleton.CreateJointsAttr(Vt.TokenArray(list(JOINTS)))
    transforms = gf_matrix_array(np.stack([np.eye(4), frame]))
    skeleton.CreateRestTransformsAttr(transforms)
    skeleton.CreateBindTransformsAttr(transforms)


def _bind(stage: Usd.Stage, mesh_path: Sdf.Path, skeleton_path: Sdf.Path, joint_index: int, when) -> None:
    """``SkelBindingAPI`` over a mesh: one joint, weight 1, geomBindTransform = its world transform."""
    prim = stage.GetPrimAtPath(mesh_path)
    if not prim:
        raise InputError(f"{mesh_path}: not found in the composed character")
    world = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(when)
    binding = UsdSkel.BindingAPI.Apply(prim)
    binding.CreateSkeletonRel().SetTargets([skeleton_path])
    binding.CreateJointIndicesPrimvar(True, 1).Set(Vt.IntArray([joint_index]))
    binding.CreateJointWeightsPrimvar(True, 1).Set(Vt.FloatArray([1.0]))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(world))


def _relative_references(layer: Sdf.Layer, asset_file: Path, out: Path) -> None:
    """Rewrite the absolute reference to the asset (used while authoring) relative to the output."""
    absolute, relative = str(asset_file.resolve()), asset_reference(asset_file, out)

    def visit(path):
        spec = layer.GetPrimAtPath(path)
        if spec is None or not spec.hasReferences:
            return
        items = [Sdf.Reference(relative if r.assetPath == absolute else r.assetPath, r.primPath)
                 for r in spec.referenceList.prependedItems]
        spec.referenceList.prependedItems = items

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)

