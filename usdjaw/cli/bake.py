"""``usdjaw bake``: evaluate the rig per frame into a SkelAnimation layer over the asset."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from usdjaw.cli.common import run_command
from usdjaw.pipeline.bake import bake_file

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
    kind, curves = ("sliders", args.sliders) if args.sliders else ("chin", args.chin)
    result = bake_file(args.rig, args.output, curves=None if args.from_controls else curves, kind=kind,
                       prim=args.prim, force=args.force)
    print(f"usdjaw bake: {result.frames} frames ({result.kind}) -> {args.output}")
    if result.evaluation.outside:
        print(f"usdjaw bake: {result.evaluation.outside} chin point(s) outside the envelope were projected onto it")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
