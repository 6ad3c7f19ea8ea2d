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


def test_capture_session(tmp_path):
    import re

    stdout = run("capture_session.py", "--out", str(tmp_path), "--frames", "12", "--views", "40", "--scale", "0.5")
    rms = [float(x) for x in re.findall(r"RMS ([0-9.]+) px", stdout)]
    assert len(rms) == 8 and max(rms) < 0.3, stdout
    tracked = re.search(r"tracked frames: (\d+) of (\d+), left out: (\d+)", stdout)
    assert tracked and int(tracked[1]) + int(tracked[3]) == int(tracked[2]) == 12, stdout
    jaw = re.search(r"mean jaw error: ([0-9.]+) mm", stdout)
    assert jaw and float(jaw[1]) < 0.05, stdout
    assert (tmp_path / "corpus.npz").exists() and (tmp_path / "cameras_calibrated.json").exists()


def test_retarget_creature(tmp_path):
    import re

    stdout = run("retarget_creature.py", "--out", str(tmp_path), "--frames", "3000")
    assert "(valid)" in stdout, stdout
    poses = re.findall(r"^\s+(\w+)\s+chin ([0-9.]+) mm, pose ([0-9.]+) mm", stdout, flags=re.M)
    assert len(poses) == 5 and max(float(c) for _, c, _ in poses) < 0.1, stdout
    assert (tmp_path / "creature_anim.usda").exists() and "baked" in stdout


def test_drive_arkit(rig_asset, tmp_path):
    import re

    stdout = run("drive_arkit.py", "--rig", str(rig_asset), "--out", str(tmp_path))
    error = re.search(r"chin off the known poses by at most ([0-9.]+) mm", stdout)
    assert error and float(error[1]) < 0.1, stdout
    assert "open 30-209" in stdout and (tmp_path / "arkit_anim.usda").exists()


def test_chew_pattern(rig_asset, tmp_path):
    import re

    stdout = run("chew_pattern.py", "--rig", str(rig_asset), "--out", str(tmp_path), "--side", "right", "--rate", "1.4")
    measured = re.search(r"about ([0-9.]+) Hz, chin ([0-9.]+) mm to the subject's (\w+)", stdout)
    assert measured and abs(float(measured[1]) - 1.4) < 0.03 and measured[3] == "right", stdout
    assert (tmp_path / "chew_anim.usda").exists()


def test_convert_legacy(rig_asset, tmp_path):
    import json
    import re

    stdout = run("convert_legacy.py", "--rig", str(rig_asset), "--out", str(tmp_path))
    outside = re.search(r"impossible frames \(chin outside the envelope\): (\d+)", stdout)
    assert outside and int(outside[1]) > 0, stdout
    report = json.loads((tmp_path / "convert_report.json").read_text())
    assert report["outside_envelope"]["count"] == int(outside[1]) and report["frames"] == 96
