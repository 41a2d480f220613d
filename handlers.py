"""Every handler the add-on installs, in one place: the 3D viewport's POST_VIEW draw handler; the
app handlers that ask for redraws and release GPU resources; Blender's render handlers
(native_render.py) and the one-shot timer that shows F12's composite in the interface; the
viewport's refinement timer (``viewport_draw.refine_tick``, registered while a view refines); the
Render menu entries. (The modal frame jobs add and remove their own event timer.)

``register`` adds them, ``unregister`` removes them and frees every GPU resource. Loading a
file removes the draw handler and the timer and frees the GPU resources before the file changes
(load_pre), and adds the draw handler again once it is loaded (load_post).
"""

import bpy
from bpy.app.handlers import persistent

from . import api, native_render, scene_bridge, viewport_draw
from .gpu_start import ensure_gpu
from .operators.render_image import render_menu_entry

_draw_handle = None


def _add_draw_handler():
    global _draw_handle
    if _draw_handle is None:
        _draw_handle = bpy.types.SpaceView3D.draw_handler_add(viewport_draw.draw_callback, (), "WINDOW", "POST_VIEW")


def _remove_draw_handler():
    global _draw_handle
    if _draw_handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(_draw_handle, "WINDOW")
        _draw_handle = None


def draw_handler_installed():
    return _draw_handle is not None


def start_refining():
    """Run ``viewport_draw.refine_tick`` on a timer until no view refines (it then unregisters
    itself by returning None)."""
    if not bpy.app.timers.is_registered(viewport_draw.refine_tick):
        bpy.app.timers.register(viewport_draw.refine_tick, first_interval=0.0)


def stop_refining():
    if bpy.app.timers.is_registered(viewport_draw.refine_tick):
        bpy.app.timers.unregister(viewport_draw.refine_tick)


def refine_timer_installed():
    return bpy.app.timers.is_registered(viewport_draw.refine_tick)


def _matters(depsgraph):
    """Whether an update can change the clouds' image: a transform, geometry or shading change
    of anything (a light, an occluder, a cloud's mesh or particles). Selection alone does not."""
    return any(update.is_updated_transform or update.is_updated_geometry or update.is_updated_shading
               for update in depsgraph.updates)


@persistent
def _on_depsgraph_update(scene, depsgraph):
    if _matters(depsgraph):
        viewport_draw.scene_changed()
        viewport_draw.tag_viewports()


@persistent
def _on_frame_change(scene, depsgraph=None):
    # The frame is part of each view's image key: a redraw renders the new frame.
    viewport_draw.tag_viewports()


def _release_gpu():
    stop_refining()
    viewport_draw.free()
    api.release_gpu()
    scene_bridge.invalidate_all()


@persistent
def _on_load_pre(*args):
    _remove_timers()
    _remove_draw_handler()
    _release_gpu()


@persistent
def _on_load_post(*args):
    _add_draw_handler()
    # blender -b file.blend -a: the GPU must be up before Blender's render starts (no render may
    # run inside one), and only a render starts it in background mode.
    scene = bpy.context.scene
    if bpy.app.background and scene is not None and scene.impostor_clouds.native_renders \
            and any(obj.impostor_cloud.enabled for obj in scene.objects):
        ensure_gpu()


# Blender's own renders (native_render.py); each handler is given the scene.
@persistent
def _on_render_init(scene, *args):
    native_render.job_started(scene)


@persistent
def _on_render_pre(scene, *args):
    native_render.before_frame(scene)


@persistent
def _on_render_cancel(scene, *args):
    native_render.end_job()


@persistent
def _on_render_write(scene, *args):
    native_render.frame_written(scene)


_pending_timers = []   # the one-shot timers showing F12's composite in the interface


def _show_composite():
    _pending_timers.clear()
    return native_render.show_after_render(bpy.context.scene)


@persistent
def _on_render_complete(scene, *args):
    native_render.job_complete(scene)
    # In the interface the render ran in a thread: composite on the main thread, from a timer.
    if not bpy.app.background and not _pending_timers:
        _pending_timers.append(_show_composite)
        bpy.app.timers.register(_show_composite, first_interval=0.0)


def _remove_timers():
    for function in _pending_timers:
        if bpy.app.timers.is_registered(function):
            bpy.app.timers.unregister(function)
    _pending_timers.clear()


_APP_HANDLERS = (
    (bpy.app.handlers.depsgraph_update_post, _on_depsgraph_update),
    (bpy.app.handlers.frame_change_post, _on_frame_change),
    (bpy.app.handlers.load_pre, _on_load_pre),
    (bpy.app.handlers.load_post, _on_load_post),
    (bpy.app.handlers.render_init, _on_render_init),
    (bpy.app.handlers.render_pre, _on_render_pre),
    (bpy.app.handlers.render_cancel, _on_render_cancel),
    (bpy.app.handlers.render_write, _on_render_write),
    (bpy.app.handlers.render_complete, _on_render_complete),
)


def installed_app_handlers():
    """The (handler list, function) pairs currently installed (for tests and diagnostics)."""
    return [(handlers, function) for handlers, function in _APP_HANDLERS if function in handlers]


def register():
    _add_draw_handler()
    bpy.types.TOPBAR_MT_render.append(render_menu_entry)
    for handlers, function in _APP_HANDLERS:
        if function not in handlers:
            handlers.append(function)


def unregister():
    bpy.types.TOPBAR_MT_render.remove(render_menu_entry)
    _remove_timers()
    for handlers, function in _APP_HANDLERS:
        while function in handlers:
            handlers.remove(function)
    _remove_draw_handler()
    _release_gpu()
