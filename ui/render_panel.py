"""The "Render" panel of the Clouds sidebar tab: render a still or the animation with the
clouds, bake the active cloud to a Volume, and how far the last frame job got."""

import bpy

from ..operators import frame_job


class IMPOSTOR_CLOUDS_PT_render(bpy.types.Panel):
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Clouds"
    bl_label = "Render"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        settings = getattr(context.scene, "impostor_clouds", None)
        if settings is not None and "native_renders" in settings.bl_rna.properties:
            layout.prop(settings, "native_renders")
            layout.prop(settings, "native_shadows")
        column = layout.column(align=True)
        column.operator("impostor_clouds.render_image", icon="RENDER_STILL")
        column.operator("impostor_clouds.render_animation", icon="RENDER_ANIMATION")
        obj = context.active_object
        if obj is not None and obj.impostor_cloud.enabled:
            layout.operator("impostor_clouds.bake_volume", icon="VOLUME_DATA")
        line = frame_job.status_line()
        if line:
            layout.label(text=line, icon="CANCEL" if frame_job.status["state"] in ("cancelled", "failed") else "INFO")


CLASSES = (IMPOSTOR_CLOUDS_PT_render,)
