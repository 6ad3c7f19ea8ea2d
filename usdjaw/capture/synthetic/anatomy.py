"""Anatomical parameters of the synthetic subjects.

An :class:`Anatomy` holds everything :class:`~usdjaw.capture.synthetic.tmj.TMJModel`
needs: the neutral landmarks (skull space, millimetres, +Y up, +Z forward,
+X to the subject's left) and the kinematic parameters of the two
temporomandibular joints, the ligament limits and the tooth guidance.
Angles are in degrees here (they are read and tuned by people); the model
converts them once.

The presets are two adult humans of clearly different build and one fantasy
creature with a long jaw and a wide gape. Their measured figures (widest
opening, protrusion, Bennett angle, ...) are asserted in
``tests/test_synthetic_tmj.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from usdjaw.errors import InputError

__all__ = ["Anatomy", "PRESETS", "DEFAULT_SUBJECT", "RANDOM_SUBJECT", "get_anatomy"]


@dataclass(frozen=True)
class Anatomy:
    """Landmarks and kinematic parameters of one synthetic subject.

    Attributes
    ----------
    name, description : str
        Preset key and a one-line human description.
    condyle_left, condyle_right : tuple of 3 float
        Neutral condyle centres (mm, skull space); the left one is on the +X side.
    chin : tuple of 3 float
        Reference point p: front of the mandible at the lower incisors (mm).
    eminence_start_deg : float
        Mean (left, right) slope of the condyle paths on the articular
        eminences at the neutral position, to the occlusal (XZ) plane; the
        paths go forward and down.
    eminence_asymmetry_deg : float
        Right start slope minus left start slope; each side is
        ``eminence_start_deg`` -/+ half of it (left/right).
    eminence_end_deg : float
        Slope the path flattens to far along the eminence.
    eminence_knee_mm, eminence_knee_width_mm : float
        Forward travel where the slope is halfway between the two, and the
        width of that bend (the slope is sigmoid in the travel).
    retrusion_mm : float
        Condyle travel behind neutral at the retruded contact position (P).
    protrusion_travel_mm : float
        Forward condyle travel allowed with the mouth closed (the
        stylomandibular limit); it relaxes linearly with opening.
    max_travel_mm : float
        Forward condyle travel at the widest opening (point B).
    hinge_limit_deg : float
        Pure-rotation opening on the retruded hinge axis (P to Q). Beyond it the
        temporomandibular ligament forces the condyles forward.
    max_opening_deg : float
        Rotation about the intercondylar axis at the widest opening (B).
    lateral_travel_mm : float
        Largest lead of the orbiting condyle over the working one, reached
        with the working condyle retruded (the far lateral contact position).
    immediate_side_shift_mm : float
        Bodily shift of the mandible toward the working side that develops over
        the first ``side_shift_onset_mm`` of orbiting-condyle lead.
    side_shift_onset_mm : float
        Orbiting-condyle lead over which the immediate side shift develops.
    progressive_side_shift_deg : float
        Further side shift per unit lead (as an angle) after the immediate one.
    overbite_mm, overjet_mm : float
        Incisal guidance: the incisors drop by ``overbite_mm`` when protruding,
        most of it within ``overjet_mm`` of forward chin motion.
    centric_slide_mm : float
        Drop of the incisors sliding from the intercuspal (neutral) position
        back to the retruded contact position.
    canine_guidance_deg, canine_width_mm : float
        Lateral guidance: the incisors drop ever more steeply with lateral chin
        motion, approaching ``canine_guidance_deg`` beyond ``canine_width_mm``.
    hysteresis_mm : float
        Peak difference of condyle travel between opening and closing along the
        same commanded path (the condyle-disc complex lags when opening).
    noise_translation_mm, noise_rotation_deg : float
        Standard deviation per axis of the measurement noise of the captured
        corpus (translation, and rotation about the mandible's centre).
    """

    name: str
    description: str
    condyle_left: tuple[float, float, float]
    condyle_right: tuple[float, float, float]
    chin: tuple[float, float, float]
    eminence_start_deg: float
    eminence_asymmetry_deg: float
    eminence_end_deg: float
    eminence_knee_mm: float
    eminence_knee_width_mm: float
    retrusion_mm: float
    protrusion_travel_mm: float
    max_travel_mm: float
    hinge_limit_deg: float
    max_opening_deg: float
    lateral_travel_mm: float
    immediate_side_shift_mm: float
    side_shift_onset_mm: float
    progressive_side_shift_deg: float
    overbite_mm: float
    overjet_mm: float
    centric_slide_mm: float
    canine_guidance_deg: float
    canine_width_mm: float
    hysteresis_mm: float
    noise_translation_mm: float
    noise_rotation_deg: float

    def __post_init__(self) -> None:
        for key in ("condyle_left", "condyle_right", "chin"):
            value = getattr(self, key)
            if len(value) != 3 or not all(_is_number(c) for c in value):
                raise InputError(f"Anatomy {self.name!r}: {key} must be 3 finite numbers (mm); got {value!r}")
        for f in fields(self):
            value = getattr(self, f.name)
            signed = f.name == "eminence_asymmetry_deg"  # either side may be the steeper one
            if f.type == "float" and not (_is_number(value) and (signed or value >= 0.0)):
                raise InputError(f"Anatomy {self.name!r}: {f.name} must be a finite number >= 0; got {value!r}")
        if self.condyle_left[0] <= self.condyle_right[0]:
            raise InputError(f"Anatomy {self.name!r}: condyle_left must lie on the +X side of condyle_right")
        half = 0.5 * abs(self.eminence_asymmetry_deg)
        if not 0.0 < self.eminence_end_deg <= self.eminence_start_deg - half <= self.eminence_start_deg + half < 80.0:
            raise InputError(
                f"Anatomy {self.name!r}: need 0 < eminence_end_deg <= eminence_start_deg -/+ "
                f"eminence_asymmetry_deg / 2 < 80; got {self.eminence_end_deg}, {self.eminence_start_deg}, "
                f"{self.eminence_asymmetry_deg}"
            )
        if not self.lateral_travel_mm - self.retrusion_mm <= self.protrusion_travel_mm < self.max_travel_mm:
            raise InputError(
                f"Anatomy {self.name!r}: need lateral_travel_mm - retrusion_mm <= protrusion_travel_mm "
                f"< max_travel_mm (the far lateral contact position must be reachable with the teeth together)"
            )
        if not 0.0 < self.hinge_limit_deg < self.max_opening_deg < 90.0:
            raise InputError(f"Anatomy {self.name!r}: need 0 < hinge_limit_deg < max_opening_deg < 90")
        for key in ("eminence_knee_width_mm", "retrusion_mm", "side_shift_onset_mm", "overjet_mm", "canine_width_mm"):
            if getattr(self, key) <= 0.0:
                raise InputError(f"Anatomy {self.name!r}: {key} must be > 0")


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


PRESETS: dict[str, Anatomy] = {
    "human_a": Anatomy(
        name="human_a",
        description="adult, average build: 98 mm intercondylar, 100 mm condyle to incisors, ~50 mm opening",
        condyle_left=(49.2, -7.5, -14.6),
        condyle_right=(-48.8, -8.1, -15.0),
        chin=(0.3, -41.5, 80.0),
        eminence_start_deg=40.0,
        eminence_asymmetry_deg=6.0,
        eminence_end_deg=8.0,
        eminence_knee_mm=5.0,
        eminence_knee_width_mm=2.0,
        retrusion_mm=0.8,
        protrusion_travel_mm=8.4,
        max_travel_mm=12.2,
        hinge_limit_deg=11.5,
        max_opening_deg=29.5,
        lateral_travel_mm=7.0,
        immediate_side_shift_mm=1.0,
        side_shift_onset_mm=2.0,
        progressive_side_shift_deg=1.8,
        overbite_mm=2.5,
        overjet_mm=2.0,
        centric_slide_mm=0.6,
        canine_guidance_deg=25.0,
        canine_width_mm=3.0,
        hysteresis_mm=0.45,
        noise_translation_mm=0.015,
        noise_rotation_deg=0.008,
    ),
    "human_b": Anatomy(
        name="human_b",
        description="adult, small narrow build: steep eminence, deep bite, ~45 mm opening",
        condyle_left=(46.8, -6.0, -12.5),
        condyle_right=(-46.6, -6.4, -12.8),
        chin=(0.1, -37.0, 72.0),
        eminence_start_deg=48.0,
        eminence_asymmetry_deg=4.0,
        eminence_end_deg=10.0,
        eminence_knee_mm=4.2,
        eminence_knee_width_mm=1.8,
        retrusion_mm=0.6,
        protrusion_travel_mm=7.0,
        max_travel_mm=11.0,
        hinge_limit_deg=10.0,
        max_opening_deg=27.5,
        lateral_travel_mm=7.0,
        immediate_side_shift_mm=0.3,
        side_shift_onset_mm=1.5,
        progressive_side_shift_deg=5.0,
        overbite_mm=3.5,
        overjet_mm=1.5,
        centric_slide_mm=0.4,
        canine_guidance_deg=35.0,
        canine_width_mm=2.5,
        hysteresis_mm=0.35,
        noise_translation_mm=0.012,
        noise_rotation_deg=0.006,
    ),
    "creature": Anatomy(
        name="creature",
        description="fantasy creature: long snout-like jaw (~230 mm), wide gape (>120 mm)",
        condyle_left=(80.5, -20.0, -40.0),
        condyle_right=(-79.5, -20.4, -40.6),
        chin=(0.5, -95.0, 175.0),
        eminence_start_deg=30.0,
        eminence_asymmetry_deg=3.0,
        eminence_end_deg=5.0,
        eminence_knee_mm=12.0,
        eminence_knee_width_mm=4.0,
        retrusion_mm=1.5,
        protrusion_travel_mm=16.0,
        max_travel_mm=26.0,
        hinge_limit_deg=12.0,
        max_opening_deg=35.0,
        lateral_travel_mm=15.0,
        immediate_side_shift_mm=1.5,
        side_shift_onset_mm=4.0,
        progressive_side_shift_deg=4.0,
        overbite_mm=6.0,
        overjet_mm=5.0,
        centric_slide_mm=1.0,
        canine_guidance_deg=30.0,
        canine_width_mm=7.0,
        hysteresis_mm=0.8,
        noise_translation_mm=0.03,
        noise_rotation_deg=0.01,
    ),
}

DEFAULT_SUBJECT = "human_a"


RANDOM_SUBJECT = "random"  #: the name that draws an anatomy of the family (:mod:`.family`) instead of a preset


def get_anatomy(name: str, seed: int | None = None, kind: str | None = None) -> Anatomy:
    """Return the preset called ``name``, or a random anatomy of the family for ``"random"``.

    Parameters
    ----------
    name : str
        A key of :data:`PRESETS`, or ``"random"``.
    seed : int, optional
        Only with ``"random"`` (required there): seeds the draw (:func:`.family.random_anatomy`).
    kind : {"human", "creature"}, optional
        Only with ``"random"``; default ``"human"``.

    Raises
    ------
    InputError
        If ``name`` is neither a preset nor ``"random"`` (the message lists the valid names), if
        ``seed`` is missing for ``"random"``, or if ``seed`` / ``kind`` is given with a preset.
    """
    if name == RANDOM_SUBJECT:
        if seed is None:
            raise InputError("synthetic subject 'random' needs a seed (get_anatomy('random', seed=N))")
        from usdjaw.capture.synthetic.family import random_anatomy  # family builds on this module

        return random_anatomy(seed, "human" if kind is None else kind)
    try:
        anatomy = PRESETS[name]
    except (KeyError, TypeError):
        raise InputError(
            f"unknown synthetic subject {name!r}; choose one of {', '.join(sorted(PRESETS))} or {RANDOM_SUBJECT}"
        ) from None
    if seed is not None or kind is not None:
        raise InputError(
            f"synthetic subject {name!r} is a preset: seed and kind only apply to subject {RANDOM_SUBJECT!r}"
        )
    return anatomy
