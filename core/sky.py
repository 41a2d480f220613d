"""World (sky) light: a uniform world as a few virtual lights that reuse the sun's machinery.

A world of uniform radiance W lights a point of the medium with ``sigma_s int p(w) W T(w) dw``
over the whole sphere. The model is a quadrature of that integral over a few fixed directions
(the octahedron's six by default): each a virtual light travelling along its direction, lit
through the light slices like a sun, with strength ``W x 4 pi / n`` (``n`` lights share the
sphere), its optical depth times ``optical_depth_scale`` k (1 measures best with six directions:
docs/benchmarks.md "World light") and its phase's g times ``anisotropy_scale`` c (0.6, fitted;
0 would be isotropic, ``1 / (4 pi)``: the phase averaged over a sixth of the sphere is flatter
than HG itself). Unattenuated the lights sum to ``sigma_s W``, the exact in-scattering of a uniform world (no
ground: the world below lights the cloud too, as in Cycles).

The delta-Eddington split (Joseph et al. 1976; ``sky_lights``' default, ``split_anisotropy_scale``):
six directions cannot hold a strongly forward lobe (g 0.8: 30.8 % from Cycles with g x 0.6), so
HG(g) is taken as ``f delta + (1 - f) HG(g')``, f = g^2, g' = g / (1 + g). The six lights carry the
(1 - f) part with g' x c' (SKY_SPLIT_ANISOTROPY_SCALE); the delta part of a uniform world is exact
and needs no light: at a point it brings ``sigma_s f W T_back`` (the world straight behind, through
the optical depth behind the point), so along a ray of total optical depth tau it sums to ``W f
albedo tau e^-tau`` (``forward_scattering``; with octaves each octave's transport). Where the ray
ends on a scene surface the world behind is hidden: the delta part is 0 there. Measured against
Cycles (docs/benchmarks.md "World light"): forward g 0.8 30.8 -> 11.7 % world only, held-out g 0.5
17.5 -> 9.4 %; g = 0 (f = 0) unchanged. The VOLUME gather and the continuous reference use it; the
PAPER gather composites blocks back to front, cannot know the optical depth behind a block, and
keeps the plain model (``anisotropy_scale``).

Opposite directions share one set of light slices (``shared_slice_sets``): the light travelling
along -d sees at a point the column's total optical depth less what the +d light sees there, so
the octahedron's six take three slice sets (up and down one), the tetrahedron's four four. The
renderer keeps each set on its own (core/reuse.py light_slice_key): turning a sun redraws only
that sun's, and the sky's stay while the world light is turned off and on.
"""

from dataclasses import dataclass

import numpy as np

from .model import CloudError

# Optical depth scale of the sky lights, fitted against Cycles 4.5 with a uniform world (no sun,
# and with the sun) on the benchmark's sparse and dense clouds (bench/sky_validation.py,
# docs/benchmarks.md "World light"): with six directions 0.9 / 1.0 / 1.1 give 8.3 / 4.3 / 6.8 %
# (sparse) and 13.4 / 12.3 / 14.0 % (dense), world only.
SKY_OPTICAL_DEPTH_SCALE = 1.0

# The directions the sky lights travel along, the largest set first: the octahedron's six (down:
# the sky above; up: the world below; and the four horizontal ones), the tetrahedron's four (one
# straight down), straight down and up. Measured against Cycles (docs/benchmarks.md "World
# light"): uniform world, no sun, relative RMSE of the continuous reference with the model, sparse
# / dense cloud: 4.3 / 12.3 % (six), 6.9 / 19.3 % (four), 15.1 / 30.7 % (two).
OCTAHEDRON = tuple(np.array(d, dtype=float) for d in
                   ((0, 0, -1), (0, 0, 1), (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0)))
TETRAHEDRON = tuple(np.array(d) / np.linalg.norm(d) for d in
                    ((0.0, 0.0, -1.0), (np.sqrt(8) / 3, 0.0, 1 / 3), (-np.sqrt(2) / 3, np.sqrt(2 / 3), 1 / 3),
                     (-np.sqrt(2) / 3, -np.sqrt(2 / 3), 1 / 3)))
UP_DOWN = (np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 1.0]))
DIRECTION_SETS = (OCTAHEDRON, TETRAHEDRON, UP_DOWN)
SKY_DIRECTIONS = OCTAHEDRON


def sky_directions(free_lights):
    """The largest of DIRECTION_SETS with at most ``free_lights`` lights (the renderer's light
    slots the suns leave), () when even two do not fit."""
    return next((d for d in DIRECTION_SETS if len(d) <= free_lights), ())


# Anisotropy scale of the sky lights without the split (the PAPER gather's, and SkyLights made with
# split_anisotropy_scale None), fitted on the forward cloud (g 0.8, backlit): 0 (isotropic)
# 62.8 %, 0.5: 33.4 %, 0.6: 30.8 %, 0.7: 31.8 % relative RMSE against Cycles (uniform world, six
# directions); held out, a sparse cloud of g 0.5: 37.3 % isotropic, 17.5 % at 0.6.
SKY_ANISOTROPY_SCALE = 0.6

