"""The 3D viewport path: rendered with the view's own matrices, occluded by the depth already
drawn, laid over it as a premultiplied quad; kept between redraws; its handlers."""

import bpy
import numpy as np
import pytest

import impostor_clouds
from impostor_clouds import api, handlers, scene_bridge, viewport_draw
from impostor_clouds.core.model import CloudError, View
from impostor_clouds.gpu_shaders.renderer import CloudRenderer
from scene_builders import add_camera, cube_cloud_scene, mesh_object
from ui_harness import camera_view, draw_offscreen

pytestmark = pytest.mark.usefixtures("addon")

SIZE = 64


@pytest.fixture(autouse=True)
def ample_frame_budget(monkeypatch):
    """These tests check the image path, drawn at once: a frame budget nothing here exceeds
    (test_viewport_budget.py tests the refinement over the real one)."""
    particles, seconds, _ = viewport_draw.budgets()
    monkeypatch.setattr(viewport_draw, "budgets", lambda context=None: (particles, seconds, 600.0))


@pytest.fixture
def scene():
    """A cube cloud lit by a sun, a wall cutting through it, a camera; Workbench for speed."""
    scene = cube_cloud_scene(SIZE)
    wall = mesh_object("Wall", [(-3, 0.2, -3), (3, 0.2, -3), (3, 0.2, 3), (-3, 0.2, 3)], [(0, 1, 2, 3)])
    wall.rotation_euler = (0.3, 0.0, 0.4)
    bpy.context.view_layer.update()
    return scene


def test_linear_depth_inverts_perspective_and_orthographic_projections():
    camera = add_camera()
    depths = np.array([0.5, 1.0, 7.25, 40.0])
    for kind in ("PERSP", "ORTHO"):
        camera.data.type = kind
        camera.data.clip_start, camera.data.clip_end = 0.1, 100.0
        camera.data.shift_x = 0.2   # lens shift moves x only, never the depth
        projection = np.array(camera.calc_matrix_camera(bpy.context.evaluated_depsgraph_get(), x=64, y=48))
        points = np.stack([np.full(4, 0.3), np.full(4, -0.2), -depths, np.ones(4)])
        clip = projection @ points
        window = 0.5 * clip[2] / clip[3] + 0.5
        recovered = viewport_draw.linear_depth(np.append(window, 1.0), projection)
        np.testing.assert_allclose(recovered[:4], depths, rtol=1e-5)
        assert recovered[4] == np.inf   # depth 1: nothing drawn there


def test_viewport_path_matches_render_frame_for_the_camera_view(scene):
    reference, info = api.render_frame(scene, with_scene=True, antialias=1)   # the viewport samples pixel centres
    cloud_alone = info["cloud"]
    view, depsgraph = camera_view(scene)
    image, drawn = draw_offscreen(scene, view, depsgraph)
    assert drawn
    # The wall really hides part of the cloud: without the scene depth it would differ.
    unoccluded, _ = api.render_frame(scene, antialias=1)
    assert np.abs(unoccluded - cloud_alone).max() > 0.2
    # Same renderer, same blocks; the depth read back from the viewport's 24/32-bit buffer
    # and linearised matches the render path's drawn linear depth to about 1e-5 relative.
    assert cloud_alone[..., 3].max() > 0.5
    np.testing.assert_allclose(image, cloud_alone, atol=1e-3)
    assert np.abs(image - cloud_alone).mean() < 1e-5


def test_rendered_shading_is_occluded_without_the_engines_depth(scene):
    """Rendered shading: Cycles leaves no depth in the viewport's framebuffer (EEVEE and Workbench
    their own); the clouds are still occluded as in render_frame, by the depth drawn here."""
    _, info = api.render_frame(scene, with_scene=True, antialias=1)   # the viewport samples pixel centres
    view, depsgraph = camera_view(scene)
    image, drawn = draw_offscreen(scene, view, depsgraph, occluders=False, view_id="rendered")
    assert drawn and info["cloud"][..., 3].max() > 0.5
    np.testing.assert_allclose(image, info["cloud"], atol=1e-3)
    assert np.abs(image - info["cloud"]).mean() < 1e-5


def test_statistics_report_the_last_viewport_frame(scene):
    view, depsgraph = camera_view(scene)
    draw_offscreen(scene, view, depsgraph)
    stats = viewport_draw.runtime
    assert stats["clouds"] == ["Cloud"] and stats["errors"] == {}
    blocks = scene_bridge.block_set(bpy.data.objects["Cloud"], depsgraph)
    assert stats["blocks"] == len(blocks)
    assert stats["particles"] == len(blocks) * bpy.data.objects["Cloud"].impostor_cloud.particles_per_block
    assert {"impostor", "light", "gather", "scene_depth"} <= set(stats["timings"])


