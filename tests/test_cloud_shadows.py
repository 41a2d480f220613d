"""Cloud shadows on the scene (gpu_shaders/shadow_pass.py, compositing.sun_shadows and
shadowed_scene, render_frame(with_scene=True)): the shadow pass against the exact CPU optical
depth, the blend of the renders with and without the sun, the skipped second render, and a plane
under a cloud against a stored Cycles render (bench/cloud_shadows.py made it)."""

import json
import math

import bpy
import numpy as np
import pytest

from impostor_clouds import api, compositing
from impostor_clouds.bench import cloud_shadows
from impostor_clouds.core.model import RenderSettings, SunLight, View
from impostor_clouds.core.optics import LightDepthGrid
from impostor_clouds.core.particles import expand_particles
from impostor_clouds.gpu_shaders.renderer import CloudRenderer
from impostor_clouds.gpu_shaders.shadow_pass import ShadowPass, could_be_shadowed, depth_texture, surface_points
from render_inputs import SUN, cloud_blocks, look_at, orthographic, perspective, plane_depth

pytestmark = pytest.mark.usefixtures("addon")


@pytest.mark.parametrize("height, mean_bound", [(-2.5, 0.012), (-0.3, 0.035)])
def test_shadow_pass_matches_the_exact_optical_depth(height, mean_bound):
    """A plane below the 8000-particle cloud (every point beyond the last slice: the full optical
    depth) and one through it (between slices): exp(-OD) of the pass against LightDepthGrid.
    Measured (llvmpipe, 96 x 96, 16 slices, light resolution 128; bpy 4.5.17 and 5.3.1 alike):
    mean |T - T_exact| over the pixels either calls shadowed (< 0.99) 0.0076 below, 0.023 through
    the cloud (median 0.0001 and 0.002: the error is at shadow edges, the light map's texels),
    the largest 0.21 and 0.43. Bounds: about 1.5 x the mean, 0.5 for the largest."""
    blocks = cloud_blocks()
    view = View(look_at((0.0, -6.0, 3.0), (0.0, 0.0, -1.5)), perspective(0.9, 1.0, 0.1, 100.0), 96, 96)
    renderer = CloudRenderer()
    renderer.render(blocks, [SUN], view, RenderSettings())
    slices, origin = renderer.frame_light_slices()
    assert slices is not None and len(slices.maps) == 1
    depth, points = plane_depth(view, height)
    transmittance = ShadowPass().render(depth_texture(depth), view, slices, origin)
    assert transmittance.shape == (1, 96, 96) and np.all(np.isfinite(transmittance))
    particles = expand_particles(blocks)
    grid = LightDepthGrid(particles["positions"], particles["radii"], particles["densities"], SUN.direction)
    exact = np.exp(-grid.optical_depth(points.reshape(-1, 3))).reshape(depth.shape)
    seen = np.isfinite(depth)
    shadowed = seen & ((exact < 0.99) | (transmittance[0] < 0.99))
    assert shadowed.sum() > 500, "the plane must take a shadow"
    error = np.abs(transmittance[0] - exact)
    assert error[shadowed].mean() < mean_bound
    assert error[seen].max() < 0.5
    assert np.all(transmittance[0][~seen] == 1.0)   # no surface: no shadow
    assert np.all((transmittance >= 0.0) & (transmittance <= 1.0))
    # The cheap test agrees: the plane can be shadowed; a plane above the cloud cannot.
    assert could_be_shadowed(depth, view, slices, origin).tolist() == [True]
    above, _ = plane_depth(View(look_at((0.0, -6.0, 8.0), (0.0, 0.0, 4.0)), view.projection_matrix, 96, 96), 4.0)
    assert could_be_shadowed(above, View(look_at((0.0, -6.0, 8.0), (0.0, 0.0, 4.0)), view.projection_matrix, 96, 96),
                             slices, origin).tolist() == [False]


def test_surface_points_are_on_the_surface():
    view = View(look_at((0.0, -6.0, 3.0), (0.0, 0.0, -1.5)), perspective(0.9, 1.0, 0.1, 100.0), 32, 32)
    depth, points = plane_depth(view, -1.0)
    found, seen = surface_points(depth, view)
    assert seen.sum() > 100 and found.shape == (seen.sum(), 3)
    np.testing.assert_allclose(found, points[seen], atol=1e-4)
    ortho = View(view.view_matrix, orthographic(3.0, 3.0, 0.1, 100.0), 32, 32)
    depth, points = plane_depth(ortho, -1.0)
    found, seen = surface_points(depth, ortho)
    np.testing.assert_allclose(found, points[seen], atol=1e-4)


