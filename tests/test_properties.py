"""The settings PropertyGroups: names and ranges against CloudSettings, validation, update tags, save/reload."""

import math

import bpy
import pytest

from impostor_clouds import api, properties, scene_bridge
from impostor_clouds.core.model import (INVALIDATES, MIN_LIGHT_SLICES, CloudError, CloudSettings, RenderSettings,
                                       SceneSettings)
from impostor_clouds.core.slice_count import AUTO_SLICES
from scene_builders import primitive_cube

pytestmark = pytest.mark.usefixtures("addon")


def test_every_cloud_setting_is_a_property_with_the_same_default():
    group = primitive_cube().impostor_cloud
    rna = properties.IMPOSTOR_CLOUDS_PG_cloud.bl_rna.properties
    defaults = CloudSettings()
    for name in CloudSettings.names():
        assert name in rna, name
        value = getattr(group, name)
        expected = getattr(defaults, name)
        if name == "albedo":
            assert tuple(value) == pytest.approx(expected)
        else:
            assert value == pytest.approx(expected) if isinstance(expected, float) else value == expected, name
    assert rna["block_radius"].unit == "LENGTH" and rna["particle_radius"].unit == "LENGTH"
    assert rna["albedo"].subtype == "COLOR"
    assert {item.identifier for item in rna["distribution"].enum_items} == {"UNIFORM", "GAUSSIAN", "CLUMPED"}
    # Every hard range admits only values CloudSettings accepts at its ends.
    for name in ("particles_per_block", "prototype_count", "rotations_per_prototype",
                 "impostor_resolution", "block_radius", "particle_radius", "density", "anisotropy"):
        prop = rna[name]
        for end in (prop.hard_min, prop.hard_max):
            CloudSettings().with_changes(**{name: type(getattr(defaults, name))(end)}).validated()


def test_every_scene_setting_is_a_scene_property_with_the_same_default():
    group = bpy.context.scene.impostor_clouds
    rna = properties.IMPOSTOR_CLOUDS_PG_scene.bl_rna.properties
    assert group.to_settings() == SceneSettings()
    assert {item.identifier for item in rna["occlusion_mode"].enum_items} == {"DEPTH_IMPOSTOR", "BILLBOARD"}
    for name in ("slices", "light_resolution"):
        for end in (rna[name].hard_min, rna[name].hard_max):
            SceneSettings().with_changes(**{name: int(end)}).validated()
    assert not set(SceneSettings.names()) & set(properties.IMPOSTOR_CLOUDS_PG_cloud.bl_rna.properties.keys())


def test_settings_round_trip_through_apply_settings():
    obj = primitive_cube()
    new = properties.apply_settings(obj, particles_per_block=37, density=4.5, albedo=(0.2, 0.4, 0.6),
                                    distribution="CLUMPED", impostor_views=2, swirl_speed=-0.5)
    read = properties.settings_from_object(obj)
    assert read.particles_per_block == 37 and read.distribution == "CLUMPED" and read.impostor_views == 2
    assert read.density == pytest.approx(4.5) and read.swirl_speed == pytest.approx(-0.5)
    assert read.albedo == pytest.approx((0.2, 0.4, 0.6))
    assert new.particles_per_block == 37


@pytest.mark.parametrize("bad", [
    {"particles_per_block": 0}, {"density": -1.0}, {"anisotropy": 1.0}, {"albedo": (2.0, 0.0, 0.0)},
    {"distribution": "SPIRAL"}, {"impostor_resolution": 4096},
    # valid for CloudSettings but outside the property's hard range: must not be clamped silently
    {"block_radius": 1e-6},
])
def test_bad_values_raise_and_change_nothing(bad):
    obj = primitive_cube()
    properties.apply_settings(obj, particles_per_block=50, density=3.0)
    before = properties.settings_from_object(obj)
    with pytest.raises(CloudError):
        properties.apply_settings(obj, seed=8, **bad)
    assert properties.settings_from_object(obj) == before


def test_unknown_setting_lists_the_valid_names():
    obj = primitive_cube()
    with pytest.raises(CloudError, match="particles_per_block.*swirl_speed"):
        properties.apply_settings(obj, densty=3.0)


def test_geometry_changes_drop_the_built_blocks_and_quality_changes_do_not():
    obj = primitive_cube()
    obj.impostor_cloud.enabled = True
    depsgraph = bpy.context.evaluated_depsgraph_get()
    first = scene_bridge.block_set(obj, depsgraph)
    assert scene_bridge.block_set(obj, depsgraph) is first
    generation = scene_bridge.generation()
    obj.impostor_cloud.impostor_resolution = 32   # quality: same blocks, but a new generation to redraw
    assert scene_bridge.generation() > generation
    assert scene_bridge.block_set(obj, depsgraph) is first
    generation = scene_bridge.generation()
    obj.impostor_cloud.particles_per_block = 17   # geometry: rebuilt
    assert scene_bridge.generation() > generation
    rebuilt = scene_bridge.block_set(obj, depsgraph)
    assert rebuilt is not first
    assert {len(p.radii) for p in rebuilt.prototypes} == {17}


