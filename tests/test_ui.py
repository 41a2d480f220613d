"""The Clouds sidebar tab and the preferences: every draw() against the real context, through a
layout that checks each call against Blender's own UILayout signatures (property names,
operator ids, icons, keywords), since the wheel cannot build a real UILayout."""

from types import SimpleNamespace

import bpy
import pytest

import impostor_clouds
from impostor_clouds import api, viewport_draw
from impostor_clouds.core.model import CloudSettings
from impostor_clouds.ui import panels, preferences

_FUNCTIONS = bpy.types.UILayout.bl_rna.functions
ICONS = set(_FUNCTIONS["label"].parameters["icon"].enum_items.keys())
CUBE_VERTICES = [(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
CUBE_FACES = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]


class CheckingLayout:
    """Records what a draw() puts in the layout; fails on anything Blender would reject."""

    def __init__(self, log):
        self.log = log
        self.active = True
        self.enabled = True
        self.use_property_split = False
        self.use_property_decorate = True

    def _check(self, function, kwargs):
        parameters = _FUNCTIONS[function].parameters
        unknown = set(kwargs) - set(parameters.keys())
        assert not unknown, f"UILayout.{function} has no parameter(s) {unknown}"
        if "icon" in kwargs:
            assert kwargs["icon"] in ICONS, f"unknown icon {kwargs['icon']!r}"

    def _sub(self, function, kwargs):
        self._check(function, kwargs)
        return CheckingLayout(self.log)

    def row(self, **kwargs):
        return self._sub("row", kwargs)

    def column(self, **kwargs):
        return self._sub("column", kwargs)

    def grid_flow(self, **kwargs):
        return self._sub("grid_flow", kwargs)

    def box(self, **kwargs):
        return self._sub("box", kwargs)

    def label(self, **kwargs):
        self._check("label", kwargs)
        self.log.append(("label", kwargs.get("text", ""), self.active))

    def prop(self, data, property, **kwargs):
        self._check("prop", kwargs)
        assert property in data.bl_rna.properties, f"{data.bl_rna.identifier} has no property {property!r}"
        self.log.append(("prop", property, self.active))

    def operator(self, operator, **kwargs):
        self._check("operator", kwargs)
        module, name = operator.split(".")
        assert name in dir(getattr(bpy.ops, module)), f"no operator {operator}"
        getattr(getattr(bpy.ops, module), name).get_rna_type()
        self.log.append(("operator", operator, self.active))
        return SimpleNamespace()


@pytest.fixture(scope="module", autouse=True)
def addon():
    impostor_clouds.register()
    yield
    impostor_clouds.unregister()


@pytest.fixture(autouse=True)
def fresh_runtime():
    viewport_draw.free()
    yield
    viewport_draw.free()


def draw(panel, obj):
    """(poll, log) of ``panel`` drawn with ``obj`` active."""
    log = []
    with bpy.context.temp_override(active_object=obj, object=obj):
        context = bpy.context
        if hasattr(panel, "poll") and not panel.poll(context):
            return False, log
        panel.draw(SimpleNamespace(layout=CheckingLayout(log), properties=getattr(panel, "properties", ()),
                                   active_when=getattr(panel, "active_when", {})), context)
    return True, log


def cube(name="Cube"):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(CUBE_VERTICES, [], CUBE_FACES)
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def add_sun():
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    bpy.context.scene.collection.objects.link(sun)
    bpy.context.view_layer.update()


def labels(log):
    return " ".join(text for kind, text, _ in log if kind == "label")


def test_every_panel_lives_in_the_clouds_tab_of_the_sidebar():
    assert len(panels.CLASSES) == 5
    for panel in panels.CLASSES:
        assert (panel.bl_space_type, panel.bl_region_type, panel.bl_category) == ("VIEW_3D", "UI", "Clouds")
        assert getattr(bpy.types, panel.__name__).is_registered
    assert [p.bl_label for p in panels.CLASSES] == ["Source", "Blocks", "Shading", "Quality", "Statistics"]


def test_source_panel_offers_make_cloud_until_the_object_is_one():
    _, log = draw(panels.IMPOSTOR_CLOUDS_PT_source, None)
    assert "Select" in labels(log)
    obj = cube()
    _, log = draw(panels.IMPOSTOR_CLOUDS_PT_source, obj)
    assert ("operator", "impostor_clouds.make_cloud", True) in log
    api.create_cloud(obj)
    add_sun()
    _, log = draw(panels.IMPOSTOR_CLOUDS_PT_source, obj)
    operators = [name for kind, name, _ in log if kind == "operator"]
    assert operators == ["impostor_clouds.refresh_cloud", "impostor_clouds.remove_cloud",
                         "impostor_clouds.export_particles"]
    assert ("prop", "source", True) in log
    assert "ERROR" not in labels(log) and "sun" not in labels(log).lower()


def test_source_panel_warns_about_a_missing_sun_a_build_error_and_a_huge_cloud():
    obj = cube()
    api.create_cloud(obj)
    viewport_draw.runtime["errors"][obj.name] = "the mesh of 'Cube' is not closed: close it"
    viewport_draw.runtime["particles"] = panels.LARGE_PARTICLE_COUNT + 1
    _, log = draw(panels.IMPOSTOR_CLOUDS_PT_source, obj)
    text = labels(log)
    assert "No sun light" in text
    assert "is not closed" in text
    assert "slow" in text


def test_settings_panels_show_every_cloud_setting_once_and_only_for_a_cloud():
    obj = cube()
    setting_panels = (panels.IMPOSTOR_CLOUDS_PT_blocks, panels.IMPOSTOR_CLOUDS_PT_shading,
                      panels.IMPOSTOR_CLOUDS_PT_quality)
    assert all(draw(panel, obj) == (False, []) for panel in setting_panels)
    api.create_cloud(obj)
    shown = []
    for panel in setting_panels:
        polled, log = draw(panel, obj)
        assert polled
        shown += [name for kind, name, _ in log if kind == "prop"]
    assert sorted(shown) == sorted(CloudSettings.names() + ("light_resolution",))


def test_occlusion_mode_is_greyed_out_without_object_occlusion():
    obj = cube()
    api.create_cloud(obj)
    obj.impostor_cloud.object_occlusion = False
    _, log = draw(panels.IMPOSTOR_CLOUDS_PT_shading, obj)
    assert ("prop", "occlusion_mode", False) in log and ("prop", "density", True) in log


def test_slices_are_greyed_out_while_automatic():
    obj = cube()
    api.create_cloud(obj)
    _, log = draw(panels.IMPOSTOR_CLOUDS_PT_quality, obj)
    assert ("prop", "auto_slices", True) in log and ("prop", "slices", False) in log
    obj.impostor_cloud.auto_slices = False
    _, log = draw(panels.IMPOSTOR_CLOUDS_PT_quality, obj)
    assert ("prop", "slices", True) in log


def test_statistics_panel_shows_the_last_viewport_frame():
    _, log = draw(panels.IMPOSTOR_CLOUDS_PT_statistics, None)
    assert "No cloud drawn" in labels(log)
    viewport_draw.runtime.update(clouds=["Cube"], blocks=64, particles=12800,
                                 timings={"impostor": 12.25, "light": 3.5, "gather": 7.0})
    _, log = draw(panels.IMPOSTOR_CLOUDS_PT_statistics, None)
    text = labels(log)
    for expected in ("Blocks 64", "Particles 12,800", "Impostor 12.2 ms", "Light 3.5 ms", "Gather 7.0 ms"):
        assert expected in text


def test_preferences_draw_and_their_presets_are_valid_settings():
    log = []
    cls = preferences.IMPOSTOR_CLOUDS_AP_preferences
    cls.draw(SimpleNamespace(layout=CheckingLayout(log), bl_rna=cls.bl_rna), bpy.context)
    assert [name for kind, name, _ in log] == ["quality", "impostor_cache_size"]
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
    add_sun()
    viewport_draw.runtime["error"] = "3 sun lights with radiance: the cloud renderer takes at most 2"
    _, log = draw(panels.IMPOSTOR_CLOUDS_PT_source, obj)
    assert "takes at most 2" in labels(log)
