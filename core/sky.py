"""World (sky) light: a uniform world as a few virtual lights that reuse the sun's machinery.

A world of uniform radiance W lights a point of the medium with ``sigma_s int p(w) W T(w) dw``
over the whole sphere. The model splits the sphere into hemispheres, each a virtual light
travelling straight along one direction (down: the sky above; up: the world below, which a
uniform world with no ground also has): irradiance-like strength ``W x 4 pi / n`` (``n`` lights
share the sphere), an isotropic phase ``1 / (4 pi)`` (the phase integrated over a hemisphere
is about half for any g; ``anisotropy_scale`` 0), and the light slices' optical depth along that
direction times ``optical_depth_scale`` k: diffuse light crosses more medium than the straight
ray does (for a slab, the hemisphere's mean transmittance E2(tau) is exp(-k tau) with k from
about 1.5 to 2; fitted against Cycles: docs/benchmarks.md "World light").
Unattenuated the lights sum to ``sigma_s W``, the exact in-scattering of a uniform world.
"""

from dataclasses import dataclass

import numpy as np

from .model import CloudError

# Optical depth scale of the sky lights, fitted against Cycles 4.5 with a uniform world and no
# sun on the benchmark's sparse and dense clouds (bench/sky_validation.py, docs/benchmarks.md).
SKY_OPTICAL_DEPTH_SCALE = 1.0

# Straight down (the sky above lights the top) and straight up (the world below).
SKY_DIRECTIONS = (np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 1.0]))


@dataclass(frozen=True)
class SkyLight:
    """One share of a uniform world, lit like a sun (light slices along ``direction``) but with
    its optical depth scaled by ``optical_depth_scale`` and its phase's g by ``anisotropy_scale``
    (0: isotropic)."""

    direction: np.ndarray           # (3,) unit vector the light travels along
    radiance: np.ndarray            # (3,) world radiance x the solid angle this light stands for
    optical_depth_scale: float = SKY_OPTICAL_DEPTH_SCALE
    anisotropy_scale: float = 0.0


def world_radiance(colour, strength=1.0):
    """(3,) radiance of a uniform world of RGB(A) ``colour`` x ``strength``, or CloudError."""
    rgb = np.asarray(colour, dtype=float).reshape(-1)[:3]
    value = rgb * float(strength)
    if rgb.shape != (3,) or not np.all(np.isfinite(value)) or np.any(value < 0):
        raise CloudError(f"the world's colour {tuple(np.asarray(colour).reshape(-1))} x strength {strength} "
                         "is not a finite colour of at least 0: set the world's Background colour and strength")
    return value


def sky_lights(radiance, directions=SKY_DIRECTIONS, optical_depth_scale=SKY_OPTICAL_DEPTH_SCALE):
    """SkyLights standing for a uniform world of ``radiance`` (3,): one per direction, each
    4 pi / n of the sphere; [] for a black world."""
    radiance = np.asarray(radiance, dtype=float).reshape(3)
    if not np.any(radiance > 0):
        return []
    if not (np.isfinite(optical_depth_scale) and optical_depth_scale >= 0):
        raise CloudError(f"optical_depth_scale is {optical_depth_scale}: give a finite value of at least 0")
    share = 4.0 * np.pi / len(directions)
    return [SkyLight(direction=np.asarray(d, dtype=float) / np.linalg.norm(d), radiance=radiance * share,
                     optical_depth_scale=float(optical_depth_scale)) for d in directions]


def light_terms(light):
    """(optical depth scale, anisotropy scale) of a SunLight (1, 1) or a SkyLight."""
    return (float(getattr(light, "optical_depth_scale", 1.0)), float(getattr(light, "anisotropy_scale", 1.0)))
