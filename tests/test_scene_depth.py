"""Scene depth: our triangles and matrices against Blender's own render of the same meshes."""

import math

import bpy
import numpy as np
import pytest

from impostor_clouds.compositing import render_scene, render_triangles
from impostor_clouds.gpu_shaders.scene_depth_pass import SceneDepthPass
from impostor_clouds.scene_bridge import view_from_camera
from impostor_clouds.scene_depth import opaque_triangles
from scene_builders import add_camera


def _workbench_silhouette_scene():
    """A monkey, a subdivided cube (finer in renders than in the viewport) with an array
    modifier, a collection instance of a cone, a sphere hidden from renders and a torus hidden
    only in the viewport; a flat Workbench render without anti-aliasing."""
    scene = bpy.context.scene
    bpy.ops.mesh.primitive_monkey_add(location=(-0.6, 0.0, 0.2), rotation=(0.3, 0.2, 0.1))
    bpy.ops.mesh.primitive_cube_add(size=0.6, location=(0.9, 0.8, -0.6))
    cube = bpy.context.object
    subsurf = cube.modifiers.new("subsurf", "SUBSURF")
    subsurf.levels, subsurf.render_levels = 0, 2
    array = cube.modifiers.new("array", "ARRAY")
    array.count = 3
    array.relative_offset_displace = (0.0, 0.0, 1.6)
    bpy.ops.mesh.primitive_cone_add(radius1=0.4, depth=0.8, location=(0.0, 0.0, 0.0))
    cone = bpy.context.object
    group = bpy.data.collections.new("instanced")
    group.objects.link(cone)
    scene.collection.objects.unlink(cone)
    empty = bpy.data.objects.new("instancer", None)
    empty.instance_type = "COLLECTION"
    empty.instance_collection = group
    empty.location = (1.2, -0.5, 0.9)
    empty.rotation_euler = (0.5, 0.0, 0.7)
    scene.collection.objects.link(empty)
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.3, location=(-1.0, -0.5, -0.8))
    bpy.context.object.hide_render = True
    bpy.ops.mesh.primitive_torus_add(major_radius=0.5, minor_radius=0.15, location=(-1.4, -0.5, 0.9))
    bpy.context.object.hide_viewport = True
    camera = add_camera((0.4, -6.0, 0.5), (math.radians(88), 0.0, math.radians(3)), name="camera")
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.render_aa = "OFF"
    scene.render.film_transparent = True
    scene.render.resolution_percentage = 100
    return scene, camera


@pytest.mark.parametrize("case", [
    dict(name="perspective", size=(64, 48)),
    dict(name="orthographic", size=(56, 72), ortho=True),
    dict(name="non-square pixels", size=(64, 64), aspect=(1.0, 2.0)),
    dict(name="lens shift", size=(80, 40), shift=(0.2, -0.1)),
    dict(name="orthographic, shift, wide pixels", size=(64, 64), ortho=True, shift=(0.1, 0.3), aspect=(2.0, 1.0)),
], ids=lambda case: case["name"])
def test_silhouette_matches_blender_render_exactly(case):
    scene, camera = _workbench_silhouette_scene()
    width, height = case["size"]
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.pixel_aspect_x, scene.render.pixel_aspect_y = case.get("aspect", (1.0, 1.0))
    camera.data.type = "ORTHO" if case.get("ortho") else "PERSP"
    camera.data.ortho_scale = 4.5
    camera.data.shift_x, camera.data.shift_y = case.get("shift", (0.0, 0.0))
    blender_alpha = render_scene(scene)[..., 3]
    assert set(np.unique(blender_alpha)) == {0.0, 1.0}, "the reference render must be unfiltered"

    view = view_from_camera(scene, camera, width, height, bpy.context.evaluated_depsgraph_get())
    depth = SceneDepthPass().render(render_triangles(scene), view).depth
    ours = np.isfinite(depth)
    theirs = blender_alpha > 0.5
    assert theirs.sum() > 0.1 * width * height
    assert np.count_nonzero(ours != theirs) == 0
    # The viewport evaluation differs (coarser cube, the torus missing, the sphere present).
    viewport = SceneDepthPass().render(opaque_triangles(bpy.context.evaluated_depsgraph_get()), view).depth
    assert np.count_nonzero(np.isfinite(viewport) != theirs) > 20


