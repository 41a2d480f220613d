"""Prototype blocks, their instances, and the flat particle list they define.

Everything here is pure numpy and reproducible from ``CloudSettings.seed``. The world cloud of a
``BlockSet`` is defined by ``expand_particles``: particle j of instance i is
``c_i + s_i * R_p @ x_j`` with radius ``s_i * r_j`` and extinction ``density_scales[i] * densities[j]``.
"""

from dataclasses import replace

import numpy as np

from .model import BlockSet, CloudError, Prototype
from .optics import profile_flags

# Independent random streams per purpose, so changing e.g. the instance count never changes the
# prototypes drawn for the same seed.
_STREAM_PROTOTYPE = 1
_STREAM_ROTATION = 2
_STREAM_INSTANCE = 3

_GAUSSIAN_SIGMA = 0.4    # falloff of GAUSSIAN blocks, in block radii (about 10% rejected at the ball)
_CLUMP_SIGMA = 0.15      # spread of one clump of a CLUMPED block, in block radii
_CLUMP_CENTER_RADIUS = 0.7  # clump centres lie within this radius so their particles fill the ball


def _rng(seed, stream, index=0):
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, stream, index]))


def axis_rotation_matrix(axis_direction, angle):
    """(3,3) rotation by ``angle`` radians (right-handed) about ``axis_direction`` (Rodrigues)."""
    k = np.asarray(axis_direction, dtype=float)
    length = np.linalg.norm(k) if k.shape == (3,) else 0.0
    if not (np.isfinite(length) and length > 0.0):
        raise CloudError(f"axis direction {axis_direction!r} is not a non-zero finite 3-vector: "
                         "give the swirl axis as three finite numbers, not all zero")
    if not np.isfinite(angle):
        raise CloudError(f"angle {angle!r} is not finite: give the rotation angle in radians")
    k = k / length
    cross = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * cross + (1.0 - np.cos(angle)) * (cross @ cross)


def _random_rotations(rng, count):
    """(count,3,3) rotations uniform over SO(3) (normalised 4D gaussian quaternions)."""
    q = rng.standard_normal((count, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=1)


def _uniform_ball(rng, count):
    direction = rng.standard_normal((count, 3))
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-300)
    return direction * rng.random((count, 1)) ** (1.0 / 3.0)


def _inside_ball(rng, count, draw):
    """``count`` points from ``draw(rng, n)`` kept inside the unit ball (rejection, vectorised)."""
    kept = []
    have = 0
    while have < count:
        points = draw(rng, 2 * (count - have) + 8)
        points = points[np.einsum("ij,ij->i", points, points) <= 1.0]
        kept.append(points)
        have += len(points)
    return np.concatenate(kept)[:count]


def _positions(rng, count, distribution):
    if distribution == "UNIFORM":
        return _uniform_ball(rng, count)
    if distribution == "GAUSSIAN":
        return _inside_ball(rng, count, lambda r, n: r.normal(0.0, _GAUSSIAN_SIGMA, (n, 3)))
    # CLUMPED: a few random sub-centres, each particle gathered around one of them.
    clumps = int(np.clip(round(count ** (1.0 / 3.0)), 1, 8))
    sub_centers = _uniform_ball(rng, clumps) * _CLUMP_CENTER_RADIUS
    weights = rng.random(clumps) + 0.5
    weights /= weights.sum()

    def draw(r, n):
        which = r.choice(clumps, size=n, p=weights)
        return sub_centers[which] + r.normal(0.0, _CLUMP_SIGMA, (n, 3))

    return _inside_ball(rng, count, draw)


