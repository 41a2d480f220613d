"""Remove Cloud: the active object becomes an ordinary object again."""

import bpy

from .. import api
from ..core.model import CloudError


def active_cloud(context):
    """The active object when it is a cloud, else CloudError saying what to select."""
    obj = context.active_object
    if obj is None:
        raise CloudError("there is no active object: select a cloud object")
    if not obj.impostor_cloud.enabled:
        raise CloudError(f"{obj.name!r} is not a cloud: select a cloud, or make this one with Make Cloud")
    return obj


class IMPOSTOR_CLOUDS_OT_remove_cloud(bpy.types.Operator):
    """Stop rendering the active object as a cloud and reset its cloud settings"""

    bl_idname = "impostor_clouds.remove_cloud"
    bl_label = "Remove Cloud"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        if context.mode != "OBJECT":
            cls.poll_message_set("Switch to Object Mode to remove a cloud")
            return False
        return True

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
