"""The data every layer shares: settings, prototype blocks, block instances, lights, views.

Pure numpy, no ``bpy``. Units: world lengths are Blender units; extinction density ``tau``
is per world unit of length; a prototype lives in block-local units where the block radius is 1.
"""

from dataclasses import dataclass, field, fields, replace
import math

import numpy as np


class CloudError(ValueError):
    """A user error: the message names the problem and how to fix it."""


DISTRIBUTIONS = ("UNIFORM", "GAUSSIAN", "CLUMPED")
OCCLUSION_MODES = ("DEPTH_IMPOSTOR", "BILLBOARD")
# VOLUME: the continuous medium in camera-depth slices, order independent (gpu_shaders/volume_pass.py);
# PAPER: the paper's back-to-front block gather (gpu_shaders/gather_pass.py).
GATHER_MODES = ("VOLUME", "PAPER")
# CONSTANT: each particle a sphere of constant density (the paper's); SMOOTH: density falling as
# 1 - d^2/r^2 from the centre (Epanechnikov), the same mass (core/optics.py, docs/accuracy.md).
PARTICLE_PROFILES = ("CONSTANT", "SMOOTH")


@dataclass(frozen=True)
class DepthDetail:
    """How finely a block's density is followed in depth (``RenderSettings.depth_detail``)."""

    depth_slices: int     # knots of each impostor texel's depth profile (gpu_shaders/impostor_pass.py)
    ray_parts: int        # camera impostor profiles along each ray (gpu_shaders/volume_pass.py RayProfile)
    volume_slices: int    # camera-depth slices K of the VOLUME gather (gpu_shaders/volume_pass.py)


# FINE: twice the knots, one ray part per knot interval, and K = 40 (still two injection draws).
# On the 8000-particle test cloud at 64 px it is 0.060 from the continuous reference against
# 0.088, on the benchmark clouds 8 to 19 % less error, for about 1.5x the frame at 512²
# (docs/accuracy.md "Depth detail").
DEPTH_DETAILS = {"STANDARD": DepthDetail(8, 8, 32), "FINE": DepthDetail(16, 16, 40)}


@dataclass(frozen=True)
class CloudSettings:
    """Every setting of one cloud source (the Blender PropertyGroup mirrors these names)."""

    particles_per_block: int = 200          # b, particles in each prototype block
    block_radius: float = 0.5               # world radius of a block
    prototype_count: int = 4                # distinct prototype blocks (different seeds)
    rotations_per_prototype: int = 4        # rotated copies of each prototype
    seed: int = 0
    distribution: str = "GAUSSIAN"          # one of DISTRIBUTIONS
    particle_radius: float = 0.12           # world radius of a particle
    radius_variation: float = 0.3           # relative spread of particle radii, 0..1
    density: float = 2.0                    # extinction tau per world unit
    density_variation: float = 0.3          # relative spread of particle densities, 0..1
    albedo: tuple = (0.9, 0.9, 0.9)
    anisotropy: float = 0.0                 # Henyey-Greenstein g, -1 < g < 1
    # Quality that each cloud keeps as a minimum: a frame of several clouds takes the highest.
    impostor_resolution: int = 64           # impostor texture size in pixels
    impostor_views: int = 1                 # camera impostor directions per axis: a views x views fan
    swirl_speed: float = 0.0                # radians per second about the cloud's axis
    particle_profile: str = "CONSTANT"      # one of PARTICLE_PROFILES (density is the particle's mean)

    def validated(self):
        """Return self, or raise CloudError naming the first bad setting and its fix."""
        require_int(self.particles_per_block, "particles_per_block", 1, 10000)
        require_int(self.prototype_count, "prototype_count", 1, 64)
        require_int(self.rotations_per_prototype, "rotations_per_prototype", 1, 64)
        require_int(self.impostor_resolution, "impostor_resolution", 8, 1024)
        require_int(self.impostor_views, "impostor_views", 1, 4)
        _require_positive(self.block_radius, "block_radius")
        _require_positive(self.particle_radius, "particle_radius")
        _require_range(self.radius_variation, "radius_variation", 0.0, 1.0)
        _require_range(self.density_variation, "density_variation", 0.0, 1.0)
        _require_range(self.density, "density", 0.0, 1e6)
        if not (-1.0 < float(self.anisotropy) < 1.0):
            raise CloudError(f"anisotropy is {self.anisotropy}: set it strictly between -1 and 1")
        albedo = np.asarray(self.albedo, dtype=float)
        if albedo.shape != (3,) or not np.all(np.isfinite(albedo)) or np.any(albedo < 0) or np.any(albedo > 1):
            raise CloudError(f"albedo is {tuple(self.albedo)}: give three values between 0 and 1")
        if self.distribution not in DISTRIBUTIONS:
            raise CloudError(f"distribution is {self.distribution!r}: use one of {', '.join(DISTRIBUTIONS)}")
        if self.particle_profile not in PARTICLE_PROFILES:
            raise CloudError(f"particle_profile is {self.particle_profile!r}: use one of {', '.join(PARTICLE_PROFILES)}")
        if not math.isfinite(float(self.swirl_speed)):
            raise CloudError("swirl_speed is not finite: give a number of radians per second")
        return self

    @classmethod
    def names(cls):
        return tuple(f.name for f in fields(cls))

    def with_changes(self, **changes):
        scene = sorted(set(changes) & set(SceneSettings.names()))
        if scene:
            raise CloudError(f"{', '.join(scene)} {'is a scene setting' if len(scene) == 1 else 'are scene settings'}"
                             f" (one for every cloud of a frame): set {'it' if len(scene) == 1 else 'them'} with "
                             f"api.set_render_settings(scene, {scene[0]}=...) or in the Clouds tab's Scene panel")
        unknown = set(changes) - set(self.names())
        if unknown:
            raise CloudError(f"unknown cloud setting(s) {', '.join(sorted(unknown))}: "
                             f"use one of {', '.join(self.names())}")
        return replace(self, **changes)


