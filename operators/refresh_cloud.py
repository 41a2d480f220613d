"""Refresh Cloud: rebuild the active cloud's blocks (after editing its mesh or particle system)."""

import bpy

from .. import handlers, scene_bridge
from ..core.model import CloudError
from .remove_cloud import active_cloud


class IMPOSTOR_CLOUDS_OT_refresh_cloud(bpy.types.Operator):
    """Rebuild the active cloud's blocks from its current mesh or particles"""

    bl_idname = "impostor_clouds.refresh_cloud"
    bl_label = "Refresh Cloud"
    # Only cached blocks are dropped and rebuilt: nothing in the file changes, nothing to undo.
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        if context.mode not in {"OBJECT", "EDIT_MESH"}:
            cls.poll_message_set("Switch to Object or Edit Mode to refresh a cloud")
            return False
        return True

    def execute(self, context):
        try:
            obj = active_cloud(context)
            scene_bridge.invalidate(obj, scene_bridge.BLOCKS)
            blocks = scene_bridge.block_set(obj, context.evaluated_depsgraph_get())
        except CloudError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        handlers.tag_viewports()
        self.report({"INFO"}, f"{obj.name!r}: {len(blocks)} blocks")
        return {"FINISHED"}


CLASSES = (IMPOSTOR_CLOUDS_OT_refresh_cloud,)
