import numpy as np
import pytest

from usdjaw.solve.frame import frame_with_origin, jaw_axes, jaw_frame
from usdjaw.solve.procrustes import kabsch, procrustes
from usdjaw.solve.transforms import matrix_from_rig_params, rigidity_error, transform_points

LEFT, RIGHT, CHIN = np.array([50.0, -8, -15]), np.array([-50.0, -8, -15]), np.array([0.0, -48, 62])


def test_jaw_frame_follows_paper_3_1():
    c = jaw_frame(LEFT, RIGHT, CHIN)
    x, y, z, o = c[:3, 0], c[:3, 1], c[:3, 2], c[:3, 3]
    np.testing.assert_allclose(o, (LEFT + RIGHT) / 2)
    np.testing.assert_allclose(x, (LEFT - RIGHT) / np.linalg.norm(LEFT - RIGHT))
    assert abs(x @ z) < 1e-15
    assert (CHIN - o) @ z > 0 and np.allclose(np.cross(CHIN - o, z) @ x, np.linalg.norm(np.cross(CHIN - o, z)))
    np.testing.assert_allclose(np.cross(z, x), y)
    assert y[1] > 0.5  # roughly up
    assert rigidity_error(c) < 1e-15


@pytest.mark.parametrize(
    "left,right,chin,match",
    [(LEFT, LEFT + 1e-4, CHIN, "condyles"), (LEFT, RIGHT, np.array([10.0, -8, -15]), "reference point")],
)
def test_degenerate_landmarks(left, right, chin, match):
    with pytest.raises(ValueError, match=match):
        jaw_axes(left, right, chin)


def test_frame_with_origin_keeps_axes():
    c = jaw_frame(LEFT, RIGHT, CHIN)
    moved = frame_with_origin(c, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(moved[:3, :3], c[:3, :3])
    np.testing.assert_array_equal(moved[:3, 3], [1.0, 2.0, 3.0])


def test_kabsch_recovers_a_rigid_motion():
    rng = np.random.default_rng(1)
    truth = matrix_from_rig_params([0.4, -0.3, 0.2, 5.0, -3.0, 2.0], jaw_frame(LEFT, RIGHT, CHIN))
    src = rng.normal(0, 40, (12, 3))
    np.testing.assert_allclose(kabsch(src, transform_points(truth, src)), truth, atol=1e-10)


def test_kabsch_never_returns_a_reflection():
    src = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    mirrored = src * np.array([-1.0, 1, 1])
    t = kabsch(src, mirrored)
    assert np.linalg.det(t[:3, :3]) > 0.999


def test_procrustes_scale():
    rng = np.random.default_rng(2)
    src = rng.normal(0, 10, (8, 3))
    rigid = matrix_from_rig_params([0.1, 0.2, -0.3, 1, 2, 3], np.eye(4))
    dst = 1.7 * transform_points(rigid, src) + np.array([4.0, 0, 0])
    t, s = procrustes(src, dst)
    assert s == pytest.approx(1.7)
    np.testing.assert_allclose(transform_points(t, src), dst, atol=1e-10)
