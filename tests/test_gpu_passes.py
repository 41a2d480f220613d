"""The GPU passes against their contracts and the CPU references (llvmpipe, small images)."""

from dataclasses import replace
from functools import partial

import numpy as np
import pytest

from impostor_clouds.core.model import (DEPTH_DETAILS, CloudError, CloudSettings, Prototype, RenderSettings, SunLight,
                                        View)
from impostor_clouds.core.particles import (blocks_from_centers, expand_particles, flat_blocks,
                                            make_prototypes, single_particle_blocks)
from impostor_clouds.core.optics import self_shadow_factor
from impostor_clouds.core.reference_continuous import render_continuous
from impostor_clouds.core.reference_discrete import render_discrete
from impostor_clouds.core.slice_count import AUTO_SLICES
from impostor_clouds.gpu_shaders.impostor_pass import DEPTH_SHARPNESS, DEPTH_SLICES, ImpostorPass
from impostor_clouds.gpu_shaders.light_pass import RESERVED_SETS
from impostor_clouds.gpu_shaders.renderer import CloudRenderer
from impostor_clouds.gpu_shaders.textures import read_texture
from image_measures import interior, relative_rmse
from render_inputs import SUN, cloud_blocks, look_at, perspective, view_of

# The tests of the paper's path against the discrete model pin its back-to-front gather (the
# default VOLUME gather integrates the continuous medium: tests/test_volume_pass.py).
PaperSettings = partial(RenderSettings, gather_mode="PAPER")


def analytic_impostor(prototype, local_axes, resolution, smooth=True, depth_slices=DEPTH_SLICES):
    """Per texel (od, front, back, covered) of the contract and the ``depth_slices`` depth slices
    (optical depth in front of E (-1 + 2k / depth_slices)), in numpy. ``smooth``: front and back
    the impostor pass's smooth minimum and maximum (DEPTH_SHARPNESS), else the exact ones. Also
    the number of particles over each texel."""
    u, v, d = local_axes
    extent = prototype.extent
    centres = extent * (-1.0 + (2.0 * np.arange(resolution) + 1.0) / resolution)
    tu, tv = np.meshgrid(centres, centres)
    p = prototype.positions
    rho2 = (tu[..., None] - p @ u) ** 2 + (tv[..., None] - p @ v) ** 2
    squared_half = prototype.radii ** 2 - rho2
    inside = squared_half > 0
    half = np.sqrt(np.maximum(squared_half, 0.0))
    covered = inside.any(axis=-1)
    if smooth:
        with np.errstate(divide="ignore"):
            front = -np.log(np.where(inside, np.exp(-DEPTH_SHARPNESS * (p @ d - half) / extent), 0.0).sum(axis=-1))
            back = np.log(np.where(inside, np.exp(DEPTH_SHARPNESS * (p @ d + half) / extent), 0.0).sum(axis=-1))
        front, back = front * extent / DEPTH_SHARPNESS, back * extent / DEPTH_SHARPNESS
    else:
        front = np.where(inside, p @ d - half, np.inf).min(axis=-1)
        back = np.where(inside, p @ d + half, -np.inf).max(axis=-1)
    slice_depths = extent * (-1.0 + 2.0 * np.arange(1, depth_slices + 1) / depth_slices)
    slices = (np.clip(slice_depths[:, None, None, None] - (p @ d - half), 0.0, 2.0 * half)
              * prototype.densities).sum(axis=-1)
    texel = np.stack([(2.0 * half * prototype.densities).sum(axis=-1), np.where(covered, front, 0.0),
                      np.where(covered, back, 0.0), covered.astype(float)], axis=-1)
    return texel, np.moveaxis(slices, 0, -1), inside.sum(axis=-1)


