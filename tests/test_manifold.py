"""The manifold map Phi (paper Eq. 3, 9): reproduction, refinement, errors, held-out accuracy."""

import numpy as np
import pytest

from usdjaw.capture.synthetic.anatomy import get_anatomy
from usdjaw.capture.synthetic.motion import add_measurement_noise, corpus_motion, take_motion
from usdjaw.capture.synthetic.tmj import TMJModel
from usdjaw.errors import FitError, InputError
from usdjaw.solve.evaluation import error_stats, proxy_mandible_points
from usdjaw.solve.frame import jaw_frame
from usdjaw.solve.manifold import (
    CHOICE_TOLERANCE_MM,
    MIN_POINTS_PER_CENTER,
    WIDTH_RANGE,
    RBFManifold,
    choose_center_count,
    fit_manifold,
    regression_cost,
    uniform_centers,
)
from usdjaw.solve.traditional import fit_traditional
from usdjaw.solve.transforms import matrix_from_rig_params, transform_points
from usdjaw.solve.vertex_error import vertex_weights, weighted_vertex_error

LEFT, RIGHT, CHIN = np.array([50.0, -8, -15]), np.array([-50.0, -8, -15]), np.array([0.0, -48, 62])
FRAME = jaw_frame(LEFT, RIGHT, CHIN)
# A box about the size of a human envelope below and in front of the chin.
BOX_LOW, BOX_HIGH = np.array([-10.0, -40.0, -5.0]), np.array([10.0, 0.0, 20.0])


def box_points(rng, n):
    return CHIN + rng.uniform(BOX_LOW, BOX_HIGH, (n, 3))


def smooth_params(points):
    """A smooth, jaw-like Theta(p): opening and protrusion grow with the chin's drop."""
    u = (points - CHIN) / (BOX_HIGH - BOX_LOW)
    return np.stack(
        [
            -0.6 * u[:, 1] + 0.1 * u[:, 1] ** 2,
            0.05 * np.sin(2.0 * u[:, 0]),
            0.02 * u[:, 0] * u[:, 1],
            1.0 * u[:, 0] + 0.2 * u[:, 2],
            3.0 * u[:, 1] ** 2,
            -12.0 * u[:, 1] + 2.0 * np.cos(u[:, 2]),
        ],
        axis=1,
    )


@pytest.fixture(scope="module")
def box_centers():
    rng = np.random.default_rng(0)
    return uniform_centers(box_points(rng, 20000), 48, rng)


@pytest.fixture(scope="module")
def subject():
    """human_a as in the design brief: a 9000-frame noisy corpus, its 6-DOF fit, a held-out take."""
    model = TMJModel(get_anatomy("human_a"))
    lm = model.landmarks()
    frame0 = jaw_frame(lm["condyle_left"], lm["condyle_right"], lm["chin"])
    motion = corpus_motion(model, 9000, np.random.default_rng(0))
    measured = add_measurement_noise(motion.poses, model.anatomy, np.random.default_rng(1))
    fit = fit_traditional(measured, frame0, "6dof", rotation_scale=np.linalg.norm(lm["chin"] - frame0[:3, 3]))
    take = take_motion(model, 1200, np.random.default_rng(5))
    # The feasible set sampled in control space is not uniform in chin space:
    # one point per 1 mm voxel is.
    sample = transform_points(model.poses(model.sample_controls(60000, np.random.default_rng(2))), lm["chin"])
    _, first = np.unique(np.floor(sample).astype(int), axis=0, return_index=True)
    return {
        "landmarks": lm,
        "frame": fit.frame,
        "params": fit.params,
        "chin": transform_points(fit.poses, lm["chin"]),
        "take": take.poses,
        "sample": sample[np.sort(first)],
    }


@pytest.fixture(scope="module")
def subject_fits(subject):
    centers = uniform_centers(subject["sample"], 96, np.random.default_rng(3))
    args = (subject["chin"], subject["params"], subject["frame"], centers)
    return {"linear": fit_manifold(*args, refine=False), "refined": fit_manifold(*args)}


# ----------------------------------------------------------------- evaluation


