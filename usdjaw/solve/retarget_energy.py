"""The retargeting energy (paper Eq. 10-14) and its pyceres solve.

The weights and their presets, one cost function per term (chin on the new
envelope and a small correction per lattice sample, the lattice Laplacian of
the correction field, the measured poses) and the solve for one quaternion
and translation per sample with the rig frame's origin shared. The
formulation is described in :mod:`usdjaw.solve.retarget`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pyceres

from usdjaw.errors import FitError
from usdjaw.progress import Progress
from usdjaw.solve.ceres import OriginPrior, run_solver
from usdjaw.solve.rotations import (
    compact_axis_angle_from_quaternion,
    cross_product_matrix,
    cross_with_rows,
    matrix_from_quaternion,
    quaternion_rotation_jacobian,
)
from usdjaw.solve.transforms import transform_points

__all__ = ["BENDING_SCALE", "RetargetWeights", "RETARGET_PRESETS", "solve_corrections"]

#: Scale of the bending term (see the module docstring); E_smooth = BENDING_SCALE * mean |Laplacian_s T|^2.
BENDING_SCALE = 0.01


@dataclass(frozen=True)
class RetargetWeights:
    """The lambdas of paper Eq. 13 and 14."""

    target: float = 10.0  # l0, Eq. 10: the chin on the new envelope
    similar: float = 0.1  # l1, Eq. 11: stay close to the reference motion
    smooth: float = 10.0  # l2, Eq. 12: corrections vary smoothly over the cube
    origin: float = 0.1  # l3, Eq. 7: origin prior
    pose: float = 100.0  # l4, Eq. 14: the measured poses (full adaptation)

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not (np.isfinite(value) and value >= 0.0):
                raise FitError(f"retarget weight {name!r} must be a finite number >= 0; got {value!r}")


#: Paper §6.2, except the creature's l1 (similar): 0.1, not 1. A creature differs from the human rig by
#: per-axis scales (synthetic family: 1-3x, up to 2x between axes), so its motion is far from the
#: reference's; with l1 = 1 the human_a -> creature take error was 0.69 mm (mean) and 1.40 / 1.63 mm on
#: random creatures 1 and 2, with 0.1 it is 0.38, 0.79 and 1.31 mm (benchmarks/retarget_family.py).
RETARGET_PRESETS = {
    "human": RetargetWeights(10.0, 0.1, 10.0, 0.1, 100.0),
    "creature": RetargetWeights(10.0, 0.1, 1.0, 0.1, 1000.0),
}


# ---------------------------------------------------------------------- the solve
class _SampleCost(pyceres.CostFunction):
    """Eq. 10 and 11 for one sample: the chin on the new envelope, the correction small.

    The parts of the Jacobian that do not depend on the parameters are built once.
    """

    def __init__(self, motion, chin_goal, axes, p, reach, weights: RetargetWeights):
        pyceres.CostFunction.__init__(self)
        w0, w1 = np.sqrt(weights.target), np.sqrt(weights.similar)
        self._ra = motion[:3, :3] @ axes.T  # reference motion after the change into the rig frame's axes
        self._u, self._goal, self._a, self._p = motion[:3, 3], chin_goal, axes, p
        self._w0, self._k = w0, 2.0 * reach * w1
        self._jq = np.zeros((9, 4))
        self._jq[3:6, 1:] = self._k * np.eye(3)
        jt = np.zeros((9, 3))
        jt[:3], jt[6:] = w0 * axes, w1 * np.eye(3)
        self._jt = jt.ravel()
        self._w1 = w1
        self.set_num_residuals(9)
        self.set_parameter_block_sizes([4, 3, 3])

    def Evaluate(self, parameters, residuals, jacobians):
        q, t, o = parameters
        local = self._ra @ (self._p - o) + self._u
        rq = matrix_from_quaternion(q)
        residuals[:3] = self._w0 * (o + self._a @ (rq @ local + t) - self._goal)
        residuals[3:6] = self._k * q[1:]
        residuals[6:] = self._w1 * t
        if jacobians is not None:
            if jacobians[0] is not None:
                self._jq[:3] = self._w0 * self._a @ quaternion_rotation_jacobian(q, local)
                jacobians[0][:] = self._jq.ravel()
            if jacobians[1] is not None:
                jacobians[1][:] = self._jt
            if jacobians[2] is not None:
                jo = np.zeros((9, 3))
                jo[:3] = self._w0 * (np.eye(3) - self._a @ rq @ self._ra)
                jacobians[2][:] = jo.ravel()
        return True


class _BendCost(pyceres.CostFunction):
    """Second-order smoothness at one node: the lattice Laplacian of the correction field.

    ``sum_j c_j [2 reach vec(conj(q_i) q_j), t_j - t_i]`` over the node's
    neighbours ``j`` with weights ``c_j`` (1 / spacing^2); vectorised over
    the neighbours, with the constant translation Jacobians built once.
    """

    def __init__(self, reach: float, coefficients: np.ndarray):
        pyceres.CostFunction.__init__(self)
        self._c = np.asarray(coefficients, dtype=np.float64)
        self._k = 2.0 * reach
        eye = np.vstack([np.zeros((3, 3)), np.eye(3)])
        self._jt_self = (-self._c.sum() * eye).ravel()
        self._jt = [(c * eye).ravel() for c in self._c]
        self.set_num_residuals(6)
        self.set_parameter_block_sizes([4, 3] * (1 + len(self._c)))

    def Evaluate(self, parameters, residuals, jacobians):
        qi, ti = parameters[0], parameters[1]
        qj = np.array(parameters[2::2])
        tj = np.array(parameters[3::2])
        c, k = self._c, self._k
        wi, ui, wj, uj = qi[0], qi[1:], qj[:, 0], qj[:, 1:]
        vec = wi * uj - wj[:, None] * ui - cross_with_rows(ui, uj)
        residuals[:3] = k * (c @ vec)
        residuals[3:] = c @ tj - c.sum() * ti
        if jacobians is None:
            return True
        if jacobians[0] is not None:
            cu = c @ uj
            jq = np.zeros((6, 4))
            jq[:3, 0] = k * cu
            jq[:3, 1:] = k * (-(c @ wj) * np.eye(3) + cross_product_matrix(cu))
            jacobians[0][:] = jq.ravel()
        if jacobians[1] is not None:
            jacobians[1][:] = self._jt_self
        base = np.zeros((6, 4))
        base[:3, 0] = -k * ui
        base[:3, 1:] = k * (wi * np.eye(3) - cross_product_matrix(ui))
        for n, cn in enumerate(c):
            if jacobians[2 + 2 * n] is not None:
                jacobians[2 + 2 * n][:] = (cn * base).ravel()
            if jacobians[3 + 2 * n] is not None:
                jacobians[3 + 2 * n][:] = self._jt[n]
        return True


class _PoseCost(pyceres.CostFunction):
    """Eq. 14 for one measured pose: rotation rows at the jaw's size, translation at the initial origin."""

    def __init__(self, motion, measured, axes, origin_init, reach, weight):
        pyceres.CostFunction.__init__(self)
        self._r, self._u = motion[:3, :3], motion[:3, 3]
        self._rot_goal, self._point_goal = measured[:3, :3], transform_points(measured, origin_init)
        self._a, self._x, self._reach, self._w = axes, origin_init, reach, np.sqrt(weight)
        self.set_num_residuals(12)
        self.set_parameter_block_sizes([4, 3, 3])

    def Evaluate(self, parameters, residuals, jacobians):
        q, t, o = parameters
        a, r = self._a, self._r
        rq = matrix_from_quaternion(q)
        right = r @ a.T  # the reference motion, then back into the rig frame's axes
        rotation = a @ rq @ right
        local = right @ (self._x - o) + self._u
        point = o + a @ (rq @ local + t)
        residuals[:9] = self._w * self._reach * (rotation - self._rot_goal).ravel()
        residuals[9:] = self._w * (point - self._point_goal)
        if jacobians is not None:
            if jacobians[0] is not None:
                j = np.zeros((12, 4))
                for c in range(3):  # column c of the rotation is a R(q) right[:, c]
                    j[c:9:3] = self._w * self._reach * a @ quaternion_rotation_jacobian(q, right[:, c])
                j[9:] = self._w * a @ quaternion_rotation_jacobian(q, local)
                jacobians[0][:] = j.ravel()
            if jacobians[1] is not None:
                jacobians[1][:] = np.vstack([np.zeros((9, 3)), self._w * a]).ravel()
            if jacobians[2] is not None:
                jacobians[2][:] = np.vstack([np.zeros((9, 3)), self._w * (np.eye(3) - a @ rq @ right)]).ravel()
        return True


