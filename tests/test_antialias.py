"""Pixel-averaged references and the anti-aliased renderer (issue 14, docs/accuracy.md "Aliasing").

Cycles averages each pixel over its area; constant-density particles have sharp edges, so an image
sampled at pixel centres aliases against it. Bounds are measured values with the margin stated.
"""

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
