"""Face-capture curves (Live Link Face CSV) -> calibrated sliders -> baked jaw, against known poses."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import run_cli
from drivers_helpers import baked_poses
from pxr import Usd

import usd_fixtures as fx
from usdjaw.author.rig_files import load_rig
from usdjaw.cli import bake as bake_cmd
from usdjaw.errors import CurveError, InputError
from usdjaw.io.arkit import LIVE_LINK_FACE_COLUMNS, read_arkit_take, timecode_from_frame, write_arkit_take
from usdjaw.pipeline.drivers import bake_arkit_file, neutral_sliders
from usdjaw.solve.arkit_map import ChannelMap, calibrate, isotonic, sliders_from_fractions
from usdjaw.solve.transforms import transform_points

FPS = 60.0
#: Absolute frame of the takes' first timecode: 10:04:59:50 at 60 fps, so the timecodes cross a minute.
START = ((10 * 60 + 4) * 60 + 59) * 60 + 50


def response(fractions: np.ndarray) -> np.ndarray:
    """The 'phone's' known blend-shape response: monotone, non-linear, not 0 at rest.

    fractions (F, 4) open, forward, left, right -> coefficients (F, 4) JawOpen, JawForward, JawLeft, JawRight.
    """
    f = np.clip(fractions, 0.0, 1.0)
    return np.column_stack([
        0.04 + 0.9 * f[:, 0] ** 0.6,
        0.02 + 0.8 * (1 - (1 - f[:, 1]) ** 2),
        0.7 * f[:, 2] ** 1.5,
        0.01 + 0.75 * np.sin(0.5 * np.pi * f[:, 3]),
    ])


def _curves(coefficients: np.ndarray) -> dict[str, np.ndarray]:
    c = {name: coefficients[:, k] for k, name in enumerate(("JawOpen", "JawForward", "JawLeft", "JawRight"))}
    # Other curves a real take carries: blinks and a head turn, which the jaw mapping must ignore.
    t = np.arange(len(coefficients))
    c["EyeBlinkLeft"] = 0.5 + 0.5 * np.sin(t / 7.0)
    c["HeadYaw"] = 0.1 * np.sin(t / 30.0)
    return c


def rom_fractions(sweep: int = 240, rest: int = 30) -> np.ndarray:
    """A guided range-of-motion take: each movement once, rest -> extreme at a steady pace, back, rest."""
    parts = [np.zeros((rest, 4))]
    for k in range(4):
        up = np.zeros((sweep, 4))
        up[:, k] = np.linspace(0.0, 1.0, sweep)
        down = up[::-1][: sweep // 4 * 4 : 4]  # back to rest quickly
        parts += [up, down, np.zeros((rest, 4))]
    return np.concatenate(parts)


def performance_fractions(frames: int = 400, seed: int = 3) -> np.ndarray:
    """Smooth known curves: opening, protrusion, and a lateral that goes left then right."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, frames)
    opening = np.clip(0.5 + 0.45 * np.sin(2 * np.pi * (2.3 * t + rng.uniform())), 0, 1)
    forward = np.clip(0.5 + 0.5 * np.sin(2 * np.pi * (1.1 * t + rng.uniform())), 0, 1)
    lateral = 0.9 * np.sin(2 * np.pi * (1.7 * t + rng.uniform()))
    return np.column_stack([opening, forward, np.maximum(-lateral, 0), np.maximum(lateral, 0)])


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    out = tmp_path_factory.mktemp("arkit")
    asset = fx.write_test_character(out)
    rom = rom_fractions()
    write_arkit_take(out / "rom.csv", START + np.arange(len(rom)), FPS, _curves(response(rom)))
    perf = performance_fractions()
    write_arkit_take(out / "take.csv", START + np.arange(len(perf)), FPS, _curves(response(perf)))
    return asset, out / "rom.csv", out / "take.csv", perf