@dataclass
class _Corrections:
    rotvecs: np.ndarray  # (N, 3)
    translations: np.ndarray  # (N, 3)
    origin: np.ndarray  # (3,)
    summary: str


def solve_corrections(motions, chin_goal, edges, spacing, measured, axes, p, origin_init, reach,
                       weights: RetargetWeights, progress: Progress | None) -> _Corrections:
    """Eq. 13 (+ 14) with pyceres: one quaternion and translation per sample, the origin shared."""
    n = len(motions)
    # Terms over the lattice are means (integrals over the cube), so the weights do not depend on its resolution.
    weights = replace(weights, target=weights.target / n, similar=weights.similar / n, smooth=weights.smooth / n)
    quats = [np.array([1.0, 0.0, 0.0, 0.0]) for _ in range(n)]
    trans = [np.zeros(3) for _ in range(n)]
    origin = origin_init.copy()
    problem = pyceres.Problem()
    costs = []  # pyceres keeps raw pointers: the Python objects must outlive the solve
    for i in range(n):
        cost = _SampleCost(motions[i], chin_goal[i], axes, p, reach, weights)
        costs.append(cost)
        problem.add_residual_block(cost, None, [quats[i], trans[i], origin])
        problem.set_manifold(quats[i], pyceres.QuaternionManifold())
    neighbors: list[list[tuple[int, float]]] = [[] for _ in range(n)]
    for (i, j), h in zip(edges, spacing):
        neighbors[i].append((j, h))
        neighbors[j].append((i, h))
    scale = np.sqrt(weights.smooth * BENDING_SCALE)
    for i in range(n):
        if len(neighbors[i]) > 6:  # B: bent through its neighbours' terms, it has no Laplacian of its own
            continue
        cost = _BendCost(reach, scale / np.array([h for _, h in neighbors[i]]) ** 2)
        costs.append(cost)
        blocks = [quats[i], trans[i]]
        for j, _ in neighbors[i]:
            blocks += [quats[j], trans[j]]
        problem.add_residual_block(cost, None, blocks)
    for k, transform in measured:
        cost = _PoseCost(motions[k], transform, axes, origin_init, reach, weights.pose)
        costs.append(cost)
        problem.add_residual_block(cost, None, [quats[k], trans[k], origin])
    prior = OriginPrior(origin_init, weights.origin)
    problem.add_residual_block(prior, pyceres.SoftLOneLoss(float(np.sqrt(max(weights.origin, 1e-12)))), [origin])

    options = pyceres.SolverOptions()
    options.linear_solver_type = pyceres.LinearSolverType.SPARSE_NORMAL_CHOLESKY
    options.max_num_iterations = 50
    options.function_tolerance = 1e-10
    options.num_threads = 2
    options.logging_type = pyceres.LoggingType.SILENT
    summary = run_solver(problem, options, "retargeting", progress)
    q = np.array(quats)
    return _Corrections(compact_axis_angle_from_quaternion(q), np.array(trans), origin, summary.BriefReport())
