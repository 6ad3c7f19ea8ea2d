"""Memory and time of ``usdjaw fit`` with a dense (1M+ vertex) mandible, as for a character made elsewhere.

Writes a synthetic subject (3,000 frames by default), subdivides its mandible
until it has at least ``--vertices`` vertices (4 subdivisions: 1.43M), saves
it as a binary PLY, then runs :func:`usdjaw.pipeline.fit.fit_files` (what
``usdjaw fit --mesh dense.ply --out DIR`` does) in a fresh process and prints
that process's peak memory (max RSS) and seconds, with the fit's error.

Target: < 1 GB peak for a 1M-vertex mandible (the error metric streams over
vertices and frames in blocks of at most 2**23 squared distances).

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
    e = result["error"]
    print(f"usdjaw fit --rig {args.rig} --mesh ({n:,} vertices) over {args.frames} frames: "
          f"peak memory {result['peak_mb']:.0f} MB, {result['seconds']:.1f} s "
          f"(fit and error {result['fit_and_error_seconds']:.1f} s); "
          f"error mean {e['mean_mm']:.4f} p95 {e['p95_mm']:.4f} max {e['max_mm']:.4f} mm")
    print(f"target < 1024 MB: {'ok' if result['peak_mb'] < 1024 else 'OVER'}")


if __name__ == "__main__":
    main()
