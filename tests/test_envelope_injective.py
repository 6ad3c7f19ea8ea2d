"""The injectivity guard of retargeting's envelope deformation (usdjaw.solve.envelope_injective), on a small wedge."""

import numpy as np
import pytest

from usdjaw.errors import FitError
from usdjaw.solve.envelope import Envelope
from usdjaw.solve.envelope_deform import deform_envelope
from usdjaw.solve.envelope_injective import guard_grid, injective_deformation, volume_ratios


def wedge(n: int = 5, sheets: int = 3) -> Envelope:
    """A wedge 20 x 40 x 10 mm whose bottom face collapses onto B = (0, -40, 0); det J > 0 inside."""
    sx, sy = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))  # rows: sy, columns: sx
    out = []
    for sz in np.linspace(0, 1, sheets):
        out.append(np.stack([(1 - sy) * 20 * (0.5 - sx), -40 * sy, (1 - sy) * (10 * sz - 5)], axis=-1))
    return Envelope(out[0], out[-1], np.array(out[1:-1]))


S = np.array([[0.2, 0.3, 0.5], [0.8, 0.3, 0.5], [0.5, 0.0, 0.0], [0.5, 0.0, 1.0], [0.5, 0.6, 0.5]])


def test_a_target_that_needs_no_guard_is_met_exactly():
    env = wedge()
    goal = env.points(S) + np.random.default_rng(0).normal(0.0, 0.3, S.shape)
    bent = injective_deformation(env, S, goal)
    assert bent.method == "linear" and bent.notes == []
    np.testing.assert_allclose(bent.envelope.points(S), goal, atol=1e-9)
    # The exact least-bending solution is the one deform_envelope computes.
    np.testing.assert_allclose(bent.envelope.sheets, deform_envelope(env, S, goal).sheets, atol=1e-9)


def test_a_folding_target_gives_way_instead_of_folding():
    env = wedge()
    goal = env.points(S)
    goal[[0, 1]] = goal[[1, 0]]  # the left and right points swapped: no orientation-preserving map meets them
    with pytest.raises(FitError, match="folds over itself"):
        deform_envelope(env, S, goal)
    bent = injective_deformation(env, S, goal, max_iterations=20, rounds=2)  # it cannot be met: keep it short
    assert bent.method in ("barrier", "shortened")
    assert "would fold" in bent.notes[-1]
    # No fold: positive det J on the guard's dense grid (every polynomial piece sampled) and the usual check.
    ratio = volume_ratios(bent.envelope, env)
    assert len(ratio) == len(guard_grid(env)) and ratio.min() > 0.0
    assert bent.envelope.bijectivity_check() > 0.0
    assert bent.min_volume_ratio == pytest.approx(ratio.min())
    # The swapped points cannot be met, but they moved toward their targets; the others are met.
    reached = bent.envelope.points(S)
    np.testing.assert_allclose(bent.misfit_mm, np.linalg.norm(reached - goal, axis=1))
    before = np.linalg.norm(env.points(S) - goal, axis=1)
    assert np.all(bent.misfit_mm[:2] < before[:2] - 1.0)
    assert np.all(bent.misfit_mm[2:] < 0.5)


def test_a_target_the_linear_solution_folds_but_a_bent_one_meets():
    """Pull one point far forward: the least-bending field overshoots into a fold, the barrier meets it anyway."""
    env = wedge(7)
    goal = env.points(S)
    goal[4] += [0.0, 0.0, 14.0]
    with pytest.raises(FitError, match="folds over itself"):
        deform_envelope(env, S, goal)
    bent = injective_deformation(env, S, goal)
    assert bent.method == "barrier"
    assert volume_ratios(bent.envelope, env).min() > 0.0
    assert bent.misfit_mm.max() < 0.05
