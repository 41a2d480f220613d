"""The automatic light slice count: from the clouds' optical thickness along each light.

``RenderSettings(slices=AUTO_SLICES)`` asks the renderer for it (the add-on's default). The slice
error, the colour's relative RMSE against the same cloud at 64 slices, falls steadily with S, and
the S where it reaches SLICE_ERROR_TARGET (2 %) grows with the optical thickness tau
(``light_optical_thickness``) as about ``6.2 tau^0.40`` (least squares on the clouds that reach
it by 64). The rule is ``7.5 tau^0.40``, rounded up to a multiple of 4 (slices come four to a
texture), from MIN_LIGHT_SLICES to MAX_LIGHT_SLICES. Fitted 2026-12-24 (VOLUME; 64 x 64, the
benchmark's clouds at 96 x 96) on 14 clouds and checked on 7 more made for the check
(docs/accuracy.md "The automatic slice count"): 11 of the 17 below the cap meet the 2 % at
their count, the rest are 2.5 to 6 % (stretched along the light, a wide cloud, one of small
dense particles); 4 take the cap of 64, 2 to 9 % from 48 slices (not converged at 64 either).

It was ``5.8 tau^0.37`` on the thickness of one grid of cells, fitted to the error of colour and
alpha together (relative_rmse_rgba): alpha does not depend on the light slices and on a dark
dense cloud it is most of the magnitude, so its counts left up to 21 % in the colour (the tests'
8000-particle cloud 4.6 % at 20 slices, 1.6 % at 36 now).
"""

import math

import numpy as np

from .model import MAX_LIGHT_SLICES, MIN_LIGHT_SLICES, orthonormal_basis

AUTO_SLICES = "AUTO"
SLICE_ERROR_TARGET = 0.02
_COEFFICIENT = 7.5
_EXPONENT = 0.4
MIN_SLICES, MAX_SLICES = MIN_LIGHT_SLICES, MAX_LIGHT_SLICES


def light_optical_thickness(blocks, direction):
    """The largest optical depth along ``direction`` through the blocks, estimated per block
    column: each block adds its mean optical depth across its disc (its particles' extinction
    times volume over the disc's area ``pi (s E)^2``) to the cell, one block diameter wide, that
    its centre falls in; the largest cell of four grids half a cell apart."""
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
    local -= local.min(axis=0)
    cell = 2.0 * float(np.median(scales * extents[ids]))
    # The grid from the blocks' own corner, so that moving the cloud (the renderer recentres it)
    # keeps its count, and the largest column of the grid and of the grid shifted by half a cell
    # in u, v or both: one binning alone split a dense column between cells or not as the blocks
    # fell (the same cloud measured 48 and 56 slices, moved).
    thickest = 0.0
    for shift in ((0.0, 0.0), (0.5, 0.0), (0.0, 0.5), (0.5, 0.5)):
        _, cells = np.unique(np.floor(local / cell + shift).astype(np.int64), axis=0, return_inverse=True)
        thickest = max(thickest, float(np.bincount(cells.reshape(-1), weights=column).max()))
    return thickest


def automatic_slices(blocks, directions):
    """Slices meeting SLICE_ERROR_TARGET for the thickest of the lights ``directions`` (D, 3):
    ``7.5 tau^0.40`` rounded up to a multiple of 4, from MIN_SLICES (8) to 64."""
    thickness = max((light_optical_thickness(blocks, d) for d in np.asarray(directions, dtype=float).reshape(-1, 3)),
                    default=0.0)
    slices = _COEFFICIENT * thickness ** _EXPONENT
    return int(min(MAX_SLICES, max(MIN_SLICES, 4 * math.ceil(slices / 4.0))))
