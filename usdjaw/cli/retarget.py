"""``usdjaw retarget``: adapt a rig to a new character from a few extremal poses (paper §5.2)."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from usdjaw.cli.common import run_command
from usdjaw.cli.terminal import terminal_progress
from usdjaw.io.atomic import check_outputs
from usdjaw.io.target_poses import load_target_poses
from usdjaw.solve.retarget import RETARGET_PRESETS, RetargetWeights

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdjaw retarget",
        description="Adapt the JawRig in RIG to a new character from its measured extremal poses and write a "
        "new character layer: the adapted rig over the character's meshes (--character), or a standalone rig.",
    )
    parser.add_argument("rig", type=Path, help="reference rig (.usda with a JawRig)")
    parser.add_argument("--poses", type=Path, required=True, help="target poses JSON (front, back, left, right, down)")
    parser.add_argument("--mode", choices=("full", "reduced"), default="full",
                        help="full: whole poses (transform or landmarks); reduced: chin points only (default full)")
    parser.add_argument("--preset", choices=tuple(RETARGET_PRESETS), default="human",
                        help="lambda weights of paper §6.2 (default human)")
    for name in ("target", "similar", "smooth", "origin", "pose"):
        parser.add_argument(f"--lambda-{name}", type=float, dest=f"lambda_{name}",
                            help=f"override the preset's {name} weight")
    parser.add_argument("--character", type=Path, help="target character: USD asset or mandible mesh (OBJ/PLY/STL)")
    parser.add_argument("-o", "--output", type=Path, required=True, help="new character layer (.usda)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing output")
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    return parser


def _weights(args: argparse.Namespace) -> RetargetWeights:
    preset = RETARGET_PRESETS[args.preset]
    overrides = {k: getattr(args, f"lambda_{k}") for k in vars(preset) if getattr(args, f"lambda_{k}") is not None}
    return RetargetWeights(**{**vars(preset), **overrides})


def run(args: argparse.Namespace) -> int:
    # Imported here: USD and the solver load only once the arguments are known to be sound.
    from usdjaw.author.character_meshes import read_character_meshes
    from usdjaw.author.rig_files import load_rig, write_rig_asset
    from usdjaw.solve.retarget import retarget_rig

    check_outputs([args.output], args.force)
    weights = _weights(args)
    reference = load_rig(args.rig)
    target = load_target_poses(args.poses)
    meshes = read_character_meshes(args.character) if args.character else None
    result = retarget_rig(reference, target.poses, landmarks=target.landmarks, mode=args.mode, weights=weights,
                          progress=terminal_progress(args.quiet))
    provenance = {
        "retargeted_from": str(args.rig),
        "poses": str(args.poses),
        "poses_sha256": target.sha256,
        "mode": args.mode,
        "preset": args.preset,
        "character": meshes.mandible.source if meshes else "",
    }
    over = f" over {meshes.mandible.source}" if meshes else " (standalone rig)"
    comment = (f"usdjaw {result.rig.stats['usdjaw']} jaw rig retargeted from {args.rig} to the poses of "
               f"{args.poses} ({args.mode} adaptation, {args.preset} weights){over}")
    write_rig_asset(args.output, result.rig, meshes.mandible if meshes else None, meshes.skull if meshes else None,
                    source=provenance, force=args.force, comment=comment)
    if not args.quiet:
        worst = max((e.get("pose_mm", e["chin_mm"]) for e in result.pose_errors.values()), default=0.0)
        print(f"retargeted ({args.mode}): alignment scale {result.scale:.3f}, envelope "
              f"{result.rig.stats['envelope_volume_mm3']:.0f} mm^3, worst input pose off by {worst:.3f} mm "
              f"-> {args.output}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
