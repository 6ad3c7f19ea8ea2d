"""usdjaw's camera calibration against OpenCV 5's multi-view calibration, on the same ChArUco views, in one run.

Renders ``--views`` ChArUco board views through the paper's 8-camera rig
(1920x1200 at ``--scale 1``), finds the board corners once
(``usdjaw.capture.calibrate.detect_views``), and at 20, 40 and all views
calibrates the rig with usdjaw (``calibrate_views``: intrinsics per camera,
extrinsics chained over co-visible views, one Ceres bundle adjustment of
everything, outlier rejection) and with ``cv2.calibrateMultiview``
(``usdjaw.capture.calibrate_peer.opencv_multiview``), both from the first N
views. Against the renderer's true cameras (after a rigid Kabsch alignment
of the centres, the board fixing the scale) it prints per calibrator the
camera-centre error (mean and max over the cameras, mm), the orientation
error (mean and max, deg) and the RMS reprojection of every corner with each
view's board pose refitted to the calibrated cameras (the same scoring for
both, ``rig_reprojection_rms``), and the wall clock.

Target (issue 17): usdjaw <= the peer on every row.

    python benchmarks/calibration.py [--views 96] [--scale 1] [--counts 20,40,96]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def compare(views, spec, truth, counts):
    """Rows of (views, calibrator, centre mean, centre max, rotation mean, rotation max, RMS px, seconds)."""
    from usdjaw.capture.calibrate import calibrate_views, compare_cameras
    from usdjaw.capture.calibrate_peer import opencv_multiview, rig_reprojection_rms

    rows = []
    for n in counts:
        subset = views.first(n)
        for name, run in (("usdjaw", lambda: calibrate_views(subset, spec).cameras),
                          ("opencv", lambda: opencv_multiview(subset, spec))):
            t = time.perf_counter()
            cameras = run()
            seconds = time.perf_counter() - t
            errors = compare_cameras(cameras, truth).values()
            centre = np.array([e["center_mm"] for e in errors])
            rotation = np.array([e["rotation_deg"] for e in errors])
            rows.append((n, name, centre.mean(), centre.max(), rotation.mean(), rotation.max(),
                         rig_reprojection_rms(cameras, subset, spec), seconds))
    return rows


def table(rows) -> str:
    lines = [f"{'views':>5} {'calibrator':<10} {'centre mm':>19} {'orientation deg':>19} {'RMS px':>8} {'s':>6}",
             f"{'':>5} {'':<10} {'mean':>9} {'max':>9} {'mean':>9} {'max':>9}"]
    for n, name, cm, cx, rm, rx, rms, s in rows:
        lines.append(f"{n:>5} {name:<10} {cm:9.4f} {cx:9.4f} {rm:9.5f} {rx:9.5f} {rms:8.4f} {s:6.1f}")
    return "\n".join(lines)


def verdict(rows) -> list[str]:
    """Per view count, the columns where usdjaw is worse than the peer (empty: usdjaw <= peer everywhere)."""
    out = []
    by = {(n, name): r for n, name, *r in rows}
    for n in sorted({r[0] for r in rows}):
        ours, peer = by[(n, "usdjaw")], by[(n, "opencv")]
        worse = [label for label, a, b in zip(("centre mean", "centre max", "orientation mean", "orientation max",
                                               "RMS"), ours[:5], peer[:5]) if a > b]
        out.append(f"{n} views: " + ("usdjaw <= OpenCV on every column" if not worse
                                     else "usdjaw worse on " + ", ".join(worse)))
    return out


def main() -> None:
    from usdjaw.capture.calibrate import detect_views
    from usdjaw.capture.markers import BoardSpec
    from usdjaw.capture.render import board_target, calibration_board_poses, default_session, render_calibration
    from usdjaw.capture.synthetic.subject import make_subject

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=96)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--counts", default="20,40,96", help="view counts to compare at (each <= --views)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    counts = [min(int(c), args.views) for c in args.counts.split(",")]

    subject = make_subject("human_a", 60, args.seed, take_frames=60, noise=False)
    renderer = default_session(subject.landmarks, scale=args.scale, seed=args.seed)
    spec = BoardSpec()
    poses = calibration_board_poses(renderer.cameras, board_target(subject.landmarks), spec, args.views,
                                    np.random.default_rng(args.seed))
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        paths = render_calibration(Path(tmp), renderer, spec, poses)
        print(f"rendered {args.views} views x {len(renderer.cameras)} cameras "
              f"({renderer.cameras[0].width}x{renderer.cameras[0].height}) in {time.perf_counter() - t:.1f} s")
        t = time.perf_counter()
        views = detect_views(paths["images"], spec)
        pairs = sum(len(d) for d in views.detections.values())
        whole = sum(len(ids) == len(spec.board().getChessboardCorners()) for d in views.detections.values()
                    for ids, _ in d.values())
        print(f"ChArUco corners found in {time.perf_counter() - t:.1f} s: {pairs} camera-view pairs, "
              f"{whole} with the whole board (OpenCV gets those)\n")
    rows = compare(views, spec, renderer.cameras, counts)
    print(table(rows))
    print()
    for line in verdict(rows):
        print(line)


if __name__ == "__main__":
    main()
