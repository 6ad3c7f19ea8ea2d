"""Every stage on the built-in synthetic subject: what ``usdjaw demo`` does.

simulate -> (capture) -> fit the traditional rigs -> fit the empirical rig and
report on the held-out take -> write the USD character and bake the take ->
retarget to the other human preset -> validate. :func:`run_demo` announces
each stage through ``on_stage`` and returns what the command prints. See
``docs/architecture.md``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from usdjaw.io.atomic import check_outputs
from usdjaw.io.corpus import load_corpus
from usdjaw.io.fit_files import fit_output_paths, write_fit_outputs
from usdjaw.pipeline.capture import CaptureOptions, CaptureStage, capture_outputs, capture_stage
from usdjaw.pipeline.fit import RigFit, fit_rig
from usdjaw.pipeline.report import REPORT_FILES, write_report
from usdjaw.progress import Progress
from usdjaw.solve.evaluation import ErrorStats, error_stats
from usdjaw.solve.rigs import get_rig
from usdjaw.solve.traditional import TRADITIONAL_RIGS
from usdjaw.solve.transforms import transform_points
from usdjaw.solve.vertex_error import weighted_vertex_error

__all__ = ["DemoPaths", "DemoResult", "demo_paths", "demo_outputs", "retarget_to_subject", "run_demo"]


@dataclass(frozen=True)
class DemoPaths:
    """Where the demo writes, under ``out``; the retarget target is the other human preset."""

    out: Path
    subject: str

    @property
    def subject_dir(self) -> Path:
        return self.out / "subject"

    @property
    def capture_dir(self) -> Path:
        return self.out / "capture"

    @property
    def fit_dirs(self) -> dict[str, Path]:
        return {rig: self.out / f"fit_{rig}" for rig in TRADITIONAL_RIGS}

    @property
    def report_dir(self) -> Path:
        return self.out / "report"

    @property
    def rig_path(self) -> Path:
        return self.out / "jaw_rig.usda"

    @property
    def anim_path(self) -> Path:
        return self.out / "take_anim.usda"

    @property
    def target_name(self) -> str:
        return "human_b" if self.subject != "human_b" else "human_a"

    @property
    def target_dir(self) -> Path:
        return self.out / "retarget" / self.target_name

    @property
    def target_rig_path(self) -> Path:
        return self.out / "retarget" / f"{self.target_name}_rig.usda"


def demo_paths(out: Path, subject: str) -> DemoPaths:
    """The demo's output layout under ``out`` for the preset ``subject``."""
    return DemoPaths(Path(out), subject)


def demo_outputs(paths: DemoPaths, frames: int, capture: CaptureOptions | None = None) -> list[Path]:
    """Every file the demo writes (checked before any work); validates ``capture``."""
    from usdjaw.capture.synthetic.subject import SUBJECT_FILES

    outputs = [paths.subject_dir / n for n in SUBJECT_FILES.values()]
    outputs += [p for d in paths.fit_dirs.values() for p in fit_output_paths(d)]
    outputs += [paths.report_dir / n for n in REPORT_FILES] + [paths.rig_path, paths.anim_path, paths.target_rig_path]
    outputs += [paths.target_dir / n for n in SUBJECT_FILES.values()]
    if capture is not None:
        outputs += capture_outputs(paths.capture_dir, paths.subject, frames, capture)
    return outputs


@dataclass
class DemoResult:
    """What the demo did.

    Attributes
    ----------
    paths : DemoPaths
    fits : list of RigFit
        The traditional rigs on the corpus, in ``TRADITIONAL_RIGS`` order.
    empirical : EmpiricalJawRig
    empirical_seconds : float
    report : dict
        The ``errors.json`` content (held-out take).
    retargeted : ErrorStats
        The retargeted rig on the target's own take.
    capture : CaptureStage or None
    problems : list
        Validation errors of the USD files written.
    seconds : float
    """

    paths: DemoPaths
    fits: list[RigFit]
    empirical: object
    empirical_seconds: float
    report: dict
    retargeted: ErrorStats
    capture: CaptureStage | None = None
    problems: list = field(default_factory=list)
    seconds: float = 0.0


def retarget_to_subject(rig, rig_path: Path, target_name: str, target_dir: Path, target_rig_path: Path, *,
                        seed: int = 0, force: bool = False, progress: Progress | None = None) -> ErrorStats:
    """Adapt ``rig`` to the preset ``target_name`` from its five extremal poses; its error on that subject's take.

    Writes the target's subject files into ``target_dir`` and the adapted
    rig over the target's meshes at ``target_rig_path`` (full adaptation,
    human weights).
    """
    from usdjaw.author.rig_files import write_rig_asset
    from usdjaw.capture.synthetic.subject import make_subject, write_subject
    from usdjaw.io.target_poses import load_target_poses
    from usdjaw.solve.retarget import retarget_rig

    target = make_subject(target_name, 600, seed)
    paths = write_subject(target, target_dir, force=force)
    poses = load_target_poses(paths["extremal"])
    result = retarget_rig(rig, poses.poses, landmarks=poses.landmarks, mode="full", progress=progress)
    write_rig_asset(target_rig_path, result.rig, target.mandible, target.skull, force=force,
                    source={"retargeted_from": str(rig_path), "poses": poses.source, "poses_sha256": poses.sha256,
                            "mode": "full", "preset": "human"},
                    comment=f"usdjaw jaw rig retargeted from {rig_path.name} to {target_name}'s five extremal poses "
                            "(full adaptation, human weights)")
    lm = target.landmarks
    take = target.take.poses
    adapted, _ = result.rig.pose_from_chin(transform_points(take, lm.chin))
    weights = lm.vertex_weights(target.mandible.vertices)
    return error_stats(weighted_vertex_error(adapted, take, target.mandible.vertices, weights))


