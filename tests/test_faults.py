"""The fault suite: every command attacked with bad inputs, bad places to write, signals and races.

Each case runs the real ``usdjaw`` command line in a subprocess on a copy of a
small fitted subject, after a mutation of its inputs, and asserts what a TD's
farm job relies on:

- the exit code (1 for a usdjaw error, 128 + signal after a signal);
- a message naming the file or item, and no Python traceback;
- no temporary or half-written file anywhere, and no new output after a failure;
- every input byte-identical (sha256), and every previous output intact.

``python tests/test_faults.py`` prints the count table of the closing note
(cases / clear error / traceback / leftovers / input changed / wrong exit 0).
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow

_TIMEOUT = 300
#: Hidden files usdjaw may leave only while it runs (see usdjaw/io/atomic.py).
#: What a user must never be shown: tracebacks, USD's raw C++ errors, glog traces, import failures.
_NOISE = re.compile(r"Traceback|pxrInternal|Error in '|No module named|^\*\*\* ", re.M)
_TEMP = re.compile(r"usdjaw-(tmp|old)|^\.[^/]*\.[a-z0-9_]{8}(\.\w+)?$|\.tmp$")


# ---------------------------------------------------------------------- the subject all cases start from
def _run(args, cwd, env=None, timeout=_TIMEOUT):
    return subprocess.run([sys.executable, "-m", "usdjaw.cli.main", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout, env=env)


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    return _make_base(tmp_path_factory.mktemp("fault_base"))


def _make_base(root: Path) -> Path:
    """A small subject, its fitted rig, a bake and the curves files."""
    for args in (
        ["synth", "--out", ".", "--frames", "1500", "--seed", "3"],
        ["fit", "corpus.npz", "--landmarks", "landmarks.json", "--mesh", "mandible.obj", "--skull", "skull.obj",
         "-o", "rig.usda", "--out", "fit", "--quiet"],
        ["bake", "rig.usda", "--chin", "chin_track.csv", "-o", "anim.usda"],
    ):
        r = _run(args, root)
        assert r.returncode == 0, r.stderr
    with open(root / "sliders.csv", "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["frame", "sx", "sy", "sz"])
        for f in range(5):
            w.writerow([f, 0.5, f / 4, 0.25])
    return root


def _snapshot(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and not p.is_symlink()}


# ---------------------------------------------------------------------- mutations
def write(name: str, text: str | bytes) -> Callable[[Path], None]:
    def apply(d: Path) -> None:
        p = d / name
        p.parent.mkdir(parents=True, exist_ok=True)
        (p.write_bytes if isinstance(text, bytes) else p.write_text)(text)
    return apply


def edit_json(name: str, change: Callable[[dict], None]) -> Callable[[Path], None]:
    def apply(d: Path) -> None:
        data = json.loads((d / name).read_text())
        change(data)
        (d / name).write_text(json.dumps(data))
    return apply


def edit_text(name: str, pattern: str, repl: str) -> Callable[[Path], None]:
    def apply(d: Path) -> None:
        text = (d / name).read_text()
        new, n = re.subn(pattern, repl, text, count=1, flags=re.M)
        assert n == 1, f"mutation of {name} found no {pattern!r}"
        (d / name).write_text(new)
    return apply


def corpus(change: Callable[[np.ndarray], np.ndarray], name: str = "corpus.npz") -> Callable[[Path], None]:
    def apply(d: Path) -> None:
        with np.load(d / "corpus.npz") as data:
            poses = data["poses"].copy()
        np.savez(d / name, poses=change(poses))
    return apply


def mesh_scaled(factor: float, name: str = "mandible.obj") -> Callable[[Path], None]:
    def apply(d: Path) -> None:
        out = []
        for line in (d / name).read_text().splitlines():
            if line.startswith("v "):
                x, y, z = (float(v) * factor for v in line.split()[1:4])
                line = f"v {x!r} {y!r} {z!r}"
            out.append(line)
        (d / name).write_text("\n".join(out) + "\n")
    return apply


def set_point(key: str, value) -> Callable[[Path], None]:
    return edit_json("landmarks.json", lambda data: data.__setitem__(key, value))


def both(*mutations) -> Callable[[Path], None]:
    def apply(d: Path) -> None:
        for m in mutations:
            m(d)
    return apply


def scale_poses(factor: float):
    def change(p):
        p[:, :3, 3] *= factor
        return p
    return change


def mkdir(name: str) -> Callable[[Path], None]:
    return lambda d: (d / name).mkdir(parents=True, exist_ok=True)


def symlink(name: str, target: str) -> Callable[[Path], None]:
    return lambda d: (d / name).symlink_to(d / target)


# ---------------------------------------------------------------------- the cases
@dataclass
class Case:
    id: str
    args: list[str]
    setup: Callable[[Path], None] | None = None
    code: int = 1
    message: str = ""  # regex the error message must match
    new: tuple[str, ...] = ()  # files that must exist afterwards (the outputs of a success)
    changes: tuple[str, ...] = ()  # existing files the command may rewrite (outputs with --force)
    marks: tuple = field(default=())


FIT = ["fit", "corpus.npz", "--landmarks", "landmarks.json", "--mesh", "mandible.obj", "--quiet"]
POSE_S = ["pose", "rig.usda", "--sliders", "sliders.csv", "-o", "out.csv"]
POSE_C = ["pose", "rig.usda", "--chin", "chin_track.csv", "-o", "out.csv"]
BAKE = ["bake", "rig.usda", "--chin", "chin_track.csv", "-o", "new_anim.usda"]
RETARGET = ["retarget", "rig.usda", "--poses", "extremal_poses.json", "--mode", "reduced", "--quiet"]
GARBAGE = bytes(range(256)) * 8

CASES = [
    # -- corpus
    Case("fit/corpus-missing", [*FIT[:1], "nope.npz", *FIT[2:], "-o", "r.usda"], message=r"nope\.npz.*not found"),
    Case("fit/corpus-is-a-folder", [*FIT[:1], "fit", *FIT[2:], "-o", "r.usda"], message=r"fit.*folder"),
    Case("fit/corpus-garbage", FIT + ["-o", "r.usda"], write("corpus.npz", GARBAGE), message=r"corpus\.npz"),
    Case("fit/corpus-empty", FIT + ["-o", "r.usda"], write("corpus.npz", b""), message=r"corpus\.npz"),
    Case("fit/corpus-nan", FIT + ["-o", "r.usda"], corpus(lambda p: (p.__setitem__((7, 0, 3), np.nan), p)[1]),
         message=r"corpus\.npz.*frame 7"),
    Case("fit/corpus-huge", FIT + ["-o", "r.usda"], corpus(scale_poses(1e12)), message=r"corpus\.npz.*(unit|mm|large)"),
    Case("fit/corpus-in-metres", FIT + ["-o", "r.usda"], corpus(scale_poses(1e-3)),
         message=r"corpus\.npz.*(unit|metre|m\b)"),
    Case("fit/corpus-strings", FIT + ["-o", "r.usda"],
         lambda d: np.savez(d / "corpus.npz", poses=np.array(["a"] * 32).reshape(2, 4, 4)), message=r"corpus\.npz"),
    # -- landmarks
    Case("fit/landmarks-missing", FIT[:2] + ["--landmarks", "nope.json"] + FIT[4:] + ["-o", "r.usda"],
         message=r"nope\.json.*not found"),
    Case("fit/landmarks-folder", FIT[:2] + ["--landmarks", "fit"] + FIT[4:] + ["-o", "r.usda"], message=r"fit.*folder"),
    Case("fit/landmarks-not-json", FIT + ["-o", "r.usda"], write("landmarks.json", "{units: mm"),
         message=r"landmarks\.json.*JSON"),
    Case("fit/landmarks-units-list", FIT + ["-o", "r.usda"], set_point("units", ["mm"]),
         message=r"landmarks\.json.*units"),
    Case("fit/landmarks-bools", FIT + ["-o", "r.usda"], set_point("chin", [True, False, True]),
         message=r"landmarks\.json.*chin"),
    Case("fit/landmarks-underscore-number", FIT + ["-o", "r.usda"], set_point("chin", ["1_0", 2, 3]),
         message=r"landmarks\.json.*chin"),
    Case("fit/landmarks-cm-but-mm", FIT + ["-o", "r.usda"], set_point("units", "cm"),
         message=r"landmarks\.json.*(unit|cm)"),
    Case("fit/landmarks-swapped-condyles", FIT + ["-o", "r.usda"],
         edit_json("landmarks.json", lambda d: d.update(condyle_left=d["condyle_right"],
                                                        condyle_right=d["condyle_left"])),
         message=r"landmarks\.json.*(condyle|mirror|left)"),
    Case("fit/landmarks-far-from-corpus", FIT + ["-o", "r.usda"], set_point("chin", [0.3, -41.5, 400.0]),
         message=r"landmarks\.json"),
    # -- meshes
    Case("fit/mesh-garbage", FIT + ["-o", "r.usda"], write("mandible.obj", GARBAGE), message=r"mandible\.obj"),
    Case("fit/mesh-empty", FIT + ["-o", "r.usda"], write("mandible.obj", ""), message=r"mandible\.obj"),
    Case("fit/mesh-huge-vertex", FIT + ["-o", "r.usda"],
         edit_text("mandible.obj", r"^v .*$", "v 1e300 0 0"), message=r"mandible\.obj.*(vertex|large|finite)"),
    Case("fit/mesh-in-metres", FIT + ["-o", "r.usda"], mesh_scaled(1e-3), message=r"mandible\.obj.*(unit|m\b|size)"),
    Case("fit/mesh-folder", FIT[:4] + ["--mesh", "fit", "--quiet", "-o", "r.usda"], message=r"fit"),
    # -- where the fit writes
    Case("fit/output-txt", FIT + ["-o", "rig.txt"], message=r"rig\.txt.*\.usda"),
    Case("fit/output-usdz", FIT + ["-o", "rig.usdz"], message=r"rig\.usdz"),
    Case("fit/output-exists", FIT + ["-o", "rig.usda"], message=r"rig\.usda.*--force"),
    Case("fit/output-is-corpus", FIT + ["-o", "corpus.npz", "--out", "f2", "--force"], message=r"corpus\.npz"),
    Case("fit/output-onto-mesh", FIT + ["-o", "mandible.obj", "--force"], message=r"mandible\.obj"),
    Case("fit/out-is-a-file", FIT + ["-o", "r.usda", "--out", "landmarks.json"], message=r"landmarks\.json"),
    Case("fit/output-is-folder", FIT + ["-o", "fit", "--force"], message=r"fit.*folder"),
    Case("fit/output-dangling-link", FIT + ["-o", "link.usda"], symlink("link.usda", "nowhere.usda"),
         message=r"link\.usda.*--force"),
    Case("fit/ok", FIT + ["-o", "new/r.usda", "--out", "new/fit"], code=0,
         new=("new/r.usda", "new/fit/fit.json", "new/fit/fit.npz")),
    # -- pose
    Case("pose/ok", POSE_S, code=0, new=("out.csv",)),
    Case("pose/rig-missing", ["pose", "nope.usda", "--sliders", "sliders.csv", "-o", "out.csv"],
         message=r"nope\.usda"),
    Case("pose/rig-garbage", POSE_S, write("rig.usda", GARBAGE), message=r"rig\.usda"),
    Case("pose/rig-not-usd-text", POSE_S, write("rig.usda", "#usda 1.0\n(\n what is this\n"), message=r"rig\.usda"),
    Case("pose/rig-frame-deleted", POSE_S, edit_text("rig.usda", r"^\s*uniform matrix4d jaw:frame = .*$", ""),
         message=r"rig\.usda.*jaw:frame"),
    Case("pose/rig-frame-double", POSE_S,
         edit_text("rig.usda", r"uniform matrix4d jaw:frame = .*$", "uniform double jaw:frame = 1"),
         message=r"rig\.usda.*jaw:frame"),
    Case("pose/rig-tiny-sigma", POSE_S, edit_text("rig.usda", r"(jaw:rbf:sigmas = \[)[0-9.e-]+", r"\g<1>1e-300"),
         message=r"rig\.usda.*sigma"),
    Case("pose/rig-weights-string", POSE_S,
         edit_text("rig.usda", r"uniform double\[\] jaw:rbf:weights = .*$", 'uniform string jaw:rbf:weights = "x"'),
         message=r"rig\.usda.*weights"),
    Case("pose/rig-no-jawrig", POSE_S, write("rig.usda", '#usda 1.0\n\ndef Xform "A"\n{\n}\n'),
         message=r"rig\.usda.*JawRig"),
    Case("pose/prim-missing", POSE_S + ["--prim", "/Nope"], message=r"/Nope"),
    Case("pose/sliders-missing", ["pose", "rig.usda", "--sliders", "nope.csv", "-o", "out.csv"],
         message=r"nope\.csv"),
    Case("pose/sliders-header", POSE_S, write("sliders.csv", "a,b,c\n1,2,3\n"), message=r"sliders\.csv.*header"),
    Case("pose/sliders-underscore", POSE_S, write("sliders.csv", "frame,sx,sy,sz\n0,1_0,0,0\n"),
         message=r"sliders\.csv.*line 2"),
    Case("pose/sliders-nan", POSE_S, write("sliders.csv", "frame,sx,sy,sz\n0,nan,0,0\n"),
         message=r"sliders\.csv.*line 2"),
    Case("pose/sliders-huge", POSE_S, write("sliders.csv", "frame,sx,sy,sz\n0,1e300,0,0\n"), code=0,
         new=("out.csv",)),
    Case("pose/chin-huge", POSE_C, write("chin_track.csv", "frame,x,y,z\n0,1e300,0,0\n"),
         message=r"chin_track\.csv.*line 2"),
    Case("pose/sliders-binary", POSE_S, write("sliders.csv", GARBAGE), message=r"sliders\.csv"),
    Case("pose/output-is-input", ["pose", "rig.usda", "--sliders", "sliders.csv", "-o", "sliders.csv", "--force"],
         message=r"sliders\.csv.*input"),
    Case("pose/output-is-rig", ["pose", "rig.usda", "--sliders", "sliders.csv", "-o", "rig.usda", "--force"],
         message=r"rig\.usda"),
    Case("pose/output-folder-missing-parent-file", ["pose", "rig.usda", "--sliders", "sliders.csv", "-o",
                                                    "landmarks.json/out.csv"], message=r"landmarks\.json"),
    # -- bake
    Case("bake/ok", BAKE, code=0, new=("new_anim.usda",)),
    Case("bake/output-txt", BAKE[:-1] + ["anim.txt"], message=r"anim\.txt.*\.usda"),
    Case("bake/output-is-rig", BAKE[:-1] + ["rig.usda", "--force"], message=r"rig\.usda"),
    Case("bake/output-is-track", BAKE[:-1] + ["chin_track.csv", "--force"], message=r"chin_track\.csv"),
    Case("bake/no-controls", ["bake", "rig.usda", "--from-controls", "-o", "new_anim.usda"],
         message=r"rig\.usda.*(curve|control|time sample)"),
    Case("bake/force-replaces", BAKE[:-1] + ["anim.usda", "--force"], code=0, changes=("anim.usda",)),
    Case("bake/exists", BAKE[:-1] + ["anim.usda"], message=r"anim\.usda.*--force"),
    # -- retarget
    Case("retarget/output-is-rig", RETARGET + ["-o", "rig.usda", "--force"], message=r"rig\.usda"),
    Case("retarget/output-is-poses", RETARGET + ["-o", "extremal_poses.json", "--force"],
         message=r"extremal_poses\.json"),
    Case("retarget/poses-garbage", RETARGET + ["-o", "new.usda"], write("extremal_poses.json", GARBAGE),
         message=r"extremal_poses\.json"),
    Case("retarget/poses-wrong-types", RETARGET + ["-o", "new.usda"],
         edit_json("extremal_poses.json", lambda d: d.__setitem__("poses", "front")),
         message=r"extremal_poses\.json.*poses"),
    # -- validate
    Case("validate/missing", ["validate", "nope.usda"], message=r"nope\.usda"),
    Case("validate/garbage", ["validate", "rig.usda"], write("rig.usda", GARBAGE), message=r"rig\.usda"),
    Case("validate/folder", ["validate", "fit"], message=r"fit.*folder"),
    Case("validate/frame-deleted", ["validate", "rig.usda"],
         edit_text("rig.usda", r"^\s*uniform matrix4d jaw:frame = .*$", ""), message=r"jaw:frame"),
    Case("validate/tiny-sigma", ["validate", "rig.usda"],
         edit_text("rig.usda", r"(jaw:rbf:sigmas = \[)[0-9.e-]+", r"\g<1>1e-300"), message=r"sigma"),
    Case("validate/meters-per-unit-zero", ["validate", "rig.usda"],
         edit_text("rig.usda", r"metersPerUnit = [0-9.e-]+", "metersPerUnit = 0"), message=r"metersPerUnit"),
    # -- synth
    Case("synth/seed-negative", ["synth", "--out", "s2", "--frames", "600", "--seed", "-1"], message=r"seed"),
    Case("synth/frames-zero", ["synth", "--out", "s2", "--frames", "0"], message=r"frames"),
    Case("synth/out-is-file", ["synth", "--out", "landmarks.json", "--frames", "600"], message=r"landmarks\.json"),
    # -- report
    Case("report/out-is-file", ["report", "corpus.npz", "--landmarks", "landmarks.json", "--mesh", "mandible.obj",
                                "--test", "test_gt.npz", "--out", "landmarks.json", "--quiet"],
         message=r"landmarks\.json"),
]


#: Cases that still fail, being fixed (issue "Reliability"); strict, so a fixed case must leave this list.
KNOWN_FAILING: set[str] = set()


def _leftovers(folder: Path) -> list[str]:
    return [str(p.relative_to(folder)) for p in folder.rglob("*") if _TEMP.search(p.name)]


@dataclass
class Outcome:
    case: Case
    code: int
    stderr: str
    traceback: bool
    clear: bool
    leftovers: list[str]
    changed: list[str]
    unexpected: list[str]

    @property
    def wrong_exit_0(self) -> bool:
        return self.code == 0 and self.case.code != 0


def attack(case: Case, base: Path, work: Path) -> Outcome:
    shutil.copytree(base, work, symlinks=True)
    if case.setup:
        case.setup(work)
    before = _snapshot(work)
    r = _run(case.args, work)
    after = _snapshot(work)
    changed = [k for k, v in before.items() if after.get(k) != v and k not in case.changes]
    created = sorted(set(after) - set(before))
    unexpected = [c for c in created if c not in case.new]
    missing = [n for n in case.new if n not in after]
    clear = r.returncode == case.code and not missing and (
        not case.message or re.search(case.message, r.stderr + r.stdout, re.S | re.I) is not None)
    return Outcome(case, r.returncode, r.stderr, _NOISE.search(r.stderr) is not None, clear, _leftovers(work), changed,
                   unexpected)


@pytest.mark.parametrize("case", [
    pytest.param(c, marks=pytest.mark.xfail(strict=True, reason="not fixed yet")) if c.id in KNOWN_FAILING else c
    for c in CASES], ids=[c.id for c in CASES])
def test_fault(case, base, tmp_path):
    out = attack(case, base, tmp_path / "work")
    detail = f"{case.id}: exit {out.code}\n{out.stderr[-3000:]}"
    assert not out.traceback, f"traceback or raw library error; {detail}"
    assert out.code == case.code, detail
    assert out.clear, f"message does not match {case.message!r} or outputs missing; {detail}"
    assert not out.leftovers, f"left behind {out.leftovers}; {detail}"
    assert not out.changed, f"inputs or previous outputs changed: {out.changed}; {detail}"
    assert not out.unexpected, f"unexpected files written: {out.unexpected}; {detail}"
    if case.code != 0:
        assert len(out.stderr.strip().splitlines()) <= 3, f"not a short message; {detail}"


# ---------------------------------------------------------------------- signals, races, full and read-only disks
def _start(args, cwd):
    return subprocess.Popen([sys.executable, "-m", "usdjaw.cli.main", *args], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_a_signal_mid_fit_leaves_nothing(base, tmp_path, sig, code):
    work = tmp_path / "work"
    shutil.copytree(base, work, symlinks=True)
    before = _snapshot(work)
    fit = [a for a in FIT if a != "--quiet"]
    proc = _start(fit + ["-o", "rig.usda", "--out", "fit", "--force"], work)
    # Signal once the fit is under way (its first progress line), not after a guessed delay: on a busy
    # machine a signal during start-up, before the command installs its handlers, kills it by default.
    first = proc.stderr.readline()
    assert first.startswith("usdjaw: "), first
    time.sleep(0.5)
    os.killpg(proc.pid, sig)
    _, err = proc.communicate(timeout=120)
    err = first + err
    assert proc.returncode == code, err
    assert "Traceback" not in err and "*** " not in err, err  # glog's stack trace starts with ***
    assert _snapshot(work) == before and not _leftovers(work)


def test_sigkill_leftovers_are_removed_by_the_next_run(base, tmp_path):
    work = tmp_path / "work"
    shutil.copytree(base, work, symlinks=True)
    script = ("import os, usdjaw.io.atomic as a, pathlib\n"
              "with a.atomic_outputs([pathlib.Path('out.csv')]) as (t,):\n"
              "    t.write_text('half'); os.kill(os.getpid(), 9)\n")
    subprocess.run([sys.executable, "-c", script], cwd=work, timeout=120)
    assert _leftovers(work)
    r = _run(POSE_S, work)
    assert r.returncode == 0, r.stderr
    assert not _leftovers(work) and (work / "out.csv").read_text().startswith("frame,")


def test_two_writers_of_one_output_do_not_both_succeed(base, tmp_path):
    work = tmp_path / "work"
    shutil.copytree(base, work, symlinks=True)
    first = _start(BAKE, work)
    time.sleep(0.5)
    second = _start(["bake", "rig.usda", "--sliders", "sliders.csv", "-o", "new_anim.usda"], work)
    codes = sorted([first.wait(timeout=300), second.wait(timeout=300)])
    assert codes == [0, 1], (first.stderr.read(), second.stderr.read())
    assert not _leftovers(work)


def _mount_tmpfs(where: Path, size: str) -> bool:
    where.mkdir()
    ok = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                        capture_output=True).returncode == 0
    return ok


def _tmpfs(where: Path, size: str):
    """A tmpfs of ``size`` mounted at ``where`` for the test, unmounted after it."""
    if os.geteuid() != 0 or not _mount_tmpfs(where, size):
        pytest.skip("needs root to mount a small tmpfs")
    yield where
    subprocess.run(["umount", "-l", str(where)], check=False)


@pytest.fixture
def small_disk(tmp_path):
    """Less free space than usdjaw asks for before it starts (atomic.MIN_FREE_BYTES)."""
    yield from _tmpfs(tmp_path / "disk", "8k")


def test_a_full_disk_is_a_clear_error(base, tmp_path, small_disk):
    (small_disk / "old.usda").write_text("previous\n")
    before = _snapshot(base)
    r = _run(["bake", str(base / "rig.usda"), "--chin", str(base / "chin_track.csv"), "-o",
              str(small_disk / "anim.usda")], tmp_path)
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert re.search(r"anim\.usda.*(space|full)", r.stderr), r.stderr
    assert sorted(p.name for p in small_disk.iterdir()) == ["old.usda"] and _snapshot(base) == before


@pytest.fixture
def medium_disk(tmp_path):
    """Enough free space to start, not enough for the output."""
    yield from _tmpfs(tmp_path / "disk2", "2m")


def test_a_disk_that_fills_while_writing_is_a_clear_error(base, tmp_path, medium_disk):
    # More than the up-front free-space floor, less than the output needs: the write itself fails.
    sliders = tmp_path / "long.csv"
    sliders.write_text("frame,sx,sy,sz\n" + "".join(f"{f},0.5,{(f % 100) / 100},0.25\n" for f in range(40000)))
    r = _run(["pose", str(base / "rig.usda"), "--sliders", str(sliders), "-o", str(medium_disk / "out.csv")], tmp_path)
    assert r.returncode == 1 and not _NOISE.search(r.stderr), r.stderr
    assert re.search(r"out\.csv.*space", r.stderr), r.stderr
    assert list(medium_disk.iterdir()) == []


def test_a_read_only_folder_is_a_clear_error(base, tmp_path, small_disk):
    subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], check=True)
    r = _run(["pose", str(base / "rig.usda"), "--sliders", str(base / "sliders.csv"), "-o",
              str(small_disk / "out.csv")], tmp_path)
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert re.search(r"out\.csv.*(writ|read-only)", r.stderr), r.stderr


# ---------------------------------------------------------------------- the closing note's table
def main() -> int:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        root = tmp / "base"
        root.mkdir()
        base_dir = _make_base(root)
        rows = []
        for i, case in enumerate(CASES):
            rows.append(attack(case, base_dir, tmp / f"case{i}"))
            o = rows[-1]
            flag = "ok" if o.clear and not (o.traceback or o.leftovers or o.changed or o.unexpected) else "FAIL"
            last = (o.stderr.strip().splitlines() or [""])[-1][:150]
            print(f"{flag:4} {case.id:40} exit {o.code:3}  {last}", flush=True)
        print()
        print("| cases | clear error | traceback | leftovers | input changed | wrong exit 0 |")
        print("|---|---|---|---|---|---|")
        print(f"| {len(rows)} | {sum(o.clear for o in rows)} | {sum(o.traceback for o in rows)} | "
              f"{sum(bool(o.leftovers or o.unexpected) for o in rows)} | {sum(bool(o.changed) for o in rows)} | "
              f"{sum(o.wrong_exit_0 for o in rows)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
