"""``usdjaw view`` without a browser: the state against the rig, takes, keys, and bad input.

The browser itself is in ``test_view_browser.py``.
"""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

pytest.importorskip("viser")

from pxr import Usd, UsdGeom  # noqa: E402

from conftest import run_cli  # noqa: E402
from usdjaw.errors import InputError, OutputExistsError  # noqa: E402
from usdjaw.solve.transforms import transform_points  # noqa: E402
from usdjaw.view.keys import KeyWriter  # noqa: E402
from usdjaw.view.scene import load_scene  # noqa: E402
from usdjaw.view.state import JawState  # noqa: E402
from usdjaw.view.takes import load_animation, load_truth_take, vertex_errors  # noqa: E402
from view_fixtures import fit_rig_file, hand_written_keys, skel_transforms  # noqa: E402


@pytest.fixture(scope="module")
def rig_file(subject_dir, tmp_path_factory):
    return fit_rig_file(subject_dir, tmp_path_factory.mktemp("view_rig"))


@pytest.fixture(scope="module")
def scene(rig_file):
    return load_scene(rig_file)


def _moved(a, b, vertices):
    return np.abs(transform_points(a, vertices) - transform_points(b, vertices)).max()


def test_state_poses_like_the_rig_and_keeps_sliders_and_chin_in_sync(scene):
    rig, vertices = scene.rig, scene.mandible.vertices
    state = JawState(rig)
    rng = np.random.default_rng(3)
    for s in rng.random((5, 3)):
        now = state.set_sliders(s)
        assert _moved(now.pose, rig.pose_from_sliders(s)[0], vertices) < 1e-6
        np.testing.assert_allclose(now.chin, rig.chin_from_sliders(s)[0], atol=1e-9)
    inside_chin = rig.chin_from_sliders([0.4, 0.5, 0.6])[0] + rng.normal(scale=0.3, size=3)
    for chin in (inside_chin, inside_chin + [0.0, 0.0, 40.0]):
        now = state.set_chin(chin)
        expected, inside = rig.pose_from_chin(chin)
        assert now.inside == bool(inside[0])
        assert _moved(now.pose, expected[0], vertices) < 1e-6
        # The sliders shown for a drag are those of the chin the pose uses: slider and handle agree.
        np.testing.assert_allclose(rig.chin_from_sliders(now.sliders)[0], now.chin, atol=1e-6)
    assert not now.inside and np.linalg.norm(now.chin - now.requested_chin) > 10.0
    assert np.linalg.norm(rig.envelope.project(now.chin.reshape(1, 3))[0][0] - now.chin) < 1e-6


def test_envelope_surface_is_the_cube_boundary_mapped(scene):
    surface = scene.surface
    s = scene.rig.envelope.sliders(surface.vertices[:: 37])
    # Each sampled vertex sits on a face of the unit cube: one coordinate at 0 or 1.
    to_face = np.minimum(np.abs(s), np.abs(1 - s)).min(axis=1)
    assert np.median(to_face) < 1e-6
    assert surface.faces.max() < len(surface.vertices) and scene.surface_measure.shape == (len(surface.vertices),)


def test_own_take_is_played_with_its_errors_and_another_subjects_is_refused(scene, subject_dir, tmp_path):
    from usdjaw.capture.synthetic.subject import make_subject
    from usdjaw.io.corpus import save_corpus

    take = load_truth_take(subject_dir / "test_gt.npz", scene)
    i = len(take.times) // 2
    chin = transform_points(take.truth[i], scene.rig.reference_point)
    assert _moved(take.poses[i], scene.rig.pose_from_chin(chin)[0][0], scene.mandible.vertices) < 1e-9
    errors = vertex_errors(take.poses[i], take.truth[i], scene.mandible.vertices)
    direct = np.linalg.norm(transform_points(take.poses[i], scene.mandible.vertices)
                            - transform_points(take.truth[i], scene.mandible.vertices), axis=1)
    np.testing.assert_allclose(errors, direct)
    assert errors.max() < 0.25

    other = make_subject("human_b", 400, 3)
    save_corpus(tmp_path / "other.npz", other.take.poses)
    with pytest.raises(InputError, match="not of the subject the rig"):
        load_truth_take(tmp_path / "other.npz", scene)


def test_animation_of_this_rig_plays_as_baked_and_one_of_another_rig_is_refused(scene, rig_file, tmp_path):
    from usdjaw.io.curves import write_curves

    sliders = np.random.default_rng(5).random((6, 3))
    write_curves(tmp_path / "s.csv", "sliders", np.arange(6.0), sliders)
    proc = run_cli("bake", str(rig_file), "--sliders", str(tmp_path / "s.csv"), "-o", str(tmp_path / "anim.usda"))
    assert proc.returncode == 0, proc.stderr
    take = load_animation(tmp_path / "anim.usda", scene)
    np.testing.assert_array_equal(take.times, np.arange(6.0))
    assert _moved(take.poses, scene.rig.pose_from_sliders(sliders), scene.mandible.vertices) < 1e-4  # float32 in USD

    from usd_fixtures import write_test_character

    other = write_test_character(tmp_path / "other")
    poses = np.repeat(np.eye(4)[None], 2, axis=0)
    from usdjaw.author.bake import write_animation
    from usdjaw.author.rig_files import load_rig

    write_animation(tmp_path / "other" / "anim.usda", other, [0.0, 1.0], poses, load_rig(other).frame)
    with pytest.raises(InputError, match="baked for another rig"):
        load_animation(tmp_path / "other" / "anim.usda", scene)


