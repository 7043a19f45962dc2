"""Render a held-out scan with Blender Cycles: another renderer than `fmov synth`, in the manner of
`../shared/data/scans/006_mustard_blender` (path-traced shading, a light fixed to the camera, JPEG
frames, finger-like occluders that re-grasp halfway, an egocentric camera that wobbles, a brick wall).

    blender -b -P tests/tools/blender_scan.py -- MESH.obj OUT [--frames 60] [--seed 1]
        [--turn 7.0] [--samples 24] [--distance 0.57]

MESH.obj is a textured mesh in metres (a YCB object's `mesh.obj`, with its .mtl and texture beside
it). OUT becomes a scan folder (SCAN_FORMAT.md): camera.json, frames/*.jpg, masks/*.png (the visible
object, fingers excluded), gt/poses.json (object to OpenCV camera) and gt/mesh.obj (the mesh as read).
Nothing of it is tuned for fmov: it is for measuring the engine on scans it was not built on.
"""

import argparse
import json
import math
import os
import random
import shutil
import sys

import bpy
from mathutils import Matrix, Vector

FOCAL = 614.0
WIDTH, HEIGHT = 640, 480


def parse_args():
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    p = argparse.ArgumentParser()
    p.add_argument("mesh")
    p.add_argument("out")
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--turn", type=float, default=7.0, help="mean turn per frame, degrees")
    p.add_argument("--samples", type=int, default=24)
    p.add_argument("--distance", type=float, default=None,
                   help="object distance, metres (default: its longest side about 190 px wide, as in the mustard scan)")
    return p.parse_args(argv)


def rotation(axis, degrees):
    return Matrix.Rotation(math.radians(degrees), 4, Vector(axis).normalized())


def translation(v):
    return Matrix.Translation(Vector(v))


def object_motion(args, rng, centre, distance):
    """Object-to-first-camera poses (OpenCV axes): a turn of the object's box centre about an axis that
    wanders, at a speed that varies smoothly around the mean, and a slow drift of its position."""
    phase = [rng.uniform(0, 2 * math.pi) for _ in range(6)]
    start = rotation((rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1)), rng.uniform(0, 180))
    r = start
    poses = []
    for i in range(args.frames):
        t = float(i)
        axis = (math.sin(phase[0] + 0.05 * t), math.cos(phase[1] + 0.04 * t), 0.6 * math.sin(phase[2] + 0.03 * t))
        speed = args.turn * (1.0 + 0.3 * math.sin(phase[3] + 0.11 * t))
        if i > 0:
            r = rotation(axis, speed) @ r
        p = (0.03 * math.sin(phase[4] + 0.07 * t), 0.025 * math.sin(phase[5] + 0.05 * t),
             distance + 0.03 * math.sin(phase[0] + 0.045 * t))
        poses.append(translation(p) @ r @ translation([-c for c in centre]))
    return poses


def camera_motion(args, rng):
    """Camera-to-first-camera poses (OpenCV axes): a head's small wobble."""
    phase = [rng.uniform(0, 2 * math.pi) for _ in range(4)]
    out = []
    for i in range(args.frames):
        t = float(i)
        wobble = rotation((0, 1, 0), 2.0 * math.sin(phase[0] + 0.06 * t)) @ rotation(
            (1, 0, 0), 1.5 * math.sin(phase[1] + 0.08 * t))
        shift = (0.02 * math.sin(phase[2] + 0.05 * t), 0.015 * math.sin(phase[3] + 0.07 * t), 0.0)
        out.append(translation(shift) @ wobble)
    return out


def material(name, colour, roughness=0.6):
    m = bpy.data.materials.new(name)
    m.use_nodes = True
    bsdf = m.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (*colour, 1.0)
    bsdf.inputs["Roughness"].default_value = roughness
    return m


