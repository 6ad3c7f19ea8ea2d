"""The hysteresis state h of a jaw track: a filtered direction of the opening (docs/design-notes.md#hysteresis).

Opening and closing through the same chin point, real condyles take
different paths. The hysteresis-aware rig (:mod:`usdjaw.solve.hysteresis_rig`)
takes that as a fourth input ``h`` in [0, 1]: 0 on the opening branch, 1 on
the closing branch, 1/2 at rest and while the jaw turns around. This module
gives ``h`` per frame from a track's own motion:

1. an *opening coordinate* per frame: for the rig, the hinge angle of its
   plain map Phi0 at the frame's chin point (rad, growing as the jaw opens),
   so chin tracks, slider tracks and curves authored on the rig all use the
   same one;
2. its velocity ``v`` (per second) through a smoothing derivative filter:
   zero-phase (a Gaussian derivative, for a whole take) or causal (two
   one-sided exponential stages, for live input, lagging by about
   ``smoothing``), time constant ``smoothing`` seconds;
3. ``h = (1 - tanh(v / rate)) / 2``, with ``rate`` at least
   :data:`NOISE_FACTOR` times the velocity noise the filter lets through
   (estimated from the track itself), so measurement noise cannot flip the
   state: on a still jaw ``|h - 1/2|`` stays below ``tanh(1) / 2`` (0.38) in
   99.7 % of the frames, where a raw sign chatters between 0 and 1.

Pure math: numpy and scipy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.ndimage import gaussian_filter1d
from scipy.signal import lfilter

from usdjaw.errors import InputError

__all__ = ["HysteresisFilter", "opening_velocity", "velocity_noise", "hysteresis_state", "NOISE_FACTOR",
           "NOISE_SECONDS", "DEFAULT_SMOOTHING", "RATE_CANDIDATES"]

#: The rate is at least this many standard deviations of the filtered velocity noise.
NOISE_FACTOR = 3.0
#: Time constant (s) of the velocity filter: 0.1 s is 2.4 frames at 24 fps, short against a
#: chewing cycle (~0.7 s) and long enough to average the noise of 5 frames.
DEFAULT_SMOOTHING = 0.1
#: Time constant (s) of the causal running noise estimate.
NOISE_SECONDS = 2.0
#: Opening speeds (rad/s of the hinge angle) at which h is 0.12 / 0.88, tried by the fit (held-out error):
#: a jaw opens its ~0.5 rad in about 0.3-1 s, so the branch changes over a few percent of that speed.
RATE_CANDIDATES = (0.02, 0.04, 0.08, 0.16, 0.32, 0.64)


def _track(opening: ArrayLike, fps: float) -> tuple[np.ndarray, float]:
    x = np.asarray(opening, dtype=np.float64)
    if x.ndim != 1:
        raise InputError(f"the opening coordinate must be one value per frame, shape (F,); got {x.shape}")
    if not np.all(np.isfinite(x)):
        bad = int(np.flatnonzero(~np.isfinite(x))[0])
        raise InputError(f"opening coordinate frame {bad} is not finite; give a finite track")
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"fps must be a number > 0; got {fps!r}")
    return x, float(fps)


def opening_velocity(opening: ArrayLike, fps: float, smoothing: float = DEFAULT_SMOOTHING,
                     causal: bool = False) -> np.ndarray:
    """Filtered velocity (units per second) of an opening coordinate track.

    Parameters
    ----------
    opening : array-like, shape (F,)
    fps : float
        Frames per second of the track.
    smoothing : float
        Time constant (s): the Gaussian's sigma, or the two exponential stages' summed time constants.
    causal : bool
        Only past frames (live input, lags by about ``smoothing``) instead of zero-phase.

    Returns
    -------
    ndarray, shape (F,)
        Zero for a track of one frame.
    """
    x, fps = _track(opening, fps)
    if len(x) < 2:
        return np.zeros(len(x))
    frames = max(smoothing * fps, 1e-6)
    if not causal:
        return gaussian_filter1d(x, frames, order=1, mode="nearest") * fps
    step = np.diff(x, prepend=x[0]) * fps
    # Two first-order stages of half the time constant each (their lags add up to ``smoothing``): the
    # first smooths the steps, the second the corner the first leaves.
    a = float(np.exp(-2.0 / frames))
    v = lfilter([1.0 - a], [1.0, -a], step)
    return lfilter([1.0 - a], [1.0, -a], v)


def _impulse_gain(fps: float, smoothing: float, causal: bool) -> float:
    """Root sum of squares of the velocity filter's impulse response: white noise sigma -> velocity sigma."""
    n = int(max(8 * smoothing * fps, 8)) * 2 + 1
    impulse = np.zeros(n)
    impulse[n // 2] = 1.0
    return float(np.sqrt(np.sum(opening_velocity(impulse, fps, smoothing, causal) ** 2)))


def velocity_noise(opening: ArrayLike, fps: float, smoothing: float = DEFAULT_SMOOTHING,
                   causal: bool = False) -> np.ndarray:
    """Standard deviation (units/s) of the filtered velocity that the track's own noise would give, (F,).

    The noise per frame is estimated from fourth differences, where white
    noise grows (by sqrt(70)) and smooth motion vanishes: on a synthetic
    corpus (0.02 mm noise) the second differences gave 7.0e-4 rad with the
    noise and 6.0e-4 without (the motion's own curvature), the fourth
    3.5e-4 and 0.7e-4. It is carried through the filter by the root sum of
    squares of its impulse response. Zero-phase: one robust figure for the
    track (1.4826 MAD); causal: a running mean of |d4| over the past
    (time constant :data:`NOISE_SECONDS`, times sqrt(pi / 2) for a Gaussian),
    so the state of a frame never depends on later frames.
    """
    x, fps = _track(opening, fps)
    if len(x) < 5:
        return np.zeros(len(x))
    d4 = np.diff(x, 4) / np.sqrt(70.0)
    gain = _impulse_gain(fps, smoothing, causal)
    if not causal:
        sigma = 1.4826 * float(np.median(np.abs(d4 - np.median(d4))))
        return np.full(len(x), sigma * gain)
    a = float(np.exp(-1.0 / (NOISE_SECONDS * fps)))
    mean_abs = lfilter([1.0 - a], [1.0, -a], np.abs(d4)) / (1.0 - a ** np.arange(1, len(d4) + 1))
    sigma = np.concatenate([np.full(4, mean_abs[0]), mean_abs]) * np.sqrt(np.pi / 2.0)
    return sigma * gain


def hysteresis_state(velocity: ArrayLike, rate: ArrayLike) -> np.ndarray:
    """h = (1 - tanh(v / rate)) / 2 in [0, 1]: 0 opening fast, 1 closing fast, 1/2 at rest, (F,).

    ``rate`` is one number > 0 or one per frame.
    """
    v = np.asarray(velocity, dtype=np.float64)
    rate = np.asarray(rate, dtype=np.float64)
    if not (np.all(np.isfinite(rate)) and np.all(rate > 0)):
        raise InputError(f"the hysteresis rate must be a number > 0; got {rate!r}")
    return 0.5 * (1.0 - np.tanh(v / rate))


@dataclass(frozen=True)
class HysteresisFilter:
    """The filter from an opening coordinate track to h (module docstring).

    Attributes
    ----------
    rate : float
        Opening speed (units/s; rad/s of the hinge angle for the rig) at which h is (1 -/+ tanh(1)) / 2.
    smoothing : float
        Time constant of the velocity filter (s).
    """

    rate: float
    smoothing: float = DEFAULT_SMOOTHING

    def __post_init__(self) -> None:
        for name in ("rate", "smoothing"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"HysteresisFilter.{name} must be a number > 0; got {value!r}")

    def effective_rate(self, opening: ArrayLike, fps: float, causal: bool = False) -> np.ndarray:
        """``rate`` per frame (F,), raised to :data:`NOISE_FACTOR` times the track's velocity noise where larger."""
        return np.maximum(self.rate, NOISE_FACTOR * velocity_noise(opening, fps, self.smoothing, causal))

    def state(self, opening: ArrayLike, fps: float, causal: bool = False) -> np.ndarray:
        """h per frame (F,) of an opening coordinate track at ``fps``."""
        v = opening_velocity(opening, fps, self.smoothing, causal)
        return hysteresis_state(v, self.effective_rate(opening, fps, causal))
