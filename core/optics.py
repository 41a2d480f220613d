"""Optics of particle spheres: ray chords and their optical depth for both particle profiles, the
phase function, self-shadowing, and the exact optical depth toward a sun through many spheres.
Pure numpy, float64.

Profiles (``core.model.PARTICLE_PROFILES``) of a sphere of radius r and density ``tau``:
CONSTANT is ``tau`` inside; SMOOTH is ``SMOOTH_PEAK tau (1 - d^2/r^2)`` (Epanechnikov), whose
mass ``SMOOTH_PEAK tau 8 pi r^3 / 15`` equals the constant sphere's ``tau 4 pi r^3 / 3``: tau
is the particle's MEAN density either way. Along a line at impact parameter q (half chord
``h = sqrt(r^2 - q^2)``, x measured from the chord's midpoint) the smooth density is
``k (h^2 - x^2)``, ``k = SMOOTH_PEAK tau / r^2``: the full chord holds ``k 4/3 h^3`` and the part
from the entry to depth s = x + h holds ``k (h^2 x - x^3/3 + 2/3 h^3) = k s^2 (h - s/3)``.
"""

import math

import numpy as np

from .model import CloudError, orthonormal_basis


def sphere_chords(origins, directions, centers, radii):
    """Entry and exit distances of rays ``o + t d`` (``d`` unit) through spheres.

    ``origins``, ``directions`` (R, 3); ``centers`` (K, 3), ``radii`` (K,). Returns ``t0, t1``
    (R, K) with ``t0 <= t1``; a ray that misses a sphere gets ``t0 == t1`` (its closest approach),
    so every clipped chord length ``max(0, min(t1, hi) - max(t0, lo))`` is simply zero there.
    """
    origins = np.asarray(origins, dtype=float)
    directions = np.asarray(directions, dtype=float)
    centers = np.asarray(centers, dtype=float)
    # Relative to a local point, so |c|^2 - 2 c.o + |o|^2 keeps its precision far from the origin.
    local = centers.mean(axis=0) if len(centers) else np.zeros(3)
    c = centers - local
    o = origins - local
    c_dot_d = directions @ c.T
    o_dot_d = np.einsum("rc,rc->r", o, directions)
    t_closest = c_dot_d - o_dot_d[:, None]
    distance2 = np.einsum("kc,kc->k", c, c)[None, :] - 2.0 * (o @ c.T) + np.einsum("rc,rc->r", o, o)[:, None]
    half2 = np.asarray(radii, dtype=float)[None, :] ** 2 - (distance2 - t_closest ** 2)
    half = np.sqrt(np.maximum(half2, 0.0))
    return t_closest - half, t_closest + half


# Peak over mean density of the smooth profile: (4/3) / (8/15), so both profiles hold the same mass.
SMOOTH_PEAK = 2.5


def profile_flags(profile, count):
    """(count,) bool, True for SMOOTH particles, from one profile name or an array of flags."""
    if isinstance(profile, str):
        return np.full(count, profile == "SMOOTH")
    flags = np.zeros(count, dtype=bool) if profile is None else np.asarray(profile, dtype=bool).reshape(-1)
    if flags.shape != (count,):
        raise CloudError(f"{flags.shape[0]} smooth flags for {count} particles: give one per particle")
    return flags


def chord_optical_depth(tau, radius, half, smooth):
    """Optical depth of a whole chord of half length ``half`` through a sphere (broadcasts)."""
    constant = 2.0 * tau * half
    return np.where(smooth, SMOOTH_PEAK * tau * (4.0 / 3.0) * half ** 3 / np.square(radius), constant)


def partial_optical_depth(tau, radius, half, depth, smooth):
    """Optical depth from a chord's entry to ``depth`` along it (clipped to [0, 2 half];
    broadcasts): the closed-form cubic for SMOOTH, ``tau depth`` for CONSTANT."""
    s = np.clip(depth, 0.0, 2.0 * half)
    cubic = SMOOTH_PEAK * tau / np.square(radius) * s * s * (half - s / 3.0)
    return np.where(smooth, cubic, tau * s)


