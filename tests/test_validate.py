"""Validation: UsdValidation's validators and each JawRig rule, on clean and broken files."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd, Vt

import usd_fixtures as fx
from conftest import run_cli
from usdjaw.author.bake import write_animation
from usdjaw.author.character import RIG_PATH, SKELETON_PATH, SKULL_PATH
from usdjaw.author.convert import gf_matrix_array
from usdjaw.author.validate import ERROR, has_errors, validate_file


@pytest.fixture(scope="module")
def asset(tmp_path_factory) -> Path:
    return fx.write_test_character(tmp_path_factory.mktemp("validate"))


def _broken(asset: Path, out: Path, edit: Callable[[Usd.Stage], None]) -> Path:
    """A copy of ``asset`` with ``edit`` applied, written to ``out`` (the asset is untouched)."""
    layer = Sdf.Layer.OpenAsAnonymous(str(asset))
    stage = Usd.Stage.Open(layer)
    edit(stage)
    layer.Export(str(out))
    return out


def _rig(stage: Usd.Stage) -> Usd.Prim:
    return stage.GetPrimAtPath(RIG_PATH)


def _set(name: str, value) -> Callable[[Usd.Stage], None]:
    return lambda stage: _rig(stage).GetAttribute(name).Set(value)


def _edit_array(name: str, change: Callable[[np.ndarray], np.ndarray], vt) -> Callable[[Usd.Stage], None]:
    def edit(stage: Usd.Stage) -> None:
        attr = _rig(stage).GetAttribute(name)
        attr.Set(vt.FromNumpy(change(np.array(attr.Get()))))

    return edit


def _nan_center(a: np.ndarray) -> np.ndarray:
    a[2, 1] = np.nan
    return a


def _move_bottom_node(a: np.ndarray) -> np.ndarray:
    a[-2] += [0.0, 0.5, 0.0]  # a node of the last row (sy = 1), which must be B
    return a


def _zero_sigma(a: np.ndarray) -> np.ndarray:
    a[5] = 0.0
    return a


def _sheared_frame(stage: Usd.Stage) -> None:
    attr = _rig(stage).GetAttribute("jaw:frame")
    m = attr.Get()
    m.SetRow(0, m.GetRow(0) * 1.05)
    attr.Set(m)


def _target(rel: str, path: Sdf.Path) -> Callable[[Usd.Stage], None]:
    return lambda stage: _rig(stage).GetRelationship(rel).SetTargets([path])


def _moved_rest(stage: Usd.Stage) -> None:
    rest = fx.frame()
    rest[1, 3] += 0.5
    stage.GetPrimAtPath(SKELETON_PATH).GetAttribute("restTransforms").Set(gf_matrix_array(np.stack([np.eye(4), rest])))


def _float_sigmas(stage: Usd.Stage) -> None:
    layer = stage.GetRootLayer()
    spec = layer.GetPrimAtPath(RIG_PATH)
    values = list(spec.attributes["jaw:rbf:sigmas"].default)
    spec.RemoveProperty(spec.attributes["jaw:rbf:sigmas"])
    wrong = Sdf.AttributeSpec(spec, "jaw:rbf:sigmas", Sdf.ValueTypeNames.FloatArray, Sdf.VariabilityUniform)
    wrong.default = Vt.FloatArray(values)


def _no_units(stage: Usd.Stage) -> None:
    stage.GetRootLayer().pseudoRoot.ClearInfo("metersPerUnit")


#: rule[-variant] -> (edit, text the message must contain[, other rules the edit also breaks])
BROKEN = {
    "usdjaw:schemaVersion": (_set("jaw:schemaVersion", 7), "schema version 7"),
    "usdjaw:finite": (_edit_array("jaw:rbf:centers", _nan_center, Vt.Vec3dArray), "jaw:rbf:centers has 1 NaN or infinite"),
    "usdjaw:sizes": (_edit_array("jaw:envelope:anterior", lambda a: a[:-1], Vt.Vec3dArray), "jaw:envelope:anterior has 29 points"),
    "usdjaw:sizes-weights": (_edit_array("jaw:rbf:weights", lambda a: a[:-1], Vt.DoubleArray), "24 centres need 6 * N = 144"),
    "usdjaw:sigmas": (_edit_array("jaw:rbf:sigmas", _zero_sigma, Vt.DoubleArray), "has 1 widths that are not positive"),
    "usdjaw:sheets": (_edit_array("jaw:envelope:anterior", _move_bottom_node, Vt.Vec3dArray), "jaw:envelope:anterior has a last row"),
    "usdjaw:frame": (_sheared_frame, "not a rigid transform", {"usdjaw:joint"}),  # rest = frame no longer
    "usdjaw:controlMode": (_set("jaw:controlMode", "puppet"), "'puppet'"),
    "usdjaw:skeleton": (_target("jaw:skeleton", Sdf.Path("/Character/Nope")), "does not exist"),
    "usdjaw:skeleton-type": (_target("jaw:skeleton", SKULL_PATH), "a Mesh, not a Skeleton"),
    "usdjaw:joint": (_set("jaw:joint", "skull/tongue"), "'skull/tongue' is not a joint"),
    "usdjaw:joint-rest": (_moved_rest, "differs from the one the rig was placed on (jaw:frame for usdjaw's characters) by up to 0.5 mm"),
    "usdjaw:mandible": (_target("jaw:mandible", SKELETON_PATH), "a Skeleton, not a Mesh"),
    # usdjaw:types reports the same hand edit (the rig reader refuses it too).
    "usdValidation:AttributeTypeMismatch": (_float_sigmas, "jaw:rbf:sigmas", {"usdjaw:types"}),
    # Read as centimetres, the chin lies ten times as far from the mandible.
    "usdGeomValidators:StageMetadataChecker": (_no_units, "metersPerUnit", {"usdjaw:placement"}),
}


def test_written_files_are_clean(asset, tmp_path):
    assert validate_file(asset) == []
    anim = write_animation(tmp_path / "anim.usda", asset, np.arange(3.0), fx.random_poses(3), fx.frame())
    assert validate_file(anim) == []


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_each_rule_catches_its_broken_file(asset, tmp_path, case):
    edit, text, *also = BROKEN[case]
    rule = case.split("-")[0]
    issues = validate_file(_broken(asset, tmp_path / "broken.usda", edit))
    assert has_errors(issues)
    matching = [i for i in issues if i.rule == rule and i.severity == ERROR]
    assert matching, f"no {rule} error among {[str(i) for i in issues]}"
    assert any(text in i.message for i in matching), [i.message for i in matching]
    # Nothing else is reported: each rule is specific.
    assert {i.rule for i in issues} <= {rule, *(also[0] if also else ())}


def test_validate_command(asset, tmp_path):
    clean = run_cli("validate", str(asset))
    assert clean.returncode == 0, clean.stderr
    assert "0 error(s)" in clean.stdout
    broken = _broken(asset, tmp_path / "broken.usda", BROKEN["usdjaw:sigmas"][0])
    result = run_cli("validate", str(broken))
    assert result.returncode == 1
    assert f"error: {RIG_PATH}.jaw:rbf:sigmas: jaw:rbf:sigmas has 1 widths that are not positive" in result.stdout
    missing = run_cli("validate", str(tmp_path / "missing.usda"))
    assert missing.returncode == 1 and "not found" in missing.stderr
