"""What the benchmark renders: the clouds, the camera, the sun, and the quick and full experiment lists.

Clouds are balls of blocks (``cloud_blocks``): N particles in M = N / b blocks, block centres
uniform in a ball, the block radius chosen so M blocks fill the same ball, so one cloud of N
particles can be cut into any number of blocks (the paper's Figure 5 experiment) with the same
particle radius and density. Each configuration gets its own ground truth.
"""

from dataclasses import dataclass, field, replace

import numpy as np

from ..core.model import CloudSettings, RenderSettings, SunLight
from ..core.particles import blocks_from_centers, make_prototypes

CLOUD_RADIUS = 1.5
BLOCK_FILL = 1.25        # block radius / (cloud radius * M^(-1/3)): neighbouring blocks overlap


@dataclass(frozen=True)
class CloudCase:
    """One cloud: N particles in ``blocks`` blocks, and its optics."""

    name: str
    particles: int = 2000
    blocks: int = 20
    density: float = 1.0
    anisotropy: float = 0.0
    albedo: tuple = (0.9, 0.9, 0.9)
    particle_radius: float = 0.12
    distribution: str = "UNIFORM"
    seed: int = 0
    cloud_radius: float = CLOUD_RADIUS

    def with_blocks(self, blocks, name=None):
        return replace(self, blocks=int(blocks), name=name or f"{self.name}_M{blocks}")


@dataclass(frozen=True)
class Shot:
    """The camera and sun of one image."""

    width: int = 128
    height: int = 128
    location: tuple = (4.2, -5.6, 1.4)
    target: tuple = (0.0, 0.0, 0.0)
    lens: float = 50.0
    sun_direction: tuple = (-0.45, 0.55, -0.70)   # the light travels along this
    sun_strength: float = 3.0

    def sized(self, width, height=None):
        return replace(self, width=int(width), height=int(height or width))

    def camera_spec(self):
        return {"location": list(self.location), "target": list(self.target), "lens": self.lens,
                "sensor": 36.0, "clip_start": 0.1, "clip_end": 100.0,
                "width": self.width, "height": self.height}

    def lights(self):
        d = np.asarray(self.sun_direction, dtype=float)
        d = d / np.linalg.norm(d)
        return [SunLight(direction=d, radiance=np.full(3, float(self.sun_strength)))]

    def light_specs(self):
        d = np.asarray(self.sun_direction, dtype=float)
        return [{"direction": list(d / np.linalg.norm(d)), "strength": self.sun_strength, "color": [1.0, 1.0, 1.0]}]


def turned(shot, moving, degrees):
    """``shot`` with the camera orbited (``moving`` "camera") or the sun turned ("light") by
    ``degrees`` about the world z axis through the target."""
    turn = np.radians(float(degrees))
    rotation = np.array([[np.cos(turn), -np.sin(turn), 0.0], [np.sin(turn), np.cos(turn), 0.0], [0.0, 0.0, 1.0]])
    if moving == "camera":
        offset = np.subtract(shot.location, shot.target)
        return replace(shot, location=tuple(np.add(shot.target, rotation @ offset)))
    return replace(shot, sun_direction=tuple(rotation @ np.asarray(shot.sun_direction, dtype=float)))


