"""CPU emulation of the VOLUME gather (docs/accuracy.md, "Order-independent volume gather").

The medium's optical depth along each pixel's ray is binned into K camera-depth slices
(froxels); one front-to-back integration per pixel then lights each slice (at its two ends by
default, as the GPU does; other placements for the design study) with the exact sun
transmittance (``LightDepthGrid``) and the HG phase. The chords are exact (perfect impostor
profiles) and albedo and g are per froxel (the GPU keeps them per pixel), so what it measures is
the froxel design alone: K, the slice spacing and the light placement. Pure numpy, used by the
design study (bench/volume_design.py) and by tests.
"""

import numpy as np

from .model import CloudError
from .optics import LightDepthGrid, henyey_greenstein, interval_optical_depth
from .rays import iter_tile_hits, ray_ends
from .optics import checked_lights
from .reference_discrete import particle_arrays

SPACINGS = ("LINEAR", "EXPONENTIAL")
PLACEMENTS = ("MIDDLE", "QUANTILE", "CENTROID", "ENDS")
LOOKUPS = ("LINEAR", "MEAN", "CENTRES", "CENTRES_FLAT", "PCHIP", "KINK")


class SliceLookup:
    """The light slices' lookup, emulated over an exact ``LightDepthGrid``: S slices across the
    light depths ``depth_range`` (z0, z1) hold the exact optical depth at their boundaries on
    the point's own light line (no texels), and a point's optical depth is read from them by
    ``lookup``: "LINEAR" between the two enclosing boundaries (before issue 10's fix), "MEAN"
    the slice's mean-transmittance depth, constant over the slice, or "CENTRES" those means at
    the slice centres, linear between them (light_slices.glsl ``slice_lookup`` in
    docs/accuracy.md, "Light slices and brightness")."""

    def __init__(self, grid, slices, depth_range, lookup="LINEAR"):
        if lookup not in LOOKUPS:
            raise CloudError(f"lookup is {lookup!r}: use one of {', '.join(LOOKUPS)}")
        self.grid, self.slices, self.lookup = grid, int(slices), lookup
        self.z0, self.z1 = (float(z) for z in depth_range)

    def _boundary(self, points, w, k):
        """Exact optical depth at slice boundary k (0..S, any shape of ints) on each point's line."""
        depth = self.z0 + np.clip(k, 0, self.slices) * (self.z1 - self.z0) / self.slices
        return self.grid.optical_depth(points + (depth - w)[:, None] * self.grid.w[None, :])

    def optical_depth(self, points):
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        w = points @ self.grid.w
        kf = np.clip((w - self.z0) / (self.z1 - self.z0) * self.slices, 0.0, self.slices)
        k_lo = np.minimum(np.floor(kf), self.slices - 1)
        fraction = kf - k_lo
        lo, hi = self._boundary(points, w, k_lo), self._boundary(points, w, k_lo + 1)
        if self.lookup == "LINEAR":
            return lo + fraction * (hi - lo)
        if self.lookup == "MEAN":
            return mean_transmittance_depth(lo, hi)
        if self.lookup == "PCHIP":
            before, after = self._boundary(points, w, k_lo - 1), self._boundary(points, w, k_lo + 2)
            return monotone_cubic(before, lo, hi, after, fraction)
        if self.lookup == "KINK":
            before, after = self._boundary(points, w, k_lo - 1), self._boundary(points, w, k_lo + 2)
            return kinked_linear(before, lo, hi, after, fraction)
        return self._centres(points, w, kf, k_lo, lo, hi)

    def _centres(self, points, w, kf, k_lo, lo, hi):
        """Linear between the mean depths of the slice centres on either side of kf; in the
        first and last half slices toward 0 at z0 and the full optical depth at z1 ("CENTRES")
        or flat ("CENTRES_FLAT")."""
        upper = kf - k_lo >= 0.5
        own = mean_transmittance_depth(lo, hi)
        side = np.where(upper, self._boundary(points, w, k_lo + 2), self._boundary(points, w, k_lo - 1))
        other = np.where(upper, mean_transmittance_depth(hi, side), mean_transmittance_depth(side, lo))
        weight = np.abs(kf - (k_lo + 0.5))
        end = (upper & (k_lo + 1 >= self.slices)) | (~upper & (k_lo <= 0))
        if self.lookup == "CENTRES":
            other = np.where(end, np.where(upper, hi, 0.0), other)
            weight = np.where(end, 2.0 * weight, weight)
        else:
            other = np.where(end, own, other)
        return own + weight * (other - own)


def _pchip_slope(left, right):
    """Fritsch-Carlson slope at a knot between secants ``left`` and ``right`` (per slice): their
    harmonic mean where they have one sign, else 0, so the curve never overshoots."""
    product = left * right
    return np.where(product > 0, 2.0 * product / np.where(product > 0, left + right, 1.0), 0.0)


