"""Accuracy of the hierarchical (block) path against the CPU references (docs/accuracy.md).

The bounds are the measured errors (llvmpipe, 64x64) with a margin; each test fails for the
approximation it names (the pre-fix uniform-density block was 2.1 to 2.3 times too bright in
test_a_blocks_own_shadow_follows_its_particles and 0.38 from the continuous reference on the
orthographic cloud).
"""

from dataclasses import replace

import numpy as np
import pytest

from impostor_clouds.core.model import BlockSet, Prototype, RenderSettings, SunLight, View
from impostor_clouds.core.particles import expand_particles
from impostor_clouds.core.reference_continuous import render_continuous
from impostor_clouds.core.reference_discrete import render_discrete
from impostor_clouds.gpu_shaders.renderer import CloudRenderer
from image_measures import relative_rmse
from render_inputs import SUN, cloud_blocks, look_at, orthographic, perspective, view_of


def alpha_error(image, reference):
    covered = reference[..., 3] > 1e-3
    return float(np.sqrt(np.mean((image[covered, 3] - reference[covered, 3]) ** 2)) / np.mean(reference[covered, 3]))


@pytest.fixture(scope="module")
def ortho_cloud():
    """The cloud through an orthographic camera (no impostor parallax) and its references."""
    blocks = cloud_blocks()
    view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), orthographic(1.9, 1.9, 0.1, 100.0), 64, 64)
    particles = expand_particles(blocks)
    return (blocks, view, render_discrete(particles, [SUN], view), render_continuous(particles, [SUN], view),
            render_discrete(particles, [SUN], view, self_shadowing=True))


# GPU / continuous over each particle's disc (thin shadowed one, dense lit one), measured on bpy
# 4.5.17 and 5.3.1, llvmpipe; bounds: measured +- 0.03.
_OWN_SHADOW_RATIOS = {"PAPER": (0.873, 0.974), "VOLUME": (1.096, 1.029)}


@pytest.mark.parametrize("gather_mode", sorted(_OWN_SHADOW_RATIOS))
def test_a_blocks_own_shadow_follows_its_particles(gather_mode):
    """One block of a dense particle on the light's side of a thin one: the thin one is lit through
    the dense one (its depth slices), not through a uniform ramp over the block's depth."""
    light = SunLight(np.array([1.0, 0.0, 0.0]), np.array([2.0, 2.0, 2.0]))
    prototype = Prototype(np.array([[-0.5, 0.0, 0.0], [0.5, 0.0, 0.0]]), np.array([0.35, 0.35]), np.array([4.0, 0.5]))
    blocks = BlockSet([prototype], np.zeros((1, 3)), np.ones(1), np.zeros(1, dtype=np.int64), np.ones(1),
                      np.full((1, 3), 0.9), np.zeros(1))
    view = view_of("ORTHO", eye=(0.0, -5.0, 0.0), half_height=1.0)
    reference = render_continuous(expand_particles(blocks), [light], view)
    image = CloudRenderer().render(blocks, [light], view, RenderSettings(slices=16, self_shadowing=False,
                                                                         gather_mode=gather_mode)).image
    x, z = np.meshgrid((np.arange(64) + 0.5) / 32 - 1.0, (np.arange(64) + 0.5) / 32 - 1.0)
    for centre, measured in zip((0.5, -0.5), _OWN_SHADOW_RATIOS[gather_mode]):
        lo, hi = measured - 0.03, measured + 0.03
        disc = (x - centre) ** 2 + z ** 2 < 0.25 ** 2
        ratio = image[disc, 0].mean() / reference[disc, 0].mean()
        # Measured 0.87 (shadowed, thin) and 0.97 (lit, dense); the uniform ramp gave 2.1 and 2.3.
        print(f"{gather_mode} particle at x = {centre}: GPU / continuous {ratio:.3f}")
        assert lo < ratio < hi


# Per gather mode, measured on bpy 5.3.1, llvmpipe: the 16-slice error against the continuous and
# the discrete reference, and alpha at impostor resolution 64 (with the linear light-slice lookup,
# before the cubic: PAPER 0.161 / 0.242, VOLUME 0.179 / 0.253).
_ORTHO_MEASURED = {"PAPER": {"continuous": 0.145, "discrete": 0.242, "alpha": 0.0099},
                   "VOLUME": {"continuous": 0.106, "discrete": 0.225, "alpha": 0.0099}}


