"""``usdjaw report``: traditional rigs vs the empirical rig on a held-out take (paper Fig. 8, 10).

With ``--retarget RIG``: the full and the reduced adaptation of RIG to a
target's poses, measured on the target's take (paper Fig. 12).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from usdjaw.cli.common import run_command
from usdjaw.cli.terminal import terminal_progress
from usdjaw.io.atomic import atomic_outputs, check_outputs
from usdjaw.io.corpus import load_corpus
from usdjaw.io.landmarks import load_landmarks
from usdjaw.io.mesh import load_mesh_vertices
from usdjaw.plot.report import (
    plot_envelope_bijectivity,
    plot_envelope_centers,
    plot_error_curves,
    plot_retarget,
)
from usdjaw.solve.bijectivity import bijectivity_measure
from usdjaw.solve.empirical_fit import fit_empirical_rig
from usdjaw.solve.evaluation import error_stats, held_out_errors
from usdjaw.solve.transforms import transform_points

__all__ = ["REPORT_FILES", "RETARGET_FILES", "build_parser", "main", "retarget_take_errors", "write_report",
           "write_retarget_report"]

REPORT_FILES = ("errors.json", "errors.png", "envelope_bijectivity.png", "envelope_centers.png")
RETARGET_FILES = ("retarget.json", "retarget.png")
RETARGET_MODES = ("full", "reduced")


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
    parser.add_argument("--preset", choices=tuple(RETARGET_PRESETS),
                        help="retarget weights of paper §6.2 (with --retarget; default human)")
    parser.add_argument("--landmarks", type=Path, required=True)
    parser.add_argument("--mesh", type=Path, required=True, help="mandible mesh for the error metric")
    parser.add_argument("--test", type=Path, required=True, help="held-out take .npz (ground-truth poses)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--centers", type=int, help="RBF centres (default: chosen by held-out error; with "
                        "--retarget, the reference rig's count)")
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
        "take_frames": len(take.poses),
        "corpus_frames": len(corpus.poses),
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


def retarget_take_errors(rig, take_poses, landmarks, vertices) -> np.ndarray:
    """Per-frame weighted vertex error (T,) of ``rig`` driven by the take's chin points (the report's metric)."""
    return held_out_errors(take_poses, take_poses, landmarks, vertices, rigs=(), empirical=rig)["empirical"]


def write_retarget_report(out: Path, results: dict, take, landmarks, vertices, title: str, inputs: dict,
                          points=None, force=False) -> dict:
    """Measure adapted rigs on the target's take and write ``retarget.json``/``retarget.png``; returns the JSON.

    ``results`` maps ``"full"``/``"reduced"`` to :class:`~usdjaw.solve.retarget.RetargetResult`.
    """
    errors = {mode: retarget_take_errors(r.rig, take.poses, landmarks, vertices) for mode, r in results.items()}
    first = next(iter(results.values()))
    details = {
        **{mode: error_stats(e).to_dict() for mode, e in errors.items()},
        "take_frames": len(take.poses),
        "alignment_scale": first.scale,
        "pose_errors": {mode: r.pose_errors for mode, r in results.items()},
        "inputs": inputs,
    }
    with atomic_outputs([out / name for name in RETARGET_FILES], force=force) as (tj, tp):
        tj.write_text(json.dumps(details, indent=2) + "\n", encoding="utf-8")
        # The bent envelope depends on the chin points only, so it is the same for both adaptations.
        plot_retarget(first.aligned_envelope, first.rig.envelope, errors, tp, title,
                      source_label="reference envelope (aligned, T_C)", adapted_label="adapted envelope",
                      points=points)
    return details


def run_retarget(args: argparse.Namespace) -> int:
    # Imported here: USD loads only in this mode.
    from usdjaw.author.rig_files import load_rig
    from usdjaw.io.target_poses import load_target_poses
    from usdjaw.solve.retarget import retarget_rig

    check_outputs([args.out / name for name in RETARGET_FILES], args.force)
    reference = load_rig(args.retarget)
    target = load_target_poses(args.poses)
    take = load_corpus(args.test)
    landmarks = load_landmarks(args.landmarks)
    vertices = load_mesh_vertices(args.mesh)
    # The target's neutral frame: the poses file's own landmarks (as `usdjaw retarget` uses), else --landmarks.
    adapt_landmarks = target.landmarks if target.landmarks is not None else landmarks
    results = {
        mode: retarget_rig(reference, target.poses, landmarks=adapt_landmarks, mode=mode, weights=args.preset,
                           n_centers=args.centers, progress=terminal_progress(args.quiet))
        for mode in RETARGET_MODES
    }
    inputs = {
        "rig": str(args.retarget),
        "poses": target.source,
        "poses_sha256": target.sha256,
        "preset": args.preset,
        "adaptation_landmarks": "poses" if target.landmarks is not None else "landmarks",
        "take": take.source,
        "take_sha256": take.sha256,
        "landmarks": str(args.landmarks),
        "mesh": str(args.mesh),
    }
    title = f"retargeting {args.retarget.name} to {args.poses.name} ({args.preset} weights, paper Fig. 12)"
    points = np.array([p.chin for p in target.poses])
    details = write_retarget_report(args.out, results, take, landmarks, vertices, title, inputs, points, args.force)
    if not args.quiet:
        print_retarget_table(details)
        print(f"retarget report -> {args.out}")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.retarget is not None:
        return run_retarget(args)
    check_outputs([args.out / name for name in REPORT_FILES], args.force)
    corpus = load_corpus(args.corpus)
    take = load_corpus(args.test)
    landmarks = load_landmarks(args.landmarks)
    vertices = load_mesh_vertices(args.mesh)
    rig = fit_empirical_rig(corpus.poses, landmarks, n_centers=args.centers, progress=terminal_progress(args.quiet))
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


def print_retarget_table(details: dict) -> None:
    print(f"adapted rigs on the target's take ({details['take_frames']} frames, weighted vertex error, mm)")
    print(f"  {'adaptation':<10} {'mean':>9} {'p95':>9} {'max':>9}")
    for name in RETARGET_MODES:
        if name in details:
            s = details[name]
            print(f"  {name:<10} {s['mean_mm']:9.4f} {s['p95_mm']:9.4f} {s['max_mm']:9.4f}")


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
