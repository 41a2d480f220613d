"""Multiple scattering as octaves (Wrenninge et al. 2013, "Oz: the great and volumetric";
Hillaire 2016, Frostbite): the in-scattering toward the eye is

    sum over octaves i = 0..n-1 of  (b albedo)^i * albedo * HG(cos, g c^i) * radiance * exp(-a^i * OD_light)

Octave 0 is single scattering. Each further octave stands for light that scattered more often:
it sees less extinction (a^i: it has leaked around the optical depth in front of it), has less
energy and a broader phase function (c^i). ``a <= b`` keeps the sum energy conserving (an octave
never adds more than it was attenuated by). The papers' energy is b^i; here it is (b albedo)^i,
one more albedo per octave as one more scattering event loses, because a fixed b cannot fit
albedo 0.5 and 0.99 together: fitted over the same clouds, b^i leaves a mean 43 % relative
RMSE, (b albedo)^i 33 % (bench/fit_octaves.py, docs/benchmarks.md "Multiple scattering"). The
light slices hold optical depth, so an octave is one more exp of the same lookup, not another pass.

Octaves alone brighten every shadowed point by one factor per octave; real multiple scattering
also needs medium around the point to build up in: at a cloud's lit rim, or in a thin wisp, light
has had little to scatter in before and leaks out behind. So octaves i >= 1 take a build-up
("powder") factor ``1 - p exp(-(k_l OD + k_b OD_behind))`` with OD the light's optical depth
to the point and OD_behind the optical depth from the point on along the light's direction to
the cloud's far side (the light column's total less OD: one more light-map fetch on the GPU).
Fitted, it takes the held-out clouds' error (the CPU reference against Cycles with 16 bounces)
from 21 to 29 % to 12 to 22 % (bench/results/octaves_fit.md); a factor of OD alone (k_b = 0, no
fetch) reaches 16 to 23 %, a laterally blurred light map (light moving sideways) nothing
(docs/benchmarks.md "Multiple scattering").

Forward-scattering clouds (g 0.8) seen against the sun came out too dark where the view sees
deep into them (-17 to -38 % at view optical depth above 3) and too bright in thin parts. The
delta-Eddington (similarity) view of it: a fraction f = g^2 of each scattering keeps going
straight, so multiply-scattered light sees the extinction sigma (1 - albedo f). Three such
scalings of octaves i >= 1, each exactly today's octaves at g = 0 (sparse and dense cannot move):
the light's optical depth times ``1 - s albedo |g|^m`` (``similarity``), the view's optical depth
to the point times ``1 - s_v albedo |g|^m`` (``view_similarity``: the octave's light is
exp(view_gain OD_view) times the single scattering's view transmittance), and the anisotropy
g' c^(i-1) with g' = g / (1 + |g|) (``similar_phase``). Fitted on the fit clouds with a, b and
the build-up held (bench/fit_octaves.py), only the view scaling lowers their mean error (27.4 ->
26.5 %, s_v 0.37, m 2, c 0.55 -> 0.5; the light scaling and the g' phase 27.3 to 27.4 %); the
held-out forward cloud goes 21.6 -> 16.9 % (bench/results/octaves_fit.md). The VOLUME gather
has it (volume_integrate_pass.frag.glsl: each octave's own view transmittance); the PAPER gather
blends its blocks in hardware, so has one view transmittance for all octaves: it takes the form
fitted without the view similarity (FITTED_WITHOUT_VIEW, octaves_for).

The one model of the CPU reference (``reference_continuous._gather``), the benchmark's fit
(bench/fit_octaves.py) and, mirrored, the GPU gathers (octaves.glsl ``octave_transmittance``,
``octave_phase``, ``octave_similarity`` and ``octave_view_gain``, volume_integrate_pass.frag.glsl
``octave_slice_light`` and ``viewed_transmittance``).
"""

from dataclasses import dataclass, replace

import numpy as np

from .model import CloudError, require_int
from .optics import henyey_greenstein

MAX_OCTAVES = 4     # one per vec4 component in the GPU gathers (light_slices.glsl); model.py's range


