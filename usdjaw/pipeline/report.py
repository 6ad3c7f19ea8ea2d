"""The evaluation reports: what ``usdjaw report`` does and the demo's report stage.

The rig comparison fits the traditional rigs and measures them and the
empirical rig on a held-out take (paper Fig. 8, 10); the retargeting report
measures the full and the reduced adaptation of a rig on the target's take
(paper Fig. 12). Functions write JSON and plots and return the JSON content;
:func:`error_table` and :func:`retarget_table` give the text tables the
command prints. See ``docs/architecture.md``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from usdjaw.io.atomic import atomic_outputs, check_outputs
from usdjaw.io.corpus import load_corpus
from usdjaw.io.landmarks import load_landmarks
from usdjaw.io.mesh import load_mesh_vertices, mesh_memory
from usdjaw.io.units import check_corpus_matches_landmarks, check_mesh_matches_landmarks, check_mesh_size
from usdjaw.progress import Progress
from usdjaw.solve.bijectivity import bijectivity_measure
from usdjaw.solve.empirical_fit import fit_empirical_rig
from usdjaw.solve.evaluation import error_stats, held_out_errors
from usdjaw.solve.transforms import transform_points

__all__ = [
    "REPORT_FILES",
    "RETARGET_FILES",
    "RETARGET_MODES",
    "ReportRun",
    "write_report",
    "report_files",
    "retarget_take_errors",
    "take_floor",
    "write_retarget_report",
    "retarget_report_files",
    "error_table",
    "retarget_table",
]

REPORT_FILES = ("errors.json", "errors.png", "envelope_bijectivity.png", "envelope_centers.png")
RETARGET_FILES = ("retarget.json", "retarget.png")
RETARGET_MODES = ("full", "reduced")


@dataclass
class ReportRun:
    """What a report wrote: ``details`` is the JSON content, ``written`` the files."""

    details: dict
    written: list[Path]


def write_report(out: Path, rig, corpus, take, landmarks, vertices, force=False, floor: dict | None = None) -> dict:
    """Evaluate the rigs on the take and write :data:`REPORT_FILES` into ``out``; returns the ``errors.json`` content.

    Parameters
    ----------
    out : Path
    rig : EmpiricalJawRig
        Fitted on ``corpus``; the traditional rigs are fitted here.
    corpus, take : Corpus
        Poses (F, 4, 4) and (T, 4, 4).
    landmarks : Landmarks
    vertices : ndarray, shape (N, 3)
        Mandible at neutral, for the error metric.
    force : bool
    floor : dict, optional
        The take's floor (:func:`take_floor`): the JSON gets ``floor`` with ``mean_mm``, ``p95_mm``,
        ``source`` and ``fit_adds_mm``, the empirical rig's mean above it.
    """
    from usdjaw.plot.report import plot_envelope_bijectivity, plot_envelope_centers, plot_error_curves

    errors = held_out_errors(corpus.poses, take.poses, landmarks, vertices, empirical=rig)
    summary = {name: error_stats(e).to_dict() for name, e in errors.items()}
    chin = transform_points(corpus.poses, landmarks.chin)
    reach = float(np.linalg.norm(landmarks.chin - rig.frame[:3, 3]))
    measure = bijectivity_measure(chin, corpus.poses, rig.frame, reach)
    details = {
        **summary,
        "take_frames": len(take.poses),
        "corpus_frames": len(corpus.poses),
        "empirical_rig": rig.stats,
        "bijectivity_mm": {"median": float(np.median(measure)), "p99": float(np.percentile(measure, 99)),
                           "max": float(measure.max())},
        "inputs": {"corpus": corpus.source, "corpus_sha256": corpus.sha256, "take": take.source},
    }
    if floor is not None:
        details["floor"] = {**floor, "fit_adds_mm": summary["empirical"]["mean_mm"] - floor["mean_mm"]}
    with atomic_outputs([out / name for name in REPORT_FILES], force=force) as (tj, te, tb, tc):
        tj.write_text(json.dumps(details, indent=2) + "\n", encoding="utf-8")
        plot_error_curves(errors, te, f"weighted vertex error on the held-out take ({len(take.poses)} frames)")
        plot_envelope_bijectivity(rig.envelope, chin, measure, tb, "Posselt's envelope: corpus chin points, Eq. 15")
        plot_envelope_centers(rig.envelope, rig.manifold.centers, tc,
                              f"Posselt's envelope and the {len(rig.manifold.centers)} RBF centres")
    return details


def _load_measure(take_path: Path, landmarks_path: Path, mesh_path: Path, units: str = "mm", creature: bool = False):
    """What a report measures with: the take (Corpus), the landmarks and the mandible's vertices (N, 3) in mm.

    The three are cross-checked for units before any fit starts; the mesh
    read in ``units`` is checked for a plausible (human or ``creature``) size.
    """
    take, landmarks = load_corpus(take_path), load_landmarks(landmarks_path)
    vertices = load_mesh_vertices(mesh_path, units)
    check_corpus_matches_landmarks(take.poses, take.source, landmarks, str(landmarks_path))
    check_mesh_size(vertices, str(mesh_path), units, creature=creature)
    check_mesh_matches_landmarks(vertices, str(mesh_path), landmarks, str(landmarks_path), units)
    return take, landmarks, vertices


def report_files(corpus_path: Path, take_path: Path, landmarks_path: Path, mesh_path: Path, out: Path, *,
                 units: str = "mm", n_centers: int | None = None, force: bool = False,
                 progress: Progress | None = None, hysteresis: bool = False) -> ReportRun:
    """Fit the empirical rig on a corpus file and write the rig comparison (:func:`write_report`).

    Parameters
    ----------
    corpus_path, take_path : Path
        Corpus the rigs are fitted on and the held-out take (ground truth).
    landmarks_path, mesh_path : Path
    out : Path
    units : {"mm", "cm", "m"}
        Units of the mesh file's coordinates (``--units``); converted to mm.
    n_centers : int, optional
        RBF centres; chosen by held-out error when omitted.
    force : bool
    progress : Progress, optional
    hysteresis : bool
        Also fit the hysteresis-aware rig on the corpus (its plain part is the report's empirical rig) and
        write ``usdjaw.pipeline.report_hysteresis.HYSTERESIS_FILES``; the JSON content is then under
        ``details["hysteresis"]``.

    Raises
    ------
    OutOfMemoryError
        Naming the mandible and its vertex count.
    """
    written = [out / name for name in REPORT_FILES]
    if hysteresis:
        from usdjaw.pipeline.report_hysteresis import HYSTERESIS_FILES

        written += [out / name for name in HYSTERESIS_FILES]
    check_outputs(written, force, inputs=[corpus_path, take_path, landmarks_path, mesh_path])
    corpus = load_corpus(corpus_path)
    take, landmarks, vertices = _load_measure(take_path, landmarks_path, mesh_path, units)
    check_corpus_matches_landmarks(corpus.poses, corpus.source, landmarks, str(landmarks_path))
    with mesh_memory(mesh_path, len(vertices), f"measuring the rigs on {len(take.poses)} take frames"):
        rig = fit_empirical_rig(corpus.poses, landmarks, n_centers=n_centers, progress=progress)
        floor = take_floor(take_path, len(take.poses))
        if not hysteresis:
            return ReportRun(write_report(out, rig, corpus, take, landmarks, vertices, force, floor=floor), written)
        from usdjaw.io.atomic import one_unit
        from usdjaw.pipeline.report_hysteresis import write_hysteresis_report
        from usdjaw.solve.hysteresis_rig import fit_hysteresis_rig

        aware = fit_hysteresis_rig(corpus.poses, landmarks, plain=rig, progress=progress)
        with one_unit():  # the comparison and its hysteresis part appear together, or neither
            details = write_report(out, rig, corpus, take, landmarks, vertices, force, floor=floor)
            details["hysteresis"] = write_hysteresis_report(out, aware, take, landmarks, vertices, force)
        return ReportRun(details, written)


def take_floor(take_path: Path, frames: int) -> dict | None:
    """The take's floor when it is a synthetic take whose ``subject.json`` beside it carries one, else None.

    The floor (docs/design-notes.md#the-floor) needs the truth only the simulator has (the turns off
    the manifold and a training take), so ``usdjaw synth`` writes it into ``subject.json``
    (``realism.take_floor``); a subject without realism has none (its truth is a function of the chin).
    A ``subject.json`` of another take length is not this take's, and is ignored.
    """
    info_path = Path(take_path).parent / "subject.json"
    try:
        info = json.loads(info_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    floor = info.get("realism", {}).get("take_floor") if isinstance(info, dict) else None
    if not isinstance(floor, dict) or info.get("take_frames") != frames or "mean_mm" not in floor:
        return None
    return {"mean_mm": float(floor["mean_mm"]), "p95_mm": float(floor.get("p95_mm", float("nan"))),
            "source": str(info_path)}


def retarget_take_errors(rig, take_poses, landmarks, vertices) -> np.ndarray:
    """Per-frame weighted vertex error (T,) of ``rig`` driven by the take's chin points (the report's metric)."""
    return held_out_errors(take_poses, take_poses, landmarks, vertices, rigs=(), empirical=rig)["empirical"]


def write_retarget_report(out: Path, results: dict, take, landmarks, vertices, title: str, inputs: dict,
                          points=None, force=False) -> dict:
    """Measure adapted rigs on the target's take and write ``retarget.json``/``retarget.png``; returns the JSON.

    ``results`` maps ``"full"``/``"reduced"`` to :class:`~usdjaw.solve.retarget.RetargetResult`;
    ``points`` (P, 3) are the target's chin points drawn on the plot.
    """
    from usdjaw.plot.report import plot_retarget

    errors = {mode: retarget_take_errors(r.rig, take.poses, landmarks, vertices) for mode, r in results.items()}
    first = next(iter(results.values()))
    details = {
        **{mode: error_stats(e).to_dict() for mode, e in errors.items()},
        "take_frames": len(take.poses),
        "alignment_scale": first.scale,
        "pose_errors": {mode: r.pose_errors for mode, r in results.items()},
        "inputs": inputs,
    }
    with atomic_outputs([out / name for name in RETARGET_FILES], force=force) as (tj, tp):
        tj.write_text(json.dumps(details, indent=2) + "\n", encoding="utf-8")
        # The bent envelope depends on the chin points only, so it is the same for both adaptations.
        plot_retarget(first.aligned_envelope, first.rig.envelope, errors, tp, title,
                      source_label="reference envelope (aligned, T_C)", adapted_label="adapted envelope",
                      points=points)
    return details


def retarget_report_files(rig_path: Path, poses_path: Path, take_path: Path, landmarks_path: Path,
                          mesh_path: Path, out: Path, *, preset: str = "human", units: str = "mm",
                          n_centers: int | None = None, prim: str | None = None, force: bool = False,
                          progress: Progress | None = None) -> ReportRun:
    """Adapt a USD rig to a target's poses (each of :data:`RETARGET_MODES`) and write the retargeting report.

    Parameters
    ----------
    rig_path : Path
        Reference rig (.usda with a JawRig).
    poses_path : Path
        Target poses JSON; its own landmarks give the adaptation's neutral frame, else ``landmarks_path``.
    take_path, landmarks_path, mesh_path : Path
        The target's take, landmarks and mandible.
    out : Path
    preset : str
        A name of ``usdjaw.solve.retarget.RETARGET_PRESETS``; ``"creature"`` accepts creature-sized meshes.
    units : {"mm", "cm", "m"}
        Units of the mesh file's coordinates (``--units``); converted to mm.
    n_centers : int, optional
        RBF centres; the reference rig's count when omitted.
    force : bool
    progress : Progress, optional
    """
    # Imported here: USD loads only in this mode.
    from usdjaw.author.rig_files import load_rig
    from usdjaw.io.target_poses import load_target_poses
    from usdjaw.solve.retarget import retarget_rig

    written = [out / name for name in RETARGET_FILES]
    check_outputs(written, force, inputs=[rig_path, poses_path, take_path, landmarks_path, mesh_path])
    reference = load_rig(rig_path, prim)
    target = load_target_poses(poses_path)
    creature = preset == "creature"
    take, landmarks, vertices = _load_measure(take_path, landmarks_path, mesh_path, units, creature=creature)
    # The target's neutral frame: the poses file's own landmarks (as `usdjaw retarget` uses), else --landmarks.
    adapt_landmarks = target.landmarks if target.landmarks is not None else landmarks
    results = {
        mode: retarget_rig(reference, target.poses, landmarks=adapt_landmarks, mode=mode, weights=preset,
                           n_centers=n_centers, progress=progress)
        for mode in RETARGET_MODES
    }
    inputs = {
        "rig": str(rig_path),
        "poses": target.source,
        "poses_sha256": target.sha256,
        "preset": preset,
        "adaptation_landmarks": "poses" if target.landmarks is not None else "landmarks",
        "take": take.source,
        "take_sha256": take.sha256,
        "landmarks": str(landmarks_path),
        "mesh": str(mesh_path),
    }
    title = f"retargeting {rig_path.name} to {poses_path.name} ({preset} weights, paper Fig. 12)"
    points = np.array([p.chin for p in target.poses])
    with mesh_memory(mesh_path, len(vertices), f"measuring the adapted rigs on {len(take.poses)} take frames"):
        details = write_retarget_report(out, results, take, landmarks, vertices, title, inputs, points, force)
    return ReportRun(details, written)


def _table(details: dict, title: str, label: str, names) -> list[str]:
    lines = [title, f"  {label:<10} {'mean':>9} {'p95':>9} {'max':>9}"]
    for name in names:
        if name in details:
            s = details[name]
            lines.append(f"  {name:<10} {s['mean_mm']:9.4f} {s['p95_mm']:9.4f} {s['max_mm']:9.4f}")
    return lines


def error_table(details: dict) -> list[str]:
    """The rig comparison's table (lines of text) from the ``errors.json`` content."""
    lines = _table(details, f"weighted vertex error on the held-out take ({details['take_frames']} frames, mm)",
                   "rig", ("1dof", "3dof", "5dof", "empirical"))
    floor = details.get("floor")
    if floor is not None:
        lines += [
            "  of the empirical rig's mean:",
            f"    floor      {floor['mean_mm']:9.4f}  (the best function of the chin point: no chin-driven rig does better)",
            f"    fit adds   {floor['fit_adds_mm']:+9.4f}  (what the fitted rig adds to it)",
        ]
    return lines


def retarget_table(details: dict) -> list[str]:
    """The retargeting report's table (lines of text) from the ``retarget.json`` content."""
    return _table(details, f"adapted rigs on the target's take ({details['take_frames']} frames, weighted vertex "
                  "error, mm)", "adaptation", RETARGET_MODES)
