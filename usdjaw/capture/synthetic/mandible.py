"""The blending operations of the synthetic mandible: body, ramus plates, condyles.
"""

from __future__ import annotations

import numpy as np

from usdjaw.capture.synthetic.bone_anatomy import BoneMeasurements
from usdjaw.capture.synthetic.bone_fields import Op, box_of, capsules, ellipsoid, polygon_sdf, smax
from usdjaw.solve.rotations import matrix_from_angle

__all__ = ["mandible_ops"]


# ---------------------------------------------------------------------------
# The mandible
# ---------------------------------------------------------------------------


def _body_op(a: BoneMeasurements) -> Op:
    """Mandibular body: a section swept along the basal arch, gonion to gonion.

    The section, in the vertical plane across the arch, runs from the lower
    border up to the alveolar crest; it widens towards the base, leans
    lingually at the molars and labially at the symphysis, and bulges
    forward low on the symphysis (the mental protuberance).
    """
    s = a.s

    def fn(X, Y, Z):
        u, n = a.spine.project(X, Z)
        yb, yt = a.y_bottom(u), a.y_crest(u)
        f = np.clip((Y - yb) / (yt - yb), 0.0, 1.0)
        center = a.lean(u) * f
        half = a.half_bottom(u) + (a.half_top(u) - a.half_bottom(u)) * f
        bulge = a.chin_bulge(u) * np.exp(-(((f - 0.25) / 0.2) ** 2))
        side = np.where(n > center, n - center - half - bulge, center - n - half)
        return smax(smax(side, yb - Y, 4.0 * s), Y - yt, 1.5 * s)

    xz = a.spine.xz
    lo = np.array([xz[:, 0].min() - 10 * s, float(a.y_bottom(np.array(0.0))) - 2 * s,
                   xz[:, 1].min() - 8 * s])
    hi = np.array([xz[:, 0].max() + 10 * s, float(a.y_crest(np.array(a.u_retro))) + 2 * s,
                   xz[:, 1].max() + 10 * s])
    return Op(fn, lo, hi, 0.0, mirrored=False)


def _ramus_outline(a: BoneMeasurements) -> np.ndarray:
    """Side view (z, y) of the ramus and coronoid process, (m, 2) mm.

    Counter-clockwise from the back of the condylar neck: posterior border,
    gonial angle, lower border (hidden in the body), anterior border,
    coronoid tip, mandibular (sigmoid) notch.
    """
    human = np.array([
        [-3.5, -8], [-4.5, -20], [-3.5, -36], [-2.0, -47], [0.5, -54], [4.5, -58.5],
        [10, -60], [20, -57.5], [32, -48], [42, -37], [41, -30], [37, -21], [33.5, -12],
        [31.0, -4.5], [29.5, -2.5], [27.5, -3.5], [25, -7], [20, -12.5], [14, -15],
        [8, -13.5], [4, -9.5], [2.5, -6],
    ])
    return human * [a.sr, a.sv]


def _ramus_ops(a: BoneMeasurements) -> list[Op]:
    """Ramus plate, thickened posterior border, condylar neck and condyle."""
    s, w = a.s, a.w
    outline = _ramus_outline(a)
    plate_half = 3.0 * s

    def plane_x(Z, Y):
        # The rami converge slightly towards the coronoids, and more so low
        # down, where the plate meets the body along the oblique line.
        low = np.clip((-Y / a.sv - 20.0) / 35.0, 0.0, 1.0)
        return 0.48 * w - (0.1 + 0.13 * low) * Z * a.sw / a.sr

    def plate(X, Y, Z):
        # The outline shrunk by the half thickness, then every point within
        # that distance of it: a plate with fully rounded edges.
        inner = np.maximum(polygon_sdf(Z, Y, outline) + plate_half, 0.0)
        return np.sqrt(inner**2 + (X - plane_x(Z, Y)) ** 2) - plate_half

    (z_lo, y_lo), (z_hi, y_hi) = outline.min(axis=0), outline.max(axis=0)
    x_lo, x_hi = float(plane_x(z_hi, y_lo)), float(plane_x(z_lo, y_hi))
    ops = [Op(plate, np.array([x_lo - plate_half, y_lo, z_lo]),
               np.array([x_hi + plate_half, y_hi, z_hi]), 3.0 * s)]
    # Posterior border, thicker than the plate, from the neck round the angle.
    border = outline[1:8]
    rim = np.stack([plane_x(border[:, 0], border[:, 1]), border[:, 1], border[:, 0]], axis=1)
    rim_r = np.array([3.3, 3.2, 3.2, 3.4, 3.6, 3.5, 3.2]) * s
    ops.append(Op(capsules(rim, rim_r), rim.min(0) - rim_r.max(), rim.max(0) + rim_r.max(),
                   3.0 * s))
    # Condylar neck: flattened front to back, flaring up into the condyle.
    neck_c = np.array([0.487 * w, -8.0 * a.sv, 0.3 * a.sr])
    neck_semi = np.array([6.5 * a.sw, 9.0 * a.sv, 4.2 * s])
    ops.append(Op(ellipsoid(neck_c, neck_semi), *box_of(neck_c, neck_semi), 2.5 * s))
    # Condyle: wider medio-laterally, its long axis turned so the lateral
    # pole points forward (about 15 degrees), centred on the landmark.
    axes = matrix_from_angle(1, -np.radians(15.0))
    semi = np.array([10.0 * a.sw, 5.5 * s, 5.0 * s])
    condyle = np.array([w / 2, 0.0, 0.0])
    ops.append(Op(ellipsoid(condyle, semi, axes), *box_of(condyle, semi.max()), 2.0 * s))
    return ops


def mandible_ops(a: BoneMeasurements) -> list[Op]:
    """Every primitive of the mandible, in blending order."""
    return [_body_op(a), *_ramus_ops(a), *(t.op(0.6 * a.s) for t in a.lower_teeth)]