@dataclass(frozen=True)
class Octaves:
    """n octaves with extinction scale a, energy scale b and anisotropy scale c, and the build-up
    factor (strength p, rates k_l on the light's optical depth and k_b on the optical depth
    behind; p = 0: none, the papers' octaves)."""

    count: int
    extinction: float    # a
    energy: float        # b
    anisotropy: float    # c
    build_up: float = 0.0          # p
    build_up_light: float = 0.0    # k_l
    build_up_behind: float = 0.0   # k_b
    similarity: float = 0.0        # s: octaves i >= 1 see extinction a^i (1 - s albedo |g|^m)
    similarity_power: int = 2      # m: 2 the delta-Eddington f = g^2, 1 the diffusion limit's g
    similar_phase: bool = False    # octaves i >= 1 take g' c^(i-1), g' = g / (1 + |g|), for g c^i
    view_similarity: float = 0.0   # s_v: octaves i >= 1 see the view's optical depth x (1 - s_v albedo |g|^m)

    def validated(self):
        require_int(self.count, "scattering_octaves", 1, MAX_OCTAVES)
        a, b, c = float(self.extinction), float(self.energy), float(self.anisotropy)
        if not all(np.isfinite((a, b, c))) or not (0.0 < a <= b <= 1.0) or not 0.0 <= c <= 1.0:
            raise CloudError(f"octave constants a={a}, b={b}, c={c}: give 0 < a <= b <= 1 (a above b "
                             "would add energy) and 0 <= c <= 1")
        p, k_l, k_b = float(self.build_up), float(self.build_up_light), float(self.build_up_behind)
        if not all(np.isfinite((p, k_l, k_b))) or not 0.0 <= p <= 1.0 or k_l < 0.0 or k_b < 0.0:
            raise CloudError(f"octave build-up p={p}, k_l={k_l}, k_b={k_b}: give 0 <= p <= 1 (above 1 the "
                             "factor turns negative) and rates k_l, k_b >= 0")
        s, s_v = float(self.similarity), float(self.view_similarity)
        if not np.isfinite((s, s_v)).all() or not (0.0 <= s <= 1.0 and 0.0 <= s_v <= 1.0) \
                or self.similarity_power not in (1, 2):
            raise CloudError(f"octave similarity s={s}, s_v={s_v}, m={self.similarity_power}: give s and s_v "
                             "from 0 to 1 (above 1 an extinction can turn negative) and m 1 or 2")
        return self

    def view_gain(self, g, albedo=1.0):
        """s_v mean(albedo) |g|^m: octaves i >= 1 see the view's optical depth OD_v scaled by 1
        minus this, so their light is the single scattering's view transmittance times
        exp(view_gain OD_v) (0 at g = 0)."""
        return self.view_similarity * float(np.mean(albedo)) * np.abs(np.asarray(g, dtype=float)) ** self.similarity_power

    def octave_optics(self, g, albedo=1.0):
        """Per octave (count, *g's shape): the extinction scale a^i, from octave 1 times the
        similarity factor 1 - s mean(albedo) |g|^m, and the anisotropy g c^i (similar_phase:
        g' c^(i-1) from octave 1). At g = 0 both are the papers' a^i and 0."""
        g = np.asarray(g, dtype=float)
        i = np.arange(int(self.count)).reshape((-1,) + (1,) * g.ndim)
        transport = 1.0 - self.similarity * float(np.mean(albedo)) * np.abs(g) ** self.similarity_power
        extinction = self.extinction ** i * np.where(i > 0, transport, 1.0)
        if self.similar_phase:
            anisotropy = np.where(i > 0, g / (1.0 + np.abs(g)) * self.anisotropy ** np.maximum(i - 1, 0), g)
        else:
            anisotropy = g * self.anisotropy ** i
        return extinction, anisotropy

    @property
    def needs_behind(self):
        """Whether the build-up reads the optical depth behind the point (the column totals)."""
        return self.count > 1 and self.build_up > 0.0 and self.build_up_behind > 0.0

    def build_up_factor(self, optical_depth, behind):
        """``1 - p exp(-(k_l OD + k_b OD_behind))``: the share of octaves i >= 1 that built up."""
        return 1.0 - self.build_up * np.exp(-(self.build_up_light * np.asarray(optical_depth)
                                              + self.build_up_behind * np.asarray(behind)))

    def terms(self, albedo=1.0):
        """(energy (b albedo)^i (count, *albedo's shape), extinction a^i, anisotropy c^i (count,))."""
        i = np.arange(int(self.count))
        energy = (self.energy * np.asarray(albedo, dtype=float)[None, ...]) ** i.reshape((-1,) + (1,) * np.ndim(albedo))
        return energy, self.extinction ** i, self.anisotropy ** i



