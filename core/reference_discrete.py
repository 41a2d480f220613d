"""The discrete particle model, exactly (the paper's equation 1 per particle), on the CPU.

Per pixel ray, every sphere it crosses with its exact chord (clipped to the near plane and to
the opaque scene surface), opacity ``1 - exp(-od)`` with od the chord's optical depth in the
particle's profile (``tau ds`` for CONSTANT, the cubic of ``core.optics`` for SMOOTH), in-scattering
``C_j = albedo * HG * radiance * T_j`` with T_j the exact light transmittance at the particle's
centre through every other particle, composited back to front in chord-midpoint order.
"""

import numpy as np

from .model import CloudError
from .optics import (LightDepthGrid, checked_lights, henyey_greenstein, interval_optical_depth, profile_flags,
                     profile_self_shadow_factor)
from .rays import iter_tile_hits, ray_ends
from .supersample import pixel_averaged


def particle_arrays(particles):
    """The particle dict of ``expand_particles`` as checked float64 arrays (same keys)."""
    try:
        positions = np.asarray(particles["positions"], dtype=float).reshape(-1, 3)
        n = len(positions)
        arrays = {
            "positions": positions,
            "radii": np.asarray(particles["radii"], dtype=float).reshape(n),
            "densities": np.asarray(particles["densities"], dtype=float).reshape(n),
            "albedo": np.asarray(particles["albedo"], dtype=float).reshape(n, 3),
            "anisotropy": np.asarray(particles["anisotropy"], dtype=float).reshape(n),
            "smooth": profile_flags(particles.get("smooth"), n),
        }
    except (KeyError, ValueError, TypeError) as error:
        raise CloudError(f"particles are not a valid particle dict ({error}): pass what "
                         "core.particles.expand_particles returns") from None
    if not all(np.all(np.isfinite(a)) for a in arrays.values()):
        raise CloudError("particles contain NaN or infinity: check the particle source")
    if np.any(arrays["radii"] <= 0) or np.any(arrays["densities"] < 0):
        raise CloudError("particle radii must be positive and densities not negative: check the cloud settings")
    if np.any(np.abs(arrays["anisotropy"]) >= 1):
        raise CloudError("particle anisotropy must lie strictly between -1 and 1: check the cloud settings")
    return arrays


def hit_optical_depth(hits, p):
    """(hits,) optical depth of each clipped chord of ``iter_tile_hits`` in its sphere's profile."""
    sphere = hits["sphere"]
    return interval_optical_depth(p["densities"][sphere], p["radii"][sphere], hits["half"], hits["t_mid"],
                                  hits["t0"], hits["t1"], p["smooth"][sphere])


def light_transmittance(particles, light):
    """(N,) exact transmittance from the sun to each particle's centre through every OTHER
    particle (only the part of each chord on the light's side of the centre)."""
    (direction, _), = checked_lights([light])
    return _transmittance(particle_arrays(particles), direction)


def _transmittance(p, direction):
    grid = LightDepthGrid(p["positions"], p["radii"], p["densities"], direction, p["smooth"])
    return np.exp(-grid.optical_depth(p["positions"], exclude=np.arange(len(p["radii"]))))


def render_discrete(particles, lights, view, scene_depth=None, self_shadowing=False, subpixels=1):
    """(H, W, 4) float32 premultiplied linear RGBA of the discrete model, row 0 at the bottom.
    ``subpixels`` n: the mean of n x n rays per pixel (core/supersample.py); 1: the pixel centre."""
    return pixel_averaged(lambda v, d: _render_discrete(particles, lights, v, d, self_shadowing),
                          view, scene_depth, subpixels)


def _render_discrete(particles, lights, view, scene_depth, self_shadowing):
    p = particle_arrays(particles)
    lights = checked_lights(lights)
    ray_end = ray_ends(view, scene_depth)
    image = np.zeros((view.height * view.width, 4))
    shadow = profile_self_shadow_factor(p["densities"] * p["radii"], p["smooth"]) if self_shadowing \
        else np.ones(len(p["radii"]))
    # Per light, the view-independent part of C_j: albedo * radiance * T_j (* self-shadowing).
    lit = [p["albedo"] * radiance * (_transmittance(p, direction) * shadow)[:, None]
           for direction, radiance in lights]
    for hits in iter_tile_hits(view, p["positions"], p["radii"], ray_end):
        order = np.lexsort((hits["t_mid"], hits["ray"]))
        ray = hits["ray"][order]
        sphere = hits["sphere"][order]
        depth = hit_optical_depth(hits, p)[order]
        # Front to back, T in front of hit j = exp(-sum of earlier depths on the same ray): the
        # same sum as compositing L = L (1 - alpha_j) + alpha_j C_j back to front.
        ahead = np.cumsum(depth) - depth
        first = np.flatnonzero(np.r_[True, ray[1:] != ray[:-1]])
        ahead -= np.repeat(ahead[first], np.diff(np.r_[first, len(ray)]))
        weight = -np.expm1(-depth) * np.exp(-ahead)
        colour = np.zeros((len(ray), 3))
        for (direction, _), lit_j in zip(lights, lit):
            cos_theta = -(hits["directions"][ray] @ direction)
            colour += lit_j[sphere] * henyey_greenstein(cos_theta, p["anisotropy"][sphere])[:, None]
        rays = len(hits["pixels"])
        for channel in range(3):
            image[hits["pixels"], channel] = np.bincount(ray, weight * colour[:, channel], minlength=rays)
        image[hits["pixels"], 3] = -np.expm1(-np.bincount(ray, depth, minlength=rays))
    return image.reshape(view.height, view.width, 4).astype(np.float32)

