"""Density means the same at every quality (issue 10): changing the light slices, the impostor or
light-map resolution, the gather (mode, anti-aliasing, camera impostor fan) or the quality preset
a new cloud starts with changes a cloud's mean alpha and mean RGB by at most a measured bound.

Two clouds (the 8000-particle test cloud and a wide, thin, forward-scattering cloud made for this
test), both particle profiles, 64 x 64 orthographic, llvmpipe. Each change is measured as the
relative change of the image's mean alpha and mean RGB from the same cloud at RenderSettings'
defaults; the bound is the worst measured over the four clouds x 1.25 + 0.005. The quality
presets are applied as Make Cloud applies them (operators/make_cloud.initial_settings: the
density scaled by 1 / particles_per_block, so a block's mass is the preset's, not its count's).
"""

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from impostor_clouds.core.model import CloudSettings, RenderSettings, SunLight, View
from impostor_clouds.core.particles import blocks_from_centers, make_prototypes
from impostor_clouds.gpu_shaders.renderer import CloudRenderer
from impostor_clouds.operators import make_cloud
from impostor_clouds.ui import preferences
from render_inputs import SUN, cloud_blocks, look_at, orthographic

VIEW = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), orthographic(1.9, 1.9, 0.1, 100.0), 64, 64)
WIDE_VIEW = View(look_at((0.0, -8.0, 2.0), (0.0, 0.0, 0.0)), orthographic(2.6, 2.6, 0.1, 100.0), 64, 64)
LOW_SUN = SunLight(np.array([-0.8, 0.3, -0.35]), np.array([2.0, 2.0, 2.0]))

# Quality changes from RenderSettings() (VOLUME gather, 16 slices, impostors 64, light map 128).
CHANGES = {
    "slices 4": {"slices": 4}, "slices 8": {"slices": 8}, "slices 32": {"slices": 32}, "slices 64": {"slices": 64},
    "impostor 32": {"impostor_resolution": 32}, "impostor 128": {"impostor_resolution": 128},
    "light 64": {"light_resolution": 64}, "light 256": {"light_resolution": 256},
    "antialias 2": {"antialias": 2}, "impostor views 2": {"impostor_views": 2},
    "PAPER gather": {"gather_mode": "PAPER"},
}
# Worst relative change of (mean alpha, mean RGB) over the four clouds, measured on bpy 4.5.17
# and 5.3.1, llvmpipe (the printed table; docs/accuracy.md "Particle profile").
MEASURED = {
    "slices 4": (0.0, 0.399), "slices 8": (0.0, 0.154), "slices 32": (0.0, 0.0784), "slices 64": (0.0, 0.104),
    "impostor 32": (0.0034, 0.0091), "impostor 128": (0.0010, 0.0037),
    "light 64": (0.0, 0.0101), "light 256": (0.0, 0.0033),
    "antialias 2": (0.0003, 0.0014), "impostor views 2": (0.0, 0.0),
    "PAPER gather": (0.0, 0.0812),
    "preset DRAFT": (0.0241, 0.0729), "preset HIGH": (0.0057, 0.0273),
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
