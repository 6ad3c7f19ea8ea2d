"""Speed of the SkelAnimation bake against the bare Sdf API writing the same time samples.

Writes a character asset of the default synthetic subject (full-resolution
meshes), then bakes 10,000 random rigid jaw poses with
:func:`usdjaw.author.bake.write_animation`: open and check the asset, J_t C,
vectorised quaternions, Sdf time samples in one ChangeBlock, atomic export.
The baseline is the bare Sdf API authoring the same translations and
rotations time samples (precomputed float32 arrays, Vt.*.FromNumpy, one
Sdf.ChangeBlock) and exporting the layer. Both are timed end to end, best of
``--repeat`` runs, and so are their authoring steps alone.

Targets: usdjaw <= 0.5 s for 10,000 frames and <= 2x the bare Sdf API.

    python benchmarks/bake.py [--frames 10000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def make_inputs(folder: Path, frames: int):
    from usdjaw.author.character import write_character
    from usdjaw.author.rig_prim import RigData
    from usdjaw.capture.synthetic.anatomy import get_anatomy
    from usdjaw.capture.synthetic.meshes import mandible_mesh, skull_mesh
    from usdjaw.capture.synthetic.tmj import TMJModel
    from usdjaw.solve.transforms import matrix_from_rig_params

    lm = TMJModel(get_anatomy("human_a")).landmarks()
    c = lm.frame
    mandible, skull = mandible_mesh(**lm), skull_mesh(**lm)
    rng = np.random.default_rng(0)
    sy, sx = np.meshgrid(np.linspace(0, 1, 9), np.linspace(0, 1, 9), indexing="ij")
    posterior = np.stack([lm.chin[0] + 10 * (1 - 2 * sx) * (1 - sy), lm.chin[1] - 45 * sy, lm.chin[2] + 8 * sy], -1)
    anterior = posterior + np.array([0.0, 0.0, 9.0]) * (1 - sy)[..., None]
    n = 96
    rig = RigData(
        c, lm.chin, posterior, anterior, lm.chin + rng.normal(scale=8, size=(n, 3)),
        np.full(n, 5.0), rng.normal(scale=0.1, size=(n, 6)),
    )
    asset = write_character(folder / "character.usda", mandible.vertices, mandible.faces, skull.vertices, skull.faces, rig)
    params = np.column_stack([rng.uniform(-0.5, 0.05, frames), *rng.uniform(-0.1, 0.1, (2, frames)), *rng.uniform(-3, 3, (3, frames))])
    return asset, c, matrix_from_rig_params(params, c), len(mandible.vertices), len(skull.vertices)


def bare_sdf(out: Path, times: np.ndarray, translations: np.ndarray, rotations: np.ndarray) -> float:
    """The baseline: the same two time-sampled attributes, bare Sdf API; returns the authoring seconds."""
    from pxr import Sdf, Vt

    layer = Sdf.Layer.CreateAnonymous(".usda")
    start = time.perf_counter()
    with Sdf.ChangeBlock():
        spec = Sdf.CreatePrimInLayer(layer, "/Character/JawAnimation")
        spec.specifier = Sdf.SpecifierDef
        spec.typeName = "SkelAnimation"
        t_path = Sdf.AttributeSpec(spec, "translations", Sdf.ValueTypeNames.Float3Array).path
        r_path = Sdf.AttributeSpec(spec, "rotations", Sdf.ValueTypeNames.QuatfArray).path
        for t, tr, rot in zip(times.tolist(), translations, rotations):
            layer.SetTimeSample(t_path, t, Vt.Vec3fArray.FromNumpy(tr))
            layer.SetTimeSample(r_path, t, Vt.QuatfArray.FromNumpy(rot))
    authoring = time.perf_counter() - start
    layer.Export(str(out))
    return authoring


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=10000)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()

    from pxr import Sdf

    from usdjaw.author.bake import define_skel_animation, write_animation
    from usdjaw.author.convert import joint_components

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        asset, c, poses, n_mandible, n_skull = make_inputs(folder, args.frames)
        times = np.arange(args.frames, dtype=np.float64)
        local = np.empty((args.frames, 2, 4, 4))
        local[:, 0] = np.eye(4)
        local[:, 1] = poses @ c
        translations, rotations = joint_components(local)

        usdjaw_total, usdjaw_authoring, bare_total, bare_authoring = [], [], [], []
        for _ in range(args.repeat):
            start = time.perf_counter()
            write_animation(folder / "anim.usda", asset, times, poses, c, force=True)
            usdjaw_total.append(time.perf_counter() - start)

            layer = Sdf.Layer.CreateAnonymous(".usda")
            start = time.perf_counter()
            with Sdf.ChangeBlock():
                define_skel_animation(layer, Sdf.Path("/Character/JawAnimation"), ["skull", "skull/jaw"], times, local)
            usdjaw_authoring.append(time.perf_counter() - start)

            start = time.perf_counter()
            bare_authoring.append(bare_sdf(folder / "bare.usda", times, translations, rotations))
            bare_total.append(time.perf_counter() - start)

    best = {name: min(values) for name, values in (
        ("usdjaw", usdjaw_total), ("usdjaw_authoring", usdjaw_authoring), ("bare", bare_total), ("bare_authoring", bare_authoring),
    )}
    print(f"bake of {args.frames} frames over a {n_mandible}-vertex mandible / {n_skull}-vertex skull asset, best of {args.repeat}")
    print(f"  {'':<44} {'end to end s':>12} {'authoring s':>12}")
    print(f"  {'usdjaw write_animation (checks, J C, quats)':<44} {best['usdjaw']:12.3f} {best['usdjaw_authoring']:12.3f}")
    print(f"  {'bare Sdf API (precomputed arrays)':<44} {best['bare']:12.3f} {best['bare_authoring']:12.3f}")
    print(f"  ratio usdjaw / bare: {best['usdjaw'] / best['bare']:.2f}x end to end, "
          f"{best['usdjaw_authoring'] / best['bare_authoring']:.2f}x authoring (target <= 2x)")
    print(f"  usdjaw end to end: {best['usdjaw']:.3f} s (target <= 0.5 s)")


if __name__ == "__main__":
    main()
