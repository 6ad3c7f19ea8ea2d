"""A whole synthetic subject: corpus, held-out take, landmarks, meshes, extremal poses.

The files it writes are the formats of docs/file-formats.md#synthetic-subject-folder, so everything downstream
reads them exactly as it would read a real capture.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from usdjaw._version import __version__
from usdjaw.capture.synthetic.anatomy import DEFAULT_SUBJECT, PRESETS, RANDOM_SUBJECT, Anatomy, get_anatomy
from usdjaw.capture.synthetic.family import KINDS, draw_anatomy
from usdjaw.capture.synthetic.floor import TRAINING_FACTOR, Floor, chin_floor
from usdjaw.capture.synthetic.meshes import mandible_mesh, skull_mesh
from usdjaw.capture.synthetic.motion import Motion, add_measurement_noise, corpus_motion, take_motion
from usdjaw.capture.synthetic.realism import REALISM_OFF, REALISM_ON, Realism, add_glitches, apply_turns, off_manifold_turns
from usdjaw.capture.synthetic.tmj import TMJModel
from usdjaw.errors import InputError
from usdjaw.io.atomic import atomic_outputs
from usdjaw.io.corpus import save_corpus
from usdjaw.io.landmarks import save_landmarks
from usdjaw.io.curves import write_curves
from usdjaw.solve.landmarks import Landmarks, check_landmarks
from usdjaw.solve.transforms import transform_points

__all__ = [
    "SUBJECT_FILES",
    "SyntheticSubject",
    "make_subject",
    "write_subject",
    "teeth_landmarks",
    "default_take_frames",
]

#: What :func:`write_subject` writes, by role.
SUBJECT_FILES = {
    "corpus": "corpus.npz",
    "corpus_truth": "corpus_gt.npz",
    "landmarks": "landmarks.json",
    "mandible": "mandible.obj",
    "skull": "skull.obj",
    "extremal": "extremal_poses.json",
    "take": "test_gt.npz",
    "chin_track": "chin_track.csv",
    "info": "subject.json",
}


@dataclass
class SyntheticSubject:
    """Everything a capture session of one subject would produce, plus the truth.

    Attributes
    ----------
    anatomy : Anatomy
    model : TMJModel
    seed : int
    corpus : Motion
        Noise-free corpus motion (ground truth).
    corpus_poses : ndarray, shape (F, 4, 4)
        What the capture measured: the truth plus rigid measurement noise
        (identical to the truth when made with ``noise=False``).
    take : Motion
        Held-out, noise-free take.
    mandible, skull : trimesh.Trimesh
    family : dict, optional
        For a random subject, the draw (:meth:`.family.FamilyDraw.as_dict`); None for a preset.
    realism : Realism
        The behaviours outside the rig's assumptions it carries (:mod:`.realism`).
    take_turns : ndarray, shape (T, 3)
        The take's turns off the manifold about its chin points (rad; zero without realism).
    glitches : list of dict
        The capture glitches in ``corpus_poses``: ``frame``, ``kind``, ``size_mm`` (:func:`.realism.add_glitches`).
    """

    anatomy: Anatomy
    model: TMJModel
    seed: int
    corpus: Motion
    corpus_poses: np.ndarray
    take: Motion
    mandible: object = field(repr=False)
    skull: object = field(repr=False)
    family: dict | None = None
    realism: Realism = REALISM_OFF
    glitches: list = field(default_factory=list)
    take_turns: np.ndarray | None = field(default=None, repr=False)
    _floor: Floor | None = field(default=None, repr=False, compare=False)

    @property
    def landmarks(self) -> Landmarks:
        return self.model.landmarks()

    def floor(self) -> Floor:
        """The take's floor: the error of the best function of the chin point (:func:`.floor.chin_floor`)."""
        if self._floor is None:
            frames = len(self.take.poses)
            if not self.realism.off_manifold:  # the truth is a function of the chin: no floor
                self._floor = Floor(0.0, 0.0, np.zeros(frames))
                return self._floor
            training = take_motion(self.model, TRAINING_FACTOR * frames, np.random.default_rng([self.seed, 6]))
            # The seating is independent of the motion and symmetric about zero, so its best guess at any
            # chin point is no turn: only the hysteresis (deterministic given the motion) is regressed.
            hysteresis = self.realism.with_levels(seating_mm=0.0)
            training, turns = _turned(self.model, training, hysteresis, np.random.default_rng([self.seed, 7]))
            chin = transform_points(training.poses, self.landmarks.chin)
            self._floor = chin_floor(self.take.poses, self.take_turns, chin, turns, self.landmarks,
                                     self.mandible.vertices)
        return self._floor

    @property
    def take_chin(self) -> np.ndarray:
        """Chin points of the take, shape (T, 3)."""
        return transform_points(self.take.poses, self.landmarks.chin)


