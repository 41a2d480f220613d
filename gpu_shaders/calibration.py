"""The per-unit costs of core/cost.py measured on this machine: a tiny timed run through the
real passes (impostors, light slices, gather) and the real volume fill, fitted once per session.

A few small clouds chosen so the features vary apart (many small blocks; few blocks of many
large particles; large screen and light footprints), each pass timed on its own (the renderer
waits for the GPU after each), the best of two runs (the machine is shared). 0.8 to 1.5 s on
llvmpipe with 2 shared cores, depending on their load.
"""

import time

import numpy as np

from ..core import cost
from ..core.model import CloudSettings, RenderSettings, SunLight, View
from ..core.particles import blocks_from_centers, make_prototypes
from ..core.volume_fill import fill_mesh_volume
from .renderer import CloudRenderer

# (block spacing in a unit sphere, CloudSettings changes, RenderSettings changes, image size):
# blocks filling a sphere as a mesh volume does, small enough for the whole calibration to stay
# under a second on llvmpipe, varied so the per-instance and per-texel costs come apart.
_FRAMES = (
    (0.45, {"particles_per_block": 64, "prototype_count": 2, "rotations_per_prototype": 2, "particle_radius": 0.1},
     {"impostor_resolution": 32, "light_resolution": 64, "slices": 8}, 32),
    (0.2, {"particles_per_block": 32, "prototype_count": 1, "rotations_per_prototype": 2, "particle_radius": 0.05},
     {"impostor_resolution": 16, "light_resolution": 64, "slices": 24}, 32),
    (0.45, {"particles_per_block": 400, "prototype_count": 3, "rotations_per_prototype": 2, "particle_radius": 0.1},
     {"impostor_resolution": 48, "light_resolution": 32, "slices": 8}, 32),
    (0.3, {"particles_per_block": 16, "prototype_count": 1, "rotations_per_prototype": 2, "particle_radius": 0.07},
     {"impostor_resolution": 16, "light_resolution": 128, "slices": 16}, 48),
    (0.15, {"particles_per_block": 8, "prototype_count": 1, "rotations_per_prototype": 1, "particle_radius": 0.03},
     {"impostor_resolution": 8, "light_resolution": 32, "slices": 28}, 32),
    # Many blocks over a larger image: the gather's per-pixel cost (the VOLUME injection's ray
    # profiles) against its per-instance cost; without it the estimate of tests/test_cost.py's
    # 5545-block frame at 128 px came out 2.1x too low (1.3 to 1.9x with this frame at 96 px).
    (0.2, {"particles_per_block": 8, "prototype_count": 1, "rotations_per_prototype": 1, "particle_radius": 0.05},
     {"impostor_resolution": 16, "light_resolution": 32, "slices": 8}, 128),
)
_CLOUD_RADIUS = 1.0
_SUN = SunLight(direction=np.array([0.3, 0.2, -0.93]) / np.linalg.norm([0.3, 0.2, -0.93]), radiance=np.ones(3))


def _view(size):
    """A camera 4 units away looking at the origin, 40 degree field of view."""
    view = np.eye(4)
    view[2, 3] = -4.0
    f = 1.0 / np.tan(np.radians(20.0))
    near, far = 0.1, 100.0
    projection = np.array([[f, 0, 0, 0], [0, f, 0, 0], [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)],
                           [0, 0, -1, 0]])
    return View(view_matrix=view, projection_matrix=projection, width=size, height=size), f * 0.5 * size / 4.0


def _frame_sample(renderer, mesh, spacing, changes, render_changes, size, repeats=2):
    settings = CloudSettings().with_changes(block_radius=spacing, **changes)
    blocks = blocks_from_centers(settings, make_prototypes(settings), fill_mesh_volume(*mesh, spacing))
    render = RenderSettings(**render_changes)
    view, pixels_per_unit = _view(size)
    best = {}
    for _ in range(repeats):
        renderer.forget()
        timings = renderer.render(blocks, [_SUN], view, render).timings
        for name in cost.PASS_FEATURES:
            best[name] = min(best.get(name, np.inf), timings[name] / 1000.0)
    workload = cost.volume_workload(mesh[0], mesh[1], settings)
    return cost.frame_features([workload], render, 1, size, size, pixels_per_unit), best


def _sphere_mesh(subdivisions=2):
    """A closed icosphere of radius 1 (vertices, triangles)."""
    t = (1.0 + 5 ** 0.5) / 2.0
    verts = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
             (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
             (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5),
             (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    verts = [np.array(v, dtype=float) / np.linalg.norm(v) for v in verts]
    for _ in range(subdivisions):
        midpoints, new_faces = {}, []

        def middle(i, j):
            key = (min(i, j), max(i, j))
            if key not in midpoints:
                m = verts[i] + verts[j]
                verts.append(m / np.linalg.norm(m))
                midpoints[key] = len(verts) - 1
            return midpoints[key]

        for a, b, c in faces:
            ab, bc, ca = middle(a, b), middle(b, c), middle(c, a)
            new_faces += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = new_faces
    return np.array(verts), np.array(faces, dtype=np.int64)


def _build_samples():
    """(features, seconds) of building volume clouds the way scene_bridge does: the fill, the
    prototypes, the placed blocks."""
    vertices, triangles = _sphere_mesh()
    samples = []
    for spacing, changes in ((0.25, {"particles_per_block": 50}), (0.08, {"particles_per_block": 20}),
                             (0.3, {"particles_per_block": 2000, "prototype_count": 2})):
        settings = CloudSettings().with_changes(block_radius=spacing, **changes)
        start = time.perf_counter()
        centers = fill_mesh_volume(vertices, triangles, spacing, settings.seed)
        blocks_from_centers(settings, make_prototypes(settings), centers)
        samples.append((cost.build_features([cost.volume_workload(vertices, triangles, settings)]),
                        time.perf_counter() - start))
    return samples


def calibrate():
    """Per-unit costs (seconds, by core/cost.py's feature names) measured now on this machine.
    Needs a GPU context; takes a fraction of a second."""
    renderer = CloudRenderer(sync_timings=True, reuse=False, culling=False)
    mesh = _sphere_mesh()
    try:
        # One untimed frame first: shader compilation is a once-per-session cost, not a per-unit one.
        _frame_sample(renderer, mesh, 0.6, {"particles_per_block": 8, "prototype_count": 1}, {"impostor_resolution": 8,
                      "light_resolution": 8, "slices": 8}, 8, repeats=1)
        frames = [_frame_sample(renderer, mesh, *frame) for frame in _FRAMES]
    finally:
        renderer.free()
    costs = {}
    for name, features in cost.PASS_FEATURES.items():
        costs.update(cost.fit_costs([(f, seconds[name]) for f, seconds in frames], features))
    costs.update(cost.fit_costs(_build_samples(), cost.BUILD_FEATURES))
    return costs
