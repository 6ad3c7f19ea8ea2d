"""Reading a character usdjaw did not write: its skeleton, jaw joint, meshes and rest placement.

Everything is read through instance proxies, so a character instanced in a
shot is seen as it composes. Placement:

- a skinned mesh's rest is what UsdSkel skins with the skeleton's rest
  transforms (``geomBindTransform``, bind and rest transforms), carried to
  the world by the skeleton's transform at ``time``;
- an unskinned mesh's is its world transform at ``time``.

Points are returned in the asset's world space and units; callers convert
with :class:`usdjaw.author.asset_space.AssetSpace`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from pxr import Usd, UsdGeom, UsdSkel, Vt

from usdjaw.author.convert import numpy_matrix, numpy_matrix_array
from usdjaw.errors import InputError, MeshError

__all__ = [
    "JAW_JOINT_NAMES",
    "JawJoint",
    "all_prims",
    "find_jaw_joint",
    "jaw_joint_of",
    "find_mesh",
    "mesh_rest_points",
    "instance_root",
    "start_time",
]

#: Leaf names (lower case, DCC prefixes such as ``DEF-`` or ``mixamorig:`` removed) taken for a jaw joint.
JAW_JOINT_NAMES = ("jaw", "mandible", "jawbone", "jaw_bone", "lowerjaw", "lower_jaw", "jaw_jnt", "jnt_jaw",
                   "jaw_joint", "c_jawbone", "jaw_c", "c_jaw")

_PREFIX = re.compile(r"^(def[-_]|mch[-_]|org[-_]|mixamorig\d*[:_]|bip\d*[ _]|b_|bn_|j_|jnt_(?=.)|c_(?=jaw))")


def all_prims(stage: Usd.Stage):
    """Every prim of ``stage``, instance proxies included."""
    return stage.Traverse(Usd.TraverseInstanceProxies())


def start_time(stage: Usd.Stage) -> Usd.TimeCode:
    """The asset's start time code, or the default time when it has none authored."""
    if stage.HasAuthoredMetadata("startTimeCode"):
        return Usd.TimeCode(stage.GetStartTimeCode())
    return Usd.TimeCode.Default()


def instance_root(prim: Usd.Prim) -> Usd.Prim | None:
    """The instance prim whose prototype holds ``prim`` (an instance proxy), or None."""
    while prim and prim.IsInstanceProxy():
        prim = prim.GetParent()
    return prim if prim and prim.IsInstance() else None


def _leaf(joint: str) -> str:
    name = joint.rsplit("/", 1)[-1].lower()
    return _PREFIX.sub("", name)


@dataclass
class JawJoint:
    """A skeleton's jaw joint, with its rest transforms (column-vector, stage units).

    Attributes
    ----------
    skeleton : UsdSkel.Skeleton
    joints : list of str
    index : int
        The jaw joint's index in ``joints``.
    parent : int or None
        Its parent joint's index (None for a root joint).
    rest_local : ndarray, shape (4, 4)
        The jaw joint's rest transform, parent-local.
    parent_rest : ndarray, shape (4, 4)
        The parent joint's skeleton-space rest transform (identity without a parent).
    skeleton_to_world : ndarray, shape (4, 4)
        The skeleton's local-to-world transform at the requested time.
    """

    skeleton: UsdSkel.Skeleton
    joints: list[str]
    index: int
    parent: int | None
    rest_local: np.ndarray
    parent_rest: np.ndarray
    skeleton_to_world: np.ndarray

    @property
    def name(self) -> str:
        return self.joints[self.index]

    def parent_to_world(self) -> np.ndarray:
        """``(4, 4)``: the parent joint's rest space to world."""
        return self.skeleton_to_world @ self.parent_rest


def _skeletons(stage: Usd.Stage) -> list[UsdSkel.Skeleton]:
    return [UsdSkel.Skeleton(p) for p in all_prims(stage) if p.IsA(UsdSkel.Skeleton)]


