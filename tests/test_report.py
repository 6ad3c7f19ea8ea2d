"""``usdjaw report``: traditional rigs vs the empirical rig on the held-out take, and the retarget view."""

import json

import pytest
from conftest import cached_rig, cached_subject, run_cli

from usdjaw.author.rig_files import write_rig_asset
from usdjaw.capture.synthetic.subject import write_subject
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


@pytest.fixture(scope="module")
def retarget_inputs(tmp_path_factory):
    """The human_a rig as USD, and the human_b subject (its poses file, take, landmarks and mandible)."""
    out = tmp_path_factory.mktemp("retarget")
    write_rig_asset(out / "rig_a.usda", cached_rig("human_a"), None)
    target = write_subject(cached_subject("human_b"), out / "human_b")
    args = ["--retarget", str(out / "rig_a.usda"), "--poses", str(target["extremal"]), "--test", str(target["take"]),
            "--landmarks", str(target["landmarks"]), "--mesh", str(target["mandible"]), "--quiet"]
    return args


def test_report_retarget_in_process_and_subprocess(retarget_inputs, tmp_path):
    out = tmp_path / "rt"
    assert report_cmd.main([*retarget_inputs, "--out", str(out)]) == 0
    for name in report_cmd.RETARGET_FILES:
        assert (out / name).stat().st_size > 1000
    assert not any((out / name).exists() for name in report_cmd.REPORT_FILES)
    details = json.loads((out / "retarget.json").read_text())
    assert {"full", "reduced", "take_frames", "inputs"} <= set(details)
    for mode in ("full", "reduced"):
        assert set(details[mode]) == {"mean_mm", "p95_mm", "max_mm"}
    assert details["take_frames"] > 100
    assert details["inputs"]["preset"] == "human" and details["inputs"]["poses_sha256"]
    assert details["full"]["mean_mm"] < details["reduced"]["mean_mm"]
    assert details["full"]["mean_mm"] <= 0.3
    # Existing outputs are refused before any work, and left alone.
    before = (out / "retarget.json").read_bytes()
    proc = run_cli("report", *retarget_inputs, "--out", str(out))
    assert proc.returncode == 1 and "--force" in proc.stderr
    assert (out / "retarget.json").read_bytes() == before


def test_report_retarget_usage_errors(retarget_inputs, subject_dir, tmp_path):
    common = ["--test", "t.npz", "--landmarks", "l.json", "--mesh", "m.obj", "--out", str(tmp_path / "r")]
    # Without --retarget, CORPUS is required.
    proc = run_cli("report", *common)
    assert proc.returncode == 2 and "CORPUS" in proc.stderr
    with pytest.raises(SystemExit) as exc:
        report_cmd.main([*retarget_inputs[:2], *common])  # --retarget without --poses
    assert exc.value.code == 2
    with pytest.raises(SystemExit):
        report_cmd.main([str(subject_dir / "corpus.npz"), *retarget_inputs])  # both CORPUS and --retarget
    with pytest.raises(SystemExit):
        report_cmd.main([str(subject_dir / "corpus.npz"), "--poses", "p.json", *common])  # --poses alone
    assert not (tmp_path / "r").exists()


def test_report_splits_the_floor_from_what_the_fit_adds(tmp_path, capsys):
    """A realistic synthetic take carries its floor (subject.json): the report splits the empirical error."""
    import numpy as np
    from usdjaw.capture.synthetic.subject import make_subject
    from usdjaw.pipeline.report import error_table, report_files
    from usdjaw.solve.evaluation import error_stats, held_out_errors

    s = make_subject("random", 1500, 2)
    folder = tmp_path / "subject"
    write_subject(s, folder)
    run = report_files(folder / "corpus.npz", folder / "test_gt.npz", folder / "landmarks.json",
                       folder / "mandible.obj", tmp_path / "report", n_centers=48)
    floor = run.details["floor"]
    # The floor is the simulator's, independently recomputed here; the split adds up to the empirical mean.
    assert floor["mean_mm"] == pytest.approx(s.floor().mean_mm, rel=1e-12) and floor["mean_mm"] > 0.05
    assert floor["mean_mm"] + floor["fit_adds_mm"] == pytest.approx(run.details["empirical"]["mean_mm"], rel=1e-12)
    # The floor is the expected error of the best function over the motion; on one short take (375 frames,
    # a few seating periods) a rig can fall below it by chance: -0.013 mm here. Longer takes: +0.003-0.007.
    assert floor["fit_adds_mm"] > -0.02
    text = "\n".join(error_table(run.details))
    assert "floor" in text and "fit adds" in text
    assert json.loads((tmp_path / "report" / "errors.json").read_text())["floor"] == floor


def test_a_take_without_realism_has_no_floor(subject_dir):
    from usdjaw.pipeline.report import take_floor

    assert take_floor(subject_dir / "test_gt.npz", 750) is None  # a preset: its truth is a function of the chin