def test_the_documented_layout_round_trips(tmp_path):
    frames = START + np.arange(5)
    path = write_arkit_take(tmp_path / "t.csv", frames, FPS, {"JawOpen": np.linspace(0, 1, 5)})
    header = path.read_text().splitlines()[0].split(",")
    assert header[:4] == ["Timecode", "BlendShapeCount", "EyeBlinkLeft", "EyeLookDownLeft"]
    assert header[16:21] == ["JawForward", "JawRight", "JawLeft", "JawOpen", "MouthClose"]
    assert header[-9:-6] == ["HeadYaw", "HeadPitch", "HeadRoll"] and len(header) == 2 + 52 + 9
    assert path.read_text().splitlines()[1].startswith("10:04:59:50.000,61,")
    take = read_arkit_take(path)
    assert take.fps == 60 and take.start_timecode == "10:04:59:50.000"
    assert np.array_equal(take.frames, frames) and np.array_equal(take.times(), np.arange(5))
    assert np.allclose(take.curves["JawOpen"], np.linspace(0, 1, 5)) and not take.dropped and not take.duplicates
    assert timecode_from_frame(START + 10, FPS) == "10:05:00:00.000"


def test_calibrated_bake_reproduces_the_known_poses(files, tmp_path):
    asset, rom, take, perf = files
    rig = load_rig(asset)
    truth_sliders = sliders_from_fractions(perf, neutral_sliders(rig))
    truth = rig.pose_from_sliders(truth_sliders)
    run = bake_arkit_file(asset, take, tmp_path / "anim.usda", calibration_path=rom)
    times, baked = baked_poses(tmp_path / "anim.usda")
    assert np.array_equal(times, np.arange(len(perf)))
    v, _ = fx.mandible()
    err = np.linalg.norm(transform_points(baked, v) - transform_points(truth, v), axis=-1)
    print(f"baked vs known poses: max {err.max():.4f} mm over {err.shape[0]} frames")
    assert err.max() < 0.1, err.max()
    # Without the calibration (a linear map of the raw coefficients) the same take misses by millimetres.
    linear = sliders_from_fractions(np.clip((response(perf) - response(np.zeros((1, 4)))) /
                                            (response(np.ones((1, 4))) - response(np.zeros((1, 4)))), 0, 1),
                                    neutral_sliders(rig))
    naive = np.linalg.norm(transform_points(rig.pose_from_sliders(linear), v) - transform_points(truth, v), axis=-1)
    print(f"uncalibrated linear map: max {naive.max():.2f} mm")
    assert naive.max() > 2.0, naive.max()
    # Every pose inside the envelope: sliders in the unit cube (this fixture rig's envelope is not bijective
    # near B, so its inside test is checked on fitted rigs, tests/test_drivers_patterns.py).
    assert ((run.sliders >= 0) & (run.sliders <= 1)).all() and np.ptp(run.sliders, axis=0).min() > 0.5
    stage = Usd.Stage.Open(str(tmp_path / "anim.usda"))
    rig_prim = stage.GetPrimAtPath("/Character/Rig")
    assert rig_prim.GetAttribute("jaw:sy").Get(100) == pytest.approx(run.sliders[100, 1])


def test_given_rom_ranges_match_the_detected_ones(files, tmp_path):
    asset, rom, take, _ = files
    detected = bake_arkit_file(asset, take, tmp_path / "a.usda", calibration_path=rom).calibration.segments
    ranges = {m: (float(a), float(b)) for m, (a, b) in detected.items()}
    given = bake_arkit_file(asset, take, tmp_path / "b.usda", calibration_path=rom, ranges=ranges)
    assert given.calibration.segments == detected
    # The open sweep starts after the 30 rest frames and peaks 239 frames later.
    assert detected["open"] == (30, 269)


