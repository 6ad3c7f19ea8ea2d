"""Face-scan registration (paper §4.2) against the synthetic subject's truth: skin, cube offsets, corpus."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

import capture_fixtures as cf
from usdjaw.capture.register import register_cubes
from usdjaw.capture.render import head_motion, render_sequence
from usdjaw.capture.rig_layout import load_cubes
from usdjaw.capture.scan_session import render_scan
from usdjaw.capture.synthetic.skin import SCAN_NOISE_MM, skin_mesh, skin_sheets
from usdjaw.cli.main import main
from usdjaw.errors import CaptureError, MeshError, OutputExistsError
from usdjaw.solve.face_landmarks import find_landmarks
from usdjaw.solve.tissue_depths import TISSUE_DEPTHS_MM, landmark_depths
from usdjaw.solve.transforms import invert_rigid


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    out = tmp_path_factory.mktemp("scan")
    skull_pose, paths = render_scan(out, cf.subject(), cf.renderer(), seed=4)
    return out, skull_pose, paths


@pytest.fixture(scope="module")
def registered(scan):
    out, _, p = scan
    result = register_cubes(p["scan"], p["images"], p["skull"], p["mandible"], p["cubes"], p["cameras"],
                            out / "cubes_registered.json")
    return result, out / "cubes_registered.json"


def _inputs(p):
    return [p["scan"], p["images"], p["skull"], p["mandible"], p["cubes"], p["cameras"]]


def _ray_hit(triangles: np.ndarray, origin: np.ndarray, direction: np.ndarray) -> float:
    """Distance along a ray to the nearest triangle it crosses (Moller-Trumbore), inf if none."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    e1, e2 = b - a, c - a
    p = np.cross(direction, e2)
    det = (e1 * p).sum(1)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = origin - a
    u = (s * p).sum(1) * inv
    q = np.cross(s, e1)
    v = (q @ direction) * inv
    t = (q * e2).sum(1) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return float(t[hit].min()) if hit.any() else float("inf")


def test_every_table_landmark_is_placed_and_the_skin_lies_at_its_depth():
    s = cf.subject()
    found = find_landmarks(np.asarray(s.skull.vertices), np.asarray(s.mandible.vertices))
    assert set(found.names) == set(landmark_depths())
    assert len(found.names) == sum(2 if bilateral else 1 for _, _, bilateral in TISSUE_DEPTHS_MM.values())
    # Independent of how the skin was built: where each landmark's normal ray meets the skin's triangles
    # (at a concave landmark the nearest skin point would be nearer than the depth).
    sheets = skin_sheets(s.landmarks, s.skull, s.mandible, np.random.default_rng(0))
    measured = []
    for bone, point in zip(found.bones, found.points):
        mesh = s.skull if bone == "skull" else s.mandible
        normal = np.asarray(mesh.vertex_normals)[cKDTree(np.asarray(mesh.vertices)).query(point)[1]]
        measured.append(_ray_hit(np.asarray(sheets[bone].triangles), point, normal))
    off = {n: round(float(d), 2) for n, d in zip(found.names, np.array(measured) - found.depths)}
    print(off)
    # Within the scanner noise at most landmarks; the skin is made from the bones meshed on a finer grid,
    # whose surface differs from the generic one by up to ~0.7 mm on the thin zygomatic arch.
    assert np.median(np.abs(np.array(measured) - found.depths)) < 0.15, off
    assert np.abs(np.array(measured) - found.depths).max() < 0.8, off
    # Mid-line landmarks lie in the mid-plane, bilateral ones mirror each other.
    left = [n for n in found.names if n.endswith("_left")]
    for name in left:
        a, b = found.points[found.names.index(name)], found.points[found.names.index(name[:-5] + "_right")]
        assert a[0] > 10 > -10 > b[0]
    assert all(abs(p[0]) < 5 for n, p in zip(found.names, found.points) if not n.endswith(("_left", "_right")))


def test_cube_offsets_within_half_a_millimetre_and_degree_of_the_truth(scan, registered):
    _, _, paths = scan
    result, output = registered
    truth = {c.name: c.pose_in_bone for c in load_cubes(paths["cubes_truth"]).cubes}
    written = load_cubes(output)  # the output is a cube JSON the tracker reads
    for cube in written.cubes:
        error = invert_rigid(truth[cube.name]) @ cube.pose_in_bone
        degrees = np.degrees(Rotation.from_matrix(error[:3, :3]).magnitude())
        mm = np.linalg.norm(cube.pose_in_bone[:3, 3] - truth[cube.name][:3, 3])
        print(f"{cube.name}: {mm:.3f} mm, {degrees:.3f} deg")
        assert mm < 0.5 and degrees < 0.5
    # The scan was taken with the teeth together: the mandible stays at the neutral pose, in its fossae.
    jaw = result.bones.jaw
    assert np.degrees(Rotation.from_matrix(jaw[:3, :3]).magnitude()) < 0.3
    assert result.bones.condyle_gap_mm.max() < 0.3
    assert result.bones.skull_fit.rms_mm < 3 * SCAN_NOISE_MM + 0.3
    doc = json.loads(output.read_text())["registration"]
    assert "De Greef" in doc["tissue_depths"] and set(doc["landmarks"]) == set(landmark_depths())


