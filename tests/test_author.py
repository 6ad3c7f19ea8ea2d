"""Stage helpers, conversions, the JawRig prim round trip and the character asset."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

import usd_fixtures as fx
import usdjaw
from usdjaw.author.character import JOINTS, MANDIBLE_PATH, RIG_PATH, SKELETON_PATH, SKULL_PATH
from usdjaw.author.convert import (
    gf_matrix,
    gf_matrix_array,
    numpy_matrix,
    numpy_matrix_array,
    quaternions_from_rotations,
)
from usdjaw.author.rig_prim import SCHEMA_VERSION, RigData, define_jaw_rig, find_jaw_rigs, read_jaw_rig
from usdjaw.author.stage import create_stage, open_stage
from usdjaw.errors import InputError, MeshError, OutputExistsError
from usdjaw.solve.rotations import matrix_from_euler_xyz as rotation_from_euler_xyz


# ----------------------------------------------------------------------------- conventions
def test_gf_matrix_transposes_the_column_vector_convention():
    # Non-symmetric: a rotation about z by 90 degrees, then a translation.
    j = np.array([[0.0, -1.0, 0.0, 10.0], [1.0, 0.0, 0.0, 20.0], [0.0, 0.0, 1.0, 30.0], [0.0, 0.0, 0.0, 1.0]])
    g = gf_matrix(j)
    # Gf is row-vector: translation in the last row, and p' = p * M.
    assert tuple(g.GetRow(3)) == (10.0, 20.0, 30.0, 1.0)
    assert tuple(g.Transform(Gf.Vec3d(1.0, 0.0, 0.0))) == (10.0, 21.0, 30.0)
    assert np.array_equal(j @ [1.0, 0.0, 0.0, 1.0], [10.0, 21.0, 30.0, 1.0])
    assert np.array_equal(numpy_matrix(g), j)
    stack = np.stack([j, fx.frame()])
    assert np.array_equal(numpy_matrix_array(gf_matrix_array(stack)), stack)
    assert np.array_equal(numpy_matrix(gf_matrix_array(stack)[1]), fx.frame())


def test_quaternions_match_gf_for_every_branch():
    rng = np.random.default_rng(1)
    angles = rng.uniform(-np.pi, np.pi, size=(200, 3))
    # Near-half-turns about each axis make x, y or z the largest component.
    angles[:3] = [[np.pi - 1e-3, 0.1, 0.0], [0.0, np.pi - 1e-3, 0.1], [0.1, 0.0, np.pi - 1e-3]]
    rotations = rotation_from_euler_xyz(angles)[..., :3, :3]
    quats = quaternions_from_rotations(rotations)
    assert np.allclose(np.linalg.norm(quats, axis=1), 1.0)
    as_vt = Vt.QuatfArray.FromNumpy(quats.astype(np.float32))
    for r, q, qf in zip(rotations, quats, as_vt):
        m = np.eye(4)
        m[:3, :3] = r
        expected = gf_matrix(m).ExtractRotationQuat()
        got = Gf.Quatd(q[3], Gf.Vec3d(*q[:3]))
        sign = 1.0 if Gf.Dot(expected, got) >= 0 else -1.0
        assert abs(expected.GetReal() - sign * got.GetReal()) < 1e-12
        assert np.allclose(expected.GetImaginary(), sign * np.array(got.GetImaginary()), atol=1e-12)
        # FromNumpy reads [x, y, z, w].
        assert abs(qf.GetReal() - q[3]) < 1e-7


# ----------------------------------------------------------------------------- stage
def test_created_stage_carries_usdjaw_metadata(tmp_path):
    stage = create_stage("Root", "made by a test", fps=30)
    UsdGeom.Xform.Define(stage, "/Root")
    layer = stage.GetRootLayer()
    assert UsdGeom.GetStageMetersPerUnit(stage) == 0.001
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/Root")
    assert stage.GetTimeCodesPerSecond() == 30 and stage.GetFramesPerSecond() == 30
    assert layer.customLayerData["creator"] == f"usdjaw {usdjaw.__version__}"
    assert layer.comment == "made by a test"


def test_open_stage_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        open_stage(tmp_path / "missing.usda")
    bad = tmp_path / "bad.usda"
    bad.write_text("#usda 1.0\ndef Xform \"A\" {\n")
    with pytest.raises(InputError, match="cannot open"):
        open_stage(bad)


# ----------------------------------------------------------------------------- rig prim
def _round_trip(data: RigData, meters_per_unit: float = 0.001) -> RigData:
    stage = create_stage("Rig", "test")
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    prim = define_jaw_rig(stage, "/Rig", data)
    # Through text, as a file would go.
    reopened = Usd.Stage.Open(Sdf.Layer.CreateAnonymous(".usda"))
    reopened.GetRootLayer().ImportFromString(stage.GetRootLayer().ExportToString())
    assert prim.GetAttribute("jaw:schemaVersion").HasAuthoredValue()
    return read_jaw_rig(reopened.GetPrimAtPath("/Rig"))


@pytest.mark.parametrize("middle", [False, True])
def test_rig_round_trip_is_bit_exact(middle):
    data = fx.rig_data(middle=middle)
    back = _round_trip(data)
    for name in ("frame", "reference_point", "posterior", "anterior", "centers", "sigmas", "weights"):
        assert np.array_equal(getattr(back, name), getattr(data, name)), name
    if middle:
        assert np.array_equal(back.middle, data.middle)
    else:
        assert back.middle is None
    assert back.fit_stats == data.fit_stats
    assert back.corpus_sha256 == data.corpus_sha256
    assert back.source == data.source


def test_provenance_omits_none_and_refuses_what_usd_cannot_hold():
    data = fx.rig_data()
    data.source = {"mesh": None, "corpus": "c.npz"}
    assert _round_trip(data).source == {"corpus": "c.npz"}
    data.source = {"bad": object()}
    with pytest.raises(InputError, match="bad"):
        _round_trip(data)


def test_reader_and_writer_honour_meters_per_unit():
    data = fx.rig_data()
    stage = create_stage("Rig", "test")
    UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.LinearUnits.centimeters)
    prim = define_jaw_rig(stage, "/Rig", data)
    stored = np.array(prim.GetAttribute("jaw:rbf:centers").Get())
    assert np.allclose(stored, data.centers / 10.0)
    assert np.allclose(np.array(prim.GetAttribute("jaw:rbf:sigmas").Get()), data.sigmas / 10.0)
    back = read_jaw_rig(prim)
    for name in ("frame", "reference_point", "posterior", "anterior", "centers", "sigmas", "weights"):
        assert np.allclose(getattr(back, name), getattr(data, name), rtol=1e-14, atol=1e-12), name
    # Angles are not lengths.
    assert np.array_equal(back.weights[:, :3], data.weights[:, :3])


def test_reader_refuses_other_prims_unknown_versions_and_bad_sizes():
    stage = create_stage("Rig", "test")
    define_jaw_rig(stage, "/Rig", fx.rig_data())
    xform = UsdGeom.Xform.Define(stage, "/Other").GetPrim()
    with pytest.raises(InputError, match="not a JawRig"):
        read_jaw_rig(xform)
    with pytest.raises(InputError, match="invalid prim"):
        read_jaw_rig(stage.GetPrimAtPath("/Nothing"))
    rig = stage.GetPrimAtPath("/Rig")
    rig.GetAttribute("jaw:rbf:sigmas").Set(Vt.DoubleArray([1.0, 2.0]))
    with pytest.raises(InputError, match="jaw:rbf:sigmas has 2 values for 24 centres"):
        read_jaw_rig(rig)
    rig.GetAttribute("jaw:schemaVersion").Set(SCHEMA_VERSION + 1)
    with pytest.raises(InputError, match=f"schema version {SCHEMA_VERSION + 1} is not one this usdjaw"):
        read_jaw_rig(rig)


def test_writer_refuses_invalid_data_without_authoring():
    data = fx.rig_data()
    data.sigmas[3] = -1.0
    stage = create_stage("Rig", "test")
    with pytest.raises(InputError, match="widths that are not positive"):
        define_jaw_rig(stage, "/Rig", data)
    assert not stage.GetPrimAtPath("/Rig")
    with pytest.raises(InputError, match=r"RigData.weights must have shape \(24, 6\)"):
        RigData(data.frame, data.reference_point, data.posterior, data.anterior, data.centers, data.sigmas, data.weights[:5])


# ----------------------------------------------------------------------------- character
def test_character_layout_and_binding(tmp_path):
    v_m, _ = fx.mandible()
    rng = np.random.default_rng(5)
    where, values = rng.normal(size=(40, 3)), rng.random(40)
    path = fx.write_test_character(tmp_path, bijectivity=(where, values), fps=30)
    stage = open_stage(path)
    layer = stage.GetRootLayer()
    assert UsdGeom.GetStageMetersPerUnit(stage) == 0.001 and UsdGeom.GetStageUpAxis(stage) == "Y"
    assert stage.GetTimeCodesPerSecond() == 30
    assert layer.customLayerData["creator"] == f"usdjaw {usdjaw.__version__}" and "usdjaw character" in layer.comment
    root = stage.GetDefaultPrim()
    assert root.IsA(UsdSkel.Root) and Usd.ModelAPI(root).GetKind() == "component"

    skeleton = UsdSkel.Skeleton(stage.GetPrimAtPath(SKELETON_PATH))
    assert list(skeleton.GetJointsAttr().Get()) == list(JOINTS) == ["skull", "skull/jaw"]
    expected = np.stack([np.eye(4), fx.frame()])
    assert np.array_equal(numpy_matrix_array(skeleton.GetRestTransformsAttr().Get()), expected)
    assert np.array_equal(numpy_matrix_array(skeleton.GetBindTransformsAttr().Get()), expected)

    for mesh_path, joint_index in ((SKULL_PATH, 0), (MANDIBLE_PATH, 1)):
        binding = UsdSkel.BindingAPI(stage.GetPrimAtPath(mesh_path))
        assert binding.GetSkeletonRel().GetTargets() == [SKELETON_PATH]
        indices, weights = binding.GetJointIndicesPrimvar(), binding.GetJointWeightsPrimvar()
        assert list(indices.Get()) == [joint_index] and list(weights.Get()) == [1.0]
        assert indices.GetInterpolation() == UsdGeom.Tokens.constant and indices.GetElementSize() == 1
        assert weights.GetInterpolation() == UsdGeom.Tokens.constant and weights.GetElementSize() == 1
        assert binding.GetGeomBindTransformAttr().Get() == Gf.Matrix4d(1.0)
    points = np.array(UsdGeom.Mesh(stage.GetPrimAtPath(MANDIBLE_PATH)).GetPointsAttr().Get())
    assert np.allclose(points, v_m, atol=1e-5)

    (rig,) = find_jaw_rigs(stage)
    assert rig.GetPath() == RIG_PATH
    assert rig.GetRelationship("jaw:skeleton").GetTargets() == [SKELETON_PATH]
    assert rig.GetRelationship("jaw:mandible").GetTargets() == [MANDIBLE_PATH]
    assert rig.GetAttribute("jaw:joint").Get() == "skull/jaw"

    data = fx.rig_data()
    ny, nx = data.resolution
    curves = UsdGeom.BasisCurves(stage.GetPrimAtPath(RIG_PATH.AppendChild("Envelope")))
    # Per sheet: ny rows of nx + 1 nodes (the collapsed last row left out) and two corner columns of ny + 1.
    assert list(curves.GetCurveVertexCountsAttr().Get()) == 2 * ([nx + 1] * ny + [ny + 1] * 2)
    assert curves.GetTypeAttr().Get() == UsdGeom.Tokens.linear
    centers = UsdGeom.Points(stage.GetPrimAtPath(RIG_PATH.AppendChild("Centers")))
    assert np.allclose(np.array(centers.GetPointsAttr().Get()), data.centers, atol=1e-5)
    samples = UsdGeom.Points(stage.GetPrimAtPath(RIG_PATH.AppendChild("Bijectivity")))
    primvar = UsdGeom.PrimvarsAPI(samples.GetPrim()).GetPrimvar("jaw:bijectivity")
    assert primvar.GetInterpolation() == UsdGeom.Tokens.vertex
    assert np.array_equal(np.array(primvar.Get()), values)
    for guide in (curves, centers, samples):
        assert guide.ComputePurpose() == UsdGeom.Tokens.guide
        assert guide.GetExtentAttr().HasAuthoredValue()


def test_character_is_deterministic(tmp_path):
    first = fx.write_test_character(tmp_path / "a", name="one.usda")
    second = fx.write_test_character(tmp_path / "b" / "deeper", name="two.usda")
    assert first.read_bytes() == second.read_bytes()
    assert str(tmp_path) not in first.read_text()


def test_character_refuses_existing_output_and_bad_meshes(tmp_path):
    path = fx.write_test_character(tmp_path)
    before = path.read_bytes()
    with pytest.raises(OutputExistsError):
        fx.write_test_character(tmp_path)
    assert path.read_bytes() == before
    fx.write_test_character(tmp_path, force=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["character.usda"]  # no temporary left behind
    v_m, f_m = fx.mandible()
    v_s, f_s = fx.skull()
    from usdjaw.author.character import write_character

    with pytest.raises(MeshError, match="outside"):
        write_character(tmp_path / "x.usda", v_m, f_m + len(v_m), v_s, f_s, fx.rig_data())
    assert not (tmp_path / "x.usda").exists()
