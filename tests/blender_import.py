"""Import a USD file with Blender's own importer and dump what a Blender user would get, as JSON.

Run by ``tests/test_blender.py`` under a Python that has ``bpy`` (PyPI, about 1 GB, so not a CI
dependency) and nothing of seqprior (Blender bundles its own OpenUSD; usd-core's in the same process
could clash). usage: python blender_import.py FILE.usd|FILE.bvh POINTS.json OUT.json
POINTS.json: {"points": [[x, y, z], ...] in the file's Y-up world, "width": W, "height": H}, projected
through the imported camera. OUT.json, in the file's Y-up world (Blender's Z-up undone):
{"fps", "frame_range", "armatures": {name: {"parent", "bones": [...], "heads"/"tails": [frame][bone][xyz]}},
 "meshes": [{"name", "armature", "groups", "points": [frame][vertex][xyz] deformed}], "camera_uv": [[u, v], ...] pixels,
 "camera_mm": [focal length, sensor width] as Blender shows them}.
"""
import json
import sys

import bpy
import numpy as np
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector

Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])   # (x, y, z)_blender -> (x, z, -y)


def to_y_up(points) -> list:
    return (np.asarray(points, dtype=np.float64) @ Z_UP_TO_Y_UP.T).tolist()


def armature_ends(scene, arm) -> dict:
    """Every frame's bone heads and tails in world coordinates: {"heads", "tails"}: (T, bones, 3) Y up."""
    out = {"heads": [], "tails": []}
    for t in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(t)
        for end in ("head", "tail"):
            out[end + "s"].append(to_y_up([list(arm.matrix_world @ getattr(b, end)) for b in arm.pose.bones]))
    return out


def mesh_points(scene, obj) -> list:
    """Every frame's vertices of the mesh as Blender deforms it (modifiers applied), (T, V, 3) Y up."""
    out = []
    for t in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(t)
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        me = ev.to_mesh()
        out.append(to_y_up([list(ev.matrix_world @ v.co) for v in me.vertices]))
        ev.to_mesh_clear()
    return out


def camera_uv(scene, points, width: int, height: int) -> list:
    """Pixels (u right, v down) of Y-up world points through the scene's camera at this resolution."""
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    uv = []
    for p in np.asarray(points, dtype=np.float64) @ Z_UP_TO_Y_UP:                 # Y up -> Z up
        ndc = world_to_camera_view(scene, scene.camera, Vector(p.tolist()))
        uv.append([ndc.x * width, (1.0 - ndc.y) * height])
    return uv


def import_file(path: str) -> None:
    """USD through File > Import > Universal Scene Description; BVH through Motion Capture (.bvh), in
    centimetres, Y up, the scene's frame rate and range set from the file."""
    if not path.lower().endswith(".bvh"):
        bpy.ops.wm.usd_import(filepath=path)
        return
    import addon_utils
    addon_utils.enable("io_anim_bvh")
    bpy.ops.import_anim.bvh(filepath=path, global_scale=0.01, axis_forward="-Z", axis_up="Y",
                            update_scene_fps=True, update_scene_duration=True)
    scene = bpy.context.scene
    action = next(o for o in scene.objects if o.type == "ARMATURE").animation_data.action
    scene.frame_start, scene.frame_end = (int(round(f)) for f in action.frame_range)


def main(usd_path: str, points_path: str, out_path: str) -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    import_file(usd_path)
    scene = bpy.context.scene
    objs = list(scene.objects)
    arms = [o for o in objs if o.type == "ARMATURE"]
    cams = [o for o in objs if o.type == "CAMERA"]
    meshes = [{"name": o.name, "groups": [g.name for g in o.vertex_groups],
               "armature": next((m.object.name for m in o.modifiers if m.type == "ARMATURE" and m.object), None),
               "points": mesh_points(scene, o)}
              for o in objs if o.type == "MESH"]
    req = json.load(open(points_path))
    if cams:
        scene.camera = cams[0]
    res = {"fps": scene.render.fps / scene.render.fps_base, "frame_range": [scene.frame_start, scene.frame_end],
           "armatures": {a.name: {"parent": a.parent.name if a.parent else None, "bones": [b.name for b in a.data.bones],
                                   **armature_ends(scene, a)}
                         for a in arms},
           "meshes": meshes,
           "camera_uv": camera_uv(scene, req["points"], req["width"], req["height"]) if cams else None,
           "camera_mm": [cams[0].data.lens, cams[0].data.sensor_width] if cams else None}
    json.dump(res, open(out_path, "w"))


if __name__ == "__main__":
    main(*sys.argv[1:4])
