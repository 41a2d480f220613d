"""Stress: extremes of density, size, distance from the origin, block size, particle count,
camera and light placement, phase, slices and impostor resolution, one axis at a time around a
default cloud plus a few combined corners (llvmpipe-sized: 32x32 to 64x64 images).

Every case: every pixel finite, alpha in [0, 1], premultiplied radiance within the energy bound,
the light's optical depth finite, >= 0 and non-decreasing along the light; and the error against
the CPU references where they are affordable, each within its own measurement plus a margin
(MEASURED; printed as the table rows of docs/stability.md: ``pytest tests/test_stress.py -s | grep '^|'``).
"""

from dataclasses import dataclass, replace
import math

import numpy as np
import pytest

from impostor_clouds.core.model import CloudSettings, RenderSettings, SunLight, View
from impostor_clouds.core.octaves import octaves_for
from impostor_clouds.core.optics import LightDepthGrid, henyey_greenstein, sphere_chords
from impostor_clouds.core.particles import (blocks_from_centers, expand_particles, flat_blocks, make_prototypes,
                                            recentred, single_particle_blocks)
from impostor_clouds.core.rays import camera_rays
from impostor_clouds.core.reference_continuous import render_continuous
from impostor_clouds.core.reference_discrete import render_discrete
from impostor_clouds.gpu_shaders.impostor_pass import ImpostorPass
from impostor_clouds.gpu_shaders.light_pass import LightPass
from impostor_clouds.gpu_shaders.renderer import CloudRenderer
from image_measures import interior
from render_inputs import look_at, orthographic, perspective

OBLIQUE = np.array([0.48, 0.6, -0.64])
RADIANCE = np.array([3.0, 2.0, 1.0])
ALBEDO = (0.9, 0.8, 0.7)
# Particles above which a reference is not affordable here (seconds per 48^2 image).
DISCRETE_LIMIT = 25_000
CONTINUOUS_LIMIT = 2_000


@dataclass(frozen=True)
class Case:
    """One stress case: the default cloud (12 blocks of 64 particles, optical radius 0.6 per
    particle, seen from 5 units) with some values changed."""

    name: str
    particles_per_block: int = 64
    blocks: int = 12
    density: float = 4.0            # per unit length at scale 1
    particle_radius: float = 0.15   # at scale 1
    block_radius: float = 0.5       # at scale 1
    spread: float = 0.5             # sigma of the block centres, at scale 1
    scale: float = 1.0              # every length times this, density divided by it
    offset: tuple = (0.0, 0.0, 0.0)  # the whole scene (cloud and camera) moved by this
    camera: str = "OUTSIDE"         # OUTSIDE (5 units away), INSIDE (at the cloud's centre)
    projection: str = "PERSP"
    light: str = "OBLIQUE"          # OBLIQUE, PARALLEL (along the view), ANTIPARALLEL (toward the eye)
    anisotropy: float = 0.3
    slices: int = 16
    impostor_resolution: int = 64
    light_resolution: int = 64
    self_shadowing: bool = False
    multiple_scattering: bool = False
    flat: bool = False              # every particle its own b = 1 block
    size: int = 48

    @property
    def particles(self):
        return self.particles_per_block * self.blocks


def scene_of(case):
    """(blocks, lights, view, settings) of a case."""
    s = case.scale
    cloud = CloudSettings(particles_per_block=case.particles_per_block, block_radius=case.block_radius * s,
                          particle_radius=case.particle_radius * s, density=case.density / s,
                          prototype_count=2, rotations_per_prototype=2, albedo=ALBEDO,
                          anisotropy=case.anisotropy, seed=1)
    offset = np.asarray(case.offset, dtype=float)
    centres = np.random.default_rng(3).normal(0.0, case.spread * s, (case.blocks, 3)) + offset
    blocks = blocks_from_centers(cloud, make_prototypes(cloud), centres)
    if case.flat:
        blocks = flat_blocks(blocks)
    if case.camera == "INSIDE":
        eye, target, near = offset, offset + (0.0, s, 0.0), 0.02 * s
    else:
        eye, target, near = offset + np.array([0.5, -5.0, 1.0]) * s, offset, 0.1 * s
    projection = perspective(1.2 if case.camera == "INSIDE" else 0.6, 1.0, near, 100.0 * s) \
        if case.projection == "PERSP" else orthographic(1.6 * s, 1.6 * s, near, 100.0 * s)
    view = View(look_at(eye, target), projection, case.size, case.size)
    direction = {"OBLIQUE": OBLIQUE / np.linalg.norm(OBLIQUE), "PARALLEL": view.forward,
                 "ANTIPARALLEL": -view.forward}[case.light]
    settings = RenderSettings(slices=case.slices, impostor_resolution=case.impostor_resolution,
                              light_resolution=case.light_resolution, self_shadowing=case.self_shadowing,
                              multiple_scattering=case.multiple_scattering)
    return blocks, [SunLight(direction, RADIANCE)], view, settings


