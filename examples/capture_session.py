"""A TD's capture session on the synthetic subject, from images to a fitted rig.

What a TD does on capture day, end to end, with the synthetic subject and the
synthetic 8-camera renderer standing in for the studio:

1. render a short session: ChArUco calibration board views and a short jaw
   sequence with the four marker cubes (frame 0 has the teeth together);
2. calibrate the cameras from the board views (RMS reprojection per camera);
3. track the marker cubes into a corpus ``.npz`` (plus its quality log) with
   the *calibrated* cameras, reporting tracked and left-out frames;
4. fit a traditional 6-DOF rig to the tracked poses (a short corpus cannot span
   the envelope an empirical rig needs) and compare the tracked jaw poses with
   the renderer's ground truth by the front-weighted vertex error (paper §6.1).

The same steps are ``usdjaw capture render|calibrate|track``; this script calls
the public capture API directly. Small images and few frames keep it quick:

    python examples/capture_session.py --out /tmp/session [--frames 12] [--views 40] [--scale 0.5] [--workers 2]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from usdjaw.capture.calibrate import calibrate, compare_cameras
from usdjaw.capture.markers import BoardSpec, load_board
from usdjaw.capture.render import (
    board_target,
    calibration_board_poses,
    default_session,
    head_motion,
    render_calibration,
    render_sequence,
)
from usdjaw.capture.rig_layout import load_cubes, save_cameras
from usdjaw.capture.synthetic.subject import make_subject
from usdjaw.capture.track import track
from usdjaw.io.corpus import load_corpus
from usdjaw.io.tracking_files import write_track_outputs
from usdjaw.solve.evaluation import fit_and_evaluate
from usdjaw.solve.traditional import min_frames
from usdjaw.solve.vertex_error import weighted_vertex_error


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="session folder (overwritten)")
    parser.add_argument("--frames", type=int, default=12,
                        help=f"jaw sequence frames, frame 0 neutral; >= {min_frames('6dof')} (default 12)")
    parser.add_argument("--stride", type=int, default=4, help="take frames between rendered frames (default 4)")
    parser.add_argument("--views", type=int, default=40, help="ChArUco calibration views (default 40)")
    parser.add_argument("--scale", type=float, default=0.5, help="image scale, 1 = 1920x1200 (default 0.5)")
    parser.add_argument("--workers", type=int, default=1, help="tracking processes (default 1)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.frames < min_frames("6dof") or args.stride < 1 or args.views < 8 or not 0.1 <= args.scale <= 4:
        parser.error(f"need --frames >= {min_frames('6dof')} (the 6-DOF fit), --stride >= 1, --views >= 8, "
                     "--scale in [0.1, 4]")
    start = time.perf_counter()

    # 1. The session: subject, rig and cubes, a short jaw sequence and the board views.
    subject = make_subject("human_a", 60, args.seed, take_frames=max(60, args.frames * args.stride), noise=False)
    landmarks = subject.landmarks
    renderer = default_session(landmarks, scale=args.scale, seed=args.seed)
    rng = np.random.default_rng([args.seed, 7])
    skull = head_motion(args.frames, rng)
    jaw = subject.take.poses[:: args.stride][: args.frames].copy()
    jaw[0] = np.eye(4)  # the neutral frame the tracker measures the cube offsets at
    session = render_sequence(args.out, renderer, skull, jaw, force=True)
    board_poses = calibration_board_poses(renderer.cameras, board_target(landmarks), BoardSpec(), args.views, rng)
    views = render_calibration(args.out, renderer, BoardSpec(), board_poses, force=True)
    cam = renderer.cameras[0]
    print(f"rendered {args.frames} frames and {args.views} board views x {len(renderer.cameras)} cameras "
          f"({cam.width}x{cam.height}) -> {args.out}")

    # 2. Calibration from the board views alone (the true cameras are only used to report errors).
    cal = calibrate(views["images"], load_board(views["board"]))
    cameras_path = save_cameras(args.out / "cameras_calibrated.json", cal.cameras, force=True)
    errors = compare_cameras(cal.cameras, renderer.cameras)
    print(f"calibration ({cal.rejected} outlier corners rejected) -> {cameras_path}")
    for c in cal.cameras:
        print(f"  {c.name:<10} RMS {cal.rms[c.name]:.4f} px  {cal.corners[c.name]:5d} corners  "
              f"centre {errors[c.name]['center_mm']:.4f} mm  rotation {errors[c.name]['rotation_deg']:.5f} deg")
    print(f"calibration RMS max: {max(cal.rms.values()):.4f} px")

    # 3. Marker-cube tracking with the calibrated cameras into a corpus.
    layout = load_cubes(session["cubes"])
    result = track(session["images"], cal.cameras, layout, 0, workers=args.workers)
    corpus_path, log_path = args.out / "corpus.npz", args.out / "corpus_quality.csv"
    write_track_outputs(result, layout, corpus_path, log_path, force=True)
    for frame, reason in sorted(result.left_out.items()):
        print(f"  frame {frame} left out: {reason}")
    print(f"tracked frames: {len(result.frames)} of {len(result.all_frames)}, left out: {len(result.left_out)} "
          f"-> {corpus_path}")

    # 4. A traditional 6-DOF rig on the tracked corpus, and the tracked jaw against the ground truth.
    corpus = load_corpus(corpus_path)  # jaw relative to the skull, J = S^-1 J_world
    truth = load_corpus(session["truth"])
    frames = corpus.times.astype(int)
    vertices = np.asarray(subject.mandible.vertices, float)
    weights = landmarks.vertex_weights(vertices)
    jaw_error = weighted_vertex_error(corpus.poses, truth.poses[frames], vertices, weights)
    rig = fit_and_evaluate(corpus.poses, landmarks, "6dof", vertices)
    rig_error = weighted_vertex_error(rig.fit.poses, truth.poses[frames], vertices, weights)
    print(f"6-DOF rig fit to the tracked corpus: residual mean {rig.stats.mean_mm:.4f} mm, "
          f"max {rig.stats.max_mm:.4f} mm; rig vs ground truth mean {rig_error.mean():.4f} mm")
    print(f"mean jaw error: {jaw_error.mean():.4f} mm (max {jaw_error.max():.4f} mm, tracked vs ground truth)")
    print(f"done in {time.perf_counter() - start:.1f} s")
    return {"calibration_rms_px": max(cal.rms.values()), "jaw_error_mm": float(jaw_error.mean())}


if __name__ == "__main__":
    main()
