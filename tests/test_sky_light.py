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
from impostor_clouds.core.octaves import FITTED
from impostor_clouds.core.particles import axis_rotation_matrix, expand_particles, single_particle_blocks
from impostor_clouds.core.reference_continuous import render_continuous
from impostor_clouds.core.sky import (DIRECTION_SETS, SKY_ANISOTROPY_SCALE, SKY_OPTICAL_DEPTH_SCALE,
                                      SKY_SPLIT_ANISOTROPY_SCALE, SkyLight, forward_radiance, forward_scattering,
                                      shared_slice_sets, sky_directions, sky_lights, slice_set_count,
                                      split_anisotropy, split_fraction, world_radiance)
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
    assert all((light.optical_depth_scale, light.anisotropy_scale, light.split_anisotropy_scale)
               == (SKY_OPTICAL_DEPTH_SCALE, SKY_ANISOTROPY_SCALE, SKY_SPLIT_ANISOTROPY_SCALE) for light in lights)
    assert np.allclose(forward_radiance(lights + [SUN]), WORLD)      # the split sky's world; the sun is not
    assert np.allclose(forward_radiance(sky_lights(WORLD, split_anisotropy_scale=None)), 0.0)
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
    renderer._sky_map_scale = 1.0     # the sun's light map density (core.sky.SKY_LIGHT_MAP_SCALE)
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
    # 0.255, sun + world 0.239; bounds 10 % above. With the sky's coarser light maps
    # (core.sky.SKY_LIGHT_MAP_SCALE 4, 4.5): VOLUME 0.239 / 0.219, PAPER 0.252 / 0.235. The same renderer lit by the test's sun alone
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
# sparse 4.8 / 3.3 %; with the sky's delta-Eddington split (core/sky.py) forward g 0.8 (the split's
# c' fit) 12.0 / 7.8 % and sparse g 0.5 (held out) 9.9 / 7.7 % (30.6 / 12.8 % and 17.5 / 13.2 %
# without it); the continuous reference with the same sky (the model's own error): sparse 4.3 /
# 2.3 %, forward 11.7 / 5.7 %, g 0.5 9.4 / 7.0 %. Bounds: those plus 15 %. Without the split
# (PLAIN_CYCLES_ERRORS, measured) the world-only bounds fail: the tests check that they would.
CYCLES_BOUNDS = {("sparse", "gpu"): (0.056, 0.038), ("sparse_g0.5", "gpu"): (0.114, 0.089),
                 ("forward_g0.8", "gpu"): (0.138, 0.090), ("sparse", "continuous"): (0.050, 0.027),
                 ("forward_g0.8", "continuous"): (0.135, 0.066)}
PLAIN_CYCLES_ERRORS = {"sparse_g0.5": 0.175, "forward_g0.8": 0.306}


@pytest.mark.slow   # 10 s (sparse and forward: the continuous reference too)
@pytest.mark.parametrize("case_name", ["sparse", "sparse_g0.5", "forward_g0.8"])
def test_sky_against_the_stored_cycles_render(case_name):
    from impostor_clouds.bench import metrics, sky_validation
    from impostor_clouds.bench.run import shot_view

    stored = np.load(DATA / f"sky_{case_name}.npz")
    meta = json.loads(str(stored["meta"]))
    case = next(c for c in sky_validation.FIT_CASES + sky_validation.ANISOTROPY_CASES + sky_validation.HELD_OUT
                if c.name == case_name)
    shot = sky_validation.shot_of(case)
    world = sky_lights(np.asarray(meta["world_colour"]))
    lights = {"world": world, "sun_world": shot.lights() + world}
    blocks = sky_validation.configs.cloud_blocks(case)
    view = shot_view(shot)
    renderer = CloudRenderer()
    methods = {"gpu": lambda these: renderer.render(blocks, these, view, sky_validation.SETTINGS).image}
    if case_name != "sparse_g0.5":
        methods["continuous"] = lambda these: render_continuous(expand_particles(blocks), these, view)
    for method, render in methods.items():
        errors = [metrics.image_errors(render(lights[tag]), stored[tag])["rel_rmse_covered"]
                  for tag in ("world", "sun_world")]
        print(f"{case_name}, {method} vs Cycles (world, sun + world): {errors}")
        bounds = CYCLES_BOUNDS[(case_name, method)]
        assert errors[0] < bounds[0] and errors[1] < bounds[1], (method, errors, bounds)
    if case_name in PLAIN_CYCLES_ERRORS:
        # The model without the split fails the world-only bound by far (a wrong model fails).
        plain = sky_lights(np.asarray(meta["world_colour"]), split_anisotropy_scale=None)
        error = metrics.image_errors(methods["gpu"](plain), stored["world"])["rel_rmse_covered"]
        print(f"{case_name}, GPU without the split vs Cycles (world): {error}")
        assert error == pytest.approx(PLAIN_CYCLES_ERRORS[case_name], abs=0.01)
        assert error > 1.4 * CYCLES_BOUNDS[(case_name, "gpu")][0]