@pytest.mark.parametrize("gather_mode", sorted(_ORTHO_MEASURED))
def test_orthographic_cloud_error_and_convergence(ortho_cloud, gather_mode):
    blocks, view, discrete, continuous, _ = ortho_cloud
    measured = _ORTHO_MEASURED[gather_mode]
    renderer = CloudRenderer()
    colour, alpha = {}, {}
    for slices in (8, 16, 32):
        image = renderer.render(blocks, [SUN], view, RenderSettings(slices=slices, self_shadowing=False,
                                                                    gather_mode=gather_mode)).image
        colour[slices] = (relative_rmse(image, discrete), relative_rmse(image, continuous))
        print(f"{gather_mode} ortho {slices} slices: discrete {colour[slices][0]:.3f} "
              f"continuous {colour[slices][1]:.3f}")
    # At 8 / 16 / 32 slices PAPER measured 0.262 / 0.194, 0.242 / 0.145, 0.238 / 0.130 and VOLUME
    # 0.294 / 0.242, 0.225 / 0.106, 0.230 / 0.086 (discrete / continuous, bpy 5.3.1; the discrete
    # error no longer falls from 16 to 32). Before MIN_LIGHT_SLICES, 4 slices: PAPER 0.403 / 0.383
    # (0.487 / 0.478, 0.286 / 0.242,
    # 0.242 / 0.161 with the linear lookup; 0.425 / 0.381 at 16 before the depth-sliced
    # impostors); the references differ by 0.23.
    assert colour[8][1] > colour[16][1] > colour[32][1]
    assert colour[8][0] > colour[16][0]
    # Bound: measured + 0.01.
    assert colour[16][1] < measured["continuous"] + 0.01 and colour[16][0] < measured["discrete"] + 0.01
    for resolution in (16, 32, 64, 128):
        image = renderer.render(blocks, [SUN], view, RenderSettings(impostor_resolution=resolution,
                                                                    self_shadowing=False,
                                                                    gather_mode=gather_mode)).image
        colour[resolution] = relative_rmse(image, continuous)
        alpha[resolution] = alpha_error(image, continuous)
        print(f"{gather_mode} ortho impostors {resolution}: continuous {colour[resolution]:.3f} "
              f"alpha {alpha[resolution]:.4f}")
    # PAPER measured alpha 0.039, 0.018, 0.0099, 0.0047 (edge texels); colour 0.179, 0.151, 0.145, 0.145.
    assert alpha[16] > alpha[32] > alpha[64] > alpha[128]
    assert alpha[64] < measured["alpha"] * 1.1   # measured + 10 %
    assert colour[16] > colour[64] + 0.015


def test_light_map_resolution_converges(ortho_cloud):
    blocks, view, _, continuous, _ = ortho_cloud
    renderer = CloudRenderer()
    errors = {}
    for resolution in (32, 64, 128):
        image = renderer.render(blocks, [SUN], view, RenderSettings(light_resolution=resolution,
                                                                    self_shadowing=False)).image
        errors[resolution] = relative_rmse(image, continuous)
        print(f"ortho light map {resolution}: continuous {errors[resolution]:.3f}")
    # Measured 0.211, 0.169, 0.161 (0.159 at 256): 128 texels over this cloud are a quarter of a
    # particle radius, where the light map stops mattering.
    assert errors[32] > errors[64] > errors[128]


def test_self_shadowing_is_compared_like_with_like(ortho_cloud):
    blocks, view, discrete, continuous, discrete_shadowed = ortho_cloud
    renderer = CloudRenderer()
    # The switch belongs to the paper's gather (the VOLUME gather integrates the medium itself).
    on = renderer.render(blocks, [SUN], view, RenderSettings(self_shadowing=True, gather_mode="PAPER")).image
    off = renderer.render(blocks, [SUN], view, RenderSettings(self_shadowing=False, gather_mode="PAPER")).image
    errors = {"on/on": relative_rmse(on, discrete_shadowed), "off/off": relative_rmse(off, discrete),
              "off/on": relative_rmse(off, discrete_shadowed)}
    print("self-shadowing GPU/discrete:", {k: round(v, 3) for k, v in errors.items()})
    # Measured 0.241, 0.242 and 0.337: with the switch the same on both sides the error is the same.
    assert abs(errors["on/on"] - errors["off/off"]) < 0.001 + 0.01   # measured + 0.01
    assert errors["off/on"] > errors["on/on"] + 0.05


