"""Refresh Cloud: rebuild the active cloud's blocks (after editing its mesh or particle system),
in steps with a progress bar; Esc cancels and keeps the blocks it had. Build Anyway: draw a cloud
over the particle or time budget."""

import bpy
from bpy.props import BoolProperty

from .. import budget, scene_bridge, viewport_draw
from ..core.model import CloudError
from .common import ModePoll, active_cloud
from .modal_steps import StepJob, invoke_checked, modal_step, run_job


def _make_job(operator, context):
    """The job: a fresh build, put in the cache only at its end (cancelled, the old blocks stay)."""
    obj = active_cloud(context)
    depsgraph = context.evaluated_depsgraph_get()
    if getattr(operator, "allow_large", False):
        budget.confirm(obj)
    elif not budget.confirmed(obj):
        budget.check(context.scene, depsgraph, [obj], settings=obj.impostor_cloud.to_settings().validated(),
                     frame=False)
    result = {}

    def steps():
        yield from scene_bridge.build_steps(obj, depsgraph, fresh=True)
        result["blocks"] = len(scene_bridge.block_set(obj, depsgraph))
        yield 1.0

    job = StepJob(f"Refresh Cloud {obj.name!r}", steps())
    job.result = result
    return job


def _finished(operator, context, job):
    viewport_draw.tag_viewports(context)
    operator.report({"INFO"}, f"{context.active_object.name!r}: {job.result['blocks']} blocks")
    return {"FINISHED"}


class IMPOSTOR_CLOUDS_OT_refresh_cloud(ModePoll, bpy.types.Operator):
    """Rebuild the active cloud's blocks from its current mesh or particles"""

    bl_idname = "impostor_clouds.refresh_cloud"
    bl_label = "Refresh Cloud"
    # Only cached blocks are dropped and rebuilt: nothing in the file changes, nothing to undo.
    bl_options = {"REGISTER"}
    poll_modes = frozenset({"OBJECT", "EDIT_MESH"})
    poll_message = "Switch to Object or Edit Mode to refresh a cloud"

    allow_large: BoolProperty(name="Allow Large", default=False, options={"HIDDEN", "SKIP_SAVE"},
                              description="Build even over the particle or time budget (the preferences)")

    def invoke(self, context, event):
        def check():
            obj = active_cloud(context)
            if not budget.confirmed(obj):
                budget.check(context.scene, context.evaluated_depsgraph_get(), [obj],
                             settings=obj.impostor_cloud.to_settings().validated(), frame=False)

        return invoke_checked(self, context, event, check, "Rebuild a large cloud?")

    def execute(self, context):
        return run_job(self, context, _make_job, _finished)

    def modal(self, context, event):
        return modal_step(self, context, event, _finished)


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
