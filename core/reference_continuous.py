"""The physical single-scattering integral of the particle density field, on the CPU.

The medium is ``sigma(x) = sum of sigma_k(x) over the spheres holding x`` (sigma_k the sphere's
profile: tau_k, or the smooth quadratic of core/optics.py); where spheres overlap the
scattering adds, ``sum sigma_k albedo_k HG(g_k)`` (the density-weighted mix of albedo x phase).
Along a view ray sigma is a polynomial of degree at most 2 between sphere entry and exit points,
so the view transmittance (its cubic integral) is exact; each piece's in-scattering
``int sigma albedo HG radiance T_light(x) T_view(x) dt`` is Gauss-Legendre quadrature, with
T_light the exact transmittance toward the sun through every sphere (``LightDepthGrid``).
"""

import weakref
from functools import partial

import numpy as np

from .model import CloudError
from .octaves import octave_scattering
from .optics import SMOOTH_PEAK, LightDepthGrid, checked_lights, henyey_greenstein
from .rays import camera_rays, iter_tile_hits, ray_ends
from .reference_discrete import particle_arrays
from .sky import forward_radiance, forward_scattering, light_terms, split_anisotropy, split_fraction
from .supersample import pixel_averaged

# Longest piece one set of nodes covers, in particle radii and in optical depth: the light
# transmittance bends on the scale of a radius, the view transmittance on one optical depth.
_PIECE_RADII = 0.5
_PIECE_OPTICAL_DEPTH = 1.0
_SAMPLES_PER_FLUSH = 1 << 19


def render_continuous(particles, lights, view, scene_depth=None, samples_per_segment=4, subpixels=1, octaves=None):
    """(H, W, 4) float32 premultiplied linear RGBA of the single-scattering integral, row 0 at
    the bottom; alpha is ``1 - exp(-optical depth along the ray)``. ``subpixels`` n: the mean of
    n x n rays per pixel on a stratified grid (core/supersample.py), what Cycles' pixel sees;
    1 is one ray through the pixel centre. ``scene_depth`` (H, W), or (nH, nW) per sub-pixel.
    ``octaves``: a core.octaves.Octaves for multiple scattering (None: single scattering)."""
    return pixel_averaged(lambda v, d: _render_lit(particles, lights, v, d, samples_per_segment, octaves),
                          view, scene_depth, subpixels)


def _render_lit(particles, lights, view, scene_depth, samples_per_segment, octaves):
    """The suns' image plus, per (optical depth scale, anisotropy scale, split) of the sky lights
    (core/sky.py), their light: the same integral with the light's optical depth scaled and g
    scaled (0: isotropic), the octaves applied to each; split sky lights see the split's g' and
    1 - f, and their world's forward delta is added (_forward_delta)."""
    groups = {}
    for light in lights:
        groups.setdefault(_sky_group(light), []).append(light)
    suns = groups.pop((1.0, 1.0, False), [])
    anisotropy, albedo = _cloud_optics(particles)

    def lit(group, od_scale=1.0, g_scale=1.0, split=False):
        these = _split_particles(particles) if split else particles
        gather = partial(_gather, octaves=octaves, view=view, optics=(_cloud_optics(these)[0] * g_scale, albedo))
        return _render_continuous(these, group, view, scene_depth, samples_per_segment, gather,
                                  od_scale, g_scale)

    image = lit(suns)
    for (od_scale, g_scale, split), group in groups.items():
        image[..., :3] += lit(group, od_scale, g_scale, split)[..., :3]
    image[..., :3] += _forward_delta(image[..., 3], lights, particles, scene_depth, octaves)
    return image


def _sky_group(light):
    """(optical depth scale, anisotropy scale, split) of a light (core/sky.py): a split sky light's
    anisotropy scale is its split_anisotropy_scale, applied to g' (_split_particles)."""
    od_scale, g_scale = light_terms(light)
    split = getattr(light, "split_anisotropy_scale", None)
    return (od_scale, g_scale, False) if split is None else (od_scale, float(split), True)


def _split_particles(particles):
    """The particles as the split sky lights see them (core/sky.py): g' for g, the albedo times
    1 - f (the rest is the forward delta's)."""
    p = particle_arrays(particles)
    g = p["anisotropy"]
    return dict(p, anisotropy=split_anisotropy(g), albedo=p["albedo"] * (1.0 - split_fraction(g))[:, None])


