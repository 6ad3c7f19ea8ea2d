"""Legacy hinge-plus-slide animation converted to the empirical rig, against the synthetic subject's truth."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import cached_rig, cached_subject, run_cli
from drivers_helpers import baked_poses, fitted_asset
from pxr import Sdf, Usd, UsdGeom, UsdSkel, Vt

from usdjaw.author.bake import define_skel_animation
from usdjaw.author.convert import gf_matrix, gf_matrix_array
from usdjaw.author.stage import create_layer
from usdjaw.errors import InputError
from usdjaw.pipeline.legacy import convert_file
from usdjaw.solve.evaluation import error_stats
from usdjaw.solve.rigs import landmark_frame
from usdjaw.solve.traditional import fit_rig_params, fit_traditional
from usdjaw.solve.transforms import matrix_from_rig_params, transform_points
from usdjaw.solve.vertex_error import vertex_weights, weighted_vertex_error


@pytest.fixture(scope="module")
def shot(tmp_path_factory):
    """The subject's held-out take as a 3-DOF (hinge plus slide) rig animates it, with the hinge pushed 12%
    past the captured opening on the wide frames, as an animator exaggerating a yawn would."""
    out = tmp_path_factory.mktemp("convert")
    subject = cached_subject("human_a")
    frame, _ = landmark_frame(subject.landmarks)
    rig3 = fit_traditional(subject.corpus_poses, frame, "3dof")
    params = fit_rig_params(subject.take.poses, rig3.frame, "3dof").params.copy()
    chin_y = subject.take_chin[:, 1]
    wide = chin_y < np.percentile(chin_y, 10)  # the widest tenth of the take
    params[wide, 0] *= 1.12
    legacy = matrix_from_rig_params(params, rig3.frame)
    times = np.arange(len(legacy), dtype=np.float64)

    # A SkelAnimation on a Skeleton of its own, as the old rig's shot would hold it (centimetres, like many DCCs).
    layer = create_layer("Shot", "legacy jaw animation (3-DOF rig)")
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, 0.01)
    to_cm = np.diag([0.1, 0.1, 0.1, 1.0])
    rest = to_cm @ rig3.frame @ np.linalg.inv(to_cm)
    local = np.stack([np.tile(np.eye(4), (len(times), 1, 1)), to_cm @ (legacy @ rig3.frame) @ np.linalg.inv(to_cm)], 1)
    stage = Usd.Stage.Open(layer)
    skel = UsdSkel.Skeleton.Define(stage, "/Shot/OldSkel")
    skel.CreateJointsAttr(Vt.TokenArray(["head", "head/jaw"]))
    skel.CreateRestTransformsAttr(gf_matrix_array(np.stack([np.eye(4), rest])))
    skel.CreateBindTransformsAttr(gf_matrix_array(np.stack([np.eye(4), rest])))
    define_skel_animation(layer, Sdf.Path("/Shot/OldAnim"), ["head", "head/jaw"], times, local)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets(["/Shot/OldAnim"])
    # The same motion on an Xform (a rigid jaw group), rest = its default value.
    xform = UsdGeom.Xform.Define(stage, "/Shot/JawGroup")
    op = xform.AddTransformOp()
    op.Set(gf_matrix(np.eye(4)))
    for t, pose in zip(times.tolist(), legacy):
        op.Set(gf_matrix(to_cm @ pose @ np.linalg.inv(to_cm)), t)
    path = out / "shot.usda"
    layer.Export(str(path))
    return path, legacy, wide, fitted_asset(str(out))


def _errors(poses, truth):
    subject = cached_subject("human_a")
    v = np.asarray(subject.mandible.vertices)
    frame, _ = landmark_frame(subject.landmarks)
    return weighted_vertex_error(poses, truth, v, vertex_weights(v, frame, subject.landmarks.chin))


def test_converted_take_is_closer_to_the_truth_and_inside(shot, tmp_path):
    path, legacy, wide, asset = shot
    truth = cached_subject("human_a").take.poses
    run = convert_file(path, "head/jaw", asset, tmp_path / "anim.usda", report=tmp_path / "report.json")
    # The reader recovers the old poses (cm -> mm), to the float32 of SkelAnimation samples.
    assert np.abs(run.legacy_poses - legacy).max() < 1e-4
    times, converted = baked_poses(tmp_path / "anim.usda")
    assert np.array_equal(times, np.arange(len(legacy)))
    before, after = error_stats(_errors(legacy, truth)), error_stats(_errors(converted, truth))
    print(f"legacy 3-DOF vs truth: mean {before.mean_mm:.3f} mm, p95 {before.p95_mm:.3f} mm; "
          f"converted: mean {after.mean_mm:.3f} mm, p95 {after.p95_mm:.3f} mm; "
          f"{int(run.outside.sum())} frames outside the envelope")
    # Measured: mean 0.877 -> 0.560 mm, p95 5.230 -> 3.905 mm, 126 frames outside (the projected frames land on the envelope's
    # border, not on the truth, so they keep most of the p95).
    assert after.mean_mm < 0.8 * before.mean_mm and after.p95_mm < 0.8 * before.p95_mm
    kept = ~wide
    assert _errors(converted[kept], truth[kept]).mean() < _errors(legacy[kept], truth[kept]).mean()
    # The exaggerated frames are the impossible ones the report names; none stays outside.
    assert run.outside.sum() >= 0.5 * wide.sum() and run.outside[wide].mean() > 0.8
    rig = cached_rig("human_a")
    chin = transform_points(converted, rig.reference_point)
    assert rig.envelope.contains(chin, tol_mm=0.05).all()
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["outside_envelope"]["count"] == int(run.outside.sum())
    assert report["outside_envelope"]["times"] == times[run.outside].tolist()
    assert len(report["per_frame"]) == len(times) and report["moved_mm"]["max"] > 1.0


def test_xform_animation_and_cli(shot, tmp_path):
    path, legacy, _, asset = shot
    out = tmp_path / "from_xform.usda"
    proc = run_cli("convert", str(path), "--from-joint", "/Shot/JawGroup", "--rig", str(asset), "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "frame(s) were outside the envelope (impossible) and were projected onto it" in proc.stdout
    skel = convert_file(path, "head/jaw", asset, tmp_path / "from_skel.usda")
    _, from_xform = baked_poses(out)
    assert np.abs(from_xform - baked_poses(tmp_path / "from_skel.usda")[1]).max() < 1e-4
    assert skel.outside.any()


def test_convert_refusals(shot, tmp_path):
    path, _, _, asset = shot
    with pytest.raises(InputError, match="joint 'head/nose' is animated by 0 SkelAnimation"):
        convert_file(path, "head/nose", asset, tmp_path / "a.usda")
    with pytest.raises(InputError, match="no Xformable prim at /Shot/Nothing"):
        convert_file(path, "/Shot/Nothing", asset, tmp_path / "a.usda")
    assert not (tmp_path / "a.usda").exists()
