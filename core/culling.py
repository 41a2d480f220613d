"""What a view cannot see: blocks outside the view frustum, blocks wholly behind opaque surfaces,
and whether an opaque object's box can touch the clouds at all (scene depth then is not needed).

Every test is conservative: it leaves out only what provably draws nothing, so an image rendered
with culling equals the one without. A block draws a fragment only where the camera impostor is
covered at the pixel's ray: within ``E (1 + 2 sqrt(2) / R)`` of the centre across the ray (a
bilinear lookup reaches one texel diagonal past the particles, all within E), with front and back
depths within E along it; so a sphere of ``block_reach(R) * s * E`` stands for the block.
"""

from dataclasses import dataclass
import math

import numpy as np

from .model import BlockSet
from .rays import near_depth, view_depths, view_projection


def block_reach(resolution):
    """Radius, in units of s E, of the sphere holding every point a block draws at impostor ``resolution``."""
    return math.hypot(1.0 + 2.0 * math.sqrt(2.0) / float(resolution), 1.0)


def block_spheres(blocks, resolution=8):
    """(centres (M, 3), radii (M,)) of the spheres that hold everything each block can draw
    (``resolution`` the impostor resolution; the default, the smallest, is the widest)."""
    extents = np.array([p.extent for p in blocks.prototypes])
    ids = np.asarray(blocks.prototype_ids, dtype=np.int64)
    centres = np.asarray(blocks.centers, dtype=float).reshape(-1, 3)
    return centres, block_reach(resolution) * np.asarray(blocks.scales, dtype=float) * extents[ids]


def subset_blocks(blocks, keep):
    """The BlockSet of the instances where ``keep`` (bool mask or indices) selects, same prototypes."""
    return BlockSet(prototypes=blocks.prototypes, centers=np.asarray(blocks.centers)[keep],
                    scales=np.asarray(blocks.scales)[keep], prototype_ids=np.asarray(blocks.prototype_ids)[keep],
                    density_scales=np.asarray(blocks.density_scales)[keep], albedo=np.asarray(blocks.albedo)[keep],
                    anisotropy=np.asarray(blocks.anisotropy)[keep])


def frustum_planes(view):
    """(6, 4) unit-normal planes (n, d) of the view frustum, ``n . p + d >= 0`` inside (left,
    right, bottom, top, near, far), from the rows of P V (any projection)."""
    m = view_projection(view)
    planes = np.array([m[3] + m[0], m[3] - m[0], m[3] + m[1], m[3] - m[1], m[3] + m[2], m[3] - m[2]])
    return planes / np.linalg.norm(planes[:, :3], axis=1, keepdims=True)


def spheres_in_frustum(centres, radii, view):
    """(M,) bool: the sphere is not wholly outside one frustum plane."""
    planes = frustum_planes(view)
    distances = np.asarray(centres, dtype=float).reshape(-1, 3) @ planes[:, :3].T + planes[:, 3]
    return np.all(distances >= -np.asarray(radii, dtype=float)[:, None], axis=1)


def _pixel_ranges(lo, hi, whole, view):
    """Inclusive pixel ranges (K, 4) ``x0, y0, x1, y1`` whose pixel centres lie in the NDC boxes
    ``lo``..``hi`` (K, 2), the whole image where ``whole``; clamped to the image (a range wholly
    off one side comes out empty: x0 > x1 or y0 > y1)."""
    # Beyond +-3 only "off this side" matters (and huge values would overflow the integers).
    lo = np.where(whole[:, None], -1.0, np.clip(lo, -3.0, 3.0))
    hi = np.where(whole[:, None], 1.0, np.clip(hi, -3.0, 3.0))
    size = np.array([view.width, view.height], dtype=float)
    # Pixel x sees NDC 2 (x + 0.5) / W - 1; one pixel of slack each side for rounding.
    first = np.maximum(np.floor((lo + 1.0) * 0.5 * size - 0.5) - 1, 0)
    last = np.minimum(np.ceil((hi + 1.0) * 0.5 * size - 0.5) + 1, size - 1)
    return np.concatenate([first, last], axis=1).astype(np.int64)


