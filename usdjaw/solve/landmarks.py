"""The three landmarks every rig starts from, as one value: condyles, chin, and what follows from them.

A :class:`Landmarks` holds the left and right condyle centres and the chin
reference point in millimetres, skull space (docs/conventions.md), checked
once when it is made. It knows what the rest of usdjaw derives from them: the
jaw frame C (paper §3.1), the jaw's reach and length, the front-weighted
vertex weights of the error metric. It is also a read-only mapping from the
names ``condyle_left``, ``condyle_right`` and ``chin`` to the points, the
shape of the landmarks JSON file, so ``landmarks["chin"]`` and
``landmarks.chin`` are the same array.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from usdjaw.solve.frame import jaw_frame
from usdjaw.solve.vertex_error import vertex_weights

__all__ = ["LANDMARK_NAMES", "Landmarks", "check_landmarks"]

#: The landmarks' names, in file order.
LANDMARK_NAMES = ("condyle_left", "condyle_right", "chin")


def _point(value: ArrayLike, name: str) -> np.ndarray:
    arr = np.array(value, dtype=np.float64)
    if arr.shape != (3,) or not np.isfinite(arr).all():
        raise ValueError(f"landmark {name!r} must be three finite numbers (x, y, z) in mm, got shape {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Landmarks(Mapping):
    """Condyle centres and chin reference point, mm, skull space.

    Parameters
    ----------
    condyle_left, condyle_right, chin : array-like, shape (3,)
        The subject's left condyle centre (+X side), right condyle centre, and
        the chin reference point p (at the neutral pose, teeth together).

    Raises
    ------
    ValueError
        For a point that is not three finite numbers, or landmarks that do
        not define a jaw frame (condyles closer than 1 mm, chin on their axis).
    """

    condyle_left: np.ndarray
    condyle_right: np.ndarray
    chin: np.ndarray

    def __post_init__(self) -> None:
        for name in LANDMARK_NAMES:
            object.__setattr__(self, name, _point(getattr(self, name), name))
        object.__setattr__(self, "_frame", jaw_frame(self.condyle_left, self.condyle_right, self.chin))
        self._frame.setflags(write=False)

    # -- the mapping of the JSON file
    def __getitem__(self, name: str) -> np.ndarray:
        if name not in LANDMARK_NAMES:
            raise KeyError(name)
        return getattr(self, name)

    def __iter__(self) -> Iterator[str]:
        return iter(LANDMARK_NAMES)

    def __len__(self) -> int:
        return len(LANDMARK_NAMES)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Mapping):
            return NotImplemented
        return set(other) == set(LANDMARK_NAMES) and all(np.array_equal(self[k], other[k]) for k in LANDMARK_NAMES)

    __hash__ = None  # mutable-looking arrays inside: not a dict key

    def __repr__(self) -> str:
        points = ", ".join(f"{k}={np.round(self[k], 3).tolist()}" for k in LANDMARK_NAMES)
        return f"Landmarks({points})"

    # -- what follows from them
    @property
    def frame(self) -> np.ndarray:
        """The jaw frame C, shape (4, 4): origin between the condyles, x to the left one, z towards the chin."""
        return self._frame

    @property
    def condyle_midpoint(self) -> np.ndarray:
        """Halfway between the condyles, shape (3,)."""
        return self.frame[:3, 3]

    @property
    def reach(self) -> float:
        """Distance from the condyle midpoint to the chin, mm (the rotation scale of the fits)."""
        return float(np.linalg.norm(self.chin - self.condyle_midpoint))

    @property
    def condyle_width(self) -> float:
        """Distance between the condyle centres, mm."""
        return float(np.linalg.norm(self.condyle_left - self.condyle_right))

    def vertex_weights(self, vertices: ArrayLike) -> np.ndarray:
        """The error metric's front-weighted vertex weights (1 at the condyles to 5 at the chin), sum 1.

        Parameters
        ----------
        vertices : array-like, shape (N, 3)

        Returns
        -------
        weights : ndarray, shape (N,)
        """
        return vertex_weights(vertices, self.frame, self.chin)

    def scaled(self, factor: float) -> "Landmarks":
        """The same landmarks with every coordinate multiplied by ``factor`` (a unit change)."""
        return Landmarks(*(self[k] * factor for k in LANDMARK_NAMES))

    def as_dict(self) -> dict[str, list[float]]:
        """Plain lists, as the landmarks JSON stores them (mm)."""
        return {k: [float(v) for v in self[k]] for k in LANDMARK_NAMES}


def check_landmarks(landmarks: Mapping | Landmarks) -> Landmarks:
    """``landmarks`` as :class:`Landmarks`: a Landmarks itself, or any mapping of the three names to points.

    Raises
    ------
    ValueError
        Naming a missing landmark or a malformed point.
    """
    if isinstance(landmarks, Landmarks):
        return landmarks
    if not isinstance(landmarks, Mapping):
        raise ValueError(f"landmarks must be a Landmarks or a mapping of {', '.join(LANDMARK_NAMES)}; "
                         f"got {type(landmarks).__name__}")
    missing = [k for k in LANDMARK_NAMES if k not in landmarks]
    if missing:
        raise ValueError(f"landmarks lack {', '.join(missing)}; each is a point (x, y, z) in mm")
    return Landmarks(*(landmarks[k] for k in LANDMARK_NAMES))
