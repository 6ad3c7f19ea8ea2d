"""Viseme tracks: CSV ``time,viseme`` (seconds, name), one viseme centre per line.

Lip-sync tools export such tracks (Oculus/Meta viseme names: ``sil``, ``PP``,
``FF``, ``TH``, ``DD``, ``kk``, ``CH``, ``SS``, ``nn``, ``RR``, ``aa``, ``E``,
``I``, ``O``, ``U``) or ARPAbet phonemes (``AH0``, ``M``). ``usdjaw pattern speech`` turns one into jaw keys
(``usdjaw.solve.patterns.speech_keys``).
"""

from __future__ import annotations

import csv
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from usdjaw.errors import CurveError

__all__ = ["read_visemes"]


def read_visemes(path: os.PathLike | str, known: Callable[[str], object] | None = None,
                 hint: str = "") -> tuple[np.ndarray, list[str]]:
    """Read a viseme track.

    Parameters
    ----------
    path : path-like
    known : callable, optional
        Tells whether a name is accepted (falsy: refused, naming the line).
    hint : str
        What the names may be, for that message.

    Returns
    -------
    times : ndarray, shape (N,)
        Seconds, strictly increasing.
    visemes : list of str

    Raises
    ------
    CurveError
        Naming the file and the line.
    """
    path = Path(path)
    try:
        rows = list(csv.reader(path.read_text(encoding="utf-8-sig").splitlines()))
    except (FileNotFoundError, IsADirectoryError, UnicodeDecodeError):
        raise CurveError(f"{path}: viseme CSV not found or not text; give a 'time,viseme' CSV") from None
    if not rows or [c.strip().lower() for c in rows[0]] != ["time", "viseme"]:
        raise CurveError(f"{path}: line 1: the header must be 'time,viseme' (seconds, viseme name)")
    times, names = [], []
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != 2:
            raise CurveError(f"{path}: line {line}: {len(row)} fields; expected time,viseme")
        try:
            t = float(row[0])
        except ValueError:
            raise CurveError(f"{path}: line {line}: time {row[0]!r} is not a number of seconds") from None
        if not np.isfinite(t) or (times and t <= times[-1]):
            raise CurveError(f"{path}: line {line}: time {row[0]!r} must be finite and after the previous line's")
        name = row[1].strip()
        if known is not None and not known(name):
            raise CurveError(f"{path}: line {line}: unknown viseme {name!r}; use {hint or 'a known viseme'}")
        times.append(t)
        names.append(name)
    if len(times) < 2:
        raise CurveError(f"{path}: needs at least two visemes")
    return np.array(times), names
