import math

import numpy as np
import pytest

from impostor_clouds.core.model import BlockSet, CloudError, CloudSettings, Prototype
from impostor_clouds.core.particles import (
    axis_rotation_matrix, blocks_from_centers, expand_particles, flat_blocks, make_prototypes,
    merge_block_sets, single_particle_blocks, swirl)


def _settings(**changes):
    return CloudSettings(particles_per_block=300, prototype_count=3, rotations_per_prototype=2).with_changes(**changes)


def _nearest_neighbour_distances(points):
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return d.min(axis=1)


def test_same_seed_reproduces_and_other_seed_differs():
    a, b, c = (make_prototypes(_settings(seed=s)) for s in (7, 7, 8))
    for pa, pb in zip(a, b):
        np.testing.assert_array_equal(pa.positions, pb.positions)
        np.testing.assert_array_equal(pa.radii, pb.radii)
        np.testing.assert_array_equal(pa.densities, pb.densities)
        np.testing.assert_array_equal(pa.rotation, pb.rotation)
    assert not np.allclose(a[0].positions, c[0].positions)
    assert not np.allclose(a[1].rotation, c[1].rotation)


@pytest.mark.parametrize("distribution", ["UNIFORM", "GAUSSIAN", "CLUMPED"])
@pytest.mark.parametrize("b", [1, 2, 10000])
def test_prototypes_shape_ball_and_rotations(distribution, b):
    settings = _settings(particles_per_block=b, distribution=distribution, radius_variation=1.0,
                         density_variation=1.0)
    prototypes = make_prototypes(settings)
    assert len(prototypes) == 3 * 2
    local_radius = settings.particle_radius / settings.block_radius
    for k, proto in enumerate(prototypes):
        assert proto.positions.shape == (b, 3) and proto.radii.shape == (b,) and proto.densities.shape == (b,)
        assert np.all(np.linalg.norm(proto.positions, axis=1) <= 1.0)
        assert np.all(proto.radii > 0) and np.all(proto.radii <= 2 * local_radius + 1e-12)
        assert np.all(proto.densities >= 0) and np.all(proto.densities <= 2 * settings.density + 1e-12)
        np.testing.assert_allclose(proto.rotation @ proto.rotation.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(proto.rotation) == pytest.approx(1.0)
        if k % 2 == 0:
            np.testing.assert_array_equal(proto.rotation, np.eye(3))
        else:
            assert not np.allclose(proto.rotation, np.eye(3))
            # Rotated copies are the same particles.
            assert proto.positions is prototypes[k - 1].positions
    assert not np.array_equal(prototypes[0].positions, prototypes[2].positions)


def test_radius_and_density_variation():
    fixed = make_prototypes(_settings(radius_variation=0.0, density_variation=0.0))[0]
    np.testing.assert_allclose(fixed.radii, 0.12 / 0.5)
    np.testing.assert_allclose(fixed.densities, 2.0)
    varied = make_prototypes(_settings(particles_per_block=5000, radius_variation=0.5, density_variation=0.5))[0]
    assert varied.radii.min() == pytest.approx(0.24 / 1.5, rel=0.01)
    assert varied.radii.max() == pytest.approx(0.24 * 1.5, rel=0.01)
    assert varied.densities.mean() == pytest.approx(2.0, rel=0.03)
    assert varied.densities.min() == pytest.approx(1.0, rel=0.02)


def test_distributions_differ_in_shape():
    def stats(distribution):
        p = make_prototypes(_settings(particles_per_block=800, distribution=distribution, seed=3))[0].positions
        return np.linalg.norm(p, axis=1).mean(), _nearest_neighbour_distances(p).mean()

    uniform_radius, uniform_gap = stats("UNIFORM")
    gaussian_radius, gaussian_gap = stats("GAUSSIAN")
    _, clumped_gap = stats("CLUMPED")
    assert uniform_radius == pytest.approx(0.75, abs=0.03)      # E|p| in the unit ball
    assert gaussian_radius < 0.65                                # falls off from the centre
    assert clumped_gap < 0.85 * min(uniform_gap, gaussian_gap)  # lumps: neighbours are closer


@pytest.mark.parametrize("changes", [
    {"particles_per_block": 0}, {"density": -1.0}, {"particle_radius": -0.1}, {"particle_radius": 0.0},
    {"slices": 0}, {"block_radius": 0.0}, {"distribution": "NOISE"},
])
def test_bad_settings_raise(changes):
    with pytest.raises(CloudError):
        make_prototypes(CloudSettings().with_changes(**changes))


def _two_instance_blocks():
    quarter_turn_z = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    protos = [
        Prototype(np.array([[0.5, 0.0, 0.0], [0.0, 0.0, -0.5]]), np.array([0.1, 0.2]), np.array([3.0, 4.0])),
        Prototype(np.array([[1.0, 0.0, 0.0]]), np.array([0.3]), np.array([5.0]), quarter_turn_z),
    ]
    return BlockSet(protos, centers=np.array([[1.0, 2.0, 3.0], [-1.0, 0.0, 0.0]]), scales=np.array([2.0, 0.5]),
                    prototype_ids=np.array([1, 0]), density_scales=np.array([10.0, 0.5]),
                    albedo=np.array([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]]), anisotropy=np.array([0.2, -0.3]))


