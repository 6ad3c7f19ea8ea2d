"""Behaviour outside the empirical rig's assumptions, added to a synthetic subject (docs/design-notes.md#realism).

The joint model of :mod:`.tmj` has exactly three degrees of freedom, so its
poses lie on a 3-D manifold and a function of the chin point can reproduce
them exactly. Real jaws do not: these behaviours, each switchable in
:class:`Realism`, break that assumption the way a real capture would.

* **Hysteresis off the manifold** (``hysteresis_mm``): at the same chin
  point the condyles sit higher when the jaw closes than when it opens. The
  pose is turned about the posed chin point, about the posed intercondylar
  axis, so the chin does not move and the condyle midpoint moves by
  ``closing * taper * hysteresis_mm / 2`` across the chin-condyle lever:
  opening and closing through the same chin point differ by up to
  ``hysteresis_mm`` at the condyles. ``closing`` is the motion's direction
  signal and ``taper`` the tmj model's border taper (zero on every border),
  so both are continuous and the envelope of chin points is unchanged.
* **Condylar seating / joint play** (``seating_mm``): a fourth degree of
  freedom the chin does not see. Two slow random processes (unit-variance
  Ornstein-Uhlenbeck, correlation time ``seating_seconds``, squashed by tanh
  so they stay within +-1) turn the pose about the chin: one about the
  intercondylar axis (both condyles up or down by up to ``seating_mm``), one
  about the chin-condyle lever (one condyle up, the other down, by up to
  half of it).
* **Measurement noise** (``noise_mm``): the rigid per-frame noise of
  :func:`.motion.add_measurement_noise`, at ``noise_mm`` per axis and
  ``noise_mm / reach`` rad of rotation, instead of the anatomy's own figures.
* **Capture glitches** (``glitch_fraction`` of the corpus frames, isolated,
  at least 5 frames apart and not within 5 frames of either end): each
  moves the landmarks (chin, condyles) by ``glitch_mm`` at most. A share
  ``swap_share`` are whole-bone swaps: the skull's and the mandible's markers
  are exchanged, so the measured pose ``S^-1 J_world`` becomes ``J^-1``
  (only frames where that moves the landmarks within ``glitch_mm`` are
  chosen); the others are jumps of the mandible's pose (a random rigid
  motion about the mandible centre, scaled to a drawn size).

Hysteresis and seating change the truth (``corpus_gt.npz``, ``test_gt.npz``);
noise and glitches only what the capture measured (``corpus.npz``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from usdjaw.capture.synthetic.motion import FPS
from usdjaw.capture.synthetic.tmj import TMJModel
from usdjaw.errors import InputError
from usdjaw.solve.rotations import matrix_from_compact_axis_angle
from usdjaw.solve.transforms import invert_rigid, transform_points

__all__ = ["Realism", "REALISM_ON", "REALISM_OFF", "off_manifold_turns", "apply_turns", "seating_process",
           "add_glitches", "glitch_size"]

_EDGE = 5  # frames at either end of the corpus that never glitch (and the least spacing of two glitches)


@dataclass(frozen=True)
class Realism:
    """Levels of the behaviours outside the rig's assumptions (module docstring); zero switches one off.

    Attributes
    ----------
    hysteresis_mm : float
        Largest condyle gap (mm) between opening and closing through the same chin point.
    seating_mm : float
        Largest seating displacement of the condyles (mm) at a fixed chin point.
    seating_seconds : float
        Correlation time of the seating processes (s).
    glitch_fraction : float
        Share of the corpus frames that are capture glitches, at most 0.05.
    glitch_mm : (float, float)
        Range of a glitch's largest landmark displacement (mm).
    swap_share : float
        Share of the glitches that are whole-bone swaps.
    noise_mm : float or None
        Measurement noise per axis (mm); None keeps the anatomy's own figures.
    """

    hysteresis_mm: float = 0.75
    seating_mm: float = 0.35
    seating_seconds: float = 2.0
    glitch_fraction: float = 0.01
    glitch_mm: tuple[float, float] = (1.0, 5.0)
    swap_share: float = 0.25
    noise_mm: float | None = 0.02

    def __post_init__(self) -> None:
        for name in ("hysteresis_mm", "seating_mm", "glitch_fraction", "swap_share"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise InputError(f"Realism.{name} must be a finite number >= 0; got {value!r}")
        if self.glitch_fraction > 0.05:
            raise InputError(f"Realism.glitch_fraction must be at most 0.05 (5 %); got {self.glitch_fraction}")
        if self.swap_share > 1:
            raise InputError(f"Realism.swap_share must be at most 1; got {self.swap_share}")
        if not self.seating_seconds > 0:
            raise InputError(f"Realism.seating_seconds must be > 0; got {self.seating_seconds!r}")
        low, high = (float(v) for v in self.glitch_mm)
        if not 0 < low <= high:
            raise InputError(f"Realism.glitch_mm must be (low, high) with 0 < low <= high; got {self.glitch_mm}")
        object.__setattr__(self, "glitch_mm", (low, high))
        if self.noise_mm is not None and not (np.isfinite(self.noise_mm) and self.noise_mm >= 0):
            raise InputError(f"Realism.noise_mm must be None or a number >= 0; got {self.noise_mm!r}")

    @property
    def enabled(self) -> bool:
        """Whether anything differs from the plain three-DOF subject."""
        return self != REALISM_OFF

    @property
    def off_manifold(self) -> bool:
        return self.hysteresis_mm > 0 or self.seating_mm > 0

    def with_levels(self, **levels) -> Realism:
        """A copy with some levels changed (None values are ignored)."""
        return replace(self, **{k: v for k, v in levels.items() if v is not None})

    def as_dict(self) -> dict:
        d = asdict(self)
        d["glitch_mm"] = list(self.glitch_mm)
        return d


#: Realistic levels, the default of the random subject family.
REALISM_ON = Realism()
#: The plain subject: the presets' default, byte-identical to subjects made before realism existed.
REALISM_OFF = Realism(hysteresis_mm=0.0, seating_mm=0.0, glitch_fraction=0.0, swap_share=0.0, noise_mm=None)


def seating_process(frames: int, seconds: float, rng: np.random.Generator, components: int = 2) -> np.ndarray:
    """Slow random processes in (-1, 1): tanh of unit-variance AR(1) (discrete Ornstein-Uhlenbeck), (F, components)."""
    rho = float(np.exp(-1.0 / (seconds * FPS)))
    shocks = rng.normal(size=(frames, components))
    z = np.empty((frames, components))
    z[0] = shocks[0]
    scale = np.sqrt(1.0 - rho * rho)
    for f in range(1, frames):
        z[f] = rho * z[f - 1] + scale * shocks[f]
    return np.tanh(z)


def _lever(model: TMJModel, poses: np.ndarray):
    """Posed chin, unit intercondylar axis, unit lever (chin to condyle midpoint) and its length, per frame."""
    lm = model.landmarks()
    chin = transform_points(poses, lm.chin)
    left, right = transform_points(poses, lm.condyle_left), transform_points(poses, lm.condyle_right)
    axis = (left - right) / np.linalg.norm(left - right, axis=1, keepdims=True)
    lever = 0.5 * (left + right) - chin
    length = np.linalg.norm(lever, axis=1)
    return chin, axis, lever / length[:, None], length


def off_manifold_turns(
    model: TMJModel, controls: np.ndarray, closing: np.ndarray, poses: np.ndarray, realism: Realism,
    rng: np.random.Generator,
) -> np.ndarray:
    """Rotation vectors (F, 3) about the posed chin point: the off-manifold hysteresis plus the seating.

    Parameters
    ----------
    model : TMJModel
    controls : ndarray, shape (F, 3)
        The motion's commanded controls.
    closing : ndarray, shape (F,)
        Its direction signal in [-1, 1].
    poses : ndarray, shape (F, 4, 4)
        Its three-DOF poses.
    realism : Realism
    rng : numpy.random.Generator
        Draws the seating processes.

    Returns
    -------
    ndarray, shape (F, 3)
        Zero when both behaviours are off.
    """
    _, axis, lever, length = _lever(model, poses)
    a, p, o = np.clip(model.to_normalized(controls), [-1.0, 0.0, 0.0], [1.0, 1.0, 1.0]).T
    taper = 16.0 * p * (1.0 - p) * o * (1.0 - o) * (1.0 - a * a)
    # Turning by angle w about the axis through the chin moves the condyle midpoint by w * length.
    lift = closing * taper * (0.5 * realism.hysteresis_mm)
    seat = seating_process(len(poses), realism.seating_seconds, rng) * realism.seating_mm
    half_width = 0.5 * model.intercondylar_distance
    return ((lift + seat[:, 0]) / length)[:, None] * axis + (0.5 * seat[:, 1] / half_width)[:, None] * lever


def apply_turns(model: TMJModel, poses: np.ndarray, turns: np.ndarray) -> np.ndarray:
    """Poses (F, 4, 4) turned by ``turns`` (F, 3) about their own posed chin point (which stays put)."""
    chin = transform_points(poses, model.landmarks().chin)
    rot = matrix_from_compact_axis_angle(turns)
    turn = np.zeros_like(poses)
    turn[:, :3, :3] = rot
    turn[:, :3, 3] = chin - np.einsum("fij,fj->fi", rot, chin)
    turn[:, 3, 3] = 1.0
    return turn @ poses


def glitch_size(clean: np.ndarray, glitched: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Largest displacement (mm) of the landmark ``points`` (P, 3) between two pose stacks, (F,)."""
    moved = [np.linalg.norm(transform_points(glitched, q) - transform_points(clean, q), axis=-1) for q in points]
    return np.max(moved, axis=0)


