"""Runs inside Blender (`blender -b --python benchmarks/blender_read.py -- KIND FILE OUT.json
[PNG]`): imports a BVH or a GLB with Blender's own importers and writes every frame's
armature joint positions (world space, Blender's Z-up metres) as JSON; with PNG, renders the
middle frame. Blender's Python has no numpy here: plain lists. `benchmarks/blender_check.py`
drives it.

Blender 3.4.1's BVH importer opens files with mode 'rU', which Python 3.11 rejects
(../shared/reference/blender-headless.md); `open` is wrapped to drop the 'U' before the
import.
"""

import builtins
import json
import math
import sys

import bpy
from mathutils import Vector


def _open_without_u(real_open):
    def wrapped(file, mode="r", *args, **kwargs):
        return real_open(file, mode.replace("U", ""), *args, **kwargs)

    return wrapped


def main(argv):
    kind, path, out = argv[:3]
    png = argv[3] if len(argv) > 3 else None
    fps = float(argv[4]) if len(argv) > 4 else 30.0
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = round(fps)  # the glTF importer turns seconds into frames at this rate
    if kind == "bvh":
        real_open = builtins.open
        builtins.open = _open_without_u(real_open)
        try:
            bpy.ops.import_anim.bvh(
                filepath=path, update_scene_fps=True, update_scene_duration=True
            )
        finally:
            builtins.open = real_open
    else:
        import numpy

        if "bool" not in numpy.__dict__:
            numpy.bool = bool
        bpy.ops.import_scene.gltf(filepath=path)
    arm = next(o for o in scene.objects if o.type == "ARMATURE")
    action = arm.animation_data.action
    start, end = (round(f) for f in action.frame_range)
    frames = {}
    for f in range(start, end + 1):
        scene.frame_set(f)
        mw = arm.matrix_world
        frames[f - start] = {b.name: [list(mw @ b.head), list(mw @ b.tail)] for b in arm.pose.bones}
    result = {"start": start, "end": end, "frames": frames, "fps": scene.render.fps}
    with open(out, "w") as fh:
        json.dump(result, fh)
    if png:
        scene.frame_set((start + end) // 2)
        scene.render.engine = "BLENDER_WORKBENCH"
        scene.render.resolution_x, scene.render.resolution_y = 480, 480
        scene.display.shading.light = "STUDIO"
        scene.display.shading.color_type = "MATERIAL"
        heads = [arm.matrix_world @ b.head for b in arm.pose.bones]
        centre = sum(heads, Vector()) / len(heads)
        cam_data = bpy.data.cameras.new("cam")
        cam = bpy.data.objects.new("cam", cam_data)
        scene.collection.objects.link(cam)
        # In front of the body's middle (Blender's front view looks along +Y), a bit above.
        cam.location = centre + Vector((1.2, -4.0, 0.6))
        direction = centre - cam.location
        cam.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
        cam_data.lens = 40
        scene.camera = cam
        light = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
        scene.collection.objects.link(light)
        light.rotation_euler = (math.radians(40), 0, math.radians(30))
        if kind == "bvh":
            scene.display.shading.color_type = "OBJECT"
            arm.show_in_front = True
            arm.data.display_type = "OCTAHEDRAL"
        scene.render.filepath = png
        bpy.ops.render.render(write_still=True)


main(sys.argv[sys.argv.index("--") + 1 :])
