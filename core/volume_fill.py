"""Block centres filling the inside of a closed triangle mesh (a Blender mesh used as a cloud volume).

The inside test is the parity of a +x ray's crossings, with triangles binned in (y, z) so it
scales to many points. Where a ray grazes an edge or vertex (within rounding), the point is
decided by the generalized winding number instead (sum of the triangles' solid angles seen from
the point, over 4 pi: 1 inside, 0 outside a closed mesh, with no special cases), which is exact
but costs every triangle per point.
"""

import numpy as np

from .model import CloudError

_PAIRS_PER_CHUNK = 1 << 18   # point-triangle pairs evaluated at once (about 50 MB of temporaries)
_MAX_GRID_POINTS = 2_000_000
_LARGEST_COORDINATE = 1e18
_REFINEMENTS = 6             # halvings of the spacing tried for a mesh smaller than one cell


def _as_triangles(triangles, vertex_count=None):
    tris = np.asarray(triangles)
    if tris.size == 0:
        raise CloudError("the mesh has no faces: give the cloud a mesh with a closed volume, "
                         "or use a particle system")
    if tris.ndim != 2 or tris.shape[1] != 3 or not np.issubdtype(tris.dtype, np.integer):
        raise CloudError(f"triangles have shape {tris.shape} and type {tris.dtype}: give a (T, 3) "
                         "integer array of vertex indices (the mesh's loop triangles)")
    if vertex_count is not None and (tris.min() < 0 or tris.max() >= vertex_count):
        raise CloudError(f"triangle indices run from {tris.min()} to {tris.max()} but there are "
                         f"{vertex_count} vertices: pass the vertices the triangles index")
    return tris.astype(np.int64)


def _as_vertices(vertices):
    verts = np.asarray(vertices, dtype=float)
    if verts.ndim != 2 or verts.shape[1] != 3 or len(verts) == 0:
        raise CloudError(f"vertices have shape {verts.shape}: give a (V, 3) array of world positions")
    # Blender clamps an infinite coordinate or scale to FLT_MAX; anything near that (or whose
    # square overflows float32 on the GPU) is as unusable as infinity.
    if not (np.all(np.isfinite(verts)) and np.abs(verts).max() <= _LARGEST_COORDINATE):
        raise CloudError("the mesh has NaN or infinite vertex coordinates (or beyond "
                         f"{_LARGEST_COORDINATE:g}): fix the mesh or its object transform "
                         "(a zero or infinite scale axis or a broken modifier)")
    return verts


def check_closed_mesh(triangles):
    """Raise CloudError unless every edge belongs to exactly two faces, traversed once each way
    (a closed, consistently oriented surface, which the winding-number inside test needs)."""
    tris = _as_triangles(triangles)
    directed = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    if np.any(directed[:, 0] == directed[:, 1]):
        raise CloudError("the mesh has degenerate faces that repeat a vertex: remove them "
                         "(Mesh > Clean Up > Degenerate Dissolve)")
    undirected = np.sort(directed, axis=1)
    _, faces_per_edge = np.unique(undirected, axis=0, return_counts=True)
    open_edges = int(np.count_nonzero(faces_per_edge == 1))
    if open_edges:
        raise CloudError(f"the cloud mesh is not closed: {open_edges} edges belong to only one face; "
                         "close the holes (Mesh > Clean Up > Fill Holes), merge split vertices "
                         "(Mesh > Clean Up > Merge by Distance), or use a particle system")
    crowded_edges = int(np.count_nonzero(faces_per_edge > 2))
    if crowded_edges:
        raise CloudError(f"the cloud mesh is not a closed volume: {crowded_edges} edges belong to more "
                         "than two faces; separate the touching parts or remove inner faces "
                         "(Select > Select All by Trait > Non Manifold)")
    if len(np.unique(directed, axis=0)) != len(directed):
        raise CloudError("the cloud mesh's faces point different ways: make the normals consistent "
                         "(Mesh > Normals > Recalculate Outside)")


