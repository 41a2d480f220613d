"""The add-on's preferences: the quality Make Cloud starts a new cloud with, how many 3D
views keep their rendered impostors on the GPU, and the budgets of large clouds (budget.py)."""

import bpy
from bpy.props import EnumProperty, FloatProperty, IntProperty

# The add-on's own module name (``impostor_clouds`` in tests, ``bl_ext.<repo>.impostor_clouds``
# installed): Blender finds AddonPreferences by it.
ADDON_PACKAGE = __package__.rpartition(".")[0]

# Quality presets as CloudSettings fields: what a new cloud starts with. Only per-cloud fields:
# the light slices are the scene's (one set for every cloud, automatic by default), so a preset
# never changes the other clouds of the scene. Each description says exactly what it sets.
QUALITY_PRESETS = {
    "DRAFT": {"particles_per_block": 100, "impostor_resolution": 32},
    "BALANCED": {"particles_per_block": 200, "impostor_resolution": 64},
    "HIGH": {"particles_per_block": 400, "impostor_resolution": 128},
}
_SLICES_NOTE = "; light slices: the scene's (automatic unless set in the Scene panel)"
_QUALITY_ITEMS = (
    ("DRAFT", "Draft", "100 particles per block, 32 px impostors: fast on any GPU" + _SLICES_NOTE),
    ("BALANCED", "Balanced", "200 particles per block, 64 px impostors" + _SLICES_NOTE),
    ("HIGH", "High", "400 particles per block, 128 px impostors: for final frames" + _SLICES_NOTE),
)
assert tuple(item[0] for item in _QUALITY_ITEMS) == tuple(QUALITY_PRESETS)

DEFAULT_IMPOSTOR_CACHE = 4
# Budgets (budget.py): above these a change asks first; the viewport's draw stays within the frame budget.
DEFAULT_PARTICLE_BUDGET = 2_000_000
DEFAULT_TIME_BUDGET = 2.0      # seconds of a build plus one frame
DEFAULT_FRAME_BUDGET = 0.1     # seconds one viewport draw may block (the 100 ms)


class IMPOSTOR_CLOUDS_AP_preferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_PACKAGE

    quality: EnumProperty(
        name="Quality", items=_QUALITY_ITEMS, default="BALANCED",
        description="Quality a new cloud starts with (Make Cloud); each cloud can change it afterwards")
    impostor_cache_size: IntProperty(
        name="Impostor Cache (Views)", default=DEFAULT_IMPOSTOR_CACHE, min=1, max=16,
        description="3D views that keep their own impostors, light slices and last cloud image on the GPU; "
                    "a view beyond this many renders them again when it is next drawn")

    particle_budget: IntProperty(
        name="Particle Budget", default=DEFAULT_PARTICLE_BUDGET, min=1000, soft_max=50_000_000,
        description="A cloud with more particles than this is not built until you confirm it (Build Anyway); "
                    "scripts pass allow_large=True")
    time_budget: FloatProperty(
        name="Time Budget", default=DEFAULT_TIME_BUDGET, min=0.05, soft_max=600.0, subtype="TIME_ABSOLUTE",
        unit="TIME_ABSOLUTE", description="A cloud whose estimated build plus one frame takes longer than this "
                                          "is not built until you confirm it (Build Anyway)")
    frame_budget: FloatProperty(
        name="Viewport Frame Budget", default=DEFAULT_FRAME_BUDGET, min=0.01, max=5.0, subtype="TIME_ABSOLUTE",
        unit="TIME_ABSOLUTE", description="Longest a viewport redraw may work on the clouds; longer work is "
                                          "done in steps, a coarse image first, then refined")

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "quality")
        layout.prop(self, "impostor_cache_size")
        column = layout.column(heading="Budgets")
        column.prop(self, "particle_budget")
        column.prop(self, "time_budget")
        column.prop(self, "frame_budget")


def addon_preferences(context=None):
    """The add-on's preferences, or None where it is not enabled as an add-on (imported by a script)."""
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences if addon is not None else None


def quality_settings(context=None):
    """The CloudSettings fields of the preferred quality preset (BALANCED without preferences)."""
    preferences = addon_preferences(context)
    return dict(QUALITY_PRESETS[preferences.quality if preferences is not None else "BALANCED"])


def impostor_cache_size(context=None):
    preferences = addon_preferences(context)
    return preferences.impostor_cache_size if preferences is not None else DEFAULT_IMPOSTOR_CACHE


def budgets(context=None):
    """(particle budget, time budget in seconds, viewport frame budget in seconds)."""
    preferences = addon_preferences(context)
    if preferences is None:
        return DEFAULT_PARTICLE_BUDGET, DEFAULT_TIME_BUDGET, DEFAULT_FRAME_BUDGET
    return preferences.particle_budget, preferences.time_budget, preferences.frame_budget


CLASSES = (IMPOSTOR_CLOUDS_AP_preferences,)
