"""``usdjaw convert``: re-express a legacy jaw animation (hinge plus slide) with the empirical rig."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from usdjaw.cli.common import run_command
from usdjaw.pipeline.legacy import convert_file

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdjaw convert",
        description="Follow the chin point of an existing jaw animation (a SkelAnimation joint or an animated "
        "Xform), project it onto the rig's envelope where the old animation was impossible, and bake it with the "
        "empirical rig into OUT, a layer over RIG that keeps the sliders as control curves.",
    )
    parser.add_argument("animation", type=Path, help="the shot's layer with the old jaw animation")
    parser.add_argument("--from-joint", required=True, metavar="PATH",
                        help="joint of the SkelAnimation (e.g. skull/jaw) or an Xform prim path (e.g. /Shot/Jaw)")
    parser.add_argument("--rig", type=Path, required=True, help="character asset with the JawRig")
    parser.add_argument("--prim", help="JawRig prim path when RIG holds several")
    parser.add_argument("--report", type=Path, help="JSON report: how far each frame moved, frames outside")
    parser.add_argument("-o", "--output", type=Path, required=True, help="animation layer to write (.usda)")
    parser.add_argument("--force", action="store_true", help="overwrite existing outputs")
    return parser


def run(args: argparse.Namespace) -> int:
    result = convert_file(args.animation, args.from_joint, args.rig, args.output, report=args.report,
                          prim=args.prim, force=args.force)
    summary = result.summary()
    moved, outside = summary["moved_mm"], summary["outside_envelope"]
    print(f"usdjaw convert: {summary['frames']} frames -> {args.output}; moved mean {moved['mean']:.3f} mm, "
          f"p95 {moved['p95']:.3f} mm, max {moved['max']:.3f} mm")
    if outside["count"]:
        shown = ", ".join(f"{t:g}" for t in outside["times"][:12])
        print(f"usdjaw convert: {outside['count']} frame(s) were outside the envelope (impossible) and were "
              f"projected onto it, up to {outside['chin_moved_mm_max']:.2f} mm: {shown}"
              f"{' ...' if outside['count'] > 12 else ''}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
