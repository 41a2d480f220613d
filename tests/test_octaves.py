"""Multiple scattering as octaves (core/octaves.py): the energy the octaves add and its bounds, the
GPU gathers against the CPU reference with the same octaves, the fitted constants against a
stored Cycles render with 16 volume bounces (tests/data/octaves_cycles.npz, made by
``bench/fit_octaves.py --test-data``), and the switch off giving the single-scattering image."""

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from impostor_clouds.bench import configs, fit_octaves
from impostor_clouds.core.model import CloudError, RenderSettings, SceneSettings, View
from impostor_clouds.core.octaves import (FITTED, FITTED_WITHOUT_VIEW, MAX_OCTAVES, SINGLE, Octaves, energy_bound,
                                          octaves_for)
from impostor_clouds.core.particles import expand_particles
from impostor_clouds.core.reference_continuous import render_continuous
from impostor_clouds.gpu_shaders.renderer import CloudRenderer
from render_inputs import look_at, perspective, view_of

DATA = Path(__file__).resolve().parent / "data" / "octaves_cycles.npz"
CASE = configs.CloudCase("octaves", particles=200, blocks=4, density=2.0, anisotropy=0.4, particle_radius=0.25)
LIGHTS = configs.Shot().lights()


def _rel_rmse(image, reference):
    """bench.metrics' rel_rmse_covered: RGB RMSE over covered pixels / mean reference RGB there."""
    covered = reference[..., 3] > 0.01
    return float(np.sqrt(np.mean((image[..., :3] - reference[..., :3])[covered] ** 2))
                 / reference[..., :3][covered].mean())


@pytest.fixture(scope="module")
def isotropic():
    """A g = 0 cloud (every octave's phase is the same), its view, and the unshadowed single
    scattering U (RGB): 2 octaves with b = 1 and a -> 0 add albedo x U to the single scattering."""
    particles = expand_particles(configs.cloud_blocks(replace(CASE, anisotropy=0.0)))
    view = view_of("PERSP", size=32, eye=(0.0, -6.0, 0.5))
    single = render_continuous(particles, LIGHTS, view)
    doubled = render_continuous(particles, LIGHTS, view, octaves=Octaves(2, 1e-12, 1.0, 1.0))
    unshadowed = (doubled[..., :3].astype(np.float64) - single[..., :3]) / np.asarray(CASE.albedo)
    return particles, view, single, unshadowed


def test_energy_grows_with_octaves_and_stays_below_the_albedo_bound(isotropic):
    particles, view, single, unshadowed = isotropic
    rgb = lambda image: image[..., :3].astype(np.float64)
    previous = rgb(single)
    for count in range(2, MAX_OCTAVES + 1):
        model = replace(FITTED, count=count)
        image = render_continuous(particles, LIGHTS, view, octaves=model)
        assert np.array_equal(image[..., 3], single[..., 3])                 # the view's extinction is real
        assert np.all(rgb(image) >= previous - 1e-6) and rgb(image).sum() > 1.05 * previous.sum()
        # Octave 0 is the single scattering; octave i sees no more than all the light (a^i OD
        # >= 0, build-up <= 1): single <= image <= single + sum_{i>=1} (b albedo)^i x unshadowed
        # (float32 rounding: 1e-5 relative).
        bound = energy_bound(model, CASE.albedo) - 1.0
        assert np.all(rgb(image) >= rgb(single) * (1 - 1e-5) - 1e-7)
        assert np.all(rgb(image) <= rgb(single) + bound * unshadowed * (1 + 1e-5) + 1e-6)
        # Never above the infinite-bounce bound of the geometric series: unshadowed / (1 - b albedo).
        if FITTED.energy < 1.0:
            assert np.all(rgb(image) <= unshadowed / (1.0 - FITTED.energy * np.asarray(CASE.albedo)) + 1e-6)
        # The build-up only takes light away: at most the same octaves without it.
        plain = render_continuous(particles, LIGHTS, view, octaves=replace(model, build_up=0.0))
        assert np.all(rgb(image) <= rgb(plain) * (1 + 1e-5) + 1e-7) and rgb(image).sum() < 0.98 * rgb(plain).sum()
        previous = rgb(image)


def _without_similarity(model):
    return replace(model, similarity=0.0, similarity_power=2, similar_phase=False, view_similarity=0.0)