def monotone_cubic(before, lo, hi, after, fraction):
    """Monotone cubic Hermite through the boundary optical depths lo (fraction 0) and hi (1),
    its slopes from the neighbours ``before`` (-1) and ``after`` (2)."""
    secant = hi - lo
    m0, m1 = _pchip_slope(lo - before, secant), _pchip_slope(secant, after - hi)
    f = fraction
    return lo + secant * (3 * f * f - 2 * f ** 3) + m0 * (f ** 3 - 2 * f * f + f) + m1 * (f ** 3 - f * f)


def kinked_linear(before, lo, hi, after, fraction):
    """Where the secants grow (convex: a surface entering the medium) the least convex
    piecewise-linear curve with the neighbours' slopes at the ends, max of the two lines; where
    they shrink (concave) the most concave one, min; else linear."""
    secant = hi - lo
    s_prev, s_next = lo - before, after - hi
    from_lo = lo + fraction * s_prev
    from_hi = hi - (1.0 - fraction) * s_next
    convex = (s_prev <= secant) & (secant <= s_next)
    concave = (s_prev >= secant) & (secant >= s_next)
    linear = lo + fraction * secant
    return np.where(convex, np.maximum(from_lo, from_hi), np.where(concave, np.minimum(from_lo, from_hi), linear))


def mean_transmittance_depth(before, after):
    """The optical depth whose transmittance is the mean of exp(-od) over a slice's medium,
    weighted by its density, whatever the density's shape: od from ``before`` to ``after``
    (t = after - before), before - ln((1 - e^-t) / t) (before + t/2 - t^2/24 as t -> 0)."""
    before = np.asarray(before, dtype=float)
    t = np.maximum(np.asarray(after, dtype=float) - before, 0.0)
    small = t < 1e-4
    safe = np.where(small, 1.0, t)
    return before + np.where(small, 0.5 * t - t * t / 24.0, -np.log(-np.expm1(-safe) / safe))


def slice_bounds(near, far, count, spacing="LINEAR"):
    """(count + 1,) view depths of the slice boundaries over [near, far] (near > 0)."""
    if spacing not in SPACINGS:
        raise CloudError(f"spacing is {spacing!r}: use one of {', '.join(SPACINGS)}")
    k = np.arange(count + 1) / count
    if spacing == "LINEAR":
        return near + k * (far - near)
    return near * (far / near) ** k


def median_fraction(od):
    """Fraction of a uniform slice of optical depth ``od`` in front of the median of its
    emission weight exp(-od x): -ln(1 - (1 - e^-od) / 2) / od (1/2 as od -> 0)."""
    od = np.asarray(od, dtype=float)
    small = od < 1e-4
    safe = np.where(small, 1.0, od)
    return np.where(small, 0.5 - od / 8.0, -np.log1p(0.5 * np.expm1(-safe)) / safe)


def _light_depth(grid, hits, t):
    """(R, K) optical depth toward the sun at ray distances ``t`` (R, K)."""
    points = hits["origins"][:, None, :] + t[..., None] * hits["directions"][:, None, :]
    return grid.optical_depth(points.reshape(-1, 3)).reshape(t.shape)


def _exponential_light_integral(od, light_front, light_back):
    """int_0^1 od e^(-od s) e^-(a + (b - a) s) ds: a uniform slice of optical depth ``od`` whose
    light optical depth runs linearly from ``light_front`` (a) to ``light_back`` (b), as
    od (e^-a - e^-(od + b)) / (od + b - a) (no overflow)."""
    rate = od + (light_back - light_front)
    small = np.abs(rate) < 1e-6
    safe = np.where(small, 1.0, rate)
    return np.where(small, od * np.exp(-light_front) * (1.0 - 0.5 * rate),
                    od * (np.exp(-light_front) - np.exp(-(od + light_back))) / safe)


