"""Comparing empirical rigs fitted on a tracked corpus and on its ground truth (benchmarks/capture_rig.py).

The issue-6 target itself (tracked-corpus rig within 0.02 mm of the true-corpus
rig on the take) needs a filmed and tracked corpus that spans the envelope
densely: 600 frames (9 min here) only just meet it, 1200 (12 min) with margin,
and the ~100 frames that fit in 90 s are too few for the empirical fit to be
stable (its envelope can fold), so it is measured by the benchmark, not
tested. This checks the comparison the benchmark reports.
"""

import numpy as np
from conftest import cached_subject

from usdjaw.capture.session import compare_fitted_rigs


def test_identical_corpora_give_identical_rigs():
    subject = cached_subject("human_a", 600, 0, noise=False)
    poses = subject.corpus.poses
    vertices = np.asarray(subject.mandible.vertices, float)
    take = subject.take.poses
    cmp = compare_fitted_rigs(poses, poses.copy(), take, subject.landmarks, vertices, n_centers=48)
    assert cmp.tracked_errors.shape == cmp.true_errors.shape == (len(take),)
    assert cmp.difference_mm == 0.0 and np.all(cmp.between == 0.0)
    assert 0.0 < cmp.true_errors.mean() < 0.1  # a real fit, evaluated against the take's ground truth


def test_the_comparison_sees_a_corrupted_corpus():
    subject = cached_subject("human_a", 600, 0, noise=False)
    poses = subject.corpus.poses
    vertices = np.asarray(subject.mandible.vertices, float)
    shifted = poses.copy()
    shifted[1:, 1, 3] -= 0.5  # every frame but the neutral one 0.5 mm low
    cmp = compare_fitted_rigs(shifted, poses, subject.take.poses, subject.landmarks, vertices, n_centers=48)
    assert cmp.difference_mm > 0.1 and cmp.between.mean() > 0.1
