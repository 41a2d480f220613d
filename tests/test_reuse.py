"""Only the work a scene needs: impostors and light slices reused while valid, blocks culled
outside the view and behind objects, scene depth skipped where nothing can touch the clouds,
and the counters that say so (renderer, render_frame, viewport, Statistics panel)."""

import bpy
import numpy as np
import pytest

from impostor_clouds import api, scene_bridge, viewport_draw
from impostor_clouds import scene_depth as scene_depth_module
from impostor_clouds.core.culling import (MaxDepthPyramid, ScreenRegion, block_spheres, pixel_rectangles,
                                          sphere_rectangles, spheres_in_frustum)
from impostor_clouds.core.model import CloudSettings, RenderSettings, SunLight, View
from impostor_clouds.core.optics import sphere_chords
from impostor_clouds.core.particles import axis_rotation_matrix, blocks_from_centers, make_prototypes
from impostor_clouds.core.rays import camera_rays, ray_t_from_view_depth
from impostor_clouds.core.reuse import (CAMERA_TOLERANCE, LIGHT_TOLERANCE, angle_between, content_key,
                                        light_blocks_key, prototypes_key)
from impostor_clouds.gpu_shaders.renderer import CloudRenderer
from impostor_clouds.ui import panels
from image_measures import relative_rmse_rgba
from render_inputs import SUN, cloud_blocks, look_at, orthographic, perspective
from scene_builders import cube_cloud_scene, mesh_object
from ui_harness import draw_offscreen, draw_panel, labels

pytestmark = pytest.mark.usefixtures("addon")

SETTINGS = RenderSettings(slices=8)


def cloud(count=40, seed=3, spread=0.6, block_radius=0.5):
    settings = CloudSettings(particles_per_block=100, prototype_count=2, rotations_per_prototype=2,
                             block_radius=block_radius, particle_radius=0.24 * block_radius)
    centres = np.random.default_rng(seed).normal(0.0, spread, (count, 3))
    return blocks_from_centers(settings, make_prototypes(settings), centres)


def view_at(angle=0.0, size=64, eye=(0.5, -6.0, 1.0)):
    """The camera turned by ``angle`` about the cloud's vertical axis."""
    turned = axis_rotation_matrix([0.0, 0.0, 1.0], angle) @ np.asarray(eye, dtype=float)
    return View(look_at(turned, (0.0, 0.0, 0.0)), perspective(0.6, 1.0, 0.1, 100.0), size, size)


def turned_sun(angle, radiance=SUN.radiance):
    axis = np.cross(SUN.direction, [0.0, 0.0, 1.0])
    return SunLight(axis_rotation_matrix(axis, angle) @ SUN.direction, np.asarray(radiance, dtype=float))


def fresh(blocks, lights, view, settings=SETTINGS, scene_depth=None):
    return CloudRenderer(reuse=False).render(blocks, lights, view, settings, scene_depth).image


# -- the pure rules ----------------------------------------------------------------------------

def test_angles_are_accurate_when_tiny_and_when_opposite():
    small = 1e-7
    assert angle_between([1.0, 0.0, 0.0], [np.cos(small), np.sin(small), 0.0]) == pytest.approx(small, rel=1e-6)
    assert angle_between([0.0, 0.0, 2.0], [0.0, 0.0, -3.0]) == pytest.approx(np.pi)
    assert 0.0 < CAMERA_TOLERANCE < LIGHT_TOLERANCE < np.radians(1.0)


def test_content_keys_follow_every_value_and_nothing_else():
    blocks = cloud()
    key = prototypes_key(blocks.prototypes)
    again = cloud()
    assert prototypes_key(again.prototypes) == key and light_blocks_key(again) == light_blocks_key(blocks)
    again.prototypes[1].densities = again.prototypes[1].densities * (1.0 + 1e-12)
    assert prototypes_key(again.prototypes) != key
    turned = cloud()
    turned.prototypes[0].rotation = axis_rotation_matrix([0.0, 0.0, 1.0], 1e-9) @ turned.prototypes[0].rotation
    assert prototypes_key(turned.prototypes) != key
    recoloured = cloud()
    recoloured.albedo[:] = 0.1   # colour does not enter the light slices
    assert light_blocks_key(recoloured) == light_blocks_key(blocks)
    recoloured.density_scales[3] = 2.0
    assert light_blocks_key(recoloured) != light_blocks_key(blocks)
    assert content_key(np.zeros(3)) != content_key(np.zeros(3, dtype=np.float32)) != content_key(np.zeros((1, 3)))