@pytest.mark.parametrize("depth_slices", sorted({d.depth_slices for d in DEPTH_DETAILS.values()}))
def test_impostor_matches_the_analytic_chords(depth_slices):
    prototypes = make_prototypes(CloudSettings(particles_per_block=30, prototype_count=1, rotations_per_prototype=2))
    direction = np.array([0.3, 0.2, -1.0])
    impostors = ImpostorPass().render(prototypes, [direction], 48, depth_slices=depth_slices)
    assert impostors.depth_slices == depth_slices
    for index, prototype in enumerate(prototypes):
        local_axes = (prototype.rotation.T @ impostors.frames[0, index].T).T
        expected, expected_slices, counts = analytic_impostor(prototype, local_axes, 48, depth_slices=depth_slices)
        got = impostors.read(0, index)
        assert np.array_equal(got[..., 3], expected[..., 3])
        assert np.max(np.abs(got[..., 0] - expected[..., 0])) < 1e-5 * max(1.0, expected[..., 0].max())
        # Front and back: the smooth minimum and maximum to float32 (measured 3.5e-6; the exact
        # ones are up to 0.018 away, E 1.2), and outside the exact ones by at most ln(n) E /
        # DEPTH_SHARPNESS, n the particles a texel holds.
        assert np.max(np.abs(got[..., 1:3] - expected[..., 1:3])) < 1e-5
        exact = analytic_impostor(prototype, local_axes, 48, smooth=False)[0]
        spread = np.log(np.maximum(counts, 1)) * prototype.extent / DEPTH_SHARPNESS
        assert np.all(got[..., 1] <= exact[..., 1] + 1e-5) and np.all(got[..., 2] >= exact[..., 2] - 1e-5)
        assert np.all(exact[..., 1] - got[..., 1] <= spread + 1e-5) and np.all(got[..., 2] - exact[..., 2] <= spread + 1e-5)
        # Depth slices: measured 1.1e-4 of the largest (float32 chords at texel centres).
        slices = impostors.read_slices(0, index)
        assert np.max(np.abs(slices - expected_slices)) < 1e-4 * max(1.0, expected[..., 0].max())
        assert np.all(np.diff(slices, axis=-1) >= -1e-5 * max(1.0, expected[..., 0].max()))
    # The frame's third axis is the direction itself, in world space.
    assert np.allclose(impostors.frames[0, 1, 2], direction / np.linalg.norm(direction))


def test_impostor_is_order_independent():
    prototype = make_prototypes(CloudSettings(particles_per_block=200, prototype_count=1,
                                              rotations_per_prototype=1))[0]
    order = np.random.default_rng(5).permutation(len(prototype.radii))
    shuffled = Prototype(prototype.positions[order], prototype.radii[order], prototype.densities[order],
                         prototype.rotation)
    impostor_pass = ImpostorPass()
    first = impostor_pass.render([prototype], [(0.0, 1.0, 0.2)], 64).read(0, 0)
    second = impostor_pass.render([shuffled], [(0.0, 1.0, 0.2)], 64).read(0, 0)
    assert first[..., 0].max() > 1.0
    assert np.max(np.abs(first - second) / np.maximum(1.0, np.abs(first))) < 1e-6


@pytest.mark.parametrize("kind", ["PERSP", "ORTHO"])
def test_one_particle_matches_the_discrete_reference(kind):
    blocks = single_particle_blocks([[0.1, 0.0, 0.05]], [0.6], [1.5], (0.9, 0.8, 0.7), 0.3)
    view = view_of(kind)
    settings = PaperSettings(slices=16, impostor_resolution=128, self_shadowing=False)
    result = CloudRenderer().render(blocks, [SUN], view, settings)
    reference = render_discrete(expand_particles(blocks), [SUN], view)
    inner = interior(reference[..., 3])
    assert inner.sum() > 300
    error = np.abs(result.image - reference)[inner]
    print(kind, "one particle: max abs error off the silhouette per channel", error.max(axis=0))
    assert np.all(error.max(axis=0) < 1e-3)
    assert set(result.timings) == {"impostor", "light", "gather", "readback"}


def test_particle_crossing_the_near_plane_loses_only_the_clipped_part():
    view = view_of("PERSP", eye=(0.0, -5.0, 0.0), near=4.9)
    # Centre 0.1 beyond the near plane, radius 0.3: the front 0.2 of it is clipped.
    blocks = single_particle_blocks([[0.0, -0.0, 0.0]], [0.3], [2.0], (0.9, 0.9, 0.9), 0.0)
    settings = PaperSettings(slices=8, impostor_resolution=128, self_shadowing=False)
    result = CloudRenderer().render(blocks, [SUN], view, settings)
    reference = render_discrete(expand_particles(blocks), [SUN], view)
    assert result.counters["full_screen_blocks"] == 1
    inner = interior(reference[..., 3])
    assert np.all(np.abs(result.image - reference)[inner].max(axis=0) < 1e-3)


