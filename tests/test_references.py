"""The exact CPU references: camera rays, the discrete model and the continuous integral."""

import math

import numpy as np
import pytest

from impostor_clouds.core.model import CloudError, SunLight, View
from impostor_clouds.core.optics import henyey_greenstein, self_shadow_factor, sphere_chords
from impostor_clouds.core.rays import camera_rays, ray_t_from_view_depth
from impostor_clouds.core.reference_continuous import render_continuous
from impostor_clouds.core.reference_discrete import light_transmittance, render_discrete
from render_inputs import look_at, orthographic, perspective


def camera(kind, size=33, distance=5.0):
    """A camera on -Y looking at the origin; odd sizes put a pixel centre on the axis."""
    view_matrix = look_at((0.0, -distance, 0.0), (0.0, 0.0, 0.0))
    if kind == "PERSP":
        projection = perspective(0.6, 1.0, 0.1, 100.0)
    else:
        projection = orthographic(1.2, 1.2, 0.1, 100.0)
    return View(view_matrix, projection, size, size)


def cloud(positions, radii, densities, albedo=(0.9, 0.8, 0.7), anisotropy=0.0):
    positions = np.asarray(positions, dtype=float).reshape(-1, 3)
    n = len(positions)
    return {"positions": positions,
            "radii": np.broadcast_to(np.asarray(radii, dtype=float), (n,)).copy(),
            "densities": np.broadcast_to(np.asarray(densities, dtype=float), (n,)).copy(),
            "albedo": np.broadcast_to(np.asarray(albedo, dtype=float), (n, 3)).copy(),
            "anisotropy": np.broadcast_to(np.asarray(anisotropy, dtype=float), (n,)).copy()}


def random_cloud(n, seed, spread=0.5, radius=(0.1, 0.3), density=(1.0, 3.0)):
    rng = np.random.default_rng(seed)
    return cloud(rng.normal(0.0, spread, (n, 3)), rng.uniform(*radius, n), rng.uniform(*density, n),
                 albedo=rng.uniform(0.5, 1.0, (n, 3)), anisotropy=rng.uniform(-0.5, 0.8, n))


SUN = SunLight(np.array([0.0, 0.0, -1.0]), np.array([3.0, 2.0, 1.0]))


@pytest.mark.parametrize("kind", ["PERSP", "ORTHO"])
def test_camera_rays_hit_pixel_centres(kind):
    view = camera(kind, size=9)
    origins, directions = camera_rays(view)
    assert origins.shape == directions.shape == (9, 9, 3)
    assert np.allclose(np.linalg.norm(directions, axis=-1), 1.0)
    # Project a point along each ray back: it lands on the pixel centre's NDC.
    points = origins + 3.0 * directions
    clip = np.concatenate([points, np.ones((9, 9, 1))], axis=-1) @ (view.projection_matrix @ view.view_matrix).T
    ndc = clip[..., :2] / clip[..., 3:4]
    ys, xs = np.mgrid[0:9, 0:9]
    assert np.allclose(ndc[..., 0], 2 * (xs + 0.5) / 9 - 1)
    assert np.allclose(ndc[..., 1], 2 * (ys + 0.5) / 9 - 1)  # row 0 at the bottom
    assert np.allclose(origins[4, 4], [0.0, -4.9, 0.0])      # on the near plane
    # A ray distance from a view depth lands at that depth.
    depth = np.full((9, 9), 4.0)
    t = ray_t_from_view_depth(view, depth)
    p = origins + t[..., None] * directions
    assert np.allclose(-(p @ view.view_matrix[2, :3] + view.view_matrix[2, 3]), 4.0)
    assert np.all(np.isinf(ray_t_from_view_depth(view, np.full((9, 9), np.inf))))


@pytest.mark.parametrize("kind", ["PERSP", "ORTHO"])
@pytest.mark.parametrize("self_shadowing", [False, True])
def test_one_particle_analytic(kind, self_shadowing):
    tau, r, g = 2.0, 0.5, 0.4
    particles = cloud([[0.0, 0.0, 0.0]], r, tau, anisotropy=g)
    view = camera(kind)
    image = render_discrete(particles, [SUN], view, self_shadowing=self_shadowing)
    assert image.shape == (33, 33, 4) and image.dtype == np.float32
    alpha = 1.0 - math.exp(-2 * tau * r)
    # Looking along +Y, the sun travels along -Z: 90 degrees, cos = 0.
    radiance = alpha * np.array([0.9, 0.8, 0.7]) * henyey_greenstein(0.0, g) * SUN.radiance
    if self_shadowing:
        radiance = radiance * self_shadow_factor(tau * r)
    assert image[16, 16, 3] == pytest.approx(alpha, rel=1e-6)
    assert np.allclose(image[16, 16, :3], radiance, rtol=1e-6)
    assert image[0, 0, 3] == 0.0 and np.all(image[0, 0] == 0.0)
    assert np.all(np.isfinite(image)) and image[..., 3].min() >= 0 and image[..., 3].max() <= 1


