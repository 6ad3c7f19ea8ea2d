import numpy as np
import pytest

from usdjaw.solve.frame import jaw_frame
from usdjaw.solve.transforms import matrix_from_rig_params
from usdjaw.solve.vertex_error import FRONT_WEIGHT, vertex_weights, weighted_vertex_error

LEFT, RIGHT, CHIN = np.array([50.0, -8, -15]), np.array([-50.0, -8, -15]), np.array([0.0, -48, 62])
FRAME = jaw_frame(LEFT, RIGHT, CHIN)


def test_weight_map_is_front_heavy_and_normalised():
    pts = np.array([LEFT, RIGHT, CHIN, (LEFT + CHIN) / 2])
    w = vertex_weights(pts, FRAME, CHIN)
    assert w.sum() == pytest.approx(1.0)
    assert w[2] / w[0] == pytest.approx(FRONT_WEIGHT)
    assert w[0] == pytest.approx(w[1])
    assert w[0] < w[3] < w[2]


def test_translation_error_is_its_length():
    rng = np.random.default_rng(0)
    verts = rng.normal(0, 40, (300, 3))
    w = vertex_weights(verts, FRAME, CHIN)
    a = np.repeat(np.eye(4)[None], 3, axis=0)
    b = a.copy()
    b[:, :3, 3] = [[3.0, 4.0, 0.0], [0, 0, 1e-3], [0, 0, 0]]
    np.testing.assert_allclose(weighted_vertex_error(a, b, verts, w), [5.0, 1e-3, 0.0], atol=1e-12)


def test_chunked_equals_direct():
    rng = np.random.default_rng(1)
    verts = rng.normal(0, 40, (50, 3))
    w = vertex_weights(verts, FRAME, CHIN)
    a = matrix_from_rig_params(rng.normal(0, 0.2, (1300, 6)), FRAME)
    b = matrix_from_rig_params(rng.normal(0, 0.2, (1300, 6)), FRAME)
    direct = [w @ np.linalg.norm((a[f] - b[f])[:3, :3] @ verts.T + (a[f] - b[f])[:3, 3:], axis=0) for f in (0, 700, 1299)]
    np.testing.assert_allclose(weighted_vertex_error(a, b, verts, w)[[0, 700, 1299]], direct, rtol=1e-12)


def test_shape_errors():
    with pytest.raises(ValueError, match="shape"):
        weighted_vertex_error(np.eye(4)[None], np.eye(4)[None], np.zeros((3, 3)), np.ones(2))
