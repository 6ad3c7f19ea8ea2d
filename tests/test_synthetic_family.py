"""The family of synthetic subjects: random anatomies from documented ranges (usdjaw.capture.synthetic.family)."""

import json
from dataclasses import fields

import numpy as np
import pytest

from conftest import run_cli
from usdjaw.capture.synthetic import family
from usdjaw.capture.synthetic.anatomy import PRESETS, Anatomy, get_anatomy
from usdjaw.capture.synthetic.family import (
    CREATURE_ANISOTROPY,
    CREATURE_SCALE,
    RANGES_CREATURE,
    RANGES_HUMAN,
    draw_anatomy,
    landmark_measures,
    random_anatomy,
)
from usdjaw.capture.synthetic.subject import SUBJECT_FILES, make_subject, write_subject
from usdjaw.cli import synth as synth_cmd
from usdjaw.errors import InputError
from usdjaw.solve.empirical_fit import fit_empirical_rig
from usdjaw.solve.evaluation import error_stats, held_out_errors
from usdjaw.solve.transforms import rigidity_error, transform_points

HUMAN_SEEDS = tuple(range(10))
CREATURE_SEEDS = (0, 1, 2, 3, 4)
CASES = [("human", s) for s in HUMAN_SEEDS] + [("creature", s) for s in CREATURE_SEEDS]
FRAMES = 1200

# Envelope figures at the incisors (mm): widest opening, protrusion on the teeth, lateral excursion.
# Humans: published adult ranges ~40-60, ~7-11 and ~8-12 mm, widened a little for small adults.
HUMAN_BANDS = {"opening": (36.0, 60.0), "protrusion": (6.0, 12.0), "lateral": (6.5, 13.0)}
# Creatures: the base anatomy's figures (wider angles and travels), times its smallest / largest axis scale.
CREATURE_BANDS = {"opening": (35.0, 95.0), "protrusion": (4.5, 14.0), "lateral": (4.0, 18.0)}


def envelope_figures(subject) -> dict[str, float]:
    """Widest opening, protrusion with the teeth (nearly) together, and left / right excursion of the corpus."""
    chin0 = subject.landmarks["chin"]
    d = transform_points(subject.corpus_poses, chin0) - chin0
    closed = d[:, 1] > -(subject.anatomy.overbite_mm + 1.0)  # the top of the shield: teeth in contact
    return {
        "opening": float(np.linalg.norm(d, axis=1).max()),
        "protrusion": float(d[closed, 2].max()),
        "left": float(d[:, 0].max()),
        "right": float(-d[:, 0].min()),
    }


_subjects: dict = {}


def subject_of(kind: str, seed: int):
    if (kind, seed) not in _subjects:
        _subjects[kind, seed] = make_subject("random", FRAMES, seed, kind=kind)
    return _subjects[kind, seed]


@pytest.mark.parametrize("kind,seed", CASES)
def test_every_drawn_anatomy_is_within_its_ranges(kind, seed):
    drawn = draw_anatomy(seed, kind)
    ranges = RANGES_HUMAN if kind == "human" else RANGES_CREATURE
    assert set(drawn.parameters) == set(ranges)
    for key, value in drawn.parameters.items():
        low, high = ranges[key]
        assert low <= value <= high, key
    scale = np.asarray(drawn.scale)
    if kind == "human":
        np.testing.assert_array_equal(scale, 1.0)
    else:
        assert np.all((CREATURE_SCALE[0] <= scale) & (scale <= CREATURE_SCALE[1]))
        assert scale.max() <= CREATURE_ANISOTROPY * scale.min()
    a = drawn.anatomy
    assert a.name == f"random_{kind}_{seed}" and random_anatomy(seed, kind) == a
    # The landmarks read back to the drawn measures once the scale is undone (to the file's 1e-6 rounding).
    unscaled = Anatomy(**{**{f.name: getattr(a, f.name) for f in fields(a)},
                          **{k: tuple(np.asarray(getattr(a, k)) / scale) for k in ("condyle_left", "condyle_right",
                                                                                   "chin")}})
    for key, value in landmark_measures(unscaled).items():
        assert value == pytest.approx(drawn.parameters[key], abs=1e-4), key
    # Angles are not scaled; every length is scaled by one of the axis scales.
    for key in ("eminence_start_deg", "eminence_asymmetry_deg", "max_opening_deg", "hinge_limit_deg",
                "canine_guidance_deg", "progressive_side_shift_deg", "noise_rotation_deg"):
        assert getattr(a, key) == pytest.approx(drawn.parameters[key], abs=1e-6)
    for key in ("max_travel_mm", "overbite_mm", "immediate_side_shift_mm"):
        assert np.any(np.abs(getattr(a, key) - drawn.parameters[key] * scale) <= 1e-6), key


@pytest.mark.parametrize("kind,seed", CASES)
def test_corpus_is_rigid_finite_and_in_plausible_ranges(kind, seed):
    s = subject_of(kind, seed)
    for poses in (s.corpus_poses, s.corpus.poses, s.take.poses):
        assert np.all(np.isfinite(poses))
        assert rigidity_error(poses).max() < 1e-9
    f = envelope_figures(s)
    scale = np.asarray(s.family["scale"])
    bands = HUMAN_BANDS if kind == "human" else CREATURE_BANDS
    for key, (low, high) in bands.items():
        for value in ([f["left"], f["right"]] if key == "lateral" else [f[key]]):
            assert low * scale.min() <= value <= high * scale.max(), (key, value)
    print(f"{kind} {seed}: " + ", ".join(f"{k} {v:.1f}" for k, v in f.items()) + f", scale {scale.round(2).tolist()}")