def test_similarity_is_todays_octaves_at_g0(isotropic):
    """At g = 0 the similarity scaling (core/octaves.py octave_optics) is the octaves without it:
    the CPU reference bit for bit, whatever s, m and the phase form."""
    particles, view, _, _ = isotropic
    today = render_continuous(particles, LIGHTS, view, octaves=_without_similarity(FITTED))
    for model in (FITTED, replace(FITTED, similarity=1.0, similarity_power=1, similar_phase=True)):
        assert np.array_equal(render_continuous(particles, LIGHTS, view, octaves=model), today)
        extinction, anisotropy = model.octave_optics(0.0, CASE.albedo)
        assert np.array_equal(extinction, model.extinction ** np.arange(model.count)) and not anisotropy.any()


def test_similarity_adds_light_within_the_unshadowed_bound():
    """At g > 0 the similarity lowers octaves i >= 1's extinction: more light than without it,
    growing with s, never more than the same octaves with no light extinction and no build-up,
    and those (with the fitted view similarity) at most 1 / (1 - view gain) times the same
    without the view similarity: below the albedo bound's unshadowed light by that factor."""
    particles = expand_particles(configs.cloud_blocks(replace(CASE, anisotropy=0.8)))
    view = view_of("PERSP", size=24, eye=(0.0, -6.0, 0.5))
    model = replace(FITTED, similarity=0.5, similarity_power=2)
    rgb = lambda m: render_continuous(particles, LIGHTS, view, octaves=m)[..., :3].astype(np.float64)
    without, half, full = rgb(_without_similarity(model)), rgb(model), rgb(replace(model, similarity=1.0))
    unshadowed = rgb(replace(model, extinction=1e-12, build_up=0.0, similarity=0.0))
    assert np.all(half >= without * (1 - 1e-6)) and half.sum() > 1.01 * without.sum()
    assert np.all(full >= half * (1 - 1e-6)) and full.sum() > half.sum()
    assert np.all(full <= unshadowed * (1 + 1e-5) + 1e-7)
    # The view similarity: octave i >= 1's view extinction falls to (1 - u), so per pixel its
    # unshadowed light is int_0^T e^-(1 - u) tau d tau <= (1 - e^-T) / (1 - u), at most 1 / (1 - u)
    # times the same octaves' without it (quadrature: 1e-3).
    u = float(model.view_gain(0.8, CASE.albedo))
    single = rgb(SINGLE)
    no_view = rgb(replace(model, extinction=1e-12, build_up=0.0, similarity=0.0, view_similarity=0.0))
    assert 0.15 < u < 0.3 and (unshadowed - single).sum() > (1.05 * (no_view - single)).sum()
    assert np.all(unshadowed - single <= (no_view - single) / (1.0 - u) * (1 + 1e-3) + 1e-7)


def test_optical_depth_behind_completes_the_light_column():
    """The build-up's optical depth behind a point (the reference's reversed grid) plus the one in
    front is the whole column's, what the GPU reads as the light slices' total."""
    from impostor_clouds.core.optics import LightDepthGrid
    from impostor_clouds.core.reference_continuous import _behind_grid
    from impostor_clouds.core.reference_discrete import particle_arrays
    p = particle_arrays(expand_particles(configs.cloud_blocks(CASE)))
    direction = np.asarray(LIGHTS[0].direction, dtype=float)
    grid = LightDepthGrid(p["positions"], p["radii"], p["densities"], direction, p["smooth"])
    rng = np.random.default_rng(3)
    points = p["positions"][rng.integers(len(p["radii"]), size=200)] + rng.normal(scale=0.1, size=(200, 3))
    # The column through each point, from far beyond the cloud on the light's far side.
    beyond = points + 100.0 * direction / np.linalg.norm(direction)
    column = grid.optical_depth(beyond)
    total = grid.optical_depth(points) + _behind_grid(grid).optical_depth(points)
    assert column.max() > 5.0 and np.allclose(total, column, rtol=1e-9, atol=1e-9)
    assert _behind_grid(grid) is _behind_grid(grid)