def default_take_frames(frames: int) -> int:
    """Held-out take length: a quarter of the corpus, between 10 s and 50 s at 24 fps."""
    return int(np.clip(frames // 4, 240, 1200))


def make_subject(
    name: str = DEFAULT_SUBJECT,
    frames: int = 9000,
    seed: int = 0,
    *,
    take_frames: int | None = None,
    noise: bool = True,
    kind: str | None = None,
    realism: Realism | bool | None = None,
) -> SyntheticSubject:
    """Simulate a capture session of a preset or a random subject.

    Parameters
    ----------
    name : str
        A preset of :data:`usdjaw.capture.synthetic.anatomy.PRESETS`, or ``"random"``: an anatomy
        of the family (:mod:`usdjaw.capture.synthetic.family`) drawn with ``seed``.
    frames : int
        Corpus length.
    seed : int
        Corpus, take and noise draw from independent streams of this seed (and a random
        subject's anatomy from ``np.random.default_rng(seed)``).
    take_frames : int, optional
        Held-out take length (default :func:`default_take_frames`).
    noise : bool
        Add measurement noise to the corpus.
    kind : {"human", "creature"}, optional
        Only with ``name="random"`` (default ``"human"``).
    realism : Realism or bool, optional
        Behaviours outside the rig's assumptions (:mod:`.realism`): True for :data:`.realism.REALISM_ON`,
        False for none. Default: on for a random subject, off for a preset (the presets are the tests'
        reference subjects, and their files stay what they were). ``noise=False`` also drops the
        realism's noise, but not its glitches.

    Returns
    -------
    SyntheticSubject
    """
    if int(frames) != frames or frames < 60:
        raise InputError(f"frames must be a whole number >= 60, got {frames}")
    if isinstance(seed, bool) or int(seed) != seed or not 0 <= seed < 2**63:
        raise InputError(f"seed must be a whole number from 0 to 2**63 - 1, got {seed}")
    family = None
    if name == RANDOM_SUBJECT:
        if kind is not None and kind not in KINDS:
            raise InputError(f"kind must be one of {', '.join(KINDS)} for subject {RANDOM_SUBJECT!r}; got {kind!r}")
        drawn = draw_anatomy(int(seed), "human" if kind is None else kind)
        anatomy, family = drawn.anatomy, drawn.as_dict()
    else:
        if kind is not None:
            raise InputError(f"kind applies only to subject {RANDOM_SUBJECT!r}; {name!r} is a preset (drop kind)")
        anatomy = get_anatomy(name)
    realism = _realism(realism, name == RANDOM_SUBJECT)
    model = TMJModel(anatomy)
    take_frames = default_take_frames(frames) if take_frames is None else take_frames
    corpus = corpus_motion(model, int(frames), np.random.default_rng([seed, 0]))
    take = take_motion(model, int(take_frames), np.random.default_rng([seed, 1]))
    take_turns = np.zeros((len(take.poses), 3))
    if realism.off_manifold:  # streams 3 and 4: the realism-off subject keeps its draws
        corpus = _turned(model, corpus, realism, np.random.default_rng([seed, 3]))[0]
        take, take_turns = _turned(model, take, realism, np.random.default_rng([seed, 4]))
    measured = corpus.poses
    if noise:
        level = {}
        if realism.noise_mm is not None:
            reach = model.landmarks().reach
            level = {"translation_mm": realism.noise_mm, "rotation_deg": float(np.degrees(realism.noise_mm / reach))}
        measured = add_measurement_noise(corpus.poses, anatomy, np.random.default_rng([seed, 2]), **level)
    measured, glitches = add_glitches(measured, model, realism, np.random.default_rng([seed, 5]))
    lm = model.landmarks()
    args = (lm.condyle_left, lm.condyle_right, lm.chin)
    return SyntheticSubject(
        anatomy=anatomy,
        model=model,
        seed=seed,
        corpus=corpus,
        corpus_poses=measured,
        take=take,
        mandible=mandible_mesh(*args),
        skull=skull_mesh(*args),
        family=family,
        realism=realism,
        glitches=glitches,
        take_turns=take_turns,
    )


def _turned(model: TMJModel, motion: Motion, realism: Realism, rng: np.random.Generator) -> tuple[Motion, np.ndarray]:
    """The motion with its truth turned off the manifold (:mod:`.realism`), and the turns (F, 3)."""
    turns = off_manifold_turns(model, motion.controls, motion.closing, motion.poses, realism, rng)
    return replace(motion, poses=apply_turns(model, motion.poses, turns)), turns


def _realism(realism: Realism | bool | None, random_subject: bool) -> Realism:
    if realism is None:
        return REALISM_ON if random_subject else REALISM_OFF
    if isinstance(realism, bool):
        return REALISM_ON if realism else REALISM_OFF
    if not isinstance(realism, Realism):
        raise InputError(f"realism must be a Realism, True, False or None; got {type(realism).__name__}")
    return realism


def teeth_landmarks(landmarks: Landmarks | dict[str, np.ndarray]) -> np.ndarray:
    """Three points on the lower teeth an annotator would click: incisors and both first molars.

    Returns
    -------
    points : ndarray, shape (3, 3)
        Neutral pose, skull space, mm; the first is the reference point.
    """
    landmarks = check_landmarks(landmarks)
    chin, left, right, reach = landmarks.chin, landmarks.condyle_left, landmarks.condyle_right, landmarks.reach
    up = np.array([0.0, 0.08 * reach, 0.0])
    return np.array([chin, 0.55 * chin + 0.45 * left + up, 0.55 * chin + 0.45 * right + up])


def _extremal_document(subject: SyntheticSubject) -> dict:
    lm = subject.landmarks
    neutral = teeth_landmarks(lm)
    poses = []
    for name, pose in subject.model.extremal_poses().items():
        if name == "neutral":
            continue
        poses.append(
            {
                "name": name,
                "chin": [float(v) for v in transform_points(pose, lm.chin)],
                "transform": [[float(v) for v in row] for row in pose],
                "landmarks": {
                    "neutral": neutral.tolist(),
                    "posed": transform_points(pose, neutral).tolist(),
                },
            }
        )
    return {
        "units": "mm",
        "subject": subject.anatomy.name,
        "landmarks": lm.as_dict(),
        "poses": poses,
    }


def _info_document(subject: SyntheticSubject) -> dict:
    doc = {
        "usdjaw": __version__,
        "subject": subject.anatomy.name,
        "description": subject.anatomy.description,
        "seed": subject.seed,
        "corpus_frames": len(subject.corpus.poses),
        "take_frames": len(subject.take.poses),
        "noise": {
            "translation_mm": subject.anatomy.noise_translation_mm,
            "rotation_deg": subject.anatomy.noise_rotation_deg,
            "applied": bool(np.any(subject.corpus_poses != subject.corpus.poses)),
        },
        "corpus_segments": [list(s) for s in subject.corpus.segments],
        "take_segments": [list(s) for s in subject.take.segments],
        "presets": sorted(PRESETS),
    }
    if subject.realism.enabled:  # a plain subject keeps its exact document
        doc["realism"] = {**subject.realism.as_dict(), "take_floor": subject.floor().to_dict(),
                          "glitches": subject.glitches}
    if subject.family is not None:  # presets keep their exact document
        doc["family"] = subject.family
        doc["anatomy"] = {f.name: _json_value(getattr(subject.anatomy, f.name)) for f in fields(subject.anatomy)}
    return doc


def _json_value(value: object) -> object:
    return list(value) if isinstance(value, tuple) else value


def write_subject(subject: SyntheticSubject, out_dir: Path | str, force: bool = False) -> dict[str, Path]:
    """Write the subject's files (see :data:`SUBJECT_FILES`) into ``out_dir``, all or none.

    Returns
    -------
    paths : dict of role -> Path
    """
    out_dir = Path(out_dir)
    roles = list(SUBJECT_FILES)
    finals = [out_dir / SUBJECT_FILES[r] for r in roles]
    with atomic_outputs(finals, force=force) as temps:
        tmp = dict(zip(roles, temps))
        save_corpus(tmp["corpus"], subject.corpus_poses, _times(len(subject.corpus_poses)))
        save_corpus(tmp["corpus_truth"], subject.corpus.poses, _times(len(subject.corpus.poses)))
        save_landmarks(tmp["landmarks"], subject.landmarks)
        subject.mandible.export(tmp["mandible"], file_type="obj")
        subject.skull.export(tmp["skull"], file_type="obj")
        tmp["extremal"].write_text(json.dumps(_extremal_document(subject), indent=2) + "\n", encoding="utf-8")
        save_corpus(tmp["take"], subject.take.poses, _times(len(subject.take.poses)))
        write_curves(tmp["chin_track"], "chin", _times(len(subject.take.poses)), subject.take_chin)
        tmp["info"].write_text(json.dumps(_info_document(subject), indent=2) + "\n", encoding="utf-8")
    return dict(zip(roles, finals))


def _times(n: int) -> np.ndarray:
    return np.arange(n, dtype=np.float64)
