"""``usdjaw fit``: fit a jaw rig to a corpus of poses."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from usdjaw.cli.common import run_command
from usdjaw.errors import CorpusError
from usdjaw.io.atomic import check_outputs
from usdjaw.io.corpus import load_corpus
from usdjaw.io.fit_files import fit_output_paths, write_fit_outputs
from usdjaw.io.landmarks import load_landmarks
from usdjaw.io.mesh import load_mesh_vertices
from usdjaw.solve.evaluation import fit_and_evaluate
from usdjaw.solve.traditional import TRADITIONAL_RIGS, min_frames

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdjaw fit",
        description="Fit a traditional jaw rig (paper Eq. 6-8) to a corpus of jaw poses; "
        "writes DIR/fit.json (rig, fitted origin, error summary) and DIR/fit.npz "
        "(poses, params, errors per frame).",
    )
    parser.add_argument("corpus", type=Path, help="corpus .npz with 'poses' (F,4,4)")
    parser.add_argument("--landmarks", type=Path, required=True, help="landmarks JSON (condyles, chin)")
    parser.add_argument("--mesh", type=Path, help="mandible mesh for the error metric (OBJ/PLY/STL)")
    parser.add_argument("--rig", choices=TRADITIONAL_RIGS, default="3dof", help="rig to fit (default 3dof)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--force", action="store_true", help="overwrite existing outputs")
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    return parser


def run(args: argparse.Namespace) -> int:
    # Refuse existing outputs and bad inputs before spending time on the fit.
    check_outputs(fit_output_paths(args.out), args.force)
    corpus = load_corpus(args.corpus)
    landmarks = load_landmarks(args.landmarks)
    vertices = load_mesh_vertices(args.mesh) if args.mesh else None
    if len(corpus) < min_frames(args.rig):
        raise CorpusError(
            f"{corpus.source}: {len(corpus)} frames, but the {args.rig} rig needs at least "
            f"{min_frames(args.rig)} (its per-frame DOF plus the 3 of the origin)"
        )
    result = fit_and_evaluate(corpus.poses, landmarks, args.rig, vertices, progress=not args.quiet)
    provenance = {
        "corpus": str(args.corpus),
        "corpus_sha256": corpus.sha256,
        "landmarks": str(args.landmarks),
        "mesh": str(args.mesh) if args.mesh else None,
    }
    paths = write_fit_outputs(args.out, result, provenance, force=args.force)
    if not args.quiet:
        s = result.stats
        print(
            f"{args.rig}: mean {s.mean_mm:.4f} mm, p95 {s.p95_mm:.4f} mm, max {s.max_mm:.4f} mm "
            f"over {len(corpus)} frames -> {paths[0].parent}"
        )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
