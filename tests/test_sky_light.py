"""World (sky) light (core/sky.py): the sky lights' energy, the GPU image against the continuous
reference with the same sky model, the world colour read from real scenes, a black world leaving
today's image, and the stored Cycles result of a uniform world (tests/data/sky_*.npz, made by
bench/sky_validation.py)."""

import json
from dataclasses import replace
from pathlib import Path

import bpy
import numpy as np
import pytest

from impostor_clouds import api, scene_bridge
from impostor_clouds.core.model import CloudError, RenderSettings, SunLight, View
from impostor_clouds.core.particles import expand_particles, single_particle_blocks
from impostor_clouds.core.reference_continuous import render_continuous
from impostor_clouds.core.sky import (DIRECTION_SETS, SKY_ANISOTROPY_SCALE, SKY_OPTICAL_DEPTH_SCALE, SkyLight,
                                      sky_directions, sky_lights, world_radiance)
from impostor_clouds.gpu_shaders.renderer import CloudRenderer
from image_measures import relative_rmse
from render_inputs import SUN, cloud_blocks, look_at, perspective, view_of
from scene_builders import cube_cloud_scene

DATA = Path(__file__).resolve().parent / "data"
WORLD = np.array([0.25, 0.3, 0.4])


def _view():
    return View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), perspective(0.6, 1.0, 0.1, 100.0), 64, 64)


def test_sky_lights_share_the_sphere_and_black_gives_none():
    lights = sky_lights(WORLD)
    assert len(lights) == 6 and np.allclose(sum(light.direction for light in lights), 0.0)
    assert [len(sky_directions(free)) for free in (8, 6, 5, 4, 3, 2, 1)] == [6, 6, 4, 4, 2, 2, 0]
    for directions in DIRECTION_SETS:
        assert np.allclose(np.linalg.norm(directions, axis=1), 1.0)
        assert np.allclose(np.sum(directions, axis=0), 0.0)   # balanced: no side gets more sky
    # Unattenuated, isotropic phase 1 / (4 pi): the lights sum to the world's radiance.
    assert np.allclose(sum(light.radiance for light in lights) / (4 * np.pi), WORLD)
    assert all((light.optical_depth_scale, light.anisotropy_scale) == (SKY_OPTICAL_DEPTH_SCALE, SKY_ANISOTROPY_SCALE)
               for light in lights)
    assert sky_lights(np.zeros(3)) == []
    with pytest.raises(CloudError, match="world"):
        world_radiance((0.1, float("nan"), 0.1))
    with pytest.raises(CloudError, match="world"):
        world_radiance((0.1, 0.1, 0.1), -1.0)


def test_a_thin_particle_in_a_uniform_world_scatters_albedo_times_the_world():
    """Optical depth 0.02 through the centre, g = 0: the colour is albedo x world x alpha to within
    the particle's own attenuation (about 1 %) on the GPU (both gathers) and the CPU reference."""
    albedo = np.array([0.9, 0.7, 0.5])
    blocks = single_particle_blocks([[0.0, 0.0, 0.0]], [0.5], [0.02], tuple(albedo), 0.0)
    view = view_of("ORTHO", size=32, eye=(0.0, -5.0, 0.0), half_height=0.6)
    lights = sky_lights(WORLD)
    centre = (16, 16)
    expected = albedo * WORLD
    reference = render_continuous(expand_particles(blocks), lights, view)
    renderer = CloudRenderer()
    images = {mode: renderer.render(blocks, lights, view, RenderSettings(gather_mode=mode)).image
              for mode in ("VOLUME", "PAPER")}
    for name, image in (("continuous", reference), *images.items()):
        pixel = image[centre]
        assert pixel[3] == pytest.approx(1 - np.exp(-0.02), rel=0.02), name
        assert np.allclose(pixel[:3] / pixel[3], expected, rtol=0.02), (name, pixel)


@pytest.mark.parametrize("mode", ["VOLUME", "PAPER"])
def test_a_sky_light_is_a_sun_with_scaled_optical_depth_and_anisotropy(mode):
    """With k = 1 and g scale 1 a sky light gives the sun's very image; k scales the shadow, the
    g scale the phase (g = 0.5 here, the light from straight above: a side view scatters less
    with a larger g)."""
    blocks = replace(cloud_blocks(), anisotropy=np.full(40, 0.5))
    view = _view()
    down, radiance = np.array([0.0, 0.0, -1.0]), np.full(3, 3.0)
    renderer = CloudRenderer()
    settings = RenderSettings(slices=32, gather_mode=mode)
    sun, same, darker, isotropic = (renderer.render(blocks, [light], view, settings).image for light in (
        SunLight(down, radiance), SkyLight(down, radiance, 1.0, 1.0), SkyLight(down, radiance, 2.0, 1.0),
        SkyLight(down, radiance, 1.0, 0.0)))
    assert np.array_equal(sun, same)
    assert darker[..., :3].sum() < 0.9 * sun[..., :3].sum()
    assert np.array_equal(darker[..., 3], sun[..., 3])
    assert isotropic[..., :3].sum() > 1.05 * sun[..., :3].sum()