def _forward_delta(alpha, lights, particles, scene_depth, octaves):
    """(H, W, 3) the split's forward delta (core/sky.py forward_scattering) of the split sky lights'
    world, from each ray's total optical depth (-log(1 - alpha)), with the cloud's mean g and
    albedo; 0 where the ray ends on a scene surface (the world behind is hidden)."""
    world = forward_radiance(lights)
    if not np.any(world > 0):
        return 0.0
    anisotropy, albedo = _cloud_optics(particles)
    tau = -np.log(np.maximum(1.0 - np.asarray(alpha, dtype=float), 1e-30))
    delta = forward_scattering(tau, world, albedo, anisotropy, octaves if octaves is not None and octaves.count > 1
                               else None)
    if scene_depth is not None:
        delta = np.where(np.isfinite(np.asarray(scene_depth, dtype=float))[..., None], 0.0, delta)
    return delta


def octave_samples(particles, lights, view, samples_per_segment=4):
    """The reference's quadrature samples lit once, for fitting octaves cheaply (bench/fit_octaves.py):
    ``(alpha (H, W), [per light: pixel (S,), phase-free weight (S, 3), light optical depth (S,),
    cos_theta (S,), optical depth behind (S,)], (g, RGB albedo))``; ``_gather`` with octaves makes
    the same image from them."""
    collected = []

    def collect(pending, grids, image):
        if pending:
            collected.append(_lit_samples(pending, grids, view, _cloud_optics(particles)[0], behind=True))

    image = _render_continuous(particles, lights, view, None, samples_per_segment, collect)
    per_light = [tuple(np.concatenate([c[light][k] for c in collected]) for k in range(6))
                 for light in range(len(lights))] if collected else []
    return image[..., 3], per_light, _cloud_optics(particles)


def _render_continuous(particles, lights, view, scene_depth, samples_per_segment, gather=None,
                       light_od_scale=1.0, anisotropy_scale=1.0):
    gather = gather or _gather
    if isinstance(samples_per_segment, bool) or int(samples_per_segment) != samples_per_segment \
            or not 1 <= samples_per_segment <= 64:
        raise CloudError(f"samples_per_segment is {samples_per_segment}: give a whole number from 1 to 64")
    p = particle_arrays(particles)
    p["anisotropy"] = p["anisotropy"] * anisotropy_scale
    lights = checked_lights(lights)
    ray_end = ray_ends(view, scene_depth)
    image = np.zeros((view.height * view.width, 4))
    if len(p["radii"]) == 0:
        return image.reshape(view.height, view.width, 4).astype(np.float32)
    grids = [LightDepthGrid(p["positions"], p["radii"], light_od_scale * p["densities"], direction, p["smooth"])
             for direction, _ in lights]
    nodes, weights = np.polynomial.legendre.leggauss(int(samples_per_segment))
    piece = _PIECE_RADII * float(np.median(p["radii"]))
    pending = []
    pending_count = 0
    for hits in iter_tile_hits(view, p["positions"], p["radii"], ray_end):
        samples = _tile_samples(hits, p, lights, nodes, weights, piece, image)
        pending.append(samples)
        pending_count += len(samples["pixel"])
        if pending_count >= _SAMPLES_PER_FLUSH:
            gather(pending, grids, image)
            pending, pending_count = [], 0
    gather(pending, grids, image)
    return image.reshape(view.height, view.width, 4).astype(np.float32)


