import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usdjaw.solve.frame import jaw_frame
from usdjaw.solve.rotations import euler_xyz_from_matrix, matrix_from_angle, matrix_from_euler_xyz
from usdjaw.solve.transforms import (
    check_transforms,
    invert_rigid,
    matrix_from_rig_params,
    rig_params_from_matrix,
    rigidity_error,
    transform_points,
)

FRAME = jaw_frame([50.0, -8.0, -15.0], [-50.0, -8.0, -15.0], [0.0, -48.0, 62.0])


def test_axis_rotations_are_right_handed():
    # A quarter turn about +X takes +Y to +Z, about +Y takes +Z to +X, about +Z takes +X to +Y.
    q = np.pi / 2
    np.testing.assert_allclose(matrix_from_angle(0, q) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(matrix_from_angle(1, q) @ [0, 0, 1], [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(matrix_from_angle(2, q) @ [1, 0, 0], [0, 1, 0], atol=1e-15)


def test_eq1_matches_a_hand_composed_product():
    theta = np.array([0.3, -0.1, 0.05, 1.0, -2.0, 3.0])
    t = np.eye(4)
    t[:3, 3] = theta[3:]
    r = np.eye(4)
    r[:3, :3] = matrix_from_angle(0, theta[0]) @ matrix_from_angle(1, theta[1]) @ matrix_from_angle(2, theta[2])
    expected = FRAME @ r @ t @ np.linalg.inv(FRAME)
    np.testing.assert_allclose(matrix_from_rig_params(theta, FRAME), expected, atol=1e-12)


def test_opening_moves_the_chin_down_and_back():
    chin = np.array([0.0, -48.0, 62.0])
    opened = transform_points(matrix_from_rig_params([0.3, 0, 0, 0, 0, 0], FRAME), chin)
    assert opened[1] < chin[1] - 10 and opened[2] < chin[2]


angles = st.floats(-1.5, 1.5)
lengths = st.floats(-30.0, 30.0)


@settings(max_examples=200, deadline=None)
@given(st.tuples(angles, angles, angles, lengths, lengths, lengths))
def test_rig_params_round_trip(theta):
    theta = np.array(theta)
    pose = matrix_from_rig_params(theta, FRAME)
    assert rigidity_error(pose) < 1e-12
    np.testing.assert_allclose(rig_params_from_matrix(pose, FRAME), theta, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(st.tuples(angles, angles, angles))
def test_euler_inverse(a):
    r = matrix_from_euler_xyz(np.array(a))
    np.testing.assert_allclose(matrix_from_euler_xyz(euler_xyz_from_matrix(r)), r, atol=1e-12)


def test_invert_and_transform_points_batched():
    rng = np.random.default_rng(3)
    theta = rng.normal(0, 0.3, (7, 6))
    poses = matrix_from_rig_params(theta, FRAME)
    np.testing.assert_allclose(invert_rigid(poses) @ poses, np.broadcast_to(np.eye(4), (7, 4, 4)), atol=1e-12)
    pts = rng.normal(0, 50, (5, 3))
    moved = transform_points(poses, pts)
    assert moved.shape == (7, 5, 3)
    homog = np.c_[pts, np.ones(5)]
    np.testing.assert_allclose(moved[2], (poses[2] @ homog.T).T[:, :3], atol=1e-12)


def test_check_transforms_names_the_shape():
    with pytest.raises(ValueError, match=r"\(3, 3\)"):
        check_transforms(np.eye(3))
    with pytest.raises(ValueError, match="NaN"):
        check_transforms(np.full((4, 4), np.nan))


def test_rigidity_error_flags_scale_and_shear():
    scaled = np.diag([1.01, 1, 1, 1])
    assert rigidity_error(scaled) > 1e-3
    assert rigidity_error(np.eye(4)) == 0
