"""From three landmarks to the measurements of the synthetic jaw and skull.

:class:`BoneFrame` is the upright modelling frame (y skull-up, built by
:func:`usdjaw.solve.frame.axes_from_x_and_hint`); :class:`BoneMeasurements`
holds every size, arch and tooth the bone shapes are built from. Not to be
confused with :class:`usdjaw.capture.synthetic.anatomy.Anatomy`, the
subject's landmarks and kinematic parameters.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from usdjaw.capture.synthetic.bone_arch import Arch, profile
from usdjaw.capture.synthetic.bone_fields import Op, ellipsoid, local_coords, round_box, smin
from usdjaw.errors import LandmarkError
from usdjaw.solve.frame import axes_from_x_and_hint

__all__ = ["BoneFrame", "BoneMeasurements"]
_UP = np.array([0.0, 1.0, 0.0])  # skull up


# ---------------------------------------------------------------------------
# Landmarks -> jaw frame -> anatomy
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class BoneFrame:
    """The jaw frame the anatomy is modelled in (see the module docstring).

    Attributes
    ----------
    origin : numpy.ndarray
        (3,) midpoint of the condyles, skull space.
    axes : numpy.ndarray
        (3, 3) jaw-frame unit axes as columns, in skull space.
    shear : float
        Lateral chin offset per mm forward, applied to vertices.
    width : float
        Intercondylar distance, mm.
    chin : numpy.ndarray
        (3,) chin in the jaw frame with its lateral offset removed (x = 0).
    """

    origin: np.ndarray
    axes: np.ndarray
    shear: float
    width: float
    chin: np.ndarray

    @staticmethod
    def from_landmarks(condyle_left, condyle_right, chin) -> "BoneFrame":
        """Build the frame, rejecting degenerate landmark sets.

        Raises
        ------
        LandmarkError
            If a landmark is not a finite 3-vector, the condyles coincide or
            lie on a vertical line, or the chin is not in front of them.
        """
        pts = []
        for name, p in (("condyle_left", condyle_left), ("condyle_right", condyle_right),
                        ("chin", chin)):
            p = np.asarray(p, dtype=float)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                raise LandmarkError(f"landmark {name!r} must be 3 finite numbers, got {p!r}")
            pts.append(p)
        left, right, p = pts
        across = left - right
        width = float(np.linalg.norm(across))
        if width < 1e-6:
            raise LandmarkError("condyle_left and condyle_right coincide")
        # Skull-up made orthogonal to x is y (the anatomy is modelled upright);
        # the rig's jaw frame takes the chin direction as z instead.
        axes, upright = axes_from_x_and_hint(across / width, _UP, along="y")
        if upright < 0.3:
            raise LandmarkError("the condyles must be side by side, not stacked along +Y")
        origin = (left + right) / 2
        local = axes.T @ (p - origin)
        if local[2] < 0.2 * width:
            raise LandmarkError(
                f"chin must lie in front (+Z) of the condyles; it is {local[2]:.1f} mm ahead"
            )
        return BoneFrame(origin, axes, float(local[0] / local[2]), width,
                      np.array([0.0, local[1], local[2]]))

    def to_skull(self, v: np.ndarray) -> np.ndarray:
        """Map (n, 3) jaw-frame points to skull space (shear, rotate, move)."""
        v = v.copy()
        v[:, 0] += self.shear * v[:, 2]
        return self.origin + v @ self.axes.T


# Permanent teeth from the mid-plane back: mesio-distal width, bucco-lingual
# width, crown height (mm), labial tilt (deg), number of cusps (0 = incisal
# edge). Standard adult crown dimensions.
_LOWER_TEETH = np.array([
    [5.4, 6.0, 9.0, 18.0, 0],     # central incisor
    [5.9, 6.4, 9.5, 15.0, 0],     # lateral incisor
    [6.9, 7.5, 11.0, 8.0, 1],     # canine
    [7.0, 7.7, 8.5, 2.0, 2],      # first premolar
    [7.2, 8.0, 8.0, 0.0, 2],      # second premolar
    [11.2, 10.5, 7.5, -3.0, 4],   # first molar
    [10.5, 10.0, 7.0, -4.0, 4],   # second molar
])
_UPPER_TEETH = np.array([
    [8.6, 7.0, 10.5, 24.0, 0],
    [6.6, 6.2, 9.0, 20.0, 0],
    [7.6, 8.0, 10.0, 10.0, 1],
    [7.1, 9.0, 8.5, 3.0, 2],
    [6.6, 8.9, 7.8, 0.0, 2],
    [10.4, 11.0, 7.5, -3.0, 4],
    [9.8, 11.0, 7.0, -4.0, 4],
])


@dataclass(frozen=True)
class _Tooth:
    """One crown, in its own frame.

    Attributes
    ----------
    center : numpy.ndarray
        (3,) cervical point (where crown meets bone), jaw frame.
    axes : numpy.ndarray
        (3, 3) unit axes as columns: mesial, occlusal (root to tip), buccal.
    size : numpy.ndarray
        (3,) mesio-distal width, crown height, bucco-lingual width, mm.
    cusps : int
        0 (incisal edge), 1 (canine), 2 (premolar) or 4 (molar).
    """

    center: np.ndarray
    axes: np.ndarray
    size: np.ndarray
    cusps: int

    @property
    def tip(self) -> np.ndarray:
        """(3,) the occlusal end of the crown, jaw frame."""
        return self.center + self.axes[:, 1] * self.size[1]

    def op(self, blend: float) -> Op:
        """The crown as a field: a rounded box topped by its cusps."""
        half_md, height, half_bl = self.size[0] / 2, self.size[1], self.size[2] / 2
        # The box starts a quarter height inside the bone so the crown grows
        # out of it; cusps (spheres) make up the top quarter.
        top = height if self.cusps == 0 else 0.8 * height
        box_c = np.array([0.0, (top - 0.25 * height) / 2, 0.0])
        box_half = np.array([half_md, (top + 0.25 * height) / 2, half_bl])
        box = round_box(box_c, box_half, 0.8 * min(half_md, half_bl))
        r = {0: 0.0, 1: 0.6 * half_md, 2: 0.55 * half_bl,
             4: 0.5 * min(half_md, half_bl)}[self.cusps]
        spots = {0: [], 1: [(0, 0)], 2: [(0, 0.45), (0, -0.45)],
                 4: [(0.45, 0.45), (0.45, -0.45), (-0.45, 0.45), (-0.45, -0.45)]}[self.cusps]
        cusps = [ellipsoid([m * half_md, height - r, b * half_bl], [r, r, r]) for m, b in spots]
        center, axes = self.center, self.axes

        def fn(X, Y, Z):
            q = local_coords(X, Y, Z, center, axes)
            d = box(*q)
            for cusp in cusps:
                d = smin(d, cusp(*q), 0.3 * r)
            return d

        reach = np.abs(axes) @ np.array([half_md, height, half_bl])
        return Op(fn, center - reach, center + reach, blend)


class BoneMeasurements:
    """All measurements of the synthetic jaw and skull, in the jaw frame.

    Scales: ``sw`` lateral (intercondylar / 100), ``sl`` forward (chin
    depth / 77), ``s`` bone size (their geometric mean), ``sv`` ramus
    height, ``sr`` ramus length, ``sb`` braincase.

    Attributes
    ----------
    spine : Arch
        Basal arch of the mandibular body, gonion to gonion.
    y_bottom, y_crest, half_bottom, half_top, lean, chin_bulge : callable
        Body-section profiles along ``spine`` (functions of u, mm).
    lower_arch, upper_arch : Arch
        Crest line of the lower teeth; the upper arch outside it.
    lower_teeth, upper_teeth : list of _Tooth
        One side's crowns, mid-plane to second molar (mirrored in use).
    y_occlusal, y_upper_crest : callable
        Lower cusp-tip height and upper cervical height along the arches.
    """

    def __init__(self, frame: BoneFrame):
        self.frame = frame
        w, cy, cz = frame.width, float(frame.chin[1]), float(frame.chin[2])
        self.w, self.cy, self.cz = w, cy, cz
        self.sw, self.sl = w / 100.0, cz / 77.0
        self.s = float(np.sqrt(self.sw * self.sl))
        self.sb = self.sw**0.6  # a long jaw means a long snout, not a huge brain
        self.gonion = np.array([0.475 * w, cy - 18.0 * self.s, 3.0 * self.sl])
        self.sv = -self.gonion[1] / 58.0
        self.sr = float(np.sqrt(self.sl * self.sv))
        self.z_retro = 38.0 * self.sr  # behind the last molar, where the ramus starts
        self._build_body()
        self.lower_arch = self.spine.offset(self.lean)
        arc_end = float(self.lower_arch.u_to_arc(self.lower_arch.u_at_z(self.z_retro)))
        self.lower_teeth, u_lower = self._teeth_along(
            self.lower_arch, _LOWER_TEETH, arc_end, self.y_crest, up=1.0)
        tips = [t.tip[1] for t in self.lower_teeth]
        self.y_occlusal = profile(np.concatenate([[0.0], u_lower[1:], [1.0]]),
                                   np.concatenate([tips, [tips[-1]]]))
        self._build_upper(arc_end)

    def _build_body(self) -> None:
        """Basal arch (the spine of the body) and the section profiles along it."""
        s, cy, cz = self.s, self.cy, self.cz
        # The symphysis leans forward; its labial crest is the chin landmark.
        lean0, top_half0 = 2.5 * s, 3.6 * s
        z_front = cz - lean0 - top_half0
        xg, zg = self.gonion[0], self.gonion[2]
        x = np.linspace(0.0, xg, 200)
        # U from the symphysis to the gonion; an exponent above 2 squares
        # the front off like a human chin.
        self.spine = Arch.from_half(
            np.stack([x, z_front - (z_front - zg) * (x / xg) ** 2.3], axis=1))
        ur = self.u_retro = self.spine.u_at_z(self.z_retro)
        rise = 0.14 * abs(cy)  # curve of Spee: the crest climbs towards the molars
        # Long jaws get relatively slender bodies (the depth grows slower
        # than the bone size).
        crest0, menton, gy = cy + 1.0 * s, cy - 32.0 * s**0.75, self.gonion[1]
        self.y_bottom = profile([0, 0.2 * ur, 0.6 * ur, ur, 1], [
            menton, menton + 0.05 * (gy - menton), menton + 0.3 * (gy - menton),
            menton + 0.6 * (gy - menton), gy])
        self.y_crest = profile([0, 0.5 * ur, ur, 0.5 * (ur + 1), 1], [
            crest0, crest0 + 0.45 * rise, crest0 + rise, crest0 + 0.4 * rise, gy + 13.0 * s])
        self.half_bottom = profile([0, 0.5 * ur, ur, 1], [6.0 * s, 6.5 * s, 7.0 * s, 4.5 * s])
        self.half_top = profile([0, 0.5 * ur, ur, 1], [top_half0, 4.8 * s, 5.5 * s, 3.5 * s])
        self.lean = profile([0, 0.25 * ur, ur, 1], [lean0, 0.0, -7.0 * s, -5.0 * s])
        chin_width = 15.0 * s / self.spine.length  # mental protuberance, in u
        self.chin_bulge = lambda u: 4.5 * s * np.exp(-((np.abs(u) / chin_width) ** 2))

    def _teeth_along(self, arch: Arch, table: np.ndarray, arc_end: float,
                     anchor_y: Callable, up: float) -> tuple[list[_Tooth], np.ndarray]:
        """One side's crowns along ``arch``, widths scaled to end at ``arc_end``.

        Parameters
        ----------
        anchor_y : callable
            u -> height of the cervical line (lower teeth, ``up`` = +1) or of
            the cusp tips (upper teeth, ``up`` = -1, crowns hang down).

        Returns
        -------
        teeth : list of _Tooth
        u : numpy.ndarray
            (n,) arch parameter of each crown centre.
        """
        md_scale = arc_end / table[:, 0].sum()
        size = float(np.sqrt(md_scale * self.s))  # crowns grow with the arch and the bone
        edges = np.concatenate([[0.0], np.cumsum(table[:, 0])]) * md_scale
        us = arch.arc_to_u((edges[:-1] + edges[1:]) / 2)
        teeth = []
        for (md, bl, height, tilt, cusps), u in zip(table, us):
            (px, pz), (tx, tz), (nx, nz) = arch.at(u)
            mesial, buccal = np.array([-tx, 0.0, -tz]), np.array([nx, 0.0, nz])
            # Labial tilt moves the cusp tip outwards, for both jaws.
            occlusal = (np.cos(np.radians(tilt)) * np.array([0.0, up, 0.0])
                        + np.sin(np.radians(tilt)) * buccal)
            buccal = np.cross(occlusal, mesial) * up
            crown = np.array([md * md_scale, height * size, bl * size])
            cervical = np.array([px, anchor_y(u), pz])
            if up < 0:  # anchored at the tip: move up to the cervical line
                cervical = cervical - occlusal * crown[1]
            teeth.append(_Tooth(cervical, np.stack([mesial, occlusal, buccal], axis=1),
                                crown, int(cusps)))
        return teeth, us

    def _build_upper(self, lower_arc_end: float) -> None:
        """Upper arch outside the lower one: overjet in front, buccal overlap behind."""
        s, ur = self.s, self.u_retro
        overjet = profile([0, 0.3 * ur, ur, 1], [7.5 * s, 5.0 * s, 2.3 * s, 2.3 * s])
        self.upper_arch = self.lower_arch.offset(overjet)
        # Upper crowns overlap the lower ones vertically (overbite): in front
        # of the incisors, outside the buccal cusps. Carving the mandible out
        # of the skull then seats them on the lower teeth.
        overbite = profile([0, 0.3 * ur, 0.45 * ur, 1], [2.5 * s, 1.5 * s, 1.0 * s, 1.0 * s])
        arc_end = 1.05 * lower_arc_end
        self.upper_teeth, u_upper = self._teeth_along(
            self.upper_arch, _UPPER_TEETH, arc_end,
            lambda u: self.y_occlusal(u) - overbite(u), up=-1.0)
        cervical = [t.center[1] for t in self.upper_teeth]
        self.y_upper_crest = profile(np.concatenate([[0.0], u_upper[1:], [1.0]]),
                                      np.concatenate([cervical, [cervical[-1]]]))
        self.u_upper_end = float(self.upper_arch.arc_to_u(arc_end))