def test_depth_is_linear_view_depth_of_a_plane():
    scene = bpy.context.scene
    # A plane facing the camera at distance 3, tilted plane behind it at 4..6.
    bpy.ops.mesh.primitive_plane_add(size=1.0, location=(0.0, 0.0, -3.0))
    bpy.ops.mesh.primitive_plane_add(size=20.0, location=(0.0, 0.0, -5.0), rotation=(0.0, math.atan(0.5), 0.0))
    camera = add_camera(name="camera")
    depsgraph = bpy.context.evaluated_depsgraph_get()
    for camera_type in ("PERSP", "ORTHO"):
        camera.data.type = camera_type
        camera.data.ortho_scale = 6.0
        depsgraph = bpy.context.evaluated_depsgraph_get()
        view = view_from_camera(scene, camera, 64, 48, depsgraph)
        depth = SceneDepthPass().render(opaque_triangles(depsgraph), view).depth
        assert depth.shape == (48, 64) and depth.dtype == np.float32
        # Exact view depth at each pixel centre: the near plane where it covers, else the tilted one
        # (z = -5 - 0.5 x in camera space, x from unprojecting the pixel centre at that depth).
        ys, xs = np.mgrid[0:48, 0:64]
        ndc = np.stack([2 * (xs + 0.5) / 64 - 1, 2 * (ys + 0.5) / 48 - 1], axis=-1)
        if camera_type == "PERSP":
            # Camera space direction (dx, dy, -1) per pixel: z = -t, x = t dx on the plane t = 5 + 0.5 t dx.
            direction_x = ndc[..., 0] / view.projection_matrix[0, 0]
            tilted = 5.0 / (1.0 - 0.5 * direction_x)
            x_on_near = 3.0 * direction_x
            y_on_near = 3.0 * ndc[..., 1] / view.projection_matrix[1, 1]
        else:
            x_cam = (ndc[..., 0] - view.projection_matrix[0, 3]) / view.projection_matrix[0, 0]
            tilted = 5.0 + 0.5 * x_cam
            x_on_near, y_on_near = x_cam, (ndc[..., 1] - view.projection_matrix[1, 3]) / view.projection_matrix[1, 1]
        on_near = (np.abs(x_on_near) < 0.5) & (np.abs(y_on_near) < 0.5)
        expected = np.where(on_near, 3.0, tilted)
        # Pixels whose centre lies within a texel of the small plane's edge may go either way.
        edge = (np.abs(np.abs(x_on_near) - 0.5) < 0.1) | (np.abs(np.abs(y_on_near) - 0.5) < 0.1)
        error = np.abs(depth - expected)[~edge]
        assert error.max() < 1e-4 * 6, (camera_type, error.max())


def test_no_pass_when_nothing_opaque_is_in_view():
    scene = bpy.context.scene
    camera = add_camera(name="camera")
    depsgraph = bpy.context.evaluated_depsgraph_get()
    view = view_from_camera(scene, camera, 32, 32, depsgraph)
    depth_pass = SceneDepthPass()
    assert depth_pass.render(opaque_triangles(depsgraph), view) is None
    # Behind the camera and far off to the side: still nothing to draw.
    bpy.ops.mesh.primitive_cube_add(location=(0.0, 0.0, 5.0))
    bpy.ops.mesh.primitive_cube_add(location=(40.0, 0.0, -5.0))
    depsgraph = bpy.context.evaluated_depsgraph_get()
    triangles = opaque_triangles(depsgraph)
    assert len(triangles) == 24
    assert depth_pass.render(triangles, view) is None


def test_cloud_sources_and_their_instances_are_left_out():
    scene = bpy.context.scene
    bpy.ops.mesh.primitive_cube_add(location=(0.0, 0.0, -4.0))
    cloud = bpy.context.object
    bpy.ops.mesh.primitive_plane_add(size=0.2, location=(0.0, 0.0, 0.0))
    leaf = bpy.context.object
    leaf.parent = cloud
    cloud.instance_type = "VERTS"  # the cube instances the plane on its 8 corners
    bpy.ops.mesh.primitive_ico_sphere_add(location=(3.0, 0.0, -4.0))
    depsgraph = bpy.context.evaluated_depsgraph_get()
    everything = opaque_triangles(depsgraph)
    without_cloud = opaque_triangles(depsgraph, exclude=[cloud])
    # sphere 80, cube 12, the plane itself 2 and on each of the 8 corners 2.
    assert len(everything) == 80 + 12 + 2 + 8 * 2
    assert len(without_cloud) == 80 + 2