def test_particle_in_anothers_shadow():
    light = SunLight(np.array([1.0, 0.0, 0.0]), np.array([2.0, 2.0, 2.0]))
    view = view_of("ORTHO", size=96, eye=(0.0, -5.0, 0.0), half_height=1.6)
    # A big particle on the light's side of a small one: the small one's light passes through
    # the middle of the big one's chord, nearly constant over it.
    positions = [[-1.2, 0.0, 0.0], [0.9, 0.0, 0.0]]
    shadowed = single_particle_blocks(positions, [0.9, 0.12], [0.8, 1.0], (0.9, 0.9, 0.9), 0.0)
    lit = single_particle_blocks(positions[1:], [0.12], [1.0], (0.9, 0.9, 0.9), 0.0)
    settings = PaperSettings(slices=16, impostor_resolution=128, light_resolution=256, self_shadowing=False)
    renderer = CloudRenderer()
    small = interior(render_discrete(expand_particles(lit), [light], view)[..., 3])
    gpu = renderer.render(shadowed, [light], view, settings).image[small, 0] / \
        renderer.render(lit, [light], view, settings).image[small, 0]
    reference = render_discrete(expand_particles(shadowed), [light], view)[small, 0] / \
        render_discrete(expand_particles(lit), [light], view)[small, 0]
    print("shadow attenuation: reference", reference.mean(), "gpu", gpu.mean(),
          "max relative difference", np.max(np.abs(gpu / reference - 1.0)))
    assert 0.1 < reference.mean() < 0.5
    # Measured at most 0.00023 (bpy 4.5.17 and 5.3.1, llvmpipe); bound: measured + 0.002.
    assert np.all(np.abs(gpu / reference - 1.0) < 0.00023 + 0.002)


@pytest.fixture(scope="module")
def cloud_frame():
    """8000 particles in 40 blocks of 200 and both references of it (computed once)."""
    blocks = cloud_blocks()
    view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), perspective(0.6, 1.0, 0.1, 100.0), 64, 64)
    particles = expand_particles(blocks)
    return blocks, view, render_discrete(particles, [SUN], view), render_continuous(particles, [SUN], view)


@pytest.mark.slow   # 12 s measured: both references of 8000 particles (the fixture)
def test_cloud_error_against_both_references_falls_with_slices(cloud_frame):
    blocks, view, discrete, continuous = cloud_frame
    assert len(expand_particles(blocks)["radii"]) == 8000
    renderer = CloudRenderer()
    errors = {}
    for slices in (8, 16, 32):
        # Every setting the bounds below were measured with, pinned (not the defaults).
        result = renderer.render(blocks, [SUN], view, RenderSettings(slices=slices, impostor_resolution=64,
                                                                     light_resolution=128, self_shadowing=False))
        errors[slices] = (relative_rmse(result.image, discrete), relative_rmse(result.image, continuous))
        print(f"cloud, {slices} slices: relative RMSE discrete {errors[slices][0]:.3f} "
              f"continuous {errors[slices][1]:.3f}; ms {result.timings}")
    print(f"cloud: the references differ by {relative_rmse(discrete, continuous):.3f}")
    # The slices approximate the continuous light integral: that error falls with slices.
    assert errors[8][1] > errors[16][1] > errors[32][1]
    # The default VOLUME gather measured 0.107 (continuous) and 0.211 (discrete) at 16 slices, bpy
    # 5.3.1 on llvmpipe (0.268 and 0.313 before the ray profiles and the cubic light-slice lookup;
    # the PAPER gather 0.270 and 0.312; 0.42 and 0.45 before the depth-sliced impostors); what
    # remains is docs/accuracy.md's "Ray profiles": the light slices and the depth profiles'
    # resolution (the references themselves are 0.21 apart). Issue 9's target was 0.06.
    # Bound: measured + 0.012 (a real regression, e.g. 4 slices' 0.61 before they were refused, is far above).
    assert errors[16][1] < 0.107 + 0.012 and errors[16][0] < 0.211 + 0.012
    # The add-on's default, the automatic count (core/slice_count.py): 36 slices, 0.088 from the
    # continuous reference (0.081 from the pixel-averaged one; issue 9's target 0.06 is not met).
    automatic = renderer.render(blocks, [SUN], view, RenderSettings(slices=AUTO_SLICES, impostor_resolution=64,
                                                                    light_resolution=128, self_shadowing=False))
    assert automatic.counters["slices"] == 36
    assert relative_rmse(automatic.image, continuous) < min(0.088 + 0.012, errors[16][1])
    # The FINE depth detail (core/model.py DEPTH_DETAILS: 16 depth knots a texel, a ray part per
    # knot interval, K = 40) measured 0.060 there, issue 9's target (STANDARD's knots spread a
    # particle's optical depth over a quarter of the block's depth: docs/accuracy.md "Depth
    # detail"). Bound: measured + 0.008, and at least 0.02 below STANDARD's.
    fine = renderer.render(blocks, [SUN], view, RenderSettings(slices=AUTO_SLICES, impostor_resolution=64,
                                                               light_resolution=128, depth_detail="FINE"))
    print(f"cloud, automatic slices, FINE: continuous {relative_rmse(fine.image, continuous):.3f}")
    assert fine.counters["volume_slices"] == 40 and fine.counters["slices"] == 36
    assert relative_rmse(fine.image, continuous) < min(0.060 + 0.008, relative_rmse(automatic.image, continuous) - 0.02)


