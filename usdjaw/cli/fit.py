"""``usdjaw fit``: fit a jaw rig to a corpus of poses."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from usdjaw.cli.common import run_command
from usdjaw.cli.terminal import terminal_progress
from usdjaw.errors import CorpusError, InputError
from usdjaw.io.atomic import check_outputs
from usdjaw.io.corpus import load_corpus
from usdjaw.io.fit_files import fit_output_paths, write_fit_outputs
from usdjaw.io.landmarks import load_landmarks
from usdjaw.io.mesh import load_mesh
from usdjaw.solve.evaluation import evaluate_empirical, fit_and_evaluate
from usdjaw.solve.traditional import TRADITIONAL_RIGS, min_frames

__all__ = ["build_parser", "main"]

RIGS = ("empirical",) + TRADITIONAL_RIGS


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdjaw fit",
        description="Fit a jaw rig to a corpus of jaw poses. The empirical rig (default) is written as a USD "
        "character with -o RIG.usda; --out DIR writes fit.json (rig, origin, error summary) and fit.npz "
        "(poses, params, errors per frame) for any rig.",
    )
    parser.add_argument("corpus", type=Path, help="corpus .npz with 'poses' (F,4,4)")
    parser.add_argument("--landmarks", type=Path, required=True, help="landmarks JSON (condyles, chin)")
    parser.add_argument("--mesh", type=Path, help="mandible mesh (OBJ/PLY/STL): the character's and the error metric's")
    parser.add_argument("--skull", type=Path, help="skull mesh for the character (optional)")
    parser.add_argument("--rig", choices=RIGS, default="empirical", help="rig to fit (default empirical)")
    parser.add_argument("-o", "--output", type=Path, help="rig file to write (.usda), empirical rig only")
    parser.add_argument("--out", type=Path, help="folder for fit.json and fit.npz")
    parser.add_argument("--centers", type=int, help="RBF centres (default: chosen by held-out error)")
    parser.add_argument("--force", action="store_true", help="overwrite existing outputs")
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    return parser


def _check_request(args: argparse.Namespace) -> list[Path]:
    outputs = fit_output_paths(args.out) if args.out else []
    if args.rig == "empirical":
        if args.output is None and args.out is None:
            raise InputError("say where the rig goes: -o RIG.usda and/or --out DIR")
        if args.output is not None:
            if args.mesh is None:
                raise InputError("the rig file is a character: give the mandible with --mesh")
            outputs.append(args.output)
    elif args.output is not None:
        raise InputError(f"-o writes the empirical rig; the {args.rig} rig is written with --out DIR")
    elif args.out is None:
        raise InputError(f"the {args.rig} rig is written with --out DIR")
    return outputs


def run(args: argparse.Namespace) -> int:
    # Refuse bad requests, existing outputs and bad inputs before spending time on the fit.
    check_outputs(_check_request(args), args.force)
    corpus = load_corpus(args.corpus)
    landmarks = load_landmarks(args.landmarks)
    mandible = load_mesh(args.mesh) if args.mesh else None
    skull = load_mesh(args.skull) if args.skull else None
    vertices = None if mandible is None else np.asarray(mandible.vertices, dtype=np.float64)
    if args.rig != "empirical" and len(corpus) < min_frames(args.rig):
        raise CorpusError(
            f"{corpus.source}: {len(corpus)} frames, but the {args.rig} rig needs at least "
            f"{min_frames(args.rig)} (its per-frame DOF plus the 3 of the origin)"
        )
    provenance = {
        "corpus": str(args.corpus),
        "corpus_sha256": corpus.sha256,
        "landmarks": str(args.landmarks),
        "mesh": str(args.mesh) if args.mesh else None,
    }
    if args.rig == "empirical":
        result = _fit_empirical(args, corpus, landmarks, mandible, skull, vertices, provenance)
    else:
        result = fit_and_evaluate(corpus.poses, landmarks, args.rig, vertices, progress=terminal_progress(args.quiet))
    if args.out:
        write_fit_outputs(args.out, result, provenance, force=args.force)
    if not args.quiet:
        s = result.stats
        where = ", ".join(str(p) for p in (args.output, args.out) if p)
        print(
            f"{args.rig}: mean {s.mean_mm:.4f} mm, p95 {s.p95_mm:.4f} mm, max {s.max_mm:.4f} mm "
            f"over {len(corpus)} frames -> {where}"
        )
    return 0


def _fit_empirical(args, corpus, landmarks, mandible, skull, vertices, provenance):
    # Imported here: the traditional rigs need neither USD nor the RBF machinery.
    from usdjaw.solve.bijectivity import bijectivity_measure
    from usdjaw.solve.empirical_fit import fit_empirical_rig
    from usdjaw.solve.transforms import transform_points

    rig = fit_empirical_rig(corpus.poses, landmarks, n_centers=args.centers, progress=terminal_progress(args.quiet))
    result = evaluate_empirical(rig, corpus.poses, landmarks, vertices)
    if args.output:
        from usdjaw.author.rig_files import write_rig_asset

        chin = transform_points(corpus.poses, landmarks["chin"])
        reach = float(np.linalg.norm(landmarks["chin"] - rig.frame[:3, 3]))
        measure = bijectivity_measure(chin, corpus.poses, rig.frame, reach)
        write_rig_asset(args.output, rig, mandible, skull, bijectivity=(chin, measure),
                        corpus_sha256=corpus.sha256, source=provenance, force=args.force)
    return result


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
