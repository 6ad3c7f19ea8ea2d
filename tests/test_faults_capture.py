"""The fault suite of ``usdjaw capture``: render, calibrate and track attacked with bad inputs, outputs and signals.

Same approach as ``tests/test_faults.py`` (whose helpers it uses): each case
runs the real command line in a subprocess on a copy of a tiny rendered
session (3 frames and 12 board views at 576x360), after a mutation, and
asserts the exit code, a message naming the file and item, no traceback or
raw library noise, no leftovers, inputs unchanged and no unexpected file.

``python tests/test_faults_capture.py`` prints the count table.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_faults import GARBAGE, Case, _leftovers, _run, _snapshot, attack, edit_json, mkdir, write  # noqa: E402
from test_faults import test_fault as _check_case  # noqa: E402

pytestmark = pytest.mark.slow

FRAMES, VIEWS, SCALE = 3, 12, "0.3"


def _make_base(root: Path) -> Path:
    r = _run(["capture", "render", "--out", ".", "--frames", str(FRAMES), "--calib-views", str(VIEWS), "--scale", SCALE,
              "--quiet"], root)
    assert r.returncode == 0, r.stderr
    return root


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    return _make_base(tmp_path_factory.mktemp("capture_fault_base"))


def cam(key, value, i: int = 0):
    return edit_json("cameras.json", lambda d: d[i].__setitem__(key, value))


def cam_edit(change):
    return edit_json("cameras.json", lambda d: change(d[0]))


def cube(change):
    return edit_json("cubes.json", change)


def _corners(face: str) -> list:
    """The built-in convention's tag corners on a face of the rendered session's 10 mm cubes (8 mm tags)."""
    from usdjaw.capture.rig_layout import face_corners

    return face_corners(face, 10.0, 8.0).tolist()


def corners(i: int, face: str, change):
    """Cube ``i``'s ``face`` given with explicit corners (the convention's), then ``change``d (a list of 4 lists)."""
    def edit(d):
        q = _corners(face)
        change(q)
        d["cubes"][i]["faces"][face] = {"tag": d["cubes"][i]["faces"][face], "corners_mm": q}
    return cube(edit)


def board(key, value):
    return edit_json("board.json", lambda d: d.__setitem__(key, value))


def truncate(name: str, keep: int):
    def apply(d: Path) -> None:
        data = (d / name).read_bytes()
        (d / name).write_bytes(data[:keep])
    return apply


def small_png(name: str):
    def apply(d: Path) -> None:
        import cv2
        import numpy as np
        cv2.imwrite(str(d / name), np.full((40, 60), 128, np.uint8))
    return apply


def replace_by_folder(name: str):
    def apply(d: Path) -> None:
        (d / name).unlink()
        (d / name).mkdir()
    return apply


def remove_tree(name: str):
    return lambda d: shutil.rmtree(d / name)


def scale_matrix(key: str, factor: float):
    def change(c):
        c[key][0][0] *= factor
    return cam_edit(change)


TRACK = ["capture", "track", "images", "--cameras", "cameras.json", "--cubes", "cubes.json", "--neutral", "0",
         "--quiet", "--no-photometric"]
OUT = ["-o", "out.npz"]
OK_NEW = ("out.npz", "out_quality.csv")
CAL = ["capture", "calibrate", "calib", "--board", "board.json", "--quiet"]

CASES = [
    # -- track: where it writes
    Case("track/ok", TRACK + OUT, code=0, new=OK_NEW),
    Case("track/output-no-suffix", TRACK + ["-o", "tracked_corpus"], message=r"tracked_corpus.*\.npz"),
    Case("track/output-upper-NPZ", TRACK + ["-o", "t.NPZ"], code=0, new=("t.NPZ", "t_quality.csv")),
    Case("track/output-txt", TRACK + ["-o", "t.txt"], message=r"t\.txt.*\.npz"),
    Case("track/output-and-log-same", TRACK + ["-o", "x.npz", "--log", "x.npz"], message=r"x\.npz.*twice"),
    Case("track/output-onto-cubes", TRACK + ["-o", "cubes.json", "--force"], message=r"cubes\.json.*input"),
    Case("track/output-onto-cubes-npz", TRACK + ["-o", "cubes.npz", "--cubes", "cubes.npz", "--force"],
         lambda d: shutil.copy(d / "cubes.json", d / "cubes.npz"), message=r"cubes\.npz.*input"),
    Case("track/log-onto-cameras", TRACK + OUT + ["--log", "cameras.json", "--force"], message=r"cameras\.json.*input"),
    Case("track/log-not-csv", TRACK + OUT + ["--log", "q.txt"], message=r"q\.txt.*\.csv"),
    Case("track/output-exists", TRACK + OUT, write("out.npz", b"previous"), message=r"out\.npz.*--force"),
    Case("track/output-is-folder", TRACK + ["-o", "images", "--force"], message=r"images.*folder"),
    Case("track/output-in-a-file", TRACK + ["-o", "cubes.json/out.npz"], message=r"cubes\.json.*not a folder"),
    # -- track: cameras JSON
    Case("track/cameras-K-zero", TRACK + OUT, cam("K", [[0, 0, 0], [0, 0, 0], [0, 0, 0]]),
         message=r"cameras\.json.*camera left_a.*K"),
    Case("track/cameras-negative-focal", TRACK + OUT, scale_matrix("K", -1.0), message=r"cameras\.json.*left_a.*focal"),
    Case("track/cameras-width-zero", TRACK + OUT, cam("width", 0), message=r"cameras\.json.*left_a.*width.*> 0"),
    Case("track/cameras-height-negative", TRACK + OUT, cam("height", -360), message=r"cameras\.json.*left_a.*height"),
    Case("track/cameras-width-string", TRACK + OUT, cam("width", "576"), message=r"cameras\.json.*left_a.*width.*number"),
    Case("track/cameras-width-bool", TRACK + OUT, cam("width", True), message=r"cameras\.json.*left_a.*width"),
    Case("track/cameras-nan-t", TRACK + OUT, cam("t", [float("nan"), 0.0, 300.0]), message=r"cameras\.json.*left_a.*t.*NaN"),
    Case("track/cameras-inf-R", TRACK + OUT, cam_edit(lambda c: c["R"][1].__setitem__(2, float("inf"))),
         message=r"cameras\.json.*left_a.*R"),
    Case("track/cameras-non-rigid", TRACK + OUT, scale_matrix("R", 2.0), message=r"cameras\.json.*left_a.*R.*rotation"),
    Case("track/cameras-t-short", TRACK + OUT, cam("t", [1.0, 2.0]), message=r"cameras\.json.*left_a.*t.*3"),
    Case("track/cameras-K-strings", TRACK + OUT, cam("K", [["960", "0", "287"], [0, 960, 179], [0, 0, 1]]),
         message=r"cameras\.json.*left_a.*K"),
    Case("track/cameras-not-a-list", TRACK + OUT, write("cameras.json", '{"name": "left_a"}'),
         message=r"cameras\.json.*list"),
    Case("track/cameras-garbage", TRACK + OUT, write("cameras.json", GARBAGE), message=r"cameras\.json"),
    Case("track/cameras-folder", TRACK[:4] + ["calib"] + TRACK[5:] + OUT, message=r"calib.*folder"),
    Case("track/cameras-missing", TRACK[:4] + ["nope.json"] + TRACK[5:] + OUT, message=r"nope\.json.*not found"),
    # -- track: cubes JSON
    Case("track/cubes-tag-999", TRACK + OUT, cube(lambda d: d["cubes"][1]["faces"].__setitem__("+z", 999)),
         message=r"cubes\.json.*skull_right.*\+z.*999.*dictionary"),
    Case("track/cubes-duplicate-tag", TRACK + OUT, cube(lambda d: d["cubes"][2]["faces"].__setitem__("-x", 0)),
         message=r"cubes\.json.*tag id is used twice: 0 on"),
    Case("track/cubes-tag-string", TRACK + OUT, cube(lambda d: d["cubes"][0]["faces"].__setitem__("+x", "0")),
         message=r"cubes\.json.*skull_left.*\+x"),
    Case("track/cubes-size-string", TRACK + OUT, cube(lambda d: d.__setitem__("cube_size_mm", "10")),
         message=r"cubes\.json.*cube_size_mm"),
    Case("track/cubes-tag-larger-than-cube", TRACK + OUT, cube(lambda d: d.__setitem__("tag_size_mm", 12)),
         message=r"cubes\.json.*tag_size_mm"),
    Case("track/cubes-faces-list", TRACK + OUT, cube(lambda d: d["cubes"][3].__setitem__("faces", [18, 19])),
         message=r"cubes\.json.*jaw_right.*faces"),
    Case("track/cubes-pose-non-rigid", TRACK + OUT,
         cube(lambda d: d["cubes"][0]["pose_in_bone"][0].__setitem__(0, 3.0)),
         message=r"cubes\.json.*skull_left.*pose_in_bone"),
    # -- track: cubes as built (a face's tag corners, a cube's own size)
    Case("track/cubes-corners-not-planar", TRACK + OUT, corners(0, "+z", lambda q: q[2].__setitem__(2, q[2][2] + 0.3)),
         message=r"cubes\.json: cube skull_left: face \+z: corners_mm are not planar"),
    Case("track/cubes-corners-not-square", TRACK + OUT, corners(0, "+z", lambda q: q[2].__setitem__(0, q[2][0] + 0.4)),
         message=r"cubes\.json: cube skull_left: face \+z: corners_mm are not a square"),
    Case("track/cubes-corners-wrong-shape", TRACK + OUT, corners(0, "+z", lambda q: q.pop()),
         message=r"cubes\.json: cube skull_left: face \+z: corners_mm must be 4x3 numbers, got 3x3"),
    Case("track/cubes-corners-mirrored", TRACK + OUT, corners(0, "+z", lambda q: q.reverse()),
         message=r"cubes\.json: cube skull_left: face \+z: corners_mm go the wrong way round"),
    Case("track/cubes-corners-duplicate-tag", TRACK + OUT,
         cube(lambda d: d["cubes"][3]["faces"].__setitem__("-x", {"tag": 4, "corners_mm": _corners("-x")})),
         message=r"cubes\.json: tag id is used twice: 4 on cube skull_left face \+z and cube jaw_right face -x"),
    Case("track/cubes-size-negative", TRACK + OUT, cube(lambda d: d["cubes"][2].__setitem__("size_mm", -10)),
         message=r"cubes\.json: cube jaw_left: size_mm must be > 0"),
    Case("track/cubes-corners-turned-reported", TRACK + OUT, corners(0, "+z", lambda q: q.extend([q.pop(0), q.pop(0)])),
         code=0, new=OK_NEW, message=r"warning: cube skull_left face \+z \(tag 4\).*turned by 180 deg"),
    Case("track/cubes-dictionary-unknown", TRACK + OUT, cube(lambda d: d.__setitem__("dictionary", "DetectorParameters")),
         message=r"cubes\.json.*dictionary"),
    # -- track: images
    Case("track/images-camera-folder-missing", TRACK + OUT, remove_tree("images/front_a"), code=0, new=OK_NEW,
         message=r"front_a"),
    Case("track/images-corrupt-png", TRACK + OUT, write("images/left_a/000001.png", GARBAGE), code=0, new=OK_NEW,
         message=r"left_a.*unreadable"),
    Case("track/images-truncated-png", TRACK + OUT, truncate("images/right_b/000002.png", 2000), code=0, new=OK_NEW,
         message=r"right_b.*unreadable"),
    Case("track/images-wrong-size", TRACK + OUT, small_png("images/below_a/000001.png"), code=0, new=OK_NEW,
         message=r"below_a.*60x40"),
    Case("track/images-png-is-a-folder", TRACK + OUT, replace_by_folder("images/left_b/000002.png"), code=0,
         new=OK_NEW, message=r"left_b.*folder"),
    Case("track/images-neutral-corrupt", TRACK + OUT,
         lambda d: [write(f"images/{c.name}/000000.png", GARBAGE)(d) for c in (d / "images").iterdir()],
         message=r"(neutral|frame 0)"),
    Case("track/images-is-a-file", ["capture", "track", "cubes.json", *TRACK[3:], *OUT], message=r"cubes\.json.*file"),
    Case("track/images-missing", ["capture", "track", "nope", *TRACK[3:], *OUT], message=r"nope.*not found"),
    Case("track/neutral-missing", TRACK[:8] + ["99"] + TRACK[9:] + OUT, message=r"neutral frame 99"),
    Case("track/workers-zero", TRACK + OUT + ["--workers", "0"], message=r"--workers"),
    # -- calibrate
    Case("calibrate/ok", CAL + ["-o", "cal.json"], code=0, new=("cal.json",)),
    Case("calibrate/corrupt-png", CAL + ["-o", "cal.json"], write("calib/left_a/000003.png", GARBAGE), code=0,
         new=("cal.json",), message=r"left_a, view 3.*unreadable"),
    Case("calibrate/board-zero-squares", CAL + ["-o", "cal.json"], board("squares_x", 0),
         message=r"board\.json.*squares_x"),
    Case("calibrate/board-marker-ge-square", CAL + ["-o", "cal.json"], board("marker_mm", 8.0),
         message=r"board\.json.*marker_mm.*square_mm"),
    Case("calibrate/board-string", CAL + ["-o", "cal.json"], board("square_mm", "8"), message=r"board\.json.*square_mm"),
    Case("calibrate/board-bool", CAL + ["-o", "cal.json"], board("squares_y", True), message=r"board\.json.*squares_y"),
    Case("calibrate/board-nan", CAL + ["-o", "cal.json"], board("marker_mm", float("nan")),
         message=r"board\.json.*marker_mm"),
    Case("calibrate/board-dictionary", CAL + ["-o", "cal.json"], board("dictionary", "DICT_NOPE"),
         message=r"board\.json.*dictionary"),
    Case("calibrate/board-too-many-markers", CAL + ["-o", "cal.json"], board("squares_x", 30),
         message=r"board\.json.*markers"),
    Case("calibrate/board-folder", ["capture", "calibrate", "calib", "--board", "calib", "--quiet", "-o", "cal.json"],
         message=r"calib.*folder"),
    Case("calibrate/output-onto-board", CAL + ["-o", "board.json", "--force"], message=r"board\.json.*input"),
    Case("calibrate/output-onto-truth", CAL + ["--truth", "cameras_truth.json", "-o", "cameras_truth.json", "--force"],
         message=r"cameras_truth\.json.*input"),
    Case("calibrate/output-txt", CAL + ["-o", "cal.txt"], message=r"cal\.txt.*\.json"),
    Case("calibrate/output-exists", CAL + ["-o", "cameras.json"], message=r"cameras\.json.*--force"),
    Case("calibrate/output-is-folder", CAL + ["-o", "calib", "--force"], message=r"calib.*folder"),
    Case("calibrate/images-missing", ["capture", "calibrate", "nope", "--board", "board.json", "-o", "cal.json"],
         message=r"nope.*not found"),
    # -- render
    Case("render/out-is-a-file", ["capture", "render", "--out", "cameras.json", "--frames", "1", "--calib-views", "0",
                                  "--scale", SCALE, "--quiet"], message=r"cameras\.json.*not a folder"),
    Case("render/outputs-exist", ["capture", "render", "--out", ".", "--frames", "1", "--calib-views", "0", "--scale",
                                  SCALE, "--quiet"], message=r"exists.*--force"),
    Case("render/frames-zero", ["capture", "render", "--out", "r2", "--frames", "0", "--quiet"], message=r"--frames"),
    Case("render/cameras-json-is-a-folder", ["capture", "render", "--out", "r2", "--frames", "1", "--calib-views", "0",
                                             "--scale", SCALE, "--quiet", "--force"], mkdir("r2/cameras.json"),
         message=r"cameras\.json.*folder"),
]


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_capture_fault(case, base, tmp_path):
    _check_case(case, base, tmp_path)  # the assertions of tests/test_faults.py


def test_upper_case_npz_holds_the_poses(base, tmp_path):
    import numpy as np

    work = tmp_path / "work"
    shutil.copytree(base, work, symlinks=True)
    r = _run(TRACK + ["-o", "t.NPZ"], work)
    assert r.returncode == 0, r.stderr
    with np.load(work / "t.NPZ") as data:
        assert data["poses"].shape == (FRAMES, 4, 4)
    assert not [p for p in work.iterdir() if p.name.startswith(".")]


# ---------------------------------------------------------------------- signals and processes
def _long_take(base: Path, work: Path, frames: int = 72) -> None:
    """``work``: cameras and cubes of ``base`` and a take of ``frames`` frames linking to its few images."""
    work.mkdir()
    for name in ("cameras.json", "cubes.json"):
        shutil.copy(base / name, work / name)
    for cam_dir in sorted((base / "images").iterdir()):
        dest = work / "images" / cam_dir.name
        dest.mkdir(parents=True)
        for f in range(frames):
            (dest / f"{f:06d}.png").symlink_to(cam_dir / f"{f % FRAMES:06d}.png")


def _processes(field: int, value: int) -> list[int]:
    """Live (not zombie) processes whose /proc stat field ``field`` (1 = parent pid, 2 = group) is ``value``."""
    found = []
    for entry in filter(str.isdigit, os.listdir("/proc")):
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()  # state, ppid, pgrp, ...
        if fields[0] != "Z" and int(fields[field]) == value:
            found.append(int(entry))
    return found


def _group(pgid: int) -> list[int]:
    return _processes(2, pgid)


def _children(pid: int) -> list[int]:
    return _processes(1, pid)


def _start_track(work: Path):
    """``capture track --workers 2`` with its bar on a pseudo-terminal; returns once a first chunk is done.

    Waiting for the bar to show the first chunk (rather than sleeping) makes sure the pool and its workers
    are running, whatever the load of the machine.
    """
    import fcntl
    import pty
    import struct
    import termios

    cmd = [sys.executable, "-m", "usdjaw.cli.main", "capture", "track", "images", "--cameras", "cameras.json",
           "--cubes", "cubes.json", "--neutral", "0", "-o", "out.npz", "--workers", "2", "--no-photometric"]
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))
    proc = subprocess.Popen(cmd, cwd=work, stdout=subprocess.DEVNULL, stderr=slave, start_new_session=True)
    os.close(slave)
    seen = ""
    deadline = time.monotonic() + 240
    while not re.search(r"\| *(1[2-9]|[2-9]\d)/", seen):  # a chunk of 12 frames is done
        try:
            chunk = os.read(master, 256).decode(errors="replace")
        except OSError:
            chunk = ""
        assert chunk and proc.poll() is None and time.monotonic() < deadline, seen
        seen += chunk
    return proc, master, seen


def _drain(master: int) -> str:
    out = ""
    while True:
        try:
            chunk = os.read(master, 4096).decode(errors="replace")
        except OSError:
            break
        if not chunk:
            break
        out += chunk
    os.close(master)
    return out


def _wait_gone(pgid: int, seconds: float) -> list[int]:
    deadline = time.monotonic() + seconds
    while (left := _group(pgid)) and time.monotonic() < deadline:
        time.sleep(0.05)
    return left


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="finds processes through /proc")
def test_workers_die_with_a_killed_parent(base, tmp_path):
    work = tmp_path / "work"
    _long_take(base, work)
    proc, master, _ = _start_track(work)
    workers = _children(proc.pid)
    assert len(workers) >= 2, workers
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    left = _wait_gone(proc.pid, 5.0)
    _drain(master)
    for pid in left:  # do not leave them running for the rest of the suite
        os.kill(pid, signal.SIGKILL)
    assert not left, f"processes of the killed track still running: {left}"
    assert not (work / "out.npz").exists()


@pytest.mark.parametrize("sig, code, group", [(signal.SIGINT, 130, True), (signal.SIGTERM, 143, True),
                                              (signal.SIGTERM, 143, False), (signal.SIGINT, 130, False)],
                         ids=["sigint-group", "sigterm-group", "sigterm-main", "sigint-main"])
def test_a_signal_mid_track_stops_at_once(base, tmp_path, sig, code, group):
    """Ctrl-C on a terminal (SIGINT to the group), a scheduler's SIGTERM to the group or to the main process."""
    work = tmp_path / "work"
    _long_take(base, work)
    before = _snapshot(work)
    proc, master, seen = _start_track(work)
    (os.killpg if group else os.kill)(proc.pid, sig)
    t = time.perf_counter()
    err = seen + _drain(master)
    assert proc.wait(timeout=60) == code, err
    assert time.perf_counter() - t < 10.0, err  # the workers were stopped, not left to finish
    left = _wait_gone(proc.pid, 5.0)
    assert not left, f"workers still running: {left}"
    assert "interrupted; no output was written" in err, err
    assert "Traceback" not in err and "*** " not in err and "SIGTERM" not in err, err
    assert _snapshot(work) == before and not _leftovers(work)


