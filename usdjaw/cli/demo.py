"""``usdjaw demo``: the whole pipeline on the built-in synthetic subject."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from usdjaw.capture.synthetic.anatomy import DEFAULT_SUBJECT, PRESETS
from usdjaw.cli.common import run_command
from usdjaw.cli.terminal import TerminalProgress
from usdjaw.pipeline.capture import FIT_CORPUS, CaptureOptions, capture_outputs
from usdjaw.pipeline.demo import run_demo
from usdjaw.pipeline.report import REPORT_FILES, error_table

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdjaw demo",
        description="Run the pipeline on the built-in synthetic subject: simulate a capture, fit every "
        "traditional rig and the empirical rig, evaluate them on a held-out take (report), write the rig "
        "as a USD character and bake the take into a SkelAnimation layer. With --capture N, N corpus frames "
        "are also filmed through the 8-camera rig, calibrated and tracked, and the tracked poses replace "
        "their simulated measurements in the corpus every rig is fitted to.",
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--subject", default=DEFAULT_SUBJECT, choices=sorted(PRESETS))
    parser.add_argument("--frames", type=int, default=9000, help="corpus frames (default 9000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--force", action="store_true", help="overwrite existing outputs")
    capture = parser.add_argument_group("capture stage (off by default)")
    capture.add_argument("--capture", type=int, default=0, metavar="N",
                         help="film, calibrate and track N corpus frames spread over the corpus (default 0: off)")
    capture.add_argument("--capture-scale", type=float, default=0.5,
                         help="image scale of the capture, 1 = 1920x1200 (default 0.5)")
    capture.add_argument("--capture-views", type=int, default=40,
                         help="ChArUco calibration views; 0 tracks with the true cameras (default 40)")
    capture.add_argument("--workers", type=int, default=1, help="tracking processes (default 1)")
    return parser


def _capture_options(args: argparse.Namespace) -> CaptureOptions | None:
    if not args.capture:
        return None
    return CaptureOptions(args.capture, args.capture_scale, args.capture_views, args.workers)


def _capture_outputs(args: argparse.Namespace, capture_dir: Path) -> list[Path]:
    """The capture stage's outputs (checked before any work), after validating its options."""
    return capture_outputs(capture_dir, args.subject, args.frames, _capture_options(args))


def _announce(index: int, total: int, what: str) -> None:
    print(f"[{index}/{total}] {what}", flush=True)


def run(args: argparse.Namespace) -> int:
    from usdjaw.capture.session import CAPTURE_FILES

    result = run_demo(args.out, subject=args.subject, frames=args.frames, seed=args.seed, force=args.force,
                      capture=_capture_options(args), progress=TerminalProgress(), on_stage=_announce)
    paths, rig, retargeted, problems = result.paths, result.empirical, result.retargeted, result.problems
    for line in result.capture.summary() if result.capture else []:
        print(line)
    print()
    print(f"weighted vertex error on the corpus ({args.frames} frames, mm)")
    print(f"  {'rig':<6} {'mean':>9} {'p95':>9} {'max':>9} {'fit s':>7}")
    for fit in result.fits:
        s = fit.evaluation.stats
        print(f"  {fit.rig:<6} {s.mean_mm:9.4f} {s.p95_mm:9.4f} {s.max_mm:9.4f} {fit.seconds:7.2f}")
    print(f"  empirical rig fitted in {result.empirical_seconds:.1f} s ({len(rig.manifold.centers)} RBF centres)")
    print()
    print("\n".join(error_table(result.report)))
    print()
    print(f"outputs in {args.out.resolve()}:")
    print(f"  subject files     {paths.subject_dir}")
    if args.capture:
        print(f"  capture           {paths.capture_dir} (images/, calib/, {CAPTURE_FILES['corpus']}, "
              f"{CAPTURE_FILES['log']}, {FIT_CORPUS} = the corpus the rigs were fitted to)")
    print(f"  traditional fits  {', '.join(str(d) for d in paths.fit_dirs.values())}")
    print(f"  report            {paths.report_dir} ({', '.join(REPORT_FILES)})")
    print(f"  rig (USD)         {paths.rig_path}   usdview: PXR_PLUGINPATH_NAME=$(usdjaw plugin-path)")
    print(f"  take animation    {paths.anim_path}")
    print(f"  retargeted rig    {paths.target_rig_path} (subject files in {paths.target_dir}); on "
          f"{paths.target_name}'s take: mean {retargeted.mean_mm:.4f} mm, p95 {retargeted.p95_mm:.4f} mm "
          "(full adaptation)")
    print(f"  validation        {'clean' if not problems else f'{len(problems)} error(s)'}")
    print(f"done in {result.seconds:.1f} s")
    return 0 if not problems else 1


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
