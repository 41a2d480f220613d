"""Bake to Volume: a cloud's summed particle density as OpenVDB files and a Volume object, so
Cycles and EEVEE render the same medium for final frames.

Each frame's world particles (``api.expand_particles``) are voxelised by ``core.voxelize`` (the
one voxeliser, the benchmark's too) and written through Blender's bundled ``openvdb`` as the
float grid "density" (extinction per world unit), atomically. One frame is one .vdb file, a
frame range a numbered sequence. The Volume object shows the file (or sequence) with a Principled
Volume material: Density 1 times the grid, Color the cloud's albedo, Absorption Color black (so
absorption = density x (1 - albedo)), Anisotropy the cloud's g: the model the add-on renders.
A shadow caster (``shadow_caster``) is such an object seen by shadow rays only: native_render.py
makes one per cloud for a Cycles job, so Blender's own render casts the clouds' shadows.
"""

import os

import bpy
import numpy as np

from . import scene_bridge
from .bundled import bundled_module
from .compositing import atomic_output
from .core import particles, voxelize
from .core.model import CloudError

GRID = "density"

# The default voxel is a quarter of the particle radius: about 2 % optical-depth error along
# camera rays (docs/benchmarks.md, voxelisation table: h = r/4 to r/5 gave 1.8 to 3.7 %).
VOXELS_PER_PARTICLE_RADIUS = 4
# A shadow caster's voxel: half the radius. Shadows are soft, so it casts them as well as r/4
# (tests/test_native_render.py's plane against Cycles: mean error 3.7 % at r/2, 3.8 % / 3.6 % at
# r/4, bpy 4.5.17 / 5.3.1) for 8x fewer voxels (12800 particles: 0.7 s a frame instead of 1.6 s).
SHADOW_VOXELS_PER_PARTICLE_RADIUS = 2


# Where Blender puts a VDB voxel's value, by the Blender that reads the file (measured with
# tests/test_bake_volume.py's Cycles render, 32x32, 128 spp, h = r/4: alpha relative RMSE against
# the continuous reference 3.8 % placed right, 7.1 % half a voxel off, in both versions):
# bpy 4.5.17 at the centre of index cell [i, i + 1), half a voxel beyond the OpenVDB convention
# (index i = voxel centre); bpy 5.3.1 at the OpenVDB convention.
HALF_VOXEL_SHIFT_BEFORE = (5, 0, 0)


def write_vdb(path, grid, origin, voxel_size, for_blender=None):
    """Write ``grid`` as the float grid "density" of a fog volume, atomically, so that the
    Blender ``for_blender`` (a version tuple; default the running one) renders voxel (i, j, k)
    centred on ``origin + voxel_size * (i, j, k)`` (see HALF_VOXEL_SHIFT_BEFORE)."""
    openvdb = bundled_module("openvdb")
    version = tuple(for_blender or bpy.app.version)
    shift = 0.5 * float(voxel_size) if version < HALF_VOXEL_SHIFT_BEFORE else 0.0
    vdb_grid = openvdb.FloatGrid()
    vdb_grid.copyFromArray(np.ascontiguousarray(grid, dtype=np.float32), ijk=(0, 0, 0), tolerance=0.0)
    vdb_grid.name = GRID
    vdb_grid.gridClass = openvdb.GridClass.FOG_VOLUME
    transform = openvdb.createLinearTransform(voxelSize=float(voxel_size))
    transform.postTranslate(tuple(float(x) - shift for x in origin))
    vdb_grid.transform = transform
    with atomic_output(path) as temporary:
        openvdb.write(str(temporary), grids=[vdb_grid])


def read_vdb(path):
    """``(grid (nx, ny, nz) float32, origin, voxel_size)`` of a file ``write_vdb`` wrote (tests, checks)."""
    openvdb = bundled_module("openvdb")
    vdb_grid = openvdb.read(str(path), GRID)
    (lo, hi) = vdb_grid.evalActiveVoxelBoundingBox()
    shape = tuple(int(b - a + 1) for a, b in zip(lo, hi))
    grid = np.zeros(shape, dtype=np.float32)
    vdb_grid.copyToArray(grid, ijk=lo)
    voxel_size = float(vdb_grid.transform.voxelSize()[0])
    shift = 0.5 * voxel_size if tuple(bpy.app.version) < HALF_VOXEL_SHIFT_BEFORE else 0.0
    origin = np.array(vdb_grid.transform.indexToWorld(tuple(float(i) for i in lo))) + shift
    return grid, origin, voxel_size


def frame_path(folder, name, frame):
    """The .vdb of one baked frame: ``folder/name_NNNN.vdb``."""
    return os.path.join(folder, f"{bpy.path.clean_name(name)}_{frame:04d}.vdb")


def bake_estimate(particles, voxel_size):
    """``core.voxelize.estimate`` of the cloud's particles (voxel count and file size) at ``voxel_size``."""
    return voxelize.estimate(particles["positions"], particles["radii"], voxel_size)


def bake_frame(particles, voxel_size, path):
    """Voxelise one frame's particles and write them to ``path``; returns the grid's integral
    (sum of voxel density times voxel volume, the same as the particles' sum of tau x volume)."""
    grid, origin = voxelize.voxelise(particles["positions"], particles["radii"], particles["densities"], voxel_size,
                                     smooth=particles.get("smooth"))
    write_vdb(path, grid, origin, voxel_size)
    return float(grid.sum(dtype=np.float64) * float(voxel_size) ** 3)


