"""The scripting API and the bpy -> core bridge, against real Blender data (and the GPU for render_frame)."""

import math

import bpy
import numpy as np
import pytest
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector

from impostor_clouds import api, scene_bridge
from impostor_clouds.core.model import CloudError
from impostor_clouds.core.particles import axis_rotation_matrix
from scene_builders import add_camera, add_light, primitive_cube, render_size

pytestmark = pytest.mark.usefixtures("addon")


def _depsgraph():
    return bpy.context.evaluated_depsgraph_get()


def _emitter(count=40, frame_start=1, frame_end=1, lifetime=100, size_random=0.0):
    """A plane emitting ``count`` particles upward (normal velocity, no gravity)."""
    bpy.ops.mesh.primitive_plane_add(size=2)
    plane = bpy.context.object
    plane.modifiers.new("particles", "PARTICLE_SYSTEM")
    settings = plane.particle_systems[0].settings
    settings.count, settings.frame_start, settings.frame_end = count, frame_start, frame_end
    settings.lifetime, settings.size_random = lifetime, size_random
    settings.normal_factor = 1.0
    settings.effector_weights.gravity = 0.0
    return plane


def _alive_particles(obj):
    particles = obj.evaluated_get(_depsgraph()).particle_systems[0].particles
    return [(i, np.array(p.location), p.size) for i, p in enumerate(particles) if p.alive_state == "ALIVE"]


# -- create_cloud and block sets ----------------------------------------------------------------

def test_cube_becomes_a_volume_cloud_filling_it():
    cube = primitive_cube(size=2.0, location=(3, 0, 0))
    assert api.create_cloud(cube, block_radius=0.25, density=5.0) is cube
    assert cube.impostor_cloud.enabled and cube.impostor_cloud.source == "VOLUME"
    blocks = scene_bridge.block_set(cube, _depsgraph())
    # Spacing 0.25 in a 2-unit cube: about 8^3 lattice points, all inside.
    assert 300 < len(blocks) <= 9 ** 3
    assert np.all(np.abs(blocks.centers - [3, 0, 0]) < 1.0)
    assert np.allclose(blocks.scales, 0.25)
    # Unit-density prototypes, the cloud's density carried per instance (a density change keeps them).
    assert blocks.prototypes[0].densities.mean() == pytest.approx(1.0, rel=0.1)
    assert np.allclose(blocks.density_scales, 5.0)
    assert api.expand_particles(cube)["densities"].mean() == pytest.approx(5.0, rel=0.1)


def test_volume_blocks_move_and_turn_rigidly_with_the_object():
    cube = primitive_cube()
    api.create_cloud(cube, block_radius=0.4)
    before = scene_bridge.block_set(cube, _depsgraph())
    cube.location = (1.0, -2.0, 0.5)
    cube.rotation_euler = (0.0, 0.0, 0.3)
    after = scene_bridge.block_set(cube, _depsgraph())
    turn = axis_rotation_matrix([0, 0, 1], 0.3)
    assert np.allclose(after.centers, before.centers @ turn.T + [1.0, -2.0, 0.5], atol=1e-5)
    for p_before, p_after in zip(before.prototypes, after.prototypes):
        assert np.allclose(p_after.rotation, turn @ p_before.rotation, atol=1e-5)


def test_volume_fill_follows_the_object_scale():
    cube = primitive_cube()
    api.create_cloud(cube, block_radius=0.5)
    small = len(scene_bridge.block_set(cube, _depsgraph()))
    cube.scale = (2.0, 2.0, 2.0)
    large = scene_bridge.block_set(cube, _depsgraph())
    assert len(large) > 5 * small
    assert np.abs(large.centers).max() > 1.2


def test_unchanged_cloud_gives_the_same_block_set_object():
    cube = primitive_cube()
    api.create_cloud(cube)
    first = scene_bridge.block_set(cube, _depsgraph())
    assert scene_bridge.block_set(cube, _depsgraph()) is first
    assert scene_bridge.merged_block_set([cube], _depsgraph()) is scene_bridge.merged_block_set([cube], _depsgraph())


def test_open_mesh_as_volume_is_refused_and_nothing_changes():
    bpy.ops.mesh.primitive_plane_add(size=2)
    plane = bpy.context.object
    with pytest.raises(CloudError, match="not closed"):
        api.create_cloud(plane, density=7.0)
    assert not plane.impostor_cloud.enabled
    assert plane.impostor_cloud.density == pytest.approx(2.0)


