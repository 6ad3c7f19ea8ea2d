"""``usdjaw attach`` on characters usdjaw did not write, checked through UsdSkel's own skinning.

Ground truth: each asset is built (tests/foreign_assets.py) from usdjaw's
synthetic meshes moved into the asset's world by a known offset, units and
up axis; the rig's pose J applied to the mandible in skull space and carried
by that same known map is where UsdSkel must put the skinned mandible.
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli
from pxr import Sdf, Usd, UsdGeom

import foreign_assets as fa
import usd_fixtures as fx
from usdjaw.author.rig_files import load_rig
from usdjaw.cli import attach as attach_cmd
from usdjaw.errors import InputError, OutputError
from usdjaw.pipeline.attach import attach_file
from usdjaw.pipeline.bake import bake_file
from usdjaw.solve.transforms import transform_points

#: OpenUSD's own UsdSkel test files, unmodified, with their licence (tests/assets/openusd/README.md).
OPENUSD = Path(__file__).resolve().parent / "assets" / "openusd"

#: float32 points in centimetres ~1.5 m from the origin resolve ~1e-4 mm.
TOLERANCE_MM = 1e-3


@pytest.fixture(scope="module")
def rig(tmp_path_factory) -> Path:
    return fx.write_test_character(tmp_path_factory.mktemp("rig"))


def _sliders(folder: Path, count: int = 6, seed: int = 3) -> tuple[Path, np.ndarray]:
    rng = np.random.default_rng(seed)
    values = rng.uniform(0.0, 1.0, (count, 3))
    path = folder / "sliders.csv"
    path.write_text("frame,sx,sy,sz\n" + "".join(f"{i + 1},{a!r},{b!r},{c!r}\n" for i, (a, b, c) in enumerate(values.tolist())))
    return path, values


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _expected_world(rig_path: Path, sliders: np.ndarray, vertices: np.ndarray, mm_per_unit, up, offset) -> list:
    reference = load_rig(rig_path)
    return [fa.world_from_skull(transform_points(reference.pose_from_sliders(s).reshape(4, 4), vertices),
                                mm_per_unit, up, offset) for s in sliders]


def _error_mm(got: np.ndarray, want: np.ndarray, mm_per_unit: float) -> float:
    return float(np.linalg.norm(got - want, axis=1).max() * mm_per_unit)


@pytest.mark.parametrize("units, up", [(10.0, "Z"), (1000.0, "Z"), (1.0, "Y")])
def test_rig_drives_the_assets_own_jaw_joint(rig, tmp_path, units, up):
    asset = tmp_path / "char.usda"
    truth = fa.write_skinned_asset(asset, units, up)
    before = _sha(asset)
    attached = attach_file(rig, asset, tmp_path / "attach.usda")
    assert attached.joint == "Root/Head/Jaw" and not attached.created_skeleton
    assert attached.alignment == "mandible" and attached.alignment_rms_mm < 1e-3
    curves, sliders = _sliders(tmp_path)
    bake_file(tmp_path / "attach.usda", tmp_path / "anim.usda", curves=curves, kind="sliders")
    stage = Usd.Stage.Open(str(tmp_path / "anim.usda"))
    # The outputs declare the asset's units and up axis.
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(units / 1000)
    assert UsdGeom.GetStageUpAxis(stage) == up
    for name in ("attach.usda", "anim.usda"):
        layer = Sdf.Layer.FindOrOpen(str(tmp_path / name))
        assert layer.pseudoRoot.GetInfo("upAxis") == up
        assert not fa.layer_copies_points(layer, [truth["mandible"], truth["skull"]])
    v_m, _ = fx.mandible()
    v_s, _ = fx.skull()
    want = _expected_world(rig, sliders, v_m, units, up, truth["offset"])
    head_rest = fa.world_from_skull(v_s, units, up, truth["offset"])
    for frame, expected in enumerate(want, start=1):
        got = fa.skinned_world_points(stage, truth["root"], truth["mandible"], frame)
        assert _error_mm(got, expected, units) < TOLERANCE_MM
        head = fa.skinned_world_points(stage, truth["root"], truth["skull"], frame)
        assert _error_mm(head, head_rest, units) < TOLERANCE_MM
    assert _sha(asset) == before


def test_the_layer_holds_no_copy_of_the_meshes(rig, tmp_path):
    sizes = []
    for copies in (1, 4):
        folder = tmp_path / f"c{copies}"
        folder.mkdir()
        fa.write_skinned_asset(folder / "char.usda", skull_copies=copies)
        attach_file(rig, folder / "char.usda", folder / "attach.usda")
        sizes.append((folder / "attach.usda").stat().st_size)
    assert sizes[0] == sizes[1]


def test_a_character_without_a_skeleton_is_wrapped_and_bound_at_the_given_time(rig, tmp_path):
    asset = tmp_path / "head.usda"
    truth = fa.write_unskinned_asset(asset, 10.0, "Z", {1.0: (0.0, 0.0, 150.0), 10.0: (40.0, 5.0, 160.0)})
    before = _sha(asset)
    attached = attach_file(rig, asset, tmp_path / "attach.usda", time=10.0)
    assert attached.created_skeleton and attached.mandible_path == "/Head/asset/Geo/Mandible"
    layer = Sdf.Layer.FindOrOpen(str(tmp_path / "attach.usda"))
    assert not fa.layer_copies_points(layer, ["/Head/asset/Geo/Mandible", "/Head/asset/Geo/Skull"])
    curves, sliders = _sliders(tmp_path, count=3)
    bake_file(tmp_path / "attach.usda", tmp_path / "anim.usda", curves=curves, kind="sliders")
    stage = Usd.Stage.Open(str(tmp_path / "anim.usda"))
    # Nothing retyped: the meshes stay Meshes, the wrapper is the SkelRoot.
    assert stage.GetPrimAtPath("/Head").GetTypeName() == "SkelRoot"
    assert stage.GetPrimAtPath("/Head/asset").GetTypeName() == "Xform"
    v_m, _ = fx.mandible()
    for frame, expected in enumerate(_expected_world(rig, sliders, v_m, 10.0, "Z", truth["offsets"][10.0]), 1):
        got = fa.skinned_world_points(stage, "/Head", "/Head/asset/Geo/Mandible", frame)
        assert _error_mm(got, expected, 10.0) < TOLERANCE_MM
    wrong = _expected_world(rig, sliders[:1], v_m, 10.0, "Z", truth["offsets"][1.0])[0]
    assert _error_mm(fa.skinned_world_points(stage, "/Head", "/Head/asset/Geo/Mandible", 1), wrong, 10.0) > 100
    assert _sha(asset) == before


def test_an_instanced_character_in_a_shot(rig, tmp_path):
    asset = tmp_path / "char.usda"
    truth = fa.write_skinned_asset(asset)
    shot = tmp_path / "shot.usda"
    fa.write_instanced_shot(shot, asset, {"A": (50.0, 0.0, 0.0), "B": (-50.0, 0.0, 0.0)})
    with pytest.raises(InputError, match="several skeletons have a jaw joint"):
        attach_file(rig, shot, tmp_path / "attach.usda")
    attached = attach_file(rig, shot, tmp_path / "attach.usda", jaw_joint="/Shot/A/Rig/Skel:Jaw",
                           mandible_prim="/Shot/A/Rig/LowerTeeth")
    assert attached.rig_path == "/Shot/A_JawRig"
    curves, sliders = _sliders(tmp_path, count=3)
    bake_file(tmp_path / "attach.usda", tmp_path / "anim.usda", curves=curves, kind="sliders")
    stage = Usd.Stage.Open(str(tmp_path / "anim.usda"))
    assert stage.GetPrimAtPath("/Shot/A").IsInstance()  # still instanced: the animation is bound on it
    v_m, _ = fx.mandible()
    offset_a = truth["offset"] + (50.0, 0.0, 0.0)
    for frame, expected in enumerate(_expected_world(rig, sliders, v_m, 10.0, "Z", offset_a), 1):
        got = fa.skinned_world_points(stage, "/Shot/A/Rig", "/Shot/A/Rig/LowerTeeth", frame)
        assert _error_mm(got, expected, 10.0) < TOLERANCE_MM
    rest_b = fa.world_from_skull(v_m, 10.0, "Z", truth["offset"] + (-50.0, 0.0, 0.0))
    assert _error_mm(fa.skinned_world_points(stage, "/Shot/B/Rig", "/Shot/B/Rig/LowerTeeth", 2), rest_b,
                     10.0) < TOLERANCE_MM


def test_validate_passes_attached_layers_and_catches_a_moved_joint(rig, tmp_path):
    asset = tmp_path / "char.usda"
    fa.write_skinned_asset(asset)
    attach_file(rig, asset, tmp_path / "attach.usda")
    proc = run_cli("validate", str(tmp_path / "attach.usda"))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    stage = Usd.Stage.Open(str(asset))
    rest = stage.GetPrimAtPath("/Char/Rig/Skel").GetAttribute("restTransforms")
    values = list(rest.Get())
    moved = Usd.Stage.Open(str(tmp_path / "attach.usda"))
    values[2] = values[2] * Sdf.ValueTypeNames.Matrix4d.type.pythonClass().SetTranslate((0.0, 0.1, 0.0))
    moved.GetPrimAtPath("/Char/Rig/Skel").GetAttribute("restTransforms").Set(values)
    moved.GetRootLayer().Export(str(tmp_path / "moved.usda"))
    proc = run_cli("validate", str(tmp_path / "moved.usda"))
    assert proc.returncode == 1 and "usdjaw:joint" in proc.stdout, proc.stdout


def test_a_rig_for_another_jaw_or_placement_is_refused(rig, tmp_path):
    asset = tmp_path / "char.usda"
    fa.write_skinned_asset(asset)
    # --align none: the rig is taken as made in the character's skull space, where the chin is 1.4 m off.
    code = attach_cmd.main([str(rig), "--character", str(asset), "--align", "none", "-o", str(tmp_path / "a.usda")])
    assert code == 1 and not (tmp_path / "a.usda").exists()
    with pytest.raises(InputError, match=r"chin point lies \d+\.\d mm from the mandible /Char/Rig/LowerTeeth"):
        attach_file(rig, asset, tmp_path / "a.usda", align="none")
    with pytest.raises(InputError, match="no joint 'Chin'; the joints are /Char/Rig/Skel: Root, Root/Head"):
        attach_file(rig, asset, tmp_path / "a.usda", jaw_joint="Chin")
    assert not (tmp_path / "a.usda").exists()


def test_the_command_as_a_subprocess_refuses_to_overwrite(rig, tmp_path):
    asset = tmp_path / "char.usda"
    fa.write_skinned_asset(asset)
    out = tmp_path / "attach.usda"
    proc = run_cli("attach", str(rig), "--character", str(asset), "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "joint 'Root/Head/Jaw'" in proc.stdout and "0.01 m per unit, Z up" in proc.stdout
    first, source = _sha(out), _sha(asset)
    proc = run_cli("attach", str(rig), "--character", str(asset), "-o", str(out))
    assert proc.returncode != 0 and "--force" in proc.stderr and _sha(out) == first
    with pytest.raises(OutputError, match="inputs are never overwritten"):
        attach_file(rig, asset, asset, force=True)
    assert _sha(asset) == source


@pytest.mark.parametrize("name", ["arm.usda", "skinnedArm.usda", "twoBends.usda", "lbs.usda", "blendshapes.usda"])
def test_openusd_test_characters_are_read_and_refused_clearly(rig, tmp_path, name):
    asset = tmp_path / name
    shutil.copy(OPENUSD / name, asset)
    before = _sha(asset)
    with pytest.warns() if name in ("arm.usda", "lbs.usda", "blendshapes.usda") else _nothing():
        with pytest.raises(Exception) as caught:
            attach_file(rig, asset, tmp_path / "out.usda")
    message = str(caught.value)
    assert isinstance(caught.value, InputError) or type(caught.value).__name__ == "MeshError"
    assert str(asset) in message and ("--jaw-joint" in message or "--mandible-prim" in message), message
    assert not (tmp_path / "out.usda").exists() and _sha(asset) == before


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_openusd_skinning_is_read_in_the_assets_units(tmp_path):
    from usdjaw.author.character_meshes import read_character_meshes

    meshes = read_character_meshes(OPENUSD / "skinnedArm.usda", jaw_joint="Shoulder/Elbow", mandible_prim="/Model/Arm")
    stage = Usd.Stage.Open(str(OPENUSD / "skinnedArm.usda"))
    rest = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath("/Model/Arm")).GetPointsAttr().Get(), dtype=np.float64)
    # skinnedArm's rest pose is its bind pose: the skinned rest equals the points, in cm, +Y up -> mm.
    assert np.allclose(meshes.mandible.vertices, rest * 10.0, atol=1e-4)


def test_a_usdjaw_character_instanced_in_a_shot_bakes_per_instance(rig, tmp_path):
    """Rigs and meshes under instances are found; each instance plays its own animation."""
    import shutil as sh

    sh.copy(rig, tmp_path / "character.usda")
    shot = tmp_path / "shot.usda"
    fa.write_instanced_shot(shot, tmp_path / "character.usda", {"A": (0.0, 0.0, 0.0), "B": (300.0, 0.0, 0.0)})
    with pytest.raises(InputError, match=r"several JawRig prims \(/Shot/A/Rig, /Shot/B/Rig\); name one with --prim"):
        bake_file(shot, tmp_path / "anim.usda", curves=_sliders(tmp_path)[0], kind="sliders")
    curves, sliders = _sliders(tmp_path, count=3)
    with pytest.warns(UserWarning, match="inside an instance, so the curves are not kept"):
        bake_file(shot, tmp_path / "anim.usda", curves=curves, kind="sliders", prim="/Shot/A/Rig")
    stage = Usd.Stage.Open(str(tmp_path / "anim.usda"))
    assert stage.GetPrimAtPath("/Shot/A").IsInstance() and stage.GetPrimAtPath("/Shot/A_JawAnimation")
    v_m, _ = fx.mandible()
    reference = load_rig(rig)
    for frame, s in enumerate(sliders, start=1):
        want = transform_points(reference.pose_from_sliders(s).reshape(4, 4), v_m)
        got = fa.skinned_world_points(stage, "/Shot/A", "/Shot/A/Mandible", frame)
        assert np.linalg.norm(got - want, axis=1).max() < 1e-3
        rest_b = fa.skinned_world_points(stage, "/Shot/B", "/Shot/B/Mandible", frame)
        assert np.linalg.norm(rest_b - (v_m + (300.0, 0.0, 0.0)), axis=1).max() < 1e-3
    proc = run_cli("validate", str(tmp_path / "anim.usda"))
    assert proc.returncode == 0, proc.stdout
