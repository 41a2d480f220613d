"""Pixel-averaged references and the anti-aliased renderer (issue 14, docs/accuracy.md "Aliasing").

Cycles averages each pixel over its area; constant-density particles have sharp edges, so an image
sampled at pixel centres aliases against it. Bounds are measured values with the margin stated.
"""

from dataclasses import replace
import math

import numpy as np
import pytest

from impostor_clouds.core.model import CloudError, SunLight, View
from impostor_clouds.core.reference_continuous import render_continuous
from impostor_clouds.core.reference_discrete import render_discrete
from impostor_clouds.core.supersample import box_downsample, jittered_view, supersampled_view
from image_measures import relative_rmse
from render_inputs import look_at, orthographic

SUN = SunLight(np.array([0.0, 0.0, -1.0]), np.array([3.0, 2.0, 1.0]))
REFERENCES = {"discrete": render_discrete, "continuous": render_continuous}


def cloud(positions, radii, densities):
    positions = np.asarray(positions, dtype=float).reshape(-1, 3)
    n = len(positions)
    return {"positions": positions, "radii": np.broadcast_to(radii, (n,)).astype(float),
            "densities": np.broadcast_to(densities, (n,)).astype(float),
            "albedo": np.full((n, 3), 0.9), "anisotropy": np.zeros(n)}


def ortho_view(size, half=1.0):
    """Looking along +Y at the origin; pixel (i, j) covers x, z in [-half, half] on a size grid."""
    return View(look_at((0.0, -5.0, 0.0), (0.0, 0.0, 0.0)), orthographic(half, half, 0.1, 100.0), size, size)


def small_cloud(seed=1, n=60):
    """Particles of 1 to 2.5 pixels' diameter at 24 px: edges everywhere."""
    rng = np.random.default_rng(seed)
    return cloud(rng.uniform(-0.6, 0.6, (n, 3)), rng.uniform(0.04, 0.1, n), rng.uniform(5.0, 20.0, n))


def flicker(render, particles, view, shift, subpixels, truth_subpixels=8):
    """The part of the change a sub-pixel camera shift makes that the pixel-averaged truth does not
    make: relative RMSE of (image(shifted) - image) - (truth(shifted) - truth)."""
    moved = jittered_view(view, *shift)
    change = render(particles, [SUN], moved, subpixels=subpixels) - render(particles, [SUN], view, subpixels=subpixels)
    truth = render(particles, [SUN], view, subpixels=truth_subpixels)
    truth_change = render(particles, [SUN], moved, subpixels=truth_subpixels) - truth
    covered = truth[..., 3] > 1e-3
    return float(np.sqrt(np.mean((change - truth_change)[covered, :3] ** 2)) / np.mean(truth[covered, :3]))


def test_supersampled_view_centres_are_the_sub_pixel_grid():
    view = ortho_view(5)
    big = supersampled_view(view, 3)
    assert (big.width, big.height) == (15, 15)
    assert np.array_equal(big.projection_matrix, view.projection_matrix)
    blocks = np.arange(15 * 15 * 2, dtype=np.float32).reshape(15, 15, 2)
    mean = box_downsample(blocks, 3)
    assert mean.shape == (5, 5, 2) and mean[1, 2, 0] == pytest.approx(blocks[3:6, 6:9, 0].mean())
    with pytest.raises(CloudError, match="3x3 blocks"):
        box_downsample(blocks[:14], 3)


@pytest.mark.parametrize("name", sorted(REFERENCES))
def test_pixel_averaged_particle_is_its_pixel_coverage(name):
    """An opaque sphere (tau r = 74) through an orthographic camera: the pixel-averaged alpha is the
    area of the pixel the disc covers, computed here on a 64 x 64 grid per pixel."""
    size, half, radius = 16, 1.0, 0.37
    particles = cloud([[0.031, 0.0, -0.017]], radius, 200.0)
    view = ortho_view(size, half)
    fine = 64
    centres = (np.arange(size * fine) + 0.5) / (size * fine) * 2 * half - half
    x, z = np.meshgrid(centres - 0.031, centres + 0.017)
    chord = 2.0 * np.sqrt(np.maximum(radius ** 2 - x ** 2 - z ** 2, 0.0))
    coverage = box_downsample(-np.expm1(-200.0 * chord)[..., None], fine)[..., 0]
    errors = {}
    for n in (1, 4):
        alpha = REFERENCES[name](particles, [SUN], view, subpixels=n)[..., 3]
        edge = (coverage > 0.02) & (coverage < 0.98)
        errors[n] = float(np.abs(alpha - coverage)[edge].max())
    print(f"{name}: largest alpha error on edge pixels, n=1 {errors[1]:.3f}, n=4 {errors[4]:.3f}")
    # n x n stratified samples err by at most about a row of samples, 1 / n = 0.25.
    assert errors[4] < 0.25 * errors[1]
    assert errors[4] < 0.1