def test_octave_constants_are_checked():
    assert FITTED.validated() is FITTED and SceneSettings().scattering_octaves == FITTED.count
    for bad in (Octaves(0, 0.5, 0.5, 0.5), Octaves(MAX_OCTAVES + 1, 0.5, 0.5, 0.5), Octaves(2, 0.6, 0.5, 0.5),
                Octaves(2, 0.0, 0.5, 0.5), Octaves(2, 0.5, 0.5, 1.5), Octaves(2, float("nan"), 0.5, 0.5),
                Octaves(2, 0.5, 0.5, 0.5, 1.5, 1.0, 0.1), Octaves(2, 0.5, 0.5, 0.5, 1.0, -1.0, 0.1),
                Octaves(2, 0.5, 0.5, 0.5, 1.0, 1.0, float("inf")), Octaves(2, 0.5, 0.5, 0.5, similarity=1.5),
                Octaves(2, 0.5, 0.5, 0.5, similarity=-0.1), Octaves(2, 0.5, 0.5, 0.5, similarity_power=3)):
        with pytest.raises(CloudError):
            bad.validated()
    for count in (0, MAX_OCTAVES + 1, 2.5, True):
        with pytest.raises(CloudError, match="scattering_octaves"):
            SceneSettings(scattering_octaves=count).validated()
    assert octaves_for(RenderSettings()) is SINGLE
    assert octaves_for(RenderSettings(multiple_scattering=True, scattering_octaves=2)) == replace(FITTED, count=2)
    assert FITTED_WITHOUT_VIEW.validated() is FITTED_WITHOUT_VIEW and FITTED_WITHOUT_VIEW.view_similarity == 0.0
    assert octaves_for(RenderSettings(gather_mode="PAPER", multiple_scattering=True)) == FITTED_WITHOUT_VIEW
    assert octaves_for(RenderSettings(gather_mode="PAPER")) is SINGLE


def test_octaves_off_is_single_scattering(isotropic):
    """Off (the default) and one octave are single scattering: the CPU reference exactly, and the
    GPU gathers exactly the image of one octave whatever the constants (and, measured on 4.5
    and 5.3, bit for bit the images of the commit before the octaves, 72fb26b)."""
    particles, view, single, _ = isotropic
    assert np.array_equal(render_continuous(particles, LIGHTS, view, octaves=SINGLE), single)
    assert not SceneSettings().multiple_scattering and not RenderSettings().multiple_scattering
    blocks = configs.cloud_blocks(CASE)
    renderer = CloudRenderer()
    try:
        for mode in ("VOLUME", "PAPER"):
            off = renderer.render(blocks, LIGHTS, view, RenderSettings(gather_mode=mode)).image
            one = renderer.render(blocks, LIGHTS, view, RenderSettings(gather_mode=mode, multiple_scattering=True,
                                                                      scattering_octaves=1)).image
            assert off[..., 3].max() > 0.5 and np.array_equal(off, one)
    finally:
        renderer.free()


def test_gpu_similarity_is_todays_octaves_at_g0(monkeypatch):
    """Both gathers at g = 0: the fitted octaves' image is bit for bit the one without the
    similarity scaling (octaves.glsl octave_similarity is exactly 1 there)."""
    from impostor_clouds.core import octaves as octave_module
    blocks = configs.cloud_blocks(replace(CASE, anisotropy=0.0))
    view = view_of("PERSP", size=32, eye=(0.0, -6.0, 0.5))
    strong = replace(FITTED, similarity=1.0, similarity_power=1, similar_phase=True)
    renderer = CloudRenderer()
    try:
        for mode in ("VOLUME", "PAPER"):
            settings = RenderSettings(gather_mode=mode, multiple_scattering=True)
            images = []
            for model in (_without_similarity(FITTED), FITTED, strong):
                monkeypatch.setattr(octave_module, "FITTED", model)
                monkeypatch.setattr(octave_module, "FITTED_WITHOUT_VIEW", model)
                images.append(renderer.render(blocks, LIGHTS, view, settings).image)
            assert images[0][..., :3].max() > 0.0
            assert np.array_equal(images[0], images[1]) and np.array_equal(images[0], images[2])
    finally:
        renderer.free()


SIMILARITY_GAIN_BOUNDS = {("light", "VOLUME"): 0.01, ("light", "PAPER"): 0.098, ("view", "VOLUME"): 0.01}


