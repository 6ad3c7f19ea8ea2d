"""Behaviour outside the rig's assumptions in the synthetic subject (usdjaw.capture.synthetic.realism) and its floor."""

import json

import numpy as np
import pytest

from conftest import cached_subject, run_cli
from usdjaw.capture.synthetic.realism import REALISM_ON, Realism, apply_turns, off_manifold_turns
from usdjaw.capture.synthetic.subject import SUBJECT_FILES, make_subject
from usdjaw.capture.synthetic.tmj import TMJModel
from usdjaw.capture.synthetic.anatomy import get_anatomy
from usdjaw.errors import InputError
from usdjaw.solve.transforms import invert_rigid, rigidity_error, transform_points

FRAMES = 1500


@pytest.fixture(scope="module")
def real():
    return make_subject("random", FRAMES, 3)


@pytest.fixture(scope="module")
def plain():
    return make_subject("random", FRAMES, 3, realism=False)


def landmark_points(s):
    lm = s.landmarks
    return np.stack([lm.chin, lm.condyle_left, lm.condyle_right])


def test_opening_and_closing_reach_the_same_chin_point_with_condyles_apart():
    m = TMJModel(get_anatomy("human_a"))
    n0 = m.to_normalized(np.zeros((1, 3)))[0]
    p = np.linspace(n0[1], 0.9, 200)
    path = m.from_normalized(np.stack([np.zeros_like(p), p, np.full_like(p, 0.5)], axis=-1))
    no_seating = Realism(seating_mm=0.0)
    lm = m.landmarks()
    turned = {}
    for sign in (-1.0, 1.0):
        closing = np.full(len(p), sign)
        base = m.poses(path)  # the same commanded pose: only the off-manifold turn differs
        turned[sign] = apply_turns(m, base, off_manifold_turns(m, path, closing, base, no_seating,
                                                              np.random.default_rng(0)))
    chin = {k: transform_points(v, lm.chin) for k, v in turned.items()}
    np.testing.assert_allclose(chin[-1.0], chin[1.0], atol=1e-9)  # the same chin point ...
    mid = {k: 0.5 * (transform_points(v, lm.condyle_left) + transform_points(v, lm.condyle_right))
           for k, v in turned.items()}
    gap = np.linalg.norm(mid[1.0] - mid[-1.0], axis=1)
    # ... with the condyles up to the realism's gap apart, tapered to nothing at the ends of the path.
    assert 0.6 <= gap.max() <= no_seating.hysteresis_mm + 1e-9 and gap[-1] < gap.max() - 0.3
    assert np.all(rigidity_error(turned[1.0]) < 1e-9)


def test_realism_off_is_the_plain_subject_and_presets_default_to_it():
    a = make_subject("human_a", 600, 0)
    b = make_subject("human_a", 600, 0, realism=False)
    assert not a.realism.enabled and a.glitches == []
    np.testing.assert_array_equal(a.corpus_poses, b.corpus_poses)
    np.testing.assert_array_equal(a.take.poses, b.take.poses)
    assert make_subject("random", 600, 0).realism == REALISM_ON


def test_truth_leaves_the_manifold_but_keeps_the_chin(real, plain):
    lm = real.landmarks
    # The plain and the realistic subject share their motion: the chin points are the same ...
    np.testing.assert_allclose(real.take_chin, plain.take_chin, atol=1e-9)
    # ... the condyles are not: hysteresis plus seating, up to their levels' sum.
    d = np.linalg.norm(transform_points(real.take.poses, lm.condyle_left)
                       - transform_points(plain.take.poses, lm.condyle_left), axis=1)
    r = real.realism
    assert 0.15 < d.max() <= 0.5 * r.hysteresis_mm + 1.5 * r.seating_mm + 1e-6
    assert np.all(rigidity_error(real.take.poses) < 1e-9)


