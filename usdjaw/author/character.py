"""The character asset: a UsdSkel skeleton, the rigidly bound skull and mandible, and the JawRig.

Layout (docs/usd-layout.md#character-layout), all in skull space, mm::

    /Character                SkelRoot, kind = component, the defaultPrim
        Skeleton              joints ["skull", "skull/jaw"]; rest = bind = [I, C]
        Skull                 Mesh bound to joint 0 (skull)
        Mandible              Mesh bound to joint 1 (skull/jaw)
        Rig                   JawRig -> Skeleton, joint "skull/jaw", -> Mandible
            Envelope          BasisCurves, purpose guide: the sheets' rows and corner columns
            Centers           Points, purpose guide: the RBF centres
            Bijectivity       Points, purpose guide, optional: primvars:jaw:bijectivity

The skull joint's rest transform is the identity, so skeleton space is skull
space and the jaw joint's rest (local) and bind (skeleton-space) transforms
are both the jaw frame C. Each mesh is bound rigidly to one joint: constant
``primvars:skel:jointIndices`` / ``jointWeights`` of element size 1 and an
identity ``geomBindTransform``. Skinning a mandible vertex V with the jaw
joint at ``J_t C`` then gives ``(J_t C) C^-1 V = J_t V``: the SkelAnimation of
:mod:`usdjaw.author.bake` poses the mandible exactly as the jaw poses ``J_t``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike
from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdSkel, Vt

from usdjaw.author.convert import gf_matrix_array, vec3f_array
from usdjaw.author.rig_prim import DEFAULT_JOINT, RigData, define_jaw_rig
from usdjaw.author.stage import DEFAULT_FPS, create_stage, write_layer
from usdjaw.errors import InputError, MeshError
from usdjaw.io.atomic import check_outputs

__all__ = [
    "ROOT_NAME",
    "SKELETON_PATH",
    "SKULL_PATH",
    "MANDIBLE_PATH",
    "RIG_PATH",
    "JOINTS",
    "define_skeleton",
    "define_mesh",
    "bind_rigid",
    "define_rig_guides",
    "write_character",
]

ROOT_NAME = "Character"
_ROOT = Sdf.Path.absoluteRootPath.AppendChild(ROOT_NAME)
SKELETON_PATH = _ROOT.AppendChild("Skeleton")
SKULL_PATH = _ROOT.AppendChild("Skull")
MANDIBLE_PATH = _ROOT.AppendChild("Mandible")
RIG_PATH = _ROOT.AppendChild("Rig")

#: Joint paths of the skeleton: the skull (root) and the jaw under it.
JOINTS = ("skull", DEFAULT_JOINT)

# Guide display sizes (mm): thin enough not to hide the meshes, thick enough to see.
_CURVE_WIDTH = 0.2
_POINT_WIDTH = 0.8
_POSTERIOR_COLOR = Gf.Vec3f(0.2, 0.45, 1.0)
_ANTERIOR_COLOR = Gf.Vec3f(1.0, 0.55, 0.1)
_CENTER_COLOR = Gf.Vec3f(0.1, 0.8, 0.3)


def define_skeleton(stage: Usd.Stage, path: Sdf.Path | str, frame: ArrayLike) -> UsdSkel.Skeleton:
    """Define the two-joint skeleton: skull (identity) and jaw (rest = bind = ``frame``, C)."""
    transforms = gf_matrix_array(np.stack([np.eye(4), np.asarray(frame, dtype=np.float64)]))
    skeleton = UsdSkel.Skeleton.Define(stage, Sdf.Path(str(path)))
    skeleton.CreateJointsAttr(Vt.TokenArray(list(JOINTS)))
    skeleton.CreateRestTransformsAttr(transforms)
    # Bind transforms are skeleton-space; with an identity skull joint they equal the rest transforms.
    skeleton.CreateBindTransformsAttr(transforms)
    return skeleton


def _check_mesh(vertices: ArrayLike, faces: ArrayLike, name: str) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0 or not np.isfinite(v).all():
        raise MeshError(f"{name} vertices must be a finite (V, 3) array with V >= 1, got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] < 3 or len(f) == 0 or f.dtype.kind not in "iu":
        raise MeshError(f"{name} faces must be an integer (F, k) array with k >= 3, got shape {f.shape} ({f.dtype})")
    if f.min() < 0 or f.max() >= len(v):
        raise MeshError(f"{name} faces index vertices outside 0..{len(v) - 1}")
    return v, f


def _set_extent(boundable: UsdGeom.Boundable, points: np.ndarray, width: float = 0.0) -> None:
    """Author the rest extent: the points' bounding box grown by half the (constant) width."""
    lo, hi = points.min(axis=0) - width / 2, points.max(axis=0) + width / 2
    boundable.CreateExtentAttr(vec3f_array(np.stack([lo, hi])))