def make_prototypes(settings):
    """``prototype_count * rotations_per_prototype`` prototype blocks for ``settings``.

    Entry ``k * rotations_per_prototype + r`` is prototype k turned by its r-th random rotation
    (r = 0 is the identity); rotated copies share their position/radius/density arrays (do not
    modify them in place). Centres lie in the unit ball by ``settings.distribution``; radii are
    ``particle_radius / block_radius`` times a log-uniform factor in ``[1/(1+v), 1+v]``
    (v = radius_variation, always > 0); densities are ``density`` times a uniform factor in
    ``[1-w, 1+w]`` (w = density_variation, mean 1, never negative).
    """
    settings = settings.validated()
    b = int(settings.particles_per_block)
    local_radius = settings.particle_radius / settings.block_radius
    log_spread = np.log1p(settings.radius_variation)
    prototypes = []
    for k in range(settings.prototype_count):
        rng = _rng(settings.seed, _STREAM_PROTOTYPE, k)
        positions = _positions(rng, b, settings.distribution)
        radii = local_radius * np.exp(log_spread * rng.uniform(-1.0, 1.0, b))
        densities = settings.density * (1.0 + settings.density_variation * rng.uniform(-1.0, 1.0, b))
        rotations = _random_rotations(_rng(settings.seed, _STREAM_ROTATION, k), settings.rotations_per_prototype)
        rotations[0] = np.eye(3)
        for rotation in rotations:
            prototypes.append(Prototype(positions, radii, densities, rotation, settings.particle_profile))
    return prototypes


def _as_rotation(matrix):
    m = np.asarray(matrix, dtype=float)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)) or not np.allclose(m @ m.T, np.eye(3), atol=1e-4) \
            or np.linalg.det(m) < 0:
        raise CloudError("object_rotation is not a finite 3x3 rotation: pass only the object's rotation "
                         "(matrix_world.to_quaternion().to_matrix()), without scale or mirroring")
    return m


def _rotated(prototypes, rotation):
    return [replace(p, rotation=rotation @ p.rotation) for p in prototypes]


def blocks_from_centers(settings, prototypes, centers, scales=None, object_rotation=None):
    """A BlockSet with one instance at each world centre (M,3); M may be 0.

    ``scales``: world block radius per instance (scalar or (M,)), default ``settings.block_radius``.
    Prototype ids are drawn from ``settings.seed``; density_scales are 1, albedo and anisotropy
    come from ``settings``. ``object_rotation`` (3,3) turns every prototype (world rotation =
    object_rotation @ prototype.rotation), so the BlockSet holds rotated copies of ``prototypes``.
    """
    settings = settings.validated()
    if len(prototypes) == 0:
        raise CloudError("no prototypes given: build them with make_prototypes(settings)")
    centers = np.asarray(centers, dtype=float)
    if centers.size == 0:
        centers = centers.reshape(0, 3)
    if centers.ndim != 2 or centers.shape[1] != 3:
        raise CloudError(f"block centres have shape {centers.shape}: give an (M, 3) array of world positions")
    if not np.all(np.isfinite(centers)):
        raise CloudError("block centres contain NaN or infinity: check the source mesh or particle positions")
    m = len(centers)
    scales = np.asarray(settings.block_radius if scales is None else scales, dtype=float)
    if scales.ndim > 1 or scales.size not in (1, m):
        raise CloudError(f"block scales have shape {scales.shape} for {m} centres: give one scale or one per centre")
    scales = np.broadcast_to(scales.reshape(-1) if scales.ndim else scales, (m,))
    if not np.all(np.isfinite(scales) & (scales > 0)):
        raise CloudError("block scales must be positive and finite: check the object scale and block_radius")
    if object_rotation is not None:
        prototypes = _rotated(prototypes, _as_rotation(object_rotation))
    ids = _rng(settings.seed, _STREAM_INSTANCE).integers(0, len(prototypes), m)
    return BlockSet(
        prototypes=list(prototypes),
        centers=centers.copy(),
        scales=scales.copy(),
        prototype_ids=ids.astype(np.int64),
        density_scales=np.ones(m),
        albedo=np.tile(np.asarray(settings.albedo, dtype=float), (m, 1)),
        anisotropy=np.full(m, float(settings.anisotropy)),
    )


