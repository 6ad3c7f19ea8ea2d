"""Animate the jaw with spline curves on the rig's sliders and bake them, no CSV involved.

An animator's layer holds only the curves (Ts splines on ``jaw:sx``,
``jaw:sy``, ``jaw:sz``) over the rig asset; ``usdjaw.pipeline.bake.bake_file``
(what ``usdjaw bake --from-controls`` runs) turns it into a SkelAnimation
layer over it, and the curves stay the source of truth. The skinned mandible
is then read back through UsdSkel, as a renderer would.

    python examples/bake_curves.py --rig /tmp/jaw/jaw_rig.usda --out /tmp/jaw
"""

from __future__ import annotations

import argparse
from pathlib import Path

import usdjaw  # noqa: F401  (registers the JawRig schema before any stage is opened)
from pxr import Ts, Usd, UsdSkel

from usdjaw.author.stage import create_layer, write_layer
from usdjaw.pipeline.bake import bake_file

# (frame, value) keys: open wide and close, drifting to the left and forward.
KEYS = {
    "jaw:sx": [(1, 0.5), (24, 0.3), (48, 0.5)],
    "jaw:sy": [(1, 0.0), (24, 0.9), (48, 0.0)],
    "jaw:sz": [(1, 0.2), (24, 0.6), (48, 0.2)],
}


def write_curve_layer(rig_asset: Path, path: Path) -> Path:
    # usdjaw's layer metadata (mm, Y up, fps): a bare Sdf layer would say centimetres.
    layer = create_layer("Character", f"jaw curves over {rig_asset.name} (examples/bake_curves.py)")
    # An anonymous layer resolves nothing relative, so compose with the absolute
    # path and store the relative one, which keeps the pair movable.
    layer.subLayerPaths.append(str(rig_asset))
    stage = Usd.Stage.Open(layer)
    rig = stage.GetPrimAtPath("/Character/Rig")
    for name, keys in KEYS.items():
        spline = Ts.Spline("double")
        for frame, value in keys:
            knot = Ts.Knot("double")
            knot.SetTime(frame)
            knot.SetValue(value)
            knot.SetNextInterpolation(Ts.InterpCurve)
            spline.SetKnot(knot)
        rig.GetAttribute(name).SetSpline(spline)
    rig.GetAttribute("jaw:controlMode").Set("sliders")
    layer.subLayerPaths[0] = f"./{rig_asset.name}"
    return write_layer(layer, path, force=True)


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rig", type=Path, required=True, help="rig asset from examples/fit_rig.py")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    # The curve layer sits beside the rig asset so that it can sublayer it by a relative path.
    curves = write_curve_layer(args.rig.resolve(), args.rig.resolve().parent / "curves.usda")
    anim = args.out / "anim.usda"
    bake_file(curves, anim, force=True)  # no curves CSV: the control curves authored on the layer

    stage = Usd.Stage.Open(str(anim))
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath("/Character")), Usd.TraverseInstanceProxies())
    mandible = stage.GetPrimAtPath("/Character/Mandible")
    skel = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/Character/Skeleton")))
    points = mandible.GetAttribute("points").Get(24)
    cache.GetSkinningQuery(mandible).ComputeSkinnedPoints(skel.ComputeSkinningTransforms(24), points, 24)
    lowest = min(p[1] for p in points)
    print(f"baked {anim}; at frame 24 the mandible's lowest point is at y = {lowest:.1f} mm")
    return anim


if __name__ == "__main__":
    main()