def define_mesh(stage: Usd.Stage, path: Sdf.Path | str, vertices: ArrayLike, faces: ArrayLike) -> UsdGeom.Mesh:
    """Define a polygonal (not subdivided) Mesh from ``(V, 3)`` vertices and ``(F, k)`` faces."""
    v, f = _check_mesh(vertices, faces, str(path))
    mesh = UsdGeom.Mesh.Define(stage, Sdf.Path(str(path)))
    mesh.CreatePointsAttr(vec3f_array(v))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(f), f.shape[1], dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(f.astype(np.int32).reshape(-1)))
    # Scanned bone is a polygon mesh; USD's fallback would render it as a Catmull-Clark limit surface.
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    _set_extent(mesh, v)
    return mesh


def bind_rigid(prim: Usd.Prim, skeleton: UsdSkel.Skeleton, joint_index: int) -> UsdSkel.BindingAPI:
    """Bind ``prim`` rigidly to one joint of ``skeleton`` (constant influence, identity geomBindTransform)."""
    joints = skeleton.GetJointsAttr().Get()
    if not 0 <= joint_index < len(joints):
        raise InputError(f"joint index {joint_index} is outside the skeleton's {len(joints)} joints")
    binding = UsdSkel.BindingAPI.Apply(prim)
    binding.CreateSkeletonRel().SetTargets([skeleton.GetPath()])
    binding.CreateJointIndicesPrimvar(True, 1).Set(Vt.IntArray([joint_index]))
    binding.CreateJointWeightsPrimvar(True, 1).Set(Vt.FloatArray([1.0]))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
    return binding


def _envelope_curves(data: RigData) -> tuple[np.ndarray, np.ndarray, list[Gf.Vec3f]]:
    """Polylines of the guide: per sheet (posterior, anterior) its rows but the
    collapsed last one, and its first and last columns (the corner curves)."""
    curves, colors = [], []
    for sheet, color in ((data.posterior, _POSTERIOR_COLOR), (data.anterior, _ANTERIOR_COLOR)):
        lines = [*sheet[:-1], sheet[:, 0], sheet[:, -1]]
        curves += lines
        colors += [color] * len(lines)
    counts = np.array([len(c) for c in curves], dtype=np.int32)
    return np.concatenate(curves), counts, colors


def _guide(prim: UsdGeom.Imageable) -> None:
    prim.CreatePurposeAttr(UsdGeom.Tokens.guide)


def _ramp(values: np.ndarray) -> np.ndarray:
    """Blue (0) to red (the largest value): bijective poses blue, ambiguous ones red (paper Fig. 10)."""
    top = float(values.max())
    u = values / top if top > 0 else np.zeros_like(values)
    return np.stack([u, 0.2 * np.ones_like(u), 1.0 - u], axis=1)