def backlit(shot, degrees=35.0):
    """``shot`` with the camera moved to look nearly into the sun (``degrees`` off it), where a
    forward-scattering phase function matters most."""
    d = np.asarray(shot.sun_direction, dtype=float)
    d /= np.linalg.norm(d)
    # Camera on the far side from the sun: the ray direction is -d turned by ``degrees``.
    side = np.cross(d, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    angle = np.radians(degrees)
    ray = -d * np.cos(angle) + side * np.sin(angle)
    distance = np.linalg.norm(np.asarray(shot.location) - np.asarray(shot.target))
    return replace(shot, location=tuple(np.asarray(shot.target) - ray * distance))


def cloud_settings(case):
    """The CloudSettings of ``case`` (b = N / M particles per block)."""
    if case.particles % case.blocks:
        raise ValueError(f"{case.name}: {case.particles} particles do not split into {case.blocks} blocks")
    prototypes = min(4, case.blocks)
    return CloudSettings(
        particles_per_block=case.particles // case.blocks,
        block_radius=block_radius(case),
        prototype_count=prototypes,
        rotations_per_prototype=max(1, min(4, case.blocks // prototypes)),
        seed=case.seed,
        distribution=case.distribution,
        particle_radius=case.particle_radius,
        radius_variation=0.3,
        density=case.density,
        density_variation=0.3,
        albedo=tuple(case.albedo),
        anisotropy=case.anisotropy,
    ).validated()


def block_radius(case):
    if case.blocks == 1:
        return case.cloud_radius
    return min(case.cloud_radius, BLOCK_FILL * case.cloud_radius * case.blocks ** (-1.0 / 3.0))


def cloud_blocks(case):
    """The BlockSet of ``case``: M block centres uniform in the ball that keeps every block inside
    the cloud radius (one block sits at the centre)."""
    settings = cloud_settings(case)
    radius = block_radius(case)
    rng = np.random.default_rng(np.random.SeedSequence([case.seed, 7, case.blocks]))
    if case.blocks == 1:
        centers = np.zeros((1, 3))
    else:
        direction = rng.standard_normal((case.blocks, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        centers = direction * (case.cloud_radius - radius) * rng.random((case.blocks, 1)) ** (1.0 / 3.0)
    return blocks_from_centers(settings, make_prototypes(settings), centers)


@dataclass(frozen=True)
class Plan:
    """One benchmark run."""

    name: str
    validation_cases: tuple           # clouds where the references are checked against Cycles
    validation_shot: Shot
    voxel_sizes: tuple                # voxelisation error study
    voxel_size: float                 # the grid Cycles renders
    cycles_samples: int               # the reference
    cycles_low_samples: int           # the cheap contender
    contender_case: CloudCase
    contender_shot: Shot
    block_counts: tuple               # Figure 5
    fig5_case: CloudCase
    fig5_shot: Shot
    frames: int = 5                   # warm frames timed per configuration
    fig5_rounds: int = 3              # interleaved rounds of ``frames`` frames in the Figure 5 sweep
    eevee_frames: int = 2
    slices: tuple = (8, 16, 32)
    impostor_resolutions: tuple = (16, 32, 64, 128, 256)
    image_sizes: tuple = (128, 256, 512, 1024)
    growth: tuple = ()                # (blocks, particles per block) pairs for N growth
    headline_size: int = 512
    flat_growth_limit: int = 40000    # largest N the flat method is timed at in the growth sweep
    render: RenderSettings = field(default_factory=RenderSettings)
    eevee: bool = True
    multi_bounces: int = 0            # Cycles volume bounces of the multiple-scattering truth (0: not run)
    contender_self_shadowing: tuple = (True, False)   # the contender sweep's self-shadowing settings


SPARSE = CloudCase("sparse", particles=2000, blocks=20, density=0.5)
DENSE = CloudCase("dense", particles=2000, blocks=20, density=4.0)
FORWARD = CloudCase("forward_g0.8", particles=2000, blocks=20, density=1.0, anisotropy=0.8)
FIG5 = CloudCase("fig5", particles=8000, blocks=40, density=1.0, particle_radius=0.1)

QUICK = Plan(
    name="quick",
    validation_cases=(SPARSE, DENSE, FORWARD),
    validation_shot=Shot(64, 64),
    voxel_sizes=(0.04, 0.02, 0.01),
    voxel_size=0.01,
    cycles_samples=256,
    cycles_low_samples=16,
    contender_case=FIG5,
    contender_shot=Shot(128, 128),
    block_counts=(1, 10, 40, 200, 1000, 8000),
    fig5_case=FIG5,
    fig5_shot=Shot(128, 128),
    frames=5,
    eevee_frames=2,
    slices=(8, 16, 32),
    impostor_resolutions=(16, 64, 128),
    image_sizes=(128, 256),
    growth=((40, 200), (200, 200)),
    headline_size=256,
    # Toward 10 minutes: one Figure 5 round, the contenders at the default self-shadowing only
    # (the validation clouds compare it on and off).
    fig5_rounds=1,
    contender_self_shadowing=(False,),
)

FULL = replace(
    QUICK,
    name="full",
    validation_shot=Shot(96, 96),
    cycles_samples=512,
    headline_size=512,
    fig5_rounds=3,
    contender_shot=Shot(256, 256),
    block_counts=(1, 5, 10, 20, 40, 100, 200, 400, 1000, 8000),
    fig5_shot=Shot(256, 256),
    impostor_resolutions=(16, 32, 64, 128, 256),
    image_sizes=(128, 256, 512, 1024),
    growth=((40, 200), (200, 200), (1000, 200), (2000, 500), (5000, 200)),
    eevee_frames=3,
    flat_growth_limit=200000,
    multi_bounces=16,
    contender_self_shadowing=(True, False),
)

# For the tests: every section, in seconds (tiny images, few particles, Cycles at 4 samples, no EEVEE).
_TINY_CLOUD = CloudCase("tiny", particles=200, blocks=4, density=1.0, particle_radius=0.25)
TINY = replace(
    QUICK,
    name="tiny",
    validation_cases=(_TINY_CLOUD,),
    validation_shot=Shot(32, 32),
    voxel_sizes=(0.08,),
    voxel_size=0.08,
    cycles_samples=4,
    cycles_low_samples=2,
    contender_case=_TINY_CLOUD,
    contender_shot=Shot(32, 32),
    block_counts=(1, 4),
    fig5_case=_TINY_CLOUD,
    fig5_shot=Shot(32, 32),
    frames=2,
    fig5_rounds=2,
    eevee_frames=1,
    slices=(8,),
    impostor_resolutions=(16,),
    image_sizes=(32,),
    growth=((4, 50), (8, 50)),
    headline_size=40,
    eevee=False,
    multi_bounces=2,
)

PLANS = {"quick": QUICK, "full": FULL, "tiny": TINY}