# Fitted against Cycles 4.5 with 16 volume bounces by bench/fit_octaves.py (2 cores, 48 x 48,
# 256 samples x 2 seeds, 8 clouds: albedo 0.5-0.99, density 0.5-8, g 0-0.8); errors in
# bench/results/octaves_fit.md and docs/benchmarks.md "Multiple scattering".
FITTED = Octaves(count=3, extinction=0.45, energy=1.0, anisotropy=0.5, build_up=1.0, build_up_light=0.96,
                 build_up_behind=0.05, view_similarity=0.37)

# The same form without the view similarity, fitted the same way (bench/fit_octaves.py's
# build-up form): what the PAPER gather takes, which has one view transmittance for all octaves
# (its blocks blend in hardware). Its c (0.55) is the one fitted without the view similarity;
# PAPER with FITTED's c 0.5 and no view similarity is 23.5 % from Cycles on the forward cloud
# against 20.5 % with this (docs/benchmarks.md "Multiple scattering").
FITTED_WITHOUT_VIEW = Octaves(count=3, extinction=0.45, energy=1.0, anisotropy=0.55, build_up=1.0,
                              build_up_light=0.96, build_up_behind=0.05)

# Single scattering: what the switch off means (one octave, today's image).
SINGLE = Octaves(count=1, extinction=1.0, energy=1.0, anisotropy=1.0)


def octaves_for(settings):
    """The Octaves a RenderSettings/SceneSettings asks for: FITTED (FITTED_WITHOUT_VIEW for the
    PAPER gather) with its octave count when ``multiple_scattering`` is on, else SINGLE."""
    if not getattr(settings, "multiple_scattering", False):
        return SINGLE
    fitted = FITTED_WITHOUT_VIEW if getattr(settings, "gather_mode", "VOLUME") == "PAPER" else FITTED
    return replace(fitted, count=int(getattr(settings, "scattering_octaves", fitted.count))).validated()


def octave_scattering(cos_theta, g, optical_depth, octaves, albedo, behind=0.0, view_depth=0.0):
    """``sum_i (b albedo)^i HG(cos_theta, g_i) exp(-e_i optical_depth) F_i`` (e_i, g_i:
    Octaves.octave_optics, a^i and g c^i without similarity), F_0 = 1 and
    F_i the build-up factor of ``optical_depth`` and ``behind`` (the optical depth from the point
    to the far side along the light), times exp(view_gain view_depth) with the view
    similarity (``view_depth``: the view's optical depth to the point): the phase x light
    transmittance factor of the in-scattering, (S, 3) for (S,) arrays and an RGB ``albedo``."""
    energy = octaves.terms(albedo)[0]
    extinction, anisotropy = octaves.octave_optics(g, albedo)
    build_up = octaves.build_up_factor(optical_depth, behind)
    if octaves.view_similarity > 0.0:
        build_up = build_up * np.exp(octaves.view_gain(g, albedo) * np.asarray(view_depth))
    total = 0.0
    for i, (b_i, a_i, g_i) in enumerate(zip(energy, extinction, anisotropy)):
        lit = henyey_greenstein(cos_theta, g_i) * np.exp(-a_i * np.asarray(optical_depth))
        total = total + b_i * (lit * build_up if i else lit)[..., None]
    return total


def energy_bound(octaves, albedo=1.0):
    """The sum of (b albedo)^i: how many times the unshadowed single scattering the octaves can
    add up to (per channel for an RGB albedo)."""
    return np.sum(octaves.terms(albedo)[0], axis=0)
