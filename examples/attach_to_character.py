"""Drive a character made in a DCC (its own armature and skinned meshes) with a fitted rig, by reference.

``usdjaw.pipeline.attach.attach_file`` (what ``usdjaw attach`` runs) writes a
layer over the character that adds a JawRig driving the character's own jaw
joint, in the character's units and up axis; the character's file is only
read and none of its geometry is copied. The layer then bakes like any rig
(``usdjaw bake``), and the skinned mandible is read back through UsdSkel, as a
renderer would, to show the jaw opening.

    python examples/attach_to_character.py --rig /tmp/jaw/jaw_rig.usda --character head.usd --out /tmp/jaw
"""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

import numpy as np

import usdjaw  # noqa: F401  (registers the JawRig schema before any stage is opened)
from pxr import Usd, UsdGeom, UsdSkel, Vt

from usdjaw.pipeline.attach import attach_file
from usdjaw.pipeline.bake import bake_file


def skinned_mandible(stage: Usd.Stage, mandible: str, frame: float) -> np.ndarray:
    """World points of the skinned mandible at ``frame``, as UsdSkel computes them."""
    prim = stage.GetPrimAtPath(mandible)
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root.Find(prim), Usd.TraverseInstanceProxies())
    skeleton = UsdSkel.BindingAPI(prim).GetInheritedSkeleton()
    skinning, query = cache.GetSkinningQuery(prim), cache.GetSkelQuery(skeleton)
    points = Vt.Vec3fArray(UsdGeom.Mesh(prim).GetPointsAttr().Get())
    skinning.ComputeSkinnedPoints(query.ComputeSkinningTransforms(frame), points, frame)
    world = np.array(UsdGeom.Xformable(skeleton.GetPrim()).ComputeLocalToWorldTransform(frame)).T
    return np.asarray(points, dtype=np.float64) @ world[:3, :3].T + world[:3, 3]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rig", type=Path, required=True, help="a fitted rig (e.g. from examples/fit_rig.py)")
    parser.add_argument("--character", type=Path, required=True, help="the character asset (.usd from a DCC)")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    before = hashlib.sha256(args.character.read_bytes()).hexdigest()

    attached = attach_file(args.rig, args.character, args.out / "jaw_over_character.usda", force=True)
    print(f"attached: the rig drives joint {attached.joint!r} of {attached.skeleton_path}; "
          f"{attached.space.meters_per_unit:g} m per unit, {attached.space.up_axis} up; "
          f"chin {attached.chin_offset_mm:.2f} mm from the mandible")

    # Open wide and close over two seconds at 24 fps, drifting forward.
    frames = np.arange(1, 49)
    opening = np.sin(np.pi * (frames - 1) / 47) ** 2
    curves = args.out / "open_close.csv"
    curves.write_text("frame,sx,sy,sz\n" + "".join(f"{f},0.5,{y:.6f},{0.3 * y:.6f}\n"
                                                  for f, y in zip(frames.tolist(), opening.tolist())))
    baked = bake_file(attached.path, args.out / "anim.usda", curves=curves, kind="sliders", force=True)
    print(f"baked {baked.frames} frames -> {baked.path}")

    stage = Usd.Stage.Open(str(baked.path))
    rest, wide = skinned_mandible(stage, attached.mandible_path, 1), skinned_mandible(stage, attached.mandible_path, 24)
    travel_mm = float(np.linalg.norm(wide - rest, axis=1).max()) * attached.space.mm_per_unit
    print(f"widest opening moves the mandible up to {travel_mm:.1f} mm (UsdSkel's skinning)")
    unchanged = hashlib.sha256(args.character.read_bytes()).hexdigest() == before
    print(f"character file unchanged: {unchanged}")


if __name__ == "__main__":
    main()
