"""What a cloud will cost, counted before it is built: its blocks and particles, and the seconds of
a (re)build and of one frame from per-unit costs measured on this machine.

Counts: a volume fill puts one block per ``block_radius^3`` cell of a jittered grid, so a mesh of
volume V gets about ``V / block_radius^3`` blocks (and the fill tests every grid point of the
mesh's bounds); a particle source gets one block per alive particle. Particles are blocks times
``particles_per_block``.

Seconds: each pass is a linear model of what it draws (``frame_features``: impostor tiles and
their particle fragments, light-pass block instances and their texels, gather instances and
their pixels; ``build_features``: grid points tested, blocks placed, prototype particles made),
with per-unit costs fitted by ``fit_costs`` to a tiny timed run through the real passes
(gpu_shaders/calibration.py). Every count here is an upper-bound-minded guess from the settings
alone; the test holds the estimate within 2x of the measured cost over a sweep of block counts.
"""

from dataclasses import dataclass, replace
import math

import numpy as np

from .model import CloudError
from .slice_count import MAX_SLICES, MIN_SLICES
from .volume_fill import _as_vertices

# What the passes are made of (gpu_shaders: impostor_pass.DEPTH_LAYERS, light_pass.MAX_COLOR_SLOTS).
IMPOSTOR_DRAWS_PER_TILE = 3 + 2     # optical depth, front, back, and the depth-slice layers
SLICES_PER_TARGET, TARGETS_PER_PASS = 4, 6
# A block covers about this many times its own volume's worth of grid cells' neighbours: blocks
# of radius r on a grid of spacing r overlap about 4/3 pi times (used for the optical thickness).
_OVERLAP = 4.0 / 3.0 * math.pi

FRAME_FEATURES = ("frame", "impostor_pass", "tiles", "impostor_fragments", "light_pass", "light_instances",
                  "light_texels", "gather_instances", "gather_pixels")
BUILD_FEATURES = ("build", "grid_points", "blocks", "prototype_particles")
# Which frame features each timed pass pays for (the calibration fits each pass on its own).
PASS_FEATURES = {"impostor": ("impostor_pass", "tiles", "impostor_fragments"),
                 "light": ("light_pass", "light_instances", "light_texels"),
                 "gather": ("frame", "gather_instances", "gather_pixels")}


@dataclass(frozen=True)
class Workload:
    """What one cloud source will hold, counted before building it."""

    blocks: int
    particles_per_block: int
    prototypes: int             # prototype_count x rotations_per_prototype
    grid_points: int            # points a volume fill tests (0 for a particle source)
    block_radius: float         # world radius of a block
    particle_radius: float      # world radius of a particle
    density: float
    cloud_radius: float         # world radius of the sphere about the cloud's bounds

    @property
    def particles(self):
        return self.blocks * self.particles_per_block

    @property
    def local_extent(self):
        """About a prototype's extent in block radii (particle centres reach the unit ball)."""
        return 1.0 + self.particle_radius / self.block_radius


def mesh_volume(vertices, triangles):
    """Enclosed volume of a closed triangle mesh (signed tetrahedra from the origin)."""
    v = np.asarray(vertices, dtype=float)
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if len(t) == 0:
        return 0.0
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    return abs(float(np.einsum("tk,tk->t", a, np.cross(b, c)).sum())) / 6.0


def volume_workload(vertices, triangles, settings):
    """The Workload of filling the mesh (world-scaled vertices (V, 3), triangles (T, 3)) with
    ``settings`` (CloudSettings) blocks; no fill is run."""
    v = np.asarray(vertices, dtype=float).reshape(-1, 3)
    if len(v) == 0 or len(triangles) == 0:
        return _workload(settings, 0, 0, 0.0)      # nothing to fill: the build says so
    v = _as_vertices(v)                            # NaN or infinite: the build's own message
    spacing = float(settings.block_radius)
    lo, hi = v.min(axis=0), v.max(axis=0)
    grid = float(np.prod(np.maximum(np.ceil((hi - lo) / spacing), 1.0)))
    blocks = max(1.0, min(mesh_volume(v, triangles) / spacing ** 3, 1e18))
    return _workload(settings, min(blocks, grid), grid, 0.5 * float(np.linalg.norm(hi - lo)))


def particle_workload(count, bounds_radius, settings):
    """The Workload of one block per particle (``count`` alive) in a cloud of ``bounds_radius``."""
    return _workload(settings, max(0, int(count)), 0, float(bounds_radius))


def _workload(settings, blocks, grid_points, radius):
    return Workload(blocks=int(round(blocks)), particles_per_block=int(settings.particles_per_block),
                    prototypes=int(settings.prototype_count * settings.rotations_per_prototype),
                    grid_points=int(min(grid_points, 2 ** 62)), block_radius=float(settings.block_radius),
                    particle_radius=float(settings.particle_radius), density=float(settings.density),
                    cloud_radius=max(float(radius), float(settings.block_radius)))


