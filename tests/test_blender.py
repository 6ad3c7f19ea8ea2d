"""Blender round trip: Blender imports the baked layer and poses the mandible as the rig does.

Blender runs in its own process (``tests/blender_check.py``): ``bpy`` bundles
its own USD, which must not share a process with pxr. The Python that runs it
is ``$USDJAW_BLENDER_PYTHON`` when set, else this interpreter; the test is
skipped only when neither can import bpy (``pip install "bpy==4.5.*"``, Python
3.11). bpy 4.5 pins numpy < 2, so it usually lives in a virtual environment of
its own, named by ``USDJAW_BLENDER_PYTHON``.
"""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import usd_fixtures as fx
from usdjaw.author.bake import write_animation

BLENDER_PYTHON_ENV = "USDJAW_BLENDER_PYTHON"
CHECK_SCRIPT = Path(__file__).with_name("blender_check.py")

#: Blender stores float32 metres; 1e-3 mm leaves room for its armature evaluation.
TOLERANCE_MM = 1e-3


@functools.lru_cache(maxsize=None)
def _blender_python() -> str | None:
    candidates = [os.environ.get(BLENDER_PYTHON_ENV), sys.executable]
    for python in filter(None, candidates):
        try:
            probe = subprocess.run([python, "-c", "import bpy"], capture_output=True, timeout=300)
        except (OSError, subprocess.TimeoutExpired):
            continue
        if probe.returncode == 0:
            return python
    return None


def usd_to_blender(points_mm: np.ndarray) -> np.ndarray:
    """Where Blender's USD import puts skull-space points: Y-up mm -> Z-up metres, ``(x, -z, y) * 0.001``."""
    x, y, z = points_mm.T
    return np.column_stack([x, -z, y]) * 0.001


