"""``usdjaw bake``: evaluate the rig per frame into a SkelAnimation layer over the asset."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from usdjaw.cli.common import run_command
from usdjaw.errors import InputError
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
    source.add_argument("--arkit", type=Path, metavar="TAKE.csv",
                        help="Live Link Face CSV (ARKit blend shapes) mapped onto the sliders (docs/driving.md)")
    source.add_argument("--controls", type=Path, metavar="LAYER",
                        help="bake the slider splines of a control layer made over any rig (usdjaw pattern) on RIG")
    parser.add_argument("--calibration", type=Path, metavar="ROM.csv",
                        help="with --arkit: range-of-motion take to calibrate on (default: the take itself)")
    parser.add_argument("--rom-range", action="append", default=[], metavar="MOVE=FIRST-LAST",
                        help="with --arkit: frames of a ROM sweep (open, forward, left, right), rest to extreme, "
                        "counted from the calibration take's first frame; others are detected")
    parser.add_argument("--fps", type=float, help="with --arkit: the takes' frame rate (default: from the timecodes)")
    parser.add_argument("--prim", help="JawRig prim path when the file holds several")
    parser.add_argument("-o", "--output", type=Path, required=True, help="animation layer to write (.usda)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing output")
    return parser


def _ranges(values: list[str]) -> dict[str, tuple[float, float]]:
    ranges = {}
    for value in values:
        name, _, span = value.partition("=")
        first, _, last = span.partition("-")
        try:
            ranges[name.strip()] = (float(first), float(last))
        except ValueError:
            raise InputError(f"--rom-range {value!r}: write MOVE=FIRST-LAST, e.g. open=120-240") from None
    return ranges


def _run_driver(args: argparse.Namespace) -> int:
    from usdjaw.pipeline import drivers

    if args.arkit:
        result = drivers.bake_arkit_file(args.rig, args.arkit, args.output, calibration_path=args.calibration,
                                         ranges=_ranges(args.rom_range), fps=args.fps, prim=args.prim, force=args.force)
        take = result.take
        print(f"usdjaw bake: {len(result.times)} frames of {args.arkit} ({take.fps:g} fps, from "
              f"{take.start_timecode}) -> {args.output}")
        segments = ", ".join(f"{m} {a}-{b}" for m, (a, b) in result.calibration.segments.items())
        print(f"usdjaw bake: calibrated on {args.calibration or args.arkit} (sweeps: {segments})")
        if take.duplicates:
            print(f"usdjaw bake: {len(take.duplicates)} duplicated frame(s) dropped (lines "
                  f"{', '.join(map(str, take.duplicates[:10]))}{' ...' if len(take.duplicates) > 10 else ''})")
        for last, missing in take.dropped:
            print(f"usdjaw bake: {missing} frame(s) dropped by the capture after frame {last}; the bake interpolates")
        return 0
    result = drivers.bake_controls_file(args.rig, args.controls, args.output, prim=args.prim, force=args.force)
    print(f"usdjaw bake: {result.frames} frames (control splines of {args.controls}) -> {args.output}")
    return 0


def run(args: argparse.Namespace) -> int:
    if not args.arkit and (args.calibration or args.rom_range or args.fps):
        raise InputError("--calibration, --rom-range and --fps apply to --arkit only; add --arkit TAKE.csv or drop them")
    if args.arkit or args.controls:
        return _run_driver(args)
    kind, curves = ("sliders", args.sliders) if args.sliders else ("chin", args.chin)
    result = bake_file(args.rig, args.output, curves=None if args.from_controls else curves, kind=kind,
                       prim=args.prim, force=args.force)
    print(f"usdjaw bake: {result.frames} frames ({result.kind}) -> {args.output}")
    if result.evaluation.outside:
        print(f"usdjaw bake: {result.evaluation.outside} chin point(s) outside the envelope were projected onto it")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
