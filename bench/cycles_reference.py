"""The path-traced ground truth: the particles' density field in an OpenVDB grid, rendered by Cycles.

The density field of a cloud is the SUM of its constant-density spheres. Geometry Nodes'
"Points to Volume" cannot build it: it makes the union (two overlapping spheres of density 1
give 1, not 2; see ``points_to_volume_overlap``), so the grid is voxelised by the add-on's own
``core.voxelize`` (the one Bake to Volume uses) and written by ``bake_volume.write_vdb``. A voxel
holds the mean density over its cell, and Cycles interpolates those values trilinearly;
``voxelisation_error`` measures what that costs in optical depth along the camera rays.

Cycles settings for single scattering of the same model: Principled Volume with the grid as
density (extinction per unit length), Color = albedo, Absorption Color black (so absorption =
density * (1 - albedo)), the same Henyey-Greenstein g; a sun of angle 0 whose strength is the
irradiance; volume bounces 0; transparent film; a BOX pixel filter 1 px wide (each pixel's area, what the
references' n x n box average computes: ``PIXEL_FILTER``; ``USER_PIXEL_FILTER`` is what a user's
Cycles frame gets); no denoising, no adaptive sampling.

Cycles' pixel filter (intern/cycles/scene/film.cpp, ``filter_table``) draws each sample's place
in its pixel from the filter, x and y apart: a Blackman-Harris of width w over [-w, w] pixels, so
at 0.01 px it is centre sampling. A BOX measured the same at 0.01 px as at 1 px, the pixel's area
(bench/results/error_split_64.md; /work/shared/notes/blender-gpu-facts.md). Before issue 14 the
benchmark set a width of 0.01 and left the type at Blender's default Blackman-Harris: centre
samples, which is why its Cycles truth sat closer to the centre-sampled reference than to the
pixel-averaged one (docs/benchmarks.md, "Cycles validation and the error split").

Blender 5.0.1's Cycles renders a Volume object loaded from a .vdb file as almost empty (a few
stray pixels), whether the file was written here or saved by Blender itself, while the same
file renders in 4.5 and 5.0 renders Geometry Nodes volumes. So the benchmark renders Cycles
with Blender 4.5: this file also runs as a script under the 4.5 venv (``render_jobs``), where it
imports nothing from the add-on (only numpy, bpy and Blender's bundled modules). Blender 5.3.1
renders .vdb files again, with the voxels where OpenVDB puts them (half a voxel from where 4.5
puts them: ``bake_volume.HALF_VOXEL_SHIFT_BEFORE``); the grid written here is placed for 4.5.
"""

import json
import os
import sys
import time

import numpy as np

import bpy
from mathutils import Vector

if __package__:
    # The add-on's one voxeliser and VDB writer (Bake to Volume uses the same). In script mode
    # (``render_jobs`` under the Cycles venv) this file only renders the .vdb files made here.
    from .. import bake_volume
    from ..core.voxelize import grid_optical_depth, trilinear, voxelisation_error, voxelise  # noqa: F401

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CYCLES_BLENDER = "4.5"   # the Blender whose Cycles renders .vdb files (see the module docstring)
# (type, width in pixels): the truth's filter, the pixel's area as the references' box average;
# and Blender's default for a new scene, what a user's Cycles frame is filtered with.
PIXEL_FILTER = ("BOX", 1.0)
USER_PIXEL_FILTER = ("BLACKMAN_HARRIS", 1.5)


def write_vdb(path, grid, origin, voxel_size):
    """The grid as a .vdb placed for CYCLES_BLENDER's reader (bake_volume.write_vdb)."""
    bake_volume.write_vdb(path, grid, origin, voxel_size,
                          for_blender=tuple(int(part) for part in CYCLES_BLENDER.split(".")))


def bundled_modules():
    """Make Blender's bundled openvdb and OpenImageIO importable (module-mode bpy hides them)."""
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    path = os.path.join(bpy.utils.system_resource("PYTHON"), "lib", version, "site-packages")
    if path not in sys.path:
        sys.path.append(path)


# ---------------------------------------------------------------------------------------------
# The Blender scene shared by Cycles and EEVEE

