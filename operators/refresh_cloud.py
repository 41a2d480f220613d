"""Refresh Cloud: rebuild the active cloud's blocks (after editing its mesh or particle system)."""

import bpy

from .. import api, budget, viewport_draw
from ..core.model import CloudError
from .common import ModePoll, active_cloud


class IMPOSTOR_CLOUDS_OT_refresh_cloud(ModePoll, bpy.types.Operator):
    """Rebuild the active cloud's blocks from its current mesh or particles"""

    bl_idname = "impostor_clouds.refresh_cloud"
    bl_label = "Refresh Cloud"
    # Only cached blocks are dropped and rebuilt: nothing in the file changes, nothing to undo.
    bl_options = {"REGISTER"}
    poll_modes = frozenset({"OBJECT", "EDIT_MESH"})
    poll_message = "Switch to Object or Edit Mode to refresh a cloud"

    def execute(self, context):
        try:
            obj = active_cloud(context)
            count = api.refresh_cloud(obj)
        except CloudError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        viewport_draw.tag_viewports(context)
        self.report({"INFO"}, f"{obj.name!r}: {count} blocks")
        return {"FINISHED"}


class IMPOSTOR_CLOUDS_OT_build_anyway(ModePoll, bpy.types.Operator):
    """Build and draw the active cloud with its current settings even though it goes over the particle or time budget (the preferences)"""

    bl_idname = "impostor_clouds.build_anyway"
    bl_label = "Build Anyway"
    bl_options = {"REGISTER"}

    def invoke(self, context, event):
        return context.window_manager.invoke_confirm(self, event)

    def execute(self, context):
        try:
            obj = active_cloud(context)
        except CloudError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        budget.confirm(obj)
        viewport_draw.scene_changed()
        viewport_draw.tag_viewports(context)
        self.report({"INFO"}, f"{obj.name!r}: building over the budget; the viewport refines it in steps")
        return {"FINISHED"}


CLASSES = (IMPOSTOR_CLOUDS_OT_refresh_cloud, IMPOSTOR_CLOUDS_OT_build_anyway)