@pytest.mark.parametrize("name", sorted(REFERENCES))
def test_a_quarter_pixel_shift_hardly_changes_the_averaged_image(name):
    particles = small_cloud()
    view = ortho_view(24, 0.8)
    one = flicker(REFERENCES[name], particles, view, (0.25, 0.25), 1)
    four = flicker(REFERENCES[name], particles, view, (0.25, 0.25), 4)
    print(f"{name}: quarter-pixel shift, change not in the truth: n=1 {100 * one:.1f} %, n=4 {100 * four:.1f} %")
    assert four < 0.25 * one


def test_subpixels_bad_input_and_supersampled_scene_depth():
    particles = cloud([[0.0, 0.0, 0.0]], 0.5, 2.0)
    view = ortho_view(8)
    for bad in (0, 9, 1.5, True):
        with pytest.raises(CloudError, match="subpixels"):
            render_continuous(particles, [SUN], view, subpixels=bad)
    # The depth per pixel, or per sub-pixel; a surface through the centre halves the chord either way.
    per_pixel = render_discrete(particles, [SUN], view, scene_depth=np.full((8, 8), 5.0), subpixels=2)
    per_sub = render_discrete(particles, [SUN], view, scene_depth=np.full((16, 16), 5.0), subpixels=2)
    assert np.array_equal(per_pixel, per_sub)
    # Pixel (4, 4) spans x, z in [0, 0.25]: its sub-pixel centres are 0.0625 and 0.1875.
    x, z = np.meshgrid([0.0625, 0.1875], [0.0625, 0.1875])
    half_chords = np.sqrt(0.25 - x ** 2 - z ** 2)
    assert per_pixel[4, 4, 3] == pytest.approx(np.mean(-np.expm1(-2.0 * half_chords)), rel=1e-5)
    with pytest.raises(CloudError, match="scene depth"):
        render_discrete(particles, [SUN], view, scene_depth=np.full((12, 12), 5.0), subpixels=2)


# -- the anti-aliased renderer ------------------------------------------------------------------

def test_downsample_pass_is_the_box_filter_and_sees_surfaces_through_their_own_cloud():
    from impostor_clouds.gpu_shaders.downsample_pass import DownsamplePass
    from impostor_clouds.gpu_shaders.textures import float_texture, read_texture
    rng = np.random.default_rng(4)
    image = rng.random((12, 18, 4)).astype(np.float32)
    depth = np.where(rng.random((12, 18, 1)) < 0.4, 3.0, 1e30).astype(np.float32)
    colour, transmittance = DownsamplePass().render(float_texture(image), 3, float_texture(depth, format="R32F"))
    np.testing.assert_allclose(read_texture(colour), box_downsample(image, 3), rtol=1e-5)
    surface = (depth[..., 0] < 1e29).reshape(4, 3, 6, 3)
    clear = (1.0 - image[..., 3]).reshape(4, 3, 6, 3)
    count = surface.sum(axis=(1, 3))
    expected = np.where(count > 0, (clear * surface).sum(axis=(1, 3)) / np.maximum(count, 1),
                        clear.mean(axis=(1, 3)))
    np.testing.assert_allclose(read_texture(transmittance, channels=1)[..., 0], expected, rtol=1e-5)


