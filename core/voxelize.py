"""The particles' summed density on a voxel grid (pure numpy): what Bake to Volume writes and
what the benchmark's Cycles ground truth renders.

The density field of a cloud is the SUM of its spheres, each in its profile (constant, or the
smooth ``1 - d^2/r^2`` of core/optics.py; Geometry Nodes' "Points to Volume" makes the union of
constant spheres instead, see bench/cycles_reference.py). A voxel holds the mean density over
its cell: each sphere's profile over the cells is found by supersampling, then scaled so the
sphere deposits exactly its own mass ``tau * 4/3 pi r^3`` (the same for both profiles) (a sphere smaller than
the sample spacing would otherwise vanish or double). So the grid's integral equals the
particles' sum of tau times volume to rounding, at any voxel size; the shape is what the voxel
size costs, and ``voxelisation_error`` measures it along camera rays.
"""

import numpy as np

from .model import CloudError
from .optics import profile_flags

SUPERSAMPLE = 2          # sub-samples per voxel axis for the sphere/voxel overlap fractions
# (4 per axis changed the measured optical-depth error by under 2 % of itself: the voxel size dominates)
MAX_VOXELS = 2 ** 27     # a dense float64 grid of 1 GiB: above it a bake asks for a larger voxel size
VDB_BYTES_PER_VOXEL = 4  # float32 leaf voxels (OpenVDB stores only the active, non-zero ones)


def _as_particles(positions, radii, densities):
    positions = np.asarray(positions, dtype=float).reshape(-1, 3)
    radii = np.asarray(radii, dtype=float).reshape(-1)
    densities = np.asarray(densities, dtype=float).reshape(-1)
    if not (len(positions) == len(radii) == len(densities)):
        raise CloudError(f"{len(positions)} positions, {len(radii)} radii and {len(densities)} densities: "
                         "give one radius and one density per particle")
    return positions, radii, densities


def grid_layout(positions, radii, voxel_size):
    """``(shape, origin)`` of the grid ``voxelise`` makes: voxel (i, j, k) is centred on
    ``origin + voxel_size * (i, j, k)``, with one empty voxel padding every side so trilinear
    interpolation falls to zero outside the cloud. CloudError for no particles or a bad size."""
    h = float(voxel_size)
    if not (np.isfinite(h) and h > 0):
        raise CloudError(f"the voxel size is {voxel_size}: give a positive size in world units")
    positions = np.asarray(positions, dtype=float).reshape(-1, 3)
    radii = np.asarray(radii, dtype=float).reshape(-1)
    if len(positions) == 0:
        raise CloudError("the cloud has no particles to voxelise: check its source (mesh or particle system)")
    lo = (positions - radii[:, None]).min(axis=0) - h
    hi = (positions + radii[:, None]).max(axis=0) + h
    shape = tuple(int(n) for n in np.ceil((hi - lo) / h).astype(int) + 2)
    return shape, lo


def check_size(shape, voxel_size):
    """CloudError when a grid of ``shape`` exceeds MAX_VOXELS; the message gives a voxel size that fits."""
    voxels = int(np.prod(shape, dtype=np.int64))
    if voxels > MAX_VOXELS:
        fitting = float(voxel_size) * (voxels / MAX_VOXELS) ** (1.0 / 3.0) * 1.05
        raise CloudError(f"a voxel size of {voxel_size:g} needs {voxels:,} voxels (at most {MAX_VOXELS:,}): "
                         f"use a voxel size of {fitting:.3g} or more")


def estimate(positions, radii, voxel_size):
    """What a bake at ``voxel_size`` costs, before it runs: dict ``shape``, ``voxels`` (dense
    count), ``active_voxels`` (an upper bound: the cells the spheres can touch, capped by the
    dense count) and ``file_bytes`` (that many float32 voxels)."""
    shape, _ = grid_layout(positions, radii, voxel_size)
    dense = int(np.prod(shape, dtype=np.int64))
    per_sphere = np.ceil(2.0 * np.asarray(radii, dtype=float) / float(voxel_size) + 1.0) ** 3
    active = int(min(dense, per_sphere.sum()))
    return {"shape": shape, "voxels": dense, "active_voxels": active, "file_bytes": active * VDB_BYTES_PER_VOXEL}


