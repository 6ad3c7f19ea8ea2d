"""A whole take: frames tracked in chunks on any ``concurrent.futures.Executor``, then the bones assembled.

A chunk is :func:`run_chunk` with two picklable arguments, a
:class:`TrackContext` (cameras, cube layout, options, image paths) and the
chunk's frame numbers, and it returns a list of :class:`FrameResult` (numpy
arrays and builtins): ``executor.submit(run_chunk, context, frames)`` is all
an executor has to do, in this process, a process pool or a cluster. Each
worker builds its :class:`Tracker` once per context (cached by
``TrackContext.key``), not once per chunk.

Frames are chunked by ``TrackOptions.chunk_frames`` whatever the number of
workers, and every chunk starts afresh, so the poses do not depend on the
executor or the worker count.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
import uuid
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from usdjaw.capture.images import read_grey, scan_images
from usdjaw.capture.rig_layout import Camera, CubeLayout
from usdjaw.capture.track.options import TrackOptions
from usdjaw.capture.track.results import FrameResult, TrackResult, assemble
from usdjaw.capture.track.tracker import Tracker
from usdjaw.errors import CaptureError
from usdjaw.progress import Progress, as_progress

__all__ = ["TrackContext", "init_pool_worker", "read_frame", "run_chunk", "track"]


@dataclass
class TrackContext:
    """Everything a worker needs to track chunks of one take; sent with every chunk.

    Attributes
    ----------
    cameras : list of Camera
    layout : CubeLayout
    options : TrackOptions
    index : dict of camera name -> dict of frame -> path
        The take's images (``usdjaw.capture.images.scan_images``).
    key : str
        Identifies the take: a worker reuses its tracker for chunks of the same key.
    """

    cameras: list[Camera]
    layout: CubeLayout
    options: TrackOptions
    index: dict[str, dict[int, str]]
    key: str = field(default_factory=lambda: uuid.uuid4().hex)


#: Per thread, the tracker of the context it last ran: building one (textures, sample grids, detectors)
#: costs about as much as tracking a frame. One per thread, since a tracker carries one chunk's state
#: (an executor may run chunks in threads), and only the last, so a long-lived worker holds no stale take.
_CACHE = threading.local()


def _tracker_for(context: TrackContext) -> Tracker:
    key, tracker = getattr(_CACHE, "entry", (None, None))
    if key != context.key:
        tracker = Tracker(context.cameras, context.layout, context.options)
        _CACHE.entry = (context.key, tracker)
    return tracker


def read_frame(cameras: list[Camera], index: dict, frame: int) -> tuple[dict[str, np.ndarray | None], list[str]]:
    """A frame's images by camera name (None where missing, unreadable or of the wrong size) and the problems."""
    images, problems = {}, []
    for cam in cameras:
        img, problem = read_grey(index.get(cam.name, {}).get(frame))
        if problem is not None:
            problems.append(f"camera {cam.name}: {problem}")
        elif img.shape != (cam.height, cam.width):
            problems.append(f"camera {cam.name}: image is {img.shape[1]}x{img.shape[0]}, "
                            f"calibrated {cam.width}x{cam.height}; view skipped")
            img = None
        images[cam.name] = img
    return images, problems


def run_chunk(context: TrackContext, frames: list[int]) -> list[FrameResult]:
    """Track consecutive ``frames`` of a take from a fresh start (one executor task).

    Parameters
    ----------
    context : TrackContext
    frames : list of int
        Consecutive frame numbers.

    Returns
    -------
    results : list of FrameResult
        One per frame, in order.
    """
    tracker = _tracker_for(context)
    tracker.reset()  # chunks reach a worker in any order
    out = []
    # The next frame's PNGs are decoded while this one is tracked (OpenCV releases the GIL): decoding
    # costs about as much as tracking.
    with ThreadPoolExecutor(1) as reader:
        pending = reader.submit(read_frame, tracker.cameras, context.index, frames[0])
        for i, f in enumerate(frames):
            images, problems = pending.result()
            if i + 1 < len(frames):
                pending = reader.submit(read_frame, tracker.cameras, context.index, frames[i + 1])
            out.append(tracker.track_frame(f, images, problems))
    return out