def test_antialias_renders_the_supersampled_frame_box_filtered():
    from impostor_clouds.core.model import RenderSettings
    from impostor_clouds.gpu_shaders.renderer import CloudRenderer
    from impostor_clouds.gpu_shaders.volume_pass import OPAQUE_OD
    from render_inputs import SUN as OBLIQUE, cloud_blocks
    blocks, view = cloud_blocks(), View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)),
                                        orthographic(1.9, 1.9, 0.1, 100.0), 24, 24)
    renderer = CloudRenderer()
    for settings in (RenderSettings(gather_mode="PAPER"), RenderSettings()):
        result = renderer.render(blocks, [OBLIQUE], view, replace(settings, antialias=2))
        big = renderer.render(blocks, [OBLIQUE], supersampled_view(view, 2), settings).image
        assert result.image.shape == (24, 24, 4) and result.counters["antialias"] == 2
        assert "downsample" in result.timings and result.transmittance is None
        np.testing.assert_allclose(result.image, box_downsample(big, 2), atol=1e-6)
    # The option that keeps the centre-sampled frame's colour grid (2 sub-pixels per texel more):
    # the alpha is still per sub-pixel (the full-resolution optical depth), but for the pixels its
    # coarser grid shows opaque (VolumePass skip_opaque: within exp(-OPAQUE_OD) = 6.7e-3; measured 2.4e-3).
    coarse = CloudRenderer(antialias_colour_grid=True).render(blocks, [OBLIQUE], view, RenderSettings(antialias=2))
    assert coarse.counters["volume_grid_scale"] == 2 * result.counters["volume_grid_scale"]
    np.testing.assert_allclose(coarse.image[..., 3], result.image[..., 3], atol=math.exp(-OPAQUE_OD))
    for bad in (0, 9, 2.5):
        with pytest.raises(CloudError, match="antialias"):
            renderer.render(blocks, [OBLIQUE], view, RenderSettings(antialias=bad))
    for depth in (np.full((5, 5), 3.0), np.full((24, 24), np.nan)):
        with pytest.raises(CloudError, match="scene depth"):
            renderer.render(blocks, [OBLIQUE], view, RenderSettings(antialias=2), scene_depth=depth)
    # A depth of the view's size is repeated over the sub-pixels: the same as given supersampled.
    wall = np.full((24, 24), 6.0)
    np.testing.assert_allclose(
        renderer.render(blocks, [OBLIQUE], view, RenderSettings(antialias=2), scene_depth=wall).image,
        renderer.render(blocks, [OBLIQUE], view, RenderSettings(antialias=2), scene_depth=np.full((48, 48), 6.0)).image)


def _turned_cube(half=0.45):
    """(12, 3, 3) triangles of a cube about the origin, turned so no edge follows the pixel grid."""
    corners = np.array([(x, y, z) for x in (-half, half) for y in (-half, half) for z in (-half, half)])
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    a, b = 0.5, 0.35
    turn = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]]) @ \
        np.array([[1.0, 0.0, 0.0], [0.0, math.cos(b), -math.sin(b)], [0.0, math.sin(b), math.cos(b)]])
    corners = corners @ turn.T
    return np.array([[corners[f[0]], corners[f[i]], corners[f[i + 1]]] for f in faces for i in (1, 2)])


