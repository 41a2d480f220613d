"""Apply Look: give the active cloud one of the look presets (core/looks.py)."""

import bpy
from bpy.props import EnumProperty

from .. import api, viewport_draw
from ..core.looks import LOOKS
from ..core.model import CloudError
from .common import ModePoll, active_cloud

_LOOK_ITEMS = tuple((name, look.label, look.description) for name, look in LOOKS.items())


class IMPOSTOR_CLOUDS_OT_apply_look(ModePoll, bpy.types.Operator):
    """Give the active cloud a look: its density, albedo, anisotropy and particle settings"""

    bl_idname = "impostor_clouds.apply_look"
    bl_label = "Apply Look"
    bl_options = {"REGISTER", "UNDO"}
    poll_message = "Switch to Object Mode to apply a look"

    look: EnumProperty(name="Look", items=_LOOK_ITEMS, default=_LOOK_ITEMS[0][0],
                       description="The look preset to apply")

    @classmethod
    def poll(cls, context):
        if not super().poll(context):
            return False
        obj = context.active_object
        if obj is None or not obj.impostor_cloud.enabled:
            cls.poll_message_set("Select a cloud (Make Cloud first)")
            return False
        return True

    @classmethod
    def description(cls, context, properties):
        return LOOKS[properties.look].description

    def execute(self, context):
        try:
            obj = active_cloud(context)
            changed = api.apply_look(obj, self.look)
        except CloudError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        viewport_draw.tag_viewports(context)
        what = ", ".join(name.replace("_", " ") for name in changed) or "nothing (it has this look already)"
        self.report({"INFO"}, f"{obj.name!r}: {LOOKS[self.look].label} look; changed {what}")
        return {"FINISHED"}


CLASSES = (IMPOSTOR_CLOUDS_OT_apply_look,)
