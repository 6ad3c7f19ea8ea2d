"""The blending operations of the synthetic skull: snout with the upper teeth,
cranium, temporal fossae around the condyles, and the grid focus.
"""

from __future__ import annotations

import numpy as np

from usdjaw.capture.synthetic.bone_anatomy import BoneMeasurements
from usdjaw.capture.synthetic.bone_arch import profile
from usdjaw.capture.synthetic.bone_fields import (
    Op,
    bounds,
    box_of,
    capsules,
    ellipsoid,
    evaluate,
    polygon_sdf,
    smax,
)
from usdjaw.capture.synthetic.mandible import mandible_ops

__all__ = ["skull_focus", "skull_ops"]


# ---------------------------------------------------------------------------
# The skull
# ---------------------------------------------------------------------------


def _snout_ops(a: BoneMeasurements) -> list[Op]:
    """Maxilla and nose: a block over the upper arch, and the alveolar ridge.

    In top view the block is the upper arch's outline closed behind the
    tuberosities; it rises from the palate to a top that climbs from the
    snout tip to the nasion (flat for a human face, sloping for a long
    snout). The alveolar ridge hangs below the palate along the arch and
    holds the upper teeth, which leaves the palate vaulted between them.
    """
    s, sb = a.s, a.sb
    arch, u_end = a.upper_arch, a.u_upper_end
    rim_out = profile([0, 0.3 * a.u_retro, u_end, 1], [5.5 * s, 6.5 * s, 8.0 * s, 8.0 * s])
    rim = arch.offset(rim_out)
    keep = np.abs(rim.u) <= u_end
    # Behind the tuberosities the block runs back into the mid-face, however
    # short the tooth row, so snout and braincase always join.
    z_back = min(float(rim.xz[keep][:, 1].min()) - 3.0 * s, 65.0 * sb)
    outline = np.concatenate([rim.xz[keep], [[rim.xz[keep][-1, 0], z_back],
                                             [rim.xz[keep][0, 0], z_back]]])
    z_front = float(outline[:, 1].max())
    y_palate = float(a.y_upper_crest(np.array(0.0))) + 5.0 * s
    y_nasion, z_nasion = max(40.0 * sb, y_palate + 30.0 * s), 72.0 * sb
    snout = max(z_front - z_nasion, 1.0)
    y_tip = max(y_nasion - 0.3 * snout, y_palate + 18.0 * s)
    nose_round = 15.0 * s
    half_width = float(outline[:, 0].max())

    def y_top(X, Z):
        top = y_nasion + (y_tip - y_nasion) * np.clip((Z - z_nasion) / snout, 0.0, 1.0)
        # Round the top off over the tip, and dome it across.
        top = top - 0.5 * np.maximum(Z - z_front + nose_round, 0.0) ** 2 / nose_round
        return top - 0.25 * (top - y_palate) * (X / half_width) ** 2

    def block(X, Y, Z):
        top = y_top(X, Z)
        # The sides lean in as they rise: a broad maxilla, a narrow nasal
        # bridge between the orbits.
        rise = np.clip((Y - y_palate) / (top - y_palate), 0.0, 1.0)
        d = polygon_sdf(X / (1.0 - 0.45 * rise), Z, outline) * (1.0 - 0.45 * rise)
        return smax(smax(d, y_palate - Y, 3.0 * s), Y - top, 6.0 * s)

    lo = np.array([outline[:, 0].min(), y_palate, z_back])
    hi = np.array([outline[:, 0].max(), max(y_nasion, y_tip), z_front])
    ops = [Op(block, lo, hi, 0.0, mirrored=False)]

    ridge_half = profile([0, 0.3 * a.u_retro, u_end, 1], [4.5 * s, 5.0 * s, 6.0 * s, 6.0 * s])
    arc_end = float(arch.u_to_arc(u_end))

    def ridge(X, Y, Z):
        u, n = arch.project(X, Z)
        yb = a.y_upper_crest(u) - 1.0 * s
        side = np.abs(n) - ridge_half(u)
        beyond = (arch.u_to_arc(np.abs(u)) - arc_end - 2.0 * s)  # round off behind the molars
        d = smax(smax(side, yb - Y, 2.5 * s), Y - y_palate - 4.0 * s, 2.0 * s)
        return smax(d, beyond, 4.0 * s)

    ops.append(Op(ridge, np.array([outline[:, 0].min(), y_palate - 20 * s, z_back]),
                   np.array([outline[:, 0].max(), y_palate + 6 * s, z_front]), 3.0 * s,
                   mirrored=False))
    y_front = float(y_top(np.array(0.0), np.array(z_front)))
    nasal_h = 0.3 * (y_front - y_palate)
    nasal_c = np.array([0.0, y_palate + 0.45 * (y_front - y_palate), z_front - 1.0 * s])
    nasal_semi = np.array([0.1 * a.w, nasal_h, 10.0 * s])
    ops.append(Op(ellipsoid(nasal_c, nasal_semi), *box_of(nasal_c, nasal_semi), 2.0 * s,
                   subtract=True, mirrored=False))
    return ops