def _pick_joint(joints: list[str], given: str | None, where: str) -> int | None:
    if given is not None:
        for i, joint in enumerate(joints):
            if joint == given or joint.rsplit("/", 1)[-1] == given:
                return i
        return None
    exact = [i for i, j in enumerate(joints) if _leaf(j) in JAW_JOINT_NAMES]
    if len(exact) == 1:
        return exact[0]
    if len(exact) > 1:
        raise InputError(f"{where}: several joints could be the jaw ({', '.join(joints[i] for i in exact)}); "
                         "name one with --jaw-joint")
    return None


def find_jaw_joint(stage: Usd.Stage, source: str, given: str | None = None,
                   time: Usd.TimeCode = Usd.TimeCode.Default()) -> JawJoint | None:
    """The jaw joint of the asset's skeleton: ``given`` (a joint path or name, or ``SKELETON_PATH:JOINT``),
    else the one joint with a common jaw name (:data:`JAW_JOINT_NAMES`).

    Returns None when the asset has no Skeleton (and nothing was given).

    Raises
    ------
    InputError
        When ``given`` names no joint, no joint has a jaw-like name, several
        could be the jaw, or the skeleton's rest transforms are missing;
        the message lists the joints.
    """
    skeletons = _skeletons(stage)
    if given is not None and given.startswith("/") and ":" in given:
        # SKELETON_PATH:JOINT picks one skeleton, e.g. one instance of a character in a shot.
        where, given = given.split(":", 1)
        skeletons = [s for s in skeletons if str(s.GetPath()) == where]
        if not skeletons:
            raise InputError(f"{source}: no Skeleton at {where}; the skeletons are "
                             f"{', '.join(str(s.GetPath()) for s in _skeletons(stage)) or 'none'}")
    if not skeletons:
        if given is not None:
            raise InputError(f"{source}: has no Skeleton, so there is no joint {given!r}; leave --jaw-joint out "
                             "and usdjaw adds a skeleton for the mandible")
        return None
    found = []
    for skeleton in skeletons:
        joints = [str(j) for j in skeleton.GetJointsAttr().Get() or []]
        index = _pick_joint(joints, given, f"{source}:{skeleton.GetPath()}")
        if index is not None:
            found.append((skeleton, joints, index))
    if not found:
        listed = "; ".join(f"{s.GetPath()}: {', '.join(s.GetJointsAttr().Get() or []) or 'no joints'}"
                           for s in skeletons)
        what = f"no joint {given!r}" if given else "no joint named like a jaw (jaw, mandible, ...)"
        raise InputError(f"{source}: {what}; the joints are {listed}; name the jaw joint with --jaw-joint")
    if len(found) > 1:
        listed = ", ".join(f"{s.GetPath()}:{j[i]}" for s, j, i in found)
        raise InputError(f"{source}: several skeletons have a jaw joint ({listed}); name one with --jaw-joint "
                         "SKELETON_PATH:JOINT")
    skeleton, joints, index = found[0]
    return jaw_joint_of(skeleton, joints[index], source, time)


def jaw_joint_of(skeleton: UsdSkel.Skeleton, joint: str, source: str,
                 time: Usd.TimeCode = Usd.TimeCode.Default()) -> JawJoint:
    """The :class:`JawJoint` record of ``joint`` (a path in ``skeleton``'s joints).

    Raises
    ------
    InputError
        When the joint is not in the skeleton or its rest transforms are missing.
    """
    joints = [str(j) for j in skeleton.GetJointsAttr().Get() or []]
    if joint not in joints:
        raise InputError(f"{source}:{skeleton.GetPath()}: no joint {joint!r}; its joints are {', '.join(joints)}")
    index = joints.index(joint)
    rest = skeleton.GetRestTransformsAttr().Get()
    if rest is None or len(rest) != len(joints):
        raise InputError(f"{source}:{skeleton.GetPath()}: restTransforms has {0 if rest is None else len(rest)} "
                         f"entries for {len(joints)} joints; UsdSkel needs one per joint")
    local = numpy_matrix_array(rest)
    parents = list(UsdSkel.Topology(joints).GetParentIndices())
    parent = parents[index] if parents[index] >= 0 else None
    parent_rest = np.eye(4)
    chain = parent
    while chain is not None:
        parent_rest = local[chain] @ parent_rest
        chain = parents[chain] if parents[chain] >= 0 else None
    world = numpy_matrix(UsdGeom.Xformable(skeleton.GetPrim()).ComputeLocalToWorldTransform(time))
    return JawJoint(skeleton, joints, index, parent, local[index], parent_rest, world)


