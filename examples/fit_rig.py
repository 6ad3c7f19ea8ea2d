"""Fit an empirical jaw rig from a captured corpus and open it as a USD asset.

What a TD does with a new capture: fit the rig, write the character asset,
check it, and look at what is inside (the same you would see in usdview with
``PXR_PLUGINPATH_NAME`` set to ``usdjaw plugin-path``).

    python examples/fit_rig.py --out /tmp/jaw [--frames 9000]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import usdjaw  # noqa: F401  (registers the JawRig schema before any stage is opened)
from pxr import Usd

from usdjaw.author.rig_files import write_rig_asset
from usdjaw.author.validate import has_errors, validate_file
from usdjaw.capture.synthetic import make_subject, write_subject
from usdjaw.io.corpus import load_corpus
from usdjaw.io.landmarks import load_landmarks
from usdjaw.io.mesh import load_mesh
from usdjaw.solve.empirical_fit import fit_empirical_rig


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--frames", type=int, default=9000)
    args = parser.parse_args(argv)

    # A capture session's files; here the synthetic subject stands in for the studio.
    capture = args.out / "capture"
    write_subject(make_subject(frames=args.frames), capture, force=True)

    corpus = load_corpus(capture / "corpus.npz")
    landmarks = load_landmarks(capture / "landmarks.json")
    rig = fit_empirical_rig(corpus.poses, landmarks)
    asset = write_rig_asset(args.out / "jaw_rig.usda", rig, load_mesh(capture / "mandible.obj"),
                            load_mesh(capture / "skull.obj"), corpus_sha256=corpus.sha256,
                            source={"corpus": "capture/corpus.npz"}, force=True)

    issues = validate_file(asset)
    print(f"wrote {asset} ({'valid' if not has_errors(issues) else 'INVALID'})")
    stage = Usd.Stage.Open(str(asset))
    prim = stage.GetPrimAtPath("/Character/Rig")
    definition = prim.GetPrimDefinition()
    print(f"{prim.GetPath()} is a {prim.GetTypeName()}: {len(rig.manifold.centers)} RBF centres, "
          f"envelope {rig.envelope.resolution[0]}x{rig.envelope.resolution[1]}, "
          f"{rig.envelope.volume():.0f} mm^3")
    for name in ("jaw:sx", "jaw:sy", "jaw:sz", "jaw:controlMode"):
        print(f"  {name}: {definition.GetPropertyDocumentation(name)}")
    return asset


if __name__ == "__main__":
    main()