def test_empty_and_non_finite_meshes_and_non_meshes_are_refused():
    empty_mesh = bpy.data.objects.new("Empty mesh", bpy.data.meshes.new("Empty mesh"))
    bpy.context.scene.collection.objects.link(empty_mesh)
    with pytest.raises(CloudError, match="empty"):
        api.create_cloud(empty_mesh)
    broken = primitive_cube()
    broken.data.vertices[0].co = (math.nan, 0.0, 0.0)
    with pytest.raises(CloudError, match="NaN"):
        api.create_cloud(broken)
    nothing = bpy.data.objects.new("Empty", None)
    bpy.context.scene.collection.objects.link(nothing)
    with pytest.raises(CloudError, match="not a mesh"):
        api.create_cloud(nothing)
    with pytest.raises(CloudError, match="no particle system"):
        api.create_cloud(primitive_cube(), source="PARTICLES")


def test_particle_blocks_follow_the_particles():
    plane = _emitter(count=30, size_random=0.5)
    assert api.create_cloud(plane, block_radius=0.3).impostor_cloud.source == "PARTICLES"
    scene = bpy.context.scene
    particle_size = plane.particle_systems[0].settings.particle_size
    for frame in (2, 6, 12):
        scene.frame_set(frame)
        alive = _alive_particles(plane)
        blocks = scene_bridge.block_set(plane, _depsgraph())
        assert len(blocks) == len(alive) == 30
        assert np.allclose(blocks.centers, [location for _, location, _ in alive], atol=1e-6)
        assert np.allclose(blocks.scales, [0.3 * size / particle_size for _, _, size in alive], rtol=1e-5)
    assert blocks.centers[:, 2].min() > 0.05   # they rose off the plane: these are frame 12 positions


def test_particles_keep_their_prototype_while_alive_and_dead_ones_are_dropped():
    plane = _emitter(count=40, frame_start=1, frame_end=20, lifetime=6)
    api.create_cloud(plane)
    scene = bpy.context.scene
    ids = {}
    for frame in (8, 10):
        scene.frame_set(frame)
        alive = _alive_particles(plane)
        blocks = scene_bridge.block_set(plane, _depsgraph())
        assert 0 < len(blocks) == len(alive) < 40
        ids[frame] = dict(zip([index for index, _, _ in alive], blocks.prototype_ids))
    common = set(ids[8]) & set(ids[10])
    assert common and all(ids[8][i] == ids[10][i] for i in common)


def test_no_alive_particles_is_an_error():
    plane = _emitter(frame_start=5, frame_end=5)
    api.create_cloud(plane)
    bpy.context.scene.frame_set(1)
    with pytest.raises(CloudError, match="no alive particles"):
        scene_bridge.block_set(plane, _depsgraph())


def test_swirl_turns_the_cloud_about_the_object_z_axis():
    cube = primitive_cube(location=(1.0, 0.0, 0.0))
    api.create_cloud(cube, block_radius=0.5)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 24, 1.0
    scene.frame_set(12)   # half a second
    still = scene_bridge.block_set(cube, _depsgraph())
    cube.impostor_cloud.swirl_speed = math.pi   # half a turn per second: a quarter turn now
    turned = scene_bridge.block_set(cube, _depsgraph())
    turn = axis_rotation_matrix([0, 0, 1], math.pi / 2)
    assert np.allclose(turned.centers, (still.centers - [1, 0, 0]) @ turn.T + [1, 0, 0], atol=1e-6)


def test_expand_particles_gives_b_particles_per_block():
    cube = primitive_cube()
    api.create_cloud(cube, particles_per_block=23, block_radius=0.5)
    blocks = scene_bridge.block_set(cube, _depsgraph())
    flat = api.expand_particles(cube)
    assert flat["positions"].shape == (23 * len(blocks), 3)
    assert flat["radii"].shape == (23 * len(blocks),)
    assert np.all(np.abs(flat["positions"]) < 1.0 + 0.5 * 1.0 + 1e-6)


