import numpy as np
import pytest

from impostor_clouds.core.model import CloudError
from impostor_clouds.core.volume_fill import check_closed_mesh, fill_mesh_volume, points_inside_mesh

# The four corners of each cube face, counter-clockwise seen from outside: (axis, side) -> offsets.
_FACE_CORNERS = {
    (0, 0): [(0, 0, 0), (0, 0, 1), (0, 1, 1), (0, 1, 0)],
    (0, 1): [(1, 0, 0), (1, 1, 0), (1, 1, 1), (1, 0, 1)],
    (1, 0): [(0, 0, 0), (1, 0, 0), (1, 0, 1), (0, 0, 1)],
    (1, 1): [(0, 1, 0), (0, 1, 1), (1, 1, 1), (1, 1, 0)],
    (2, 0): [(0, 0, 0), (0, 1, 0), (1, 1, 0), (1, 0, 0)],
    (2, 1): [(0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)],
}


def voxel_mesh(cells, size=1.0, origin=(0.0, 0.0, 0.0)):
    """Closed, outward-oriented boundary of a union of unit voxels (vertices shared on the lattice)."""
    cells = {tuple(c) for c in cells}
    index, verts, tris = {}, [], []

    def vertex(p):
        if p not in index:
            index[p] = len(verts)
            verts.append(p)
        return index[p]

    for cell in sorted(cells):
        for (axis, side), corners in _FACE_CORNERS.items():
            neighbour = list(cell)
            neighbour[axis] += 1 if side else -1
            if tuple(neighbour) in cells:
                continue
            quad = [vertex(tuple(cell[k] + c[k] for k in range(3))) for c in corners]
            tris += [[quad[0], quad[1], quad[2]], [quad[0], quad[2], quad[3]]]
    return np.asarray(origin) + size * np.array(verts, dtype=float), np.array(tris)


def torus_mesh(major=1.0, minor=0.4, nu=48, nv=24):
    u, v = np.meshgrid(np.arange(nu) * 2 * np.pi / nu, np.arange(nv) * 2 * np.pi / nv, indexing="ij")
    verts = np.stack([(major + minor * np.cos(v)) * np.cos(u), (major + minor * np.cos(v)) * np.sin(u),
                      minor * np.sin(v)], axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a, b = i * nv + j, ((i + 1) % nu) * nv + j
    c, d = ((i + 1) % nu) * nv + (j + 1) % nv, i * nv + (j + 1) % nv
    tris = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return verts, tris


def test_cube_inside():
    verts, tris = voxel_mesh([(0, 0, 0)])
    assert len(tris) == 12
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.5, 1.5, (4000, 3))
    expected = np.all((points > 0) & (points < 1), axis=1)
    np.testing.assert_array_equal(points_inside_mesh(points, verts, tris), expected)
    # Points whose axis rays run exactly through edges, vertices and face diagonals.
    special = np.array([[0.5, 0.5, 0.5], [0.5, 1e-9, 1e-9], [-1.0, 0.0, 0.0], [-1.0, 1.0, 1.0], [2.0, 0.5, 0.5]])
    assert points_inside_mesh(special, verts, tris).tolist() == [True, True, False, False, False]


def test_inverted_cube_still_inside():
    verts, tris = voxel_mesh([(0, 0, 0)])
    assert points_inside_mesh([[0.5, 0.5, 0.5], [2.0, 0.5, 0.5]], verts, tris[:, ::-1]).tolist() == [True, False]


def test_torus_hole_is_outside():
    verts, tris = torus_mesh()
    rng = np.random.default_rng(1)
    points = rng.uniform([-1.5, -1.5, -0.5], [1.5, 1.5, 0.5], (5000, 3))
    tube_distance = np.hypot(np.hypot(points[:, 0], points[:, 1]) - 1.0, points[:, 2])
    clear = np.abs(tube_distance - 0.4) > 0.02      # beyond the facets' deviation from the surface
    inside = points_inside_mesh(points, verts, tris)
    np.testing.assert_array_equal(inside[clear], (tube_distance < 0.4)[clear])
    assert points_inside_mesh([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], verts, tris).tolist() == [False, True]


