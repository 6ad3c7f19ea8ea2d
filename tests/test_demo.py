"""``usdjaw demo``, with its optional capture stage, in-process and as a subprocess."""

import re

import numpy as np
from conftest import run_cli

from usdjaw.cli import demo
from usdjaw.io.corpus import load_corpus

#: Long enough for every empirical-rig centre count the fit tries, short enough to be quick.
FRAMES = "1000"


def test_demo_with_capture_in_process(tmp_path, capsys):
    out = tmp_path / "demo"
    argv = ["--out", str(out), "--frames", FRAMES, "--capture", "5", "--capture-scale", "0.5",
            "--capture-views", "24"]
    assert demo.main(argv) == 0
    stdout = capsys.readouterr().out
    assert "[2/6] capture" in stdout and "validation        clean" in stdout
    # The last stage retargets the rig to the other human from its five extremal poses.
    retargeted = re.search(r"retargeted rig .* mean ([0-9.]+) mm", stdout)
    assert retargeted and float(retargeted[1]) <= 0.3, stdout
    assert (out / "retarget" / "human_b_rig.usda").is_file()
    rms = re.search(r"RMS max ([0-9.]+) px", stdout)
    assert rms and float(rms[1]) < 0.3, stdout
    tracked = re.search(r"tracked (\d+) of 5 frames", stdout)
    assert tracked and int(tracked[1]) >= 4, stdout
    jaw = re.search(r"tracked ([0-9.]+) / ([0-9.]+) mm", stdout)
    assert jaw and float(jaw[1]) < 0.05, stdout
    capture = out / "capture"
    # What the demo checked before any work is exactly what the stage wrote.
    args = demo.build_parser().parse_args(argv)
    written = {p for p in capture.rglob("*") if p.is_file()}
    assert written == set(demo._capture_outputs(args, capture))
    for name in ("cameras_calibrated.json", "corpus_tracked.npz", "corpus_tracked_quality.csv", "fit_corpus.npz"):
        assert (capture / name).is_file(), name
    # The fitted corpus is the simulated one with the tracked frames put in; nothing else changed.
    simulated = load_corpus(out / "subject" / "corpus.npz").poses
    fitted = load_corpus(capture / "fit_corpus.npz").poses
    changed = np.flatnonzero(np.abs(fitted - simulated).max(axis=(1, 2)) > 0)
    assert 4 <= len(changed) <= 5 and set(changed) <= set(np.linspace(0, 999, 5).round().astype(int))
    # Without --force nothing is overwritten, and the refusal names what exists.
    before = (capture / "fit_corpus.npz").read_bytes()
    assert demo.main(argv) == 1
    assert "--force" in capsys.readouterr().err
    assert (capture / "fit_corpus.npz").read_bytes() == before


def test_demo_with_capture_subprocess(tmp_path):
    out = tmp_path / "demo"
    proc = run_cli("demo", "--out", str(out), "--frames", FRAMES, "--capture", "3", "--capture-scale", "0.5",
                   "--capture-views", "0", "--workers", "2")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "tracked with the renderer's true cameras" in proc.stdout
    assert f"capture           {out / 'capture'}" in proc.stdout
    assert "track" in proc.stderr  # the progress bars
    assert not (out / "capture" / "cameras_calibrated.json").exists()


def test_demo_capture_options_are_checked(tmp_path):
    proc = run_cli("demo", "--out", str(tmp_path / "d"), "--frames", FRAMES, "--capture", "1")
    assert proc.returncode == 1 and "--capture 1" in proc.stderr
    assert not (tmp_path / "d").exists()
