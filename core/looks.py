"""Look presets: named sets of per-cloud settings that make a cloud look like its name.

Each look is written for the reference cloud of ``CloudSettings``' defaults (block radius 0.5,
200 particles per block) and scaled to the cloud it is applied to (``look_settings``): the
particle radius keeps its ratio to the block radius, and the density keeps the optical depth of a
block (density x block radius x particles per block, as Make Cloud sizes a new cloud), so a look
gives the same image on a small or a large cloud and at every quality preset. A look never sets
the block radius (the fill, and so the cost, stay), the quality settings or a scene setting.

To add a setting to the looks, add one entry to each look's ``settings``.
"""

from dataclasses import dataclass

from .model import CloudError, CloudSettings

_REFERENCE = CloudSettings()
# Settings scaled to the cloud a look is applied to (the rest are copied as they are).
LENGTHS = ("particle_radius",)     # x block_radius / reference block radius
DENSITIES = ("density",)           # x reference (radius x particles) / the cloud's


@dataclass(frozen=True)
class Look:
    label: str
    description: str
    settings: dict     # CloudSettings names -> values for the reference cloud


LOOKS = {
    # Measured side by side with Cycles 4.5 at 160x120 (scripts/look_images.py, docs/images/looks_*.png).
    "CUMULUS": Look(
        "Cumulus", "Dense, bright white lobes with a defined edge (fair-weather cumulus)",
        {"distribution": "GAUSSIAN", "particle_radius": 0.16, "radius_variation": 0.5,
         "density": 0.29, "density_variation": 0.3, "albedo": (0.97, 0.97, 0.97), "anisotropy": 0.2,
         "swirl_speed": 0.0}),
    "FOG_BANK": Look(
        "Fog Bank", "Thin, even, soft-edged haze of large overlapping particles",
        {"distribution": "UNIFORM", "particle_radius": 0.3, "radius_variation": 0.1,
         "density": 0.004, "density_variation": 0.05, "albedo": (0.92, 0.93, 0.95), "anisotropy": 0.1,
         "swirl_speed": 0.0}),
    "SMOKE_PLUME": Look(
        "Smoke Plume", "Dark grey, absorbing, clumpy smoke that turns slowly",
        {"distribution": "CLUMPED", "particle_radius": 0.11, "radius_variation": 0.6,
         "density": 0.22, "density_variation": 0.6, "albedo": (0.45, 0.43, 0.4), "anisotropy": 0.2,
         "swirl_speed": 0.6}),
    "WISPY": Look(
        "Wispy", "Sparse, streaky wisps of small clumped particles (cirrus, steam)",
        {"distribution": "CLUMPED", "particle_radius": 0.1, "radius_variation": 0.8,
         "density": 0.06, "density_variation": 0.8, "albedo": (0.95, 0.95, 0.97), "anisotropy": 0.6,
         "swirl_speed": 0.0}),
}


def look_names():
    return tuple(LOOKS)


def _look(name):
    if name not in LOOKS:
        raise CloudError(f"look is {name!r}: use one of {', '.join(LOOKS)}")
    return LOOKS[name]


def look_settings(name, current):
    """The settings look ``name`` gives a cloud whose settings are ``current`` (a CloudSettings):
    a dict of CloudSettings names, lengths and density scaled to its block radius and particles
    per block. CloudError for an unknown name, naming the looks."""
    values = dict(_look(name).settings)
    size = current.block_radius / _REFERENCE.block_radius
    for key in LENGTHS:
        values[key] = values[key] * size
    amount = size * current.particles_per_block / _REFERENCE.particles_per_block
    for key in DENSITIES:
        values[key] = values[key] / amount
    return values
