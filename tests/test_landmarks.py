"""The Landmarks value type against independent ground truth: the frame, reach and weights it derives,
its mapping behaviour, its read-only points, its checks and a round trip through the landmarks file."""

import json
from collections.abc import Mapping

import numpy as np
import pytest

from usdjaw.errors import LandmarkError
from usdjaw.io.landmarks import load_landmarks, save_landmarks
from usdjaw.solve.frame import jaw_frame
from usdjaw.solve.landmarks import LANDMARK_NAMES, Landmarks, check_landmarks
from usdjaw.solve.vertex_error import vertex_weights

LEFT, RIGHT, CHIN = [50.0, -8.0, -15.0], [-50.0, -8.0, -15.0], [0.0, -48.0, 62.0]


@pytest.fixture
def lm() -> Landmarks:
    return Landmarks(LEFT, RIGHT, CHIN)


def test_points_are_float64_copies_of_the_input(lm):
    for name, value in zip(LANDMARK_NAMES, (LEFT, RIGHT, CHIN)):
        point = getattr(lm, name)
        assert point.dtype == np.float64 and point.shape == (3,)
        assert point.tolist() == value


def test_frame_is_the_jaw_frame_of_the_points(lm):
    expected = jaw_frame(np.array(LEFT), np.array(RIGHT), np.array(CHIN))
    assert np.array_equal(lm.frame, expected)
    # And by hand: origin between the condyles, x to the left one, z towards the chin, right-handed.
    np.testing.assert_allclose(lm.frame[:3, 3], [0.0, -8.0, -15.0])
    np.testing.assert_allclose(lm.frame[:3, 0], [1.0, 0.0, 0.0], atol=1e-15)
    z = np.array([0.0, -40.0, 77.0]) / np.hypot(40.0, 77.0)
    np.testing.assert_allclose(lm.frame[:3, 2], z, atol=1e-15)
    np.testing.assert_allclose(lm.frame[:3, :3].T @ lm.frame[:3, :3], np.eye(3), atol=1e-15)
    assert np.linalg.det(lm.frame[:3, :3]) == pytest.approx(1.0)
    np.testing.assert_array_equal(lm.frame[3], [0.0, 0.0, 0.0, 1.0])


def test_reach_midpoint_and_width(lm):
    assert lm.reach == pytest.approx(np.hypot(40.0, 77.0), rel=1e-15)
    assert lm.reach == float(np.linalg.norm(np.array(CHIN) - jaw_frame(LEFT, RIGHT, CHIN)[:3, 3]))
    np.testing.assert_array_equal(lm.condyle_midpoint, [0.0, -8.0, -15.0])
    assert lm.condyle_width == pytest.approx(100.0)


def test_vertex_weights_equal_the_error_metrics(lm):
    rng = np.random.default_rng(0)
    vertices = rng.normal(0.0, 40.0, (200, 3))
    expected = vertex_weights(vertices, jaw_frame(LEFT, RIGHT, CHIN), np.array(CHIN))
    assert np.array_equal(lm.vertex_weights(vertices), expected)
    assert lm.vertex_weights(vertices).sum() == pytest.approx(1.0)


def test_it_is_a_read_only_mapping_of_the_three_names(lm):
    assert isinstance(lm, Mapping)
    assert list(lm) == ["condyle_left", "condyle_right", "chin"] == list(LANDMARK_NAMES)
    assert len(lm) == 3
    assert lm["chin"] is lm.chin
    assert dict(lm).keys() == {"condyle_left", "condyle_right", "chin"}
    assert "chin" in lm and "units" not in lm
    with pytest.raises(KeyError):
        lm["units"]
    assert lm == {"condyle_left": LEFT, "condyle_right": RIGHT, "chin": CHIN}
    assert lm != {"condyle_left": LEFT, "condyle_right": RIGHT, "chin": [0.0, -48.0, 63.0]}
    assert lm != {"condyle_left": LEFT, "chin": CHIN}
    assert lm.as_dict() == {"condyle_left": LEFT, "condyle_right": RIGHT, "chin": CHIN}
    with pytest.raises(TypeError):
        hash(lm)