def test_bad_prototypes_are_refused_by_name_among_rotated_copies():
    # Rotated copies share their particle arrays and are checked once (check_prototypes); a bad
    # prototype with arrays of its own, anywhere in the list, is still found and named.
    good = make_prototypes(CloudSettings(particles_per_block=10, prototype_count=2, rotations_per_prototype=2))
    positions = good[3].positions.copy()
    positions[4, 1] = np.nan
    bad = [(3, replace(good[3], positions=positions), "non-finite"),
           (2, replace(good[2], radii=np.zeros(10)), "radii <= 0"),
           (1, replace(good[1], densities=-good[1].densities), "negative"),
           (0, replace(good[0], rotation=2.0 * np.eye(3)), "rotation"),
           (3, replace(good[3], rotation=np.full((3, 3), np.nan)), "rotation")]
    for index, prototype, problem in bad:
        prototypes = list(good)
        prototypes[index] = prototype
        with pytest.raises(CloudError, match=f"prototype {index} .*{problem}"):
            ImpostorPass().render(prototypes, [[0.0, 0.0, 1.0]], 16)
    with pytest.raises(CloudError, match="prototype 1 profile is 'FUZZY'"):
        ImpostorPass().render([good[0], replace(good[1], profile="FUZZY")], [[0.0, 0.0, 1.0]], 16)
    assert ImpostorPass().render(good, [[0.0, 0.0, 1.0]], 16).resolution == 16


def test_flat_blocks_match_the_discrete_reference():
    cloud_settings = CloudSettings(particles_per_block=100, prototype_count=1, rotations_per_prototype=2,
                                   density=0.5)
    centres = np.random.default_rng(4).normal(0.0, 0.5, (10, 3))
    blocks = flat_blocks(blocks_from_centers(cloud_settings, make_prototypes(cloud_settings), centres))
    view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), perspective(0.5, 1.0, 0.1, 100.0), 64, 64)
    reference = render_discrete(expand_particles(blocks), [SUN], view)
    renderer = CloudRenderer()
    errors = {}
    for slices in (8, 16, 64):
        image = renderer.render(blocks, [SUN], view, PaperSettings(slices=slices, impostor_resolution=64,
                                                                   light_resolution=128, self_shadowing=False)).image
        errors[slices] = relative_rmse(image, reference)
        print(f"flat b = 1, {slices} slices: relative RMSE against discrete {errors[slices]:.4f}")
    # Measured 0.0228, 0.0087, 0.0072 at 8, 16, 64 slices (bpy 5.3.1, llvmpipe; 2 slices, before
    # MIN_LIGHT_SLICES, 0.2837): the rest is the sort by
    # centre instead of per ray. Bound: measured + 0.0025 (a third of it).
    assert errors[8] > errors[16] > errors[64]
    assert errors[64] < 0.0072 + 0.0025


