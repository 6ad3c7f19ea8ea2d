"""Fitting a rig of the registry to a corpus and writing it: what ``usdjaw fit`` does.

The rig kinds come from :mod:`usdjaw.solve.rigs`; ``fit.json`` / ``fit.npz``
are written by :mod:`usdjaw.io.fit_files` and the USD character (a rig
kind with ``writes_usd``) by :mod:`usdjaw.author.rig_files`, imported only
then. See ``docs/architecture.md``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from usdjaw.errors import InputError
from usdjaw.io.atomic import USD_SUFFIXES, check_outputs, one_unit
from usdjaw.io.corpus import load_corpus
from usdjaw.io.fit_files import fit_output_paths, write_fit_outputs
from usdjaw.io.landmarks import Landmarks, load_landmarks
from usdjaw.io.mesh import load_mesh, mesh_memory
from usdjaw.io.units import check_corpus_matches_landmarks, check_mesh_matches_landmarks, check_mesh_size
from usdjaw.progress import Progress
from usdjaw.solve.evaluation import RigEvaluation, evaluate_fitted
from usdjaw.solve.rigs import FittedRig, get_rig

__all__ = ["RigFit", "FitRun", "fit_rig", "fit_files", "bijectivity_guides"]


@dataclass
class RigFit:
    """A rig fitted to a corpus and measured on it.

    Attributes
    ----------
    rig : str
        Registry name.
    fitted : FittedRig
        ``fitted.model`` is the kind's own object (an ``EmpiricalJawRig`` for ``"empirical"``).
    evaluation : RigEvaluation
        The record ``fit.json`` / ``fit.npz`` store and the per-frame error (F,).
    seconds : float
        Wall time of the fit and the evaluation.
    """

    rig: str
    fitted: FittedRig
    evaluation: RigEvaluation
    seconds: float


@dataclass
class FitRun:
    """What :func:`fit_files` fitted and wrote.

    Attributes
    ----------
    fit : RigFit
    frames : int
        Corpus frames.
    written : list of Path
        The USD character first when written, then ``fit.json`` and ``fit.npz``.
    """

    fit: RigFit
    frames: int
    written: list[Path] = field(default_factory=list)


def fit_rig(
    poses: ArrayLike,
    landmarks: Landmarks | dict[str, np.ndarray],
    rig: str = "empirical",
    *,
    vertices: ArrayLike | None = None,
    n_centers: int | None = None,
    progress: Progress | None = None,
) -> RigFit:
    """Fit the rig kind ``rig`` to ``poses`` (F, 4, 4) and measure it there.

    Parameters
    ----------
    poses : array-like, shape (F, 4, 4)
    landmarks : Landmarks or mapping
        ``condyle_left``, ``condyle_right``, ``chin`` (3,) mm, neutral pose.
    rig : str
        A name of :data:`usdjaw.solve.rigs.RIGS`.
    vertices : array-like, shape (N, 3), optional
        Mandible at neutral for the error metric; the landmark proxy when omitted.
    n_centers : int, optional
        RBF centres for the rigs that have them; chosen by held-out error when omitted.
    progress : Progress, optional

    Returns
    -------
    RigFit
    """
    t0 = time.perf_counter()
    fitted = get_rig(rig).fit(poses, landmarks, n_centers=n_centers, progress=progress)
    evaluation = evaluate_fitted(fitted, poses, landmarks, vertices)
    return RigFit(rig, fitted, evaluation, time.perf_counter() - t0)


def bijectivity_guides(rig, poses: ArrayLike, landmarks: Landmarks) -> tuple[np.ndarray, np.ndarray]:
    """The corpus chin points (F, 3) and the Eq. 15 measure (F,) there, shown on the character's guides."""
    from usdjaw.solve.bijectivity import bijectivity_measure
    from usdjaw.solve.transforms import transform_points

    chin = transform_points(poses, landmarks.chin)
    reach = float(np.linalg.norm(landmarks.chin - rig.frame[:3, 3]))
    return chin, bijectivity_measure(chin, poses, rig.frame, reach)


