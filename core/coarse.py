"""A cheaper stand-in for a cloud, for the viewport's first image while the full one is refined.

A coarse ``Level`` of factor f (0 to 1) renders fewer pixels (the image side times sqrt(f), laid
over the viewport stretched, as Blender's own viewports start), fewer particles per block
(``coarse_blocks``: each denser, the same optical mass), lower impostor and light-map resolution
and fewer explicit slices (``coarse_settings``); below f = 1/8 also fewer, larger blocks, since
the per-block cost then dominates. So the coarse cloud keeps about the full one's shape, coverage
and brightness at a fraction of the cost.
"""

from dataclasses import dataclass, replace
import math

import numpy as np

from .culling import subset_blocks
from .model import Prototype


def _thinned(prototype, count):
    """The prototype's first ``count`` particles (drawn independently, so any prefix is an unbiased
    sample), denser by b / count: the same optical mass."""
    b = len(prototype.radii)
    if count >= b:
        return prototype
    return Prototype(prototype.positions[:count], prototype.radii[:count],
                     prototype.densities[:count] * (b / count), prototype.rotation, prototype.profile)


def coarse_blocks(blocks, block_fraction=1.0, particle_fraction=1.0, seed=0):
    """``blocks`` with about ``block_fraction`` of its instances (a seeded random choice, each
    scale grown by ``block_fraction^(-1/3)``) and ``particle_fraction`` of each prototype's
    particles (at least one)."""
    prototypes = [_thinned(p, max(1, int(round(len(p.radii) * particle_fraction)))) for p in blocks.prototypes]
    thinned = replace(blocks, prototypes=prototypes)
    if block_fraction >= 1.0 or len(blocks) <= 1:
        return thinned
    keep = np.random.default_rng(seed).random(len(blocks)) < block_fraction
    keep[np.argmax(keep)] = True   # never empty
    fewer = subset_blocks(thinned, keep)
    grow = (len(blocks) / np.count_nonzero(keep)) ** (1.0 / 3.0)
    return replace(fewer, scales=np.asarray(fewer.scales, dtype=float) * grow)


@dataclass(frozen=True)
class Level:
    """What a coarse image of factor ``factor`` keeps."""

    factor: float

    @property
    def image_scale(self):
        return max(0.125, math.sqrt(self.factor))

    @property
    def block_fraction(self):
        return min(1.0, 8.0 * self.factor)

    @property
    def particle_fraction(self):
        return self.factor

    def view(self, view):
        """``view`` with ``image_scale`` of its pixels (the same projection)."""
        return replace(view, width=max(1, math.ceil(view.width * self.image_scale)),
                       height=max(1, math.ceil(view.height * self.image_scale)))

    def blocks(self, blocks):
        return coarse_blocks(blocks, self.block_fraction, self.particle_fraction)

    def settings(self, settings):
        return coarse_settings(settings, self.factor)


def coarse_settings(settings, factor):
    """RenderSettings at about ``factor`` (0 to 1) of the quality: impostor and light-map
    resolution by sqrt(factor) (at least 16 and 32), explicit slices by factor (at least 4),
    one camera impostor direction."""
    if factor >= 1.0:
        return settings
    side = float(np.sqrt(factor))
    slices = settings.slices if isinstance(settings.slices, str) else max(4, int(settings.slices * factor))
    return replace(settings, impostor_resolution=max(16, min(settings.impostor_resolution,
                                                             int(settings.impostor_resolution * side))),
                   light_resolution=max(32, min(settings.light_resolution, int(settings.light_resolution * side))),
                   slices=slices, impostor_views=1)
