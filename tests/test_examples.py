"""Every example runs, as a user would run it."""

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run(script, *args):
    proc = subprocess.run([sys.executable, str(EXAMPLES / script), *args], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout


@pytest.fixture(scope="module")
def rig_asset(tmp_path_factory):
    out = tmp_path_factory.mktemp("example")
    stdout = run("fit_rig.py", "--out", str(out), "--frames", "3000")
    assert "valid" in stdout and "JawRig" in stdout
    return out / "jaw_rig.usda"


def test_bake_curves(rig_asset, tmp_path):
    stdout = run("bake_curves.py", "--rig", str(rig_asset), "--out", str(tmp_path))
    assert (tmp_path / "anim.usda").exists() and "baked" in stdout


def test_query_poses(rig_asset):
    stdout = run("query_poses.py", "--rig", str(rig_asset))
    assert "widest opening" in stdout and "inside the envelope: False" in stdout