# With the delta-Eddington split (SkyLight.split_anisotropy_scale): the scale c' of the remaining
# HG's g' = g / (1 + g), fitted on the forward cloud only (bench/sky_validation.py --split, the
# continuous reference against the stored Cycles results, world only / sun + world, k 1): c' 0.6
# 12.4 / 6.0 %, 0.7 12.0 / 5.8 %, 0.8 11.7 / 5.7 %, 0.85 11.7 / 5.7 % (least squares), 0.9 11.7 /
# 5.7 %, 1.0 12.0 / 5.7 %, 1.2 13.5 / 6.0 %, 1.4 16.4 / 6.7 %; k 0.9 and 1.1 no better (12.2 and
# 11.7 % at best). Held out, sparse g 0.5: 17.5 / 12.9 % without the split, 9.4 / 7.0 % with it.
SKY_SPLIT_ANISOTROPY_SCALE = 0.85

# The sky's light maps are drawn at 1 / SKY_LIGHT_MAP_SCALE of the suns' texel density (their
# window that much wider: gpu_shaders/light_pass.py): the sky light is smooth. Measured against
# the stored Cycles results (bench/sky_validation.py --map-scales; light resolution 128, 64 px,
# VOLUME), world only relative RMSE sparse / dense / forward / held-out g 0.5 at scale 1: 13.1 /
# 36.0 / 36.7 / 24.7 %; 2: 13.1 / 35.4 / 36.6 / 24.6 %; 4: 13.0 / 34.4 / 36.2 / 24.3 %; 8: 13.0 /
# 34.1 / 36.0 / 24.6 %; 16: 14.1 / 38.4 / 36.7 / 29.0 %. The sky's light pass (full frame, world
# only) 97 / 37 / 16 / 15 / 12 ms. 4: no case worse than the suns' density, 4 to 6x cheaper, and
# twice as fine as where it breaks.
SKY_LIGHT_MAP_SCALE = 4.0


@dataclass(frozen=True)
class SkyLight:
    """One share of a uniform world, lit like a sun (light slices along ``direction``) but with
    its optical depth scaled by ``optical_depth_scale`` and its phase's g by ``anisotropy_scale``
    (0: isotropic)."""

    direction: np.ndarray           # (3,) unit vector the light travels along
    radiance: np.ndarray            # (3,) world radiance x the solid angle this light stands for
    optical_depth_scale: float = SKY_OPTICAL_DEPTH_SCALE
    anisotropy_scale: float = SKY_ANISOTROPY_SCALE
    # The delta-Eddington split (forward_split): None, the plain model above (the PAPER gather's
    # always); a number c', this light takes the (1 - f) part with g' x c' and the split's
    # forward delta adds the rest (VOLUME gather, continuous reference).
    split_anisotropy_scale: float = None


def world_radiance(colour, strength=1.0):
    """(3,) radiance of a uniform world of RGB(A) ``colour`` x ``strength``, or CloudError."""
    rgb = np.asarray(colour, dtype=float).reshape(-1)[:3]
    value = rgb * float(strength)
    if rgb.shape != (3,) or not np.all(np.isfinite(value)) or np.any(value < 0):
        raise CloudError(f"the world's colour {tuple(np.asarray(colour).reshape(-1))} x strength {strength} "
                         "is not a finite colour of at least 0: set the world's Background colour and strength")
    return value


def sky_lights(radiance, directions=SKY_DIRECTIONS, optical_depth_scale=SKY_OPTICAL_DEPTH_SCALE,
               anisotropy_scale=SKY_ANISOTROPY_SCALE, split_anisotropy_scale=SKY_SPLIT_ANISOTROPY_SCALE):
    """SkyLights standing for a uniform world of ``radiance`` (3,): one per direction, each
    4 pi / n of the sphere; [] for a black world. ``split_anisotropy_scale`` None: without the
    delta-Eddington split (the model before it)."""
    radiance = np.asarray(radiance, dtype=float).reshape(3)
    if not np.any(radiance > 0) or not len(directions):
        return []
    if not (np.isfinite(optical_depth_scale) and optical_depth_scale >= 0):
        raise CloudError(f"optical_depth_scale is {optical_depth_scale}: give a finite value of at least 0")
    share = 4.0 * np.pi / len(directions)
    return [SkyLight(direction=np.asarray(d, dtype=float) / np.linalg.norm(d), radiance=radiance * share,
                     optical_depth_scale=float(optical_depth_scale), anisotropy_scale=float(anisotropy_scale),
                     split_anisotropy_scale=None if split_anisotropy_scale is None else float(split_anisotropy_scale))
            for d in directions]


