"""Retargeting (paper §5.2, §6.2) against the target subjects' own ground truth."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import cached_rig, cached_subject

from usdjaw.errors import FitError
from usdjaw.solve.envelope_deform import deform_envelope, transform_envelope
from usdjaw.solve.frame import jaw_frame
from usdjaw.solve.retarget import RETARGET_PRESETS, TargetPose, retarget_rig
from usdjaw.solve.transforms import rigidity_error, transform_points
from usdjaw.solve.vertex_error import vertex_weights, weighted_vertex_error


def target_poses(subject, names=("front", "back", "left", "right", "down"), whole=True) -> list[TargetPose]:
    lm = subject.landmarks
    extremal = subject.model.extremal_poses()
    return [TargetPose(n, transform_points(extremal[n], lm["chin"]), extremal[n] if whole else None) for n in names]


def take_errors(rig, subject) -> np.ndarray:
    """Weighted vertex error of the rig driven by the take's chin points, against the take's true poses."""
    lm = subject.landmarks
    take = subject.take.poses
    poses, _ = rig.pose_from_chin(transform_points(take, lm["chin"]))
    vertices = subject.mandible.vertices
    weights = vertex_weights(vertices, jaw_frame(lm["condyle_left"], lm["condyle_right"], lm["chin"]), lm["chin"])
    return weighted_vertex_error(poses, take, vertices, weights)


@pytest.fixture(scope="module")
def human_b_results():
    target = cached_subject("human_b")
    out = {}
    for mode in ("full", "reduced"):
        out[mode] = retarget_rig(cached_rig("human_a"), target_poses(target), landmarks=target.landmarks, mode=mode)
    return target, out


def test_human_to_human_full_beats_reduced_on_the_targets_take(human_b_results):
    target, results = human_b_results
    full, reduced = (take_errors(results[m].rig, target) for m in ("full", "reduced"))
    print(f"human_a -> human_b take: full mean {full.mean():.4f} mm p95 {np.percentile(full, 95):.4f}; "
          f"reduced mean {reduced.mean():.4f} p95 {np.percentile(reduced, 95):.4f}")
    assert full.mean() <= 0.3
    assert reduced.mean() <= 1.0
    assert full.mean() < reduced.mean()
    assert np.percentile(full, 95) < np.percentile(reduced, 95)


def test_full_adaptation_reproduces_the_input_poses(human_b_results):
    target, results = human_b_results
    result = results["full"]
    poses = target_poses(target)
    lm = target.landmarks
    vertices = target.mandible.vertices
    weights = vertex_weights(vertices, jaw_frame(lm["condyle_left"], lm["condyle_right"], lm["chin"]), lm["chin"])
    rig_poses, _ = result.rig.pose_from_chin(np.array([p.chin for p in poses]))
    errors = weighted_vertex_error(rig_poses, np.array([p.transform for p in poses]), vertices, weights)
    assert errors.max() <= 0.1, dict(zip([p.name for p in poses], errors))
    # The neutral pose stays the identity.
    neutral, _ = result.rig.pose_from_chin(lm["chin"])
    assert weighted_vertex_error(neutral, np.eye(4)[None], vertices, weights)[0] <= 0.1


def test_adapted_envelope_meets_the_measured_chin_points(human_b_results):
    target, results = human_b_results
    for result in results.values():
        poses = target_poses(target)
        reached = result.rig.envelope.points(result.pose_sliders)
        np.testing.assert_allclose(reached, [p.chin for p in poses], atol=1e-6)
        assert result.rig.envelope.bijectivity_check() > 0.0


def test_human_to_creature_poses_are_rigid_finite_and_inside():
    creature = cached_subject("creature")
    result = retarget_rig(cached_rig("human_a"), target_poses(creature), landmarks=creature.landmarks,
                          weights="creature")
    sliders = np.random.default_rng(3).random((4000, 3))
    poses = result.rig.pose_from_sliders(sliders)
    assert np.isfinite(poses).all()
    assert rigidity_error(poses).max() < 1e-9
    chin = transform_points(poses, result.rig.reference_point)
    # The RBF places the chin within 0.04 mm (median) of the slider's envelope point on a 230 mm jaw.
    assert result.rig.envelope.contains(chin, tol_mm=0.25).all()
    assert result.rig.envelope.contains(chin, tol_mm=0.05).mean() >= 0.99
    errors = take_errors(result.rig, creature)
    print(f"human_a -> creature take: mean {errors.mean():.3f} mm, p95 {np.percentile(errors, 95):.3f} mm")
    assert np.isfinite(errors).all() and errors.mean() < 2.0


def test_deformation_meets_constraints_and_keeps_an_aligned_envelope():
    rig = cached_rig("human_a")
    moved = transform_envelope(rig.envelope, np.diag([1.1, 0.9, 1.0, 1.0]) @ np.eye(4))
    s = np.array([[0.5, 0.0, 0.0], [0.5, 0.0, 1.0], [0.0, 0.0, 0.6], [1.0, 0.0, 0.6], [0.5, 1.0, 0.5]])
    unchanged = deform_envelope(moved, s, moved.points(s))
    np.testing.assert_allclose(unchanged.sheets, moved.sheets, atol=1e-9)
    goal = moved.points(s) + np.random.default_rng(0).normal(0.0, 0.5, (5, 3))
    bent = deform_envelope(moved, s, goal)
    np.testing.assert_allclose(bent.points(s), goal, atol=1e-9)


def test_bad_poses_are_refused():
    rig = cached_rig("human_a")
    target = cached_subject("human_b")
    lm = target.landmarks
    with pytest.raises(FitError, match="at least 4"):
        retarget_rig(rig, target_poses(target, ("front", "back", "down")), landmarks=lm)
    poses = target_poses(target)
    metres = [TargetPose(p.name, p.chin / 1000.0, None) for p in poses]
    with pytest.raises(FitError, match="units"):
        retarget_rig(rig, metres, mode="reduced")
    swapped = {"left": "right", "right": "left"}
    mirrored = [TargetPose(swapped.get(p.name, p.name), p.chin, p.transform) for p in poses]
    with pytest.raises(FitError, match="mirrored"):
        retarget_rig(rig, mirrored, landmarks=lm)
    with pytest.raises(FitError, match="whole poses"):
        retarget_rig(rig, target_poses(target, whole=False), landmarks=lm, mode="full")
    with pytest.raises(FitError, match="unknown name"):
        retarget_rig(rig, [TargetPose("sideways", poses[0].chin)] + poses[1:], landmarks=lm)
    with pytest.raises(FitError, match="preset"):
        retarget_rig(rig, poses, landmarks=lm, weights="dragon")
    assert set(RETARGET_PRESETS) == {"human", "creature"}


def test_full_adaptation_tolerates_annotation_noise():
    """Hand-clicked teeth: every landmark of every pose off by 0.1 mm (sigma), in the neutral and the posed frame."""
    from usdjaw.capture.synthetic.subject import teeth_landmarks
    from usdjaw.solve.procrustes import kabsch

    target = cached_subject("human_b")
    neutral = teeth_landmarks(target.landmarks)
    rng = np.random.default_rng(5)
    poses = []
    for pose in target_poses(target):
        posed = transform_points(pose.transform, neutral) + rng.normal(0.0, 0.1, (3, 3))
        poses.append(TargetPose(pose.name, posed[0], kabsch(neutral + rng.normal(0.0, 0.1, (3, 3)), posed)))
    errors = take_errors(retarget_rig(cached_rig("human_a"), poses, landmarks=target.landmarks).rig, target)
    assert errors.mean() <= 0.3 and np.percentile(errors, 95) <= 0.5