def test_keys_bake_like_hand_written_ones_and_are_never_overwritten_unasked(rig_file, tmp_path):
    path = tmp_path / "keys.usda"
    keys = {0.0: (0.2, 0.7, 0.4), 12.0: (0.9, 0.1, 0.55)}
    writer = KeyWriter(path, rig_file, "/Character/Rig")
    for t, v in keys.items():
        writer.set_key(t, v)
    hand = hand_written_keys(tmp_path / "hand.usda", rig_file, keys)
    for layer, out in ((path, "a.usda"), (hand, "b.usda")):
        proc = run_cli("bake", str(layer), "--from-controls", "-o", str(tmp_path / out))
        assert proc.returncode == 0, proc.stderr
    a, b = (skel_transforms(tmp_path / n) for n in ("a.usda", "b.usda"))
    assert sorted(a) == sorted(keys) == sorted(b)
    for t in keys:
        np.testing.assert_array_equal(a[t], b[t])

    # A second viewer session finds the file: it refuses until told, and so does this one once the file changes.
    again = KeyWriter(path, rig_file, "/Character/Rig")
    with pytest.raises(OutputExistsError, match="was not written by this viewer"):
        again.set_key(3.0, (0.5, 0.5, 0.5))
    again.confirmed = True
    again.set_key(3.0, (0.5, 0.5, 0.5))
    path.write_text(path.read_text() + "\n")
    with pytest.raises(OutputExistsError):
        writer.set_key(4.0, (0.5, 0.5, 0.5))
    assert KeyWriter(path, rig_file, "/Character/Rig", force=True).set_key(1.0, (0.1, 0.1, 0.1)) == path


def test_a_layer_without_a_jawrig_a_busy_port_and_a_bad_slider_value_are_clear_errors(rig_file, tmp_path, capsys):
    from usdjaw.cli import view as view_cmd
    from usdjaw.pipeline.view import open_viewer, parse_sliders

    plain = tmp_path / "plain.usda"
    stage = Usd.Stage.CreateNew(str(plain))
    UsdGeom.Mesh.Define(stage, "/Mandible")
    stage.Save()
    assert view_cmd.main([str(plain), "--port", "0"]) != 0
    err = capsys.readouterr().err
    assert "no JawRig prim" in err and str(plain) in err and "usdjaw fit" in err

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(InputError, match=f"port {port} on 127.0.0.1 is in use.*--port"):
            open_viewer(rig_file, port=port, prepare=False)
    with pytest.raises(InputError, match="three numbers in"):
        parse_sliders("0.5,1.5,0")


def test_viewer_serves_plays_a_take_and_shows_the_heat_map_without_a_browser(rig_file, subject_dir):
    from usdjaw.pipeline.view import open_viewer

    viewer = open_viewer(rig_file, take=subject_dir / "test_gt.npz", port=0, prepare=False)
    try:
        take = viewer.take
        state = viewer.show_frame(take.times[10])
        assert state.source == "take" and state.frame == take.times[10]
        np.testing.assert_array_equal(state.pose, take.poses[10])
        viewer.heat.value = True
        assert viewer.heat_node is not None and not viewer.mandible_node.visible
        count = state.count
        viewer.play.value = True
        deadline = time.monotonic() + 20
        while viewer.state.count < count + 5 and time.monotonic() < deadline:
            time.sleep(0.05)
        viewer.play.value = False
        assert viewer.state.count >= count + 5 and viewer.state.frame > take.times[10]
    finally:
        viewer.close()


def test_a_traditional_rig_is_driven_by_the_same_chin_point_and_one_of_another_subject_is_refused(
        rig_file, subject_dir, tmp_path):
    from usdjaw.capture.synthetic.subject import make_subject, write_subject
    from usdjaw.pipeline.view import open_viewer
    from usdjaw.solve.transforms import rig_params_from_matrix

    proc = run_cli("fit", str(subject_dir / "corpus.npz"), "--landmarks", str(subject_dir / "landmarks.json"),
                   "--mesh", str(subject_dir / "mandible.obj"), "--rig", "3dof", "--out", str(tmp_path / "3dof"))
    assert proc.returncode == 0, proc.stderr
    viewer = open_viewer(rig_file, compare=tmp_path / "3dof", port=0, prepare=False)
    try:
        frame = viewer.compare.frame
        for sliders in ([0.5, 0.5, 0.5], [0.3, 0.9, 0.7]):
            for slider, v in zip(viewer.sliders, sliders):
                slider.value = v
            state = viewer.apply("sliders")
            pose = viewer.compare_pose
            chin = pose[:3, :3] @ viewer.scene.rig.reference_point + pose[:3, 3]
            assert np.linalg.norm(chin - state.chin) < 1e-6  # three unknowns, three coordinates: reached
            theta = rig_params_from_matrix(pose, frame)
            assert np.abs(theta[[2, 3, 4]]).max() < 1e-9  # only the 3-DOF rig's phi_x, phi_y, t_z move
            gap = np.linalg.norm(transform_points(pose, viewer.scene.mandible.vertices)
                                 - transform_points(state.pose, viewer.scene.mandible.vertices), axis=1).max()
            assert gap > 0.05  # the hinge-and-slide rig puts the rest of the mandible elsewhere
        assert "3dof rig: chin missed by 0.000 mm" in viewer.compare_status.content
    finally:
        viewer.close()

    other = tmp_path / "other"
    write_subject(make_subject("human_b", 600, 0), other)
    proc = run_cli("fit", str(other / "corpus.npz"), "--landmarks", str(other / "landmarks.json"), "--rig", "3dof",
                   "--out", str(tmp_path / "other_fit"))
    assert proc.returncode == 0, proc.stderr
    with pytest.raises(InputError, match="fitted on another subject"):
        open_viewer(rig_file, compare=tmp_path / "other_fit", port=0, prepare=False)