@dataclass(frozen=True)
class SceneSettings:
    """The settings one frame has for all its clouds (the scene's PropertyGroup mirrors these
    names): the light slices are one set per sun for every cloud, and the switches are passes
    of the whole frame, so none of them can hold per cloud."""

    light_resolution: int = 128             # light slice texture size in pixels
    auto_slices: bool = True                # slices from the optical thickness along the light (core/slice_count.py)
    slices: int = 16                        # light slices S, 8..64 (MIN_LIGHT_SLICES), used when auto_slices is off
    self_shadowing: bool = False            # each particle's shadowing of itself (off: docs/benchmarks.md)
    multiple_scattering: bool = False       # multiple scattering as octaves (core/octaves.py), both gathers
    object_occlusion: bool = True           # opaque objects inside the cloud
    occlusion_mode: str = "DEPTH_IMPOSTOR"  # one of OCCLUSION_MODES
    gather_mode: str = "VOLUME"             # one of GATHER_MODES: the summed medium, or the paper's back to front
    final_antialias: int = 2                # samples per pixel axis of final renders (docs/accuracy.md "Aliasing")
    world_light: bool = True                # a non-black uniform world lights the clouds (core/sky.py)
    scattering_octaves: int = 3             # octaves when multiple_scattering is on (1: single; core/octaves.FITTED)
    depth_detail: str = "STANDARD"          # one of DEPTH_DETAILS: the impostors' depth profiles and froxels

    def validated(self):
        """Return self, or raise CloudError naming the first bad setting and its fix."""
        require_int(self.light_resolution, "light_resolution", 8, 1024)
        require_int(self.final_antialias, "final_antialias", 1, 8)
        if not isinstance(self.world_light, (bool, np.bool_)):
            raise CloudError(f"world_light is {self.world_light!r}: set True or False")
        require_int(self.scattering_octaves, "scattering_octaves", 1, 4)   # 4: octaves.MAX_OCTAVES
        if self.gather_mode not in GATHER_MODES:
            raise CloudError(f"gather_mode is {self.gather_mode!r}: use one of {', '.join(GATHER_MODES)}")
        require_light_slices(self.slices)
        for name in ("auto_slices", "self_shadowing", "multiple_scattering", "object_occlusion"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise CloudError(f"{name} is {getattr(self, name)!r}: set True or False")
        if self.occlusion_mode not in OCCLUSION_MODES:
            raise CloudError(f"occlusion_mode is {self.occlusion_mode!r}: use one of {', '.join(OCCLUSION_MODES)}")
        require_depth_detail(self.depth_detail)
        return self

    @classmethod
    def names(cls):
        return tuple(f.name for f in fields(cls))

    def with_changes(self, **changes):
        unknown = set(changes) - set(self.names())
        if unknown:
            cloud = sorted(unknown & set(CloudSettings.names()))
            hint = f" ({', '.join(cloud)}: a cloud setting, give it to create_cloud)" if cloud else ""
            raise CloudError(f"unknown scene setting(s) {', '.join(sorted(unknown))}{hint}: "
                             f"use one of {', '.join(self.names())}")
        return replace(self, **changes)


# What a change of a setting invalidates: the cheapest class that still gives the right image.
# Each class also redoes what depends on it downstream, and nothing upstream of it.
BLOCK_GEOMETRY = "BLOCK_GEOMETRY"      # where the blocks are (fill, placement) and everything below
PROTOTYPE_IMPOSTORS = "PROTOTYPE_IMPOSTORS"   # the prototype particles or their impostors; blocks stay
LIGHT_SLICES = "LIGHT_SLICES"          # the light slices only; blocks and impostors stay
PER_INSTANCE = "PER_INSTANCE"          # per-block values (BlockSet.density_scales, albedo, anisotropy,
                                       # the swirl transform) re-placed; prototypes and fill stay
UNIFORMS = "UNIFORMS"                  # a uniform of the gather only: just draw again
INVALIDATION_CLASSES = (BLOCK_GEOMETRY, PROTOTYPE_IMPOSTORS, LIGHT_SLICES, PER_INSTANCE, UNIFORMS)

# Every CloudSettings and SceneSettings field by what a change of it invalidates
# (tests/test_settings_cost.py checks each class against the renderer's counters and the cache).
INVALIDATES = {
    "block_radius": BLOCK_GEOMETRY,         # the fill spacing and every block's scale
    "seed": BLOCK_GEOMETRY,                 # the fill's jitter, the prototypes and their ids
    "particles_per_block": PROTOTYPE_IMPOSTORS,
    "prototype_count": PROTOTYPE_IMPOSTORS,          # also redraws the blocks' prototype ids
    "rotations_per_prototype": PROTOTYPE_IMPOSTORS,
    "distribution": PROTOTYPE_IMPOSTORS,
    "particle_radius": PROTOTYPE_IMPOSTORS,
    "radius_variation": PROTOTYPE_IMPOSTORS,
    "density_variation": PROTOTYPE_IMPOSTORS,
    "impostor_resolution": PROTOTYPE_IMPOSTORS,      # the impostors only (the renderer's key)
    "impostor_views": PROTOTYPE_IMPOSTORS,           # the camera impostor fan only
    "particle_profile": PROTOTYPE_IMPOSTORS,         # the impostors and light slices; the fill stays
    "density": PER_INSTANCE,                # prototypes are unit density, this is density_scales (and
                                            # so the light slices, which hold optical depth)
    "albedo": PER_INSTANCE,
    "anisotropy": PER_INSTANCE,
    "swirl_speed": PER_INSTANCE,            # a turn of the placed cloud, like turning its object
    # SceneSettings:
    "light_resolution": LIGHT_SLICES,
    "slices": LIGHT_SLICES,
    "auto_slices": LIGHT_SLICES,
    "self_shadowing": UNIFORMS,             # the gather's per-block factor, computed every frame
    "multiple_scattering": UNIFORMS,
    "object_occlusion": UNIFORMS,
    "occlusion_mode": UNIFORMS,
    "gather_mode": UNIFORMS,                # which gather runs; impostors and light slices serve both
    "final_antialias": UNIFORMS,            # final renders only: the viewport accumulates jittered frames
    "world_light": LIGHT_SLICES,            # adds or drops the sky lights: their slices (and light impostors,
                                            # as a sun turned on or off, by the renderer's direction keys)
    "scattering_octaves": UNIFORMS,         # the gathers' octave loop count
    "depth_detail": UNIFORMS,               # the renderer's impostor keys redraw the impostors; the fill stays
}


# Light slices S start at 8: 4 slices, each a quarter of the cloud deep, cannot say where inside
# its entry slice the medium starts, and darken the dense test cloud by 28 % (the thin one by 8 %)
# from 16 slices, more than its error against the continuous reference; from 8 the change is within
# it (docs/accuracy.md "Light slices and brightness", tests/test_density_invariance.py).
MIN_LIGHT_SLICES = 8
MAX_LIGHT_SLICES = 64


def require_depth_detail(value):
    """Raise CloudError unless ``value`` names one of DEPTH_DETAILS."""
    if not isinstance(value, str) or value not in DEPTH_DETAILS:
        raise CloudError(f"depth_detail is {value!r}: use one of {', '.join(DEPTH_DETAILS)}")


def require_light_slices(value):
    """Raise CloudError unless ``value`` is a light slice count MIN_LIGHT_SLICES..MAX_LIGHT_SLICES."""
    if isinstance(value, bool) or int(value) != value or not MIN_LIGHT_SLICES <= value <= MAX_LIGHT_SLICES:
        raise CloudError(f"slices is {value}: set a whole number from {MIN_LIGHT_SLICES} to {MAX_LIGHT_SLICES} "
                         f"(fewer light slices darken a dense cloud: they cannot say where its medium starts)")


def require_int(value, name, lo, hi):
    if isinstance(value, bool) or int(value) != value or not (lo <= value <= hi):
        raise CloudError(f"{name} is {value}: set a whole number from {lo} to {hi}")


def _require_positive(value, name):
    if not (math.isfinite(float(value)) and value > 0):
        raise CloudError(f"{name} is {value}: set a positive, finite length")


def _require_range(value, name, lo, hi):
    v = float(value)
    if not (math.isfinite(v) and lo <= v <= hi):
        raise CloudError(f"{name} is {value}: set a finite value from {lo} to {hi}")


@dataclass
class Prototype:
    """One prototype block in block-local units (block radius 1).

    ``rotation`` takes local coordinates to world orientation; all instances of a prototype
    share it, which is what lets one impostor per direction serve all of them.
    """

    positions: np.ndarray   # (b, 3) particle centres, local units
    radii: np.ndarray       # (b,) particle radii, local units
    densities: np.ndarray   # (b,) extinction tau per WORLD unit
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))  # (3, 3) local -> world
    profile: str = "CONSTANT"   # one of PARTICLE_PROFILES, for every particle of the block

    @property
    def extent(self):
        """Radius of the sphere about the block centre that holds every particle (read some 80 times
        a frame: einsum, not linalg.norm, which costs 4x as much on 200 particles)."""
        positions = np.asarray(self.positions, dtype=float)
        return float(np.max(np.sqrt(np.einsum("ij,ij->i", positions, positions)) + self.radii))


