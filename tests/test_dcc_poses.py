"""Extremal poses an artist set in a DCC (a SkelAnimation of the jaw joint, or an animated mandible) as retarget input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import cached_rig, cached_subject, run_cli
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

import foreign_assets as fa
from usdjaw.author.asset_space import AssetSpace
from usdjaw.author.convert import joint_components
from usdjaw.author.dcc_poses import parse_pose_frames, read_dcc_poses
from usdjaw.author.rig_files import write_rig_asset
from usdjaw.errors import InputError

FRAMES = {"front": 10.0, "back": 20.0, "left": 30.0, "right": 40.0, "down": 50.0}


def _truth():
    subject = cached_subject("human_a")
    return subject, {k: v for k, v in subject.model.extremal_poses().items() if k != "neutral"}


def _posed_layer(folder, custom_data=True):
    """The subject's mandible and skull in a cm, Z-up skinned character, and a layer that poses its jaw joint."""
    subject, poses = _truth()
    asset = folder / "char.usda"
    m, s = subject.mandible, subject.skull
    truth = fa.write_skinned_asset(asset, 10.0, "Z", meshes=(m.vertices, m.faces, s.vertices, s.faces), placed=False)
    to_skull = AssetSpace(10.0, "Z").skull_from_world() @ truth["parent_to_world"]
    times = np.array(sorted(FRAMES.values()))
    local = np.empty((len(times), 1, 4, 4))
    for i, (name, t) in enumerate(sorted(FRAMES.items(), key=lambda kv: kv[1])):
        # The artist's pose: the joint's local transform that moves the mandible by the true pose J.
        local[i, 0] = np.linalg.inv(to_skull) @ poses[name] @ to_skull @ truth["jaw_rest"]
    translations, rotations = joint_components(local)
    layer_path = folder / "posed.usda"
    stage = Usd.Stage.CreateNew(str(layer_path))
    stage.GetRootLayer().subLayerPaths.append("./char.usda")
    anim = UsdSkel.Animation.Define(stage, "/Char/Rig/JawPoses")
    anim.CreateJointsAttr(Vt.TokenArray(["Root/Head/Jaw"]))
    for t, tr, rot in zip(times.tolist(), translations, rotations):
        anim.CreateTranslationsAttr().Set(Vt.Vec3fArray.FromNumpy(tr), t)
        anim.CreateRotationsAttr().Set(Vt.QuatfArray.FromNumpy(rot), t)
    anim.CreateScalesAttr().Set(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)]))
    if custom_data:
        anim.GetPrim().SetCustomDataByKey("usdjaw:poseFrames", {k: v for k, v in FRAMES.items()})
    binding = UsdSkel.BindingAPI.Apply(stage.GetPrimAtPath("/Char/Rig/Skel"))
    binding.CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    stage.Save()
    return asset, layer_path, poses


def test_poses_of_a_jaw_joint_are_read_in_skull_space(tmp_path):
    asset, layer, poses = _posed_layer(tmp_path)
    # The pose layer does not restate the asset's units and up axis: they come from its sublayer.
    with pytest.warns(UserWarning, match="upAxis is not authored on the root layer; using 'Z' from its sublayer"):
        target = read_dcc_poses(layer)
    assert [p.name for p in target.poses] == list(FRAMES)
    for pose in target.poses:
        # float32 translations (cm) and quaternions: ~1e-4 mm over a 100 mm jaw.
        error = np.abs(pose.transform - poses[pose.name])
        error[:3, :3] *= 100.0
        assert error.max() < 1e-3, (pose.name, error.max())
    explicit = read_dcc_poses(layer, {"front": 10, "back": 20, "left": 30, "right": 40})
    assert [p.name for p in explicit.poses] == ["front", "back", "left", "right"]


def test_an_animated_mandible_without_a_skeleton(tmp_path):
    subject, poses = _truth()
    asset = tmp_path / "head.usda"
    stage = Usd.Stage.CreateNew(str(asset))
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    UsdGeom.SetStageUpAxis(stage, "Z")
    stage.SetStartTimeCode(1)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/Head").GetPrim())
    jaw = UsdGeom.Xform.Define(stage, "/Head/JawCtl")
    op = jaw.AddTransformOp()
    op.Set(Gf.Matrix4d(1.0), 1.0)
    a = AssetSpace(10.0, "Z").skull_from_world()
    for name, t in FRAMES.items():
        op.Set(Gf.Matrix4d(*(np.linalg.inv(a) @ poses[name] @ a).T.ravel().tolist()), t)
    mesh = UsdGeom.Mesh.Define(stage, "/Head/JawCtl/Mandible")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(fa.world_from_skull(subject.mandible.vertices, 10.0, "Z",
                                                                      np.zeros(3)).astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(subject.mandible.faces)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(subject.mandible.faces.astype(np.int32).ravel()))
    stage.Save()
    target = read_dcc_poses(asset, dict(FRAMES, neutral=1.0))
    for pose in target.poses:
        error = np.abs(pose.transform - poses[pose.name])
        error[:3, :3] *= 100.0
        assert error.max() < 1e-6, pose.name


def test_bad_pose_frames_are_named(tmp_path):
    assert parse_pose_frames("front=10, back=20.5") == {"front": 10.0, "back": 20.5}
    for text, message in (("front=ten", "not NAME=TIME"), ("front=1,front=2", "given twice"), ("=3", "not NAME")):
        with pytest.raises(InputError, match=message):
            parse_pose_frames(text)
    _, layer, _ = _posed_layer(tmp_path, custom_data=False)
    with pytest.raises(InputError, match="which time codes are the poses"):
        read_dcc_poses(layer)
    with pytest.raises(InputError, match="pose frame names smile are not poses usdjaw places"):
        read_dcc_poses(layer, {"smile": 1, "front": 10, "back": 20, "left": 30, "right": 40})
    with pytest.raises(InputError, match="needs at least 4"):
        read_dcc_poses(layer, {"front": 10, "back": 20})


def test_retarget_from_dcc_poses_matches_the_same_poses_as_json(tmp_path):
    asset, layer, _ = _posed_layer(tmp_path)
    subject = cached_subject("human_a")
    rig = write_rig_asset(tmp_path / "rig.usda", cached_rig("human_a"), subject.mandible, subject.skull)
    target = read_dcc_poses(layer)
    doc = {"units": "mm", "poses": [{"name": p.name, "chin": p.chin.tolist(), "transform": p.transform.tolist()}
                                    for p in target.poses]}
    (tmp_path / "poses.json").write_text(json.dumps(doc))
    for poses, out, extra in ((layer, "from_usd.usda", ["--pose-frames", "front=10,back=20,left=30,right=40,down=50"]),
                              (tmp_path / "poses.json", "from_json.usda", [])):
        proc = run_cli("retarget", str(rig), "--poses", str(poses), "--character", str(asset), "-o",
                       str(tmp_path / out), "--quiet", *extra)
        assert proc.returncode == 0, proc.stderr
    stages = [Usd.Stage.Open(str(tmp_path / n)) for n in ("from_usd.usda", "from_json.usda")]
    values = [np.array(s.GetPrimAtPath("/Char/Rig/JawRig").GetAttribute("jaw:rbf:weights").Get()) for s in stages]
    np.testing.assert_allclose(values[0], values[1], rtol=0, atol=1e-9)
    assert Sdf.Layer.FindOrOpen(str(tmp_path / "from_usd.usda")).pseudoRoot.GetInfo("upAxis") == "Z"