def test_self_shadowing_darkens_by_the_factor():
    blocks = single_particle_blocks([[0.0, 0.0, 0.0]], [0.6], [1.5], (0.9, 0.8, 0.7), 0.0)
    view = view_of("ORTHO")
    renderer = CloudRenderer()
    on = renderer.render(blocks, [SUN], view, PaperSettings(impostor_resolution=128, self_shadowing=True)).image
    off = renderer.render(blocks, [SUN], view, PaperSettings(impostor_resolution=128, self_shadowing=False)).image
    reference = render_discrete(expand_particles(blocks), [SUN], view, self_shadowing=True)
    inner = interior(reference[..., 3])
    assert np.all(np.abs(on - reference)[inner].max(axis=0) < 1e-3)
    assert np.allclose(on[inner, :3], off[inner, :3] * self_shadow_factor(0.6 * 1.5), rtol=1e-4)


def test_scene_depth_cuts_the_particle_like_the_reference():
    blocks = single_particle_blocks([[0.0, 0.0, 0.0]], [0.6], [1.5], (0.9, 0.8, 0.7), 0.0)
    view = view_of("ORTHO", eye=(0.0, -5.0, 0.0))
    depth = np.full((64, 64), np.inf, dtype=np.float32)
    depth[:, 32:] = 5.1   # a wall 0.1 behind the sphere's centre on the right half
    renderer = CloudRenderer()
    settings = PaperSettings(impostor_resolution=128, self_shadowing=False)
    cut = renderer.render(blocks, [SUN], view, settings, scene_depth=depth)
    reference = render_discrete(expand_particles(blocks), [SUN], view, scene_depth=depth)
    inner = interior(reference[..., 3])
    inner[:, 31:33] = False
    assert "scene_depth" in cut.timings
    assert np.all(np.abs(cut.image - reference)[inner].max(axis=0) < 1e-3)
    assert cut.image[:, 32:, 3].sum() < 0.85 * cut.image[:, :32, 3].sum()
    ignored = renderer.render(blocks, [SUN], view, PaperSettings(object_occlusion=False), scene_depth=depth)
    plain = renderer.render(blocks, [SUN], view, PaperSettings())
    assert np.array_equal(ignored.image, plain.image)


def test_billboard_rule_is_all_or_nothing_at_the_centre():
    blocks = single_particle_blocks([[0.0, 0.0, 0.0]], [0.6], [1.5], (0.9, 0.8, 0.7), 0.0)
    view = view_of("ORTHO", eye=(0.0, -5.0, 0.0))
    renderer = CloudRenderer()
    settings = PaperSettings(occlusion_mode="BILLBOARD")
    plain = renderer.render(blocks, [SUN], view, settings).image
    in_front = renderer.render(blocks, [SUN], view, settings, scene_depth=np.full((64, 64), 4.9)).image
    behind = renderer.render(blocks, [SUN], view, settings, scene_depth=np.full((64, 64), 5.1)).image
    assert plain[..., 3].max() > 0.5
    assert not in_front.any()
    assert np.array_equal(behind, plain)


def test_multiple_scattering_adds_light_and_keeps_alpha():
    """The octaves (core/octaves.py; tests/test_octaves.py measures them) brighten the lit cloud
    and most where the light is most shadowed; the opacity stays."""
    light = SunLight(np.array([1.0, 0.0, 0.0]), np.array([2.0, 2.0, 2.0]))
    view = view_of("ORTHO", size=64, eye=(0.0, -5.0, 0.0), half_height=1.6)
    blocks = single_particle_blocks([[-1.0, 0.0, 0.3], [0.6, 0.0, 0.0]], [0.5, 0.5], [3.0, 1.0],
                                    (0.9, 0.9, 0.9), 0.0)
    renderer = CloudRenderer()
    off = renderer.render(blocks, [light], view, PaperSettings(light_resolution=32)).image
    on = renderer.render(blocks, [light], view, PaperSettings(light_resolution=32, multiple_scattering=True)).image
    assert np.array_equal(on[..., 3], off[..., 3])
    lit = off[..., 3] > 0.5
    assert np.all(on[..., 0][lit] > off[..., 0][lit])
    assert on[..., 0].sum() > 1.2 * off[..., 0].sum()


