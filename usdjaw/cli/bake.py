"""``usdjaw bake``: evaluate the rig per frame into a SkelAnimation layer over the asset."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from usdjaw.cli.common import run_command
from usdjaw.io.atomic import check_outputs
from usdjaw.io.tracks import read_track

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdjaw bake",
        description="Bake jaw poses into ANIM.usda, a layer that sublayers RIG and adds only opinions "
        "(a SkelAnimation bound to the skeleton); RIG is never modified. Drive it with a slider or chin "
        "track, or with the jaw:sx/sy/sz or jaw:chin curves authored on the rig (time samples or splines).",
    )
    parser.add_argument("rig", type=Path, help="character asset, or a curve layer over it, with a JawRig")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--sliders", type=Path, help="slider track CSV (frame,sx,sy,sz)")
    source.add_argument("--chin", type=Path, help="chin track CSV (frame,x,y,z), skull space, mm")
    source.add_argument("--from-controls", action="store_true", help="bake the control curves authored on the rig")
    parser.add_argument("--prim", help="JawRig prim path when the file holds several")
    parser.add_argument("-o", "--output", type=Path, required=True, help="animation layer to write (.usda)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing output")
    return parser


def run(args: argparse.Namespace) -> int:
    from usdjaw.author.bake import write_animation
    from usdjaw.author.controls import ControlCurves, read_control_curves
    from usdjaw.author.rig_files import open_rig
    from usdjaw.cli.pose import evaluate_track

    check_outputs([args.output], args.force)
    stage, prim, rig = open_rig(args.rig, args.prim)
    if args.from_controls:
        times, values, kind = read_control_curves(stage, prim)
        controls = None  # the curves stay in the sublayered input, the source of truth
    else:
        kind, track = ("sliders", args.sliders) if args.sliders else ("chin", args.chin)
        times, values = read_track(track, kind, contiguous=True)
        controls = ControlCurves(times, values, kind)
    _, _, inside, poses = evaluate_track(rig, kind, values)
    write_animation(args.output, args.rig, times, poses, rig.frame, controls=controls, force=args.force)
    print(f"usdjaw bake: {len(times)} frames ({kind}) -> {args.output}")
    if (~inside).any():
        print(f"usdjaw bake: {int((~inside).sum())} chin point(s) outside the envelope were projected onto it")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
