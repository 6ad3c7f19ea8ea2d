"""Exceptions raised by usdjaw.

Every error a user can cause derives from :class:`UsdjawError`, so a pipeline
script can catch one type. Messages name the file, the item (frame, key,
prim) and what to do about it.
"""

from __future__ import annotations

__all__ = [
    "UsdjawError",
    "InputError",
    "CorpusError",
    "LandmarkError",
    "MeshError",
    "CurveError",
    "CaptureError",
    "FitError",
    "OutputExistsError",
    "OutputError",
    "OutOfMemoryError",
    "UsdjawWarning",
]


class UsdjawError(Exception):
    """Root of every error usdjaw raises on purpose."""


class InputError(UsdjawError, ValueError):
    """An input file or array is malformed."""


class CorpusError(InputError):
    """A corpus of jaw poses is malformed (shape, NaN, non-rigid, pickled)."""


class LandmarkError(InputError):
    """A landmarks file is malformed or geometrically degenerate."""


class MeshError(InputError):
    """A mesh cannot be read or is empty."""


class CurveError(InputError):
    """A slider or chin curves CSV is malformed."""


class CaptureError(InputError):
    """Capture images, cameras, cube layout or calibration views are missing, malformed or insufficient."""


class FitError(UsdjawError):
    """A fit cannot be set up or did not converge."""


class OutputExistsError(UsdjawError, FileExistsError):
    """An output file exists and ``--force`` was not given."""


class OutputError(UsdjawError, OSError):
    """An output cannot be written there (a folder, read-only, one of the inputs, full disk)."""


class OutOfMemoryError(UsdjawError, MemoryError):
    """The machine ran out of memory on an input (the message names it and its size, e.g. a mesh's vertex count)."""


class UsdjawWarning(UserWarning):
    """Something was corrected on the way (e.g. sliders clamped into [0, 1])."""
