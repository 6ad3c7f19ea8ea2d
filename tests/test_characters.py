"""Characters made elsewhere: mesh units, a mesh's plausible size, bounded memory for dense mandibles."""

import json
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

from usdjaw.cli import fit as fit_cmd
from usdjaw.errors import InputError, OutOfMemoryError, UsdjawError, UsdjawWarning
from usdjaw.io.mesh import load_mesh, load_mesh_vertices
from usdjaw.errors import MeshError
from usdjaw.io.units import check_mesh_size
from usdjaw.pipeline import fit as fit_pipeline
from usdjaw.pipeline.fit import fit_files
from usdjaw.solve import vertex_error
from usdjaw.solve.vertex_error import weighted_vertex_error


def _write_obj(path, mesh, scale=1.0):
    """An OBJ with every float64 digit (exporters round to 8 digits, PLY to float32)."""
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in (np.asarray(mesh.vertices) * scale).tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(mesh.faces).tolist()]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def meshes(subject, tmp_path_factory):
    out = tmp_path_factory.mktemp("meshes")
    return _write_obj(out / "mandible_mm.obj", subject.mandible), _write_obj(out / "mandible_m.obj", subject.mandible,
                                                                             1e-3)


def test_blocks_over_vertices_and_frames_give_the_same_error(subject, monkeypatch):
    rng = np.random.default_rng(1)
    v = subject.mandible.vertices
    w = subject.landmarks.vertex_weights(v)
    a, b = subject.corpus_poses[:700], subject.corpus_poses[rng.permutation(700)]
    whole = weighted_vertex_error(a, b, v, w)
    monkeypatch.setattr(vertex_error, "_VERTEX_BLOCK", 1000)
    monkeypatch.setattr(vertex_error, "_BLOCK_ELEMENTS", 1000 * 37)
    blocked = weighted_vertex_error(a, b, v, w)
    direct = np.array([np.linalg.norm(v @ (p - q)[:3, :3].T + (p - q)[:3, 3], axis=1) @ w for p, q in zip(a, b)])
    np.testing.assert_allclose(blocked, whole, rtol=0, atol=1e-12)
    np.testing.assert_allclose(whole, direct, rtol=0, atol=1e-9)


def test_load_mesh_converts_units_to_mm(meshes):
    mm, m = meshes
    np.testing.assert_allclose(load_mesh_vertices(m, "m"), load_mesh_vertices(mm), rtol=1e-14, atol=1e-12)
    np.testing.assert_allclose(load_mesh(m, units="m").vertices, load_mesh_vertices(mm), rtol=1e-14, atol=1e-12)
    with pytest.raises(InputError, match="unknown mesh units 'inch'"):
        load_mesh(mm, units="inch")


def test_a_mesh_in_metres_with_units_m_fits_the_same_rig(meshes, subject_dir, tmp_path):
    mm, m = meshes
    common = dict(rig="3dof", n_centers=None)
    fit_files(subject_dir / "corpus.npz", subject_dir / "landmarks.json", mesh_path=mm, out_dir=tmp_path / "mm",
              **common)
    fit_files(subject_dir / "corpus.npz", subject_dir / "landmarks.json", mesh_path=m, units="m",
              out_dir=tmp_path / "m", **common)
    a, b = (json.loads((tmp_path / d / "fit.json").read_text()) for d in ("mm", "m"))
    for key in ("mean_mm", "p95_mm", "max_mm"):
        assert abs(a["error"][key] - b["error"][key]) < 1e-9, key
    with np.load(tmp_path / "mm" / "fit.npz") as x, np.load(tmp_path / "m" / "fit.npz") as y:
        np.testing.assert_allclose(x["errors"], y["errors"], rtol=0, atol=1e-9)


def test_a_usd_asset_in_cm_and_z_up_fits_the_same_rig_as_the_obj(meshes, subject, subject_dir, tmp_path):
    """``fit --mesh ASSET.usd``: the mandible is read in the asset's units and up axis, at its placement."""
    from pxr import Usd, UsdGeom, Vt

    from foreign_assets import world_from_skull

    asset = tmp_path / "head.usda"
    stage = Usd.Stage.CreateNew(str(asset))
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    UsdGeom.SetStageUpAxis(stage, "Z")
    mesh = UsdGeom.Mesh.Define(stage, "/Head/LowerJaw")
    points = world_from_skull(subject.mandible.vertices, 10.0, "Z", np.zeros(3))
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(subject.mandible.faces)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(subject.mandible.faces, np.int32).ravel()))
    stage.Save()
    common = dict(rig="3dof", n_centers=None)
    fit_files(subject_dir / "corpus.npz", subject_dir / "landmarks.json", mesh_path=meshes[0],
              out_dir=tmp_path / "obj", **common)
    fit_files(subject_dir / "corpus.npz", subject_dir / "landmarks.json", mesh_path=asset, out_dir=tmp_path / "usd",
              **common)
    a, b = (json.loads((tmp_path / d / "fit.json").read_text()) for d in ("obj", "usd"))
    for key in ("mean_mm", "p95_mm", "max_mm"):
        assert abs(a["error"][key] - b["error"][key]) < 1e-5, key  # float32 points: ~1e-5 mm at 100 mm


