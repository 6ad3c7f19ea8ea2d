"""The rig registry and its protocol: every registered kind fits a synthetic corpus and reproduces it."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import cached_subject

from usdjaw.errors import CorpusError, FitError
from usdjaw.solve.evaluation import error_stats, evaluate_fitted, fit_and_evaluate, held_out_errors
from usdjaw.solve.rigs import RIGS, FittedRig, JawRig, TraditionalRig, get_rig, landmark_frame, register_rig
from usdjaw.solve.traditional import TRADITIONAL_RIGS, fit_traditional
from usdjaw.solve.vertex_error import vertex_weights, weighted_vertex_error


@pytest.fixture(scope="module")
def fitted():
    s = cached_subject()
    return s, {name: get_rig(name).fit(s.corpus_poses, s.landmarks) for name in RIGS}


def test_registry_lists_every_kind_in_command_order():
    assert tuple(RIGS) == ("empirical",) + TRADITIONAL_RIGS + ("hysteresis",)
    for name, rig in RIGS.items():
        assert isinstance(rig, JawRig) and rig.name == name and get_rig(name) is rig
    assert [name for name, rig in RIGS.items() if rig.writes_usd] == ["empirical", "hysteresis"]


def test_unknown_and_clashing_rigs_are_refused():
    with pytest.raises(FitError, match="unknown rig 'hinge'.*empirical, 1dof"):
        get_rig("hinge")
    with pytest.raises(FitError, match="already registered"):
        register_rig(TraditionalRig("3dof", writes_usd=True))
    with pytest.raises(FitError, match="not a JawRig"):
        register_rig(object())


def test_a_new_kind_is_one_registration(monkeypatch):
    # A kind defined elsewhere (here: the 3-DOF rig under another name) is fitted through the registry.
    monkeypatch.setitem(RIGS, "hinge_slide", None)
    del RIGS["hinge_slide"]

    class Renamed(TraditionalRig):
        def fit(self, poses, landmarks, *, n_centers=None, progress=None):
            return TraditionalRig("3dof").fit(poses, landmarks, progress=progress)

    register_rig(Renamed("hinge_slide"))
    try:
        s = cached_subject("human_a", 600)
        new = fit_and_evaluate(s.corpus_poses, s.landmarks, "hinge_slide")
        old = fit_and_evaluate(s.corpus_poses, s.landmarks, "3dof")
        np.testing.assert_array_equal(new.errors, old.errors)
    finally:
        RIGS.pop("hinge_slide", None)


def test_short_corpora_are_refused_before_the_fit():
    with pytest.raises(CorpusError, match="c.npz: 5 frames, but the 3dof rig needs at least 6"):
        get_rig("3dof").check_corpus(5, "c.npz")
    get_rig("empirical").check_corpus(5, "c.npz")  # its own 6-DOF stage refuses such a corpus


@pytest.mark.parametrize("name", list(RIGS))
def test_every_rig_reproduces_its_corpus(fitted, name):
    s, rigs = fitted
    rig = rigs[name]
    assert isinstance(rig, FittedRig) and rig.name == name
    record = rig.corpus_fit()
    assert record.rig == name and record.params.shape == (len(s.corpus_poses), 6)
    np.testing.assert_array_equal(record.frame, rig.frame)
    lm = s.landmarks
    v = np.asarray(s.mandible.vertices, dtype=np.float64)
    weights = vertex_weights(v, landmark_frame(lm)[0], lm["chin"])
    errors = weighted_vertex_error(record.poses, s.corpus_poses, v, weights)
    np.testing.assert_allclose(evaluate_fitted(rig, s.corpus_poses, lm, v).errors, errors)
    # Reproducing the corpus with the fitted frame is as good as the record (the per-frame solve may
    # settle a few per cent elsewhere for a low-DOF rig: its start and residual depend on the frame).
    again = weighted_vertex_error(rig.reproduce(s.corpus_poses), s.corpus_poses, v, weights)
    assert again.mean() <= errors.mean() * 1.05 + 1e-9
    if name == "6dof":
        assert errors.max() < 1e-6  # six DOF reproduce any rigid pose
    if name in ("empirical", "hysteresis"):
        assert error_stats(errors).mean_mm <= 0.1


def test_traditional_kinds_are_the_traditional_fit(fitted):
    s, rigs = fitted
    frame, reach = landmark_frame(s.landmarks)
    for name in TRADITIONAL_RIGS:
        direct = fit_traditional(s.corpus_poses, frame, name, rotation_scale=reach)
        np.testing.assert_array_equal(rigs[name].corpus_fit().poses, direct.poses)


def test_held_out_take_ranks_the_rigs_as_the_paper(fitted):
    s, rigs = fitted
    errors = held_out_errors(s.corpus_poses, s.take.poses, s.landmarks, s.mandible.vertices,
                             rigs=("1dof", "3dof", "5dof"), empirical=rigs["empirical"].model)
    means = {k: error_stats(e).mean_mm for k, e in errors.items()}
    assert means["empirical"] <= 0.05 < means["5dof"] < means["3dof"] < means["1dof"]