def test_an_object_inside_the_cloud_composites_without_a_ring():
    """The object's edge crosses pixels: its anti-aliased frame (film transparent: the object's
    coverage times its flat colour, here 4 x 4 samples per pixel) composited under the anti-aliased
    cloud must equal the mean of the 4 x 4 per-sample composites. Standard over (the cloud's mean
    alpha over the whole pixel) dims the object's edge through the cloud beside it: a dark ring."""
    from impostor_clouds.compositing import composite
    from impostor_clouds.core.model import RenderSettings
    from impostor_clouds.gpu_shaders.renderer import CloudRenderer
    from impostor_clouds.gpu_shaders.scene_depth_pass import SceneDepthPass
    from render_inputs import SUN as OBLIQUE, cloud_blocks
    blocks = cloud_blocks()
    blocks = replace(blocks, density_scales=0.1 * np.asarray(blocks.density_scales))   # the cube half hidden
    view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), orthographic(1.2, 1.2, 0.1, 100.0), 40, 40)
    fine, colour = 4, np.array([0.2, 0.5, 0.8, 1.0], dtype=np.float32)
    fine_view = supersampled_view(view, fine)
    depth = SceneDepthPass().render(_turned_cube(), fine_view)
    scene_fine = np.where(np.isfinite(depth.depth)[..., None], colour, 0.0).astype(np.float32)
    scene = box_downsample(scene_fine, fine)
    renderer = CloudRenderer()
    cloud_fine = renderer.render(blocks, [OBLIQUE], fine_view, RenderSettings(), scene_depth=depth.depth).image
    truth = box_downsample(composite(cloud_fine, scene_fine), fine)
    ring = (scene[..., 3] > 0.05) & (scene[..., 3] < 0.95)
    inside = scene[..., 3] == 1.0
    assert ring.sum() > 40 and inside.sum() > 40

    def bias(image, where):
        return float(np.mean(image[where, :3] - truth[where, :3]) / np.mean(truth[where, :3]))

    measured = {}
    for n in (fine, 2):
        depth_n = SceneDepthPass().render(_turned_cube(), supersampled_view(view, n)).depth
        result = renderer.render(blocks, [OBLIQUE], view, RenderSettings(antialias=n), scene_depth=depth_n)
        ours = composite(result.image, scene, result.transmittance)
        over = composite(result.image, scene)
        measured[n] = (bias(ours, ring), bias(over, ring), bias(ours, inside))
        print(f"antialias {n}: ring bias {100 * measured[n][0]:+.2f} % (standard over {100 * measured[n][1]:+.2f} %), "
              f"inside {100 * measured[n][2]:+.2f} %")
    centre = renderer.render(blocks, [OBLIQUE], view, RenderSettings(),
                             scene_depth=SceneDepthPass().render(_turned_cube(), view).depth).image
    centre_bias = bias(composite(centre, scene), ring)
    print(f"centre-sampled: ring bias {100 * centre_bias:+.2f} %")
    # Measured: 4 x 4 exact (0.00 %), standard over -13.1 %; 2 x 2 -1.6 % (its samples are not the
    # frame's), standard over -12.6 %; centre-sampled -10.3 %. Bounds: 2.5 times the measured.
    assert abs(measured[fine][0]) < 1e-4 and abs(measured[fine][2]) < 1e-4
    assert measured[fine][1] < -0.05 and centre_bias < -0.05       # the ring the test is about
    assert abs(measured[2][0]) < 0.04 and abs(measured[2][0]) < 0.3 * abs(measured[2][1])


def _sharp_blocks():
    """A cloud made for the test: 12 blocks of 30 dense particles of 2 to 4 pixels (at 32 px)."""
    from impostor_clouds.core.model import CloudSettings
    from impostor_clouds.core.particles import blocks_from_centers, make_prototypes
    settings = CloudSettings(particles_per_block=30, block_radius=0.5, particle_radius=0.09, density=6.0,
                             prototype_count=2, rotations_per_prototype=2, distribution="UNIFORM")
    centres = np.random.default_rng(5).uniform(-0.9, 0.9, (12, 3))
    return blocks_from_centers(settings, make_prototypes(settings), centres)


@pytest.fixture(scope="module")
def product_cases():
    """{name: (blocks, view, pixel-averaged truth (4 x 4), centre-sampled continuous)} for the
    tests' 8000-particle cloud and the sharp cloud, 32 px, orthographic."""
    from impostor_clouds.core.particles import expand_particles
    from render_inputs import SUN as OBLIQUE, cloud_blocks
    view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), orthographic(1.9, 1.9, 0.1, 100.0), 32, 32)
    cases = {}
    for name, blocks in (("test cloud", cloud_blocks()), ("sharp cloud", _sharp_blocks())):
        particles = expand_particles(blocks)
        cases[name] = (blocks, view, render_continuous(particles, [OBLIQUE], view, subpixels=4),
                       render_continuous(particles, [OBLIQUE], view))
    return cases


# Per gather mode: (least share of the aliasing removed in squares, least fall in points as a
# fraction of the share). See the measurements in the test.
_AA_BOUNDS = {"PAPER": (0.5, 1 / 3), "VOLUME": (0.4, 0.15)}