def define_rig_guides(
    stage: Usd.Stage,
    rig_path: Sdf.Path | str,
    data: RigData,
    bijectivity: tuple[ArrayLike, ArrayLike] | None = None,
) -> None:
    """Define the usdview guides under the rig: envelope curves, RBF centres, bijectivity points.

    Parameters
    ----------
    stage : Usd.Stage
    rig_path : Sdf.Path or str
    data : RigData
    bijectivity : (points, values), optional
        Chin points ``(M, 3)`` (mm) and their bijectivity measure ``d_i``
        ``(M,)`` (paper Eq. 15); written as ``primvars:jaw:bijectivity`` with a
        blue-to-red ``displayColor``.
    """
    rig_path = Sdf.Path(str(rig_path))
    points, counts, colors = _envelope_curves(data)
    curves = UsdGeom.BasisCurves.Define(stage, rig_path.AppendChild("Envelope"))
    curves.CreateTypeAttr(UsdGeom.Tokens.linear)
    curves.CreatePointsAttr(vec3f_array(points))
    curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(counts))
    curves.CreateWidthsAttr(Vt.FloatArray([_CURVE_WIDTH]))
    curves.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    curves.CreateDisplayColorPrimvar(UsdGeom.Tokens.uniform).Set(Vt.Vec3fArray(colors))
    _guide(curves)
    _set_extent(curves, points, _CURVE_WIDTH)

    centers = UsdGeom.Points.Define(stage, rig_path.AppendChild("Centers"))
    centers.CreatePointsAttr(vec3f_array(data.centers))
    centers.CreateWidthsAttr(Vt.FloatArray([_POINT_WIDTH]))
    centers.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    centers.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(Vt.Vec3fArray([_CENTER_COLOR]))
    _guide(centers)
    _set_extent(centers, data.centers, _POINT_WIDTH)

    if bijectivity is None:
        return
    where = np.asarray(bijectivity[0], dtype=np.float64)
    values = np.asarray(bijectivity[1], dtype=np.float64)
    if where.ndim != 2 or where.shape[1] != 3 or values.shape != (len(where),):
        raise InputError(f"bijectivity needs points (M, 3) and values (M,), got {where.shape} and {values.shape}")
    if not (np.isfinite(where).all() and np.isfinite(values).all()) or np.any(values < 0):
        raise InputError("bijectivity points and values must be finite, the values >= 0")
    samples = UsdGeom.Points.Define(stage, rig_path.AppendChild("Bijectivity"))
    samples.CreatePointsAttr(vec3f_array(where))
    samples.CreateWidthsAttr(Vt.FloatArray([_POINT_WIDTH / 2]))
    samples.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    UsdGeom.PrimvarsAPI(samples.GetPrim()).CreatePrimvar(
        "jaw:bijectivity", Sdf.ValueTypeNames.DoubleArray, UsdGeom.Tokens.vertex
    ).Set(Vt.DoubleArray.FromNumpy(values))
    samples.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex).Set(vec3f_array(_ramp(values)))
    _guide(samples)
    _set_extent(samples, where, _POINT_WIDTH / 2)


def write_character(
    path: os.PathLike | str,
    vertices_mandible: ArrayLike | None,
    faces_mandible: ArrayLike | None,
    vertices_skull: ArrayLike | None,
    faces_skull: ArrayLike | None,
    rig: RigData,
    bijectivity: tuple[ArrayLike, ArrayLike] | None = None,
    fps: float = DEFAULT_FPS,
    force: bool = False,
    comment: str | None = None,
) -> Path:
    """Write the character asset (module docstring) to ``path``.

    Parameters
    ----------
    path : path-like
        Output ``.usda`` (or ``.usdc``); refused when it exists unless ``force``.
    vertices_mandible, faces_mandible : array-like, (V, 3) and (F, k), or None
        Mandible mesh, neutral pose, skull space, mm; None writes the rig and
        its skeleton alone (a standalone rig, e.g. retargeted without a character).
    vertices_skull, faces_skull : array-like, (V, 3) and (F, k), or None
        Skull (maxilla) mesh, skull space, mm; None leaves the skull out.
    rig : RigData
    bijectivity : (points (M, 3), values (M,)), optional
        See :func:`define_rig_guides`.
    fps : float
        ``timeCodesPerSecond`` of the asset (that of the capture).
    force : bool
        Overwrite an existing ``path``.
    comment : str, optional
        Layer comment (what made it); a description of the contents by default.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    MeshError, InputError, OutputExistsError
    """
    check_outputs([path], force)
    if comment is None:
        ny, nx = rig.resolution
        comment = (
            f"usdjaw character: skull and mandible bound to a UsdSkel skeleton, and a JawRig "
            f"({len(rig.centers)} RBF centres, {ny}x{nx} envelope grid)"
        )
    stage = create_stage(ROOT_NAME, comment, fps)
    root = UsdSkel.Root.Define(stage, _ROOT)
    Usd.ModelAPI(root).SetKind(Kind.Tokens.component)
    skeleton = define_skeleton(stage, SKELETON_PATH, rig.frame)
    if vertices_skull is not None:
        skull = define_mesh(stage, SKULL_PATH, vertices_skull, faces_skull)
        bind_rigid(skull.GetPrim(), skeleton, JOINTS.index("skull"))
    mandible_path = None
    if vertices_mandible is not None:
        mandible = define_mesh(stage, MANDIBLE_PATH, vertices_mandible, faces_mandible)
        bind_rigid(mandible.GetPrim(), skeleton, JOINTS.index(DEFAULT_JOINT))
        mandible_path = MANDIBLE_PATH
    define_jaw_rig(stage, RIG_PATH, rig, skeleton_path=SKELETON_PATH, joint=DEFAULT_JOINT, mandible_path=mandible_path)
    define_rig_guides(stage, RIG_PATH, rig, bijectivity)
    return write_layer(stage.GetRootLayer(), path, force=force)
