"""Does tracking cost rig accuracy? Empirical rigs from a tracked corpus and from its ground truth, on the take.

Issue 6 target: a rig fitted from the tracked corpus predicts the ground-truth
take within 0.02 mm of the rig fitted from the true corpus.

The synthetic subject's whole capture corpus of ``--frames`` frames (border
movements first, then frontal sweeps, chewing, speech and exploration, so
even a short corpus spans Posselt's envelope; frame 0 is the neutral rest) is
filmed through the 8-camera rig under a slow head sway, the cameras are
calibrated from ``--views`` ChArUco views (0: track with the true cameras),
and the marker cubes are tracked into a corpus. Then
``usdjaw.solve.fit_empirical_rig`` is run, with the same settings, on the
tracked poses and on the true poses of the frames that were tracked, and both
rigs are driven by the chin points of the subject's held-out take and compared
with its ground truth by the front-weighted vertex error (paper §6.1).

The number of RBF centres is chosen by held-out error as in ``usdjaw fit``,
among the counts the corpus is long enough for. Printed: calibration RMS,
tracked-vs-true jaw error of the corpus, both rigs' take errors, their
difference, the mean distance between the two rigs' poses, and run times.

The defaults, 1200 frames (50 s of capture) at 960x600 (the tests' image
size), took 6 min on 2 cores (render 219 s, tracking 115 s with 2 workers)
and gave +0.0042 mm (tracked corpus 0.0137 mm from the truth). 600 frames
gave +0.020 mm with an earlier tracker, right at the target: the few take
frames that differ most (up to 1 mm) lie in gaps of so short a corpus (no
corpus chin within 3 mm), where the 96-centre maps of the two corpora
interpolate differently.

    python benchmarks/capture_rig.py [--frames 1200] [--scale 0.5] [--views 40] [--workers 2] [--seed 0] [--out DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    from usdjaw.capture.session import capture_corpus, compare_fitted_rigs
    from usdjaw.cli.terminal import TerminalProgress
    from usdjaw.capture.synthetic.subject import make_subject
    from usdjaw.solve.manifold import CENTER_COUNTS, MIN_POINTS_PER_CENTER
    from usdjaw.solve.vertex_error import weighted_vertex_error

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1200, help="corpus frames to film and track (default 1200)")
    ap.add_argument("--scale", type=float, default=0.5, help="image scale, 1 = 1920x1200 (default 0.5)")
    ap.add_argument("--views", type=int, default=40, help="ChArUco views, 0 = true cameras (default 40)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, help="keep the rendered session and tracked corpus here, overwritten (default: discard)")
    args = ap.parse_args()

    start = time.perf_counter()
    subject = make_subject("human_a", args.frames, args.seed, noise=False)
    lm = subject.landmarks
    vertices = np.asarray(subject.mandible.vertices, float)
    with tempfile.TemporaryDirectory() as tmp:
        captured = capture_corpus(args.out or tmp, lm, subject.corpus.poses, scale=args.scale, seed=args.seed,
                                  calib_views=args.views, workers=args.workers, force=True, progress=TerminalProgress())
    tracked = captured.tracked
    truth = subject.corpus.poses[tracked.frames]
    cam = captured.renderer.cameras[0]
    print(f"\ncorpus: {args.frames} frames x {len(captured.renderer.cameras)} cameras of {cam.width}x{cam.height}; "
          f"{len(tracked.frames)} tracked, {len(tracked.left_out)} left out")
    for frame, reason in sorted(tracked.left_out.items()):
        print(f"  frame {frame} left out: {reason}")
    if captured.calibration is not None:
        print(f"calibration from {args.views} views: RMS max {max(captured.calibration.rms.values()):.4f} px")
    else:
        print("tracked with the renderer's true cameras (no calibration)")
    w = lm.vertex_weights(vertices)
    jaw_err = weighted_vertex_error(tracked.jaw, truth, vertices, w)
    print(f"tracked vs true corpus: weighted vertex error mean {jaw_err.mean():.4f} mm, max {jaw_err.max():.4f} mm")

    # choose_center_count fits every candidate on 80 % of the frames and refuses
    # fewer than MIN_POINTS_PER_CENTER points per centre: offer only what fits.
    candidates = tuple(n for n in CENTER_COUNTS if MIN_POINTS_PER_CENTER * n <= 0.8 * len(truth))
    t = time.perf_counter()
    cmp = compare_fitted_rigs(tracked.jaw, truth, subject.take.poses, lm, vertices, candidates=candidates)
    t_fit = time.perf_counter() - t
    print(f"\nempirical rigs on the held-out take ({len(subject.take.poses)} frames), weighted vertex error, mm:")
    print(f"  {'fitted on':<16} {'centres':>7} {'mean':>8} {'p95':>8} {'max':>8}")
    for name, rig, e in (("tracked corpus", cmp.tracked_rig, cmp.tracked_errors),
                         ("true corpus", cmp.true_rig, cmp.true_errors)):
        print(f"  {name:<16} {len(rig.manifold.centers):7d} {e.mean():8.4f} {np.percentile(e, 95):8.4f} {e.max():8.4f}")
    print(f"  difference of the means (tracked - true): {cmp.difference_mm:+.4f} mm   (target |d| <= 0.02 mm)")
    print(f"  distance between the two rigs' take poses: mean {cmp.between.mean():.4f} mm, "
          f"max {cmp.between.max():.4f} mm")
    secs = captured.seconds
    print(f"\nseconds: render {secs['render']:.0f}, calibrate {secs.get('calibrate', 0.0):.0f}, "
          f"track {secs['track']:.0f} ({args.workers} workers), both fits {t_fit:.0f}; "
          f"total {time.perf_counter() - start:.0f}")


if __name__ == "__main__":
    main()
