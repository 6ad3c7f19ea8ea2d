import json
import pickle

import numpy as np
import pytest

from usdjaw.errors import CorpusError, LandmarkError, MeshError, OutputExistsError, CurveError
from usdjaw.io.atomic import atomic_outputs
from usdjaw.io.corpus import load_corpus, save_corpus
from usdjaw.io.landmarks import load_landmarks
from usdjaw.io.mesh import load_mesh_vertices
from usdjaw.io.curves import read_curves, write_curves
from usdjaw.solve.transforms import matrix_from_rig_params

GOOD_LANDMARKS = {"units": "mm", "condyle_left": [50, -8, -15], "condyle_right": [-50, -8, -15], "chin": [0, -48, 62]}


def poses(n=10, seed=0):
    return matrix_from_rig_params(np.random.default_rng(seed).normal(0, 0.2, (n, 6)), np.eye(4))


def test_corpus_round_trip(tmp_path):
    path = tmp_path / "c.npz"
    save_corpus(path, poses(), np.arange(10) + 100.0)
    corpus = load_corpus(path)
    np.testing.assert_array_equal(corpus.poses, poses())
    np.testing.assert_array_equal(corpus.times, np.arange(10) + 100.0)
    assert len(corpus.sha256) == 64


def test_skull_poses_make_the_jaw_relative(tmp_path):
    skull, jaw = poses(10, 1), poses(10, 2)
    np.savez(tmp_path / "w.npz", poses=skull @ jaw, skull=skull)
    np.testing.assert_allclose(load_corpus(tmp_path / "w.npz").poses, jaw, atol=1e-12)


@pytest.mark.parametrize(
    "arrays,match",
    [
        ({"poses": np.zeros((10, 3, 4))}, r"shape \(F, 4, 4\)"),
        ({"other": np.zeros(3)}, "no 'poses'"),
        ({"poses": np.diag([1.0, 1, 1.05, 1])[None].repeat(4, 0)}, "frame 0 is not a rigid"),
    ],
)
def test_bad_corpus_arrays(tmp_path, arrays, match):
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(CorpusError, match=match) as info:
        load_corpus(tmp_path / "bad.npz")
    assert "bad.npz" in str(info.value)


def test_nan_frame_is_named(tmp_path):
    p = poses()
    p[6, 1, 3] = np.nan
    np.savez(tmp_path / "nan.npz", poses=p)
    with pytest.raises(CorpusError, match="frame 6 has NaN"):
        load_corpus(tmp_path / "nan.npz")


def test_pickled_corpus_is_refused_without_unpickling(tmp_path):
    np.savez(tmp_path / "p.npz", poses=np.array([{"evil": 1}], dtype=object))
    with pytest.raises(CorpusError, match="pickled"):
        load_corpus(tmp_path / "p.npz")
    (tmp_path / "raw.npz").write_bytes(pickle.dumps({"poses": 1}))
    with pytest.raises(CorpusError, match="not a readable"):
        load_corpus(tmp_path / "raw.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip at all")
    with pytest.raises(CorpusError, match="not a readable"):
        load_corpus(tmp_path / "junk.npz")


def write_json(tmp_path, data):
    path = tmp_path / "lm.json"
    path.write_text(json.dumps(data))
    return path


def test_landmarks_units_are_converted(tmp_path):
    # Every point in cm (a file with condyles in mm but "cm" declared is refused: see test_faults).
    data = {"units": "cm", "condyle_left": [5, -0.8, -1.5], "condyle_right": [-5, -0.8, -1.5], "chin": [0, -4.8, 6.2]}
    lm = load_landmarks(write_json(tmp_path, data))
    np.testing.assert_allclose(lm["chin"], [0, -48, 62])


@pytest.mark.parametrize(
    "change,match",
    [
        ({"chin": None}, "missing landmark key"),
        ({"condyle_right": [50, -8, -15.0000001]}, "condyles are"),
        ({"units": "inch"}, "'units'"),
        ({"chin": [0, "a", 1]}, "'chin' must be three"),
        ({"chin": [0, float("nan"), 1]}, "finite"),
    ],
)
def test_bad_landmarks(tmp_path, change, match):
    data = {**GOOD_LANDMARKS, **change}
    data = {k: v for k, v in data.items() if v is not None}
    with pytest.raises(LandmarkError, match=match) as info:
        load_landmarks(write_json(tmp_path, data))
    assert "lm.json" in str(info.value)


def test_mesh_errors(tmp_path):
    with pytest.raises(MeshError, match="unsupported"):
        load_mesh_vertices(tmp_path / "m.fbx")
    (tmp_path / "empty.obj").write_text("# nothing\n")
    with pytest.raises(MeshError, match="empty.obj"):
        load_mesh_vertices(tmp_path / "empty.obj")


def test_track_round_trip_and_errors(tmp_path):
    path = tmp_path / "t.csv"
    values = np.random.default_rng(0).normal(size=(5, 3))
    write_curves(path, "chin", np.arange(5.0), values)
    frames, back = read_curves(path, "chin")
    np.testing.assert_array_equal(back, values)
    np.testing.assert_array_equal(frames, np.arange(5.0))
    path.write_text("frame,sx,sy,sz\n1,0.5,0.5,0.5\n2,0.5,x,0.5\n")
    with pytest.raises(CurveError, match="line 3 has a non-numeric"):
        read_curves(path, "sliders")
    path.write_text("frame,sx,sy,sz\n1,0.5,nan,0.5\n")
    with pytest.raises(CurveError, match="column 'sy'"):
        read_curves(path, "sliders")
    with pytest.raises(CurveError, match="header"):
        read_curves(path, "chin")


def test_atomic_outputs_all_or_nothing(tmp_path):
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    a.write_text("keep")
    with pytest.raises(OutputExistsError, match="--force"):
        with atomic_outputs([a, b]):
            pass
    with pytest.raises(RuntimeError):
        with atomic_outputs([a, b], force=True) as (ta, tb):
            ta.write_text("new")
            raise RuntimeError("crash mid-write")
    assert a.read_text() == "keep" and not b.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]
    with atomic_outputs([a, b], force=True) as (ta, tb):
        ta.write_text("new")
        tb.write_text("b")
    assert a.read_text() == "new" and b.read_text() == "b"
    assert (a.stat().st_mode & 0o044) == 0o044  # readable by others, as any file