def blocks_workload(blocks):
    """The Workload of an already built BlockSet (typical block and particle sizes: medians)."""
    if len(blocks) == 0:
        return Workload(0, 1, max(1, len(blocks.prototypes)), 0, 1.0, 0.1, 0.0, 1.0)
    ids = np.asarray(blocks.prototype_ids, dtype=np.int64)
    counts = np.array([len(p.radii) for p in blocks.prototypes])
    scale = float(np.median(blocks.scales))
    centers = np.asarray(blocks.centers, dtype=float).reshape(-1, 3)
    radius = 0.5 * float(np.linalg.norm(np.ptp(centers, axis=0))) + scale
    local_radius = float(np.median(np.concatenate([p.radii for p in blocks.prototypes])))
    density = float(np.median(np.concatenate([p.densities for p in blocks.prototypes])))
    return Workload(blocks=len(blocks), particles_per_block=int(round(counts[ids].mean())),
                    prototypes=len(blocks.prototypes), grid_points=0, block_radius=scale,
                    particle_radius=local_radius * scale, density=density, cloud_radius=radius)


def estimated_slices(workload, slices):
    """The light slices a frame will use: ``slices``, or for "AUTO" the automatic rule applied
    to a thickness guessed from the settings (the cloud's diameter times the particles'
    extinction per unit volume of blocks)."""
    if slices != "AUTO":
        return int(slices)
    local_r = workload.particle_radius / workload.block_radius
    tau = 2.0 * workload.cloud_radius * workload.density * workload.particles_per_block * local_r ** 3 * _OVERLAP
    guess = 5.8 * max(tau, 0.0) ** 0.37   # core/slice_count.py's rule
    return int(min(MAX_SLICES, max(MIN_SLICES, 4 * math.ceil(guess / 4.0))))


