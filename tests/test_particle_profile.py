"""The SMOOTH particle profile (density SMOOTH_PEAK tau (1 - d^2/r^2), core/optics.py) in every
place that integrates a particle: closed forms against quadrature, the impostor pass (llvmpipe)
against numpy and the CPU reference, a smooth cloud against the continuous reference, the
voxeliser's mass, and the setting's cache behaviour (docs/accuracy.md "Particle profile")."""

from dataclasses import replace

import numpy as np
import pytest

from impostor_clouds.core.model import CloudError, CloudSettings, RenderSettings, View
from impostor_clouds.core.optics import (SMOOTH_PEAK, LightDepthGrid, chord_optical_depth, interval_optical_depth,
                                         partial_optical_depth, self_shadow_factor, smooth_self_shadow_factor)
from impostor_clouds.core.particles import expand_particles, make_prototypes, single_particle_blocks
from impostor_clouds.core.reference_continuous import render_continuous
from impostor_clouds.core.reference_discrete import render_discrete
from impostor_clouds.core.reuse import prototypes_key
from impostor_clouds.core.volume_emulation import render_volume_emulated, slice_bounds
from impostor_clouds.core.voxelize import voxelise
from impostor_clouds.gpu_shaders.impostor_pass import DEPTH_SLICES, ImpostorPass
from impostor_clouds.gpu_shaders.renderer import CloudRenderer
from image_measures import interior, relative_rmse
from render_inputs import SUN, cloud_blocks, look_at, orthographic, view_of

NODES, WEIGHTS = np.polynomial.legendre.leggauss(64)


def smooth_density(tau, radius, distance):
    return SMOOTH_PEAK * tau * np.maximum(1.0 - (distance / radius) ** 2, 0.0)


def line_integral(tau, radius, q, t_lo, t_hi):
    """Gauss-Legendre (64 nodes) of the smooth density along a line at impact parameter q."""
    t = 0.5 * (t_lo + t_hi) + 0.5 * (t_hi - t_lo) * NODES
    return 0.5 * (t_hi - t_lo) * np.sum(WEIGHTS * smooth_density(tau, radius, np.hypot(q, t)))


def smooth_blocks(blocks):
    return replace(blocks, prototypes=[replace(p, profile="SMOOTH") for p in blocks.prototypes])


def test_smooth_chord_and_partial_against_quadrature():
    rng = np.random.default_rng(1)
    for tau, radius, q in zip(rng.uniform(0.1, 8.0, 20), rng.uniform(0.05, 3.0, 20), rng.uniform(0.0, 0.99, 20)):
        q *= radius
        half = np.sqrt(radius ** 2 - q ** 2)
        exact = line_integral(tau, radius, q, -half, half)
        assert abs(chord_optical_depth(tau, radius, half, True) - exact) <= 1e-6 * max(exact, 1e-3)
        for depth in rng.uniform(0.0, 2.0 * half, 5):
            exact = line_integral(tau, radius, q, -half, depth - half)
            assert abs(partial_optical_depth(tau, radius, half, depth, True) - exact) <= 1e-6 * max(exact, 1e-3)
        lo, hi = np.sort(rng.uniform(-half, half, 2))
        exact = line_integral(tau, radius, q, lo, hi)
        assert abs(interval_optical_depth(tau, radius, half, 0.0, lo, hi, True) - exact) <= 1e-6 * max(exact, 1e-3)
    # Clipped to the chord: nothing before the entry, the whole chord after the exit.
    assert partial_optical_depth(2.0, 1.0, 0.6, -0.3, True) == 0.0
    assert np.isclose(partial_optical_depth(2.0, 1.0, 0.6, 5.0, True), chord_optical_depth(2.0, 1.0, 0.6, True))
    # The same mass as the constant sphere (tau is the mean density): the disc integral of the chords.
    q = np.linspace(0.0, 1.0, 200001)[:-1] + 0.5 / 200000
    half = np.sqrt(1.0 - q ** 2)
    for smooth in (False, True):
        mass = np.sum(chord_optical_depth(3.0, 1.0, half, smooth) * 2.0 * np.pi * q) / 200000
        assert abs(mass - 3.0 * 4.0 / 3.0 * np.pi) < 1e-6 * mass