def run_demo(out: Path, *, subject: str, frames: int = 9000, seed: int = 0, force: bool = False,
             capture: CaptureOptions | None = None, progress: Progress | None = None,
             on_stage: Callable[[int, int, str], None] | None = None) -> DemoResult:
    """Run every stage on the synthetic preset ``subject`` and write into ``out`` (:class:`DemoPaths`).

    Parameters
    ----------
    out : Path
    subject : str
        A preset of ``usdjaw.capture.synthetic.anatomy.PRESETS``.
    frames : int
        Corpus frames.
    seed : int
    force : bool
        Overwrite existing outputs; without it every output is checked before any work.
    capture : CaptureOptions, optional
        Run the capture stage.
    progress : Progress, optional
        Passed to every fit, the capture and the retargeting.
    on_stage : callable (index, total, what), optional
        Called as each stage starts.

    Returns
    -------
    DemoResult
    """
    from usdjaw.author.bake import write_animation
    from usdjaw.author.controls import ControlCurves
    from usdjaw.author.rig_files import write_rig_asset
    from usdjaw.author.validate import has_errors, validate_file
    from usdjaw.capture.synthetic.subject import make_subject, write_subject

    paths = demo_paths(out, subject)
    check_outputs(demo_outputs(paths, frames, capture), force)
    stages = 6 if capture else 5
    announce = on_stage or (lambda i, n, what: None)

    start = time.perf_counter()
    announce(1, stages, f"simulating {frames} frames of subject {subject!r} ...")
    synthetic = make_subject(subject, frames, seed)
    files = write_subject(synthetic, paths.subject_dir, force=force)
    corpus, take = load_corpus(files["corpus"]), load_corpus(files["take"])
    landmarks = synthetic.landmarks
    vertices = np.asarray(synthetic.mandible.vertices, dtype=np.float64)
    provenance = {"corpus": str(files["corpus"]), "landmarks": str(files["landmarks"]), "mesh": str(files["mandible"])}
    captured = None
    if capture:
        steps = "calibrating, tracking" if capture.calib_views else "tracking with the true cameras"
        announce(2, stages, f"capture: filming {capture.frames} corpus frames with 8 cameras, {steps} ...")
        captured = capture_stage(paths.capture_dir, synthetic, corpus, vertices, capture, seed=seed, force=force,
                                 progress=progress)
        corpus = captured.corpus
        from usdjaw.capture.session import CAPTURE_FILES

        provenance.update(corpus=corpus.source, capture=str(paths.capture_dir / CAPTURE_FILES["corpus"]))

    announce(stages - 3, stages, f"fitting the {', '.join(TRADITIONAL_RIGS)} rigs ...")
    fits = []
    for name in TRADITIONAL_RIGS:
        t0 = time.perf_counter()
        fit = fit_rig(corpus.poses, landmarks, name, vertices=vertices, progress=progress)
        write_fit_outputs(paths.fit_dirs[name], fit.evaluation, provenance, force=force)
        fit.seconds = time.perf_counter() - t0
        fits.append(fit)

    announce(stages - 2, stages, "fitting the empirical rig and evaluating every rig on the held-out take ...")
    t0 = time.perf_counter()
    rig = get_rig("empirical").fit(corpus.poses, landmarks, progress=progress).model
    empirical_seconds = time.perf_counter() - t0
    report = write_report(paths.report_dir, rig, corpus, take, landmarks, vertices, force=force)

    announce(stages - 1, stages, "writing the rig as a USD character and baking the take's chin track ...")
    write_rig_asset(paths.rig_path, rig, synthetic.mandible, synthetic.skull, corpus_sha256=corpus.sha256,
                    source=provenance, force=force)
    chin = transform_points(take.poses, landmarks.chin)
    poses, _ = rig.pose_from_chin(chin)
    write_animation(paths.anim_path, paths.rig_path, take.times, poses, rig.frame,
                    controls=ControlCurves(take.times, chin, "chin"), force=force)
    announce(stages, stages, f"retargeting the rig to subject {paths.target_name!r} from its five extremal poses ...")
    retargeted = retarget_to_subject(rig, paths.rig_path, paths.target_name, paths.target_dir, paths.target_rig_path,
                                     seed=seed, force=force, progress=progress)
    written = (paths.rig_path, paths.anim_path, paths.target_rig_path)
    problems = [i for p in written for i in validate_file(p) if has_errors([i])]
    return DemoResult(paths, fits, rig, empirical_seconds, report, retargeted, captured, problems,
                      time.perf_counter() - start)