def _with_world(scene, colour):
    world = bpy.data.worlds.new("ambient")
    world.color = colour   # the world's light where it has no nodes
    background = world.node_tree.nodes.get("Background") if world.node_tree else None
    if background is not None:   # and where it has (new worlds in 5.x)
        background.inputs["Color"].default_value = (*colour, 1.0)
    scene.world = world


def test_plane_under_a_cloud_is_darker_by_the_transmittance():
    """render_frame(with_scene=True) over Cycles: where the sun is blocked the plane is
    unlit + T (lit - unlit) (the world's light stays), elsewhere exactly the scene's render;
    T at each pixel is the exact transmittance at the plane point (LightDepthGrid) within 0.001."""
    scene = cloud_shadows.product_scene(samples=4)
    _with_world(scene, (0.05, 0.05, 0.05))
    cloud, sun = bpy.data.objects["Cloud"], bpy.data.objects["bench_sun"]
    image, info = api.render_frame(scene, with_scene=True, depth_layer=False, antialias=1)
    assert info["counters"]["shadows"] == "ran" and info["counters"]["shadow_renders"] == 1
    assert info["timings"]["shadow_render"] > 0
    lit = compositing.render_scene(scene, hidden=[cloud])
    unlit = compositing.render_scene(scene, hidden=[cloud, sun])
    transmittance = info["shadows"]["bench_sun"]
    assert np.all(np.isfinite(image)) and np.all((image[..., 3] >= 0) & (image[..., 3] <= 1))
    clear = info["cloud"][..., 3] < 1e-4
    plane = np.isfinite(info["scene_depth"]) & clear
    shadowed, sunny = plane & (transmittance < 0.9), plane & (transmittance == 1.0)
    assert shadowed.sum() > 50 and sunny.sum() > 500
    expected = unlit[..., :3] + transmittance[..., None] * (lit[..., :3] - unlit[..., :3])
    np.testing.assert_allclose(image[..., :3][shadowed], expected[shadowed], rtol=1e-4, atol=1e-6)
    np.testing.assert_array_equal(image[sunny], lit[sunny])
    assert np.all(image[..., :3][shadowed] < lit[..., :3][shadowed] - 0.01)
    assert np.all(unlit[..., :3][shadowed] > 0)   # the world's light is there and kept
    # T at the plane points against the exact optical depth (bound as the pass's test, below the cloud).
    view = api.scene_bridge.view_from_camera(scene, scene.camera, 64, 64, bpy.context.evaluated_depsgraph_get())
    points, seen = surface_points(np.where(plane, info["scene_depth"], np.inf), view)
    particles = api.expand_particles(cloud)
    grid = LightDepthGrid(particles["positions"], particles["radii"], particles["densities"],
                          api.scene_bridge.sun_lights(scene, bpy.context.evaluated_depsgraph_get())[0].direction)
    exact = np.exp(-grid.optical_depth(points))
    # Measured 0.0002 (4.5.17 and 5.3.1): this cloud's shadow is mostly away from sphere edges.
    assert np.abs(transmittance[plane] - exact).mean() < 0.001


def test_the_second_render_is_skipped_when_nothing_can_be_shadowed(monkeypatch):
    """A sun from below: the cloud's shadow goes up, away from the plane under it. The cheap test
    says so: no shadow pass, no second render, the composite as without shadows."""
    scene = cloud_shadows.product_scene(samples=2)
    sun = bpy.data.objects["bench_sun"]
    sun.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)   # -Z of the lamp: it travels down...
    sun.rotation_euler = (0.0, 0.0, 0.0)
    sun.rotation_mode = "XYZ"
    sun.rotation_euler = (math.pi, 0.0, 0.0)         # ...turned over: it travels up
    bpy.context.view_layer.update()
    renders = []
    original = compositing.render_scene
    monkeypatch.setattr(compositing, "render_scene", lambda *a, **k: renders.append(k) or original(*a, **k))
    image, info = api.render_frame(scene, with_scene=True, antialias=1)
    assert info["counters"]["shadows"] == "skipped" and info["counters"]["shadow_renders"] == 0
    assert len(renders) == 1 and info["shadows"] == {}
    np.testing.assert_array_equal(image, compositing.composite(info["cloud"], original(
        scene, hidden=[bpy.data.objects["Cloud"]])))


def test_no_sun_with_light_no_shadow():
    scene = cloud_shadows.product_scene(samples=2)
    bpy.data.objects["bench_sun"].data.energy = 0.0
    _, info = api.render_frame(scene, with_scene=True, antialias=1)
    assert info["counters"]["shadows"] == "skipped" and info["counters"]["shadow_renders"] == 0


