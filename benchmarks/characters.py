"""Characters made elsewhere with a dense (1M+ vertex) mandible: fit memory, attach, retarget, bake, validate.

Writes a synthetic subject (3,000 frames by default), subdivides its mandible
until it has at least ``--vertices`` vertices (4 subdivisions: 1.43M), saves
it as a binary PLY, then in fresh processes:

1. :func:`usdjaw.pipeline.fit.fit_files` (``usdjaw fit --mesh dense.ply``):
   peak memory (max RSS) and seconds. Target: < 1 GB peak.
2. A skinned character in cm and Z up with that mandible (its own
   Root/Head/Jaw skeleton, as tests/foreign_assets.py builds them), then
   ``usdjaw attach`` and ``usdjaw retarget --character`` onto it: seconds.
   Target: <= 60 s each.
3. The bake of 10,000 frames over the attached layer (``write_animation``,
   poses given) against the bare Sdf API authoring the same SkelAnimation
   in the same run (benchmarks/bake.py's baseline). Target: <= 1 s.
4. ``usdjaw validate`` of a layer whose mandible has 2M+ vertices (two
   copies of the dense mesh): seconds. Target: <= 5 s.

    python benchmarks/characters.py [--frames 3000] [--vertices 1000000] [--rig empirical]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

_CHILD = """
import json, resource, sys, time
from pathlib import Path
from usdjaw.pipeline.fit import fit_files

folder, rig = Path(sys.argv[1]), sys.argv[2]
t0 = time.perf_counter()
run = fit_files(folder / "corpus.npz", folder / "landmarks.json", rig=rig, mesh_path=folder / "dense.ply",
                out_dir=folder / "fit", force=True)
seconds = time.perf_counter() - t0
peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({"seconds": seconds, "peak_mb": peak_mb, "error": run.fit.evaluation.stats.to_dict(),
                  "fit_and_error_seconds": run.fit.seconds}))
"""

_PIPELINE_CHILD = """
import json, sys, time
from pathlib import Path
import numpy as np, trimesh
sys.path[:0] = [sys.argv[2], sys.argv[3]]
import foreign_assets
from bake import bare_sdf
from usdjaw.author.bake import write_animation
from usdjaw.author.convert import joint_components
from usdjaw.author.rig_files import load_rig, write_rig_asset
from usdjaw.author.validate import validate_file
from usdjaw.capture.synthetic.subject import make_subject
from usdjaw.pipeline.attach import attach_file
from usdjaw.pipeline.retarget import retarget_file
from usdjaw.solve.empirical_fit import fit_empirical_rig

folder = Path(sys.argv[1])
dense = trimesh.load(folder / "dense.ply", process=False)
subject = make_subject(frames=int(sys.argv[4]), seed=0)
rig = fit_empirical_rig(subject.corpus_poses, subject.landmarks)
skull = subject.skull
rig_file = write_rig_asset(folder / "rig.usdc", rig, dense, skull, force=True)
asset = folder / "character.usdc"
foreign_assets.write_skinned_asset(asset, 10.0, "Z", meshes=(dense.vertices, dense.faces, skull.vertices, skull.faces),
                                   placed=False)
out = {}
t0 = time.perf_counter()
attached = attach_file(rig_file, asset, folder / "attach.usda", force=True)
out["attach_s"] = time.perf_counter() - t0
out["attach_bytes"] = (folder / "attach.usda").stat().st_size
t0 = time.perf_counter()
retarget_file(rig_file, folder / "extremal_poses.json", folder / "retarget.usda", character=asset, force=True)
out["retarget_s"] = time.perf_counter() - t0
rng = np.random.default_rng(0)
frames = 10000
attached_rig = load_rig(folder / "attach.usda")
poses = attached_rig.pose_from_sliders(rng.uniform(0, 1, (frames, 3)))
times = np.arange(frames, dtype=np.float64)
best = []
for _ in range(3):
    t0 = time.perf_counter()
    write_animation(folder / "anim.usda", folder / "attach.usda", times, poses, attached_rig.frame, force=True)
    best.append(time.perf_counter() - t0)