def pixel_rectangles(corners, view):
    """Pixel ranges (see _pixel_ranges) that may see the convex hulls of ``corners`` (K, C, 3
    world points); the whole image where a corner lies on or behind the camera plane (its
    projection is then not bounded)."""
    corners = np.asarray(corners, dtype=float)
    m = view_projection(view)
    clip = corners @ m.T[:3] + m[:, 3]
    w = clip[..., 3]
    whole = np.any(w <= 1e-12 * np.max(np.abs(clip), axis=-1), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ndc = clip[..., :2] / np.where(whole[:, None], 1.0, w)[..., None]
    return _pixel_ranges(ndc.min(axis=1), ndc.max(axis=1), whole, view)


def sphere_rectangles(centres, radii, view):
    """Pixel ranges (see _pixel_ranges) that may see each sphere: its exact projected bounds.

    Orthographic: NDC x is affine, so it spans its centre value +- r |gradient|. Perspective
    (w = -z, rows without a constant term, as Blender's cameras and viewports give): the extremes
    of ``f = (a . p) / -p.z`` are the planes ``a . p + f p.z = 0`` through the eye tangent to the
    sphere, two roots of a quadratic; a sphere reaching the camera plane is unbounded (whole image).
    Other projections: the sphere's bounding cube."""
    centres = np.asarray(centres, dtype=float).reshape(-1, 3)
    radii = np.asarray(radii, dtype=float)
    projection = np.asarray(view.projection_matrix, dtype=float)
    view_matrix = np.asarray(view.view_matrix, dtype=float)
    local = centres @ view_matrix[:3, :3].T + view_matrix[:3, 3]
    if np.allclose(projection[3], (0.0, 0.0, 0.0, 1.0)):
        rows = projection[:2]
        middle = local @ rows[:, :3].T + rows[:, 3]
        spread = radii[:, None] * np.linalg.norm(rows[:, :3], axis=1)
        return _pixel_ranges(middle - spread, middle + spread, np.zeros(len(radii), dtype=bool), view)
    if not (np.allclose(projection[3], (0.0, 0.0, -1.0, 0.0)) and projection[0, 3] == 0 and projection[1, 3] == 0):
        return pixel_rectangles(_sphere_boxes(centres, radii), view)
    z = local[:, 2]
    whole = -z <= radii * (1.0 + 1e-9)
    q = np.where(whole, 1.0, z * z - radii * radii)
    bounds = []
    for row in projection[:2, :3]:
        a = local[:, :2] @ row[:2]
        b = row[0] ** 2 + row[1] ** 2
        root = radii * np.sqrt(np.maximum(a * a + b * q, 0.0))
        bounds.append(((-a * z - root) / q - row[2], (-a * z + root) / q - row[2]))
    (x_lo, x_hi), (y_lo, y_hi) = bounds
    lo = np.stack([np.minimum(x_lo, x_hi), np.minimum(y_lo, y_hi)], axis=1)
    hi = np.stack([np.maximum(x_lo, x_hi), np.maximum(y_lo, y_hi)], axis=1)
    return _pixel_ranges(lo, hi, whole, view)


def _sphere_boxes(centres, radii):
    """(M, 8, 3) corners of the world-axis cubes around spheres (their projection holds the sphere's)."""
    signs = np.array([(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    return np.asarray(centres, dtype=float).reshape(-1, 1, 3) + np.asarray(radii, dtype=float)[:, None, None] * signs


class MaxDepthPyramid:
    """Maximum scene depth over pixel rectangles, answered from a max mip pyramid (level k holds
    the maximum over 2^k x 2^k pixels): each rectangle reads the 2 x 2 cells of the first level
    whose cells are at least as large as it is, a superset of it, so the answer is never too small."""

    def __init__(self, depth):
        level = np.asarray(depth, dtype=np.float64)
        self.levels = [level]
        while max(level.shape) > 1:
            height, width = level.shape
            padded = np.full((height + height % 2, width + width % 2), -np.inf)
            padded[:height, :width] = level
            level = np.maximum(np.maximum(padded[0::2, 0::2], padded[0::2, 1::2]),
                               np.maximum(padded[1::2, 0::2], padded[1::2, 1::2]))
            self.levels.append(level)

    def max_over(self, rectangles):
        """(K,) maximum depth over each inclusive rectangle ``x0, y0, x1, y1`` (non-empty, in the image)."""
        rectangles = np.asarray(rectangles, dtype=np.int64).reshape(-1, 4)
        span = np.maximum(rectangles[:, 2] - rectangles[:, 0], rectangles[:, 3] - rectangles[:, 1]) + 1
        levels = np.minimum(np.ceil(np.log2(np.maximum(span, 1))).astype(np.int64), len(self.levels) - 1)
        result = np.empty(len(rectangles))
        for k in np.unique(levels):
            rows = levels == k
            level = self.levels[k]
            x0, y0, x1, y1 = (np.minimum(rectangles[rows, i] >> k, level.shape[1 - i % 2] - 1) for i in range(4))
            result[rows] = np.maximum(np.maximum(level[y0, x0], level[y0, x1]), np.maximum(level[y1, x0], level[y1, x1]))
        return result


def occluded_spheres(centres, radii, view, depth):
    """(M,) bool: the sphere lies wholly behind the opaque surfaces over every pixel that may
    see it: its nearest view depth beyond the largest scene depth (H, W; inf where empty) there."""
    centres = np.asarray(centres, dtype=float).reshape(-1, 3)
    radii = np.asarray(radii, dtype=float)
    rectangles = sphere_rectangles(centres, radii, view)
    nearest = view_depths(centres, view) - radii
    seen = (rectangles[:, 0] <= rectangles[:, 2]) & (rectangles[:, 1] <= rectangles[:, 3])
    result = np.zeros(len(centres), dtype=bool)
    if np.any(seen):
        result[seen] = nearest[seen] > MaxDepthPyramid(depth).max_over(rectangles[seen])
    return result


@dataclass(frozen=True)
class ScreenRegion:
    """Where some spheres can be seen: inclusive pixel ``rectangle`` (x0, y0, x1, y1) and the
    view ``depths`` (near, far) they span; ``rectangle`` None when nothing of them is in view."""

    view: object
    rectangle: tuple
    depths: tuple

    @classmethod
    def of_spheres(cls, centres, radii, view):
        centres = np.asarray(centres, dtype=float).reshape(-1, 3)
        radii = np.asarray(radii, dtype=float)
        inside = spheres_in_frustum(centres, radii, view)
        if not np.any(inside):
            return cls(view, None, (math.inf, -math.inf))
        rectangles = sphere_rectangles(centres[inside], radii[inside], view)
        depth = view_depths(centres[inside], view)
        rectangle = (int(rectangles[:, 0].min()), int(rectangles[:, 1].min()),
                     int(rectangles[:, 2].max()), int(rectangles[:, 3].max()))
        if rectangle[0] > rectangle[2] or rectangle[1] > rectangle[3]:
            return cls(view, None, (math.inf, -math.inf))
        return cls(view, rectangle, (float(np.min(depth - radii[inside])), float(np.max(depth + radii[inside]))))

    def overlaps_boxes(self, corners):
        """(K,) bool: the convex hull of each box's ``corners`` (K, C, 3 world) may hide part of the
        region: its rectangle meets the region's and it comes nearer than the region's far end
        (something wholly behind the clouds, or behind the camera, changes nothing)."""
        corners = np.asarray(corners, dtype=float).reshape(len(corners), -1, 3)
        if self.rectangle is None or len(corners) == 0:
            return np.zeros(len(corners), dtype=bool)
        depths = view_depths(corners, self.view)
        rectangles = pixel_rectangles(corners, self.view)
        x0, y0, x1, y1 = self.rectangle
        meets = (rectangles[:, 0] <= x1) & (rectangles[:, 2] >= x0) & (rectangles[:, 1] <= y1) & (rectangles[:, 3] >= y0)
        return meets & (depths.min(axis=1) < self.depths[1]) & (depths.max(axis=1) > near_depth(self.view))
