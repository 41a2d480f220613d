"""Render Animation: every frame's clouds over the scene's own render, written to image files.

``render_frames`` is the frame loop the operator and ``scripts/render_animation.py`` share.
Frame f is written as ``frame_NNNN.png`` and/or ``frame_NNNN.exr`` (see ``compositing``), each
file atomically, so an interrupted run can be resumed with ``skip_existing``.
"""

import os
import time

import bpy
from bpy.props import BoolProperty, EnumProperty, StringProperty

from .. import api, budget, compositing, scene_bridge
from ..core.model import CloudError
from .common import CameraPoll
from .frame_job import FrameJob

FORMATS = {"PNG": ("png",), "EXR": ("exr",), "BOTH": ("png", "exr")}


def frame_paths(output_dir, frame, extensions):
    """{extension: path} of one frame's files."""
    return {extension: os.path.join(output_dir, f"frame_{frame:04d}.{extension}") for extension in extensions}


def render_one_frame(scene, output_dir, frame, extensions=("png",), skip_existing=False):
    """Render ``frame`` of ``scene`` into ``output_dir`` (the scene is left at that frame);
    False when ``skip_existing`` kept files already there."""
    paths = frame_paths(output_dir, frame, extensions)
    for path in paths.values():
        compositing.remove_stale_partials(path)   # what a killed run left of this frame
    if skip_existing and all(os.path.exists(path) for path in paths.values()):
        return False
    scene.frame_set(frame)
    # Without an EXR there is no depth layer to write: depth only where it meets the clouds.
    # Final renders never refuse: the estimate is the first progress line instead (budget.py).
    image, info = api.render_frame(scene, with_scene=True, depth_layer="exr" in paths, allow_large=True)
    if "png" in paths:
        compositing.write_png(paths["png"], image, scene)
    if "exr" in paths:
        compositing.write_exr(paths["exr"], image, info["cloud"], info["scene_depth"])
    return True


def render_frames(scene, output_dir, frames, extensions=("png",), skip_existing=False, on_frame=None):
    """Render ``frames`` of ``scene`` into ``output_dir`` (which must exist). Returns the frames
    rendered. ``on_frame(index, frame, seconds, skipped)`` is called after each frame; seconds
    is that frame's render time (0 when skipped)."""
    rendered = []
    previous_frame = scene.frame_current
    try:
        for index, frame in enumerate(frames):
            start = time.perf_counter()
            done = render_one_frame(scene, output_dir, frame, extensions, skip_existing)
            if done:
                rendered.append(frame)
            if on_frame:
                on_frame(index, frame, time.perf_counter() - start if done else 0.0, not done)
    finally:
        scene.frame_set(previous_frame)
    return rendered


def scene_frames(scene):
    """The scene's frame range with its frame step."""
    return range(scene.frame_start, scene.frame_end + 1, max(1, scene.frame_step))


def check_renderable(scene):
    """Raise CloudError for what would stop every frame (no camera, no pixels, no cloud), so
    the operator reports it before it makes a folder or writes a file."""
    scene_bridge.scene_camera(scene)
    width, height = compositing.render_size(scene)
    if width < 1 or height < 1:
        raise CloudError(f"the output size is {width} x {height} pixels: raise the scene's resolution "
                         "or its percentage to give at least 1 x 1")
    if not scene_bridge.cloud_objects(scene):
        raise CloudError(f"scene {scene.name!r} has no visible cloud: make an object a cloud (Make Cloud)")


class IMPOSTOR_CLOUDS_OT_render_animation(CameraPoll, FrameJob, bpy.types.Operator):
    """Render the scene's frame range with its clouds into image files (Esc stops after the current frame)"""

    bl_idname = "impostor_clouds.render_animation"
    bl_label = "Render Cloud Animation"
    bl_options = {"REGISTER"}
    job_label = "Render Cloud Animation"

    directory: StringProperty(
        name="Output Folder", subtype="DIR_PATH", default="//clouds/",
        description="Folder for frame_NNNN.png / .exr (// is the .blend's folder)")
    file_format: EnumProperty(
        name="Format", default="PNG",
        items=(("PNG", "PNG", "8-bit PNG with the scene's view transform"),
               ("EXR", "OpenEXR", "Linear EXR with composite, cloud and scene depth layers"),
               ("BOTH", "Both", "PNG and EXR")))
    skip_existing: BoolProperty(
        name="Skip Existing", default=False, description="Keep frames already written (resume a render)")

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        return self.run_job(context)

    def job_start(self, context):
        scene = context.scene
        self._output = bpy.path.abspath(self.directory)
        check_renderable(scene)
        try:
            os.makedirs(self._output, exist_ok=True)
        except OSError as error:
            raise CloudError(f"cannot create the output folder {self._output}: {error.strerror}; "
                             "choose another") from None
        self._previous_frame = scene.frame_current
        self._written = 0
        frames = scene_frames(scene)
        self.report({"INFO"}, budget.animation_line(scene, len(frames)))   # the first progress line
        return frames

    def job_frame(self, context, frame):
        self._written += render_one_frame(context.scene, self._output, frame, FORMATS[self.file_format],
                                          self.skip_existing)

    def job_end(self, context, done, cancelled):
        context.scene.frame_set(self._previous_frame)
        kept = len(done) - self._written
        return (f"rendered {self._written} frame(s) into {self._output}" + (f", kept {kept} existing" if kept else "")
                + (f", stopped after frame {done[-1]}" if cancelled and done else ""))


CLASSES = (IMPOSTOR_CLOUDS_OT_render_animation,)
