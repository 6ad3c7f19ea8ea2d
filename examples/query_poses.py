"""Query jaw poses from a pipeline script: sliders and chin points in, 4x4 poses out.

    python examples/query_poses.py --rig /tmp/jaw/jaw_rig.usda
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from usdjaw.author.rig_files import load_rig
from usdjaw.solve.transforms import transform_points


def main(argv: list[str] | None = None) -> np.ndarray:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rig", type=Path, required=True)
    args = parser.parse_args(argv)
    rig = load_rig(args.rig)

    # Indirect control: the named corners of the unit cube.
    named = {"retruded closed": (0.5, 0, 0), "protruded": (0.5, 0, 1), "far left": (0, 0, 0.5),
             "far right": (1, 0, 0.5), "widest opening": (0.5, 1, 0.5)}
    poses = rig.pose_from_sliders(np.array(list(named.values()), dtype=float))
    chin = transform_points(poses, rig.reference_point)
    for (name, s), p in zip(named.items(), chin):
        print(f"{name:<16} sliders {s} -> chin {np.round(p, 2)} mm")

    # Direct manipulation: a chin point a user dragged through the upper teeth is projected back.
    dragged = rig.reference_point + np.array([[0.0, 15.0, 2.0]])
    pose, inside = rig.pose_from_chin(dragged)
    print(f"dragged chin {dragged[0]} inside the envelope: {bool(inside[0])}; "
          f"rig puts it at {np.round(transform_points(pose[0], rig.reference_point), 2)}")
    return poses


if __name__ == "__main__":
    main()