def test_light_depth_grid_integrates_the_smooth_profile():
    rng = np.random.default_rng(4)
    centres = rng.normal(0.0, 0.5, (60, 3))
    radii = rng.uniform(0.1, 0.3, 60)
    taus = rng.uniform(0.5, 3.0, 60)
    smooth = rng.uniform(size=60) < 0.5
    direction = np.array([0.3, -0.2, -1.0]) / np.linalg.norm([0.3, -0.2, -1.0])
    points = rng.normal(0.0, 0.5, (40, 3))
    got = LightDepthGrid(centres, radii, taus, direction, smooth).optical_depth(points)
    # Brute force: march toward the light (-direction) through the summed profile.
    steps = np.linspace(0.0, 4.0, 40001)[:-1] + 0.5e-4
    for point, value in zip(points, got):
        samples = point[None, :] - steps[:, None] * direction
        distance = np.linalg.norm(samples[:, None, :] - centres[None], axis=-1)
        density = np.where(smooth, smooth_density(taus, radii, distance), np.where(distance < radii, taus, 0.0))
        assert abs(density.sum(axis=1).sum() * 1e-4 - value) < 2e-3 * max(value, 1.0)


def test_smooth_impostor_matches_numpy_chords():
    prototype = replace(make_prototypes(CloudSettings(particles_per_block=30, prototype_count=1,
                                                      rotations_per_prototype=1))[0], profile="SMOOTH")
    impostors = ImpostorPass().render([prototype], [(0.3, 0.2, -1.0)], 48)
    u, v, d = (prototype.rotation.T @ impostors.frames[0, 0].T).T
    extent = prototype.extent
    centres = extent * (-1.0 + (2.0 * np.arange(48) + 1.0) / 48)
    tu, tv = np.meshgrid(centres, centres)
    p = prototype.positions
    half = np.sqrt(np.maximum(prototype.radii ** 2 - (tu[..., None] - p @ u) ** 2 - (tv[..., None] - p @ v) ** 2, 0.0))
    od = chord_optical_depth(prototype.densities, prototype.radii, half, True).sum(axis=-1)
    depths = extent * (-1.0 + 2.0 * np.arange(1, DEPTH_SLICES + 1) / DEPTH_SLICES)
    slices = partial_optical_depth(prototype.densities, prototype.radii, half,
                                   depths[:, None, None, None] - (p @ d - half), True).sum(axis=-1)
    scale = max(1.0, od.max())
    assert np.max(np.abs(impostors.read(0, 0)[..., 0] - od)) < 1e-5 * scale
    assert np.max(np.abs(impostors.read_slices(0, 0) - np.moveaxis(slices, 0, -1))) < 1e-4 * scale
    # A smooth impostor is another impostor: the key tells the profiles apart.
    assert prototypes_key([prototype]) != prototypes_key([replace(prototype, profile="CONSTANT")])


@pytest.mark.parametrize("kind", ["PERSP", "ORTHO"])
def test_one_smooth_particle_matches_the_discrete_reference(kind):
    blocks = single_particle_blocks([[0.1, 0.0, 0.05]], [0.6], [1.5], (0.9, 0.8, 0.7), 0.3, smooth="SMOOTH")
    assert blocks.prototypes[blocks.prototype_ids[0]].profile == "SMOOTH"
    view = view_of(kind)
    result = CloudRenderer().render(blocks, [SUN], view, RenderSettings(slices=16, impostor_resolution=128,
                                                                        gather_mode="PAPER"))
    reference = render_discrete(expand_particles(blocks), [SUN], view)
    constant = render_discrete(expand_particles(single_particle_blocks([[0.1, 0.0, 0.05]], [0.6], [1.5],
                                                                       (0.9, 0.8, 0.7), 0.3)), [SUN], view)
    inner = interior(reference[..., 3])
    assert inner.sum() > 300
    # The profile shows: the smooth particle is more opaque at its centre, clearer at its rim.
    assert np.abs(reference[..., 3] - constant[..., 3]).max() > 0.1
    error = np.abs(result.image - reference)[inner]
    print(kind, "one smooth particle: max abs error off the silhouette per channel", error.max(axis=0))
    assert np.all(error.max(axis=0) < 1e-3)


