"""Time and memory of retargeting, both modes, and their accuracy on the target's held-out take.

The reference rig is fitted on the default synthetic human (``--frames``, not
timed) and written to a rig file; each mode then runs in its own process,
timed from loading the rig file and the poses file to the adapted rig in
memory (alignment, envelope deformation, the pyceres solve, the rig fit and
the RBF regression). Peak memory is that process's max RSS.

Targets: <= 30 s and < 2 GB per mode.

    python benchmarks/retarget.py [--frames 9000] [--target human_b]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def prepare(folder: Path, frames: int, target: str) -> None:
    from usdjaw.author.rig_files import write_rig_asset
    from usdjaw.capture.synthetic import make_subject, write_subject
    from usdjaw.solve.empirical_fit import fit_empirical_rig

    source = make_subject("human_a", frames=frames)
    write_rig_asset(folder / "rig.usda", fit_empirical_rig(source.corpus_poses, source.landmarks), source.mandible)
    write_subject(make_subject(target, frames=3000), folder / "target")


def worker(folder: Path, mode: str, target: str) -> None:
    from usdjaw.author.rig_files import load_rig
    from usdjaw.capture.synthetic import make_subject
    from usdjaw.io.target_poses import load_target_poses
    from usdjaw.solve.retarget import retarget_rig
    from usdjaw.solve.transforms import transform_points
    from usdjaw.solve.vertex_error import weighted_vertex_error

    t0 = time.perf_counter()
    poses = load_target_poses(folder / "target" / "extremal_poses.json")
    result = retarget_rig(load_rig(folder / "rig.usda"), poses.poses, landmarks=poses.landmarks, mode=mode,
                          weights="creature" if target == "creature" else "human")
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    subject = make_subject(target, frames=3000)
    lm = subject.landmarks
    rig_poses, _ = result.rig.pose_from_chin(transform_points(subject.take.poses, lm.chin))
    v = subject.mandible.vertices
    w = lm.vertex_weights(v)
    err = weighted_vertex_error(rig_poses, subject.take.poses, v, w)
    print(json.dumps({"seconds": seconds, "peak_mb": peak, "mean_mm": float(err.mean()),
                      "p95_mm": float(np.percentile(err, 95)), "max_mm": float(err.max())}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=9000)
    parser.add_argument("--target", default="human_b", choices=("human_b", "creature"))
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--folder", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args.folder, args.worker, args.target)
        return
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        prepare(folder, args.frames, args.target)
        results = {}
        for mode in ("full", "reduced"):
            out = subprocess.run(
                [sys.executable, __file__, "--worker", mode, "--folder", str(folder), "--target", args.target],
                check=True, capture_output=True, text=True,
            )
            results[mode] = json.loads(out.stdout.strip().splitlines()[-1])
    print(f"retargeting human_a ({args.frames}-frame rig) -> {args.target}, five extremal poses")
    print(f"  {'mode':<8} {'seconds':>8} {'peak MB':>8} {'take mean':>10} {'p95':>8} {'max':>8}  (mm)")
    for mode, r in results.items():
        print(f"  {mode:<8} {r['seconds']:8.2f} {r['peak_mb']:8.0f} {r['mean_mm']:10.4f} {r['p95_mm']:8.4f} "
              f"{r['max_mm']:8.4f}")
    print("  targets: <= 30 s and < 2048 MB per mode")


if __name__ == "__main__":
    main()