def _bounds(verts, tris):
    """Bounds of the vertices the faces use (loose vertices do not widen them)."""
    used = verts[tris].reshape(-1, 3)
    return used.min(axis=0), used.max(axis=0)


def _winding_inside(points, verts, tris):
    """|winding number| > 1/2 for each point (the mesh already checked closed)."""
    inside = np.zeros(len(points), dtype=bool)
    # Per-corner coordinate rows (3 corners x 3 axes of (T,)), so each pair costs a few
    # broadcasts of (C, T) arrays.
    corners = [[verts[tris[:, k], axis] for axis in range(3)] for k in range(3)]
    chunk = max(1, _PAIRS_PER_CHUNK // len(tris))
    for start in range(0, len(points), chunk):
        index = np.arange(start, min(start + chunk, len(points)))
        p = points[index]
        (ax, ay, az), (bx, by, bz), (cx, cy, cz) = (
            [corner[axis][None, :] - p[:, axis, None] for axis in range(3)] for corner in corners)
        la = np.sqrt(ax * ax + ay * ay + az * az)
        lb = np.sqrt(bx * bx + by * by + bz * bz)
        lc = np.sqrt(cx * cx + cy * cy + cz * cz)
        det = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
        denom = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc
                 + (ax * cx + ay * cy + az * cz) * lb + (bx * cx + by * cy + bz * cz) * la)
        # Van Oosterom-Strackee: solid angle = 2 atan2(det, denom); winding = sum / (4 pi).
        winding = np.arctan2(det, denom).sum(axis=1) / (2.0 * np.pi)
        inside[index] = np.abs(winding) > 0.5
    return inside


def _ranges(starts, counts):
    """Concatenated ``arange(starts[i], starts[i] + counts[i])`` for every i."""
    total = int(counts.sum())
    offsets = np.repeat(np.cumsum(counts) - counts - starts, counts)
    return np.arange(total) - offsets


