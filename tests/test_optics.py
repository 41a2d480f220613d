"""Sphere chords, the phase function, self-shadowing and the light optical depth grid."""

import math

import numpy as np
import pytest

from impostor_clouds.core.optics import LightDepthGrid, henyey_greenstein, self_shadow_factor, sphere_chords


@pytest.mark.parametrize("g", [-0.9, 0.0, 0.5, 0.99])
def test_henyey_greenstein_integrates_to_one_over_the_sphere(g):
    # Integrate 2 pi p(cos) sin(theta) d theta with Gauss-Legendre on geometric pieces of theta,
    # fine near both poles where g = +-0.99 or -0.9 peak (width about 1 - |g|).
    edges = np.concatenate([[0.0], np.geomspace(1e-5, math.pi / 2, 30), math.pi - np.geomspace(1e-5, math.pi / 2, 30)[::-1][1:], [math.pi]])
    nodes, weights = np.polynomial.legendre.leggauss(40)
    total = 0.0
    for a, b in zip(edges[:-1], edges[1:]):
        theta = 0.5 * (b - a) * nodes + 0.5 * (a + b)
        total += 0.5 * (b - a) * np.sum(weights * 2 * math.pi * np.sin(theta) * henyey_greenstein(np.cos(theta), g))
    assert total == pytest.approx(1.0, abs=1e-6)


def test_henyey_greenstein_isotropic_and_forward():
    assert henyey_greenstein(0.3, 0.0) == pytest.approx(1 / (4 * math.pi))
    # g > 0 is brighter where the light travels toward the eye (cos = +1).
    assert henyey_greenstein(1.0, 0.5) > henyey_greenstein(-1.0, 0.5)
    assert henyey_greenstein(1.0, 0.5) == pytest.approx((1 - 0.25) / (4 * math.pi * 0.5 ** 3))


def _distance_to_surface(points, direction):
    """Distance from points inside the unit sphere to its surface along ``direction``."""
    b = points @ direction
    return -b + np.sqrt(b * b + 1.0 - np.einsum("ij,ij->i", points, points))


def test_self_shadow_factor_matches_monte_carlo_over_the_ball():
    rng = np.random.default_rng(7)
    points = rng.uniform(-1, 1, (400_000, 3))
    points = points[np.einsum("ij,ij->i", points, points) <= 1.0]
    distance = _distance_to_surface(points, np.array([0.0, 0.0, 1.0]))
    for x in (0.05, 0.5, 2.0, 8.0):
        samples = np.exp(-x * distance)
        sigma = samples.std() / math.sqrt(len(samples))
        assert abs(self_shadow_factor(x) - samples.mean()) < 4 * sigma + 1e-12, x


def test_self_shadow_factor_matches_cylinder_quadrature():
    # Volume average in cylinder coordinates about the light axis, both integrals numerical:
    # (3 / 4 pi) int_0^1 2 pi rho d rho int_0^{2 sqrt(1 - rho^2)} exp(-x s) ds.
    nodes, weights = np.polynomial.legendre.leggauss(200)
    h = 0.5 * (nodes + 1.0)  # h = sqrt(1 - rho^2) in (0, 1), rho d rho = h dh
    s = h[:, None] * (nodes[None, :] + 1.0)  # s in (0, 2h)
    for x in (1e-3, 0.3, 1.0, 5.0, 40.0):
        inner = h * np.sum(weights[None, :] * np.exp(-x * s), axis=1)  # int_0^{2h} exp(-x s) ds
        quadrature = 3.0 / (4.0 * math.pi) * 2.0 * math.pi * 0.5 * np.sum(weights * h * inner)
        assert self_shadow_factor(x) == pytest.approx(quadrature, rel=1e-5), x


def test_self_shadow_factor_limits_and_smoothness():
    assert self_shadow_factor(0.0) == 1.0
    assert self_shadow_factor(1e-4) == pytest.approx(1 - 0.75e-4 + 0.4e-8, rel=1e-12)  # 1 - 3x/4 + 2x^2/5
    x = np.concatenate([np.linspace(0.0, 2.0, 4001), np.geomspace(2.0, 1e6, 2000)[1:]])
    f = self_shadow_factor(x)
    assert np.all(np.isfinite(f)) and np.all(f > 0) and np.all(f <= 1)
    assert np.all(np.diff(f) < 0)
    # No step where the series hands over to the closed form (a = 2x = 1).
    # The step across x = 0.5 equals the next step, which lies wholly on the closed-form side.
    around = self_shadow_factor(0.5 + 1e-7 * np.array([-1.0, 1.0, 3.0]))
    assert abs((around[0] - around[1]) - (around[1] - around[2])) < 1e-13
    assert self_shadow_factor(1e6) == pytest.approx(3 / 4e6, rel=1e-6)


def test_sphere_chords_against_geometry():
    origins = np.array([[0.0, 0.0, -5.0], [0.6, 0.0, -5.0], [2.0, 0.0, -5.0], [0.0, 0.0, 0.0]])
    directions = np.tile([0.0, 0.0, 1.0], (4, 1))
    t0, t1 = sphere_chords(origins, directions, np.zeros((1, 3)), np.array([1.0]))
    assert np.allclose(t0[:, 0], [4.0, 5.0 - 0.8, 5.0, -1.0])
    assert np.allclose(t1[:, 0], [6.0, 5.0 + 0.8, 5.0, 1.0])  # a miss is empty at the closest approach
    # Far from the world origin the chord keeps its precision.
    t0, t1 = sphere_chords(origins + 1e4, directions, np.full((1, 3), 1e4), np.array([1.0]))
    assert np.allclose(t1[:, 0] - t0[:, 0], [2.0, 1.6, 0.0, 2.0], atol=1e-8)


def test_light_depth_grid_matches_brute_force():
    rng = np.random.default_rng(3)
    n = 300
    centers = rng.normal(0, 1, (n, 3))
    radii = rng.uniform(0.05, 0.5, n)
    densities = rng.uniform(0.5, 2.0, n)
    direction = np.array([0.3, -0.5, -0.8]) / np.linalg.norm([0.3, -0.5, -0.8])
    points = np.concatenate([rng.normal(0, 1.2, (500, 3)), centers])
    exclude = np.concatenate([np.full(500, -1), np.arange(n)])
    grid = LightDepthGrid(centers, radii, densities, direction)
    got = grid.optical_depth(points, exclude=exclude)
    t0, t1 = sphere_chords(points, np.tile(-direction, (len(points), 1)), centers, radii)
    chord = np.maximum(t1, 0) - np.maximum(t0, 0)
    chord[np.arange(500, 500 + n), np.arange(n)] = 0.0
    assert np.allclose(got, chord @ densities, rtol=1e-10, atol=1e-12)
    assert np.count_nonzero(got) > 100