@pytest.fixture(scope="module")
def sky_frame():
    blocks = cloud_blocks()
    view = _view()
    lights = {"world": sky_lights(WORLD), "sun_world": [SUN] + sky_lights(WORLD)}
    particles = expand_particles(blocks)
    # Sun + world is the sun's image plus the world's (the same alpha): two renders, not three.
    world, sun = render_continuous(particles, lights["world"], view), render_continuous(particles, [SUN], view)
    both = np.concatenate([sun[..., :3] + world[..., :3], sun[..., 3:]], axis=-1)
    return blocks, view, lights, {"world": world, "sun_world": both}


@pytest.mark.slow   # the fixture's continuous references: about 50 s on 2 shared cores
@pytest.mark.parametrize("mode", ["VOLUME", "PAPER"])
def test_gpu_sky_against_the_continuous_reference_with_the_same_sky(sky_frame, mode):
    blocks, view, lights, references = sky_frame
    renderer = CloudRenderer()
    errors = {}
    for name, these in lights.items():
        image = renderer.render(blocks, these, view, RenderSettings(slices=32, gather_mode=mode)).image
        errors[name] = relative_rmse(image, references[name])
        assert np.all(np.isfinite(image))
    print(f"{mode}: relative RMSE against the continuous reference {errors}")
    # Measured (64x64, llvmpipe, 4.5 and 5.3), VOLUME: world 0.245, sun + world 0.224; PAPER: world
    # 0.255, sun + world 0.239; bounds 10 % above. The same renderer lit by the test's sun alone
    # gives 0.241 and 0.263 (test_volume_pass): the sky adds no error of its own.
    bounds = BOUNDS[mode]
    assert errors["world"] < bounds[0]
    assert errors["sun_world"] < bounds[1]


BOUNDS = {"VOLUME": (0.27, 0.247), "PAPER": (0.281, 0.263)}


# -- the world read from a scene ----------------------------------------------------------------


def _world_with_background(colour, strength):
    world = bpy.data.worlds.new("Sky")
    if bpy.app.version < (5, 0, 0):
        world.use_nodes = True
    background = next(node for node in world.node_tree.nodes if node.type == "BACKGROUND")
    background.inputs["Color"].default_value = (*colour, 1.0)
    background.inputs["Strength"].default_value = strength
    return world, background


@pytest.mark.usefixtures("addon")
def test_the_world_colour_is_the_background_colour_times_strength():
    scene = cube_cloud_scene()
    assert scene.world is None
    assert scene_bridge.world_radiance(scene.world).tolist() == [0.0, 0.0, 0.0]
    world, background = _world_with_background((0.2, 0.4, 0.6), 2.5)
    scene.world = world
    assert np.allclose(scene_bridge.world_radiance(world), [0.5, 1.0, 1.5])
    lights = scene_bridge.frame_lights(scene, bpy.context.evaluated_depsgraph_get())
    assert len(lights) == 7 and isinstance(lights[0], SunLight)
    assert np.allclose(lights[1].radiance, 4 * np.pi / 6 * np.array([0.5, 1.0, 1.5]))
    # A linked colour (here a sky texture) is not read: the socket's own value stands for it.
    texture = world.node_tree.nodes.new("ShaderNodeTexSky")
    world.node_tree.links.new(texture.outputs["Color"], background.inputs["Color"])
    assert np.allclose(scene_bridge.world_radiance(world), [0.5, 1.0, 1.5])
    # Another surface shader on the output: no world light.
    output = next(node for node in world.node_tree.nodes if node.type == "OUTPUT_WORLD")
    emission = world.node_tree.nodes.new("ShaderNodeEmission")
    world.node_tree.links.new(emission.outputs[0], output.inputs["Surface"])
    assert scene_bridge.world_radiance(world).tolist() == [0.0, 0.0, 0.0]
    # World Light off: the suns only.
    scene.impostor_clouds.world_light = False
    world.node_tree.links.new(background.outputs[0], output.inputs["Surface"])
    assert len(scene_bridge.frame_lights(scene, bpy.context.evaluated_depsgraph_get())) == 1


@pytest.mark.skipif(bpy.app.version >= (5, 0, 0), reason="a 5.x world always uses its nodes")
@pytest.mark.usefixtures("addon")
def test_a_world_without_nodes_gives_its_colour():
    world = bpy.data.worlds.new("Plain")
    world.use_nodes = False
    world.color = (0.1, 0.2, 0.3)
    assert np.allclose(scene_bridge.world_radiance(world), [0.1, 0.2, 0.3])