def brick_material(rng):
    m = bpy.data.materials.new("bricks")
    m.use_nodes = True
    nodes, links = m.node_tree.nodes, m.node_tree.links
    bsdf = nodes["Principled BSDF"]
    brick = nodes.new("ShaderNodeTexBrick")
    base = [rng.uniform(0.25, 0.6) for _ in range(3)]
    brick.inputs["Color1"].default_value = (*base, 1)
    brick.inputs["Color2"].default_value = (*(c * 0.85 for c in base), 1)
    brick.inputs["Mortar"].default_value = (rng.uniform(0.5, 0.9), rng.uniform(0.3, 0.8), rng.uniform(0.5, 0.9), 1)
    brick.inputs["Scale"].default_value = 9.0
    coords = nodes.new("ShaderNodeTexCoord")
    links.new(coords.outputs["UV"], brick.inputs["Vector"])
    links.new(brick.outputs["Color"], bsdf.inputs["Base Color"])
    bsdf.inputs["Roughness"].default_value = 0.9
    return m


def capsule(name, radius, length, mat):
    bpy.ops.mesh.primitive_cylinder_add(radius=radius, depth=length, vertices=24)
    body = bpy.context.active_object
    caps = []
    for end in (-1, 1):
        bpy.ops.mesh.primitive_uv_sphere_add(radius=radius, location=(0, 0, end * length / 2), segments=24, ring_count=12)
        caps.append(bpy.context.active_object)
    for c in caps:
        c.select_set(True)
    body.select_set(True)
    bpy.context.view_layer.objects.active = body
    bpy.ops.object.join()
    body.name = name
    body.data.materials.append(mat)
    return body


def grasp(obj, lo, hi, side_axis, sign, across_axis, along_axis, mat, tag):
    """Four fingers lying across one face of the object's box, sticking out past one edge, parented
    to the object so that they move with it."""
    fingers = []
    half = [(h - l) / 2 for l, h in zip(lo, hi)]
    centre = [(h + l) / 2 for l, h in zip(lo, hi)]
    radius = 0.009
    length = 2 * half[across_axis] * 0.8 + 0.04
    for k in range(4):
        f = capsule(f"finger_{tag}_{k}", radius, length, mat)
        loc = list(centre)
        loc[side_axis] = centre[side_axis] + sign * (half[side_axis] + radius * 0.7)
        loc[along_axis] = centre[along_axis] + (k - 1.5) * 0.021
        loc[across_axis] = centre[across_axis] + 0.35 * half[across_axis]
        # The capsule's long axis (local z) along `across_axis`.
        direction = [0.0, 0.0, 0.0]
        direction[across_axis] = 1.0
        f.matrix_world = translation(loc) @ Vector((0, 0, 1)).rotation_difference(Vector(direction)).to_matrix().to_4x4()
        f.parent = obj
        f.matrix_parent_inverse = Matrix.Identity(4)
        fingers.append(f)
    return fingers


