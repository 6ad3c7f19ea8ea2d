"""Shared fixtures: synthetic subjects are simulated once per test session."""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from usdjaw.capture.synthetic.subject import make_subject, write_subject

#: Corpus length used by most tests: long enough to cover the envelope, short enough to be quick.
TEST_FRAMES = 3000


@functools.lru_cache(maxsize=None)
def cached_subject(name: str = "human_a", frames: int = TEST_FRAMES, seed: int = 0, noise: bool = True):
    return make_subject(name, frames, seed, noise=noise)


@functools.lru_cache(maxsize=None)
def cached_rig(name: str = "human_a"):
    """The empirical rig fitted on :func:`cached_subject` (centre count chosen by held-out error)."""
    from usdjaw.solve.empirical_fit import fit_empirical_rig

    s = cached_subject(name)
    return fit_empirical_rig(s.corpus_poses, s.landmarks)


@pytest.fixture(scope="session")
def subject():
    return cached_subject()


@pytest.fixture(scope="session")
def subject_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("subject")
    write_subject(cached_subject(), out)
    return out


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run ``usdjaw`` as a user would: a separate process through the console entry point."""
    env = dict(os.environ)
    exe = shutil.which("usdjaw")
    command = [exe] if exe else [sys.executable, "-m", "usdjaw.cli.main"]
    return subprocess.run(
        [*command, *args],
        capture_output=True, text=True, cwd=cwd, env=env, timeout=600,
    )