def test_shadow_region_keeps_objects_in_the_shadow_in_view():
    """With depth_layer=False only the objects that may hide the clouds or take their shadow in
    view are drawn into the scene depth (compositing.ShadowRegion)."""
    view = View(look_at((0.0, -9.0, 5.0), (1.5, 0.0, -1.5)), perspective(0.7, 1.0, 0.1, 100.0), 64, 64)
    sun = np.array([0.8, 0.0, -0.6])
    region = compositing.ShadowRegion(None, view, np.zeros((1, 3)), np.array([1.0]), [sun])

    def box(centre, half=0.3):
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
        return np.asarray(centre, dtype=float) + half * corners

    in_shadow = box([1.33 * 2.0, 0.0, -2.0])      # 2 m down along the sun from the cloud
    beside = box([-3.0, 0.0, -2.0])               # in view, out of the shadow
    toward_sun = box([-2.0, 0.0, 1.5])            # in the prism's (u, v) but on the sun's side
    far_away = box([1.33 * 40.0, 0.0, -40.0])     # in the shadow, out of view
    assert region.overlaps_boxes(np.stack([in_shadow, beside, toward_sun, far_away])).tolist() == \
        [True, False, False, False]
    assert region.rectangle is not None
    assert compositing.ShadowRegion(None, view, np.zeros((1, 3)), np.array([1.0]), []).rectangle is None


def test_plane_shadow_matches_the_stored_cycles_render():
    """The shot of bench/cloud_shadows.py against the Cycles 4.5 image it stored (its medium over
    the same plane, 64 samples): the plane's shadowed pixels not seen through the cloud. Measured
    (bpy 4.5.17, llvmpipe): mean relative error 3.8 % over 209 pixels, the mean of the pixels
    2.9 % darker than Cycles, lit plane pixels 0.5 %. Bounds: the issue's 5 %; 4 % for the mean."""
    stored = np.load(cloud_shadows.STORED)
    shot = json.loads(str(stored["shot"]))
    scene = cloud_shadows.product_scene(shot)
    image, info = cloud_shadows.render_ours(scene)
    assert np.all(np.isfinite(image)) and np.all((image[..., 3] >= 0) & (image[..., 3] <= 1))
    errors = cloud_shadows.shadow_errors(image, info, stored["cycles"])
    assert errors["pixels"] > 150
    assert errors["mean_rel"] < 0.05
    assert abs(errors["ratio_of_means"]) < 0.04
    assert errors["unshadowed_mean_rel"] < 0.02


def _native_still(scene, folder, name):
    """``blender -b shot.blend -f 1`` emulated: the scene saved, rendered with write_still in a
    fresh process with the add-on enabled; the written file's path."""
    import os
    import subprocess
    import sys

    blend, still = str(folder / "shot.blend"), str(folder / name)
    bpy.ops.wm.save_as_mainfile(filepath=blend, check_existing=False)
    root = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".pytest_pkgroot")
    program = (f"import sys, os; sys.path.insert(0, {root!r}); import bpy, impostor_clouds; "
               f"impostor_clouds.register(); bpy.ops.wm.open_mainfile(filepath={blend!r}); "
               f"bpy.context.scene.render.filepath = {still!r}; bpy.ops.render.render(write_still=True); "
               "sys.stdout.flush(); os._exit(0)")
    process = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True, timeout=600)
    assert process.returncode == 0, process.stderr[-3000:]
    return still


def test_a_native_exr_still_has_the_shadows(tmp_path):
    """``-f 1`` with OpenEXR output: the clouds laid in render_write, their shadows in
    render_complete; the file's RGBA is render_frame's composite."""
    scene = cloud_shadows.product_scene(samples=2)
    settings = scene.render.image_settings
    settings.file_format, settings.color_mode, settings.color_depth = "OPEN_EXR", "RGBA", "32"
    # The second render's path; on, a shadow caster casts them (tests/test_native_render.py).
    scene.impostor_clouds.native_shadows = False
    still = _native_still(scene, tmp_path, "still.exr")
    expected, info = api.render_frame(scene, with_scene=True, depth_layer=False)
    assert info["counters"]["shadow_renders"] == 1
    native = compositing.read_image(still)[..., :4]
    np.testing.assert_allclose(native, expected, atol=1e-5)


