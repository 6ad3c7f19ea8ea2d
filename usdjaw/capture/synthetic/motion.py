"""Motion repertoire of the synthetic subject: the capture corpus and a held-out take.

Motions are planned as waypoints in the model's normalized coordinates
``[a, p, o]`` (see :mod:`.tmj`), a box that :meth:`TMJModel.from_normalized`
maps onto the feasible set. The waypoints are joined by a monotone cubic
(PCHIP) per coordinate, which never overshoots its waypoints, so every frame
stays in the box and hence feasible, and a coordinate held at a face value
between two waypoints stays on that border (the border movements follow the
envelope exactly). Each leg lasts as long as its chin path needs at the
part's speed, then all times are scaled to the requested frame count: the
repertoire's border movements are fixed, the repeated parts (chewing,
speech, exploration, ...) grow with the frame count.

Time runs at :data:`FPS` frames per second. The direction signal for the
hysteresis is ``tanh(-dphi/dt / rate)``: +1 closing, -1 opening, 0 at rest
and at every turning point, so the hysteresis never makes the motion jump.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator

from usdjaw.capture.synthetic.anatomy import Anatomy
from usdjaw.capture.synthetic.tmj import TMJModel
from usdjaw.errors import InputError
from usdjaw.solve.rotations import matrix_from_compact_axis_angle

__all__ = ["FPS", "MIN_FRAMES", "Motion", "corpus_motion", "take_motion", "add_measurement_noise"]

FPS = 24.0
# Shortest motion. The border movements are always all there, so below ~1000 frames (~40 s) they are
# time-compressed: still feasible and continuous, but faster than a person moves (chin steps > 3 mm).
MIN_FRAMES = 60

_SAMPLES_PER_LEG = 32  # knots per leg: resolution of its chin path and of its speed profile
_MIN_JERK_TIME = np.linspace(0.0, 1.0, 257)
_MIN_JERK = _MIN_JERK_TIME**3 * (10.0 - 15.0 * _MIN_JERK_TIME + 6.0 * _MIN_JERK_TIME**2)  # path fraction vs time
_TURN_RATE = np.radians(0.4)  # rad/frame of opening speed at which the direction signal is ~0.76


@dataclass
class Motion:
    """A motion of the synthetic subject.

    Attributes
    ----------
    controls : ndarray, shape (F, 3)
        Commanded controls ``[u_left, u_right, phi]``, all feasible.
    closing : ndarray, shape (F,)
        Direction of motion in [-1, 1] (+1 closing) fed to the hysteresis.
    poses : ndarray, shape (F, 4, 4)
        Noise-free ground-truth jaw poses, ``model.poses(controls, closing)``.
    segments : list of (str, int, int)
        ``(label, start, stop)`` frame ranges of the repertoire's parts,
        contiguous, covering ``[0, F)``.
    """

    controls: np.ndarray
    closing: np.ndarray
    poses: np.ndarray
    segments: list[tuple[str, int, int]]


class _Plan:
    """Legs from neutral through waypoints, grouped into labelled parts.

    Each leg is a straight segment in normalized coordinates, sampled at
    :data:`_SAMPLES_PER_LEG` knots. Its duration is its chin path length over
    the part's mean speed (at least ``min_frames``), and the knots are timed
    so that the chin's arc length follows a minimum-jerk profile: every
    waypoint is a stop, with the bell-shaped speed of human reaching moves,
    and the chin speed does not depend on how the normalized map stretches
    the leg.
    """

    def __init__(self, model: TMJModel) -> None:
        self.model = model
        self.neutral = model.to_normalized(np.zeros((1, 3)))[0]
        ex = model.to_normalized(np.stack([model.extremal_controls()[k] for k in ("front", "left")]))
        self.p_front, self.p_side = ex[0, 1], ex[1, 1]
        # parts: label, knots (K, S, 3), knot times within their leg (K, S), leg durations (K,)
        self.parts: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]] = []

    @property
    def end(self) -> np.ndarray:
        return self.parts[-1][1][-1, -1] if self.parts else self.neutral

    @property
    def frames(self) -> float:
        return float(sum(part[3].sum() for part in self.parts))

    def legs(self, waypoints: np.ndarray, speed: float, min_frames: float):
        """Knots (K, S, 3), their times within each leg (K, S) and leg durations (K,) through ``waypoints`` (K, 3)."""
        w = np.vstack([self.end, waypoints])
        t = np.linspace(0.0, 1.0, _SAMPLES_PER_LEG + 1)
        pts = w[:-1, None] + t[None, :, None] * (w[1:] - w[:-1])[:, None]
        poses = self.model.poses(self.model.from_normalized(pts.reshape(-1, 3)))
        chin = (poses[:, :3, :3] @ self.model.landmarks().chin + poses[:, :3, 3]).reshape(pts.shape)
        step = np.linalg.norm(np.diff(chin, axis=1), axis=2)
        arc = np.concatenate([np.zeros((len(pts), 1)), np.cumsum(step, axis=1)], axis=1)
        length = arc[:, -1]
        frames = np.maximum(length / speed, min_frames)
        with np.errstate(invalid="ignore", divide="ignore"):
            fraction = np.where(length[:, None] > 1e-9, arc / length[:, None], t)  # holds: uniform in time
        when = np.interp(fraction, _MIN_JERK, _MIN_JERK_TIME) * frames[:, None]
        return pts[:, 1:], when[:, 1:], frames

    def add(self, label: str, waypoints: np.ndarray, speed: float, min_frames: float) -> None:
        self.parts.append((label, *self.legs(np.asarray(waypoints, dtype=np.float64), speed, min_frames)))

    def fill(
        self,
        label: str,
        share: float,
        make: Callable[[int], tuple[np.ndarray, np.ndarray]],
        speed: float,
        min_frames: float,
        chunk_frames: float,
    ) -> None:
        """Add whole chunks of ``make(count) -> (waypoints, chunk_ends)`` until ``share`` frames are used.

        ``chunk_frames`` is a typical chunk's duration, only used to size the
        first batch. At least one chunk is always added, so a short corpus
        still shows every part (compressed by the final time scaling).
        """
        count = int(share / chunk_frames) + 1
        while True:
            w, ends = make(count)
            knots, when, frames = self.legs(w, speed, min_frames)
            cut = np.flatnonzero(ends & (np.cumsum(frames) >= share))
            if cut.size:  # chunk ends exist in every batch and durations are positive: terminates
                stop = int(cut[0]) + 1
                self.parts.append((label, knots[:stop], when[:stop], frames[:stop]))
                return
            count *= 2

    def realize(self, frames: int) -> Motion:
        """Scale the plan to ``frames`` frames, interpolate and pose it."""
        durations = np.concatenate([part[3] for part in self.parts])
        scale = (frames - 1) / durations.sum()
        leg_start = np.concatenate([[0.0], np.cumsum(durations)[:-1]])
        when = np.concatenate([part[2] for part in self.parts])
        knots = np.concatenate([[0.0], ((leg_start[:, None] + when) * scale).ravel()])
        waypoints = np.vstack([self.neutral[None]] + [part[1].reshape(-1, 3) for part in self.parts])
        normalized = PchipInterpolator(knots, waypoints, axis=0)(np.arange(frames, dtype=np.float64))
        # PCHIP stays within its knots; the clip only removes round-off at the faces.
        normalized = np.clip(normalized, [-1.0, 0.0, 0.0], [1.0, 1.0, 1.0])
        controls = self.model.from_normalized(normalized)
        closing = np.tanh(-np.gradient(controls[:, 2]) / _TURN_RATE)
        first_leg = np.cumsum([0] + [len(part[3]) for part in self.parts[:-1]])
        starts = np.rint(leg_start[first_leg] * scale).astype(int)
        stops = np.append(starts[1:], frames)
        segments = [(part[0], int(a), int(b)) for part, a, b in zip(self.parts, starts, stops)]
        return Motion(controls, closing, self.model.poses(controls, closing), segments)


# ---------------------------------------------------------------------- repertoire parts
def _sagittal_border(plan: _Plan) -> np.ndarray:
    """Posselt's sagittal border: N, P, hinge to Q, posterior border to B, anterior border, teeth, and reverse."""
    n, pf = plan.neutral, plan.p_front
    posterior = [[0, p, 1] for p in np.linspace(0.0, 1.0, 5)]  # Q ... B on the ligament
    anterior = [[0, p, 0] for p in np.linspace(1.0, pf, 4)]  # B ... front on the anterior border
    loop = [[0, 0, 0]] + posterior + anterior + [n]
    return np.array(loop + loop[::-1][1:], dtype=np.float64)


