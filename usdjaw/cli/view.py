"""``usdjaw view``: the rig in a browser (sliders, chin handle, takes, keys), or one headless screenshot."""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

from usdjaw.cli.common import run_command

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdjaw view",
        description="Serve a local web viewer of a rig (viser; pip install \"usdjaw[view]\"): skull, mandible, "
        "envelope, RBF centres, three sliders and a chin handle that stays on the envelope, a timeline for a take, "
        "and 'set key' into a curves layer that 'usdjaw bake --from-controls' bakes. With --screenshot, render one "
        "view in headless Chromium and exit.",
    )
    parser.add_argument("rig", type=Path, help="character asset (or a layer over one) with a JawRig")
    take = parser.add_mutually_exclusive_group()
    take.add_argument("--anim", type=Path, help="animation layer baked over this rig (usdjaw bake)")
    take.add_argument("--take", type=Path, help="ground-truth take .npz of the rig's subject (error heat map)")
    parser.add_argument("--compare", type=Path, metavar="FIT_DIR",
                        help="fit.json (or its folder) of a traditional rig fitted on the same corpus "
                        "(usdjaw fit --rig 3dof --out DIR), drawn beside and driven by the same chin point")
    parser.add_argument("--keys", type=Path, help="layer that 'set key' writes (.usda); sublayers RIG")
    parser.add_argument("--prim", help="JawRig prim path when the file holds several")
    parser.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1, this machine)")
    parser.add_argument("--port", type=int, default=8080, help="port (default 8080; 0 for any free one)")
    parser.add_argument("--screenshot", type=Path, metavar="PNG", help="render one view to PNG and exit")
    parser.add_argument("--sliders", metavar="SX,SY,SZ", help="slider values of the --screenshot view")
    parser.add_argument("--force", action="store_true",
                        help="overwrite an existing --screenshot PNG, or let 'set key' replace an existing --keys file")
    return parser


def run(args: argparse.Namespace) -> int:
    from usdjaw.pipeline.view import open_viewer, parse_sliders, screenshot_file

    if args.screenshot is not None:
        sliders = parse_sliders(args.sliders) if args.sliders else None
        screenshot_file(args.rig, args.screenshot, sliders=sliders, prim=args.prim, host=args.host, force=args.force)
        print(f"usdjaw view: {args.screenshot}")
        return 0
    if args.sliders:
        parse_sliders(args.sliders)
        print("usdjaw view: --sliders applies to --screenshot only; move the sliders in the browser")
    viewer = open_viewer(args.rig, anim=args.anim, take=args.take, keys=args.keys, compare=args.compare,
                         prim=args.prim, host=args.host, port=args.port, force=args.force)
    print(f"usdjaw view: {viewer.url} (Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(1.0)
    finally:
        viewer.close()


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