@dataclass
class BlockSet:
    """Instanced blocks: M instances of a few prototypes. The whole cloud (or several merged)."""

    prototypes: list            # list[Prototype]
    centers: np.ndarray         # (M, 3) world block centres
    scales: np.ndarray          # (M,) world units per local unit
    prototype_ids: np.ndarray   # (M,) int index into prototypes
    density_scales: np.ndarray  # (M,) multiplier on particle densities
    albedo: np.ndarray          # (M, 3)
    anisotropy: np.ndarray      # (M,)

    def __len__(self):
        return len(self.centers)


@dataclass(frozen=True)
class SunLight:
    direction: np.ndarray   # (3,) unit vector the light TRAVELS along (Blender: -Z of the lamp)
    radiance: np.ndarray    # (3,) colour times strength (irradiance, W/m^2 in Blender terms)


@dataclass(frozen=True)
class View:
    """A camera: Blender's view (world -> camera) and projection matrices and the image size."""

    view_matrix: np.ndarray        # (4, 4)
    projection_matrix: np.ndarray  # (4, 4) OpenGL clip space, as calc_matrix_camera returns
    width: int
    height: int

    @property
    def is_perspective(self):
        return abs(self.projection_matrix[3, 3]) < 0.5

    @property
    def camera_position(self):
        return np.linalg.inv(self.view_matrix)[:3, 3]

    @property
    def forward(self):
        """World direction the camera looks along (its -Z axis)."""
        f = -np.linalg.inv(self.view_matrix)[:3, 2]
        return f / np.linalg.norm(f)


