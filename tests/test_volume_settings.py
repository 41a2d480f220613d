"""The scene's gather_mode and depth_detail properties: their defaults are RenderSettings', they
reach the renderer's settings and survive save and reload."""

import bpy
import pytest

from impostor_clouds import properties, scene_bridge
from impostor_clouds.core.model import DEPTH_DETAILS, GATHER_MODES, RenderSettings
from scene_builders import primitive_cube

pytestmark = pytest.mark.usefixtures("addon")


@pytest.mark.parametrize("name, values", [("gather_mode", GATHER_MODES), ("depth_detail", tuple(DEPTH_DETAILS))])
def test_the_setting_reaches_the_render_settings_and_survives_reload(tmp_path, name, values):
    rna = properties.IMPOSTOR_CLOUDS_PG_scene.bl_rna.properties[name]
    assert {item.identifier for item in rna.enum_items} == set(values)
    group = bpy.context.scene.impostor_clouds
    assert getattr(group, name) == getattr(RenderSettings(), name) == values[0]
    cloud = primitive_cube(name="Cloudy")
    for value in values:
        setattr(bpy.context.scene.impostor_clouds, name, value)
        assert getattr(scene_bridge.render_settings(bpy.context.scene, [cloud]), name) == value
    path = str(tmp_path / f"{name}.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert getattr(bpy.context.scene.impostor_clouds, name) == values[0]
    bpy.ops.wm.open_mainfile(filepath=path)
    assert getattr(bpy.context.scene.impostor_clouds, name) == values[-1]