def init_pool_worker() -> None:
    """Initializer of the default process pool's workers: signals and OpenCV threads."""
    import cv2

    # A terminal's Ctrl-C reaches the whole process group: the parent alone handles it, and ends the
    # workers with SIGTERM, which pyceres' glog would otherwise answer with a stack trace on stderr.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    # The processes share the cores; OpenCV's own threads would only compete with them. (Not done in
    # process with one worker: that would leave the caller's OpenCV single-threaded.)
    cv2.setNumThreads(1)


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """End a pool's workers now: a Ctrl-C or an error must not wait for the chunks still queued."""
    if hasattr(pool, "terminate_workers"):  # Python >= 3.14
        pool.terminate_workers()
        return
    # Before 3.14 only the executor's private process table reaches them; the executor then finds its
    # pool broken and fails the queued chunks.
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        proc.terminate()


def _collect(futures: list[Future], task) -> list[FrameResult]:
    results: list[FrameResult] = []
    for future in futures:
        res = future.result()
        results.extend(res)
        task.advance(len(res))
    return results


def track(
    images: os.PathLike | str,
    cameras: list[Camera],
    layout: CubeLayout,
    neutral: int,
    *,
    options: TrackOptions | None = None,
    workers: int = 1,
    executor: Executor | None = None,
    progress: Progress | None = None,
) -> TrackResult:
    """Track every frame of an image folder and derive the jaw poses.

    Parameters
    ----------
    images : path
        ``DIR/<camera>/<frame:06d>.png``.
    cameras : list of Camera
    layout : CubeLayout
    neutral : int
        A frame with the teeth together (J = I), where every cube is seen.
    options : TrackOptions, optional
    workers : int
        Processes of the default executor, when ``executor`` is None: one
        runs the chunks in this process; more run them in a process pool
        (spawned; workers ignore SIGINT, die quietly on SIGTERM and run
        OpenCV single-threaded) that a Ctrl-C or an error ends at once.
        Frames are tracked in chunks of ``options.chunk_frames`` contiguous
        frames, each from a fresh start (``Tracker.reset``), whatever the
        number of workers: within a chunk every frame starts from the
        previous one (detection regions, corner and photometric start,
        expected colors), so the poses depend on the chunking, which
        therefore does not depend on ``workers``.
    executor : concurrent.futures.Executor, optional
        Runs the chunks instead (``submit(run_chunk, context, frames)``);
        the caller owns it. On an error or interrupt the chunks not started
        are cancelled.
    progress : Progress, optional
        Told of the frames tracked (task ``track``); a cancel stops the run as a Ctrl-C does.

    Returns
    -------
    TrackResult

    Raises
    ------
    CaptureError
        No image of a calibrated camera, or a cube not seen at the neutral frame.
    """
    index = scan_images(images)
    unknown = sorted(set(index) - {c.name for c in cameras})
    if not any(index.get(c.name) for c in cameras):
        raise CaptureError(f"{images}: no images for any calibrated camera ({', '.join(c.name for c in cameras)})")
    all_frames = sorted({f for c in cameras for f in index.get(c.name, {})})
    if neutral not in all_frames:
        raise CaptureError(f"{images}: neutral frame {neutral} has no images; pass --neutral with a frame in "
                           f"{all_frames[0]}..{all_frames[-1]}")
    options = options or TrackOptions()
    if options.chunk_frames < 1:
        raise CaptureError(f"TrackOptions.chunk_frames must be >= 1, got {options.chunk_frames}")
    workers = max(1, min(int(workers), len(all_frames)))
    n = options.chunk_frames
    chunks = [all_frames[i : i + n] for i in range(0, len(all_frames), n)]
    context = TrackContext(cameras, layout, options, index)
    with as_progress(progress).task("track", total=len(all_frames), unit="frame") as task:
        if executor is not None:
            futures = [executor.submit(run_chunk, context, c) for c in chunks]
            try:
                results = _collect(futures, task)
            except BaseException:
                for future in futures:
                    future.cancel()
                raise
        elif workers == 1:
            results = []
            try:
                for c in chunks:
                    results.extend(run_chunk(context, c))
                    task.advance(len(c))
            finally:
                _CACHE.entry = (None, None)  # the caller's thread keeps no tracker
        else:
            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"),
                                     initializer=init_pool_worker) as pool:
                # Futures of our own rather than pool.map: map cancels the rest on an exception, which races
                # with the executor failing them once the workers are stopped (InvalidStateError on 3.11).
                futures = [pool.submit(run_chunk, context, c) for c in chunks]
                try:
                    results = _collect(futures, task)
                except BaseException:
                    _stop_workers(pool)
                    raise
    out = assemble(results, layout, neutral)
    if unknown:
        out.notes.append(f"{images}: image folders without a calibrated camera ignored: {', '.join(unknown)}")
    return out
