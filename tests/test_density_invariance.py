"""Density means the same at every quality (issue 10): changing the light slices, the impostor or
light-map resolution, the gather (mode, anti-aliasing, camera impostor fan) or the quality preset
a new cloud starts with changes a cloud's mean alpha and mean RGB by at most a measured bound.

Two clouds (the 8000-particle test cloud and a wide, thin, forward-scattering cloud made for this
test), both particle profiles, 64 x 64 orthographic, llvmpipe. Each change is measured as the
relative change of the image's mean alpha and mean RGB from the same cloud at RenderSettings'
defaults; the bound is the worst measured over the four clouds x 1.25 + 0.005. The quality
presets are applied as Make Cloud applies them (operators/make_cloud.initial_settings: the
density scaled by 1 / particles_per_block, so a block's mass is the preset's, not its count's).
The light slices alone are also held to the cloud's error against the continuous reference, and
the GPU's light-slice lookup to core's (volume_emulation.cubic_lookup).
"""

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from impostor_clouds.core.model import CloudError, CloudSettings, RenderSettings, SunLight, View
from impostor_clouds.core.particles import blocks_from_centers, expand_particles, make_prototypes
from impostor_clouds.core.reference_continuous import render_continuous
from impostor_clouds.core.rays import camera_rays, view_depths
from impostor_clouds.core.volume_emulation import LOOKUPS
from impostor_clouds.gpu_shaders.renderer import CloudRenderer
from impostor_clouds.gpu_shaders.shadow_pass import ShadowPass, depth_texture, surface_points
from impostor_clouds.operators import make_cloud
from impostor_clouds.ui import preferences
from image_measures import relative_rmse
from render_inputs import SUN, cloud_blocks, look_at, orthographic, perspective

VIEW = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), orthographic(1.9, 1.9, 0.1, 100.0), 64, 64)
WIDE_VIEW = View(look_at((0.0, -8.0, 2.0), (0.0, 0.0, 0.0)), orthographic(2.6, 2.6, 0.1, 100.0), 64, 64)
LOW_SUN = SunLight(np.array([-0.8, 0.3, -0.35]), np.array([2.0, 2.0, 2.0]))

# Quality changes from RenderSettings() (VOLUME gather, 16 slices, impostors 64, light map 128).
CHANGES = {
    "slices 8": {"slices": 8}, "slices 32": {"slices": 32}, "slices 64": {"slices": 64},
    "impostor 32": {"impostor_resolution": 32}, "impostor 128": {"impostor_resolution": 128},
    "light 64": {"light_resolution": 64}, "light 256": {"light_resolution": 256},
    "antialias 2": {"antialias": 2}, "impostor views 2": {"impostor_views": 2},
    "PAPER gather": {"gather_mode": "PAPER"},
}
# Worst relative change of (mean alpha, mean RGB) over the four clouds, measured on bpy 4.5.17
# and 5.3.1, llvmpipe (the printed table; docs/accuracy.md "Particle profile"), with the light
# slices' monotone cubic lookup (docs/accuracy.md "Light slices and brightness"). Before it (the
# linear lookup): slices 4 / 8 / 32 / 64 0.399 / 0.154 / 0.0784 / 0.104, impostor 32 0.0091,
# 128 0.0037, light 64 0.0101, 256 0.0033, antialias 2 0.0014, PAPER gather 0.0812 (the test
# cloud's fell to 0.035, the thin cloud's rose to 0.091: its VOLUME image brightened 2 %),
# presets DRAFT 0.0729, HIGH 0.0273 (mean RGB; mean alpha unchanged).
MEASURED = {
    "slices 8": (0.0, 0.0821), "slices 32": (0.0, 0.0213), "slices 64": (0.0, 0.0238),
    "impostor 32": (0.0034, 0.0085), "impostor 128": (0.0010, 0.0034),
    "light 64": (0.0, 0.0100), "light 256": (0.0, 0.0031),
    "antialias 2": (0.0003, 0.0012), "impostor views 2": (0.0, 0.0),
    "PAPER gather": (0.0, 0.0907),
    "preset DRAFT": (0.0241, 0.0680), "preset HIGH": (0.0057, 0.0231),
}
MARGIN = 0.005