def interval_optical_depth(tau, radius, half, t_mid, t_lo, t_hi, smooth):
    """Optical depth of the part ``[t_lo, t_hi]`` (inside the chord) of a chord centred at
    ``t_mid`` with half length ``half`` (broadcasts)."""
    entry = t_mid - half
    return (partial_optical_depth(tau, radius, half, t_hi - entry, smooth)
            - partial_optical_depth(tau, radius, half, t_lo - entry, smooth))


def henyey_greenstein(cos_theta, g):
    """Henyey-Greenstein phase function, normalised over the sphere (g = 0 gives 1 / (4 pi)).

    ``cos_theta`` is the cosine between the light's travel direction and the direction to the
    eye, ``dot(light.direction, -ray_direction)``; broadcasts over both arguments.
    """
    cos_theta = np.asarray(cos_theta, dtype=float)
    g = np.asarray(g, dtype=float)
    denominator = np.maximum(1.0 + g * g - 2.0 * g * cos_theta, 1e-300)
    return (1.0 - g * g) / (4.0 * math.pi * denominator ** 1.5)


# f(a) = 3 sum_{k>=3} (-1)^(k+1) (k-1)/k! a^(k-3), a = 2x: the small-x series of the closed form,
# which loses about eps / a^3 to cancellation there.
_SERIES_COEFFS = np.array([3.0 * (-1) ** (k + 1) * (k - 1) / math.factorial(k) for k in range(3, 22)])
_SERIES_LIMIT = 1.0


def self_shadow_factor(optical_radius):
    """Volume average over a uniform sphere of ``exp(-tau * distance to its surface toward the
    light)``, a function of the optical radius ``x = tau * r`` only.

    Closed form (a = 2x): ``3/(2x) * (1/2 - (1 - e^-a (1 + a)) / a^2)``; 1 at x = 0, about
    ``1 - 3x/4`` for small x (the mean distance to the surface is 3r/4), ``3/(4x)`` for large x.
    """
    x = np.asarray(optical_radius, dtype=float)
    a = 2.0 * np.maximum(x, 0.0)
    small = a < _SERIES_LIMIT
    a_small = np.where(small, a, 0.0)
    series = np.polynomial.polynomial.polyval(a_small, _SERIES_COEFFS)
    a_big = np.where(small, _SERIES_LIMIT, a)
    closed = 3.0 / a_big * (0.5 + (np.expm1(-a_big) + a_big * np.exp(-a_big)) / (a_big * a_big))
    return np.where(small, series, closed)


def _smooth_self_shadow(optical_radius, nodes=48):
    """The smooth sphere's self-shadowing factor by Gauss-Legendre over its disc (impact
    parameter q) and chords (x from the middle toward the light), weighted by density."""
    t, w = np.polynomial.legendre.leggauss(nodes)
    q = 0.5 * (t + 1.0)                       # r = 1
    h = np.sqrt(1.0 - q * q)
    x = h[:, None] * t[None, :]
    k = SMOOTH_PEAK * np.asarray(optical_radius, dtype=float)[..., None, None]
    density = h[:, None] ** 2 - x * x
    toward_light = h[:, None] ** 2 * (h[:, None] - x) - (h[:, None] ** 3 - x ** 3) / 3.0
    weight = (0.5 * w * q)[:, None] * (w * h[:, None]) * density
    return np.sum(weight * np.exp(-k * toward_light), axis=(-2, -1)) / np.sum(weight)


# The smooth factor tabulated over log optical radius (smooth in log x; the table's interpolation
# error measured under 1e-5 against _smooth_self_shadow, tests/test_particle_profile.py).
_SMOOTH_TABLE_X = np.logspace(-4.0, 3.0, 561)
_SMOOTH_TABLE = _smooth_self_shadow(_SMOOTH_TABLE_X)