@pytest.mark.parametrize("form, mode", list(SIMILARITY_GAIN_BOUNDS))
def test_gpu_similarity_gain_matches_the_reference(form, mode, monkeypatch):
    """At g = 0.8 the similarity's gain (its image over the same octaves without it) on the
    gathers against the CPU reference's: the GPU mirror scales the same octaves by the same
    factors. ``light``: s = 1, m = 2 and the g' phase (octaves.glsl octave_similarity); ``view``:
    the fitted view similarity (octave_view_gain; VOLUME only, PAPER reads none). CASE at g 0.8,
    32 x 32, llvmpipe 4.5 and 5.3, the gains: light: reference x 1.175, VOLUME 1.173 (0.2 %
    apart), PAPER 1.252 (6.5 %: its block samples' light optical depths differ from the
    reference's, and the similarity scales them); view: reference 1.206, VOLUME 1.204 (0.1 %).
    Bounds: 1 % (VOLUME) and 1.5 x PAPER's measured."""
    from impostor_clouds.core import octaves as octave_module
    blocks = configs.cloud_blocks(replace(CASE, anisotropy=0.8))
    particles = expand_particles(blocks)
    view = view_of("PERSP", size=32, eye=(0.0, -6.0, 0.5))
    base = _without_similarity(FITTED)
    strong = (replace(base, similarity=1.0, similarity_power=2, similar_phase=True) if form == "light"
              else replace(base, view_similarity=FITTED.view_similarity, similarity_power=FITTED.similarity_power))
    sums, reference = [], []
    renderer = CloudRenderer()
    try:
        for model in (base, strong):
            monkeypatch.setattr(octave_module, "FITTED", model)
            monkeypatch.setattr(octave_module, "FITTED_WITHOUT_VIEW", model)
            settings = RenderSettings(gather_mode=mode, multiple_scattering=True)
            sums.append(renderer.render(blocks, LIGHTS, view, settings).image[..., :3].astype(np.float64).sum())
            reference.append(render_continuous(particles, LIGHTS, view, octaves=model)[..., :3].sum())
    finally:
        renderer.free()
    gain, reference_gain = sums[1] / sums[0], reference[1] / reference[0]
    assert reference_gain > 1.05 and abs(gain / reference_gain - 1.0) < SIMILARITY_GAIN_BOUNDS[(form, mode)]


# GPU against the CPU reference, both with the gather's fitted octaves (octaves_for: VOLUME
# FITTED, with the view similarity; PAPER FITTED_WITHOUT_VIEW; with the build-up: the gathers'
# OCTAVES_BEHIND variant), on CASE at 32 x 32 (llvmpipe, 4.5 and 5.3): the octaves multiply the
# energy by 4.05 (VOLUME) and 3.67 (PAPER) where the reference's grows 4.12 and 3.85 (1.7 and
# 4.4 % apart); rel. RMSE against the reference 0.045 / 0.261. Bounds: the gain within 10 %,
# the error 1.2 x measured.
GAIN_BOUNDS = {"VOLUME": 0.10, "PAPER": 0.10}
GPU_BOUNDS = {"VOLUME": 0.054, "PAPER": 0.315}


def _octave_images(mode, lights):
    """CASE at 32 x 32 lit by ``lights``: the continuous reference and the ``mode`` gather, each
    without and with the fitted octaves, and the gather's and the reference's energy gains."""
    blocks = configs.cloud_blocks(CASE)
    particles = expand_particles(blocks)
    view = view_of("PERSP", size=32, eye=(0.0, -6.0, 0.5))
    reference_off = render_continuous(particles, lights, view)
    # Each gather's own octaves (core/octaves.octaves_for: PAPER takes FITTED_WITHOUT_VIEW).
    reference_on = render_continuous(particles, lights, view, octaves=octaves_for(
        RenderSettings(gather_mode=mode, multiple_scattering=True)))
    renderer = CloudRenderer()
    try:
        off = renderer.render(blocks, lights, view, RenderSettings(gather_mode=mode)).image
        on = renderer.render(blocks, lights, view, RenderSettings(gather_mode=mode, multiple_scattering=True)).image
    finally:
        renderer.free()
    gain = on[..., :3].sum() / off[..., :3].sum()
    reference_gain = reference_on[..., :3].sum() / reference_off[..., :3].sum()
    return reference_on, off, on, gain, reference_gain


