"""usdjaw's calibration against OpenCV 5's multi-view calibration on the same ChArUco views (benchmarks/calibration.py)."""

from __future__ import annotations

import numpy as np
import pytest

import capture_fixtures as cf
from usdjaw.capture.calibrate import calibrate_views, compare_cameras, detect_views
from usdjaw.capture.calibrate_peer import opencv_multiview, rig_reprojection_rms
from usdjaw.capture.markers import BoardSpec
from usdjaw.capture.render import board_target, calibration_board_poses, render_calibration

VIEWS = 20


@pytest.fixture(scope="module")
def views(tmp_path_factory):
    r = cf.renderer()
    spec = BoardSpec()
    poses = calibration_board_poses(r.cameras, board_target(cf.subject().landmarks), spec, VIEWS,
                                    np.random.default_rng(0))
    paths = render_calibration(tmp_path_factory.mktemp("peer"), r, spec, poses)
    return r, spec, detect_views(paths["images"], spec)


def _scores(cameras, truth, views, spec):
    errors = compare_cameras(cameras, truth).values()
    centre = np.array([e["center_mm"] for e in errors])
    rotation = np.array([e["rotation_deg"] for e in errors])
    return {"centre mean": centre.mean(), "centre max": centre.max(), "rotation mean": rotation.mean(),
            "rotation max": rotation.max(), "rms": rig_reprojection_rms(cameras, views, spec)}


def test_usdjaw_is_at_least_as_accurate_as_opencv_multiview(views):
    r, spec, found = views
    ours = _scores(calibrate_views(found, spec).cameras, r.cameras, found, spec)
    peer_cameras = opencv_multiview(found, spec)
    peer = _scores(peer_cameras, r.cameras, found, spec)
    print({k: (round(ours[k], 4), round(peer[k], 4)) for k in ours})
    # The peer ran properly (a broken hand-over gives a rig hundreds of mm off) ...
    assert [c.name for c in peer_cameras] == sorted(c.name for c in r.cameras)
    assert peer["centre max"] < 5.0 and peer["rotation max"] < 1.0 and peer["rms"] < 0.5
    # ... and usdjaw is no worse on any score.
    for key in ours:
        assert ours[key] <= peer[key], (key, ours[key], peer[key])


def test_the_common_score_sees_a_wrong_camera(views):
    r, spec, found = views
    cameras = calibrate_views(found, spec).cameras
    good = rig_reprojection_rms(cameras, found, spec)
    cameras[3].K = cameras[3].K.copy()
    cameras[3].K[0, 0] *= 1.01  # 1 % focal error: ~5 px at the board's edge
    assert rig_reprojection_rms(cameras, found, spec) > 3 * good