def test_a_mesh_in_metres_without_units_names_units_m(meshes, subject_dir, tmp_path, capsys):
    _, m = meshes
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UsdjawWarning)
        code = fit_cmd.main([str(subject_dir / "corpus.npz"), "--landmarks", str(subject_dir / "landmarks.json"),
                             "--mesh", str(m), "--rig", "1dof", "--out", str(tmp_path / "fit"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1 and "pass --units m" in err and str(m) in err, err
    assert not (tmp_path / "fit").exists()


def test_a_mesh_alone_is_checked_for_a_jaw_size(subject):
    v = subject.mandible.vertices
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_mesh_size(v, "human.obj")
        check_mesh_size(v * 8, "big.obj", creature=True)
    # A mandible in metres read as mm is 0.18 mm wide: no jaw is, so it is refused, not warned about.
    with pytest.raises(MeshError, match=r"metres.obj: .*no jaw spans less than 10 or more than 3000 mm; the mesh "
                       r"looks like it is in m: pass --units m"):
        check_mesh_size(v * 1e-3, "metres.obj")
    with pytest.warns(UsdjawWarning, match=r"small.obj: .*fine for a creature"):
        check_mesh_size(v * 0.2, "small.obj")
    with pytest.warns(UsdjawWarning, match=r"big.obj: .*a human mandible spans 80-300 mm"):
        check_mesh_size(v * 8, "big.obj")
    with pytest.raises(MeshError, match=r"cm.obj: .*read as m.*pass --units cm"):
        check_mesh_size(v * 1e-1 * 1e3, "cm.obj", units="m", creature=True)


def test_running_out_of_memory_names_the_mesh_and_its_vertex_count(meshes, subject_dir, tmp_path, monkeypatch, capsys):
    mm, _ = meshes

    def no_memory(*args, **kwargs):
        raise MemoryError

    monkeypatch.setattr(fit_pipeline, "fit_rig", no_memory)
    n = f"{len(load_mesh_vertices(mm)):,} vertices"
    with pytest.raises(OutOfMemoryError, match=rf"mandible_mm.obj \({n}\): out of memory fitting the 3dof rig") as exc:
        fit_files(subject_dir / "corpus.npz", subject_dir / "landmarks.json", rig="3dof", mesh_path=mm,
                  out_dir=tmp_path / "fit")
    assert isinstance(exc.value, UsdjawError)
    assert fit_cmd.main([str(subject_dir / "corpus.npz"), "--landmarks", str(subject_dir / "landmarks.json"),
                         "--mesh", str(mm), "--rig", "3dof", "--out", str(tmp_path / "fit"), "--quiet"]) == 1
    assert n in capsys.readouterr().err
    assert not (tmp_path / "fit").exists()


_PEAK_SCRIPT = textwrap.dedent("""
    import resource, sys, time
    import numpy as np
    from usdjaw.capture.synthetic.subject import make_subject
    from usdjaw.solve.vertex_error import weighted_vertex_error

    s = make_subject(frames=3000)
    base = s.mandible.vertices
    n = 1_000_000
    # A dense mandible: jittered copies of the synthetic one's vertices.
    v = base[np.arange(n) % len(base)] + np.random.default_rng(0).normal(0.0, 0.3, (n, 3))
    w = s.landmarks.vertex_weights(v)
    a = s.corpus_poses
    b = a[::-1].copy()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = time.perf_counter()
    e = weighted_vertex_error(a, b, v, w)
    seconds = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(len(a), len(v), before / 1024, peak / 1024, seconds, float(e.mean()))
""")


@pytest.mark.slow
def test_the_error_of_a_million_vertex_mandible_stays_under_1_gb():
    proc = subprocess.run([sys.executable, "-c", _PEAK_SCRIPT], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    frames, vertices, before_mb, peak_mb, seconds, mean = proc.stdout.split()
    print(f"{vertices} vertices x {frames} frames: peak RSS {float(peak_mb):.0f} MB "
          f"(before the error {float(before_mb):.0f} MB), {float(seconds):.1f} s")
    assert int(frames) == 3000 and int(vertices) == 1_000_000 and np.isfinite(float(mean))
    assert float(peak_mb) < 1024
    assert float(peak_mb) - float(before_mb) < 200  # the error's own temporaries: bounded blocks


def test_report_and_retarget_read_meshes_in_units(meshes, subject_dir):
    from usdjaw.author.character_meshes import read_character_meshes
    from usdjaw.pipeline.report import _load_measure

    mm, m = meshes
    take, lm = subject_dir / "test_gt.npz", subject_dir / "landmarks.json"
    _, _, expected = _load_measure(take, lm, mm)
    _, _, vertices = _load_measure(take, lm, m, "m")
    np.testing.assert_allclose(vertices, expected, rtol=1e-14, atol=1e-12)
    np.testing.assert_allclose(read_character_meshes(m, "m").mandible.vertices, expected, rtol=1e-14, atol=1e-12)
    with pytest.raises(InputError, match="pass --units m"), warnings.catch_warnings():
        warnings.simplefilter("ignore", UsdjawWarning)
        _load_measure(take, lm, m)
