"""Render Cloud Image: the composite of the current frame in an Image datablock, in the Render
menu and the Render panel."""

import bpy
import numpy as np
import pytest

from impostor_clouds import api
from impostor_clouds.operators import render_image
from impostor_clouds.ui.render_panel import IMPOSTOR_CLOUDS_PT_render
from scene_builders import cube_cloud_scene, mesh_object
from ui_harness import draw_panel

pytestmark = pytest.mark.usefixtures("addon")


def test_the_image_is_the_composite_of_the_current_frame(capsys):
    scene = cube_cloud_scene(40, density=2.0, swirl_speed=2.0)
    mesh_object("Wall", [(-3, 0.2, -3), (3, 0.2, -3), (3, 0.2, 3), (-3, 0.2, 3)], [(0, 1, 2, 3)])
    scene.frame_set(5)
    assert bpy.ops.impostor_clouds.render_image() == {"FINISHED"}
    image = bpy.data.images[render_image.IMAGE_NAME]
    assert tuple(image.size) == (40, 40) and image.is_float and image.alpha_mode == "PREMUL"
    pixels = np.empty(40 * 40 * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    expected, _ = api.render_frame(scene, with_scene=True, depth_layer=False)
    assert expected[..., 3].max() > 0.5
    np.testing.assert_allclose(pixels.reshape(40, 40, 4), expected, atol=1e-6)
    assert "Render Cloud Image: frame 5" in capsys.readouterr().out
    # Again at another size: the same datablock, resized.
    scene.render.resolution_percentage = 50
    assert bpy.ops.impostor_clouds.render_image() == {"FINISHED"}
    assert tuple(bpy.data.images[render_image.IMAGE_NAME].size) == (20, 20)
    assert len([i for i in bpy.data.images if i.name.startswith(render_image.IMAGE_NAME)]) == 1


def test_no_camera_or_no_cloud_is_reported():
    assert not bpy.ops.impostor_clouds.render_image.poll()
    scene = cube_cloud_scene(16)
    bpy.data.objects["Cloud"].impostor_cloud.enabled = False
    with pytest.raises(RuntimeError, match="no visible cloud"):
        bpy.ops.impostor_clouds.render_image()
    assert render_image.IMAGE_NAME not in bpy.data.images and scene.camera is not None


def test_the_render_menu_and_the_panel_offer_it():
    draws = bpy.types.TOPBAR_MT_render._dyn_ui_initialize()
    assert render_image.render_menu_entry in draws
    cube_cloud_scene(16)
    obj = bpy.data.objects["Cloud"]
    shown, log = draw_panel(IMPOSTOR_CLOUDS_PT_render, obj)
    operators = [name for kind, name, _ in log if kind == "operator"]
    assert shown and operators == ["impostor_clouds.render_image", "impostor_clouds.render_animation",
                                   "impostor_clouds.bake_volume"]
