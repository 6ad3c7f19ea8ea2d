"""The synthetic renderer: geometry of what it draws, occlusion, files of docs/file-formats.md#rendered-session."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

import capture_fixtures as cf
from usdjaw.capture.geometry import camera_block, project_with_camera_jacobian
from usdjaw.capture.markers import BoardSpec, load_board, save_board
from usdjaw.capture.render import board_target, calibration_board_poses, image_path
from usdjaw.capture.rig_layout import face_corners, load_cameras, load_cubes, save_cameras, save_cubes
from usdjaw.errors import CaptureError, OutputExistsError
from usdjaw.io.corpus import load_corpus


@pytest.fixture(scope="module")
def scene():
    r = cf.renderer()
    poses = np.stack([c.pose_in_bone for c in r.layout.cubes])
    return r, poses, r.render_cubes(poses, 0)


def _detector(dictionary="DICT_4X4_50"):
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)), params)


def _visible_tags(r, poses, cam):
    """Tags whose face points at the camera (what back-face culling keeps): id -> (corners, cosine of view angle)."""
    out = {}
    for cube, pose in zip(r.layout.cubes, poses):
        for face, tag in cube.faces.items():
            corners = face_corners(face, r.layout.cube_size_mm, r.layout.tag_size_mm) @ pose[:3, :3].T + pose[:3, 3]
            normal = np.cross(corners[1] - corners[0], corners[3] - corners[0])
            normal = -normal / np.linalg.norm(normal)
            view = cam.center - corners.mean(0)
            cos = normal @ view / np.linalg.norm(view)
            if cos > 0:
                out[tag] = corners, cos
    return out


def test_rig_is_the_papers(scene):
    r, _, images = scene
    assert len(r.cameras) == 8
    names = [c.name for c in r.cameras]
    for side in ("left", "right", "front", "below"):
        assert sum(n.startswith(side) for n in names) == 2
    target = board_target(cf.subject().landmarks)
    for cam in r.cameras:
        assert 250 <= np.linalg.norm(cam.center - target) <= 400
        assert images[cam.name].shape == (cam.height, cam.width) and images[cam.name].dtype == np.uint8
        # The mouth is in front of every camera and inside its image.
        uv = project_with_camera_jacobian(target[None], camera_block(cam.K, cam.dist, cam.R, cam.t))[0]
        assert 0 < uv[0] < cam.width and 0 < uv[1] < cam.height
    assert len(r.layout.cubes) == 4 and {c.bone for c in r.layout.cubes} == {"skull", "jaw"}


def test_detected_tags_are_where_the_truth_projects_them(scene):
    r, poses, images = scene
    det = _detector()
    errors = []
    for cam in r.cameras:
        corners, ids, _ = det.detectMarkers(images[cam.name])
        visible = _visible_tags(r, poses, cam)
        block = camera_block(cam.K, cam.dist, cam.R, cam.t)
        assert ids is not None and len(ids) >= 4, cam.name
        for c, tag in zip(corners, ids.ravel()):
            # Only front faces are drawn (back-face culling) ...
            assert int(tag) in visible, (cam.name, int(tag))
            # ... with their real bitmap at the right place: ArUco's corners
            # (biased by blur and foreshortening, which the photometric step
            # removes) sit near the true projection, in OpenCV's order.
            corners3d, cos = visible[int(tag)]
            err = np.linalg.norm(c.reshape(4, 2) - project_with_camera_jacobian(corners3d, block), axis=1)
            # At grazing views (cos < 0.5, steeper than 60 degrees) the bias reaches ~3 px.
            assert err.max() < (1.5 if cos > 0.5 else 3.5), (cam.name, int(tag), cos, err)
            errors.append(err)
    assert len(errors) >= 50
    assert np.mean(errors) < 0.6


def test_nearer_cube_hides_the_one_behind():
    r = cf.renderer(noise_sigma=0.0)
    cam = next(c for c in r.cameras if c.name == "front_a")
    poses = np.stack([c.pose_in_bone for c in r.layout.cubes])
    # Put the skull_right cube 25 mm straight in front of skull_left, towards front_a.
    towards = cam.center - poses[0, :3, 3]
    poses[1] = poses[0].copy()
    poses[1, :3, 3] += 25.0 * towards / np.linalg.norm(towards)
    corners, ids, _ = _detector().detectMarkers(r.render_cubes(poses, 0)["front_a"])
    seen = set(ids.ravel().tolist())
    hidden = set(r.layout.cubes[0].faces.values())
    front = set(r.layout.cubes[1].faces.values())
    assert not seen & hidden
    assert seen & front


def test_charuco_corners_match_the_board_pose():
    r = cf.renderer()
    spec = BoardSpec()
    poses = calibration_board_poses(r.cameras, board_target(cf.subject().landmarks), spec, 4, np.random.default_rng(3))
    detector = cv2.aruco.CharucoDetector(spec.board())
    chess = spec.board().getChessboardCorners().astype(np.float64)
    errors = []
    for v, pose in enumerate(poses):
        for cam, img in zip(r.cameras, r.render_board(spec, pose, v).values()):
            corners, ids, _, _ = detector.detectBoard(img)
            if ids is None:
                continue
            world = chess[ids.ravel()] @ pose[:3, :3].T + pose[:3, 3]
            truth = project_with_camera_jacobian(world, camera_block(cam.K, cam.dist, cam.R, cam.t))
            errors.append(np.linalg.norm(corners.reshape(-1, 2) - truth, axis=1))
    errors = np.concatenate(errors)
    # Saddle-point corners are nearly unbiased; a few at grazing views stray.
    assert len(errors) > 100
    assert np.median(errors) < 0.1 and np.sqrt(np.mean(errors**2)) < 0.2


def test_lens_distortion_is_rendered():
    r = cf.renderer(noise_sigma=0.0)
    cam = r.cameras[4]
    cam.dist = np.array([-0.08, 0.02, 0.0, 0.0, 0.0])
    poses = np.stack([c.pose_in_bone for c in r.layout.cubes])
    corners, ids, _ = _detector().detectMarkers(r.render_cubes(poses, 0)[cam.name])
    visible = _visible_tags(r, poses, cam)
    block = camera_block(cam.K, cam.dist, cam.R, cam.t)
    for c, tag in zip(corners, ids.ravel()):
        assert np.linalg.norm(c.reshape(4, 2) - project_with_camera_jacobian(visible[int(tag)][0], block), axis=1).max() < 3.0


def test_sequence_files_follow_design_8(tmp_path):
    paths = cf.render_moving(tmp_path)
    cams = load_cameras(paths["cameras"])
    layout = load_cubes(paths["cubes"])
    assert [c.name for c in cams] == [c.name for c in cf.renderer().cameras]
    doc = json.loads(paths["cubes"].read_text())
    assert doc["dictionary"] == "DICT_4X4_50" and doc["cube_size_mm"] == 10.0
    assert {c["bone"] for c in doc["cubes"]} == {"skull", "jaw"}
    for cam in cams:
        for f in range(cf.FRAMES):
            img = cv2.imread(str(image_path(paths["images"], cam.name, f)), cv2.IMREAD_UNCHANGED)
            assert img.shape == (cam.height, cam.width) and img.dtype == np.uint8
    skull, jaw = cf.sequence_poses()
    corpus = load_corpus(paths["truth"])
    np.testing.assert_allclose(corpus.poses, jaw, atol=1e-9)
    truth = np.load(paths["truth"])
    assert truth["cube_poses"].shape == (cf.FRAMES, len(layout.cubes), 4, 4)
    # Cube poses are rigidly attached to their bones.
    for i, cube in enumerate(layout.cubes):
        bone = skull if cube.bone == "skull" else skull @ jaw
        np.testing.assert_allclose(truth["cube_poses"][:, i], bone @ cube.pose_in_bone, atol=1e-9)
    with pytest.raises(OutputExistsError):
        cf.render_moving(tmp_path)


def test_json_round_trips_and_errors(tmp_path):
    r = cf.renderer()
    save_cameras(tmp_path / "cams.json", r.cameras)
    back = load_cameras(tmp_path / "cams.json")
    for a, b in zip(r.cameras, back):
        np.testing.assert_allclose(a.K, b.K)
        np.testing.assert_allclose(a.center, b.center)
    save_cubes(tmp_path / "cubes.json", r.layout)
    assert load_cubes(tmp_path / "cubes.json").tag_index() == r.layout.tag_index()
    save_board(tmp_path / "board.json", BoardSpec())
    assert load_board(tmp_path / "board.json") == BoardSpec()
    bad = tmp_path / "bad.json"
    doc = json.loads((tmp_path / "cams.json").read_text())
    doc[2]["R"] = [[1, 0, 0], [0, 1, 0], [0, 0, -1]]
    bad.write_text(json.dumps(doc))
    with pytest.raises(CaptureError, match=f"bad.json: camera {doc[2]['name']}: R is not a rotation"):
        load_cameras(bad)
    cubes = json.loads((tmp_path / "cubes.json").read_text())
    cubes["cubes"][1]["faces"]["+x"] = cubes["cubes"][0]["faces"]["+x"]
    bad.write_text(json.dumps(cubes))
    with pytest.raises(CaptureError, match="tag id is used twice"):
        load_cubes(bad)
    with pytest.raises(CaptureError, match="not found"):
        load_cubes(tmp_path / "missing.json")


def test_cli_render(tmp_path, capsys):
    from usdjaw.cli.capture import main

    argv = ["render", "--out", str(tmp_path), "--frames", "2", "--calib-views", "2", "--scale", "0.25", "--quiet"]
    assert main(argv) == 0
    for name in ("cameras.json", "cubes.json", "truth.npz", "board.json", "calib_truth.npz", "cameras_truth.json"):
        assert (tmp_path / name).is_file(), name
    cams = load_cameras(tmp_path / "cameras.json")
    assert (cams[0].width, cams[0].height) == (480, 300)
    assert image_path(tmp_path / "images", cams[-1].name, 1).is_file()
    assert image_path(tmp_path / "calib", cams[-1].name, 1).is_file()
    assert main(argv) == 1 and "--force" in capsys.readouterr().err
    assert main(["render", "--out", str(tmp_path / "x"), "--frames", "0"]) == 1
