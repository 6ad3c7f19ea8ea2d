"""``usdjaw retarget``: adapt a rig to a new character from a few extremal poses (paper §5.2)."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from usdjaw.cli.common import run_command
from usdjaw.cli.terminal import terminal_progress
from usdjaw.io.mesh import MESH_UNITS
from usdjaw.pipeline.retarget import retarget_file
from usdjaw.solve.retarget import RETARGET_PRESETS

__all__ = ["build_parser", "main"]

#: The lambda weights of paper §6.2 that ``--lambda-NAME`` overrides.
LAMBDAS = ("target", "similar", "smooth", "origin", "pose")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdjaw retarget",
        description="Adapt the JawRig in RIG to a new character from its measured extremal poses and write a "
        "new layer: for a USD --character, a layer over the asset (referenced, never copied) whose rig drives "
        "the character's own jaw joint in its units and up axis; for an OBJ/PLY/STL mandible, a usdjaw "
        "character with that mesh; without --character, a standalone rig. The poses are in the character's "
        "skull space (docs/file-formats.md#target-poses-json).",
    )
    parser.add_argument("rig", type=Path, help="reference rig (.usda with a JawRig)")
    parser.add_argument("--poses", type=Path, required=True,
                        help="target poses: a JSON file (front, back, left, right, down), or a USD layer in which "
                        "the character's jaw joint (or mandible) is posed at those time codes (--pose-frames)")
    parser.add_argument("--pose-frames", help="time codes of the poses in a USD --poses layer, e.g. "
                        "front=10,back=20,left=30,right=40,down=50[,neutral=1] (default: its customData "
                        "usdjaw:poseFrames)")
    parser.add_argument("--mode", choices=("full", "reduced"), default="full",
                        help="full: whole poses (transform or landmarks); reduced: chin points only (default full)")
    parser.add_argument("--preset", choices=tuple(RETARGET_PRESETS), default="human",
                        help="lambda weights of paper §6.2 (default human)")
    for name in LAMBDAS:
        parser.add_argument(f"--lambda-{name}", type=float, dest=f"lambda_{name}",
                            help=f"override the preset's {name} weight")
    parser.add_argument("--character", type=Path, help="target character: USD asset or mandible mesh (OBJ/PLY/STL)")
    parser.add_argument("--units", choices=MESH_UNITS, default="mm",
                        help="units of an OBJ/PLY/STL --character mesh (default mm; USD assets carry their own)")
    parser.add_argument("--jaw-joint", help="a USD --character's jaw joint: path or name, or SKELETON_PATH:JOINT "
                        "(default: the joint named like a jaw)")
    parser.add_argument("--mandible-prim", help="a USD --character's mandible Mesh prim path")
    parser.add_argument("--skull-prim", help="a USD --character's skull Mesh prim path")
    parser.add_argument("--time", type=float, help="time code of a USD --character's placement (default: its start)")
    parser.add_argument("--prim", help="JawRig prim path when the rig file holds several")
    parser.add_argument("-o", "--output", type=Path, required=True, help="new character layer (.usda)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing output")
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    return parser


def run(args: argparse.Namespace) -> int:
    lambdas = {name: getattr(args, f"lambda_{name}") for name in LAMBDAS}
    frames = None
    if args.pose_frames:
        from usdjaw.author.dcc_poses import parse_pose_frames

        frames = parse_pose_frames(args.pose_frames)
    run_ = retarget_file(args.rig, args.poses, args.output, mode=args.mode, preset=args.preset, lambdas=lambdas,
                         character=args.character, units=args.units, prim=args.prim, jaw_joint=args.jaw_joint,
                         mandible_prim=args.mandible_prim, skull_prim=args.skull_prim, time=args.time,
                         pose_frames=frames,
                         force=args.force,
                         progress=terminal_progress(args.quiet))
    if not args.quiet:
        rig = run_.result.rig
        print(f"retargeted ({args.mode}): alignment scale {run_.result.scale:.3f}, envelope "
              f"{rig.stats['envelope_volume_mm3']:.0f} mm^3, worst input pose off by {run_.worst_pose_mm:.3f} mm "
              f"-> {args.output}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
