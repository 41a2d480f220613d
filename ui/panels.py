"""The "Clouds" tab of the 3D viewport's sidebar (N panel): source, blocks, shading, quality of
the active cloud; the scene's render settings shared by every cloud; statistics of the last
viewport frame."""

import bpy

from .. import budget, scene_bridge, viewport_draw
from ..core.looks import LOOKS
from ..core.model import CloudError, SceneSettings


class _CloudsPanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Clouds"


def _active_cloud(context):
    obj = context.active_object
    return obj if obj is not None and obj.impostor_cloud.enabled else None


def _warn(layout, text):
    # Long messages are split so the narrow sidebar shows them whole.
    column = layout.column(align=True)
    words = text.split()
    line, lines = [], []
    for word in words:
        if line and len(" ".join(line + [word])) > 40:
            lines.append(" ".join(line))
            line = []
        line.append(word)
    lines.append(" ".join(line))
    for index, part in enumerate(lines):
        column.label(text=part, icon="ERROR" if index == 0 else "BLANK1")


def _has_sun(context):
    try:
        return bool(scene_bridge.frame_lights(context.scene, context.evaluated_depsgraph_get(), for_viewport=True))
    except CloudError:
        return True  # a broken sun is reported by the draw path, not as a missing one


class IMPOSTOR_CLOUDS_PT_source(_CloudsPanel, bpy.types.Panel):
    bl_label = "Source"

    def draw(self, context):
        layout = self.layout
        obj = context.active_object
        if obj is None:
            layout.label(text="Select a closed mesh or a particle emitter", icon="INFO")
            return
        cloud = obj.impostor_cloud
        if not cloud.enabled:
            layout.label(text=obj.name, icon="OBJECT_DATA")
            layout.operator("impostor_clouds.make_cloud", icon="OUTLINER_DATA_VOLUME")
            return
        layout.use_property_split = True
        layout.prop(cloud, "source")
        row = layout.row(align=True)
        row.operator("impostor_clouds.refresh_cloud", icon="FILE_REFRESH")
        row.operator("impostor_clouds.remove_cloud", icon="X")
        layout.operator("impostor_clouds.export_particles", icon="EXPORT")
        for error in (viewport_draw.runtime["errors"].get(obj.name), viewport_draw.runtime["error"]):
            if error:
                _warn(layout, error)
        if not _has_sun(context):
            _warn(layout, "No sun light in the scene: the cloud is lit by nothing. Add a Sun light")
        if obj.name in viewport_draw.runtime["over_budget"]:
            layout.operator("impostor_clouds.build_anyway", icon="ERROR")
        _estimate_rows(layout, context, obj)


def _estimate_rows(layout, context, obj):
    """The active cloud's counts and estimated cost (core/cost.py), before anything is built."""
    try:
        estimate = budget.estimate(context.scene, context.evaluated_depsgraph_get(), [obj], 256, 256,
                                   measure=False)
    except CloudError:
        return   # the settings' own error is shown above
    grid = layout.grid_flow(columns=2, even_columns=True, align=True)
    for name, value in (("Blocks", f"{estimate.blocks:,}"), ("Particles", f"{estimate.particles:,}"),
                        ("Build", _seconds(estimate.build_seconds)), ("Frame (256 px)", _seconds(estimate.frame_seconds))):
        grid.label(text=name)
        grid.label(text=f"~ {value}" if name in ("Build", "Frame (256 px)") else value)


def _seconds(value):
    return f"{value * 1000.0:.0f} ms" if value < 1.0 else f"{value:.1f} s"


class _CloudSettingsPanel(_CloudsPanel):
    """A panel of some settings (the active cloud's; the scene's for a SceneSettings name), shown
    while the active object is a cloud."""

    properties = ()
    # A setting greyed out unless the switch it depends on is in the given state.
    active_when = {"occlusion_mode": ("object_occlusion", True), "slices": ("auto_slices", False),
                   "scattering_octaves": ("multiple_scattering", True)}

    @classmethod
    def poll(cls, context):
        return _active_cloud(context) is not None

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        for name in self.properties:
            row = layout.row()
            if name in self.active_when:
                switch, state = self.active_when[name]
                row.active = getattr(_group(context, switch), switch) == state
            row.prop(_group(context, name), name)