def _tile_samples(hits, p, lights, nodes, weights, piece, image):
    """The tile's quadrature samples (and its alpha, written into ``image``).

    Returns ``pixel`` (S,), ``points`` (S, 3), ``weight`` (S,) quadrature weight x view
    transmittance, ``scatter`` (L, S, 3) sigma-weighted albedo x phase x radiance per light.
    """
    coef = _density_coefficients(hits, p)
    ray_dirs = hits["directions"][hits["ray"]]
    # Each sphere adds its density quadratic (and its scattering) at its entry, removes it at its exit.
    scatter = np.stack([coef[:, None, :] * (p["albedo"][hits["sphere"]] * radiance
                        * henyey_greenstein(-(ray_dirs @ direction), p["anisotropy"][hits["sphere"]])[:, None])[..., None]
                        for direction, radiance in lights]) if lights else np.zeros((0, len(coef), 3, 3))
    ray = np.concatenate([hits["ray"], hits["ray"]])
    t = np.concatenate([hits["t0"], hits["t1"]]) - np.concatenate([coef[:, 3], coef[:, 3]])
    d_sigma = np.concatenate([coef[:, :3], -coef[:, :3]])
    d_scatter = np.concatenate([scatter, -scatter], axis=1)
    order = np.lexsort((t, ray))
    ray, t, d_sigma, d_scatter = ray[order], t[order], d_sigma[order], d_scatter[:, order]
    first = np.flatnonzero(np.r_[True, ray[1:] != ray[:-1]])
    counts = np.diff(np.r_[first, len(ray)])
    sigma = _per_ray_cumsum(d_sigma, first, counts)
    scatter = _per_ray_cumsum(d_scatter, first, counts, axis=1)
    # Segment e runs from event e to event e + 1 of the same ray, with the sums after event e;
    # its density is a + b x + c x^2 at x from its start (a quadratic: smooth spheres).
    same_ray = np.r_[ray[1:] == ray[:-1], False]
    length = np.where(same_ray, np.r_[t[1:], 0.0] - t, 0.0)
    local = np.stack([sigma[:, 0] + sigma[:, 1] * t + sigma[:, 2] * t * t, sigma[:, 1] + 2.0 * sigma[:, 2] * t,
                      sigma[:, 2]], axis=1)
    depth = _quadratic_integral(local, length)
    keep = same_ray & (length > 0) & (depth > 1e-9 * p["densities"].max() * length)
    seg_ray, seg_t, seg_len, seg_local, seg_depth = ray[keep], t[keep], length[keep], local[keep], depth[keep]
    seg_scatter = scatter[:, keep]
    rays = len(hits["pixels"])
    image[hits["pixels"], 3] = -np.expm1(-np.bincount(seg_ray, seg_depth, minlength=rays))
    seg_first = np.flatnonzero(np.r_[True, seg_ray[1:] != seg_ray[:-1]]) if len(seg_ray) else np.zeros(0, int)
    ahead = _per_ray_cumsum(seg_depth, seg_first, np.diff(np.r_[seg_first, len(seg_ray)])) - seg_depth
    # Split each segment into pieces short against a radius and against one optical depth (of
    # its mean density: a concave quadratic's peak is at most twice its mean).
    mean_sigma = seg_depth / seg_len
    pieces = np.maximum(np.ceil(seg_len / np.minimum(piece, _PIECE_OPTICAL_DEPTH / mean_sigma)), 1).astype(np.int64)
    seg = np.repeat(np.arange(len(seg_len)), pieces)
    piece_index = np.arange(len(seg)) - np.repeat(np.cumsum(pieces) - pieces, pieces)
    piece_len = seg_len[seg] / pieces[seg]
    # Node offsets from the segment start, (pieces, nodes).
    offset = (piece_index[:, None] + 0.5 * (nodes[None, :] + 1.0)) * piece_len[:, None]
    seg = np.repeat(seg, len(nodes))
    offset = offset.ravel()
    t_sample = seg_t[seg] + offset
    weight = np.tile(weights, len(piece_len)) * np.repeat(0.5 * piece_len, len(nodes))
    view_depth = ahead[seg] + _quadratic_integral(seg_local[seg], offset)
    weight *= np.exp(-view_depth)
    sample_scatter = seg_scatter[:, seg]
    sample_scatter = (sample_scatter[..., 0] + sample_scatter[..., 1] * t_sample[None, :, None]
                      + sample_scatter[..., 2] * (t_sample * t_sample)[None, :, None])
    sample_ray = seg_ray[seg]
    t_ray = t_sample + _ray_reference(hits)[sample_ray]
    return {"pixel": hits["pixels"][sample_ray],
            "points": hits["origins"][sample_ray] + t_ray[:, None] * hits["directions"][sample_ray],
            "weight": weight,
            "view_depth": view_depth,
            "scatter": sample_scatter}


def _ray_reference(hits):
    """(R,) each ray's nearest clipped entry: ray distances are taken from it, so the quadratics'
    coefficients stay of the cloud's size (not the camera distance's) in float64."""
    reference = np.full(len(hits["pixels"]), np.inf)
    np.minimum.at(reference, hits["ray"], hits["t0"])
    return np.where(np.isfinite(reference), reference, 0.0)


def _density_coefficients(hits, p):
    """(hits, 4): each hit's density ``a + b t + c t^2`` (columns a, b, c) at t from its ray's
    reference (column 3: that reference): tau for CONSTANT, ``k (h^2 - (t - m)^2)`` with
    ``k = SMOOTH_PEAK tau / r^2`` for SMOOTH (core/optics.py)."""
    sphere = hits["sphere"]
    tau = p["densities"][sphere]
    reference = _ray_reference(hits)[hits["ray"]]
    m = hits["t_mid"] - reference
    k = np.where(p["smooth"][sphere], SMOOTH_PEAK * tau / np.square(p["radii"][sphere]), 0.0)
    a = np.where(p["smooth"][sphere], k * (hits["half"] ** 2 - m * m), tau)
    return np.stack([a, 2.0 * k * m, -k, reference], axis=1)