def test_phase_uses_the_angle_to_the_light():
    # The sun shining toward the camera (along -Y) with g > 0 is the forward peak: cos = +1.
    g = 0.6
    particles = cloud([[0.0, 0.0, 0.0]], 0.5, 0.2, anisotropy=g)
    toward_camera = SunLight(np.array([0.0, -1.0, 0.0]), np.ones(3))
    away = SunLight(np.array([0.0, 1.0, 0.0]), np.ones(3))
    front = render_discrete(particles, [toward_camera], camera("ORTHO"))[16, 16]
    back = render_discrete(particles, [away], camera("ORTHO"))[16, 16]
    alpha = 1 - math.exp(-0.2)
    assert front[0] == pytest.approx(alpha * 0.9 * henyey_greenstein(1.0, g), rel=1e-6)
    assert back[0] == pytest.approx(alpha * 0.9 * henyey_greenstein(-1.0, g), rel=1e-6)
    # Two lights add.
    both = render_discrete(particles, [toward_camera, away], camera("ORTHO"))[16, 16]
    assert np.allclose(both[:3], front[:3] + back[:3], rtol=1e-6)


def test_particle_in_anothers_shadow():
    tau, r = 1.5, 0.3
    # The sun travels along -Z: the particle at z = 0 lies in the shadow of the one at z = 1.
    particles = cloud([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [3.0, 0.0, 0.0]], r, tau)
    transmittance = light_transmittance(particles, SUN)
    assert transmittance == pytest.approx([math.exp(-2 * tau * r), 1.0, 1.0], rel=1e-9)
    # Overlapping: only the part of the other's chord on the light's side of a centre counts.
    level = light_transmittance(cloud([[0.0, 0.0, 0.0], [0.0, 0.0, 0.2]], r, tau), SUN)
    assert level[0] == pytest.approx(math.exp(-tau * (r + 0.2)), rel=1e-9)
    assert level[1] == pytest.approx(math.exp(-tau * (r - 0.2)), rel=1e-9)
    # Seen from +X, the centre pixel crosses the lit particle at x = 3, then the shadowed one.
    view = View(look_at((5.0, 0.0, 0.0), (0.0, 0.0, 0.0)), orthographic(2.0, 2.0, 0.1, 100.0), 33, 33)
    image = render_discrete(particles, [SUN], view)
    alpha = 1 - math.exp(-2 * tau * r)
    lit = alpha * 0.9 * henyey_greenstein(0.0, 0.0) * 3.0
    assert image[16, 16, 0] == pytest.approx(lit + (1 - alpha) * lit * math.exp(-2 * tau * r), rel=1e-6)
    assert image[16, 16, 3] == pytest.approx(1 - (1 - alpha) ** 2, rel=1e-6)


@pytest.mark.parametrize("kind", ["PERSP", "ORTHO"])
def test_scene_depth_hides_cuts_or_leaves_a_particle(kind):
    tau, r = 2.0, 0.5
    particles = cloud([[0.0, 0.0, 0.0]], r, tau)
    view = camera(kind)   # the particle's centre is at view depth 5
    full = render_discrete(particles, [SUN], view)

    def at(depth):
        return render_discrete(particles, [SUN], view, scene_depth=np.full((33, 33), depth, np.float32))

    assert np.all(at(4.4) == 0.0)                      # surface in front: gone
    assert np.array_equal(at(5.6), full)                # surface behind: untouched
    cut = at(5.0)                                       # through the middle: half the chord
    assert cut[16, 16, 3] == pytest.approx(1 - math.exp(-tau * r), rel=1e-6)
    assert cut[16, 16, 0] == pytest.approx(full[16, 16, 0] * (1 - math.exp(-tau * r)) / full[16, 16, 3], rel=1e-6)
    assert np.all(cut[..., 3] <= full[..., 3]) and np.all(cut[..., 3] >= 0)


def _discrete_one_pixel(particles, light, transmittance, origin, direction, t_end, self_shadowing):
    """The discrete model for one ray by the book: explicit back-to-front compositing."""
    layers = []
    for j, (c, r) in enumerate(zip(particles["positions"], particles["radii"])):
        tc = np.dot(c - origin, direction)
        d2 = np.dot(c - origin, c - origin) - tc * tc
        if d2 >= r * r:
            continue
        half = math.sqrt(r * r - d2)
        ds = max(0.0, min(tc + half, t_end) - max(tc - half, 0.0))
        if ds <= 0:
            continue
        alpha = 1 - math.exp(-particles["densities"][j] * ds)
        phase = henyey_greenstein(np.dot(light.direction, -direction), particles["anisotropy"][j])
        c_j = particles["albedo"][j] * phase * light.radiance * transmittance[j]
        if self_shadowing:
            c_j = c_j * self_shadow_factor(particles["densities"][j] * r)
        layers.append((tc, alpha, c_j))
    colour, keep = np.zeros(3), 1.0
    for _, alpha, c_j in sorted(layers, key=lambda layer: -layer[0]):
        colour = colour * (1 - alpha) + alpha * c_j
        keep *= 1 - alpha
    return np.append(colour, 1 - keep)


