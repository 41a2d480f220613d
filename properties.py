"""The cloud settings stored in the .blend: one PropertyGroup per object, one per scene.

``IMPOSTOR_CLOUDS_PG_cloud`` mirrors ``CloudSettings`` field by field (same names), plus
``enabled`` and ``source``; ``IMPOSTOR_CLOUDS_PG_scene`` mirrors ``SceneSettings`` (what every
cloud of a frame shares). Changing a property tells ``scene_bridge`` what it invalidates
(its class in ``core.model.INVALIDATES``) and redraws the 3D viewports.
"""

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, FloatVectorProperty, IntProperty, PointerProperty

from . import scene_bridge, viewport_draw
from .core.model import (DEPTH_DETAILS, DISTRIBUTIONS, GATHER_MODES, INVALIDATES, MAX_LIGHT_SLICES, MIN_LIGHT_SLICES,
                         OCCLUSION_MODES, PARTICLE_PROFILES, CloudError, CloudSettings, SceneSettings)


_DEFAULTS = CloudSettings()
_SCENE_DEFAULTS = SceneSettings()

SOURCES = (
    ("VOLUME", "Mesh Volume", "Fill the inside of the object's closed mesh with blocks"),
    ("PARTICLES", "Particles", "One block per alive particle of the object's first particle system"),
)

_DISTRIBUTION_ITEMS = (
    ("UNIFORM", "Uniform", "Particles spread evenly through the block's ball"),
    ("GAUSSIAN", "Gaussian", "Particles denser towards the block centre"),
    ("CLUMPED", "Clumped", "Particles gathered in a few clumps inside the block"),
)
_OCCLUSION_ITEMS = (
    ("DEPTH_IMPOSTOR", "Depth Impostor",
     "Clip each block's depth interval against the scene depth (objects inside the cloud, no clipping seams)"),
    ("BILLBOARD", "Billboard", "Hide a whole block behind the nearest surface (classic billboards, shows seams)"),
)
assert tuple(item[0] for item in _DISTRIBUTION_ITEMS) == DISTRIBUTIONS
_GATHER_ITEMS = (
    ("VOLUME", "Volume", "Integrate the summed particle density in camera-depth slices, independent of "
                         "block order (the medium Cycles renders)"),
    ("PAPER", "Paper", "Composite whole blocks back to front, as the paper does (for comparison)"),
)
assert tuple(item[0] for item in _OCCLUSION_ITEMS) == OCCLUSION_MODES
_PROFILE_ITEMS = (
    ("CONSTANT", "Constant", "Each particle a sphere of constant density (the paper's; hard edges)"),
    ("SMOOTH", "Smooth", "Each particle's density falls smoothly to zero at its edge (1 - d^2/r^2, the same mass)"),
)
assert tuple(item[0] for item in _PROFILE_ITEMS) == PARTICLE_PROFILES
assert tuple(item[0] for item in _GATHER_ITEMS) == GATHER_MODES
_DEPTH_DETAIL_ITEMS = (
    ("STANDARD", "Standard", "8 depth knots a block texel and 32 camera-depth slices"),
    ("FINE", "Fine", "16 depth knots a block texel and 40 camera-depth slices: about 8 to 19 % closer to "
                     "the true medium on the benchmark clouds, for about 1.5 times the frame time"),
)
assert tuple(item[0] for item in _DEPTH_DETAIL_ITEMS) == tuple(DEPTH_DETAILS)


def _rebuild_blocks(self, context):
    scene_bridge.invalidate(self.id_data, scene_bridge.BLOCKS)
    viewport_draw.tag_viewports(context)


def _invalidates(name):
    """The update callback of setting ``name``: invalidate only its class in INVALIDATES."""
    what = INVALIDATES[name]

    def update(self, context):
        scene_bridge.invalidate(self.id_data, what)
        viewport_draw.tag_viewports(context)
    return update