def voxelise(positions, radii, densities, voxel_size, supersample=SUPERSAMPLE, smooth=None):
    """The summed sphere densities as cell means on a grid of ``voxel_size``; ``smooth`` (N,)
    flags (or a profile name; None: all CONSTANT) give each sphere's profile.

    Returns ``(grid (nx, ny, nz) float32, origin (3,))`` (see ``grid_layout``). CloudError when
    the grid would exceed MAX_VOXELS (the message gives a voxel size that fits).
    """
    positions, radii, densities = _as_particles(positions, radii, densities)
    smooth = profile_flags(smooth, len(radii))
    h = float(voxel_size)
    shape, origin = grid_layout(positions, radii, h)
    check_size(shape, h)
    grid = np.zeros(shape, dtype=np.float64)
    s = int(supersample)
    sub = (np.arange(s) + 0.5) / s - 0.5  # sub-sample offsets inside a voxel, in voxels
    for p, r, tau, is_smooth in zip(positions, radii, densities, smooth):
        first = np.maximum(np.floor((p - r - origin) / h + 0.5).astype(int), 0)
        last = np.minimum(np.floor((p + r - origin) / h + 0.5).astype(int) + 1, shape)
        axes = [((np.arange(first[a], last[a])[:, None] + sub[None, :]).ravel() * h + origin[a] - p[a]) ** 2
                for a in range(3)]
        d2 = axes[0][:, None, None] + axes[1][None, :, None] + axes[2][None, None, :]
        # The profile's shape at the sub-samples (its scale comes from the mass below).
        inside = np.maximum(1.0 - d2 / (r * r), 0.0) if is_smooth else (d2 <= r * r).astype(float)
        n = last - first
        fraction = inside.reshape(n[0], s, n[1], s, n[2], s).mean(axis=(1, 3, 5))
        # Each sphere deposits exactly its mass (in voxel units: tau * volume / h^3).
        mass = tau * (4.0 / 3.0) * np.pi * r ** 3 / h ** 3
        covered = fraction.sum()
        if covered > 0:
            grid[first[0]:last[0], first[1]:last[1], first[2]:last[2]] += fraction * (mass / covered)
        else:  # smaller than the sample spacing: all of it in the cell holding its centre
            grid[tuple(np.floor((p - origin) / h + 0.5).astype(int))] += mass
    return grid.astype(np.float32), origin


def trilinear(grid, origin, voxel_size, points):
    """Trilinear interpolation of voxel-centre values at world ``points`` (P, 3); 0 outside."""
    index = (np.asarray(points, dtype=float) - origin) / voxel_size
    base = np.floor(index).astype(np.int64)
    frac = index - base
    shape = np.array(grid.shape)
    value = np.zeros(len(index))
    for corner in range(8):
        offset = np.array([(corner >> a) & 1 for a in range(3)])
        at = base + offset
        valid = np.all((at >= 0) & (at < shape), axis=1)
        weight = np.prod(np.where(offset == 1, frac, 1.0 - frac), axis=1)
        value[valid] += weight[valid] * grid[at[valid, 0], at[valid, 1], at[valid, 2]]
    return value


def grid_optical_depth(grid, origin, voxel_size, origins, directions, steps_per_voxel=4):
    """(R,) optical depth along rays through the trilinearly interpolated grid (midpoint rule)."""
    origins = np.asarray(origins, dtype=float).reshape(-1, 3)
    directions = np.asarray(directions, dtype=float).reshape(-1, 3)
    lo = origin - 0.5 * voxel_size
    hi = origin + (np.array(grid.shape) - 0.5) * voxel_size
    with np.errstate(divide="ignore", invalid="ignore"):
        t_a = (lo - origins) / directions
        t_b = (hi - origins) / directions
    t_near = np.maximum(np.nanmax(np.minimum(t_a, t_b), axis=1), 0.0)
    t_far = np.nanmin(np.maximum(t_a, t_b), axis=1)
    dt = voxel_size / steps_per_voxel
    result = np.zeros(len(origins))
    hit = np.flatnonzero(t_far > t_near)
    for start in range(0, len(hit), 256):
        rays = hit[start:start + 256]
        count = int(np.ceil((t_far[rays] - t_near[rays]).max() / dt))
        t = t_near[rays, None] + (np.arange(count)[None, :] + 0.5) * dt
        inside = t < t_far[rays, None]
        points = origins[rays, None, :] + t[..., None] * directions[rays, None, :]
        values = trilinear(grid, origin, voxel_size, points.reshape(-1, 3)).reshape(t.shape)
        result[rays] = (values * inside).sum(axis=1) * dt
    return result


def voxelisation_error(exact_optical_depth, grid_depth):
    """Relative errors of the grid against the exact optical depth per ray.

    ``alpha_rel_rmse``: RMSE of ``1 - exp(-od)`` over rays with exact alpha > 0.01, divided by
    their mean exact alpha; ``od_rel_rmse`` the same for the optical depth itself.
    """
    exact = np.asarray(exact_optical_depth, dtype=float).ravel()
    approx = np.asarray(grid_depth, dtype=float).ravel()
    alpha_exact = -np.expm1(-exact)
    alpha_grid = -np.expm1(-approx)
    covered = alpha_exact > 0.01
    if not np.any(covered):
        return {"alpha_rel_rmse": 0.0, "od_rel_rmse": 0.0, "covered_rays": 0}
    alpha_rmse = np.sqrt(np.mean((alpha_grid[covered] - alpha_exact[covered]) ** 2))
    od_rmse = np.sqrt(np.mean((approx[covered] - exact[covered]) ** 2))
    return {"alpha_rel_rmse": float(alpha_rmse / alpha_exact[covered].mean()),
            "od_rel_rmse": float(od_rmse / exact[covered].mean()),
            "covered_rays": int(covered.sum())}