def render_volume_emulated(particles, lights, view, bounds, scene_depth=None, placement="ENDS", light_slices=None):
    """(H, W, 4) float32 premultiplied RGBA of the froxel integration with slice boundaries
    ``bounds`` (view depths, increasing); the medium outside [bounds[0], bounds[-1]] is lost.
    ``placement``: where a slice is lit, "MIDDLE" of its covered part, "QUANTILE" (the median
    of the emission weight sigma exp(-sigma t) of a uniform slice, nearer its front when dense),
    "CENTROID" (the optical-depth-weighted mean depth of the slice's medium) or "ENDS" (the
    light at both ends of the slice, its optical depth linear between them, integrated exactly
    with the slice's view transmittance: what the GPU does). ``light_slices`` (S, (z0, z1) per
    light, lookup): the light's optical depth read through a SliceLookup instead of exactly."""
    if placement not in PLACEMENTS:
        raise CloudError(f"placement is {placement!r}: use one of {', '.join(PLACEMENTS)}")
    p = particle_arrays(particles)
    lights = checked_lights(lights)
    bounds = np.asarray(bounds, dtype=float)
    if bounds.ndim != 1 or len(bounds) < 2 or not np.all(np.diff(bounds) > 0) or bounds[0] <= 0:
        raise CloudError("slice bounds must be at least two increasing positive view depths: use slice_bounds")
    image = np.zeros((view.height * view.width, 4))
    if len(p["radii"]) == 0:
        return image.reshape(view.height, view.width, 4).astype(np.float32)
    grids = [LightDepthGrid(p["positions"], p["radii"], p["densities"], d, p["smooth"]) for d, _ in lights]
    if light_slices is not None:
        count, ranges, lookup = light_slices
        grids = [SliceLookup(grid, count, depth_range, lookup) for grid, depth_range in zip(grids, ranges)]
    view_row = -np.asarray(view.view_matrix, dtype=float)[2]
    ends = ray_ends(view, scene_depth)
    for hits in iter_tile_hits(view, p["positions"], p["radii"], ends):
        _integrate_tile(hits, p, lights, grids, view_row, bounds, image, placement, ends.reshape(-1)[hits["pixels"]])
    return image.reshape(view.height, view.width, 4).astype(np.float32)


def _integrate_tile(hits, p, lights, grids, view_row, bounds, image, placement, t_end):
    """Bin the tile's chords into the slices and integrate each of its rays into ``image``."""
    rays = len(hits["pixels"])
    origin_depth = hits["origins"] @ view_row[:3] + view_row[3]
    depth_per_t = hits["directions"] @ view_row[:3]
    t_bounds = (bounds[None, :] - origin_depth[:, None]) / depth_per_t[:, None]   # (R, K + 1)
    t_bounds = np.maximum(t_bounds, 0.0)
    ray, sphere = hits["ray"], hits["sphere"]
    # Each chord's overlap with each slice in its profile, summed per ray: the optical depth per froxel.
    lo = np.maximum(hits["t0"][:, None], t_bounds[ray, :-1])
    hi = np.maximum(np.minimum(hits["t1"][:, None], t_bounds[ray, 1:]), lo)
    overlap = interval_optical_depth(p["densities"][sphere][:, None], p["radii"][sphere][:, None],
                                     hits["half"][:, None], hits["t_mid"][:, None], lo, hi,
                                     p["smooth"][sphere][:, None])
    count = bounds.size - 1
    od = np.zeros((rays, count))
    np.add.at(od, ray, overlap)
    # The optical-depth-weighted albedo and anisotropy of each froxel.
    albedo = np.zeros((rays, count, 3))
    np.add.at(albedo, ray, overlap[..., None] * p["albedo"][sphere][:, None, :])
    aniso = np.zeros((rays, count))
    np.add.at(aniso, ray, overlap * p["anisotropy"][sphere][:, None])
    safe = np.maximum(od, 1e-30)
    albedo /= safe[..., None]
    aniso /= safe
    # Light over the part of each slice in front of the surface (t_end: the ray's end, as on the GPU).
    t_lo = t_bounds[:, :-1]
    length = np.maximum(np.minimum(t_bounds[:, 1:], t_end[:, None]) - t_lo, 0.0)
    t_mid = t_lo + length * median_fraction(od) if placement == "QUANTILE" else t_lo + 0.5 * length
    if placement == "CENTROID":
        # The optical-depth-weighted mean depth of the slice's medium (one more value per froxel).
        moment = np.zeros((rays, count))
        np.add.at(moment, ray, overlap * 0.5 * (lo + hi))
        t_mid = np.where(od > 0, moment / safe, t_mid)
    slices = {"od": od, "albedo": albedo, "anisotropy": aniso, "t_lo": t_lo, "length": length, "t_mid": t_mid}
    image[hits["pixels"], :3] = _lit_colour(hits, slices, lights, grids, placement)
    image[hits["pixels"], 3] = -np.expm1(-od.sum(axis=1))


def _lit_colour(hits, slices, lights, grids, placement):
    """(R, 3) in-scattered radiance of each ray's slices, front to back, summed over the suns."""
    od = slices["od"]
    rays, count = od.shape
    view_before = np.exp(-(np.cumsum(od, axis=1) - od))
    colour = np.zeros((rays, 3))
    for grid, (direction, radiance) in zip(grids, lights):
        cos = -(hits["directions"] @ direction)
        phase = henyey_greenstein(np.repeat(cos, count), slices["anisotropy"].ravel()).reshape(rays, count)
        if placement == "ENDS":
            front = _light_depth(grid, hits, slices["t_lo"])
            back = _light_depth(grid, hits, slices["t_lo"] + slices["length"])
            weight = view_before * _exponential_light_integral(od, front, back)
        else:
            weight = view_before * -np.expm1(-od) * np.exp(-_light_depth(grid, hits, slices["t_mid"]))
        colour += np.einsum("rk,rkc->rc", weight * phase, slices["albedo"]) * radiance
    return colour
