"""Adapting an empirical rig to a new character from a few extremal poses (paper §5.2, §6.2).

1. ``T_C``: the similarity (Procrustes) aligning the reference envelope's
   points at the poses' unit-cube coordinates with the target's chin points;
   the aligned envelope is bent onto them (:mod:`usdjaw.solve.envelope_deform`).
2. A lattice of unit-cube samples gives corresponding chin points in both
   envelopes; the reference rig's pose at each, written in its own rig frame,
   ``M_i = C*^-1 J*_i C*``, is carried to the target by a per-sample rigid
   correction ``T_i = (q_i, t_i)`` and the target's rig frame ``C(o)``::

       J_i = C(o) T_i M_i C(o)^-1

   With ``T_i = I`` this is the reference's rig parameters played on the
   target's frame (identity at the neutral pose); the paper's
   ``C(o) T_i C*^-1 J*_i`` is the same up to where the correction acts.
3. ``{q_i, t_i}`` and ``o`` minimise (pyceres, quaternion manifold) ::

       l0 mean |J_i p - p_i|^2 + l1 mean |T_i - I|^2 + l2 s mean |Laplacian_s T|^2
       + l3 soft-L1(o - o_init) + l4 sum_k |J_k - J^_k|^2

   Rotational terms are measured at the jaw's size (``2 reach vec(q)``, mm
   at the chin), as in the rig fit. The sums over the lattice are means
   (integrals over the cube), so the presets do not depend on its
   resolution; the pose term is a sum over the few measured poses ``k``: the
   neutral pose (the identity, by definition) in both modes, the measured
   extremal poses in the full adaptation.
   Smoothness is second order (the lattice Laplacian of the correction
   field, scaled by ``s =`` :data:`BENDING_SCALE`) where the paper's Eq. 12
   takes first differences: with point constraints in 3-D, first-difference
   smoothness turns each measured pose into a spike one lattice cell wide
   (resolution dependent, and lost by the regression); the Laplacian
   interpolates them smoothly.
4. The corrections are interpolated to a dense sample of the new envelope,
   and the RBF map is regressed again on the retargeted poses.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import pyceres

from usdjaw._version import __version__
from usdjaw.errors import FitError
from usdjaw.progress import Progress
from usdjaw.solve.ceres import OriginPrior, run_solver
from usdjaw.solve.empirical import EmpiricalJawRig
from usdjaw.solve.empirical_fit import sample_envelope
from usdjaw.solve.envelope import Envelope
from usdjaw.solve.envelope_deform import deform_envelope, transform_envelope
from usdjaw.solve.frame import jaw_axes
from usdjaw.solve.manifold import fit_manifold, uniform_centers
from usdjaw.solve.procrustes import procrustes
from usdjaw.solve.rotations import (
    compact_axis_angle_from_quaternion,
    cross_product_matrix,
    cross_with_rows,
    matrix_from_compact_axis_angle,
    matrix_from_quaternion,
    quaternion_rotation_jacobian,
)
from usdjaw.solve.transforms import (
    matrix_from_rig_params,
    rig_params_from_matrix,
    rigid_from_rotation_translation,
    transform_points,
)

__all__ = [
    "EXTREMAL_SLIDERS",
    "RETARGET_PRESETS",
    "RetargetResult",
    "RetargetWeights",
    "TargetPose",
    "extremal_sliders",
    "retarget_rig",
]

#: Unit-cube coordinates of the named extremal poses (DESIGN §3); ``left`` and
#: ``right`` take their ``sz`` from the reference envelope (:func:`extremal_sliders`).
EXTREMAL_SLIDERS = {
    "back": (0.5, 0.0, 0.0),
    "front": (0.5, 0.0, 1.0),
    "down": (0.5, 1.0, 0.5),
    "left": (0.0, 0.0, None),
    "right": (1.0, 0.0, None),
}

#: Scale of the bending term (see the module docstring); E_smooth = BENDING_SCALE * mean |Laplacian_s T|^2.
BENDING_SCALE = 0.01

#: Each pose (and the neutral) counts as this many samples in the RBF regression, so the rig reproduces it.
POSE_SAMPLE_WEIGHT = 50

#: Fewest poses: a similarity alignment needs four points that span a volume to be unambiguous.
MIN_POSES = 4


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


#: Paper §6.2.
RETARGET_PRESETS = {
    "human": RetargetWeights(10.0, 0.1, 10.0, 0.1, 100.0),
    "creature": RetargetWeights(10.0, 1.0, 1.0, 0.1, 1000.0),
}


@dataclass(frozen=True)
class TargetPose:
    """One measured pose of the target character.

    Attributes
    ----------
    name : str
        ``front``, ``back``, ``left``, ``right``, ``down`` or any name with ``sliders``.
    chin : ndarray, shape (3,)
        Reference point (front of the mandible) in this pose, target skull space, mm.
    transform : ndarray, shape (4, 4) or None
        The whole jaw pose, when measured (full adaptation).
    sliders : ndarray, shape (3,) or None
        Where the pose lies on the unit cube, for names outside :data:`EXTREMAL_SLIDERS`.
    """

    name: str
    chin: np.ndarray
    transform: np.ndarray | None = None
    sliders: np.ndarray | None = None


@dataclass
class RetargetResult:
    """The adapted rig and what it was made from."""

    rig: EmpiricalJawRig
    alignment: np.ndarray  # T_C (4, 4), a similarity
    scale: float
    aligned_envelope: Envelope  # T_C applied to the reference envelope, before bending
    pose_sliders: np.ndarray  # (K, 3) unit-cube coordinates of the input poses
    pose_errors: dict = field(default_factory=dict)  # name -> {"chin_mm", "pose_mm"}


def extremal_sliders(envelope: Envelope, frame: np.ndarray, name: str) -> np.ndarray:
    """Unit-cube coordinates (3,) of a named extremal pose on an envelope.

    ``left`` / ``right`` are the far lateral contact positions: the points of
    the top face's left / right edge farthest along the jaw's x axis.
    """
    sx, sy, sz = EXTREMAL_SLIDERS[name]
    if sz is None:
        edge = np.linspace(0.0, 1.0, 201)
        points = envelope.points(np.stack([np.full_like(edge, sx), np.full_like(edge, sy), edge], axis=1))
        side = points @ frame[:3, 0]
        sz = float(edge[np.argmax(side) if name == "left" else np.argmin(side)])
    return np.array([sx, sy, sz], dtype=np.float64)


def _pose_sliders(rig: EmpiricalJawRig, poses: list[TargetPose]) -> np.ndarray:
    out = []
    for pose in poses:
        if pose.sliders is not None:
            out.append(np.clip(np.asarray(pose.sliders, dtype=np.float64), 0.0, 1.0))
        elif pose.name in EXTREMAL_SLIDERS:
            out.append(extremal_sliders(rig.envelope, rig.frame, pose.name))
        else:
            raise FitError(
                f"pose {pose.name!r}: unknown name; use one of {', '.join(EXTREMAL_SLIDERS)} "
                "or give its unit-cube coordinates as 'sliders'"
            )
    return np.array(out)


def _handedness(points: np.ndarray, sliders: np.ndarray) -> float:
    """Sign of the volume spanned by the poses, ordered by their unit-cube coordinates.

    A proper similarity keeps it; a mirrored (left/right swapped) set flips it.
    """
    centred = points - points.mean(axis=0)
    directions = sliders - sliders.mean(axis=0)
    return float(np.linalg.det(centred.T @ directions))


def _check_poses(poses: list[TargetPose], sliders: np.ndarray, reference: np.ndarray, mode: str) -> None:
    names = [p.name for p in poses]
    if len(poses) < MIN_POSES:
        raise FitError(
            f"retargeting needs at least {MIN_POSES} extremal poses (e.g. front, back, left, right, down); "
            f"got {len(poses)}: {', '.join(names) or 'none'}"
        )
    duplicate = {n for n in names if names.count(n) > 1}
    if duplicate:
        raise FitError(f"pose name(s) {', '.join(sorted(duplicate))} given more than once; name each pose once")
    spread = np.linalg.svd(sliders - sliders.mean(axis=0), compute_uv=False)
    if spread[-1] < 1e-3:
        raise FitError(
            f"the poses {', '.join(names)} do not span the envelope (they lie on a plane of the unit cube); "
            "add poses such as 'down' and 'front'"
        )
    if mode == "full" and not any(p.transform is not None for p in poses):
        raise FitError("the full adaptation needs whole poses: give 'transform' or 'landmarks' for some poses, "
                       "or use --mode reduced")
    target = np.array([p.chin for p in poses])
    if _handedness(target, sliders) * _handedness(reference, sliders) < 0.0:
        raise FitError(
            "the poses are mirrored relative to the rig (left and right swapped?): the target's "
            "'left' pose must move the chin towards the subject's left, +X in skull space"
        )


def retarget_rig(
    rig: EmpiricalJawRig,
    poses: list[TargetPose],
    *,
    landmarks: dict[str, np.ndarray] | None = None,
    mode: str = "full",
    weights: RetargetWeights | str = "human",
    lattice: tuple[int, int, int] = (9, 9, 9),
    dense_samples: int = 8000,
    n_centers: int | None = None,
    seed: int = 0,
    progress: Progress | None = None,
) -> RetargetResult:
    """Adapt ``rig`` to a new character (paper §5.2).

    Parameters
    ----------
    rig : EmpiricalJawRig
        The reference rig.
    poses : list of TargetPose
        At least :data:`MIN_POSES` extremal poses of the target.
    landmarks : dict, optional
        Target's neutral ``condyle_left``, ``condyle_right``, ``chin`` (mm):
        its jaw frame and reference point. Without them the reference's are
        carried over by ``T_C`` and the envelope.
    mode : {"full", "reduced"}
        Full uses the poses' transforms (Eq. 14); reduced only their chin points.
    weights : RetargetWeights or str
        Or the name of a :data:`RETARGET_PRESETS` entry.
    lattice : (int, int, int)
        Samples along (sx, sy, sz) on which the corrections are solved.
    dense_samples : int
        Retargeted poses the new RBF map is regressed on.
    n_centers : int, optional
        RBF centres of the new rig; default the reference's count.
    seed : int
    progress : Progress, optional
        Receives the fit's steps (``usdjaw.progress``); None reports nothing.

    Returns
    -------
    RetargetResult

    Raises
    ------
    FitError
        On too few, degenerate, duplicated or mirrored poses, poses in other
        units than the rig's, or a failed solve.
    """
    if mode not in ("full", "reduced"):
        raise FitError(f"mode must be 'full' or 'reduced'; got {mode!r}")
    if isinstance(weights, str):
        if weights not in RETARGET_PRESETS:
            raise FitError(f"unknown retarget preset {weights!r}; choose one of {', '.join(RETARGET_PRESETS)}")
        weights = RETARGET_PRESETS[weights]
    sliders = _pose_sliders(rig, poses)
    reference = rig.envelope.points(sliders)
    _check_poses(poses, sliders, reference, mode)
    target = np.array([p.chin for p in poses], dtype=np.float64)

    alignment, scale = procrustes(reference, target)
    if not 0.2 <= scale <= 5.0:
        raise FitError(
            f"the poses are {scale:.3g} times the size of the rig's envelope: are they in the units they "
            "declare (mm)? Check 'units' in the poses file"
        )
    axes, origin_init = _target_axes(rig, alignment, landmarks)
    # The neutral pose is the identity by definition: a pose every adaptation honours, at the
    # reference point's place in the cube. Its chin is constrained only when the landmarks give it.
    neutral_s = np.clip(rig.envelope.sliders(rig.reference_point), 0.0, 1.0)
    aligned = transform_envelope(rig.envelope, alignment)
    if landmarks is None:
        envelope = deform_envelope(aligned, sliders, target)
        p_new = envelope.points(neutral_s)
    else:
        p_new = np.asarray(landmarks["chin"], dtype=np.float64)
        envelope = deform_envelope(aligned, np.vstack([sliders, neutral_s]), np.vstack([target, p_new]))
    reach = float(np.linalg.norm(p_new - origin_init))

    known = np.vstack([sliders, neutral_s])
    grid = _Lattice(lattice, known)
    motions = matrix_from_rig_params(rig.manifold.params(rig.envelope.points(grid.points)), np.eye(4))
    at = grid.index(known)
    measured = [(at[-1], np.eye(4))]
    if mode == "full":
        measured += [(at[k], p.transform) for k, p in enumerate(poses) if p.transform is not None]
    solved = _solve_corrections(
        motions, envelope.points(grid.points), *grid.edges(), measured, axes, p_new, origin_init, reach, weights, progress
    )
    frame = rigid_from_rotation_translation(axes, solved.origin)
    count = len(rig.manifold.centers) if n_centers is None else int(n_centers)
    manifold = _regress(rig, envelope, grid, solved, known, frame, p_new, reach, dense_samples, count, seed, progress)

    new_rig = EmpiricalJawRig(
        frame=frame,
        reference_point=p_new,
        envelope=envelope,
        manifold=manifold,
        stats={
            "usdjaw": __version__,
            "retarget_mode": mode,
            "retarget_weights": dict(vars(weights)),
            "retarget_poses": [p.name for p in poses],
            "alignment_scale": float(scale),
            "centers": count,
            "envelope_resolution": list(envelope.resolution),
            "envelope_volume_mm3": float(envelope.volume()),
            "dense_samples": int(dense_samples),
        },
    )
    return RetargetResult(
        rig=new_rig,
        alignment=alignment,
        scale=float(scale),
        aligned_envelope=aligned,
        pose_sliders=sliders,
        pose_errors=_pose_errors(new_rig, poses, sliders, reach),
    )


def _regress(rig, envelope, grid, solved, known, frame, p_new, reach, dense_samples, count, seed, progress):
    """The new RBF map, regressed on retargeted poses at dense unit-cube samples.

    The samples cover the volume, its border (the lattice's faces) and the
    known poses themselves, which count :data:`POSE_SAMPLE_WEIGHT` times.
    """
    dense_s = np.concatenate(
        [_dense_sliders(envelope, dense_samples, np.random.default_rng(seed)), grid.points,
         np.repeat(known, POSE_SAMPLE_WEIGHT, axis=0)]
    )
    corrections = _corrections_at(grid.interpolate(np.concatenate([solved.rotvecs, solved.translations], axis=1), dense_s))
    reference = matrix_from_rig_params(rig.manifold.params(rig.envelope.points(dense_s)), np.eye(4))
    theta = rig_params_from_matrix(corrections @ reference, np.eye(4))
    chin = transform_points(matrix_from_rig_params(theta, frame), p_new)
    rng = np.random.default_rng(seed)
    centers = uniform_centers(sample_envelope(envelope, 20000, rng), count, rng)
    return fit_manifold(chin, theta, frame, centers, rotation_scale=reach, progress=progress)


def _target_axes(rig: EmpiricalJawRig, alignment: np.ndarray, landmarks: dict | None) -> tuple[np.ndarray, np.ndarray]:
    """Target jaw axes (3, 3) and initial origin (3,): ``o_init = T_C o*`` (paper §5.2).

    The axes come from the target's landmarks when given, else the
    reference's rotated by ``T_C``.
    """
    origin_init = transform_points(alignment, rig.frame[:3, 3])
    if landmarks is None:
        rotation = alignment[:3, :3] / np.cbrt(np.linalg.det(alignment[:3, :3]))
        return rotation @ rig.frame[:3, :3], origin_init
    try:
        axes = jaw_axes(landmarks["condyle_left"], landmarks["condyle_right"], landmarks["chin"])
    except (KeyError, ValueError) as exc:
        raise FitError(f"target landmarks: {exc}") from None
    return axes, origin_init


class _Lattice:
    """Unit-cube samples: a tensor lattice below the bottom face, plus one node for the bottom point B.

    Along each axis the samples are uniform plus every pose's own coordinate,
    so the poses sit on nodes: their corrections are unknowns of the solve and
    the interpolated field passes through them. The bottom face ``sy = 1`` is
    the single point B in both envelopes, so it is a single node too.
    """

    def __init__(self, counts: tuple[int, int, int], sliders: np.ndarray) -> None:
        counts = tuple(int(n) for n in counts)
        if len(counts) != 3 or min(counts) < 3:
            raise FitError(f"lattice needs at least 3 samples along each of sx, sy, sz; got {counts}")
        above = sliders[sliders[:, 1] < 1.0]
        axes = []
        for n, extra in zip(counts, above.T):
            uniform = np.linspace(0.0, 1.0, n)
            gap = 0.25 / (n - 1)  # a uniform sample this close to a pose's coordinate gives way to it
            kept = [u for u in uniform if extra.size == 0 or np.min(np.abs(extra - u)) > gap]
            axes.append(np.unique(np.concatenate([kept, extra])))
        axes[1] = axes[1][axes[1] < 1.0]
        self.axes = tuple(axes)
        self.counts = counts
        self.shape = tuple(len(a) for a in axes)
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        self.points = np.vstack([grid, [0.5, 1.0, 0.5]])
        self.bottom = len(grid)

    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Neighbour pairs (E, 2), the last ``sy`` layer joined to B, and each pair's spacing (E,).

        The spacing is the uniform one along the pair's axis, so poses
        inserted close to a uniform sample do not stiffen the lattice there.
        """
        index = np.arange(self.bottom).reshape(self.shape)
        last = index[:, -1].ravel()
        pairs = [
            np.stack([index[:-1].ravel(), index[1:].ravel()], axis=1),
            np.stack([index[:, :-1].ravel(), index[:, 1:].ravel()], axis=1),
            np.stack([index[:, :, :-1].ravel(), index[:, :, 1:].ravel()], axis=1),
            np.stack([last, np.full_like(last, self.bottom)], axis=1),
        ]
        spacing = [1.0 / (n - 1) for n in self.counts] + [1.0 - self.axes[1][-1]]
        return np.concatenate(pairs), np.concatenate([np.full(len(p), h) for p, h in zip(pairs, spacing)])

    def index(self, sliders: np.ndarray) -> np.ndarray:
        """Node (K,) of points that lie on nodes (the poses)."""
        idx = [np.argmin(np.abs(a[None, :] - v[:, None]), axis=1) for a, v in zip(self.axes, sliders.T)]
        flat = np.ravel_multi_index(idx, self.shape)
        return np.where(sliders[:, 1] >= 1.0, self.bottom, flat)

    def interpolate(self, values: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Trilinear interpolation of node values (nodes, D) at unit-cube points (N, 3).

        Between the last ``sy`` layer and B, linear in ``sy`` towards B's value.
        """
        grid = values[: self.bottom].reshape(self.shape + (-1,))
        ys = self.axes[1]
        sy = np.minimum(s[:, 1], ys[-1])
        lo, frac = [], []
        for a, v in zip(self.axes, (s[:, 0], sy, s[:, 2])):
            i = np.clip(np.searchsorted(a, v, side="right") - 1, 0, len(a) - 2)
            lo.append(i)
            frac.append(np.clip((v - a[i]) / (a[i + 1] - a[i]), 0.0, 1.0))
        lo, frac = np.stack(lo, axis=1), np.stack(frac, axis=1)
        out = np.zeros((len(s), values.shape[1]))
        for corner in np.ndindex(2, 2, 2):
            c = np.array(corner)
            weight = np.prod(np.where(c, frac, 1.0 - frac), axis=1)
            idx = lo + c
            out += weight[:, None] * grid[idx[:, 0], idx[:, 1], idx[:, 2]]
        toward_b = np.clip((s[:, 1] - ys[-1]) / (1.0 - ys[-1]), 0.0, 1.0)[:, None]
        return (1.0 - toward_b) * out + toward_b * values[self.bottom]


def _dense_sliders(envelope: Envelope, n: int, rng: np.random.Generator) -> np.ndarray:
    """Unit-cube coordinates of ``n`` points uniform over the envelope's volume."""
    return np.clip(envelope.sliders(sample_envelope(envelope, n, rng)), 0.0, 1.0)


def _corrections_at(values: np.ndarray) -> np.ndarray:
    """Rigid corrections (N, 4, 4) from rows of rotation vector and translation (N, 6)."""
    return rigid_from_rotation_translation(matrix_from_compact_axis_angle(values[:, :3]), values[:, 3:])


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


def _solve_corrections(motions, chin_goal, edges, spacing, measured, axes, p, origin_init, reach,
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
    neighbours: list[list[tuple[int, float]]] = [[] for _ in range(n)]
    for (i, j), h in zip(edges, spacing):
        neighbours[i].append((j, h))
        neighbours[j].append((i, h))
    scale = np.sqrt(weights.smooth * BENDING_SCALE)
    for i in range(n):
        if len(neighbours[i]) > 6:  # B: bent through its neighbours' terms, it has no Laplacian of its own
            continue
        cost = _BendCost(reach, scale / np.array([h for _, h in neighbours[i]]) ** 2)
        costs.append(cost)
        blocks = [quats[i], trans[i]]
        for j, _ in neighbours[i]:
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


def _pose_errors(rig: EmpiricalJawRig, poses: list[TargetPose], sliders: np.ndarray, reach: float) -> dict:
    """How well the adapted rig reproduces each input pose at its unit-cube coordinates."""
    out = {}
    posed = rig.pose_from_sliders(sliders)
    for pose, J in zip(poses, posed):
        entry = {"chin_mm": float(np.linalg.norm(transform_points(J, rig.reference_point) - pose.chin))}
        if pose.transform is not None:
            # The pose's error at the chin and near the condyles (half a jaw length either side of the origin).
            probes = np.vstack([rig.reference_point, rig.frame[:3, 3] + np.outer([0.5, -0.5], reach * rig.frame[:3, 0])])
            gap = transform_points(J, probes) - transform_points(pose.transform, probes)
            entry["pose_mm"] = float(np.linalg.norm(gap, axis=1).max())
        out[pose.name] = entry
    return out
