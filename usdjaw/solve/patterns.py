"""Motion patterns in slider space: chewing cycles and speech from visemes, as editable keys.

A pattern is a set of keys per slider (``jaw:sx``, ``jaw:sy``, ``jaw:sz``):
times (frames) and values, interpolated by a cubic Hermite with flat
tangents at every key (``Ts.CurveTypeHermite`` with zero slopes, what
:mod:`usdjaw.author.patterns` writes; :func:`evaluate_keys` is the same
curve in numpy). Between two keys such a curve is monotone and stays within
their values, so keys inside the unit cube give sliders inside it, and poses
inside the envelope, at every time. Because it lives in slider space a
pattern plays on any rig, retargeted ones included.

Chewing (:func:`chew_keys`): each cycle starts with the teeth in contact,
opens in ``OPENING_SHARE`` of the period, closes in ``CLOSING_SHARE`` (faster
than it opened) and rests in contact for the rest (the occlusal phase). The
chin drifts toward the working side while it opens, reaches its largest
lateral offset early in the closing stroke and comes back to the midline at
contact: in the frontal view a loop bulging toward the working side (the
teardrop chewing cycle described by Posselt and by Lund's reviews of
mastication).

Speech (:func:`speech_keys`): one key per viseme with its opening and
protrusion targets blended with its neighbours' by Cohen-Massaro dominance
functions (each viseme's influence decays exponentially with the distance in
time from its centre), which is how co-articulation pulls a short vowel
between two closures below its own target.

Pure numpy: no USD.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "CHEW_SIDES",
    "CLOSING_SHARE",
    "OPENING_SHARE",
    "VISEMES",
    "PHONEME_VISEMES",
    "PatternKeys",
    "chew_keys",
    "evaluate_keys",
    "speech_keys",
    "viseme_of",
]

CHEW_SIDES = ("left", "right", "alternate")

#: Shares of a chewing period: opening, then closing (shorter: the closing stroke is the faster one), then contact.
OPENING_SHARE = 0.42
CLOSING_SHARE = 0.30

#: Largest lateral offset of a chewing cycle as a share of the way from the midline to the far side, per unit
#: of amplitude (capped at the far side). On the fitted human_a rig, amplitude 0.35 (15 mm of opening) then
#: swings the chin 3 to 4 mm toward the working side, the lateral excursion reported for adult chewing;
#: 0.5 per unit gave only 0.6 to 1.1 mm, because sx moves the chin less the wider the jaw is open.
LATERAL_PER_AMPLITUDE = 1.5

#: Viseme -> (opening, protrusion, dominance): shares of the way from neutral to the widest opening and to the
#: full protrusion, and how strongly the viseme holds its target against its neighbours. Closures (PP, FF)
#: dominate, so a bilabial closes even between two open vowels.
VISEMES = {
    "sil": (0.00, 0.00, 1.0),
    "PP": (0.00, 0.00, 3.0),
    "FF": (0.04, 0.00, 2.5),
    "TH": (0.08, 0.00, 1.5),
    "DD": (0.10, 0.00, 1.2),
    "kk": (0.12, 0.00, 1.0),
    "CH": (0.08, 0.30, 1.5),
    "SS": (0.04, 0.10, 1.5),
    "nn": (0.08, 0.00, 1.0),
    "RR": (0.10, 0.20, 1.0),
    "aa": (0.40, 0.00, 1.0),
    "E": (0.25, 0.00, 1.0),
    "I": (0.15, 0.00, 1.0),
    "O": (0.30, 0.35, 1.0),
    "U": (0.12, 0.45, 1.0),
}

#: ARPAbet phonemes (stress digits dropped) -> the viseme that shows them, so a phoneme track from a
#: forced aligner can be given as it is.
PHONEME_VISEMES = {
    **dict.fromkeys(("P", "B", "M"), "PP"), **dict.fromkeys(("F", "V"), "FF"), **dict.fromkeys(("TH", "DH"), "TH"),
    **dict.fromkeys(("T", "D"), "DD"), **dict.fromkeys(("K", "G", "NG", "HH"), "kk"),
    **dict.fromkeys(("CH", "JH", "SH", "ZH"), "CH"), **dict.fromkeys(("S", "Z"), "SS"),
    **dict.fromkeys(("N", "L"), "nn"), **dict.fromkeys(("R", "ER"), "RR"),
    **dict.fromkeys(("AA", "AE", "AH", "AY", "AW"), "aa"), **dict.fromkeys(("EH", "EY"), "E"),
    **dict.fromkeys(("IH", "IY", "Y"), "I"), **dict.fromkeys(("AO", "OW", "OY"), "O"),
    **dict.fromkeys(("UH", "UW", "W"), "U"), "SIL": "sil", "SP": "sil",
}


def viseme_of(name: str) -> str | None:
    """The viseme of a viseme or ARPAbet phoneme name (``AH0`` -> ``aa``); None when it is neither."""
    if name in VISEMES:
        return name
    return PHONEME_VISEMES.get(name.rstrip("012").upper())


#: Decay rate of a viseme's dominance (1/s): its influence falls to 1/e 1/12 s (two frames at 24 fps) away.
DOMINANCE_RATE = 12.0


@dataclass(frozen=True)
class PatternKeys:
    """Keys per slider.

    Attributes
    ----------
    keys : dict of str to (ndarray (K,), ndarray (K,))
        ``"jaw:sx"``, ``"jaw:sy"``, ``"jaw:sz"`` -> (times in frames, strictly increasing; values in [0, 1]).
    description : str
        What made them, for the layer comment.
    """

    keys: dict
    description: str

    def span(self) -> tuple[float, float]:
        first = min(float(t[0]) for t, _ in self.keys.values())
        last = max(float(t[-1]) for t, _ in self.keys.values())
        return first, last

    def sample(self, times: ArrayLike) -> np.ndarray:
        """``(T, 3)`` sliders sx, sy, sz at ``times`` (frames)."""
        return np.column_stack([evaluate_keys(*self.keys[n], times) for n in ("jaw:sx", "jaw:sy", "jaw:sz")])


def evaluate_keys(key_times: ArrayLike, key_values: ArrayLike, times: ArrayLike) -> np.ndarray:
    """Flat-tangent cubic Hermite through the keys, held before the first and after the last.

    Parameters
    ----------
    key_times : array-like, shape (K,), strictly increasing
    key_values : array-like, shape (K,)
    times : array-like, shape (T,)

    Returns
    -------
    ndarray, shape (T,)
    """
    kt = np.asarray(key_times, dtype=np.float64)
    kv = np.asarray(key_values, dtype=np.float64)
    t = np.asarray(times, dtype=np.float64)
    if len(kt) == 1:
        return np.full(t.shape, kv[0])
    i = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, len(kt) - 2)
    u = np.clip((t - kt[i]) / (kt[i + 1] - kt[i]), 0.0, 1.0)
    return kv[i] + (kv[i + 1] - kv[i]) * (u * u * (3.0 - 2.0 * u))


def _check_neutral(neutral: ArrayLike) -> np.ndarray:
    s0 = np.asarray(neutral, dtype=np.float64).reshape(3)
    if not (np.isfinite(s0).all() and (s0 >= 0).all() and (s0 <= 1).all()):
        raise ValueError(f"neutral sliders must be in [0, 1], got {s0.tolist()}")
    return s0


def chew_keys(neutral: ArrayLike, *, side: str = "right", rate: float = 1.2, amplitude: float = 0.3,
              cycles: int = 8, fps: float = 24.0, start: float = 0.0, switch_every: int = 4) -> PatternKeys:
    """Keys of a chewing sequence.

    Parameters
    ----------
    neutral : array-like, shape (3,)
        Sliders of the rig's neutral pose (teeth in contact).
    side : {"left", "right", "alternate"}
        Working side (the subject's own left is +X, sx toward 0); alternate switches every ``switch_every`` cycles,
        starting on the right.
    rate : float
        Cycles per second (human chewing: 0.8 to 2 Hz).
    amplitude : float
        Opening per cycle, as a share of the way from neutral to the widest opening, in (0, 1].
    cycles : int
    fps : float
        Frames per second of the time codes.
    start : float
        Time code of the first contact.
    switch_every : int

    Returns
    -------
    PatternKeys

    Raises
    ------
    ValueError
        On a side, rate, amplitude, cycle count or fps out of range; or a cycle shorter than 4 frames.
    """
    s0 = _check_neutral(neutral)
    if side not in CHEW_SIDES:
        raise ValueError(f"side must be one of {', '.join(CHEW_SIDES)}, got {side!r}")
    if not (np.isfinite(rate) and rate > 0) or not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"rate and fps must be positive numbers, got {rate} and {fps}")
    if not 0 < amplitude <= 1:
        raise ValueError(f"amplitude must be in (0, 1], got {amplitude}")
    if int(cycles) != cycles or cycles < 1 or int(switch_every) != switch_every or switch_every < 1:
        raise ValueError(f"cycles and switch_every must be whole numbers >= 1, got {cycles} and {switch_every}")
    period = fps / rate
    if period < 4:
        raise ValueError(f"a cycle of {period:.2f} frames at {fps:g} fps is too short to key; lower the rate")
    lateral = min(1.0, LATERAL_PER_AMPLITUDE * amplitude)
    open_sy = s0[1] + amplitude * (1.0 - s0[1])
    tx, vx, ty, vy = [], [], [], []
    for k in range(int(cycles)):
        t0 = start + k * period
        if side == "alternate":
            working = "right" if (k // switch_every) % 2 == 0 else "left"
        else:
            working = side
        # Toward the working side: the far left is sx = 0, the far right sx = 1.
        far = 0.0 if working == "left" else 1.0
        peak_open = t0 + OPENING_SHARE * period
        contact = t0 + (OPENING_SHARE + CLOSING_SHARE) * period
        widest_side = peak_open + 0.3 * CLOSING_SHARE * period
        ty += [t0, peak_open, contact]
        vy += [s0[1], open_sy, s0[1]]
        tx += [t0, peak_open, widest_side, contact]
        vx += [s0[0], s0[0] + 0.55 * lateral * (far - s0[0]), s0[0] + lateral * (far - s0[0]), s0[0]]
    end = start + int(cycles) * period
    ty.append(end)
    vy.append(s0[1])
    tx.append(end)
    vx.append(s0[0])
    keys = {
        "jaw:sx": (np.array(tx), np.array(vx)),
        "jaw:sy": (np.array(ty), np.array(vy)),
        "jaw:sz": (np.array([start, end]), np.array([s0[2], s0[2]])),
    }
    return PatternKeys(keys, f"chewing, {side} side, {rate:g} Hz, amplitude {amplitude:g}, {int(cycles)} cycles")


def speech_keys(neutral: ArrayLike, times_s: ArrayLike, visemes: list[str], *, fps: float = 24.0,
                strength: float = 1.0) -> PatternKeys:
    """Keys for a viseme track, co-articulated.

    Parameters
    ----------
    neutral : array-like, shape (3,)
    times_s : array-like, shape (N,)
        Viseme centres in seconds, strictly increasing.
    visemes : list of str
        Names of :data:`VISEMES` (case-sensitive as listed; ``sil`` for silence) or ARPAbet phonemes
        (:data:`PHONEME_VISEMES`, with or without a stress digit).
    fps : float
    strength : float
        Scales the opening and protrusion targets (0 to 2; 1 is conversational speech).

    Returns
    -------
    PatternKeys
        One key per viseme on sy and sz (the targets blended with the neighbours'), sx held at neutral.

    Raises
    ------
    ValueError
        On an unknown viseme (naming its index), times not increasing, or too few visemes.
    """
    s0 = _check_neutral(neutral)
    t = np.asarray(times_s, dtype=np.float64)
    if len(t) < 2 or len(t) != len(visemes):
        raise ValueError(f"need at least two visemes with one time each, got {len(t)} times for {len(visemes)} visemes")
    if not np.isfinite(t).all() or np.any(np.diff(t) <= 0):
        raise ValueError("viseme times must be finite and strictly increasing")
    if not 0 < strength <= 2:
        raise ValueError(f"strength must be in (0, 2], got {strength}")
    resolved = [viseme_of(name) for name in visemes]
    for i, (name, viseme) in enumerate(zip(visemes, resolved)):
        if viseme is None:
            raise ValueError(f"viseme {i} ({name!r}) is neither one of {', '.join(VISEMES)} nor an ARPAbet phoneme")
    targets = np.array([VISEMES[n][:2] for n in resolved]) * strength
    dominance = np.array([VISEMES[n][2] for n in resolved])
    # D_j(t_i) = alpha_j exp(-rate |t_i - t_j|); each key is the dominance-weighted mean of all targets.
    weights = dominance[None, :] * np.exp(-DOMINANCE_RATE * np.abs(t[:, None] - t[None, :]))
    blended = np.clip((weights @ targets) / weights.sum(axis=1, keepdims=True), 0.0, 1.0)
    frames = t * fps
    sy = s0[1] + blended[:, 0] * (1.0 - s0[1])
    sz = s0[2] + blended[:, 1] * (1.0 - s0[2])
    keys = {
        "jaw:sx": (frames[[0, -1]], np.array([s0[0], s0[0]])),
        "jaw:sy": (frames, sy),
        "jaw:sz": (frames, sz),
    }
    return PatternKeys(keys, f"speech, {len(visemes)} visemes over {t[-1] - t[0]:.2f} s")