@pytest.mark.parametrize("mode", ["VOLUME", "PAPER"])
def test_two_lights_add_up(cloud_frame, mode):
    blocks, view = cloud_frame[:2]
    second = SunLight(np.array([-0.6, 0.0, -0.8]), np.array([0.5, 1.0, 2.0]))
    # 32 slices: two passes per light, so both lights' slices sit in several atlas tiles.
    settings = RenderSettings(slices=32, self_shadowing=False, gather_mode=mode)
    renderer = CloudRenderer()
    both = renderer.render(blocks, [SUN, second], view, settings).image
    first_only = renderer.render(blocks, [SUN], view, settings).image
    second_only = renderer.render(blocks, [second], view, settings).image
    assert np.array_equal(both[..., 3], first_only[..., 3])
    # Measured at most 7.4e-6 apart (VOLUME; PAPER 1.3e-6): one light's atlas is a different
    # size from two lights' atlas, which rounds the bilinear light-slice coordinates differently.
    assert np.allclose(both[..., :3], first_only[..., :3] + second_only[..., :3], rtol=1e-4, atol=2e-5)
    assert second_only[..., :3].max() > 0.1 * first_only[..., :3].max()


def test_zero_radiance_light_runs_no_light_pass():
    blocks = single_particle_blocks([[0.0, 0.0, 0.0]], [0.6], [1.5], (0.9, 0.8, 0.7), 0.0)
    dark = SunLight(np.array([0.0, 0.0, -1.0]), np.zeros(3))
    result = CloudRenderer().render(blocks, [dark], view_of("ORTHO"), RenderSettings())
    assert result.counters["light_passes"] == 0 and result.counters["skipped_lights"] == 1
    assert result.image[..., :3].max() == 0.0 and result.image[..., 3].max() > 0.5


@pytest.mark.parametrize("change", [
    {"settings": RenderSettings(slices=0)},
    {"settings": RenderSettings(slices=65)},
    {"settings": RenderSettings(impostor_resolution=4)},
    {"settings": RenderSettings(light_resolution=2048)},
    {"settings": RenderSettings(occlusion_mode="NONE")},
    {"settings": RenderSettings(depth_detail="ULTRA")},
    {"view": View(np.eye(4), np.eye(4), 0, 64)},
    {"centres": [[np.nan, 0.0, 0.0]]},
    {"scene_depth": np.zeros((3, 3))},
])
def test_bad_input_raises_and_renders_nothing(change):
    renderer = CloudRenderer()
    view = view_of("ORTHO")
    good = single_particle_blocks([[0.0, 0.0, 0.0]], [0.6], [1.5], (0.9, 0.8, 0.7), 0.0)
    texture = renderer.render_texture(good, [SUN], view, RenderSettings()).texture
    before = read_texture(texture)
    blocks = good
    if "centres" in change:
        blocks = single_particle_blocks([[0.0, 0.0, 0.0]], [0.6], [1.5], (0.9, 0.8, 0.7), 0.0)
        blocks.centers = np.asarray(change["centres"])
    with pytest.raises(CloudError):
        renderer.render_texture(blocks, [SUN], change.get("view", view), change.get("settings", RenderSettings()),
                                scene_depth=change.get("scene_depth"))
    assert np.array_equal(read_texture(texture), before)


def test_free_releases_everything_and_the_renderer_rebuilds():
    blocks = single_particle_blocks([[0.0, 0.0, 0.0]], [0.6], [1.5], (0.9, 0.8, 0.7), 0.0)
    renderer = CloudRenderer()
    first = renderer.render(blocks, [SUN], view_of("ORTHO"), PaperSettings()).image
    # Camera and light impostor atlases (the impostor and its DEPTH_SLICES / 4 slice layers, 3
    # tiles in a column, no depth buffer) and their additive draw's 3 one-tile targets, 4 banks of
    # 2 x 2 tiles of 128^2 (room for light_pass.RESERVED_SETS slice sets) and their packed copy
    # (16 tiles, 4 x 4), the 64^2 image.
    assert DEPTH_SLICES == 8 and RESERVED_SETS == 4
    assert renderer.texture_bytes() == 2 * 3 * 64 * 64 * (16 + 16) + 4 * 256 * 256 * 16 + 512 * 512 * 16 + \
        64 * 64 * 16
    renderer.free()
    assert renderer.texture_bytes() == 0
    assert np.array_equal(renderer.render(blocks, [SUN], view_of("ORTHO"), PaperSettings()).image, first)
