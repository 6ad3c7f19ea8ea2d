"""Cross-checks between inputs that each look fine alone: do landmarks, mesh and corpus share units?

A landmarks file declared in cm but written in mm, a mandible exported in
metres, a corpus with metre translations: each file passes its own reader,
and the fit then runs for minutes and fails far away ("no protrusion"), or
succeeds 400 mm off. These checks run before any work and name both files
and the unit the numbers most likely are in. See docs/file-formats.md.
"""

from __future__ import annotations

import warnings

import numpy as np

from usdjaw.errors import InputError, MeshError, UsdjawWarning
from usdjaw.io.landmarks import UNITS_TO_MM, likely_units
from usdjaw.solve.landmarks import check_landmarks as as_landmarks

__all__ = ["HUMAN_MANDIBLE_MM", "CREATURE_MANDIBLE_MM", "check_mesh_size", "check_mesh_matches_landmarks",
           "check_corpus_matches_landmarks"]

#: Bounding-box diagonals (mm) of a human mandible: ~175 mm for the synthetic humans, with room for
#: small and large adults and for meshes that include some teeth or soft tissue.
HUMAN_MANDIBLE_MM = (80.0, 300.0)

#: Bounding-box diagonals (mm) a creature's mandible may have: a small rodent to a large dinosaur.
CREATURE_MANDIBLE_MM = (10.0, 3000.0)

#: The diagonal a human mandible typically has (mm), for guessing the unit of one that is not.
_TYPICAL_MANDIBLE_MM = 175.0

#: Mesh bounding-box diagonal over the condyle-to-chin distance: 1.2-1.6 for the
#: synthetic humans and the creature; outside this range the mesh is in other units.
MESH_TO_JAW = (0.3, 5.0)

#: How far a landmark may lie from the nearest mesh vertex, as a fraction of the jaw length.
LANDMARK_TO_MESH = 0.25

#: Largest corpus translation over the jaw length: 0.1-0.25 for the synthetic subjects
#: (a protrusion moves the condyles ~10 mm). Far below, translations are in metres.
CORPUS_TRANSLATION_TO_JAW = (2e-3, 5.0)


def _jaw_length(landmarks) -> float:
    return as_landmarks(landmarks).reach


def _diagonal(vertices: np.ndarray) -> float:
    return float(np.linalg.norm(np.max(vertices, axis=0) - np.min(vertices, axis=0)))


def _units_hint(diagonal_mm: float, typical_mm: float, units: str) -> str:
    """``"; the mesh looks like it is in m: pass --units m"`` when the file's numbers fit another unit better."""
    unit = likely_units(diagonal_mm / UNITS_TO_MM[units], typical_mm)
    return f"; the mesh looks like it is in {unit}: pass --units {unit}" if unit not in (None, units) else ""


def check_mesh_size(vertices: np.ndarray, mesh_source: str, units: str = "mm", creature: bool = False) -> None:
    """Warn when a mandible mesh alone is not human-sized; refuse one no jaw could be (its bounding-box diagonal).

    Outside the human range but inside the creature range a warning, not an
    error: with no landmarks to compare with, a mesh of an unusual character
    may be right. Outside the creature range (a mesh in metres read as mm is
    0.2 mm wide) a :class:`~usdjaw.errors.MeshError`. :func:`check_mesh_matches_landmarks`
    refuses a mesh that disagrees with the landmarks.

    Parameters
    ----------
    vertices : ndarray, shape (N, 3)
        The mesh's vertices in mm (after ``units`` were applied).
    mesh_source : str
        File name for the message.
    units : {"mm", "cm", "m"}
        The units the file was read in (``--units``), for the hint.
    creature : bool
        Accept :data:`CREATURE_MANDIBLE_MM` (e.g. with ``--preset creature``), else :data:`HUMAN_MANDIBLE_MM`.

    Warns
    -----
    UsdjawWarning
        Naming the mesh, its size, the accepted range and the likely ``--units``.
    """
    diagonal = _diagonal(vertices)
    lo, hi = CREATURE_MANDIBLE_MM if creature else HUMAN_MANDIBLE_MM
    if lo <= diagonal <= hi:
        return
    low, high = CREATURE_MANDIBLE_MM
    if not low <= diagonal <= high:
        # No jaw of any animal is this size: the units are wrong, and every result would be too.
        raise MeshError(
            f"{mesh_source}: the mesh spans {diagonal:.4g} mm (bounding-box diagonal, read as {units}); no jaw spans "
            f"less than {low:g} or more than {high:g} mm{_units_hint(diagonal, _TYPICAL_MANDIBLE_MM, units) or '; check its units'}"
        )
    kind = "a creature's" if creature else "a human"
    also = "" if creature else " (fine for a creature)"
    warnings.warn(
        f"{mesh_source}: the mesh spans {diagonal:.4g} mm (bounding-box diagonal, read as {units}); {kind} "
        f"mandible spans {lo:g}-{hi:g} mm{also}{_units_hint(diagonal, _TYPICAL_MANDIBLE_MM, units)}",
        UsdjawWarning, stacklevel=2,
    )