def test_concave_l_shape():
    verts, tris = voxel_mesh([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    rng = np.random.default_rng(2)
    points = rng.uniform(-0.5, 2.5, (4000, 3)) * [1, 1, 0.6]
    in_box = (points[:, 2] > 0) & (points[:, 2] < 1) & (points[:, 0] > 0) & (points[:, 1] > 0)
    expected = in_box & (((points[:, 0] < 2) & (points[:, 1] < 1)) | ((points[:, 0] < 1) & (points[:, 1] < 2)))
    np.testing.assert_array_equal(points_inside_mesh(points, verts, tris), expected)
    # The notch of the L is outside although it is inside the bounds.
    assert not points_inside_mesh([[1.5, 1.5, 0.5]], verts, tris)[0]


def _in_l_shape(points, strict):
    below = np.less if strict else np.less_equal
    x, y, z = points.T
    in_box = below(0, z) & below(z, 1) & below(0, x) & below(0, y)
    return in_box & ((below(x, 2) & below(y, 1)) | (below(x, 1) & below(y, 2)))


def test_lattice_points_whose_rays_run_along_edges_and_faces():
    # Points on the mesh's own lattice: their +x rays run through vertices, along edges, in face
    # planes and across the triangles' diagonals.
    verts, tris = voxel_mesh([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    axis = np.arange(-0.25, 2.5, 0.25)
    points = np.stack(np.meshgrid(axis, axis, axis[axis < 1.5], indexing="ij"), -1).reshape(-1, 3)
    strictly_inside, inside_or_on = _in_l_shape(points, True), _in_l_shape(points, False)
    off_surface = strictly_inside == inside_or_on
    got = points_inside_mesh(points, verts, tris)
    np.testing.assert_array_equal(got[off_surface], strictly_inside[off_surface])
    assert strictly_inside.sum() > 50


def test_open_mesh_raises():
    verts, tris = voxel_mesh([(0, 0, 0)])
    with pytest.raises(CloudError, match="not closed: 4 edges belong to only one face"):
        check_closed_mesh(tris[2:])
    with pytest.raises(CloudError, match="not closed"):
        fill_mesh_volume(verts, tris[2:], 0.25)
    with pytest.raises(CloudError, match="not closed"):
        points_inside_mesh([[0.5, 0.5, 0.5]], verts, tris[2:])


def test_bad_meshes_raise():
    verts, tris = voxel_mesh([(0, 0, 0)])
    flipped = tris.copy()
    flipped[0] = flipped[0, ::-1]
    with pytest.raises(CloudError, match="Recalculate Outside"):
        check_closed_mesh(flipped)
    with pytest.raises(CloudError, match="no faces"):
        check_closed_mesh(np.zeros((0, 3), dtype=int))
    with pytest.raises(CloudError, match="integer"):
        check_closed_mesh(tris.astype(float))
    with pytest.raises(CloudError, match="shape"):
        check_closed_mesh(tris[:, :2])
    with pytest.raises(CloudError, match="more than two faces"):
        # Two cubes touching along one edge only.
        check_closed_mesh(voxel_mesh([(0, 0, 0), (1, 1, 0)])[1])
    bad = verts.copy()
    bad[3, 1] = np.nan
    with pytest.raises(CloudError, match="NaN or infinite"):
        fill_mesh_volume(bad, tris, 0.25)
    with pytest.raises(CloudError, match="indices"):
        fill_mesh_volume(verts[:4], tris, 0.25)
    with pytest.raises(CloudError, match="spacing"):
        fill_mesh_volume(verts, tris, 0.0)


def test_fill_unit_cube():
    verts, tris = voxel_mesh([(0, 0, 0)])
    centers = fill_mesh_volume(verts, tris, 0.25, seed=3)
    assert len(centers) == 64
    assert np.all((centers > 0) & (centers < 1))
    np.testing.assert_array_equal(centers, fill_mesh_volume(verts, tris, 0.25, seed=3))
    assert not np.array_equal(centers, fill_mesh_volume(verts, tris, 0.25, seed=4))
    # The jitter moves points off the lattice, by at most jitter * spacing.
    lattice = np.round((centers - 0.125) / 0.25) * 0.25 + 0.125
    offsets = np.abs(centers - lattice)
    assert offsets.max() <= 0.35 * 0.25 + 1e-12 and offsets.max() > 0.02


def test_fill_torus_count():
    verts, tris = torus_mesh()
    centers = fill_mesh_volume(verts, tris, 0.1, seed=0, jitter=0.0)
    volume = 2 * np.pi ** 2 * 1.0 * 0.4 ** 2
    assert len(centers) == pytest.approx(volume / 0.1 ** 3, rel=0.05)
    assert np.all(np.hypot(np.hypot(centers[:, 0], centers[:, 1]) - 1.0, centers[:, 2]) < 0.4)


def test_tiny_mesh_gives_one_block():
    verts, tris = voxel_mesh([(0, 0, 0)], size=0.05, origin=(2.0, 3.0, 4.0))
    centers = fill_mesh_volume(verts, tris, 1.0, jitter=0.5, seed=1)
    np.testing.assert_allclose(centers, [[2.025, 3.025, 4.025]])
    # A tiny torus: its centroid is in the hole, so the nearest inside point of a finer grid.
    verts, tris = torus_mesh(0.05, 0.02)
    centers = fill_mesh_volume(verts, tris, 1.0)
    assert centers.shape == (1, 3)
    assert np.hypot(np.hypot(*centers[0, :2]) - 0.05, centers[0, 2]) < 0.02