def test_eq3_by_hand():
    rng = np.random.default_rng(1)
    centers, sigmas, weights = rng.normal(0, 5, (7, 3)), rng.uniform(2, 6, 7), rng.normal(0, 1, (7, 6))
    points = rng.normal(0, 5, (50, 3))
    g = np.exp(-0.5 * np.sum((points[:, None] - centers[None]) ** 2, axis=2) / sigmas**2)
    expected = (g @ weights) / g.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(RBFManifold(centers, sigmas, weights).params(points), expected, rtol=1e-12, atol=1e-13)


def test_poses_are_eq1_of_params_for_any_batch(box_centers):
    rng = np.random.default_rng(2)
    weights = rng.normal(0, [0.3, 0.1, 0.1, 3, 3, 6], (48, 6))
    manifold = RBFManifold(box_centers, np.full(len(box_centers), 7.0), weights)
    points = box_points(rng, 10000)  # several evaluation chunks and BLAS blocks
    params = manifold.params(points)
    np.testing.assert_allclose(manifold.poses(points, FRAME), matrix_from_rig_params(params, FRAME), atol=1e-12)
    # One point, (3,) -> (6,) and (4, 4), equals its row of the batch.
    np.testing.assert_allclose(manifold.params(points[17]), params[17], atol=1e-14)
    single = manifold.poses(points[17], FRAME)
    np.testing.assert_allclose(single, matrix_from_rig_params(params[17], FRAME), atol=1e-12)
    assert manifold.params(np.zeros((0, 3))).shape == (0, 6)


def test_far_points_get_the_nearest_centre_instead_of_nan():
    centers = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    weights = np.array([[1.0] * 6, [2.0] * 6])
    manifold = RBFManifold(centers, [1.0, 1.0], weights)
    far = manifold.params([[5e3, 0.0, 0.0], [-5e3, 0.0, 0.0]])
    np.testing.assert_allclose(far, weights[[1, 0]], atol=1e-12)


def test_manifold_arrays_are_read_only(box_centers):
    manifold = RBFManifold(box_centers, np.full(48, 5.0), np.zeros((48, 6)))
    with pytest.raises(ValueError):
        manifold.weights[0, 0] = 1.0


# ----------------------------------------------------------------- fitting


def test_reproduces_a_map_it_can_represent(box_centers):
    rng = np.random.default_rng(4)
    truth = RBFManifold(box_centers, np.full(48, 7.0), rng.normal(0, [0.2, 0.05, 0.02, 1, 2, 5], (48, 6)))
    points, test = box_points(rng, 3000), box_points(rng, 2000)
    linear = fit_manifold(points, truth.params(points), FRAME, box_centers, sigma=7.0, refine=False)
    # Only the ridge keeps it from exact: ~1e-5 of the parameters' spread.
    np.testing.assert_allclose(linear.params(test), truth.params(test), atol=1e-4)
    refined = fit_manifold(points, truth.params(points), FRAME, box_centers, sigma=7.0)
    np.testing.assert_allclose(refined.sigmas, 7.0, rtol=0.02)
    np.testing.assert_allclose(refined.params(test), truth.params(test), atol=2e-3)


def test_reproduces_constants_exactly(box_centers):
    points = box_points(np.random.default_rng(5), 1000)
    theta = np.tile([0.3, -0.02, 0.01, 0.5, 1.5, 6.0], (1000, 1))
    manifold = fit_manifold(points, theta, FRAME, box_centers, refine=False)
    np.testing.assert_allclose(manifold.params(box_points(np.random.default_rng(6), 100)), theta[:100], atol=1e-12)


def test_approximates_a_smooth_map(box_centers):
    rng = np.random.default_rng(7)
    points, test = box_points(rng, 4000), box_points(rng, 2000)
    manifold = fit_manifold(points, smooth_params(points), FRAME, box_centers)
    err = np.abs(manifold.params(test) - smooth_params(test)).max(axis=0)
    # A normalized RBF flattens linear trends towards the border of its
    # centres; 48 of them still hold every parameter to 1 % of its range.
    assert np.all(err <= 0.01 * np.ptp(smooth_params(test), axis=0)), err


