"""usdjaw.solve.rotations against scipy's Rotation and against finite differences."""

import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from usdjaw.solve import rotations as rot

RNG_SEED = 20180812


@pytest.fixture
def rng():
    return np.random.default_rng(RNG_SEED)


def test_angle_and_euler_against_scipy(rng):
    angles = rng.uniform(-np.pi, np.pi, (50, 3))
    for basis, axis in enumerate("xyz"):
        expected = Rotation.from_euler(axis, angles[:, basis : basis + 1]).as_matrix()
        np.testing.assert_allclose(rot.matrix_from_angle(basis, angles[:, basis]), expected, atol=1e-14)
    # Paper Eq. 1's Rx Ry Rz is scipy's intrinsic "XYZ".
    np.testing.assert_allclose(rot.matrix_from_euler_xyz(angles), Rotation.from_euler("XYZ", angles).as_matrix(), atol=1e-14)


def test_euler_round_trip(rng):
    angles = rng.uniform(-1.5, 1.5, (50, 3))
    np.testing.assert_allclose(rot.euler_xyz_from_matrix(rot.matrix_from_euler_xyz(angles)), angles, atol=1e-12)


def test_euler_derivatives_match_finite_differences(rng):
    angles = rng.uniform(-np.pi, np.pi, (20, 3))
    matrix, derivatives = rot.matrix_and_derivatives_from_euler_xyz(angles)
    np.testing.assert_allclose(matrix, rot.matrix_from_euler_xyz(angles), atol=1e-15)
    h = 1e-6
    for k in range(3):
        step = np.zeros(3)
        step[k] = h
        numeric = (rot.matrix_from_euler_xyz(angles + step) - rot.matrix_from_euler_xyz(angles - step)) / (2 * h)
        np.testing.assert_allclose(derivatives[k], numeric, atol=1e-9)


def test_axis_angle_and_rotation_vectors_against_scipy(rng):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = rng.uniform(-np.pi, np.pi, 30)
    expected = Rotation.from_rotvec(angle[:, None] * axis).as_matrix()
    np.testing.assert_allclose(rot.matrix_from_axis_angle(axis, angle), expected, atol=1e-14)
    np.testing.assert_allclose(rot.matrix_from_compact_axis_angle(angle[:, None] * axis), expected, atol=1e-15)


def test_vector_pair_takes_start_onto_end(rng):
    start = rng.normal(size=3)
    start /= np.linalg.norm(start)
    end = rng.normal(size=(30, 3))
    end /= np.linalg.norm(end, axis=1, keepdims=True)
    end = end[end @ start > -0.9]
    r = rot.matrix_from_vector_pair(start, end)
    np.testing.assert_allclose(r @ start, end, atol=1e-12)
    np.testing.assert_allclose(r @ np.swapaxes(r, 1, 2), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
    # The smallest such rotation: its axis is start x end.
    axes = Rotation.from_matrix(r).as_rotvec()
    np.testing.assert_allclose(np.cross(axes, np.cross(start, end)), 0.0, atol=1e-12)


def test_quaternions_against_scipy(rng):
    q = rng.normal(size=(30, 4))  # not unit: both normalise
    expected = Rotation.from_quat(q[:, [1, 2, 3, 0]])
    for qi, m in zip(q, expected.as_matrix()):
        np.testing.assert_allclose(rot.matrix_from_quaternion(qi), m, atol=1e-14)
    np.testing.assert_allclose(rot.compact_axis_angle_from_quaternion(q), expected.as_rotvec(), atol=1e-14)


def test_quaternion_rotation_jacobian_matches_finite_differences(rng):
    h = 1e-7
    for _ in range(10):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        v = rng.normal(size=3)
        # The formula treats q's entries as independent (Ceres' ambient Jacobian),
        # so compare with the unnormalised rotation v + 2w u x v + 2 u x (u x v).
        def rotate(p):
            w, u = p[0], p[1:]
            return v + 2 * w * np.cross(u, v) + 2 * np.cross(u, np.cross(u, v))

        numeric = np.stack([(rotate(q + h * e) - rotate(q - h * e)) / (2 * h) for e in np.eye(4)], axis=1)
        np.testing.assert_allclose(rot.quaternion_rotation_jacobian(q, v), numeric, atol=1e-7)


def test_cross_products(rng):
    v = rng.normal(size=(7, 3))
    w = rng.normal(size=(7, 3))
    np.testing.assert_allclose(rot.cross_product_matrix(v) @ w[:, :, None], np.cross(v, w)[:, :, None], atol=1e-14)
    np.testing.assert_array_equal(rot.cross_product_matrix(v[0]), rot.cross_product_matrix(v[:1])[0])
    np.testing.assert_allclose(rot.cross_with_rows(v[0], w), np.cross(v[0], w), atol=1e-14)


@pytest.mark.parametrize(
    "check, bad, shape",
    [
        (rot.check_matrix, np.zeros((2, 3, 4)), "(2, 3, 4)"),
        (rot.check_compact_axis_angle, np.zeros((5, 2)), "(5, 2)"),
        (rot.check_quaternion, np.zeros(3), "(3,)"),
    ],
)
def test_checks_name_the_shape(check, bad, shape):
    with pytest.raises(ValueError, match=rf"got {re.escape(shape)}"):
        check(bad)


def test_checks_coerce_and_reject():
    assert rot.check_matrix([[1, 0, 0], [0, 1, 0], [0, 0, 1]]).dtype == np.float64
    with pytest.raises(ValueError, match="NaN"):
        rot.check_compact_axis_angle([0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="zero quaternion"):
        rot.check_quaternion([[1.0, 0, 0, 0], [0.0, 0, 0, 0]])
    with pytest.raises(ValueError, match=r"\(3, 3\) is not a rotation"):
        rot.check_matrix(2.0 * np.eye(3), tolerance=1e-6)
    with pytest.raises(ValueError, match="basis"):
        rot.matrix_from_angle(3, 0.0)
