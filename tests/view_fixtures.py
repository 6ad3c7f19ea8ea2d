"""Inputs for the viewer tests: a fitted rig file of the synthetic subject, and a layer without a JawRig."""

from __future__ import annotations

import os
from pathlib import Path

from conftest import run_cli


def fit_rig_file(subject_dir: Path, out: Path) -> Path:
    """``usdjaw fit -o`` on the shared subject (64 centres, meshes and skull): the rig a user would view."""
    proc = run_cli("fit", str(subject_dir / "corpus.npz"), "--landmarks", str(subject_dir / "landmarks.json"),
                   "--mesh", str(subject_dir / "mandible.obj"), "--skull", str(subject_dir / "skull.obj"),
                   "--centers", "64", "-o", str(out / "rig.usda"), "--quiet")
    assert proc.returncode == 0, proc.stderr
    return out / "rig.usda"


def hand_written_keys(path: Path, rig: Path, keys: dict[float, tuple[float, float, float]]) -> Path:
    """A curves layer over ``rig`` typed out as text, the way an animator would write it without usdjaw."""
    relative = Path(os.path.relpath(rig, path.parent)).as_posix()
    samples = {name: ", ".join(f"{t!r}: {v[i]!r}" for t, v in sorted(keys.items())) for i, name in enumerate("xyz")}
    path.write_text(f"""#usda 1.0
(
    defaultPrim = "Character"
    metersPerUnit = 0.001
    upAxis = "Y"
    subLayers = [@{relative}@]
)

over "Character"
{{
    over "Rig"
    {{
        uniform token jaw:controlMode = "sliders"
        double jaw:sx.timeSamples = {{ {samples['x']} }}
        double jaw:sy.timeSamples = {{ {samples['y']} }}
        double jaw:sz.timeSamples = {{ {samples['z']} }}
    }}
}}
""")
    return path


def skel_transforms(path: Path) -> dict:
    """time -> joint-local transforms (J, 4, 4) of the one SkelAnimation a baked layer holds."""
    import numpy as np
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(str(path))
    (prim,) = [p for p in stage.Traverse() if p.IsA(UsdSkel.Animation)]
    anim = UsdSkel.Animation(prim)
    return {t: np.array(anim.GetTransforms(Usd.TimeCode(t))) for t in anim.GetTranslationsAttr().GetTimeSamples()}