def test_points_and_frame_are_read_only(lm):
    for name in LANDMARK_NAMES:
        with pytest.raises(ValueError):
            getattr(lm, name)[0] = 1.0
    with pytest.raises(ValueError):
        lm.frame[0, 3] = 1.0
    with pytest.raises(AttributeError):
        lm.chin = np.zeros(3)


def test_input_arrays_are_not_shared():
    chin = np.array(CHIN)
    lm = Landmarks(LEFT, RIGHT, chin)
    chin[0] = 99.0
    assert lm.chin[0] == 0.0


def test_scaled_is_a_unit_change(lm):
    cm = lm.scaled(0.1)
    np.testing.assert_allclose(cm.chin, np.array(CHIN) * 0.1)
    assert cm.reach == pytest.approx(lm.reach * 0.1)
    np.testing.assert_allclose(cm.frame[:3, :3], lm.frame[:3, :3], atol=1e-15)


def test_check_landmarks_coerces_mappings_and_keeps_landmarks(lm):
    assert check_landmarks(lm) is lm
    from_dict = check_landmarks({"condyle_left": LEFT, "condyle_right": RIGHT, "chin": CHIN, "units": "mm"})
    assert isinstance(from_dict, Landmarks) and from_dict == lm


def test_check_landmarks_names_the_missing_key():
    with pytest.raises(ValueError, match="lack condyle_right"):
        check_landmarks({"condyle_left": LEFT, "chin": CHIN})
    with pytest.raises(ValueError, match="Landmarks or a mapping"):
        check_landmarks([LEFT, RIGHT, CHIN])


def test_a_malformed_point_is_named_with_its_shape():
    with pytest.raises(ValueError, match=r"'chin'.*shape \(2,\)"):
        check_landmarks({"condyle_left": LEFT, "condyle_right": RIGHT, "chin": [0.0, 1.0]})
    with pytest.raises(ValueError, match="'condyle_left' must be three finite numbers"):
        Landmarks([np.nan, 0.0, 0.0], RIGHT, CHIN)


def test_degenerate_landmarks_are_refused():
    with pytest.raises(ValueError):
        Landmarks(LEFT, LEFT, CHIN)
    with pytest.raises(ValueError):
        Landmarks(LEFT, RIGHT, [0.0, -8.0, -15.0])  # chin on the condyle axis


def test_round_trip_through_the_landmarks_file(tmp_path, lm):
    path = tmp_path / "landmarks.json"
    save_landmarks(path, lm)
    data = json.loads(path.read_text(encoding="utf-8"))
    assert data == {"units": "mm", **lm.as_dict()}
    back = load_landmarks(path)
    assert isinstance(back, Landmarks)
    assert back == lm and np.array_equal(back.frame, lm.frame)
    # A plain mapping writes the same bytes.
    save_landmarks(tmp_path / "dict.json", {"condyle_left": LEFT, "condyle_right": RIGHT, "chin": CHIN})
    assert (tmp_path / "dict.json").read_bytes() == path.read_bytes()


def test_the_file_reader_converts_units_into_landmarks(tmp_path, lm):
    path = tmp_path / "cm.json"
    path.write_text(json.dumps({"units": "cm", **lm.scaled(0.1).as_dict()}), encoding="utf-8")
    back = load_landmarks(path)
    assert isinstance(back, Landmarks)
    np.testing.assert_allclose(back.chin, lm.chin, atol=1e-12)
    path.write_text(json.dumps({"units": "mm", "chin": CHIN}), encoding="utf-8")
    with pytest.raises(LandmarkError, match="missing landmark key"):
        load_landmarks(path)


def test_exported_from_the_packages():
    import usdjaw.io
    import usdjaw.solve

    assert usdjaw.solve.Landmarks is Landmarks
    assert usdjaw.io.Landmarks is Landmarks
    assert "Landmarks" in usdjaw.solve.__all__ and "Landmarks" in usdjaw.io.__all__
