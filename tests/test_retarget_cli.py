"""``usdjaw retarget`` and the poses file, in-process and as subprocesses; bad input writes nothing."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import cached_rig, cached_subject, run_cli
from pxr import Usd, UsdSkel

from usdjaw.author.rig_files import load_rig, write_rig_asset
from usdjaw.capture.synthetic.subject import write_subject
from usdjaw.cli import retarget as retarget_cmd
from usdjaw.errors import InputError
from usdjaw.io.target_poses import load_target_poses
from usdjaw.solve.transforms import transform_points


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """The human_a rig as a USD asset, and the human_b subject (its poses file, mandible, take)."""
    out = tmp_path_factory.mktemp("retarget")
    source = cached_subject("human_a")
    rig = write_rig_asset(out / "human_a.usda", cached_rig("human_a"), source.mandible, source.skull)
    target = out / "human_b"
    write_subject(cached_subject("human_b"), target)
    return rig, target


def _edited(folder, tmp_path, edit) -> object:
    data = json.loads((folder / "extremal_poses.json").read_text())
    edit(data)
    path = tmp_path / "poses.json"
    path.write_text(json.dumps(data))
    return path


def test_cli_writes_a_character_layer_that_bakes(files, tmp_path):
    rig, target = files
    out = tmp_path / "human_b_rig.usda"
    proc = run_cli("retarget", str(rig), "--poses", str(target / "extremal_poses.json"),
                   "--character", str(target / "mandible.obj"), "-o", str(out), "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert run_cli("validate", str(out)).returncode == 0
    written = Usd.Stage.Open(str(out))
    layer = written.GetRootLayer()
    assert "retargeted from" in layer.comment and "extremal_poses.json" in layer.comment
    adapted = load_rig(out)
    subject = cached_subject("human_b")
    extremal = subject.model.extremal_poses()
    chin = transform_points(extremal["down"], subject.landmarks["chin"])
    posed, _ = adapted.pose_from_chin(chin)
    assert np.abs(transform_points(posed[0], subject.mandible.vertices)
                  - transform_points(extremal["down"], subject.mandible.vertices)).max() < 0.5
    anim = tmp_path / "anim.usda"
    assert run_cli("bake", str(out), "--chin", str(target / "chin_track.csv"), "-o", str(anim)).returncode == 0
    stage = Usd.Stage.Open(str(anim))
    skeleton = next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    assert UsdSkel.Cache().GetSkelQuery(skeleton).GetAnimQuery().GetPrim().IsValid()


def test_in_process_reduced_standalone_rig(files, tmp_path):
    rig, target = files
    out = tmp_path / "reduced.usda"
    assert retarget_cmd.main([str(rig), "--poses", str(target / "extremal_poses.json"), "--mode", "reduced",
                              "--lambda-smooth", "20", "-o", str(out), "--quiet"]) == 0
    stage = Usd.Stage.Open(str(out))
    assert not [p for p in stage.Traverse() if p.GetTypeName() == "Mesh"]
    adapted = load_rig(out)
    assert adapted.stats["retarget_mode"] == "reduced"
    assert adapted.stats["retarget_weights"]["smooth"] == 20.0
    # Deterministic: the same inputs give the same bytes (a layer diff shows only real changes).
    again = tmp_path / "again.usda"
    assert retarget_cmd.main([str(rig), "--poses", str(target / "extremal_poses.json"), "--mode", "reduced",
                              "--lambda-smooth", "20", "-o", str(again), "--quiet"]) == 0
    assert again.read_bytes() == out.read_bytes()
    # The existing output is kept without --force.
    before = out.read_bytes()
    assert retarget_cmd.main([str(rig), "--poses", str(target / "extremal_poses.json"), "-o", str(out), "--quiet"]) == 1
    assert out.read_bytes() == before


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.update(poses=d["poses"][:3]), "at least 4"),
        (lambda d: d["poses"][2]["landmarks"]["posed"][1].__setitem__(0, d["poses"][2]["landmarks"]["posed"][1][0] + 3.0),
         "do not move rigidly"),
        (lambda d: d.update(units="m"), "units"),
        (lambda d: [p.update(name={"left": "right", "right": "left"}.get(p["name"], p["name"])) for p in d["poses"]],
         "mirrored"),
    ],
    ids=["too-few", "non-rigid-landmarks", "wrong-units", "mirrored"],
)
def test_bad_poses_fail_clearly_and_write_nothing(files, tmp_path, edit, message):
    rig, target = files
    poses = _edited(target, tmp_path, edit)
    before = poses.read_bytes()
    out = tmp_path / "never.usda"
    proc = run_cli("retarget", str(rig), "--poses", str(poses), "--mode", "reduced" if message == "units" else "full",
                   "-o", str(out))
    assert proc.returncode == 1
    assert message in proc.stderr
    assert not out.exists() and not list(tmp_path.glob(".*never*"))
    assert poses.read_bytes() == before


def _shifted(d, mm=150.0):
    """Every point of the poses file moved 150 mm along +z: measured on another character."""
    def move(point):
        point[2] += mm

    move(d["landmarks"]["chin"])
    move(d["landmarks"]["condyle_left"])
    move(d["landmarks"]["condyle_right"])
    for pose in d["poses"]:
        move(pose["chin"])
        shift = np.eye(4)
        shift[2, 3] = mm
        pose["transform"] = (shift @ np.array(pose["transform"]) @ np.linalg.inv(shift)).tolist()
        for key in ("neutral", "posed"):
            for point in pose["landmarks"][key]:
                move(point)


@pytest.mark.parametrize("mode", ["full", "reduced"])
def test_poses_off_the_characters_mesh_are_refused(files, tmp_path, mode):
    rig, target = files
    poses = _edited(target, tmp_path, _shifted)
    out = tmp_path / "never.usda"
    proc = run_cli("retarget", str(rig), "--poses", str(poses), "--mode", mode, "--character",
                   str(target / "mandible.obj"), "-o", str(out))
    assert proc.returncode == 1, proc.stderr
    assert "lies 1" in proc.stderr and "mm from the mandible" in proc.stderr and "mandible.obj" in proc.stderr, proc.stderr
    assert not out.exists()


def test_poses_file_units_and_landmark_poses(files, tmp_path):
    _, target = files
    reference = load_target_poses(target / "extremal_poses.json")

    def to_cm(d):
        d["units"] = "cm"
        for key in ("condyle_left", "condyle_right", "chin"):
            d["landmarks"][key] = [v / 10.0 for v in d["landmarks"][key]]
        for p in d["poses"]:
            p["chin"] = [v / 10.0 for v in p["chin"]]
            p["transform"] = [row[:3] + [row[3] / 10.0] for row in p["transform"][:3]] + [p["transform"][3]]
            del p["landmarks"]

    in_cm = load_target_poses(_edited(target, tmp_path, to_cm))
    for a, b in zip(reference.poses, in_cm.poses):
        np.testing.assert_allclose(a.chin, b.chin, atol=1e-9)
        np.testing.assert_allclose(a.transform, b.transform, atol=1e-9)
    only_marks = load_target_poses(_edited(target, tmp_path, lambda d: [p.pop("transform") for p in d["poses"]]))
    for a, b in zip(reference.poses, only_marks.poses):
        np.testing.assert_allclose(a.transform, b.transform, atol=1e-9)
    with pytest.raises(InputError, match="'chin' is"):
        load_target_poses(_edited(target, tmp_path, lambda d: d["poses"][0]["chin"].__setitem__(1, 0.0)))
    with pytest.raises(InputError, match="not found"):
        load_target_poses(tmp_path / "missing.json")


def test_character_meshes_from_a_usd_asset_in_other_units(tmp_path):
    from pxr import Gf, UsdGeom

    from usdjaw.author.character_meshes import read_character_meshes
    from usdjaw.errors import MeshError

    subject = cached_subject("human_b")
    stage = Usd.Stage.CreateNew(str(tmp_path / "creature.usda"))
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    UsdGeom.Xform.Define(stage, "/Creature").AddTranslateOp().Set(Gf.Vec3d(1.0, 0.0, 0.0))
    for name, mesh in (("LowerJaw_mandible", subject.mandible), ("Skull", subject.skull)):
        geo = UsdGeom.Mesh.Define(stage, f"/Creature/{name}")
        geo.CreatePointsAttr([Gf.Vec3f(*(p / 10.0)) for p in mesh.vertices])
        geo.CreateFaceVertexCountsAttr([3] * len(mesh.faces))
        geo.CreateFaceVertexIndicesAttr(np.asarray(mesh.faces).ravel().tolist())
    stage.Save()
    meshes = read_character_meshes(tmp_path / "creature.usda")
    np.testing.assert_allclose(meshes.mandible.vertices, subject.mandible.vertices + [10.0, 0.0, 0.0], atol=1e-3)
    assert meshes.skull is not None and len(meshes.skull.vertices) == len(subject.skull.vertices)
    UsdGeom.Mesh.Define(stage, "/Creature/Jaw_spare")
    stage.Save()
    with pytest.raises(MeshError, match="which Mesh is the mandible"):
        read_character_meshes(tmp_path / "creature.usda")