out["bake_s"] = min(best)
local = np.repeat(np.eye(4)[None, None], frames, axis=0).repeat(2, axis=1)
local[:, 1] = poses
translations, rotations = joint_components(local)
peer = []
for _ in range(3):
    t0 = time.perf_counter()
    bare_sdf(folder / "bare.usda", times, translations, rotations)
    peer.append(time.perf_counter() - t0)
out["bare_s"] = min(peer)
doubled = trimesh.Trimesh(np.concatenate([dense.vertices, dense.vertices + (0.0, 0.0, 0.05)]),
                          np.concatenate([dense.faces, dense.faces + len(dense.vertices)]), process=False)
big = write_rig_asset(folder / "big.usdc", rig, doubled, skull, force=True)
t0 = time.perf_counter()
issues = validate_file(big)
out["validate_s"] = time.perf_counter() - t0
out["validate_vertices"] = len(doubled.vertices)
out["validate_errors"] = sum(i.severity == "error" for i in issues)
print(json.dumps(out))
"""


def dense_subject(folder: Path, frames: int, vertices: int) -> int:
    """Write the subject's files and ``dense.ply`` into ``folder``; returns the dense mesh's vertex count."""
    import trimesh

    from usdjaw.capture.synthetic.subject import make_subject, write_subject

    subject = make_subject(frames=frames, seed=0)
    write_subject(subject, folder, force=True)
    v, f = subject.mandible.vertices, subject.mandible.faces
    while len(v) < vertices:
        v, f = trimesh.remesh.subdivide(v, f)
    trimesh.Trimesh(v, f, process=False).export(folder / "dense.ply")
    return len(v)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--vertices", type=int, default=1_000_000)
    parser.add_argument("--rig", default="empirical")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        n = dense_subject(folder, args.frames, args.vertices)
        proc = subprocess.run([sys.executable, "-c", _CHILD, str(folder), args.rig], capture_output=True, text=True)
        if proc.returncode != 0:
            sys.exit(proc.stderr)
        result = json.loads(proc.stdout.strip().splitlines()[-1])
        here = Path(__file__).resolve().parent
        proc = subprocess.run([sys.executable, "-c", _PIPELINE_CHILD, str(folder), str(here.parent / "tests"),
                               str(here), str(args.frames)], capture_output=True, text=True)
        if proc.returncode != 0:
            sys.exit(proc.stderr)
        steps = json.loads(proc.stdout.strip().splitlines()[-1])
    e = result["error"]
    print(f"usdjaw fit --rig {args.rig} --mesh ({n:,} vertices) over {args.frames} frames: "
          f"peak memory {result['peak_mb']:.0f} MB, {result['seconds']:.1f} s "
          f"(fit and error {result['fit_and_error_seconds']:.1f} s); "
          f"error mean {e['mean_mm']:.4f} p95 {e['p95_mm']:.4f} max {e['max_mm']:.4f} mm")
    print(f"target < 1024 MB: {'ok' if result['peak_mb'] < 1024 else 'OVER'}")
    ok = lambda good: "ok" if good else "OVER"  # noqa: E731
    print(f"usdjaw attach onto a {n:,}-vertex skinned character (cm, Z up): {steps['attach_s']:.1f} s, layer "
          f"{steps['attach_bytes'] / 1024:.0f} KiB (target <= 60 s: {ok(steps['attach_s'] <= 60)})")
    print(f"usdjaw retarget --character onto it: {steps['retarget_s']:.1f} s (target <= 60 s: "
          f"{ok(steps['retarget_s'] <= 60)})")
    print(f"bake of 10,000 frames over the attached layer: {steps['bake_s']:.3f} s; bare Sdf authoring of the same "
          f"SkelAnimation {steps['bare_s']:.3f} s; ratio {steps['bake_s'] / steps['bare_s']:.2f}x "
          f"(target <= 1 s: {ok(steps['bake_s'] <= 1)})")
    print(f"usdjaw validate of a {steps['validate_vertices']:,}-vertex layer: {steps['validate_s']:.2f} s, "
          f"{steps['validate_errors']} error(s) (target <= 5 s: {ok(steps['validate_s'] <= 5)})")


if __name__ == "__main__":
    main()