def expand_particles(blocks):
    """The world particles of ``blocks``: dict of float64 ``positions (N,3)``, ``radii (N,)``,
    ``densities (N,)`` (each particle's mean density), ``albedo (N,3)``, ``anisotropy (N,)``,
    ``smooth (N,)`` bool (its prototype's profile is SMOOTH); instance i's particles are
    contiguous, in instance order."""
    counts_per_prototype = np.array([len(p.radii) for p in blocks.prototypes], dtype=np.int64)
    ids = np.asarray(blocks.prototype_ids, dtype=np.int64)
    if len(ids) == 0:
        return {"positions": np.zeros((0, 3)), "radii": np.zeros(0), "densities": np.zeros(0),
                "albedo": np.zeros((0, 3)), "anisotropy": np.zeros(0), "smooth": np.zeros(0, dtype=bool)}
    # Rotate each prototype once, then gather: particle k of the output is local particle
    # local_index[k] of the concatenated rotated prototypes, belonging to instance instance_of[k].
    rotated = np.concatenate([p.positions @ np.asarray(p.rotation, dtype=float).T for p in blocks.prototypes])
    radii = np.concatenate([p.radii for p in blocks.prototypes]).astype(float)
    densities = np.concatenate([p.densities for p in blocks.prototypes]).astype(float)
    smooth = np.concatenate([np.full(len(p.radii), p.profile == "SMOOTH") for p in blocks.prototypes])
    first = np.concatenate([[0], np.cumsum(counts_per_prototype)[:-1]])
    counts = counts_per_prototype[ids]
    instance_of = np.repeat(np.arange(len(ids)), counts)
    starts = np.cumsum(counts) - counts
    local_index = np.arange(counts.sum()) - np.repeat(starts - first[ids], counts)
    scales = np.asarray(blocks.scales, dtype=float)[instance_of]
    return {
        "positions": np.asarray(blocks.centers, dtype=float)[instance_of] + scales[:, None] * rotated[local_index],
        "radii": scales * radii[local_index],
        "densities": np.asarray(blocks.density_scales, dtype=float)[instance_of] * densities[local_index],
        "albedo": np.asarray(blocks.albedo, dtype=float)[instance_of],
        "anisotropy": np.asarray(blocks.anisotropy, dtype=float)[instance_of],
        "smooth": smooth[local_index],
    }


def merge_block_sets(sets):
    """One BlockSet holding every instance of ``sets`` (several clouds in one scene)."""
    sets = list(sets)
    prototypes, ids = [], []
    for block_set in sets:
        ids.append(np.asarray(block_set.prototype_ids, dtype=np.int64) + len(prototypes))
        prototypes.extend(block_set.prototypes)

    def joined(name, shape):
        parts = [np.asarray(getattr(s, name), dtype=float).reshape(shape) for s in sets]
        return np.concatenate(parts) if parts else np.zeros((0,) + shape[1:])

    return BlockSet(
        prototypes=prototypes,
        centers=joined("centers", (-1, 3)),
        scales=joined("scales", (-1,)),
        prototype_ids=np.concatenate(ids) if ids else np.zeros(0, dtype=np.int64),
        density_scales=joined("density_scales", (-1,)),
        albedo=joined("albedo", (-1, 3)),
        anisotropy=joined("anisotropy", (-1,)),
    )


def swirl(blocks, axis_point, axis_direction, angle):
    """The swirling cloud: instance centres turned by ``angle`` about the axis through
    ``axis_point`` along ``axis_direction``, and every prototype turned by the same angle so
    particles turn within their blocks. Returns a new BlockSet (prototype arrays shared)."""
    turn = axis_rotation_matrix(axis_direction, angle)
    point = np.asarray(axis_point, dtype=float)
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise CloudError(f"axis point {axis_point!r} is not a finite 3-vector: give the swirl centre")
    centers = np.asarray(blocks.centers, dtype=float).reshape(-1, 3)
    return BlockSet(
        prototypes=_rotated(blocks.prototypes, turn),
        centers=point + (centers - point) @ turn.T,
        scales=np.array(blocks.scales, dtype=float),
        prototype_ids=np.array(blocks.prototype_ids),
        density_scales=np.array(blocks.density_scales, dtype=float),
        albedo=np.array(blocks.albedo, dtype=float),
        anisotropy=np.array(blocks.anisotropy, dtype=float),
    )