@pytest.mark.parametrize("mode", ["VOLUME", "PAPER"])
def test_gpu_octaves_match_the_reference_with_the_same_octaves(mode):
    reference_on, off, on, gain, reference_gain = _octave_images(mode, LIGHTS)
    assert np.array_equal(on[..., 3], off[..., 3])
    assert reference_gain > 2.0 and abs(gain / reference_gain - 1.0) < GAIN_BOUNDS[mode]
    assert _rel_rmse(on, reference_on) < GPU_BOUNDS[mode]


def _stored_view(width, height):
    """The camera Cycles rendered the stored image from (fit_octaves.TEST_SHOT: bench
    cycles_reference.add_camera, lens 50 mm on a 36 mm sensor; Blender's own matrices for it
    agree to 1.1e-6)."""
    shot = fit_octaves.shot_for(fit_octaves.TEST_CASE, fit_octaves.TEST_SHOT)
    assert (shot.width, shot.height) == (width, height)
    fov = 2.0 * math.atan(0.5 * 36.0 / shot.lens)
    return View(look_at(shot.location, shot.target), perspective(fov, 1.0, 0.1, 100.0), width, height)


# Against the stored Cycles image (fit_octaves.TEST_CASE, g 0.4, 32 x 32, 16 bounces, 2 x 1024
# samples: 2.7 % noise in the mean), the continuous reference's rel. RMSE (4.5 and 5.3): single
# scattering 87.5 %, the fitted octaves with build-up and view similarity 23.0 %, the build-up
# octaves shipped before the similarity (c 0.55, no similarity) 27.0 %, the octaves shipped before
# those (n 3, a 0.3, b 0.62, c 0.6, no build-up) 32.7 %. Bounds: the octaves within 3 points (the
# noise) of measured, single scattering at least 0.9 x measured, and both earlier forms above the
# bound (so the test tells the forms apart).
SINGLE_MEASURED = 0.875
FITTED_MEASURED = 0.230
FITTED_MARGIN = 0.03
EARLIER = Octaves(3, 0.3, 0.62, 0.6)
BUILD_UP_ONLY = Octaves(3, 0.45, 1.0, 0.55, 1.0, 0.96, 0.05)


def test_fitted_octaves_against_cycles_with_volume_bounces():
    """The stored Cycles image: single scattering is far from it, the fitted octaves near, nearer
    than the octaves without build-up."""
    stored = np.load(DATA)
    truth = stored["image"]
    view = _stored_view(truth.shape[1], truth.shape[0])
    particles = expand_particles(configs.cloud_blocks(fit_octaves.TEST_CASE))
    error = lambda model: _rel_rmse(render_continuous(particles, fit_octaves.TEST_SHOT.lights(), view,
                                                      octaves=model), truth)
    assert error(None) > SINGLE_MEASURED * 0.9
    assert error(FITTED) < FITTED_MEASURED + FITTED_MARGIN <= min(error(EARLIER), error(BUILD_UP_ONLY))


# With the world's sky lights beside the sun (core/sky.py; the gathers' variant with reversed
# lights and the build-up behind), CASE at 32 x 32, llvmpipe 4.5 and 5.3: energy x 3.55 (VOLUME)
# and 3.20 (PAPER) where the reference's grows 3.60 and 3.48 (1.3 and 8.2 % apart); rel. RMSE
# against it 0.047 / 0.247. Bounds: the gain as GAIN_BOUNDS, the error 1.2 x measured.
SKY_BOUNDS = {"VOLUME": 0.057, "PAPER": 0.296}


@pytest.mark.parametrize("mode", ["VOLUME", "PAPER"])
def test_gpu_octaves_with_sky_light_match_the_reference(mode):
    from impostor_clouds.core.sky import sky_lights
    lights = list(LIGHTS) + sky_lights(np.array([0.2, 0.3, 0.5]))
    reference_on, off, on, gain, reference_gain = _octave_images(mode, lights)
    assert np.all(np.isfinite(on)) and reference_gain > 2.0 and abs(gain / reference_gain - 1.0) < GAIN_BOUNDS[mode]
    assert _rel_rmse(on, reference_on) < SKY_BOUNDS[mode]