def test_remove_cloud_restores_the_defaults():
    cube = primitive_cube()
    api.create_cloud(cube, density=9.0)
    api.remove_cloud(cube)
    assert not cube.impostor_cloud.enabled
    assert cube.impostor_cloud.density == pytest.approx(2.0)
    assert scene_bridge.cloud_objects(bpy.context.scene) == []


def test_refresh_cloud_rebuilds_from_the_edited_mesh_and_refuses_a_non_cloud():
    cube = primitive_cube()
    api.create_cloud(cube)
    before = api.refresh_cloud(cube)
    assert before == len(scene_bridge.block_set(cube, _depsgraph()))
    for vertex in cube.data.vertices:
        vertex.co *= 2.0
    cube.data.update()
    assert api.refresh_cloud(cube) > 4 * before
    api.remove_cloud(cube)
    with pytest.raises(CloudError, match="is not a cloud"):
        api.refresh_cloud(cube)


# -- camera and lights --------------------------------------------------------------------------

@pytest.mark.parametrize("ortho", [False, True])
def test_view_matches_blenders_own_projection(ortho):
    scene = bpy.context.scene
    camera = add_camera((4.0, -5.0, 3.0), (1.1, 0.0, 0.7))
    camera.data.lens = 35.0
    render_size(160, 90)
    camera.data.shift_x, camera.data.shift_y = 0.1, -0.05
    if ortho:
        camera.data.type, camera.data.ortho_scale = "ORTHO", 6.0
    depsgraph = _depsgraph()
    view = scene_bridge.view_from_camera(scene, camera, 160, 90, depsgraph)
    for point in ([0.0, 0.0, 0.0], [1.0, 0.5, -0.3], [-0.7, 1.2, 0.8]):
        clip = view.projection_matrix @ view.view_matrix @ np.array([*point, 1.0])
        ndc = clip[:3] / clip[3]
        expected = world_to_camera_view(scene, camera, Vector(point))
        assert np.allclose((ndc[:2] + 1.0) / 2.0, expected[:2], atol=1e-5)
        assert -(view.view_matrix @ np.array([*point, 1.0]))[2] == pytest.approx(expected[2], abs=1e-5)
    assert view.is_perspective == (not ortho)
    with pytest.raises(CloudError):
        scene_bridge.view_from_camera(scene, add_light(), 64, 64, depsgraph)


def test_sun_lights_take_colour_times_strength_and_the_lamp_direction():
    scene = bpy.context.scene
    add_light(name="Key", rotation=(0.0, math.radians(90), 0.0), energy=3.0, color=(1.0, 0.5, 0.25))
    add_light("POINT", name="Point", energy=100.0)
    add_light(name="Off in renders", energy=1.0).hide_render = True
    hidden_in_viewport = add_light(name="Eye off", energy=2.0)
    hidden_in_viewport.hide_set(True)
    hidden_collection = bpy.data.collections.new("Excluded")
    scene.collection.children.link(hidden_collection)
    excluded = bpy.data.objects.new("Excluded sun", bpy.data.lights.new("Excluded sun", "SUN"))
    hidden_collection.objects.link(excluded)
    bpy.context.view_layer.layer_collection.children["Excluded"].exclude = True

    lights = scene_bridge.sun_lights(scene, _depsgraph())
    assert len(lights) == 2   # Eye off and Key: the eye only hides it in the viewport
    key = lights[1]
    assert np.allclose(key.radiance, [3.0, 1.5, 0.75])
    # -Z of a lamp turned 90 degrees about Y points along -X.
    assert np.allclose(key.direction, [-1.0, 0.0, 0.0], atol=1e-6)
    viewport = scene_bridge.sun_lights(scene, _depsgraph(), for_viewport=True)
    # The viewport: the eye hides "Eye off", the render toggle does not hide "Off in renders".
    assert [light.radiance[0] for light in viewport] == pytest.approx([3.0, 1.0])


# -- render_frame -------------------------------------------------------------------------------

def _cube_scene():
    cube = primitive_cube(size=1.0)
    api.create_cloud(cube, block_radius=0.25, particle_radius=0.12, density=8.0,
                     impostor_resolution=16, prototype_count=2, rotations_per_prototype=2)
    camera = add_camera((0.0, -6.0, 0.0), (math.pi / 2, 0.0, 0.0))
    render_size(64, 64)
    add_light(rotation=(0.4, 0.3, 0.0), energy=3.0)
    return cube, camera


