"""Kinematic model of the temporomandibular joints of a synthetic subject.

This is the ground truth of the project, so it is built from the anatomy,
not from a jaw rig run backwards:

* Each condyle centre slides on its articular eminence, a surface extruded
  along X from a sagittal curve whose slope starts at ``eminence_start_deg``
  (forward and down), stays steep down the posterior slope and flattens
  towards ``eminence_end_deg`` past a knee. The two sides differ (as real
  joints do), so even symmetric moves roll the mandible slightly.
* Both condyle centres are points of the mandible, so their distance is held
  exactly: given the two forward travels, the lateral separation follows
  from rigidity. The mandible's mid-lateral position follows the side shift
  (immediate + progressive) toward the working side, so a lateral move pivots
  about the working condyle while the orbiting one goes forward, down and
  medially (the Bennett movement); unequal heights give a roll.
* The mandible rotates by ``phi`` about its own intercondylar axis, which
  moves with the condyles.
* The feasible set (Posselt's envelope in control space) is bounded by the
  teeth (incisal and canine guidance, top), the temporomandibular ligament
  (pure hinge up to ``hinge_limit_deg`` on the retruded axis, then opening
  needs forward travel: posterior border), the stylomandibular limit on
  travel, which relaxes with opening (anterior border), and the lateral
  limit, which narrows to nothing at the widest opening B.
* Opening and closing differ: at the same rotation the condyle lags along
  its path when opening and leads when closing (hysteresis), scaled by a
  signed direction in [-1, 1] and tapered to zero on the borders (closed,
  widest, retruded, lateral), so the envelope itself is not changed.

Control space
-------------
``controls[:, 0]`` u_left and ``controls[:, 1]`` u_right: forward travel (mm,
along skull +Z) of the left (+X) and right condyle centre from neutral,
negative behind it; ``controls[:, 2]`` phi: rotation (rad) about the
intercondylar axis, positive opens (chin down and back). Neutral is
``[0, 0, 0]``. A lead of the right condyle (u_right > u_left) turns the
chin to the subject's left (+X).

Normalized controls
-------------------
:meth:`TMJModel.from_normalized` maps ``[a, p, o]`` in [-1, 1] x [0, 1] x [0, 1]
continuously onto the feasible set: p the mean travel from retruded (0) to
widest (1); a the condyle lead as a fraction of the largest feasible one
there (+1 far left); o the opening between its lower bound (teeth or
anterior border, 0) and the ligament (posterior border, 1). Any path inside
that box is a feasible motion, which is how :mod:`.motion` plans.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq

from usdjaw.capture.synthetic.anatomy import Anatomy
from usdjaw.errors import InputError
from usdjaw.solve.landmarks import Landmarks
from usdjaw.solve.rotations import matrix_from_axis_angle, matrix_from_vector_pair

__all__ = ["TMJModel", "EXTREMAL_NAMES"]

EXTREMAL_NAMES = ("neutral", "back", "front", "left", "right", "down")

_FEASIBLE_TOL = 1e-9  # mm and rad: round-off slack on the border of the feasible set
_DEGENERATE = 1e-12  # a range narrower than this has collapsed to a point (P-B edges)


class TMJModel:
    """Kinematic TMJ model of one subject; see the module docstring.

    Parameters
    ----------
    anatomy : Anatomy
        Landmarks and kinematic parameters.

    Attributes
    ----------
    anatomy : Anatomy
    intercondylar_distance : float
        Distance of the neutral condyle centres (mm), held in every pose.
    travel_back, travel_protrusion, travel_max : float
        Condyle travel (mm) at the retruded position, the closed-mouth
        protrusion limit, and the widest opening B.
    hinge_limit, max_opening : float
        Rotation (rad) at Q (pure hinge on the retruded axis) and at B.
    lateral_travel : float
        Largest condyle lead (mm), at the far lateral contact positions.
    """

    def __init__(self, anatomy: Anatomy) -> None:
        if not isinstance(anatomy, Anatomy):
            raise InputError(f"TMJModel needs an Anatomy (see get_anatomy); got {type(anatomy).__name__}")
        a = anatomy
        self.anatomy = a
        self._cl0 = np.asarray(a.condyle_left, dtype=np.float64)
        self._cr0 = np.asarray(a.condyle_right, dtype=np.float64)
        self._chin0 = np.asarray(a.chin, dtype=np.float64)
        self.intercondylar_distance = float(np.linalg.norm(self._cl0 - self._cr0))
        self._axis0 = (self._cl0 - self._cr0) / self.intercondylar_distance
        self._mid0 = 0.5 * (self._cl0 + self._cr0)

        self._slope_end = np.tan(np.radians(a.eminence_end_deg))
        # Per side, scaled so the slope at neutral is exactly the side's start angle.
        self._slope_excess = {
            side: (np.tan(np.radians(a.eminence_start_deg + sign * 0.5 * a.eminence_asymmetry_deg)) - self._slope_end)
            * (1.0 + np.exp(-a.eminence_knee_mm / a.eminence_knee_width_mm))
            for side, sign in (("left", -1.0), ("right", 1.0))
        }
        self._side_shift_slope = np.tan(np.radians(a.progressive_side_shift_deg))
        self._canine_slope = np.tan(np.radians(a.canine_guidance_deg))

        self.travel_back = -a.retrusion_mm
        self.travel_protrusion = a.protrusion_travel_mm
        self.travel_max = a.max_travel_mm
        self.hinge_limit = float(np.radians(a.hinge_limit_deg))
        self.max_opening = float(np.radians(a.max_opening_deg))
        self.lateral_travel = a.lateral_travel_mm
        self._span = self.travel_max - self.travel_back
        # Linear border laws, each pinned so the borders meet at B:
        self._lig = (self.max_opening - self.hinge_limit) / self._span  # rad of opening per mm of travel
        self._stylo = (self.travel_max - self.travel_protrusion) / self.max_opening  # mm of travel per rad
        self._lat = self.lateral_travel / self._span  # lateral limit shrinks to 0 at full travel
        if self._lat >= 2.0:
            raise InputError(f"Anatomy {a.name!r}: lateral_travel_mm must be < 2 * (max_travel_mm + retrusion_mm)")

        self._phi_floor = self._check_envelope()
        self._extremal = self._solve_extremal()

    # ------------------------------------------------------------------ geometry
    def landmarks(self) -> Landmarks:
        """Neutral landmarks ``condyle_left``, ``condyle_right``, ``chin``: (3,) float64 each (mm)."""
        return Landmarks(self._cl0, self._cr0, self._chin0)

    def eminence_height(self, travel: np.ndarray, side: str) -> np.ndarray:
        """Height (mm, along Y) of one eminence path above its neutral condyle centre.

        The path's slope ``-dy/dz = m_end + dm * sigmoid((knee - u) / width)``
        starts at the side's start angle (``eminence_start_deg`` -/+ half the
        asymmetry for left/right), stays steep down the posterior slope of the
        eminence and flattens to ``eminence_end_deg`` past the knee; it
        integrates to a softplus, so the surface is exact and smooth.

        Parameters
        ----------
        travel : array_like, shape (F,)
            Forward condyle travel u (mm) from neutral.
        side : {"left", "right"}

        Returns
        -------
        ndarray, shape (F,)
            Negative ahead of neutral (the path goes down), positive behind it.
        """
        if side not in self._slope_excess:
            raise InputError(f"eminence_height: side must be 'left' or 'right'; got {side!r}")
        u = np.asarray(travel, dtype=np.float64)
        knee, width = self.anatomy.eminence_knee_mm, self.anatomy.eminence_knee_width_mm
        softplus_drop = np.logaddexp(0.0, knee / width) - np.logaddexp(0.0, (knee - u) / width)
        return -(self._slope_end * u + self._slope_excess[side] * width * softplus_drop)

    def _side_shift(self, lead: np.ndarray) -> np.ndarray:
        """Lateral shift (mm, +X) of the condyle midpoint for a right-condyle lead (mm)."""
        a = self.anatomy
        return a.immediate_side_shift_mm * np.tanh(lead / a.side_shift_onset_mm) + self._side_shift_slope * lead

    def _frame(self, u_left: np.ndarray, u_right: np.ndarray):
        """Condyle centres and the rotation carrying the neutral axis onto theirs.

        Returns ``swing`` (F, 3, 3), midpoint (F, 3), left and right centres
        (F, 3). The lateral separation is solved from the rigid distance, so
        the centres are exactly ``intercondylar_distance`` apart; impossible
        travels (leads beyond that distance) give NaN.
        """
        y_l = self._cl0[1] + self.eminence_height(u_left, "left")
        y_r = self._cr0[1] + self.eminence_height(u_right, "right")
        z_l, z_r = self._cl0[2] + u_left, self._cr0[2] + u_right
        sep2 = self.intercondylar_distance**2 - (y_l - y_r) ** 2 - (z_l - z_r) ** 2
        sep = np.sqrt(np.where(sep2 > 0.0, sep2, np.nan))
        mid_x = self._mid0[0] + self._side_shift(u_right - u_left)
        c_l = np.stack([mid_x + 0.5 * sep, y_l, z_l], axis=-1)
        c_r = np.stack([mid_x - 0.5 * sep, y_r, z_r], axis=-1)
        axis = (c_l - c_r) / self.intercondylar_distance
        swing = matrix_from_vector_pair(self._axis0, axis)
        return swing, 0.5 * (c_l + c_r), c_l, c_r

    def _opening(self, phi: np.ndarray) -> np.ndarray:
        """Rotations (F, 3, 3) by ``phi`` about the neutral intercondylar axis."""
        return matrix_from_axis_angle(self._axis0, phi)

    def _guidance(self, dx: np.ndarray, dz: np.ndarray):
        """Required drop (mm) of the incisors for a horizontal chin displacement, and its gradient.

        Incisal guidance forward (saturating at the overbite), the centric
        slide backward, and canine guidance sideways (steepening, never
        saturating: the canines keep the teeth apart in lateral excursions).
        """
        a = self.anatomy
        # The centric slide plays out over about the retrusion itself.
        width = np.where(dz >= 0.0, a.overjet_mm, a.retrusion_mm)
        depth = np.where(dz >= 0.0, a.overbite_mm, a.centric_slide_mm)
        g = np.exp(-((dz / width) ** 2))
        w = a.canine_width_mm
        root = np.sqrt(1.0 + (dx / w) ** 2)
        drop = depth * (1.0 - g) + w * self._canine_slope * (root - 1.0)
        return drop, self._canine_slope * (dx / w) / root, depth * 2.0 * dz / width**2 * g

    def _chin_terms(self, u_left: np.ndarray, u_right: np.ndarray):
        """Chin as ``base + cos(phi) * cos_term + sin(phi) * sin_term`` for fixed travels, (F, 3) each."""
        swing, mid, _, _ = self._frame(u_left, u_right)
        r = self._chin0 - self._mid0
        r_par = self._axis0 * (r @ self._axis0)
        base = mid + swing @ r_par
        return base, swing @ (r - r_par), swing @ np.cross(self._axis0, r)

    def _contact_gap(self, u_left: np.ndarray, u_right: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Height (mm) of the chin above the tooth guidance surface; > 0 means the teeth interpenetrate."""
        base, cos_t, sin_t = self._chin_terms(u_left, u_right)
        d = base + np.cos(phi)[:, None] * cos_t + np.sin(phi)[:, None] * sin_t - self._chin0
        return d[:, 1] + self._guidance(d[:, 0], d[:, 2])[0]

    def _contact_angle(self, u_left: np.ndarray, u_right: np.ndarray) -> np.ndarray:
        """Opening (rad) at which the teeth touch for the given travels, (F,).

        Newton on the gap; it decreases steeply and monotonically with phi
        (the chin drops ~1.7 mm per degree), so a few steps reach round-off.
        """
        base, cos_t, sin_t = self._chin_terms(u_left, u_right)
        phi = np.zeros(base.shape[0])
        for _ in range(30):
            c, s = np.cos(phi)[:, None], np.sin(phi)[:, None]
            d = base + c * cos_t + s * sin_t - self._chin0
            dd = c * sin_t - s * cos_t
            drop, g_x, g_z = self._guidance(d[:, 0], d[:, 2])
            step = (d[:, 1] + drop) / (dd[:, 1] + g_x * dd[:, 0] + g_z * dd[:, 2])
            phi = phi - step
            if not np.any(np.abs(step) > 1e-14):  # also ends on NaN (impossible travels)
                break
        return phi

    # ------------------------------------------------------------------ feasible set
    def _max_lead(self, mean_travel: np.ndarray) -> np.ndarray:
        """Largest feasible |u_right - u_left| (mm) at a mean travel, (F,); the three borders that bound it."""
        u = mean_travel
        by_retrusion = 2.0 * (u - self.travel_back)
        by_lateral = self._lat * (self.travel_max - u) / (1.0 - 0.5 * self._lat)
        by_anterior = (
            2.0
            * (self.hinge_limit + self._lig * (u - self.travel_back) - (u - self.travel_protrusion) / self._stylo)
            / (1.0 / self._stylo + self._lig)
        )
        return np.clip(np.minimum(np.minimum(by_retrusion, by_lateral), by_anterior), 0.0, None)

    def _opening_range(self, u_left: np.ndarray, u_right: np.ndarray):
        """Lower (teeth or anterior border) and upper (ligament) opening bounds, rad, (F,) each."""
        lag, lead = np.minimum(u_left, u_right), np.maximum(u_left, u_right)
        upper = self.hinge_limit + self._lig * (lag - self.travel_back)
        lower = np.maximum(self._contact_angle(u_left, u_right), (lead - self.travel_protrusion) / self._stylo)
        return lower, upper

    def is_feasible(self, controls: np.ndarray) -> np.ndarray:
        """Whether each control vector lies in the feasible set (1e-9 slack).

        Parameters
        ----------
        controls : array_like, shape (F, 3)

        Returns
        -------
        ndarray of bool, shape (F,)
        """
        c = _as_controls(controls)
        u_l, u_r, phi = c.T
        lag, lead = np.minimum(u_l, u_r), np.maximum(u_l, u_r)
        tol = _FEASIBLE_TOL
        with np.errstate(invalid="ignore"):  # NaN (impossible travels) compares False
            return (
                (lag >= self.travel_back - tol)
                & (lead - lag <= self._lat * (self.travel_max - lag) + tol)
                & (lead <= self.travel_protrusion + self._stylo * phi + tol)
                & (phi <= self.hinge_limit + self._lig * (lag - self.travel_back) + tol)
                & (self._contact_gap(u_l, u_r, phi) <= tol)
            )

    def from_normalized(self, normalized: np.ndarray) -> np.ndarray:
        """Controls for normalized coordinates ``[a, p, o]`` (see module docstring).

        Parameters
        ----------
        normalized : array_like, shape (F, 3)
            Inside [-1, 1] x [0, 1] x [0, 1] the result is feasible; outside
            it, in general, not.

        Returns
        -------
        ndarray, shape (F, 3)
            Controls ``[u_left, u_right, phi]``.
        """
        n = _as_controls(normalized, "normalized")
        mean = self.travel_back + n[:, 1] * self._span
        lead = n[:, 0] * self._max_lead(mean)
        u_l, u_r = mean - 0.5 * lead, mean + 0.5 * lead
        lower, upper = self._opening_range(u_l, u_r)
        return np.stack([u_l, u_r, lower + n[:, 2] * (upper - lower)], axis=-1)

    def to_normalized(self, controls: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`from_normalized`, (F, 3) -> (F, 3).

        On the degenerate edges (p = 0 or 1, where the lateral range is a
        point; B, where the opening range is a point) ``a`` or ``o`` is 0.
        """
        c = _as_controls(controls)
        u_l, u_r, phi = c.T
        mean, lead = 0.5 * (u_l + u_r), u_r - u_l
        max_lead = self._max_lead(mean)
        lower, upper = self._opening_range(u_l, u_r)
        width = upper - lower
        with np.errstate(divide="ignore", invalid="ignore"):
            a = np.where(max_lead > _DEGENERATE, lead / max_lead, 0.0)
            o = np.where(width > _DEGENERATE, (phi - lower) / width, 0.0)
        return np.stack([a, (mean - self.travel_back) / self._span, o], axis=-1)

    def _check_envelope(self) -> float:
        """Check the tooth guidance leaves room to open everywhere; return a floor for sampling phi.

        The normalized map assumes the teeth never demand more opening than
        the ligament allows; a too steep guidance for the hinge limit would
        break that, so it is an error in the anatomy.
        """
        a, p = np.meshgrid(np.linspace(-1.0, 1.0, 41), np.linspace(0.0, 1.0, 41))
        mean = self.travel_back + p.ravel() * self._span
        lead = a.ravel() * self._max_lead(mean)
        lower, upper = self._opening_range(mean - 0.5 * lead, mean + 0.5 * lead)
        if not np.all(lower <= upper + _FEASIBLE_TOL):
            raise InputError(
                f"Anatomy {self.anatomy.name!r}: the tooth guidance needs more opening than hinge_limit_deg "
                f"allows; lower overbite_mm / canine_guidance_deg or raise hinge_limit_deg"
            )
        return float(lower.min()) - 0.02  # rad; the grid misses the true minimum by far less

    def _solve_extremal(self) -> dict[str, np.ndarray]:
        def contact(u_l: float, u_r: float) -> float:
            return float(self._contact_angle(np.array([u_l]), np.array([u_r]))[0])

        back, side = self.travel_back, self.travel_back + self.lateral_travel
        # Max protrusion with the teeth together: contact meets the anterior border.
        front = brentq(lambda u: contact(u, u) - (u - self.travel_protrusion) / self._stylo, 0.0, self.travel_max)
        return {
            "neutral": np.zeros(3),
            "back": np.array([back, back, contact(back, back)]),
            "front": np.array([front, front, contact(front, front)]),
            "left": np.array([back, side, contact(back, side)]),
            "right": np.array([side, back, contact(side, back)]),
            "down": np.array([self.travel_max, self.travel_max, self.max_opening]),
        }

    def extremal_controls(self) -> dict[str, np.ndarray]:
        """Controls (3,) of the extremal poses.

        ``neutral``; ``back`` retruded contact P; ``front`` maximal protrusion
        with the teeth together; ``left`` / ``right`` far lateral contact
        positions (chin toward +X / -X, working condyle retruded); ``down``
        widest opening B.
        """
        return {name: v.copy() for name, v in self._extremal.items()}

    def extremal_poses(self) -> dict[str, np.ndarray]:
        """Poses (4, 4) of :meth:`extremal_controls`, same names."""
        poses = self.poses(np.stack([self._extremal[n] for n in EXTREMAL_NAMES]))
        return dict(zip(EXTREMAL_NAMES, poses))

    def sample_controls(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Controls uniformly distributed over the feasible set (in control space), (n, 3).

        Rejection sampling from the bounding box; deterministic given ``rng``.
        Uniform in (u_left, u_right, phi), not in chin space.
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise InputError(f"sample_controls: n must be a positive integer; got {n!r}")
        if not isinstance(rng, np.random.Generator):
            raise InputError("sample_controls: rng must be a numpy.random.Generator (np.random.default_rng(seed))")
        low = np.array([self.travel_back, self.travel_back, self._phi_floor])
        high = np.array([self.travel_max, self.travel_max, self.max_opening])
        kept: list[np.ndarray] = []
        count = 0
        while count < n:
            batch = rng.uniform(low, high, size=(max(4096, 8 * (n - count)), 3))
            batch = batch[self.is_feasible(batch)]
            kept.append(batch)
            count += len(batch)
        return np.concatenate(kept)[:n]

    # ------------------------------------------------------------------ poses
    def _with_hysteresis(self, controls: np.ndarray, closing: np.ndarray) -> np.ndarray:
        """Controls actually reached when moving in direction ``closing`` (+1 closing, -1 opening).

        At the same rotation the condyles lead (closing) or lag (opening)
        along their paths by up to half of ``hysteresis_mm``. The lag tapers
        to zero on every border of the feasible set (where the teeth, the
        ligaments or the retruded stop hold the condyle), smoothly in the
        normalized coordinates, so a feasible command stays feasible and the
        pose stays on the jaw manifold.
        """
        a, p, o = np.clip(self.to_normalized(controls), [-1.0, 0.0, 0.0], [1.0, 1.0, 1.0]).T
        taper = 16.0 * p * (1.0 - p) * o * (1.0 - o) * (1.0 - a * a)
        shift = closing * (0.5 * self.anatomy.hysteresis_mm) * taper
        return controls + np.stack([shift, shift, np.zeros_like(shift)], axis=-1)

    def _kinematics(self, controls: np.ndarray, closing: np.ndarray | None):
        c = _as_controls(controls)
        if closing is not None:
            c = self._with_hysteresis(c, _as_closing(closing, len(c)))
        swing, mid, c_l, c_r = self._frame(c[:, 0], c[:, 1])
        if not np.all(np.isfinite(mid)):
            bad = int(np.flatnonzero(~np.isfinite(mid).all(axis=1))[0])
            raise InputError(
                f"controls frame {bad}: condyle travels {c[bad, :2].tolist()} differ by more than the "
                f"intercondylar distance; keep them inside the feasible set (is_feasible)"
            )
        return swing @ self._opening(c[:, 2]), mid, c_l, c_r

    def poses(self, controls: np.ndarray, closing: np.ndarray | None = None) -> np.ndarray:
        """Mandible poses relative to the skull.

        Parameters
        ----------
        controls : array_like, shape (F, 3)
            ``[u_left, u_right, phi]`` per frame (mm, mm, rad).
        closing : array_like, shape (F,), optional
            Direction of motion for the hysteresis: +1 / True closing, -1 /
            False opening, values between blend (0 = at rest or turning, no
            hysteresis). None: no hysteresis. Pass a signal that goes through
            0 at turning points to keep the motion continuous.

        Returns
        -------
        ndarray, shape (F, 4, 4)
            Rigid column-vector transforms ``p' = J @ [p, 1]``; identity at neutral.
        """
        rot, mid, _, _ = self._kinematics(controls, closing)
        out = np.zeros((len(rot), 4, 4))
        out[:, :3, :3] = rot
        out[:, :3, 3] = mid - rot @ self._mid0
        out[:, 3, 3] = 1.0
        return out

    def condyle_positions(
        self, controls: np.ndarray, closing: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """World (skull-space) condyle centres for the same arguments as :meth:`poses`.

        Returns
        -------
        left, right : ndarray, shape (F, 3)
            Equal to the posed neutral condyle landmarks.
        """
        _, _, c_l, c_r = self._kinematics(controls, closing)
        return c_l, c_r


def _as_controls(controls: np.ndarray, what: str = "controls") -> np.ndarray:
    c = np.asarray(controls, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != 3:
        raise InputError(f"{what} must be an (F, 3) array; got shape {c.shape}")
    if not np.all(np.isfinite(c)):
        bad = int(np.flatnonzero(~np.isfinite(c).all(axis=1))[0])
        raise InputError(f"{what} frame {bad} is not finite: {c[bad].tolist()}")
    return c


def _as_closing(closing: np.ndarray, frames: int) -> np.ndarray:
    c = np.asarray(closing)
    if c.shape != (frames,):
        raise InputError(f"closing must have shape ({frames},) like the controls; got {c.shape}")
    if c.dtype == bool:
        return np.where(c, 1.0, -1.0)
    c = c.astype(np.float64)
    if not np.all(np.abs(c) <= 1.0):
        raise InputError("closing must be bool or floats in [-1, 1] (+1 closing, -1 opening)")
    return c