@pytest.mark.parametrize("seed", [s for s in HUMAN_SEEDS if abs(random_anatomy(s).eminence_asymmetry_deg) >= 2.0])
def test_asymmetric_subjects_are_asymmetric(seed):
    """With one eminence steeper, a straight protrusion drops that condyle more: the mandible rolls."""
    s = subject_of("human", seed)
    lm = s.landmarks
    start, stop = next((a, b) for label, a, b in s.corpus.segments if label == "protrusion")
    left = transform_points(s.corpus.poses[start:stop], lm["condyle_left"])
    right = transform_points(s.corpus.poses[start:stop], lm["condyle_right"])
    drop_lead = (right[:, 1] - lm["condyle_right"][1]) - (left[:, 1] - lm["condyle_left"][1])  # < 0: right lower
    extreme = drop_lead[np.argmax(np.abs(drop_lead))]
    assert abs(extreme) > 0.15  # mm
    assert np.sign(extreme) == -np.sign(s.anatomy.eminence_asymmetry_deg)  # the steeper side drops more


def test_seeds_differ_and_a_seed_is_deterministic(tmp_path):
    a, b = random_anatomy(5), random_anatomy(6)
    assert a != b and a.condyle_left != b.condyle_left and a.eminence_start_deg != b.eminence_start_deg
    assert random_anatomy(5, "creature") != random_anatomy(5)
    outs = [tmp_path / name for name in ("one", "two", "other")]
    for out, seed in zip(outs, (5, 5, 6)):
        write_subject(make_subject("random", 600, seed), out)
    for name in SUBJECT_FILES.values():
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes(), name
    assert (outs[0] / "corpus.npz").read_bytes() != (outs[2] / "corpus.npz").read_bytes()


def test_subject_json_records_the_drawn_parameters(tmp_path):
    s = make_subject("random", 600, 4, kind="creature")
    write_subject(s, tmp_path)
    info = json.loads((tmp_path / "subject.json").read_text())
    assert info["subject"] == "random_creature_4"
    fam = info["family"]
    assert fam["kind"] == "creature" and fam["seed"] == 4 and fam["attempts"] >= 1 and len(fam["scale"]) == 3
    assert fam["parameters"] == draw_anatomy(4, "creature").parameters
    rebuilt = Anatomy(**{k: tuple(v) if isinstance(v, list) else v for k, v in info["anatomy"].items()})
    assert rebuilt == s.anatomy


def test_presets_are_unchanged_and_misuse_is_refused():
    assert get_anatomy("human_a") is PRESETS["human_a"]
    assert make_subject("human_b", 60).family is None
    assert get_anatomy("random", seed=2, kind="creature") == random_anatomy(2, "creature")
    with pytest.raises(InputError, match="random"):
        get_anatomy("human_a", kind="creature")
    with pytest.raises(InputError, match="needs a seed"):
        get_anatomy("random")
    with pytest.raises(InputError, match="kind applies only"):
        make_subject("human_a", 60, kind="human")
    with pytest.raises(InputError, match="human, creature"):
        make_subject("random", 60, kind="dragon")
    with pytest.raises(InputError, match="seed"):
        random_anatomy(-1)


def test_a_range_no_anatomy_survives_is_reported(monkeypatch):
    monkeypatch.setitem(family.RANGES_HUMAN, "lateral_travel_mm", (30.0, 31.0))  # beyond any protrusion travel
    with pytest.raises(InputError, match="no valid anatomy in 50 draws.*another seed"):
        draw_anatomy(0)


def test_synth_cli_in_process(tmp_path, capsys):
    out = tmp_path / "creature"
    args = ["--subject", "random", "--seed", "3", "--kind", "creature", "--frames", "600", "--out", str(out)]
    assert synth_cmd.main(args) == 0
    assert "random_creature_3" in capsys.readouterr().out
    assert json.loads((out / "subject.json").read_text())["family"]["kind"] == "creature"
    assert synth_cmd.main(["--subject", "human_a", "--kind", "human", "--out", str(tmp_path / "x")]) == 1
    err = capsys.readouterr().err
    assert "--kind applies only to --subject random" in err and not (tmp_path / "x").exists()
    assert "--kind" in synth_cmd.build_parser().format_help()


@pytest.mark.slow
def test_synth_cli_subprocess_matches_in_process(tmp_path):
    out = tmp_path / "cli"
    proc = run_cli("synth", "--subject", "random", "--seed", "3", "--frames", "600", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    info = json.loads((out / "subject.json").read_text())
    assert info["subject"] == "random_human_3" and info["family"]["kind"] == "human"
    again = tmp_path / "again"
    assert synth_cmd.main(["--subject", "random", "--seed", "3", "--frames", "600", "--out", str(again),
                           "--quiet"]) == 0
    for name in SUBJECT_FILES.values():
        assert (out / name).read_bytes() == (again / name).read_bytes(), name


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_empirical_rig_fits_random_humans(seed):
    # The plain three-DOF subject: with realism on the bound is the floor's (tests/test_fidelity.py).
    s = make_subject("random", 3000, seed, realism=False)
    rig = fit_empirical_rig(s.corpus_poses, s.landmarks)
    errors = held_out_errors(s.corpus_poses, s.take.poses, s.landmarks, s.mandible.vertices, rigs=(), empirical=rig)
    stats = error_stats(errors["empirical"])
    print(f"random_human_{seed}: held-out mean {stats.mean_mm:.4f} mm, p95 {stats.p95_mm:.4f} mm, "
          f"max {stats.max_mm:.4f} mm")
    assert stats.mean_mm <= 0.05
