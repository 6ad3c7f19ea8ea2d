"""Retarget a captured human jaw rig onto a fantasy creature from five extremal poses.

The studio has a dense capture of one actor (the reference rig) and, for the
creature, only a sculpted mandible and five poses an animator blocked out
(front, back, left, right, down). This builds the creature's jaw rig with the
full adaptation and the ``creature`` weights of paper §6.2, writes it as a
character layer over the creature's mandible, checks it, drives it with the
actor's chin track and bakes that to a SkelAnimation layer.

    python examples/retarget_creature.py --out /tmp/creature [--frames 9000]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import usdjaw  # noqa: F401  (registers the JawRig schema before any stage is opened)
from usdjaw.author.bake import write_animation
from usdjaw.author.rig_files import load_rig, write_rig_asset
from usdjaw.author.validate import has_errors, validate_file
from usdjaw.capture.synthetic import make_subject, write_subject
from usdjaw.io.mesh import load_mesh
from usdjaw.io.target_poses import load_target_poses
from usdjaw.solve.empirical_fit import fit_empirical_rig
from usdjaw.solve.retarget import retarget_rig
from usdjaw.solve.transforms import transform_points


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--frames", type=int, default=9000, help="length of the actor's capture")
    args = parser.parse_args(argv)

    # The actor's capture and rig; the synthetic subjects stand in for the studio's data.
    actor = make_subject("human_a", frames=args.frames)
    write_subject(actor, args.out / "actor", force=True)
    actor_rig = write_rig_asset(args.out / "actor_rig.usda", fit_empirical_rig(actor.corpus_poses, actor.landmarks),
                                actor.mandible, actor.skull, force=True)

    # The creature: its mandible and its five blocked-out poses (extremal_poses.json).
    creature = make_subject("creature", frames=600)
    write_subject(creature, args.out / "creature", force=True)
    poses = load_target_poses(args.out / "creature" / "extremal_poses.json")
    result = retarget_rig(load_rig(actor_rig), poses.poses, landmarks=poses.landmarks, mode="full", weights="creature")
    asset = write_rig_asset(
        args.out / "creature_rig.usda", result.rig, load_mesh(args.out / "creature" / "mandible.obj"),
        source={"retargeted_from": str(actor_rig), "poses": poses.source, "mode": "full", "preset": "creature"},
        comment=f"usdjaw jaw rig retargeted from {actor_rig.name} to the creature's five poses (full, creature weights)",
        force=True,
    )
    issues = validate_file(asset)
    print(f"creature rig: {asset} ({'INVALID' if has_errors(issues) else 'valid'}), "
          f"alignment scale {result.scale:.2f}, envelope {result.rig.stats['envelope_volume_mm3'] / 1000:.0f} cm^3")
    for name, err in result.pose_errors.items():
        print(f"  {name:<6} chin {err['chin_mm']:.3f} mm, pose {err.get('pose_mm', float('nan')):.3f} mm")

    # Drive the creature with the actor's performance: the actor's sliders, played on the creature's rig.
    actor_chin = transform_points(actor.take.poses, actor.landmarks.chin)
    sliders = load_rig(actor_rig).sliders_from_chin(actor_chin)
    creature_poses = result.rig.pose_from_sliders(sliders)
    anim = write_animation(args.out / "creature_anim.usda", asset, np.arange(len(creature_poses)), creature_poses,
                           result.rig.frame, force=True)
    opening = np.ptp(transform_points(creature_poses, result.rig.reference_point)[:, 1])
    print(f"baked {len(creature_poses)} frames of the actor's take onto the creature -> {anim} "
          f"(chin travels {opening:.0f} mm vertically)")
    return asset


if __name__ == "__main__":
    main()
