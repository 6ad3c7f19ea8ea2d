"""The pipeline's library functions, checked against the commands and the solver they stand for."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import cached_subject

from usdjaw.cli import fit as fit_cmd
from usdjaw.errors import CaptureError, InputError
from usdjaw.pipeline.capture import CaptureOptions
from usdjaw.pipeline.demo import demo_outputs, demo_paths
from usdjaw.pipeline.fit import fit_files, fit_rig
from usdjaw.pipeline.report import error_table, retarget_table
from usdjaw.pipeline.retarget import retarget_weights
from usdjaw.solve.evaluation import fit_and_evaluate
from usdjaw.solve.retarget import RETARGET_PRESETS


def test_fit_files_writes_what_the_command_writes(subject_dir, tmp_path):
    args = [str(subject_dir / "corpus.npz"), "--landmarks", str(subject_dir / "landmarks.json"),
            "--mesh", str(subject_dir / "mandible.obj"), "--rig", "3dof"]
    assert fit_cmd.main([*args, "--out", str(tmp_path / "cli"), "--quiet"]) == 0
    run = fit_files(subject_dir / "corpus.npz", subject_dir / "landmarks.json", rig="3dof",
                    mesh_path=subject_dir / "mandible.obj", out_dir=tmp_path / "lib")
    assert run.written == [tmp_path / "lib" / "fit.json", tmp_path / "lib" / "fit.npz"]
    assert run.frames == len(cached_subject().corpus_poses)
    cli, lib = (json.loads((tmp_path / d / "fit.json").read_text()) for d in ("cli", "lib"))
    assert cli == lib
    assert (tmp_path / "cli" / "fit.npz").read_bytes() == (tmp_path / "lib" / "fit.npz").read_bytes()
    assert lib["error"] == run.fit.evaluation.stats.to_dict()


def test_fit_rig_is_the_registry_fit_and_its_evaluation():
    s = cached_subject("human_a", 600)
    result = fit_rig(s.corpus_poses, s.landmarks, "5dof", vertices=s.mandible.vertices)
    direct = fit_and_evaluate(s.corpus_poses, s.landmarks, "5dof", s.mandible.vertices)
    np.testing.assert_array_equal(result.evaluation.errors, direct.errors)
    assert result.rig == result.fitted.name == "5dof" and result.seconds > 0


def test_fit_files_refuses_usd_for_a_rig_without_it(subject_dir, tmp_path):
    with pytest.raises(InputError, match="not written as USD"):
        fit_files(subject_dir / "corpus.npz", subject_dir / "landmarks.json", rig="1dof", rig_path=tmp_path / "r.usda")
    assert not (tmp_path / "r.usda").exists()


def test_tables_are_the_reports_numbers():
    stats = {"mean_mm": 0.5, "p95_mm": 1.0, "max_mm": 2.0}
    lines = error_table({"take_frames": 7, "3dof": stats, "empirical": stats})
    assert lines[0] == "weighted vertex error on the held-out take (7 frames, mm)"
    assert [line.split()[0] for line in lines[2:]] == ["3dof", "empirical"]
    assert lines[2].split()[1:] == ["0.5000", "1.0000", "2.0000"]
    assert [line.split()[0] for line in retarget_table({"take_frames": 7, "reduced": stats})[2:]] == ["reduced"]


def test_retarget_weights_override_the_preset():
    w = retarget_weights("creature", pose=3.0, smooth=None)
    assert w.pose == 3.0 and w.smooth == RETARGET_PRESETS["creature"].smooth


def test_demo_checks_every_output_and_the_capture_options(tmp_path):
    paths = demo_paths(tmp_path, "human_b")
    assert paths.target_name == "human_a"
    outputs = demo_outputs(paths, 1000)
    assert paths.rig_path in outputs and tmp_path / "fit_6dof" / "fit.json" in outputs
    assert paths.target_dir / "corpus.npz" in outputs
    with pytest.raises(CaptureError, match="--capture 1"):
        demo_outputs(paths, 1000, CaptureOptions(1))
    assert len(demo_outputs(paths, 1000, CaptureOptions(3, calib_views=0))) > len(outputs)