def _cranium_ops(a: BoneMeasurements) -> list[Op]:
    """Braincase, mid-face, cheek bones, zygomatic arches, orbits, brows."""
    s, sb, w = a.s, a.sb, a.w
    vault_c, vault_semi = np.array([0.0, 46.0, -16.0]) * sb, np.array([68.0, 70.0, 92.0]) * sb
    vault = ellipsoid(vault_c, vault_semi)
    floor_y = 4.0 * s

    def braincase(X, Y, Z):
        # The skull base: cut just above the condyles, lowest in the
        # mid-line and dropping towards the back where the occiput curls under.
        floor = floor_y + 0.25 * np.minimum(Z, 0.0) + 0.004 * X**2 / sb
        return smax(vault(X, Y, Z), floor - Y, 8.0 * s)

    ops = [Op(braincase, *box_of(vault_c, vault_semi), 0.0, mirrored=False)]
    face_c, face_semi = np.array([0.0, 16.0 * sb, 33.0 * sb]), np.array([0.5 * w, 30 * sb, 45 * sb])
    ops.append(Op(ellipsoid(face_c, face_semi), *box_of(face_c, face_semi), 8.0 * s,
                   mirrored=False))
    z_cheek = 56.0 * sb
    cheek_c = np.array([0.48 * w, 8.0 * sb, z_cheek])
    cheek_semi = np.array([9 * a.sw, 12 * sb, 10 * sb])
    ops.append(Op(ellipsoid(cheek_c, cheek_semi), *box_of(cheek_c, cheek_semi), 5.0 * s))
    # Zygomatic arch: from the root above the articular eminence, outside
    # the coronoid process, forward to the cheek bone; two stacked rods
    # give its flat, tall section.
    for dy in (0.0, 3.0 * s):
        arch = np.array([[0.56 * w, 6.0 * s + dy, 2.0 * s], [0.66 * w, 5.0 * s + dy, 18.0 * s],
                         [0.6 * w, 6.0 * s + dy, z_cheek]])
        r = np.array([3.2, 2.8, 3.5]) * s
        ops.append(Op(capsules(arch, r), arch.min(0) - r.max(), arch.max(0) + r.max(), 3.0 * s))
    orbit_c = np.array([0.31 * w, 25.0 * sb, 62.0 * sb])
    orbit_semi = np.array([18.0, 16.5, 20.0]) * sb
    # Orbital margin: a ring round each opening, its lateral side set back,
    # thick above (the brow ridge).
    angle = np.linspace(0.0, 2.0 * np.pi, 17)
    ring = np.stack([orbit_c[0] + 19.0 * sb * np.cos(angle),
                     orbit_c[1] + 17.5 * sb * np.sin(angle),
                     (68.0 - 7.0 * np.cos(angle)) * sb], axis=1)
    ring_r = (2.6 + 1.6 * np.maximum(np.sin(angle), 0.0)) * sb
    ops.append(Op(capsules(ring, ring_r), ring.min(0) - ring_r.max(), ring.max(0) + ring_r.max(),
                   5.0 * s))
    glabella = np.array([[0.0, 41.0 * sb, 79.0 * sb], [0.12 * w, 41.0 * sb, 77.0 * sb]])
    ops.append(Op(capsules(glabella, np.array([5.0, 4.5]) * sb), glabella.min(0) - 5 * sb,
                   glabella.max(0) + 5 * sb, 5.0 * s))
    ops.append(Op(ellipsoid(orbit_c, orbit_semi), *box_of(orbit_c, orbit_semi), 2.0 * s,
                   subtract=True))
    return ops