def test_render_settings_are_the_scenes_and_the_highest_cloud_quality():
    a, b = primitive_cube(name="A"), primitive_cube(name="B")
    properties.apply_settings(a, impostor_resolution=128, impostor_views=1)
    properties.apply_settings(b, impostor_resolution=32, impostor_views=3)
    scene = bpy.context.scene
    properties.apply_scene_settings(scene, light_resolution=200, self_shadowing=True, occlusion_mode="BILLBOARD")
    settings = scene_bridge.render_settings(scene, [a, b])
    assert settings == RenderSettings(slices=AUTO_SLICES, impostor_resolution=128, impostor_views=3,
                                      light_resolution=200, self_shadowing=True, occlusion_mode="BILLBOARD")
    assert scene_bridge.render_settings(scene, [b, a]) == settings   # no cloud's order matters
    properties.apply_scene_settings(scene, auto_slices=False, slices=24)
    assert scene_bridge.render_settings(scene, [a, b]).slices == 24
    with pytest.raises(CloudError):
        scene_bridge.render_settings(scene, [])


def test_a_file_saved_with_four_light_slices_renders_the_fewest_offered(tmp_path):
    """Light Slices started at 1 before MIN_LIGHT_SLICES (8): such a file still renders, at 8
    slices, as Blender clamps a value set below a property's minimum; the API refuses 4."""
    scene = bpy.context.scene
    properties.apply_scene_settings(scene, auto_slices=False)
    scene.impostor_clouds["slices"] = 4     # what a file saved with the old range holds
    path = str(tmp_path / "old.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    scene = bpy.context.scene
    assert scene.impostor_clouds["slices"] == 4
    assert scene_bridge.render_settings(scene, [primitive_cube()]).slices == MIN_LIGHT_SLICES
    with pytest.raises(CloudError, match="slices is 4: set a whole number from 8 to 64"):
        properties.apply_scene_settings(scene, slices=4)


@pytest.mark.parametrize("name", ["self_shadowing", "multiple_scattering", "object_occlusion", "occlusion_mode",
                                  "slices", "auto_slices", "light_resolution"])
def test_a_scene_setting_given_to_a_cloud_names_the_scene_setting(name):
    obj = primitive_cube()
    value = getattr(SceneSettings(), name)
    with pytest.raises(CloudError, match=f"{name} is a scene setting.*set_render_settings"):
        properties.apply_settings(obj, **{name: value})
    with pytest.raises(CloudError, match="scene setting"):
        api.create_cloud(obj, density=3.0, **{name: value})
    assert not obj.impostor_cloud.enabled and obj.impostor_cloud.density == pytest.approx(2.0)


def test_set_render_settings_validates_everything_before_setting_anything():
    scene = bpy.context.scene
    got = api.set_render_settings(scene, self_shadowing=True, slices=12, auto_slices=False)
    assert got == SceneSettings(self_shadowing=True, slices=12, auto_slices=False)
    assert scene.impostor_clouds.to_settings() == got
    for bad, match in (({"slices": 0}, "slices"), ({"occlusion_mode": "SOFT"}, "occlusion_mode"),
                       ({"light_resolution": 4}, "light_resolution"), ({"density": 2.0}, "density: a cloud setting"),
                       ({"self_shadowing": "yes"}, "True or False"), ({"depth_detail": "ULTRA"}, "depth_detail")):
        with pytest.raises(CloudError, match=match):
            api.set_render_settings(scene, multiple_scattering=True, **bad)
        assert scene.impostor_clouds.to_settings() == got


def test_settings_survive_save_and_reload(tmp_path):
    obj = primitive_cube(name="Cloudy")
    obj.impostor_cloud.enabled = True
    obj.impostor_cloud.source = "VOLUME"
    properties.apply_settings(obj, particles_per_block=33, block_radius=0.25, albedo=(0.1, 0.2, 0.3),
                              impostor_views=3, swirl_speed=math.pi)
    properties.apply_scene_settings(bpy.context.scene, light_resolution=96, occlusion_mode="BILLBOARD",
                                    auto_slices=False, self_shadowing=True)
    saved_scene = bpy.context.scene.impostor_clouds.to_settings()
    saved = properties.settings_from_object(obj)
    path = str(tmp_path / "cloud.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert "Cloudy" not in bpy.data.objects
    bpy.ops.wm.open_mainfile(filepath=path)
    assert hasattr(bpy.types.Object, "impostor_cloud")   # still registered after the load
    loaded = bpy.data.objects["Cloudy"]
    assert loaded.impostor_cloud.enabled and loaded.impostor_cloud.source == "VOLUME"
    assert properties.settings_from_object(loaded) == saved
    assert bpy.context.scene.impostor_clouds.to_settings() == saved_scene


def test_each_setting_tags_its_class_of_the_invalidation_table(monkeypatch):
    obj = primitive_cube()
    tags = []
    monkeypatch.setattr(scene_bridge, "invalidate", lambda o, what: tags.append(what))
    defaults = CloudSettings()
    scene = bpy.context.scene
    for name in CloudSettings.names() + SceneSettings.names():
        tags.clear()
        group = scene.impostor_clouds if name in SceneSettings.names() else obj.impostor_cloud
        value = getattr(defaults if name in CloudSettings.names() else SceneSettings(), name)
        changed = {bool: lambda v: not v, int: lambda v: v + 1, float: lambda v: v + 0.01,
                   tuple: lambda v: tuple(x * 0.5 for x in v)}.get(type(value))
        changed = changed(value) if changed else {"distribution": "UNIFORM", "occlusion_mode": "BILLBOARD", "gather_mode": "PAPER",
                                                      "particle_profile": "SMOOTH", "depth_detail": "FINE"}[name]
        setattr(group, name, changed)
        assert tags == [INVALIDATES[name]], name
    tags.clear()
    obj.impostor_cloud.source = "PARTICLES"
    assert tags == [scene_bridge.BLOCKS]


def test_scene_light_resolution_asks_for_a_new_image():
    generation = scene_bridge.generation()
    bpy.context.scene.impostor_clouds.light_resolution = 64
    assert scene_bridge.generation() > generation