def test_expand_particles_by_hand():
    out = expand_particles(_two_instance_blocks())
    # Instance 0: prototype 1 (x -> y), centre (1,2,3), scale 2. Instance 1: prototype 0, scale 0.5.
    np.testing.assert_allclose(out["positions"], [[1.0, 4.0, 3.0], [-0.75, 0.0, 0.0], [-1.0, 0.0, -0.25]])
    np.testing.assert_allclose(out["radii"], [0.6, 0.05, 0.1])
    np.testing.assert_allclose(out["densities"], [50.0, 1.5, 2.0])
    np.testing.assert_allclose(out["albedo"], [[0.1, 0.2, 0.3], [0.4, 0.5, 0.6], [0.4, 0.5, 0.6]])
    np.testing.assert_allclose(out["anisotropy"], [0.2, -0.3, -0.3])
    assert all(v.dtype == np.float64 for name, v in out.items() if name != "smooth")
    assert out["smooth"].dtype == bool and not out["smooth"].any()   # both prototypes CONSTANT


def test_blocks_from_centers():
    settings = _settings(albedo=(0.5, 0.6, 0.7), anisotropy=0.4)
    prototypes = make_prototypes(settings)
    centers = np.random.default_rng(1).uniform(-5, 5, (200, 3))
    blocks = blocks_from_centers(settings, prototypes, centers)
    assert len(blocks) == 200
    np.testing.assert_array_equal(blocks.scales, 0.5)
    np.testing.assert_array_equal(blocks.density_scales, 1.0)
    np.testing.assert_array_equal(blocks.albedo, np.tile([0.5, 0.6, 0.7], (200, 1)))
    np.testing.assert_array_equal(blocks.anisotropy, 0.4)
    assert set(blocks.prototype_ids) == set(range(len(prototypes)))
    again = blocks_from_centers(settings, prototypes, centers)
    np.testing.assert_array_equal(blocks.prototype_ids, again.prototype_ids)
    out = expand_particles(blocks)
    assert out["positions"].shape == (200 * 300, 3)
    # Every particle within its block's world extent.
    owner = np.repeat(np.arange(200), 300)
    assert np.all(np.linalg.norm(out["positions"] - centers[owner], axis=1) <= 0.5 + 1e-9)

    scaled = blocks_from_centers(settings, prototypes, centers, scales=np.linspace(0.1, 1.0, 200))
    np.testing.assert_allclose(scaled.scales, np.linspace(0.1, 1.0, 200))


def test_object_rotation_turns_particles_about_centres():
    settings = _settings()
    prototypes = make_prototypes(settings)
    centers = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 1.0]])
    turn = axis_rotation_matrix([1.0, 1.0, 0.0], 0.7)
    plain = blocks_from_centers(settings, prototypes, centers)
    turned = blocks_from_centers(settings, prototypes, centers, object_rotation=turn)
    np.testing.assert_allclose(turned.prototypes[3].rotation, turn @ prototypes[3].rotation)
    np.testing.assert_array_equal(prototypes[0].rotation, np.eye(3))  # the inputs are unchanged
    a, b = expand_particles(plain)["positions"], expand_particles(turned)["positions"]
    owner = np.repeat(np.arange(2), 300)
    np.testing.assert_allclose(b - centers[owner], (a - centers[owner]) @ turn.T, atol=1e-12)
    with pytest.raises(CloudError):
        blocks_from_centers(settings, prototypes, centers, object_rotation=2 * np.eye(3))