class IMPOSTOR_CLOUDS_PG_cloud(bpy.types.PropertyGroup):
    """Per-object cloud settings; the names after ``source`` are exactly ``CloudSettings``'s."""

    enabled: BoolProperty(
        name="Cloud", default=False, update=_rebuild_blocks,
        description="Render this object as an impostor cloud")
    source: EnumProperty(
        name="Source", items=SOURCES, default="VOLUME", update=_rebuild_blocks,
        description="Where the blocks come from (Make Cloud picks Particles when the object has a particle system)")

    # Each update callback invalidates what core.model.INVALIDATES says of its setting.
    particles_per_block: IntProperty(
        name="Particles per Block", default=_DEFAULTS.particles_per_block, min=1, max=10000,
        soft_min=1, soft_max=1000, update=_invalidates("particles_per_block"),
        description="Particles in each prototype block (the paper's b)")
    block_radius: FloatProperty(
        name="Block Radius", default=_DEFAULTS.block_radius, min=1e-4, max=1e4, soft_min=0.01, soft_max=10.0,
        subtype="DISTANCE", unit="LENGTH", precision=3, update=_invalidates("block_radius"),
        description="World radius of one block; also the spacing of the blocks filling a mesh volume")
    prototype_count: IntProperty(
        name="Prototypes", default=_DEFAULTS.prototype_count, min=1, max=64, soft_max=16,
        update=_invalidates("prototype_count"), description="Distinct prototype blocks (each drawn from its own seed)")
    rotations_per_prototype: IntProperty(
        name="Rotations", default=_DEFAULTS.rotations_per_prototype, min=1, max=64, soft_max=16,
        update=_invalidates("rotations_per_prototype"),
        description="Randomly rotated copies of each prototype (more variety, one impostor per copy)")
    seed: IntProperty(
        name="Seed", default=_DEFAULTS.seed, min=0, max=2**31 - 1, update=_invalidates("seed"),
        description="Random seed of the prototypes, their rotations and the block placement")
    distribution: EnumProperty(
        name="Distribution", items=_DISTRIBUTION_ITEMS, default=_DEFAULTS.distribution,
        update=_invalidates("distribution"),
        description="How particles are spread inside a block")
    particle_radius: FloatProperty(
        name="Particle Radius", default=_DEFAULTS.particle_radius, min=1e-5, max=1e4, soft_min=0.001,
        soft_max=5.0, subtype="DISTANCE", unit="LENGTH", precision=3, update=_invalidates("particle_radius"),
        description="World radius of one particle")
    radius_variation: FloatProperty(
        name="Radius Variation", default=_DEFAULTS.radius_variation, min=0.0, max=1.0, subtype="FACTOR",
        update=_invalidates("radius_variation"), description="Relative spread of the particle radii")
    density: FloatProperty(
        name="Density", default=_DEFAULTS.density, min=0.0, max=1e6, soft_max=50.0, precision=3,
        update=_invalidates("density"), description="Extinction coefficient of a particle, per world unit of length")
    density_variation: FloatProperty(
        name="Density Variation", default=_DEFAULTS.density_variation, min=0.0, max=1.0, subtype="FACTOR",
        update=_invalidates("density_variation"), description="Relative spread of the particle densities")
    albedo: FloatVectorProperty(
        name="Albedo", default=_DEFAULTS.albedo, size=3, min=0.0, max=1.0, subtype="COLOR",
        update=_invalidates("albedo"), description="Fraction of the extinguished light that is scattered, per channel")
    anisotropy: FloatProperty(
        name="Anisotropy", default=_DEFAULTS.anisotropy, min=-0.999, max=0.999, soft_min=-0.9, soft_max=0.9,
        update=_invalidates("anisotropy"),
        description="Henyey-Greenstein g: above 0 scatters forward (bright looking towards the sun)")
    particle_profile: EnumProperty(
        name="Particle Profile", items=_PROFILE_ITEMS, default=_DEFAULTS.particle_profile,
        update=_invalidates("particle_profile"),
        description="How density falls off inside a particle; Density is the particle's mean either way")
    swirl_speed: FloatProperty(
        name="Swirl Speed", default=_DEFAULTS.swirl_speed, soft_min=-6.283, soft_max=6.283, subtype="ANGLE",
        update=_invalidates("swirl_speed"),
        description="Turn of the cloud about its object's local Z axis, per second of scene time")

    impostor_resolution: IntProperty(
        name="Impostor Resolution", default=_DEFAULTS.impostor_resolution, min=8, max=1024, soft_min=16,
        soft_max=256, subtype="PIXEL", update=_invalidates("impostor_resolution"),
        description="Size in pixels of each block's depth impostor")
    impostor_views: IntProperty(
        name="Impostor Views", default=_DEFAULTS.impostor_views, min=1, max=4, update=_invalidates("impostor_views"),
        description="Camera impostor directions per axis: 1 renders each prototype once for the whole "
                    "view (the paper); 2 or 3 a fan of 4 or 9, each block taking the nearest, which removes "
                    "most of the parallax error of a wide perspective view")

    def to_settings(self):
        """These settings as a ``CloudSettings`` (not validated)."""
        values = {name: getattr(self, name) for name in CloudSettings.names()}
        values["albedo"] = tuple(values["albedo"])
        return CloudSettings(**values)


