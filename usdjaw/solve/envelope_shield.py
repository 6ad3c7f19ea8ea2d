"""The structured shield model of the envelope fit, in the jaw frame's cylindrical working coordinates.

:func:`cylindrical` maps jaw-frame points to ``(x, theta, r)``,
:func:`extremal_points` finds the contact positions, the lateral extremes
and the bottom point B that pin the model, and :class:`ShieldModel` is the
map ``s -> (x, theta, r)`` fitted to the points and sampled at the grid
nodes; see :mod:`usdjaw.solve.envelope_fit`, steps 1 to 4.
"""

from __future__ import annotations

import numpy as np

from usdjaw.errors import FitError
from usdjaw.solve.envelope_spline import spline_basis
from usdjaw.solve.envelope_bounds import basis2, second_differences, smooth_envelope

__all__ = ["ShieldModel", "cylindrical", "extremal_points"]
_TIP_RADIUS = 0.01  # neighbourhood of the widest opening covered by the tip (relative to the size)
_TIP_HALF_ANGLE = np.radians(30.0)

# the structured model
_MODEL_ROUNDS = 2  # fits of the model (the points' slice coordinates depend on the top face)
_FIXED_POINT_STEPS = 5  # per-point slice-coordinate iterations per round
_TOP_LEVELS = 0.35  # points above this sy outline the top face
_MIN_HALF_WIDTH = 0.3  # least lateral half-width of a slice, relative to the top's, tapering to 0 at B
_CORNER_WIDTH = 0.08  # back-to-front width of a lateral corner column, relative to the midline's

# the envelope splines (sizes relative to the shield's, x range + r range)
_BAND = 0.02  # depth within which inside points still pull an envelope in
_KINK = 0.01  # second difference above which a crease is not smoothed further
_SMOOTH = 1.0  # weight of the second differences against the data
_TOP_BAND = np.radians(0.5)  # the same three for the top face, in radians
_TOP_KINK = np.radians(0.1)
_TOP_SMOOTH = 1.0


