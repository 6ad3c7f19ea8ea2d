"""The jaw coordinate frame of paper §3.1."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from usdjaw.solve.transforms import check_points, rigid_from_rotation_translation

__all__ = ["MIN_CONDYLE_DISTANCE_MM", "jaw_axes", "jaw_frame", "frame_with_origin"]

#: Condyles closer than this cannot define the jaw's x-axis.
MIN_CONDYLE_DISTANCE_MM = 1.0


def jaw_axes(condyle_left: ArrayLike, condyle_right: ArrayLike, reference_point: ArrayLike) -> np.ndarray:
    """Rotation of the jaw frame: columns x, y, z in skull space.

    x runs from the right condyle to the left one; z is orthogonal to x and
    points from the condyle midpoint towards the reference point; ``y = z × x``
    (roughly up).

    Parameters
    ----------
    condyle_left, condyle_right, reference_point : array-like, shape (3,)

    Returns
    -------
    axes : ndarray, shape (3, 3)

    Raises
    ------
    ValueError
        When the condyles coincide or the reference point lies on the
        intercondylar axis.
    """
    left = check_points(condyle_left, "condyle_left")
    right = check_points(condyle_right, "condyle_right")
    ref = check_points(reference_point, "reference_point")
    for name, arr in (("condyle_left", left), ("condyle_right", right), ("reference_point", ref)):
        if arr.shape != (3,):
            raise ValueError(f"{name} must have shape (3,), got {arr.shape}")
    span = left - right
    width = _norm(span)
    if width < MIN_CONDYLE_DISTANCE_MM:
        raise ValueError(
            f"the condyles are {width:.3g} mm apart; they must be at least "
            f"{MIN_CONDYLE_DISTANCE_MM} mm apart to define the jaw's x-axis"
        )
    x = span / width
    forward = ref - 0.5 * (left + right)
    forward = forward - x * _dot(forward, x)
    reach = _norm(forward)
    if reach < MIN_CONDYLE_DISTANCE_MM:
        raise ValueError(
            f"the reference point is {reach:.3g} mm from the intercondylar axis; "
            "it must lie in front of the condyles"
        )
    z = forward / reach
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    # Written out, not BLAS: ddot kernels differ per CPU (FMA or not) in the
    # last bit, and the frame reaches every layer usdjaw writes. Measured: the
    # same landmarks gave frames 1 ulp apart on two machines through np.dot.
    return float(a[0]) * float(b[0]) + float(a[1]) * float(b[1]) + float(a[2]) * float(b[2])


def _norm(v: np.ndarray) -> float:
    return math.sqrt(_dot(v, v))


def jaw_frame(condyle_left: ArrayLike, condyle_right: ArrayLike, reference_point: ArrayLike) -> np.ndarray:
    """The jaw frame C: axes of :func:`jaw_axes`, origin halfway between the condyles.

    Parameters
    ----------
    condyle_left, condyle_right, reference_point : array-like, shape (3,)

    Returns
    -------
    frame : ndarray, shape (4, 4)
    """
    axes = jaw_axes(condyle_left, condyle_right, reference_point)
    origin = 0.5 * (np.asarray(condyle_left, float) + np.asarray(condyle_right, float))
    return rigid_from_rotation_translation(axes, origin)


def frame_with_origin(frame: ArrayLike, origin: ArrayLike) -> np.ndarray:
    """``C(o)``: the frame's axes with another origin (paper §5).

    Parameters
    ----------
    frame : array-like, shape (4, 4)
    origin : array-like, shape (3,)

    Returns
    -------
    frame : ndarray, shape (4, 4)
    """
    out = np.array(frame, dtype=np.float64)
    out[:3, 3] = origin
    return out
