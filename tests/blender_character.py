"""Run inside a Blender Python (``bpy``): build a character as an artist would and export it with Blender's USD exporter.

Usage: ``python blender_character.py SPEC.json``, with SPEC
``{"meshes": path.npz, "out": path.usd, "offset": [x, y, z]}``; the npz holds
``skull_vertices``, ``skull_faces``, ``mandible_vertices``, ``mandible_faces``
in usdjaw's skull space (mm, +Y up) and ``condyles`` (2, 3), ``chin`` (3,).

The character is built in Blender's own units and axes (metres, +Z up, facing
-Y): an armature with a ``head`` bone and a ``jaw`` bone parented to it (from
between the condyles towards the chin), the skull skinned to ``head`` and the
mandible to ``jaw`` through vertex groups and Armature modifiers, the whole
placed at ``offset`` (metres) as a standing character's head would be.
Exported with the exporter's defaults (metres, Z up). Run in its own process:
bpy bundles its own USD, which must not meet pxr.
"""

from __future__ import annotations

import json
import sys

import bpy
import numpy as np


def _blender(points_mm: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Skull space (mm; x left, y up, z forward) -> Blender (m; x left, z up, facing -y)."""
    p = np.asarray(points_mm, dtype=np.float64) / 1000.0
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1) + offset


def _mesh(name, vertices, faces, group, armature):
    data = bpy.data.meshes.new(name)
    data.from_pydata([tuple(v) for v in vertices.tolist()], [], [tuple(f) for f in faces.tolist()])
    data.update()
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    obj.vertex_groups.new(name=group).add(list(range(len(vertices))), 1.0, "REPLACE")
    obj.modifiers.new("Armature", "ARMATURE").object = armature
    obj.parent = armature
    return obj


def main(spec_path: str) -> int:
    with open(spec_path) as fh:
        spec = json.load(fh)
    meshes = np.load(spec["meshes"], allow_pickle=False)
    offset = np.asarray(spec["offset"], dtype=np.float64)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    armature = bpy.data.objects.new("Armature", bpy.data.armatures.new("Armature"))
    bpy.context.scene.collection.objects.link(armature)
    bpy.context.view_layer.objects.active = armature
    bpy.ops.object.mode_set(mode="EDIT")
    bones = armature.data.edit_bones
    centre = _blender(meshes["condyles"].mean(axis=0), offset)
    head = bones.new("head")
    head.head = tuple(centre + (0.0, 0.0, -0.05))
    head.tail = tuple(centre + (0.0, 0.0, 0.12))
    jaw = bones.new("jaw")
    jaw.head = tuple(centre)
    jaw.tail = tuple(_blender(meshes["chin"], offset))
    jaw.parent = head
    bpy.ops.object.mode_set(mode="OBJECT")
    _mesh("Skull", _blender(meshes["skull_vertices"], offset), meshes["skull_faces"], "head", armature)
    _mesh("Mandible", _blender(meshes["mandible_vertices"], offset), meshes["mandible_faces"], "jaw", armature)
    result = bpy.ops.wm.usd_export(filepath=spec["out"])
    if "FINISHED" not in result:
        print(f"usd_export returned {result}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