def test_blender_poses_the_mandible_like_the_rig(tmp_path):
    python = _blender_python()
    if python is None:
        pytest.skip(f'bpy is not installed: pip install "bpy==4.5.*" (Python 3.11), or set {BLENDER_PYTHON_ENV}')
    asset = fx.write_test_character(tmp_path)
    frames = list(range(1, 9))
    poses = fx.random_poses(len(frames), seed=11)
    anim = write_animation(tmp_path / "anim.usda", asset, np.array(frames, dtype=np.float64), poses, fx.frame())
    spec = {"usd": str(anim), "object": "Mandible", "frames": frames, "out": str(tmp_path / "blender.npz")}
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    result = subprocess.run([python, str(CHECK_SCRIPT), str(tmp_path / "spec.json")], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr

    with np.load(spec["out"]) as seen:
        assert float(seen["fps"]) == 24.0
        assert seen["frame_range"].tolist() == [frames[0], frames[-1]]
        assert "ARMATURE" in seen["modifiers"].tolist()
        evaluated = {f: seen[f"frame_{f}"] for f in frames}
    v_m, _ = fx.mandible()
    for frame, pose in zip(frames, poses):
        expected_mm = v_m @ pose[:3, :3].T + pose[:3, 3]
        error_mm = np.abs(evaluated[frame] - usd_to_blender(expected_mm)).max() * 1000.0
        assert error_mm < TOLERANCE_MM, f"frame {frame}: {error_mm:.3g} mm"
        # Honesty checks: neither the unconverted points nor the rest pose would pass.
        assert np.abs(evaluated[frame] - expected_mm * 0.001).max() * 1000.0 > 1.0
        assert np.abs(evaluated[frame] - usd_to_blender(v_m)).max() * 1000.0 > 1.0


def _run_blender(python: str, script: Path, spec: dict, folder: Path, name: str) -> None:
    path = folder / f"{name}.json"
    path.write_text(json.dumps(spec))
    result = subprocess.run([python, str(script), str(path)], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr


def test_a_blender_made_character_is_driven_by_reference(tmp_path):
    """Blender authors the asset (armature, skinned meshes, metres, Z up); usdjaw layers a rig over it."""
    python = _blender_python()
    if python is None:
        pytest.skip(f'bpy is not installed: pip install "bpy==4.5.*" (Python 3.11), or set {BLENDER_PYTHON_ENV}')
    import hashlib

    import foreign_assets as fa
    from pxr import Sdf, Usd, UsdGeom

    from usdjaw.author.rig_files import load_rig
    from usdjaw.pipeline.attach import attach_file
    from usdjaw.pipeline.bake import bake_file
    from usdjaw.solve.transforms import transform_points

    v_m, f_m = fx.mandible()
    v_s, f_s = fx.skull()
    lm = fx.landmarks()
    np.savez(tmp_path / "meshes.npz", skull_vertices=v_s, skull_faces=f_s, mandible_vertices=v_m,
             mandible_faces=f_m, condyles=np.stack([lm["condyle_left"], lm["condyle_right"]]), chin=lm["chin"])
    offset = [0.3, -0.2, 1.6]  # a standing character's head, metres
    asset = tmp_path / "blender_head.usd"
    _run_blender(python, Path(__file__).with_name("blender_character.py"),
                 {"meshes": str(tmp_path / "meshes.npz"), "out": str(asset), "offset": offset}, tmp_path, "make")
    before = hashlib.sha256(asset.read_bytes()).hexdigest()

    rig = fx.write_test_character(tmp_path)
    attached = attach_file(rig, asset, tmp_path / "attach.usda")
    assert attached.joint.endswith("jaw") and attached.alignment == "mandible" and not attached.created_skeleton
    frames = list(range(1, 7))
    sliders = np.random.default_rng(5).uniform(0.0, 1.0, (len(frames), 3))
    curves = tmp_path / "sliders.csv"
    curves.write_text("frame,sx,sy,sz\n" + "".join(f"{f},{a!r},{b!r},{c!r}\n" for f, (a, b, c)
                                                  in zip(frames, sliders.tolist())))
    bake_file(tmp_path / "attach.usda", tmp_path / "anim.usda", curves=curves, kind="sliders")
    assert hashlib.sha256(asset.read_bytes()).hexdigest() == before

    stage = Usd.Stage.Open(str(tmp_path / "anim.usda"))
    assert UsdGeom.GetStageUpAxis(stage) == "Z" and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    animations = [p for p in stage.Traverse() if p.GetTypeName() == "SkelAnimation"]
    assert len(animations) == 1 and list(animations[0].GetAttribute("joints").Get()) == [attached.joint]
    meshes = {p.GetName(): p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)}
    asset_layer = Sdf.Layer.FindOrOpen(str(tmp_path / "attach.usda"))
    assert not fa.layer_copies_points(asset_layer, [str(p.GetPath()) for p in meshes.values()])
    root = str(meshes["Mandible"].GetPath().GetParentPath().GetParentPath())
    reference = load_rig(rig)
    want = {f: fa.world_from_skull(transform_points(reference.pose_from_sliders(s).reshape(4, 4), v_m), 1000.0,
                                   "Z", np.array(offset)) for f, s in zip(frames, sliders)}
    head_rest = fa.world_from_skull(v_s, 1000.0, "Z", np.array(offset))
    for f in frames:
        got = fa.skinned_world_points(stage, root, str(meshes["Mandible"].GetPath()), f)
        assert np.linalg.norm(got - want[f], axis=1).max() * 1000.0 < TOLERANCE_MM, f
        head = fa.skinned_world_points(stage, root, str(meshes["Skull"].GetPath()), f)
        assert np.linalg.norm(head - head_rest, axis=1).max() * 1000.0 < TOLERANCE_MM

    # Blender imports the shot and evaluates the armature: the mandible follows, the head stays.
    for name, expected in (("Mandible", want), ("Skull", {f: head_rest for f in frames})):
        out = tmp_path / f"{name}.npz"
        _run_blender(python, CHECK_SCRIPT, {"usd": str(tmp_path / "anim.usda"), "object": name, "frames": frames,
                                            "out": str(out)}, tmp_path, f"check_{name}")
        with np.load(out) as seen:
            for f in frames:
                error_mm = np.linalg.norm(seen[f"frame_{f}"] - expected[f], axis=1).max() * 1000.0
                assert error_mm < TOLERANCE_MM, f"{name} frame {f}: {error_mm:.3g} mm"
            if name == "Mandible":  # honesty: the jaw really moves, so matching the rest pose would fail
                rest = fa.world_from_skull(v_m, 1000.0, "Z", np.array(offset))
                assert min(np.linalg.norm(seen[f"frame_{f}"] - rest, axis=1).max() for f in frames) * 1000.0 > 1.0


def test_attach_example_on_a_blender_character(tmp_path):
    """examples/attach_to_character.py, on a character Blender made from the fitted rig's meshes."""
    python = _blender_python()
    if python is None:
        pytest.skip(f'bpy is not installed: pip install "bpy==4.5.*" (Python 3.11), or set {BLENDER_PYTHON_ENV}')
    import re

    from pxr import Usd, UsdGeom

    examples = Path(__file__).resolve().parents[1] / "examples"
    proc = subprocess.run([sys.executable, str(examples / "fit_rig.py"), "--out", str(tmp_path), "--frames", "2000"],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr
    rig = tmp_path / "jaw_rig.usda"
    stage = Usd.Stage.Open(str(rig))
    meshes = {}
    for name in ("Mandible", "Skull"):
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"/Character/{name}"))
        meshes[f"{name.lower()}_vertices"] = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float64)
        meshes[f"{name.lower()}_faces"] = np.asarray(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    rig_prim = stage.GetPrimAtPath("/Character/Rig")
    frame = np.array(rig_prim.GetAttribute("jaw:frame").Get()).T
    chin = np.array(rig_prim.GetAttribute("jaw:referencePoint").Get())
    condyles = np.stack([frame[:3, 3] + 50 * frame[:3, 0], frame[:3, 3] - 50 * frame[:3, 0]])
    np.savez(tmp_path / "meshes.npz", condyles=condyles, chin=chin, **meshes)
    asset = tmp_path / "head.usd"
    _run_blender(python, Path(__file__).with_name("blender_character.py"),
                 {"meshes": str(tmp_path / "meshes.npz"), "out": str(asset), "offset": [0.0, 0.1, 1.55]},
                 tmp_path, "make")
    proc = subprocess.run([sys.executable, str(examples / "attach_to_character.py"), "--rig", str(rig),
                           "--character", str(asset), "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "1 m per unit, Z up" in proc.stdout and "character file unchanged: True" in proc.stdout, proc.stdout
    travel = float(re.search(r"moves the mandible up to ([0-9.]+) mm", proc.stdout)[1])
    assert 20.0 < travel < 80.0, proc.stdout  # a human's wide opening
