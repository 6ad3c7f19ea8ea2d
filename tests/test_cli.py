"""Every command, in-process and as a subprocess."""

import json

import numpy as np
import pytest

from conftest import run_cli
from usdjaw.cli import fit as fit_cmd
from usdjaw.cli import main as main_cmd
from usdjaw.cli import synth as synth_cmd
from usdjaw.io.corpus import load_corpus
from usdjaw.solve.transforms import rigidity_error


def snapshot(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def test_top_level_help_lists_commands(capsys):
    assert main_cmd.main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in main_cmd.COMMANDS:
        assert name in out
    assert main_cmd.main(["nope"]) == 2


@pytest.mark.parametrize("command", sorted(main_cmd.COMMANDS))
def test_every_command_has_help(command):
    proc = run_cli(command, "--help")
    assert proc.returncode == 0, proc.stderr
    assert f"usdjaw {command}" in proc.stdout


def test_synth_in_process_writes_the_contract(tmp_path):
    out = tmp_path / "s"
    assert synth_cmd.main(["--out", str(out), "--frames", "600", "--seed", "3", "--quiet"]) == 0
    names = set(snapshot(out))
    assert {"corpus.npz", "landmarks.json", "mandible.obj", "skull.obj", "extremal_poses.json",
            "test_gt.npz", "chin_track.csv"} <= names
    corpus = load_corpus(out / "corpus.npz")
    assert corpus.poses.shape == (600, 4, 4) and rigidity_error(corpus.poses).max() < 1e-9
    doc = json.loads((out / "extremal_poses.json").read_text())
    assert {p["name"] for p in doc["poses"]} == {"front", "back", "left", "right", "down"}
    # Same seed, same bytes: a rerun is reproducible.
    again = tmp_path / "t"
    assert synth_cmd.main(["--out", str(again), "--frames", "600", "--seed", "3", "--quiet"]) == 0
    assert snapshot(out) == snapshot(again)


def test_synth_refuses_to_overwrite(tmp_path):
    out = tmp_path / "s"
    assert synth_cmd.main(["--out", str(out), "--frames", "300", "--quiet"]) == 0
    before = snapshot(out)
    proc = run_cli("synth", "--out", str(out), "--frames", "300", "--seed", "9")
    assert proc.returncode == 1 and "--force" in proc.stderr
    assert snapshot(out) == before


def test_fit_subprocess_and_in_process_agree(subject_dir, tmp_path):
    args = [str(subject_dir / "corpus.npz"), "--landmarks", str(subject_dir / "landmarks.json"),
            "--mesh", str(subject_dir / "mandible.obj"), "--rig", "5dof", "--quiet"]
    inputs = snapshot(subject_dir)
    proc = run_cli("fit", *args, "--out", str(tmp_path / "a"))
    assert proc.returncode == 0, proc.stderr
    assert fit_cmd.main([*args, "--out", str(tmp_path / "b")]) == 0
    assert snapshot(subject_dir) == inputs  # inputs untouched
    a, b = (json.loads((tmp_path / d / "fit.json").read_text()) for d in "ab")
    assert a["rig"] == "5dof" and a["error"] == b["error"]
    with np.load(tmp_path / "a" / "fit.npz", allow_pickle=False) as data:
        assert data["poses"].shape == (a["frames"], 4, 4)
        assert data["params"].shape == (a["frames"], 6)
        assert data["errors"].shape == (a["frames"],)
        assert np.all(data["params"][:, 2] == 0)  # 5-DOF has no phi_z
        assert data["errors"].mean() == pytest.approx(a["error"]["mean_mm"])


@pytest.mark.parametrize(
    "make_bad,match",
    [
        (lambda d, t: (np.savez(t / "c.npz", poses=np.full((40, 4, 4), np.nan)), t / "c.npz")[1], "frame 0 has NaN"),
        (lambda d, t: (np.savez(t / "c.npz", poses=np.eye(4)[None].repeat(3, 0)), t / "c.npz")[1], "needs at least"),
        (lambda d, t: (np.savez(t / "c.npz", poses=np.array([None], dtype=object)), t / "c.npz")[1], "pickled"),
    ],
)
def test_fit_bad_corpus_writes_nothing(subject_dir, tmp_path, make_bad, match):
    corpus = make_bad(subject_dir, tmp_path)
    out = tmp_path / "out"
    proc = run_cli("fit", str(corpus), "--landmarks", str(subject_dir / "landmarks.json"), "--rig", "3dof",
                   "--out", str(out))
    assert proc.returncode == 1
    assert match in proc.stderr and "c.npz" in proc.stderr
    assert not out.exists()


def test_fit_bad_landmarks_names_the_key(subject_dir, tmp_path):
    lm = json.loads((subject_dir / "landmarks.json").read_text())
    del lm["chin"]
    (tmp_path / "lm.json").write_text(json.dumps(lm))
    proc = run_cli("fit", str(subject_dir / "corpus.npz"), "--landmarks", str(tmp_path / "lm.json"),
                   "--out", str(tmp_path / "out"))
    assert proc.returncode == 1 and "chin" in proc.stderr and "lm.json" in proc.stderr
    assert not (tmp_path / "out").exists()
