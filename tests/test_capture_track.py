"""Marker-cube tracking against the renderer's ground truth, and its robustness cases."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

import capture_fixtures as cf
from usdjaw.capture.geometry import pose_difference
from usdjaw.capture.images import read_grey, scan_images
from usdjaw.capture.render import image_path, render_sequence
from usdjaw.capture.rig_layout import load_cameras, load_cubes
from usdjaw.capture.track import Tracker, TrackOptions, assemble, track
from usdjaw.cli.capture import main
from usdjaw.errors import CaptureError
from usdjaw.io.corpus import load_corpus


@pytest.fixture(scope="module")
def moving(tmp_path_factory):
    paths = cf.render_moving(tmp_path_factory.mktemp("moving"))
    cams, layout = load_cameras(paths["cameras"]), load_cubes(paths["cubes"])
    return paths, cams, layout, np.load(paths["truth"])


@pytest.fixture(scope="module")
def tracked(moving):
    paths, cams, layout, _ = moving
    return track(paths["images"], cams, layout, 0)


def test_cube_poses_meet_the_targets(moving, tracked):
    _, _, layout, truth = moving
    for i, cube in enumerate(layout.cubes):
        dt, dr = pose_difference(tracked.cube_poses[cube.name], truth["cube_poses"][:, i])
        assert dt.mean() <= 0.02 and dr.mean() <= 0.02, (cube.name, dt, dr)


def test_jaw_poses_meet_the_target(moving, tracked):
    _, jaw = cf.sequence_poses()
    assert tracked.frames.tolist() == list(range(cf.FRAMES)) and not tracked.left_out
    np.testing.assert_allclose(tracked.jaw[0], np.eye(4), atol=1e-12)  # the neutral frame defines the offsets
    assert cf.jaw_vertex_error(tracked.jaw, jaw[tracked.frames]).mean() <= 0.03
    # The skull is found where it is in the world (the cube file's registration gives skull space).
    skull, _ = cf.sequence_poses()
    dt, dr = pose_difference(tracked.skull, skull)
    assert dt.max() < 0.02 and dr.max() < 0.02


def test_quality_log_is_filled(tracked):
    for r in tracked.results:
        for cube, q in r.cubes.items():
            assert q.tags >= 4 and q.views >= 3, (r.frame, cube)
            assert q.rms_px < 1.0 and q.photo_rms < 10.0, (r.frame, cube, q)


def test_photometric_refinement_lowers_jitter(tmp_path):
    skull, jaw = cf.sequence_poses(frames=5, static=True)
    paths = render_sequence(tmp_path, cf.renderer(), skull, jaw)
    cams, layout = load_cameras(paths["cameras"]), load_cubes(paths["cubes"])
    corners = track(paths["images"], cams, layout, 0, options=TrackOptions(photometric=False))
    refined = track(paths["images"], cams, layout, 0)
    # Frame 0 is the neutral pose; frames 1-4 hold one pose under fresh sensor noise.
    for cube in layout.cubes:
        jitter = [np.linalg.norm(r.cube_poses[cube.name][1:, :3, 3].std(0)) for r in (corners, refined)]
        assert jitter[1] * 2.0 <= jitter[0], (cube.name, jitter)


def _copy(paths, dest):
    shutil.copytree(paths["images"], dest, symlinks=True)
    return dest


def test_robustness_cases(moving, tmp_path):
    paths, cams, layout, truth = moving
    root = _copy(paths, tmp_path / "images")
    r = cf.renderer()
    skull, jaw = cf.sequence_poses()
    bone = {"skull": skull, "jaw": skull @ jaw}
    cube_poses = np.stack([bone[c.bone] @ c.pose_in_bone for c in layout.cubes], 1)
    # Frame 1: a whole camera missing.
    image_path(root, "front_a", 1).unlink()
    # Frame 2: a corrupt image.
    image_path(root, "left_a", 2).write_bytes(b"\x89PNG garbage")
    # Frame 3: tags occluded in some views (a finger over the lower-left cube in three cameras).
    for name in ("front_a", "front_b", "below_a"):
        cam = next(c for c in cams if c.name == name)
        img = cv2.imread(str(image_path(root, name, 3)), cv2.IMREAD_GRAYSCALE)
        c3 = cube_poses[3, 2, :3, 3] @ cam.R.T + cam.t
        u, v = (cam.K @ (c3 / c3[2]))[:2].astype(int)
        cv2.circle(img, (u, v), 45, 40, -1)
        cv2.imwrite(str(image_path(root, name, 3)), img)
    # Frame 4: one skull cube not seen at all (moved far out of every view).
    moved = cube_poses[4].copy()
    moved[1, :3, 3] += 500.0
    for name, img in r.render_cubes(moved, 4).items():
        cv2.imwrite(str(image_path(root, name, 4)), img)
    # Frame 5: no jaw cube seen: the frame must be left out, not invented.
    moved = cube_poses[5].copy()
    moved[2:, :3, 3] += 500.0
    for name, img in r.render_cubes(moved, 5).items():
        cv2.imwrite(str(image_path(root, name, 5)), img)

    res = track(root, cams, layout, 0)
    assert res.frames.tolist() == [0, 1, 2, 3, 4]
    assert res.left_out == {5: "jaw not seen (no cube of the bone tracked)"}
    problems = {r.frame: " ".join(r.problems) for r in res.results}
    assert "camera front_a: missing image" in problems[1]
    assert "camera left_a: unreadable image" in problems[2]
    assert res.results[4].cubes["skull_right"].pose is None
    assert np.isnan(res.cube_poses["skull_right"][4]).all()
    occluded = res.results[3].cubes["jaw_left"]
    assert occluded.views < tracked_views(res, "jaw_left")
    err = cf.jaw_vertex_error(res.jaw, jaw[res.frames])
    assert err.max() <= 0.05, err
    for k, cube in enumerate(layout.cubes):
        seen = ~np.isnan(res.cube_poses[cube.name][:, 0, 0])
        dt, dr = pose_difference(res.cube_poses[cube.name][seen], truth["cube_poses"][seen, k])
        assert dt.max() <= 0.03 and dr.max() <= 0.05, (cube.name, dt, dr)


def tracked_views(res, cube: str) -> int:
    """Most views any frame saw the cube in."""
    return max(r.cubes[cube].views for r in res.results)


def test_a_cube_unseen_at_the_neutral_frame_is_refused(moving, tmp_path):
    paths, cams, layout, _ = moving
    results = track(paths["images"], cams, layout, 0, options=TrackOptions(photometric=False)).results
    results[0].cubes["jaw_right"].pose = None
    with pytest.raises(CaptureError, match="neutral frame 0: cube\\(s\\) jaw_right not seen"):
        assemble(results, layout, 0)
    with pytest.raises(CaptureError, match="neutral frame 99 has no images"):
        track(paths["images"], cams, layout, 99)


def test_cli_track_with_workers(moving, tracked, tmp_path, capsys):
    paths, _, _, _ = moving
    out = tmp_path / "corpus.npz"
    argv = ["track", str(paths["images"]), "--cameras", str(paths["cameras"]), "--cubes", str(paths["cubes"]),
            "--neutral", "0", "-o", str(out), "--workers", "2", "--quiet"]
    assert main(argv) == 0
    assert f"{cf.FRAMES} of {cf.FRAMES} frames tracked" in capsys.readouterr().out
    corpus = load_corpus(out)
    # Two processes give the same poses as one: the chunks do not depend on the worker count.
    np.testing.assert_allclose(corpus.poses, tracked.jaw, atol=1e-9)
    log = (tmp_path / "corpus_quality.csv").read_text().splitlines()
    assert log[0].startswith("frame,status,reason,skull_left_tags")
    assert len(log) == cf.FRAMES + 1 and all(",ok," in line for line in log[1:])


def test_results_do_not_depend_on_the_worker_count(moving, tracked):
    paths, cams, layout, _ = moving
    short = TrackOptions(chunk_frames=2)
    one = track(paths["images"], cams, layout, 0, options=short, workers=1)
    two = track(paths["images"], cams, layout, 0, options=short, workers=2)
    np.testing.assert_array_equal(two.jaw, one.jaw)
    # Another chunking starts some frames afresh: the same poses up to the photometric solve's noise floor.
    assert cf.jaw_vertex_error(one.jaw, tracked.jaw).max() < 0.005
    with pytest.raises(CaptureError, match="chunk_frames"):
        track(paths["images"], cams, layout, 0, options=TrackOptions(chunk_frames=0))


def test_ctrl_c_stops_the_workers_and_writes_nothing(moving, tmp_path):
    """A terminal's Ctrl-C (SIGINT to the process group) during a pooled track: exit 130 at once, no output."""
    import os
    import signal
    import subprocess
    import sys
    import time

    paths, cams, _, _ = moving
    images = tmp_path / "images"
    for cam in cams:  # a long take from the few rendered frames
        for f in range(40 * cf.FRAMES):
            dest = image_path(images, cam.name, f)
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.symlink_to(image_path(paths["images"], cam.name, f % cf.FRAMES).resolve())
    out = tmp_path / "corpus.npz"
    cmd = [sys.executable, "-m", "usdjaw.cli.main", "capture", "track", str(images), "--cameras", str(paths["cameras"]),
           "--cubes", str(paths["cubes"]), "--neutral", "0", "-o", str(out), "--workers", "2"]
    # The CLI draws its bars only on a terminal (usdjaw.cli.terminal): stderr is a pseudo-terminal here.
    import fcntl
    import pty
    import struct
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))  # a width for the bar
    proc = subprocess.Popen(cmd, stderr=slave, start_new_session=True)
    os.close(slave)

    def read(n: int = 1) -> str:
        try:
            return os.read(master, n).decode(errors="replace")
        except OSError:  # EIO: the child has closed the terminal
            return ""

    def read_all(limit_s: float = 60.0) -> str:
        # Until the child closes the terminal, or a deadline: a hung child must fail the test, not hang it.
        import select

        out, deadline = "", time.perf_counter() + limit_s
        while time.perf_counter() < deadline:
            if not select.select([master], [], [], 0.5)[0]:
                if proc.poll() is not None:
                    break
                continue
            chunk = read(4096)
            if not chunk:
                break
            out += chunk
        return out

    seen = ""
    while f"| {TrackOptions().chunk_frames}/" not in seen:  # a first chunk is done: the workers are busy
        seen += read(1)
        assert proc.poll() is None, seen
    os.killpg(proc.pid, signal.SIGINT)
    t = time.perf_counter()
    err = seen + read_all()
    os.close(master)
    assert proc.wait(timeout=60) == 130, err
    assert time.perf_counter() - t < 5.0  # the workers were stopped, not left to finish their chunks
    assert "interrupted; no output was written" in err and "Traceback" not in err and "SIGTERM" not in err
    assert not out.exists() and not (tmp_path / "corpus_quality.csv").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["images"]


