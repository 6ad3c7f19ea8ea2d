"""Same inputs, same bytes: whatever the thread count of the machine's BLAS."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow


def _fit(folder, threads, tag):
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "OPENBLAS_NUM_THREADS": str(threads),
           "MKL_NUM_THREADS": str(threads)}
    r = subprocess.run([sys.executable, "-m", "usdjaw.cli.main", "fit", "corpus.npz", "--landmarks", "landmarks.json",
                        "--mesh", "mandible.obj", "-o", f"rig{tag}.usda", "--out", f"fit{tag}", "--quiet"],
                       cwd=folder, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return (folder / f"rig{tag}.usda").read_bytes(), (folder / f"fit{tag}" / "fit.json").read_bytes()


def test_rigs_are_byte_identical_with_one_and_two_blas_threads(tmp_path):
    r = subprocess.run([sys.executable, "-m", "usdjaw.cli.main", "synth", "--out", str(tmp_path), "--frames", "1500",
                        "--seed", "3"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    one, two = _fit(tmp_path, 1, "1"), _fit(tmp_path, 2, "2")
    assert one[0] == two[0], "the rig layers differ between 1 and 2 BLAS threads"
    assert one[1] == two[1], "fit.json differs between 1 and 2 BLAS threads"
