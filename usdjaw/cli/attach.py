"""``usdjaw attach``: a layer over a character made elsewhere whose JawRig drives the character's own jaw."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from usdjaw.cli.common import run_command

__all__ = ["build_parser", "main"]

ALIGNMENTS = ("auto", "mandible", "none")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdjaw attach",
        description="Write LAYER, which sublayers (or, for a character without a Skeleton, references) the "
        "character ASSET and adds only opinions: a JawRig that drives the asset's own jaw joint, in the asset's "
        "units and up axis. The asset is never modified and none of its geometry is copied; bake the layer "
        "with 'usdjaw bake LAYER ...'. See docs/usd-layout.md#attach-layers.",
    )
    parser.add_argument("rig", type=Path, help="layer with the JawRig (fitted, or retargeted to this character)")
    parser.add_argument("--character", type=Path, required=True, help="the character asset (.usd/.usda/.usdc)")
    parser.add_argument("--jaw-joint", help="the jaw joint: its path or name, or SKELETON_PATH:JOINT when the asset has several skeletons (default: the joint named like a jaw)")
    parser.add_argument("--mandible-prim", help="the mandible Mesh's prim path (default: the mesh skinned to the "
                        "jaw joint, else the one named like a mandible)")
    parser.add_argument("--skull-prim", help="the skull Mesh's prim path (used when the asset has no Skeleton)")
    parser.add_argument("--time", type=float, help="time code of the placement of unskinned meshes "
                        "(default: the asset's start time)")
    parser.add_argument("--align", choices=ALIGNMENTS, default="auto",
                        help="auto: align the rig's own mandible onto the character's when they are the same mesh, "
                        "else take the rig as made in the character's space; mandible: always align; none: never")
    parser.add_argument("--prim", help="JawRig prim path when the rig file holds several")
    parser.add_argument("-o", "--output", type=Path, required=True, help="layer to write (.usda)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing output")
    return parser


def run(args: argparse.Namespace) -> int:
    from usdjaw.pipeline.attach import attach_file

    done = attach_file(args.rig, args.character, args.output, jaw_joint=args.jaw_joint,
                       mandible_prim=args.mandible_prim, skull_prim=args.skull_prim, time=args.time,
                       align=args.align, prim=args.prim, force=args.force)
    how = "added skeleton" if done.created_skeleton else "the asset's own skeleton"
    aligned = (f"aligned on the mandible ({done.alignment_rms_mm:.2g} mm RMS)" if done.alignment == "mandible"
               else "placed as authored")
    print(f"usdjaw attach: rig drives joint {done.joint!r} of {done.skeleton_path} ({how}); {aligned}; chin "
          f"{done.chin_offset_mm:.2f} mm from the mandible; {done.space.meters_per_unit:g} m per unit, "
          f"{done.space.up_axis} up -> {args.output}")
    for note in done.notes:
        print(f"usdjaw attach: {note}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
