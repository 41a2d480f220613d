"""Camera rays for the CPU references, and the per-tile sphere hits both references walk.

One ray per pixel centre (NDC ``(2(x+0.5)/W - 1, 2(y+0.5)/H - 1)``, row 0 at the bottom),
from the near plane (NDC z = -1) toward the far plane (z = +1), both unprojected through
``inv(P @ V)``. Ray distance t = 0 is the near plane, so ``t >= 0`` is the near-plane clip.
"""

import numpy as np

from .model import CloudError
from .optics import sphere_chords


def view_projection(view):
    """(4, 4) ``P @ V``: world to clip space (the one place it is formed)."""
    return np.asarray(view.projection_matrix, dtype=float) @ np.asarray(view.view_matrix, dtype=float)


def view_depths(points, view):
    """View depth ``-(V p).z`` of world points (..., 3): positive in front of the camera."""
    row = np.asarray(view.view_matrix, dtype=float)[2]
    return -(np.asarray(points, dtype=float) @ row[:3] + row[3])


def near_depth(view):
    """View depth of the near plane (NDC z = -1 unprojected at the image centre)."""
    return float(view_depths(unproject(view, np.zeros(2), -1.0), view))


def unproject(view, ndc_xy, z):
    """World points of NDC ``(x, y)`` (..., 2) at NDC depth ``z``."""
    inverse = np.linalg.inv(view_projection(view))
    clip = np.concatenate([ndc_xy, np.full(ndc_xy.shape[:-1] + (1,), float(z)), np.ones(ndc_xy.shape[:-1] + (1,))], axis=-1)
    world = clip @ inverse.T
    return world[..., :3] / world[..., 3:4]


def _ndc_at_edges(view, x, y):
    """NDC of pixel-edge coordinates ``x`` (0..W) and ``y`` (0..H), broadcast to (..., 2)."""
    x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    return np.stack([2.0 * x / view.width - 1.0, 2.0 * y / view.height - 1.0], axis=-1)


def check_view(view):
    if int(view.width) < 1 or int(view.height) < 1:
        raise CloudError(f"view is {view.width}x{view.height} pixels: give a width and height of at least 1")
    matrix = view_projection(view)
    if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)) or abs(np.linalg.det(matrix)) < 1e-300:
        raise CloudError("view matrices are not finite invertible 4x4 matrices: pass the camera's "
                         "matrix_world.inverted() and calc_matrix_camera(...)")


def camera_rays(view):
    """``origins (H, W, 3)`` on the near plane and unit ``directions (H, W, 3)``, world space."""
    check_view(view)
    ys, xs = np.mgrid[0:view.height, 0:view.width]
    ndc = _ndc_at_edges(view, xs + 0.5, ys + 0.5)
    near = unproject(view, ndc, -1.0)
    far = unproject(view, ndc, 1.0)
    direction = far - near
    return near, direction / np.linalg.norm(direction, axis=-1, keepdims=True)


def ray_t_from_view_depth(view, depth):
    """Ray distance (from the near-plane origin of ``camera_rays``) at which each pixel's ray
    reaches the view depth ``depth (H, W)`` (``z = -(V @ p).z``); inf stays inf."""
    depth = np.asarray(depth, dtype=float)
    if depth.shape != (view.height, view.width):
        raise CloudError(f"scene depth has shape {depth.shape}: give an (H, W) = "
                         f"({view.height}, {view.width}) array of linear view depths (inf where empty)")
    if np.any(np.isnan(depth)):
        raise CloudError("scene depth contains NaN: give linear view depths, inf where there is no surface")
    origins, directions = camera_rays(view)
    view_matrix = np.asarray(view.view_matrix, dtype=float)
    origin_depth = -(origins @ view_matrix[2, :3] + view_matrix[2, 3])
    depth_per_t = -(directions @ view_matrix[2, :3])
    with np.errstate(invalid="ignore"):
        return np.where(np.isinf(depth), np.inf, (depth - origin_depth) / depth_per_t)


def ray_ends(view, scene_depth):
    """(H, W) ray distance where each ray stops: the opaque surface, or inf."""
    if scene_depth is None:
        return np.full((view.height, view.width), np.inf)
    return ray_t_from_view_depth(view, scene_depth)


def _tile_culled(view, x0, x1, y0, y1, centers, radii):
    """Indices of the spheres that may touch the tile's pixels [x0, x1) x [y0, y1): those not
    wholly outside one of its four side planes (exact plane tests, any projection)."""
    corners = _ndc_at_edges(view, np.array([x0, x1, x1, x0]), np.array([y0, y0, y1, y1]))
    near = unproject(view, corners, -1.0)
    far = unproject(view, corners, 1.0)
    inside_point = 0.5 * (near.mean(axis=0) + far.mean(axis=0))
    keep = np.ones(len(radii), dtype=bool)
    for a in range(4):
        b = (a + 1) % 4
        normal = np.cross(near[b] - near[a], far[a] - near[a])
        normal /= np.linalg.norm(normal)
        if np.dot(normal, inside_point - near[a]) < 0:
            normal = -normal
        keep &= (centers - near[a]) @ normal >= -radii
    return np.nonzero(keep)[0]


def iter_tile_hits(view, centers, radii, ray_end, tile=16, max_pairs=1 << 20):
    """Walk the image in tiles; per tile yield a dict of its rays and their sphere hits.

    Keys: ``pixels`` (R,) flat pixel indices ``y * W + x``, ``origins``/``directions`` (R, 3),
    and per hit (ray, sphere) with a chord of positive length inside ``[0, ray_end]``:
    ``ray`` (index into the tile's rays), ``sphere``, ``t0``, ``t1`` (clipped), ``t_mid`` (the
    unclipped chord midpoint, the depth order), ``half`` (the unclipped half chord: with
    t_mid, where the clipped part lies in the particle's profile).
    """
    origins, directions = camera_rays(view)
    centers = np.asarray(centers, dtype=float)
    radii = np.asarray(radii, dtype=float)
    for y0 in range(0, view.height, tile):
        y1 = min(view.height, y0 + tile)
        for x0 in range(0, view.width, tile):
            x1 = min(view.width, x0 + tile)
            candidates = _tile_culled(view, x0, x1, y0, y1, centers, radii)
            if len(candidates) == 0:
                continue
            ys, xs = np.mgrid[y0:y1, x0:x1]
            pixels = (ys * view.width + xs).ravel()
            o = origins.reshape(-1, 3)[pixels]
            d = directions.reshape(-1, 3)[pixels]
            end = ray_end.reshape(-1)[pixels]
            parts = []
            step = max(1, max_pairs // len(pixels))
            for c0 in range(0, len(candidates), step):
                chunk = candidates[c0:c0 + step]
                t0, t1 = sphere_chords(o, d, centers[chunk], radii[chunk])
                lo = np.maximum(t0, 0.0)
                hi = np.minimum(t1, end[:, None])
                ray, k = np.nonzero(hi > lo)
                parts.append((ray, chunk[k], lo[ray, k], hi[ray, k], 0.5 * (t0[ray, k] + t1[ray, k]),
                              0.5 * (t1[ray, k] - t0[ray, k])))
            ray, sphere, lo, hi, mid, half = (np.concatenate(p) for p in zip(*parts))
            if len(ray) == 0:
                continue
            yield {"pixels": pixels, "origins": o, "directions": d,
                   "ray": ray, "sphere": sphere, "t0": lo, "t1": hi, "t_mid": mid, "half": half}