def test_width_jacobian_matches_finite_differences():
    """The refinement's analytic normal equations (total derivative through psi(sigma))."""
    from usdjaw.solve import manifold_fit as mf

    rng = np.random.default_rng(10)
    points, centers = rng.normal(0, 10, (400, 3)), rng.normal(0, 10, (7, 3))
    theta = np.c_[rng.uniform(0, 0.4, 400), rng.normal(0, 0.05, (400, 2)), rng.normal(0, 3, (400, 3))]
    corpus = mf.Corpus(points, theta, 90.0)
    cost = mf._WidthCost(corpus, centers, 1e-2, mf._mean_metric(corpus))

    def residuals(log_sigmas):
        w, _ = mf._kernels(points, centers, np.exp(log_sigmas))
        psi = mf._LinearSolve(w, theta, 1e-2).psi
        res, _ = corpus.residuals(w @ psi, False)
        return np.concatenate([res.ravel(), ((psi - theta.mean(axis=0)) @ cost._ridge_factor.T).ravel()])

    x = np.log(rng.uniform(5, 9, 7))
    jac = np.stack([(residuals(x + 1e-6 * e) - residuals(x - 1e-6 * e)) / 2e-6 for e in np.eye(7)], axis=1)
    total, normal, gradient = cost._terms(x, True)
    r = residuals(x)
    assert total == pytest.approx(r @ r, rel=1e-12)
    np.testing.assert_allclose(normal, jac.T @ jac, rtol=1e-6, atol=1e-8 * np.abs(normal).max())
    np.testing.assert_allclose(gradient, jac.T @ r, rtol=1e-6, atol=1e-8 * np.abs(gradient).max())


def test_refinement_lowers_eq9_and_keeps_widths_positive_and_bounded(subject, subject_fits):
    args = (subject["chin"], subject["params"], subject["frame"])
    linear, refined = subject_fits["linear"], subject_fits["refined"]
    assert regression_cost(refined, *args) < 0.8 * regression_cost(linear, *args)
    start = linear.sigmas[0]
    assert np.all(refined.sigmas > 0)
    assert np.all(refined.sigmas >= WIDTH_RANGE[0] * start * (1 - 1e-9))
    assert np.all(refined.sigmas <= WIDTH_RANGE[1] * start * (1 + 1e-9))
    assert not np.allclose(refined.sigmas, start)


def test_held_out_take_meets_the_paper_targets(subject, subject_fits):
    """Paper §6.1 / brief: mean weighted mandible error <= 0.05 mm, p95 <= 0.1 mm on a held-out take."""
    lm, frame = subject["landmarks"], subject["frame"]
    vertices = proxy_mandible_points(lm)
    weights = vertex_weights(vertices, frame, lm["chin"])
    chin = transform_points(subject["take"], lm["chin"])
    for name, manifold in subject_fits.items():
        errors = weighted_vertex_error(manifold.poses(chin, frame), subject["take"], vertices, weights)
        stats = error_stats(errors)
        assert stats.mean_mm <= 0.05 and stats.p95_mm <= 0.1, (name, stats)
    # Measured (96 centres): linear 0.0088 / 0.020 mm, refined 0.0062 / 0.018 mm.
    assert stats.mean_mm <= 0.01 and stats.p95_mm <= 0.03, stats


def test_fit_is_deterministic(subject):
    centers = uniform_centers(subject["sample"], 32, 11)
    np.testing.assert_array_equal(centers, uniform_centers(subject["sample"], 32, 11))
    args = (subject["chin"][:2000], subject["params"][:2000], subject["frame"], centers)
    a, b = fit_manifold(*args), fit_manifold(*args)
    np.testing.assert_array_equal(a.sigmas, b.sigmas)
    np.testing.assert_array_equal(a.weights, b.weights)


def test_uniform_centers_spread_evenly():
    sample = np.random.default_rng(8).uniform(0, 30, (20000, 3))
    centers = uniform_centers(sample, 64, 0)
    gaps = np.sort(np.linalg.norm(centers[:, None] - centers[None], axis=2), axis=1)[:, 1]
    # A 30 mm cube holds 64 centres at about 7.5 mm spacing; no clumps, no holes.
    assert gaps.min() > 0.5 * np.median(gaps)
    assert np.all(centers.min(axis=0) < 2.0) and np.all(centers.max(axis=0) > 28.0)
    assert len(np.unique(centers, axis=0)) == 64