def _ray_parity_inside(points, verts, tris):
    """(inside, unsure) per point from the parity of +x ray crossings.

    Triangles are binned on a (y, z) grid so each point meets only the few whose projection
    could hold it. A point is ``unsure`` when its ray passes within rounding of a triangle's
    edge or vertex, or it lies on the surface; the caller decides those by winding number.
    """
    lo, hi = _bounds(verts, tris)
    size = max(float(np.max(hi - lo)), 1e-300)
    tol = 1e-9 * size            # lengths; far above rounding, far below any modelled detail
    edge_tol = tol * size        # edge functions are lengths squared
    corner_x, corner_y, corner_z = (verts[tris][:, :, axis] for axis in range(3))   # (T, 3) each
    bins = int(np.clip(np.sqrt(len(tris)), 1, 256))
    cell = np.maximum((hi[1:] - lo[1:]) / bins, tol)

    def bin_index(value, axis):
        return np.clip(np.floor((value - lo[axis + 1]) / cell[axis]).astype(np.int64), 0, bins - 1)

    # Every (triangle, cell) its tolerance-widened (y, z) box touches, grouped by cell.
    y0, y1 = bin_index(corner_y.min(axis=1) - tol, 0), bin_index(corner_y.max(axis=1) + tol, 0)
    z0, z1 = bin_index(corner_z.min(axis=1) - tol, 1), bin_index(corner_z.max(axis=1) + tol, 1)
    ny, nz = y1 - y0 + 1, z1 - z0 + 1
    tri_of = np.repeat(np.arange(len(tris)), ny * nz)
    local = _ranges(np.zeros(len(tris), dtype=np.int64), ny * nz)
    cell_of = (y0[tri_of] + local // nz[tri_of]) * bins + z0[tri_of] + local % nz[tri_of]
    order = np.argsort(cell_of, kind="stable")
    tri_by_cell = tri_of[order]
    per_cell = np.bincount(cell_of, minlength=bins * bins)
    cell_start = np.cumsum(per_cell) - per_cell

    inside = np.zeros(len(points), dtype=bool)
    unsure = np.zeros(len(points), dtype=bool)
    point_cell = bin_index(points[:, 1], 0) * bins + bin_index(points[:, 2], 1)
    chunk = max(1, _PAIRS_PER_CHUNK // max(1, int(per_cell.max())))
    for start in range(0, len(points), chunk):
        index = np.arange(start, min(start + chunk, len(points)))
        counts = per_cell[point_cell[index]]
        point = np.repeat(index, counts)
        tri = tri_by_cell[_ranges(cell_start[point_cell[index]], counts)]
        px, py, pz = points[point, 0], points[point, 1], points[point, 2]
        ty, tz = corner_y[tri], corner_z[tri]
        # Edge functions in the (y, z) plane: edge k runs from corner k to corner k+1.
        edge = np.stack([(ty[:, (k + 1) % 3] - ty[:, k]) * (pz - tz[:, k])
                         - (tz[:, (k + 1) % 3] - tz[:, k]) * (py - ty[:, k]) for k in range(3)], axis=1)
        area = edge.sum(axis=1)
        in_closure = np.all(edge >= -edge_tol, axis=1) | np.all(edge <= edge_tol, axis=1)
        on_edge = in_closure & np.any(np.abs(edge) <= edge_tol, axis=1)
        strictly = in_closure & ~on_edge & (np.abs(area) > 0)
        # Barycentric x of the hit: corner k+2 is weighted by the edge function of edge k.
        safe_area = np.where(strictly, area, 1.0)
        hit_x = (edge[:, 0] * corner_x[tri, 2] + edge[:, 1] * corner_x[tri, 0]
                 + edge[:, 2] * corner_x[tri, 1]) / safe_area
        on_surface = strictly & (np.abs(hit_x - px) <= tol)
        crossing = strictly & (hit_x > px)
        inside[index] = np.bincount(point - start, weights=crossing, minlength=len(index)) % 2 == 1
        unsure[index] = np.bincount(point - start, weights=on_edge | on_surface, minlength=len(index)) > 0
    return inside, unsure


def _inside(points, verts, tris):
    """Inside test for an already checked closed mesh: ray parity, winding number where unsure."""
    lo, hi = _bounds(verts, tris)
    inside = np.zeros(len(points), dtype=bool)
    candidates = np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1))
    ray_inside, unsure = _ray_parity_inside(points[candidates], verts, tris)
    inside[candidates] = ray_inside
    inside[candidates[unsure]] = _winding_inside(points[candidates[unsure]], verts, tris)
    return inside


def points_inside_mesh(points, vertices, triangles):
    """(P,) bool: which points lie inside the closed triangle mesh (vertices (V,3), triangles (T,3) int).

    Points exactly on the surface may go either way. Raises CloudError for an open or badly
    shaped mesh (see ``check_closed_mesh``)."""
    verts = _as_vertices(vertices)
    tris = _as_triangles(triangles, len(verts))
    check_closed_mesh(tris)
    points = np.asarray(points, dtype=float)
    if points.size == 0:
        return np.zeros(0, dtype=bool)
    if points.ndim != 2 or points.shape[1] != 3 or not np.all(np.isfinite(points)):
        raise CloudError(f"query points have shape {points.shape} or are not finite: give a finite (P, 3) array")
    return _inside(points, verts, tris)


def _volume_centroid(verts, tris):
    """Centroid of the enclosed volume (signed tetrahedra from the origin); the vertex mean
    when the volume is zero."""
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    volumes = np.einsum("tk,tk->t", a, np.cross(b, c)) / 6.0
    total = volumes.sum()
    if total == 0.0:
        return verts[tris].reshape(-1, 3).mean(axis=0)
    return (volumes[:, None] * (a + b + c)).sum(axis=0) / (4.0 * total)


