"""The dependency rule, checked in fresh processes: the math and the file formats stand alone.

``usdjaw.solve`` (numpy, scipy, pyceres), ``usdjaw.io`` and the synthetic
subject must not load USD, OpenCV or a terminal UI, even at run time, while
``import usdjaw`` still registers the JawRig schema before the first stage.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

FORBIDDEN = ("pxr", "cv2", "tqdm")


def _loaded_after(code: str) -> dict:
    script = textwrap.dedent(
        f"""
        import json, sys
        {code}
        print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in {FORBIDDEN!r})))
        """
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("module", ["usdjaw", "usdjaw.solve", "usdjaw.solve.transforms", "usdjaw.io",
                                    "usdjaw.capture.synthetic", "usdjaw.progress", "usdjaw.solve.register_face",
                                    "usdjaw.capture.synthetic.skin"])
def test_import_loads_no_usd_opencv_or_terminal_ui(module):
    assert _loaded_after(f"import {module}") == []


def test_fitting_a_rig_loads_no_usd_opencv_or_terminal_ui():
    # Not only the import: running the whole empirical fit stays within the math layer.
    code = textwrap.dedent(
        """
        from usdjaw.capture.synthetic import make_subject
        from usdjaw.solve import fit_empirical_rig, weighted_vertex_error
        s = make_subject("human_a", frames=600, seed=1)
        rig = fit_empirical_rig(s.corpus.poses, s.landmarks, n_centers=24)
        rig.pose_from_sliders([[0.5, 0.5, 0.5]])
        """
    )
    assert _loaded_after(code.replace("\n", "\n        ")) == []


def test_lazy_exports_resolve_to_their_modules():
    import usdjaw.solve as solve
    from usdjaw.solve.empirical import EmpiricalJawRig
    from usdjaw.solve.transforms import transform_points

    assert solve.EmpiricalJawRig is EmpiricalJawRig and solve.transform_points is transform_points
    assert set(solve.__all__) <= set(dir(solve))
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        solve.nope  # noqa: B018


def test_importing_usdjaw_first_registers_the_schema_when_usd_loads():
    script = textwrap.dedent(
        """
        import sys
        import usdjaw
        assert "pxr" not in sys.modules
        from pxr import Usd
        from usdjaw.schema import is_schema_registered
        stage = Usd.Stage.CreateInMemory()
        prim = stage.DefinePrim("/Rig", "JawRig")
        print(is_schema_registered(), bool(prim.GetPrimDefinition().GetAttributeDefinition("jaw:sx")))
        """
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["True", "True"]


def test_usd_imported_before_usdjaw_still_registers_if_no_stage_exists():
    script = "from pxr import Usd\nimport usdjaw\nfrom usdjaw.schema import is_schema_registered\nprint(is_schema_registered())"
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "True"


def test_only_the_viewer_loads_its_gui_toolkit():
    # usdjaw.view (viser, Playwright) is an optional extra: the rest of usdjaw, the CLI included, and the
    # viewer's pipeline module and command until they run, load neither.
    script = textwrap.dedent(
        """
        import json, sys
        import usdjaw, usdjaw.author, usdjaw.pipeline.bake, usdjaw.pipeline.view, usdjaw.cli.main, usdjaw.cli.view
        print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in ("viser", "playwright")
                                or m.startswith("usdjaw.view"))))
        """
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout.strip().splitlines()[-1]) == []


def test_tracking_loads_dask_only_when_asked():
    """The tracker, its chunk folder, the capture command and even the Dask glue module load no distributed."""
    code = textwrap.dedent(
        """
        import usdjaw.capture.track, usdjaw.capture.track.chunks, usdjaw.capture.track.dask_runner, usdjaw.cli.capture
        import usdjaw.cli.main
        print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in ("distributed", "dask"))))
        """
    )
    result = subprocess.run([sys.executable, "-c", "import json, sys\n" + code], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout.strip().splitlines()[-1]) == []