def thin_cloud_settings(**changes):
    """The cloud made for this test: wide, thin, uniform blocks, forward scattering."""
    return CloudSettings(particles_per_block=200, prototype_count=2, rotations_per_prototype=2, block_radius=0.6,
                         particle_radius=0.1, distribution="UNIFORM", density=0.8, anisotropy=0.5).with_changes(**changes)


def thin_cloud(settings):
    centres = np.random.default_rng(11).uniform(-1.0, 1.0, (60, 3)) * np.array([1.8, 1.2, 0.5])
    return blocks_from_centers(settings, make_prototypes(settings), centres)


def profiled(blocks, profile):
    return replace(blocks, prototypes=[replace(p, profile=profile) for p in blocks.prototypes])


CLOUDS = {  # name: (blocks of a profile, view, light)
    "test cloud": (lambda profile: profiled(cloud_blocks(), profile), VIEW, SUN),
    "thin cloud": (lambda profile: profiled(thin_cloud(thin_cloud_settings()), profile), WIDE_VIEW, LOW_SUN),
}


def means(image):
    return float(image[..., 3].mean()), float(image[..., :3].mean())


def relative_change(image, base):
    (alpha, rgb), (alpha0, rgb0) = means(image), means(base)
    return abs(alpha / alpha0 - 1.0), abs(rgb / rgb0 - 1.0)


def preset_settings(name, base, monkeypatch):
    """``base`` (a cloud of density 2.0 x f at 200 particles per block) with what Make Cloud
    gives a 2-unit cube at quality preset ``name``: its particles per block, impostor resolution
    and density (2.0 at BALANCED, 400 / particles per block), times f."""
    monkeypatch.setattr(preferences, "addon_preferences", lambda context=None: SimpleNamespace(quality=name))
    settings = make_cloud.initial_settings(SimpleNamespace(dimensions=(2.0, 2.0, 2.0), particle_systems=[]), None)
    return base.with_changes(particles_per_block=settings["particles_per_block"],
                             impostor_resolution=settings["impostor_resolution"],
                             density=base.density / 2.0 * settings["density"])


TEST_CLOUD_SETTINGS = CloudSettings(particles_per_block=200, prototype_count=2, rotations_per_prototype=2)
PRESET_CLOUDS = {  # name: (settings, blocks of settings, view, light)
    "test cloud": (TEST_CLOUD_SETTINGS, lambda s: blocks_from_centers(
        s, make_prototypes(s), np.random.default_rng(3).normal(0.0, 0.6, (40, 3))), VIEW, SUN),
    "thin cloud": (thin_cloud_settings(), thin_cloud, WIDE_VIEW, LOW_SUN),
}


@pytest.mark.slow   # about 60 frames at 64 x 64 on llvmpipe
@pytest.mark.parametrize("profile", ["CONSTANT", "SMOOTH"])
def test_quality_settings_keep_the_mean_alpha_and_colour(profile):
    renderer = CloudRenderer()
    worst = {}
    for cloud, (make, view, light) in CLOUDS.items():
        blocks = make(profile)
        base = renderer.render(blocks, [light], view, RenderSettings()).image
        assert means(base)[0] > 0.1
        for name, change in CHANGES.items():
            image = renderer.render(blocks, [light], view, RenderSettings(**change)).image
            change_alpha, change_rgb = relative_change(image, base)
            print(f"{profile} {cloud} {name}: mean alpha {change_alpha:.4f}, mean RGB {change_rgb:.4f}")
            worst[name] = np.maximum(worst.get(name, (0.0, 0.0)), (change_alpha, change_rgb))
    for name, (change_alpha, change_rgb) in worst.items():
        bound_alpha, bound_rgb = (m * 1.25 + MARGIN for m in MEASURED[name])
        assert change_alpha < bound_alpha and change_rgb < bound_rgb, name


