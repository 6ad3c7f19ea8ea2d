"""Run inside a Blender Python (``bpy``): import a USD file, evaluate one mesh at some frames.

Usage: ``python blender_check.py SPEC.json``, with SPEC
``{"usd": path, "object": name, "frames": [int, ...], "out": path.npz}``.

Writes ``out`` with ``frame_<f>`` (V, 3) world-space vertex positions of the
evaluated object (armature modifier applied) at each frame, in Blender's units
(metres, Z up), plus ``fps`` and ``frame_range`` of the scene after import.
Run in its own process: bpy bundles its own USD, which must not meet pxr.
"""

from __future__ import annotations

import json
import sys

import bpy
import numpy as np


def main(spec_path: str) -> int:
    with open(spec_path) as fh:
        spec = json.load(fh)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    # Default import options: what a user gets from File > Import > USD.
    result = bpy.ops.wm.usd_import(filepath=spec["usd"])
    if "FINISHED" not in result:
        print(f"usd_import returned {result}", file=sys.stderr)
        return 1
    scene = bpy.context.scene
    objects = {obj.name: obj for obj in scene.objects}
    if spec["object"] not in objects:
        print(f"no object {spec['object']!r} after import; objects: {sorted(objects)}", file=sys.stderr)
        return 1
    obj = objects[spec["object"]]
    arrays = {
        "fps": np.array(scene.render.fps / scene.render.fps_base),
        "frame_range": np.array([scene.frame_start, scene.frame_end]),
        "modifiers": np.array([modifier.type for modifier in obj.modifiers]),
    }
    for frame in spec["frames"]:
        scene.frame_set(frame)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        evaluated = obj.evaluated_get(depsgraph)
        mesh = evaluated.to_mesh()
        co = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
        mesh.vertices.foreach_get("co", co)
        world = np.array(evaluated.matrix_world, dtype=np.float64)
        co = co.reshape(-1, 3) @ world[:3, :3].T + world[:3, 3]
        evaluated.to_mesh_clear()
        arrays[f"frame_{frame}"] = co
    np.savez(spec["out"], **arrays)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
