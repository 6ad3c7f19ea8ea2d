"""Issue 14's fidelity targets on random human subjects: the empirical rig against the floor of its take.

Three seeds here (about a minute each); benchmarks/fidelity.py runs all ten and prints the tables.
"""

import numpy as np
import pytest

from usdjaw.capture.synthetic.subject import make_subject
from usdjaw.solve.empirical_fit import fit_empirical_rig
from usdjaw.solve.evaluation import error_stats, held_out_errors

pytestmark = pytest.mark.slow

FRAMES = 9000  # usdjaw synth's default corpus


def held_out_mean(s, rig):
    errors = held_out_errors(s.corpus_poses, s.take.poses, s.landmarks, s.mandible.vertices, rigs=(), empirical=rig)
    return error_stats(errors["empirical"]).mean_mm


@pytest.mark.parametrize("seed", [0, 5, 9])
def test_realism_on_the_rig_reaches_the_floor_and_rejects_exactly_the_glitches(seed):
    s = make_subject("random", FRAMES, seed)
    assert s.realism.enabled and len(s.glitches) == 90
    rig = fit_empirical_rig(s.corpus_poses, s.landmarks)
    floor, held = s.floor().mean_mm, held_out_mean(s, rig)
    print(f"seed {seed}: floor {floor:.4f}, held-out {held:.4f}, excess {held - floor:+.4f} mm")
    assert floor > 0.05  # the realism is there: no chin function follows it
    assert held <= floor + 0.02
    assert [r["frame"] for r in rig.stats["rejected_frames"]] == [g["frame"] for g in s.glitches]


@pytest.mark.parametrize("seed", [0, 5, 9])
def test_realism_off_the_rig_is_exact(seed):
    s = make_subject("random", FRAMES, seed, realism=False)
    assert s.floor().mean_mm == 0.0 and s.glitches == []
    rig = fit_empirical_rig(s.corpus_poses, s.landmarks)
    held = held_out_mean(s, rig)
    print(f"seed {seed}: held-out {held:.4f} mm")
    assert held <= 0.03
    assert np.isfinite(held)
