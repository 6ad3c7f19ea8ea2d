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
