"""The pre-alignment of retargeting: a similarity, made affine where the target's poses demand it.

The similarity ``T_C`` (Procrustes on the extremal chin points) cannot carry
a creature scaled differently along its axes (up to 2x between axes in the
synthetic family, and more once the proportions differ): what it leaves is
several millimetres per pose that the envelope would have to bend, which is
what folded it. :func:`affine_alignment` fits ``x -> A x + b`` to the poses'
chin points (with the neutral chin when the landmarks give it), regularised
toward the similarity::

    min  sum_k |A x_k + b - y_k|^2 + mu |A - s R|^2,   mu = MU_SMALLEST l_min + MU_LARGEST l_max

with ``l`` the eigenvalues of the source points' scatter. Directions the
poses span follow the poses; a direction they do not span (four poses in a
plane, say) keeps the similarity's scale. ``A`` is kept with a positive
determinant and its singular values within :data:`MAX_ANISOTROPY` of each
other (shrunk toward ``s R`` until they are), so the aligned envelope is an
injective image of the reference.
"""

from __future__ import annotations

import numpy as np

from usdjaw.solve.transforms import transform_points

__all__ = ["AFFINE_ABOVE_MM", "MAX_ANISOTROPY", "affine_alignment"]

#: The similarity is kept when it already meets every chin point this closely (rms, mm).
AFFINE_ABOVE_MM = 0.5
#: Largest ratio between the affine part's singular values.
MAX_ANISOTROPY = 5.0
MU_SMALLEST, MU_LARGEST = 0.1, 1e-3


def affine_alignment(source: np.ndarray, target: np.ndarray, similarity: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """An affine pre-alignment (4, 4) and what it assumed.

    Parameters
    ----------
    source : ndarray, shape (K, 3)
        The reference envelope's points at the poses' unit-cube coordinates (and the neutral chin).
    target : ndarray, shape (K, 3)
        The target's measured chin points, mm.
    similarity : ndarray, shape (4, 4)
        ``T_C``, the Procrustes similarity of the same points.

    Returns
    -------
    transform : ndarray, shape (4, 4)
        ``similarity`` itself when it meets the points within :data:`AFFINE_ABOVE_MM` rms.
    notes : list of str
    """
    residual = transform_points(similarity, source) - target
    rms = float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))
    if rms <= AFFINE_ABOVE_MM:
        return similarity.copy(), []
    sr = similarity[:3, :3]
    xm, ym = source.mean(axis=0), target.mean(axis=0)
    xc, yc = source - xm, target - ym
    scatter = xc.T @ xc
    eig = np.linalg.eigvalsh(scatter)
    mu = MU_SMALLEST * eig[0] + MU_LARGEST * eig[-1]
    full = (yc.T @ xc + mu * sr) @ np.linalg.inv(scatter + mu * np.eye(3))
    notes = []
    # Shrink toward the similarity until the determinant is positive and the anisotropy bounded.
    blend = 1.0
    for _ in range(40):
        a = sr + blend * (full - sr)
        sv = np.linalg.svd(a, compute_uv=False)
        if np.linalg.det(a) > 0.0 and sv[0] <= MAX_ANISOTROPY * sv[-1]:
            break
        blend *= 0.8
    else:
        a, blend = sr, 0.0
    if blend < 1.0:
        notes.append(f"the affine pre-alignment was shrunk to {blend:.2f} of the poses' fit toward the similarity "
                     f"(it would flip or stretch more than {MAX_ANISOTROPY:g}x between axes)")
    out = np.eye(4)
    out[:3, :3] = a
    out[:3, 3] = ym - a @ xm
    after = float(np.sqrt(np.mean(np.sum((transform_points(out, source) - target) ** 2, axis=1))))
    sv = np.linalg.svd(a, compute_uv=False) / np.cbrt(np.linalg.det(a))
    notes.insert(0, f"the poses are not a similar copy of the rig's envelope (similarity leaves {rms:.2f} mm rms): "
                    f"pre-aligned by an affine map (stretches {sv[0]:.2f} / {sv[1]:.2f} / {sv[2]:.2f} about its "
                    f"mean scale, {after:.2f} mm rms left to bend); away from the poses the shape is the "
                    f"reference's, so stretched")
    return out, notes