def energy_bound(view, lights, albedo, g):
    """(H, W, 3) upper bound of premultiplied radiance per unit alpha at each pixel.

    Composited back to front, L = sum_j w_j C_j with w_j = alpha_j prod_(k in front)(1 - alpha_k),
    and sum_j w_j = 1 - prod_j (1 - alpha_j) = alpha (the pixel's alpha). Each
    C_j = albedo_j HG(cos_l) E_l T_j S_j with the light and self-shadowing transmittances
    T_j, S_j in [0, 1], and cos_l fixed by the pixel's ray, so L <= alpha max_j albedo_j
    sum_l E_l HG(cos_l, g). Over every pixel this is at most alpha albedo E HG_max with
    HG_max = HG(1, |g|) = (1 + |g|) / (4 pi (1 - |g|)^2).
    """
    _, directions = camera_rays(view)
    bound = np.zeros(directions.shape[:2] + (3,))
    for light in lights:
        bound += np.asarray(light.radiance) * henyey_greenstein(-(directions @ light.direction), g)[..., None]
    return bound * np.asarray(albedo)


def phase_maximum(g):
    return (1.0 + abs(g)) / (4.0 * math.pi * (1.0 - abs(g)) ** 2)


_renderer = CloudRenderer()
_impostor_pass = ImpostorPass()
_light_pass = LightPass()


def light_optical_depths(blocks, light, settings):
    """(S, L, L) optical depth from the light down to slice k = 1..S (the renderer's light pass,
    read back) and the LightMap placing it."""
    impostors = _impostor_pass.render(blocks.prototypes, [light.direction], settings.impostor_resolution,
                                      slot="lights")
    slices = _light_pass.render(blocks, [light], impostors, settings.slices, settings.light_resolution)
    return slices.read(0), slices.maps[0]


def exact_slice_optical_depths(particles, light, light_map, slices, resolution, ks):
    """(len(ks), L, L) exact optical depth from the light down to the depths of slices ``ks`` at
    the light map's texel centres (through every particle, the discrete model's medium)."""
    u0, v0, size = light_map.window
    z0, z1 = light_map.depth_range
    centres = (np.arange(resolution) + 0.5) / resolution * size
    v, u = np.meshgrid(v0 + centres, u0 + centres, indexing="ij")
    frame = np.asarray(light_map.frame)
    grid = LightDepthGrid(particles["positions"], particles["radii"], particles["densities"], light.direction)
    result = []
    for k in ks:
        z = z0 + k * (z1 - z0) / slices
        points = u[..., None] * frame[0] + v[..., None] * frame[1] + z * frame[2]
        result.append(grid.optical_depth(points.reshape(-1, 3)).reshape(resolution, resolution))
    return np.array(result)


def relative_rms(values, exact):
    keep = exact > 1e-3 * max(exact.max(), 1e-300)
    if not np.any(keep):
        return 0.0
    return float(np.sqrt(np.mean((values[keep] - exact[keep]) ** 2)) / np.mean(exact[keep]))


