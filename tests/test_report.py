"""``usdjaw report``: traditional rigs vs the empirical rig on the held-out take."""

import json

from conftest import run_cli
from usdjaw.cli import report as report_cmd


def test_report_in_process_and_subprocess(subject_dir, tmp_path):
    args = [str(subject_dir / "corpus.npz"), "--landmarks", str(subject_dir / "landmarks.json"),
            "--mesh", str(subject_dir / "mandible.obj"), "--test", str(subject_dir / "test_gt.npz"),
            "--centers", "64", "--quiet"]
    assert report_cmd.main([*args, "--out", str(tmp_path / "a")]) == 0
    errors = json.loads((tmp_path / "a" / "errors.json").read_text())
    for rig in ("1dof", "3dof", "5dof", "empirical"):
        assert set(errors[rig]) == {"mean_mm", "p95_mm", "max_mm"}
    assert errors["empirical"]["mean_mm"] * 20 < errors["3dof"]["mean_mm"]
    assert errors["1dof"]["mean_mm"] > errors["3dof"]["mean_mm"] > errors["5dof"]["mean_mm"]
    for name in report_cmd.REPORT_FILES:
        assert (tmp_path / "a" / name).stat().st_size > 1000
    # Existing outputs are refused before any work, and left alone.
    before = (tmp_path / "a" / "errors.json").read_bytes()
    proc = run_cli("report", *args, "--out", str(tmp_path / "a"))
    assert proc.returncode == 1 and "--force" in proc.stderr
    assert (tmp_path / "a" / "errors.json").read_bytes() == before


def test_report_bad_take_writes_nothing(subject_dir, tmp_path):
    bad = tmp_path / "take.npz"
    bad.write_bytes(b"PK\x03\x04 not really")
    proc = run_cli("report", str(subject_dir / "corpus.npz"), "--landmarks", str(subject_dir / "landmarks.json"),
                   "--mesh", str(subject_dir / "mandible.obj"), "--test", str(bad), "--out", str(tmp_path / "r"))
    assert proc.returncode == 1 and "take.npz" in proc.stderr
    assert not (tmp_path / "r").exists()
