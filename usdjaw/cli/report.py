"""``usdjaw report``: traditional rigs vs the empirical rig on a held-out take (paper Fig. 8, 10)."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from usdjaw.cli.common import run_command
from usdjaw.io.atomic import atomic_outputs, check_outputs
from usdjaw.io.corpus import load_corpus
from usdjaw.io.landmarks import load_landmarks
from usdjaw.io.mesh import load_mesh_vertices
from usdjaw.plot.report import plot_envelope_bijectivity, plot_envelope_centers, plot_error_curves
from usdjaw.solve.bijectivity import bijectivity_measure
from usdjaw.solve.empirical_fit import fit_empirical_rig
from usdjaw.solve.evaluation import error_stats, held_out_errors
from usdjaw.solve.transforms import transform_points

__all__ = ["REPORT_FILES", "build_parser", "main", "write_report"]

REPORT_FILES = ("errors.json", "errors.png", "envelope_bijectivity.png", "envelope_centers.png")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdjaw report",
        description="Fit the 1/3/5-DOF rigs and the empirical rig on CORPUS, evaluate them on the held-out "
        f"take, and write {', '.join(REPORT_FILES)} into DIR.",
    )
    parser.add_argument("corpus", type=Path, help="corpus .npz the rigs are fitted on")
    parser.add_argument("--landmarks", type=Path, required=True)
    parser.add_argument("--mesh", type=Path, required=True, help="mandible mesh for the error metric")
    parser.add_argument("--test", type=Path, required=True, help="held-out take .npz (ground-truth poses)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--centers", type=int, help="RBF centres (default: chosen by held-out error)")
    parser.add_argument("--force", action="store_true", help="overwrite existing outputs")
    parser.add_argument("--quiet", action="store_true")
    return parser


def write_report(out: Path, rig, corpus, take, landmarks, vertices, force=False) -> dict:
    """Evaluate the rigs on the take and write the report files; returns the ``errors.json`` content.

    ``rig`` is the empirical rig fitted on ``corpus``; the traditional rigs are fitted here.
    """
    errors = held_out_errors(corpus.poses, take.poses, landmarks, vertices, empirical=rig)
    summary = {name: error_stats(e).to_dict() for name, e in errors.items()}
    chin = transform_points(corpus.poses, landmarks["chin"])
    reach = float(np.linalg.norm(landmarks["chin"] - rig.frame[:3, 3]))
    measure = bijectivity_measure(chin, corpus.poses, rig.frame, reach)
    details = {
        **summary,
        "take_frames": int(len(take.poses)),
        "corpus_frames": int(len(corpus.poses)),
        "empirical_rig": rig.stats,
        "bijectivity_mm": {"median": float(np.median(measure)), "p99": float(np.percentile(measure, 99)),
                           "max": float(measure.max())},
        "inputs": {"corpus": corpus.source, "corpus_sha256": corpus.sha256, "take": take.source},
    }
    with atomic_outputs([out / name for name in REPORT_FILES], force=force) as (tj, te, tb, tc):
        tj.write_text(json.dumps(details, indent=2) + "\n", encoding="utf-8")
        plot_error_curves(errors, te, f"weighted vertex error on the held-out take ({len(take.poses)} frames)")
        plot_envelope_bijectivity(rig.envelope, chin, measure, tb, "Posselt's envelope: corpus chin points, Eq. 15")
        plot_envelope_centers(rig.envelope, rig.manifold.centers, tc,
                              f"Posselt's envelope and the {len(rig.manifold.centers)} RBF centres")
    return details


def run(args: argparse.Namespace) -> int:
    check_outputs([args.out / name for name in REPORT_FILES], args.force)
    corpus = load_corpus(args.corpus)
    take = load_corpus(args.test)
    landmarks = load_landmarks(args.landmarks)
    vertices = load_mesh_vertices(args.mesh)
    rig = fit_empirical_rig(corpus.poses, landmarks, n_centers=args.centers, progress=not args.quiet)
    details = write_report(args.out, rig, corpus, take, landmarks, vertices, args.force)
    if not args.quiet:
        print_table(details)
        print(f"report -> {args.out}")
    return 0


def print_table(details: dict) -> None:
    print(f"weighted vertex error on the held-out take ({details['take_frames']} frames, mm)")
    print(f"  {'rig':<10} {'mean':>9} {'p95':>9} {'max':>9}")
    for name in ("1dof", "3dof", "5dof", "empirical"):
        if name in details:
            s = details[name]
            print(f"  {name:<10} {s['mean_mm']:9.4f} {s['p95_mm']:9.4f} {s['max_mm']:9.4f}")


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