def test_a_signal_mid_render_leaves_nothing(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "usdjaw.cli.main", "capture", "render", "--out", "r", "--frames",
                             "40", "--calib-views", "40", "--scale", SCALE, "--quiet"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 120
    while not (tmp_path / "r" / "images").exists():  # rendering has begun
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "Traceback" not in err, err
    assert not [p for p in (tmp_path / "r").rglob("*") if p.is_file()], "render left files after SIGTERM"


# ---------------------------------------------------------------------- the count table
def main() -> int:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "base"
        root.mkdir()
        base_dir = _make_base(root)
        counts = dict.fromkeys(("cases", "clear error", "traceback", "leftovers", "input changed", "wrong exit 0"), 0)
        for i, case in enumerate(CASES):
            o = attack(case, base_dir, Path(tmp) / f"case{i}")
            bad = {"traceback": o.traceback, "leftovers": bool(o.leftovers or o.unexpected),
                   "input changed": bool(o.changed), "wrong exit 0": o.wrong_exit_0}
            counts["cases"] += 1
            counts["clear error"] += o.clear
            for key, value in bad.items():
                counts[key] += value
            tail = (o.stderr.strip().splitlines() or [""])[-1][:150]
            print("ok  " if o.clear and not any(bad.values()) else "FAIL", f"{case.id:40} exit {o.code:3}  {tail}",
                  flush=True)
        print("\n| " + " | ".join(counts) + " |\n" + "|---" * len(counts) + "|\n| "
              + " | ".join(str(v) for v in counts.values()) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
