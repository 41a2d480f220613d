"""The paper's Figure 7 from code: an aeroplane flying in and out of a cumulus.

    .venv-5.3/bin/python scripts/make_demo.py --output out/demo      (make demo)
    options: --frames A-B (default 1-48), --resolution-percent N (of 240x135)

Builds the scene (a cumulus: a closed mesh of overlapping lobes on a flat base, filled with
blocks and given the CUMULUS look; a sun from the upper left, a sky-coloured world, an
aeroplane of a few boxes keyframed through the cloud, a grass ground plane, a camera a little
above the cloud's base; Cycles on the CPU renders the scene under the cloud at 8 samples with
Blender's denoiser, so the sun lights it and the cloud's shadow falls on the ground: the scene
is rendered once more without the sun and the two blended by the cloud's transmittance,
compositing.sun_shadows), saves it as DIR/scene.blend, renders its frames into
DIR/frame_NNNN.png and writes DIR/contact_sheet.png of every sixth frame. Re-render the saved
scene with scripts/render_animation.py.
"""

import argparse
import importlib
import os
import sys
import time

import bpy
import bmesh  # after bpy: the wheel provides bmesh only once bpy is imported
import _cycles  # Cycles' own module (after bpy too): whether this build has OpenImageDenoise
from mathutils import Matrix, Vector
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import render_animation  # noqa: E402  (the CLI's package loading and frame loop)

FRAMES = range(1, 49)
SHEET_EVERY = 6
SHEET_COLUMNS = 4
CLOUD_CENTER = Vector((0.0, 0.0, 3.4))          # the aeroplane flies through here
CAMERA_TARGET = Vector((0.0, 0.0, 3.0))
# A little above the base: the camera sees the ground under and behind the cloud, where its shadow falls.
CAMERA_LOCATION = Vector((0.0, -16.0, 3.5))
SUN_DIRECTION = Vector((0.6, 0.35, -0.72)).normalized()   # the light travels along this: from the upper left
SUN_STRENGTH = 10.0
SKY = (0.35, 0.5, 0.8)
GROUND = (0.1, 0.15, 0.06)      # grass: the sunlit ground stays below white in the view transform
AEROPLANE = (0.45, 0.05, 0.03)   # red in the sun (a brighter red comes out pink in the view transform)
CYCLES_SAMPLES = 8   # denoised: 1.0 % RMS from 256 samples on the ground, 0.6 % in the shadow
CYCLES_SAMPLES_UNDENOISED = 32   # without a denoiser: 0.5 % and 2.2 %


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


# The cumulus: lobes (centre, radius) about the cloud's base centre, big ones on the base and
# smaller ones heaped on them (a cauliflower), cut flat at the base (z = 0).
CUMULUS_LOBES = (
    ((0.0, 0.0, 0.9), 1.6),                                                    # the core (first: the outline's origin)
    ((-4.0, 0.0, 0.5), 1.0), ((-2.6, 0.2, 0.7), 1.3), ((-1.2, -0.3, 0.8), 1.4), ((1.3, 0.2, 0.8), 1.4),  # the base
    ((2.7, -0.1, 0.7), 1.3), ((4.1, 0.0, 0.5), 1.0), ((-1.5, 1.2, 0.6), 1.1), ((1.6, -1.2, 0.6), 1.1),
    ((0.0, 1.3, 0.6), 1.2),
    ((-2.4, 0.0, 1.9), 1.1), ((-2.6, 0.1, 2.7), 0.8),                          # the left tower
    ((0.1, 0.0, 2.3), 1.4), ((-0.5, 0.2, 3.3), 1.1), ((0.5, -0.1, 3.9), 0.9), ((0.0, 0.0, 4.6), 0.6),    # the middle
    ((2.5, 0.0, 1.8), 1.1), ((2.9, 0.0, 2.6), 0.75), ((1.5, 0.0, 2.9), 0.8),   # the right tower
)
CUMULUS_BASE = 2.2            # world height of the flat base
BLOCK_RADIUS = 0.45


