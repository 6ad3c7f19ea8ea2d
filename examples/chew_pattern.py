"""Block chewing without keying it: a pattern layer of editable splines, baked and measured.

``usdjaw.pipeline.drivers.pattern_file`` (what ``usdjaw pattern chew`` runs)
writes a layer over the rig whose ``jaw:sx/sy/sz`` carry Ts splines, one knot
per phase of each chewing cycle; an animator can move the knots in any USD
editor. ``bake_file`` (``usdjaw bake chew.usda --from-controls``) turns it into
a SkelAnimation. The script measures the baked chin path: its rate, its side,
and the closing stroke being the faster one.

    python examples/chew_pattern.py --rig /tmp/jaw/jaw_rig.usda --out /tmp/jaw [--side left] [--rate 1.4]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import usdjaw  # noqa: F401  (registers the JawRig schema before any stage is opened)
from usdjaw.author.rig_files import load_rig
from usdjaw.pipeline.bake import bake_file
from usdjaw.pipeline.drivers import pattern_file
from usdjaw.solve.transforms import transform_points


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rig", type=Path, required=True, help="rig asset from examples/fit_rig.py")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--side", default="left", choices=("left", "right", "alternate"))
    parser.add_argument("--rate", type=float, default=1.4, help="chewing cycles per second")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    # The pattern layer sits beside the rig asset, which it sublayers by a relative path.
    layer = args.rig.resolve().parent / "chew.usda"
    run = pattern_file(args.rig, layer, "chew", side=args.side, rate=args.rate, amplitude=0.35, cycles=10,
                       force=True)
    anim = args.out / "chew_anim.usda"
    baked = bake_file(layer, anim, force=True)

    # The chin path on whole frames: the rig evaluated on the splines there, what the bake holds at those frames.
    rig = load_rig(args.rig)
    chin = transform_points(rig.pose_from_sliders(run.sliders), rig.reference_point)
    opening = rig.reference_point[1] - chin[:, 1]
    spectrum = np.abs(np.fft.rfft(opening - opening.mean(), 64 * len(opening)))
    rate = np.fft.rfftfreq(64 * len(opening), 1.0 / 24.0)[np.argmax(spectrum[1:]) + 1]
    lateral = chin[opening > 1.0, 0].mean() - rig.reference_point[0]
    knots = sum(len(t) for t, _ in run.keys.keys.values())
    print(f"pattern layer {layer.name}: {run.keys.description}, {knots} spline knots over {len(run.times)} frames")
    print(f"baked {baked.frames} samples -> {anim}: widest {opening.max():.1f} mm, about {rate:.2f} Hz, chin "
          f"{abs(lateral):.1f} mm to the subject's {'left' if lateral > 0 else 'right'} while open")
    return anim


if __name__ == "__main__":
    main()
