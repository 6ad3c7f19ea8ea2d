"""The empirical jaw rig (paper §3.3-3.5): envelope, unit-cube sliders and the RBF manifold.

Indirect control: sliders s -> chin point p = envelope(s) -> Theta = Phi(p)
-> J = J(Theta, C). Direct manipulation: a chin point, projected onto the
envelope when it lies outside, -> Phi -> J. Every method is batched.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from usdjaw.errors import InputError, UsdjawWarning
from usdjaw.solve.envelope import Envelope
from usdjaw.solve.manifold import RBFManifold
from usdjaw.solve.transforms import check_points

__all__ = ["EmpiricalJawRig", "check_sliders"]


def check_sliders(sliders: ArrayLike, name: str = "sliders") -> np.ndarray:
    """Coerce to float64 ``(N, 3)``, refuse NaN, clamp into [0, 1] with one warning.

    Raises
    ------
    InputError
        On a wrong shape or a non-finite value (naming the first bad row).
    """
    s = np.asarray(sliders, dtype=np.float64)
    if s.ndim not in (1, 2) or s.shape[-1] != 3:
        raise InputError(f"{name} must have shape (3,) or (N, 3), got {s.shape}")
    s = s.reshape(-1, 3)
    # Cheap whole-array checks first; rows are only located on failure (a single query counts calls).
    if not np.isfinite(s).all():
        bad = int(np.flatnonzero(~np.isfinite(s).all(axis=1))[0])
        raise InputError(f"{name} row {bad} is NaN or infinite; sliders must be numbers")
    if s.min(initial=0.0) < 0.0 or s.max(initial=1.0) > 1.0:
        rows = np.flatnonzero(((s < 0.0) | (s > 1.0)).any(axis=1))
        warnings.warn(
            f"{len(rows)} slider value(s) outside [0, 1] were clamped (first at row {rows[0]})",
            UsdjawWarning,
            stacklevel=3,
        )
        s = np.clip(s, 0.0, 1.0)
    return s


@dataclass
class EmpiricalJawRig:
    """An empirical jaw rig.

    Attributes
    ----------
    frame : ndarray, shape (4, 4)
        Jaw frame C(o) with the fitted origin.
    reference_point : ndarray, shape (3,)
        The chin point p at the neutral pose, skull space.
    envelope : Envelope
        Posselt's envelope, mapped from the unit cube.
    manifold : RBFManifold
        Phi: chin point -> Theta.
    stats : dict
        Fit statistics (provenance for the USD prim).
    """

    frame: np.ndarray
    reference_point: np.ndarray
    envelope: Envelope
    manifold: RBFManifold
    stats: dict = field(default_factory=dict)

    def chin_from_sliders(self, sliders: ArrayLike) -> np.ndarray:
        """Slider values (N, 3) -> chin points (N, 3); out-of-range sliders are clamped."""
        return self.envelope.points(check_sliders(sliders))

    def sliders_from_chin(self, chin: ArrayLike) -> np.ndarray:
        """Chin points (N, 3) -> slider values (N, 3); outside points are projected first."""
        projected, _ = self.envelope.project(check_points(chin, "chin").reshape(-1, 3))
        return np.clip(self.envelope.sliders(projected), 0.0, 1.0)

    def prepare_direct_manipulation(self) -> None:
        """Get single-point :meth:`pose_from_chin` calls fast now (see :meth:`Envelope.prepare_queries`)."""
        self.envelope.prepare_queries()

    def _pose_at(self, chin: np.ndarray) -> np.ndarray:
        # Phi then Eq. 1, for chin points already inside the envelope.
        return self.manifold.poses(chin, self.frame)

    def pose_from_sliders(self, sliders: ArrayLike) -> np.ndarray:
        """Indirect control: sliders (N, 3) -> jaw poses (N, 4, 4)."""
        return self._pose_at(self.chin_from_sliders(sliders))

    def pose_from_chin(self, chin: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Direct manipulation: chin points (N, 3) -> (poses (N, 4, 4), inside (N,) bool).

        Points outside the envelope are projected onto it first, so every
        pose is anatomically reachable; ``inside`` says which were not moved.
        """
        p = check_points(chin, "chin").reshape(-1, 3)
        projected, inside = self.envelope.project(p)
        return self._pose_at(projected), inside