def test_motion_blur_is_tracked_or_reported(moving, tmp_path):
    """Jaw cubes sweeping during the exposure: a pose near mid-exposure, or a reported untrusted cube."""
    paths, cams, layout, truth = moving
    root = _copy(paths, tmp_path / "images")
    r = cf.renderer()
    # Frame 2: a 0.6 mm sweep (3 px of smear); frame 3: a 4 mm sweep (20 px), too much to trust.
    for frame, travel in ((2, 0.6), (3, 4.0)):
        poses = truth["cube_poses"][frame]
        sweep = np.repeat(poses[None], 9, 0)
        for k, dy in enumerate(np.linspace(-0.5 * travel, 0.5 * travel, 9)):
            sweep[k, 2:, 1, 3] -= dy  # jaw cubes slide along world -Y (opening)
        for name, img in r.render_cubes(sweep, frame).items():
            cv2.imwrite(str(image_path(root, name, frame)), img)
    res = track(root, cams, layout, 0)
    mild, strong = res.results[2], res.results[3]
    for k, cube in enumerate(layout.cubes[2:], start=2):
        dt, _ = pose_difference(mild.cubes[cube.name].pose, truth["cube_poses"][2, k])
        assert dt < 0.05, (cube.name, dt)
        # The quality log shows it: the photometric residual is above a sharp frame's.
        assert mild.cubes[cube.name].photo_rms > 1.2 * res.results[1].cubes[cube.name].photo_rms
        obs = strong.cubes[cube.name]
        if obs.pose is None:  # tags not found at all, or found but the pose not trusted (and said so)
            assert obs.tags == 0 or f"cube {cube.name}:" in " ".join(strong.problems)
        else:
            assert pose_difference(obs.pose, truth["cube_poses"][3, k])[0] < 0.2
    assert 2 in res.frames
    assert 3 in res.frames or "jaw not seen" in res.left_out[3]


