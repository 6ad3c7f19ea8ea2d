"""Procedural mandible and skull meshes for the synthetic subject.

The synthetic subject (docs/design-notes.md#synthetic-subject) needs bone meshes that look like a
mandible and a skull, built from nothing but the three neutral landmarks of
section 4: the two condyle centres and the reference point ``chin`` (the
labial foot of the lower incisor crowns). Every measurement is derived from
those landmarks, so the same code gives a human jaw (intercondylar distance
~100 mm, condyle-to-chin ~100 mm) and a long creature jaw.

How the meshes are made
-----------------------
Each bone is an implicit surface: a field that is negative inside, built as a
smooth union (polynomial smooth-min) of anatomical primitives -- ellipsoids,
capsules, rounded boxes for the teeth, a side-view outline extruded into the
ramus plate, and generalised cylinders whose cross-section varies along the
horizontal dental arch (mandibular body, maxilla). The field is sampled on a
grid (uniform for the mandible; for the skull fine around the teeth and face,
coarser on the braincase), polygonised by scikit-image's marching cubes
(in grid-index units, then mapped onto the non-uniform axes), and lightly
Taubin-smoothed. The default steps keep the mandible near 5,500 vertices and
the skull under 15,000 at any jaw size: the rig's error metric averages over
the mandible's vertices in every frame.

The anatomy is modelled in a *jaw frame*: origin halfway between the
condyles, +x towards the left condyle, +y skull-up made orthogonal to x,
+z = x cross y (forward). The model is mirror-symmetric in that frame, so the
field is evaluated on the x >= 0 half only and mirrored. A chin that sits off
the mid-plane is honoured by a shear ``x += shear * z`` applied to the final
vertices (condyles stay fixed, the chin lands exactly on its landmark).

Reference numbers in comments are adult human values in millimetres for the
reference jaw (intercondylar distance 100, chin 77 mm ahead of and 40 mm
below the condyle midpoint); the code scales them with the landmarks.
"""

from __future__ import annotations

import numpy as np
import trimesh

from usdjaw.capture.synthetic.bone_anatomy import BoneFrame, BoneMeasurements
from usdjaw.capture.synthetic.bone_fields import polygonize
from usdjaw.capture.synthetic.mandible import mandible_ops
from usdjaw.capture.synthetic.skull import skull_focus, skull_ops
from usdjaw.errors import InputError

__all__ = ["mandible_mesh", "skull_mesh"]


# ---------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------


def _step_scale(a: BoneMeasurements) -> float:
    """Grid-step scale that keeps vertex counts roughly constant across jaws.

    Surface area grows like length x (width + height); the step grows with
    its square root.
    """
    return float(np.sqrt(a.sl * (a.sw + a.sv) / 2.0))


def _checked_resolution(resolution: float | None) -> float | None:
    if resolution is None:
        return None
    value = float(resolution)
    if not np.isfinite(value) or value <= 0.0:
        raise InputError(f"resolution must be a positive grid step in mm, got {resolution!r}")
    return value


def mandible_mesh(condyle_left, condyle_right, chin, *,
                  resolution: float | None = None) -> trimesh.Trimesh:
    """Procedural mandible for a jaw given by its three neutral landmarks.

    Condyles (ellipsoidal, centred on the landmarks) on their necks, rami
    with coronoid processes and gonial angles, a body following a U-shaped
    arch to the symphysis and chin, and a row of lower teeth whose incisors
    rise from the reference point.

    Parameters
    ----------
    condyle_left, condyle_right : array_like
        (3,) condyle centres, skull space mm (+X is the subject's left).
    chin : array_like
        (3,) the reference point p: labial foot of the lower incisor crowns.
    resolution : float, optional
        Marching-cubes grid step in mm. By default about 2.4 mm for a human
        jaw, scaled with the jaw so any jaw gets some 5,000-6,000 vertices.

    Returns
    -------
    trimesh.Trimesh
        Closed, 2-manifold, outward-wound mesh; float64 vertices (V, 3) in
        skull space mm at the neutral pose. Deterministic.

    Raises
    ------
    LandmarkError
        If the landmarks are degenerate (see the jaw frame).
    InputError
        If ``resolution`` is not a positive number or is too fine.
    """
    frame = BoneFrame.from_landmarks(condyle_left, condyle_right, chin)
    anatomy = BoneMeasurements(frame)
    step = _checked_resolution(resolution) or 2.4 * _step_scale(anatomy)
    return polygonize(mandible_ops(anatomy), frame, step)


def skull_mesh(condyle_left, condyle_right, chin, *,
               resolution: float | None = None) -> trimesh.Trimesh:
    """Procedural skull matching :func:`mandible_mesh` for the same landmarks.

    Braincase, face with orbits and nasal opening, cheek bones and
    zygomatic arches, temporal bones with glenoid fossae, articular
    eminences and mastoids, and an upper dental arch in occlusion with the
    lower one (upper incisors in front of and overlapping the lower ones).
    The mandible, grown by a joint-space gap of about 1 mm, is carved out,
    so the two bones never interpenetrate at the neutral pose.

    Parameters
    ----------
    condyle_left, condyle_right, chin : array_like
        (3,) neutral landmarks, skull space mm, as for :func:`mandible_mesh`.
    resolution : float, optional
        Grid step in mm around the teeth and the face; the braincase uses
        1.8 times that. By default about 2.3 mm for a human, scaled with the
        jaw (some 7,000-15,000 vertices).

    Returns
    -------
    trimesh.Trimesh
        Closed, 2-manifold, outward-wound mesh; float64 vertices (V, 3) in
        skull space mm. Deterministic.

    Raises
    ------
    LandmarkError
        If the landmarks are degenerate.
    InputError
        If ``resolution`` is not a positive number or is too fine.
    """
    frame = BoneFrame.from_landmarks(condyle_left, condyle_right, chin)
    anatomy = BoneMeasurements(frame)
    fine = _checked_resolution(resolution) or 2.3 * _step_scale(anatomy)
    return polygonize(skull_ops(anatomy), frame, fine, 1.8 * fine, skull_focus(anatomy))
