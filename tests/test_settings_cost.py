"""Settings cost what they change (core.model.INVALIDATES): a change of each setting through its
property re-renders without rebuilding what its class leaves alone, as the scene_bridge cache and
the renderer's counters show; and unit-density prototypes give the image the old ones gave."""

import math
from dataclasses import replace

import bpy
import numpy as np
import pytest

from impostor_clouds import api, scene_bridge
from impostor_clouds.core.model import (BLOCK_GEOMETRY, INVALIDATES, LIGHT_SLICES, PER_INSTANCE,
                                        PROTOTYPE_IMPOSTORS, UNIFORMS, CloudSettings, Prototype, SceneSettings)
from impostor_clouds.gpu_shaders.renderer import CloudRenderer
from scene_builders import add_camera, add_light, primitive_cube, render_size

pytestmark = pytest.mark.usefixtures("addon")

SIZE = 64
# The settings that change nothing visible in a scene without opaque objects.
NO_VISIBLE_EFFECT = {"object_occlusion", "occlusion_mode"}
# The paper's switches: the VOLUME gather integrates the medium without them.
PAPER_ONLY = {"self_shadowing"}
# Settings that only show with another one on.
NEEDS = {"scattering_octaves": {"multiple_scattering": True}}


def _cloud():
    cube = primitive_cube(size=1.6)
    api.create_cloud(cube, block_radius=0.4, particles_per_block=30, particle_radius=0.15, density=6.0,
                     impostor_resolution=16)
    api.set_render_settings(bpy.context.scene, auto_slices=False, slices=8)
    add_camera((0.0, -6.0, 0.5), (math.radians(85), 0.0, 0.0))
    add_light(rotation=(0.5, 0.3, 0.0), energy=3.0)
    render_size(SIZE, SIZE)
    bpy.context.scene.frame_set(12)   # half a second: a swirl speed turns the cloud
    return cube


def _changed(name, value):
    """Another valid value of setting ``name``."""
    if name == "distribution":
        return "UNIFORM"
    if name == "occlusion_mode":
        return "BILLBOARD"
    if name == "gather_mode":
        return "PAPER"
    if name == "scattering_octaves":
        return value - 1     # the default is near the most there is (4)
    if name == "particle_profile":
        return "SMOOTH"
    if name == "depth_detail":
        return "FINE"
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1 if name != "light_resolution" else value // 2
    if isinstance(value, tuple):
        return tuple(0.5 * v for v in value)
    return value + 0.1 if name != "radius_variation" else value + 0.2


def _frame(scene):
    image, info = api.render_frame(scene)
    return image, info["counters"]


def _expected(name, what):
    """(impostors, light slices) counters a change of ``name`` must give."""
    if what in (BLOCK_GEOMETRY, PROTOTYPE_IMPOSTORS):
        return "ran", "reused" if name == "impostor_views" else "ran"   # the fan is the camera's only
    if name == "world_light":
        return "reused", "reused"   # turned off: the sun's own slice set is kept (renderer.py)
    if name == "depth_detail":
        return "ran", "ran"         # the renderer's impostor keys hold the depth slices; the blocks stay
    if what == LIGHT_SLICES:
        return "reused", "ran"
    if what == PER_INSTANCE:
        # Density is optical depth (in the slices); swirl turns the prototypes like turning the object.
        return ("ran" if name == "swirl_speed" else "reused"), ("reused" if name in ("albedo", "anisotropy") else "ran")
    return "reused", "reused"


@pytest.mark.parametrize("name", sorted(INVALIDATES))
def test_a_change_rebuilds_only_what_its_class_says(name):
    cube = _cloud()
    scene = bpy.context.scene
    if name in PAPER_ONLY:
        api.set_render_settings(scene, gather_mode="PAPER")
    if name == "world_light":
        scene.world = bpy.data.worlds.new("Sky")   # a 4.5 world without nodes: its colour lights
        scene.world.color = (0.2, 0.2, 0.2)
        if bpy.app.version >= (5, 0, 0):
            next(n for n in scene.world.node_tree.nodes if n.type == "BACKGROUND").inputs["Color"].default_value = \
                (0.2, 0.2, 0.2, 1.0)
    api.set_render_settings(scene, **NEEDS.get(name, {}))
    before, counters = _frame(scene)
    _, still = _frame(scene)
    assert (still["impostor"], still["light"]) == ("reused", "reused")   # a still frame reuses all
    kept = dict(scene_bridge.built_layers(cube))
    group = scene.impostor_clouds if name in SceneSettings.names() else cube.impostor_cloud
    setattr(group, name, _changed(name, getattr(group.to_settings(), name)))
    after, counters = _frame(scene)
    what = INVALIDATES[name]
    layers = scene_bridge.built_layers(cube)
    assert (counters["impostor"], counters["light"]) == _expected(name, what)
    assert (layers["entry"] is kept["entry"]) == (what != BLOCK_GEOMETRY)
    if what != BLOCK_GEOMETRY:
        assert layers["fill"] is kept["fill"]                  # never refilled
    if what in (PER_INSTANCE, LIGHT_SLICES, UNIFORMS) or name in scene_bridge.RENDER_ONLY:
        assert layers["prototypes"] is kept["prototypes"]      # prototypes kept
    if what in (LIGHT_SLICES, UNIFORMS) or name in scene_bridge.RENDER_ONLY:
        assert layers["blocks"] is kept["blocks"]              # the very same BlockSet
    if what == PER_INSTANCE:
        assert layers["placed"] is kept["placed"]              # only per-instance values placed again
    if name not in NO_VISIBLE_EFFECT:
        assert not np.array_equal(after, before)               # and the change shows


def test_every_setting_has_one_class():
    assert set(INVALIDATES) == set(CloudSettings.names()) | set(SceneSettings.names())
    assert set(INVALIDATES.values()) <= {BLOCK_GEOMETRY, PROTOTYPE_IMPOSTORS, LIGHT_SLICES, PER_INSTANCE, UNIFORMS}


def test_unit_density_prototypes_give_the_image_of_dense_ones():
    """The cloud's density moved from the prototypes into density_scales: same image (float32
    rounding only: measured max abs difference 5.1e-7 at 64 x 64 on llvmpipe with 4.5 and 5.3; bound
    2e-6, four times that)."""
    cube = _cloud()
    scene = bpy.context.scene
    depsgraph = scene_bridge.evaluated_depsgraph(scene)
    blocks = scene_bridge.block_set(cube, depsgraph)
    density = cube.impostor_cloud.density
    dense = replace(blocks, prototypes=[Prototype(p.positions, p.radii, p.densities * density, p.rotation)
                                        for p in blocks.prototypes],
                    density_scales=np.asarray(blocks.density_scales) / density)
    view = scene_bridge.view_from_camera(scene, scene.camera, SIZE, SIZE, depsgraph)
    lights = scene_bridge.sun_lights(scene, depsgraph)
    settings = scene_bridge.render_settings(scene, [cube])
    renderer = CloudRenderer(reuse=False)
    try:
        unit = renderer.render(blocks, lights, view, settings).image
        old = renderer.render(dense, lights, view, settings).image
    finally:
        renderer.free()
    assert unit[..., 3].max() > 0.5
    assert np.abs(unit - old).max() <= 2e-6
