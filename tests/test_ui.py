"""The Clouds sidebar tab and the preferences: every draw() against the real context, through a
layout that checks each call against Blender's own UILayout signatures (property names,
operator ids, icons, keywords), since the wheel cannot build a real UILayout."""

import math
import re
from types import SimpleNamespace

import bpy
from mathutils import Matrix
import pytest

from impostor_clouds import api, budget, viewport_draw
from impostor_clouds.core.model import CloudSettings, SceneSettings, View
from impostor_clouds.gpu_shaders import gather_pass
from impostor_clouds.ui import panels, preferences
from render_inputs import look_at, perspective
from scene_builders import add_camera, add_light, cube, cube_cloud_scene, render_size
from ui_harness import CheckingLayout, camera_view, draw_offscreen, draw_panel, labels

pytestmark = pytest.mark.usefixtures("addon")


@pytest.fixture(autouse=True)
def fresh_runtime():
    viewport_draw.free()
    yield
    viewport_draw.free()


def test_every_panel_lives_in_the_clouds_tab_of_the_sidebar():
    assert len(panels.CLASSES) == 6
    for panel in panels.CLASSES:
        assert (panel.bl_space_type, panel.bl_region_type, panel.bl_category) == ("VIEW_3D", "UI", "Clouds")
        assert getattr(bpy.types, panel.__name__).is_registered
    assert [p.bl_label for p in panels.CLASSES] == ["Source", "Blocks", "Shading", "Quality", "Scene (All Clouds)",
                                                    "Statistics"]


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
    add_camera((0.0, -7.0, 0.0), (math.pi / 2, 0.0, 0.0))
    render_size(32, 32)
    # The counts and cost of the current settings, before building: the 2-unit cube at block radius 0.5.
    text = labels(draw_panel(panels.IMPOSTOR_CLOUDS_PT_source, obj)[1])
    assert "Particles 12,800" in text and "Frame (256 px)" in text
    # The mesh opened after the cloud was made: the viewport's build fails and says why.
    mesh = obj.data
    faces = [list(face.vertices) for face in mesh.polygons][1:]
    obj.data = bpy.data.meshes.new("Open")
    obj.data.from_pydata([tuple(v.co) for v in mesh.vertices], [], faces)
    obj.data.update()
    bpy.context.view_layer.update()
    view, depsgraph = camera_view(bpy.context.scene)
    assert not draw_offscreen(bpy.context.scene, view, depsgraph)[1]
    _, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_source, obj)
    text = labels(log)
    assert "No sun light" in text
    assert "not closed" in text and "edges belong to only one face" in text
    assert ("operator", "impostor_clouds.build_anyway", True) not in log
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
    assert sorted(shown) == sorted(CloudSettings.names())
    polled, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_scene, obj)   # the scene's: every one once
    assert polled and sorted(name for kind, name, _ in log if kind == "prop") == sorted(SceneSettings.names())


def test_occlusion_mode_is_greyed_out_without_object_occlusion():
    obj = cube()
    api.create_cloud(obj)
    bpy.context.scene.impostor_clouds.object_occlusion = False
    _, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_scene, obj)
    assert ("prop", "occlusion_mode", False) in log and ("prop", "self_shadowing", True) in log


def test_slices_are_greyed_out_while_automatic():
    obj = cube()
    api.create_cloud(obj)
    _, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_scene, obj)
    assert ("prop", "auto_slices", True) in log and ("prop", "slices", False) in log
    bpy.context.scene.impostor_clouds.auto_slices = False
    _, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_scene, obj)
    assert ("prop", "slices", True) in log


def test_statistics_panel_shows_the_last_viewport_frame():
    _, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_statistics, None)
    assert "No cloud drawn" in labels(log)
    scene = cube_cloud_scene(32, particles_per_block=40, prototype_count=2, rotations_per_prototype=2,
                             impostor_resolution=16)
    view, depsgraph = camera_view(scene)
    assert draw_offscreen(scene, view, depsgraph)[1]          # a real viewport frame fills the panel
    _, info = api.render_frame(scene)                         # the same cloud counted by the api
    _, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_statistics, bpy.data.objects["Cloud"])
    text = labels(log)
    assert info["particles"] == 40 * info["blocks"] > 1000   # thousands: the separator shows
    assert f"Blocks {info['blocks']:,}" in text and f"Particles {info['particles']:,}" in text
    for name in ("Impostor", "Light", "Gather"):
        assert re.search(rf"{name} \d+\.\d ms", text), (name, text)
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


def test_source_panel_shows_why_the_last_frame_failed(monkeypatch):
    obj = cube()
    api.create_cloud(obj)
    for index in range(gather_pass.MAX_LIGHTS + 1):
        add_light(name=f"Sun {index}", rotation=(0.3 + 0.1 * index, 0.2, 0.0))
    bpy.context.view_layer.update()
    view = View(look_at((0.0, -7.0, 0.0), (0.0, 0.0, 0.0)), perspective(0.8, 1.0, 0.1, 100.0), 32, 32)
    # What a 3D viewport's POST_VIEW call sees (the wheel has no window): Solid shading, this view.
    region_data = SimpleNamespace(view_matrix=Matrix(view.view_matrix.tolist()),
                                  window_matrix=Matrix(view.projection_matrix.tolist()))
    context = SimpleNamespace(space_data=SimpleNamespace(shading=SimpleNamespace(type="SOLID")),
                              region=SimpleNamespace(width=32, height=32, as_pointer=lambda: 1),
                              region_data=region_data, scene=bpy.context.scene,
                              view_layer=bpy.context.view_layer,
                              evaluated_depsgraph_get=bpy.context.evaluated_depsgraph_get)
    monkeypatch.setattr(viewport_draw, "bpy", SimpleNamespace(context=context))
    # No frame budget: over it, the draw shows a coarse image and leaves the full frame (where the
    # error is found) to the refinement timer, which the wheel does not run; whether this frame
    # fits depended on the machine's load (the test failed on loaded and slower machines).
    monkeypatch.setattr(viewport_draw, "budgets", lambda: (float("inf"), float("inf"), float("inf")))
    # Nor a time budget: nine suns' light passes came over the 2 s one with another suite beside
    # this one, and the cloud was left out before its frame could fail.
    monkeypatch.setattr(budget, "budgets", lambda context=None: (float("inf"), float("inf"), float("inf")))
    viewport_draw.draw_callback()
    monkeypatch.undo()
    expected = f"{gather_pass.MAX_LIGHTS + 1} sun lights with radiance: the cloud renderer takes at most " \
               f"{gather_pass.MAX_LIGHTS}"
    assert expected in viewport_draw.runtime["error"]
    _, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_source, obj)
    assert expected in labels(log)
