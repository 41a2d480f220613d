"""The Clouds sidebar tab and the preferences: every draw() against the real context, through a
layout that checks each call against Blender's own UILayout signatures (property names,
operator ids, icons, keywords), since the wheel cannot build a real UILayout."""

from types import SimpleNamespace

import bpy
import pytest

from impostor_clouds import api, viewport_draw
from impostor_clouds.core.model import CloudSettings
from impostor_clouds.ui import panels, preferences
from scene_builders import add_light, cube
from ui_harness import CheckingLayout, draw_panel, labels

pytestmark = pytest.mark.usefixtures("addon")


@pytest.fixture(autouse=True)
def fresh_runtime():
    viewport_draw.free()
    yield
    viewport_draw.free()


def test_every_panel_lives_in_the_clouds_tab_of_the_sidebar():
    assert len(panels.CLASSES) == 5
    for panel in panels.CLASSES:
        assert (panel.bl_space_type, panel.bl_region_type, panel.bl_category) == ("VIEW_3D", "UI", "Clouds")
        assert getattr(bpy.types, panel.__name__).is_registered
    assert [p.bl_label for p in panels.CLASSES] == ["Source", "Blocks", "Shading", "Quality", "Statistics"]


def test_source_panel_offers_make_cloud_until_the_object_is_one():
    _, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_source, None)
    assert "Select" in labels(log)
    obj = cube()
    _, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_source, obj)
    assert ("operator", "impostor_clouds.make_cloud", True) in log
    api.create_cloud(obj)
    add_light()
    bpy.context.view_layer.update()
    _, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_source, obj)
    operators = [name for kind, name, _ in log if kind == "operator"]
    assert operators == ["impostor_clouds.refresh_cloud", "impostor_clouds.remove_cloud",
                         "impostor_clouds.export_particles"]
    assert ("prop", "source", True) in log
    assert "ERROR" not in labels(log) and "sun" not in labels(log).lower()


def test_source_panel_warns_about_a_missing_sun_a_build_error_and_a_huge_cloud():
    obj = cube()
    api.create_cloud(obj)
    viewport_draw.runtime["errors"][obj.name] = "the mesh of 'Cube' is not closed: close it"
    _, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_source, obj)
    text = labels(log)
    assert "No sun light" in text
    assert "is not closed" in text
    assert ("operator", "impostor_clouds.build_anyway", True) not in log
    # The counts and cost of the current settings, before building: the 2-unit cube at block radius 0.5.
    assert "Particles 12,800" in text and "Frame (256 px)" in text
    viewport_draw.runtime["over_budget"] = [obj.name]     # the viewport left it out: over the budget
    _, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_source, obj)
    assert ("operator", "impostor_clouds.build_anyway", True) in log


def test_settings_panels_show_every_cloud_setting_once_and_only_for_a_cloud():
    obj = cube()
    setting_panels = (panels.IMPOSTOR_CLOUDS_PT_blocks, panels.IMPOSTOR_CLOUDS_PT_shading,
                      panels.IMPOSTOR_CLOUDS_PT_quality)
    assert all(draw_panel(panel, obj) == (False, []) for panel in setting_panels)
    api.create_cloud(obj)
    shown = []
    for panel in setting_panels:
        polled, log = draw_panel(panel, obj)
        assert polled
        shown += [name for kind, name, _ in log if kind == "prop"]
    assert sorted(shown) == sorted(CloudSettings.names() + ("light_resolution",))


def test_occlusion_mode_is_greyed_out_without_object_occlusion():
    obj = cube()
    api.create_cloud(obj)
    obj.impostor_cloud.object_occlusion = False
    _, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_shading, obj)
    assert ("prop", "occlusion_mode", False) in log and ("prop", "density", True) in log


def test_slices_are_greyed_out_while_automatic():
    obj = cube()
    api.create_cloud(obj)
    _, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_quality, obj)
    assert ("prop", "auto_slices", True) in log and ("prop", "slices", False) in log
    obj.impostor_cloud.auto_slices = False
    _, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_quality, obj)
    assert ("prop", "slices", True) in log


def test_statistics_panel_shows_the_last_viewport_frame():
    _, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_statistics, None)
    assert "No cloud drawn" in labels(log)
    viewport_draw.runtime.update(clouds=["Cube"], blocks=64, particles=12800,
                                 timings={"impostor": 12.25, "light": 3.5, "gather": 7.0})
    _, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_statistics, None)
    text = labels(log)
    for expected in ("Blocks 64", "Particles 12,800", "Impostor 12.2 ms", "Light 3.5 ms", "Gather 7.0 ms"):
        assert expected in text
    assert "Refining" not in text
    viewport_draw.runtime["refining"] = True
    _, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_statistics, None)
    assert "Refining" in labels(log)


def test_preferences_draw_and_their_presets_are_valid_settings():
    log = []
    cls = preferences.IMPOSTOR_CLOUDS_AP_preferences
    cls.draw(SimpleNamespace(layout=CheckingLayout(log), bl_rna=cls.bl_rna), bpy.context)
    assert [name for kind, name, _ in log] == ["quality", "impostor_cache_size", "particle_budget", "time_budget",
                                               "frame_budget"]
    prefs_rna = preferences.IMPOSTOR_CLOUDS_AP_preferences.bl_rna.properties
    assert prefs_rna["quality"].default == "BALANCED"
    assert set(prefs_rna["quality"].enum_items.keys()) == set(preferences.QUALITY_PRESETS)
    assert preferences.IMPOSTOR_CLOUDS_AP_preferences.bl_idname == "impostor_clouds"
    for preset in preferences.QUALITY_PRESETS.values():
        CloudSettings().with_changes(**preset).validated()
    # Not enabled as an add-on here (imported by the tests): the balanced defaults.
    assert preferences.quality_settings() == preferences.QUALITY_PRESETS["BALANCED"]
    assert preferences.impostor_cache_size() == preferences.DEFAULT_IMPOSTOR_CACHE


def test_source_panel_shows_why_the_last_frame_failed():
    obj = cube()
    api.create_cloud(obj)
    add_light()
    bpy.context.view_layer.update()
    viewport_draw.runtime["error"] = "3 sun lights with radiance: the cloud renderer takes at most 2"
    _, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_source, obj)
    assert "takes at most 2" in labels(log)
