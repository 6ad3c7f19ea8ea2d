"""Bones registered from a face scan (paper §4.2): the skull, then the mandible hinged in its fossae, then the cubes.

docs/design-notes.md#face-scan-registration. The skull's world pose ``S`` is
the rigid motion that puts the skin the tissue-depth table predicts over it
(:func:`usdjaw.solve.face_landmarks.skin_patch`) onto the scan: iterated
closest points, point-to-plane, with scipy's robust least squares at each
step and a trimming distance that shrinks as the fit settles. The mandible's
pose relative to the skull ``J`` is then fitted the same way to the skin over
the mandible, with its condyles held (softly, :data:`CONDYLE_SIGMA_MM`) at the
skull's fossae, where the generic bones have them at the neutral pose. A
cube tracked at world pose ``C`` in the scan's images is on its bone at
``S^-1 C`` (skull) or ``(S J)^-1 C`` (jaw).

Pure math on arrays (numpy, scipy).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from usdjaw.errors import FitError
from usdjaw.solve.face_landmarks import BoneLandmarks
from usdjaw.solve.transforms import invert_rigid

__all__ = [
    "CONDYLE_SIGMA_MM",
    "MAX_RMS_MM",
    "MIN_MATCHED",
    "BoneRegistration",
    "SurfaceFit",
    "fit_surface",
    "register_bones",
    "cube_in_bone",
]

#: How far (1 sigma) the condyles may leave the fossae while the mandible is fitted; the joint space is ~1 mm.
CONDYLE_SIGMA_MM = 0.2
#: A face fit is refused when the robust RMS of the skin-to-scan distances is above this.
MAX_RMS_MM = 1.5
#: ... or when fewer than this share of the predicted skin has scan within :data:`_MATCH_MM`.
MIN_MATCHED = 0.5
_MATCH_MM = 2.0
#: Trimming distances of the iterations, mm: coarse while the pose is far, then near the scan noise.
_TRIM_SCHEDULE_MM = (20.0, 10.0, 5.0, 3.0, 2.0, 2.0, 2.0, 2.0)
#: Scale of the soft-L1 loss: the scan noise plus the spread of the depths at a vertex.
_LOSS_SCALE_MM = 0.5


@dataclass
class SurfaceFit:
    """A rigid fit of predicted skin points to a scan.

    Attributes
    ----------
    pose : ndarray, shape (4, 4)
        The fitted transform.
    rms_mm : float
        RMS point-to-plane distance of the matched points.
    matched : float
        Share of the points with scan within 2 mm after the fit.
    points : int
        Predicted skin points used.
    """

    pose: np.ndarray
    rms_mm: float
    matched: float
    points: int


def _pose(x: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(x[:3]).as_matrix()
    out[:3, 3] = x[3:]
    return out


def fit_surface(points: np.ndarray, normals: np.ndarray, scan: np.ndarray, tree: cKDTree, init: np.ndarray, *,
                left: np.ndarray | None = None, anchors: np.ndarray | None = None,
                anchor_sigma: float = CONDYLE_SIGMA_MM) -> SurfaceFit:
    """Rigid ``X`` that puts ``left @ X @ points`` on the scan (trimmed point-to-plane ICP).

    Parameters
    ----------
    points, normals : ndarray, shape (P, 3)
        Predicted skin in the bone's frame and its unit normals (the bone's: the distance to the scan is
        measured along them, which follows the model's smooth surface rather than the scan's noise; on the
        synthetic subject that halves the rotation error against the scan's own normals).
    scan : ndarray, shape (N, 3)
        Scan points, world; ``tree`` indexes them (a mesh's vertices or a point cloud).
    init : ndarray, shape (4, 4)
        Starting ``X``.
    left : ndarray, shape (4, 4), optional
        Fixed transform applied after ``X`` (the skull's world pose, when fitting the mandible relative to it).
    anchors : ndarray, shape (A, 3), optional
        Points (bone frame) that ``X`` should leave in place, within ``anchor_sigma`` mm (the condyles).

    Returns
    -------
    SurfaceFit
    """
    left = np.eye(4) if left is None else left
    X = init.copy()
    for trim in _TRIM_SCHEDULE_MM:
        world = points @ (left @ X)[:3, :3].T + (left @ X)[:3, 3]
        dist, idx = tree.query(world, distance_upper_bound=trim)
        keep = np.isfinite(dist)
        if keep.sum() < 12:
            break
        p, q, m = points[keep], scan[idx[keep]], normals[keep]

        def residuals(x):
            T = left @ X @ _pose(x)
            r = ((p @ T[:3, :3].T + T[:3, 3] - q) * (m @ T[:3, :3].T)).sum(1)
            if anchors is None:
                return r
            moved = anchors @ (X @ _pose(x))[:3, :3].T + (X @ _pose(x))[:3, 3]
            return np.r_[r, ((moved - anchors) / anchor_sigma).ravel()]

        step = least_squares(residuals, np.zeros(6), loss="soft_l1", f_scale=_LOSS_SCALE_MM,
                             x_scale=[1e-2] * 3 + [1.0] * 3)  # radians against millimetres
        if not np.all(np.isfinite(step.x)):
            raise FitError("face fit: the least-squares step is not finite; the scan does not look like a face")
        X = X @ _pose(step.x)
    world = points @ (left @ X)[:3, :3].T + (left @ X)[:3, 3]
    dist, idx = tree.query(world)
    d = np.abs(((world - scan[idx]) * (normals @ (left @ X)[:3, :3].T)).sum(1))
    near = dist < _MATCH_MM
    rms = float(np.sqrt(np.mean(d[near] ** 2))) if near.any() else float("inf")
    return SurfaceFit(X, rms, float(near.mean()), len(points))


@dataclass
class BoneRegistration:
    """Where the bones were under the scanned face.

    Attributes
    ----------
    skull : ndarray, shape (4, 4)
        Skull-to-world S at the scan.
    jaw : ndarray, shape (4, 4)
        Mandible relative to the skull J at the scan (near the identity for a scan with the teeth together).
    skull_fit, jaw_fit : SurfaceFit
    condyle_gap_mm : ndarray, shape (2,)
        How far each condyle ended from its fossa.
    """

    skull: np.ndarray
    jaw: np.ndarray
    skull_fit: SurfaceFit
    jaw_fit: SurfaceFit
    condyle_gap_mm: np.ndarray


def register_bones(scan: np.ndarray, skull_skin: tuple[np.ndarray, np.ndarray],
                   jaw_skin: tuple[np.ndarray, np.ndarray], landmarks: BoneLandmarks,
                   init: np.ndarray | None = None) -> BoneRegistration:
    """Fit the skull, then the mandible with its condyles in the fossae, to a face scan.

    Parameters
    ----------
    scan : ndarray, shape (N, 3)
        Scan points, world mm.
    skull_skin, jaw_skin : (ndarray, ndarray), each shape (P, 3)
        Predicted skin over each bone and its normals (:func:`~usdjaw.solve.face_landmarks.skin_patch`),
        skull space.
    landmarks : BoneLandmarks
        For the condyles.
    init : ndarray, shape (4, 4), optional
        Starting skull pose; by default the identity (the world convention of paper §4.2: origin in the head,
        y up, z through the nose, as skull space).

    Returns
    -------
    BoneRegistration

    Raises
    ------
    FitError
        When the predicted skin does not settle on the scan (:data:`MAX_RMS_MM`, :data:`MIN_MATCHED`).
    """
    tree = cKDTree(scan)
    skull_fit = fit_surface(*skull_skin, scan, tree, np.eye(4) if init is None else init)
    _check_fit(skull_fit, "skull")
    jaw_fit = fit_surface(*jaw_skin, scan, tree, np.eye(4), left=skull_fit.pose, anchors=landmarks.condyles)
    _check_fit(jaw_fit, "mandible")
    moved = landmarks.condyles @ jaw_fit.pose[:3, :3].T + jaw_fit.pose[:3, 3]
    gap = np.linalg.norm(moved - landmarks.condyles, axis=1)
    return BoneRegistration(skull_fit.pose, jaw_fit.pose, skull_fit, jaw_fit, gap)


def _check_fit(fit: SurfaceFit, bone: str) -> None:
    if fit.matched < MIN_MATCHED or fit.rms_mm > MAX_RMS_MM:
        raise FitError(
            f"the skin predicted over the {bone} does not settle on the scan: {100 * fit.matched:.0f}% of it within "
            f"{_MATCH_MM:g} mm (need {100 * MIN_MATCHED:.0f}%), RMS {fit.rms_mm:.2f} mm (at most {MAX_RMS_MM:g}); "
            "not a face scan, or not facing +z with +y up as the world convention asks (paper §4.2)"
        )


def cube_in_bone(cube_world: np.ndarray, registration: BoneRegistration, bone: str) -> np.ndarray:
    """A cube's pose in its bone's frame: ``S^-1 C`` for the skull, ``(S J)^-1 C`` for the jaw.

    Parameters
    ----------
    cube_world : ndarray, shape (4, 4)
    registration : BoneRegistration
    bone : {"skull", "jaw"}

    Returns
    -------
    pose_in_bone : ndarray, shape (4, 4)
    """
    bone_world = registration.skull if bone == "skull" else registration.skull @ registration.jaw
    return invert_rigid(bone_world) @ cube_world