@pytest.mark.parametrize("kind", ["PERSP", "ORTHO"])
def test_discrete_matches_per_ray_compositing(kind):
    particles = random_cloud(60, seed=5)
    light = SunLight(np.array([0.4, 0.3, -0.866]) / np.linalg.norm([0.4, 0.3, -0.866]), np.array([2.0, 1.5, 1.0]))
    view = camera(kind, size=32)
    depth = np.full((32, 32), np.inf, np.float32)
    depth[:, 16:] = 5.1   # an opaque surface through the cloud on the right half
    image = render_discrete(particles, [light], view, scene_depth=depth, self_shadowing=True)
    assert np.all(np.isfinite(image)) and image[..., 3].min() >= 0 and image[..., 3].max() <= 1
    assert image[..., 3].max() > 0.9
    uncut = render_discrete(particles, [light], view, self_shadowing=True)
    assert np.count_nonzero(image[:, 16:, 3] < uncut[:, 16:, 3] - 0.05) > 10
    origins, directions = camera_rays(view)
    ends = ray_t_from_view_depth(view, depth)
    transmittance = light_transmittance(particles, light)
    for y in range(1, 32, 3):
        for x in range(0, 32, 3):
            expected = _discrete_one_pixel(particles, light, transmittance, origins[y, x], directions[y, x],
                                           ends[y, x], True)
            assert np.allclose(image[y, x], expected, rtol=1e-5, atol=1e-7), (y, x)


def test_bad_input_raises_cloud_error():
    view = camera("ORTHO")
    particles = cloud([[0.0, 0.0, 0.0]], 0.5, 1.0)
    with pytest.raises(CloudError, match="scene depth"):
        render_discrete(particles, [SUN], view, scene_depth=np.zeros((4, 4)))
    with pytest.raises(CloudError, match="radii"):
        render_discrete(cloud([[0.0, 0.0, 0.0]], -0.5, 1.0), [SUN], view)
    with pytest.raises(CloudError, match="particle dict"):
        render_discrete({"positions": np.zeros((1, 3))}, [SUN], view)
    empty = render_discrete(cloud(np.zeros((0, 3)), 0.5, 1.0), [SUN], view)
    assert empty.shape == (33, 33, 4) and np.all(empty == 0)


@pytest.mark.slow   # 15.6 s measured (PERSP, in a full run on 2 shared cores)
@pytest.mark.parametrize("kind", ["PERSP", "ORTHO"])
def test_continuous_one_particle_against_a_fine_integral(kind):
    tau, r, g = 2.0, 0.5, 0.3
    particles = cloud([[0.0, 0.0, 0.0]], r, tau, anisotropy=g)
    image = render_continuous(particles, [SUN], camera(kind))
    # The centre ray crosses the sphere through its centre, at right angles to the sun: at
    # signed distance s from the centre the light travels sqrt(r^2 - s^2) inside, the view r + s.
    nodes, weights = np.polynomial.legendre.leggauss(2000)
    s = r * nodes
    integral = r * np.sum(weights * tau * np.exp(-tau * np.sqrt(r * r - s * s)) * np.exp(-tau * (r + s)))
    expected = integral * henyey_greenstein(0.0, g) * np.array([0.9, 0.8, 0.7]) * SUN.radiance
    assert np.allclose(image[16, 16, :3], expected, rtol=5e-3)
    assert image[16, 16, 3] == pytest.approx(1 - math.exp(-2 * tau * r), rel=1e-6)


