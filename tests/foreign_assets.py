"""Characters as other tools write them, built with pxr alone, and UsdSkel's own evaluation of them.

The meshes are usdjaw's synthetic skull and mandible (tests/usd_fixtures.py),
carried into an asset's world as a DCC would hold them: in its units and up
axis (:func:`world_from_skull`), under transformed prims, skinned with
per-vertex weights of element size 2, a non-identity ``geomBindTransform``
and joints whose rest transforms rotate. Each builder returns the truth the
tests compare with: where skull-space point p ends up in the world.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

import usd_fixtures as fx
from usdjaw.author.asset_space import skull_rotation_from_up_axis
from usdjaw.author.convert import gf_matrix, gf_matrix_array, numpy_matrix, vec3f_array
from usdjaw.solve.rotations import matrix_from_axis_angle
from usdjaw.solve.transforms import transform_points


def world_from_skull(points_mm: np.ndarray, mm_per_unit: float, up: str, offset: np.ndarray) -> np.ndarray:
    """Skull space (mm, +Y up) -> an asset's world (its units and up axis), then moved by ``offset`` (units)."""
    rotation = skull_rotation_from_up_axis(up)
    return np.asarray(points_mm) @ rotation / mm_per_unit + offset  # R^T p: rows of R are skull axes


def _rigid(axis, degrees, translation) -> np.ndarray:
    m = np.eye(4)
    axis = np.asarray(axis, dtype=np.float64)
    m[:3, :3] = matrix_from_axis_angle(axis / np.linalg.norm(axis), np.radians(degrees))
    m[:3, 3] = translation
    return m


def _stage(path: Path, mm_per_unit: float, up: str, root: str) -> Usd.Stage:
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, mm_per_unit / 1000.0)
    UsdGeom.SetStageUpAxis(stage, up)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, f"/{root}").GetPrim())
    return stage


def _mesh(stage, path, points, faces) -> UsdGeom.Mesh:
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(vec3f_array(points))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(faces, dtype=np.int32).reshape(-1)))
    mesh.CreateSubdivisionSchemeAttr("none")
    return mesh


def write_skinned_asset(path: Path, mm_per_unit: float = 10.0, up: str = "Z", skull_copies: int = 1,
                        meshes: tuple | None = None, placed: bool = True) -> dict:
    """A character with its own skeleton (Root/Head/Jaw), the mandible named ``LowerTeeth``.

    ``meshes`` = (mandible vertices, faces, skull vertices, faces) in skull space, mm (default: the
    fixtures'); ``placed`` False leaves the root and skeleton untranslated (skull space = world).

    Returns ``{"offset": (3,) units, "mm_per_unit", "up", "mandible": path, "skull": path,
    "skeleton": path, "root": path}``; skull-space p is at :func:`world_from_skull` of it.
    """
    stage = _stage(path, mm_per_unit, up, "Char")
    root_offset, skel_offset = np.array([3.0, -2.0, 140.0]), np.array([0.5, 0.25, 1.0])
    if not placed:
        root_offset, skel_offset = np.zeros(3), np.zeros(3)
    UsdGeom.Xformable(stage.GetPrimAtPath("/Char")).AddTranslateOp().Set(Gf.Vec3d(*root_offset))
    UsdSkel.Root.Define(stage, "/Char/Rig")
    skeleton = UsdSkel.Skeleton.Define(stage, "/Char/Rig/Skel")
    UsdGeom.Xformable(skeleton.GetPrim()).AddTranslateOp().Set(Gf.Vec3d(*skel_offset))
    joints = ["Root", "Root/Head", "Root/Head/Jaw"]
    local = np.stack([_rigid([0, 0, 1], 90, [0, 0, 10]), _rigid([1, 0, 0], 20, [0, 1, 6]),
                      _rigid([0.3, 1, 0], -35, [0.5, -2, 1])])
    bind = np.stack([local[0], local[0] @ local[1], local[0] @ local[1] @ local[2]])
    skeleton.CreateJointsAttr(Vt.TokenArray(joints))
    skeleton.CreateRestTransformsAttr(gf_matrix_array(local))
    skeleton.CreateBindTransformsAttr(gf_matrix_array(bind))
    offset = root_offset + skel_offset
    skel_to_world = np.eye(4)
    skel_to_world[:3, 3] = offset
    geom_bind = _rigid([1, 1, 0], 15, [2, 0, -1])
    v_m, f_m, v_s, f_s = meshes if meshes is not None else (*fx.mandible(), *fx.skull())
    meshes = (("Head", np.concatenate([v_s] * skull_copies), np.concatenate([f_s + k * len(v_s)
                                                                              for k in range(skull_copies)]), 1),
              ("LowerTeeth", v_m, f_m, 2))
    for name, vertices, faces, joint in meshes:
        # Skeleton-space points, then into the mesh's bind space through the inverse geomBindTransform.
        skel_points = transform_points(np.linalg.inv(skel_to_world), world_from_skull(vertices, mm_per_unit, up, offset))
        local_points = transform_points(np.linalg.inv(geom_bind), skel_points)
        mesh = _mesh(stage, f"/Char/Rig/{name}", local_points, faces)
        mesh.CreateExtentAttr(vec3f_array(np.stack([local_points.min(axis=0), local_points.max(axis=0)])))
        binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
        binding.CreateSkeletonRel().SetTargets([skeleton.GetPath()])
        indices = np.tile([joint, joint - 1], (len(vertices), 1)).astype(np.int32)
        weights = np.tile([1.0, 0.0], (len(vertices), 1)).astype(np.float32)
        binding.CreateJointIndicesPrimvar(False, 2).Set(Vt.IntArray.FromNumpy(indices.reshape(-1)))
        binding.CreateJointWeightsPrimvar(False, 2).Set(Vt.FloatArray.FromNumpy(weights.reshape(-1)))
        binding.CreateGeomBindTransformAttr(gf_matrix(geom_bind))
    stage.Save()
    return {"offset": offset, "skeleton_offset": skel_offset, "mm_per_unit": mm_per_unit, "up": up,
            "parent_to_world": skel_to_world @ local[0] @ local[1], "jaw_rest": local[2],
            "mandible": "/Char/Rig/LowerTeeth",
            "skull": "/Char/Rig/Head", "skeleton": "/Char/Rig/Skel", "root": "/Char/Rig"}