@pytest.mark.slow   # the continuous references of the forward cloud: 5 to 10 s
@pytest.mark.parametrize("multiple_scattering", [False, True])
def test_the_split_sky_on_the_gpu_against_the_continuous_reference(multiple_scattering):
    """The forward cloud (g 0.8, backlit), world only: the VOLUME gather with the split against
    the continuous reference with the same split sky (and the same octaves), closer than the sun
    alone is (the split adds no error of its own); the PAPER gather keeps the plain model
    (core/sky.py)."""
    from impostor_clouds.bench import sky_validation
    from impostor_clouds.bench.run import shot_view

    case = sky_validation.ANISOTROPY_CASES[0]
    shot = sky_validation.shot_of(case)
    blocks, view = sky_validation.configs.cloud_blocks(case), shot_view(shot)
    particles = expand_particles(blocks)
    settings = replace(sky_validation.SETTINGS, multiple_scattering=multiple_scattering)
    octaves = FITTED if multiple_scattering else None
    renderer = CloudRenderer()
    errors = {}
    for name, lights in (("split", sky_lights(WORLD)), ("plain", sky_lights(WORLD, split_anisotropy_scale=None)),
                         ("sun", shot.lights())):
        image = renderer.render(blocks, lights, view, settings).image
        errors[name] = relative_rmse(image, render_continuous(particles, lights, view, octaves=octaves))
    paper = replace(settings, gather_mode="PAPER")
    split_paper = renderer.render(blocks, sky_lights(WORLD), view, paper).image
    plain_paper = renderer.render(blocks, sky_lights(WORLD, split_anisotropy_scale=None), view, paper).image
    print(f"GPU (VOLUME) against the continuous reference, forward cloud, octaves {multiple_scattering}: {errors}")
    # Measured (64x64, llvmpipe, 4.5 and 5.3): split 0.047, plain 0.057, the sun alone 0.074; with
    # the octaves 0.032, 0.028, 0.031 (the octaves' view similarity, core/octaves.py, took the
    # sun's from 0.042 to 0.031 and left the split's). Bound: the split's + 15 %, and with the
    # octaves within 10 % of the sun's.
    assert errors["split"] < (0.032 if multiple_scattering else 0.047) * 1.15
    assert errors["split"] < errors["sun"] * (1.1 if multiple_scattering else 1.0)
    assert np.array_equal(split_paper, plain_paper)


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


# -- opposite sky lights share one slice set; each set is kept on its own --------------------------


def _unit(lights):
    return [np.asarray(light.direction, dtype=float) / np.linalg.norm(light.direction) for light in lights]


def test_opposite_sky_lights_share_a_slice_set_and_the_suns_come_first():
    for directions, sets in zip(DIRECTION_SETS, (3, 4, 1)):
        lights = sky_lights(WORLD, directions) + [SUN]
        sources, sides = shared_slice_sets(lights, _unit(lights))
        assert len(sources) == 1 + sets and sources[0] == len(lights) - 1     # the sun's slot: 0
        assert sides[-1] == (0, False)
        for light, (light_set, reversed_) in zip(lights, sides):
            source = lights[sources[light_set]]
            assert np.allclose(light.direction, -source.direction if reversed_ else source.direction)
        assert sum(reversed_ for _, reversed_ in sides) == len(directions) - sets
    lights = [SUN] + sky_lights(WORLD)
    sources, sides = shared_slice_sets(lights, _unit(lights), share=False)
    assert sources == list(range(7)) and not any(reversed_ for _, reversed_ in sides)
    # A sun opposite a sky light keeps a set of its own (the suns' sets are kept apart).
    lights = [SunLight(np.array([0.0, 0.0, 1.0]), np.ones(3))] + sky_lights(WORLD)
    assert len(shared_slice_sets(lights, _unit(lights))[0]) == 4
    # Opposite sky lights of other optical depth scales too (the VOLUME gather subtracts the
    # partner's scaled lookup).
    pair = [SkyLight(np.array([0.0, 0.0, -1.0]), np.ones(3), 1.0), SkyLight(np.array([0.0, 0.0, 1.0]), np.ones(3), 2.0)]
    assert shared_slice_sets(pair, _unit(pair)) == ([0, 1], [(0, False), (1, False)])
    # The cost model's light count (budget.py, viewport_draw.py) is the sets drawn, not the lights.
    assert slice_set_count([SUN] + sky_lights(WORLD)) == 4 and slice_set_count([SUN]) == 1