def check_mesh_matches_landmarks(vertices: np.ndarray, mesh_source: str, landmarks, landmarks_source: str,
                                 units: str = "mm") -> None:
    """The mandible mesh and the landmarks describe the same jaw in the same units.

    Parameters
    ----------
    vertices : ndarray, shape (N, 3)
        The mesh's vertices in mm (after ``units`` were applied).
    mesh_source, landmarks_source : str
        File names for the message.
    landmarks : mapping
        ``condyle_left``, ``condyle_right``, ``chin`` (mm).
    units : {"mm", "cm", "m"}
        The units the mesh file was read in (``--units``), for the hint.

    Raises
    ------
    InputError
        When the mesh's size disagrees with the landmarks, or a landmark lies
        far from the mesh; naming both files, the sizes and the likely unit.
    """
    jaw = _jaw_length(landmarks)
    diagonal = _diagonal(vertices)
    ratio = diagonal / jaw
    if not MESH_TO_JAW[0] <= ratio <= MESH_TO_JAW[1]:
        raise InputError(
            f"{mesh_source}: spans {diagonal:.4g} mm, but {landmarks_source} puts the chin {jaw:.4g} mm from the "
            f"condyles (a mandible spans {MESH_TO_JAW[0]:g}-{MESH_TO_JAW[1]:g}x that)"
            f"{_units_hint(diagonal, 1.4 * jaw, units)}; the mesh was read in {units} (--units mm|cm|m)"
        )
    for key in ("chin", "condyle_left", "condyle_right"):
        gap = float(np.sqrt(np.min(np.sum((vertices - landmarks[key]) ** 2, axis=1))))
        if gap > LANDMARK_TO_MESH * jaw:
            raise InputError(
                f"{landmarks_source}: '{key}' is {gap:.4g} mm from the nearest vertex of {mesh_source} (at most "
                f"{LANDMARK_TO_MESH * jaw:.3g} mm for this jaw); are the landmarks and the mesh from the same "
                "subject, in the same space and units?"
            )


def check_corpus_matches_landmarks(poses: np.ndarray, corpus_source: str, landmarks, landmarks_source: str) -> None:
    """The corpus' translations are jaw-sized in the landmarks' millimetres.

    Parameters
    ----------
    poses : ndarray, shape (F, 4, 4)
        Jaw poses relative to the skull.

    Raises
    ------
    InputError
        When the largest translation is implausibly small (metres) or large
        for this jaw; naming both files and the likely unit.
    """
    jaw = _jaw_length(landmarks)
    reach = float(np.max(np.linalg.norm(poses[:, :3, 3], axis=1)))
    ratio = reach / jaw
    if CORPUS_TRANSLATION_TO_JAW[0] <= ratio <= CORPUS_TRANSLATION_TO_JAW[1]:
        return
    unit = likely_units(reach, 0.15 * jaw)
    hint = f"; the translations look like {unit}: convert the corpus to mm" if unit not in (None, "mm") else ""
    raise InputError(
        f"{corpus_source}: the largest jaw translation is {reach:.4g}, but {landmarks_source} puts the chin "
        f"{jaw:.4g} mm from the condyles (a jaw moves its condyles {CORPUS_TRANSLATION_TO_JAW[0] * jaw:.2g}-"
        f"{CORPUS_TRANSLATION_TO_JAW[1] * jaw:.3g} mm){hint}; poses are in mm, column-vector 4x4"
    )
