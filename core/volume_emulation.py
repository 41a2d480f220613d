"""CPU emulation of the VOLUME gather (docs/accuracy.md, "Order-independent volume gather").

The medium's optical depth along each pixel's ray is binned into K camera-depth slices
(froxels); one front-to-back integration per pixel then lights each slice (at its two ends by
default, as the GPU does; other placements for the design study) with the exact sun
transmittance (``LightDepthGrid``) and the HG phase. The chords are exact (perfect impostor
profiles) and albedo and g are per froxel (the GPU keeps them per pixel), so what it measures is
the froxel design alone: K, the slice spacing and the light placement. With ``light_slices`` the
light is read instead through emulated light slices (``SliceLookup``: exact boundaries, the
lookup alone; bench/light_slices.py). Pure numpy, used by the design studies
(bench/volume_design.py, bench/light_slices.py) and by tests.
"""

import numpy as np

from .model import CloudError
from .optics import LightDepthGrid, henyey_greenstein, interval_optical_depth
from .rays import iter_tile_hits, ray_ends
from .optics import checked_lights
from .reference_discrete import particle_arrays

SPACINGS = ("LINEAR", "EXPONENTIAL")
PLACEMENTS = ("MIDDLE", "QUANTILE", "CENTROID", "ENDS")


class SliceLookup:
    """The light slices' lookup, emulated over an exact ``LightDepthGrid``: S slices across the
    light depths ``depth_range`` (z0, z1) hold the exact optical depth at their boundaries on
    the point's own light line (no texels, as if the light pass's fill were exact), and a
    point's optical depth is read from the four boundaries around it by ``lookup``, one of
    LOOKUPS (docs/accuracy.md, "Light slices and brightness"): "CUBIC" is the GPU's
    (light_slices.glsl slice_curve), "LINEAR" the GPU's before issue 10's fix."""

    def __init__(self, grid, slices, depth_range, lookup="CUBIC"):
        if lookup not in LOOKUPS:
            raise CloudError(f"lookup is {lookup!r}: use one of {', '.join(LOOKUPS)}")
        self.grid, self.slices, self.read = grid, int(slices), LOOKUPS[lookup]
        self.z0, self.z1 = (float(z) for z in depth_range)

    def _boundary(self, points, w, k):
        """Exact optical depth at slice boundary k (clamped to 0..S) on each point's light line."""
        depth = self.z0 + np.clip(k, 0, self.slices) * (self.z1 - self.z0) / self.slices
        return self.grid.optical_depth(points + (depth - w)[:, None] * self.grid.w[None, :])

    def optical_depth(self, points):
        """(P,) optical depth toward the light at ``points`` (P, 3), read from the slices."""
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        w = points @ self.grid.w
        kf = np.clip((w - self.z0) / (self.z1 - self.z0) * self.slices, 0.0, self.slices)
        k_lo = np.minimum(np.floor(kf), self.slices - 1)
        knots = [self._boundary(points, w, k_lo + i) for i in (-1, 0, 1, 2)]
        return self.read(*knots, kf - k_lo, k_lo == 0, k_lo == self.slices - 1)


def linear_lookup(before, lo, hi, after, f, first, last):
    """Linear between the two enclosing boundaries."""
    return lo + f * (hi - lo)


def mean_lookup(before, lo, hi, after, f, first, last):
    """The slice's mean-transmittance depth (mean_transmittance_depth), constant over the slice."""
    return mean_transmittance_depth(lo, hi)


def centres_lookup(before, lo, hi, after, f, first, last):
    """The slices' mean-transmittance depths at their centres, linear between them; toward 0 at
    z0 and the full column at z1 in the first and last half slices."""
    upper = f >= 0.5
    own = mean_transmittance_depth(lo, hi)
    other = np.where(upper, np.where(last, hi, mean_transmittance_depth(hi, after)),
                     np.where(first, 0.0, mean_transmittance_depth(before, lo)))
    weight = np.abs(f - 0.5) * np.where((upper & last) | (~upper & first), 2.0, 1.0)
    return own + weight * (other - own)


def monotone_slope(left, right):
    """Fritsch-Carlson slope at a boundary between the secants ``left`` and ``right`` (per
    slice): their harmonic mean where both have one sign, else 0, so the curve never overshoots."""
    product = left * right
    return np.where(product > 0, 2.0 * product / np.where(product > 0, left + right, 1.0), 0.0)


def cubic_lookup(before, lo, hi, after, f, first=None, last=None):
    """The monotone cubic Hermite through lo (f = 0) and hi (1), its slopes from the neighbours
    ``before`` (-1) and ``after`` (2): the GPU's lookup (light_slices.glsl slice_curve)."""
    secant = hi - lo
    m0, m1 = monotone_slope(lo - before, secant), monotone_slope(secant, after - hi)
    return lo + secant * (3 * f * f - 2 * f ** 3) + m0 * (f ** 3 - 2 * f * f + f) + m1 * (f ** 3 - f * f)


def kink_lookup(before, lo, hi, after, f, first, last):
    """Where the secants grow (convex) the least convex broken line with the neighbours' slopes
    at the ends, the max of the two lines; where they shrink (concave) the min; else linear."""
    secant, s_prev, s_next = hi - lo, lo - before, after - hi
    from_lo, from_hi = lo + f * s_prev, hi - (1.0 - f) * s_next
    convex = (s_prev <= secant) & (secant <= s_next)
    concave = (s_prev >= secant) & (secant >= s_next)
    return np.where(convex, np.maximum(from_lo, from_hi),
                    np.where(concave, np.minimum(from_lo, from_hi), lo + f * secant))


def entry_lookup(before, lo, hi, after, f, first, last):
    """The cubic, but where the light enters the medium (lo = 0) the medium taken to start
    inside the slice with the next slice's density."""
    entry = np.maximum(hi - (1.0 - f) * np.maximum(after - hi, hi - lo), 0.0)
    return np.where(lo <= 0.0, entry, cubic_lookup(before, lo, hi, after, f))


def square_lookup(before, lo, hi, after, f, first, last):
    """From the two enclosing boundaries alone (the linear lookup's fetches): f^2 where nothing
    lies in front (lo = 0, the light enters the medium in this slice), else linear."""
    return lo + (hi - lo) * np.where(lo <= 0.0, f * f, f)


def mean_transmittance_depth(before, after):
    """The optical depth whose transmittance is the mean of exp(-od) over a slice's medium,
    weighted by its density, whatever the density's shape: od from ``before`` to ``after``
    (t = after - before), before - ln((1 - e^-t) / t) (before + t/2 - t^2/24 as t -> 0)."""
    before = np.asarray(before, dtype=float)
    t = np.maximum(np.asarray(after, dtype=float) - before, 0.0)
    small = t < 1e-4
    safe = np.where(small, 1.0, t)
    return before + np.where(small, 0.5 * t - t * t / 24.0, -np.log(-np.expm1(-safe) / safe))


# The lookups compared (docs/accuracy.md, "Light slices and brightness"), each of the four
# boundary optical depths around the point, its fraction f of its slice, first / last slice.
LOOKUPS = {"LINEAR": linear_lookup, "MEAN": mean_lookup, "CENTRES": centres_lookup, "CUBIC": cubic_lookup,
           "KINK": kink_lookup, "ENTRY": entry_lookup, "SQUARE": square_lookup}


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
