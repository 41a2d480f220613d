"""Render Cloud Image: the current frame's clouds over the scene's own render, into an Image
datablock shown in an Image Editor (the cloud F12)."""

import time

import bpy
import numpy as np

from .. import api
from ..core.model import CloudError
from .common import CameraPoll
from .render_animation import check_renderable

IMAGE_NAME = "Impostor Clouds Render"


def store_image(image, name=IMAGE_NAME):
    """The premultiplied linear (H, W, 4) ``image`` in the float Image datablock ``name`` (made
    or resized as needed); Blender's float buffers hold premultiplied linear pixels, bottom row
    first, as ours do. Returns the datablock."""
    height, width = image.shape[:2]
    target = bpy.data.images.get(name)
    if target is not None and (tuple(target.size) != (width, height) or not target.is_float):
        bpy.data.images.remove(target)
        target = None
    if target is None:
        target = bpy.data.images.new(name, width, height, alpha=True, float_buffer=True)
    target.alpha_mode = "PREMUL"
    target.pixels.foreach_set(np.ascontiguousarray(image, dtype=np.float32).ravel())
    target.update()
    return target


def show_image(context, image):
    """Show ``image`` in an Image Editor of the window: an open one, else the render window
    (Preferences > Interface > Render In decides where, as for F12). None in background mode."""
    window = context.window
    if window is None or bpy.app.background:
        return None
    editors = [area for area in window.screen.areas if area.type == "IMAGE_EDITOR"]
    if not editors:
        bpy.ops.render.view_show("INVOKE_DEFAULT")
        editors = [area for w in context.window_manager.windows for area in w.screen.areas
                   if area.type == "IMAGE_EDITOR"]
    for area in editors[:1]:
        area.spaces.active.image = image
        area.tag_redraw()
        return area
    return None


def render_image(context):
    """Composite the current frame, store and show it; returns (image datablock, seconds)."""
    scene = context.scene
    check_renderable(scene)
    window_manager = context.window_manager
    window_manager.progress_begin(0, 2)
    start = time.perf_counter()
    try:
        window_manager.progress_update(1)
        print(f"Render Cloud Image: frame {scene.frame_current} of {scene.name!r}...", flush=True)
        image, _ = api.render_frame(scene, with_scene=True, depth_layer=False)
        window_manager.progress_update(2)
    finally:
        window_manager.progress_end()
    target = store_image(image)
    show_image(context, target)
    return target, time.perf_counter() - start


class IMPOSTOR_CLOUDS_OT_render_image(CameraPoll, bpy.types.Operator):
    """Render the current frame with its clouds over the scene's own render, into an image shown in an Image Editor"""

    bl_idname = "impostor_clouds.render_image"
    bl_label = "Render Cloud Image"
    bl_options = {"REGISTER"}

    def execute(self, context):
        try:
            target, seconds = render_image(context)
        except CloudError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        self.report({"INFO"}, f"rendered frame {context.scene.frame_current} into image {target.name!r} "
                              f"in {seconds:.1f} s")
        return {"FINISHED"}


def render_menu_entry(self, context):
    """Render menu (top bar) items, below Blender's own."""
    self.layout.separator()
    self.layout.operator(IMPOSTOR_CLOUDS_OT_render_image.bl_idname, icon="RENDER_STILL")
    self.layout.operator("impostor_clouds.render_animation", icon="RENDER_ANIMATION")


CLASSES = (IMPOSTOR_CLOUDS_OT_render_image,)
