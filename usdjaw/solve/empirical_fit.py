"""Fitting the empirical rig to a corpus (paper §5, §5.1).

1. The 6-DOF rig fit (Eq. 8) gives the jaw frame C(o) and Theta_f per frame.
2. The chin points ``p_f = J_f p`` give Posselt's envelope.
3. RBF centres spread uniformly over the envelope's volume; their number is
   chosen by held-out error unless given; Phi is fitted on (p_f, Theta_f).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from usdjaw._version import __version__
from usdjaw.progress import Progress
from usdjaw.solve.blas import deterministic_blas
from usdjaw.solve.empirical import EmpiricalJawRig
from usdjaw.solve.envelope import Envelope
from usdjaw.solve.envelope_fit import fit_envelope
from usdjaw.solve.landmarks import Landmarks, check_landmarks
from usdjaw.solve.manifold import CENTER_COUNTS, choose_center_count, fit_manifold, uniform_centers
from usdjaw.solve.outliers import find_outliers
from usdjaw.solve.traditional import fit_traditional
from usdjaw.solve.transforms import transform_points

__all__ = ["sample_envelope", "fit_empirical_rig"]


def sample_envelope(envelope: Envelope, n: int, rng: np.random.Generator) -> np.ndarray:
    """Points uniformly distributed over the envelope's volume.

    Uniform slider values are not uniform in space (the cube's bottom face
    collapses to one point), so they are thinned by rejection with
    probability proportional to ``|det dp/ds|``.

    Returns
    -------
    points : ndarray, shape (n, 3)
    """
    out, have = [], 0
    while have < n:
        s = rng.random((max(4 * n, 1024), 3))
        det = np.abs(np.linalg.det(envelope.jacobian(s)))
        keep = rng.random(len(s)) * det.max() < det
        out.append(envelope.points(s[keep]))
        have += int(keep.sum())
    return np.concatenate(out)[:n]


@deterministic_blas
def fit_empirical_rig(
    poses: ArrayLike,
    landmarks: Landmarks | dict[str, np.ndarray],
    *,
    resolution: tuple[int, int] = (12, 12),
    n_centers: int | None = None,
    candidates: tuple[int, ...] = CENTER_COUNTS,
    seed: int = 0,
    progress: Progress | None = None,
) -> EmpiricalJawRig:
    """Fit an :class:`EmpiricalJawRig` to captured jaw poses.

    Parameters
    ----------
    poses : array-like, shape (F, 4, 4)
        Jaw poses relative to the skull.
    landmarks : Landmarks or mapping
        ``condyle_left``, ``condyle_right``, ``chin`` (3,) mm, neutral pose.
    resolution : (int, int)
        Envelope grid (ny, nx).
    n_centers : int, optional
        RBF centres; chosen among ``candidates`` by held-out error when omitted.
    candidates : tuple of int
    seed : int
        Seeds the centre placement and the held-out split.
    progress : Progress, optional
        Receives the fit's steps (``usdjaw.progress``); None reports nothing.

    Returns
    -------
    EmpiricalJawRig
        ``stats["rejected_frames"]`` lists the frames left out of every fit as
        tracking glitches (:func:`usdjaw.solve.outliers.find_outliers`): dicts
        of ``frame``, ``distance_mm`` and ``reason``; ``stats["frames"]`` counts
        the frames fitted.
    """
    lm = check_landmarks(landmarks)
    reach = lm.reach
    rejected = []
    try:
        poses = np.asarray(poses, dtype=np.float64)
    except (TypeError, ValueError):
        pass  # fit_traditional says what is wrong with the corpus
    if isinstance(poses, np.ndarray) and poses.ndim == 3 and poses.shape[1:] == (4, 4) and np.isfinite(poses).all():
        # Malformed corpora are left to fit_traditional's own checks and messages.
        rejected = find_outliers(poses, np.stack([lm.chin, lm.condyle_left, lm.condyle_right]))
        if rejected:
            keep = np.ones(len(poses), dtype=bool)
            keep[[r.frame for r in rejected]] = False
            poses = poses[keep]
    six = fit_traditional(poses, lm.frame.copy(), "6dof", rotation_scale=reach, progress=progress)
    chin = transform_points(six.poses, lm.chin)
    envelope = fit_envelope(chin, six.frame, resolution, progress=progress)
    rng = np.random.default_rng(seed)
    sample = sample_envelope(envelope, 20000, rng)
    held_out = {}
    if n_centers is None:
        n_centers, held_out = choose_center_count(
            chin, six.params, six.frame, sample, candidates, rng=np.random.default_rng(seed), rotation_scale=reach
        )
    centers = uniform_centers(sample, n_centers, np.random.default_rng(seed))
    manifold = fit_manifold(chin, six.params, six.frame, centers, rotation_scale=reach, progress=progress)
    stats = {
        "usdjaw": __version__,
        "frames": int(len(chin)),
        "centers": int(n_centers),
        "held_out_error_by_centers": {str(k): float(v) for k, v in held_out.items()},
        "envelope_resolution": list(resolution),
        "envelope_volume_mm3": float(envelope.volume()),
        "rejected_frames": [r.to_dict() for r in rejected],
    }
    return EmpiricalJawRig(
        frame=six.frame, reference_point=lm.chin.copy(), envelope=envelope, manifold=manifold, stats=stats
    )