def test_a_native_still_render_has_the_shadows(tmp_path):
    """``blender -b shot.blend -f 1`` (Cycles, the add-on enabled, a fresh process): the written
    still is render_frame's composite, shadows included (the renders without the sun run in
    render_complete: native_render.py)."""
    scene = cloud_shadows.product_scene(samples=2)
    scene.render.dither_intensity = 0.0
    settings = scene.render.image_settings
    settings.file_format, settings.color_mode, settings.color_depth = "PNG", "RGBA", "8"
    scene.view_settings.view_transform = "Standard"
    still = _native_still(scene, tmp_path, "still.png")
    expected, info = api.render_frame(scene, with_scene=True, depth_layer=False)
    assert info["counters"]["shadow_renders"] == 1
    plain = compositing.composite(info["cloud"], compositing.render_scene(scene, hidden=[bpy.data.objects["Cloud"]]),
                                  info["transmittance"])
    compositing.write_png(str(tmp_path / "ours.png"), expected, scene)
    compositing.write_png(str(tmp_path / "plain.png"), plain, scene)
    native, ours, unshadowed = (compositing.read_image(str(path)) for path in
                                (still, tmp_path / "ours.png", tmp_path / "plain.png"))
    difference = np.abs(native - ours).max()
    assert difference <= 2.0 / 65535
    # ...and the shadow is in it: darker than the composite without shadows where the sun is blocked.
    shadowed = next(iter(info["shadows"].values())) < 0.8
    assert shadowed.sum() > 20
    assert np.all(native[shadowed][..., :3] < unshadowed[shadowed][..., :3])


def test_animation_frames_have_the_shadows(tmp_path):
    """The frame loop of Render Cloud Animation and scripts/render_animation.py: each frame's
    EXR composite is render_frame's, with the cloud's shadow on the plane."""
    from impostor_clouds.operators.render_animation import render_frames

    scene = cloud_shadows.product_scene(samples=2)
    cloud = bpy.data.objects["Cloud"]
    cloud.location.x = 0.0
    cloud.keyframe_insert("location", frame=1)
    cloud.location.x = 0.6
    cloud.keyframe_insert("location", frame=2)
    assert render_frames(scene, str(tmp_path), [1, 2], ("exr",)) == [1, 2]
    lit = compositing.render_scene(scene, hidden=[cloud])
    shadow_columns = []
    for frame in (1, 2):
        scene.frame_set(frame)
        expected, info = api.render_frame(scene, with_scene=True)
        layers = compositing.read_exr_layers(str(tmp_path / f"frame_000{frame}.exr"))
        np.testing.assert_allclose(layers["composite"], expected, atol=1e-6)
        assert info["counters"]["shadow_renders"] == 1
        shadowed = (info["cloud"][..., 3] < 1e-4) & np.isfinite(info["scene_depth"]) & \
            (layers["composite"][..., 0] < lit[..., 0] - 0.05)
        assert shadowed.sum() > 20
        shadow_columns.append(np.argwhere(shadowed)[:, 1].mean())
    assert shadow_columns[1] > shadow_columns[0] + 1   # the shadow moves with the cloud (+x: right)


def test_two_suns_each_get_their_own_shadow():
    """Two shadowing suns: one render without each (two more in all), each sun's light scaled by
    its own transmittance: lit + sum (T_i - 1) (lit - unlit_i), exact in linear light."""
    scene = cloud_shadows.product_scene(samples=2)
    second = cloud_shadows.cycles_reference.add_sun(scene, [-0.6, 0.3, -0.75], 2.0, (1.0, 0.8, 0.6))
    second.name = "second_sun"
    bpy.context.view_layer.update()
    image, info = api.render_frame(scene, with_scene=True, antialias=1)
    assert info["counters"]["shadow_renders"] == 2 and sorted(info["shadows"]) == ["bench_sun", "second_sun"]
    cloud = bpy.data.objects["Cloud"]
    lit = compositing.render_scene(scene, hidden=[cloud])
    expected = lit[..., :3].copy()
    for name, transmittance in info["shadows"].items():
        unlit = compositing.render_scene(scene, hidden=[cloud, bpy.data.objects[name]])
        expected += (transmittance - 1.0)[..., None] * (lit[..., :3] - unlit[..., :3])
    clear = (info["cloud"][..., 3] < 1e-4) & np.isfinite(info["scene_depth"])
    np.testing.assert_allclose(image[..., :3][clear], np.maximum(expected, 0.0)[clear], rtol=1e-4, atol=1e-6)
    first, other = info["shadows"]["bench_sun"] < 0.9, info["shadows"]["second_sun"] < 0.9
    assert (first & ~other & clear).sum() > 10 and (other & ~first & clear).sum() > 10   # two shadows
    assert np.all(np.isfinite(image)) and np.all((image[..., 3] >= 0) & (image[..., 3] <= 1))
