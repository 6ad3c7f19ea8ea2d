"""``usdjaw synth``: write a synthetic TMJ subject."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from usdjaw.capture.synthetic.anatomy import DEFAULT_SUBJECT, PRESETS, RANDOM_SUBJECT
from usdjaw.capture.synthetic.family import KINDS
from usdjaw.capture.synthetic.realism import REALISM_OFF, REALISM_ON, Realism
from usdjaw.capture.synthetic.subject import SUBJECT_FILES, make_subject, write_subject
from usdjaw.cli.common import run_command
from usdjaw.errors import InputError
from usdjaw.io.atomic import check_outputs

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    presets = "; ".join(f"{name}: {a.description}" for name, a in PRESETS.items())
    parser = argparse.ArgumentParser(
        prog="usdjaw synth",
        description="Simulate a capture session of a synthetic subject (a kinematic TMJ model) and write "
        f"{', '.join(SUBJECT_FILES.values())}. Presets: {presets}. '--subject {RANDOM_SUBJECT} --seed N' "
        "instead draws an anatomy of the synthetic family from documented ranges (docs/design-notes.md"
        "#synthetic-subject); --kind creature scales it up to 3x per axis.",
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument(
        "--subject",
        default=DEFAULT_SUBJECT,
        choices=[*sorted(PRESETS), RANDOM_SUBJECT],
        help=f"preset (default {DEFAULT_SUBJECT}), or {RANDOM_SUBJECT}: an anatomy drawn with --seed",
    )
    parser.add_argument(
        "--kind",
        choices=KINDS,
        help=f"with --subject {RANDOM_SUBJECT} only: draw a human (default) or a scaled creature",
    )
    parser.add_argument("--frames", type=int, default=9000, help="corpus frames (default 9000)")
    parser.add_argument("--take-frames", type=int, help="held-out take frames (default: a quarter, 240-1200)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--no-noise", action="store_true", help="write the corpus without measurement noise")
    realism = parser.add_argument_group(
        "realism", "behaviour outside the rig's assumptions (docs/design-notes.md#realism); each level overrides "
        "--realism's, 0 switches that behaviour off")
    realism.add_argument("--realism", choices=("on", "off"),
                         help=f"default: on for --subject {RANDOM_SUBJECT}, off for a preset")
    realism.add_argument("--hysteresis-gap", type=float, metavar="MM",
                         help=f"condyle gap between opening and closing at one chin point (on: {REALISM_ON.hysteresis_mm})")
    realism.add_argument("--seating", type=float, metavar="MM",
                         help=f"condylar seating, a 4th DOF the chin does not see (on: {REALISM_ON.seating_mm})")
    realism.add_argument("--glitches", type=float, metavar="FRACTION",
                         help=f"share of corpus frames that are capture glitches (on: {REALISM_ON.glitch_fraction})")
    realism.add_argument("--noise-mm", type=float, metavar="MM",
                         help=f"measurement noise per axis (on: {REALISM_ON.noise_mm}; off: the anatomy's)")
    parser.add_argument("--force", action="store_true", help="overwrite existing outputs")
    parser.add_argument("--quiet", action="store_true")
    return parser


def run(args: argparse.Namespace) -> int:
    if args.kind is not None and args.subject != RANDOM_SUBJECT:
        raise InputError(
            f"--kind applies only to --subject {RANDOM_SUBJECT}; drop --kind or use --subject {RANDOM_SUBJECT}"
        )
    check_outputs([args.out / name for name in SUBJECT_FILES.values()], args.force)
    subject = make_subject(
        args.subject, args.frames, args.seed, take_frames=args.take_frames, noise=not args.no_noise, kind=args.kind,
        realism=realism_of(args),
    )
    paths = write_subject(subject, args.out, force=args.force)
    if not args.quiet:
        print(f"{subject.anatomy.name}: {args.frames} corpus frames, {len(subject.take.poses)} take frames -> {args.out}")
        if subject.realism.enabled:
            floor = subject.floor()
            print(f"  realism: {len(subject.glitches)} glitch frame(s); take floor {floor.mean_mm:.4f} mm mean "
                  f"(the error of the best function of the chin point)")
        for role, path in paths.items():
            print(f"  {role:<12} {path}")
    return 0


def realism_of(args: argparse.Namespace) -> Realism | None:
    """The :class:`Realism` the flags ask for; None leaves the subject's default."""
    levels = {"hysteresis_mm": args.hysteresis_gap, "seating_mm": args.seating,
              "glitch_fraction": args.glitches, "noise_mm": args.noise_mm}
    if args.realism is None and all(v is None for v in levels.values()):
        return None
    base = {"on": REALISM_ON, "off": REALISM_OFF, None: REALISM_ON if args.subject == RANDOM_SUBJECT else REALISM_OFF}
    return base[args.realism].with_levels(**levels)


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