def test_kept_image_is_drawn_again_until_something_changes(scene, monkeypatch):
    calls = []
    original = CloudRenderer.render_texture

    def counting(self, *args, **kwargs):
        calls.append(1)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(CloudRenderer, "render_texture", counting)
    view, depsgraph = camera_view(scene)
    first, _ = draw_offscreen(scene, view, depsgraph)
    second, _ = draw_offscreen(scene, view, depsgraph)
    assert len(calls) == 1
    np.testing.assert_array_equal(first, second)   # the kept texture, drawn again
    scene.frame_set(2)
    draw_offscreen(scene, view, depsgraph)
    assert len(calls) == 2
    bpy.data.objects["Cloud"].impostor_cloud.density = 5.0   # a parameter
    draw_offscreen(scene, view, depsgraph)
    assert len(calls) == 3
    bpy.data.objects["Sun"].rotation_euler.x += 0.2          # a light (depsgraph update)
    bpy.context.view_layer.update()
    draw_offscreen(scene, view, depsgraph)
    assert len(calls) == 4
    shifted = view.view_matrix.copy()
    shifted[0, 3] += 0.05
    moved = View(shifted, view.projection_matrix, SIZE, SIZE)
    draw_offscreen(scene, moved, depsgraph)                   # the view
    assert len(calls) == 5
    bpy.data.objects["Cloud"].select_set(True)               # selection alone does not re-render
    bpy.context.view_layer.update()
    draw_offscreen(scene, moved, depsgraph)
    assert len(calls) == 5


def test_a_deleted_source_or_a_reloaded_file_draws_nothing_quietly(scene, capsys):
    view, depsgraph = camera_view(scene)
    draw_offscreen(scene, view, depsgraph)
    bpy.data.objects.remove(bpy.data.objects["Cloud"])
    bpy.context.view_layer.update()
    image, drawn = draw_offscreen(scene, view, bpy.context.evaluated_depsgraph_get())
    assert not drawn and image.max() == 0.0
    assert viewport_draw.runtime["clouds"] == [] and not viewport_draw._views
    bpy.ops.wm.read_factory_settings(use_empty=True)
    image, drawn = draw_offscreen(bpy.context.scene, view, bpy.context.evaluated_depsgraph_get())
    assert not drawn
    assert "Traceback" not in capsys.readouterr().err


def test_a_cloud_that_cannot_be_built_is_reported_and_the_others_drawn(scene):
    broken = mesh_object("Open", [(-1, -1, 0), (1, -1, 0), (1, 1, 0)], [(0, 1, 2)])
    broken.impostor_cloud.enabled = True   # made a cloud behind the operator's back, then opened
    view, depsgraph = camera_view(scene)
    _, drawn = draw_offscreen(scene, view, depsgraph)
    assert drawn
    assert viewport_draw.runtime["clouds"] == ["Cloud"]
    assert "Open" in viewport_draw.runtime["errors"]["Open"]


def _view3d_window():
    area = next(a for a in bpy.context.window.screen.areas if a.type == "VIEW_3D")
    return area, next(r for r in area.regions if r.type == "WINDOW")


@pytest.mark.parametrize("shading, drawn, engine", [
    ("SOLID", True, None), ("MATERIAL", True, "EEVEE"), ("WIREFRAME", False, None),
    ("RENDERED", True, "BLENDER_WORKBENCH"), ("RENDERED", True, "EEVEE"), ("RENDERED", True, "CYCLES")])
def test_draw_callback_uses_the_regions_matrices_in_solid_material_and_rendered(scene, monkeypatch, shading,
                                                                                drawn, engine):
    seen = []
    monkeypatch.setattr(viewport_draw, "draw_clouds", lambda *args, **kwargs: seen.append((args, kwargs)))
    area, region = _view3d_window()
    engines = bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items.keys()
    if engine == "EEVEE":   # Material Preview is offered only with an engine that has material previews
        engine = "BLENDER_EEVEE_NEXT" if "BLENDER_EEVEE_NEXT" in engines else "BLENDER_EEVEE"
    if engine is not None:
        scene.render.engine = engine
    area.spaces.active.shading.type = shading
    with bpy.context.temp_override(area=area, region=region, space_data=area.spaces.active):
        viewport_draw.draw_callback()
        region_3d = bpy.context.region_data
        expected = (np.array(region_3d.view_matrix), np.array(region_3d.window_matrix))
    assert bool(seen) == drawn
    if drawn:
        (_, _, view, _), kwargs = seen[0]
        np.testing.assert_array_equal(view.view_matrix, expected[0])
        np.testing.assert_array_equal(view.projection_matrix, expected[1])
        assert (view.width, view.height) == (region.width, region.height)
        assert kwargs["view_id"] == region.as_pointer()