def test_monotone_map_pieces():
    assert np.array_equal(isotonic([1, 3, 2, 4]), [1, 2.5, 2.5, 4])
    m = ChannelMap.from_sweep(0.1 + np.sqrt(np.linspace(0, 1, 50)) + np.random.default_rng(0).normal(0, 0.01, 50))
    assert np.all(np.diff(m.fractions) >= 0) and m.fractions[0] == 0 and m.fractions[-1] == 1
    values = m(np.linspace(-1, 3, 200))
    assert np.all(np.diff(values) >= 0) and values.min() == 0 and values.max() == 1
    with pytest.raises(ValueError, match="does not rise"):
        calibrate(np.zeros((40, 4)) + np.linspace(1, 0, 40)[:, None], {m: (0, 39) for m in ("open", "forward",
                                                                                          "left", "right")})


def test_dropped_and_duplicated_frames_are_reported(files, tmp_path, capsys):
    asset, rom, _, perf = files
    frames = START + np.arange(100, dtype=float)
    frames = np.delete(frames, [40, 41, 42])  # the phone dropped three frames
    coeffs = response(perf[: len(frames)])
    path = write_arkit_take(tmp_path / "gappy.csv", frames, FPS, _curves(coeffs))
    lines = path.read_text().splitlines()
    lines.insert(11, lines[10])  # and wrote one frame twice
    path.write_text("\n".join(lines) + "\n")
    take = read_arkit_take(path)
    assert take.duplicates == [12] and take.dropped == [(START + 39, 3)]
    assert bake_cmd.main([str(asset), "--arkit", str(path), "--calibration", str(rom), "-o", str(tmp_path / "g.usda")]) == 0
    stdout = capsys.readouterr().out
    assert "1 duplicated frame(s) dropped (lines 12)" in stdout
    assert f"3 frame(s) dropped by the capture after frame {START + 39}" in stdout
    assert bake_cmd.main([str(asset), "--sliders", str(path), "--fps", "60", "-o", str(tmp_path / "h.usda")]) == 1
    assert "--fps apply to --arkit only" in capsys.readouterr().err
    times, _ = baked_poses(tmp_path / "g.usda")
    assert len(times) == 97 and times[40] == 43


@pytest.mark.parametrize("edit, message", [
    (lambda lines: [lines[0].replace(",JawOpen", ",JawOpn")] + lines[1:], r"line 1: missing column\(s\) JawOpen"),
    (lambda lines: lines[:5] + [lines[5].replace(lines[5].split(",")[19], "nan", 1)] + lines[6:],
     r"line 6, column JawOpen: 'nan' is not a finite number"),
    (lambda lines: lines[:7] + ["10:05:00:0x.000" + lines[7][15:]] + lines[8:], r"line 8: timecode '10:05:00:0x.000'"),
    (lambda lines: lines[:3] + ["10:04:58:00.000" + lines[3][15:]] + lines[4:], r"line 4: timecode .* goes back"),
    (lambda lines: ["frame,jawOpen,jawForward,jawLeft,jawRight"] + [f"{i},0.1,0,0,0" for i in range(5)],
     r"line 1: header starts .*not a Live Link Face CSV"),
    (lambda lines: lines[:3] + [lines[3].rsplit(",", 5)[0]] + lines[4:], r"line 4: 58 fields for 63 columns"),
    (lambda lines: lines[:2] + [lines[2].replace(lines[2].split(",")[19], "1_0", 1)] + lines[3:],
     r"line 3, column JawOpen: '1_0' is not a number"),
    (lambda lines: lines[:1], r"no frames after the header"),
])
def test_bad_takes_fail_naming_the_row(files, tmp_path, edit, message):
    _, _, take, _ = files
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(edit(take.read_text().splitlines())) + "\n")
    with pytest.raises(CurveError, match=message):
        read_arkit_take(bad)
    assert issubclass(CurveError, InputError)


def test_cli_bad_take_is_one_line_and_writes_nothing(files, tmp_path):
    asset, rom, take, _ = files
    bad = tmp_path / "bad.csv"
    bad.write_text(take.read_text().replace("Timecode", "Time", 1))
    out = tmp_path / "anim.usda"
    proc = run_cli("bake", str(asset), "--arkit", str(bad), "-o", str(out))
    assert proc.returncode == 1 and "not a Live Link Face CSV" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not out.exists()
    assert LIVE_LINK_FACE_COLUMNS[0] == "Timecode"