@pytest.mark.parametrize("profile", ["CONSTANT", "SMOOTH"])
def test_quality_presets_keep_the_mean_alpha_and_colour(profile, monkeypatch):
    """DRAFT and HIGH against BALANCED: other particle counts (each denser or thinner, the same
    block mass) and impostor resolutions."""
    renderer = CloudRenderer()
    worst = {}
    for cloud, (base, make, view, light) in PRESET_CLOUDS.items():
        images = {}
        for name in ("DRAFT", "BALANCED", "HIGH"):
            settings = preset_settings(name, base, monkeypatch).with_changes(particle_profile=profile)
            images[name] = renderer.render(make(settings), [light], view,
                                           RenderSettings(impostor_resolution=settings.impostor_resolution)).image
        assert means(images["BALANCED"])[0] > 0.1
        for name in ("DRAFT", "HIGH"):
            change = relative_change(images[name], images["BALANCED"])
            print(f"{profile} {cloud} preset {name}: mean alpha {change[0]:.4f}, mean RGB {change[1]:.4f}")
            worst[name] = np.maximum(worst.get(name, (0.0, 0.0)), change)
    for name, (change_alpha, change_rgb) in worst.items():
        bound_alpha, bound_rgb = (m * 1.25 + MARGIN for m in MEASURED[f"preset {name}"])
        assert change_alpha < bound_alpha and change_rgb < bound_rgb, name


# The light slices alone (CONSTANT, RenderSettings' 16 slices as the base), relative change of the
# mean RGB, measured as above; the cloud's error against render_continuous at 16 slices (the
# error bound the issue compares with): test cloud 0.106, thin cloud 0.050. 4 slices, measured
# 0.276 / 0.084, are no longer offered (core/model.py MIN_LIGHT_SLICES).
SLICE_CHANGES = {8: (0.081, 0.011), 32: (0.019, 0.0004), 64: (0.021, 0.0003)}


def test_light_slices_keep_the_brightness_within_the_error_bound():
    """From 16 light slices, every count offered (8 to 64) changes the mean RGB by less than the
    cloud's error against the continuous reference at 16 (the issue: "no more than the error
    bounds"); 4, which did not (test cloud 0.276 against 0.106), are refused. Before the monotone
    cubic lookup the changes were 0.397 / 0.152 / 0.075 / 0.098 (test cloud) against an error
    of 0.179 at 16, so 8 slices failed; see docs/accuracy.md "Light slices and brightness"."""
    renderer = CloudRenderer(reuse=False)
    for index, (cloud, (make, view, light)) in enumerate(CLOUDS.items()):
        blocks = make("CONSTANT")
        base = renderer.render(blocks, [light], view, RenderSettings()).image
        bound = relative_rmse(base, render_continuous(expand_particles(blocks), [light], view))
        for slices, measured in SLICE_CHANGES.items():
            image = renderer.render(blocks, [light], view, RenderSettings(slices=slices)).image
            change = relative_change(image, base)[1]
            print(f"{cloud}, {slices} slices: mean RGB change {change:.4f}; error at 16 against continuous {bound:.4f}")
            assert change < measured[index] * 1.25 + MARGIN, (cloud, slices)
            assert change < bound, (cloud, slices)
    with pytest.raises(CloudError, match="slices is 4: set a whole number from 8 to 64"):
        renderer.render(blocks, [light], view, RenderSettings(slices=4))


def test_the_cubic_lookup_stays_between_its_boundaries_and_keeps_a_uniform_medium_linear():
    """The monotone cubic (volume_emulation.cubic_lookup, the GPU's slice_curve): through both
    enclosing boundaries, never outside them, non-decreasing across the slice; exact (linear) in a
    uniform medium; flat at the start of the slice where the light enters the medium (nothing in
    front), so there it stays below the linear lookup that darkened the lit side."""
    rng = np.random.default_rng(5)
    steps = rng.exponential(1.0, (4, 2000)) * (rng.random((4, 2000)) > 0.3)
    before, lo, hi, after = np.cumsum(steps, axis=0)
    f = np.linspace(0.0, 1.0, 41)[:, None]
    curve = LOOKUPS["CUBIC"](before, lo, hi, after, f)
    assert np.allclose(curve[0], lo) and np.allclose(curve[-1], hi)
    assert np.all(curve >= lo - 1e-12) and np.all(curve <= hi + 1e-12)
    assert np.all(np.diff(curve, axis=0) >= -1e-12)
    uniform = LOOKUPS["CUBIC"](1.0, 2.0, 3.0, 4.0, f)
    assert np.allclose(uniform, 2.0 + f)
    entry = LOOKUPS["CUBIC"](0.0, 0.0, 2.0, 5.0, f)
    assert entry[1] < 0.01 * 2.0 and np.all(entry[1:-1] < 2.0 * f[1:-1])