def split_fraction(g):
    """The delta-Eddington split's forward fraction f = g^2 (Joseph et al. 1976) of HG(g), 0 for
    g <= 0 (a backward lobe has no forward peak to take out)."""
    return np.square(np.maximum(np.asarray(g, dtype=float), 0.0))


def split_anisotropy(g):
    """g' = g / (1 + g) of the split's remaining HG, (g - f) / (1 - f); g itself for g <= 0."""
    g = np.asarray(g, dtype=float)
    return np.where(g > 0.0, g / (1.0 + np.maximum(g, 0.0)), g)


def forward_radiance(lights):
    """(3,) the uniform world's radiance W behind the split sky lights among ``lights`` (their
    radiances sum to W x 4 pi), zeros when none is split."""
    split = [np.asarray(light.radiance, dtype=float) for light in lights
             if getattr(light, "split_anisotropy_scale", None) is not None]
    return sum(split, np.zeros(3)) / (4.0 * np.pi)


def forward_transport(optical_depth, extinction=1.0):
    """int_0^tau e^-s e^-(a (tau - s)) ds = e^-(a tau) (1 - e^-((1 - a) tau)) / (1 - a) (tau e^-tau
    at a = 1): the world's light the split's forward delta carries along a ray of total optical
    depth ``optical_depth`` tau, per unit W albedo f, with the light's extinction scaled by a (an
    octave's, core/octaves.py). Along the ray the delta's light at a point has crossed what lies
    behind it and the view what lies in front: their product is the whole ray's."""
    tau = np.asarray(optical_depth, dtype=float)
    a = float(extinction)
    if abs(1.0 - a) < 1e-6:
        return tau * np.exp(-tau)
    return np.exp(-a * tau) * -np.expm1(-(1.0 - a) * tau) / (1.0 - a)


def forward_scattering(optical_depth, world, albedo, g, octaves=None):
    """(..., 3) the split's forward delta toward the eye where a ray of total optical depth
    ``optical_depth`` (...) leaves to the world of radiance ``world`` (3,): W f albedo x
    sum_i (b albedo)^i forward_transport(tau, a^i) over ``octaves`` (None: single scattering),
    for a medium of one ``albedo`` (3,) and ``g`` along the ray."""
    tau = np.asarray(optical_depth, dtype=float)[..., None]
    albedo = np.asarray(albedo, dtype=float).reshape(3)
    terms = [(np.ones(3), 1.0)] if octaves is None else list(zip(octaves.terms(albedo)[0], octaves.terms()[1]))
    total = sum(energy * forward_transport(tau, a) for energy, a in terms)
    return np.asarray(world, dtype=float).reshape(3) * split_fraction(g) * albedo * total


def light_terms(light):
    """(optical depth scale, anisotropy scale) of a SunLight (1, 1) or a SkyLight."""
    return (float(getattr(light, "optical_depth_scale", 1.0)), float(getattr(light, "anisotropy_scale", 1.0)))


def shared_slice_sets(lights, directions, share=True):
    """Which lights read which light slices: ``(sources, sides)``. ``sources``: the indices of
    the lights that get a slice set of their own, the suns first (their slots stay put while the
    sky comes and goes), then the sky's, each in order; ``sides``: per light ``(set, reversed)``,
    the position of its set in ``sources`` and whether the light travels against the set's
    direction. A SkyLight exactly opposite (``directions``, unit) an earlier SkyLight with a set
    of its own and the same optical depth scale (the VOLUME gather takes the partner's looked-up
    optical depth) reads that set reversed: along -d a point sees the column's total optical depth
    less what the +d light sees there. So the octahedron's six need three sets, up and down one,
    the tetrahedron's four four. ``share=False`` (a measurement's switch): one set per light."""
    is_sky = [isinstance(light, SkyLight) for light in lights]
    sources = [index for index, sky in enumerate(is_sky) if not sky]
    sides = {index: (position, False) for position, index in enumerate(sources)}
    unpaired = []     # sky lights with a set of their own and no reversed partner yet
    for index in (i for i, sky in enumerate(is_sky) if sky):
        direction = np.asarray(directions[index], dtype=float)
        partner = next((j for j in unpaired if share and np.allclose(-direction, directions[j], atol=1e-9)
                        and light_terms(lights[j])[0] == light_terms(lights[index])[0]), None)
        if partner is None:
            sides[index] = (len(sources), False)
            sources.append(index)
            unpaired.append(index)
        else:
            sides[index] = (sides[partner][0], True)
            unpaired.remove(partner)
    return sources, [sides[index] for index in range(len(lights))]


def slice_set_count(lights):
    """How many light slice sets ``lights`` (SunLights and SkyLights) draw: the cost model's light
    count (core/cost.py counts light impostor tiles and light-pass work per set)."""
    return len(shared_slice_sets(lights, [np.asarray(light.direction, dtype=float) for light in lights])[0])
