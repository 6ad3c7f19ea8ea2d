"""``usdjaw demo``: the whole pipeline on the built-in synthetic subject."""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from usdjaw.capture.rig_layout import default_rig
from usdjaw.capture.session import CAPTURE_FILES, capture_corpus, capture_files
from usdjaw.capture.synthetic.anatomy import DEFAULT_SUBJECT, PRESETS, get_anatomy
from usdjaw.capture.synthetic.subject import (
    SUBJECT_FILES,
    SyntheticSubject,
    make_subject,
    write_subject,
)
from usdjaw.capture.synthetic.tmj import TMJModel
from usdjaw.cli.common import run_command
from usdjaw.cli.report import REPORT_FILES, print_table, write_report
from usdjaw.cli.terminal import TerminalProgress
from usdjaw.errors import CaptureError
from usdjaw.io.atomic import atomic_outputs, check_outputs
from usdjaw.io.corpus import Corpus, load_corpus, save_corpus
from usdjaw.io.fit_files import fit_output_paths, write_fit_outputs
from usdjaw.solve.empirical_fit import fit_empirical_rig
from usdjaw.solve.evaluation import fit_and_evaluate
from usdjaw.solve.frame import jaw_frame
from usdjaw.solve.traditional import TRADITIONAL_RIGS
from usdjaw.solve.transforms import transform_points
from usdjaw.solve.vertex_error import vertex_weights, weighted_vertex_error

__all__ = ["build_parser", "main"]

#: The corpus the rigs are fitted to when the capture stage runs (in ``OUT/capture``).
FIT_CORPUS = "fit_corpus.npz"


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


