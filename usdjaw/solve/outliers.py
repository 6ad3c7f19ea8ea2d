"""Outlier frames of a jaw-pose corpus: tracking glitches found before the fits (docs/design-notes.md#outlier-frames).

A corpus is a time series at capture rate, and the jaw is a rigid body
whose landmarks move smoothly from frame to frame. A tracking glitch (a
marker mismatch, a swapped or jumped bone) moves one frame's pose away from
the trajectory of its neighbours. The test here is temporal:

1. Every pose moves the chin and both condyles (three points of the whole
   bone: a rotation about the chin still moves the condyles).
2. Each frame is predicted from its neighbours alone: a quadratic in time
   through the :data:`NEIGHBOURS` nearest kept frames before and after (the
   frame itself is left out), fitted per coordinate by least squares. The
   residual is the largest distance of the three points to their predictions.
3. A frame on a real turn (a tooth contact, a reversal) lies on the smooth
   piece before it or on the one after it: when one side's linear
   extrapolation misses it by less than :data:`KINK_FRACTION` of its
   residual, it is kept.
4. Otherwise a frame is an outlier when its residual exceeds both
   :data:`TEMPORAL_MM` and :data:`LOCAL_FACTOR` times the robust spread
   (median) of the residuals of the :data:`LOCAL_WINDOW` frames around it,
   and it is the worst such frame of its neighbourhood. Outliers found are
   left out of their neighbours' predictions and the test is repeated, so a
   large glitch does not condemn the frames next to it (a frame condemned
   next to a glitch found later is re-admitted once it agrees with its
   clean neighbours).

Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from usdjaw.solve.transforms import transform_points

__all__ = ["NEIGHBOURS", "TEMPORAL_MM", "LOCAL_FACTOR", "LOCAL_WINDOW", "KINK_FRACTION", "RejectedFrame",
           "find_outliers", "temporal_residuals", "one_sided_residuals"]

#: Kept frames on each side that predict a frame (a quadratic through 2 + 2 frames).
NEIGHBOURS = 2

#: Smallest residual (mm) that makes an outlier. On the synthetic presets' clean corpora (3000-9000
#: frames, several seeds, fast speech and chewing included) a frame lies 0.05 mm from its neighbours'
#: quadratic at the median and 0.3 mm at the 99th percentile; the worst frames that are not turns
#: (see :data:`KINK_FRACTION`) reach 0.91 mm. Tracking noise is near 0.02 mm. 0.95 mm stays above all
#: real movement seen; glitches of 1 mm and more stand out (those just above 1 mm can be missed when
#: they point along the local prediction error). 0.85 mm would catch those too but rejected a real
#: frame of one clean corpus.
TEMPORAL_MM = 0.95

#: A residual must also be this many times the median residual around the frame: in fast
#: movements (chewing, speech) the prediction error of clean frames is larger.
LOCAL_FACTOR = 8.0

#: Frames (each side) over which the local median residual is taken.
LOCAL_WINDOW = 12

#: A frame is a real turn, not a glitch, when one side's linear extrapolation misses it by less than
#: this fraction of the two-sided residual. A tooth contact or a reversal ends one smooth piece and
#: starts another: the frame lies on one of them (clean kinks measure 0.14-0.19), whereas a glitch
#: is off both (0.65 and more for isolated glitches of 1-5 mm).
KINK_FRACTION = 0.4

_MAX_ROUNDS = 20


@dataclass(frozen=True)
class RejectedFrame:
    """One outlier frame.

    Attributes
    ----------
    frame : int
        Index in the corpus.
    distance_mm : float
        Largest distance of the chin or a condyle to its neighbours' prediction.
    reason : str
    """

    frame: int
    distance_mm: float
    reason: str

    def to_dict(self) -> dict:
        return {"frame": int(self.frame), "distance_mm": float(self.distance_mm), "reason": self.reason}


def _bone_points(poses: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(F, P*3) positions of the landmark ``points`` (P, 3) under every pose."""
    return np.concatenate([transform_points(poses, p) for p in points], axis=1)