# ---------------------------------------------------------------------- working coordinates
def cylindrical(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Jaw-frame points (N, 3) -> lateral x, opening angle theta (rad), radius r about the frame's x axis."""
    return q[:, 0], np.arctan2(-q[:, 1], q[:, 2]), np.hypot(q[:, 1], q[:, 2])


def _cartesian(x: np.ndarray, theta: np.ndarray, r: np.ndarray) -> np.ndarray:
    return np.stack([x, -r * np.sin(theta), r * np.cos(theta)], axis=-1)


def extremal_points(x: np.ndarray, theta: np.ndarray, r: np.ndarray) -> dict[str, np.ndarray]:
    """Cylindrical coordinates (3,) of the extremal chin points.

    Each is the minimiser of a linear functional of ``(x, r, h = r theta)``
    (h: mm of opening along the arc), i.e. a vertex of the cloud's hull:
    back = least radius, preferring closed (the hinge arc below P has the
    same radius); front = greatest radius, strongly preferring closed (B
    lies even further out); far left/right = extreme x, preferring closed;
    down = widest opening B, see :func:`_bottom`.
    """
    h = r * theta
    picks = {
        "back": np.argmin(r + 0.3 * h),
        "front": np.argmax(r - 0.2 * h),
        "left": np.argmax(x - 0.1 * h),
        "right": np.argmin(x + 0.1 * h),
    }
    out = {name: np.array([x[i], theta[i], r[i]]) for name, i in picks.items()}
    out["down"] = _bottom(x, theta, r)
    return out


def _bottom(x: np.ndarray, theta: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The bottom point B (cylindrical, (3,)): the widest opening, moved out to cover its neighbours.

    The envelope ends in a cone-like tip at B. The frames around the widest
    opening scatter about it by the capture noise, so the tip is put just
    beyond the most open one, far enough along the opening direction that
    its neighbours within :data:`_TIP_RADIUS` of the size fall inside a
    cone of half-angle :data:`_TIP_HALF_ANGLE` about it.
    """
    q = _cartesian(x, theta, r)
    i = int(np.argmax(theta))
    out_dir = np.array([0.0, -np.cos(theta[i]), -np.sin(theta[i])])  # d q / d theta: further opening
    offset = q - q[i]
    near = np.linalg.norm(offset, axis=1) < _TIP_RADIUS * (np.ptp(x) + np.ptp(r))
    along = offset[near] @ out_dir  # <= 0: behind the tip
    across = np.linalg.norm(offset[near] - along[:, None] * out_dir, axis=1)
    shift = max(0.0, float(np.max(across / np.tan(_TIP_HALF_ANGLE) + along)))
    return np.array(cylindrical((q[i] + shift * out_dir)[None])).ravel()


class ShieldModel:
    """The shield in cylindrical coordinates; see the module docstring, step 3.

    Node values: ``x_left``, ``x_right`` (ny + 1,) lateral extents over sy
    (sx = 0 is +X); ``r_post``, ``r_ant`` (ny + 1, nx + 1) back and front
    radius over (sy, sx); ``top`` (nx + 1, K) the top face's opening angle
    over (sx, sz).
    """

    def __init__(self, nx: int, ny: int, sheets: int, extremes: dict[str, np.ndarray]) -> None:
        self.nx, self.ny, self.sheets = nx, ny, sheets
        self.ex = extremes
        self.x_b, self.theta_b, self.r_b = extremes["down"]
        left, back, right = extremes["left"][0], extremes["back"][0], extremes["right"][0]
        back_r = extremes["back"][2]
        depth = extremes["front"][2] - back_r
        if depth <= 0.0 or not right < back < left:
            raise FitError(
                "fit_envelope: the chin points show no protrusion or no lateral excursion to both sides; "
                "the corpus must trace the horizontal border movements (gothic arch)"
            )
        self.x_left, self.x_right = np.full(ny + 1, left), np.full(ny + 1, right)
        self.r_post = np.full((ny + 1, nx + 1), back_r)
        self.r_ant = np.full((ny + 1, nx + 1), extremes["front"][2])
        self.top = np.full((nx + 1, sheets), min(v[1] for k, v in extremes.items() if k != "down"))
        self.width = depth * np.linspace(1.0, 0.0, ny + 1)  # midline back-to-front width per row
        self.fitted = False  # later rounds start each envelope from the previous one

    # --- coordinates
    def midline(self, sy: np.ndarray, sz: np.ndarray) -> np.ndarray:
        """x of sx = 0.5: from the back/front contact positions at the top to B at the bottom."""
        sy, sz = np.clip(sy, 0.0, 1.0), np.clip(sz, 0.0, 1.0)
        top = (1.0 - sz) * self.ex["back"][0] + sz * self.ex["front"][0]
        return (1.0 - sy) * top + sy * self.x_b

    def lateral(self, sy: np.ndarray, sz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x of the left extent, the midline and the right extent, (N,) each."""
        basis = spline_basis(sy, self.ny)
        return basis @ self.x_left, self.midline(sy, sz), basis @ self.x_right

    def sx_of(self, x: np.ndarray, sy: np.ndarray, sz: np.ndarray) -> np.ndarray:
        left, mid, right = self.lateral(sy, sz)
        on_left = 0.5 * (left - x) / np.maximum(left - mid, 1e-12)
        on_right = 0.5 + 0.5 * (mid - x) / np.maximum(mid - right, 1e-12)
        return np.where(x >= mid, on_left, on_right)

    def x_of(self, sx: np.ndarray, sy: np.ndarray, sz: np.ndarray) -> np.ndarray:
        left, mid, right = self.lateral(sy, sz)
        return np.where(sx <= 0.5, left + (mid - left) * 2.0 * sx, mid + (right - mid) * (2.0 * sx - 1.0))

    def radii(self, sx: np.ndarray, sy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        basis = basis2(sy, self.ny, sx, self.nx)
        return basis @ self.r_post.ravel(), basis @ self.r_ant.ravel()

    def top_angle(self, sx: np.ndarray, sz: np.ndarray) -> np.ndarray:
        return basis2(sx, self.nx, sz, self.sheets - 1) @ self.top.ravel()

    def coordinates(self, x, theta, r, sx, sy, sz) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fixed-point iteration for the unit-cube coordinates of points (N,) each, from a guess."""
        for _ in range(_FIXED_POINT_STEPS):
            t = self.top_angle(sx, sz)
            sy = (theta - t) / (self.theta_b - t)
            sx = self.sx_of(x, sy, sz)
            post, ant = self.radii(sx, sy)
            sz = (r - post) / np.maximum(ant - post, 1e-12)
        return sx, sy, sz

    def map(self, s: np.ndarray) -> np.ndarray:
        """Jaw-frame points (N, 3) of unit-cube coordinates (N, 3) inside the cube."""
        sx, sy, sz = s.T
        post, ant = self.radii(sx, sy)
        theta = (1.0 - sy) * self.top_angle(sx, sz) + sy * self.theta_b
        return _cartesian(self.x_of(sx, sy, sz), theta, post + sz * (ant - post))

    def nodes(self) -> np.ndarray:
        """The model at the grid nodes: (K, ny + 1, nx + 1, 3), jaw frame; the last row is B."""
        axes = (np.linspace(0.0, 1.0, n) for n in (self.sheets, self.ny + 1, self.nx + 1))
        k, i, j = np.meshgrid(*axes, indexing="ij")
        grid = self.map(np.stack([j, i, k], axis=-1).reshape(-1, 3)).reshape(k.shape + (3,))
        grid[:, -1] = _cartesian(*(np.array([v]) for v in self.ex["down"]))[0]
        return grid

    def anchor_nodes(self) -> list[int]:
        """Flat grid indices of the back and front contact nodes (sx = 0.5, sy = 0, sz = 0 / 1)."""
        per_sheet = (self.ny + 1) * (self.nx + 1)
        return [self.nx // 2, (self.sheets - 1) * per_sheet + self.nx // 2]

    # --- fit
    def fit(self, x: np.ndarray, theta: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Fit every function to the points; return their unit-cube coordinates (N, 3)."""
        size = np.ptp(x) + np.ptp(r)
        band, kink = _BAND * size, _KINK * size
        sx, sz = np.full(len(x), 0.5), np.full(len(x), 0.5)
        sy = (theta - self.top.min()) / (self.theta_b - self.top.min())
        for _ in range(_MODEL_ROUNDS):
            corners = self._fit_lateral(x, r, sy, band, kink)
            sx = self.sx_of(x, sy, sz)
            self._fit_radii(sx, sy, r, corners, band, kink)
            post, ant = self.radii(sx, sy)
            sz = (r - post) / np.maximum(ant - post, 1e-12)
            self._fit_top(sx, sy, sz, theta)
            sx, sy, sz = self.coordinates(x, theta, r, sx, sy, sz)
            self.fitted = True
        return np.stack([sx, sy, sz], axis=-1)

    def _fit_lateral(self, x, r, sy, band, kink) -> tuple[np.ndarray, np.ndarray]:
        """Lateral extents over sy; returns the radius (ny + 1,) of the left and right corner."""
        ny = self.ny
        basis, smooth = spline_basis(sy, ny), second_differences((ny + 1,))
        corners = []
        for name, upper, sign in (("left", True, 1.0), ("right", False, -1.0)):
            pins = {0: self.ex[name][0], ny: self.x_b}
            start = getattr(self, f"x_{name}") if self.fitted else None
            extent = smooth_envelope(basis, x, upper, pins, {}, (band, kink, _SMOOTH), (ny + 1,), start)
            # The corner's radius: a smooth mean over the points that support the extent.
            w = np.exp(-np.maximum(sign * (basis @ extent - x), 0.0) / (0.25 * band))
            lhs = basis.T @ (w[:, None] * basis) + _SMOOTH * smooth.T @ smooth
            corner = np.linalg.solve(lhs, basis.T @ (w * r))
            corner[0], corner[-1] = self.ex[name][2], self.r_b
            corners.append(corner)
            setattr(self, f"x_{name}", extent)
        # Where a side is barely covered its extent would collapse onto the midline, and the x spline of the
        # grid would overshoot: keep each half at least a fraction of the top's half-width, tapering to B.
        levels = np.linspace(0.0, 1.0, ny + 1)
        mid = self.midline(levels, np.full(ny + 1, 0.5))
        least = _MIN_HALF_WIDTH * (1.0 - levels) * 0.5 * (self.ex["left"][0] - self.ex["right"][0])
        self.x_left = np.maximum(self.x_left, mid + least)
        self.x_right = np.minimum(self.x_right, mid - least)
        return corners[0], corners[1]

    def _fit_radii(self, sx, sy, r, corners, band, kink) -> None:
        """Back and front radius over (sy, sx), with B, the contact positions and the corner columns pinned."""
        nx, ny, mid = self.nx, self.ny, self.nx // 2
        design = basis2(sy, ny, sx, nx)
        half = 0.5 * _CORNER_WIDTH * self.width
        fits = []
        for upper, sign, contact in ((False, -1.0, "back"), (True, 1.0, "front")):
            pins = {ny * (nx + 1) + j: self.r_b for j in range(nx + 1)}
            pins[mid] = self.ex[contact][2]
            guides = {}
            for i in range(ny):
                guides[i * (nx + 1)] = corners[0][i] + sign * half[i]
                guides[i * (nx + 1) + nx] = corners[1][i] + sign * half[i]
            start = (self.r_ant if upper else self.r_post) if self.fitted else None
            nodes = smooth_envelope(design, r, upper, pins, guides, (band, kink, _SMOOTH), (ny + 1, nx + 1), start)
            fits.append(nodes.reshape(ny + 1, nx + 1))
        post, ant = fits
        # Keep every chord open: a minimum width at every node, split evenly about the chord's centre.
        center, width = 0.5 * (post + ant), np.maximum(ant - post, _CORNER_WIDTH * self.width[:, None])
        self.r_post, self.r_ant = center - 0.5 * width, center + 0.5 * width
        self.width = width[:, mid]

    def _fit_top(self, sx, sy, sz, theta) -> None:
        """The top face: lower envelope of the opening angle over (sx, sz) of the points near the top."""
        near = sy < _TOP_LEVELS
        nx, k, mid = self.nx, self.sheets, self.nx // 2
        design = basis2(sx[near], nx, sz[near], k - 1)
        pins = {mid * k: self.ex["back"][1], mid * k + k - 1: self.ex["front"][1]}
        # The lateral corner columns are short chords at the far lateral contact positions: a tilt along them
        # would fold the slices, so they start level at those positions' opening.
        guides = {c: self.ex["left"][1] for c in range(k)}
        guides.update({nx * k + c: self.ex["right"][1] for c in range(k)})
        scales = (_TOP_BAND, _TOP_KINK, _TOP_SMOOTH)
        top = smooth_envelope(design, theta[near], False, pins, guides, scales, (nx + 1, k), self.top if self.fitted else None)
        self.top = top.reshape(nx + 1, k)
