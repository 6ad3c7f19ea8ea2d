"""Cubes as built: tags glued turned, off the convention's size and place, cubes of two sizes in one session.

The renderer draws each tag where the cube JSON's corners put it, and the
tracker must find every cube where the renderer put it (its truth), and
report a face glued otherwise than the file says instead of dropping it.
"""

from __future__ import annotations

import copy
import json
import warnings

import cv2
import numpy as np
import pytest

import capture_fixtures as cf
from usdjaw.capture.geometry import camera_block, pose_difference, project_with_point_jacobian
from usdjaw.capture.render import Renderer, render_sequence
from usdjaw.capture.rig_layout import FACE_NAMES, default_cubes, default_rig, face_frame, load_cameras, load_cubes
from usdjaw.capture.track import track
from usdjaw.errors import CaptureError, UsdjawWarning

#: Frames of the session (frame 0 is the neutral pose).
FRAMES = 4
#: The two cube sizes of the session, mm, and the tag edge on each.
SIZES = {10.0: 8.0, 13.0: 10.0}


def turned_corners(face: str, size: float, edge: float, turns: int, angle_deg: float = 0.0,
                   offset=(0.0, 0.0)) -> np.ndarray:
    """Corners of a tag of ``edge`` on ``face``, turned by ``turns`` quarter turns (and ``angle_deg``), moved by
    ``offset`` (mm along the face's u, v): what a hand-glued cube's maker would measure."""
    c, u, v = face_frame(face, size)
    a = np.radians(angle_deg)
    ru, rv = np.cos(a) * u + np.sin(a) * v, -np.sin(a) * u + np.cos(a) * v
    h = 0.5 * edge
    center = c + offset[0] * u + offset[1] * v
    q = np.stack([center - h * ru - h * rv, center + h * ru - h * rv, center + h * ru + h * rv, center - h * ru + h * rv])
    return np.roll(q, -turns, axis=0)


def as_built_layout():
    """The default four cubes, two of 13 mm, every tag turned by one of the four quarter turns, one face with a
    smaller tag turned 30 degrees off centre."""
    layout = default_cubes(cf.subject().landmarks)
    for k, cube in enumerate(layout.cubes):
        cube.size_mm = 13.0 if k in (0, 3) else 10.0
        if cube.size_mm > 10.0:  # room for the larger cubes: farther out to the side, hiding no other's tags
            cube.pose_in_bone = cube.pose_in_bone.copy()
            cube.pose_in_bone[0, 3] += 4.0 * np.sign(cube.pose_in_bone[0, 3] - cf.subject().landmarks["chin"][0])
        for j, face in enumerate(FACE_NAMES):
            cube.tag_corners[face] = turned_corners(face, cube.size_mm, SIZES[cube.size_mm], (k + j) % 4)
    layout.cubes[1].tag_corners["+z"] = turned_corners("+z", 10.0, 6.0, 0, angle_deg=30.0, offset=(0.4, -0.3))
    return layout


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    out = tmp_path_factory.mktemp("as_built")
    skull, jaw = cf.sequence_poses(FRAMES)
    renderer = Renderer(default_rig(cf.subject().landmarks, cf.SCALE), as_built_layout())
    paths = render_sequence(out, renderer, skull, jaw)
    return paths, load_cameras(paths["cameras"]), load_cubes(paths["cubes"]), np.load(paths["truth"])


def test_the_file_round_trips_the_description(session):
    _, _, layout, _ = session
    built = as_built_layout()
    turns = {(k + j) % 4 for k in range(4) for j in range(6)}
    assert turns == {0, 1, 2, 3} and {c.size_mm for c in layout.cubes} == {10.0, 13.0}
    for a, b in zip(layout.cubes, built.cubes):
        assert a.size_mm == b.size_mm and a.faces == b.faces
        for face in b.tag_corners:
            np.testing.assert_array_equal(a.tag_corners[face], b.tag_corners[face])


def test_the_renderer_draws_the_tags_where_the_file_says(session):
    """OpenCV's own detector finds each tag's corners where the described corners project (not the convention's)."""
    paths, cams, layout, truth = session
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), params)
    where = layout.tag_index()
    checked = []
    for cam in cams:
        img = cv2.imread(str(paths["images"] / cam.name / "000000.png"), cv2.IMREAD_GRAYSCALE)
        corners, ids, _ = detector.detectMarkers(img)
        for c, tag in zip(corners, ids.ravel()):
            k, face = where[int(tag)]
            local = layout.tag_frame(layout.cubes[k], face).corners
            pose = truth["cube_poses"][0, k]
            uv = project_with_point_jacobian(local @ pose[:3, :3].T + pose[:3, 3],
                                             camera_block(cam.K, cam.dist, cam.R, cam.t))
            err = np.linalg.norm(c.reshape(4, 2) - uv, axis=1)
            normal = pose[:3, :3] @ np.cross(*face_frame(face, 1.0)[2:0:-1])
            if normal @ (cam.center - pose[:3, 3]) / np.linalg.norm(cam.center - pose[:3, 3]) > 0.6:
                checked.append(err.max())  # facing the camera: sub-pixel corners, unless another cube hides one
    checked = np.array(checked)
    assert len(checked) >= 24 and np.mean(checked < 1.0) >= 0.9, np.sort(checked)[-8:]