def _far_occluder_scene(offset):
    """A tilted monkey in front of a plane, the camera 6 units away, everything moved by
    ``offset`` (values float32 holds exactly, so only our arithmetic can lose precision)."""
    scene = bpy.context.scene
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x = scene.render.resolution_y = 48
    scene.render.resolution_percentage = 100
    offset = np.asarray(offset, dtype=float)
    bpy.ops.mesh.primitive_monkey_add(location=tuple(offset), rotation=(0.25, 0.5, 0.125))
    bpy.ops.mesh.primitive_plane_add(size=8.0, location=tuple(offset + (0.0, 2.0, 0.0)), rotation=(1.5, 0.0, 0.0))
    camera = add_camera(tuple(offset + (0.375, -6.0, 0.5)), (math.radians(85), 0.0, math.radians(3)), name="camera")
    view = view_from_camera(scene, camera, 48, 48, bpy.context.evaluated_depsgraph_get())
    return scene, view


def test_occluder_depth_far_from_the_origin_matches_the_scene_at_the_origin():
    from impostor_clouds.compositing import scene_depth
    near_scene, near_view = _far_occluder_scene((0.0, 0.0, 0.0))
    near = scene_depth(near_scene, near_view, clouds=[]).depth
    bpy.ops.wm.read_factory_settings(use_empty=True)
    far_scene, far_view = _far_occluder_scene((1e5, -1e5, 1e5))
    far = scene_depth(far_scene, far_view, clouds=[]).depth
    covered = np.isfinite(near)
    assert covered.sum() > 0.5 * near.size
    assert np.array_equal(np.isfinite(far), covered)
    error = float(np.abs(far - near)[covered].max())
    # Drawn in world units, float32 keeps 1e5 to 8e-3 units: silhouette pixels flip between the
    # monkey and the plane (measured 2.6 units of depth). Recentred about the camera, with the view
    # matrix inverted in float64 (mathutils' float32 inverse alone gave 2.4): measured 0.
    unrecentred = SceneDepthPass().render(render_triangles(far_scene), far_view).depth
    unrecentred_error = float(np.abs(unrecentred - near)[covered].max())
    print(f"scene depth 1e5 from the origin: recentred {error:.2g}, in world units {unrecentred_error:.2g}")
    assert unrecentred_error > 1e-3
    assert error < 1e-5 * 8.0   # 1e-5 of the farthest depth here (about 8 units): float32 rounding


def test_a_render_takes_the_cloud_and_its_occluders_from_one_render_evaluation(addon):
    from impostor_clouds import api
    from scene_builders import add_light, emitter, render_size
    scene = bpy.context.scene
    scene.render.engine = "BLENDER_WORKBENCH"
    render_size(32, 32)
    source = emitter(40, name="Cloud")
    # The viewport shows about half the particles (the others: size 0, once a bug: "block scales
    # must be positive"); a render evaluates all of them.
    source.particle_systems[0].settings.display_percentage = 50
    api.create_cloud(source, block_radius=0.3, particles_per_block=8, prototype_count=1,
                     rotations_per_prototype=1, impostor_resolution=16)
    add_camera((0.0, -7.0, 0.0), (math.pi / 2, 0.0, 0.0))
    add_light(energy=3.0)
    # An occluder over the left half, hidden in the viewport only: a render's depth has it.
    bpy.ops.mesh.primitive_plane_add(size=6.0, location=(-3.0, -2.0, 0.0), rotation=(math.pi / 2, 0.0, 0.0))
    bpy.context.object.hide_viewport = True
    bpy.context.view_layer.update()
    _, viewport_info = api.render_frame(scene)
    _, render_info = api.render_frame(scene, with_scene=True)
    assert 5 < viewport_info["blocks"] < 35 and render_info["blocks"] == 40
    assert render_info["counters"]["scene_depth"] == "ran"
    depth = render_info["scene_depth"]
    assert np.isfinite(depth[:, :14]).all() and np.isinf(depth[:, 18:]).all()