def main():
    args = parse_args()
    rng = random.Random(args.seed)
    out = os.path.abspath(args.out)
    for sub in ("frames", "masks", "gt", "masks_raw"):
        os.makedirs(os.path.join(out, sub), exist_ok=True)

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = args.samples
    scene.cycles.use_denoising = False
    scene.render.resolution_x, scene.render.resolution_y = WIDTH, HEIGHT
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "JPEG"
    scene.render.image_settings.quality = 93
    scene.view_settings.view_transform = "Standard"

    # The mesh exactly as the file has it (Blender's forward/up set to its own: no axis swap).
    bpy.ops.import_scene.obj(filepath=os.path.abspath(args.mesh), axis_forward="Y", axis_up="Z", split_mode="OFF")
    obj = [o for o in bpy.context.selected_objects if o.type == "MESH"][0]
    obj.pass_index = 1
    verts = [v.co for v in obj.data.vertices]
    lo = [min(v[i] for v in verts) for i in range(3)]
    hi = [max(v[i] for v in verts) for i in range(3)]
    order = sorted(range(3), key=lambda i: hi[i] - lo[i])  # thinnest .. longest

    centre = [(h + l) / 2 for l, h in zip(lo, hi)]
    distance = args.distance or FOCAL * (hi[order[2]] - lo[order[2]]) / 190.0

    skin = material("skin", (0.72, 0.56, 0.45), 0.5)
    first = grasp(obj, lo, hi, order[0], 1, order[1], order[2], skin, "a")
    second = grasp(obj, lo, hi, order[1], -1, order[0], order[2], skin, "b")

    # The wall, 1.3 m in front of the first camera, facing it.
    bpy.ops.mesh.primitive_plane_add(size=3.0)
    wall = bpy.context.active_object
    wall.data.materials.append(brick_material(rng))

    cam_data = bpy.data.cameras.new("camera")
    cam_data.sensor_fit = "HORIZONTAL"
    cam_data.sensor_width = 36.0
    cam_data.lens = FOCAL * cam_data.sensor_width / WIDTH
    cam = bpy.data.objects.new("camera", cam_data)
    scene.collection.objects.link(cam)
    scene.camera = cam
    light_data = bpy.data.lights.new("light", "POINT")
    light_data.energy = 30.0
    light = bpy.data.objects.new("light", light_data)
    scene.collection.objects.link(light)
    light.parent = cam
    light.location = (0.1, 0.15, 0.0)
    world = bpy.data.worlds.new("world")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.35, 0.35, 0.35, 1)
    scene.world = world

    # OpenCV axes of the first camera -> Blender world (the camera at the origin looking along +y),
    # and OpenCV camera axes -> Blender camera axes.
    cv_to_world = rotation((1, 0, 0), 90) @ Matrix.Diagonal((1, -1, -1, 1))
    cv_to_blender_cam = Matrix.Diagonal((1, -1, -1, 1))
    wall.matrix_world = cv_to_world @ translation((0, 0, 1.3)) @ rotation((1, 0, 0), 180)

    # The mask: Cycles' object-index pass through an ID mask, written beside each frame.
    scene.view_layers[0].use_pass_object_index = True
    scene.use_nodes = True
    tree = scene.node_tree
    for n in list(tree.nodes):
        tree.nodes.remove(n)
    layers = tree.nodes.new("CompositorNodeRLayers")
    idmask = tree.nodes.new("CompositorNodeIDMask")
    idmask.index = 1
    idmask.use_antialiasing = False
    composite = tree.nodes.new("CompositorNodeComposite")
    save = tree.nodes.new("CompositorNodeOutputFile")
    save.base_path = os.path.join(out, "masks_raw")
    save.format.file_format = "PNG"
    save.format.color_mode = "BW"
    save.file_slots[0].path = "mask_"
    tree.links.new(layers.outputs["Image"], composite.inputs["Image"])
    tree.links.new(layers.outputs["IndexOB"], idmask.inputs["ID value"])
    tree.links.new(idmask.outputs["Alpha"], save.inputs[0])

    objects = object_motion(args, rng, centre, distance)
    cameras = camera_motion(args, rng)
    poses = []
    for i in range(args.frames):
        scene.frame_set(i)
        obj.matrix_world = cv_to_world @ objects[i]
        cam.matrix_world = cv_to_world @ cameras[i] @ cv_to_blender_cam
        regrasped = i >= args.frames // 2
        for f in first:
            f.hide_render = regrasped
        for f in second:
            f.hide_render = not regrasped
        scene.render.filepath = os.path.join(out, "frames", f"{i:06d}.jpg")
        bpy.ops.render.render(write_still=True)
        to_camera = cameras[i].inverted() @ objects[i]
        poses.append([list(row) for row in to_camera])
        print(f"frame {i + 1}/{args.frames}", flush=True)

    for i in range(args.frames):
        os.replace(os.path.join(out, "masks_raw", f"mask_{i:04d}.png"), os.path.join(out, "masks", f"{i:06d}.png"))
    os.rmdir(os.path.join(out, "masks_raw"))
    with open(os.path.join(out, "gt", "poses.json"), "w") as f:
        json.dump({"object_to_camera": poses}, f)
    with open(os.path.join(out, "camera.json"), "w") as f:
        json.dump({"width": WIDTH, "height": HEIGHT, "fx": FOCAL, "fy": FOCAL,
                   "cx": (WIDTH - 1) / 2, "cy": (HEIGHT - 1) / 2}, f, indent=1)
    shutil.copyfile(args.mesh, os.path.join(out, "gt", "mesh.obj"))


main()