def _reversed_share(renderer, blocks, pair, view, settings):
    """The image of pair[1] read reversed from pair[0]'s set: the pair's colour less pair[0]'s."""
    both = renderer.render(blocks, pair, view, settings)
    assert both.counters["light_sets"] == 1
    first = renderer.render(blocks, pair[:1], view, settings).image
    return np.concatenate([both.image[..., :3] - first[..., :3], both.image[..., 3:]], axis=-1)


@pytest.mark.slow   # the continuous reference: about 10 s on 2 shared cores
@pytest.mark.parametrize("mode", ["VOLUME", "PAPER"])
def test_a_reversed_sky_light_against_the_continuous_reference_and_its_own_set(mode):
    """The world below the cloud (the light travelling up) read reversed from the down light's
    set, g = 0.5 (the phase sees the turned direction): against the continuous reference lit by
    it alone as close as the same light with a set of its own, and within float32 rounding of
    that light's own image."""
    blocks = replace(cloud_blocks(), anisotropy=np.full(40, 0.5))
    view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), perspective(0.6, 1.0, 0.1, 100.0), 48, 48)
    radiance = np.full(3, 2.0)
    down, up = SkyLight(np.array([0.0, 0.0, -1.0]), radiance), SkyLight(np.array([0.0, 0.0, 1.0]), radiance)
    settings = RenderSettings(slices=32, gather_mode=mode)
    renderer = CloudRenderer()
    shared = _reversed_share(renderer, blocks, [down, up], view, settings)
    own = CloudRenderer().render(blocks, [up], view, settings).image
    reference = render_continuous(expand_particles(blocks), [up], view)
    errors = {"reversed": relative_rmse(shared, reference), "own set": relative_rmse(own, reference),
              "reversed vs own set": relative_rmse(shared, own)}
    print(f"{mode}, the up light: {errors}")
    # Measured (48x48, llvmpipe, 5.3.1): against the reference VOLUME 0.196 reversed and with its own
    # set alike (0.384 before the ray profiles and the cubic light-slice lookup), PAPER 0.383 alike;
    # the reversed image 3.5e-5 (VOLUME; 5.8e-5 since the lookups read the packed slice atlas, whose
    # larger size moves the bilinear sample positions by rounding) / 1.5e-3 (PAPER) from the own
    # set's. VOLUME's is float32
    # rounding and the mirrored texels of the -d map (8e-6 at the suns' light map density); PAPER's
    # was 3.4e-5 with the linear lookup and grew with the cubic one's own-block exclusion (the two
    # sides subtract their own impostors' profiles, rendered along +d and -d; not traced further).
    # Bounds: the own set's error + 0.005, and measured x 1.25 + 1e-5 / + 5e-4.
    assert errors["reversed"] < errors["own set"] + 0.005
    assert errors["reversed vs own set"] < (5.8e-5 * 1.25 + 1e-5 if mode == "VOLUME" else 1.5e-3 * 1.25 + 5e-4)
    assert np.all(np.isfinite(shared)) and shared[..., :3].sum() > 0.05 * own[..., :3].sum()


