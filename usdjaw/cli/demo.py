"""``usdjaw demo``: the whole pipeline on the built-in synthetic subject."""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from usdjaw.capture.synthetic.anatomy import DEFAULT_SUBJECT, PRESETS
from usdjaw.capture.synthetic.subject import SUBJECT_FILES, make_subject, write_subject
from usdjaw.cli.common import run_command
from usdjaw.io.atomic import check_outputs
from usdjaw.io.fit_files import fit_output_paths, write_fit_outputs
from usdjaw.solve.evaluation import fit_and_evaluate
from usdjaw.solve.traditional import TRADITIONAL_RIGS

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdjaw demo",
        description="Run the pipeline on the built-in synthetic subject: simulate a capture, "
        "fit every traditional rig, and print their errors.",
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--subject", default=DEFAULT_SUBJECT, choices=sorted(PRESETS))
    parser.add_argument("--frames", type=int, default=9000, help="corpus frames (default 9000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--force", action="store_true", help="overwrite existing outputs")
    return parser


def run(args: argparse.Namespace) -> int:
    subject_dir = args.out / "subject"
    fit_dirs = {rig: args.out / f"fit_{rig}" for rig in TRADITIONAL_RIGS}
    outputs = [subject_dir / n for n in SUBJECT_FILES.values()]
    outputs += [p for d in fit_dirs.values() for p in fit_output_paths(d)]
    check_outputs(outputs, args.force)

    start = time.perf_counter()
    print(f"[1/2] simulating {args.frames} frames of subject {args.subject!r} ...", flush=True)
    subject = make_subject(args.subject, args.frames, args.seed)
    paths = write_subject(subject, subject_dir, force=args.force)
    vertices = np.asarray(subject.mandible.vertices, dtype=np.float64)

    print(f"[2/2] fitting {', '.join(TRADITIONAL_RIGS)} rigs ...", flush=True)
    rows = []
    for rig in TRADITIONAL_RIGS:
        t0 = time.perf_counter()
        result = fit_and_evaluate(subject.corpus_poses, subject.landmarks, rig, vertices, progress=True)
        provenance = {"corpus": str(paths["corpus"]), "landmarks": str(paths["landmarks"]),
                      "mesh": str(paths["mandible"])}
        write_fit_outputs(fit_dirs[rig], result, provenance, force=args.force)
        rows.append((rig, result.stats, time.perf_counter() - t0))

    print()
    print(f"weighted vertex error on the corpus ({args.frames} frames, mm)")
    print(f"  {'rig':<6} {'mean':>9} {'p95':>9} {'max':>9} {'fit s':>7}")
    for rig, s, secs in rows:
        print(f"  {rig:<6} {s.mean_mm:9.4f} {s.p95_mm:9.4f} {s.max_mm:9.4f} {secs:7.2f}")
    print()
    print(f"outputs in {args.out.resolve()}:")
    print(f"  subject files   {subject_dir}")
    for rig, d in fit_dirs.items():
        print(f"  {rig} fit        {d}")
    print(f"done in {time.perf_counter() - start:.1f} s")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