@dataclass(frozen=True)
class RenderSettings:
    """Frame-wide quality settings (several clouds in one scene share one set: the maximum)."""

    slices: int = 16
    impostor_resolution: int = 64
    light_resolution: int = 128             # light slice texture size in pixels
    impostor_views: int = 1                 # camera impostor fan per axis (gather_pass.camera_directions)
    self_shadowing: bool = False
    multiple_scattering: bool = False
    object_occlusion: bool = True
    occlusion_mode: str = "DEPTH_IMPOSTOR"
    antialias: int = 1                      # gather samples per pixel axis, box-filtered (1: pixel centres;
                                            # final renders: SceneSettings.final_antialias, docs/accuracy.md "Aliasing")
    gather_mode: str = "VOLUME"             # one of GATHER_MODES (VOLUME ignores self_shadowing)
    scattering_octaves: int = 3             # octaves when multiple_scattering is on (core/octaves.FITTED)
    depth_detail: str = "STANDARD"          # one of DEPTH_DETAILS


def orthonormal_basis(direction):
    """(u, v, d): a right-handed frame whose third axis is ``direction``.

    The one frame every impostor and light map uses, on the CPU and (passed as uniforms) on the GPU.
    """
    d = np.asarray(direction, dtype=float)
    d = d / math.sqrt(float(d @ d))
    # helper x d written out: np.cross on 3-vectors costs about 60 us, and the impostor pass takes
    # one frame per prototype and direction every frame.
    u = np.array([-d[1], d[0], 0.0]) if abs(d[2]) < 0.9 else np.array([d[2], 0.0, -d[0]])
    u /= math.sqrt(float(u @ u))
    v = np.array([d[1] * u[2] - d[2] * u[1], d[2] * u[0] - d[0] * u[2], d[0] * u[1] - d[1] * u[0]])
    return u, v, d


assert set(INVALIDATES) == set(CloudSettings.names()) | set(SceneSettings.names()), \
    "every CloudSettings and SceneSettings field needs its class in INVALIDATES"
assert not set(CloudSettings.names()) & set(SceneSettings.names())
