"""ChArUco calibration of the 8-camera rig against the renderer's true cameras."""

from __future__ import annotations

import os

import numpy as np
import pytest

import capture_fixtures as cf
from usdjaw.capture.calibrate import calibrate, compare_cameras
from usdjaw.capture.markers import BoardSpec
from usdjaw.capture.render import board_target, calibration_board_poses, render_calibration
from usdjaw.cli.capture import main
from usdjaw.capture.rig_layout import load_cameras
from usdjaw.errors import CaptureError

VIEWS = 96


@pytest.fixture(scope="module")
def views(tmp_path_factory):
    out = tmp_path_factory.mktemp("calib")
    r = cf.renderer()
    spec = BoardSpec()
    target = board_target(cf.subject().landmarks)
    poses = calibration_board_poses(r.cameras, target, spec, VIEWS, np.random.default_rng(0))
    paths = render_calibration(out, r, spec, poses)
    # A corrupt and a missing image are reported and skipped, never fatal.
    (paths["images"] / "front_a" / "000005.png").write_bytes(b"not a png")
    (paths["images"] / "left_b" / "000007.png").unlink()
    return r, spec, paths


@pytest.fixture(scope="module")
def result(views):
    _, spec, paths = views
    return calibrate(paths["images"], spec)


def test_calibration_meets_the_targets(views, result):
    r, _, _ = views
    assert [c.name for c in result.cameras] == sorted(c.name for c in r.cameras)
    for name, rms in result.rms.items():
        assert rms <= 0.2, name
        assert result.corners[name] > 300, name
    errors = compare_cameras(result.cameras, r.cameras)
    for name, e in errors.items():
        assert e["center_mm"] <= 0.1, (name, e)
        assert e["rotation_deg"] <= 0.02, (name, e)
    # Gauge: the world is the first camera's frame.
    first = result.cameras[0]
    np.testing.assert_allclose(first.R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(first.t, 0.0, atol=1e-12)


def test_bad_images_are_reported(result):
    text = " | ".join(result.problems)
    assert "front_a, view 5: unreadable image" in text
    assert "left_b, view 7: missing image" not in text  # a view that was never there is simply absent
    assert len(result.problems) == 1


def _linked(tmp_path, paths, rename=None, keep=None):
    """A symlinked copy of the calibration folder; ``rename`` shifts one camera's view numbers."""
    root = tmp_path / "views"
    for cam_dir in sorted(paths["images"].iterdir()):
        (root / cam_dir.name).mkdir(parents=True)
        for img in sorted(cam_dir.iterdir()):
            v = int(img.stem)
            if keep is not None and v not in keep:
                continue
            if cam_dir.name == rename:
                v += 1000
            os.symlink(img, root / cam_dir.name / f"{v:06d}.png")
    return root


def test_refuses_views_that_do_not_connect_all_cameras(views, tmp_path):
    _, spec, paths = views
    root = _linked(tmp_path, paths, rename="right_b", keep=set(range(40)))
    with pytest.raises(CaptureError, match="do not connect all cameras: right_b"):
        calibrate(root, spec)


def test_refuses_a_camera_with_too_few_views(views, tmp_path):
    _, spec, paths = views
    root = _linked(tmp_path, paths, keep={0, 1})
    with pytest.raises(CaptureError, match=r"camera \w+: \d board views"):
        calibrate(root, spec)


def test_cli_calibrate(views, tmp_path, capsys):
    _, _, paths = views
    root = _linked(tmp_path, paths, keep=set(range(48)))
    out = tmp_path / "cameras.json"
    assert main(["calibrate", str(root), "--board", str(paths["board"]), "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "RMS" in printed and "right_b" in printed
    assert len(load_cameras(out)) == 8
    # Never overwrites without --force; a usdjaw error is exit code 1 with a message.
    assert main(["calibrate", str(root), "--board", str(paths["board"]), "-o", str(out)]) == 1
    assert "--force" in capsys.readouterr().err


def test_tracking_with_the_calibrated_rig(result, tmp_path):
    """End to end: calibrated cameras (world = first camera) still give the jaw in skull space."""
    from usdjaw.capture.rig_layout import save_cameras
    from usdjaw.capture.track import track

    paths = cf.render_moving(tmp_path / "seq")
    save_cameras(tmp_path / "calibrated.json", result.cameras)
    res = track(paths["images"], load_cameras(tmp_path / "calibrated.json"), cf.renderer().layout, 0)
    _, jaw = cf.sequence_poses()
    assert res.frames.tolist() == list(range(cf.FRAMES))
    assert cf.jaw_vertex_error(res.jaw, jaw).mean() <= 0.03
