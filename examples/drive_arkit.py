"""Drive the jaw from a face-capture take: Live Link Face CSV -> calibrated sliders -> SkelAnimation.

A phone records ARKit blend-shape curves; ``JawOpen``, ``JawForward``,
``JawLeft`` and ``JawRight`` respond monotonically but not linearly to the real
jaw. A range-of-motion take (rest, then each movement once to its extreme at a
steady pace) calibrates that response, and the performance is baked through it
(what ``usdjaw bake RIG --arkit TAKE.csv --calibration ROM.csv -o ANIM.usda``
runs). With no phone at hand, this script plays the actor: it writes both takes
from known jaw movements through a made-up phone response, then checks the
bake against the known poses.

    python examples/drive_arkit.py --rig /tmp/jaw/jaw_rig.usda --out /tmp/jaw/arkit
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import usdjaw  # noqa: F401  (registers the JawRig schema before any stage is opened)
from usdjaw.author.rig_files import load_rig
from usdjaw.io.arkit import write_arkit_take
from usdjaw.pipeline.drivers import bake_arkit_file, neutral_sliders
from usdjaw.solve.arkit_map import sliders_from_fractions
from usdjaw.solve.transforms import transform_points

FPS = 60.0
START = ((14 * 60 + 2) * 60 + 51) * 60  # the takes' first timecode, 14:02:51:00


def phone(fractions: np.ndarray) -> np.ndarray:
    """A stand-in for the phone: movement fractions (open, forward, left, right) -> JawOpen, JawForward, JawLeft,
    JawRight. Saturating, and not quite zero at rest, like real ARKit curves."""
    f = np.clip(fractions, 0, 1)
    return np.column_stack([0.05 + 0.9 * np.tanh(2.2 * f[:, 0]) / np.tanh(2.2), 0.03 + 0.7 * f[:, 1] ** 1.4,
                            0.6 * np.sqrt(f[:, 2]), 0.02 + 0.65 * np.sqrt(f[:, 3])])


def write_take(path: Path, fractions: np.ndarray) -> Path:
    c = phone(fractions)
    curves = dict(zip(("JawOpen", "JawForward", "JawLeft", "JawRight"), c.T))
    return write_arkit_take(path, START + np.arange(len(c)), FPS, curves)


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rig", type=Path, required=True, help="rig asset from examples/fit_rig.py")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    # The ROM take: half a second of rest, then each movement over three seconds, back, rest.
    rest, sweep = np.zeros((30, 4)), np.linspace(0, 1, 180)
    parts = [rest]
    for k in range(4):
        up = np.zeros((180, 4))
        up[:, k] = sweep
        parts += [up, up[::-6], rest]
    rom = write_take(args.out / "rom.csv", np.concatenate(parts))

    # The performance: talking-like opening with some protrusion and a glance to each side.
    t = np.arange(300) / FPS
    lateral = 0.6 * np.sin(2 * np.pi * 0.4 * t)
    known = np.column_stack([0.35 + 0.3 * np.sin(2 * np.pi * 1.3 * t), 0.3 + 0.2 * np.sin(2 * np.pi * 0.7 * t),
                             np.maximum(-lateral, 0), np.maximum(lateral, 0)])
    take = write_take(args.out / "take.csv", known)

    anim = args.out / "arkit_anim.usda"
    run = bake_arkit_file(args.rig, take, anim, calibration_path=rom, force=True)
    rig = load_rig(args.rig)
    truth = rig.pose_from_sliders(sliders_from_fractions(known, neutral_sliders(rig)))
    error = np.linalg.norm(transform_points(run.evaluation.poses, rig.reference_point)
                           - transform_points(truth, rig.reference_point), axis=1)
    segments = ", ".join(f"{m} {a}-{b}" for m, (a, b) in run.calibration.segments.items())
    print(f"calibrated on {rom.name}: sweeps found at frames {segments}")
    print(f"baked {len(run.times)} frames of {take.name} (from {run.take.start_timecode}, {run.take.fps:g} fps) "
          f"-> {anim}; chin off the known poses by at most {error.max():.4f} mm")
    return anim


if __name__ == "__main__":
    main()
