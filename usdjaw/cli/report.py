"""``usdjaw report``: traditional rigs vs the empirical rig on a held-out take (paper Fig. 8, 10).

With ``--retarget RIG``: the full and the reduced adaptation of RIG to a
target's poses, measured on the target's take (paper Fig. 12).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from usdjaw.cli.common import run_command
from usdjaw.cli.terminal import terminal_progress
from usdjaw.io.mesh import MESH_UNITS
from usdjaw.pipeline.report import (
    REPORT_FILES,
    RETARGET_FILES,
    error_table,
    report_files,
    retarget_report_files,
    retarget_table,
)

__all__ = ["REPORT_FILES", "RETARGET_FILES", "build_parser", "main"]


class _ReportParser(argparse.ArgumentParser):
    """Checks which options go together: CORPUS for the rig comparison, --retarget/--poses for retargeting."""

    def parse_known_args(self, args=None, namespace=None):
        ns, extra = super().parse_known_args(args, namespace)
        if ns.retarget is None:
            if ns.corpus is None:
                self.error("the CORPUS argument is required (or give --retarget RIG --poses P.json)")
            for flag, value in (("--poses", ns.poses), ("--preset", ns.preset)):
                if value is not None:
                    self.error(f"{flag} goes with --retarget RIG")
        else:
            if ns.corpus is not None:
                self.error("CORPUS is not used with --retarget: the reference rig is already fitted")
            if ns.poses is None:
                self.error("--retarget needs --poses P.json (the target's extremal poses)")
            if ns.hysteresis:
                self.error("--hysteresis goes with CORPUS (the rig comparison), not with --retarget")
            ns.preset = ns.preset or "human"
        return ns, extra


def build_parser() -> argparse.ArgumentParser:
    from usdjaw.solve.retarget import RETARGET_PRESETS

    parser = _ReportParser(
        prog="usdjaw report",
        description="Fit the 1/3/5-DOF rigs and the empirical rig on CORPUS, evaluate them on the held-out "
        f"take, and write {', '.join(REPORT_FILES)} into DIR. With --retarget RIG --poses P.json instead: adapt "
        "RIG to the target's poses (full and reduced), drive both with the take's chin points and write "
        f"{', '.join(RETARGET_FILES)} (paper Fig. 12); --test, --landmarks and --mesh are then the target's.",
    )
    parser.add_argument("corpus", type=Path, nargs="?", help="corpus .npz the rigs are fitted on (not with --retarget)")
    parser.add_argument("--retarget", type=Path, metavar="RIG", help="reference rig (.usda) to adapt to the target")
    parser.add_argument("--poses", type=Path, help="target poses JSON (with --retarget)")
    parser.add_argument("--prim", help="JawRig prim path when the --retarget rig file holds several")
    parser.add_argument("--preset", choices=tuple(RETARGET_PRESETS),
                        help="retarget weights of paper §6.2 (with --retarget; default human)")
    parser.add_argument("--landmarks", type=Path, required=True)
    parser.add_argument("--mesh", type=Path, required=True, help="mandible mesh for the error metric")
    parser.add_argument("--units", choices=MESH_UNITS, default="mm",
                        help="units of the OBJ/PLY/STL --mesh coordinates (default mm)")
    parser.add_argument("--test", type=Path, required=True, help="held-out take .npz (ground-truth poses)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--centers", type=int, help="RBF centres (default: chosen by held-out error; with "
                        "--retarget, the reference rig's count)")
    parser.add_argument("--hysteresis", action="store_true",
                        help="also fit the hysteresis-aware rig and write hysteresis.json and hysteresis.png: "
                        "condyle and vertex error per frame against the plain rig, and the condyle paths "
                        "opening vs closing (not with --retarget)")
    parser.add_argument("--force", action="store_true", help="overwrite existing outputs")
    parser.add_argument("--quiet", action="store_true")
    return parser


def run_retarget(args: argparse.Namespace) -> int:
    result = retarget_report_files(args.retarget, args.poses, args.test, args.landmarks, args.mesh, args.out,
                                   preset=args.preset, units=args.units, n_centers=args.centers, prim=args.prim,
                                   force=args.force, progress=terminal_progress(args.quiet))
    if not args.quiet:
        print("\n".join(retarget_table(result.details)))
        print(f"retarget report -> {args.out}")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.retarget is not None:
        return run_retarget(args)
    result = report_files(args.corpus, args.test, args.landmarks, args.mesh, args.out, units=args.units,
                          n_centers=args.centers, hysteresis=args.hysteresis,
                          force=args.force, progress=terminal_progress(args.quiet))
    if not args.quiet:
        print("\n".join(error_table(result.details)))
        if "hysteresis" in result.details:
            from usdjaw.pipeline.report_hysteresis import hysteresis_table

            print("\n".join(hysteresis_table(result.details["hysteresis"])))
        print(f"report -> {args.out}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
