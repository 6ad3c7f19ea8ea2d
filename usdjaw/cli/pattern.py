"""``usdjaw pattern``: chewing or speech as editable slider splines in a layer over the rig."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from usdjaw.cli.common import run_command
from usdjaw.pipeline.drivers import pattern_file
from usdjaw.solve.patterns import CHEW_SIDES

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdjaw pattern",
        description="Write a motion pattern as Ts splines on jaw:sx/sy/sz in OUT, a layer over RIG; "
        "'usdjaw bake OUT --from-controls' bakes it, and 'usdjaw bake OTHER_RIG --controls OUT' plays it on "
        "another (retargeted) rig.",
    )
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--rig", type=Path, required=True, help="character asset with the JawRig")
    common.add_argument("--prim", help="JawRig prim path when RIG holds several")
    common.add_argument("--fps", type=float, help="frames per second (default: the rig asset's)")
    common.add_argument("-o", "--output", type=Path, required=True, help="control layer to write (.usda)")
    common.add_argument("--force", action="store_true", help="overwrite an existing output")
    kinds = parser.add_subparsers(dest="pattern", required=True)
    chew = kinds.add_parser("chew", parents=[common], help="chewing cycles toward a working side")
    chew.add_argument("--side", choices=CHEW_SIDES, default="right", help="working side (default right)")
    chew.add_argument("--rate", type=float, default=1.2, help="cycles per second (default 1.2)")
    chew.add_argument("--amplitude", type=float, default=0.3,
                      help="opening per cycle, share of the widest opening (default 0.3)")
    chew.add_argument("--cycles", type=int, default=8, help="number of cycles (default 8)")
    chew.add_argument("--switch-every", type=int, default=4, help="with --side alternate: cycles per side")
    speech = kinds.add_parser("speech", parents=[common], help="opening and protrusion from a viseme track")
    speech.add_argument("--visemes", type=Path, required=True, help="CSV time,viseme (seconds, viseme name)")
    speech.add_argument("--strength", type=float, default=1.0, help="scale of the viseme targets (default 1)")
    return parser


def run(args: argparse.Namespace) -> int:
    if args.pattern == "chew":
        options = dict(side=args.side, rate=args.rate, amplitude=args.amplitude, cycles=args.cycles,
                       switch_every=args.switch_every)
    else:
        options = dict(visemes=args.visemes, strength=args.strength)
    result = pattern_file(args.rig, args.output, args.pattern, prim=args.prim, fps=args.fps, force=args.force,
                          **options)
    first, last = result.keys.span()
    print(f"usdjaw pattern: {result.keys.description}; frames {first:g} to {last:g} -> {args.output}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
