"""The empirical rig against the simulator's ground truth (held-out takes, extremal poses)."""

import warnings

import numpy as np
import pytest

from conftest import cached_subject
from usdjaw.errors import FitError, InputError, UsdjawWarning
from usdjaw.solve.empirical_fit import fit_empirical_rig
from usdjaw.solve.evaluation import error_stats, held_out_errors
from usdjaw.solve.frame import jaw_frame
from usdjaw.solve.transforms import rigidity_error, transform_points
from usdjaw.solve.vertex_error import vertex_weights, weighted_vertex_error


@pytest.fixture(scope="module")
def rigs():
    out = {}
    for name in ("human_a", "human_b"):
        s = cached_subject(name, 9000)
        out[name] = (s, fit_empirical_rig(s.corpus_poses, s.landmarks))
    return out


def pose_error(subject, a, b):
    lm = subject.landmarks
    v = np.asarray(subject.mandible.vertices)
    w = vertex_weights(v, jaw_frame(lm["condyle_left"], lm["condyle_right"], lm["chin"]), lm["chin"])
    return weighted_vertex_error(np.asarray(a).reshape(-1, 4, 4), np.asarray(b).reshape(-1, 4, 4), v, w)


@pytest.mark.parametrize("name", ["human_a", "human_b"])
def test_held_out_take_accuracy(rigs, name):
    s, rig = rigs[name]
    errors = held_out_errors(s.corpus_poses, s.take.poses, s.landmarks, s.mandible.vertices,
                             rigs=("3dof", "5dof"), empirical=rig)
    emp, three, five = (error_stats(errors[k]) for k in ("empirical", "3dof", "5dof"))
    assert emp.mean_mm <= 0.05
    assert emp.p95_mm <= 0.1
    assert emp.mean_mm * 20 <= three.mean_mm
    assert emp.mean_mm < five.mean_mm


def test_slider_semantics_match_the_extremal_poses(rigs):
    s, rig = rigs["human_a"]
    truth = s.model.extremal_poses()
    cases = {"back": (0.5, 0.0, 0.0), "front": (0.5, 0.0, 1.0), "left": (0.0, 0.0, 0.5),
             "right": (1.0, 0.0, 0.5), "down": (0.5, 1.0, 0.5)}
    chin0 = s.landmarks["chin"]
    for name, sliders in cases.items():
        pose = rig.pose_from_sliders(sliders)[0]
        moved = transform_points(pose, chin0)
        expected = transform_points(truth[name], chin0)
        if name in ("back", "down"):
            assert pose_error(s, pose, truth[name])[0] < 0.3, name
        elif name == "front":
            assert moved[2] > chin0[2] + 7.0 and abs(moved[0] - chin0[0]) < 0.5
        else:
            # Far left is +X, far right -X, both as far as the simulator goes.
            assert np.sign(moved[0] - chin0[0]) == np.sign(expected[0] - chin0[0]), name
            assert abs(moved[0] - expected[0]) < 1.0, name


def test_poses_are_rigid_and_finite_over_the_cube(rigs):
    _, rig = rigs["human_a"]
    s = np.random.default_rng(0).random((20000, 3))
    poses = rig.pose_from_sliders(s)
    assert np.isfinite(poses).all()
    assert rigidity_error(poses).max() < 1e-9


def test_direct_manipulation_projects_outside_points(rigs):
    s, rig = rigs["human_a"]
    chin0 = s.landmarks["chin"]
    inside = rig.chin_from_sliders([[0.5, 0.5, 0.5]])
    far = chin0 + np.array([[0.0, 30.0, 0.0]])  # through the upper teeth
    poses, flags = rig.pose_from_chin(np.concatenate([inside, far]))
    assert flags.tolist() == [True, False]
    projected = transform_points(poses[1], chin0)
    assert rig.envelope.contains(projected[None], tol_mm=0.05)[0]
    back = rig.sliders_from_chin(inside)
    np.testing.assert_allclose(back, [[0.5, 0.5, 0.5]], atol=1e-6)


def test_sliders_are_clamped_with_one_warning_and_nan_is_refused(rigs):
    _, rig = rigs["human_a"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        clamped = rig.pose_from_sliders([[1.5, -0.2, 0.5], [2.0, 0.5, 0.5]])
    assert len([w for w in caught if issubclass(w.category, UsdjawWarning)]) == 1
    np.testing.assert_allclose(clamped[0], rig.pose_from_sliders([[1.0, 0.0, 0.5]])[0])
    with pytest.raises(InputError, match="row 1"):
        rig.pose_from_sliders([[0.5, 0.5, 0.5], [np.nan, 0.5, 0.5]])


def test_a_corpus_that_only_opens_does_not_span_a_volume():
    s = cached_subject("human_a", 3000)
    start, stop = next((a, b) for label, a, b in s.corpus.segments if label == "sagittal_border")
    # Pure hinge frames of the sagittal border: a curve, not a volume.
    chin = transform_points(s.corpus_poses, s.landmarks["chin"])
    flat = [i for i in range(start, stop) if abs(chin[i, 0] - s.landmarks["chin"][0]) < 0.05]
    with pytest.raises(FitError):
        fit_empirical_rig(s.corpus_poses[flat], s.landmarks, n_centers=8)


def test_too_few_frames_for_the_centres():
    s = cached_subject("human_a", 600)
    with pytest.raises(FitError, match="centre"):
        fit_empirical_rig(s.corpus_poses[::2], s.landmarks, n_centers=200)