@pytest.mark.parametrize("gather_mode", sorted(_AA_BOUNDS))
def test_antialiasing_removes_the_aliasing_share_of_the_error(product_cases, gather_mode):
    """Target (issue 14): against the pixel-averaged truth, the error of the final render's default
    anti-aliasing falls by the aliasing share (the centre-sampled continuous reference's error).
    Errors add in quadrature (the renderer's own approximation is independent of the aliasing), so
    the share is compared in squares: (before^2 - after^2) / share^2."""
    from impostor_clouds.api import FINAL_ANTIALIAS
    from impostor_clouds.core.model import RenderSettings
    from impostor_clouds.gpu_shaders.renderer import CloudRenderer
    from render_inputs import SUN as OBLIQUE
    renderer = CloudRenderer()
    for name, (blocks, view, truth, centre) in product_cases.items():
        share = relative_rmse(centre, truth)
        plain = relative_rmse(renderer.render(blocks, [OBLIQUE], view,
                                              RenderSettings(gather_mode=gather_mode)).image, truth)
        smooth = relative_rmse(renderer.render(blocks, [OBLIQUE], view,
                                               RenderSettings(antialias=FINAL_ANTIALIAS,
                                                              gather_mode=gather_mode)).image, truth)
        removed = (plain ** 2 - smooth ** 2) / share ** 2
        print(f"{gather_mode} {name}: aliasing share {100 * share:.2f} %; error {100 * plain:.2f} % -> {100 * smooth:.2f} % "
              f"(fall {100 * (plain - smooth):.2f} points; squared: {100 * removed:.0f} % of the share's)")
        # Measured at 32 px, PAPER: test cloud 20.0 -> 14.3 % (share 14.6 %, 92 % removed in squares),
        # sharp cloud 33.3 -> 14.4 % (share 34.3 %, 77 %). VOLUME: test cloud 19.6 -> 16.5 % (53 %),
        # sharp cloud 29.4 -> 12.5 % (60 %). Bounds: about three quarters of the least measured.
        least_removed, least_fall = _AA_BOUNDS[gather_mode]
        assert removed > least_removed
        assert plain - smooth > least_fall * share


def test_antialiasing_keeps_its_gain_where_the_volume_grid_is_reduced():
    """From 192 px the VOLUME slice grid is at half the image's resolution (volume_pass.grid_scale_for):
    the anti-aliased frame keeps the supersampled frame's own grid there, and the aliasing share of
    the sharp cloud's error goes. Keeping the centre-sampled frame's colour grid instead (cheaper)
    removes almost none of it: the aliasing is in the colour too."""
    from impostor_clouds.core.model import RenderSettings
    from impostor_clouds.core.particles import expand_particles
    from impostor_clouds.gpu_shaders.renderer import CloudRenderer
    from render_inputs import SUN as OBLIQUE
    blocks = _sharp_blocks()
    view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), orthographic(1.9, 1.9, 0.1, 100.0), 192, 192)
    particles = expand_particles(blocks)
    # 2 x 2 sub-pixels (as many rays as 4 x 4 at 96 px): within about 4 % of converged (docs/accuracy.md).
    truth = render_continuous(particles, [OBLIQUE], view, subpixels=2)
    share = relative_rmse(render_continuous(particles, [OBLIQUE], view), truth)
    plain = relative_rmse(CloudRenderer().render(blocks, [OBLIQUE], view, RenderSettings()).image, truth)
    removed = {}
    for coarse in (False, True):
        image = CloudRenderer(antialias_colour_grid=coarse).render(blocks, [OBLIQUE], view,
                                                                   RenderSettings(antialias=2)).image
        removed[coarse] = (plain ** 2 - relative_rmse(image, truth) ** 2) / share ** 2
    print(f"192 px sharp cloud: share {100 * share:.1f} %, removed in squares {100 * removed[False]:.0f} % "
          f"(centre frame's colour grid: {100 * removed[True]:.0f} %)")
    # Measured 140 % and 2 % (share 6.4 %, bpy 5.3.1; at 96 px before the ray profiles, when the
    # grid was halved from 96 px, 151 % and 9 %); bounds: 100 %, and the second below half of the first.
    assert removed[False] > 1.0 and removed[True] < 0.5 * removed[False]