def run(args: argparse.Namespace) -> int:
    from usdjaw.author.bake import write_animation
    from usdjaw.author.controls import ControlCurves
    from usdjaw.author.rig_files import write_rig_asset
    from usdjaw.author.validate import has_errors, validate_file

    subject_dir, capture_dir = args.out / "subject", args.out / "capture"
    fit_dirs = {rig: args.out / f"fit_{rig}" for rig in TRADITIONAL_RIGS}
    report_dir, rig_path, anim_path = args.out / "report", args.out / "jaw_rig.usda", args.out / "take_anim.usda"
    target_name = "human_b" if args.subject != "human_b" else "human_a"
    target_dir, target_rig_path = args.out / "retarget" / target_name, args.out / "retarget" / f"{target_name}_rig.usda"
    outputs = [subject_dir / n for n in SUBJECT_FILES.values()]
    outputs += [p for d in fit_dirs.values() for p in fit_output_paths(d)]
    outputs += [report_dir / n for n in REPORT_FILES] + [rig_path, anim_path, target_rig_path]
    outputs += [target_dir / n for n in SUBJECT_FILES.values()]
    if args.capture:
        outputs += _capture_outputs(args, capture_dir)
    check_outputs(outputs, args.force)

    start = time.perf_counter()
    stages = 6 if args.capture else 5
    print(f"[1/{stages}] simulating {args.frames} frames of subject {args.subject!r} ...", flush=True)
    subject = make_subject(args.subject, args.frames, args.seed)
    paths = write_subject(subject, subject_dir, force=args.force)
    corpus, take = load_corpus(paths["corpus"]), load_corpus(paths["take"])
    vertices = np.asarray(subject.mandible.vertices, dtype=np.float64)
    provenance = {"corpus": str(paths["corpus"]), "landmarks": str(paths["landmarks"]), "mesh": str(paths["mandible"])}
    capture_lines = []
    if args.capture:
        steps = "calibrating, tracking" if args.capture_views else "tracking with the true cameras"
        print(f"[2/{stages}] capture: filming {args.capture} corpus frames with 8 cameras, {steps} ...", flush=True)
        corpus, capture_lines = _capture_stage(args, capture_dir, subject, corpus, vertices)
        provenance.update(corpus=corpus.source, capture=str(capture_dir / CAPTURE_FILES["corpus"]))

    print(f"[{stages - 3}/{stages}] fitting the {', '.join(TRADITIONAL_RIGS)} rigs ...", flush=True)
    rows = []
    for rig_name in TRADITIONAL_RIGS:
        t0 = time.perf_counter()
        result = fit_and_evaluate(corpus.poses, subject.landmarks, rig_name, vertices, progress=TerminalProgress())
        write_fit_outputs(fit_dirs[rig_name], result, provenance, force=args.force)
        rows.append((rig_name, result.stats, time.perf_counter() - t0))

    print(f"[{stages - 2}/{stages}] fitting the empirical rig and evaluating every rig on the held-out take ...",
          flush=True)
    t0 = time.perf_counter()
    rig = fit_empirical_rig(corpus.poses, subject.landmarks, progress=TerminalProgress())
    empirical_seconds = time.perf_counter() - t0
    details = write_report(report_dir, rig, corpus, take, subject.landmarks, vertices, force=args.force)

    print(f"[{stages - 1}/{stages}] writing the rig as a USD character and baking the take's chin track ...",
          flush=True)
    write_rig_asset(rig_path, rig, subject.mandible, subject.skull, corpus_sha256=corpus.sha256,
                    source=provenance, force=args.force)
    chin = transform_points(take.poses, subject.landmarks["chin"])
    poses, _ = rig.pose_from_chin(chin)
    write_animation(anim_path, rig_path, take.times, poses, rig.frame,
                    controls=ControlCurves(take.times, chin, "chin"), force=args.force)
    print(f"[{stages}/{stages}] retargeting the rig to subject {target_name!r} from its five extremal poses ...",
          flush=True)
    retargeted = _retarget_stage(args, rig, rig_path, target_name, target_dir, target_rig_path)
    problems = [i for p in (rig_path, anim_path, target_rig_path) for i in validate_file(p) if has_errors([i])]

    for line in capture_lines:
        print(line)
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
    if args.capture:
        print(f"  capture           {capture_dir} (images/, calib/, {CAPTURE_FILES['corpus']}, "
              f"{CAPTURE_FILES['log']}, {FIT_CORPUS} = the corpus the rigs were fitted to)")
    print(f"  traditional fits  {', '.join(str(d) for d in fit_dirs.values())}")
    print(f"  report            {report_dir} ({', '.join(REPORT_FILES)})")
    print(f"  rig (USD)         {rig_path}   usdview: PXR_PLUGINPATH_NAME=$(usdjaw plugin-path)")
    print(f"  take animation    {anim_path}")
    print(f"  retargeted rig    {target_rig_path} (subject files in {target_dir}); on {target_name}'s take: "
          f"mean {retargeted.mean_mm:.4f} mm, p95 {retargeted.p95_mm:.4f} mm (full adaptation)")
    print(f"  validation        {'clean' if not problems else f'{len(problems)} error(s)'}")
    print(f"done in {time.perf_counter() - start:.1f} s")
    return 0 if not problems else 1


def _retarget_stage(args, rig, rig_path, target_name, target_dir, target_rig_path):
    """Adapt the rig to another preset from its five extremal poses; its error on that subject's own take."""
    from usdjaw.author.rig_files import write_rig_asset
    from usdjaw.io.target_poses import load_target_poses
    from usdjaw.solve.evaluation import error_stats
    from usdjaw.solve.retarget import retarget_rig

    target = make_subject(target_name, 600, args.seed)
    paths = write_subject(target, target_dir, force=args.force)
    poses = load_target_poses(paths["extremal"])
    result = retarget_rig(rig, poses.poses, landmarks=poses.landmarks, mode="full", progress=TerminalProgress())
    write_rig_asset(target_rig_path, result.rig, target.mandible, target.skull, force=args.force,
                    source={"retargeted_from": str(rig_path), "poses": poses.source, "poses_sha256": poses.sha256,
                            "mode": "full", "preset": "human"},
                    comment=f"usdjaw jaw rig retargeted from {rig_path.name} to {target_name}'s five extremal poses "
                            "(full adaptation, human weights)")
    lm = target.landmarks
    take = target.take.poses
    adapted, _ = result.rig.pose_from_chin(transform_points(take, lm["chin"]))
    weights = vertex_weights(target.mandible.vertices, jaw_frame(lm["condyle_left"], lm["condyle_right"], lm["chin"]),
                             lm["chin"])
    return error_stats(weighted_vertex_error(adapted, take, target.mandible.vertices, weights))


