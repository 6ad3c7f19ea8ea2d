"""``usdjaw pose``: query the rig's poses for a slider or chin track (CSV in, CSV out)."""

from __future__ import annotations

import argparse
import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from usdjaw.cli.common import run_command
from usdjaw.io.atomic import atomic_outputs, check_outputs
from usdjaw.io.tracks import read_track

__all__ = ["POSE_COLUMNS", "build_parser", "main", "evaluate_track"]

POSE_COLUMNS = ("frame", "sx", "sy", "sz", "x", "y", "z", "inside") + tuple(
    f"m{i}{j}" for i in range(4) for j in range(4)
)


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


def evaluate_track(rig, kind: str, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sliders, chin points, inside flags and poses for a track of ``kind`` ("sliders" or "chin")."""
    if kind == "sliders":
        sliders = np.clip(values, 0.0, 1.0)
        poses = rig.pose_from_sliders(values)
        chin = rig.chin_from_sliders(sliders)
        inside = np.ones(len(values), dtype=bool)
    else:
        poses, inside = rig.pose_from_chin(values)
        chin = rig.envelope.project(values)[0]
        sliders = rig.sliders_from_chin(chin)
    return sliders, chin, inside, poses


def run(args: argparse.Namespace) -> int:
    from usdjaw.author.rig_files import load_rig

    check_outputs([args.output], args.force)
    kind, track = ("sliders", args.sliders) if args.sliders else ("chin", args.chin)
    frames, values = read_track(track, kind)
    rig = load_rig(args.rig, args.prim)
    sliders, chin, inside, poses = evaluate_track(rig, kind, values)
    with atomic_outputs([args.output], force=args.force) as (tmp,):
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh, lineterminator="\n")
            writer.writerow(POSE_COLUMNS)
            for f, s, p, ok, m in zip(frames, sliders, chin, inside, poses):
                frame = str(int(f)) if float(f).is_integer() else repr(float(f))
                writer.writerow([frame, *map(repr, map(float, s)), *map(repr, map(float, p)), int(ok),
                                 *map(repr, map(float, m.ravel()))])
    outside = int((~inside).sum())
    if outside:
        print(f"usdjaw pose: {outside} chin point(s) outside the envelope were projected onto it")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