@pytest.mark.parametrize("mode", ["VOLUME", "PAPER"])
def test_three_shared_slice_sets_give_the_six_sets_image(mode):
    """A sun and the octahedron's six, g = 0.5: the image with three sky slice sets is the one
    with six (measured, 64x64, llvmpipe: relative RMSE 1.2e-5 in both gathers with the linear
    light-slice lookup, 3.1e-6 with the suns' light map density; with the cubic lookup PAPER's is
    3.05e-4, see test_a_reversed_sky_light_against_the_continuous_reference_and_its_own_set;
    bounds 1e-4 and 4e-4), for 4 sets drawn instead of 7."""
    blocks = replace(cloud_blocks(), anisotropy=np.full(40, 0.5))
    lights = [SUN] + sky_lights(WORLD)
    settings = RenderSettings(slices=32, gather_mode=mode)
    shared = CloudRenderer().render(blocks, lights, _view(), settings)
    unshared_renderer = CloudRenderer()
    unshared_renderer._share_sky_slices = False
    unshared = unshared_renderer.render(blocks, lights, _view(), settings)
    passes = shared.counters["light_passes"] // 4
    assert (shared.counters["light_sets"], unshared.counters["light_sets"]) == (4, 7)
    assert (shared.counters["light_passes"], unshared.counters["light_passes"]) == (4 * passes, 7 * passes)
    error = relative_rmse(shared.image, unshared.image)
    print(f"{mode}: three sky sets against six: relative RMSE {error:.2e}")
    assert error < (1e-4 if mode == "VOLUME" else 4e-4)
    assert np.array_equal(shared.image[..., 3], unshared.image[..., 3])


def _turned(sun, degrees):
    axis = np.cross(sun.direction, [0.0, 0.0, 1.0])
    return SunLight(axis_rotation_matrix(axis, np.radians(degrees)) @ sun.direction, sun.radiance)


def test_a_turned_sun_redraws_only_its_own_slices_and_the_sky_only_its_own():
    blocks, view, settings = cloud_blocks(), _view(), RenderSettings(slices=8)
    sky = sky_lights(WORLD)
    renderer = CloudRenderer()

    def frame(lights):
        result = renderer.render(blocks, lights, view, settings)
        counters = result.counters
        return result.image, (counters["light_passes"], counters["sky_light_passes"])

    assert frame([SUN] + sky)[1] == (4, 3)                  # 8 slices: one pass per set
    turned = _turned(SUN, 5.0)
    image, passes = frame([turned] + sky)
    assert passes == (1, 0)                                  # the sun's set only
    fresh = CloudRenderer(reuse=False).render
    np.testing.assert_allclose(image, fresh(blocks, [turned] + sky, view, settings).image, atol=1e-6)
    # The reverse: the world's colour, the world light off and on again draw no slice.
    assert frame([turned] + sky_lights(2.0 * WORLD))[1] == (0, 0)
    assert frame([turned])[1] == (0, 0)
    image, passes = frame([turned] + sky)
    assert passes == (0, 0)
    np.testing.assert_allclose(image, fresh(blocks, [turned] + sky, view, settings).image, atol=1e-6)
    # The world turned on for the first time: the sky's three sets drawn, the sun's kept.
    renderer.forget()
    frame([SUN])
    assert frame([SUN] + sky)[1] == (3, 3)


@pytest.mark.usefixtures("addon")
def test_turning_the_sun_object_leaves_the_sky_slices():
    """The same through the scene (tests/test_settings_cost.py style): rotating the sun lamp
    redraws one slice set, the sky's three are kept."""
    scene = cube_cloud_scene(size=48, block_radius=0.5, particles_per_block=20, particle_radius=0.2, density=4.0,
                             impostor_resolution=16)
    api.set_render_settings(scene, auto_slices=False, slices=8)
    scene.world, _ = _world_with_background((0.3, 0.3, 0.3), 1.0)
    sun = next(obj for obj in scene.objects if obj.type == "LIGHT")
    _, first = api.render_frame(scene, antialias=1)
    assert (first["lights"], first["counters"]["light_sets"]) == (7, 4)
    sun.rotation_euler[0] += 0.3
    _, turned = api.render_frame(scene, antialias=1)
    counters = turned["counters"]
    assert (counters["light"], counters["light_passes"], counters["sky_light_passes"]) == ("ran", 1, 0)


# -- the delta-Eddington split of the sky's phase (core/sky.py) -------------------------------------


