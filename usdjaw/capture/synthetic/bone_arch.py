"""Horizontal arch curves of the synthetic bones (dental arches, the mandibular
body's spine) and profiles along them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator

__all__ = ["Arch", "profile"]


# ---------------------------------------------------------------------------
# Arch curves: horizontal polylines with profiles along them
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Arch:
    """A symmetric horizontal curve in the jaw frame's (x, z) plane.

    Attributes
    ----------
    xz : numpy.ndarray
        (m, 2) points from the right end (x < 0) through the mid-plane to the
        left end, roughly uniform in arc length.
    u : numpy.ndarray
        (m,) parameter, -1 at the right end, 0 on the mid-plane, +1 at the
        left end; proportional to arc length.
    """

    xz: np.ndarray
    u: np.ndarray

    @staticmethod
    def from_half(half_xz: np.ndarray, samples: int = 48) -> "Arch":
        """Mirror a left half-curve (starting on the mid-plane) into an arch."""
        seg = np.linalg.norm(np.diff(half_xz, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)]) / seg.sum()
        t = np.linspace(0.0, 1.0, samples)
        half = np.stack([np.interp(t, s, half_xz[:, 0]), np.interp(t, s, half_xz[:, 1])], 1)
        half[0, 0] = 0.0
        xz = np.concatenate([half[:0:-1] * [-1.0, 1.0], half])
        return Arch(xz, np.concatenate([-t[:0:-1], t]))

    @property
    def length(self) -> float:
        """Arc length of one half (mid-plane to an end), mm."""
        return float(np.linalg.norm(np.diff(self.xz, axis=0), axis=1).sum()) / 2

    def normals(self) -> np.ndarray:
        """(m, 2) unit normals pointing out of the arch (labial / buccal)."""
        d = np.gradient(self.xz, axis=0)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return np.stack([-d[:, 1], d[:, 0]], axis=1)

    def at(self, u: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Point, unit tangent (towards +u) and outward normal at parameter u.

        Returns three arrays of shape (..., 2) in (x, z).
        """
        u = np.asarray(u, float)
        p = np.stack([np.interp(u, self.u, self.xz[:, i]) for i in range(2)], -1)
        n = self.normals()
        n = np.stack([np.interp(u, self.u, n[:, i]) for i in range(2)], -1)
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        return p, np.stack([n[..., 1], -n[..., 0]], -1), n

    def offset(self, distance: Callable[[np.ndarray], np.ndarray]) -> "Arch":
        """The curve moved outwards by ``distance(u)`` mm along its normals."""
        xz = self.xz + self.normals() * distance(self.u)[:, None]
        return Arch.from_half(xz[len(xz) // 2 :], samples=len(xz) // 2 + 1)

    def _half_arc(self) -> tuple[np.ndarray, np.ndarray]:
        """Parameters u >= 0 and arc lengths (mm) from the mid-plane."""
        half = self.xz[len(self.xz) // 2 :]
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(half, axis=0), axis=1))])
        return self.u[len(self.u) // 2 :], s

    def arc_to_u(self, arc: np.ndarray) -> np.ndarray:
        """Parameter u >= 0 at arc length ``arc`` (mm) from the mid-plane."""
        u, s = self._half_arc()
        return np.interp(arc, s, u)

    def u_to_arc(self, u: np.ndarray) -> np.ndarray:
        """Arc length (mm) from the mid-plane at parameter u >= 0."""
        uu, s = self._half_arc()
        return np.interp(u, uu, s)

    def u_at_z(self, z: float) -> float:
        """Parameter u >= 0 where the left half passes depth z (it runs backwards)."""
        uu, _ = self._half_arc()
        zz = self.xz[len(self.xz) // 2 :, 1]
        return float(np.interp(-z, -zz, uu))

    def project(self, X: np.ndarray, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest-point parameter and signed offset of grid columns.

        Parameters
        ----------
        X, Z : numpy.ndarray
            (nx, 1, 1) and (1, 1, nz) coordinates.

        Returns
        -------
        u : numpy.ndarray
            (nx, 1, nz) parameter of the nearest curve point.
        offset : numpy.ndarray
            (nx, 1, nz) distance to the curve, positive on the outer side.
        """
        a, b = self.xz[:-1], self.xz[1:]
        d = b - a
        px = X[:, 0, 0][:, None, None] - a[:, 0]  # (nx, 1, K)
        pz = Z[0, 0, :][None, :, None] - a[:, 1]  # (1, nz, K)
        t = np.clip((px * d[:, 0] + pz * d[:, 1]) / (d**2).sum(1), 0.0, 1.0)
        rx, rz = px - t * d[:, 0], pz - t * d[:, 1]
        dist2 = rx**2 + rz**2
        k = np.argmin(dist2, axis=-1)[..., None]
        t_k = np.take_along_axis(t, k, -1)[..., 0]
        side = np.take_along_axis(rz * d[:, 0] - rx * d[:, 1], k, -1)[..., 0]
        dist = np.sqrt(np.take_along_axis(dist2, k, -1)[..., 0])
        u = self.u[k[..., 0]] + t_k * np.diff(self.u)[k[..., 0]]
        offset = np.where(side >= 0, dist, -dist)
        return u[:, None, :], offset[:, None, :]


def profile(knots_u, values) -> Callable[[np.ndarray], np.ndarray]:
    """Smooth (C1, no overshoot) profile of |u| through the given knots."""
    spline = PchipInterpolator(np.asarray(knots_u, float), np.asarray(values, float))
    return lambda u: spline(np.clip(np.abs(u), 0.0, 1.0))