def smooth_self_shadow_factor(optical_radius):
    """``self_shadow_factor`` of a SMOOTH sphere (mean density tau, x = tau r): the density-
    weighted mean over the sphere of exp(-its own optical depth toward the light). 1 at x = 0;
    beyond the table (x > 1000) it falls as 1/x like the constant sphere's."""
    x = np.asarray(optical_radius, dtype=float)
    log_x = np.log(np.clip(x, _SMOOTH_TABLE_X[0], None))
    inside = np.interp(log_x, np.log(_SMOOTH_TABLE_X), _SMOOTH_TABLE)
    # Below the table the factor is 1 - c x to first order: a line from (0, 1).
    small = 1.0 - (1.0 - _SMOOTH_TABLE[0]) * x / _SMOOTH_TABLE_X[0]
    big = _SMOOTH_TABLE[-1] * _SMOOTH_TABLE_X[-1] / np.maximum(x, _SMOOTH_TABLE_X[-1])
    return np.where(x < _SMOOTH_TABLE_X[0], small, np.where(x > _SMOOTH_TABLE_X[-1], big, inside))


def profile_self_shadow_factor(optical_radius, smooth):
    """The self-shadowing factor of each sphere in its profile (``smooth`` flags broadcast)."""
    return np.where(smooth, smooth_self_shadow_factor(optical_radius), self_shadow_factor(optical_radius))