def _lobe_distance(directions, origin, lobes):
    """Along each unit direction from ``origin``: the farthest exit from any lobe (the star-shaped
    outline of their union seen from ``origin``, which lies inside the first lobe)."""
    reach = np.zeros(len(directions))
    for centre, radius in lobes:
        offset = origin - np.asarray(centre)
        b = directions @ offset
        disc = b * b - (offset @ offset - radius * radius)
        far = -b + np.sqrt(np.maximum(disc, 0.0))
        reach = np.maximum(reach, np.where(disc > 0.0, far, 0.0))
    return reach


def _cumulus(scene):
    """A closed mesh: a UV sphere moved out to the lobes' outline, flattened below the base."""
    bpy.ops.mesh.primitive_uv_sphere_add(segments=64, ring_count=32, radius=1.0)
    obj = bpy.context.object
    obj.name = "Cloud"
    mesh = obj.data
    points = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", points)
    directions = points.reshape(-1, 3)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    origin = np.asarray(CUMULUS_LOBES[0][0])
    points = origin + directions * _lobe_distance(directions, origin, CUMULUS_LOBES)[:, None]
    points[:, 2] = np.maximum(points[:, 2], 0.0)
    mesh.vertices.foreach_set("co", points.ravel())
    mesh.update()
    obj.location = (CLOUD_CENTER.x, CLOUD_CENTER.y, CUMULUS_BASE)
    return obj


def _sky_world():
    """A world of the uniform sky colour: ``world.color`` (Workbench's background, and the sky
    where a world has no nodes) and, where the world has nodes (a new world in Blender 5), its
    Background node's colour at strength 1."""
    world = bpy.data.worlds.new("Sky")
    world.color = SKY
    for node in world.node_tree.nodes if world.node_tree else ():   # no use_nodes: deprecated in 5
        if node.type == "BACKGROUND":
            node.inputs["Color"].default_value = (*SKY, 1.0)
            node.inputs["Strength"].default_value = 1.0
    return world


def _diffuse(obj, colour):
    """Give ``obj`` one Diffuse BSDF material of ``colour`` (and the same viewport colour)."""
    material = bpy.data.materials.new(obj.name)
    if material.node_tree is None:   # 4.5; 5.x materials always have nodes (use_nodes deprecated)
        material.use_nodes = True
    nodes = material.node_tree.nodes
    nodes.clear()
    diffuse = nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (*colour, 1.0)
    material.node_tree.links.new(diffuse.outputs[0], nodes.new("ShaderNodeOutputMaterial").inputs["Surface"])
    material.diffuse_color = obj.color = (*colour, 1.0)
    obj.data.materials.append(material)
    return obj


def _use_cycles(scene):
    """Cycles on the CPU, few samples and Blender's denoiser: the engine that the sun lights
    (so the cloud's shadow on the ground is composited in, compositing.sun_shadows), its two
    renders a frame 0.4-0.7 s on 2 shared cores. Direct light and one diffuse bounce: the scene
    is diffuse."""
    scene.render.engine = "CYCLES"
    cycles = scene.cycles
    cycles.device = "CPU"
    cycles.use_adaptive_sampling = False
    cycles.seed = 0                  # the same noise in the render with and without the sun
    # Both wheels (4.5.17, 5.3.1) have OpenImageDenoise; a build without it renders more samples.
    cycles.use_denoising = bool(getattr(_cycles, "with_openimagedenoise", False))
    cycles.samples = CYCLES_SAMPLES if cycles.use_denoising else CYCLES_SAMPLES_UNDENOISED
    cycles.denoiser = "OPENIMAGEDENOISE"
    # Measured at 240x135 on 2 cores (docs/benchmarks.md "The demo"): the accurate prefilter of
    # the albedo and normal passes took 3 to 5 times the fast one's time for 0.4 points less noise.
    cycles.denoising_prefilter = "FAST"
    cycles.max_bounces = cycles.diffuse_bounces = 1
    cycles.glossy_bounces = cycles.transmission_bounces = cycles.volume_bounces = 0
    cycles.transparent_max_bounces = 0
    cycles.caustics_reflective = cycles.caustics_refractive = False
    scene.render.use_persistent_data = True   # keep the scene between the two renders of a frame


