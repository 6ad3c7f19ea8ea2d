"""A family of synthetic subjects: anatomies drawn at random from documented ranges.

The three presets of :mod:`.anatomy` are three points; the fitting code should
also hold on subjects nobody tuned. :func:`random_anatomy` draws every
parameter of an :class:`~.anatomy.Anatomy` uniformly from a (low, high) range
of :data:`RANGES_HUMAN` or :data:`RANGES_CREATURE`, seeded, so a seed names a
subject for good.

The landmarks are not drawn coordinate by coordinate but from a few
anatomical measures (intercondylar width, condyle-to-incisor reach and drop,
small left-right offsets of the condyles, a midline deviation of the chin);
the scalar fields are drawn directly. Each range brackets the presets and the
published adult figures it names.

Creatures are drawn in two steps: a base anatomy from the wider proportion
ranges of :data:`RANGES_CREATURE` (gape, eminence shape, travel ratios), then
a per-axis scale ``(sx, sy, sz)`` from :data:`CREATURE_SCALE`, each in
[1, 3] with at most 2x between any two axes. The scale multiplies the
landmark coordinates and every length by the axis it is measured along
(travels, knee, overjet, hysteresis along Z; side shift and canine width
along X; overbite and centric slide along Y; the translation noise by the
mean scale); angles are not scaled.

A draw is kept only if the anatomy is valid (:class:`~.anatomy.Anatomy`
and :class:`~.tmj.TMJModel` accept it) and its envelope is not degenerate
(every extremal pose moves the chin the right way, and the chin is a locally
one-to-one function of the controls over samples of the feasible set).
Otherwise the next draw of the same generator is tried, up to
:data:`MAX_DRAWS` times. Over seeds 0-299 with the ranges below, 17 of 317
human draws (5 %) and 60 of 360 creature draws (17 %) were rejected, at
most 3 (human) and 4 (creature) draws per seed: all but two for
``lateral_travel_mm - retrusion_mm > protrusion_travel_mm`` (the far lateral
contact position out of reach with the teeth together), two creatures for a
chin that is not locally one-to-one in the controls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from usdjaw.capture.synthetic.anatomy import Anatomy
from usdjaw.errors import InputError

__all__ = [
    "KINDS",
    "RANGES_HUMAN",
    "RANGES_CREATURE",
    "CREATURE_SCALE",
    "CREATURE_ANISOTROPY",
    "MAX_DRAWS",
    "FamilyDraw",
    "draw_anatomy",
    "random_anatomy",
    "landmark_measures",
]

KINDS = ("human", "creature")
MAX_DRAWS = 50

#: Human ranges, (low, high) per parameter; each comment names what it brackets.
RANGES_HUMAN: dict[str, tuple[float, float]] = {
    # --- landmarks (mm, skull space), drawn as measures
    "intercondylar_mm": (90.0, 106.0),  # condyle centres: human_b 93.4, human_a 98; adults ~90-105
    "reach_mm": (86.0, 106.0),  # condyle midpoint to incisors: human_b 90, human_a 101; Bonwill ~100
    "chin_drop_deg": (15.0, 25.0),  # incisors below the condylar horizontal: presets ~20
    "chin_offset_mm": (-1.0, 1.0),  # midline deviation of the incisors: presets 0.1-0.5
    "condyle_mid_x_mm": (-0.5, 0.5),  # condyle midpoint off the skull midline: presets 0.1-0.2
    "condyle_mid_y_mm": (-10.0, -5.0),  # condyle midpoint below the skull origin: presets -6.2, -7.8
    "condyle_mid_z_mm": (-17.0, -11.0),  # condyle midpoint behind the skull origin: presets -12.7, -14.8
    "condyle_height_diff_mm": (-1.0, 1.0),  # left minus right condyle height: presets 0.4-0.6
    "condyle_depth_diff_mm": (-1.0, 1.0),  # left minus right condyle depth: presets 0.3-0.6
    # --- eminence (degrees, mm)
    "eminence_start_deg": (32.0, 52.0),  # human_a 40, human_b 48; sagittal condylar guidance ~30-60
    "eminence_asymmetry_deg": (-8.0, 8.0),  # presets 3-6; left-right guidance differs by a few degrees
    "eminence_end_deg": (5.0, 14.0),  # presets 8, 10: the path flattens to ~10 deg far forward
    "eminence_knee_mm": (3.5, 6.5),  # presets 4.2, 5: the bend near the crest of the eminence
    "eminence_knee_width_mm": (1.5, 2.5),  # presets 1.8, 2
    # --- travel and rotation limits
    "retrusion_mm": (0.4, 1.2),  # presets 0.6, 0.8: retruded contact ~1 mm behind intercuspation
    "protrusion_travel_mm": (6.5, 9.5),  # presets 7, 8.4: condyle travel of a ~9 mm protrusion
    "max_travel_mm": (10.0, 14.0),  # presets 11, 12.2: condylar translation at full opening 10-15
    "hinge_limit_deg": (9.0, 13.0),  # presets 10, 11.5: pure rotation to ~20 mm incisal opening
    "max_opening_deg": (25.0, 33.0),  # presets 27.5, 29.5: widest incisal opening ~40-60 mm
    "lateral_travel_mm": (6.0, 8.0),  # presets 7: lateral excursions ~8-12 mm at the incisors
    # --- side shift (Bennett movement)
    "immediate_side_shift_mm": (0.0, 1.5),  # presets 0.3, 1: published immediate side shift 0-1.5
    "side_shift_onset_mm": (1.2, 2.5),  # presets 1.5, 2: it develops within the first ~2 mm
    "progressive_side_shift_deg": (1.0, 7.0),  # presets 1.8, 5: progressive Bennett angle ~2-8
    # --- tooth guidance
    "overbite_mm": (1.5, 4.5),  # presets 2.5, 3.5: normal overbite 2-4
    "overjet_mm": (1.2, 3.0),  # presets 1.5, 2: normal overjet 2-3
    "centric_slide_mm": (0.2, 0.8),  # presets 0.4, 0.6: RCP-ICP slide under 1 mm
    "canine_guidance_deg": (20.0, 40.0),  # presets 25, 35
    "canine_width_mm": (2.0, 3.5),  # presets 2.5, 3
    # --- hysteresis and measurement noise
    "hysteresis_mm": (0.25, 0.6),  # presets 0.35, 0.45
    "noise_translation_mm": (0.010, 0.020),  # presets 0.012, 0.015: optical marker capture
    "noise_rotation_deg": (0.005, 0.010),  # presets 0.006, 0.008
}

#: Creature base ranges, before :data:`CREATURE_SCALE` (the creature preset is about this base times ~2).
RANGES_CREATURE: dict[str, tuple[float, float]] = {
    **RANGES_HUMAN,
    "reach_mm": (86.0, 115.0),  # longer snouts than humans; creature preset 228 = 105 x 2.2
    "chin_drop_deg": (10.0, 28.0),  # flatter or deeper jaws; creature preset 19
    "eminence_start_deg": (22.0, 52.0),  # shallower guidance allowed; creature preset 30
    "eminence_end_deg": (3.0, 14.0),  # creature preset 5
    "eminence_knee_mm": (3.5, 7.0),  # creature preset 12 / 2.1
    "eminence_knee_width_mm": (1.2, 2.5),  # creature preset 4 / 2.1
    "retrusion_mm": (0.4, 1.5),  # creature preset 1.5 / 2.1
    "protrusion_travel_mm": (5.0, 10.0),  # creature preset 16 / 2.1
    "max_travel_mm": (10.5, 16.0),  # creature preset 26 / 2.1: proportionally more travel
    "hinge_limit_deg": (9.0, 16.0),  # creature preset 12
    "max_opening_deg": (28.0, 45.0),  # wide gape; creature preset 35
    "lateral_travel_mm": (4.0, 9.0),  # creature preset 15 / 2.1
    "overbite_mm": (1.0, 4.0),  # creature preset 6 / 2.1 (y scale)
    "overjet_mm": (1.0, 3.0),  # creature preset 5 / 2.1
    "canine_width_mm": (2.0, 4.0),  # creature preset 7 / 2.1
    "hysteresis_mm": (0.2, 0.6),  # creature preset 0.8 / 2.1
}

CREATURE_SCALE = (1.0, 3.0)  # per-axis scale of a creature (sx, sy, sz): the creature preset is ~1.6-2.3
CREATURE_ANISOTROPY = 2.0  # largest ratio between two axis scales

# Which axis each length is measured along (creature scaling); the other floats are angles.
_AXIS_OF_LENGTH = {
    "eminence_knee_mm": 2,
    "eminence_knee_width_mm": 2,
    "retrusion_mm": 2,
    "protrusion_travel_mm": 2,
    "max_travel_mm": 2,
    "lateral_travel_mm": 2,
    "side_shift_onset_mm": 2,
    "overjet_mm": 2,
    "hysteresis_mm": 2,
    "immediate_side_shift_mm": 0,
    "canine_width_mm": 0,
    "overbite_mm": 1,
    "centric_slide_mm": 1,
}
_LANDMARK_MEASURES = tuple(k for k in RANGES_HUMAN if k.startswith(("intercondylar", "reach", "chin_", "condyle_")))


@dataclass(frozen=True)
class FamilyDraw:
    """One accepted draw of the family.

    Attributes
    ----------
    anatomy : Anatomy
        The anatomy, scaled (creatures).
    kind : {"human", "creature"}
    seed : int
    attempts : int
        Draws it took (1 when the first one was valid).
    parameters : dict of str -> float
        The drawn values of :data:`RANGES_HUMAN` / :data:`RANGES_CREATURE` keys, before scaling.
    scale : tuple of 3 float
        Per-axis scale (1, 1, 1) for humans.
    rejected : tuple of str
        Why each earlier draw was rejected.
    """

    anatomy: Anatomy
    kind: str
    seed: int
    attempts: int
    parameters: dict
    scale: tuple[float, float, float]
    rejected: tuple[str, ...]

    def as_dict(self) -> dict:
        """JSON-ready summary (what ``subject.json`` records under ``family``)."""
        return {
            "kind": self.kind,
            "seed": self.seed,
            "attempts": self.attempts,
            "scale": list(self.scale),
            "parameters": dict(self.parameters),
        }


def ranges_for(kind: str) -> dict[str, tuple[float, float]]:
    """The range table of ``kind`` ("human" or "creature")."""
    if kind == "human":
        return RANGES_HUMAN
    if kind == "creature":
        return RANGES_CREATURE
    raise InputError(f"random subject kind must be one of {', '.join(KINDS)}; got {kind!r}")


def draw_anatomy(seed: int, kind: str = "human") -> FamilyDraw:
    """Draw a valid anatomy of the family (see the module docstring).

    Parameters
    ----------
    seed : int
        Seeds ``np.random.default_rng(seed)``; the same seed gives the same anatomy.
    kind : {"human", "creature"}

    Returns
    -------
    FamilyDraw

    Raises
    ------
    InputError
        On a bad seed or kind, or if :data:`MAX_DRAWS` draws are all invalid.
    """
    ranges = ranges_for(kind)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**63:
        raise InputError(f"random subject: seed must be a whole number from 0 to 2**63 - 1; got {seed!r}")
    seed = int(seed)
    rng = np.random.default_rng(seed)
    rejected: list[str] = []
    for attempt in range(1, MAX_DRAWS + 1):
        # The scale first: a creature's proportions are then not the same quantiles as the human of its seed.
        scale = _draw_scale(rng) if kind == "creature" else (1.0, 1.0, 1.0)
        params = {key: float(rng.uniform(low, high)) for key, (low, high) in ranges.items()}
        name = f"random_{kind}_{seed}"
        try:
            anatomy = _build(name, kind, seed, params, scale)
            _check_envelope(anatomy)
        except (InputError, ValueError, FloatingPointError) as exc:
            rejected.append(str(exc))
            continue
        return FamilyDraw(anatomy, kind, seed, attempt, params, scale, tuple(rejected))
    raise InputError(
        f"random {kind} subject, seed {seed}: no valid anatomy in {MAX_DRAWS} draws (last: {rejected[-1]}); "
        f"try another seed"
    )


def random_anatomy(seed: int, kind: str = "human") -> Anatomy:
    """A valid random anatomy named ``random_<kind>_<seed>``; see :func:`draw_anatomy`."""
    return draw_anatomy(seed, kind).anatomy


def landmark_measures(anatomy: Anatomy) -> dict[str, float]:
    """The landmark measures of :data:`RANGES_HUMAN` read back from an (unscaled) anatomy.

    Returns
    -------
    dict of str -> float
        The ``intercondylar_mm`` ... ``condyle_depth_diff_mm`` keys.
    """
    left, right, chin = (np.asarray(v, dtype=np.float64) for v in (anatomy.condyle_left, anatomy.condyle_right,
                                                                   anatomy.chin))
    mid = 0.5 * (left + right)
    d = chin - mid
    return {
        "intercondylar_mm": float(np.linalg.norm(left - right)),
        "reach_mm": float(np.linalg.norm(d[1:])),
        "chin_drop_deg": float(np.degrees(np.arctan2(-d[1], d[2]))),
        "chin_offset_mm": float(d[0]),
        "condyle_mid_x_mm": float(mid[0]),
        "condyle_mid_y_mm": float(mid[1]),
        "condyle_mid_z_mm": float(mid[2]),
        "condyle_height_diff_mm": float(left[1] - right[1]),
        "condyle_depth_diff_mm": float(left[2] - right[2]),
    }


# ---------------------------------------------------------------------- internals
def _draw_scale(rng: np.random.Generator) -> tuple[float, float, float]:
    low, high = CREATURE_SCALE
    for _ in range(MAX_DRAWS):
        s = rng.uniform(low, high, 3)
        if s.max() <= CREATURE_ANISOTROPY * s.min():
            return (float(s[0]), float(s[1]), float(s[2]))
    # About 3 draws in 5 pass, so this is ~1e-20 likely; never silently fall back to a human scale.
    raise InputError(f"random creature: no per-axis scale within {CREATURE_ANISOTROPY:g}x anisotropy in "
                     f"{MAX_DRAWS} draws; try another seed")


def _build(name: str, kind: str, seed: int, p: dict[str, float], scale: tuple[float, float, float]) -> Anatomy:
    """The anatomy of drawn parameters ``p`` (unscaled) at per-axis ``scale``."""
    half_w = 0.5 * math.sqrt(
        p["intercondylar_mm"] ** 2 - p["condyle_height_diff_mm"] ** 2 - p["condyle_depth_diff_mm"] ** 2
    )
    mid = np.array([p["condyle_mid_x_mm"], p["condyle_mid_y_mm"], p["condyle_mid_z_mm"]])
    half = np.array([half_w, 0.5 * p["condyle_height_diff_mm"], 0.5 * p["condyle_depth_diff_mm"]])
    drop = math.radians(p["chin_drop_deg"])
    chin = mid + np.array([p["chin_offset_mm"], -p["reach_mm"] * math.sin(drop), p["reach_mm"] * math.cos(drop)])
    s = np.asarray(scale)
    scalars = {}
    for f in fields(Anatomy):
        if f.type != "float":
            continue
        value = p[f.name]
        if f.name in _AXIS_OF_LENGTH:
            value *= float(s[_AXIS_OF_LENGTH[f.name]])
        elif f.name == "noise_translation_mm":
            value *= float(np.mean(s))
        scalars[f.name] = round(value, 6)

    def point(v: np.ndarray) -> tuple[float, float, float]:
        return tuple(round(float(c), 6) for c in v * s)

    scale_note = "" if kind == "human" else f", scaled {scale[0]:.2f} x {scale[1]:.2f} x {scale[2]:.2f} (x, y, z)"
    return Anatomy(
        name=name,
        description=f"random {kind} of the synthetic family, seed {seed}{scale_note}",
        condyle_left=point(mid + half),
        condyle_right=point(mid - half),
        chin=point(chin),
        **scalars,
    )


def _check_envelope(anatomy: Anatomy) -> None:
    """Raise InputError if the TMJ model rejects ``anatomy`` or its envelope is degenerate."""
    from usdjaw.capture.synthetic.tmj import TMJModel  # tmj imports anatomy; keep this module light

    model = TMJModel(anatomy)
    lm = model.landmarks()
    poses = model.extremal_poses()
    chin = {k: pose[:3, :3] @ lm.chin + pose[:3, 3] - lm.chin for k, pose in poses.items()}
    if not all(np.all(np.isfinite(v)) for v in chin.values()):
        raise InputError(f"{anatomy.name}: an extremal pose is not finite")
    if not (chin["front"][2] > 1.0 and chin["left"][0] > 1.0 and chin["right"][0] < -1.0
            and chin["down"][1] < -10.0 and chin["back"][2] < 0.0):
        raise InputError(f"{anatomy.name}: degenerate envelope (an extremal pose does not move the chin outward)")
    controls = model.sample_controls(256, np.random.default_rng(0))
    eps = 1e-6

    def chin_of(c: np.ndarray) -> np.ndarray:
        p = model.poses(c)
        return p[:, :3, :3] @ lm.chin + p[:, :3, 3]

    jac = np.stack([(chin_of(controls + eps * e) - chin_of(controls - eps * e)) / (2 * eps) for e in np.eye(3)], -1)
    det = np.linalg.det(jac)
    if not (np.all(det < 0) or np.all(det > 0)) or np.linalg.svd(jac, compute_uv=False)[:, -1].min() <= 0.3:
        raise InputError(f"{anatomy.name}: degenerate envelope (the chin is not locally 1:1 in the controls)")