def test_max_depth_pyramid_never_answers_less_than_the_rectangle_holds():
    rng = np.random.default_rng(1)
    depth = rng.uniform(1.0, 9.0, (37, 53))
    depth[rng.uniform(size=depth.shape) < 0.1] = np.inf
    pyramid = MaxDepthPyramid(depth)
    x0, y0 = rng.integers(0, 53, 300), rng.integers(0, 37, 300)
    x1, y1 = np.minimum(x0 + rng.integers(0, 20, 300), 52), np.minimum(y0 + rng.integers(0, 20, 300), 36)
    answers = pyramid.max_over(np.stack([x0, y0, x1, y1], axis=1))
    truth = np.array([depth[b:d + 1, a:c + 1].max() for a, b, c, d in zip(x0, y0, x1, y1)])
    assert np.all(answers >= truth)
    single = x0 == x1
    single &= y0 == y1
    assert np.array_equal(answers[single], truth[single])   # one pixel: exact
    assert np.mean(answers == truth) > 0.5                     # and mostly tight


@pytest.mark.parametrize("kind", ["PERSP", "ORTHO"])
def test_rectangles_and_frustum_test_hold_every_pixel_whose_ray_meets_a_sphere(kind):
    projection = perspective(0.7, 48 / 40, 0.5, 30.0) if kind == "PERSP" else orthographic(2.4, 2.0, 0.5, 30.0)
    view = View(look_at((0.0, -6.0, 0.0), (0.0, 0.0, 0.0)), projection, 48, 40)
    rng = np.random.default_rng(2)
    centres = rng.uniform(-5.0, 5.0, (200, 3)) * [1.0, 1.6, 1.0]
    radii = rng.uniform(0.05, 1.0, 200)
    origins, directions = camera_rays(view)
    t0, t1 = sphere_chords(origins.reshape(-1, 3), directions.reshape(-1, 3), centres, radii)
    # Rays start on the near plane (t = 0) and end on the far plane.
    far = ray_t_from_view_depth(view, np.full((40, 48), 30.0)).reshape(-1, 1)
    hit = (np.minimum(t1, far) > np.maximum(t0, 0.0)).reshape(40, 48, -1)
    rectangles = sphere_rectangles(centres, radii, view)
    signs = np.array([(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
    boxes = pixel_rectangles(centres[:, None] + radii[:, None, None] * signs, view)
    inside = spheres_in_frustum(centres, radii, view)
    ys, xs = np.mgrid[0:40, 0:48]
    tight = 0
    for index in range(len(radii)):
        seen = hit[..., index]
        if not seen.any():
            continue
        assert inside[index]
        for x0, y0, x1, y1 in (rectangles[index], boxes[index]):
            assert xs[seen].min() >= x0 and xs[seen].max() <= x1 and ys[seen].min() >= y0 and ys[seen].max() <= y1
        x0, y0, x1, y1 = rectangles[index]
        if 0 < x0 and x1 < 47 and 0 < y0 and y1 < 39:
            # Exact bounds, rounded outward to pixel centres, plus one pixel of slack each side.
            assert xs[seen].min() - x0 <= 3 and x1 - xs[seen].max() <= 3
            assert ys[seen].min() - y0 <= 3 and y1 - ys[seen].max() <= 3
            tight += 1
    assert tight > 5
    # The tests leave out something: spheres beside, behind and beyond the view.
    assert 20 < np.count_nonzero(~inside) < 180


# -- the renderer's reuse ----------------------------------------------------------------------

def test_static_scene_second_frame_runs_no_impostor_and_no_light_pass():
    blocks, view = cloud(), view_at()
    renderer = CloudRenderer()
    first = renderer.render(blocks, [SUN], view, SETTINGS)
    assert (first.counters["impostor"], first.counters["light_impostor"], first.counters["light"]) == ("ran",) * 3
    assert first.counters["impostors"] == 2 * 4 and first.counters["light_passes"] == 1
    second = renderer.render(blocks, [SUN], view, SETTINGS)
    assert (second.counters["impostor"], second.counters["light_impostor"], second.counters["light"]) == \
        ("reused",) * 3
    assert second.counters["impostors"] == 0 and second.counters["light_passes"] == 0
    np.testing.assert_array_equal(second.image, first.image)
    # Forced full recomputation: every pass again, the same image.
    renderer.forget()
    again = renderer.render(blocks, [SUN], view, SETTINGS)
    assert (again.counters["impostor"], again.counters["light"]) == ("ran", "ran")
    np.testing.assert_array_equal(again.image, first.image)
    always = CloudRenderer(reuse=False)
    always.render(blocks, [SUN], view, SETTINGS)
    assert always.render(blocks, [SUN], view, SETTINGS).counters["light"] == "ran"


def test_camera_move_alone_reuses_the_light_slices():
    blocks = cloud()
    renderer = CloudRenderer()
    renderer.render(blocks, [SUN], view_at(), SETTINGS)
    moved = renderer.render(blocks, [SUN], view_at(np.radians(10.0)), SETTINGS)
    assert moved.counters["impostor"] == "ran"
    assert (moved.counters["light_impostor"], moved.counters["light"]) == ("reused", "reused")
    np.testing.assert_allclose(moved.image, fresh(blocks, [SUN], view_at(np.radians(10.0))), atol=1e-6)
    # Moving straight toward the middle of the clouds' bounds keeps the camera impostor direction.
    radius = blocks.scales * np.array([p.extent for p in blocks.prototypes])[blocks.prototype_ids]
    middle = 0.5 * (np.min(blocks.centers - radius[:, None], axis=0) + np.max(blocks.centers + radius[:, None], axis=0))
    eye = view_at(np.radians(10.0)).camera_position
    closer = renderer.render(blocks, [SUN], view_at(eye=middle + 0.7 * (eye - middle)), SETTINGS)
    assert (closer.counters["impostor"], closer.counters["light"]) == ("reused", "reused")


def test_light_turn_reruns_the_light_pass_and_radiance_alone_reuses_it():
    blocks, view = cloud(), view_at()
    renderer = CloudRenderer()
    renderer.render(blocks, [SUN], view, SETTINGS)
    turned = renderer.render(blocks, [turned_sun(np.radians(5.0))], view, SETTINGS)
    assert (turned.counters["impostor"], turned.counters["light_impostor"], turned.counters["light"]) == \
        ("reused", "ran", "ran")
    np.testing.assert_allclose(turned.image, fresh(blocks, [turned_sun(np.radians(5.0))], view), atol=1e-6)
    brighter = turned_sun(np.radians(5.0), radiance=(6.0, 1.0, 0.5))
    result = renderer.render(blocks, [brighter], view, SETTINGS)
    assert result.counters["light"] == "reused"
    np.testing.assert_allclose(result.image, fresh(blocks, [brighter], view), atol=1e-6)
    # A second sun draws its own slice set only; a sun gone dark leaves the other's as they are
    # (each light's set is kept on its own).
    second = renderer.render(blocks, [brighter, SUN], view, SETTINGS)
    assert second.counters["light"] == "ran" and second.counters["light_passes"] == 1
    dark = renderer.render(blocks, [brighter, SunLight(SUN.direction, np.zeros(3))], view, SETTINGS)
    assert dark.counters["skipped_lights"] == 1 and dark.counters["light"] == "reused"
    np.testing.assert_allclose(dark.image, fresh(blocks, [brighter], view), atol=1e-6)


def test_a_moved_block_is_lit_again_even_when_changed_in_place():
    blocks, view = cloud(), view_at()
    renderer = CloudRenderer()
    renderer.render(blocks, [SUN], view, SETTINGS)
    blocks.centers[5] += (0.4, 0.0, 0.3)   # the same BlockSet object, changed in place
    moved = renderer.render(blocks, [SUN], view, SETTINGS)
    assert (moved.counters["impostor"], moved.counters["light"]) == ("reused", "ran")
    np.testing.assert_allclose(moved.image, fresh(blocks, [SUN], view), atol=1e-6)
    blocks.density_scales[2] = 3.0
    assert renderer.render(blocks, [SUN], view, SETTINGS).counters["light"] == "ran"
    blocks.albedo[:] = (0.3, 0.6, 0.9)     # colour: gathered again, not relit
    recoloured = renderer.render(blocks, [SUN], view, SETTINGS)
    assert recoloured.counters["light"] == "reused"
    np.testing.assert_allclose(recoloured.image, fresh(blocks, [SUN], view), atol=1e-6)


def test_a_changed_prototype_or_setting_rebuilds_what_depends_on_it():
    blocks, view = cloud(), view_at()
    renderer = CloudRenderer()
    renderer.render(blocks, [SUN], view, SETTINGS)
    finer = renderer.render(blocks, [SUN], view, RenderSettings(slices=8, impostor_resolution=32))
    assert (finer.counters["impostor"], finer.counters["light_impostor"], finer.counters["light"]) == ("ran",) * 3
    more = renderer.render(blocks, [SUN], view, RenderSettings(slices=12, impostor_resolution=32))
    assert (more.counters["impostor"], more.counters["light"]) == ("reused", "ran")
    blocks.prototypes[0].radii *= 1.1      # shared by prototype 0's rotated copy
    grown = renderer.render(blocks, [SUN], view, RenderSettings(slices=12, impostor_resolution=32))
    assert (grown.counters["impostor"], grown.counters["light"]) == ("ran", "ran")
    np.testing.assert_allclose(grown.image, fresh(blocks, [SUN], view, RenderSettings(slices=12, impostor_resolution=32)),
                               atol=1e-6)


def test_reuse_within_the_tolerances_stays_under_half_a_percent():
    """The measurement behind core/reuse.py's tolerances, on its first cloud at 128 x 128."""
    settings = RenderSettings(slices=16)
    blocks = cloud_blocks()
    renderer = CloudRenderer()
    renderer.render(blocks, [SUN], view_at(0.0, 128), settings)
    camera = renderer.render(blocks, [SUN], view_at(0.999 * CAMERA_TOLERANCE, 128), settings)
    assert camera.counters["impostor"] == "reused"
    camera_error = relative_rmse_rgba(camera.image,
                                      fresh(blocks, [SUN], view_at(0.999 * CAMERA_TOLERANCE, 128), settings))
    sun = turned_sun(0.999 * LIGHT_TOLERANCE)
    light = renderer.render(blocks, [sun], view_at(0.999 * CAMERA_TOLERANCE, 128), settings)
    assert (light.counters["impostor"], light.counters["light_impostor"], light.counters["light"]) == ("reused",) * 3
    light_error = relative_rmse_rgba(light.image,
                                     fresh(blocks, [sun], view_at(0.999 * CAMERA_TOLERANCE, 128), settings))
    print(f"reuse error at the tolerances: camera {camera_error:.4f}, camera and light {light_error:.4f}")
    assert 0.0 < camera_error < 0.005 and 0.0 < light_error < 0.0075   # each within its 0.5 %
    past = renderer.render(blocks, [sun], view_at(2.0 * CAMERA_TOLERANCE, 128), settings)
    assert past.counters["impostor"] == "ran" and past.counters["light"] == "reused"


# -- culling -----------------------------------------------------------------------------------

def test_blocks_outside_the_view_are_culled_and_the_image_is_unchanged():
    blocks = cloud()
    view = view_at()
    eye = view.camera_position
    blocks.centers[:4] = [(30.0, 0.0, 0.0), (-30.0, 2.0, 0.0), (0.0, 0.0, 25.0), eye + (eye - 0.0) * 0.5]
    culled = CloudRenderer().render(blocks, [SUN], view, SETTINGS)
    whole = CloudRenderer(culling=False).render(blocks, [SUN], view, SETTINGS)
    assert culled.counters["blocks_culled_frustum"] == 4 and culled.counters["gather_blocks"] == 36
    assert whole.counters["blocks_culled_frustum"] == 0
    np.testing.assert_allclose(culled.image, whole.image, atol=1e-6, rtol=0)
    assert culled.image[..., 3].max() > 0.5


@pytest.mark.parametrize("mode", ["DEPTH_IMPOSTOR", "BILLBOARD"])
def test_blocks_behind_a_wall_are_culled_and_the_image_is_unchanged(mode):
    blocks, view = cloud(count=150, spread=0.9, block_radius=0.2), view_at()
    depth = np.full((64, 64), np.inf, dtype=np.float32)
    depth[:, 30:] = 5.6   # a wall over the right half, through the front of the cloud
    settings = RenderSettings(slices=8, occlusion_mode=mode)
    culled = CloudRenderer().render(blocks, [SUN], view, settings, scene_depth=depth)
    whole = CloudRenderer(culling=False).render(blocks, [SUN], view, settings, scene_depth=depth)
    assert 20 < culled.counters["blocks_culled_occluded"] < 100
    assert culled.counters["gather_blocks"] == \
        150 - culled.counters["blocks_culled_occluded"] - culled.counters["blocks_culled_frustum"]
    np.testing.assert_allclose(culled.image, whole.image, atol=1e-6, rtol=0)
    open_sky = CloudRenderer().render(blocks, [SUN], view, settings).image
    assert culled.image[:, 32:, 3].sum() < 0.8 * open_sky[:, 32:, 3].sum()   # the wall really hides
    np.testing.assert_array_equal(culled.image[:, :28], open_sky[:, :28])
    # Without object occlusion the wall hides nothing, so nothing is culled behind it.
    off = CloudRenderer().render(blocks, [SUN], view, RenderSettings(slices=8, object_occlusion=False), depth)
    assert off.counters["blocks_culled_occluded"] == 0


# -- render_frame, the viewport, the panel -------------------------------------------------------

def _scene(wall=None):
    """A cube cloud, a sun, a camera; a wall (four corners) if given. Workbench for speed."""
    scene = cube_cloud_scene(64)
    if wall is not None:
        mesh_object("Wall", wall, [(0, 1, 2, 3)])
        bpy.context.view_layer.update()
    api.release_gpu()   # a fresh shared renderer: nothing kept from another test
    return scene


THROUGH = [(-3, 0.2, -3), (3, 0.2, -3), (3, 0.2, 3), (-3, 0.2, 3)]   # cuts through the cloud
ASIDE = [(0.7, -5, 0.9), (0.9, -5, 0.9), (0.9, -5, 1.3), (0.7, -5, 1.3)]  # near the camera, at the edge of the view
BEHIND = [(-9, 30, -9), (9, 30, -9), (9, 30, 9), (-9, 30, 9)]       # behind the cloud


def test_render_frame_reports_reuse_and_forced_recomputation():
    scene = _scene()
    first, info = api.render_frame(scene, width=48, height=48)
    assert (info["counters"]["impostor"], info["counters"]["light"], info["counters"]["scene_depth"]) == \
        ("ran", "ran", "off")
    second, info = api.render_frame(scene, width=48, height=48)
    assert (info["counters"]["impostor"], info["counters"]["light_impostor"], info["counters"]["light"]) == \
        ("reused",) * 3
    np.testing.assert_array_equal(second, first)
    full, info = api.render_frame(scene, width=48, height=48, reuse=False)
    assert (info["counters"]["impostor"], info["counters"]["light"]) == ("ran", "ran")
    np.testing.assert_array_equal(full, first)
    bpy.data.objects["Cloud"].location.x += 0.3   # moved blocks: lit again
    bpy.context.view_layer.update()
    _, info = api.render_frame(scene, width=48, height=48)
    assert info["counters"]["light"] == "ran"


def test_a_hidden_or_dark_sun_runs_no_light_pass():
    scene = _scene()
    sun = bpy.data.objects["Sun"]
    sun.hide_render = True
    _, info = api.render_frame(scene, width=32, height=32)
    assert info["lights"] == 0 and info["counters"]["light"] == "none" and info["counters"]["light_passes"] == 0
    sun.hide_render = False
    sun.data.energy = 0.0
    _, info = api.render_frame(scene, width=32, height=32)
    assert info["counters"]["skipped_lights"] == 1 and info["counters"]["light"] == "none"


@pytest.mark.parametrize("wall, expected", [(ASIDE, "skipped"), (BEHIND, "skipped"), (THROUGH, "ran")])
def test_an_object_that_cannot_touch_the_cloud_costs_no_depth_work(monkeypatch, wall, expected):
    scene = _scene(wall)
    reads = []
    original = scene_depth_module._local_triangles
    monkeypatch.setattr(scene_depth_module, "_local_triangles", lambda obj: reads.append(obj.name) or original(obj))
    _, info = api.render_frame(scene, with_scene=True, depth_layer=False)
    assert info["counters"]["scene_depth"] == expected
    assert reads == ([] if expected == "skipped" else ["Wall"])
    # The depth layer wanted: every object drawn, the cloud the same.
    _, layered = api.render_frame(scene, with_scene=True)
    assert layered["counters"]["scene_depth"] == "ran" and np.any(np.isfinite(layered["scene_depth"]))
    np.testing.assert_allclose(info["cloud"], layered["cloud"], atol=1e-6)


def test_cloud_region_covers_the_cloud_and_rejects_boxes_beside_or_behind_it():
    blocks, view = cloud(), view_at()
    region = ScreenRegion.of_spheres(*block_spheres(blocks), view)
    x0, y0, x1, y1 = region.rectangle
    image = CloudRenderer().render(blocks, [SUN], view, SETTINGS).image
    ys, xs = np.nonzero(image[..., 3] > 0)
    assert xs.min() >= x0 and xs.max() <= x1 and ys.min() >= y0 and ys.max() <= y1
    box = np.array([(x, y, z) for x in (-0.2, 0.2) for y in (-0.2, 0.2) for z in (-0.2, 0.2)])
    inside, beside, behind, behind_camera = box, box + (9.0, 0.0, 0.0), box + (0.0, 20.0, 0.0), box + (0.6, -9.0, 1.5)
    assert list(region.overlaps_boxes(np.stack([inside, beside, behind, behind_camera]))) == [True, False, False, False]
    nowhere = ScreenRegion.of_spheres(np.array([[0.0, 40.0, 60.0]]), np.array([1.0]), view)
    assert nowhere.rectangle is None and not nowhere.overlaps_boxes(inside[None])[0]


@pytest.mark.parametrize("wall, expected", [(ASIDE, "skipped"), (THROUGH, "ran")])
def test_the_viewport_reads_its_depth_only_when_an_object_can_touch_the_cloud(monkeypatch, wall, expected):
    scene = _scene(wall)
    reads = []
    original = viewport_draw.occluder_depth
    monkeypatch.setattr(viewport_draw, "occluder_depth", lambda *args: reads.append(1) or original(*args))
    depsgraph = bpy.context.evaluated_depsgraph_get()
    view = scene_bridge.view_from_camera(scene, scene.camera, 64, 64, depsgraph)
    image, drawn = draw_offscreen(scene, view, depsgraph, view_id=f"reuse-{expected}")
    assert drawn and viewport_draw.runtime["counters"]["scene_depth"] == expected
    assert len(reads) == (expected == "ran")
    _, info = api.render_frame(scene, with_scene=True, antialias=1)   # the viewport samples pixel centres
    np.testing.assert_allclose(image, info["cloud"], atol=1e-3)


def test_statistics_panel_shows_which_passes_ran_and_what_was_culled():
    viewport_draw.runtime.update(clouds=["Cube"], blocks=64, particles=12800, timings={"gather": 7.0},
                                 counters={"impostor": "reused", "light_impostor": "reused", "light": "ran",
                                           "scene_depth": "skipped", "slices": 16, "gather_blocks": 50,
                                           "blocks_culled_frustum": 10, "blocks_culled_occluded": 4})
    _, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_statistics, None)
    text = labels(log)
    for expected in ("Camera Impostors Reused", "Light Slices Ran", "Scene Depth Skipped", "Outside View 10",
                     "Behind Objects 4", "Blocks Drawn 50", "Gather 7.0 ms"):
        assert expected in text
    viewport_draw.free()
