"""The output layer: checked up front, written aside, published together, never clobbering."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from usdjaw.errors import OutputExistsError
from usdjaw.io.atomic import OutputError, atomic_outputs, check_outputs, leftovers, remove_leftovers


def _write(paths, texts, force=False, inputs=()):
    with atomic_outputs(paths, force=force, inputs=inputs) as temps:
        for t, text in zip(temps, texts):
            t.write_text(text)


def test_outputs_appear_together_with_their_suffix(tmp_path):
    seen = []
    with atomic_outputs([tmp_path / "a.usda", tmp_path / "sub" / "b.json"]) as temps:
        seen = [t.suffix for t in temps]
        for t in temps:
            t.write_text("x")
        assert not (tmp_path / "a.usda").exists()
    assert seen == [".usda", ".json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.usda", "sub"]
    assert (tmp_path / "sub" / "b.json").read_text() == "x"


def test_a_file_that_appears_meanwhile_is_not_replaced(tmp_path):
    out = tmp_path / "same.usda"
    with pytest.raises(OutputExistsError, match="another process"):
        with atomic_outputs([out]) as (temp,):
            temp.write_text("second")
            out.write_text("first")  # the other writer finishes first
    assert out.read_text() == "first"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["same.usda"]


def test_a_failed_publish_leaves_every_previous_output_as_it_was(tmp_path):
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    a.write_text("old a")
    b.write_text("old b")
    with pytest.raises(OutputExistsError):
        with atomic_outputs([a, tmp_path / "new.txt", b], force=False):
            pass
    # With --force, b's slot taken by a folder midway: a is restored, the new file removed.
    with pytest.raises(OutputError):
        with atomic_outputs([a, tmp_path / "new.txt", b], force=True) as temps:
            for t in temps:
                t.write_text("new")
            b.unlink()
            b.mkdir()
            (b / "keep").write_text("")
    assert a.read_text() == "old a" and not (tmp_path / "new.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.txt"]


def test_force_replaces_all_outputs(tmp_path):
    a = tmp_path / "a.txt"
    a.write_text("old")
    _write([a], ["new"], force=True)
    assert a.read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_an_error_inside_removes_the_temporaries(tmp_path):
    with pytest.raises(RuntimeError):
        with atomic_outputs([tmp_path / "a.txt"]) as (t,):
            t.write_text("half")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("how", ["same", "symlink", "hardlink"])
def test_an_input_is_never_an_output_even_with_force(tmp_path, how):
    src = tmp_path / "in.csv"
    src.write_text("data")
    out = tmp_path / "out.csv"
    if how == "same":
        out = src
    elif how == "symlink":
        out.symlink_to(src)
    else:
        os.link(src, out)
    with pytest.raises(OutputError, match="is the input"):
        _write([out], ["x"], force=True, inputs=[src, None])
    assert src.read_text() == "data"


def test_bad_output_locations_are_named(tmp_path):
    (tmp_path / "dir").mkdir()
    (tmp_path / "file").write_text("")
    with pytest.raises(OutputError, match="is a folder"):
        check_outputs([tmp_path / "dir"], force=True)
    with pytest.raises(OutputError, match="is a file, not a folder"):
        check_outputs([tmp_path / "file" / "x.usda"], force=True)
    with pytest.raises(OutputError, match="named twice"):
        check_outputs([tmp_path / "x", tmp_path / "." / "x"], force=True)
    dangling = tmp_path / "link.usda"
    dangling.symlink_to(tmp_path / "nowhere")
    with pytest.raises(OutputExistsError):
        check_outputs([dangling], force=False)


def test_leftovers_of_a_killed_run_are_cleaned_by_the_next(tmp_path):
    out = tmp_path / "rig.usda"
    out.write_text("previous")
    script = textwrap.dedent(
        f"""
        import os, pathlib
        from usdjaw.io.atomic import atomic_outputs
        with atomic_outputs([pathlib.Path({str(out)!r})], force=True) as (t,):
            t.write_text("new")
            os.kill(os.getpid(), 9)
        """
    )
    # SIGKILL before the publish: a temporary is left behind.
    assert subprocess.run([sys.executable, "-c", script], timeout=120).returncode == -9
    assert len(leftovers(tmp_path)) == 1 and out.read_text() == "previous"
    _write([out], ["third"], force=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig.usda"] and out.read_text() == "third"
    # A killed --force run that had moved the old output aside: it is put back.
    aside = tmp_path / ".rig.usda.usdjaw-old-999999999-abcd"
    os.rename(out, aside)
    assert remove_leftovers(tmp_path) == [aside]
    assert out.read_text() == "third" and sorted(p.name for p in tmp_path.iterdir()) == ["rig.usda"]


def test_temporaries_of_running_processes_are_left_alone(tmp_path):
    with atomic_outputs([tmp_path / "a.txt"]) as (t,):
        assert leftovers(tmp_path) == []  # ours: this process is alive
        assert t.exists()


def test_clean_command_removes_dead_leftovers_only(tmp_path):
    from usdjaw.cli.clean import main

    (tmp_path / "sub").mkdir()
    dead = tmp_path / "sub" / ".rig.usda.usdjaw-tmp-999999999-abcd1234.usda"
    dead.write_text("half")
    alive = tmp_path / f".a.csv.usdjaw-tmp-{os.getpid()}-abcd1234.csv"
    alive.write_text("being written")
    assert main([str(tmp_path), "--recursive", "--dry-run"]) == 0 and dead.exists()
    assert main([str(tmp_path), "--recursive"]) == 0
    assert not dead.exists() and alive.exists()
    r = subprocess.run([sys.executable, "-m", "usdjaw.cli.main", "clean", str(tmp_path / "nope")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1 and "not a folder" in r.stderr
