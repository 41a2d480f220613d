"""The paper's Figure 7 from code: an aeroplane flying through a swirling particle cloud.

    .venv-5.3/bin/python scripts/make_demo.py --output out/demo      (make demo)

Builds the scene (a particle-system cloud lit by a turning sun, an aeroplane of a few boxes
keyframed through it, a ground plane, a camera; Workbench renders the scene under the cloud),
saves it as DIR/scene.blend, renders its frames into DIR/frame_NNNN.png and writes
DIR/contact_sheet.png of every sixth frame. Re-render the saved scene with
scripts/render_animation.py.
"""

import argparse
import importlib
import math
import os
import sys
import time

import bpy
import bmesh  # after bpy: the wheel provides bmesh only once bpy is imported
from mathutils import Matrix, Vector

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import render_animation  # noqa: E402  (the CLI's package loading and frame loop)

FRAMES = range(1, 49)
SHEET_EVERY = 6
SHEET_COLUMNS = 4
CLOUD_CENTER = Vector((0.0, 0.0, 3.0))


def _boxes_mesh(name, boxes):
    """One mesh of axis-aligned boxes, each (centre, size)."""
    mesh = bpy.data.meshes.new(name)
    builder = bmesh.new()
    for center, size in boxes:
        matrix = Matrix.Translation(center) @ Matrix.Diagonal((*size, 1.0))
        bmesh.ops.create_cube(builder, size=1.0, matrix=matrix)
    builder.to_mesh(mesh)
    builder.free()
    return mesh


def _link(scene, obj):
    scene.collection.objects.link(obj)
    return obj


def _aeroplane(scene):
    mesh = _boxes_mesh("Aeroplane", [
        ((0.0, 0.0, 0.0), (3.4, 0.45, 0.45)),      # fuselage along +X (its flight direction)
        ((0.2, 0.0, 0.0), (0.8, 4.2, 0.08)),       # wings
        ((-1.5, 0.0, 0.4), (0.5, 0.08, 0.7)),      # fin
        ((-1.5, 0.0, 0.1), (0.4, 1.6, 0.07)),      # tailplane
    ])
    plane = _link(scene, bpy.data.objects.new("Aeroplane", mesh))
    for frame, x in ((FRAMES.start, -8.0), (FRAMES.stop - 1, 8.0)):
        plane.location = (x, 0.0, CLOUD_CENTER.z - 0.1)
        plane.keyframe_insert("location", frame=frame)
    for curve in _fcurves(plane):
        for point in curve.keyframe_points:
            point.interpolation = "LINEAR"
    return plane


def _fcurves(obj):
    """The F-curves of ``obj``'s action (layered actions in Blender 5.0, a flat list before)."""
    action = obj.animation_data.action
    if hasattr(action, "fcurves"):
        return list(action.fcurves)
    slot = obj.animation_data.action_slot
    return [curve for layer in action.layers for strip in layer.strips
            for curve in strip.channelbag(slot).fcurves]


def _cloud_emitter(scene):
    bpy.ops.mesh.primitive_uv_sphere_add(radius=2.4, location=CLOUD_CENTER)
    emitter = bpy.context.object
    emitter.name = "Cloud"
    emitter.scale = (1.5, 1.0, 0.75)
    modifier = emitter.modifiers.new("Cloud particles", "PARTICLE_SYSTEM")
    particles = modifier.particle_system.settings
    particles.count = 110
    particles.emit_from = "VOLUME"
    particles.frame_start = particles.frame_end = 1
    particles.lifetime = 1000
    particles.physics_type = "NO"
    particles.render_type = "NONE"
    particles.particle_size = 1.0
    modifier.particle_system.seed = 7
    emitter.show_instancer_for_render = False
    return emitter


