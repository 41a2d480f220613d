"""Blender objects the tests build their scenes from, each linked into the current scene."""

import bpy

from impostor_clouds import api

# A closed cube of side 2 about the origin.
CUBE_VERTICES = [(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
CUBE_FACES = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]


def mesh_object(name, vertices, faces):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(vertices, [], faces)
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def cube(name="Cube"):
    return mesh_object(name, CUBE_VERTICES, CUBE_FACES)


def primitive_cube(size=2.0, location=(0.0, 0.0, 0.0), name=None):
    """Blender's own Add > Mesh > Cube: the active object afterwards."""
    bpy.ops.mesh.primitive_cube_add(size=size, location=location)
    obj = bpy.context.object
    if name is not None:
        obj.name = name
    return obj


def emitter(count, name="Emitter"):
    """A cube emitting ``count`` particles at frame 1 that stay put (no velocity, no gravity);
    the scene at frame 2."""
    obj = cube(name)
    obj.modifiers.new("particles", "PARTICLE_SYSTEM")
    settings = obj.particle_systems[0].settings
    settings.count = count
    settings.frame_start = settings.frame_end = 1
    settings.lifetime = 100
    settings.normal_factor = 0.0
    settings.effector_weights.gravity = 0.0
    bpy.context.scene.frame_set(2)
    return obj


def add_camera(location=(0.0, 0.0, 0.0), rotation=(0.0, 0.0, 0.0), name="Camera"):
    """A camera at ``location`` turned by the Euler angles ``rotation``: the scene's camera."""
    scene = bpy.context.scene
    obj = bpy.data.objects.new(name, bpy.data.cameras.new(name))
    scene.collection.objects.link(obj)
    obj.location, obj.rotation_euler = location, rotation
    scene.camera = obj
    return obj


def add_light(kind="SUN", name="Sun", rotation=(0.0, 0.0, 0.0), energy=10.0, color=(1.0, 1.0, 1.0)):
    """A lamp; the defaults are those of a new lamp in Blender."""
    obj = bpy.data.objects.new(name, bpy.data.lights.new(name, kind))
    bpy.context.scene.collection.objects.link(obj)
    obj.rotation_euler = rotation
    obj.data.energy, obj.data.color = energy, color
    return obj


def render_size(width, height):
    """The scene renders ``width`` x ``height`` pixels."""
    render = bpy.context.scene.render
    render.resolution_x, render.resolution_y = width, height
    render.resolution_percentage = 100


def cube_cloud_scene(size=64, **settings):
    """A cube cloud named "Cloud" (``settings``: its cloud settings), a camera on -Y a little above
    it, a sun; ``size`` x ``size`` Workbench renders (fast)."""
    scene = bpy.context.scene
    scene.render.engine = "BLENDER_WORKBENCH"
    render_size(size, size)
    api.create_cloud(cube("Cloud"), **settings)
    add_camera((0.0, -7.0, 1.5), (1.35, 0.0, 0.0))
    add_light(rotation=(0.6, 0.2, 0.3), energy=3.0)
    bpy.context.view_layer.update()
    return scene