class IMPOSTOR_CLOUDS_PG_scene(bpy.types.PropertyGroup):
    """Frame-wide settings shared by every cloud of the scene; the names are exactly
    ``SceneSettings``'s (``render_settings`` in scene_bridge also passes on any other name that is
    a ``RenderSettings`` field)."""

    light_resolution: IntProperty(
        name="Light Map Resolution", default=_SCENE_DEFAULTS.light_resolution, min=8, max=1024, soft_min=32,
        soft_max=1024, subtype="PIXEL", update=_invalidates("light_resolution"),
        description="Size in pixels of the light slice maps (one set per sun)")
    auto_slices: BoolProperty(
        name="Automatic Slices", default=_SCENE_DEFAULTS.auto_slices, update=_invalidates("auto_slices"),
        description="Choose the light slice count from the clouds' optical thickness along each light "
                    "(about 2 % error); off: use Light Slices")
    slices: IntProperty(
        name="Light Slices", default=_SCENE_DEFAULTS.slices, min=MIN_LIGHT_SLICES, max=MAX_LIGHT_SLICES, soft_max=32,
        update=_invalidates("slices"),
        description="Depth slices of the light attenuation map (more: finer shadows, slower)")
    self_shadowing: BoolProperty(
        name="Self-Shadowing", default=_SCENE_DEFAULTS.self_shadowing, update=_invalidates("self_shadowing"),
        description="Each particle shadows its own far side. Off by default: a block's light slices already shadow it")
    multiple_scattering: BoolProperty(
        name="Multiple Scattering", default=_SCENE_DEFAULTS.multiple_scattering,
        update=_invalidates("multiple_scattering"),
        description="Add the light scattered more than once, as octaves of the single scattering with less "
                    "extinction, energy and anisotropy (fitted against Cycles with 16 volume bounces)")
    object_occlusion: BoolProperty(
        name="Object Occlusion", default=_SCENE_DEFAULTS.object_occlusion, update=_invalidates("object_occlusion"),
        description="Opaque scene objects hide the parts of the cloud behind them")
    occlusion_mode: EnumProperty(
        name="Occlusion", items=_OCCLUSION_ITEMS, default=_SCENE_DEFAULTS.occlusion_mode,
        update=_invalidates("occlusion_mode"),
        description="How opaque objects inside the cloud cut it")
    gather_mode: EnumProperty(
        name="Gather", items=_GATHER_ITEMS, default=_SCENE_DEFAULTS.gather_mode, update=_invalidates("gather_mode"),
        description="How the blocks are gathered into the image")
    depth_detail: EnumProperty(
        name="Depth Detail", items=_DEPTH_DETAIL_ITEMS, default=_SCENE_DEFAULTS.depth_detail,
        update=_invalidates("depth_detail"),
        description="How finely each block's density is followed along the view and the light")
    final_antialias: IntProperty(
        name="Final Anti-Aliasing", default=_SCENE_DEFAULTS.final_antialias, min=1, max=8, soft_max=4,
        update=_invalidates("final_antialias"),
        description="Samples per pixel axis of final renders (Render Cloud Image, animations, native renders), "
                    "averaged over the pixel as Cycles does; the viewport accumulates jittered frames instead")
    world_light: BoolProperty(
        name="World Light", default=_SCENE_DEFAULTS.world_light, update=_invalidates("world_light"),
        description="The world's uniform colour (Background colour x strength) lights the clouds as sky light "
                    "from above and below; no effect with a black world")
    scattering_octaves: IntProperty(
        name="Scattering Octaves", default=_SCENE_DEFAULTS.scattering_octaves, min=1, max=4,
        update=_invalidates("scattering_octaves"),
        description="Octaves of multiple scattering when it is on: more is brighter and softer inside dense "
                    "clouds (1 is single scattering); each costs one more exponential per light lookup")

    native_renders: BoolProperty(
        name="Clouds in Blender's Renders", default=True,
        description="Composite the clouds into Blender's own renders run in background mode "
                    "(blender -b file -a / -f N, render farms) and into F12's image; off: Blender's "
                    "render alone")
    native_shadows: BoolProperty(
        name="Shadows in Blender's Renders", default=True,
        description="In background renders with Cycles or EEVEE, a temporary shadow-only Volume object per "
                    "cloud (its density baked each frame) casts the clouds' shadows on the scene; it is "
                    "removed when the render ends")

    def to_settings(self):
        """These settings as a ``SceneSettings`` (not validated). A whole number stored outside its
        property's range (a file saved when the range was wider: Light Slices went from 1 to 8)
        reads as Blender would set it, clamped."""
        values = {name: getattr(self, name) for name in SceneSettings.names()}
        for name, value in values.items():
            rna = self.bl_rna.properties[name]
            if rna.type == "INT":
                values[name] = min(max(value, rna.hard_min), rna.hard_max)
        return SceneSettings(**values)