def test_continuous_reference_of_one_smooth_particle_against_a_fine_integral():
    """Alpha and colour of one smooth particle lit through itself, against a brute-force march."""
    blocks = single_particle_blocks([[0.0, 0.0, 0.0]], [0.5], [3.0], (0.9, 0.9, 0.9), 0.0, smooth="SMOOTH")
    particles = expand_particles(blocks)
    view = view_of("ORTHO", size=16, eye=(0.0, -5.0, 0.0), half_height=0.6)
    image = render_continuous(particles, [SUN], view, samples_per_segment=8)
    grid = LightDepthGrid(particles["positions"], particles["radii"], particles["densities"], SUN.direction,
                          particles["smooth"])
    from impostor_clouds.core.rays import camera_rays
    origins, directions = camera_rays(view)
    for y, x in ((8, 8), (5, 9), (10, 4)):
        o, d = origins[y, x], directions[y, x]
        t = np.linspace(4.0, 6.0, 20001)[:-1] + 0.5e-4
        points = o + t[:, None] * d
        sigma = smooth_density(3.0, 0.5, np.linalg.norm(points, axis=1))
        view_od = np.cumsum(sigma) * 1e-4 - 0.5e-4 * sigma
        light = np.exp(-grid.optical_depth(points))
        colour = np.sum(sigma * 0.9 * (1.0 / (4.0 * np.pi)) * SUN.radiance[0] * light * np.exp(-view_od)) * 1e-4
        alpha = -np.expm1(-sigma.sum() * 1e-4)
        assert abs(image[y, x, 3] - alpha) < 1e-4
        assert abs(image[y, x, 0] - colour) < 2e-3 * max(colour, 1e-3)


@pytest.fixture(scope="module")
def ortho_smooth_cloud():
    blocks = smooth_blocks(cloud_blocks())
    view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), orthographic(1.9, 1.9, 0.1, 100.0), 64, 64)
    return blocks, view, render_continuous(expand_particles(blocks), [SUN], view)


# tests/test_accuracy.py's constant-particle cloud, 16 slices, against the continuous reference
# (bpy 5.3.1, llvmpipe): PAPER 0.145, VOLUME 0.106 (0.161 and 0.179 with the linear light-slice
# lookup). The smooth cloud measured PAPER 0.177, VOLUME 0.142 (0.192 and 0.210 with the linear
# lookup; docs/accuracy.md "Particle profile"); bound: measured + 0.01.
_SMOOTH_MEASURED = {"PAPER": 0.177, "VOLUME": 0.142}


@pytest.mark.parametrize("gather_mode", sorted(_SMOOTH_MEASURED))
def test_smooth_cloud_against_the_continuous_reference(ortho_smooth_cloud, gather_mode):
    blocks, view, continuous = ortho_smooth_cloud
    image = CloudRenderer().render(blocks, [SUN], view, RenderSettings(slices=16, gather_mode=gather_mode)).image
    error = relative_rmse(image, continuous)
    covered = continuous[..., 3] > 1e-3
    alpha = np.sqrt(np.mean((image[covered, 3] - continuous[covered, 3]) ** 2)) / continuous[covered, 3].mean()
    print(f"{gather_mode} smooth cloud: continuous {error:.3f} alpha {alpha:.4f}")
    assert error < _SMOOTH_MEASURED[gather_mode] + 0.01
    assert alpha < 0.02