def test_seating_is_slow_bounded_and_independent_of_the_motion(real):
    no_hysteresis = Realism(hysteresis_mm=0.0)
    m, take = real.model, real.take
    turns = off_manifold_turns(m, take.controls, take.closing, take.poses, no_hysteresis, np.random.default_rng(1))
    lm = real.landmarks
    seated = apply_turns(m, take.poses, turns)
    mid = lambda p: 0.5 * (transform_points(p, lm.condyle_left) + transform_points(p, lm.condyle_right))
    lift = np.linalg.norm(mid(seated) - mid(take.poses), axis=1)
    assert lift.max() <= no_hysteresis.seating_mm + 1e-9 and lift.max() > 0.15
    s = np.sign(turns[:, 0]) * np.linalg.norm(turns, axis=1)
    lag = 24  # 1 s at 24 fps: the 2 s process still remembers most of itself
    assert np.corrcoef(s[:-lag], s[lag:])[0, 1] > 0.4
    assert abs(np.corrcoef(s, take.controls[:, 2])[0, 1]) < 0.5  # not the opening


def test_glitches_are_rare_isolated_of_the_stated_size_and_some_are_swaps(real, plain):
    g = real.glitches
    frames = np.array([x["frame"] for x in g])
    assert len(g) == int(0.01 * FRAMES) and np.all(np.diff(frames) >= 5)
    assert {x["kind"] for x in g} == {"swap", "jump"}
    # Independently of the generator's bookkeeping: compare the measured corpus with the truth.
    pts = landmark_points(real)
    moved = np.max([np.linalg.norm(transform_points(real.corpus_poses, q) - transform_points(real.corpus.poses, q),
                                   axis=1) for q in pts], axis=0)
    others = np.setdiff1d(np.arange(FRAMES), frames)
    assert moved[others].max() < 0.3  # noise only
    assert np.all(moved[frames] > 0.8) and np.all(moved[frames] < 5.3)
    for x in g:
        assert 1.0 - 1e-6 <= x["size_mm"] <= 5.0 + 1e-6
    swap = next(x["frame"] for x in g if x["kind"] == "swap")
    # A swap is the inverse of what was measured: the skull's and the mandible's markers exchanged.
    again = invert_rigid(real.corpus_poses[swap])
    assert np.linalg.norm(transform_points(again, pts[0]) - transform_points(real.corpus.poses[swap], pts[0])) < 0.3


def test_noise_level(real):
    frames = [x["frame"] for x in real.glitches]
    keep = np.setdiff1d(np.arange(FRAMES), frames)
    d = real.corpus_poses[keep, :3, 3] - real.corpus.poses[keep, :3, 3]
    # Translation noise plus the rotation noise's lever from the mandible centre.
    assert 0.8 * REALISM_ON.noise_mm < d.std() < 3.0 * REALISM_ON.noise_mm


def test_floor_is_zero_without_realism_and_below_the_turns_themselves(real, plain):
    assert plain.floor().mean_mm == 0.0
    f = real.floor()
    from usdjaw.solve.vertex_error import weighted_vertex_error
    v = real.mandible.vertices
    # No turn at all is one function of the chin; the floor (the best one) must beat it, but not by magic.
    none = weighted_vertex_error(plain.take.poses, real.take.poses, v, real.landmarks.vertex_weights(v))
    assert 0.3 * none.mean() < f.mean_mm < none.mean()


def test_bad_levels_are_refused():
    with pytest.raises(InputError, match="glitch_fraction"):
        Realism(glitch_fraction=0.2)
    with pytest.raises(InputError, match="seating_mm"):
        Realism(seating_mm=-1.0)
    with pytest.raises(InputError, match="realism must be"):
        make_subject("human_a", 60, realism="on")


def test_synth_flags(tmp_path):
    out = tmp_path / "off"
    proc = run_cli("synth", "--subject", "random", "--seed", "3", "--frames", "600", "--realism", "off",
                   "--out", str(out), "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert "realism" not in json.loads((out / SUBJECT_FILES["info"]).read_text())
    on = tmp_path / "on"
    proc = run_cli("synth", "--subject", "human_a", "--frames", "600", "--realism", "on", "--seating", "0",
                   "--out", str(on))
    assert proc.returncode == 0, proc.stderr and "take floor" in proc.stdout
    info = json.loads((on / SUBJECT_FILES["info"]).read_text())["realism"]
    assert info["seating_mm"] == 0.0 and info["hysteresis_mm"] == REALISM_ON.hysteresis_mm
    assert len(info["glitches"]) == 6 and info["take_floor"]["mean_mm"] > 0.0
