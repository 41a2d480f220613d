"""The quality presets (ui/preferences.py) do what their descriptions say: a cloud made with each
renders with its particles per block and impostor resolution, and with the scene's automatic
light slices, which no preset changes."""

import math
import re
from types import SimpleNamespace

import bpy
import pytest

from impostor_clouds import api, scene_bridge
from impostor_clouds.core.model import CloudSettings, SceneSettings
from impostor_clouds.core.particles import recentred
from impostor_clouds.core.slice_count import AUTO_SLICES, automatic_slices
from impostor_clouds.ui import preferences
from scene_builders import add_camera, add_light, cube, render_size
from ui_harness import run

pytestmark = pytest.mark.usefixtures("addon")

DESCRIPTIONS = {item[0]: item[2] for item in preferences._QUALITY_ITEMS}


@pytest.mark.parametrize("name", sorted(preferences.QUALITY_PRESETS))
def test_each_description_names_exactly_what_its_preset_sets(name):
    preset = preferences.QUALITY_PRESETS[name]
    assert set(preset) == {"particles_per_block", "impostor_resolution"}
    assert set(preset) <= set(CloudSettings.names()) and not set(preset) & set(SceneSettings.names())
    description = DESCRIPTIONS[name]
    assert int(re.search(r"(\d+) particles per block", description).group(1)) == preset["particles_per_block"]
    assert int(re.search(r"(\d+) px impostors", description).group(1)) == preset["impostor_resolution"]
    assert "automatic" in description and "slices" in description


@pytest.mark.parametrize("name", sorted(preferences.QUALITY_PRESETS))
def test_a_cloud_made_with_each_preset_renders_with_what_it_says(name, monkeypatch):
    # A time budget no frame reaches: the estimate is calibrated on this machine's speed, and HIGH's
    # cube came to 2.2 s against the default 2 s with another suite running beside this one (the
    # budget's refusal is tested in test_cost).
    chosen = SimpleNamespace(quality=name, impostor_cache_size=preferences.DEFAULT_IMPOSTOR_CACHE,
                             particle_budget=preferences.DEFAULT_PARTICLE_BUDGET,
                             time_budget=600.0, frame_budget=preferences.DEFAULT_FRAME_BUDGET)
    monkeypatch.setattr(preferences, "addon_preferences", lambda context=None: chosen)
    preset = preferences.QUALITY_PRESETS[name]
    add_camera((0.0, -7.0, 0.0), (math.pi / 2, 0.0, 0.0))
    add_light(rotation=(0.4, 0.3, 0.0), energy=3.0)
    render_size(48, 48)
    obj = cube()
    scene = bpy.context.scene
    before = scene.impostor_clouds.to_settings()
    assert run(bpy.ops.impostor_clouds.make_cloud, obj) == {"FINISHED"}
    assert scene.impostor_clouds.to_settings() == before       # the scene's settings untouched
    image, info = api.render_frame(scene)
    assert image[..., 3].max() > 0.3
    assert info["particles"] == info["blocks"] * preset["particles_per_block"]
    assert info["render_settings"].impostor_resolution == preset["impostor_resolution"]
    assert info["render_settings"].slices == AUTO_SLICES
    depsgraph = scene_bridge.evaluated_depsgraph(scene)
    blocks = scene_bridge.merged_block_set([obj], depsgraph)
    directions = [light.direction for light in scene_bridge.sun_lights(scene, depsgraph)]
    # The renderer counts on the blocks recentred on the camera (the light-map cells move with them).
    centred, _, _ = recentred(blocks, scene_bridge.view_from_camera(scene, scene.camera, 48, 48, depsgraph))
    assert info["counters"]["slices"] == automatic_slices(centred, directions)