def test_handlers_are_installed_once_and_survive_a_file_load(scene):
    assert handlers.draw_handler_installed()
    assert len(handlers.installed_app_handlers()) == 9   # 4 + the render handlers (native_render.py)
    handlers.register()   # twice: still one of each
    assert all(handlers_list.count(function) == 1 for handlers_list, function in handlers.installed_app_handlers())
    view, depsgraph = camera_view(scene)
    draw_offscreen(scene, view, depsgraph)
    api.render_frame(scene)
    assert viewport_draw._views and api._renderer is not None
    bpy.ops.wm.read_factory_settings(use_empty=True)    # load_pre frees every GPU resource, load_post re-adds
    assert not viewport_draw._views and viewport_draw._overlay is None and api._renderer is None
    assert handlers.draw_handler_installed()


def test_unregister_removes_every_handler_and_register_restores_them():
    impostor_clouds.unregister()
    try:
        assert not handlers.draw_handler_installed()
        assert handlers.installed_app_handlers() == []
        assert not hasattr(bpy.types.Object, "impostor_cloud")
    finally:
        impostor_clouds.register()
    assert handlers.draw_handler_installed() and len(handlers.installed_app_handlers()) == 9


def test_draw_callback_reports_scene_errors_in_the_panel_and_prints_a_bug_once(monkeypatch, capsys):
    area, region = _view3d_window()
    area.spaces.active.shading.type = "SOLID"
    failures = [CloudError("sun 'Sun' has no direction: give it a non-zero scale"), RuntimeError("a bug"),
                RuntimeError("a bug")]

    def failing(*args, **kwargs):
        raise failures.pop(0)

    monkeypatch.setattr(viewport_draw, "draw_clouds", failing)
    with bpy.context.temp_override(area=area, region=region, space_data=area.spaces.active):
        viewport_draw.draw_callback()
        assert "no direction" in viewport_draw.runtime["error"]
        assert "Traceback" not in capsys.readouterr().err
        viewport_draw.draw_callback()
        viewport_draw.draw_callback()
    assert capsys.readouterr().err.count("RuntimeError: a bug") == 1   # no flood on every redraw


def test_a_still_view_accumulates_jittered_frames_toward_the_antialiased_image(scene):
    """After its full image a still view adds one jittered frame per timer tick (16 in all): the
    drawn image converges to the pixel-averaged one; a view change starts again."""
    from image_measures import relative_rmse_rgba
    view, depsgraph = camera_view(scene)
    plain, drawn = draw_offscreen(scene, view, depsgraph, view_id="accumulate")
    assert drawn and viewport_draw.accumulating() and handlers.refine_timer_installed()
    ticks = 0
    while viewport_draw.accumulating():
        viewport_draw.refine_tick()
        ticks += 1
        assert ticks <= 20, "the accumulation never ends"
    accumulated, _ = draw_offscreen(scene, view, depsgraph, view_id="accumulate")
    state = viewport_draw._views["accumulate"]
    assert state.accumulator.count == state.accumulator.samples == 16
    _, info = api.render_frame(scene, with_scene=True, antialias=4)    # the pixel-averaged cloud layer
    before, after = relative_rmse_rgba(plain, info["cloud"]), relative_rmse_rgba(accumulated, info["cloud"])
    print(f"viewport against 4 x 4 samples: centre-sampled {before:.3f}, accumulated {after:.3f}")
    # Measured 0.041 -> 0.015 (relative RMSE of RGBA, llvmpipe); bound: under two thirds of the first.
    assert after < 0.67 * before
    turned = View(np.array(view.view_matrix) @ _turn_z(0.05), view.projection_matrix, view.width, view.height)
    draw_offscreen(scene, turned, depsgraph, view_id="accumulate")
    assert state.accumulation is not None and state.accumulation.key == state.key    # started again
    assert state.texture is not state.accumulator.texture                            # the plain image first


def _turn_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
