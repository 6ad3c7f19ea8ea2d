"""ARKit jaw coefficients -> unit-cube sliders: a monotone map calibrated on a range-of-motion take.

ARKit reports the jaw as four coefficients in [0, 1] (``JawOpen``,
``JawForward``, ``JawLeft``, ``JawRight``) whose response to the real jaw is
monotone but not linear, and differs per actor and per phone placement. A
calibration learns, per coefficient, a nondecreasing map from the
coefficient to the *fraction* of the movement from the neutral pose to that
movement's extreme, from a range-of-motion (ROM) take in which the actor
performs each movement once, from rest to the extreme, at a steady pace
(following an on-screen ramp or a metronome): within a movement's segment
the fraction rises linearly with time, so sorting the segment by the
coefficient and pooling adjacent violators (isotonic regression) gives the
map without assuming its shape.

The fractions then place the sliders between the neutral sliders s0 of the
rig (its reference point) and the extremes of docs/conventions.md#unit-cube-sliders::

    sx = s0x - s0x * f_left + (1 - s0x) * f_right
    sy = s0y + (1 - s0y) * f_open
    sz = s0z + (1 - s0z) * f_forward

Every fraction is in [0, 1], so every slider is in the unit cube and every
pose is inside the envelope by construction. ``MouthClose`` is not used: it
measures the lips closing over an open jaw, not the jaw.

Pure numpy (no pxr): ``usdjaw.pipeline.drivers`` reads the takes and the rig.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "MOVEMENTS",
    "MOVEMENT_CURVES",
    "ChannelMap",
    "ArkitCalibration",
    "calibrate",
    "detect_segments",
    "isotonic",
    "sliders_from_fractions",
]

#: The ROM take's movements and the coefficient each one calibrates.
MOVEMENT_CURVES = {"open": "JawOpen", "forward": "JawForward", "left": "JawLeft", "right": "JawRight"}
MOVEMENTS = tuple(MOVEMENT_CURVES)

# A segment starts where its coefficient was last this close to its rest level (fraction of the coefficient's range).
_REST_LEVEL = 0.02
# Fewest frames a movement's segment needs for its map (a sweep at 60 fps lasts about a second).
MIN_SEGMENT_FRAMES = 8


def isotonic(y: ArrayLike) -> np.ndarray:
    """Least-squares nondecreasing fit of ``y`` (N,) in its order (pool adjacent violators)."""
    values: list[float] = []
    weights: list[int] = []
    for v in np.asarray(y, dtype=np.float64):
        values.append(float(v))
        weights.append(1)
        while len(values) > 1 and values[-2] > values[-1]:
            w = weights[-2] + weights[-1]
            values[-2] = (values[-2] * weights[-2] + values[-1] * weights[-1]) / w
            weights[-2] = w
            values.pop()
            weights.pop()
    return np.repeat(values, weights)


@dataclass(frozen=True)
class ChannelMap:
    """A nondecreasing piecewise-linear map from a coefficient to a fraction in [0, 1].

    Attributes
    ----------
    knots : ndarray, shape (K,)
        Coefficient values, strictly increasing; below the first the fraction is 0, above the last 1.
    fractions : ndarray, shape (K,)
        Nondecreasing, from 0 to 1.
    """

    knots: np.ndarray
    fractions: np.ndarray

    def __call__(self, coefficient: ArrayLike) -> np.ndarray:
        return np.interp(np.asarray(coefficient, dtype=np.float64), self.knots, self.fractions)

    @classmethod
    def from_sweep(cls, coefficient: ArrayLike) -> "ChannelMap":
        """The map of one steady sweep from rest to the extreme: ``coefficient`` (N,) in time order."""
        c = np.asarray(coefficient, dtype=np.float64)
        if len(c) < MIN_SEGMENT_FRAMES:
            raise ValueError(f"a sweep needs at least {MIN_SEGMENT_FRAMES} frames, got {len(c)}")
        if not np.ptp(c) > 0:
            raise ValueError("the coefficient does not change over the sweep")
        fraction = np.linspace(0.0, 1.0, len(c))
        order = np.argsort(c, kind="stable")
        c_sorted, f_fit = c[order], isotonic(fraction[order])
        # One knot per distinct coefficient value (mean fraction), then the ends pinned to 0 and 1.
        knots, inverse = np.unique(c_sorted, return_inverse=True)
        fractions = np.bincount(inverse, weights=f_fit) / np.bincount(inverse)
        fractions = np.maximum.accumulate(np.clip(fractions, 0.0, 1.0))
        fractions = (fractions - fractions[0]) / (fractions[-1] - fractions[0])
        return cls(knots, fractions)


@dataclass(frozen=True)
class ArkitCalibration:
    """Per-movement coefficient maps and the ROM segments they came from.

    Attributes
    ----------
    maps : dict of str to ChannelMap
        By movement name (:data:`MOVEMENTS`).
    segments : dict of str to tuple(int, int)
        First and last frame (index into the ROM take) of each movement's sweep.
    """

    maps: dict
    segments: dict

    def fractions(self, jaw: ArrayLike) -> np.ndarray:
        """``(F, 4)`` coefficients JawOpen, JawForward, JawLeft, JawRight -> ``(F, 4)`` fractions
        open, forward, left, right."""
        c = np.asarray(jaw, dtype=np.float64).reshape(-1, 4)
        return np.column_stack([self.maps[m](c[:, k]) for k, m in enumerate(MOVEMENTS)])


def detect_segments(rom: ArrayLike) -> dict[str, tuple[int, int]]:
    """Find each movement's sweep in a ROM take: from where its coefficient last rested to its peak.

    Parameters
    ----------
    rom : array-like, shape (F, 4)
        JawOpen, JawForward, JawLeft, JawRight per frame.

    Returns
    -------
    dict of str to (first, last) frame index

    Raises
    ------
    ValueError
        When a coefficient never moves, or its rise to the peak is shorter than
        :data:`MIN_SEGMENT_FRAMES` (name the segments instead).
    """
    c = np.asarray(rom, dtype=np.float64).reshape(-1, 4)
    segments = {}
    for k, movement in enumerate(MOVEMENTS):
        curve = c[:, k]
        low, high = float(curve.min()), float(curve.max())
        if not high - low > 0.05:
            raise ValueError(f"{MOVEMENT_CURVES[movement]} barely moves in the ROM take (range {high - low:.3f}); "
                             f"perform the '{movement}' movement or give its frame range")
        peak = int(np.argmax(curve))
        # Back from the peak: through anything above the rest band, then, inside it, for as long as the
        # coefficient keeps falling. A response flat near rest (JawLeft ~ f^1.5 in the tests) stays in the band
        # for the first 7% of the sweep, so stopping at the band's edge started the ramp 17 frames late (0.9 mm).
        band = low + _REST_LEVEL * (high - low)
        start = peak
        while start > 0 and (curve[start - 1] > band or curve[start - 1] < curve[start]):
            start -= 1
        if peak - start + 1 < MIN_SEGMENT_FRAMES:
            raise ValueError(f"the '{movement}' sweep found in the ROM take (frames {start}-{peak}) is shorter than "
                             f"{MIN_SEGMENT_FRAMES} frames; perform it slower or give its frame range")
        segments[movement] = (start, peak)
    return segments


def calibrate(rom: ArrayLike, segments: dict[str, tuple[int, int]] | None = None) -> ArkitCalibration:
    """Calibrate the four maps on a ROM take.

    Parameters
    ----------
    rom : array-like, shape (F, 4)
        JawOpen, JawForward, JawLeft, JawRight per frame of the ROM take.
    segments : dict, optional
        (first, last) frame index per movement, rest to extreme; the ones not
        given are found by :func:`detect_segments`.

    Returns
    -------
    ArkitCalibration

    Raises
    ------
    ValueError
        On an unknown movement name, a segment outside the take or too short, or one whose coefficient does not rise.
    """
    c = np.asarray(rom, dtype=np.float64).reshape(-1, 4)
    given = dict(segments or {})
    unknown = set(given) - set(MOVEMENTS)
    if unknown:
        raise ValueError(f"unknown movement(s) {', '.join(sorted(unknown))}; the ROM movements are {', '.join(MOVEMENTS)}")
    if len(given) < len(MOVEMENTS):
        found = detect_segments(c)
        given = {m: given.get(m, found[m]) for m in MOVEMENTS}
    maps = {}
    for k, movement in enumerate(MOVEMENTS):
        first, last = (int(v) for v in given[movement])
        if not 0 <= first < last < len(c):
            raise ValueError(f"the '{movement}' segment {first}-{last} is not inside the ROM take's {len(c)} frames")
        sweep = c[first : last + 1, k]
        if sweep[-1] <= sweep[0]:
            raise ValueError(f"{MOVEMENT_CURVES[movement]} does not rise over the '{movement}' segment {first}-{last} "
                             f"({sweep[0]:.3f} -> {sweep[-1]:.3f}); the segment must run from rest to the extreme")
        maps[movement] = ChannelMap.from_sweep(sweep)
    return ArkitCalibration(maps, {m: tuple(int(v) for v in given[m]) for m in MOVEMENTS})


def sliders_from_fractions(fractions: ArrayLike, neutral: ArrayLike) -> np.ndarray:
    """Place the sliders between the neutral sliders and the extremes (the formula of the module docstring).

    Parameters
    ----------
    fractions : array-like, shape (F, 4)
        open, forward, left, right, each in [0, 1].
    neutral : array-like, shape (3,)
        Sliders of the rig's neutral pose.

    Returns
    -------
    ndarray, shape (F, 3)
        In the unit cube.
    """
    f = np.clip(np.asarray(fractions, dtype=np.float64).reshape(-1, 4), 0.0, 1.0)
    s0 = np.asarray(neutral, dtype=np.float64).reshape(3)
    sx = s0[0] - s0[0] * f[:, 2] + (1.0 - s0[0]) * f[:, 3]
    sy = s0[1] + (1.0 - s0[1]) * f[:, 0]
    sz = s0[2] + (1.0 - s0[2]) * f[:, 1]
    return np.clip(np.column_stack([sx, sy, sz]), 0.0, 1.0)
