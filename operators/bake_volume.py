"""Bake to Volume: the active cloud's density as OpenVDB files and a Volume object (Cycles, EEVEE)."""

import bpy
from bpy.props import BoolProperty, FloatProperty, StringProperty

from .. import bake_volume
from ..core.model import CloudError
from .common import ModePoll, active_cloud
from .frame_job import FrameJob


def _megabytes(count):
    return f"{count / 1e6:.1f} MB" if count >= 1e5 else f"{count / 1e3:.0f} kB"


class IMPOSTOR_CLOUDS_OT_bake_volume(FrameJob, ModePoll, bpy.types.Operator):
    """Bake the active cloud's particle density into OpenVDB files and a new Volume object with a matching Principled Volume material (for Cycles and EEVEE final renders)"""

    bl_idname = "impostor_clouds.bake_volume"
    bl_label = "Bake to Volume"
    bl_options = {"REGISTER", "UNDO"}
    poll_message = "Switch to Object Mode to bake a cloud"
    job_label = "Bake to Volume"

    directory: StringProperty(
        name="Folder", subtype="DIR_PATH", default="//volumes/",
        description="Folder for the .vdb files (// is the .blend's folder)")
    voxel_size: FloatProperty(
        name="Voxel Size", default=0.0, min=0.0, soft_min=0.001, soft_max=1.0, subtype="DISTANCE", unit="LENGTH",
        precision=4, description="Edge of one voxel in world units (0: a quarter of the particle radius, "
                                 "about 2 % optical-depth error)")
    frame_range: BoolProperty(
        name="Frame Range", default=False,
        description="Bake every frame of the scene's range as a .vdb sequence (off: the current frame only)")

    def _voxel_size(self, obj):
        return self.voxel_size or bake_volume.default_voxel_size(obj)

    def invoke(self, context, event):
        try:
            obj = active_cloud(context)
            self._particles = bake_volume.cloud_particles(obj)
        except CloudError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        return context.window_manager.invoke_props_dialog(self, width=360)

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "directory")
        layout.prop(self, "voxel_size")
        layout.prop(self, "frame_range")
        particles = getattr(self, "_particles", None)
        obj = context.active_object
        if particles is None or obj is None:
            return
        try:
            cost = bake_volume.bake_estimate(particles, self._voxel_size(obj))
        except CloudError as error:
            layout.label(text=str(error), icon="ERROR")
            return
        frames = context.scene.frame_end - context.scene.frame_start + 1 if self.frame_range else 1
        shape = " x ".join(map(str, cost["shape"]))
        layout.label(text=f"{shape} = {cost['voxels']:,} voxels per frame", icon="INFO")
        layout.label(text=f"up to {_megabytes(cost['file_bytes'] * frames)} on disk ({frames} frame(s))",
                     icon="FILE")

    def execute(self, context):
        return self.run_job(context)

    def job_start(self, context):
        self._cloud = active_cloud(context)
        self._folder = bpy.path.abspath(self.directory)
        self._size = self._voxel_size(self._cloud)
        bake_volume.check_size(self._cloud, self._size)
        bake_volume.check_folder(self._folder)
        scene = context.scene
        self._previous_frame = scene.frame_current
        self._integrals = {}
        return range(scene.frame_start, scene.frame_end + 1) if self.frame_range else [scene.frame_current]

    def job_frame(self, context, frame):
        self._integrals[frame] = bake_volume.bake_current_frame(context.scene, self._cloud, frame, self._folder,
                                                                self._size)

    def job_end(self, context, done, cancelled):
        context.scene.frame_set(self._previous_frame)
        if not done:
            return "nothing baked"
        obj = bake_volume.volume_object(self._cloud, bake_volume.frame_path(self._folder, self._cloud.name, done[0]),
                                        done)
        return (f"baked {len(done)} frame(s) of {self._cloud.name!r} into {obj.name!r} ({self._folder}); "
                "turn the cloud off in renders to render the volume alone")


CLASSES = (IMPOSTOR_CLOUDS_OT_bake_volume,)