def add_glitches(
    poses: np.ndarray, model: TMJModel, realism: Realism, rng: np.random.Generator
) -> tuple[np.ndarray, list[dict]]:
    """Capture glitches in a measured corpus (module docstring).

    Returns
    -------
    poses : ndarray, shape (F, 4, 4)
        A copy with the glitch frames replaced (still rigid).
    glitches : list of dict
        ``frame``, ``kind`` (``"swap"`` or ``"jump"``) and ``size_mm`` (largest landmark displacement), in frame order.
    """
    out = np.array(poses, dtype=np.float64, copy=True)
    count = int(np.floor(realism.glitch_fraction * len(out)))
    if count == 0:
        return out, []
    lm = model.landmarks()
    points = np.stack([lm.chin, lm.condyle_left, lm.condyle_right])
    low, high = realism.glitch_mm
    swap_size = glitch_size(out, invert_rigid(out), points)
    candidates = np.arange(_EDGE, len(out) - _EDGE)
    swappable = (swap_size >= low) & (swap_size <= high)
    swaps = min(int(np.rint(realism.swap_share * count)), count)
    chosen: list[tuple[int, str]] = []
    taken = np.zeros(len(out), dtype=bool)

    def pick(pool: np.ndarray, n: int, kind: str) -> None:
        for f in rng.permutation(pool):
            if n == 0:
                return
            if not taken[max(f - _EDGE + 1, 0) : f + _EDGE].any():
                taken[f] = True
                chosen.append((int(f), kind))
                n -= 1

    pick(candidates[swappable[candidates]], swaps, "swap")
    pick(candidates, count - sum(1 for _, k in chosen if k == "swap"), "jump")
    centre = np.mean(points, axis=0)
    glitches = []
    for f, kind in sorted(chosen):
        if kind == "swap":
            new = invert_rigid(out[f])
        else:
            target = rng.uniform(low, high)
            direction = rng.normal(size=6)
            new = out[f]
            for _ in range(3):  # the size is nearly linear in the scale: a few secant steps hit the target
                jump = _rigid_about(direction, transform_points(out[f], centre))
                size = float(glitch_size(out[f][None], (jump @ out[f])[None], points)[0])
                direction = direction * target / size
                new = jump @ out[f]
        size = float(glitch_size(out[f][None], new[None], points)[0])
        out[f] = new
        glitches.append({"frame": f, "kind": kind, "size_mm": size})
    return out, glitches


def _rigid_about(twist: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """A rigid motion: rotation vector ``twist[:3] / 60`` (rad) about ``centre``, then translation ``twist[3:]`` (mm)."""
    rot = matrix_from_compact_axis_angle(twist[None, :3] / 60.0)[0]
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = centre - rot @ centre + twist[3:]
    return m