def build_scene(api):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = FRAMES.start, FRAMES.stop - 1
    scene.render.fps = 24
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = 240, 135
    scene.render.resolution_percentage = 100
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "OBJECT"
    scene.display.shading.show_shadows = True
    world = bpy.data.worlds.new("Sky")
    world.color = (0.35, 0.5, 0.8)
    scene.world = world

    ground = _link(scene, bpy.data.objects.new("Ground", _boxes_mesh("Ground", [((0.0, 0.0, -0.05), (60.0, 60.0, 0.1))])))
    ground.color = (0.25, 0.32, 0.18, 1.0)
    _aeroplane(scene).color = (0.8, 0.15, 0.1, 1.0)

    sun = _link(scene, bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN")))
    sun.data.energy = 10.0
    for frame, turn in ((FRAMES.start, -0.4), (FRAMES.stop - 1, 0.4)):
        sun.rotation_euler = (math.radians(40.0), 0.0, turn)
        sun.keyframe_insert("rotation_euler", frame=frame)

    camera = _link(scene, bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera")))
    camera.location = (0.0, -12.5, 4.0)
    camera.rotation_euler = (CLOUD_CENTER - camera.location).to_track_quat("-Z", "Y").to_euler()
    camera.data.lens = 35.0
    scene.camera = camera

    api.create_cloud(_cloud_emitter(scene), source="PARTICLES", particles_per_block=160, block_radius=0.9,
                     particle_radius=0.22, density=2.5, prototype_count=4, rotations_per_prototype=4,
                     swirl_speed=0.9, anisotropy=0.3, impostor_resolution=64,
                     albedo=(0.95, 0.95, 0.95))
    return scene


def contact_sheet(io, frame_files, path):
    """Every given frame in a grid of SHEET_COLUMNS, left to right, top to bottom."""
    tiles = [io.ImageBuf(file) for file in frame_files]
    width, height = tiles[0].spec().width, tiles[0].spec().height
    rows = -(-len(tiles) // SHEET_COLUMNS)
    sheet = io.ImageBuf(io.ImageSpec(width * SHEET_COLUMNS, height * rows, 4, io.UINT8))
    io.ImageBufAlgo.fill(sheet, (0.0, 0.0, 0.0, 1.0))
    for index, tile in enumerate(tiles):
        io.ImageBufAlgo.paste(sheet, (index % SHEET_COLUMNS) * width, (index // SHEET_COLUMNS) * height, 0, 0, tile)
    if not sheet.write(path):
        raise RuntimeError(f"cannot write {path}: {sheet.geterror()}")


def main():
    parser = argparse.ArgumentParser(description="Render the aeroplane-through-a-cloud demo.")
    parser.add_argument("--output", default="out/demo", help="folder for the frames, the .blend and the sheet")
    arguments = parser.parse_args()
    render_animation.check_output_folder(arguments.output)
    started = time.perf_counter()
    package = render_animation.load_package().__name__
    importlib.import_module(package + ".gpu_start").ensure_gpu()
    scene = build_scene(importlib.import_module(package + ".api"))
    os.makedirs(arguments.output, exist_ok=True)
    blend = os.path.join(os.path.abspath(arguments.output), "scene.blend")
    bpy.context.preferences.filepaths.save_version = 0   # no scene.blend1 when the demo runs again
    bpy.ops.wm.save_as_mainfile(filepath=blend, check_existing=False)
    print(f"scene built and saved as {blend} in {time.perf_counter() - started:.1f} s", flush=True)

    animation = importlib.import_module(package + ".operators.render_animation")
    compositing = importlib.import_module(package + ".compositing")
    render_started = time.perf_counter()
    animation.render_frames(scene, arguments.output, FRAMES, ("png",),
                            on_frame=render_animation.progress_printer(len(FRAMES), render_started))
    sheet_frames = FRAMES[::SHEET_EVERY]
    sheet = os.path.join(arguments.output, "contact_sheet.png")
    with compositing.atomic_output(sheet) as temporary:
        contact_sheet(compositing.oiio(),
                      [animation.frame_paths(arguments.output, f, ("png",))["png"] for f in sheet_frames], temporary)
    print(f"{len(FRAMES)} frames in {time.perf_counter() - render_started:.1f} s, contact sheet of frames "
          f"{', '.join(map(str, sheet_frames))}: {sheet}; total {time.perf_counter() - started:.1f} s", flush=True)


if __name__ == "__main__":
    main()
    sys.stdout.flush()
    # The bpy wheel can hang in its own teardown at interpreter exit; everything is written by now.
    os._exit(0)