def fit_files(
    corpus_path: Path,
    landmarks_path: Path,
    *,
    rig: str = "empirical",
    mesh_path: Path | None = None,
    skull_path: Path | None = None,
    units: str = "mm",
    out_dir: Path | None = None,
    rig_path: Path | None = None,
    n_centers: int | None = None,
    mandible_prim: str | None = None,
    force: bool = False,
    progress: Progress | None = None,
) -> FitRun:
    """Fit a rig to a corpus file and write ``fit.json``/``fit.npz`` into ``out_dir`` and/or the USD ``rig_path``.

    Every output is checked before any input is read, and the corpus
    before the fit (:meth:`JawRig.check_corpus`).

    Parameters
    ----------
    corpus_path, landmarks_path : Path
    rig : str
        A name of :data:`usdjaw.solve.rigs.RIGS`.
    mesh_path, skull_path : Path, optional
        Mandible (the character's and the error metric's) and skull meshes: OBJ/PLY/STL files, or a
        USD asset for ``mesh_path`` (its mandible and skull are read in its units and up axis, at their
        skinned rest; :func:`usdjaw.author.character_meshes.read_character_meshes`).
    mandible_prim : str, optional
        The mandible Mesh's prim path in a USD ``mesh_path``.
    units : {"mm", "cm", "m"}
        Units of the mesh files' coordinates (``--units``); converted to mm.
    out_dir : Path, optional
        Folder for ``fit.json`` and ``fit.npz``.
    rig_path : Path, optional
        USD character to write (rig kinds with ``writes_usd`` only).
    n_centers : int, optional
    force : bool
        Overwrite existing outputs.
    progress : Progress, optional

    Returns
    -------
    FitRun

    Raises
    ------
    InputError
        ``rig_path`` for a rig kind that is not written as USD.
    OutputExistsError, CorpusError, FitError
    OutOfMemoryError
        Naming the mandible and its vertex count.

    Warns
    -----
    UsdjawWarning
        When the mandible is not human-sized (:func:`~usdjaw.io.units.check_mesh_size`).
    """
    kind = get_rig(rig)
    if rig_path is not None and not kind.writes_usd:
        raise InputError(f"{rig_path}: the {rig} rig is not written as USD; give out_dir for fit.json and fit.npz")
    inputs = [corpus_path, landmarks_path, mesh_path, skull_path]
    check_outputs(fit_output_paths(out_dir) if out_dir else [], force, inputs)
    check_outputs([rig_path] if rig_path else [], force, inputs, suffixes=USD_SUFFIXES)
    corpus = load_corpus(corpus_path)
    landmarks = load_landmarks(landmarks_path)
    mandible, skull = _meshes(mesh_path, skull_path, units, mandible_prim)
    vertices = None if mandible is None else np.asarray(mandible.vertices, dtype=np.float64)
    kind.check_corpus(len(corpus), corpus.source)
    check_corpus_matches_landmarks(corpus.poses, corpus.source, landmarks, str(landmarks_path))
    if vertices is not None:
        check_mesh_size(vertices, str(mesh_path), units)
        check_mesh_matches_landmarks(vertices, str(mesh_path), landmarks, str(landmarks_path), units)
    provenance = {
        "corpus": str(corpus_path),
        "corpus_sha256": corpus.sha256,
        "landmarks": str(landmarks_path),
        "mesh": str(mesh_path) if mesh_path else None,
    }
    with mesh_memory(mesh_path or landmarks_path, None if vertices is None else len(vertices),
                     f"fitting the {rig} rig to {len(corpus)} frames"):
        return _fit_and_write(corpus, landmarks, rig, vertices, mandible, skull, provenance, out_dir, rig_path,
                              n_centers, force, progress)


def _meshes(mesh_path, skull_path, units, mandible_prim):
    """The mandible and skull: mesh files, or the meshes of a USD asset (mm, skull space)."""
    if mesh_path is not None and Path(mesh_path).suffix.lower() in USD_SUFFIXES:
        from usdjaw.author.character_meshes import read_character_meshes

        found = read_character_meshes(mesh_path, mandible_prim=mandible_prim)
        skull = load_mesh(skull_path, units) if skull_path else found.skull
        return found.mandible, skull
    return (load_mesh(mesh_path, units) if mesh_path else None), (load_mesh(skull_path, units) if skull_path else None)


def _fit_and_write(corpus, landmarks, rig, vertices, mandible, skull, provenance, out_dir, rig_path, n_centers,
                   force, progress) -> FitRun:
    """The fit and the outputs of :func:`fit_files`, once the inputs are read and checked."""
    result = fit_rig(corpus.poses, landmarks, rig, vertices=vertices, n_centers=n_centers, progress=progress)
    run = FitRun(result, len(corpus))
    with one_unit():  # the rig and the fit folder appear together, or neither
        if rig_path is not None:
            from usdjaw.author.rig_files import write_rig_asset

            model = result.fitted.model
            run.written.append(write_rig_asset(
                rig_path, model, mandible, skull, bijectivity=bijectivity_guides(model, corpus.poses, landmarks),
                corpus_sha256=corpus.sha256, source=provenance, force=force))
        if out_dir is not None:
            run.written += write_fit_outputs(out_dir, result.evaluation, provenance, force=force)
    return run