def _parallax_case():
    blocks = cloud_blocks()
    view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), perspective(0.6, 1.0, 0.1, 100.0), 64, 64)
    particles = expand_particles(blocks)
    return blocks, view, render_discrete(particles, [SUN], view), render_continuous(particles, [SUN], view)


def _parallax_errors(images, discrete, continuous):
    return {name: (relative_rmse(image, discrete), relative_rmse(image, continuous), alpha_error(image, continuous))
            for name, image in images.items()}


@pytest.mark.slow   # 9 s measured: both references of 8000 particles
def test_camera_impostor_fan_removes_parallax():
    """The PAPER gather reads one impostor texel per block and ray: a fan of camera impostor
    directions (each block gathered with the nearest) takes most of the perspective parallax."""
    blocks, view, discrete, continuous = _parallax_case()
    settings = RenderSettings(slices=16, self_shadowing=False, gather_mode="PAPER")
    images = {grid: CloudRenderer(reuse=False).render(blocks, [SUN], view, replace(settings, impostor_views=grid)).image
              for grid in (1, 3)}
    errors = _parallax_errors(images, discrete, continuous)
    print("PAPER, perspective, camera directions 1 and 3x3 (discrete, continuous, alpha):", errors)
    # Measured 0.312 / 0.270 / 0.066 with one direction, 0.248 / 0.200 / 0.037 with 3 x 3 (bpy
    # 4.5.17 and 5.3.1, llvmpipe). Bound: measured + 0.01.
    assert errors[1][1] < 0.270 + 0.01 and errors[1][0] < 0.312 + 0.01
    assert errors[3][1] < errors[1][1] - 0.04 and errors[3][0] < errors[1][0] - 0.03
    assert errors[3][2] < 0.75 * errors[1][2]


@pytest.mark.slow   # 9 s measured: both references of 8000 particles
def test_ray_profiles_remove_parallax():
    """The VOLUME injection follows each ray through the block's impostor (RAY_PARTS profiles,
    volume_pass.frag.glsl RayProfile): the parallax that one texel per ray leaves, and that the fan
    reduced, is gone, and a fan adds almost nothing."""
    from impostor_clouds.gpu_shaders.volume_pass import VolumePass
    blocks, view, discrete, continuous = _parallax_case()
    settings = RenderSettings(slices=16, self_shadowing=False)
    images = {}
    for name, parts, grid in (("one texel", 1, 1), ("one texel, fan 3", 1, 3), ("ray", 8, 1), ("ray, fan 3", 8, 3)):
        renderer = CloudRenderer(reuse=False)
        renderer.volume_pass = VolumePass(ray_parts=parts)
        images[name] = renderer.render(blocks, [SUN], view, replace(settings, impostor_views=grid)).image
    errors = _parallax_errors(images, discrete, continuous)
    print("VOLUME, perspective (discrete, continuous, alpha):", errors)
    # Measured (continuous, alpha; bpy 5.3.1, llvmpipe): one texel 0.271 / 0.066, one texel with the
    # 3 x 3 fan 0.215 / 0.037, ray profiles 0.176 / 0.0165, with the fan 0.174 / 0.011. Bounds:
    # measured + 0.01 (alpha + 0.005).
    assert errors["one texel"][1] < 0.271 + 0.01
    assert errors["one texel, fan 3"][1] < errors["one texel"][1] - 0.04
    assert errors["ray"][1] < 0.176 + 0.01 and errors["ray"][1] < errors["one texel"][1] - 0.08
    assert errors["ray"][2] < 0.0165 + 0.005
    assert abs(errors["ray, fan 3"][1] - errors["ray"][1]) < 0.002 + 0.01
