"""The automatic light slice count: from the clouds' optical thickness along each light.

``RenderSettings(slices=AUTO_SLICES)`` asks the renderer for it. The rule was fitted to a sweep
of S = 1..64 on nine clouds (40 to 200 blocks of 200 particles, density 0.5 to 8 per unit,
spread 0.4 to 1.2, stretched along the light 1 to 3 times; 96 x 96): the slice error, relative
RMSE against the same cloud at 64 slices, falls steadily with S, and the S where it reaches 2 %
follows the optical thickness tau (``light_optical_thickness``) as ``4.7 tau^0.37`` (within
-19 % / +24 %; the extent along the light, in blocks, added nothing to the fit). The rule takes
the coefficient 5.8, so every measured cloud meets the 2 %:

    tau                    7.7   12.5   30.9   39.4   50.2   124    182    359
    S for 2 % (measured)   9.5    9.7   18.1   18.0   22.4   28.0   34.3   34.5
    automatic S           16     16     24     24     28     36     40     52

Against the continuous reference (64 x 64, four of the clouds) the error at the automatic S is
within 0.1 percentage points of its value at 64 slices (e.g. tau 31: 14.14 % at 24 slices, 14.06 %
at 64; 17.4 % at 4); what remains is the block approximation, not the slices. Slices come four to
a texture, so the count is rounded up to a multiple of 4, and it is at least MIN_LIGHT_SLICES (8:
fewer darken a dense cloud more than its error, core/model.py).

The sweep was measured with the light slices' linear lookup. The monotone cubic lookup (issue 10,
docs/accuracy.md "Light slices and brightness") converges faster, and the rule was kept: its
counts now meet the 2 % with room (``test_slice_count``: 0.0038 and 0.011 where they were 0.011
and 0.014), and its error against continuous at the automatic count fell or held (the test cloud
0.143 -> 0.096, the benchmark clouds within 0.006: docs/accuracy.md).
"""

import math

import numpy as np

from .model import MAX_LIGHT_SLICES, MIN_LIGHT_SLICES, orthonormal_basis

AUTO_SLICES = "AUTO"
SLICE_ERROR_TARGET = 0.02
_COEFFICIENT = 5.8
_EXPONENT = 0.37
MIN_SLICES, MAX_SLICES = MIN_LIGHT_SLICES, MAX_LIGHT_SLICES


def light_optical_thickness(blocks, direction):
    """The largest optical depth along ``direction`` through the blocks, estimated per block
    column: each block adds its mean optical depth across its disc (its particles' extinction
    times volume over the disc's area ``pi (s E)^2``) to the light-map cell, one block diameter
    wide, that its centre falls in."""
    if len(blocks) == 0:
        return 0.0
    frame = np.array(orthonormal_basis(direction))
    extents = np.array([p.extent for p in blocks.prototypes])
    mass = np.array([np.sum(np.asarray(p.densities, dtype=float) * 4.0 / 3.0 * np.asarray(p.radii, dtype=float) ** 3)
                     / p.extent ** 2 for p in blocks.prototypes])
    ids = np.asarray(blocks.prototype_ids, dtype=np.int64)
    scales = np.asarray(blocks.scales, dtype=float)
    column = scales * np.asarray(blocks.density_scales, dtype=float) * mass[ids]
    local = np.asarray(blocks.centers, dtype=float).reshape(-1, 3) @ frame[:2].T
    cell = 2.0 * float(np.median(scales * extents[ids]))
    _, cells = np.unique(np.floor(local / cell).astype(np.int64), axis=0, return_inverse=True)
    return float(np.bincount(cells.reshape(-1), weights=column).max())


def automatic_slices(blocks, directions):
    """Slices meeting SLICE_ERROR_TARGET for the thickest of the lights ``directions`` (D, 3):
    ``5.8 tau^0.37`` rounded up to a multiple of 4, from MIN_SLICES (8) to 64."""
    thickness = max((light_optical_thickness(blocks, d) for d in np.asarray(directions, dtype=float).reshape(-1, 3)),
                    default=0.0)
    slices = _COEFFICIENT * thickness ** _EXPONENT
    return int(min(MAX_SLICES, max(MIN_SLICES, 4 * math.ceil(slices / 4.0))))