def test_cubes_as_built_are_tracked_to_the_targets(session):
    paths, cams, layout, truth = session
    with warnings.catch_warnings():
        warnings.simplefilter("error", UsdjawWarning)  # no face reported: every tag is where the file says
        res = track(paths["images"], cams, layout, 0)
    assert res.frames.tolist() == list(range(FRAMES)) and not res.notes
    for i, cube in enumerate(layout.cubes):
        dt, dr = pose_difference(res.cube_poses[cube.name], truth["cube_poses"][:, i])
        assert dt.mean() <= 0.02 and dr.mean() <= 0.02, (cube.name, dt, dr)
        assert dt.max() <= 0.04 and dr.max() <= 0.05, (cube.name, dt, dr)
    # The turned 30-degree tag is used, not left out.
    assert res.rejected_tags[layout.cubes[1].faces["+z"]]["seen"] >= FRAMES


def test_a_face_glued_otherwise_than_the_file_says_is_reported(session):
    """The file forgets that a face's tag is turned 180 degrees: that face is named, the cube still tracked."""
    paths, cams, layout, truth = session
    wrong = copy.deepcopy(layout)
    cube = wrong.cubes[2]
    face = next(f for f in FACE_NAMES if (2 + FACE_NAMES.index(f)) % 4 == 2)  # a face whose tag is turned 180
    tag = cube.faces[face]
    del cube.tag_corners[face]
    cube.size_mm = None  # (10 mm, the layout's size, with the convention's 8 mm tag: only the turn is wrong)
    with pytest.warns(UsdjawWarning, match=f"cube {cube.name} face \\{face} \\(tag {tag}\\).*turned by 180 deg"):
        res = track(paths["images"], cams, wrong, 0)
    assert res.rejected_tags[tag]["left_out"].get(2, 0) >= 0.5 * res.rejected_tags[tag]["seen"] >= 1
    assert any(f"face {face} (tag {tag})" in n for n in res.notes)
    dt, dr = pose_difference(res.cube_poses[cube.name], truth["cube_poses"][:, 2])
    assert dt.mean() <= 0.03 and dr.mean() <= 0.05, (dt, dr)


def _cubes_file(tmp_path, change):
    doc = as_built_layout().to_json()
    change(doc)
    path = tmp_path / "cubes.json"
    path.write_text(json.dumps(doc))
    return path


def _set_corners(cube: int, face: str, corners):
    def change(doc):
        doc["cubes"][cube]["faces"][face]["corners_mm"] = corners
    return change


def _shifted(cube: int, face: str, corner: int, delta):
    def change(doc):
        q = np.array(doc["cubes"][cube]["faces"][face]["corners_mm"])
        q[corner] += delta
        doc["cubes"][cube]["faces"][face]["corners_mm"] = q.tolist()
    return change


@pytest.mark.parametrize("change, message", [
    (_shifted(0, "+x", 2, [0.3, 0.0, 0.0]), r"cube skull_left: face \+x: corners_mm are not planar \(corner \d"),
    (_shifted(0, "+x", 2, [0.0, 0.4, 0.0]), r"cube skull_left: face \+x: corners_mm are not a square"),
    (_set_corners(1, "-y", [[0, -5, 0]] * 4), r"cube skull_right: face -y: corners_mm span 0 mm"),
    (_set_corners(1, "-y", [[0, -5, 0], [1, -5, 0]]), r"cube skull_right: face -y: corners_mm must be 4x3 numbers"),
    (_set_corners(1, "-y", "corners"), r"cube skull_right: face -y: corners_mm must be a list of 4x3"),
    (_shifted(2, "+z", slice(None), [0.0, 0.0, 1.0]), r"cube jaw_left: face \+z: corners_mm are not on face \+z"),
    (_shifted(2, "+z", slice(None), [3.0, 0.0, 0.0]), r"cube jaw_left: face \+z: corners_mm reach .* past the edge"),
    (lambda d: d["cubes"][3]["faces"]["-x"].__setitem__("corners_mm", d["cubes"][3]["faces"]["-x"]["corners_mm"][::-1]),
     r"cube jaw_right: face -x: corners_mm go the wrong way round \(the tag would read mirrored"),
    (lambda d: d["cubes"][3]["faces"]["-x"].__setitem__("tag", 0),
     r"tag id is used twice: 0 on cube skull_left face \+x and cube jaw_right face -x"),
    (lambda d: d["cubes"][3]["faces"].__setitem__("-x", {"tag": 23}), r"cube jaw_right: face -x: a face is a tag id or"),
    (lambda d: d["cubes"][3]["faces"]["-x"].__setitem__("glue", 1), r"cube jaw_right: face -x: .*got keys corners_mm, glue"),
    (lambda d: d["cubes"][3].__setitem__("size_mm", -13), r"cube jaw_right: size_mm must be > 0"),
    (lambda d: d["cubes"][3].__setitem__("size_mm", "13"), r"cube jaw_right: size_mm must be a number"),
])
def test_bad_cube_descriptions_are_refused(tmp_path, change, message):
    path = _cubes_file(tmp_path, change)
    with pytest.raises(CaptureError, match=f"{path}: .*{message}" if "used twice" in message else f"{path}: {message}"):
        load_cubes(path)


def test_a_convention_tag_larger_than_its_cube_is_refused(tmp_path):
    def change(doc):
        doc["cubes"][1]["faces"]["+x"] = doc["cubes"][1]["faces"]["+x"]["tag"]
        doc["tag_size_mm"] = 10.5
    path = _cubes_file(tmp_path, change)
    with pytest.raises(CaptureError, match=r"cube skull_right: face \+x: tag_size_mm 10.5 is larger than the cube"):
        load_cubes(path)