def _frames(paths, cams):
    index = scan_images(paths["images"])
    return [{c.name: read_grey(index[c.name][f])[0] for c in cams} for f in range(cf.FRAMES)]


def _run(tracker, frames):
    return [tracker.track_frame(f, imgs) for f, imgs in enumerate(frames)]


def _assert_same_poses(a, b):
    for ra, rb in zip(a, b):
        assert ra.cubes.keys() == rb.cubes.keys()
        for name, oa in ra.cubes.items():
            ob = rb.cubes[name]
            assert (oa.pose is None) == (ob.pose is None), (ra.frame, name)
            if oa.pose is not None:
                dt, dr = pose_difference(oa.pose, ob.pose)
                # (the angle comes from an arccos: ~1e-6 deg is its resolution near zero)
                assert dt <= 1e-6 and dr <= 1e-4, (ra.frame, name, dt, dr)


def test_roi_detection_gives_the_full_detection_poses(moving):
    """Tags searched only around the previous poses: the same corners, hence the same poses."""
    paths, cams, layout, _ = moving
    frames = _frames(paths, cams)
    roi = Tracker(cams, layout)
    full = Tracker(cams, layout, TrackOptions(roi=False))
    a, b = _run(roi, frames), _run(full, frames)
    _assert_same_poses(a, b)
    # Frame 0 is detected in full, the rest mostly in the regions; the full tracker never uses them.
    assert roi.detect_counts["full"] == len(cams) and roi.detect_counts["roi"] >= len(cams) * (cf.FRAMES - 1) // 2
    assert full.detect_counts == {"full": len(cams) * cf.FRAMES, "roi": 0, "recentred": 0, "fallback": 0}
    # The corners themselves are bit-identical to the detector's own sub-pixel refinement.
    full.reset()
    roi.reset()
    for imgs in frames[:2]:
        fa, fb = roi.detect(imgs), full.detect(imgs)
        assert fa.keys() == fb.keys()
        for k in fa:
            assert [(o[0], o[1]) for o in fa[k]] == [(o[0], o[1]) for o in fb[k]]
            np.testing.assert_array_equal(np.stack([o[2] for o in fa[k]]), np.stack([o[2] for o in fb[k]]))
    assert roi.detect_counts["roi"] > 0
    # After reset (a new chunk) the first frame is detected in full again.
    before = dict(roi.detect_counts)
    roi.reset()
    roi.detect(frames[3])
    assert roi.detect_counts["full"] == before["full"] + len(cams)