def test_the_split_keeps_hg_moments_and_its_forward_transport_is_the_integral():
    """f = g^2, g' = g / (1 + g): f + (1 - f) g' = g (the first moment), 0 and g itself for g <= 0;
    forward_transport against Gauss-Legendre quadrature of int e^-s e^-(a (tau - s)) ds."""
    from impostor_clouds.core.sky import forward_transport

    g = np.array([-0.5, 0.0, 0.3, 0.8, 0.95])
    f, g_split = split_fraction(g), split_anisotropy(g)
    assert np.allclose(f[:2], 0.0) and np.allclose(g_split[:2], g[:2])
    assert np.allclose(f + (1 - f) * g_split, g)
    nodes, weights = np.polynomial.legendre.leggauss(32)
    s = 0.5 * (nodes + 1.0)
    for tau in (0.01, 1.0, 7.0):
        for a in (1.0, 0.3, 0.09):
            quadrature = 0.5 * tau * np.sum(weights * np.exp(-s * tau) * np.exp(-a * (tau - s * tau)))
            assert forward_transport(tau, a) == pytest.approx(quadrature, rel=1e-9)


def _anisotropic_blocks(g):
    return replace(cloud_blocks(), anisotropy=np.full(40, g))


@pytest.mark.parametrize("g", [0.0, -0.3])
def test_an_isotropic_or_backward_cloud_is_unchanged_by_the_split(g):
    """f = 0 for g <= 0: the split sky gives the plain model's very image (the same g scale), on
    the GPU (VOLUME) and in the continuous reference."""
    blocks, view = _anisotropic_blocks(g), view_of("PERSP", size=32, eye=(0.5, -6.0, 1.0))
    plain = sky_lights(WORLD, split_anisotropy_scale=None)
    split = sky_lights(WORLD, anisotropy_scale=SKY_ANISOTROPY_SCALE, split_anisotropy_scale=SKY_ANISOTROPY_SCALE)
    renderer = CloudRenderer()
    settings = RenderSettings(slices=16)
    images = [renderer.render(blocks, lights, view, settings).image for lights in (plain, split)]
    assert np.array_equal(images[0], images[1])
    few = single_particle_blocks([[0.0, 0.0, 0.0], [0.3, 0.1, 0.2]], [0.5, 0.4], [1.5, 2.0], (0.9, 0.8, 0.7), g)
    references = [render_continuous(expand_particles(few), lights, view) for lights in (plain, split)]
    np.testing.assert_allclose(references[0], references[1], rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("multiple_scattering", [False, True])
def test_the_forward_delta_is_the_world_behind_the_ray(multiple_scattering):
    """g = 0.8: a wall behind the cloud hides the world, which takes exactly the forward delta
    W f albedo x transport(tau) away (tau from alpha; with the octaves, each octave's), on the GPU
    and in the continuous reference; the split lights' own part is unchanged by the wall."""
    g, albedo = 0.8, np.array([0.9, 0.8, 0.7])
    view = view_of("PERSP", size=32, eye=(0.5, -6.0, 1.0))
    wall = np.full((32, 32), 40.0)
    lights = sky_lights(WORLD)
    octaves = FITTED if multiple_scattering else None
    blocks = single_particle_blocks([[0.0, 0.0, 0.0], [0.3, 0.1, 0.2]], [0.6, 0.5], [1.5, 3.0], tuple(albedo), g)
    settings = RenderSettings(slices=16, multiple_scattering=multiple_scattering)
    renderer = CloudRenderer()
    gpu = [renderer.render(blocks, lights, view, settings, scene_depth=d).image for d in (None, wall)]
    cpu = [render_continuous(expand_particles(blocks), lights, view, scene_depth=d, octaves=octaves)
           for d in (None, wall)]
    for name, (open_, walled) in (("gpu", gpu), ("continuous", cpu)):
        assert np.array_equal(open_[..., 3], walled[..., 3]), name
        tau = -np.log1p(-open_[..., 3].astype(float))
        expected = forward_scattering(tau, WORLD, albedo, g, octaves)
        covered = open_[..., 3] > 0.01
        assert covered.sum() > 50
        np.testing.assert_allclose((open_ - walled)[covered, :3], expected[covered], rtol=2e-3, atol=1e-6,
                                   err_msg=name)
        assert np.all(expected[covered] > 0.02 * open_[covered, :3])      # the delta is a visible part