def find_mesh(stage: Usd.Stage, source: str, given: str | None, names: tuple[str, ...], what: str,
              joint: JawJoint | None = None, exclude: Usd.Prim | None = None,
              required: bool = True) -> Usd.Prim | None:
    """The Mesh at ``given``, else the one skinned mostly to ``joint``, else the one named like ``names``.

    Raises
    ------
    MeshError
        When ``given`` is not a Mesh, or (``required``) no single Mesh can be told apart.
    """
    if given is not None:
        prim = stage.GetPrimAtPath(given)
        if not prim or not prim.IsA(UsdGeom.Mesh):
            kind = f"a {prim.GetTypeName() or 'typeless prim'}" if prim else "no prim"
            raise MeshError(f"{source}: {given} is {kind}, not a Mesh; give the {what}'s Mesh prim path")
        return prim
    meshes = [p for p in all_prims(stage) if p.IsA(UsdGeom.Mesh) and p != exclude]
    if joint is not None:
        skinned = [p for p in meshes if _dominant_joint(p) == joint.index
                   and _bound_skeleton(p) == joint.skeleton.GetPath()]
        if len(skinned) == 1:
            return skinned[0]
    named = [p for p in meshes if any(n in p.GetName().lower() for n in names)]
    if len(named) == 1:
        return named[0]
    if not required:
        return None
    listed = ", ".join(str(p.GetPath()) for p in (named or meshes)) or "none"
    raise MeshError(f"{source}: cannot tell which Mesh is the {what} (candidates: {listed}); give it with "
                    f"--{what}-prim")


def _bound_skeleton(prim: Usd.Prim):
    binding = UsdSkel.BindingAPI(prim)
    targets = binding.GetSkeletonRel().GetTargets() if binding.GetSkeletonRel() else []
    if targets:
        return targets[0]
    parent = prim.GetParent()
    return _bound_skeleton(parent) if parent and not parent.IsPseudoRoot() else None


def _dominant_joint(prim: Usd.Prim) -> int | None:
    """The joint carrying most of a mesh's skin weight, or None when it is not skinned."""
    binding = UsdSkel.BindingAPI(prim)
    indices, weights = binding.GetJointIndicesPrimvar(), binding.GetJointWeightsPrimvar()
    if not (indices and weights and indices.HasAuthoredValue() and weights.HasAuthoredValue()):
        return None
    i = np.asarray(indices.Get(), dtype=np.intp)
    w = np.asarray(weights.Get(), dtype=np.float64)
    if i.size == 0 or i.shape != w.shape or i.min() < 0:
        return None
    return int(np.argmax(np.bincount(i, weights=w)))


def mesh_rest_points(stage: Usd.Stage, prim: Usd.Prim, source: str,
                     time: Usd.TimeCode = Usd.TimeCode.Default()) -> np.ndarray:
    """``(V, 3)`` rest points of a Mesh in world space, stage units (module docstring).

    Raises
    ------
    MeshError
        When the mesh has no finite points or UsdSkel cannot skin it.
    """
    where = f"{source}:{prim.GetPath()}"
    mesh = UsdGeom.Mesh(prim)
    points = mesh.GetPointsAttr().Get(time)
    if points is None or len(points) < 3:
        raise MeshError(f"{where}: the mesh has no points")
    skeleton_path = _bound_skeleton(prim) if _dominant_joint(prim) is not None else None
    if skeleton_path is None:
        out = np.asarray(points, dtype=np.float64)
        world = numpy_matrix(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time))
        out = out @ world[:3, :3].T + world[:3, 3]
    else:
        out = _skinned_rest(stage, prim, skeleton_path, points, where, time)
    if not np.isfinite(out).all():
        raise MeshError(f"{where}: the mesh has NaN or infinite points")
    return out


