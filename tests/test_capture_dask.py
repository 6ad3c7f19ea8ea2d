"""Tracking on dask.distributed: a LocalCluster of 2 worker processes, a killed worker, resumed and stale chunks.

Every run is held to the bytes of the single-process run: the corpus and the
quality log that ``write_track_outputs`` writes.
"""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

import capture_fixtures as cf
from usdjaw.capture.rig_layout import load_cameras, load_cubes
from usdjaw.capture.track import TrackOptions, track, write_track_outputs
from usdjaw.capture.track.chunks import MANIFEST, assemble_chunks
from usdjaw.errors import CaptureError
from usdjaw.progress import Progress

distributed = pytest.importorskip("distributed")
psutil = pytest.importorskip("psutil")

#: One frame per chunk: six chunks over the two workers, so one is always mid-chunk when a worker is killed.
OPTIONS = TrackOptions(chunk_frames=1)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    paths = cf.render_moving(tmp_path_factory.mktemp("dask_session"))
    return paths, load_cameras(paths["cameras"]), load_cubes(paths["cubes"])


def _bytes(result, layout, out):
    corpus, log = out / "corpus.npz", out / "corpus_quality.csv"
    out.mkdir(parents=True, exist_ok=True)
    write_track_outputs(result, layout, corpus, log)
    return corpus.read_bytes(), log.read_bytes()


@pytest.fixture(scope="module")
def reference(session, tmp_path_factory):
    paths, cams, layout = session
    res = track(paths["images"], cams, layout, 0, options=OPTIONS, workers=1)
    return _bytes(res, layout, tmp_path_factory.mktemp("reference"))


@pytest.fixture(scope="module")
def cluster():
    """Two worker processes (one thread each), started and stopped here; none of them may outlive it."""
    from usdjaw.capture.track.dask_runner import DaskExecutor
    from usdjaw.capture.track.dask_worker import TrackWorkerSetup

    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  scheduler_kwargs={"dashboard_address": ":0"}, silence_logs=50) as lc, \
            distributed.Client(lc) as client:
        client.register_plugin(TrackWorkerSetup())
        spawned = set()

        def processes():
            """The worker processes now (each started by its nanny, which lives in this process)."""
            pids = set(client.run(os.getpid).values())
            assert all(psutil.Process(p).ppid() == os.getpid() for p in pids)
            spawned.update(pids)
            return pids

        processes()
        yield client, DaskExecutor(client), processes
        processes()
    deadline = time.monotonic() + 30
    alive = spawned
    while alive and time.monotonic() < deadline:
        alive = {p for p in alive if psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE}
        time.sleep(0.2)
    assert not alive, f"processes left running after the cluster closed: {alive}"


class Record(Progress):
    """Keeps the progress lines; ``on_chunk(n)`` runs after each chunk reported."""

    def __init__(self, on_chunk=None):
        self.lines, self.on_chunk, self.chunks = [], on_chunk, 0

    def on_advance(self, task, n, status):
        self.lines.append(status)
        self.chunks += 1
        if self.on_chunk:
            self.on_chunk(self.chunks)


def test_a_local_cluster_gives_the_single_process_bytes(session, reference, cluster, tmp_path):
    paths, cams, layout = session
    client, executor, _ = cluster
    progress = Record()
    res = track(paths["images"], cams, layout, 0, options=OPTIONS, executor=executor, chunk_dir=tmp_path / "chunks",
                progress=progress)
    assert _bytes(res, layout, tmp_path / "out") == reference
    # Progress: chunks done of the total, and the throughput.
    assert progress.lines[-1].startswith(f"chunk {cf.FRAMES}/{cf.FRAMES}, ") and progress.lines[-1].endswith("frame/s")
    assert len(list((tmp_path / "chunks").glob("chunk-*.npz"))) == cf.FRAMES
    # usdjaw capture assemble's library call joins the folder alone into the same bytes.
    joined, joined_layout = assemble_chunks(tmp_path / "chunks", 0)
    assert _bytes(joined, joined_layout, tmp_path / "assembled") == reference


def test_a_worker_killed_mid_chunk_gets_the_chunk_run_again(session, reference, cluster, tmp_path):
    paths, cams, layout = session
    client, executor, processes = cluster
    before = processes()
    killed = []

    def kill_a_busy_worker(n):
        if killed:
            return
        busy = [w for w, keys in client.processing().items() if keys]
        if busy:
            pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    res = track(paths["images"], cams, layout, 0, options=OPTIONS, executor=executor, progress=Record(kill_a_busy_worker))
    assert killed, "no worker was busy to be killed"
    assert _bytes(res, layout, tmp_path / "out") == reference
    # The nanny started a new worker in its place.
    client.wait_for_workers(2, timeout=60)
    after = processes()
    assert killed[0] in before and killed[0] not in after and len(after) == 2