def test_voxelised_smooth_grid_holds_the_particles_mass():
    particles = expand_particles(smooth_blocks(cloud_blocks()))
    assert particles["smooth"].all()
    pick = slice(0, 400)
    positions, radii, taus = particles["positions"][pick], particles["radii"][pick], particles["densities"][pick]
    mass = float(np.sum(taus * 4.0 / 3.0 * np.pi * radii ** 3))
    for voxel in (0.02, 0.05, 0.2):
        grid, _ = voxelise(positions, radii, taus, voxel, smooth=particles["smooth"][pick])
        assert abs(grid.sum(dtype=np.float64) * voxel ** 3 - mass) < 1e-5 * mass
    # The profile reaches the grid: peak SMOOTH_PEAK tau at a lone particle's centre, zero at its rim.
    grid, origin = voxelise([[0.0, 0.0, 0.0]], [0.5], [2.0], 0.02, smooth=[True])
    flat, _ = voxelise([[0.0, 0.0, 0.0]], [0.5], [2.0], 0.02)
    centre = tuple(np.round(-origin / 0.02).astype(int))
    assert abs(grid[centre] - SMOOTH_PEAK * 2.0) < 0.02 * SMOOTH_PEAK * 2.0 and abs(flat[centre] - 2.0) < 0.02


def test_profile_setting_is_validated_and_reaches_the_prototypes():
    with pytest.raises(CloudError, match="particle_profile"):
        CloudSettings(particle_profile="GAUSSIAN").validated()
    settings = CloudSettings(particles_per_block=10, prototype_count=1, rotations_per_prototype=2,
                             particle_profile="SMOOTH")
    assert {p.profile for p in make_prototypes(settings)} == {"SMOOTH"}
    with pytest.raises(CloudError, match="profile"):
        ImpostorPass().render([replace(make_prototypes(settings)[0], profile="SOFT")], [(0.0, 0.0, 1.0)], 16)


def test_smooth_self_shadow_factor_against_monte_carlo():
    """Density-weighted mean of exp(-own optical depth toward the light) over a smooth sphere."""
    rng = np.random.default_rng(2)
    points = rng.uniform(-1.0, 1.0, (400000, 3))
    points = points[np.linalg.norm(points, axis=1) < 1.0]
    density = 1.0 - np.sum(points ** 2, axis=1)
    half = np.sqrt(1.0 - points[:, 0] ** 2 - points[:, 1] ** 2)
    # The light comes from +z: the part of the chord above the point, per unit mean density.
    own = chord_optical_depth(1.0, 1.0, half, True) - partial_optical_depth(1.0, 1.0, half, points[:, 2] + half, True)
    for x in (0.01, 0.3, 1.0, 4.0, 30.0):
        expected = np.sum(density * np.exp(-x * own)) / np.sum(density)
        got = float(smooth_self_shadow_factor(x))
        print(f"x = {x}: smooth {got:.5f} Monte Carlo {expected:.5f} constant {float(self_shadow_factor(x)):.5f}")
        assert abs(got - expected) < 1.5e-2 * expected   # Monte Carlo: 1 % at x = 30 (a thin shell)
    x = np.logspace(-6, 4, 200)
    factor = smooth_self_shadow_factor(x)
    assert np.all(np.diff(factor) < 0) and factor[0] > 1 - 1e-5 and abs(factor[-1] * x[-1] - 0.7) < 0.2


def test_froxel_emulation_bins_the_smooth_profile():
    """The froxels' optical depths of smooth particles sum to their chords (alpha as the discrete
    reference's) and the lit colour converges to the continuous reference as the slices shrink."""
    blocks = single_particle_blocks([[0.0, 0.0, 0.0], [0.2, 0.1, 0.3]], [0.5, 0.3], [3.0, 5.0], (0.9, 0.9, 0.9),
                                    0.3, smooth=[True, True])
    particles = expand_particles(blocks)
    view = view_of("PERSP", size=24)
    discrete = render_discrete(particles, [SUN], view)
    continuous = render_continuous(particles, [SUN], view, samples_per_segment=8)
    errors = []
    for count in (8, 64):
        image = render_volume_emulated(particles, [SUN], view, slice_bounds(4.0, 6.0, count))
        assert np.max(np.abs(image[..., 3] - discrete[..., 3])) < 1e-5
        errors.append(relative_rmse(image, continuous))
    print("froxel emulation against continuous, 8 and 64 slices:", errors)
    assert errors[1] < 0.5 * errors[0] and errors[1] < 0.01