def _protrusion(plan: _Plan) -> np.ndarray:
    """Protrusion and retrusion with the teeth together (incisal guidance), twice."""
    n, f, b = plan.neutral, [0, plan.p_front, 0], [0, 0, 0]
    return np.array([f, n, b, n] * 2, dtype=np.float64)


def _horizontal_border(plan: _Plan) -> np.ndarray:
    """Gothic-arch border on the teeth (P, far left, front, far right, P) and excursions from neutral."""
    n, ps, pf = plan.neutral, plan.p_side, plan.p_front
    arch = [[0, 0, 0], [1, 0, 0], [1, ps, 0], [0, pf, 0], [-1, ps, 0], [-1, 0, 0], [0, 0, 0], n]
    excursions = [[1, ps, 0], n, [-1, ps, 0], n]
    return np.array(arch + excursions, dtype=np.float64)


def _frontal_levels(rng: np.random.Generator) -> Callable[[int], tuple[np.ndarray, np.ndarray]]:
    """Lateral sweeps left-right at random travel/opening levels (frontal and lateral borders)."""

    def make(count: int):
        p = (np.arange(count) + rng.uniform(size=count)) / count  # stratified over travel
        p = 0.03 + 0.94 * rng.permutation(p)
        o = np.where(rng.uniform(size=count) < 0.6, rng.integers(0, 2, size=count), rng.uniform(size=count))
        a = np.array([0.0, 1.0, -1.0, 0.0])
        w = np.stack(np.broadcast_arrays(a[None, :], p[:, None], o[:, None]), axis=-1).reshape(-1, 3)
        return w, np.tile([False, False, False, True], count)

    return make