def _principled_volume(name, albedo, anisotropy):
    material = bpy.data.materials.new(name)
    if bpy.app.version < (5, 0, 0):   # 5.0 gives every material its node tree (use_nodes deprecated)
        material.use_nodes = True
    nodes = material.node_tree.nodes
    nodes.clear()
    shader = nodes.new("ShaderNodeVolumePrincipled")
    output = nodes.new("ShaderNodeOutputMaterial")
    output.location = (300, 0)
    material.node_tree.links.new(shader.outputs[0], output.inputs["Volume"])
    shader.inputs["Density"].default_value = 1.0
    shader.inputs["Density Attribute"].default_value = GRID
    shader.inputs["Color"].default_value = (*[float(a) for a in albedo], 1.0)
    shader.inputs["Absorption Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    shader.inputs["Anisotropy"].default_value = float(anisotropy)
    return material


def default_voxel_size(obj, per_radius=VOXELS_PER_PARTICLE_RADIUS):
    """The bake's default voxel edge for cloud ``obj``: its particle radius / ``per_radius``."""
    return obj.impostor_cloud.particle_radius / per_radius


def volume_object(cloud, first_path, frames, name=None, relative=True):
    """A new Volume object beside ``cloud`` showing the baked file (or, for several ``frames``, the
    sequence starting at ``first_path``) with the cloud's optics; linked to the cloud's collections.
    The path is stored relative to the .blend unless ``relative`` is False."""
    frames = list(frames)
    name = name or f"{cloud.name} Volume"
    volume = bpy.data.volumes.new(name)
    volume.filepath = bpy.path.relpath(first_path) if bpy.data.filepath and relative else first_path
    volume.render.precision = "FULL"   # not half floats: thin parts of a cloud matter
    if len(frames) > 1:
        volume.is_sequence = True
        volume.frame_start = frames[0]
        volume.frame_duration = len(frames)
        volume.frame_offset = frames[0] - 1      # file numbers are the scene frames
        volume.sequence_mode = "CLIP"
    settings = cloud.impostor_cloud
    volume.materials.append(_principled_volume(name, settings.albedo, settings.anisotropy))
    obj = bpy.data.objects.new(name, volume)
    for collection in cloud.users_collection:
        collection.objects.link(obj)
    return obj


def check_size(obj, voxel_size):
    """CloudError for a voxel size that is not positive or gives too many voxels (at the current frame)."""
    voxelize.check_size(bake_estimate(cloud_particles(obj), voxel_size)["shape"], voxel_size)


def check_folder(folder):
    """Raise CloudError unless ``folder`` exists or can be made, and is writable (makes it)."""
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as error:
        raise CloudError(f"cannot create the bake folder {folder}: {error.strerror}; choose another folder") from None
    if not os.access(folder, os.W_OK):
        raise CloudError(f"the bake folder {folder} is not writable: choose another folder")


def cloud_particles(obj):
    """The cloud's world particles at the current frame (see ``core.particles.expand_particles``)."""
    return particles.expand_particles(scene_bridge.block_set(obj, bpy.context.evaluated_depsgraph_get()))


def bake_current_frame(scene, obj, frame, folder, voxel_size):
    """Bake ``obj`` at ``frame`` into ``frame_path(folder, obj.name, frame)``; returns the grid's integral."""
    if scene.frame_current != frame:
        scene.frame_set(frame)
    return bake_frame(cloud_particles(obj), voxel_size, frame_path(folder, obj.name, frame))


def bake(scene, obj, folder, voxel_size, frames):
    """Bake ``frames`` of cloud ``obj`` into ``folder`` (made if missing) and add the Volume
    object; returns ``(volume object, {frame: grid integral})``. The scene's frame is restored."""
    frames = list(frames)
    if not frames:
        raise CloudError("no frames to bake: give at least one frame")
    check_size(obj, voxel_size)
    check_folder(folder)
    previous = scene.frame_current
    integrals = {}
    try:
        for frame in frames:
            integrals[frame] = bake_current_frame(scene, obj, frame, folder, voxel_size)
    finally:
        scene.frame_set(previous)
    return volume_object(obj, frame_path(folder, obj.name, frames[0]), frames), integrals


# Cycles ray types a shadow caster is invisible to: it only blocks shadow rays (the add-on draws
# the cloud itself, and its own light bounced off the cloud).
_UNSEEN_RAYS = ("visible_camera", "visible_diffuse", "visible_glossy", "visible_transmission",
                "visible_volume_scatter")


def shadow_caster(cloud, folder, frames):
    """A Volume object "<cloud> Shadow Caster" showing the .vdb sequence ``frame_path(folder, cloud.name,
    frame)`` for ``frames`` (files written later, by ``bake_current_frame``) that only casts shadows: the
    medium the add-on renders, blocking the scene's lights in Blender's own render."""
    frames = list(frames)
    first = frame_path(folder, cloud.name, frames[0])
    # Absolute: a temporary folder, maybe on another drive than the .blend.
    obj = volume_object(cloud, first, frames, name=f"{cloud.name} Shadow Caster", relative=False)
    for ray in _UNSEEN_RAYS:
        setattr(obj, ray, False)
    obj.visible_shadow = True
    obj.hide_select = True
    return obj


def remove_volume_object(obj):
    """Remove ``obj`` (a Volume object ``volume_object`` made) with its volume and materials: nothing
    of it stays in the file."""
    volume = obj.data
    materials = [material for material in volume.materials if material is not None]
    bpy.data.objects.remove(obj)
    if volume.users == 0:
        bpy.data.volumes.remove(volume)
    for material in materials:
        if material.users == 0:
            bpy.data.materials.remove(material)
