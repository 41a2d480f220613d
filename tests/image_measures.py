"""Measures of rendered (H, W, 4) premultiplied images: errors against a reference over the
pixels it covers, and the inside of a silhouette."""

import numpy as np


def relative_rmse(image, reference):
    """RMSE of the colour over the mean reference colour."""
    covered = reference[..., 3] > 1e-3
    return float(np.sqrt(np.mean((image[covered, :3] - reference[covered, :3]) ** 2))
                 / np.mean(reference[covered, :3]))


def relative_rmse_rgba(image, reference):
    """RMSE of colour and alpha together over their mean reference magnitude."""
    covered = reference[..., 3] > 1e-3
    return float(np.sqrt(np.mean((image[covered] - reference[covered]) ** 2)) / np.mean(np.abs(reference[covered])))


def interior(alpha, margin=1):
    """Covered pixels at least ``margin`` pixels from an uncovered one (off the silhouette)."""
    covered = alpha > 0
    inner = covered.copy()
    for dy in range(-margin, margin + 1):
        for dx in range(-margin, margin + 1):
            inner &= np.roll(np.roll(covered, dy, 0), dx, 1)
    return inner