def test_choose_center_count(subject):
    args = (subject["chin"], subject["params"], subject["frame"], subject["sample"])
    choice, errors = choose_center_count(*args, (16, 32, 64, 128), rng=0)
    assert sorted(errors) == [16, 32, 64, 128]
    assert errors[16] > errors[128]
    best = min(errors.values())
    assert errors[choice] ** 2 - best**2 <= CHOICE_TOLERANCE_MM**2
    smaller = [n for n in errors if n < choice]
    assert all(errors[n] ** 2 - best**2 > CHOICE_TOLERANCE_MM**2 for n in smaller)
    assert choose_center_count(*args, (16, 32, 64, 128), rng=0) == (choice, errors)


def test_short_corpus_offers_only_the_counts_it_supports(subject):
    """240 frames: 192 train, so at most 38 centres at 5 points each; larger counts are skipped, not fatal."""
    keep = slice(0, 240)
    args = (subject["chin"][keep], subject["params"][keep], subject["frame"], subject["sample"])
    choice, errors = choose_center_count(*args, (16, 32, 64, 128), rng=0)
    assert sorted(errors) == [16, 32] and choice in (16, 32)
    with pytest.raises(FitError, match="cannot fit 64 centres"):
        choose_center_count(*args, (64, 128), rng=0)


# ----------------------------------------------------------------- bad input


def test_bad_input_raises_fit_error(box_centers):
    rng = np.random.default_rng(9)
    points = box_points(rng, 1000)
    theta = smooth_params(points)
    nan_points = points.copy()
    nan_points[3, 1] = np.nan
    nan_params = theta.copy()
    nan_params[5, 0] = np.inf
    with pytest.raises(FitError, match="NaN"):
        fit_manifold(nan_points, theta, FRAME, box_centers)
    with pytest.raises(FitError, match="NaN"):
        fit_manifold(points, nan_params, FRAME, box_centers)
    with pytest.raises(FitError, match="match the points"):
        fit_manifold(points, theta[:-1], FRAME, box_centers)
    with pytest.raises(FitError, match=f"need at least {MIN_POINTS_PER_CENTER * 48}"):
        fit_manifold(points[:100], theta[:100], FRAME, box_centers)
    with pytest.raises(FitError, match="duplicate"):
        fit_manifold(points, theta, FRAME, np.concatenate([box_centers[:10], box_centers[:1]]))
    with pytest.raises(FitError, match="rigid"):
        fit_manifold(points, theta, 2.0 * FRAME, box_centers)
    with pytest.raises(FitError, match="positive width"):
        fit_manifold(points, theta, FRAME, box_centers, sigma=-1.0)
    with pytest.raises(FitError, match="rotation_scale"):
        fit_manifold(points, theta, FRAME, box_centers, rotation_scale=0.0)
    with pytest.raises(FitError, match="cannot pick"):
        uniform_centers(points, 2000, 0)
    with pytest.raises(FitError, match="holdout"):
        choose_center_count(points, theta, FRAME, points, (8, 16), rng=0, holdout=1.0)


def test_bad_manifold_and_queries():
    with pytest.raises(FitError, match="sigmas"):
        RBFManifold(np.zeros((2, 3)), [1.0, 0.0], np.zeros((2, 6)))
    with pytest.raises(FitError, match="weights"):
        RBFManifold(np.zeros((2, 3)), [1.0, 1.0], np.zeros((2, 5)))
    manifold = RBFManifold([[0.0, 0, 0], [1.0, 0, 0]], [1.0, 1.0], np.zeros((2, 6)))
    with pytest.raises(InputError, match="NaN"):
        manifold.params([[0.0, np.nan, 0.0]])
    with pytest.raises(InputError, match="shape"):
        manifold.params(np.zeros((4, 2)))
    with pytest.raises(FitError, match="rigid"):
        manifold.poses([0.0, 0.0, 0.0], np.ones((4, 4)))