def temporal_residuals(x: np.ndarray, kept: np.ndarray, neighbours: int = NEIGHBOURS) -> np.ndarray:
    """Distance of every frame to the quadratic through its nearest kept neighbours, (F,).

    Parameters
    ----------
    x : ndarray, shape (F, 3 P)
        P landmark points per frame.
    kept : ndarray of bool, shape (F,)
        Frames that may predict others.
    neighbours : int
        Kept frames taken on each side.

    Returns
    -------
    residuals : ndarray, shape (F,)
        Largest point distance, mm; 0 where too few neighbours exist.
    """
    f_count = len(x)
    index = np.flatnonzero(kept)
    pos = np.searchsorted(index, np.arange(f_count))  # first kept index >= f
    out = np.zeros(f_count)
    cols = []
    for side in range(1, neighbours + 1):
        cols.append(pos - side)  # before
        cols.append(pos + side - 1)  # at or after
    nb = np.stack(cols, axis=1)  # (F, 2n) positions into index
    # A kept frame f sits at index[pos]: skip it on the "after" side.
    self_kept = (pos < len(index)) & (index[np.minimum(pos, len(index) - 1)] == np.arange(f_count))
    nb[:, 1::2] += self_kept[:, None]
    valid = (nb >= 0) & (nb < len(index))
    frames = index[np.clip(nb, 0, max(len(index) - 1, 0))] if len(index) else np.zeros_like(nb)
    t = (frames - np.arange(f_count)[:, None]).astype(np.float64)
    w = valid.astype(np.float64)
    vander = np.stack([np.ones_like(t), t, t * t], axis=2) * w[..., None]  # (F, 2n, 3)
    normal = np.einsum("fki,fkj->fij", vander, vander) + 1e-9 * np.eye(3)
    rhs = np.einsum("fki,fkc->fic", vander, x[frames] * w[..., None])
    enough = valid.sum(axis=1) >= 3
    coef = np.linalg.solve(normal[enough], rhs[enough])  # (F', 3, C)
    pred = coef[:, 0, :]  # value at t = 0
    diff = (x[enough] - pred).reshape(int(enough.sum()), -1, 3)
    out[enough] = np.linalg.norm(diff, axis=2).max(axis=1)
    return out


def one_sided_residuals(x: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """Distance of every frame to the better of its two one-sided linear extrapolations, (F,).

    Each side's line runs through the two nearest kept frames on that side
    (the frame itself left out); inf where a side has fewer than two.

    Parameters
    ----------
    x : ndarray, shape (F, 3 P)
    kept : ndarray of bool, shape (F,)

    Returns
    -------
    residuals : ndarray, shape (F,)
        Largest point distance, mm, of the closer side.
    """
    f_count = len(x)
    index = np.flatnonzero(kept)
    frames = np.arange(f_count)
    best = np.full(f_count, np.inf)
    if len(index) < 2:
        return best
    before = np.searchsorted(index, frames, side="left") - 1  # last kept < f
    after = np.searchsorted(index, frames, side="right")  # first kept > f
    for near, far, ok in ((before, before - 1, before - 1 >= 0), (after, after + 1, after + 1 < len(index))):
        i1, i2 = index[np.clip(near, 0, len(index) - 1)], index[np.clip(far, 0, len(index) - 1)]
        step = np.where(ok, (frames - i1) / np.where(i1 == i2, 1, i1 - i2), 0.0)[:, None]
        pred = x[i1] + step * (x[i1] - x[i2])
        dist = np.linalg.norm((x - pred).reshape(f_count, -1, 3), axis=2).max(axis=1)
        best = np.minimum(best, np.where(ok, dist, np.inf))
    return best


def _local_median(r: np.ndarray, kept: np.ndarray, half: int) -> np.ndarray:
    """Median of the kept residuals within ``half`` frames of each frame (the frame itself left out)."""
    padded = np.pad(np.where(kept, r, np.nan), half, constant_values=np.nan)
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1).copy()
    windows[:, half] = np.nan
    return np.nan_to_num(np.nanmedian(windows, axis=1), nan=0.0)


def find_outliers(poses: ArrayLike, points: ArrayLike) -> list[RejectedFrame]:
    """Frames of a pose corpus that disagree with their neighbours in time (module docstring).

    Parameters
    ----------
    poses : array_like, shape (F, 4, 4)
        Jaw poses relative to the skull, in capture order.
    points : array_like, shape (P, 3)
        Landmarks of the bone at neutral, mm (the chin and the condyles).

    Returns
    -------
    list of RejectedFrame
        In frame order; empty for a clean corpus.
    """
    poses = np.asarray(poses, dtype=np.float64)
    x = _bone_points(poses, np.asarray(points, dtype=np.float64).reshape(-1, 3))
    kept = np.ones(len(x), dtype=bool)
    n = NEIGHBOURS
    for _ in range(_MAX_ROUNDS):
        r = temporal_residuals(x, kept, n)
        limit = np.maximum(TEMPORAL_MM, LOCAL_FACTOR * _local_median(r, kept, LOCAL_WINDOW))
        kink = one_sided_residuals(x, kept) < KINK_FRACTION * r
        score = np.where(kept & ~kink, r / limit, 0.0)
        peak = np.lib.stride_tricks.sliding_window_view(np.pad(score, n), 2 * n + 1).max(axis=1)
        new = np.flatnonzero((score > 1.0) & (score >= peak))
        # A frame condemned next to a glitch found later comes back once its neighbours are clean.
        back = np.flatnonzero(~kept & ((r <= limit) | kink))
        if not len(new) and not len(back):
            break
        kept[new] = False
        kept[back] = True
    # Distances against the final, clean neighbours.
    final = temporal_residuals(x, kept, n)
    return [
        RejectedFrame(f, float(final[f]), f"off its neighbours' trajectory in time by {final[f]:.2f} mm "
                      f"(limit {TEMPORAL_MM} mm)")
        for f in np.flatnonzero(~kept).tolist()
    ]