def build_scene(api):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = FRAMES.start, FRAMES.stop - 1
    scene.render.fps = 24
    _use_cycles(scene)
    scene.render.resolution_x, scene.render.resolution_y = 240, 135
    scene.render.resolution_percentage = 100
    scene.world = _sky_world()

    ground = _link(scene, bpy.data.objects.new("Ground", _boxes_mesh("Ground", [((0.0, 0.0, -0.05), (60.0, 60.0, 0.1))])))
    _diffuse(ground, GROUND)
    _diffuse(_aeroplane(scene), AEROPLANE)

    sun = _link(scene, bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN")))
    sun.data.energy = SUN_STRENGTH
    sun.rotation_euler = (-SUN_DIRECTION).to_track_quat("Z", "Y").to_euler()   # the lamp's -Z is its light
    camera = _link(scene, bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera")))
    camera.location = CAMERA_LOCATION
    camera.rotation_euler = (CAMERA_TARGET - camera.location).to_track_quat("-Z", "Y").to_euler()
    camera.data.lens = 30.0
    scene.camera = camera

    cloud = api.create_cloud(_cumulus(scene), source="VOLUME", block_radius=BLOCK_RADIUS, particles_per_block=160,
                             impostor_resolution=64)
    api.apply_look(cloud, "CUMULUS")
    # White as a cumulus is: the light scattered more than once (the octaves fitted against Cycles
    # with 16 volume bounces, docs/benchmarks.md "Multiple scattering"); the sky lights it too.
    api.set_render_settings(scene, multiple_scattering=True, world_light=True)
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
    parser.add_argument("--frames", type=render_animation.frame_range, default=FRAMES,
                        help=f"A-B: render only these frames (default {FRAMES.start}-{FRAMES.stop - 1})")
    parser.add_argument("--resolution-percent", type=render_animation.percent, default=100,
                        help="the frames' size in percent of 240x135 (the tests render small ones)")
    arguments = parser.parse_args()
    frames = arguments.frames
    render_animation.check_output_folder(arguments.output)
    started = time.perf_counter()
    package = render_animation.load_package().__name__
    importlib.import_module(package + ".gpu_start").ensure_gpu()
    scene = build_scene(importlib.import_module(package + ".api"))
    scene.render.resolution_percentage = arguments.resolution_percent
    os.makedirs(arguments.output, exist_ok=True)
    blend = os.path.join(os.path.abspath(arguments.output), "scene.blend")
    bpy.context.preferences.filepaths.save_version = 0   # no scene.blend1 when the demo runs again
    bpy.ops.wm.save_as_mainfile(filepath=blend, check_existing=False)
    print(f"scene built and saved as {blend} in {time.perf_counter() - started:.1f} s", flush=True)

    animation = importlib.import_module(package + ".operators.render_animation")
    compositing = importlib.import_module(package + ".compositing")
    render_started = time.perf_counter()
    animation.render_frames(scene, arguments.output, frames, ("png",),
                            on_frame=render_animation.progress_printer(len(frames), render_started))
    sheet_frames = frames[::SHEET_EVERY]
    sheet = os.path.join(arguments.output, "contact_sheet.png")
    with compositing.atomic_output(sheet) as temporary:
        contact_sheet(compositing.oiio(),
                      [animation.frame_paths(arguments.output, f, ("png",))["png"] for f in sheet_frames], temporary)
    print(f"{len(frames)} frames in {time.perf_counter() - render_started:.1f} s, contact sheet of frames "
          f"{', '.join(map(str, sheet_frames))}: {sheet}; total {time.perf_counter() - started:.1f} s", flush=True)


if __name__ == "__main__":
    main()
    sys.stdout.flush()
    # The bpy wheel can hang in its own teardown at interpreter exit; everything is written by now.
    os._exit(0)
