"""The USD rig through the command line: fit -o, pose, bake, validate; in-process and as subprocesses."""

import csv
import json

import numpy as np
import pytest
from pxr import Usd, UsdSkel

from conftest import run_cli
from usdjaw.author.rig_files import load_rig
from usdjaw.cli import bake as bake_cmd
from usdjaw.cli import fit as fit_cmd
from usdjaw.cli import pose as pose_cmd
from usdjaw.io.curves import write_curves
from usdjaw.solve.empirical_fit import fit_empirical_rig
from usdjaw.solve.transforms import transform_points


@pytest.fixture(scope="module")
def rig_file(subject_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("rig")
    proc = run_cli("fit", str(subject_dir / "corpus.npz"), "--landmarks", str(subject_dir / "landmarks.json"),
                   "--mesh", str(subject_dir / "mandible.obj"), "--skull", str(subject_dir / "skull.obj"),
                   "--centers", "64", "-o", str(out / "rig.usda"), "--out", str(out / "fit"), "--quiet")
    assert proc.returncode == 0, proc.stderr
    return out / "rig.usda"


def snapshot(path):
    return path.read_bytes()


def test_loaded_rig_equals_the_in_memory_rig(rig_file, subject):
    rig = load_rig(rig_file)
    fresh = fit_empirical_rig(subject.corpus_poses, subject.landmarks, n_centers=64)
    s = np.random.default_rng(0).random((500, 3))
    poses_file, poses_mem = rig.pose_from_sliders(s), fresh.pose_from_sliders(s)
    moved = transform_points(poses_file, subject.mandible.vertices) - transform_points(poses_mem, subject.mandible.vertices)
    assert np.abs(moved).max() < 1e-6


def test_fit_writes_fit_files_beside_the_rig(rig_file):
    summary = json.loads((rig_file.parent / "fit" / "fit.json").read_text())
    assert summary["rig"] == "empirical"
    with np.load(rig_file.parent / "fit" / "fit.npz", allow_pickle=False) as data:
        assert data["poses"].shape[1:] == (4, 4) and data["params"].shape[1] == 6


def test_fit_is_deterministic(rig_file, subject_dir, tmp_path):
    again = tmp_path / "rig.usda"
    assert fit_cmd.main([str(subject_dir / "corpus.npz"), "--landmarks", str(subject_dir / "landmarks.json"),
                         "--mesh", str(subject_dir / "mandible.obj"), "--skull", str(subject_dir / "skull.obj"),
                         "--centers", "64", "-o", str(again), "--quiet"]) == 0
    # Same inputs: the same bytes, but for the output path named in provenance (none here).
    assert again.read_bytes() == rig_file.read_bytes()


def test_validate_passes_on_what_fit_writes(rig_file):
    proc = run_cli("validate", str(rig_file))
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_pose_csv_matches_the_rig(rig_file, tmp_path):
    track = tmp_path / "sliders.csv"
    sliders = np.random.default_rng(1).random((20, 3))
    write_curves(track, "sliders", np.arange(20.0), sliders)
    out = tmp_path / "poses.csv"
    proc = run_cli("pose", str(rig_file), "--sliders", str(track), "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader(out.open()))
    assert list(rows[0])[:8] == ["frame", "sx", "sy", "sz", "x", "y", "z", "inside"]
    m = np.array([[float(r[f"m{i}{j}"]) for i in range(4) for j in range(4)] for r in rows]).reshape(-1, 4, 4)
    np.testing.assert_allclose(m, load_rig(rig_file).pose_from_sliders(sliders), atol=1e-12)
    assert pose_cmd.main([str(rig_file), "--sliders", str(track), "-o", str(out)]) == 1  # exists, no --force


def test_bake_chin_track_skins_like_the_rig(rig_file, subject, tmp_path):
    chin = transform_points(subject.take.poses[:30], subject.landmarks["chin"])
    track = tmp_path / "chin.csv"
    write_curves(track, "chin", np.arange(30.0), chin)
    before = snapshot(rig_file)
    anim = tmp_path / "anim.usda"
    assert bake_cmd.main([str(rig_file), "--chin", str(track), "-o", str(anim)]) == 0
    assert snapshot(rig_file) == before
    rig = load_rig(rig_file)
    poses, _ = rig.pose_from_chin(chin)
    stage = Usd.Stage.Open(str(anim))
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath("/Character"))
    cache.Populate(root, Usd.TraverseInstanceProxies())
    mandible = stage.GetPrimAtPath("/Character/Mandible")
    query = cache.GetSkinningQuery(mandible)
    skel_query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/Character/Skeleton")))
    rest = np.asarray(subject.mandible.vertices)
    for t in (0, 11, 29):
        xforms = skel_query.ComputeSkinningTransforms(t)
        points = mandible.GetAttribute("points").Get(t)
        assert query.ComputeSkinnedPoints(xforms, points, t)
        np.testing.assert_allclose(np.asarray(points), transform_points(poses[t], rest), atol=1e-4)


def test_bake_refuses_a_track_with_missing_frames(rig_file, tmp_path):
    track = tmp_path / "gap.csv"
    write_curves(track, "sliders", np.array([0.0, 1.0, 3.0]), np.full((3, 3), 0.5))
    before = snapshot(rig_file)
    proc = run_cli("bake", str(rig_file), "--sliders", str(track), "-o", str(tmp_path / "anim.usda"))
    assert proc.returncode == 1 and "missing" in proc.stderr and "gap.csv" in proc.stderr
    assert not (tmp_path / "anim.usda").exists() and snapshot(rig_file) == before


@pytest.mark.parametrize("content,match", [("#usda 1.0\n(\n", "open"), ('#usda 1.0\ndef Xform "A" {}\n', "no JawRig")])
def test_bake_bad_layers(tmp_path, content, match):
    layer = tmp_path / "bad.usda"
    layer.write_text(content)
    track = tmp_path / "s.csv"
    write_curves(track, "sliders", np.arange(3.0), np.full((3, 3), 0.5))
    proc = run_cli("bake", str(layer), "--sliders", str(track), "-o", str(tmp_path / "anim.usda"))
    assert proc.returncode == 1 and match in proc.stderr and "bad.usda" in proc.stderr
    assert not (tmp_path / "anim.usda").exists()