def _rigid_joint(prim: Usd.Prim) -> int | None:
    """The one joint a mesh is bound to with full weight everywhere (usdjaw's and many DCCs' rigid
    bindings), in the skeleton's joint order; None when the skinning blends joints or maps joint order."""
    binding = UsdSkel.BindingAPI(prim)
    if binding.GetJointsAttr() and binding.GetJointsAttr().HasAuthoredValue():
        return None  # a per-mesh joint order: leave the mapping to UsdSkel
    indices, weights = binding.GetJointIndicesPrimvar(), binding.GetJointWeightsPrimvar()
    i = np.asarray(indices.Get(), dtype=np.intp)
    w = np.asarray(weights.Get(), dtype=np.float64)
    if i.size == 0 or i.shape != w.shape:
        return None
    size = max(indices.GetElementSize(), 1)
    i, w = i.reshape(-1, size), w.reshape(-1, size)
    top = np.argmax(w, axis=1)
    joint = i[np.arange(len(i)), top]
    if (joint != joint[0]).any() or np.abs(w[np.arange(len(w)), top] - 1.0).max() > 1e-6:
        return None
    return int(joint[0])


def _skinned_rest(stage, prim, skeleton_path, points, where, time) -> np.ndarray:
    skeleton = UsdSkel.Skeleton(stage.GetPrimAtPath(skeleton_path))
    joint = _rigid_joint(prim)
    if skeleton and joint is not None:
        # Rigid binding: UsdSkel's linear blend skinning reduces to one matrix, applied in float64
        # (3x faster than ComputeSkinnedPoints on a 700k-vertex mandible, and exact).
        joints = [str(j) for j in skeleton.GetJointsAttr().Get() or []]
        bind = skeleton.GetBindTransformsAttr().Get()
        if 0 <= joint < len(joints) and bind is not None and len(bind) == len(joints):
            record = jaw_joint_of(skeleton, joints[joint], where, time)
            geom = UsdSkel.BindingAPI(prim).GetGeomBindTransformAttr()
            g = numpy_matrix(geom.Get()) if geom and geom.HasAuthoredValue() else np.eye(4)
            rest = record.parent_rest @ record.rest_local
            m = record.skeleton_to_world @ rest @ np.linalg.inv(numpy_matrix(bind[joint])) @ g
            out = np.asarray(points, dtype=np.float64)
            return out @ m[:3, :3].T + m[:3, 3]
    root = UsdSkel.Root.Find(prim)
    if not skeleton or not root:
        raise MeshError(f"{where}: skinned to {skeleton_path}, which is not a Skeleton under the mesh's SkelRoot")
    cache = UsdSkel.Cache()
    cache.Populate(root, Usd.TraverseInstanceProxies())
    skel_query = cache.GetSkelQuery(skeleton)
    skinning = cache.GetSkinningQuery(prim)
    if not skel_query or not skinning:
        raise MeshError(f"{where}: UsdSkel cannot skin the mesh (check its joint indices, weights and skeleton)")
    rest = skel_query.ComputeJointSkelTransforms(time, True)
    bind = skel_query.GetSkeleton().GetBindTransformsAttr().Get()
    if bind is None or len(bind) != len(rest):
        raise MeshError(f"{where}: skeleton {skeleton_path} has no bind transform per joint")
    # Row-vector Gf: a point goes through the inverse bind, then the rest joint transform.
    xforms = Vt.Matrix4dArray([b.GetInverse() * r for b, r in zip(bind, rest)])
    mapper = skinning.GetJointMapper()
    if mapper and not mapper.IsNull():
        xforms = mapper.RemapTransforms(xforms)
    skinned = Vt.Vec3fArray(points)
    if not skinning.ComputeSkinnedPoints(xforms, skinned, time):
        raise MeshError(f"{where}: UsdSkel could not skin the mesh at rest")
    world = numpy_matrix(UsdGeom.Xformable(skeleton.GetPrim()).ComputeLocalToWorldTransform(time))
    out = np.asarray(skinned, dtype=np.float64)
    return out @ world[:3, :3].T + world[:3, 3]
