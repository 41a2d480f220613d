"""When a frame may reuse an earlier frame's work (the CloudRenderer's rules), pure numpy.

- Impostors of a prototype set are kept per (prototype content, resolution) with the direction
  they were made for; they serve a later direction within an angular tolerance. The content
  includes each prototype's rotation: while it is unchanged, the local direction R^T d turns
  exactly as much as the world one; a turned (or swirling) cloud changes the key and rebuilds.
- Light slices are kept per (light impostors, the blocks' centres, scales, prototypes and
  density scales, slices, light resolution); a radiance change alone needs no new slices.
  Each light's slice set is kept on its own (``light_slice_key``: its impostor direction and
  content, not the other lights'), so turning a sun redraws that sun's slices only, never the
  sky's (core/sky.py), and a change of the sky redraws none of the suns'.

The tolerances were measured at 128 x 128 on four clouds (the 40-block, 8000-particle cloud of
the GPU tests; the same dense, density 6 and g = 0.6; at impostor resolution 128; 120 blocks
spread twice as wide): relative RMSE between the image with fresh impostors (and slices) and
the one reusing those of a direction turned by the angle, the worst of the four clouds:

    camera turned by   0.1     0.15    0.2     0.3     0.4   degrees
    relative RMSE      0.29 %  0.39 %  0.52 %  0.76 %  0.98 %
    light turned by    0.3     0.4     0.5     0.6     0.8   degrees
    relative RMSE      0.37 %  0.47 %  0.58 %  0.67 %  0.84 %

The error grows about linearly from zero, so the tolerances are the angles below 0.5 %.
Moving the camera toward the clouds or turning it in place keeps the camera impostor direction
(camera position to the clouds' centre): only a sideways move turns it.
"""

import hashlib

import numpy as np

# From the measurements above: the largest turns whose reuse error stays below 0.5 %.
CAMERA_TOLERANCE = np.radians(0.15)
LIGHT_TOLERANCE = np.radians(0.35)


def angle_between(a, b):
    """Angle in radians between two non-zero 3-vectors (accurate for tiny angles too)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    return float(np.arctan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b)))


def directions_within(kept, wanted, tolerance):
    """Whether each of the ``wanted`` directions (D, 3) lies within ``tolerance`` radians of the
    ``kept`` direction in the same place (same count required)."""
    kept = np.asarray(kept, dtype=float).reshape(-1, 3)
    wanted = np.asarray(wanted, dtype=float).reshape(-1, 3)
    return len(kept) == len(wanted) and all(angle_between(k, w) <= tolerance for k, w in zip(kept, wanted))


def content_key(*values):
    """A 16-byte digest of arrays and plain values (dtype, shape and bytes of each): equal
    content, equal key; any change of a value, its shape or type gives another key."""
    digest = hashlib.blake2b(digest_size=16)
    for value in values:
        array = np.ascontiguousarray(value)
        digest.update(f"{array.dtype.str}{array.shape}".encode())
        digest.update(array.tobytes())
    return digest.digest()


def prototypes_key(prototypes):
    """Content key of the particles, rotation and profile of every prototype, in order."""
    digests = {}
    parts = []
    for prototype in prototypes:
        # Rotated copies share their particle arrays: digest each array once.
        for array in (prototype.positions, prototype.radii, prototype.densities):
            if id(array) not in digests:
                digests[id(array)] = content_key(np.asarray(array, dtype=float))
            parts.append(digests[id(array)])
        parts.append(content_key(np.asarray(prototype.rotation, dtype=float), np.frombuffer(prototype.profile.encode(), np.uint8)))
    return content_key(np.frombuffer(b"".join(parts), dtype=np.uint8))


def light_blocks_key(blocks):
    """Content key of what the light slices take from the instances (not albedo or anisotropy)."""
    return content_key(np.asarray(blocks.centers, dtype=float), np.asarray(blocks.scales, dtype=float),
                       np.asarray(blocks.prototype_ids, dtype=np.int64),
                       np.asarray(blocks.density_scales, dtype=float))


def light_slice_key(direction, impostors_key, blocks_key, slices, light_resolution, window_scale=1.0):
    """Content key of one light's slice set: the direction its impostors were made for (within
    LIGHT_TOLERANCE of the light's), what they were made of (``prototypes_key`` and impostor
    resolution), ``light_blocks_key`` of the blocks, the slice count, light resolution and the
    light map's window scale (gpu_shaders/light_pass.py)."""
    return content_key(np.asarray(direction, dtype=float), np.frombuffer(repr(impostors_key).encode(), np.uint8),
                       np.frombuffer(blocks_key, np.uint8),
                       np.array([str(slices), str(light_resolution), repr(float(window_scale))]))