def single_particle_blocks(positions, radii, densities, albedo, anisotropy, smooth=None):
    """The flat (non-hierarchical) method as b = 1 blocks: one prototype per profile, a single
    particle of local radius 1 and density 1 at the origin; one instance per particle with
    scale = its radius and density_scale = its density. ``albedo`` may be (N,3) or (3,),
    ``anisotropy`` (N,) or a scalar, ``smooth`` (N,) flags, a profile name or None (CONSTANT)."""
    positions = np.asarray(positions, dtype=float)
    if positions.size == 0:
        positions = positions.reshape(0, 3)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise CloudError(f"particle positions have shape {positions.shape}: give an (N, 3) array")
    n = len(positions)
    try:
        radii = np.broadcast_to(np.asarray(radii, dtype=float), (n,))
        densities = np.broadcast_to(np.asarray(densities, dtype=float), (n,))
        albedo = np.broadcast_to(np.asarray(albedo, dtype=float), (n, 3))
        anisotropy = np.broadcast_to(np.asarray(anisotropy, dtype=float), (n,))
    except ValueError as error:
        raise CloudError(f"particle attributes do not match {n} positions: {error}") from None
    if not np.all(np.isfinite(positions)):
        raise CloudError("particle positions contain NaN or infinity: check the particle source")
    if not np.all(np.isfinite(radii) & (radii > 0)):
        raise CloudError("particle radii must be positive and finite: check particle_radius")
    if not np.all(np.isfinite(densities) & (densities >= 0)):
        raise CloudError("particle densities must be finite and not negative: check density")
    smooth = profile_flags(smooth, n)
    profiles = ("CONSTANT", "SMOOTH") if np.any(smooth) else ("CONSTANT",)
    return BlockSet(
        prototypes=[Prototype(np.zeros((1, 3)), np.ones(1), np.ones(1), np.eye(3), name) for name in profiles],
        centers=positions.copy(),
        scales=radii.copy(),
        prototype_ids=smooth.astype(np.int64),
        density_scales=densities.copy(),
        albedo=albedo.copy(),
        anisotropy=anisotropy.copy(),
    )


def flat_blocks(blocks):
    """``blocks`` rendered by the flat method: every particle its own b = 1 block."""
    return single_particle_blocks(**expand_particles(blocks))


def recentred(blocks, view):
    """``(blocks, view, origin)`` with the world translated so ``origin``, the centre of the block
    centres' bounds, is the new world origin; rendered, the image is the same (view depths and
    NDC do not change under a translation of world and camera together).

    Done in float64 before anything goes to the GPU, so float32 shader arithmetic works on
    numbers about the cloud's size: without it a cloud 1e5 units from the origin loses about
    1e5 x 6e-8 = 6e-3 units of every position and depth (docs/stability.md). Sun directions
    do not change; a scene depth map (linear view depth) does not either.
    """
    centers = np.asarray(blocks.centers, dtype=float).reshape(-1, 3)
    origin = 0.5 * (centers.min(axis=0) + centers.max(axis=0)) if len(centers) else np.zeros(3)
    return replace(blocks, centers=centers - origin), translated_view(view, origin), origin


def translated_view(view, origin):
    """``view`` of the world translated so ``origin`` (3,) is its new origin (same image, same depths)."""
    shift = np.eye(4)
    shift[:3, 3] = np.asarray(origin, dtype=float)
    return replace(view, view_matrix=np.asarray(view.view_matrix, dtype=float) @ shift)