def test_roi_detection_falls_back_when_a_cube_jumps(moving):
    """Jaw cubes jumping far out of their regions, and a cube lost then found: full detection steps in."""
    paths, cams, layout, truth = moving
    frames = _frames(paths, cams)[:3]
    r = cf.renderer()
    # Frame 3: the jaw cubes 25 mm down from frame 2 (several cube sizes in the images), out of their regions.
    jumped = truth["cube_poses"][2].copy()
    jumped[2:, 1, 3] -= 25.0
    frames.append(r.render_cubes(jumped, 3))
    # Frame 4: one skull cube gone; frame 5: back where it was (the frame after a loss is detected in full).
    gone = truth["cube_poses"][2].copy()
    gone[1, :3, 3] += 500.0
    frames.append(r.render_cubes(gone, 4))
    frames.append(r.render_cubes(truth["cube_poses"][2], 5))
    roi = Tracker(cams, layout)
    full = Tracker(cams, layout, TrackOptions(roi=False))
    a, b = _run(roi, frames), _run(full, frames)
    _assert_same_poses(a, b)
    assert roi.detect_counts["fallback"] >= 1
    for k, cube in enumerate(layout.cubes):
        assert pose_difference(a[3].cubes[cube.name].pose, jumped[k])[0] < 0.03, cube.name
        assert pose_difference(a[5].cubes[cube.name].pose, truth["cube_poses"][2, k])[0] < 0.03, cube.name
    assert a[4].cubes["skull_right"].pose is None
    # Most views of frame 3 searched again, in regions re-centred on the motion or in the whole image
    # (those where the jump stayed inside the regions need not).
    counts = []
    t = Tracker(cams, layout)
    for f, imgs in enumerate(frames[:4]):
        t.track_frame(f, imgs)
        counts.append(dict(t.detect_counts))
    step = {k: counts[3][k] - counts[2][k] for k in counts[3]}
    assert step["fallback"] + step["recentred"] >= 4 and step["full"] == 0, step
    assert step["recentred"] >= 1 and sum(step.values()) == len(cams), step


