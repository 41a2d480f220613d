"""Back-to-front order of blocks for final gathering (by the view depth of their centres)."""

import numpy as np

from .rays import view_depths


def back_to_front(centers, view):
    """Indices of ``centers`` (M, 3) from the farthest to the nearest; equal depths keep their order."""
    return np.argsort(-view_depths(np.asarray(centers, dtype=float).reshape(-1, 3), view), kind="stable")
