"""The SkelAnimation bake and the rig's control curves."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from pxr import Sdf, Ts, Usd, UsdGeom, UsdSkel

import usd_fixtures as fx
import usdjaw
from usdjaw.author.bake import ANIMATION_NAME, write_animation
from usdjaw.author.character import MANDIBLE_PATH, RIG_PATH, SKELETON_PATH, SKULL_PATH
from usdjaw.author.controls import ControlCurves, read_control_curves, write_control_curves
from usdjaw.author.stage import open_stage
from usdjaw.errors import InputError, OutputExistsError

#: Skinned points vs J_t V (mm): float32 points and quaternions at ~100 mm from the origin.
SKINNING_TOLERANCE_MM = 1e-4


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    return fx.write_test_character(tmp_path_factory.mktemp("asset"))


def _skinned(stage: Usd.Stage, prim_path: Sdf.Path, times) -> list[np.ndarray]:
    """Points of a mesh skinned by UsdSkel itself (cache, skeleton query, skinning query)."""
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetDefaultPrim())
    assert cache.Populate(root, Usd.PrimDefaultPredicate)
    (binding,) = cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
    skel_query = cache.GetSkelQuery(binding.GetSkeleton())
    assert skel_query.GetAnimQuery(), "the skeleton has no animation source"
    (query,) = [q for q in binding.GetSkinningTargets() if q.GetPrim().GetPath() == prim_path]
    out = []
    for time in times:
        points = UsdGeom.Mesh(query.GetPrim()).GetPointsAttr().Get(time)
        assert query.ComputeSkinnedPoints(skel_query.ComputeSkinningTransforms(time), points, time)
        out.append(np.array(points, dtype=np.float64))
    return out


def test_skinned_mandible_follows_the_poses(asset, tmp_path):
    poses = fx.random_poses(40, seed=7)
    times = np.arange(10, 50, dtype=np.float64)
    anim = write_animation(tmp_path / "anim.usda", asset, times, poses, fx.frame())
    stage = open_stage(anim)
    v_m, _ = fx.mandible()
    v_s, _ = fx.skull()
    worst = 0.0
    for pose, skinned in zip(poses, _skinned(stage, MANDIBLE_PATH, times)):
        expected = v_m @ pose[:3, :3].T + pose[:3, 3]
        worst = max(worst, float(np.abs(skinned - expected).max()))
    assert worst < SKINNING_TOLERANCE_MM
    # The poses move the mandible by millimetres, so a convention slip could not pass.
    assert np.abs(v_m @ poses[0][:3, :3].T + poses[0][:3, 3] - v_m).max() > 5.0
    for skinned in _skinned(stage, SKULL_PATH, times[:3]):
        assert np.abs(skinned - v_s).max() < SKINNING_TOLERANCE_MM


def test_animation_layer_only_adds_opinions(asset, tmp_path):
    digest = hashlib.sha256(asset.read_bytes()).hexdigest()
    times = np.arange(1, 6, dtype=np.float64)
    anim = write_animation(tmp_path / "shot" / "anim.usda", asset, times, fx.random_poses(5), fx.frame(), fps=30)
    assert hashlib.sha256(asset.read_bytes()).hexdigest() == digest
    layer = Sdf.Layer.OpenAsAnonymous(str(anim))
    (sublayer,) = layer.subLayerPaths
    assert sublayer.startswith("../") and sublayer.endswith(asset.name)
    specs = []
    layer.Traverse(Sdf.Path.absoluteRootPath, lambda p: specs.append(p) if p.IsPrimPath() else None)
    defined = [p for p in specs if layer.GetPrimAtPath(p).specifier == Sdf.SpecifierDef]
    assert defined == [SKELETON_PATH.GetParentPath().AppendChild(ANIMATION_NAME)]
    assert layer.customLayerData["creator"] == f"usdjaw {usdjaw.__version__}"
    assert layer.defaultPrim == "Character" and layer.timeCodesPerSecond == 30
    assert (layer.startTimeCode, layer.endTimeCode) == (1.0, 5.0)

    stage = open_stage(anim)
    assert UsdGeom.GetStageMetersPerUnit(stage) == 0.001 and UsdGeom.GetStageUpAxis(stage) == "Y"
    animation = UsdSkel.Animation(stage.GetPrimAtPath(f"/Character/{ANIMATION_NAME}"))
    assert list(animation.GetJointsAttr().Get()) == ["skull", "skull/jaw"]
    assert animation.GetTranslationsAttr().GetTypeName() == Sdf.ValueTypeNames.Float3Array
    assert animation.GetRotationsAttr().GetTypeName() == Sdf.ValueTypeNames.QuatfArray
    assert animation.GetScalesAttr().GetTypeName() == Sdf.ValueTypeNames.Half3Array
    assert animation.GetTranslationsAttr().GetTimeSamples() == list(times)
    skull_translation = np.array(animation.GetTranslationsAttr().Get(3.0))[0]
    assert np.array_equal(skull_translation, [0.0, 0.0, 0.0])
    source = UsdSkel.BindingAPI(stage.GetPrimAtPath(SKELETON_PATH)).GetAnimationSourceRel()
    assert source.GetTargets() == [animation.GetPath()]


def test_bake_is_deterministic(asset, tmp_path):
    poses = fx.random_poses(20, seed=2)
    times = np.arange(20, dtype=np.float64)
    asset_copy = tmp_path / "elsewhere" / asset.name
    asset_copy.parent.mkdir()
    asset_copy.write_bytes(asset.read_bytes())
    controls = ControlCurves(times, np.random.default_rng(0).random((20, 3)), "sliders")
    first = write_animation(asset.parent / "anim_a.usda", asset, times, poses, fx.frame(), controls)
    second = write_animation(asset_copy.parent / "anim_a.usda", asset_copy, times, poses, fx.frame(), controls)
    assert first.read_bytes() == second.read_bytes()


@pytest.mark.parametrize("mode", ["sliders", "chin"])
def test_control_curves_are_kept_and_read_back(asset, tmp_path, mode):
    rng = np.random.default_rng(4)
    times = np.arange(5, 17, dtype=np.float64)
    values = rng.random((12, 3)) if mode == "sliders" else fx.landmarks()["chin"] + rng.normal(size=(12, 3))
    controls = ControlCurves(times, values, mode)
    anim = write_animation(tmp_path / "anim.usda", asset, times, fx.random_poses(12), fx.frame(), controls)
    stage = open_stage(anim)
    rig = stage.GetPrimAtPath(RIG_PATH)
    back = read_control_curves(stage, rig)
    assert back.mode == mode
    assert np.array_equal(back.times, times)
    assert np.array_equal(back.values, values)  # doubles, stored exactly
    t, v, m = read_control_curves(stage, rig, times=[5.5])
    assert m == mode and np.allclose(v[0], (values[0] + values[1]) / 2)


def test_controls_from_splines(asset):
    stage = Usd.Stage.Open(str(asset))
    stage.SetEditTarget(stage.GetSessionLayer())  # leave the asset file alone
    rig = stage.GetPrimAtPath(RIG_PATH)
    knots = {"jaw:sx": [(1, 0.5), (10, 0.2), (20, 0.8)], "jaw:sy": [(4, 0.0), (12, 1.0)]}
    for name, points in knots.items():
        spline = Ts.Spline("double")
        for time, value in points:
            knot = Ts.Knot("double")
            knot.SetTime(time)
            knot.SetValue(value)
            knot.SetNextInterpolation(Ts.InterpCurve)
            spline.SetKnot(knot)
        rig.GetAttribute(name).SetSpline(spline)
    rig.GetAttribute("jaw:sz").Set(0.25, 7.0)  # a time sample on the third slider
    times, values, mode = read_control_curves(stage, rig)
    assert mode == "sliders"
    assert np.array_equal(times, np.arange(1, 21, dtype=np.float64))  # whole frames the splines span
    assert np.allclose(values[:, 0], [rig.GetAttribute("jaw:sx").GetSpline().Eval(t) for t in times])
    assert values[0, 1] == 0.0 and values[-1, 1] == 1.0  # held before and after its knots
    assert np.all(values[:, 2] == 0.25)
    assert values[9, 0] == 0.2  # on a knot


def test_unanimated_controls_read_as_the_neutral_values(asset):
    stage = Usd.Stage.Open(str(asset))
    stage.SetEditTarget(stage.GetSessionLayer())
    rig = stage.GetPrimAtPath(RIG_PATH)
    times, values, mode = read_control_curves(stage, rig)
    assert mode == "sliders" and np.array_equal(values, [[0.5, 0.0, 0.0]])
    rig.GetAttribute("jaw:controlMode").Set("chin")
    times, values, mode = read_control_curves(stage, rig, times=[0, 1])
    assert np.array_equal(values, np.tile(fx.landmarks()["chin"], (2, 1)))


def test_write_control_curves_in_a_layer():
    layer = Sdf.Layer.CreateAnonymous(".usda")
    with Sdf.ChangeBlock():
        write_control_curves(layer, "/Character/Rig", ControlCurves(np.array([0.0, 2.0]), np.array([[0, 0, 0], [1, 1, 1.0]]), "sliders"))
    spec = layer.GetPrimAtPath("/Character/Rig")
    assert spec.specifier == Sdf.SpecifierOver
    assert layer.ListTimeSamplesForPath("/Character/Rig.jaw:sy") == [0.0, 2.0]
    assert spec.attributes["jaw:controlMode"].default == "sliders"
    with pytest.raises(InputError, match="strictly increasing"):
        write_control_curves(layer, "/R", ControlCurves(np.array([1.0, 1.0]), np.zeros((2, 3)), "sliders"))
    with pytest.raises(InputError, match="control mode"):
        write_control_curves(layer, "/R", ControlCurves(np.array([1.0]), np.zeros((1, 3)), "jaw"))


def test_bake_refusals(asset, tmp_path):
    poses, times = fx.random_poses(4), np.arange(4, dtype=np.float64)
    out = tmp_path / "anim.usda"
    other_frame = fx.frame()
    other_frame[0, 3] += 0.01
    with pytest.raises(InputError, match="differs from the rest transform"):
        write_animation(out, asset, times, poses, other_frame)
    scaled = poses.copy()
    scaled[1, :3, :3] *= 1.01
    with pytest.raises(InputError, match="pose 1 .* not a rigid"):
        write_animation(out, asset, times, scaled, fx.frame())
    with pytest.raises(InputError, match="strictly increasing"):
        write_animation(out, asset, times[::-1], poses, fx.frame())
    with pytest.raises(InputError, match=r"shape \(4,\)"):
        write_animation(out, asset, times[:3], poses, fx.frame())
    bare = tmp_path / "bare.usda"
    stage = Usd.Stage.CreateNew(str(bare))
    stage.Save()
    # Any units bake (tests/test_attach.py); a layer without a rig does not.
    with pytest.raises(InputError, match="exactly one JawRig"):
        write_animation(out, bare, times, poses, fx.frame())
    assert not out.exists()
    write_animation(out, asset, times, poses, fx.frame())
    with pytest.raises(OutputExistsError):
        write_animation(out, asset, times, poses, fx.frame())
    with pytest.raises(InputError, match="cannot replace the asset"):
        write_animation(asset, asset, times, poses, fx.frame(), force=True)