def test_analytic_jacobians_match_finite_differences():
    from usdjaw.capture.geometry import (
        object_point_jacobian,
        project_with_camera_jacobian,
        project_with_point_jacobian,
        robustify,
    )

    rng = np.random.default_rng(4)
    cam = np.array([0.1, -0.2, 0.3, 5.0, -3.0, 300.0, 1600, 1610, 480, 300, -0.1, 0.05, 0.001, -0.002, 0.01])
    pts = rng.normal(0, 20, (7, 3))
    uv, d_cam, d_pts = project_with_camera_jacobian(pts, cam, jacobian=True)
    uv2, d_pts2 = project_with_point_jacobian(pts, cam, jacobian=True)
    np.testing.assert_allclose(uv2, uv, atol=1e-9)
    np.testing.assert_allclose(d_pts2, d_pts, atol=1e-9)
    h = 1e-6
    num = np.stack([(project_with_point_jacobian(pts + h * e, cam) - project_with_point_jacobian(pts - h * e, cam)) / (2 * h)
                    for e in np.eye(3)], axis=2)
    np.testing.assert_allclose(d_pts, num, rtol=1e-5, atol=1e-5)
    pose = np.array([0.3, -0.1, 0.2, 1.0, 2.0, 3.0])
    _, d_pose = object_point_jacobian(pose, pts)
    def world(p):
        return object_point_jacobian(p, pts)[0]

    num = np.stack([(world(pose + h * e) - world(pose - h * e)) / (2 * h) for e in np.eye(6)], axis=2)
    np.testing.assert_allclose(d_pose, num, atol=1e-6)
    # The photometric cost's fused chain: image gradients pulled back onto the pose.
    from usdjaw.capture.geometry import project_with_pose_jacobian

    view = project_with_pose_jacobian(pose, pts, cam)
    np.testing.assert_allclose(view.uv, project_with_point_jacobian(world(pose), cam), atol=1e-9)
    grad = np.random.default_rng(5).normal(size=(7, 2))
    num = np.stack([np.einsum("nc,nc->n", grad, project_with_point_jacobian(world(pose + h * e), cam)
                              - project_with_point_jacobian(world(pose - h * e), cam)) / (2 * h) for e in np.eye(6)], axis=1)
    np.testing.assert_allclose(view.pull(grad), num, rtol=1e-5, atol=1e-5)
    # The same over several cameras at once (the tracker's one block per cube).
    from usdjaw.capture.geometry import ViewPoints

    cam2 = cam.copy()
    cam2[:6] = [-0.2, 0.4, 0.1, -8.0, 4.0, 350.0]
    cam2[10:15] = [0.05, -0.02, -0.001, 0.003, 0.0]
    views = ViewPoints(np.stack([cam, cam2]), np.array([0, 0, 0, 1, 1, 1, 1]))
    both = project_with_pose_jacobian(pose, pts, views)
    split = np.r_[project_with_point_jacobian(world(pose)[:3], cam), project_with_point_jacobian(world(pose)[3:], cam2)]
    np.testing.assert_allclose(both.uv, split, atol=1e-9)
    np.testing.assert_allclose(views.project(world(pose)), split, atol=1e-9)
    num = np.stack([(project_with_pose_jacobian(pose + h * e, pts, views).uv - project_with_pose_jacobian(pose - h * e, pts, views).uv)
                    / (2 * h) for e in np.eye(6)], axis=2)
    np.testing.assert_allclose(both.jacobian(), num, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="grouped by camera"):
        ViewPoints(np.stack([cam, cam2]), np.array([0, 1, 0]))
    # Per-point Huber: squared norms follow rho, and the Jacobian is exact (outliers included).
    A = rng.normal(size=(7, 2, 3))
    x = rng.normal(size=3)

    def resid(x):
        return robustify(np.einsum("ndp,p->nd", A, x) * 3.0, None, 1.0)[0]

    e, J = robustify(np.einsum("ndp,p->nd", A, x) * 3.0, 3.0 * A, 1.0)
    s = np.sum((np.einsum("ndp,p->nd", A, x) * 3.0) ** 2, axis=1)
    np.testing.assert_allclose(np.sum(e**2, 1), np.where(s <= 1, s, 2 * np.sqrt(s) - 1), rtol=1e-12)
    assert (s > 1).any() and (s <= 1).any()
    num = np.stack([(resid(x + h * v) - resid(x - h * v)) / (2 * h) for v in np.eye(3)], axis=2)
    np.testing.assert_allclose(J, num, atol=1e-6)


