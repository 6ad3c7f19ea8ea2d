"""Attaching a fitted or retargeted rig to a character made elsewhere: what ``usdjaw attach`` does.

See ``docs/usd-layout.md#attach-layers``.
"""

from __future__ import annotations

from pathlib import Path

from usdjaw.io.atomic import USD_SUFFIXES, check_outputs

__all__ = ["attach_file"]


def attach_file(rig_path: Path, character: Path, output: Path, *, jaw_joint: str | None = None,
                mandible_prim: str | None = None, skull_prim: str | None = None, time: float | None = None,
                align: str = "auto", prim: str | None = None, force: bool = False):
    """Write ``output``, a layer over ``character`` whose JawRig (read from ``rig_path``) drives its jaw.

    Parameters
    ----------
    rig_path : Path
        Layer with the JawRig (a usdjaw character, fitted or retargeted).
    character : Path
        The character asset (USD); only read.
    output : Path
    jaw_joint, mandible_prim, skull_prim : str, optional
        See :func:`usdjaw.author.attach.attach_rig`.
    time : float, optional
        Placement time of unskinned meshes (default: the asset's start time).
    align : {"auto", "mandible", "none"}
    prim : str, optional
        The JawRig's prim path when ``rig_path`` holds several.
    force : bool

    Returns
    -------
    usdjaw.author.attach.Attachment
    """
    check_outputs([output], force, inputs=[rig_path, character], suffixes=USD_SUFFIXES)
    from usdjaw.author.attach import attach_rig, rig_mandible_points
    from usdjaw.author.rig_files import open_rig
    from usdjaw.author.rig_prim import read_jaw_rig

    stage, rig_prim, _ = open_rig(rig_path, prim)
    data = read_jaw_rig(rig_prim)
    mandible = rig_mandible_points(stage, rig_prim, str(rig_path)) if align != "none" else None
    return attach_rig(data, mandible, character, output, jaw_joint=jaw_joint, mandible_prim=mandible_prim,
                      skull_prim=skull_prim, time=time, align=align, force=force)