def image_error(image, reference):
    """(relative RMSE of the radiance over the reference's covered pixels, RMSE of alpha,
    relative mean absolute error of alpha)."""
    covered = reference[..., 3] > 1e-3 * max(float(reference[..., 3].max()), 1e-30)
    alpha_rmse = float(np.sqrt(np.mean((image[..., 3] - reference[..., 3]) ** 2)))
    alpha_relative = float(np.abs(image[..., 3] - reference[..., 3]).sum() / max(reference[..., 3].sum(), 1e-30))
    if not np.any(covered):
        return 0.0, alpha_rmse, alpha_relative
    # float64 both: a float32 numerator over 1e-300 (a black reference) made 0 / 0 = NaN.
    radiance = (float(np.sqrt(np.mean((image[covered, :3] - reference[covered, :3]) ** 2)))
                / max(float(np.mean(reference[covered, :3])), 1e-300))
    return radiance, alpha_rmse, alpha_relative


def check_case(case):
    """Render the case, check every invariant, return the measured errors (a dict)."""
    blocks, lights, view, settings = scene_of(case)
    result = _renderer.render(blocks, lights, view, settings)
    image = result.image
    rgb, alpha = image[..., :3], image[..., 3]
    measured = {"gather_blocks": result.counters.get("gather_blocks"),
                "full_screen": result.counters.get("full_screen_blocks")}

    assert np.all(np.isfinite(image)), "non-finite pixels"
    assert alpha.min() >= 0.0 and alpha.max() <= 1.0, f"alpha in [{alpha.min()}, {alpha.max()}]"
    assert rgb.min() >= 0.0, f"negative radiance {rgb.min()}"
    # Multiple scattering: octave i adds at most (b albedo)^i x the bound at its g c^i
    # (core/octaves.py; c <= 1, so its phase maximum is at most g's).
    octave_energy, _, octave_anisotropy = octaves_for(settings).terms(np.asarray(ALBEDO))
    global_bound = (alpha[..., None] * np.asarray(ALBEDO) * RADIANCE * phase_maximum(case.anisotropy)
                    * octave_energy.sum(axis=0))
    assert np.all(rgb <= global_bound * (1.0 + 1e-5) + 1e-30), "radiance above albedo x phase max x radiance"
    # The per-pixel bound holds the phase at the pixel's own ray: it is tight enough to catch a
    # light counted twice or alpha applied twice; float32 phase and ray rounding stay within 1%.
    pixel_bound = alpha[..., None] * sum(energy * energy_bound(view, lights, ALBEDO, case.anisotropy * c)
                                         for energy, c in zip(octave_energy, octave_anisotropy))
    ratio = rgb / np.maximum(pixel_bound, 1e-30)
    measured["bound_ratio"] = float(ratio[alpha > 1e-6].max()) if np.any(alpha > 1e-6) else 0.0
    assert np.all(rgb <= pixel_bound * 1.01 + 1e-30), f"radiance / per-pixel bound up to {ratio.max()}"
    assert alpha.max() > 0.0 or case.density * case.particle_radius < 1e-5, "nothing drawn"

    optical_depth, light_map = light_optical_depths(blocks, lights[0], settings)
    assert optical_depth.shape == (case.slices, case.light_resolution, case.light_resolution)
    assert np.all(np.isfinite(optical_depth)), "non-finite light optical depth"
    assert optical_depth.min() >= 0.0, f"negative light optical depth {optical_depth.min()}"
    # Every slice adds non-negative terms, each non-decreasing in depth; but slices drawn into
    # different atlas tiles (another light pass, another impostor depth layer) are rasterised at
    # other window positions, where interpolation rounds differently. So OD is non-decreasing up to
    # float32 rounding: 1e-4 of itself, or 1e-6 of the map's largest OD at a silhouette texel.
    fall = np.maximum(-np.diff(optical_depth, axis=0), 0.0)
    allowed = 1e-4 * optical_depth[1:] + 1e-6 * optical_depth.max()
    measured["od_fall"] = float(fall.max() / max(optical_depth.max(), 1e-30)) if fall.size else 0.0
    assert np.all(fall <= allowed), f"light optical depth falls along the light by {fall.max()}"
    measured["max_light_od"] = float(optical_depth.max())

    particles = expand_particles(blocks) if case.particles <= DISCRETE_LIMIT else None
    if particles is not None:
        ks = sorted({max(1, case.slices // 2), case.slices})
        exact = exact_slice_optical_depths(particles, lights[0], light_map, case.slices,
                                           case.light_resolution, ks)
        measured["light_od_total"] = relative_rms(optical_depth[-1], exact[-1])
        measured["light_od_middle"] = relative_rms(optical_depth[ks[0] - 1], exact[0])
        discrete = render_discrete(particles, lights, view, self_shadowing=case.self_shadowing)
        measured["discrete"], measured["alpha_rmse"], measured["alpha_rel"] = image_error(image, discrete)
        # The continuous integral splits rays at one optical depth and its light lookups grow with
        # the particles per light-map cell: only thin clouds of particles smaller than a block.
        affordable = case.density * case.particle_radius <= 5.0 and case.particle_radius <= case.block_radius
        if case.particles <= CONTINUOUS_LIMIT and not case.self_shadowing and affordable:
            measured["continuous"] = image_error(image, render_continuous(particles, lights, view))[0]
    return measured


def _fmt(value):
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.3g}"
    return str(value)


def report(case, measured):
    """A docs/stability.md table row."""
    columns = ("discrete", "continuous", "alpha_rmse", "alpha_rel", "light_od_total", "light_od_middle", "max_light_od",
               "od_fall", "bound_ratio", "full_screen")
    print(f"| {case.name} | {case.particles} | " + " | ".join(_fmt(measured.get(c)) for c in columns) + " |")


DEFAULT = Case("default")
CASES = [
    DEFAULT,
    # Density per unit length (optical radius of a particle 6e-7 .. 1.5e3).
    replace(DEFAULT, name="density 1e-6", density=1e-6),
    replace(DEFAULT, name="density 1e-2", density=1e-2),
    replace(DEFAULT, name="density 1e2", density=1e2),
    replace(DEFAULT, name="density 1e4", density=1e4),
    # Particle radius 1e-4 .. 1e3: the whole scene scaled, density inversely (same optical depths).
    replace(DEFAULT, name="radius 1e-4 (scene x6.7e-4)", scale=1e-4 / 0.15),
    replace(DEFAULT, name="radius 1e3 (scene x6.7e3)", scale=1e3 / 0.15),
    # Particle radius alone against the block: far below an impostor texel, far above the block.
    replace(DEFAULT, name="particle 1e-3 in block 0.5", particle_radius=1e-3, density=600.0),
    replace(DEFAULT, name="particle 2 in block 0.5", particle_radius=2.0, density=0.02, particles_per_block=16,
            blocks=4, spread=0.2),
    # b from 1 to 10000.
    replace(DEFAULT, name="b = 1 (flat, 768 blocks)", flat=True),
    replace(DEFAULT, name="b = 10000, 2 blocks", particles_per_block=10000, blocks=2, density=0.1,
            particle_radius=0.05),
    # N = 1,000,000 (GPU only).
    replace(DEFAULT, name="N = 1e6 (100 x 10000)", particles_per_block=10000, blocks=100, density=0.1,
            particle_radius=0.05, spread=0.8),
    # The camera inside the cloud, blocks across the near plane.
    replace(DEFAULT, name="camera inside", camera="INSIDE", density=0.5),
    # Light along and against the view; strong forward and backward scattering.
    replace(DEFAULT, name="light parallel", light="PARALLEL"),
    replace(DEFAULT, name="light antiparallel", light="ANTIPARALLEL"),
    replace(DEFAULT, name="g = -0.99", anisotropy=-0.99),
    replace(DEFAULT, name="g = 0.99", anisotropy=0.99),
    # Slices and impostor resolution.
    replace(DEFAULT, name="slices 8", slices=8),
    replace(DEFAULT, name="slices 64", slices=64),
    replace(DEFAULT, name="impostor 8", impostor_resolution=8),
    replace(DEFAULT, name="impostor 1024", impostor_resolution=1024),
    replace(DEFAULT, name="light map 8", light_resolution=8),
    replace(DEFAULT, name="light map 1024", light_resolution=1024),
    # Combined corners.
    replace(DEFAULT, name="g 0.99 antiparallel, ortho", anisotropy=0.99, light="ANTIPARALLEL", projection="ORTHO"),
    replace(DEFAULT, name="g -0.99 parallel", anisotropy=-0.99, light="PARALLEL"),
    replace(DEFAULT, name="dense, inside, slices 8", density=1e3, camera="INSIDE", slices=8),
    replace(DEFAULT, name="thin, impostor 8, slices 64", density=1e-2, impostor_resolution=8, slices=64),
    replace(DEFAULT, name="dense, self-shadow, multiple scattering", density=1e2, self_shadowing=True,
            multiple_scattering=True),
    replace(DEFAULT, name="radius 1e3, inside, g 0.99", scale=1e3 / 0.15, camera="INSIDE", density=0.5,
            anisotropy=0.99),
]


# The errors each case measured (bpy 5.3.1 and 4.5.17, llvmpipe, 48x48, the RenderSettings of
# scene_of with the renderer's default gather, VOLUME; docs/stability.md prints the same table).
# Against the discrete reference VOLUME is far off where the discrete model is far from the
# medium (dense, self-shadowed particles lit at their centres: 21, against 1.49 for PAPER). None:
# not measured (no reference affordable). A case fails when an error exceeds its own measurement
# x 1.25 + 0.01: 25 % for a change of driver or numpy rounding, 0.01 for the errors near 0.
MEASURED_COLUMNS = ("discrete", "continuous", "alpha_rmse", "alpha_rel", "light_od_total", "light_od_middle")
MEASURED = {
    "default": (0.63, 0.361, 0.0809, 0.042, 0.0148, 0.0224),
    "density 1e-6": (0.0945, 0.0945, 1.44e-07, 0.0641, 0.0148, 0.0224),
    "density 1e-2": (0.0945, 0.0944, 0.0014, 0.0636, 0.0148, 0.0224),
    "density 1e2": (1.51, None, 0.158, 0.0527, 0.0148, 0.0224),
    "density 1e4": (1.67, None, 0.171, 0.0576, 0.0148, 0.0224),
    "radius 1e-4 (scene x6.7e-4)": (0.63, 0.361, 0.0809, 0.042, 0.0148, 0.0224),
    "radius 1e3 (scene x6.7e3)": (0.63, 0.361, 0.0809, 0.042, 0.0148, 0.0224),
    "particle 1e-3 in block 0.5": (1.11, 1.11, 0.014, 1.37, 1.02, 1.02),
    "particle 2 in block 0.5": (4.05, None, 0.00235, 0.00115, 0.00344, 0.00649),
    "b = 1 (flat, 768 blocks)": (0.524, 0.131, 0.00523, 0.00107, 0.00489, 0.0052),
    "b = 10000, 2 blocks": (0.0713, None, 0.008, 0.0302, 0.0156, 0.042),
    "N = 1e6 (100 x 10000)": (None, None, None, None, None, None),
    "camera inside": (0.43, 0.271, 0.053, 0.0642, 0.0148, 0.0224),
    "light parallel": (0.563, 0.292, 0.0809, 0.042, 0.0161, 0.0431),
    "light antiparallel": (1.71, 0.938, 0.0809, 0.042, 0.0161, 0.0179),
    "g = -0.99": (0.698, 0.373, 0.0809, 0.042, 0.0148, 0.0224),
    "g = 0.99": (0.632, 0.365, 0.0809, 0.042, 0.0148, 0.0224),
    # The fewest light slices offered (core/model.py MIN_LIGHT_SLICES; 1 slice measured 1.03 /
    # 0.875 against the references before the minimum).
    "slices 8": (0.558, 0.2, 0.021, 0.0106, 0.0148, 0.0224),
    "slices 64": (0.633, 0.364, 0.0809, 0.042, 0.0148, 0.0224),
    "impostor 8": (0.668, 0.393, 0.129, 0.0925, 0.146, 0.151),
    "impostor 1024": (0.634, 0.369, 0.0821, 0.0412, 0.000877, 0.0145),
    "light map 8": (0.675, 0.556, 0.0809, 0.042, 0.0155, 0.0243),
    "light map 1024": (0.638, 0.366, 0.0809, 0.042, 0.0162, 0.0227),
    "g 0.99 antiparallel, ortho": (1.26, 0.244, 0.012, 0.00608, 0.0161, 0.0179),
    # Light from the camera, g -0.99: the lit front rim is everything. The light slices' monotone
    # cubic lookup (issue 10) brought it to 0.896 from continuous (bound kept at 1.41) and to 3.04
    # from the discrete reference (2.04 before), which lights each particle at its centre, deeper.
    "g -0.99 parallel": (3.04, 1.41, 0.0809, 0.042, 0.0161, 0.0431),
    "dense, inside, slices 8": (0, None, 0, 0, 0.0148, 0.0224),
    "thin, impostor 8, slices 64": (0.149, 0.148, 0.00228, 0.11, 0.146, 0.151),
    # Against the single-scattering discrete reference with the octaves on (21 before them, 61.9
    # with the octaves before their build-up: b 0.62 then, 1.0 now, so more light deep inside).
    "dense, self-shadow, multiple scattering": (91.7, None, 0.158, 0.0527, 0.0148, 0.0224),
    "radius 1e3, inside, g 0.99": (0.474, 0.308, 0.053, 0.0642, 0.0148, 0.0224),
}


def error_bound(measured):
    return measured * 1.25 + 0.01


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_stress_case(case):
    measured = check_case(case)
    report(case, measured)
    expected = dict(zip(MEASURED_COLUMNS, MEASURED[case.name]))
    for column, value in expected.items():
        if value is None:
            assert column not in measured, f"{column} measured now: add its value to MEASURED"
            continue
        assert measured[column] <= error_bound(value), \
            f"{column} {measured[column]:.3g} above {error_bound(value):.3g} (measured {value})"


def test_every_stress_case_has_its_measured_errors():
    assert [c.name for c in CASES] == list(MEASURED)


# -- precision -------------------------------------------------------------------------------------

FAR = (1e5, -1e5, 1e5)


def test_camera_inside_the_cloud_sees_every_block_it_is_in():
    # The impostor direction camera -> bounds centre pointed behind the camera here: 48 holes.
    case = replace(DEFAULT, name="inside", camera="INSIDE", density=0.5)
    blocks, lights, view, settings = scene_of(case)
    result = _renderer.render(blocks, lights, view, settings)
    reference = render_discrete(expand_particles(blocks), lights, view)
    assert result.counters["full_screen_blocks"] > 0   # blocks do cross the near plane
    holes = (result.image[..., 3] < 0.5) & (reference[..., 3] > 0.9)
    assert not holes.any(), f"{holes.sum()} pixels opaque in the reference are (nearly) empty"


def max_difference(image, reference):
    """(largest alpha difference, largest radiance difference over the largest radiance)."""
    return (float(np.abs(image[..., 3] - reference[..., 3]).max()),
            float(np.abs(image[..., :3] - reference[..., :3]).max() / reference[..., :3].max()))


def test_far_from_origin_matches_the_cloud_at_the_origin():
    # Unrecentred, float32 kept 6e-3 units at 1e5: alpha off by up to 1.0, radiance by 94 %.
    near = _renderer.render(*scene_of(DEFAULT)).image
    far = _renderer.render(*scene_of(replace(DEFAULT, offset=FAR))).image
    alpha, radiance = max_difference(far, near)
    assert alpha < 1e-3 and radiance < 1e-3


def test_recentred_far_cloud_matches_the_cloud_at_the_origin():
    images = []
    for offset in ((0.0, 0.0, 0.0), FAR):
        blocks, lights, view, settings = scene_of(replace(DEFAULT, offset=offset))
        moved, moved_view, origin = recentred(blocks, view)
        assert np.allclose(origin, np.asarray(offset) + 0.5 * (blocks.centers.min(0) + blocks.centers.max(0))
                           - np.asarray(offset), rtol=1e-12, atol=1e-9)
        # Translating world and camera together changes no view depth.
        assert np.allclose(moved_view.view_matrix @ np.append(moved.centers[0], 1.0),
                           np.asarray(view.view_matrix) @ np.append(blocks.centers[0], 1.0), atol=1e-9)
        images.append(_renderer.render(moved, lights, moved_view, settings).image)
    alpha, radiance = max_difference(images[1], images[0])
    print(f"1e5 from the origin, recentred: max alpha difference {alpha:.2g}, radiance {radiance:.2g}")
    assert alpha < 1e-5 and radiance < 1e-5


def test_impostor_depths_are_relative_to_the_block_centre():
    blocks, lights, view, settings = scene_of(replace(DEFAULT, offset=FAR))
    impostors = _impostor_pass.render(blocks.prototypes, [lights[0].direction], 64, slot="lights")
    assert impostors.texture.format == "RGBA32F"
    for index, prototype in enumerate(blocks.prototypes):
        texels = impostors.read(0, index)
        covered = texels[..., 3] > 0
        front, back = texels[covered, 1] / texels[covered, 3], texels[covered, 2] / texels[covered, 3]
        # Local units about the centre: within the extent, whatever the block's world position.
        assert np.all(np.abs(front) <= prototype.extent * (1 + 1e-6))
        assert np.all(np.abs(back) <= prototype.extent * (1 + 1e-6))
        assert np.all(back >= front)


def test_light_optical_depth_is_accumulated_in_float32_not_transmittance_multiplied():
    case = replace(DEFAULT, density=1e2)
    blocks, lights, view, settings = scene_of(case)
    optical_depth, light_map = light_optical_depths(blocks, lights[0], settings)
    assert _light_pass.render(blocks, lights, _impostor_pass.render(
        blocks.prototypes, [lights[0].direction], 64, slot="lights"), 16, 64).banks[0].format == "RGBA32F"
    exact = exact_slice_optical_depths(expand_particles(blocks), lights[0], light_map, case.slices,
                                       case.light_resolution, [case.slices])[0]
    # Far beyond where a float32 transmittance is 0 (exp(-87.3) is the smallest normal float)...
    deep = exact > 100.0
    assert deep.sum() > 100
    # ... the optical depth still matches the exact sum there (impostor sampling error only).
    error = relative_rms(np.where(deep, optical_depth[-1], 0.0), np.where(deep, exact, 0.0))
    print(f"dense cloud: {deep.sum()} light texels with OD > 100 (max {exact.max():.0f}), "
          f"relative RMS error {error:.3g}")
    assert error < 0.025   # measured 0.012 (bpy 4.5.17 and 5.3.1, llvmpipe) x 1.25 + 0.01
    # Added up, not composited: the blocks' order does not matter (to float32 rounding).
    order = np.arange(len(blocks))[::-1]
    reversed_blocks = replace(blocks, centers=blocks.centers[order], scales=blocks.scales[order],
                              prototype_ids=blocks.prototype_ids[order],
                              density_scales=blocks.density_scales[order], albedo=blocks.albedo[order],
                              anisotropy=blocks.anisotropy[order])
    reversed_depth, _ = light_optical_depths(reversed_blocks, lights[0], settings)
    assert np.all(np.abs(reversed_depth - optical_depth) <= 1e-5 * np.maximum(optical_depth, 1.0))


def float16(values):
    return np.asarray(values, dtype=np.float32).astype(np.float16).astype(np.float64)


def light_line_contributions(blocks, light_map, resolution, step=2):
    """(texels, particles) optical depth of each particle along the light line through every
    ``step``-th light-map texel centre (each axis), in instance order (the order blending adds them)."""
    particles = expand_particles(blocks)
    u0, v0, size = light_map.window
    centres = (np.arange(0, resolution, step) + 0.5) / resolution * size
    v, u = np.meshgrid(v0 + centres, u0 + centres, indexing="ij")
    frame = np.asarray(light_map.frame)
    origins = (u[..., None] * frame[0] + v[..., None] * frame[1] + light_map.depth_range[0] * frame[2]).reshape(-1, 3)
    t0, t1 = sphere_chords(origins, np.broadcast_to(frame[2], origins.shape), particles["positions"],
                           particles["radii"])
    return (t1 - t0) * particles["densities"][None, :]


FLOAT16_CASES = {"default": DEFAULT, "thin": replace(DEFAULT, density=1e-2),
                 "dense": replace(DEFAULT, density=1e2),
                 "b = 10000": replace(DEFAULT, particles_per_block=10000, blocks=2, density=0.1,
                                      particle_radius=0.05)}


@pytest.mark.parametrize("name", FLOAT16_CASES)
def test_float16_targets_against_float32(name):
    """What RGBA16F targets would cost, emulated with numpy on this renderer's float32 light
    slices and on the per-particle contributions blending adds up (docs/stability.md)."""
    case = FLOAT16_CASES[name]
    blocks, lights, view, settings = scene_of(case)
    optical_depth, light_map = light_optical_depths(blocks, lights[0], settings)
    optical_depth = optical_depth.astype(np.float64)
    transmittance = np.exp(-optical_depth)
    lit = transmittance > 1e-30
    # Storing OD in half: T = exp(-half(OD)).
    od_half = np.exp(-float16(optical_depth))
    # Storing T in half: underflows (subnormal below OD 9.7, zero beyond 17.3).
    t_half = float16(transmittance)
    # Accumulating in half: every blend rounds the running sum (or product) to half.
    contributions = light_line_contributions(blocks, light_map, case.light_resolution)
    exact = contributions.sum(axis=1)
    # accumulate (unlike reduce, which sums pairwise) rounds after every step, as blending does.
    sum_half = np.add.accumulate(contributions.astype(np.float16), axis=1, dtype=np.float16)[:, -1]
    sum_single = np.add.accumulate(contributions.astype(np.float32), axis=1, dtype=np.float32)[:, -1]
    product_half = np.multiply.accumulate(np.exp(-contributions).astype(np.float16), axis=1,
                                          dtype=np.float16)[:, -1]
    keep = exact > 1e-3 * exact.max()

    def relative(values, truth):
        return float(np.max(np.abs(values[keep] - truth[keep]) / truth[keep]))

    exact_t = np.exp(-exact)
    shown = exact_t > 1e-30
    measured = {
        "max OD": optical_depth.max(),
        "OD half: T abs": np.abs(od_half - transmittance).max(),
        "OD half: T rel": float(np.max(np.abs(od_half - transmittance)[lit] / transmittance[lit])),
        "T half: T abs": np.abs(t_half - transmittance).max(),
        "T half: zeroed texels": int(np.count_nonzero((t_half == 0) & lit)),
        "sum half: OD rel": relative(sum_half.astype(np.float64), exact),
        "sum single: OD rel": relative(sum_single.astype(np.float64), exact),
        "product half: T abs": float(np.abs(product_half.astype(np.float64) - exact_t).max()),
        "product half: T rel": float(np.max(np.abs(product_half.astype(np.float64) - exact_t)[keep & shown]
                                            / exact_t[keep & shown])),
    }
    print(f"| {name} | " + " | ".join(f"{value:.3g}" for value in measured.values()) + " |")
    # A half OD keeps transmittance within half's spacing near 1 (2^-11 relative of OD <= 1 ...
    assert measured["OD half: T abs"] < 2e-4
    # ... and a float32 sum of the same contributions is 1e4 times closer than a half sum.
    assert measured["sum single: OD rel"] < 1e-6 < 1e-4 < measured["sum half: OD rel"]
    if optical_depth.max() > 17.4:
        assert measured["T half: zeroed texels"] > 0


@pytest.mark.parametrize("density", [1e-7, 1e-6])
def test_faint_particle_alpha_keeps_its_precision(density):
    # 1 - exp(-od) in float32 was off by 10 % at od 1e-6 and 89 % at 1e-7 (gather_pass.opacity).
    blocks = single_particle_blocks([[0.0, 0.0, 0.0]], [0.6], [density], ALBEDO, 0.0)
    view = View(look_at((0.0, -5.0, 0.0), (0.0, 0.0, 0.0)), orthographic(1.0, 1.0, 0.1, 100.0), 48, 48)
    light = SunLight(OBLIQUE / np.linalg.norm(OBLIQUE), RADIANCE)
    image = _renderer.render(blocks, [light], view, RenderSettings(impostor_resolution=128,
                                                                   self_shadowing=False)).image
    reference = render_discrete(expand_particles(blocks), [light], view)
    inner = interior(reference[..., 3], margin=2)
    assert inner.sum() > 200
    assert np.max(np.abs(image[inner, 3] / reference[inner, 3] - 1.0)) < 1e-3
