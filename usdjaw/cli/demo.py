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
from usdjaw.cli.report import REPORT_FILES, print_table, write_report
from usdjaw.io.atomic import check_outputs
from usdjaw.io.corpus import load_corpus
from usdjaw.io.fit_files import fit_output_paths, write_fit_outputs
from usdjaw.solve.empirical_fit import fit_empirical_rig
from usdjaw.solve.evaluation import fit_and_evaluate
from usdjaw.solve.traditional import TRADITIONAL_RIGS
from usdjaw.solve.transforms import transform_points

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdjaw demo",
        description="Run the pipeline on the built-in synthetic subject: simulate a capture, fit every "
        "traditional rig and the empirical rig, evaluate them on a held-out take (report), write the rig "
        "as a USD character and bake the take into a SkelAnimation layer.",
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--subject", default=DEFAULT_SUBJECT, choices=sorted(PRESETS))
    parser.add_argument("--frames", type=int, default=9000, help="corpus frames (default 9000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--force", action="store_true", help="overwrite existing outputs")
    return parser


def run(args: argparse.Namespace) -> int:
    from usdjaw.author.bake import write_animation
    from usdjaw.author.controls import ControlCurves
    from usdjaw.author.rig_files import write_rig_asset
    from usdjaw.author.validate import has_errors, validate_file

    subject_dir = args.out / "subject"
    fit_dirs = {rig: args.out / f"fit_{rig}" for rig in TRADITIONAL_RIGS}
    report_dir, rig_path, anim_path = args.out / "report", args.out / "jaw_rig.usda", args.out / "take_anim.usda"
    outputs = [subject_dir / n for n in SUBJECT_FILES.values()]
    outputs += [p for d in fit_dirs.values() for p in fit_output_paths(d)]
    outputs += [report_dir / n for n in REPORT_FILES] + [rig_path, anim_path]
    check_outputs(outputs, args.force)

    start = time.perf_counter()
    print(f"[1/4] simulating {args.frames} frames of subject {args.subject!r} ...", flush=True)
    subject = make_subject(args.subject, args.frames, args.seed)
    paths = write_subject(subject, subject_dir, force=args.force)
    corpus, take = load_corpus(paths["corpus"]), load_corpus(paths["take"])
    vertices = np.asarray(subject.mandible.vertices, dtype=np.float64)
    provenance = {"corpus": str(paths["corpus"]), "landmarks": str(paths["landmarks"]), "mesh": str(paths["mandible"])}

    print(f"[2/4] fitting the {', '.join(TRADITIONAL_RIGS)} rigs ...", flush=True)
    rows = []
    for rig_name in TRADITIONAL_RIGS:
        t0 = time.perf_counter()
        result = fit_and_evaluate(corpus.poses, subject.landmarks, rig_name, vertices, progress=True)
        write_fit_outputs(fit_dirs[rig_name], result, provenance, force=args.force)
        rows.append((rig_name, result.stats, time.perf_counter() - t0))

    print("[3/4] fitting the empirical rig and evaluating every rig on the held-out take ...", flush=True)
    t0 = time.perf_counter()
    rig = fit_empirical_rig(corpus.poses, subject.landmarks, progress=True)
    empirical_seconds = time.perf_counter() - t0
    details = write_report(report_dir, rig, corpus, take, subject.landmarks, vertices, force=args.force)

    print("[4/4] writing the rig as a USD character and baking the take's chin track ...", flush=True)
    write_rig_asset(rig_path, rig, subject.mandible, subject.skull, corpus_sha256=corpus.sha256,
                    source=provenance, force=args.force)
    chin = transform_points(take.poses, subject.landmarks["chin"])
    poses, _ = rig.pose_from_chin(chin)
    write_animation(anim_path, rig_path, take.times, poses, rig.frame,
                    controls=ControlCurves(take.times, chin, "chin"), force=args.force)
    problems = [i for p in (rig_path, anim_path) for i in validate_file(p) if has_errors([i])]

    print()
    print(f"weighted vertex error on the corpus ({args.frames} frames, mm)")
    print(f"  {'rig':<6} {'mean':>9} {'p95':>9} {'max':>9} {'fit s':>7}")
    for rig_name, s, secs in rows:
        print(f"  {rig_name:<6} {s.mean_mm:9.4f} {s.p95_mm:9.4f} {s.max_mm:9.4f} {secs:7.2f}")
    print(f"  empirical rig fitted in {empirical_seconds:.1f} s ({len(rig.manifold.centers)} RBF centres)")
    print()
    print_table(details)
    print()
    print(f"outputs in {args.out.resolve()}:")
    print(f"  subject files     {subject_dir}")
    print(f"  traditional fits  {', '.join(str(d) for d in fit_dirs.values())}")
    print(f"  report            {report_dir} ({', '.join(REPORT_FILES)})")
    print(f"  rig (USD)         {rig_path}   usdview: PXR_PLUGINPATH_NAME=$(usdjaw plugin-path)")
    print(f"  take animation    {anim_path}")
    print(f"  validation        {'clean' if not problems else f'{len(problems)} error(s)'}")
    print(f"done in {time.perf_counter() - start:.1f} s")
    return 0 if not problems else 1


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
