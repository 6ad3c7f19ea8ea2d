"""Convert a shot animated on a traditional jaw joint (hinge plus slide) to the empirical rig.

Before usdjaw, the shot's jaw was a joint that rotates about the condyle axis
and slides forward a little as it opens. Such a joint can open wider than a
real jaw or swing it along paths the condyles cannot follow.
``usdjaw.pipeline.legacy.convert_file`` (what ``usdjaw convert SHOT.usda
--from-joint skull/jaw --rig RIG -o OUT`` runs) follows the chin point of the
old joint, projects it onto the rig's envelope where it left it, and bakes the
rig's pose for it, reporting how far each frame moved.

    python examples/convert_legacy.py --rig /tmp/jaw/jaw_rig.usda --out /tmp/jaw/legacy
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdSkel, Vt

import usdjaw  # noqa: F401  (registers the JawRig schema before any stage is opened)
from usdjaw.author.bake import define_skel_animation
from usdjaw.author.convert import gf_matrix_array
from usdjaw.author.rig_files import load_rig
from usdjaw.author.stage import create_layer, write_layer
from usdjaw.pipeline.legacy import convert_file
from usdjaw.solve.rotations import matrix_from_axis_angle


def hinge_shot(rig, path: Path, frames: int = 96) -> Path:
    """The old rig's shot: a hinge about the jaw frame's x axis, opening to 34 degrees and back twice,
    sliding up to 5 mm forward as it opens (the usual hinge-plus-slide setup)."""
    c = rig.frame
    t = np.linspace(0, 1, frames)
    opening = 0.5 - 0.5 * np.cos(4 * np.pi * t)
    local = np.tile(np.eye(4), (frames, 2, 1, 1))
    for i, amount in enumerate(opening):
        joint = np.eye(4)
        # Opening turns the chin down: about +x for this frame (its z points to the chin, y up).
        joint[:3, :3] = matrix_from_axis_angle(np.array([1.0, 0.0, 0.0]), np.radians(34.0) * amount)
        joint[:3, 3] = [0.0, 0.0, 5.0 * amount]
        local[i, 1] = c @ joint  # the jaw joint's local transform: rest C, then the hinge in the joint's frame
    layer = create_layer("Shot", "a jaw animated on a hinge-plus-slide joint (examples/convert_legacy.py)")
    stage = Usd.Stage.Open(layer)
    skel = UsdSkel.Skeleton.Define(stage, "/Shot/Skeleton")
    skel.CreateJointsAttr(Vt.TokenArray(["skull", "skull/jaw"]))
    skel.CreateRestTransformsAttr(gf_matrix_array(np.stack([np.eye(4), c])))
    skel.CreateBindTransformsAttr(gf_matrix_array(np.stack([np.eye(4), c])))
    define_skel_animation(layer, Sdf.Path("/Shot/HingeAnimation"), ["skull", "skull/jaw"],
                          np.arange(frames, dtype=np.float64), local)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets(["/Shot/HingeAnimation"])
    return write_layer(layer, path, force=True)


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rig", type=Path, required=True, help="rig asset from examples/fit_rig.py")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    rig = load_rig(args.rig)
    shot = hinge_shot(rig, args.out / "hinge_shot.usda")
    run = convert_file(shot, "skull/jaw", args.rig, args.out / "converted_anim.usda",
                       report=args.out / "convert_report.json", force=True)
    s = run.summary()
    print(f"converted {s['frames']} frames of {shot.name} -> {run.path.name}: moved mean "
          f"{s['moved_mm']['mean']:.2f} mm, p95 {s['moved_mm']['p95']:.2f} mm")
    print(f"impossible frames (chin outside the envelope): {s['outside_envelope']['count']}, moved up to "
          f"{s['outside_envelope']['chin_moved_mm_max']:.1f} mm onto it; details in {run.report.name}")
    return run.path


if __name__ == "__main__":
    main()
