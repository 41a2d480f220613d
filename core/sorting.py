"""Back-to-front order of blocks for final gathering (by the view depth of their centres)."""

import numpy as np


def view_depths(centers, view):
    """(M,) view depth ``z = -(V @ p).z`` of each world centre: positive in front of the camera."""
    centers = np.asarray(centers, dtype=float).reshape(-1, 3)
    row = np.asarray(view.view_matrix, dtype=float)[2]
    return -(centers @ row[:3] + row[3])


def back_to_front(centers, view):
    """Indices of ``centers`` from the farthest to the nearest; equal depths keep their order."""
    return np.argsort(-view_depths(centers, view), kind="stable")
