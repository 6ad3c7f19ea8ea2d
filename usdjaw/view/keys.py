""""Set key": the animator's keys as slider curves in a layer over the rig.

The layer sublayers the rig's file (a path relative to itself) and authors
``jaw:controlMode = "sliders"`` and time samples on ``jaw:sx/sy/sz`` of the
JawRig (:func:`usdjaw.author.controls.write_control_curves`), so
``usdjaw bake KEYS.usda --from-controls -o ANIM.usda`` bakes it. Each key
rewrites the whole layer atomically (:mod:`usdjaw.io.atomic`). An existing
file is never replaced unless the viewer was started with ``--force`` or the
user confirmed in the browser; after the first write the file is this
session's, unless it changed on disk since.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

import numpy as np

from usdjaw.errors import OutputExistsError

__all__ = ["KeyWriter"]


class KeyWriter:
    """Collects keys (time -> sliders) and writes them as a curves layer over ``rig_path``.

    Parameters
    ----------
    path : path-like
        The keys layer (``.usda``).
    rig_path : path-like
        The character asset (or a layer over it) that holds the JawRig.
    prim_path : str
        The JawRig prim.
    fps : float
        ``timeCodesPerSecond`` of the layer.
    force : bool
        Replace an existing ``path`` without asking.
    """

    def __init__(self, path: os.PathLike | str, rig_path: os.PathLike | str, prim_path: str, fps: float = 24.0,
                 force: bool = False) -> None:
        from usdjaw.io.atomic import USD_SUFFIXES, check_outputs

        self.path = Path(path)
        self.rig_path = Path(rig_path)
        self.prim_path = prim_path
        self.fps = float(fps)
        self.confirmed = bool(force)
        check_outputs([self.path], True, inputs=[self.rig_path], suffixes=USD_SUFFIXES)
        self.keys: dict[float, np.ndarray] = {}
        self._written: tuple[int, int] | None = None  # (inode, mtime_ns) of our last write
        self._lock = threading.Lock()

    def needs_confirmation(self) -> bool:
        """True when a write would replace a file this session did not write (or that changed since)."""
        if self.confirmed or not self.path.exists():
            return False
        st = self.path.stat()
        return self._written != (st.st_ino, st.st_mtime_ns)

    def set_key(self, time: float, sliders) -> Path:
        """Add (or replace) the key at ``time`` and rewrite the layer.

        Raises
        ------
        OutputExistsError
            When the file exists and neither ``force`` nor a confirmation allows replacing it.
        """
        from pxr import Sdf

        from usdjaw.author.bake import asset_reference
        from usdjaw.author.controls import ControlCurves, write_control_curves
        from usdjaw.author.stage import create_layer, open_stage, write_layer

        with self._lock:
            if self.needs_confirmation():
                raise OutputExistsError(
                    f"{self.path} exists and was not written by this viewer; tick 'overwrite keys file' in the "
                    "browser, start the viewer with --force, or choose another --keys file"
                )
            values = np.clip(np.asarray(sliders, dtype=np.float64).reshape(3), 0.0, 1.0)
            self.keys[float(time)] = values
            times = np.array(sorted(self.keys))
            curves = ControlCurves(times, np.array([self.keys[t] for t in times.tolist()]), "sliders")
            asset = open_stage(self.rig_path)
            layer = create_layer(asset.GetRootLayer().defaultPrim,
                                 f"usdjaw view: {len(times)} slider key(s) over {self.rig_path.name}", self.fps)
            layer.subLayerPaths.append(asset_reference(self.rig_path, self.path))
            layer.startTimeCode, layer.endTimeCode = float(times[0]), float(times[-1])
            with Sdf.ChangeBlock():
                write_control_curves(layer, self.prim_path, curves)
            write_layer(layer, self.path, force=True)
            st = self.path.stat()
            self._written = (st.st_ino, st.st_mtime_ns)
            return self.path
