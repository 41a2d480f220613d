"""The scene's gather_mode property: its default is RenderSettings', it reaches the renderer's
settings and survives save and reload."""

import bpy
import pytest

from impostor_clouds import properties, scene_bridge
from impostor_clouds.core.model import GATHER_MODES, RenderSettings
from scene_builders import primitive_cube

pytestmark = pytest.mark.usefixtures("addon")


def test_gather_mode_reaches_the_render_settings_and_survives_reload(tmp_path):
    rna = properties.IMPOSTOR_CLOUDS_PG_scene.bl_rna.properties["gather_mode"]
    assert {item.identifier for item in rna.enum_items} == set(GATHER_MODES)
    assert bpy.context.scene.impostor_clouds.gather_mode == RenderSettings().gather_mode
    cloud = primitive_cube(name="Cloudy")
    for mode in GATHER_MODES:
        bpy.context.scene.impostor_clouds.gather_mode = mode
        assert scene_bridge.render_settings(bpy.context.scene, [cloud]).gather_mode == mode
    path = str(tmp_path / "gather.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.context.scene.impostor_clouds.gather_mode == RenderSettings().gather_mode
    bpy.ops.wm.open_mainfile(filepath=path)
    assert bpy.context.scene.impostor_clouds.gather_mode == GATHER_MODES[-1]