def test_empty_and_bad_centres():
    settings = _settings()
    prototypes = make_prototypes(settings)
    empty = blocks_from_centers(settings, prototypes, np.zeros((0, 3)))
    assert len(empty) == 0
    out = expand_particles(empty)
    assert out["positions"].shape == (0, 3) and out["radii"].shape == (0,)
    for bad in (np.array([[0.0, np.nan, 0.0]]), np.array([[np.inf, 0.0, 0.0]]), np.zeros((4, 2))):
        with pytest.raises(CloudError):
            blocks_from_centers(settings, prototypes, bad)
    for bad_scales in (np.array([0.5, -1.0]), np.array([0.5, np.nan]), 0.0, np.ones(3)):
        with pytest.raises(CloudError):
            blocks_from_centers(settings, prototypes, np.zeros((2, 3)), scales=bad_scales)


def test_expand_a_million_particles():
    settings = _settings(particles_per_block=10000, prototype_count=4, rotations_per_prototype=4)
    blocks = blocks_from_centers(settings, make_prototypes(settings), np.random.default_rng(2).normal(size=(100, 3)))
    out = expand_particles(blocks)
    assert out["positions"].shape == (1_000_000, 3)
    i = 57
    proto = blocks.prototypes[blocks.prototype_ids[i]]
    np.testing.assert_allclose(out["positions"][i * 10000:(i + 1) * 10000],
                               blocks.centers[i] + 0.5 * proto.positions @ proto.rotation.T)


def test_merge_offsets_prototypes():
    first = _two_instance_blocks()
    settings = _settings()
    second = blocks_from_centers(settings, make_prototypes(settings), np.array([[9.0, 9.0, 9.0]]))
    merged = merge_block_sets([first, second])
    assert len(merged) == 3 and len(merged.prototypes) == 2 + 6
    np.testing.assert_array_equal(merged.prototype_ids, [1, 0, 2 + second.prototype_ids[0]])
    parts = [expand_particles(first), expand_particles(second)]
    whole = expand_particles(merged)
    for key in whole:
        np.testing.assert_allclose(whole[key], np.concatenate([p[key] for p in parts]))
    assert len(merge_block_sets([])) == 0


def test_swirl():
    settings = _settings()
    blocks = blocks_from_centers(settings, make_prototypes(settings),
                                 np.random.default_rng(4).uniform(-2, 2, (30, 3)))
    point, axis = np.array([0.5, -1.0, 2.0]), np.array([0.0, 1.0, 1.0])
    original = expand_particles(blocks)["positions"]
    full_turn = expand_particles(swirl(blocks, point, axis, 2 * math.pi))["positions"]
    np.testing.assert_allclose(full_turn, original, atol=1e-12)
    # A swirl by an angle turns every particle about the axis: a rigid rotation of the cloud.
    turn = axis_rotation_matrix(axis, 0.9)
    turned = expand_particles(swirl(blocks, point, axis, 0.9))["positions"]
    np.testing.assert_allclose(turned, point + (original - point) @ turn.T, atol=1e-12)
    # Right-handed: a quarter turn about +z takes +x to +y.
    np.testing.assert_allclose(axis_rotation_matrix([0.0, 0.0, 2.0], math.pi / 2) @ [1.0, 0.0, 0.0],
                               [0.0, 1.0, 0.0], atol=1e-15)
    with pytest.raises(CloudError):
        swirl(blocks, point, [0.0, 0.0, 0.0], 1.0)


def test_flat_blocks_reproduce_particles():
    blocks = _two_instance_blocks()
    flat = flat_blocks(blocks)
    assert len(flat.prototypes) == 1 and len(flat.prototypes[0].radii) == 1 and len(flat) == 3
    a, b = expand_particles(blocks), expand_particles(flat)
    for key in a:
        np.testing.assert_allclose(b[key], a[key])
    single = single_particle_blocks([[0.0, 1.0, 2.0]], [0.25], [7.0], (0.3, 0.3, 0.3), 0.1)
    np.testing.assert_array_equal(single.scales, [0.25])
    np.testing.assert_array_equal(single.density_scales, [7.0])
    with pytest.raises(CloudError):
        single_particle_blocks([[0.0, 0.0, 0.0]], [0.0], [1.0], (0.5, 0.5, 0.5), 0.0)