def test_render_frame_covers_the_cube_and_nothing_far_outside():
    cube, camera = _cube_scene()
    image, info = api.render_frame(bpy.context.scene)
    assert image.shape == (64, 64, 4) and image.dtype == np.float32
    assert np.all(np.isfinite(image))
    view = scene_bridge.view_from_camera(bpy.context.scene, camera, 64, 64, _depsgraph())
    centre = view.projection_matrix @ view.view_matrix @ np.array([0.0, 0.0, 0.0, 1.0])
    x, y = ((centre[:2] / centre[3] + 1.0) / 2.0 * 64).astype(int)
    assert image[y, x, 3] > 0.5                          # the cube's middle is covered
    assert image[:6, :, 3].max() == 0.0 and image[:, -6:, 3].max() == 0.0   # corners far outside: empty
    # Lit, and premultiplied: single scattering of an isotropic cloud is at most albedo x radiance / 4 pi.
    assert image[..., :3].max() > 0.0
    assert np.all(image[..., :3] <= 0.9 * 3.0 / (4.0 * math.pi) * image[..., 3:] + 1e-4)
    assert info["clouds"] == [cube.name] and info["lights"] == 1
    assert info["blocks"] > 0 and info["particles"] == info["blocks"] * cube.impostor_cloud.particles_per_block
    assert {"blocks", "impostor", "light", "gather"} <= set(info["timings"])


def test_render_frame_uses_the_given_size_and_camera():
    _cube_scene()
    image, info = api.render_frame(bpy.context.scene, width=48, height=32)
    assert image.shape == (32, 48, 4) and (info["width"], info["height"]) == (48, 32)
    bpy.context.scene.render.resolution_percentage = 50
    assert api.render_frame(bpy.context.scene)[0].shape == (32, 32, 4)


def test_render_frame_errors():
    scene = bpy.context.scene
    with pytest.raises(CloudError, match="camera"):
        api.render_frame(scene)
    add_camera((0, -5, 0), (math.pi / 2, 0, 0))
    render_size(64, 64)
    with pytest.raises(CloudError, match="no visible cloud"):
        api.render_frame(scene)
    _cube_scene()
    with pytest.raises(CloudError, match="size"):
        api.render_frame(scene, width=0, height=10)


def test_two_clouds_keep_their_own_settings_and_share_the_scenes():
    """Each cloud's settings hold for its own blocks; the frame-wide ones are the scene's, for both
    (before, the switches came from the first cloud by name and the second's were ignored)."""
    left = primitive_cube(size=1.0, location=(-1.2, 0.0, 0.0))
    right = primitive_cube(size=1.0, location=(1.2, 0.0, 0.0))
    api.create_cloud(left, block_radius=0.25, density=8.0, albedo=(0.9, 0.2, 0.2), impostor_resolution=16)
    api.create_cloud(right, block_radius=0.25, density=0.02, albedo=(0.2, 0.2, 0.9), impostor_resolution=32)
    add_camera((0.0, -8.0, 0.0), (math.pi / 2, 0.0, 0.0))
    render_size(96, 48)
    add_light(rotation=(0.4, 0.3, 0.0), energy=3.0)
    scene = bpy.context.scene
    api.set_render_settings(scene, gather_mode="PAPER")   # the frame-wide switch below is the paper's
    plain, info = api.render_frame(scene)
    halves = plain[:, :48], plain[:, 48:]
    red, blue = (half[..., :3].sum(axis=(0, 1)) for half in halves)
    assert red[0] > 3.0 * red[2] and blue[2] > 3.0 * blue[0]              # each its own albedo
    assert halves[0][..., 3].sum() > 1.5 * halves[1][..., 3].sum()         # and its own density
    assert info["counters"]["impostor"] == "ran"
    api.set_render_settings(scene, self_shadowing=True)
    shadowed, _ = api.render_frame(scene)
    # The switch darkens both: the dense one clearly, the thin one (optical radius 0.002) a little.
    assert shadowed[:, :48, :3].sum() < 0.9 * plain[:, :48, :3].sum()
    assert shadowed[:, 48:, :3].sum() < plain[:, 48:, :3].sum()
    with pytest.raises(CloudError, match="self_shadowing is a scene setting"):
        api.create_cloud(right, self_shadowing=False)