def _quadratic_integral(coefficients, x):
    """int_0^x (a + b s + c s^2) ds per row of ``coefficients`` (n, 3)."""
    return x * (coefficients[:, 0] + x * (0.5 * coefficients[:, 1] + x * coefficients[:, 2] / 3.0))


def _per_ray_cumsum(values, first, counts, axis=0):
    """Inclusive cumulative sum restarting at each ray's first entry (rays are contiguous)."""
    total = np.cumsum(values, axis=axis)
    before = np.take(total, first, axis=axis) - np.take(values, first, axis=axis)
    return total - np.repeat(before, counts, axis=axis)


def _gather(pending, grids, image, octaves=None, view=None, optics=(0.0, np.ones(3))):
    """Light each pending sample through each sun and add it to its pixel. ``octaves``
    (core/octaves.py) with more than one octave: multiple scattering, each sample's phase
    re-evaluated per octave along its ``view`` ray from the cloud's ``optics`` (g, RGB albedo)."""
    if not pending:
        return
    if octaves is not None and octaves.count > 1:
        anisotropy, albedo = optics
        for pixel, weight, depth, cos_theta, behind, view_depth in _lit_samples(pending, grids, view, anisotropy,
                                                                                 octaves.needs_behind):
            _add_rgb(image, pixel, weight * octave_scattering(cos_theta, anisotropy, depth, octaves, albedo, behind,
                                                              view_depth))
        return
    pixel = np.concatenate([s["pixel"] for s in pending])
    points = np.concatenate([s["points"] for s in pending])
    weight = np.concatenate([s["weight"] for s in pending])
    scatter = np.concatenate([s["scatter"] for s in pending], axis=1)
    size = len(image)
    for grid, scatter_l in zip(grids, scatter):
        lit = weight * np.exp(-grid.optical_depth(points))
        for channel in range(3):
            image[:, channel] += np.bincount(pixel, lit * scatter_l[:, channel], minlength=size)


def _lit_samples(pending, grids, view, anisotropy, behind=False):
    """Per light ``(pixel, weight x scatter / HG(g) (S, 3), light optical depth, cos_theta,
    optical depth behind, view optical depth)``: the samples with the phase taken out, so the octaves can put theirs
    in; ``behind``: the optical depth from each sample on along the light to the cloud's far side
    (the octaves' build-up, core/octaves.py), else 0."""
    pixel = np.concatenate([s["pixel"] for s in pending])
    points = np.concatenate([s["points"] for s in pending])
    weight = np.concatenate([s["weight"] for s in pending])
    scatter = np.concatenate([s["scatter"] for s in pending], axis=1)
    view_depth = np.concatenate([s["view_depth"] for s in pending])
    directions = camera_rays(view)[1].reshape(-1, 3)[pixel]
    out = []
    for grid, scatter_l in zip(grids, scatter):
        cos_theta = -(directions @ grid.w)
        phase_free = (weight / henyey_greenstein(cos_theta, anisotropy))[:, None] * scatter_l
        far_side = _behind_grid(grid).optical_depth(points) if behind else np.zeros(len(points))
        out.append((pixel, phase_free, grid.optical_depth(points), cos_theta, far_side, view_depth))
    return out


_BEHIND_GRIDS = weakref.WeakKeyDictionary()


def _behind_grid(grid):
    """The LightDepthGrid of the same spheres toward -light (optical depth behind a point), made
    once per grid."""
    if grid not in _BEHIND_GRIDS:
        centers = np.outer(grid.cu, grid.u) + np.outer(grid.cv, grid.v) + np.outer(grid.cw, grid.w)
        _BEHIND_GRIDS[grid] = LightDepthGrid(centers, grid.radii, grid.densities, -grid.w, grid.smooth)
    return _BEHIND_GRIDS[grid]


def _add_rgb(image, pixel, values):
    """Add ``values`` (S, 3) into the flat (P, 4) ``image``'s RGB at ``pixel`` (S,)."""
    for channel in range(3):
        image[:, channel] += np.bincount(pixel, values[:, channel], minlength=len(image))


def _cloud_optics(particles):
    """The cloud's g and RGB albedo, which the octaves scale: density-weighted means (exact for one
    g and albedo per cloud, as every cloud of the add-on has; a mix is approximated by its mean)."""
    p = particle_arrays(particles)
    if not len(p["densities"]):
        return 0.0, np.ones(3)
    return (float(np.average(p["anisotropy"], weights=p["densities"])),
            np.average(p["albedo"], axis=0, weights=p["densities"]))