def write_unskinned_asset(path: Path, mm_per_unit: float = 10.0, up: str = "Z",
                          placements: dict[float, tuple[float, float, float]] | None = None) -> dict:
    """A character without a skeleton: meshes ``Geo/Skull`` and ``Geo/Mandible`` under a moving root.

    ``placements`` maps time codes to the root's translation (units); skull-space p at time t is at
    :func:`world_from_skull` with that offset plus the Geo prim's (0, 0, 20).
    """
    placements = placements or {1.0: (0.0, 0.0, 150.0)}
    stage = _stage(path, mm_per_unit, up, "Head")
    stage.SetStartTimeCode(min(placements))
    stage.SetEndTimeCode(max(placements))
    op = UsdGeom.Xformable(stage.GetPrimAtPath("/Head")).AddTranslateOp()
    for time, where in placements.items():
        op.Set(Gf.Vec3d(*where), time)
    geo = UsdGeom.Xform.Define(stage, "/Head/Geo")
    geo.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, 20.0))
    for name, (vertices, faces) in (("Skull", fx.skull()), ("Mandible", fx.mandible())):
        _mesh(stage, f"/Head/Geo/{name}", world_from_skull(vertices, mm_per_unit, up, np.zeros(3)), faces)
    stage.Save()
    return {"offsets": {t: np.asarray(w) + (0.0, 0.0, 20.0) for t, w in placements.items()},
            "mm_per_unit": mm_per_unit, "up": up}


def write_instanced_shot(path: Path, asset: Path, offsets: dict[str, tuple[float, float, float]]) -> None:
    """A shot with one instanceable reference to ``asset`` per name, each translated by its offset (units).

    The shot's translate comes after the asset root's own (``xformOp:translate:shot``).
    """
    src = Usd.Stage.Open(str(asset))
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.GetStageMetersPerUnit(src))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.GetStageUpAxis(src))
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/Shot").GetPrim())
    for name, offset in offsets.items():
        # A typeless def: the prim takes the referenced root's type (a SkelRoot stays a SkelRoot).
        prim = stage.DefinePrim(f"/Shot/{name}")
        prim.GetReferences().AddReference(asset.name)
        UsdGeom.Xformable(prim).AddTranslateOp(opSuffix="shot").Set(Gf.Vec3d(*offset))
        prim.SetInstanceable(True)
    stage.Save()


def skinned_world_points(stage: Usd.Stage, skel_root: str, mesh: str, time: float) -> np.ndarray:
    """``(V, 3)`` world points of a skinned mesh at ``time``, as UsdSkel evaluates them (float64 out)."""
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath(skel_root))
    cache.Populate(root, Usd.TraverseInstanceProxies())
    prim = stage.GetPrimAtPath(mesh)
    skinning = cache.GetSkinningQuery(prim)
    skeleton = UsdSkel.BindingAPI(prim).GetInheritedSkeleton()
    query = cache.GetSkelQuery(skeleton)
    xforms = query.ComputeSkinningTransforms(time)
    mapper = skinning.GetJointMapper()
    if mapper and not mapper.IsNull():
        xforms = mapper.RemapTransforms(xforms)
    points = Vt.Vec3fArray(UsdGeom.Mesh(prim).GetPointsAttr().Get(time))
    assert skinning.ComputeSkinnedPoints(xforms, points, time)
    world = numpy_matrix(UsdGeom.Xformable(skeleton.GetPrim()).ComputeLocalToWorldTransform(time))
    return transform_points(world, np.asarray(points, dtype=np.float64))


def layer_copies_points(layer: Sdf.Layer, mesh_paths: list[str]) -> bool:
    """Whether ``layer`` authors ``points`` on any of the asset's meshes (a copy of its geometry)."""
    for path in mesh_paths:
        spec = layer.GetPrimAtPath(path)
        if spec is not None and "points" in spec.attributes:
            return True
    return False