def test_a_half_pixel_shift_hardly_changes_the_antialiased_cloud(product_cases):
    """The change a half-pixel camera shift makes that the pixel-averaged truth does not (flicker)."""
    from impostor_clouds.api import FINAL_ANTIALIAS
    from impostor_clouds.core.model import RenderSettings
    from impostor_clouds.core.particles import expand_particles
    from impostor_clouds.gpu_shaders.renderer import CloudRenderer
    from render_inputs import SUN as OBLIQUE
    blocks, view, truth, _ = product_cases["sharp cloud"]
    moved = jittered_view(view, 0.5, 0.5)
    truth_change = render_continuous(expand_particles(blocks), [OBLIQUE], moved, subpixels=4) - truth
    covered = truth[..., 3] > 1e-3
    renderer = CloudRenderer()
    flicker = {}
    for n in (1, FINAL_ANTIALIAS):
        settings = RenderSettings(antialias=n)
        change = renderer.render(blocks, [OBLIQUE], moved, settings).image - \
            renderer.render(blocks, [OBLIQUE], view, settings).image
        flicker[n] = float(np.sqrt(np.mean((change - truth_change)[covered, :3] ** 2)) / np.mean(truth[covered, :3]))
    print(f"half-pixel flicker: centre-sampled {100 * flicker[1]:.1f} %, antialias {FINAL_ANTIALIAS} "
          f"{100 * flicker[FINAL_ANTIALIAS]:.1f} %")
    assert flicker[FINAL_ANTIALIAS] < 0.6 * flicker[1]


def test_render_frame_antialiases_by_default_and_the_viewport_settings_do_not(addon):
    import bpy
    from impostor_clouds import api, scene_bridge
    from scene_builders import cube_cloud_scene
    scene = cube_cloud_scene(size=32, particles_per_block=40, impostor_resolution=32)
    image, info = api.render_frame(scene, with_scene=True)
    assert image.shape == (32, 32, 4) and info["counters"]["antialias"] == api.FINAL_ANTIALIAS > 1
    assert info["scene_depth"].shape == (32, 32) and np.all(np.isfinite(image))
    assert api.render_frame(scene, antialias=1)[1]["counters"]["antialias"] == 1
    with pytest.raises(CloudError, match="antialias"):
        api.render_frame(scene, antialias=0)
    clouds = scene_bridge.cloud_objects(scene, bpy.context.view_layer)
    assert scene_bridge.render_settings(scene, clouds).antialias == 1   # what the viewport draws with


def test_jittered_frames_accumulate_to_the_supersampled_image():
    """The viewport's path (viewport_draw._Accumulation): jittered frames' running mean converges to the
    pixel-averaged image; a new key starts again."""
    from impostor_clouds.core.model import RenderSettings
    from impostor_clouds.core.supersample import jitter_offsets
    from impostor_clouds.gpu_shaders.accumulate_pass import FrameAccumulator
    from impostor_clouds.gpu_shaders.renderer import CloudRenderer
    from impostor_clouds.gpu_shaders.textures import read_texture
    from render_inputs import SUN as OBLIQUE
    offsets = jitter_offsets(64)
    assert np.all(np.abs(offsets) < 0.5) and np.allclose(offsets.mean(axis=0), 0.0, atol=0.02)
    blocks = _sharp_blocks()
    view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), orthographic(1.9, 1.9, 0.1, 100.0), 32, 32)
    renderer = CloudRenderer()
    target = renderer.render(blocks, [OBLIQUE], view, RenderSettings(antialias=4)).image
    accumulator = FrameAccumulator(samples=16)
    errors = {}
    for k in range(1, 17):
        offset = accumulator.offset("still")
        frame = renderer.render_texture(blocks, [OBLIQUE], jittered_view(view, *offset), RenderSettings()).texture
        mean = read_texture(accumulator.add(frame, "still"))
        errors[k] = relative_rmse(mean, target)
    assert accumulator.count == 16
    print("accumulated vs 4 x 4 supersampled: " + ", ".join(f"{k}: {100 * errors[k]:.1f} %" for k in (1, 2, 4, 8, 16)))
    # Measured 30.6, 29.6, 20.6, 10.2, 6.4 % at 1, 2, 4, 8, 16 frames; bound: 16 frames at 0.3 of
    # the first (measured 0.21).
    centre = renderer.render(blocks, [OBLIQUE], view, RenderSettings()).image
    assert errors[1] == pytest.approx(relative_rmse(centre, target), rel=1e-5)   # frame 1: unjittered
    assert errors[16] < 0.3 * errors[1] and errors[16] < errors[4] < errors[1]
    accumulator.add(frame, "moved")
    assert accumulator.count == 1 and accumulator.offset("moved") == tuple(offsets[0])