def _group(context, name):
    """The property group holding setting ``name``: the scene's, or the active cloud's."""
    return context.scene.impostor_clouds if name in SceneSettings.names() else context.active_object.impostor_cloud


class IMPOSTOR_CLOUDS_PT_blocks(_CloudSettingsPanel, bpy.types.Panel):
    bl_label = "Blocks"
    properties = ("block_radius", "particles_per_block", "particle_radius", "radius_variation",
                  "distribution", "prototype_count", "rotations_per_prototype", "seed", "swirl_speed")


class IMPOSTOR_CLOUDS_PT_shading(_CloudSettingsPanel, bpy.types.Panel):
    bl_label = "Shading"
    properties = ("density", "density_variation", "albedo", "anisotropy", "particle_profile")

    def draw(self, context):
        _CloudSettingsPanel.draw(self, context)
        _look_rows(self.layout)


def _look_rows(layout):
    """The look presets (core/looks.py), a button each: they set shading and particle settings."""
    layout.label(text="Looks")
    grid = layout.grid_flow(columns=2, even_columns=True, align=True)
    for name, look in LOOKS.items():
        grid.operator("impostor_clouds.apply_look", text=look.label).look = name


class IMPOSTOR_CLOUDS_PT_quality(_CloudSettingsPanel, bpy.types.Panel):
    bl_label = "Quality"
    bl_options = {"DEFAULT_CLOSED"}
    properties = ("impostor_resolution", "impostor_views")


class IMPOSTOR_CLOUDS_PT_scene(_CloudSettingsPanel, bpy.types.Panel):
    """The scene's settings, the same for every cloud of a frame (shown whatever is selected)."""

    bl_label = "Scene (All Clouds)"
    bl_options = {"DEFAULT_CLOSED"}
    properties = ("gather_mode", "depth_detail", "auto_slices", "slices", "light_resolution", "self_shadowing",
                  "multiple_scattering", "scattering_octaves", "object_occlusion", "occlusion_mode",
                  "final_antialias", "world_light")

    @classmethod
    def poll(cls, context):
        return context.scene is not None


# Statistics rows from the last frame's counters: which passes ran or were reused, what was culled.
PASS_ROWS = (("impostor", "Camera Impostors"), ("light_impostor", "Light Impostors"), ("light", "Light Slices"),
             ("scene_depth", "Scene Depth"))
COUNT_ROWS = (("slices", "Slices"), ("gather_blocks", "Blocks Drawn"), ("blocks_culled_frustum", "Outside View"),
              ("blocks_culled_occluded", "Behind Objects"))


def counter_rows(counters):
    """(label, value) rows of the renderer's frame counters for the Statistics panel."""
    rows = [(label, str(counters[name]).title()) for name, label in PASS_ROWS if name in counters]
    rows += [(label, f"{counters[name]:,}") for name, label in COUNT_ROWS if name in counters]
    return rows


class IMPOSTOR_CLOUDS_PT_statistics(_CloudsPanel, bpy.types.Panel):
    bl_label = "Statistics"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        stats = viewport_draw.runtime
        if not stats["clouds"]:
            layout.label(text="No cloud drawn yet (Solid or Material shading)")
            return
        if stats["refining"]:
            layout.label(text="Refining: a coarse or earlier image is shown", icon="SORTTIME")
        grid = layout.grid_flow(columns=2, even_columns=True, align=True)
        rows = [("Clouds", f"{len(stats['clouds'])}"), ("Blocks", f"{stats['blocks']:,}"),
                ("Particles", f"{stats['particles']:,}")]
        rows += [(name.replace("_", " ").title(), f"{ms:.1f} ms") for name, ms in stats["timings"].items()]
        rows += counter_rows(stats["counters"])
        for name, value in rows:
            grid.label(text=name)
            grid.label(text=value)


CLASSES = (
    IMPOSTOR_CLOUDS_PT_source,
    IMPOSTOR_CLOUDS_PT_blocks,
    IMPOSTOR_CLOUDS_PT_shading,
    IMPOSTOR_CLOUDS_PT_quality,
    IMPOSTOR_CLOUDS_PT_scene,
    IMPOSTOR_CLOUDS_PT_statistics,
)