def add_camera(scene, spec):
    """A perspective camera from ``spec`` (dict: location, target, lens, sensor, clip_start,
    clip_end, width, height), made the scene camera, the render size set to width x height."""
    data = bpy.data.cameras.new("bench_camera")
    data.lens = float(spec.get("lens", 50.0))
    data.sensor_width = float(spec.get("sensor", 36.0))
    data.sensor_fit = "AUTO"
    data.clip_start = float(spec.get("clip_start", 0.1))
    data.clip_end = float(spec.get("clip_end", 100.0))
    camera = bpy.data.objects.new("bench_camera", data)
    scene.collection.objects.link(camera)
    location = Vector(spec["location"])
    camera.location = location
    camera.rotation_mode = "QUATERNION"
    camera.rotation_quaternion = (Vector(spec["target"]) - location).to_track_quat("-Z", "Y")
    scene.camera = camera
    scene.render.resolution_x = int(spec["width"])
    scene.render.resolution_y = int(spec["height"])
    scene.render.resolution_percentage = 100
    scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
    return camera


def add_sun(scene, direction, strength, color=(1.0, 1.0, 1.0)):
    """A sun of angle 0 whose light travels along ``direction`` (the lamp's -Z)."""
    data = bpy.data.lights.new("bench_sun", "SUN")
    data.energy = float(strength)
    data.color = tuple(float(c) for c in color)
    data.angle = 0.0
    sun = bpy.data.objects.new("bench_sun", data)
    scene.collection.objects.link(sun)
    sun.rotation_mode = "QUATERNION"
    sun.rotation_quaternion = (-Vector(direction)).to_track_quat("Z", "Y")
    return sun


def material_nodes(material):
    """The node collection of a new ``material``: 4.5 gives it a tree only once use_nodes is set,
    5.x always has one (and warns that use_nodes is deprecated)."""
    if material.node_tree is None:
        material.use_nodes = True
    return material.node_tree.nodes