def _temporal_ops(a: BoneMeasurements) -> list[Op]:
    """Temporal bone around each joint: fossa roof, eminence, mastoid, ear."""
    s, w = a.s, a.w

    def blob(center, semi, blend):
        center, semi = np.asarray(center, float), np.asarray(semi, float)
        return Op(ellipsoid(center, semi), *box_of(center, semi), blend)

    ops = [
        blob([0.55 * w, 11.0 * s, -6.0 * s], [13.0 * a.sw, 9.0 * s, 18.0 * s], 6.0 * s),
        # Articular eminence: the ridge in front of the fossa the condyle
        # slides down when the mouth opens.
        blob([0.5 * w, 1.5 * s, 10.5 * s], [11.0 * a.sw, 5.0 * s, 6.0 * s], 4.0 * s),
        blob([0.52 * w, 2.5 * s, -7.5 * s], [8.0 * a.sw, 5.0 * s, 3.0 * s], 3.0 * s),  # postglenoid
        blob([0.5 * w, -6.0 * s, -22.0 * s], [7.0 * a.sw, 12.0 * s, 8.0 * s], 5.0 * s),  # mastoid
    ]
    ear = np.array([[0.56 * w, 6.0 * s, -15.0 * s], [0.75 * w, 6.0 * s, -15.0 * s]])
    ops.append(Op(capsules(ear, np.array([3.5, 3.5]) * s), ear.min(0) - 4 * s,
                   ear.max(0) + 4 * s, 1.5 * s, subtract=True))
    base = np.array([[0.0, 3.0 * s, -35.0 * a.sb], [0.0, 3.0 * s, 15.0 * a.sb]])
    ops.append(Op(capsules(base, np.array([9.0, 7.0]) * s), base.min(0) - 9 * s,
                   base.max(0) + 9 * s, 6.0 * s, mirrored=False))
    return ops


def skull_ops(a: BoneMeasurements) -> list[Op]:
    """Every primitive of the skull, ending with the mandible carved out.

    Carving the mandible, grown by a joint-space gap, out of the skull makes
    the glenoid fossae fit the condyles and guarantees the two bones do not
    interpenetrate at the neutral pose.
    """
    bone = [*_cranium_ops(a), *_temporal_ops(a), *_snout_ops(a)]
    teeth = [t.op(0.6 * a.s) for t in a.upper_teeth]
    mandible = mandible_ops(a)
    lo, hi = bounds(mandible)
    gap = 1.0 * a.s

    def jaw(X, Y, Z):
        return evaluate(mandible, X[:, 0, 0], Y[0, :, 0], Z[0, 0, :]) - gap

    # Carve orbits, nose and ears only after every bump is in place.
    return [*(op for op in bone if not op.subtract), *teeth, *(op for op in bone if op.subtract),
            Op(jaw, lo, hi, 0.0, subtract=True, mirrored=False)]


def skull_focus(a: BoneMeasurements) -> tuple[np.ndarray, np.ndarray]:
    """Jaw-frame box (lo, hi) of the upper teeth and the face in front of
    the molars: the skull's fine grid goes there, the braincase is coarse."""
    s = a.s
    lo = np.array([0.0, min(t.tip[1] for t in a.lower_teeth) - 3.0 * s, a.z_retro - 12.0 * s])
    hi = np.array([0.45 * a.w, max(t.center[1] for t in a.upper_teeth) + 6.0 * s,
                   a.cz + 20.0 * s])
    return lo, hi
