"""Pixel-averaged images: n x n sub-pixel samples per pixel, box-filtered over the pixel.

Cycles integrates over each pixel's area even with a narrow box filter
(/work/shared/notes/blender-gpu-facts.md, "Cycles averages over the pixel"), and constant-density
particles have sharp edges, so a renderer sampling pixel centres aliases against it. The same
projection at n times the size puts its pixel centres on the n x n stratified sub-pixel grid
``((i + 0.5) / n)`` of each pixel: render that, then average each n x n block.
"""

from dataclasses import replace

import numpy as np

from .model import CloudError, require_int

MAX_SUBPIXELS = 8
# The references' sub-pixels for comparisons with Cycles: the change from n = 4 to 6 is 0.6 to 1 %
# (docs/accuracy.md "Aliasing", measured at 48 px).
REFERENCE_SUBPIXELS = 4


def check_subpixels(subpixels, name="subpixels"):
    """``subpixels`` as an int, or CloudError unless it is a whole number from 1 to MAX_SUBPIXELS."""
    require_int(subpixels, name, 1, MAX_SUBPIXELS)
    return int(subpixels)


def supersampled_view(view, subpixels):
    """``view`` at ``subpixels`` times the width and height (same matrices, so the same frame)."""
    return replace(view, width=int(view.width) * subpixels, height=int(view.height) * subpixels)


def box_downsample(image, subpixels):
    """(H, W, C) mean of each ``subpixels`` x ``subpixels`` block of ``image`` (nH, nW, C)."""
    image = np.asarray(image)
    n = int(subpixels)
    height, width = image.shape[0] // n, image.shape[1] // n
    if image.shape[:2] != (height * n, width * n):
        raise CloudError(f"image of {image.shape[1]}x{image.shape[0]} is not a whole number of "
                         f"{n}x{n} blocks: render it at {n} times the view's size")
    blocks = image.reshape(height, n, width, n, *image.shape[2:])
    return blocks.mean(axis=(1, 3), dtype=np.float64).astype(image.dtype)


def supersampled_depth(depth, view, subpixels):
    """A scene depth for ``supersampled_view(view, subpixels)``: ``depth`` itself when it already has
    that size, else each pixel's depth repeated over its sub-pixels (the cut then stays per pixel:
    give the depth at the high resolution for sub-pixel edges). None stays None."""
    if depth is None or subpixels == 1:
        return depth
    depth = np.asarray(depth, dtype=float)
    if depth.shape == (view.height * subpixels, view.width * subpixels):
        return depth
    if depth.shape != (view.height, view.width):
        raise CloudError(f"scene depth has shape {depth.shape}: give ({view.height}, {view.width}) or, "
                         f"supersampled, ({view.height * subpixels}, {view.width * subpixels})")
    return np.repeat(np.repeat(depth, subpixels, axis=0), subpixels, axis=1)


def nearest_depth(depth, subpixels):
    """(H, W) nearest of each pixel's ``subpixels`` x ``subpixels`` depths (inf where none)."""
    depth = np.asarray(depth)
    n = int(subpixels)
    return depth.reshape(depth.shape[0] // n, n, depth.shape[1] // n, n).min(axis=(1, 3))


def pixel_averaged(render, view, scene_depth, subpixels):
    """``render(view, scene_depth)`` box-averaged over ``subpixels`` x ``subpixels`` per pixel."""
    n = check_subpixels(subpixels)
    if n == 1:
        return render(view, scene_depth)
    big = supersampled_view(view, n)
    return box_downsample(render(big, supersampled_depth(scene_depth, view, n)), n)


def jittered_view(view, dx, dy):
    """``view`` with its image moved by (dx, dy) pixels: a sub-pixel camera shift (the projection
    matrix is preceded by an NDC translation, so perspective and orthographic views alike)."""
    jitter = np.eye(4)
    jitter[0, 3], jitter[1, 3] = 2.0 * float(dx) / view.width, 2.0 * float(dy) / view.height
    return replace(view, projection_matrix=jitter @ np.asarray(view.projection_matrix, dtype=float))


def _radical_inverse(index, base):
    value, scale = 0.0, 1.0 / base
    while index:
        index, digit = divmod(index, base)
        value += digit * scale
        scale /= base
    return value


def jitter_offsets(count):
    """(count, 2) sub-pixel offsets in [-0.5, 0.5) pixels: the Halton (2, 3) sequence from index 1,
    evenly spread over the pixel for every prefix, so any number of accumulated jittered frames
    (jittered_view) is a pixel average."""
    return np.array([(_radical_inverse(i, 2) - 0.5, _radical_inverse(i, 3) - 0.5) for i in range(1, int(count) + 1)])