def _capture_outputs(args: argparse.Namespace, capture_dir: Path) -> list[Path]:
    """The capture stage's outputs (checked before any work), after validating its options."""
    if not 2 <= args.capture <= args.frames:
        raise CaptureError(f"--capture {args.capture}: film between 2 and --frames ({args.frames}) corpus frames")
    if args.capture_views < 0 or args.workers < 1 or not 0.1 <= args.capture_scale <= 4:
        raise CaptureError("--capture-views must be >= 0, --workers >= 1 and --capture-scale in [0.1, 4]")
    cameras = default_rig(TMJModel(get_anatomy(args.subject)).landmarks(), args.capture_scale)
    return capture_files(capture_dir, cameras, args.capture, args.capture_views) + [capture_dir / FIT_CORPUS]


def _capture_stage(
    args: argparse.Namespace, capture_dir: Path, subject: SyntheticSubject, corpus: Corpus, vertices: np.ndarray
) -> tuple[Corpus, list[str]]:
    """Film, calibrate and track ``--capture`` corpus frames; put the tracked poses into the fitted corpus.

    A few dozen frames cannot span Posselt's envelope on their own, so the
    tracked poses replace the simulated measurements of the same frames in the
    synthetic corpus (frames the tracker left out keep theirs).

    Returns
    -------
    corpus : Corpus
        Read back from ``capture/fit_corpus.npz``.
    lines : list of str
        The stage's summary, printed with the results.
    """
    lm = subject.landmarks
    frames = np.linspace(0, len(corpus) - 1, args.capture).round().astype(int)  # distinct: capture <= frames
    captured = capture_corpus(capture_dir, lm, subject.corpus.poses[frames], scale=args.capture_scale,
                              seed=args.seed, calib_views=args.capture_views, workers=args.workers,
                              force=args.force, progress=True)
    tracked = captured.tracked
    kept = frames[tracked.frames]
    poses = corpus.poses.copy()
    poses[kept] = tracked.jaw
    fit_path = capture_dir / FIT_CORPUS
    with atomic_outputs([fit_path], force=args.force) as (tmp,):
        save_corpus(tmp, poses, corpus.times)

    weights = vertex_weights(vertices, jaw_frame(lm["condyle_left"], lm["condyle_right"], lm["chin"]), lm["chin"])
    truth = subject.corpus.poses[kept]
    tracked_err = weighted_vertex_error(tracked.jaw, truth, vertices, weights)
    simulated_err = weighted_vertex_error(subject.corpus_poses[kept], truth, vertices, weights)
    cam = captured.renderer.cameras[0]
    lines = ["", (f"capture ({len(frames)} corpus frames x {len(captured.renderer.cameras)} cameras of "
                  f"{cam.width}x{cam.height}, frame 0 neutral)")]
    if captured.calibration is not None:
        lines.append(f"  calibration from {args.capture_views} ChArUco views: RMS max "
                     f"{max(captured.calibration.rms.values()):.4f} px")
    else:
        lines.append("  tracked with the renderer's true cameras (no calibration)")
    lines.append(f"  tracked {len(kept)} of {len(frames)} frames; left out: "
                 + (", ".join(f"{frames[f]} ({why})" for f, why in sorted(tracked.left_out.items())) or "none"))
    lines.append(f"  jaw vs ground truth, weighted vertex error mean / max: tracked {tracked_err.mean():.4f} / "
                 f"{tracked_err.max():.4f} mm, simulated capture noise {simulated_err.mean():.4f} / "
                 f"{simulated_err.max():.4f} mm")
    lines.append(f"  the {len(kept)} tracked poses replace their simulated measurements in the {len(corpus)}-frame "
                 f"corpus every rig below is fitted to ({fit_path}); {len(frames)} frames alone cannot span the "
                 "envelope")
    return load_corpus(fit_path), lines


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser, run, argv)
