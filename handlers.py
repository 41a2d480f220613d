"""Every handler the add-on installs, in one place: the 3D viewport's POST_VIEW draw handler,
the app handlers that ask for redraws and release GPU resources, and the one timer, the
viewport's refinement (``viewport_draw.refine_tick``, registered while a view refines).

``register`` adds them, ``unregister`` removes them and frees every GPU resource. Loading a
file removes the draw handler and the timer and frees the GPU resources before the file changes
(load_pre), and adds the draw handler again once it is loaded (load_post).
"""

import bpy
from bpy.app.handlers import persistent

from . import api, scene_bridge, viewport_draw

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
    _remove_draw_handler()
    _release_gpu()


@persistent
def _on_load_post(*args):
    _add_draw_handler()


_APP_HANDLERS = (
    (bpy.app.handlers.depsgraph_update_post, _on_depsgraph_update),
    (bpy.app.handlers.frame_change_post, _on_frame_change),
    (bpy.app.handlers.load_pre, _on_load_pre),
    (bpy.app.handlers.load_post, _on_load_post),
)


def installed_app_handlers():
    """The (handler list, function) pairs currently installed (for tests and diagnostics)."""
    return [(handlers, function) for handlers, function in _APP_HANDLERS if function in handlers]


def register():
    _add_draw_handler()
    for handlers, function in _APP_HANDLERS:
        if function not in handlers:
            handlers.append(function)


def unregister():
    for handlers, function in _APP_HANDLERS:
        while function in handlers:
            handlers.remove(function)
    _remove_draw_handler()
    _release_gpu()
