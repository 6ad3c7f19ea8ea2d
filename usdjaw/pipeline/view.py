"""The viewer as library functions: what ``usdjaw view`` does.

:func:`open_viewer` reads a rig (and optionally a take) and starts a
:class:`usdjaw.view.app.JawViewer`; :func:`screenshot_file` renders one view
in headless Chromium and writes it as a PNG. Both need the ``view`` extra.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from usdjaw.errors import InputError
from usdjaw.io.atomic import USD_SUFFIXES, atomic_outputs, check_outputs

__all__ = ["open_viewer", "screenshot_file", "parse_sliders"]


def parse_sliders(text: str) -> np.ndarray:
    """``"sx,sy,sz"`` -> (3,) floats in [0, 1].

    Raises
    ------
    InputError
    """
    try:
        values = np.array([float(v) for v in text.split(",")], dtype=np.float64)
    except ValueError:
        raise InputError(f"--sliders must be three numbers sx,sy,sz; got {text!r}") from None
    if values.shape != (3,) or not np.isfinite(values).all() or values.min() < 0 or values.max() > 1:
        raise InputError(f"--sliders must be three numbers in [0, 1], sx,sy,sz; got {text!r}")
    return values


def _viewer_imports():
    try:
        import viser  # noqa: F401
    except ImportError:
        raise InputError('usdjaw view needs viser: pip install "usdjaw[view]"') from None
    from usdjaw.view import app, keys, scene, takes

    return app, keys, scene, takes


def open_viewer(rig_path: Path, *, anim: Path | None = None, take: Path | None = None, keys: Path | None = None,
                compare: Path | None = None, prim: str | None = None, host: str = "127.0.0.1", port: int = 8080,
                force: bool = False, prepare: bool = True):
    """Start a viewer of the rig in ``rig_path``; returns the running :class:`~usdjaw.view.app.JawViewer`.

    Parameters
    ----------
    rig_path : Path
        Character asset (or a layer over one) with a JawRig.
    anim : Path, optional
        Animation layer baked over this rig (``usdjaw bake``), for the timeline.
    take : Path, optional
        Ground-truth take ``.npz`` of the rig's subject: timeline and error heat map.
    keys : Path, optional
        Where "set key" writes slider curves (``.usda``).
    compare : Path, optional
        ``fit.json`` (or its folder) of a traditional rig fitted on the same corpus, drawn beside.
    prim : str, optional
    host, port : where to serve (port 0: any free port)
    force : bool
        Let "set key" replace an existing ``keys`` file without asking.
    prepare : bool
        Build the envelope's inside/outside grid in the background.

    Raises
    ------
    InputError
        A layer without a JawRig, a take or animation for another rig, a port in use, viser missing.
    """
    app, key_module, scene_module, takes = _viewer_imports()
    if anim is not None and take is not None:
        raise InputError("give --anim or --take, not both")
    if keys is not None:
        check_outputs([keys], True, inputs=[rig_path, anim, take], suffixes=USD_SUFFIXES)
    if port:
        app.check_port(host, port)  # before the reading, which takes a few seconds
    scene = scene_module.load_scene(rig_path, prim)
    played = None
    if anim is not None:
        played = takes.load_animation(anim, scene)
    elif take is not None:
        played = takes.load_truth_take(take, scene)
    traditional = None
    if compare is not None:
        from usdjaw.view.compare import load_traditional

        traditional = load_traditional(compare, scene)
    writer = None
    if keys is not None:
        writer = key_module.KeyWriter(keys, rig_path, scene.prim_path, fps=played.fps if played else 24.0, force=force)
    return app.JawViewer(scene, played, writer, host=host, port=port, compare=traditional, prepare=prepare)


def screenshot_file(rig_path: Path, output: Path, *, sliders: np.ndarray | None = None, prim: str | None = None,
                    host: str = "127.0.0.1", force: bool = False) -> Path:
    """Render one view of the rig (at ``sliders``, else neutral) in headless Chromium; write ``output`` (PNG).

    Raises
    ------
    InputError, OutputExistsError
    """
    from usdjaw.view.browser import chromium_path, screenshot

    check_outputs([output], force, inputs=[rig_path], suffixes=(".png",))
    chromium_path()  # fail before the reading when there is no browser
    viewer = open_viewer(rig_path, prim=prim, host=host, port=0, prepare=False)
    try:
        if sliders is not None:
            viewer.set_sliders(sliders)
        with atomic_outputs([output], force=force, inputs=[rig_path]) as (temp,):
            screenshot(viewer.url, temp)
    finally:
        viewer.close()
    return Path(output)
