"""Whether a JawRig sits on its mandible: the one placement check shared by ``attach`` and ``validate``.

A rig's data live in its jaw joint's parent space (skull space for usdjaw's
own characters). Its reference (chin) point must then lie on the mandible's
rest surface expressed in that space. This catches what a matrix comparison
cannot: a rig made for another jaw, an asset in metres declared millimetres,
a rig attached with the wrong placement (chin points 150 mm off the mesh).
"""

from __future__ import annotations

import numpy as np
from pxr import Usd, UsdGeom, UsdSkel, Vt

from usdjaw.author.character_meshes import triangles
from usdjaw.author.convert import numpy_matrix
from usdjaw.author.rig_prim import FRAME, JOINT, MANDIBLE, REFERENCE_POINT, SKELETON
from usdjaw.author.skel_asset import jaw_joint_of, mesh_rest_points
from usdjaw.author.stage import millimetres_per_unit
from usdjaw.solve.surface_distance import distances_to_surface
from usdjaw.solve.transforms import transform_points

__all__ = ["PLACEMENT_TOLERANCE_MM", "JOINT_REST_TOLERANCE_MM", "chin_offset_mm", "rig_chin_offset_mm",
           "is_attached", "expected_joint_rest", "record_joint_rest", "joint_rest_offset_mm"]

#: How far the chin (reference) point may lie from the mandible's surface (mm). usdjaw's synthetic
#: chin landmarks sit 0.3 mm off their meshes; a rig for another jaw or placement is centimetres off.
PLACEMENT_TOLERANCE_MM = 5.0


#: How far the jaw joint's rest transform may move from the one the rig was placed on (mm per matrix entry).
JOINT_REST_TOLERANCE_MM = 1e-6

# customData key path of the rest transform a rig was attached to (row-major, column-vector, stage units).
_JOINT_REST_KEY = "usdjaw:jointRest"


def record_joint_rest(rig: Usd.Prim, rest: np.ndarray) -> None:
    """Remember the jaw joint's rest transform ``(4, 4)`` (stage units) the rig was placed on."""
    rig.SetCustomDataByKey(_JOINT_REST_KEY, Vt.DoubleArray.FromNumpy(np.asarray(rest, dtype=np.float64).reshape(-1)))


def is_attached(rig: Usd.Prim) -> bool:
    """Whether the rig drives someone else's skeleton (``usdjaw attach`` recorded the joint's rest)."""
    return rig.GetCustomDataByKey(_JOINT_REST_KEY) is not None


def expected_joint_rest(rig: Usd.Prim) -> np.ndarray:
    """The jaw joint's rest transform the rig's poses assume (stage units): the recorded one of an
    attached rig, else ``jaw:frame`` (usdjaw's own characters, whose jaw joint rests at the frame)."""
    recorded = rig.GetCustomDataByKey(_JOINT_REST_KEY)
    if recorded is not None and len(recorded) == 16:
        return np.asarray(list(recorded), dtype=np.float64).reshape(4, 4)
    return numpy_matrix(rig.GetAttribute(FRAME).Get())


def joint_rest_offset_mm(rig: Usd.Prim, rest: np.ndarray) -> float:
    """Largest difference (mm, per entry) between ``rest`` (stage units) and :func:`expected_joint_rest`."""
    off = np.abs(np.asarray(rest, dtype=np.float64) - expected_joint_rest(rig))
    off[:3, 3] *= millimetres_per_unit(rig.GetStage())
    return float(off.max())


def chin_offset_mm(chin: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> float:
    """Distance (mm) of ``chin (3,)`` from the surface ``vertices (V, 3)``, ``faces (F, 3)`` (same space, mm).

    Exact beyond :data:`PLACEMENT_TOLERANCE_MM` (where it becomes an error message); within it, the
    distance to the faces around the nearest vertices (see
    :func:`usdjaw.solve.surface_distance.distances_to_surface`).
    """
    chin = np.asarray(chin, dtype=np.float64)[None]
    return float(distances_to_surface(chin, vertices, faces, within=PLACEMENT_TOLERANCE_MM)[0])


def rig_chin_offset_mm(rig: Usd.Prim, time: Usd.TimeCode = Usd.TimeCode.Default()) -> float | None:
    """Distance of a JawRig's chin point from its mandible at rest, in the jaw joint's parent space.

    None when the rig has no mandible or skeleton to measure against.

    Raises
    ------
    InputError, MeshError
        When the skeleton, joint or mesh cannot be read.
    """
    stage = rig.GetStage()
    mandibles = rig.GetRelationship(MANDIBLE).GetForwardedTargets()
    skeletons = rig.GetRelationship(SKELETON).GetForwardedTargets()
    if len(mandibles) != 1 or len(skeletons) != 1:
        return None
    mesh, skeleton = stage.GetPrimAtPath(mandibles[0]), UsdSkel.Skeleton(stage.GetPrimAtPath(skeletons[0]))
    if not mesh or not mesh.IsA(UsdGeom.Mesh) or not skeleton:
        return None
    source = stage.GetRootLayer().identifier
    joint = jaw_joint_of(skeleton, str(rig.GetAttribute(JOINT).Get()), source, time)
    mm = millimetres_per_unit(stage)
    to_parent = np.linalg.inv(joint.parent_to_world())
    points = transform_points(to_parent, mesh_rest_points(stage, mesh, source, time)) * mm
    chin = np.asarray(rig.GetAttribute(REFERENCE_POINT).Get(), dtype=np.float64) * mm
    return chin_offset_mm(chin, points, triangles(UsdGeom.Mesh(mesh), f"{source}:{mesh.GetPath()}"))