def test_an_interrupted_run_resumes_and_never_joins_stale_chunks(session, reference, cluster, tmp_path):
    paths, cams, layout = session
    _, executor, _ = cluster
    chunks = tmp_path / "chunks"

    def stop(n):
        if n == 2:
            raise KeyboardInterrupt("stopped by the test")

    with pytest.raises(KeyboardInterrupt):
        track(paths["images"], cams, layout, 0, options=OPTIONS, executor=executor, chunk_dir=chunks,
              progress=Record(stop))
    done = sorted(p.name for p in chunks.glob("chunk-*.npz"))
    assert len(done) == 2 and not [p for p in chunks.iterdir() if "usdjaw-tmp" in p.name]
    with pytest.raises(CaptureError, match=rf"{cf.FRAMES - 2} chunk\(s\) missing .* of {cf.FRAMES}; run usdjaw "
                                           "capture track"):
        assemble_chunks(chunks, 0)

    # A stale chunk (its file from other inputs, with other poses) and a chunk file cut short: both tracked again.
    with np.load(chunks / done[0]) as z:
        arrays = dict(z)
    arrays["key"] = np.array("0" * 64)
    arrays["pose"] = arrays["pose"] + 1.0
    np.savez(chunks / done[0], **arrays)
    (chunks / done[1]).write_bytes((chunks / done[1]).read_bytes()[:300])
    with pytest.raises(CaptureError, match=r"2 stale or unreadable"):
        assemble_chunks(chunks, 0)
    progress = Record()
    res = track(paths["images"], cams, layout, 0, options=OPTIONS, executor=executor, chunk_dir=chunks,
                progress=progress)
    assert not any("resumed" in line for line in progress.lines) and len(progress.lines) == cf.FRAMES
    assert _bytes(res, layout, tmp_path / "out") == reference

    # Interrupted again after 2 new chunks of a fresh folder, then resumed: only the other chunks are tracked.
    fresh = tmp_path / "fresh"
    with pytest.raises(KeyboardInterrupt):
        track(paths["images"], cams, layout, 0, options=OPTIONS, executor=executor, chunk_dir=fresh,
              progress=Record(stop))
    progress = Record()
    res = track(paths["images"], cams, layout, 0, options=OPTIONS, executor=executor, chunk_dir=fresh,
                progress=progress)
    assert progress.lines[0].startswith("chunk 2/6, resumed 2 from") and len(progress.lines) == cf.FRAMES - 2 + 1
    assert _bytes(res, layout, tmp_path / "out2") == reference
    # Changed inputs (an image touched) make that chunk's file stale: tracked again, the manifest rewritten.
    image = paths["images"] / cams[0].name / "000003.png"
    stat = image.stat()
    os.utime(image, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))
    try:
        progress = Record()
        res = track(paths["images"], cams, layout, 0, options=OPTIONS, executor=executor, chunk_dir=fresh,
                    progress=progress)
    finally:
        os.utime(image, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    assert progress.lines[0].startswith(f"chunk {cf.FRAMES - 1}/{cf.FRAMES}, resumed") and len(progress.lines) == 2
    assert _bytes(res, layout, tmp_path / "out3") == reference
    assert (fresh / MANIFEST).is_file()


def test_the_command_line_on_a_local_cluster(session, tmp_path):
    """``usdjaw capture track --dask-workers 2`` and ``usdjaw capture assemble``: the bytes of ``--workers 1``."""
    from usdjaw.cli.capture import main

    paths, _, _ = session
    common = ["track", str(paths["images"]), "--cameras", str(paths["cameras"]), "--cubes", str(paths["cubes"]),
              "--neutral", "0", "--quiet"]
    assert main(common + ["-o", str(tmp_path / "one.npz")]) == 0
    assert main(common + ["-o", str(tmp_path / "dask.npz"), "--dask-workers", "2"]) == 0
    assert (tmp_path / "dask.chunks" / MANIFEST).is_file()
    assert main(["assemble", str(tmp_path / "dask.chunks"), "--neutral", "0", "-o", str(tmp_path / "joined.npz"),
                 "--quiet"]) == 0
    one = (tmp_path / "one.npz").read_bytes(), (tmp_path / "one_quality.csv").read_bytes()
    for name in ("dask", "joined"):
        assert ((tmp_path / f"{name}.npz").read_bytes(), (tmp_path / f"{name}_quality.csv").read_bytes()) == one
    assert main(common + ["-o", str(tmp_path / "x.npz"), "--dask-workers", "2", "--scheduler", "tcp://127.0.0.1:1"]) == 1
    assert main(common + ["-o", str(tmp_path / "x.npz"), "--dask-workers", "2", "--workers", "2"]) == 1
    assert not (tmp_path / "x.npz").exists()
