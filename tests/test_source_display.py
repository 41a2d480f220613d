"""The cloud's source out of the way: wire in the viewport, invisible to renders, restored by
Remove Cloud, by undo and across save and reload; never occluding its own cloud in the viewport."""

import bpy
import numpy as np
import pytest

from impostor_clouds import api, compositing, source_display, viewport_draw
from scene_builders import cube, cube_cloud_scene, emitter, mesh_object
from ui_harness import camera_view, draw_offscreen, run

pytestmark = pytest.mark.usefixtures("addon")


def _state(obj):
    return {"display_type": obj.display_type, **{name: getattr(obj, name) for name in source_display.RAY_FLAGS}}


def _unusual(obj):
    """A state a user may have set before Make Cloud (not Blender's defaults)."""
    obj.display_type = "BOUNDS"
    obj.visible_shadow = False
    obj.visible_glossy = False
    return _state(obj)


def _out_of_the_way(obj):
    return obj.display_type == "WIRE" and not any(getattr(obj, name) for name in source_display.RAY_FLAGS)


@pytest.mark.parametrize("make", ["volume", "particles"])
def test_make_cloud_moves_the_source_out_of_the_way_and_remove_restores_it(make):
    obj = cube() if make == "volume" else emitter(10)
    before = _unusual(obj)
    assert run(bpy.ops.impostor_clouds.make_cloud, obj) == {"FINISHED"}
    assert _out_of_the_way(obj)
    assert not obj.hide_render          # the cloud logic's "off in renders" switch is untouched
    assert run(bpy.ops.impostor_clouds.remove_cloud, obj) == {"FINISHED"}
    assert _state(obj) == before
    assert source_display.STORED not in obj.keys()


def test_a_failed_make_cloud_changes_nothing():
    obj = mesh_object("Plane", [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)], [(0, 1, 2, 3)])
    before = _state(obj)
    with pytest.raises(RuntimeError, match="clos"):
        run(bpy.ops.impostor_clouds.make_cloud, obj)
    assert _state(obj) == before and source_display.STORED not in obj.keys()


def test_undo_restores_the_display_and_redo_hides_it_again():
    obj = cube()
    before = _unusual(obj)
    bpy.ops.ed.undo_push(message="cube")
    run(bpy.ops.impostor_clouds.make_cloud, obj, undo=True)
    assert _out_of_the_way(bpy.data.objects["Cube"])
    assert bpy.ops.ed.undo() == {"FINISHED"}
    assert _state(bpy.data.objects["Cube"]) == before
    assert bpy.ops.ed.redo() == {"FINISHED"}
    restored = bpy.data.objects["Cube"]
    assert _out_of_the_way(restored)
    run(bpy.ops.impostor_clouds.remove_cloud, restored, undo=True)
    assert _state(bpy.data.objects["Cube"]) == before


def test_the_stored_display_survives_save_and_reload(tmp_path):
    obj = cube()
    before = _unusual(obj)
    api.create_cloud(obj)
    path = str(tmp_path / "cloud.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path, check_existing=False)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
    reloaded = bpy.data.objects["Cube"]
    assert _out_of_the_way(reloaded) and reloaded.impostor_cloud.enabled
    api.remove_cloud(reloaded)
    assert _state(reloaded) == before


def test_cycles_renders_no_source_mesh_and_no_shadow_of_it():
    scene = cube_cloud_scene(16, density=2.0)
    floor = mesh_object("Floor", [(-9, -9, -2), (9, -9, -2), (9, 9, -2), (-9, 9, -2)], [(0, 1, 2, 3)])
    scene.render.engine = "CYCLES"
    scene.cycles.samples = 1
    scene.cycles.use_denoising = False
    scene.render.film_transparent = True
    image = compositing.render_scene(scene, hidden=())   # nothing hidden by the compositor here
    # The floor fills the lower part; a source mesh in the middle would be an opaque cube with a
    # shadow. With the flags off, Cycles' own frame is the floor alone: same with the cube deleted.
    bpy.data.objects.remove(bpy.data.objects["Cloud"])
    without = compositing.render_scene(scene, hidden=())
    assert image[..., 3].max() == 1.0 and floor.name == "Floor"
    np.testing.assert_allclose(image, without, atol=1e-6)


def _cloud_before_a_wall():
    """The cube cloud with a wall behind it: the scene depth is drawn (it touches the clouds'
    screen rectangle) but nothing is in front of the cloud."""
    scene = cube_cloud_scene(48, density=2.0)
    mesh_object("Wall", [(-6, 3, -6), (6, 3, -6), (6, 3, 6), (-6, 3, 6)], [(0, 1, 2, 3)])
    bpy.context.view_layer.update()
    return scene


def test_a_solid_source_never_occludes_its_own_cloud_in_the_viewport():
    scene = _cloud_before_a_wall()
    source = bpy.data.objects["Cloud"]
    source.display_type = "SOLID"           # the user set it back: its faces are in the depth
    view, depsgraph = camera_view(scene)
    with_source, drawn = draw_offscreen(scene, view, depsgraph, sources=True, view_id="with source")
    assert drawn
    without_source, _ = draw_offscreen(scene, view, depsgraph, occluders=False, view_id="alone")
    # The cube's front faces are nearer than every block behind them: read from the framebuffer,
    # they would hide most of the cloud (alpha near 0). Drawn without the source, nothing does.
    assert without_source[..., 3].max() > 0.5
    np.testing.assert_allclose(with_source, without_source, atol=1e-5)


def test_the_framebuffer_depth_would_have_hidden_the_cloud(monkeypatch):
    """The test above can fail: the old rule (the framebuffer's depth) loses the cloud."""
    scene = _cloud_before_a_wall()
    bpy.data.objects["Cloud"].display_type = "SOLID"
    view, depsgraph = camera_view(scene)
    monkeypatch.setattr(viewport_draw, "occluder_depth", lambda d, v, c, r: viewport_draw.framebuffer_scene_depth(v))
    occluded, _ = draw_offscreen(scene, view, depsgraph, sources=True, view_id="framebuffer")
    alone, _ = draw_offscreen(scene, view, depsgraph, occluders=False, view_id="alone")
    # Measured: a quarter of the coverage lost (the blocks straddling the cube's faces are cut).
    assert occluded[..., 3].sum() < 0.85 * alone[..., 3].sum()
    assert np.abs(occluded - alone).max() > 0.2