def frame_features(workloads, settings, lights, width, height, pixels_per_unit=None):
    """Feature counts (FRAME_FEATURES) of one frame of every cloud in ``workloads`` with
    RenderSettings ``settings`` and ``lights`` suns at ``width`` x ``height``.
    ``pixels_per_unit``: screen pixels per world unit at the clouds (None: the clouds span half
    the image)."""
    total = dict.fromkeys(FRAME_FEATURES, 0.0)
    total["frame"] = total["impostor_pass"] = 1.0
    total["light_pass"] = float(lights > 0)
    size = float(max(width, height))
    resolution, light_res = float(settings.impostor_resolution), float(settings.light_resolution)
    for w in workloads:
        extent = w.local_extent
        world_extent = w.block_radius * extent
        tiles = w.prototypes * (settings.impostor_views ** 2 + lights)
        total["tiles"] += tiles
        particle_texels = (w.particle_radius / w.block_radius * resolution / extent) ** 2
        total["impostor_fragments"] += tiles * w.particles_per_block * particle_texels
        groups = -(-estimated_slices(w, settings.slices) // SLICES_PER_TARGET)
        passes = -(-groups // TARGETS_PER_PASS)
        light_texels = (world_extent / (w.cloud_radius + world_extent) * light_res) ** 2
        total["light_instances"] += lights * passes * w.blocks
        total["light_texels"] += lights * groups * w.blocks * light_texels
        scale = pixels_per_unit if pixels_per_unit is not None else 0.25 * size / (w.cloud_radius + world_extent)
        pixels = min((2.0 * world_extent * scale) ** 2, float(width) * float(height))
        total["gather_instances"] += w.blocks
        total["gather_pixels"] += w.blocks * pixels
    return total


def build_features(workloads):
    """Feature counts (BUILD_FEATURES) of building every cloud in ``workloads`` from scratch."""
    return {"build": 1.0, "grid_points": float(sum(w.grid_points for w in workloads)),
            "blocks": float(sum(w.blocks for w in workloads)),
            "prototype_particles": float(sum(w.prototypes * w.particles_per_block for w in workloads))}


def fit_costs(samples, names):
    """Per-unit costs (seconds per feature, dict by ``names``) fitted to ``samples``: a list of
    (features dict, seconds). Least squares with every cost kept at least 0 (a feature whose
    cost comes out negative is dropped and the rest fitted again)."""
    features = np.array([[s[0].get(n, 0.0) for n in names] for s in samples], dtype=float)
    seconds = np.array([s[1] for s in samples], dtype=float)
    active = list(range(len(names)))
    costs = np.zeros(len(names))
    while active:
        # Relative residuals: each sample counts the same, whatever its size.
        weight = 1.0 / np.maximum(seconds, 1e-6)
        solution, *_ = np.linalg.lstsq(features[:, active] * weight[:, None], seconds * weight, rcond=None)
        if np.all(solution >= 0):
            costs[active] = solution
            break
        active.pop(int(np.argmin(solution)))
    return dict(zip(names, costs))


def seconds(features, costs):
    """Estimated seconds of ``features`` at per-unit ``costs``."""
    return float(sum(costs.get(name, 0.0) * value for name, value in features.items()))


@dataclass(frozen=True)
class Estimate:
    """The counts and estimated seconds of the current settings."""

    blocks: int
    particles: int
    build_seconds: float
    frame_seconds: float

    def summary(self):
        return (f"{self.blocks:,} blocks, {self.particles:,} particles, about {duration(self.build_seconds)} "
                f"to build and {duration(self.frame_seconds)} a frame")


def duration(value):
    return f"{value * 1000.0:.0f} ms" if value < 1.0 else f"{value:.1f} s"


def estimate(workloads, settings, lights, width, height, costs, pixels_per_unit=None):
    """Estimate of building ``workloads`` and rendering one frame (``costs``: from the calibration,
    frame and build costs in one dict)."""
    workloads = list(workloads)
    return Estimate(blocks=sum(w.blocks for w in workloads), particles=sum(w.particles for w in workloads),
                    build_seconds=seconds(build_features(workloads), costs),
                    frame_seconds=seconds(frame_features(workloads, settings, lights, width, height,
                                                         pixels_per_unit), costs))


def _fits(result, particle_budget, time_budget, include_build, include_frame):
    seconds_ = include_build * result.build_seconds + include_frame * result.frame_seconds
    return result.particles <= particle_budget and seconds_ <= time_budget


def _changed(workload, name, value):
    """``workload`` with one setting changed: a volume's blocks (and grid) go as block_radius^-3."""
    if name == "block_radius":
        ratio = (workload.block_radius / value) ** 3
        return replace(workload, block_radius=value, blocks=max(1, int(round(workload.blocks * ratio))),
                       grid_points=max(1, int(workload.grid_points * ratio)))
    return replace(workload, **{name: value})


def _sequences(workload, frame_settings):
    """Per setting, the changes that lower the cost, 5 to 10 % a step: lists of
    (action, value, workload, frame settings)."""
    sequences = []
    if workload.grid_points:
        radii = [workload.block_radius * 1.05 ** step for step in range(1, 80)]
        sequences.append([("raise block_radius to", f"{r:.3g}", _changed(workload, "block_radius", r), frame_settings)
                          for r in radii])
    counts = sorted({max(1, int(workload.particles_per_block * 0.9 ** step)) for step in range(1, 60)}, reverse=True)
    sequences.append([("lower particles_per_block to", str(n), _changed(workload, "particles_per_block", n),
                       frame_settings) for n in counts if n < workload.particles_per_block])
    resolutions = sorted({max(16, int(frame_settings.impostor_resolution * 0.9 ** step)) for step in range(1, 40)},
                         reverse=True)
    sequences.append([("lower impostor_resolution to", str(r), workload, replace(frame_settings, impostor_resolution=r))
                      for r in resolutions if r < frame_settings.impostor_resolution])
    if frame_settings.impostor_views > 1:
        sequences.append([("lower impostor_views to", str(v), workload, replace(frame_settings, impostor_views=v))
                          for v in range(frame_settings.impostor_views - 1, 0, -1)])
    return sequences


def check_budget(names, workloads, frame_settings, lights, width, height, costs, particle_budget, time_budget,
                 pixels_per_unit=None, include_build=True, include_frame=True):
    """The Estimate of building ``workloads`` (clouds ``names``) and one frame, or CloudError naming
    the counts and the one setting of the largest cloud that would bring it within
    ``particle_budget`` particles and ``time_budget`` seconds (of the build and the frame, those
    included)."""
    workloads = list(workloads)
    view = (lights, width, height, costs, pixels_per_unit)
    limits = (particle_budget, time_budget, include_build, include_frame)
    result = estimate(workloads, frame_settings, *view)
    if _fits(result, *limits):
        return result
    largest = max(range(len(workloads)), key=lambda i: workloads[i].particles)
    # The setting that fits in the fewest steps: the one that costs the most.
    fix, fewest = "lower the particle count of the particle system", None
    for sequence in _sequences(workloads[largest], frame_settings):
        for steps, (action, value, changed, changed_settings) in enumerate(sequence[:fewest]):
            trial = workloads[:largest] + [changed] + workloads[largest + 1:]
            if _fits(estimate(trial, changed_settings, *view), *limits):
                fix, fewest = f"{action} {value}", steps
                break
    over = "a build" if not include_frame else "a frame" if not include_build else "a build and a frame"
    raise CloudError(f"cloud {names[largest]!r} would have {result.summary()}, over the budget of "
                     f"{particle_budget:,} particles and {time_budget:g} s for {over}: {fix}, raise the budget "
                     "in the add-on's preferences, or pass allow_large=True")
