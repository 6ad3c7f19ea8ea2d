"""The jaw coordinate frame of paper §3.1."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from usdjaw.solve.transforms import check_points, rigid_from_rotation_translation

__all__ = ["MIN_CONDYLE_DISTANCE_MM", "jaw_axes", "axes_from_x_and_hint", "jaw_frame", "frame_with_origin"]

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
    axes, reach = axes_from_x_and_hint(x, ref - 0.5 * (left + right), along="z")
    if reach < MIN_CONDYLE_DISTANCE_MM:
        raise ValueError(
            f"the reference point is {reach:.3g} mm from the intercondylar axis; "
            "it must lie in front of the condyles"
        )
    return axes


def axes_from_x_and_hint(x: np.ndarray, hint: ArrayLike, along: str = "z") -> tuple[np.ndarray, float]:
    """Right-handed orthonormal axes from a unit x axis and a hint for one more axis.

    The hint's part orthogonal to x, normalised, becomes the ``along`` axis;
    the third axis completes a right-handed frame (``y = z × x`` or
    ``z = x × y``). The jaw frame of :func:`jaw_axes` takes the direction to
    the reference point as the z hint; the synthetic subject's modelling
    frame (:mod:`usdjaw.capture.synthetic.bone_anatomy`) takes skull-up as the
    y hint. The two differ by a rotation about x, so each keeps its hint.

    Parameters
    ----------
    x : ndarray, shape (3,)
        Unit x axis.
    hint : array-like, shape (3,)
        Roughly the direction of axis ``along``; must not be parallel to x.
    along : {"y", "z"}

    Returns
    -------
    axes : ndarray, shape (3, 3)
        Columns x, y, z.
    reach : float
        Length of the hint's part orthogonal to x. Callers reject a reach
        too small to define the axis; at 0 the axes are NaN.
    """
    if along not in ("y", "z"):
        raise ValueError(f"along must be 'y' or 'z', got {along!r}")
    rejection = np.asarray(hint, dtype=np.float64)
    rejection = rejection - x * _dot(rejection, x)
    reach = _norm(rejection)
    with np.errstate(divide="ignore", invalid="ignore"):
        second = rejection / reach
    if along == "z":
        return np.stack([x, np.cross(second, x), second], axis=1), reach
    return np.stack([x, second, np.cross(x, second)], axis=1), reach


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