@pytest.mark.usefixtures("addon")
def test_a_black_world_leaves_the_image_and_a_grey_one_lights_the_underside():
    scene = cube_cloud_scene(size=48, block_radius=0.5, particles_per_block=20, particle_radius=0.2, density=4.0,
                             impostor_resolution=16)
    none, _ = api.render_frame(scene, antialias=1)
    scene.world, _ = _world_with_background((0.0, 0.0, 0.0), 1.0)
    black, info = api.render_frame(scene, antialias=1)
    assert info["lights"] == 1
    assert np.array_equal(none, black)
    scene.world, _ = _world_with_background((0.3, 0.3, 0.3), 1.0)
    grey, info = api.render_frame(scene, antialias=1)
    assert info["lights"] == 7
    assert np.array_equal(grey[..., 3], none[..., 3])
    covered = none[..., 3] > 0.5
    assert np.all(grey[covered, :3] > none[covered, :3])


# -- against Cycles (tests/data/sky_<cloud>.npz: bench/sky_validation.py --store) -----------------

# Relative RMSE over the covered pixels, (world only, sun + world), measured at 64x64 (llvmpipe,
# 4.5 and 5.3; Cycles 4.5.17, 2 x 256 samples, seed noise 2.8 / 1.4 % and 3.3 / 2.5 %). GPU:
# sparse 13.1 / 12.2 %, sparse g 0.5 (held out of the fit) 24.7 / 20.9 %; the continuous reference
# with the same sky (the model's own error), sparse: 4.3 / 2.3 %. Bounds: those plus 15 %.
CYCLES_BOUNDS = {("sparse", "gpu"): (0.151, 0.141), ("sparse_g0.5", "gpu"): (0.285, 0.241),
                 ("sparse", "continuous"): (0.050, 0.027)}


@pytest.mark.slow   # 10 s (sparse: the continuous reference too)
@pytest.mark.parametrize("case_name", ["sparse", "sparse_g0.5"])
def test_sky_against_the_stored_cycles_render(case_name):
    from impostor_clouds.bench import metrics, sky_validation
    from impostor_clouds.bench.run import shot_view

    stored = np.load(DATA / f"sky_{case_name}.npz")
    meta = json.loads(str(stored["meta"]))
    case = next(c for c in sky_validation.FIT_CASES + sky_validation.HELD_OUT if c.name == case_name)
    shot = sky_validation.shot_of(case)
    world = sky_lights(np.asarray(meta["world_colour"]))
    lights = {"world": world, "sun_world": shot.lights() + world}
    blocks = sky_validation.configs.cloud_blocks(case)
    view = shot_view(shot)
    renderer = CloudRenderer()
    methods = {"gpu": lambda these: renderer.render(blocks, these, view, sky_validation.SETTINGS).image}
    if case_name == "sparse":
        methods["continuous"] = lambda these: render_continuous(expand_particles(blocks), these, view)
    for method, render in methods.items():
        errors = [metrics.image_errors(render(lights[tag]), stored[tag])["rel_rmse_covered"]
                  for tag in ("world", "sun_world")]
        print(f"{case_name}, {method} vs Cycles (world, sun + world): {errors}")
        bounds = CYCLES_BOUNDS[(case_name, method)]
        assert errors[0] < bounds[0] and errors[1] < bounds[1], (method, errors, bounds)


@pytest.mark.usefixtures("addon")
def test_suns_leave_the_sky_fewer_directions_and_a_bad_world_names_itself():
    from scene_builders import add_light

    scene = cube_cloud_scene()
    scene.world, background = _world_with_background((0.2, 0.2, 0.2), 1.0)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    def sky_count():
        depsgraph = bpy.context.evaluated_depsgraph_get()
        return len(scene_bridge.frame_lights(scene, depsgraph)) - len(scene_bridge.sun_lights(scene, depsgraph))

    counts = [sky_count()]
    for index in range(5):      # 2 to 6 suns of the renderer's 8 light slots
        add_light(name=f"Sun{index}", rotation=(0.1 * index, 0.2, 0.0), energy=2.0)
        counts.append(sky_count())
    assert counts == [6, 6, 4, 4, 2, 2]
    add_light(name="Dark", energy=0.0)       # the renderer skips it: it takes no slot
    assert sky_count() == 2
    depsgraph = bpy.context.evaluated_depsgraph_get()
    background.inputs["Strength"].default_value = float("nan")
    with pytest.raises(CloudError, match="world 'Sky'"):
        scene_bridge.frame_lights(scene, depsgraph)
