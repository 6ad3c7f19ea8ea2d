import numpy as np

from usdjaw.solve.bijectivity import bijectivity_measure
from usdjaw.solve.transforms import matrix_from_rig_params


def test_a_function_scores_low_and_a_fold_scores_high():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 20, (2000, 3))
    # Poses a smooth function of the point: neighbours differ little.
    theta = np.zeros((2000, 6))
    theta[:, 0] = pts[:, 1] * 0.001
    theta[:, 3:] = pts * 0.05
    smooth = bijectivity_measure(pts, matrix_from_rig_params(theta, np.eye(4)), np.eye(4), 100.0)
    # Same points, but half of them carry a pose 5 mm away: a two-valued map.
    folded_theta = theta.copy()
    folded_theta[::2, 4] += 5.0
    folded = bijectivity_measure(pts, matrix_from_rig_params(folded_theta, np.eye(4)), np.eye(4), 100.0)
    assert np.median(smooth) < 0.2
    assert np.median(folded) > 2.0


def test_far_neighbours_do_not_count():
    pts = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    poses = matrix_from_rig_params(np.array([[0, 0, 0, 0, 0, 0], [0, 0, 0, 50.0, 0, 0]]), np.eye(4))
    assert np.all(bijectivity_measure(pts, poses, np.eye(4), 100.0) < 1e-9)