class LightDepthGrid:
    """Exact optical depth from points toward a sun through a set of spheres of either profile
    (``smooth`` (K,) flags, a profile name, or None for all CONSTANT).

    Spheres are binned in the light's (u, v) plane (``orthonormal_basis(light direction)``):
    a cell lists every sphere whose disk overlaps it, so a point tests only the spheres of its
    cell. Only the part of each chord on the light's side of the point counts.
    """

    _MAX_CELLS_PER_AXIS = 256
    _PAIRS_PER_BATCH = 1 << 21

    def __init__(self, centers, radii, densities, direction, smooth=None):
        self.u, self.v, self.w = orthonormal_basis(direction)
        centers = np.asarray(centers, dtype=float).reshape(-1, 3)
        self.radii = np.asarray(radii, dtype=float)
        self.densities = np.asarray(densities, dtype=float)
        self.smooth = profile_flags(smooth, len(self.radii))
        self.cu = centers @ self.u
        self.cv = centers @ self.v
        self.cw = centers @ self.w
        n = len(self.radii)
        if n == 0:
            self.cell_start = np.zeros(2, dtype=np.int64)
            self.cell_members = np.zeros(0, dtype=np.int64)
            self.origin = np.zeros(2)
            self.cell = 1.0
            self.shape = (1, 1)
            return
        self.origin = np.array([np.min(self.cu - self.radii), np.min(self.cv - self.radii)])
        span = np.array([np.max(self.cu + self.radii), np.max(self.cv + self.radii)]) - self.origin
        # Cells about a particle radius across: smaller cells mean fewer spheres tested per point
        # but more (Python-level) cells to visit.
        self.cell = max(0.75 * float(np.median(self.radii)), float(span.max()) / self._MAX_CELLS_PER_AXIS)
        self.shape = tuple(np.maximum(np.ceil(span / self.cell).astype(int), 1))
        lo_u = np.clip(((self.cu - self.radii - self.origin[0]) // self.cell).astype(int), 0, self.shape[0] - 1)
        hi_u = np.clip(((self.cu + self.radii - self.origin[0]) // self.cell).astype(int), 0, self.shape[0] - 1)
        lo_v = np.clip(((self.cv - self.radii - self.origin[1]) // self.cell).astype(int), 0, self.shape[1] - 1)
        hi_v = np.clip(((self.cv + self.radii - self.origin[1]) // self.cell).astype(int), 0, self.shape[1] - 1)
        nu = hi_u - lo_u + 1
        nv = hi_v - lo_v + 1
        counts = nu * nv
        member = np.repeat(np.arange(n), counts)
        local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        iu = lo_u[member] + local // nv[member]
        iv = lo_v[member] + local % nv[member]
        # Keep only cells the disk really overlaps (nearest point of the cell within the radius).
        near_u = np.clip(self.cu[member], self.origin[0] + iu * self.cell, self.origin[0] + (iu + 1) * self.cell)
        near_v = np.clip(self.cv[member], self.origin[1] + iv * self.cell, self.origin[1] + (iv + 1) * self.cell)
        overlaps = (near_u - self.cu[member]) ** 2 + (near_v - self.cv[member]) ** 2 <= self.radii[member] ** 2
        cell_id = (iu * self.shape[1] + iv)[overlaps]
        member = member[overlaps]
        order = np.argsort(cell_id, kind="stable")
        self.cell_members = member[order]
        self.cell_start = np.concatenate(
            [[0], np.cumsum(np.bincount(cell_id, minlength=self.shape[0] * self.shape[1]))])

    def optical_depth(self, points, exclude=None):
        """(P,) optical depth from each of ``points`` (P, 3) toward the light.

        ``exclude`` (P,) int: a sphere index to leave out per point (-1 for none), e.g. the
        particle whose centre the point is.
        """
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        result = np.zeros(len(points))
        if len(self.cell_members) == 0 or len(points) == 0:
            return result
        pu = points @ self.u
        pv = points @ self.v
        pw = points @ self.w
        iu = np.floor((pu - self.origin[0]) / self.cell)
        iv = np.floor((pv - self.origin[1]) / self.cell)
        inside = (iu >= 0) & (iu < self.shape[0]) & (iv >= 0) & (iv < self.shape[1])
        index = np.nonzero(inside)[0]
        cell_id = (iu[index] * self.shape[1] + iv[index]).astype(np.int64)
        order = np.argsort(cell_id, kind="stable")
        index = index[order]
        cell_id = cell_id[order]
        cells, first = np.unique(cell_id, return_index=True)
        last = np.append(first[1:], len(cell_id))
        r2 = self.radii ** 2
        for cell, begin, end in zip(cells, first, last):
            members = self.cell_members[self.cell_start[cell]:self.cell_start[cell + 1]]
            if len(members) == 0:
                continue
            step = max(1, self._PAIRS_PER_BATCH // len(members))
            for b in range(begin, end, step):
                at = index[b:min(end, b + step)]
                du = pu[at, None] - self.cu[members]
                dv = pv[at, None] - self.cv[members]
                half = np.sqrt(np.maximum(r2[members] - du * du - dv * dv, 0.0))
                # Toward the light is -w: sphere k's chord spans t in tc -+ half, tc = w_p - w_k;
                # its part at t > 0 is clip(tc + half, 0, 2 half).
                chord = pw[at, None] - self.cw[members]
                chord += half
                np.maximum(chord, 0.0, out=chord)
                np.minimum(chord, 2.0 * half, out=chord)
                smooth = self.smooth[members]
                if np.any(smooth):
                    # The smooth spheres' share of the chord, per unit tau (partial_optical_depth).
                    chord[:, smooth] = partial_optical_depth(1.0, self.radii[members][smooth], half[:, smooth],
                                                             chord[:, smooth], True)
                if exclude is not None:
                    chord[exclude[at, None] == members[None, :]] = 0.0
                result[at] = chord @ self.densities[members]
        return result


def checked_lights(lights):
    """[(unit direction (3,), radiance (3,))] of a list of SunLight."""
    checked = []
    for light in lights:
        direction = np.asarray(light.direction, dtype=float).reshape(-1)
        radiance = np.asarray(light.radiance, dtype=float).reshape(-1)
        length = np.linalg.norm(direction) if direction.shape == (3,) else 0.0
        if not (np.isfinite(length) and length > 0) or radiance.shape != (3,) or not np.all(np.isfinite(radiance)):
            raise CloudError(f"light {light!r} is not a sun: give a finite non-zero direction (3,) "
                             "and a finite RGB radiance (3,)")
        checked.append((direction / length, radiance))
    return checked