def test_jaw_corpus_from_registered_cubes_matches_the_truth_in_skull_space(scan, registered, tmp_path):
    from usdjaw.capture.track import track

    result, _ = registered
    s = cf.subject()
    extremal = [p for name, p in s.model.extremal_poses().items() if name != "neutral"]
    jaw = np.concatenate([np.eye(4)[None], np.array(extremal[:4]), s.take.poses[::12][:4]])
    skull = head_motion(len(jaw), np.random.default_rng(9))  # a head pose other than the scan's
    renderer = cf.renderer()
    paths = render_sequence(tmp_path, renderer, skull, jaw)
    tracked = track(paths["images"], renderer.cameras, result.layout, 0)
    truth = jaw[tracked.frames]
    assert len(tracked.frames) == len(jaw)
    error = cf.jaw_vertex_error(tracked.jaw, truth)
    print("corpus from registered cubes, mm:", np.round(error, 4))
    assert error.max() < 0.05
    # Without the registration the world at the neutral frame is taken as skull space: far off.
    bare = load_cubes(scan[2]["cubes"])
    unregistered = track(paths["images"], renderer.cameras, bare, 0)
    assert cf.jaw_vertex_error(unregistered.jaw, truth).max() > 10 * error.max()


def test_the_command_writes_the_registered_cubes(scan, tmp_path, capsys):
    _, _, p = scan
    out = tmp_path / "registered.json"
    args = ["capture", "register", "--scan", str(p["scan"]), "--images", str(p["images"]), "--skull", str(p["skull"]),
            "--mandible", str(p["mandible"]), "--cubes", str(p["cubes"]), "--cameras", str(p["cameras"]),
            "-o", str(out)]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "skull fit: RMS" in printed and "condyles" in printed
    assert all(c.pose_in_bone is not None for c in load_cubes(out).cubes)
    assert main(args) != 0  # exists, no --force
    assert "exists" in capsys.readouterr().err


def test_an_existing_output_is_refused_before_any_work(scan, registered):
    _, _, p = scan
    with pytest.raises(OutputExistsError):
        register_cubes(*_inputs(p), registered[1])


def _with_scan(p, tmp_path, mesh_or_text):
    bad = tmp_path / "bad.ply"
    if isinstance(mesh_or_text, str):
        bad.write_text(mesh_or_text)
    else:
        mesh_or_text.export(bad)
    return [bad] + _inputs(p)[1:]


def test_an_empty_scan_is_refused(scan, tmp_path):
    _, _, p = scan
    empty = "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\n" \
            "element face 0\nproperty list uchar int vertex_indices\nend_header\n"
    with pytest.raises(MeshError, match="no vertices|cannot read"):
        register_cubes(*_with_scan(p, tmp_path, empty), tmp_path / "out.json")


def test_a_scan_in_metres_is_refused_with_the_factor(scan, tmp_path):
    _, _, p = scan
    mesh = trimesh.load(p["scan"], process=False)
    mesh.vertices = np.asarray(mesh.vertices) / 1000.0
    with pytest.raises(CaptureError, match="metres: multiply the coordinates by 1000"):
        register_cubes(*_with_scan(p, tmp_path, mesh), tmp_path / "out.json")
    assert not (tmp_path / "out.json").exists()


def test_a_scan_that_is_not_a_face_is_refused(scan, tmp_path):
    _, _, p = scan
    ball = trimesh.creation.icosphere(subdivisions=5, radius=90.0)  # a head-sized ball
    with pytest.raises(CaptureError, match="does not settle on the scan"):
        register_cubes(*_with_scan(p, tmp_path, ball), tmp_path / "out.json")


def test_images_without_the_cubes_are_refused(scan, tmp_path):
    import cv2

    _, _, p = scan
    images = tmp_path / "blank"
    for cam in cf.renderer().cameras:
        (images / cam.name).mkdir(parents=True)
        cv2.imwrite(str(images / cam.name / "000000.png"), np.full((cam.height, cam.width), 128, np.uint8))
    args = _inputs(p)
    args[1] = images
    with pytest.raises(CaptureError, match="not tracked in any of the 1 frame"):
        register_cubes(*args, tmp_path / "out.json")


@pytest.mark.parametrize("name, seed", [("human_b", 0), ("random", 3)])
def test_other_subjects_register_as_well(name, seed):
    # The math alone (no render): the skull's pose error, carried into a 240-frame take as the tracker
    # would carry it (J' = E^-1 J E), stays within the corpus target.
    from usdjaw.capture.synthetic.subject import make_subject
    from usdjaw.solve.face_landmarks import skin_patch
    from usdjaw.solve.register_face import register_bones
    from usdjaw.solve.vertex_error import weighted_vertex_error

    s = make_subject(name, 60, seed, take_frames=240, noise=False)
    skin = skin_mesh(s.landmarks, s.skull, s.mandible, np.random.default_rng(seed))
    truth = head_motion(1, np.random.default_rng([seed, 11]))[0]
    scan = np.asarray(skin.vertices) @ truth[:3, :3].T + truth[:3, 3]
    found = find_landmarks(np.asarray(s.skull.vertices), np.asarray(s.mandible.vertices))
    skins = [skin_patch(np.asarray(m.vertices), np.asarray(m.vertex_normals), found, bone)[:2]
             for bone, m in (("skull", s.skull), ("jaw", s.mandible))]
    reg = register_bones(scan, skins[0], skins[1], found)
    error = invert_rigid(truth) @ reg.skull
    assert np.degrees(Rotation.from_matrix(error[:3, :3]).magnitude()) < 0.1
    assert np.linalg.norm(error[:3, 3]) < 0.1
    assert np.degrees(Rotation.from_matrix(reg.jaw[:3, :3]).magnitude()) < 0.1
    vertices = np.asarray(s.mandible.vertices)
    carried = invert_rigid(error) @ s.take.poses @ error
    assert weighted_vertex_error(carried, s.take.poses, vertices, s.landmarks.vertex_weights(vertices)).max() < 0.05
