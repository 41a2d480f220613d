"""Light impostors at the light map's density (light_pass.light_impostor_resolution): in VOLUME
mode, where only the light maps read them (once a texel, bilinearly), they have as many texels as
the light map gives the largest block, at most the settings' resolution; PAPER mode, whose gather
also reads them at its camera samples, keeps the settings'. Measured on llvmpipe."""

import numpy as np

from impostor_clouds.core.model import CloudSettings, RenderSettings, View
from impostor_clouds.core.particles import blocks_from_centers, expand_particles, make_prototypes
from impostor_clouds.core.reference_continuous import render_continuous
from impostor_clouds.core.sky import SKY_LIGHT_MAP_SCALE
from impostor_clouds.gpu_shaders.light_pass import light_impostor_resolution, light_map_bounds
from impostor_clouds.gpu_shaders.renderer import CloudRenderer
from image_measures import relative_rmse
from render_inputs import SUN, cloud_blocks, look_at, perspective


def small_blocks():
    """6000 particles in 300 blocks of radius 0.18 in a ball of radius 1.5: a block is a tenth of
    the cloud across, as in a large mesh-filled cloud."""
    settings = CloudSettings(particles_per_block=20, block_radius=0.18, particle_radius=0.06, density=3.0,
                             prototype_count=2, rotations_per_prototype=2)
    rng = np.random.default_rng(7)
    directions = rng.normal(size=(300, 3))
    centres = directions / np.linalg.norm(directions, axis=1)[:, None] * 1.5 * rng.random((300, 1)) ** (1 / 3)
    return blocks_from_centers(settings, make_prototypes(settings), centres)


VIEW = View(look_at((0.3, -6.0, 0.6), (0.0, 0.0, 0.0)), perspective(0.6, 1.0, 0.1, 100.0), 64, 64)


def extents(blocks):
    return np.array([p.extent for p in blocks.prototypes])


def test_the_resolution_is_the_largest_blocks_width_in_light_map_texels_rounded_up_to_eights():
    blocks = small_blocks()
    _, (_, _, size), _ = light_map_bounds(blocks, extents(blocks), SUN.direction)
    radius = np.max(np.asarray(blocks.scales) * extents(blocks)[np.asarray(blocks.prototype_ids)])
    texels = 2.0 * radius * 128 / size                       # 0.36 of a window of about 3.4 units
    expected = 8 * int(np.ceil(texels / 8.0))
    assert 8 < texels < 24
    assert light_impostor_resolution(blocks, extents(blocks), [SUN.direction], 128, [1.0], 64, 1.0) == expected
    assert light_impostor_resolution(blocks, extents(blocks), [SUN.direction], 128, [1.0], 64, 2.0) == \
        8 * int(np.ceil(2.0 * texels / 8.0))
    # A sky light's map has 1 / SKY_LIGHT_MAP_SCALE of the texels: at least ImpostorPass's 8.
    assert light_impostor_resolution(blocks, extents(blocks), [SUN.direction], 128, [SKY_LIGHT_MAP_SCALE], 64,
                                     1.0) == 8
    # Never above the settings' resolution; the largest of several lights' needs.
    assert light_impostor_resolution(blocks, extents(blocks), [SUN.direction], 1024, [1.0], 64, 1.0) == 64
    assert light_impostor_resolution(blocks, extents(blocks), [SUN.direction] * 2, 128,
                                     [SKY_LIGHT_MAP_SCALE, 1.0], 64, 1.0) == expected


def test_small_blocks_get_coarser_light_impostors_and_the_image_keeps_its_error():
    blocks = small_blocks()
    continuous = render_continuous(expand_particles(blocks), [SUN], VIEW)
    matched, full = CloudRenderer(reuse=False), CloudRenderer(reuse=False)
    full.light_impostor_oversample = None
    results = {name: renderer.render(blocks, [SUN], VIEW, RenderSettings()) for name, renderer in
               (("matched", matched), ("full", full))}
    errors = {name: relative_rmse(result.image, continuous) for name, result in results.items()}
    print("light impostor resolution", results["matched"].counters["light_impostor_resolution"], "errors", errors,
          "max difference", np.max(np.abs(results["matched"].image - results["full"].image)))
    assert results["full"].counters["light_impostor_resolution"] == 64
    assert results["matched"].counters["light_impostor_resolution"] == 24
    # Measured 0.1329 both (bpy 5.3.1; 0.1332 with 32 texels, 0.1328 with 40). Bound: + 0.003.
    assert errors["matched"] < errors["full"] + 0.003
    # The light impostors are all the light slices are made of: a wrong tile size or window would
    # move the image by far more than this (measured max 0.005).
    assert np.max(np.abs(results["matched"].image - results["full"].image)) < 0.02


def test_paper_mode_keeps_the_settings_resolution():
    """PAPER mode (and the flat contender, which is PAPER) renders the same image either way."""
    blocks = small_blocks()
    matched, full = CloudRenderer(reuse=False), CloudRenderer(reuse=False)
    full.light_impostor_oversample = None
    paper = RenderSettings(gather_mode="PAPER")
    first, second = matched.render(blocks, [SUN], VIEW, paper), full.render(blocks, [SUN], VIEW, paper)
    assert first.counters["light_impostor_resolution"] == 64
    np.testing.assert_array_equal(first.image, second.image)


def test_the_test_cloud_keeps_its_light_impostors_near_the_settings():
    """Blocks a fifth of the cloud across (tests' 8000-particle cloud) need 40 texels at 128."""
    result = CloudRenderer(reuse=False).render(cloud_blocks(), [SUN], VIEW, RenderSettings())
    assert 32 <= result.counters["light_impostor_resolution"] <= 64