def _jittered_grid(lo, hi, spacing, rng, jitter):
    # Counted in float first: a huge mesh (an object scaled to infinity is FLT_MAX wide) would
    # overflow int64 and pass the limit as a garbage count.
    counts = np.maximum(np.ceil((hi - lo) / spacing), 1.0)
    total = float(np.prod(counts))
    if not total <= _MAX_GRID_POINTS:
        raise CloudError(f"filling the mesh at block spacing {spacing:g} would test {total:.3g} grid points: "
                         "raise block_radius or make the object smaller")
    counts = counts.astype(np.int64)
    middle = 0.5 * (lo + hi)
    axes = [middle[k] + (np.arange(counts[k]) - 0.5 * (counts[k] - 1)) * spacing for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return grid + rng.uniform(-jitter, jitter, grid.shape) * spacing


def fill_mesh_volume(vertices, triangles, spacing, seed=0, jitter=0.35):
    """(M,3) block centres filling a closed mesh: a cubic grid of ``spacing``, centred on the
    mesh bounds, each point jittered by up to ``jitter * spacing`` per axis (seeded), kept where
    inside the mesh.

    The caller passes WORLD-space vertices (V,3) of the evaluated mesh (modifiers and object
    transform applied) and its loop-triangle vertex indices (T,3); ``spacing`` = the world block
    radius, so each block overlaps its neighbours and the cloud has no gaps.

    A mesh too small for any grid point to fall inside still gives one block: the centroid of
    its volume if that is inside, otherwise the inside point nearest the centroid on a grid of
    halved spacing (halved up to 6 times); empty only if even that finds none (a sliver).
    """
    return run_steps(fill_steps(vertices, triangles, spacing, seed, jitter))


def run_steps(steps):
    """The value a step generator returns, running it to its end."""
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value


# Grid points tested per step of ``fill_steps``: about 30 ms each on llvmpipe's 2-core machine.
FILL_STEP_POINTS = 20_000


def fill_steps(vertices, triangles, spacing, seed=0, jitter=0.35, points_per_step=None):
    """``fill_mesh_volume`` in steps (a generator): yields the fraction of the grid tested so far
    and returns the centres, the same ones (the grid and its jitter are drawn first, whole).
    ``points_per_step``: default FILL_STEP_POINTS."""
    points_per_step = int(points_per_step or FILL_STEP_POINTS)
    verts = _as_vertices(vertices)
    tris = _as_triangles(triangles, len(verts))
    check_closed_mesh(tris)
    if not (np.isfinite(spacing) and spacing > 0):
        raise CloudError(f"block spacing is {spacing}: set a positive, finite block_radius")
    if not (0.0 <= jitter <= 0.5):
        raise CloudError(f"jitter is {jitter}: give a fraction of the spacing from 0 to 0.5")
    rng = np.random.default_rng(seed)
    lo, hi = _bounds(verts, tris)
    grid = _jittered_grid(lo, hi, spacing, rng, jitter)
    inside = np.zeros(len(grid), dtype=bool)
    for start in range(0, len(grid), points_per_step):
        inside[start:start + points_per_step] = _inside(grid[start:start + points_per_step], verts, tris)
        yield min(1.0, (start + points_per_step) / len(grid))
    centers = grid[inside]
    if len(centers):
        return centers
    return _fallback_center(verts, tris, spacing, rng, lo, hi)


def _fallback_center(verts, tris, spacing, rng, lo, hi):
    """The one block of a mesh too small for the grid (see ``fill_mesh_volume``)."""
    centroid = _volume_centroid(verts, tris)
    if _inside(centroid[None], verts, tris)[0]:
        return centroid[None]
    finer = spacing
    for _ in range(_REFINEMENTS):
        finer *= 0.5
        grid = _jittered_grid(lo, hi, finer, rng, 0.0)
        inside = grid[_inside(grid, verts, tris)]
        if len(inside):
            return inside[[np.argmin(np.linalg.norm(inside - centroid, axis=1))]]
    return np.zeros((0, 3))