def test_expected_colors_match_a_full_anisotropic_blur():
    """The separable sheared blur equals a 2-D Gaussian filter of the texture (finely sampled reference)."""
    from usdjaw.capture.markers import TEXTURE_PPM, face_texture
    from usdjaw.capture.track.blur import blurred_colors

    layout = cf.renderer().layout
    tag = next(iter(layout.cubes[0].faces.values()))
    fine = face_texture(layout, tag, max(TEXTURE_PPM))
    rng = np.random.default_rng(7)
    face_mm = rng.uniform(0.5, layout.cube_size_mm - 0.5, (3000, 2))

    def reference(cov):  # direct 2-D filter at 48 texels per mm, kernel out to 4 sigma
        ppm = max(TEXTURE_PPM)
        c = cov * ppm**2
        r = int(np.ceil(4.0 * np.sqrt(np.linalg.eigvalsh(c).max())))
        y, x = np.mgrid[-r : r + 1, -r : r + 1].astype(float)
        d = np.stack([x.ravel(), y.ravel()], 1)
        k = np.exp(-0.5 * np.einsum("ni,ij,nj->n", d, np.linalg.inv(c), d)).reshape(2 * r + 1, -1)
        blurred = cv2.filter2D(fine, cv2.CV_32F, (k / k.sum()).astype(np.float32), borderType=cv2.BORDER_REPLICATE)
        m = (face_mm * ppm - 0.5).astype(np.float32).reshape(-1, 1, 2)
        return cv2.remap(blurred, m, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).ravel()

    for angle, (s1, s2) in [(0.0, (0.08, 0.08)), (30.0, (0.15, 0.06)), (-65.0, (0.25, 0.08)), (100.0, (0.12, 0.1))]:
        a = np.radians(angle)
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        cov = R @ np.diag([s1**2, s2**2]) @ R.T
        ppm = max(TEXTURE_PPM)  # the same texture as the reference: only the filter differs
        err = np.abs(blurred_colors(fine, ppm, face_mm, cov) - reference(cov))
        assert err.mean() < 1e-3 and err.max() < 5e-3, (angle, err.mean(), err.max())


def test_bilinear_reads_any_number_of_points():
    from usdjaw.capture.track.blur import bilinear

    rng = np.random.default_rng(3)
    image = rng.random((40, 50)).astype(np.float32)
    pts = rng.uniform(0, [48, 38], (70_001, 2)).astype(np.float32)  # more than cv2.remap's 2^15 per side
    x0, y0 = np.floor(pts).astype(int).T
    fx, fy = (pts - np.floor(pts)).T
    expected = ((1 - fx) * (1 - fy) * image[y0, x0] + fx * (1 - fy) * image[y0, x0 + 1]
                + (1 - fx) * fy * image[y0 + 1, x0] + fx * fy * image[y0 + 1, x0 + 1])
    # cv2.remap interpolates at 1/32 pixel: within that of the exact bilinear value.
    np.testing.assert_allclose(bilinear(image, pts), expected, atol=2.0 / 32)


def test_chunks_run_on_any_executor(moving, tracked):
    """``executor.submit(run_chunk, context, frames)`` is the whole contract: threads give the same poses."""
    from concurrent.futures import ThreadPoolExecutor

    paths, cams, layout, _ = moving
    with ThreadPoolExecutor(2) as executor:
        res = track(paths["images"], cams, layout, 0, executor=executor)
    np.testing.assert_array_equal(res.jaw, tracked.jaw)
