"""The Dask workers' setup for tracking: imported (with ``distributed``) only when a cluster is asked for."""

from __future__ import annotations

import contextlib

from distributed import WorkerPlugin

__all__ = ["TrackWorkerSetup"]


class TrackWorkerSetup(WorkerPlugin):
    """Run on every worker that joins: OpenCV single-threaded, pyceres' SIGTERM handler out of the way.

    The same as the process pool's :func:`~usdjaw.capture.track.runner.init_pool_worker`, less its
    signal handling: Dask's nanny owns the worker process. OpenCV's own threads would only compete
    with the other workers for the cores.
    """

    name = "usdjaw-track-setup"
    idempotent = True

    def setup(self, worker) -> None:
        import cv2

        with contextlib.suppress(ImportError):
            import pyceres  # noqa: F401
        cv2.setNumThreads(1)
