"""``usdjaw pose``: query the rig's poses for a slider or chin track (CSV in, CSV out)."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from usdjaw.cli.common import run_command
from usdjaw.pipeline.pose import POSE_COLUMNS, pose_file

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdjaw pose",
        description="Evaluate a rig on a slider track (frame,sx,sy,sz) or a chin track (frame,x,y,z) and "
        f"write CSV {','.join(POSE_COLUMNS[:8])},m00..m33 (J row-major, column-vector convention).",
    )
    parser.add_argument("rig", type=Path, help="rig file (.usda) with a JawRig prim")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--sliders", type=Path, help="slider track CSV")
    source.add_argument("--chin", type=Path, help="chin track CSV (skull space, mm)")
    parser.add_argument("--prim", help="JawRig prim path when the file holds several")
    parser.add_argument("-o", "--output", type=Path, required=True, help="output CSV")
    parser.add_argument("--force", action="store_true", help="overwrite an existing output")
    return parser


def run(args: argparse.Namespace) -> int:
    kind, curves = ("sliders", args.sliders) if args.sliders else ("chin", args.chin)
    result = pose_file(args.rig, curves, kind, args.output, prim=args.prim, force=args.force)
    if result.evaluation.outside:
        print(f"usdjaw pose: {result.evaluation.outside} chin point(s) outside the envelope were projected onto it")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
