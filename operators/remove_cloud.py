"""Remove Cloud: the active object becomes an ordinary object again."""

import bpy

from .. import api
from ..core.model import CloudError
from .common import ModePoll, active_cloud


class IMPOSTOR_CLOUDS_OT_remove_cloud(ModePoll, bpy.types.Operator):
    """Stop rendering the active object as a cloud and reset its cloud settings"""

    bl_idname = "impostor_clouds.remove_cloud"
    bl_label = "Remove Cloud"
    bl_options = {"REGISTER", "UNDO"}
    poll_message = "Switch to Object Mode to remove a cloud"

    def execute(self, context):
        try:
            obj = active_cloud(context)
        except CloudError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        api.remove_cloud(obj)
        self.report({"INFO"}, f"{obj.name!r} is no longer a cloud")
        return {"FINISHED"}


CLASSES = (IMPOSTOR_CLOUDS_OT_remove_cloud,)