def _chewing(rng: np.random.Generator, plan: _Plan) -> Callable[[int], tuple[np.ndarray, np.ndarray]]:
    """Chewing cycles: open slightly to the balancing side, close from the working side, glide into neutral."""
    n, ps = plan.neutral, plan.p_side

    def make(count: int):
        side = np.where((np.arange(count) // 4 + rng.integers(0, 2)) % 2 == 0, 1.0, -1.0)
        j = rng.uniform(-1.0, 1.0, size=(count, 4))
        cycle = np.stack(
            [
                np.stack([-0.15 * side, 0.30 + 0.08 * j[:, 0], 0.55 + 0.15 * j[:, 1]], axis=-1),
                np.stack([0.6 * side, 0.24 + 0.05 * j[:, 2], 0.30 + 0.1 * j[:, 3]], axis=-1),
                np.stack([0.5 * side, np.full(count, 0.7 * ps), np.zeros(count)], axis=-1),
                np.broadcast_to(n, (count, 3)),
            ],
            axis=1,
        ).reshape(-1, 3)
        ends = np.zeros(len(cycle), dtype=bool)
        ends[3::4] = True
        return cycle, ends

    return make


def _speech(rng: np.random.Generator, plan: _Plan) -> Callable[[int], tuple[np.ndarray, np.ndarray]]:
    """Speech-like bursts: fast small open/close syllables near neutral, then a pause at neutral."""
    n = plan.neutral

    def make(count: int):
        syllables = 10
        shape = (count, syllables)
        closed = np.stack(
            [rng.uniform(-0.05, 0.05, shape), n[1] + rng.uniform(0.0, 0.04, shape), rng.uniform(0.0, 0.08, shape)],
            axis=-1,
        )
        opened = np.stack(
            [rng.uniform(-0.12, 0.12, shape), n[1] + rng.uniform(0.0, 0.18, shape), rng.uniform(0.12, 0.45, shape)],
            axis=-1,
        )
        burst = np.stack([opened, closed], axis=2).reshape(count, 2 * syllables, 3)
        rest = np.broadcast_to(n, (count, 2, 3))  # return, then hold (the pause)
        w = np.concatenate([burst, rest], axis=1).reshape(-1, 3)
        ends = np.zeros(len(w), dtype=bool)
        ends[2 * syllables + 1 :: 2 * syllables + 2] = True
        return w, ends

    return make


def _exploration(rng: np.random.Generator, plan: _Plan) -> Callable[[int], tuple[np.ndarray, np.ndarray]]:
    """Random smooth exploration: waypoints uniform over the feasible set, a third pushed onto a border face."""

    def make(count: int):
        w = plan.model.to_normalized(plan.model.sample_controls(count, rng))
        on_face = rng.uniform(size=count) < 0.3
        axis = rng.choice(np.array([0, 2]), size=count)  # lateral (a = +-1) or opening (o = 0 / 1) faces
        value = np.where(axis == 0, rng.choice(np.array([-1.0, 1.0]), size=count), rng.integers(0, 2, size=count))
        rows = np.flatnonzero(on_face)
        w[rows, axis[rows]] = value[rows]
        return w, np.ones(count, dtype=bool)

    return make


def _wide_opening(rng: np.random.Generator, plan: _Plan) -> Callable[[int], tuple[np.ndarray, np.ndarray]]:
    """Wide opens (yawn-like) to near the widest opening and back."""
    n = plan.neutral

    def make(count: int):
        wide = np.stack(
            [rng.uniform(-0.1, 0.1, count), rng.uniform(0.8, 1.0, count), rng.uniform(0.2, 0.8, count)], axis=-1
        )
        w = np.stack([wide, np.broadcast_to(n, (count, 3))], axis=1).reshape(-1, 3)
        return w, np.tile([False, True], count)

    return make


def _lateral_moves(rng: np.random.Generator, plan: _Plan) -> Callable[[int], tuple[np.ndarray, np.ndarray]]:
    """Lateral grinding moves on the teeth to either side and back."""
    n = plan.neutral

    def make(count: int):
        side = rng.choice(np.array([-1.0, 1.0]), size=count)
        far = np.stack(
            [side * rng.uniform(0.5, 1.0, count), rng.uniform(0.2, 1.0, count) * plan.p_side, np.zeros(count)],
            axis=-1,
        )
        w = np.stack([far, np.broadcast_to(n, (count, 3))], axis=1).reshape(-1, 3)
        return w, np.tile([False, True], count)

    return make


# ---------------------------------------------------------------------- public
def _check(model: TMJModel, frames: int, rng: np.random.Generator, what: str) -> None:
    if not isinstance(model, TMJModel):
        raise InputError(f"{what}: model must be a TMJModel (TMJModel(get_anatomy(name)))")
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < MIN_FRAMES:
        raise InputError(
            f"{what}: frames must be an integer >= {MIN_FRAMES} ({MIN_FRAMES / FPS:.1f} s); got {frames!r}"
        )
    if not isinstance(rng, np.random.Generator):
        raise InputError(f"{what}: rng must be a numpy.random.Generator (np.random.default_rng(seed))")


def corpus_motion(model: TMJModel, frames: int, rng: np.random.Generator) -> Motion:
    """The capture corpus: border movements, then repeated parts filling the frame budget.

    Parts, in order (the segment labels): ``neutral`` rest; ``sagittal_border``
    (P, hinge arc to Q, posterior border to B, anterior border, teeth back to
    neutral, and the loop reversed); ``protrusion`` on the teeth;
    ``horizontal_border`` (the gothic arch on the teeth and lateral
    excursions); ``frontal_border`` (left-right sweeps at many travel and
    opening levels); ``chewing``; ``speech``; ``exploration`` (random smooth
    motion through waypoints uniform over the feasible set, a third of them on
    a border face).

    Parameters
    ----------
    model : TMJModel
    frames : int
        Number of frames (>= :data:`MIN_FRAMES`), at :data:`FPS`. From about
        1000 frames on the chin moves less than 3 mm per frame (humans).
    rng : numpy.random.Generator
        The only source of randomness: the same seed gives identical arrays.

    Returns
    -------
    Motion
    """
    _check(model, frames, rng, "corpus_motion")
    plan = _Plan(model)
    plan.add("neutral", [plan.neutral], speed=1.0, min_frames=FPS)
    plan.add("sagittal_border", _sagittal_border(plan), speed=0.5, min_frames=6.0)
    plan.add("protrusion", _protrusion(plan), speed=0.4, min_frames=8.0)
    plan.add("horizontal_border", _horizontal_border(plan), speed=0.45, min_frames=6.0)
    rest = max(frames - 1 - plan.frames, 0.0)
    plan.fill("frontal_border", 0.15 * rest, _frontal_levels(rng), 0.6, 5.0, chunk_frames=80.0)
    plan.fill("chewing", 0.15 * rest, _chewing(rng, plan), 0.85, 4.0, chunk_frames=50.0)
    plan.fill("speech", 0.15 * rest, _speech(rng, plan), 0.7, 3.0, chunk_frames=200.0)
    plan.fill("exploration", 0.55 * rest, _exploration(rng, plan), 0.7, 6.0, chunk_frames=25.0)
    return plan.realize(frames)


def take_motion(model: TMJModel, frames: int, rng: np.random.Generator) -> Motion:
    """A held-out performance: speech with chewing, a few wide opens and lateral moves, in shuffled blocks.

    Unlike the corpus it has no border tracing and no exploration; its
    waypoints are fresh draws from ``rng``. Blocks of about 20 s repeat
    ``speech`` (40 %), ``chewing`` (30 %), ``wide_opening`` (15 %) and
    ``lateral`` (15 %) in random order until the budget is used.

    Parameters and return value as :func:`corpus_motion`.
    """
    _check(model, frames, rng, "take_motion")
    plan = _Plan(model)
    plan.add("neutral", [plan.neutral], speed=1.0, min_frames=FPS / 2)
    kinds = {
        "speech": (0.40, _speech(rng, plan), 0.7, 3.0, 200.0),
        "chewing": (0.30, _chewing(rng, plan), 0.85, 4.0, 50.0),
        "wide_opening": (0.15, _wide_opening(rng, plan), 0.7, 8.0, 130.0),
        "lateral": (0.15, _lateral_moves(rng, plan), 0.45, 6.0, 25.0),
    }
    block = 20.0 * FPS
    while plan.frames < frames - 1:
        budget = min(block, frames - 1 - plan.frames)
        for label in rng.permutation(list(kinds)):
            share, make, speed, min_frames, chunk_frames = kinds[label]
            plan.fill(str(label), share * budget, make, speed, min_frames, chunk_frames)
    return plan.realize(frames)


def add_measurement_noise(
    poses: np.ndarray,
    anatomy: Anatomy,
    rng: np.random.Generator,
    *,
    translation_mm: float | None = None,
    rotation_deg: float | None = None,
) -> np.ndarray:
    """Perturb poses like a marker capture would: a small rigid error per frame.

    Each pose is premultiplied by a rotation about the posed mandible centre
    (mean of the condyle and chin landmarks) with a rotation vector drawn per
    axis from N(0, ``noise_rotation_deg``), and a translation drawn per axis
    from N(0, ``noise_translation_mm``). Rotating about the mandible, not the
    skull origin, keeps the error independent of where the origin is.

    Parameters
    ----------
    poses : array_like, shape (F, 4, 4)
    anatomy : Anatomy
    rng : numpy.random.Generator
    translation_mm, rotation_deg : float, optional
        Standard deviations instead of the anatomy's (``realism.Realism.noise_mm``).

    Returns
    -------
    ndarray, shape (F, 4, 4)
        Rigid (the rotation block is a product of two rotations).
    """
    j = np.asarray(poses, dtype=np.float64)
    if j.ndim != 3 or j.shape[1:] != (4, 4) or not np.all(np.isfinite(j)):
        raise InputError(f"add_measurement_noise: poses must be a finite (F, 4, 4) array; got shape {j.shape}")
    if not isinstance(anatomy, Anatomy) or not isinstance(rng, np.random.Generator):
        raise InputError("add_measurement_noise: pass an Anatomy and a numpy.random.Generator")
    center = np.mean([anatomy.condyle_left, anatomy.condyle_right, anatomy.chin], axis=0)
    posed_center = j[:, :3, :3] @ center + j[:, :3, 3]
    rotation_deg = anatomy.noise_rotation_deg if rotation_deg is None else rotation_deg
    translation_mm = anatomy.noise_translation_mm if translation_mm is None else translation_mm
    rot = matrix_from_compact_axis_angle(rng.normal(0.0, np.radians(rotation_deg), (len(j), 3)))
    shift = rng.normal(0.0, translation_mm, (len(j), 3))
    noise = np.zeros_like(j)
    noise[:, :3, :3] = rot
    noise[:, :3, 3] = posed_center - np.einsum("fij,fj->fi", rot, posed_center) + shift
    noise[:, 3, 3] = 1.0
    return noise @ j