CLASSES = (IMPOSTOR_CLOUDS_PG_cloud, IMPOSTOR_CLOUDS_PG_scene)


def register_properties():
    """Attach the property groups (their classes must be registered first)."""
    bpy.types.Object.impostor_cloud = PointerProperty(type=IMPOSTOR_CLOUDS_PG_cloud)
    bpy.types.Scene.impostor_clouds = PointerProperty(type=IMPOSTOR_CLOUDS_PG_scene)


def unregister_properties():
    del bpy.types.Scene.impostor_clouds
    del bpy.types.Object.impostor_cloud


def settings_from_object(obj):
    """The object's cloud settings as a ``CloudSettings`` (not validated)."""
    return obj.impostor_cloud.to_settings()


def apply_settings(obj, **settings):
    """Set some of the object's cloud settings by their ``CloudSettings`` names.

    The new whole set is validated first; an unknown name (a scene setting named as such), a
    bad value or one outside the property's range raises CloudError and changes nothing.
    Returns the new CloudSettings.
    """
    return _apply(obj.impostor_cloud, settings_from_object(obj), settings)


def apply_scene_settings(scene, **settings):
    """Set some of the scene's frame-wide settings by their ``SceneSettings`` names, like
    ``apply_settings``. Returns the new SceneSettings."""
    return _apply(scene.impostor_clouds, scene.impostor_clouds.to_settings(), settings)


def _apply(group, current, settings):
    """Validate ``current`` with ``settings`` and the property ranges of ``group``, then set them."""
    new = current.with_changes(**settings).validated()
    rna = type(group).bl_rna.properties
    for name in settings:
        value = getattr(new, name)
        prop = rna[name]
        if prop.type in {"INT", "FLOAT"}:
            values = value if prop.type == "FLOAT" and prop.array_length else (value,)
            if any(not (prop.hard_min <= v <= prop.hard_max) for v in values):
                raise CloudError(f"{name} is {value}: this add-on accepts {prop.hard_min:g} to {prop.hard_max:g}")
    for name in settings:
        setattr(group, name, getattr(new, name))
    return new
