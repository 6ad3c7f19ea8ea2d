import os
import signal
import threading

import numpy as np
import pytest
from scipy.optimize import least_squares

from usdjaw.errors import FitError
from usdjaw.solve.frame import frame_with_origin, jaw_frame
from usdjaw.solve.traditional import RIG_DOFS, fit_rig_params, fit_traditional, rig_residuals
from usdjaw.solve.transforms import invert_rigid, matrix_from_rig_params

LEFT, RIGHT, CHIN = np.array([50.0, -8, -15]), np.array([-50.0, -8, -15]), np.array([0.0, -48, 62])
FRAME = jaw_frame(LEFT, RIGHT, CHIN)


def random_params(rng, n):
    theta = np.zeros((n, 6))
    theta[:, 0] = rng.uniform(0, 0.6, n)
    theta[:, 1] = rng.uniform(-0.1, 0.1, n)
    theta[:, 2] = rng.uniform(-0.05, 0.05, n)
    theta[:, 3:] = rng.normal(0, 2, (n, 3))
    return theta


def test_analytic_jacobians_match_finite_differences():
    rng = np.random.default_rng(0)
    target = matrix_from_rig_params(random_params(rng, 6), np.eye(4))
    theta, origin = random_params(rng, 6), rng.normal(0, 5, 3)
    res, d_params, d_origin = rig_residuals(target, theta, origin, 100.0, True)
    eps = 1e-7
    for i in range(6):
        bumped = theta.copy()
        bumped[:, i] += eps
        numeric = (rig_residuals(target, bumped, origin, 100.0, False)[0] - res) / eps
        np.testing.assert_allclose(d_params[:, :, i], numeric, atol=1e-4)
    for i in range(3):
        bumped = origin.copy()
        bumped[i] += eps
        numeric = (rig_residuals(target, theta, bumped, 100.0, False)[0] - res) / eps
        np.testing.assert_allclose(d_origin[:, :, i], numeric, atol=1e-5)


def test_six_dof_reproduces_its_own_poses():
    rng = np.random.default_rng(1)
    poses = matrix_from_rig_params(random_params(rng, 500), FRAME)
    fit = fit_traditional(poses, FRAME, "6dof")
    assert np.abs(fit.poses - poses).max() < 1e-9


def test_one_dof_recovers_a_known_pivot():
    rng = np.random.default_rng(2)
    true_frame = frame_with_origin(FRAME, FRAME[:3, 3] + [0.0, 4.0, -6.0])
    theta = np.zeros((400, 6))
    theta[:, 0] = rng.uniform(0, 0.6, 400)
    fit = fit_traditional(matrix_from_rig_params(theta, true_frame), FRAME, "1dof")
    assert np.linalg.norm(fit.origin - true_frame[:3, 3]) < 0.01
    np.testing.assert_allclose(fit.params[:, 0], theta[:, 0], atol=1e-4)


@pytest.mark.parametrize("rig", list(RIG_DOFS))
def test_masked_parameters_stay_zero(rig):
    rng = np.random.default_rng(3)
    fit = fit_traditional(matrix_from_rig_params(random_params(rng, 60), FRAME), FRAME, rig)
    off = [i for i in range(6) if i not in RIG_DOFS[rig]]
    assert np.all(fit.params[:, off] == 0)
    np.testing.assert_allclose(fit.poses, matrix_from_rig_params(fit.params, fit.frame))


def test_optimum_matches_scipy_on_the_joint_problem():
    """Ceres with eliminated frames reaches the optimum of the full joint problem."""
    rng = np.random.default_rng(4)
    poses = matrix_from_rig_params(random_params(rng, 80), FRAME)
    fit = fit_traditional(poses, FRAME, "3dof", rotation_scale=90.0)
    local = invert_rigid(FRAME) @ poses @ FRAME
    dofs = list(RIG_DOFS["3dof"])

    def residuals(x):
        theta = np.zeros((80, 6))
        theta[:, dofs] = x[:-3].reshape(80, 3)
        o = x[-3:]
        r = rig_residuals(local, theta, o, 90.0, False)[0].ravel()
        s = o @ o
        prior = np.sqrt(0.1) * o * np.sqrt(2 * (np.sqrt(1 + s) - 1) / s) if s > 0 else np.sqrt(0.1) * o
        return np.concatenate([r, prior])

    x0 = np.concatenate([fit.params[:, dofs].ravel() * 0.9, np.zeros(3)])
    ref = least_squares(residuals, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    assert fit.cost == pytest.approx(ref.cost, rel=1e-7)


def test_fixed_origin_only_solves_the_frames():
    rng = np.random.default_rng(5)
    poses = matrix_from_rig_params(random_params(rng, 50), FRAME)
    fit = fit_rig_params(poses, FRAME, "5dof")
    np.testing.assert_array_equal(fit.frame, FRAME)


def test_too_few_frames_and_bad_input():
    with pytest.raises(FitError, match="only 3 frames"):
        fit_traditional(np.repeat(np.eye(4)[None], 3, axis=0), FRAME, "3dof")
    with pytest.raises(FitError, match="unknown rig"):
        fit_traditional(np.repeat(np.eye(4)[None], 30, axis=0), FRAME, "4dof")
    bad = np.repeat(np.eye(4)[None], 30, axis=0)
    bad[7, 0, 0] = np.nan
    with pytest.raises(FitError, match="NaN"):
        fit_traditional(bad, FRAME, "3dof")


def test_ctrl_c_stops_the_solver_cleanly():
    rng = np.random.default_rng(6)
    poses = matrix_from_rig_params(random_params(rng, 20000), FRAME)
    timer = threading.Timer(0.05, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            fit_traditional(poses, FRAME, "1dof")
    finally:
        timer.cancel()