def add_volume(scene, vdb_path, albedo, anisotropy):
    """The .vdb as a Volume object with a Principled Volume of the particles' optics."""
    volume = bpy.data.volumes.new("bench_cloud")
    volume.filepath = str(vdb_path)
    volume.render.precision = "FULL"   # not half floats: the grid is the ground truth
    material = bpy.data.materials.new("bench_cloud")
    nodes = material_nodes(material)
    nodes.clear()
    shader = nodes.new("ShaderNodeVolumePrincipled")
    output = nodes.new("ShaderNodeOutputMaterial")
    material.node_tree.links.new(shader.outputs[0], output.inputs["Volume"])
    shader.inputs["Density"].default_value = 1.0
    shader.inputs["Density Attribute"].default_value = "density"
    shader.inputs["Color"].default_value = (*[float(a) for a in albedo], 1.0)
    shader.inputs["Absorption Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    shader.inputs["Anisotropy"].default_value = float(anisotropy)
    volume.materials.append(material)
    obj = bpy.data.objects.new("bench_cloud", volume)
    scene.collection.objects.link(obj)
    return obj


def uniform_world(color, strength=1.0):
    """None (no world: black) where ``color`` is None, else a World whose Background node is
    ``color`` (RGB) x ``strength``: a uniform sky from every direction (no ground)."""
    if color is None:
        return None
    world = bpy.data.worlds.new("bench_world")
    if bpy.app.version < (5, 0, 0):   # a 5.x world always has its nodes (use_nodes is deprecated)
        world.use_nodes = True
    background = next(node for node in world.node_tree.nodes if node.type == "BACKGROUND")
    background.inputs["Color"].default_value = (*[float(c) for c in color], 1.0)
    background.inputs["Strength"].default_value = float(strength)
    return world


def add_ground_plane(scene, height, size):
    """A square plane of side ``size`` at z = ``height`` (normal +Z) with a white Diffuse BSDF
    (the cloud-shadow validation's ground: docs/benchmarks.md "Cloud shadows")."""
    half = 0.5 * float(size)
    mesh = bpy.data.meshes.new("bench_ground")
    mesh.from_pydata([(-half, -half, height), (half, -half, height), (half, half, height), (-half, half, height)],
                     [], [(0, 1, 2, 3)])
    material = bpy.data.materials.new("bench_ground")
    nodes = material_nodes(material)
    nodes.clear()
    diffuse = nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    output = nodes.new("ShaderNodeOutputMaterial")
    material.node_tree.links.new(diffuse.outputs[0], output.inputs["Surface"])
    mesh.materials.append(material)
    obj = bpy.data.objects.new("bench_ground", mesh)
    scene.collection.objects.link(obj)
    return obj


def volume_scene(job):
    """A fresh scene holding the job's camera, sun and volume (the window shows it), and the
    job's uniform world where it has ``world_color`` (RGB, optional ``world_strength``)."""
    scene = bpy.data.scenes.new("bench_volume")
    if bpy.context.window is not None:
        bpy.context.window.scene = scene
    scene.world = uniform_world(job.get("world_color"), job.get("world_strength", 1.0))
    add_camera(scene, job["camera"])
    for light in job["lights"]:
        add_sun(scene, light["direction"], light["strength"], light.get("color", (1.0, 1.0, 1.0)))
    add_volume(scene, job["vdb"], job["albedo"], job["anisotropy"])
    if job.get("ground_plane"):   # {"height", "size"}: the medium over a white diffuse plane
        add_ground_plane(scene, job["ground_plane"]["height"], job["ground_plane"]["size"])
    # Cycles ray-marches the grid in steps of voxel size x this rate (4.5).
    scene.cycles.volume_step_rate = float(job.get("step_rate", 1.0))
    scene.cycles.volume_max_steps = 4096
    scene.render.film_transparent = True
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    settings = scene.render.image_settings
    settings.file_format = "OPEN_EXR"
    settings.color_mode = "RGBA"
    settings.color_depth = "32"
    set_pixel_filter(scene, job.get("pixel_filter", PIXEL_FILTER))
    return scene


def set_pixel_filter(scene, pixel_filter):
    """Cycles' pixel filter of ``scene``: ``(type, width in pixels)``, e.g. PIXEL_FILTER."""
    kind, width = pixel_filter
    scene.cycles.pixel_filter_type = str(kind)
    scene.cycles.filter_width = float(width)


def read_exr(path):
    """(H, W, 4) float32, row 0 at the bottom (GL order), as the renderers return."""
    bundled_modules()
    import OpenImageIO

    buf = OpenImageIO.ImageBuf(str(path))
    pixels = buf.get_pixels(OpenImageIO.FLOAT)
    if pixels is None or buf.has_error:
        raise RuntimeError(f"could not read {path}: {buf.geterror()}")
    return np.ascontiguousarray(pixels[::-1].astype(np.float32))


def render_cycles(scene, samples, seed, exr_path, threads=0, volume_bounces=0, pixel_filter=None):
    """Render ``scene`` with Cycles on the CPU; returns ``(image, seconds)`` (seconds: the whole
    ``render.render`` call, scene sync and volume load included). ``volume_bounces`` 0 is single
    scattering (the references' model); more is the multiple-scattering truth. ``pixel_filter``
    (type, width) replaces the scene's (``volume_scene`` sets PIXEL_FILTER)."""
    scene.render.engine = "CYCLES"
    cycles = scene.cycles
    cycles.device = "CPU"
    cycles.samples = int(samples)
    cycles.seed = int(seed)
    cycles.use_animated_seed = False
    cycles.use_adaptive_sampling = False
    cycles.use_denoising = False
    cycles.volume_bounces = int(volume_bounces)
    cycles.max_bounces = max(int(volume_bounces), cycles.max_bounces)
    if pixel_filter is not None:
        set_pixel_filter(scene, pixel_filter)
    cycles.sample_clamp_direct = 0.0
    cycles.sample_clamp_indirect = 0.0
    if threads:
        scene.render.threads_mode = "FIXED"
        scene.render.threads = int(threads)
    scene.render.filepath = str(exr_path)
    start = time.perf_counter()
    bpy.ops.render.render(write_still=True, scene=scene.name)
    seconds = time.perf_counter() - start
    return read_exr(exr_path), seconds


def points_to_volume_overlap(radius=0.5, separation=0.4, voxel_size=0.02):
    """Geometry Nodes "Points to Volume" on two overlapping points of density 1: the grid value
    in their overlap (2 would be a sum, 1 is a union) and the value where only one sphere is."""
    bundled_modules()
    import openvdb

    scene = bpy.data.scenes.new("bench_points_to_volume")
    mesh = bpy.data.meshes.new("bench_points")
    mesh.from_pydata([(-0.5 * separation, 0, 0), (0.5 * separation, 0, 0)], [], [])
    obj = bpy.data.objects.new("bench_points", mesh)
    scene.collection.objects.link(obj)
    tree = bpy.data.node_groups.new("bench_points_to_volume", "GeometryNodeTree")
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    node = tree.nodes.new("GeometryNodePointsToVolume")
    node.inputs["Density"].default_value = 1.0
    node.inputs["Radius"].default_value = radius
    mode = node.inputs.get("Resolution Mode")
    if mode is not None:          # 5.0: a menu socket
        mode.default_value = "Size"
    elif hasattr(node, "resolution_mode"):
        node.resolution_mode = "VOXEL_SIZE"
    node.inputs["Voxel Size"].default_value = voxel_size
    tree.links.new(tree.nodes.new("NodeGroupInput").outputs[0], node.inputs["Points"])
    tree.links.new(node.outputs[0], tree.nodes.new("NodeGroupOutput").inputs[0])
    obj.modifiers.new("bench", "NODES").node_group = tree
    previous = bpy.context.window.scene
    bpy.context.window.scene = scene
    depsgraph = bpy.context.evaluated_depsgraph_get()
    path = os.path.join(bpy.app.tempdir or "/tmp", "bench_points_to_volume.vdb")
    for instance in depsgraph.object_instances:
        if instance.object.type == "VOLUME":
            instance.object.data.grids.load()
            instance.object.data.grids.save(path)
            break
    grid = openvdb.read(path, "density")
    accessor = grid.getConstAccessor()
    value_at = lambda x: float(accessor.getValue(grid.transform.worldToIndexCellCentered((x, 0.0, 0.0))))
    result = {"overlap_density": value_at(0.0),
              "single_density": value_at(-0.5 * separation - 0.5 * (radius - 0.5 * separation) - 0.05),
              "voxel_size": float(grid.transform.voxelSize()[0])}
    bpy.context.window.scene = previous
    bpy.data.scenes.remove(scene)
    os.remove(path)
    return result


def cycles_python():
    """The Python of the venv whose Blender renders the Cycles jobs (BENCH_CYCLES_PYTHON overrides)."""
    return os.environ.get("BENCH_CYCLES_PYTHON", os.path.join(REPO, f".venv-{CYCLES_BLENDER}", "bin", "python"))


def run_cycles_jobs(jobs, jobs_path, timeout=3600):
    """Render ``jobs`` (see ``render_jobs``) in a separate Blender process; returns its result
    dict (``blender`` version, per render ``exr`` and ``seconds``)."""
    import subprocess

    out_path = str(jobs_path) + ".out.json"
    if os.path.exists(out_path):
        os.remove(out_path)
    with open(jobs_path, "w") as f:
        json.dump(jobs, f)
    completed = subprocess.run([cycles_python(), os.path.abspath(__file__), str(jobs_path)],
                               capture_output=True, text=True, timeout=timeout)
    if completed.returncode != 0 or not os.path.exists(out_path):
        raise RuntimeError(f"Cycles jobs failed (exit {completed.returncode}):\n{completed.stderr[-3000:]}")
    with open(out_path) as f:
        return json.load(f)


# ---------------------------------------------------------------------------------------------
# Script mode: render the jobs of a JSON file (run by the benchmark under Blender 4.5)

def render_jobs(jobs_path):
    """Each job (dict): vdb, camera, lights, albedo, anisotropy, optional ground_plane, and ``renders``: a list of
    {samples, seed, exr, optional volume_bounces, optional pixel_filter [type, width]}. Writes ``<jobs_path>.out.json``: per render its seconds, and Blender's
    version."""
    with open(jobs_path) as f:
        jobs = json.load(f)
    results = {"blender": bpy.app.version_string, "renders": []}
    threads = int(os.environ.get("BENCH_CYCLES_THREADS", "0"))
    for job in jobs:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        scene = volume_scene(job)
        for render in job["renders"]:
            _, seconds = render_cycles(scene, render["samples"], render["seed"], render["exr"], threads,
                                       render.get("volume_bounces", 0), render.get("pixel_filter"))
            results["renders"].append({"exr": render["exr"], "seconds": seconds})
    with open(str(jobs_path) + ".out.json", "w") as f:
        json.dump(results, f)


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--points-to-volume":
        with open(sys.argv[2], "w") as f:
            json.dump({"blender": bpy.app.version_string, **points_to_volume_overlap()}, f)
    else:
        render_jobs(sys.argv[1])
    sys.stdout.flush()
    os._exit(0)
