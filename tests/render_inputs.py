"""What the renderer tests give the renderer, without Blender: camera matrices and views, the
oblique coloured sun, the 8000-particle cloud, clouds stretched along the sun, and the scene
depth of a plane."""

import math

import numpy as np

from impostor_clouds.core.model import CloudSettings, SunLight, View
from impostor_clouds.core.particles import blocks_from_centers, make_prototypes
from impostor_clouds.core.rays import camera_rays, view_depths

SUN = SunLight(np.array([0.48, 0.6, -0.64]), np.array([3.0, 2.0, 1.0]))


def look_at(eye, target, up=(0.0, 0.0, 1.0)):
    """World -> camera matrix of a camera at ``eye`` looking at ``target`` (camera -Z forward)."""
    eye = np.asarray(eye, dtype=float)
    forward = np.asarray(target, dtype=float) - eye
    forward /= np.linalg.norm(forward)
    side = np.cross(forward, up)
    side /= np.linalg.norm(side)
    matrix = np.eye(4)
    matrix[0, :3] = side
    matrix[1, :3] = np.cross(side, forward)
    matrix[2, :3] = -forward
    matrix[:3, 3] = -matrix[:3, :3] @ eye
    return matrix


def perspective(fov_y, aspect, near, far):
    f = 1.0 / math.tan(fov_y / 2.0)
    matrix = np.zeros((4, 4))
    matrix[0, 0] = f / aspect
    matrix[1, 1] = f
    matrix[2, 2] = (far + near) / (near - far)
    matrix[2, 3] = 2.0 * far * near / (near - far)
    matrix[3, 2] = -1.0
    return matrix


def orthographic(half_width, half_height, near, far):
    matrix = np.eye(4)
    matrix[0, 0] = 1.0 / half_width
    matrix[1, 1] = 1.0 / half_height
    matrix[2, 2] = -2.0 / (far - near)
    matrix[2, 3] = -(far + near) / (far - near)
    return matrix


def view_of(kind, size=64, eye=(0.0, -5.0, 0.5), half_height=1.0, near=0.1):
    projection = perspective(0.55, 1.0, near, 100.0) if kind == "PERSP" else \
        orthographic(half_height, half_height, near, 100.0)
    return View(look_at(eye, (0.0, 0.0, 0.0)), projection, size, size)


def cloud_blocks():
    """8000 particles: 40 blocks of 200 about the origin, CloudSettings defaults otherwise."""
    settings = CloudSettings(particles_per_block=200, prototype_count=2, rotations_per_prototype=2)
    centres = np.random.default_rng(3).normal(0.0, 0.6, (40, 3))
    return blocks_from_centers(settings, make_prototypes(settings), centres)


def stretched_cloud(density=2.0, count=40, spread=0.6, stretch=1.0, particles=200, seed=40, radius=None):
    """``count`` blocks of ``particles`` about the origin (normal, ``spread``), stretched along SUN
    by ``stretch``; ``radius`` the particles' (None: CloudSettings' default). The clouds of the
    automatic slice count's fit and tests (bench/slice_count_fit.py, tests/test_slice_count.py)."""
    direction = SUN.direction / np.linalg.norm(SUN.direction)
    options = dict(particles_per_block=particles, prototype_count=2, rotations_per_prototype=2, density=density)
    if radius is not None:
        options["particle_radius"] = radius
    settings = CloudSettings(**options)
    centres = np.random.default_rng(seed).normal(0.0, spread, (count, 3))
    centres += (stretch - 1.0) * np.outer(centres @ direction, direction)
    return blocks_from_centers(settings, make_prototypes(settings), centres)


def plane_depth(view, height):
    """(view depth (H, W), inf where the ray misses it, world points) of the plane z = height."""
    origins, directions = camera_rays(view)
    t = (height - origins[..., 2]) / directions[..., 2]
    points = origins + t[..., None] * directions
    depth = view_depths(points, view).astype(np.float32)
    depth[t < 0] = np.inf
    return depth, points