def test_continuous_overlap_mixes_by_density():
    # Two coincident spheres are one sphere of summed density and density-weighted albedo x phase.
    pair = cloud([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], 0.5, [1.0, 3.0], albedo=[[0.2, 0.4, 1.0], [1.0, 0.8, 0.0]])
    mixed = cloud([[0.0, 0.0, 0.0]], 0.5, 4.0, albedo=[(0.2 + 3.0) / 4, (0.4 + 2.4) / 4, 1.0 / 4])
    view = camera("ORTHO", size=17)
    assert np.allclose(render_continuous(pair, [SUN], view), render_continuous(mixed, [SUN], view), rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("kind", ["PERSP", "ORTHO"])
def test_continuous_scene_depth(kind):
    tau, r = 2.0, 0.5
    particles = cloud([[0.0, 0.0, 0.0]], r, tau)
    view = camera(kind)
    full = render_continuous(particles, [SUN], view)

    def at(depth):
        return render_continuous(particles, [SUN], view, scene_depth=np.full((33, 33), depth, np.float32))

    assert np.all(at(4.4) == 0.0)
    assert np.array_equal(at(5.6), full)
    cut = at(5.0)
    assert cut[16, 16, 3] == pytest.approx(1 - math.exp(-tau * r), rel=1e-6)
    # The front half scatters more than the back half it hides (the back is dimmed by the front).
    assert 0.5 * full[16, 16, 0] < cut[16, 16, 0] < full[16, 16, 0]


@pytest.mark.parametrize("kind", ["PERSP", "ORTHO"])
def test_discrete_and_continuous_agree_on_a_thin_cloud(kind):
    particles = random_cloud(40, seed=11, density=(0.5e-3, 1.5e-3))
    light = SunLight(np.array([0.3, 0.6, -0.74]) / np.linalg.norm([0.3, 0.6, -0.74]), np.array([2.0, 1.5, 1.0]))
    view = camera(kind, size=32)
    discrete = render_discrete(particles, [light], view).astype(float)
    continuous = render_continuous(particles, [light], view).astype(float)
    # Both equal L1 = sum_j tau_j ds_j albedo_j HG_j E to first order in optical depth: every
    # transmittance they apply (view, light, 1 - alpha vs tau ds) lies in [exp(-D), 1], with D the
    # largest view depth plus the largest possible light depth, so both lie in [L1 exp(-D), L1].
    origins, directions = camera_rays(view)
    t0, t1 = sphere_chords(origins.reshape(-1, 3), directions.reshape(-1, 3), particles["positions"], particles["radii"])
    chord = np.maximum(t1, 0.0) - np.maximum(t0, 0.0)
    cos_theta = -(directions.reshape(-1, 3) @ light.direction)
    phase = henyey_greenstein(cos_theta[:, None], particles["anisotropy"][None, :])
    first_order = (chord * particles["densities"] * phase) @ particles["albedo"] * light.radiance
    first_order = first_order.reshape(32, 32, 3)
    view_depth = -math.log1p(-discrete[..., 3].max())
    light_depth = np.sum(2 * particles["densities"] * particles["radii"])
    spread = 1 - math.exp(-(view_depth + light_depth))
    assert spread < 0.05 and first_order.max() > 0
    slack = 1e-6 * first_order.max()   # float32 output
    for image in (discrete, continuous):
        assert np.all(image[..., :3] <= first_order + slack)
        assert np.all(image[..., :3] >= first_order * (1 - spread) - slack)
    assert np.all(np.abs(discrete[..., :3] - continuous[..., :3]) <= spread * first_order + slack)
    # Alpha is the same exact view optical depth in both.
    assert np.allclose(discrete[..., 3], continuous[..., 3], rtol=1e-5, atol=1e-9)


def test_continuous_quadrature_error_by_refinement():
    particles = random_cloud(50, seed=2)
    light = SunLight(np.array([0.5, 0.2, -0.84]) / np.linalg.norm([0.5, 0.2, -0.84]), np.array([1.0, 1.0, 1.0]))
    view = camera("ORTHO", size=40)
    fine = render_continuous(particles, [light], view, samples_per_segment=16)
    covered = fine[..., 3] > 0
    assert np.count_nonzero(covered) > 300

    def relative_rmse(samples):
        image = render_continuous(particles, [light], view, samples_per_segment=samples)
        assert np.all(np.isfinite(image)) and image[..., 3].min() >= 0 and image[..., 3].max() <= 1
        error = image[covered, :3] - fine[covered, :3]
        return math.sqrt(np.mean(error ** 2) / np.mean(fine[covered, :3] ** 2))

    default_error = relative_rmse(4)
    assert default_error < 0.005
    assert relative_rmse(1) > default_error   # the refinement does converge


@pytest.mark.parametrize("render", [render_discrete, render_continuous])
def test_near_plane_clips_only_the_part_behind_it(render):
    tau, r = 2.0, 0.5
    # The near plane (0.1 in front of the camera at y = -5) runs through the particle's centre.
    particles = cloud([[0.0, -4.9, 0.0]], r, tau)
    for kind in ("PERSP", "ORTHO"):
        image = render(particles, [SUN], camera(kind))
        assert image[16, 16, 3] == pytest.approx(1 - math.exp(-tau * r), rel=1e-6)
    # No lights: alpha only.
    dark = render(particles, [], camera("ORTHO"))
    assert np.all(dark[..., :3] == 0) and dark[16, 16, 3] == pytest.approx(1 - math.exp(-tau * r), rel=1e-6)