def _bilinear(texels, uv):
    """``texels`` (..., L, L) sampled at ``uv`` (P, 2) as the GPU samples a light map: texel
    centres, clamped to the edge ones (atlas.glsl atlas_coord)."""
    size = texels.shape[-1]
    coord = np.clip(uv * size, 0.5, size - 0.5) - 0.5
    x0 = np.minimum(np.floor(coord).astype(int), size - 2)
    f = coord - x0
    at = lambda dy, dx: texels[..., x0[:, 1] + dy, x0[:, 0] + dx]   # noqa: E731  (row v, column u)
    return ((at(0, 0) * (1 - f[:, 0]) + at(0, 1) * f[:, 0]) * (1 - f[:, 1])
            + (at(1, 0) * (1 - f[:, 0]) + at(1, 1) * f[:, 0]) * f[:, 1])


def slices_lookup_on_cpu(light_slices, light_map, points, lookup):
    """The optical depth at world ``points`` (P, 3) (in the light slices' translated world) read
    from the read-back slices of ``light_map`` by volume_emulation.LOOKUPS[lookup], as
    light_slices.glsl reads them: each boundary bilinear at the point's light-map coordinate."""
    local = points @ np.asarray(light_map.frame).T
    u0, v0, size = light_map.window
    (z0, z1), count = light_map.depth_range, light_slices.slices
    uv = (local[:, :2] - np.array([u0, v0])) / size
    kf = np.clip((local[:, 2] - z0) / (z1 - z0) * count, 0.0, count)
    k_lo = np.minimum(np.floor(kf), count - 1).astype(int)
    boundaries = np.concatenate([np.zeros((1, len(points))), _bilinear(light_slices.read(0), uv)])
    knots = [boundaries[np.clip(k_lo + i, 0, count), np.arange(len(points))] for i in (-1, 0, 1, 2)]
    return LOOKUPS[lookup](*knots, kf - k_lo, k_lo == 0, k_lo == count - 1)


def test_the_gpu_reads_the_light_slices_by_the_monotone_cubic():
    """One lookup everywhere (light_slices.glsl slice_lookup): the shadow pass's transmittance on
    a plane through the cloud is exp(-od) of core's monotone cubic (volume_emulation.cubic_lookup)
    of the same read-back slices, and measurably not the linear lookup it replaced.
    Measured (bpy 4.5.17 and 5.3.1, llvmpipe, 64 x 64, 8 slices): mean |difference| over the
    plane's pixels in the light map 1.8e-6, largest 8.8e-5, against 6.7e-3 and 0.30 from linear."""
    renderer = CloudRenderer()
    view = View(look_at((0.0, -6.0, 3.0), (0.0, 0.0, -1.0)), perspective(0.9, 1.0, 0.1, 100.0), 64, 64)
    renderer.render(cloud_blocks(), [SUN], view, RenderSettings(slices=8))
    light_slices, origin = renderer.frame_light_slices()
    origins, directions = camera_rays(view)
    t = (-0.3 - origins[..., 2]) / directions[..., 2]
    depth = view_depths(origins + t[..., None] * directions, view).astype(np.float32)
    depth[t < 0] = np.inf
    transmittance = ShadowPass().render(depth_texture(depth), view, light_slices, origin)[0]
    points, seen = surface_points(depth, view)
    light_map = light_slices.maps[0]
    local_uv = ((points - origin) @ np.asarray(light_map.frame).T)[:, :2] - np.array(light_map.window[:2])
    inside = np.all((local_uv >= 0.0) & (local_uv <= light_map.window[2]), axis=1)
    errors = {}
    for lookup in ("CUBIC", "LINEAR"):
        expected = np.exp(-slices_lookup_on_cpu(light_slices, light_map, points[inside] - origin, lookup))
        errors[lookup] = np.abs(transmittance[seen][inside] - expected)
        print(f"{lookup}: mean |difference| {errors[lookup].mean():.2e}, largest {errors[lookup].max():.2e}")
    assert inside.sum() > 1000 and np.mean(transmittance[seen][inside] < 0.5) > 0.1   # the plane is in shadow
    assert errors["CUBIC"].mean() < 1e-4 and errors["CUBIC"].max() < 1e-2
    assert errors["LINEAR"].mean() > 30.0 * errors["CUBIC"].mean() + 1e-3
