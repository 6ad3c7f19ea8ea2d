"""Motion patterns: chewing and speech as slider splines, baked and measured on the chin path."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from conftest import cached_rig, cached_subject, run_cli
from drivers_helpers import baked_poses, dominant_frequency, fitted_asset
from pxr import Usd

from usdjaw.author.rig_files import load_rig, write_rig_asset
from usdjaw.errors import CurveError, InputError
from usdjaw.pipeline.bake import bake_file
from usdjaw.pipeline.drivers import bake_controls_file, neutral_sliders, pattern_file
from usdjaw.solve.patterns import chew_keys, evaluate_keys
from usdjaw.solve.transforms import transform_points

FPS = 24.0
RATE = 1.5


@pytest.fixture(scope="module")
def rig_asset(tmp_path_factory):
    return fitted_asset(str(tmp_path_factory.mktemp("patterns")))


def chin_path(anim, rig):
    """The baked chin path on whole frames (the bake also samples the splines' knots between frames)."""
    times, poses = baked_poses(anim)
    chin = transform_points(poses, rig.reference_point)
    frames = np.arange(np.ceil(times[0]), np.floor(times[-1]) + 1)
    assert np.isin(frames, times).all()
    keep = np.isin(times, frames)
    return times[keep], chin[keep]


def measure_chewing(chin: np.ndarray, rig) -> dict:
    """Rate, side and stroke durations measured on a baked chin path (skull space: +X the subject's left)."""
    neutral = rig.reference_point
    opening = neutral[1] - chin[:, 1]  # mm below the contact position
    lateral = chin[:, 0] - neutral[0]
    speed = np.diff(opening)
    toward = np.sign(lateral[opening > 1.0].mean()) * lateral[1:]
    wide = opening[1:] > 3.0
    return {
        # The frontal loop: farther toward the working side on the way up (closing) than on the way down.
        "loop_mm": float(toward[wide & (speed < 0)].mean() - toward[wide & (speed > 0)].mean()),
        "rate_hz": dominant_frequency(opening, FPS),
        "lateral_mm": float(lateral[opening > 1.0].mean()),
        "opening_frames": int((speed > 0.05).sum()),
        "closing_frames": int((speed < -0.05).sum()),
        "max_opening_mm": float(opening.max()),
    }


@pytest.mark.parametrize("side, sign", [("left", 1.0), ("right", -1.0)])
def test_chewing_has_the_rate_side_and_stroke_shape_asked_for(rig_asset, tmp_path, side, sign):
    rig = load_rig(rig_asset)
    layer = tmp_path / "chew.usda"
    pattern_file(rig_asset, layer, "chew", side=side, rate=RATE, amplitude=0.35, cycles=12, fps=FPS)
    anim = tmp_path / "anim.usda"
    bake_file(layer, anim)  # what 'usdjaw bake chew.usda --from-controls' runs
    _, chin = chin_path(anim, rig)
    m = measure_chewing(chin, rig)
    print(f"chew {side}: {m}")
    assert m["rate_hz"] == pytest.approx(RATE, rel=0.02)
    assert sign * m["lateral_mm"] > 1.0  # toward the working side: the subject's left is +X
    assert m["closing_frames"] < 0.85 * m["opening_frames"]  # closing is the faster stroke
    assert m["loop_mm"] > 0.5
    assert 8.0 < m["max_opening_mm"] < 35.0
    # Inside the envelope: every baked chin point within the rig's own reproduction error of it.
    assert rig.envelope.contains(chin, tol_mm=0.05).all()


def test_alternate_switches_the_working_side(rig_asset, tmp_path):
    rig = load_rig(rig_asset)
    layer = tmp_path / "alt.usda"
    pattern_file(rig_asset, layer, "chew", side="alternate", rate=1.0, amplitude=0.3, cycles=8, switch_every=2,
                 fps=FPS)
    anim = tmp_path / "anim.usda"
    bake_file(layer, anim)
    _, chin = chin_path(anim, rig)
    lateral = chin[:, 0] - rig.reference_point[0]
    blocks = [lateral[int(k * 2 * FPS): int((k + 1) * 2 * FPS)].mean() for k in range(4)]
    assert blocks[0] < -0.5 and blocks[1] > 0.5 and blocks[2] < -0.5 and blocks[3] > 0.5, blocks


def test_the_layer_holds_editable_splines_that_the_bake_evaluates(rig_asset, tmp_path):
    layer = tmp_path / "chew.usda"
    run = pattern_file(rig_asset, layer, "chew", side="right", rate=1.2, amplitude=0.3, cycles=3, fps=FPS)
    stage = Usd.Stage.Open(str(layer))
    rig_prim = stage.GetPrimAtPath("/Character/Rig")
    for name in ("jaw:sx", "jaw:sy", "jaw:sz"):
        attr = rig_prim.GetAttribute(name)
        assert attr.HasSpline() and not attr.GetTimeSamples()
        times, values = run.keys.keys[name]
        assert len(attr.GetSpline().GetKnots()) == len(times)
        between = np.linspace(times[0], times[-1], 97)
        assert np.allclose([attr.Get(t) for t in between], evaluate_keys(times, values, between), atol=1e-9)
    sublayer = stage.GetRootLayer().subLayerPaths[0]
    assert sublayer.startswith("../") and (layer.parent / sublayer).resolve() == rig_asset.resolve()


def test_speech_co_articulates_and_rounds(rig_asset, tmp_path):
    rig = load_rig(rig_asset)
    visemes = tmp_path / "visemes.csv"
    # "papa, oh": an open vowel squeezed between bilabials opens less than a held one; O protrudes.
    visemes.write_text("time,viseme\n0.0,sil\n0.3,PP\n0.38,aa\n0.46,PP\n0.54,aa\n0.9,aa\n1.3,O\n1.7,sil\n")
    layer = tmp_path / "speech.usda"
    run = pattern_file(rig_asset, layer, "speech", visemes=visemes, fps=FPS)
    sy = dict(zip(np.round(run.keys.keys["jaw:sy"][0] / FPS, 2), run.keys.keys["jaw:sy"][1]))
    sz = dict(zip(np.round(run.keys.keys["jaw:sz"][0] / FPS, 2), run.keys.keys["jaw:sz"][1]))
    s0 = neutral_sliders(rig)
    assert sy[0.3] - s0[1] < 0.05 and sy[0.38] < sy[0.9] - 0.1  # co-articulated short vowel, closed bilabial
    assert sz[1.3] > s0[2] + 0.2 and abs(sz[0.9] - s0[2]) < 0.05
    anim = tmp_path / "anim.usda"
    bake_file(layer, anim)
    _, chin = chin_path(anim, rig)
    assert rig.envelope.contains(chin, tol_mm=0.05).all()
    # The same track as ARPAbet phonemes from a forced aligner gives the same keys.
    phonemes = tmp_path / "phonemes.csv"
    phonemes.write_text("time,viseme\n0.0,SIL\n0.3,P\n0.38,AA1\n0.46,B\n0.54,AA0\n0.9,AA1\n1.3,OW1\n1.7,sil\n")
    again = pattern_file(rig_asset, tmp_path / "phonemes.usda", "speech", visemes=phonemes, fps=FPS)
    for name in ("jaw:sx", "jaw:sy", "jaw:sz"):
        assert np.array_equal(again.keys.keys[name][1], run.keys.keys[name][1])
    bad = tmp_path / "bad.csv"
    bad.write_text("time,viseme\n0.0,sil\n0.2,XX\n")
    with pytest.raises(CurveError, match=r"line 3: unknown viseme 'XX'"):
        pattern_file(rig_asset, tmp_path / "bad.usda", "speech", visemes=bad)


def test_pattern_refusals(rig_asset, tmp_path):
    with pytest.raises(InputError, match="rate"):
        pattern_file(rig_asset, tmp_path / "x.usda", "chew", rate=-1.0)
    with pytest.raises(InputError, match="side"):
        pattern_file(rig_asset, tmp_path / "x.usda", "chew", side="up")
    with pytest.raises(ValueError, match="too short"):
        chew_keys([0.5, 0.0, 0.1], rate=10.0, fps=24.0)
    assert not (tmp_path / "x.usda").exists()


def test_cli_pattern_then_bake_from_controls(rig_asset, tmp_path):
    layer, anim = tmp_path / "chew.usda", tmp_path / "anim.usda"
    proc = run_cli("pattern", "chew", "--rig", str(rig_asset), "--side", "left", "--rate", "1.2", "--amplitude",
                   "0.3", "-o", str(layer))
    assert proc.returncode == 0 and "chewing, left side, 1.2 Hz" in proc.stdout, proc.stderr
    proc = run_cli("bake", str(layer), "--from-controls", "-o", str(anim))
    assert proc.returncode == 0, proc.stderr
    times = baked_poses(anim)[0]  # every whole frame of the 8 cycles, plus the knots between frames
    assert np.array_equal(times[times == np.round(times)], np.arange(8 * 20 + 1))


def test_the_same_pattern_layer_bakes_on_a_retargeted_creature(rig_asset, tmp_path):
    from usdjaw.io.target_poses import load_target_poses
    from usdjaw.capture.synthetic.subject import write_subject
    from usdjaw.solve.retarget import retarget_rig

    creature = cached_subject("creature", 600)
    write_subject(creature, tmp_path / "creature")
    poses = load_target_poses(tmp_path / "creature" / "extremal_poses.json")
    result = retarget_rig(cached_rig("human_a"), poses.poses, landmarks=poses.landmarks, mode="full",
                          weights="creature")
    creature_asset = write_rig_asset(tmp_path / "creature_rig.usda", result.rig, creature.mandible)
    layer = tmp_path / "chew.usda"
    pattern_file(rig_asset, layer, "chew", side="left", rate=RATE, amplitude=0.35, cycles=12, fps=FPS)
    digest = hashlib.sha256(layer.read_bytes()).hexdigest()
    proc = run_cli("bake", str(creature_asset), "--controls", str(layer), "-o", str(tmp_path / "creature_anim.usda"))
    assert proc.returncode == 0, proc.stderr
    assert hashlib.sha256(layer.read_bytes()).hexdigest() == digest
    creature_rig = load_rig(creature_asset)
    _, chin = chin_path(tmp_path / "creature_anim.usda", creature_rig)
    m = measure_chewing(chin, creature_rig)
    print(f"chew on the creature: {m}")
    assert m["rate_hz"] == pytest.approx(RATE, rel=0.02) and m["lateral_mm"] > 1.0
    assert m["closing_frames"] < 0.85 * m["opening_frames"]
    assert creature_rig.envelope.contains(chin, tol_mm=0.05).all()
    # The creature's jaw is not the human's: the same curves give it a different opening.
    human = measure_chewing(chin_path(*_bake_on(rig_asset, layer, tmp_path))[1], load_rig(rig_asset))
    assert abs(m["max_opening_mm"] - human["max_opening_mm"]) > 1.0


def _bake_on(rig_asset, layer, tmp_path):
    out = tmp_path / "human_anim.usda"
    bake_controls_file(rig_asset, layer, out)
    return out, load_rig(rig_asset)
