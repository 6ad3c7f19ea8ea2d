"""Retargeting a rig to a new character from a few extremal poses (paper §5.2): what ``usdjaw retarget`` does.

See ``docs/architecture.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from usdjaw.io.atomic import USD_SUFFIXES, check_outputs
from usdjaw.io.mesh import MESH_SUFFIXES
from usdjaw.io.units import check_mesh_size
from usdjaw.io.target_poses import check_poses_on_mesh, load_target_poses
from usdjaw.progress import Progress
from usdjaw.solve.retarget import RETARGET_PRESETS, RetargetResult, RetargetWeights

__all__ = ["RetargetRun", "retarget_weights", "retarget_file"]


@dataclass
class RetargetRun:
    """What :func:`retarget_file` wrote: the character layer ``path`` and the adaptation ``result``."""

    path: Path
    result: RetargetResult

    @property
    def worst_pose_mm(self) -> float:
        """The largest distance (mm) of an input pose from the adapted rig (pose, else chin)."""
        return max((e.get("pose_mm", e["chin_mm"]) for e in self.result.pose_errors.values()), default=0.0)


def retarget_weights(preset: str = "human", **overrides: float | None) -> RetargetWeights:
    """A preset of ``RETARGET_PRESETS`` with the given lambda weights replaced (``None`` keeps the preset's)."""
    base = RETARGET_PRESETS[preset]
    given = {k: v for k, v in overrides.items() if k in vars(base) and v is not None}
    return RetargetWeights(**{**vars(base), **given})


def retarget_file(rig_path: Path, poses_path: Path, output: Path, *, mode: str = "full", preset: str = "human",
                  lambdas: dict[str, float | None] | None = None, character: Path | None = None, units: str = "mm",
                  prim: str | None = None, jaw_joint: str | None = None, mandible_prim: str | None = None,
                  skull_prim: str | None = None, time: float | None = None,
                  pose_frames: dict[str, float] | None = None, force: bool = False,
                  progress: Progress | None = None) -> RetargetRun:
    """Adapt the JawRig in ``rig_path`` to the target poses and write a new character layer.

    Parameters
    ----------
    rig_path : Path
        Reference rig (.usda with a JawRig).
    poses_path : Path
        Target poses JSON (front, back, left, right, down), or a USD layer in which an artist posed the
        character's jaw joint (or mandible) at those poses (:func:`usdjaw.author.dcc_poses.read_dcc_poses`).
    output : Path
        The new character layer (.usda).
    mode : {"full", "reduced"}
    preset : str
        The weights of ``RETARGET_PRESETS``, named in the layer's provenance and comment.
    lambdas : dict, optional
        Weights that replace the preset's (name -> value; None keeps the preset's).
    character : Path, optional
        Target character: a USD asset, which the output layers over by reference (the asset's own jaw
        joint is driven, in its units and up axis; see :func:`usdjaw.author.attach.attach_rig`), or a
        mandible mesh, copied into a usdjaw character; a standalone rig without it.
    units : {"mm", "cm", "m"}
        Units of a mesh file ``character``'s coordinates (``--units``); a USD asset's own units are used.
    prim : str, optional
        The reference JawRig's prim path when ``rig_path`` holds several.
    jaw_joint, mandible_prim, skull_prim, time : optional
        How to find the USD character's jaw joint and meshes, and when it is placed
        (:func:`usdjaw.author.attach.attach_rig`); also how to read USD poses.
    pose_frames : dict, optional
        Pose name -> time code of USD poses (else their ``customData["usdjaw:poseFrames"]``).
    force : bool
    progress : Progress, optional

    Returns
    -------
    RetargetRun
    """
    # Imported here: USD and the solver load only once the request is known to be sound.
    from usdjaw.author.character_meshes import read_character_meshes
    from usdjaw.author.attach import attach_rig
    from usdjaw.author.rig_files import load_rig, rig_data, write_rig_asset
    from usdjaw.solve.retarget import retarget_rig

    check_outputs([output], force, inputs=[rig_path, poses_path, character], suffixes=USD_SUFFIXES)
    weights = retarget_weights(preset, **(lambdas or {}))
    reference = load_rig(rig_path, prim)
    if Path(poses_path).suffix.lower() in USD_SUFFIXES:
        from usdjaw.author.dcc_poses import read_dcc_poses

        target = read_dcc_poses(poses_path, pose_frames, jaw_joint=jaw_joint, mandible_prim=mandible_prim, time=time)
    else:
        target = load_target_poses(poses_path)
    meshes = None
    if character:
        meshes = read_character_meshes(character, units, time, jaw_joint=jaw_joint, mandible_prim=mandible_prim,
                                       skull_prim=skull_prim)
        given_units = units if Path(character).suffix.lower() in MESH_SUFFIXES else "the asset's own"
        check_mesh_size(meshes.mandible.vertices, meshes.mandible.source, given_units, creature=preset == "creature")
        check_poses_on_mesh(target, meshes.mandible.vertices, meshes.mandible.faces, meshes.mandible.source)
    result = retarget_rig(reference, target.poses, landmarks=target.landmarks, mode=mode, weights=weights,
                          progress=progress)
    provenance = {
        "retargeted_from": str(rig_path),
        "poses": str(poses_path),
        "poses_sha256": target.sha256,
        "mode": mode,
        "preset": preset,
        "character": meshes.mandible.source if meshes else "",
        # What the adaptation assumed where the five poses do not determine the target (solve.retarget).
        "assumptions": "; ".join(result.assumptions) or "none",
    }
    over = f" over {meshes.mandible.source}" if meshes else " (standalone rig)"
    comment = (f"usdjaw {result.rig.stats['usdjaw']} jaw rig retargeted from {rig_path} to the poses of "
               f"{poses_path} ({mode} adaptation, {preset} weights){over}")
    if character and Path(character).suffix.lower() not in MESH_SUFFIXES:
        # A USD character is layered over, never copied: the rig is in its skull space already.
        attach_rig(rig_data(result.rig, source=provenance), None, character, output, jaw_joint=jaw_joint,
                   mandible_prim=mandible_prim, skull_prim=skull_prim, time=time, align="none", force=force,
                   comment=comment)
    else:
        write_rig_asset(output, result.rig, meshes.mandible if meshes else None, meshes.skull if meshes else None,
                        source=provenance, force=force, comment=comment)
    return RetargetRun(Path(output), result)
